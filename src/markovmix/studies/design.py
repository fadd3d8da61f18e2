"""Design search: how to load the bed, and for how long to mix it.

For the component volumes of a scene, :func:`design` tries

- **orders** of the layers from the top: every permutation of the components up to
  :data:`MAX_ALL_ORDERS` components (6! = 720 orders); beyond that, the heuristic set of
  :func:`heuristic_orders`;
- **repeats** ``k``: the same volumes loaded as ``k`` alternating sets of layers, each
  ``1/k`` as thick (``k = 1`` is one layer per component);
- any **varied fields** (for instance ``dispersion``, the intensity of mixing), on a grid
  as in :func:`markovmix.studies.sweep.sweep`;

runs every design through the sweep machinery (same chunks, executors and engine) and
ranks them by an objective:

- ``"best"``: the best whole-mixture measure the run reaches (its minimum; the maximum for
  ``lacey``);
- ``"time"``: the whole-mixture measure at a fixed time (time units of the scene, or
  transitions when it has none);
- ``"spec"``: the minimax compromise of a specification: the worst ratio of measure to
  threshold at the compromise time (``<= 1`` meets it).

It reports the designs best first, the Pareto front of best measure against optimum mixing
time (the designs no other design beats on both), and the best design as a scene.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from markovmix.arguments import Backend
from markovmix.errors import MarkovmixError
from markovmix.measures.observables import HIGHER_IS_BETTER
from markovmix.measures.quality import check_measure_options, check_spec
from markovmix.scene.compile import compile_scene
from markovmix.scene.spec import Scene
from markovmix.studies.sweep import (
    DEFAULT_CHUNK,
    MAX_MEMBERS,
    WHOLE_FIELDS,
    Base,
    Member,
    Vary,
    _as_vary,
    _is_physical,
    _whole,
    check_columns,
    check_fields,
    load_base,
    make_members,
    points_for,
    resolve_field,
    run_members,
    vary_scene,
)

__all__ = ["DesignResult", "OBJECTIVES", "design", "heuristic_orders", "layered_state"]

#: Up to this many components every order of the layers is tried.
MAX_ALL_ORDERS = 6
#: Objectives of :func:`design`.
OBJECTIVES = ("best", "time", "spec")
#: Largest number of repeated layer sets.
MAX_REPEATS = 1000


def heuristic_orders(n: int) -> list[tuple[int, ...]]:
    """The orders tried beyond :data:`MAX_ALL_ORDERS` components (indices, top first).

    Components are indexed in segregation order (0 sinks most). The set is: that order and
    its reverse; the "outside-in" order ``0, n-1, 1, n-2, ...`` and its reverse; and every
    order one swap of neighbours away from the first two. The first puts each component
    above those it sinks into, so segregation carries it down through the bed; the reverse
    starts from the segregated state; the interleaved ones put components that segregate
    strongly from each other next to each other. That is ``2 + 2 + 2 (n - 1)`` orders at most,
    linear in ``n`` instead of ``n!``.
    """
    base = list(range(n))
    out_in = [
        x
        for pair in itertools.zip_longest(base[: (n + 1) // 2], base[::-1][: n // 2])
        for x in pair
        if x is not None
    ]
    seeds = [tuple(base), tuple(base[::-1]), tuple(out_in), tuple(out_in[::-1])]
    found: list[tuple[int, ...]] = []
    for o in seeds:
        if o not in found:
            found.append(o)
    for o in (tuple(base), tuple(base[::-1])):
        for i in range(n - 1):
            s = list(o)
            s[i], s[i + 1] = s[i + 1], s[i]
            if tuple(s) not in found:
                found.append(tuple(s))
    return found


def layered_state(
    order: Sequence[int], volumes: Sequence[float] | np.ndarray, repeats: int, cells: int
) -> np.ndarray:
    """Initial state ``(N, cells)`` of layers from the top: ``repeats`` sets of the
    components in ``order``, component ``a`` in layers of ``volumes[a] / repeats`` cells
    each; a cell cut by a layer boundary holds the volume-weighted mix.

    ``volumes`` are in cells and add up to ``cells``.
    """
    n = len(volumes)
    owner = [a for _ in range(repeats) for a in order if volumes[a] > 0]
    widths = np.array([volumes[a] / repeats for a in owner], dtype=float)
    tops = np.concatenate([[0.0], np.cumsum(widths)])
    tops *= cells / tops[-1]  # exactly the bed despite the rounding of the sum
    seg = np.zeros((n, len(owner)))
    seg[owner, np.arange(len(owner))] = 1.0
    cum = np.concatenate([np.zeros((n, 1)), np.cumsum(seg * np.diff(tops), axis=1)], axis=1)
    edges = np.arange(cells + 1, dtype=float)
    at = np.stack([np.interp(edges, tops, cum[a]) for a in range(n)])
    S = np.clip(np.diff(at, axis=1), 0.0, None)
    return S / S.sum(axis=0)


def _volumes(base: Base) -> np.ndarray:
    """Each component's volume: in cells for a chain scene, in length for a physical one."""
    if _is_physical(base):
        v = np.zeros(base.n_components)
        if base.initial_layers is not None:
            idx = {n: a for a, n in enumerate(base.component_names)}
            for layer in base.initial_layers:
                v[idx[layer.component]] += layer.thickness
            return v
        return np.asarray(base.profile(), dtype=float).mean(axis=1) * base.height
    return np.asarray(base.initial_state, dtype=float).sum(axis=1)


def _orders(orders: str | Sequence[Sequence[str]], names: Sequence[str]) -> list[tuple[int, ...]]:
    n = len(names)
    if isinstance(orders, str):
        if orders == "all":
            if n > MAX_ALL_ORDERS:
                return heuristic_orders(n)
            return list(itertools.permutations(range(n)))
        if orders == "heuristic":
            return heuristic_orders(n)
        orders = [o.split(",") for o in orders.split(";")]
    out = []
    for o in orders:
        o = [x.strip() for x in o]
        if sorted(o) != sorted(names):
            raise MarkovmixError(
                f"orders: {','.join(o)} is not an order of the components; "
                f"give each of {', '.join(names)} once, e.g. "
                f"{','.join(names)}"
            )
        t = tuple(list(names).index(x) for x in o)
        if t not in out:
            out.append(t)
    if not out:
        raise MarkovmixError(
            f"orders is empty; give 'all', 'heuristic' or orders such as {','.join(names)}"
        )
    return out


def _repeats(repeats: int | Sequence[int]) -> list[int]:
    if isinstance(repeats, bool):  # not a count: rejected below, as a bool in a list is
        ks: list[int] = [repeats]
    elif isinstance(repeats, (int, np.integer)):
        ks = list(range(1, int(repeats) + 1))
    else:
        ks = list(repeats)
    for k in ks:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_REPEATS:
            raise MarkovmixError(
                f"repeats: {k!r} is not a whole number of layer sets in 1.."
                f"{MAX_REPEATS}; give e.g. 3 (for 1, 2, 3)"
            )
    if not ks:
        raise MarkovmixError("repeats is empty; give e.g. 3 (for 1, 2, 3)")
    return sorted(set(int(k) for k in ks))


def _loaded(base: Base, order: Sequence[int], k: int, volumes: np.ndarray) -> Base:
    """``base`` with its bed loaded in ``order`` and ``k`` repeats, validated."""
    names = base.component_names
    if _is_physical(base):
        layers = [
            {"component": names[a], "thickness": float(volumes[a]) / k}
            for _ in range(k)
            for a in order
            if volumes[a] > 0
        ]
        data = base.model_dump(exclude_unset=True)
        data.pop("initial_state", None)
        data["initial_layers"] = layers
        return type(base).model_validate(data)
    S = layered_state(order, volumes, k, base.cells)
    return base.replace(initial_state=S.tolist())


@dataclass(frozen=True)
class DesignResult:
    """The designs, best first.

    Attributes
    ----------
    designs : dicts with ``order`` (component names from the top), ``repeats``,
        ``objective`` (its value; None for an invalid design), ``optimum`` (transitions of
        the whole mixture's optimum), ``optimum_time`` (with a time), ``min_mixture``,
        ``status`` and the varied values; invalid designs last
    pareto : indices into ``designs`` of the Pareto front (best measure against optimum
        mixing time), by increasing time
    best_scene : the best design as a scene (a physical scene for a physical base)
    objective, measure : what was ranked, on which measure
    higher_is_better : whether ``objective`` is better when higher (lacey on "best" or
        "time")
    varied : the varied fields
    backend, notes : as for a sweep
    """

    designs: list[dict[str, Any]]
    pareto: list[int]
    best_scene: Any
    objective: str
    measure: str
    higher_is_better: bool
    varied: list[str]
    backend: Backend
    notes: tuple[str, ...] = ()
    scene_of: Callable[[int], Scene] | None = field(default=None, compare=False, repr=False)

    @property
    def best(self) -> dict[str, Any]:
        """The best design."""
        return self.designs[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``designs``, ``best_scene`` (a scene ``load_scene`` accepts),
        ``pareto``, ``objective``, ``measure``, ``backend``, ``notes``."""
        import json

        return {
            "designs": self.designs,
            "best_scene": None
            if self.best_scene is None
            else json.loads(self.best_scene.to_json()),
            "pareto": list(self.pareto),
            "objective": self.objective,
            "measure": self.measure,
            "higher_is_better": self.higher_is_better,
            "backend": self.backend,
            "notes": list(self.notes),
        }

    def summary(self, top: int = 5) -> str:
        """A few lines: the best designs, the Pareto front and the notes."""
        ok = [d for d in self.designs if d["status"] == "ok"]
        n = len(self.designs)
        lines = [
            f"{n} design{'' if n == 1 else 's'} ({n - len(ok)} invalid), "
            f"objective {self.objective} on {self.measure}"
        ]
        for i, d in enumerate(ok[:top]):
            lines.append(f"  {i + 1}. {self.describe(d)}")
        lines.append(
            "  Pareto front (best measure against mixing time): "
            + "; ".join(self.describe(self.designs[i], short=True) for i in self.pareto)
        )
        lines.extend(f"  note: {note}" for note in self.notes)
        return "\n".join(lines)

    def describe(self, d: dict[str, Any], short: bool = False) -> str:
        """One design in words."""
        when = (
            f"{d['optimum_time']:g}"
            if d.get("optimum_time") is not None
            else f"{d['optimum']} transitions"
        )
        s = f"{' / '.join(d['order'])} x{d['repeats']}"
        extra = "".join(f", {k} = {d[k]:g}" for k in self.varied)
        if short:
            return f"{s}{extra}: {d['min_mixture']:.4g} at {when}"
        return (
            f"{s}{extra}: objective {d['objective']:.6g}, optimum at {when}, "
            f"best {self.measure} {d['min_mixture']:.6g}"
        )


def design(
    scene: Any,
    *,
    orders: str | Sequence[Sequence[str]] = "all",
    repeats: int | Sequence[int] = 1,
    vary: Mapping[str, Any] | Sequence[Vary] | None = None,
    objective: str = "best",
    time: float | None = None,
    spec: Mapping[str, float] | None = None,
    measure: str = "sigma",
    particles: float | None = None,
    substeps: int | str = 1,
    executor: Executor | None = None,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> DesignResult:
    """Search loading orders, layer repeats and varied fields for the best mixture.

    Long by its options (each checked by a helper) and the fields of the
    :class:`DesignResult`; the search is the sweep's members, run by
    :func:`~markovmix.studies.sweep.run_members`.

    Parameters
    ----------
    scene : the scene whose component volumes are loaded (Scene, PhysicalScene, name,
        path or dict); its own initial arrangement is replaced by each design's
    orders : ``"all"`` (every permutation up to 6 components, :func:`heuristic_orders`
        beyond), ``"heuristic"``, ``"a,b,c;c,b,a"`` or a list of lists of component names
        (from the top)
    repeats : ``K`` (tries ``1..K``) or a list of repeat counts
    vary : more fields to vary, as in :func:`markovmix.studies.sweep.sweep` (a grid; a
        ``{field: values}`` mapping or a list of :class:`~markovmix.studies.sweep.Vary`)
    objective : ``"best"``, ``"time"`` (needs ``time``) or ``"spec"`` (needs ``spec``);
        see the module docstring
    time : with ``"time"``, when the measure is read (scene time units, or transitions)
    spec : thresholds by component
    measure, particles, substeps, executor, chunk, backend, progress : as in
        :func:`markovmix.studies.sweep.sweep`

    Raises
    ------
    MarkovmixError
        A bad option; never for one design (it is ranked last with its message).
    """
    base = load_base(scene)
    check_measure_options(measure, particles)
    names = list(base.component_names)
    spec = _check_objective(objective, time, spec, names)
    check_columns([], names)  # each design's row is a dict under the sweep's keys
    order_list = _orders(orders, names)
    ks = _repeats(repeats)
    vs, grid = _varied_grid(base, vary or {})
    if objective == "time":
        _check_time_in_run(base, time, [v.name for v in vs])
    n = len(order_list) * len(ks) * len(grid)
    if n > MAX_MEMBERS:
        raise MarkovmixError(
            f"the design search has {n} designs ({len(order_list)} orders x {len(ks)} "
            f"repeats x {len(grid)} varied points), more than {MAX_MEMBERS}; give fewer "
            "orders, repeats or values"
        )
    volumes = _volumes(base)
    points = [{"order": o, "repeats": k, **p} for o in order_list for k in ks for p in grid]
    loaded: dict[tuple[tuple[int, ...], int], Base] = {}

    def build(p: Mapping[str, Any]) -> Scene:
        key = (p["order"], p["repeats"])
        if key not in loaded:
            loaded[key] = _loaded(base, p["order"], p["repeats"], volumes)
        values = {k: v for k, v in p.items() if k not in ("order", "repeats")}
        b = loaded[key]
        if values:
            return vary_scene(b, values)
        return b.to_scene() if _is_physical(b) else b

    members: list[Member] = make_members(base, points, build=build, substeps=substeps)
    rows, used, notes = run_members(
        members,
        measure=measure,
        spec=spec,
        particles=particles,
        at_time=time if objective == "time" else None,
        what="designs",
        executor=executor,
        chunk=chunk,
        backend=backend,
        progress=progress,
    )
    hib = measure in HIGHER_IS_BETTER and objective != "spec"
    designs = [
        _design_row(mb, r, names, [v.name for v in vs], objective, time)
        for mb, r in zip(members, rows)
    ]
    designs.sort(key=lambda d: _rank(d, hib))
    pareto = _pareto(designs, measure in HIGHER_IS_BETTER)
    best_scene = None
    order_of = [d.pop("_member") for d in designs]
    if designs and designs[0]["status"] == "ok":
        p = points[order_of[0]]
        b = _loaded(base, p["order"], p["repeats"], volumes)
        values = {k: v for k, v in p.items() if k not in ("order", "repeats")}
        best_scene = _varied_base(b, values) if values else b

    def scene_of(i: int) -> Scene:
        return build(points[order_of[i]])

    return DesignResult(
        designs=designs,
        pareto=pareto,
        best_scene=best_scene,
        objective=objective,
        measure=measure,
        higher_is_better=hib,
        varied=[v.name for v in vs],
        backend=used,
        notes=notes + _thin_layer_notes(base, volumes, ks),
        scene_of=scene_of,
    )


def _check_objective(
    objective: str, time: float | None, spec: Mapping[str, float] | None, names: list[str]
) -> dict[str, float] | None:
    """Refuse an objective without what it needs (or a time without its objective); the
    checked spec."""
    if objective not in OBJECTIVES:
        raise MarkovmixError(f"objective is {objective!r}; use one of {', '.join(OBJECTIVES)}")
    if objective == "time" and (time is None or not (math.isfinite(time) and time >= 0)):
        raise MarkovmixError(f"objective 'time' needs a time >= 0 (CLI: --time T); got {time!r}")
    if objective != "time" and time is not None:
        raise MarkovmixError(
            "a time is only used with objective 'time'; drop it or give --objective time"
        )
    if objective == "spec" and spec is None:
        raise MarkovmixError("objective 'spec' needs a spec (CLI: --spec fine=0.05,...)")
    return None if spec is None else check_spec(spec, names, "spec")


def _thin_layer_notes(base: Base, volumes: np.ndarray, ks: Sequence[int]) -> tuple[str, ...]:
    """The note that some repeats make layers thinner than a cell of the scene's grid."""
    cell = base.height / base.cells if _is_physical(base) else 1.0
    present = volumes[volumes > 0]
    if present.size == 0:
        return ()
    thin = [k for k in ks if present.min() / k < cell * (1 - 1e-9)]
    if not thin:
        return ()
    width = present.min() / thin[0] / cell
    return (
        f"with {thin[0]} or more repeats the thinnest layer is {width:.3g} cells thick: "
        "a cell cut by a layer boundary holds the mix, so these designs start partly "
        "mixed by the grid itself and rank better than the loading would; give the "
        "scene more cells to compare them (docs/design.md, section 2)",
    )


#: Fields whose values change when a run ends.
_HORIZON = frozenset({"steps", "transition_duration", "duration", "dt", "cells"})


def _check_time_in_run(base: Base, time: float | None, varied: Sequence[str]) -> None:
    """Refuse a time after the end of the run where every design ends together (nothing
    that sets the horizon varies): every design would be ranked out, for one reason."""
    if time is None or any(resolve_field(base, n)[0] in _HORIZON for n in varied):
        return
    c = compile_scene(base.to_scene() if _is_physical(base) else base)
    dt = 1.0 if c.transition_duration is None else c.transition_duration
    if round(time / dt) > c.steps:
        unit = "transitions" if c.transition_duration is None else c.time_unit
        raise MarkovmixError(
            f"time {time:g} is after the end of the run ({c.steps * dt:g} {unit}, "
            f"{c.steps} transitions); give a time up to that (CLI: --time), or run longer "
            "(a larger steps or duration)"
        )


def _varied_grid(
    base: Base, vary: Mapping[str, Any] | Sequence[Vary]
) -> tuple[list[Any], list[dict[str, Any]]]:
    """The ``--vary`` ranges and their grid points (one empty point without any); the
    initial bed may not vary, since each design sets it."""
    vs = _as_vary(vary)
    check_fields(base, vs)
    for v in vs:
        head, _ = resolve_field(base, v.name)
        if head in ("initial_layers", "initial_state"):
            raise MarkovmixError(
                f"--vary {v.name}: the design sets the initial bed itself; "
                "vary other fields (dispersion, ...)"
            )
    if not vs:
        return vs, [{}]
    whole = {v.name for v in vs if resolve_field(base, v.name)[0] in WHOLE_FIELDS}
    grid = [
        {k: _whole(x) if k in whole else x for k, x in p.items()}
        for p in points_for(vs, None, None)
    ]
    return vs, grid


def _design_row(
    mb: Member,
    r: Mapping[str, Any],
    names: list[str],
    varied: list[str],
    objective: str,
    time: float | None,
) -> dict[str, Any]:
    """One design of the output (see the module docstring) from its member's sweep row."""
    ex = r.get("_extra", {})
    ok = r["status"] == "ok"
    value = None
    if ok:
        value = {
            "best": r["min_mixture"],
            "time": ex.get("at_time"),
            "spec": ex.get("compromise_ratio"),
        }[objective]
    d: dict[str, Any] = {
        "order": [names[a] for a in mb.values["order"]],
        "repeats": mb.values["repeats"],
        **{name: mb.values[name] for name in varied},
        "objective": value,
        "optimum": r.get("optimum_mixture"),
        "optimum_time": r.get("optimum_time_mixture"),
        "min_mixture": r.get("min_mixture"),
    }
    if r.get("compromise") is not None:
        d["compromise"] = r["compromise"]
    d["still_improving"] = ex.get("at_end") if ok else None
    d["status"] = (
        r["status"]
        if (not ok or value is not None)
        else f"the run ends before time {time:g}; run longer (a larger steps or duration)"
    )
    d["_member"] = mb.index
    return d


def _rank(d: dict[str, Any], higher_is_better: bool) -> tuple[Any, ...]:
    """Sort key: valid designs first, by objective, then by the earlier optimum."""
    if d["status"] != "ok":
        return (1, 0.0, 0.0, d["_member"])
    t = d["optimum_time"] if d["optimum_time"] is not None else d["optimum"]
    return (0, -d["objective"] if higher_is_better else d["objective"], t, d["_member"])


def _varied_base(b: Base, values: Mapping[str, Any]) -> Base:
    """``b`` with ``values`` set, kept physical when it is (for the best scene's file)."""
    if not _is_physical(b):
        return vary_scene(b, values)
    data = b.model_dump(exclude_unset=True)
    for name, x in values.items():
        head, idx = resolve_field(b, name)
        if idx:
            matrix = [list(map(float, row)) for row in data[head]]
            matrix[idx[0]][idx[1]] = float(x)
            data[head] = matrix
        else:
            data[head] = x
    if "height" in values and data.get("initial_layers"):
        total = math.fsum(float(x["thickness"]) for x in data["initial_layers"])
        data["initial_layers"] = [
            {**x, "thickness": float(x["thickness"]) * data["height"] / total}
            for x in data["initial_layers"]
        ]
    return type(b).model_validate(data)


def _pareto(designs: Sequence[dict[str, Any]], higher_is_better: bool) -> list[int]:
    """Indices of the designs that no other beats on both best measure and mixing time."""
    pts = []
    for i, d in enumerate(designs):
        if d["status"] != "ok" or d["min_mixture"] is None:
            continue
        t = d["optimum_time"] if d["optimum_time"] is not None else d["optimum"]
        pts.append((float(t), -d["min_mixture"] if higher_is_better else d["min_mixture"], i))
    pts.sort()
    front, best = [], math.inf
    for _t, v, i in pts:
        if v < best:
            front.append(i)
            best = v
    return front
