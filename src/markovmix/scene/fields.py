"""The numeric fields of a scene by name, and a scene with some of them set.

A field is named as in a scene file, with indices in brackets for a matrix entry or a layer:
``dispersion``, ``segregation_rates[0][2]`` (or by component names,
``segregation_rates[fine][coarse]``), ``initial_state[a][j]``; for a physical scene
``segregation_velocities[a][b]`` and ``initial_layers[i]`` (the thickness of layer ``i``,
also ``initial_layers[i].thickness``). A stage of a schedule is named by its place:
``schedule[1].dispersion``, ``schedule[1].segregation_rates[0][1]``, ``schedule[1].steps``
(physical: ``schedule[1].dispersion_coefficient``,
``schedule[1].segregation_velocities[a][b]``, ``schedule[1].duration``); its path's field
is ``schedule.<field>`` with the stage's index first. :func:`resolve_field` turns a name into its
:data:`FieldPath`, :func:`varied` sets values in a scene of the same kind (validated like a
new scene) and :func:`vary_scene` gives the chain scene of that. Sweeps, designs and
predictions name their varied fields this way, and so does
:func:`markovmix.scene.batch.compile_variants`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ForwardRef, TypeAlias, Union

from markovmix.errors import MarkovmixError
from markovmix.scene.spec import Scene

if TYPE_CHECKING:
    from markovmix.scene.physical import PhysicalScene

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

if TYPE_CHECKING:
    #: A chain scene or a physical one: what a sweep or a design varies.
    AnyScene: TypeAlias = Scene | PhysicalScene
else:
    # the same at run time, the physical scene named by its module (which a chain run need
    # not load: typing resolves the name once that module is loaded, as the API reference does)
    AnyScene = Union[  # noqa: UP007 - a ForwardRef takes no |
        Scene, ForwardRef("PhysicalScene", module="markovmix.scene.physical")
    ]
#: A resolved field: its name in the scene and the indices of an entry (``()`` for a
#: scalar), e.g. ``("segregation_rates", (0, 2))``.
FieldPath: TypeAlias = tuple[str, tuple[int, ...]]
#: Fields that take whole numbers: a drawn or computed value is made one.
WHOLE_FIELDS = frozenset({"cells", "steps", "schedule.steps"})

_PATH = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\[\]]+\])*)(?:\.([A-Za-z_]+))?$")
_MATRICES = frozenset({"segregation_rates", "segregation_velocities"})
_CHAIN_SCALARS = frozenset({"dispersion", "steps", "transition_duration", "bed_height"})
_PHYSICAL_SCALARS = frozenset(
    {"height", "cells", "dispersion_coefficient", "duration", "dt", "safety"}
)
_STAGE = re.compile(r"^schedule\[([^\[\]]+)\]\.(.+)$")
#: The numeric fields of a run stage: a scalar, or a matrix entry ``[a][b]``.
_CHAIN_STAGE = {"dispersion": 0, "segregation_rates": 2, "steps": 0}
_PHYSICAL_STAGE = {"dispersion_coefficient": 0, "segregation_velocities": 2, "duration": 0}


def is_physical(scene: Any) -> bool:
    """Whether ``scene`` is a :class:`~markovmix.scene.physical.PhysicalScene`."""
    from markovmix.scene.physical import PhysicalScene  # loaded by then where one exists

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
            "schedule[i].dispersion_coefficient",
            "schedule[i].segregation_velocities[a][b]",
            "schedule[i].duration",
        ]
    return [
        "dispersion",
        "segregation_rates[a][b]",
        "steps",
        "transition_duration",
        "bed_height",
        "initial_state[a][j]",
        "schedule[i].dispersion",
        "schedule[i].segregation_rates[a][b]",
        "schedule[i].steps",
    ]


def _stage_field(scene: AnyScene, name: str, i_token: str, rest: str) -> FieldPath:
    """The path ``("schedule.<field>", (i, ...))`` of a field of run stage ``i``."""
    physical = is_physical(scene)
    fields = _PHYSICAL_STAGE if physical else _CHAIN_STAGE
    stages = scene.schedule
    if not stages:
        raise MarkovmixError(
            f"field {name}: the scene has no schedule; give it one (docs/design.md, "
            "Schedules) or vary the scene's own field"
        )
    i = _index(i_token, len(stages), None, name)
    runs = [k for k, st in enumerate(stages) if not hasattr(st, "invert")]
    if i not in runs:
        raise MarkovmixError(
            f"field {name}: schedule[{i}] is an inversion, which has no fields; vary a run "
            f"stage: {' or '.join(f'schedule[{k}]' for k in runs)}"
        )
    m = re.match(r"^([A-Za-z_]+)((?:\[[^\[\]]+\])*)$", rest)
    head = None if m is None else m.group(1)
    tokens = [] if m is None else re.findall(r"\[([^\[\]]+)\]", m.group(2))
    if head not in fields or len(tokens) != fields[head]:
        listed = ", ".join(f + ("[a][b]" if k else "") for f, k in fields.items())
        raise MarkovmixError(f"field {name!r}: a stage may vary {listed}")
    names = list(scene.component_names)
    idx = tuple(_index(t, len(names), names, name) for t in tokens)
    return f"schedule.{head}", (i, *idx)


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
    stage = _STAGE.match(name.strip())
    if stage is not None:
        return _stage_field(scene, name, stage.group(1), stage.group(2))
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
    # a stage's matrix starts from the scene's own, so the scene's fields are set first
    items = sorted(values.items(), key=lambda kv: str(kv[0]).strip().startswith("schedule["))
    for name, value in items:
        head, idx = resolve_field(scene, name)
        x = float(value)
        if head in WHOLE_FIELDS:
            x = whole(x)
        if head.startswith("schedule."):
            _set_stage(scene, data, head.removeprefix("schedule."), idx, x)
        elif not idx:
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


def _set_stage(
    scene: AnyScene, data: dict[str, Any], field: str, idx: tuple[int, ...], x: Any
) -> None:
    """Set ``field`` of stage ``idx[0]`` in a scene's ``data`` (an entry ``idx[1:]`` of a
    matrix, which starts from the scene's own where the stage gives none). A stage's
    length changes the schedule's total, which the scene's own total then follows."""
    stages = [
        st if isinstance(st, dict) else st.model_dump(exclude_none=True) for st in data["schedule"]
    ]
    stage = dict(stages[idx[0]])
    if len(idx) > 1:
        # the scene's matrix as varied so far: stage fields are set after the scene's own
        own = stage.get(field, data.get(field, getattr(scene, field)))
        matrix = [list(map(float, row)) for row in own]
        matrix[idx[1]][idx[2]] = x
        stage[field] = matrix
    else:
        stage[field] = x
    stages[idx[0]] = stage
    data["schedule"] = stages
    if field in ("steps", "duration"):
        data.pop(field, None)


def vary_scene(scene: AnyScene, values: Mapping[str, float]) -> Scene:
    """The chain scene of :func:`varied`: a physical scene is changed in physical units and
    then discretised.

    Raises
    ------
    pydantic.ValidationError, MarkovmixError
        As :func:`varied`, or the discretisation fails.
    """
    out = varied(scene, values)
    return out if isinstance(out, Scene) else out.to_scene()
