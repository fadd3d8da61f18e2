"""The numeric fields of a scene by name, and a scene with some of them set.

A field is named as in a scene file, with indices in brackets for a matrix entry or a layer:
``dispersion``, ``segregation_rates[0][2]`` (or by component names,
``segregation_rates[fine][coarse]``), ``initial_state[a][j]``; for a physical scene
``segregation_velocities[a][b]`` and ``initial_layers[i]`` (the thickness of layer ``i``,
also ``initial_layers[i].thickness``). :func:`resolve_field` turns a name into its
:data:`FieldPath`, :func:`varied` sets values in a scene of the same kind (validated like a
new scene) and :func:`vary_scene` gives the chain scene of that. Sweeps, designs and
predictions name their varied fields this way, and so does
:func:`markovmix.scene.batch.compile_variants`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, TypeAlias

from markovmix.errors import MarkovmixError
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

__all__ = [
    "WHOLE_FIELDS",
    "AnyScene",
    "FieldPath",
    "is_physical",
    "numeric_fields",
    "resolve_field",
    "vary_scene",
    "varied",
    "whole",
]

#: A chain scene or a physical one: what a sweep or a design varies.
AnyScene: TypeAlias = Scene | PhysicalScene
#: A resolved field: its name in the scene and the indices of an entry (``()`` for a
#: scalar), e.g. ``("segregation_rates", (0, 2))``.
FieldPath: TypeAlias = tuple[str, tuple[int, ...]]
#: Fields that take whole numbers: a drawn or computed value is made one.
WHOLE_FIELDS = frozenset({"cells", "steps"})

_PATH = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\[\]]+\])*)(?:\.([A-Za-z_]+))?$")
_MATRICES = frozenset({"segregation_rates", "segregation_velocities"})
_CHAIN_SCALARS = frozenset({"dispersion", "steps", "transition_duration", "bed_height"})
_PHYSICAL_SCALARS = frozenset(
    {"height", "cells", "dispersion_coefficient", "duration", "dt", "safety"}
)


def is_physical(scene: Any) -> bool:
    """Whether ``scene`` is a :class:`~markovmix.scene.physical.PhysicalScene`."""
    return isinstance(scene, PhysicalScene)


def numeric_fields(scene: AnyScene) -> list[str]:
    """The fields of this kind of scene that may be varied, as a message lists them."""
    if is_physical(scene):
        return [
            "height",
            "cells",
            "dispersion_coefficient",
            "segregation_velocities[a][b]",
            "initial_layers[i] (a thickness)",
            "duration",
            "dt",
            "safety",
        ]
    return [
        "dispersion",
        "segregation_rates[a][b]",
        "steps",
        "transition_duration",
        "bed_height",
        "initial_state[a][j]",
    ]


def _index(token: str, size: int, names: Sequence[str] | None, name: str) -> int:
    """The index ``token`` names: a component name (where ``names`` are given) or a whole
    number in ``0 .. size - 1``."""
    if names is not None and token in names:
        return list(names).index(token)
    try:
        i = int(token)
    except ValueError:
        who = f" or a component name ({', '.join(names)})" if names is not None else ""
        raise MarkovmixError(f"field {name}: index [{token}] is not a whole number{who}") from None
    if not 0 <= i < size:
        raise MarkovmixError(f"field {name}: index [{i}] is out of range; give 0 to {size - 1}")
    return i


def resolve_field(scene: AnyScene, name: str) -> FieldPath:
    """``(field, indices)`` of a field named as in the module docstring, on ``scene``.

    Raises
    ------
    MarkovmixError
        The name is not a numeric field of this kind of scene, or an index is out of range
        (the message lists what may vary).
    """
    if not isinstance(name, str):
        raise MarkovmixError(
            f"field {name!r} is not a name; give a field name such as 'dispersion' or "
            "'segregation_rates[0][2]'"
        )
    physical = is_physical(scene)
    what = "physical scene" if physical else "scene"
    listed = ", ".join(numeric_fields(scene))
    m = _PATH.match(name.strip())
    if m is None:
        raise MarkovmixError(
            f"field {name!r} is not a field name such as dispersion or "
            f"segregation_rates[0][2]; a {what} may vary: {listed}"
        )
    head, attr = m.group(1), m.group(3)
    tokens = re.findall(r"\[([^\[\]]+)\]", m.group(2))
    names = list(scene.component_names)
    n = len(names)
    scalars = _PHYSICAL_SCALARS if physical else _CHAIN_SCALARS
    if head in scalars and not tokens and attr is None:
        return head, ()
    if head in _MATRICES and hasattr(scene, head) and len(tokens) == 2 and attr is None:
        return head, (_index(tokens[0], n, names, name), _index(tokens[1], n, names, name))
    if head == "initial_state" and not physical and len(tokens) == 2 and attr is None:
        assert isinstance(scene, Scene)
        cells = scene.cells
        return head, (_index(tokens[0], n, names, name), _index(tokens[1], cells, None, name))
    if head == "initial_layers" and physical and len(tokens) == 1 and attr in (None, "thickness"):
        layers = getattr(scene, "initial_layers", None)
        if layers is None:
            raise MarkovmixError(
                f"field {name}: the scene gives initial_state, not "
                "initial_layers; vary the layers of a scene that has them"
            )
        return head, (_index(tokens[0], len(layers), None, name),)
    raise MarkovmixError(
        f"field {name!r}: not a numeric field of a {what}; a {what} may vary: {listed}"
    )


def whole(x: float) -> Any:
    """``x`` as an int where it is a whole number (a whole-number field's value), else as it is."""
    return int(x) if float(x).is_integer() and abs(x) < 2**62 else x


def _layers(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The initial layers of a physical scene's data as plain dicts (a copy)."""
    return [
        dict(layer)
        if isinstance(layer, dict)
        else {"component": layer.component, "thickness": layer.thickness}
        for layer in data["initial_layers"]
    ]


def varied(scene: AnyScene, values: Mapping[str, float]) -> AnyScene:
    """``scene`` with the fields in ``values`` set, validated as a new scene of its kind.

    A value is taken as a float (a whole number for :data:`WHOLE_FIELDS`). Changing one
    layer's thickness changes the bed height by as much (the other layers stay); changing
    ``height`` scales every layer to the new height (after any thickness change).

    Raises
    ------
    pydantic.ValidationError, MarkovmixError
        A field that cannot vary, or a varied scene that is not valid.
    """
    data = dict(scene.model_dump(exclude_unset=True))
    height_given = False
    for name, value in values.items():
        head, idx = resolve_field(scene, name)
        x = float(value)
        if head in WHOLE_FIELDS:
            x = whole(x)
        if not idx:
            data[head] = x
            height_given = height_given or head == "height"
        elif head == "initial_layers":
            layers = _layers(data)
            old = float(layers[idx[0]]["thickness"])
            layers[idx[0]]["thickness"] = x
            data["initial_layers"] = layers
            if not height_given and math.isfinite(x):
                data["height"] = float(data["height"]) + (x - old)
        else:
            matrix = [list(map(float, row)) for row in data[head]]
            matrix[idx[0]][idx[1]] = x
            data[head] = matrix
    if height_given and data.get("initial_layers") and math.isfinite(data["height"]):
        layers = _layers(data)
        total = math.fsum(float(layer["thickness"]) for layer in layers)
        data["initial_layers"] = [
            {**layer, "thickness": float(layer["thickness"]) * data["height"] / total}
            for layer in layers
        ]
    return type(scene).model_validate(data)


def vary_scene(scene: AnyScene, values: Mapping[str, float]) -> Scene:
    """The chain scene of :func:`varied`: a physical scene is changed in physical units and
    then discretised.

    Raises
    ------
    pydantic.ValidationError, MarkovmixError
        As :func:`varied`, or the discretisation fails.
    """
    out = varied(scene, values)
    return out.to_scene() if isinstance(out, PhysicalScene) else out
