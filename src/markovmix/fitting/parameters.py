"""The free parameters of a chain fit: their names, their values in a scene, their boxes.

``dispersion`` and the rates ``segregation_rates[a][b]`` (by index or component name),
each a probability with the spec's own range as its default box (:data:`DEFAULT_BOUNDS`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from markovmix.errors import FitError
from markovmix.scene.spec import Scene

#: Default bounds of the free parameters (the spec's own ranges).
DEFAULT_BOUNDS = {"dispersion": (0.0, 0.5), "segregation_rates": (0.0, 1.0)}

T = TypeVar("T")

#: A rate's name, ``segregation_rates[a][b]``; the groups are its two indices or names.
RATE_NAME = re.compile(r"^segregation_rates\[\s*([^\]]+?)\s*\]\[\s*([^\]]+?)\s*\]$")


@dataclass(frozen=True)
class Parameter:
    """A free parameter: ``dispersion`` or one rate ``segregation_rates[a][b]``."""

    name: str
    a: int = -1  # rate entry (row, column); -1 for the dispersion
    b: int = -1

    @property
    def is_rate(self) -> bool:
        return self.a >= 0

    @property
    def group(self) -> str:
        return "segregation_rates" if self.is_rate else "dispersion"

    def value(self, scene: Scene) -> float:
        return float(scene.segregation_rates[self.a][self.b] if self.is_rate else scene.dispersion)


def component_index(tok: str, whole: str, names: Sequence[str]) -> int:
    """The component named or numbered ``tok`` in the free parameter ``whole``.

    Raises
    ------
    FitError
        ``tok`` is neither one of ``names`` nor an index into them.
    """
    n = len(names)
    if tok in names:
        return list(names).index(tok)
    try:
        i = int(tok)
    except ValueError:
        raise FitError(
            f"free parameter {whole!r}: {tok!r} is neither a component "
            f"({', '.join(names)}) nor an index 0..{n - 1}"
        ) from None
    if not 0 <= i < n:
        raise FitError(f"free parameter {whole!r}: index {i} is out of range 0..{n - 1}")
    return i


def resolve_free(scene: Scene, free: Sequence[str]) -> list[Parameter]:
    """The free parameters named by ``free``, in order, without repeats.

    Accepted names: ``dispersion``; ``segregation_rates`` (every entry ``a < b``
    that is non-zero in the scene); ``segregation_rates[a][b]`` with indices or
    component names, e.g. ``segregation_rates[0][2]`` or
    ``segregation_rates[fine][coarse]`` (``a < b``; a zero entry may be freed,
    but note that the model jumps where a rate into a component leaves 0, see
    docs/model.md).
    """
    return resolve_entries(
        free,
        scalar="dispersion",
        matrix="segregation_rates",
        values=scene.segregation_rates,
        names=scene.component_names,
        make=lambda name, a, b: Parameter(name, a, b),
        what=("rate", "rates"),
        unknown=lambda raw: (
            f"unknown free parameter {raw!r}; use 'dispersion', 'segregation_rates' "
            "(all non-zero rates) or one entry such as 'segregation_rates[0][1]'"
        ),
    )


def resolve_entries(
    free: Sequence[str] | str,
    *,
    scalar: str,
    matrix: str,
    values: Sequence[Sequence[float]],
    names: Sequence[str],
    make: Callable[[str, int, int], T],
    what: tuple[str, str],
    unknown: Callable[[str], str],
) -> list[T]:
    """The free parameters named by ``free``, in order, without repeats, for a scene with
    one scalar (``scalar``) and one segregation matrix (``matrix``, entries ``values``):
    ``scalar``; ``matrix`` (every entry ``a < b`` that is non-zero); or one entry
    ``matrix[a][b]`` by index or component name. ``make(name, a, b)`` builds a parameter
    (``a = b = -1`` for the scalar); ``what`` names an entry (singular, plural) in messages
    and ``unknown(raw)`` is the message for any other name.
    """
    if isinstance(free, str):
        free = [free]
    n = len(names)
    entry = re.compile(rf"^{matrix}\[\s*([^\]]+?)\s*\]\[\s*([^\]]+?)\s*\]$")
    out: list[T] = []
    for raw in free:
        name = raw.strip()
        if name == scalar:
            new = [make(name, -1, -1)]
        elif name == matrix:
            new = [
                make(f"{matrix}[{a}][{b}]", a, b)
                for a in range(n)
                for b in range(a + 1, n)
                if values[a][b] != 0
            ]
            if not new:
                raise FitError(
                    f"free parameter {matrix!r}: the scene has no non-zero {what[0]}; "
                    f"name the entries to free, e.g. {matrix}[0][1]"
                )
        else:
            mt = entry.match(name)
            if not mt:
                raise FitError(unknown(raw))
            a = component_index(mt.group(1), raw, names)
            b = component_index(mt.group(2), raw, names)
            if a >= b:
                raise FitError(
                    f"free parameter {raw!r}: only entries above the diagonal (a < b) are "
                    f"{what[1]}; '{names[a]}' into '{names[b]}' is not one (list components "
                    "from the one that sinks most)"
                )
            new = [make(f"{matrix}[{a}][{b}]", a, b)]
        out.extend(p for p in new if p not in out)
    return out


#: Bounds as a mapping ``{name: (lo, hi)}`` or as ``(name, (lo, hi))`` pairs (the command
#: line's repeated ``--bound``, where a repeat must not vanish into a dict).
Bounds = Mapping[str, Sequence[float]] | Iterable[tuple[str, Sequence[float]]]


def named_bounds(
    bounds: Bounds | None,
    free: Sequence[str],
    groups: Collection[str],
    resolve: Callable[[str], list[str]],
) -> dict[str, Sequence[float]]:
    """``bounds`` keyed by the names of the free parameters (or a group of them).

    A key is resolved exactly as a free parameter is (``resolve``: the names one ``--free``
    entry gives), so ``segregation_rates[fine][coarse]`` bounds ``segregation_rates[0][2]``;
    a group name is kept. Two bounds of one parameter or group, under one spelling or two,
    are refused: one of them would silently win.

    Raises
    ------
    FitError
        A key that names no free parameter, or a parameter bounded twice.
    """
    items = list(bounds.items() if isinstance(bounds, Mapping) else bounds or ())
    out: dict[str, Sequence[float]] = {}
    spelled: dict[str, str] = {}
    unknown = []
    for raw, pair in items:
        name = str(raw).strip()
        if name not in groups:
            try:
                names = resolve(name)
            except FitError:
                names = []
            if len(names) != 1 or names[0] not in free:
                unknown.append(str(raw))
                continue
            name = names[0]
        if name in out:
            raise FitError(
                f"{name} is bounded twice: {spelled[name]}={_pair_text(out[name])} and "
                f"{raw}={_pair_text(pair)}; give one bound per parameter or group"
            )
        out[name], spelled[name] = pair, str(raw)
    if unknown:
        raise FitError(
            f"bounds given for {sorted(unknown)}, which are not free parameters; "
            f"free ones: {', '.join(free) or 'none'}"
        )
    return out


def _pair_text(pair: object) -> str:
    try:
        return ",".join(f"{float(x):g}" for x in pair)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        return repr(pair)


def bounds_of(
    scene: Scene, params: list[Parameter], bounds: Bounds | None
) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(lo, hi)`` of the free parameters: ``bounds`` by parameter or group
    (:func:`named_bounds`), else :data:`DEFAULT_BOUNDS`."""
    bounds = named_bounds(
        bounds,
        [p.name for p in params],
        {p.group for p in params},
        lambda name: [p.name for p in resolve_free(scene, [name])],
    )
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for i, p in enumerate(params):
        limit = DEFAULT_BOUNDS[p.group]
        pair = bounds.get(p.name, bounds.get(p.group, limit))
        try:
            a, b = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise FitError(
                f"bounds of {p.name}: {pair!r} is not a pair of numbers (lo, hi)"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b) and limit[0] <= a < b <= limit[1]):
            raise FitError(
                f"bounds of {p.name}: ({a:g}, {b:g}) must satisfy {limit[0]:g} <= lo < hi <= "
                f"{limit[1]:g} ({p.group} is a probability in that range)"
            )
        lo[i], hi[i] = a, b
    return lo, hi


def with_values(scene: Scene, params: Sequence[Parameter], x: np.ndarray) -> Scene:
    """A validated copy of ``scene`` with the parameters set to ``x``."""
    spec = scene.model_dump()
    rates = [list(row) for row in spec["segregation_rates"]]
    for pp, v in zip(params, x):
        if pp.is_rate:
            rates[pp.a][pp.b] = float(v)
        else:
            spec["dispersion"] = float(v)
    spec["segregation_rates"] = rates
    return Scene.model_validate(spec)
