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

With ``inversions=K`` every design also gets the best schedule of at most ``K``
inversions of the bed (turning it over), found by :mod:`markovmix.studies.inversions`:
exactly for ``K = 1``, greedily beyond (its guarantee is stated there).

It reports the designs best first, the Pareto front of best measure against optimum mixing
time (the designs no other design beats on both), and the best design as a scene (with its
schedule, where it inverts).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend, check_count
from markovmix.errors import MarkovmixError, shorten
from markovmix.measures.observables import HIGHER_IS_BETTER, format_time, format_value
from markovmix.measures.quality import check_spec
from markovmix.results.base import ResultBase
from markovmix.scene.compile import compile_scene
from markovmix.scene.fields import (
    WHOLE_FIELDS,
    AnyScene,
    resolve_field,
    varied,
    whole,
)
from markovmix.scene.physical import Layer, PhysicalScene
from markovmix.scene.spec import Scene
from markovmix.studies.inversions import MAX_INVERSIONS, Searched, search_inversions
from markovmix.studies.members import PointGroup, build_members, load_base, member_message
from markovmix.studies.points import MAX_MEMBERS, Vary, check_fields, check_vary, points_for
from markovmix.studies.runner import DEFAULT_CHUNK, Outcome, Reading, run_members
from markovmix.studies.sweep import check_study_options
from markovmix.studies.table import check_columns

__all__ = [
    "DesignResult",
    "DesignScenes",
    "OBJECTIVES",
    "check_orders",
    "check_inversions",
    "check_repeats",
    "design",
    "heuristic_orders",
    "layered_state",
]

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


def _volumes(base: AnyScene) -> np.ndarray:
    """Each component's volume: in cells for a chain scene, in length for a physical one."""
    n = base.n_components
    if isinstance(base, PhysicalScene):
        layers = base.initial_layers
        if layers is not None and all(isinstance(x, Layer) for x in layers):
            v = np.zeros(n)
            idx = {nm: a for a, nm in enumerate(base.component_names)}
            for layer in layers:
                assert isinstance(layer, Layer)
                v[idx[layer.component]] += layer.thickness
            return v
        # a column's volume on average (a grid loaded column by column)
        return (
            np.asarray(base.profile(), dtype=float).reshape(n, base.cells, -1).mean(axis=(1, 2))
            * base.height
        )
    S = np.asarray(base.initial_state, dtype=float)
    return S.reshape(n, base.cells, -1).mean(axis=2).sum(axis=1)


def check_orders(orders: Any, names: Sequence[str]) -> list[tuple[int, ...]]:
    """The layer orders to try, as component indices from the top: ``"all"`` (every
    permutation up to :data:`MAX_ALL_ORDERS` components, :func:`heuristic_orders` beyond),
    ``"heuristic"``, or a list of orders, each a list of every component name once.

    Raises
    ------
    MarkovmixError
        Other text, an order that is not one of the components, or no order.
    """
    n = len(names)
    if isinstance(orders, str):
        if orders == "all":
            if n > MAX_ALL_ORDERS:
                return heuristic_orders(n)
            return list(itertools.permutations(range(n)))
        if orders == "heuristic":
            return heuristic_orders(n)
        raise MarkovmixError(
            f"orders is {shorten(repr(orders), 60)}; give 'all', 'heuristic' or a list of "
            f"orders such as [{list(names)}] (text such as 'a,b;b,a' is for the command "
            "line's --orders)"
        )
    if not isinstance(orders, Sequence):
        raise MarkovmixError(
            f"orders is {shorten(repr(orders), 60)}; give 'all', 'heuristic' or a list of "
            f"orders such as [{list(names)}]"
        )
    out: list[tuple[int, ...]] = []
    for o in orders:
        given = [o] if isinstance(o, str) else list(o) if isinstance(o, Sequence) else [o]
        if not all(isinstance(x, str) for x in given) or sorted(given) != sorted(names):
            raise MarkovmixError(
                f"orders: {shorten(repr(o), 80)} is not an order of the components; "
                f"give each of {', '.join(names)} once, e.g. {list(names)}"
            )
        t = tuple(list(names).index(x) for x in given)
        if t not in out:
            out.append(t)
    if not out:
        raise MarkovmixError(
            f"orders is empty; give 'all', 'heuristic' or orders such as [{list(names)}]"
        )
    return out


def check_repeats(repeats: Any) -> list[int]:
    """The repeat counts to try: ``K`` (for ``1..K``) or a list of counts, each a whole
    number in ``1..MAX_REPEATS``; sorted, each once.

    Raises
    ------
    MarkovmixError
        Anything else (a bool, a fraction, an empty list).
    """
    ks: list[Any]
    if isinstance(repeats, (int, np.integer)) and not isinstance(repeats, bool):
        # K means 1..K; a K out of range is refused below as it is (not built as a list)
        ks = list(range(1, int(repeats) + 1)) if 1 <= repeats <= MAX_REPEATS else [repeats]
    elif isinstance(repeats, Sequence) and not isinstance(repeats, str):
        ks = list(repeats)
    else:  # not a count (True, 2.5, text): refused below, as such an entry of a list is
        ks = [repeats]
    for k in ks:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_REPEATS:
            raise MarkovmixError(
                f"repeats: {shorten(repr(k), 60)} is not a whole number of layer sets in "
                f"1..{MAX_REPEATS}; give e.g. 3 (for 1, 2, 3) or [1, 2, 4]"
            )
    if not ks:
        raise MarkovmixError("repeats is empty; give e.g. 3 (for 1, 2, 3)")
    return sorted({int(k) for k in ks})


def _loaded(base: AnyScene, order: Sequence[int], k: int, volumes: np.ndarray) -> AnyScene:
    """``base`` with its bed loaded in ``order`` and ``k`` repeats, validated."""
    names = base.component_names
    if isinstance(base, PhysicalScene):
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


def inversion_stages(times: Sequence[int], steps: int) -> list[dict[str, Any]]:
    """The schedule of ``steps`` transitions that turns the bed over after each of
    ``times`` (increasing): ``[{"steps": t1}, {"invert": true}, {"steps": t2 - t1}, ...]``;
    a stage of no transitions is kept, so that the schedule marches as the search did."""
    stages: list[dict[str, Any]] = []
    k = 0
    for t in times:
        stages += [{"steps": int(t) - k}, {"invert": True}]
        k = int(t)
    return [*stages, {"steps": steps - k}]


def inverted_at(scene: AnyScene, times: Sequence[int]) -> AnyScene:
    """``scene`` (without a schedule) with the schedule that inverts after each of
    ``times``: for a physical scene, stages of ``duration`` whole multiples of the time
    step the scene runs at, which is given as its ``dt`` (so the same transitions run)."""
    data = scene.model_dump(exclude_unset=True)
    if isinstance(scene, PhysicalScene):
        chain = scene.to_scene()
        dt = chain.transition_duration
        assert dt is not None
        data.pop("duration", None)
        data.pop("safety", None)
        data["dt"] = dt
        data["schedule"] = [
            {"duration": st["steps"] * dt} if "steps" in st else st
            for st in inversion_stages(times, chain.steps)
        ]
        return type(scene).model_validate(data)
    assert isinstance(scene, Scene)
    data.pop("steps", None)
    data["schedule"] = inversion_stages(times, scene.steps)
    return type(scene).model_validate(data)


@dataclass(frozen=True)
class DesignScenes:
    """The scenes of a design search, rebuilt on demand from what defines them (plain
    data, so a :class:`DesignResult` pickles).

    Design ``i`` (in member order) is loading ``i // len(grid)`` (its order and repeats)
    with the varied values ``grid[i % len(grid)]``.

    Attributes
    ----------
    base : the scene whose volumes are loaded
    volumes : each component's volume (:func:`_volumes`)
    loadings : ``(order, repeats)`` of each loading, the order as component indices
    grid : the varied points (``({},)`` without varied fields)
    inversions : the inversions of each design's schedule, by design number (from an
        inversion search; a design not in it runs without a schedule)
    """

    base: AnyScene
    volumes: np.ndarray
    loadings: tuple[tuple[tuple[int, ...], int], ...]
    grid: tuple[dict[str, Any], ...]
    inversions: Mapping[int, tuple[int, ...]] = field(default_factory=dict)

    def loaded(self, j: int) -> AnyScene:
        """Loading ``j``: the base with its bed in that order and repeats."""
        order, k = self.loadings[j]
        return _loaded(self.base, order, k, self.volumes)

    def parts(self, i: int) -> tuple[tuple[int, ...], int, dict[str, Any]]:
        """Design ``i``'s order, repeats and varied values."""
        j, g = divmod(i, len(self.grid))
        return (*self.loadings[j], self.grid[g])

    def scene(self, i: int) -> Scene:
        """Design ``i`` as the chain scene that runs (with its schedule)."""
        b = self.kept(i)
        return b.to_scene() if isinstance(b, PhysicalScene) else b

    def kept(self, i: int) -> AnyScene:
        """Design ``i`` as a scene of the base's kind (physical for a physical base), with
        the schedule of its inversions where it has any."""
        b = self.loaded(i // len(self.grid))
        values = self.grid[i % len(self.grid)]
        out = varied(b, values) if values else b
        times = self.inversions.get(i, ())
        return inverted_at(out, times) if times else out

    def groups(self) -> list[PointGroup]:
        """The members of every loading, each loading's scene validated once (a loading
        the scene refuses gives each of its members that message)."""
        out = []
        for j in range(len(self.loadings)):
            start = j * len(self.grid)
            try:
                out.append(PointGroup(self.loaded(j), start, self.grid))
            except (ValidationError, MarkovmixError, ValueError) as exc:
                out.append(PointGroup(None, start, self.grid, error=member_message(exc)))
        return out


@dataclass(frozen=True, repr=False)
class DesignResult(ResultBase):
    """The designs, best first (the shape of every result: :mod:`markovmix.results.base`;
    a design search has no time axis of its own and no states).

    Attributes
    ----------
    designs : dicts with ``order`` (component names from the top), ``repeats``,
        ``objective`` (its value; None for an invalid design), ``optimum`` (transitions of
        the whole mixture's optimum), ``optimum_time`` (with a time), ``min_mixture``,
        ``status`` and the varied values; with a spec ``compromise`` and ``spec_windows``
        (transitions) and ``compromise_time`` and ``spec_windows_time`` (with a time, else
        None); invalid designs last. With an inversion search also ``inversions`` (the
        transitions after which the bed is turned over, empty for none) and
        ``objective_without_inversion`` (the same design's objective without them; None
        where that run has none)
    pareto : indices into ``designs`` of the Pareto front (best measure against optimum
        mixing time), by increasing time
    best_scene : the best design as a scene (a physical scene for a physical base)
    objective, measure : what was ranked, on which measure
    higher_is_better : whether ``objective`` is better when higher (lacey on "best" or
        "time")
    varied : the varied fields
    backend, notes : as for a sweep
    scene_name, components : the scene whose bed was loaded, and its component names
    status, message : ``"ok"``, or ``"failed"`` when no design ran, and why
    time_unit : the unit of every ``*_time`` value, or None where the designs have no time
    scenes, ranked : how each design's scene is rebuilt (:class:`DesignScenes`), and the
        design number of each entry of ``designs`` (for :meth:`scene_of`)
    """

    kind = "design"

    designs: list[dict[str, Any]]
    pareto: list[int]
    best_scene: Any
    objective: str
    measure: str
    higher_is_better: bool
    varied: list[str]
    backend: Backend
    notes: tuple[str, ...] = ()
    scene_name: str = "scene"
    components: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    time_unit: str | None = None
    scenes: DesignScenes | None = field(default=None, compare=False)
    ranked: tuple[int, ...] = field(default=(), compare=False)
    time = None  # a study has no time axis of its own
    states = None
    final_state = None

    @property
    def best(self) -> dict[str, Any]:
        """The best design."""
        return self.designs[0]

    def scene_of(self, i: int) -> Scene:
        """The chain scene of ``designs[i]`` (what ran for it)."""
        if self.scenes is None:
            raise MarkovmixError("this result keeps no scenes; run the design search again")
        return self.scenes.scene(self.ranked[i])

    def _own_dict(self) -> dict[str, Any]:
        """``designs``, ``best_scene`` (a scene ``load_scene`` accepts), ``pareto``,
        ``objective``, ``measure``, ``higher_is_better``, ``backend``."""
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
            **({} if self.time_unit is None else {"time_unit": self.time_unit}),
        }

    def summary(self, top: int = 5) -> str:
        """A few lines: the ``top`` best designs, the Pareto front and the notes."""
        return self._summarize(self._lines(top))

    def _header(self) -> str:
        n = len(self.designs)
        bad = sum(d["status"] != "ok" for d in self.designs)
        return (
            f"scene {self.scene_name}: {n} design{'' if n == 1 else 's'} ({bad} invalid), "
            f"objective {self.objective} on {self.measure}"
        )

    def _lines(self, top: int = 5) -> list[str]:
        ok = [d for d in self.designs if d["status"] == "ok"]
        lines = [f"  {i + 1}. {self.describe(d)}" for i, d in enumerate(ok[:top])]
        lines.append(
            "  Pareto front (best measure against mixing time): "
            + "; ".join(self.describe(self.designs[i], short=True) for i in self.pareto)
        )
        return lines

    def describe(self, d: dict[str, Any], short: bool = False) -> str:
        """One design in words."""
        when = (
            format_time(d["optimum_time"], self.time_unit)
            if d.get("optimum_time") is not None
            else f"{d['optimum']} transitions"
        )
        s = f"{' / '.join(d['order'])} x{d['repeats']}"
        if "inversions" in d:
            inv = d["inversions"]
            s += f", inverted after {', '.join(map(str, inv))}" if inv else ", no inversion"
        extra = "".join(f", {k} = {d[k]:g}" for k in self.varied)
        if short:
            return f"{s}{extra}: {format_value(d['min_mixture'], 4)} at {when}"
        text = (
            f"{s}{extra}: objective {format_value(d['objective'])}, optimum at {when}, "
            f"best {self.measure} {format_value(d['min_mixture'])}"
        )
        if d.get("compromise") is not None:
            t = d.get("compromise_time")
            text += ", compromise at " + (
                format_time(t, self.time_unit)
                if t is not None
                else f"{d['compromise']} transitions"
            )
        return text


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
    inversions: int | None = None,
) -> DesignResult:
    """Search loading orders, layer repeats and varied fields for the best mixture, and with
    ``inversions`` when to turn the bed over.

    Long by the documentation and the checks of its options; the search is the members of
    :meth:`DesignScenes.groups`, run by :func:`~markovmix.studies.runner.run_members`, and
    ranked by :func:`_result`.

    Parameters
    ----------
    scene : the scene whose component volumes are loaded (Scene, PhysicalScene, name,
        path or dict); its own initial arrangement is replaced by each design's
    orders : ``"all"`` (every permutation up to 6 components, :func:`heuristic_orders`
        beyond), ``"heuristic"``, or a list of orders, each a list of component names
        from the top (:func:`check_orders`)
    repeats : ``K`` (tries ``1..K``) or a list of repeat counts
    vary : more fields to vary, as in :func:`markovmix.studies.sweep.sweep` (a grid; a
        ``{field: values}`` mapping or a list of :class:`~markovmix.studies.points.Vary`)
    objective : ``"best"``, ``"time"`` (needs ``time``) or ``"spec"`` (needs ``spec``);
        see the module docstring
    time : with ``"time"``, when the measure is read (scene time units, or transitions)
    spec : thresholds by component
    measure, particles, substeps, executor, chunk, backend, progress : as in
        :func:`markovmix.studies.sweep.sweep`
    inversions : ``K``: every design also gets its best schedule of at most ``K``
        inversions of the bed, turned over after the transitions of its row's
        ``inversions`` (:mod:`markovmix.studies.inversions`): the exact best for ``K = 1``
        (every transition of the horizon tried, and none); for ``K > 1`` one inversion
        added at a time, each at its exact best time after the earlier ones, kept only
        where it improves the objective, so never worse than the best with fewer. The
        objective is the one above, over the whole schedule. ``best_scene`` then carries the
        schedule, and ``simulate(best_scene, backend=result.backend)`` gives the reported
        numbers exactly. ``0``: the designs without inversion, with ``inversions`` empty.
        The search runs here (``executor`` and ``chunk`` are not used) and needs a closed
        chain scene without a schedule of its own.

    Raises
    ------
    MarkovmixError
        A bad option; never for one design (it is ranked last with its message).
    """
    base = load_base(scene)
    check_study_options(measure, particles, executor, chunk, backend, progress, substeps)
    names = list(base.component_names)
    spec = _check_objective(objective, time, spec, names)
    check_columns([], names)  # each design's row is a dict under the sweep's keys
    order_list = check_orders(orders, names)
    ks = check_repeats(repeats)
    K = None if inversions is None else check_inversions(inversions, base)
    vs, grid = _varied_grid(base, {} if vary is None else vary)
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
    scenes = DesignScenes(base, volumes, tuple((o, k) for o in order_list for k in ks), tuple(grid))
    members = build_members(scenes.groups(), substeps=substeps)
    if K:
        hib = measure in HIGHER_IS_BETTER and objective != "spec"

        def score(r: Mapping[str, Any], ex: Mapping[str, Any]) -> float | None:
            v = _objective_value(objective, r, ex)
            return None if v is None else (-v if hib else v)

        found = search_inversions(
            members,
            inversions=K,
            reading=Reading(
                tuple(names),
                "numpy",
                measure,
                spec,
                particles,
                time if objective == "time" else None,
            ),  # fmt: skip
            score=score,
            backend=backend,
            progress=progress,
        )
        scenes = replace(scenes, inversions=found.inversions)
        return _result(scenes, found.outcome, [v.name for v in vs], objective, time, measure, ks,
                       found)  # fmt: skip
    out = run_members(
        members,
        measure=measure,
        spec=spec,
        particles=particles,
        executor=executor,
        chunk=chunk,
        backend=backend,
        progress=progress,
        at_time=time if objective == "time" else None,
        extras=True,
        what="designs",
    )
    # inversions 0: every design is its own design without inversion
    searched = None
    if K is not None:
        plain = {
            i: (r, out.extras.get(i, {})) for i, r in enumerate(out.rows) if r["status"] == "ok"
        }
        searched = Searched(out, {}, plain)
    return _result(scenes, out, [v.name for v in vs], objective, time, measure, ks, searched)


def check_inversions(inversions: Any, base: AnyScene) -> int:
    """The number of inversions a design search may add: a whole number in
    ``0 .. MAX_INVERSIONS``, for a closed chain scene without a schedule.

    Raises
    ------
    MarkovmixError
        Another value, or a scene that has a schedule, columns or a flow.
    """
    K = check_count(inversions, "inversions", 0, MAX_INVERSIONS)
    if base.schedule is not None:
        raise MarkovmixError(
            "inversions: the scene has a schedule of its own, and the search makes the "
            "schedule (its horizon split at the inversions); drop the scene's schedule (give "
            "steps) or drop inversions (CLI: --inversions)"
        )
    if base.columns > 1 or base.flow is not None:
        what = "a flow" if base.flow is not None else f"{base.columns} columns"
        raise MarkovmixError(
            f"inversions: the scene has {what}; the inversion search is for a closed "
            "vessel of one column (a continuous mixer is not turned over); drop inversions "
            "(CLI: --inversions)"
        )
    return K


def _objective_value(objective: str, r: Mapping[str, Any], ex: Mapping[str, Any]) -> Any:
    """The objective of a design from its sweep row and extras (None: it has none)."""
    return {
        "best": r.get("min_mixture"),
        "time": ex.get("at_time"),
        "spec": ex.get("compromise_ratio"),
    }[objective]


def _result(
    scenes: DesignScenes,
    out: Outcome,
    varied_names: list[str],
    objective: str,
    time: float | None,
    measure: str,
    ks: Sequence[int],
    searched: Searched | None = None,
) -> DesignResult:
    """The designs ranked, their Pareto front and the best scene, as a :class:`DesignResult`;
    ``searched``: the inversions of an inversion search (each row then says them)."""
    base = scenes.base
    names = list(base.component_names)
    hib = measure in HIGHER_IS_BETTER and objective != "spec"
    designs = [
        _design_row(
            scenes.parts(i), i, r, out.extras.get(i, {}), names, varied_names, objective, time
        )
        for i, r in enumerate(out.rows)
    ]
    if searched is not None:
        for d in designs:
            i = d["_member"]
            d["inversions"] = list(searched.inversions.get(i, ()))
            none = searched.uninverted.get(i)
            d["objective_without_inversion"] = (
                None if none is None else _objective_value(objective, *none)
            )
    designs.sort(key=lambda d: _rank(d, hib))
    pareto = _pareto(designs, measure in HIGHER_IS_BETTER)
    ranked = tuple(d.pop("_member") for d in designs)
    ok = bool(designs) and designs[0]["status"] == "ok"
    first = next((d["status"] for d in designs if d["status"] != "ok"), "")
    return DesignResult(
        designs=designs,
        pareto=pareto,
        best_scene=scenes.kept(ranked[0]) if ok else None,
        objective=objective,
        measure=measure,
        higher_is_better=hib,
        varied=varied_names,
        backend=out.backend,
        notes=out.notes + _thin_layer_notes(base, scenes.volumes, ks),
        scene_name=base.name or "scene",
        components=tuple(names),
        status="ok" if ok else "failed",
        message="" if ok else f"no design gave a valid run; the first says: {first}",
        time_unit=base.time_unit if any(d["optimum_time"] is not None for d in designs) else None,
        scenes=scenes,
        ranked=ranked,
    )


def _check_objective(
    objective: str, time: float | None, spec: Mapping[str, float] | None, names: list[str]
) -> dict[str, float] | None:
    """Refuse an objective without what it needs (or a time without its objective); the
    checked spec."""
    if objective not in OBJECTIVES:
        raise MarkovmixError(f"objective is {objective!r}; use one of {', '.join(OBJECTIVES)}")
    if objective == "time" and not (
        isinstance(time, (int, float, np.integer, np.floating))
        and not isinstance(time, bool)
        and math.isfinite(time)
        and time >= 0
    ):
        raise MarkovmixError(f"objective 'time' needs a time >= 0 (CLI: --time T); got {time!r}")
    if objective != "time" and time is not None:
        raise MarkovmixError(
            "a time is only used with objective 'time'; drop it or give --objective time"
        )
    if objective == "spec" and spec is None:
        raise MarkovmixError("objective 'spec' needs a spec (CLI: --spec fine=0.05,...)")
    return None if spec is None else check_spec(spec, names, "spec")


def _thin_layer_notes(base: AnyScene, volumes: np.ndarray, ks: Sequence[int]) -> tuple[str, ...]:
    """The note that some repeats make layers thinner than a cell of the scene's grid."""
    cell = base.height / base.cells if isinstance(base, PhysicalScene) else 1.0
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


def _check_time_in_run(base: AnyScene, time: float | None, varied: Sequence[str]) -> None:
    """Refuse a time after the end of the run where every design ends together (nothing
    that sets the horizon varies): every design would be ranked out, for one reason."""
    if time is None or any(resolve_field(base, n)[0] in _HORIZON for n in varied):
        return
    c = compile_scene(base.to_scene() if isinstance(base, PhysicalScene) else base)
    dt = 1.0 if c.transition_duration is None else c.transition_duration
    if round(time / dt) > c.steps:
        unit = "transitions" if c.transition_duration is None else c.time_unit
        raise MarkovmixError(
            f"time {time:g} is after the end of the run ({c.steps * dt:g} {unit}, "
            f"{c.steps} transitions); give a time up to that (CLI: --time), or run longer "
            "(a larger steps or duration)"
        )


def _varied_grid(base: AnyScene, vary: Any) -> tuple[list[Vary], list[dict[str, Any]]]:
    """The varied fields and their grid points (one empty point without any); the
    initial bed may not vary, since each design sets it."""
    vs = check_vary(vary)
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
    wholes = {v.name for v in vs if resolve_field(base, v.name)[0] in WHOLE_FIELDS}
    grid = [
        {k: whole(x) if k in wholes else x for k, x in p.items()}
        for p in points_for(vs, None, None)
    ]
    return vs, grid


def _design_row(
    parts: tuple[tuple[int, ...], int, dict[str, Any]],
    member: int,
    r: Mapping[str, Any],
    ex: Mapping[str, Any],
    names: list[str],
    varied_names: list[str],
    objective: str,
    time: float | None,
) -> dict[str, Any]:
    """One design of the output (see the module docstring) from its member's sweep row
    and extras; ``parts`` are its order, repeats and varied values."""
    order, k, values = parts
    ok = r["status"] == "ok"
    value = _objective_value(objective, r, ex) if ok else None
    d: dict[str, Any] = {
        "order": [names[a] for a in order],
        "repeats": k,
        **{name: values[name] for name in varied_names},
        "objective": value,
        "optimum": r.get("optimum_mixture"),
        "optimum_time": r.get("optimum_time_mixture"),
        "min_mixture": r.get("min_mixture"),
    }
    if r.get("compromise") is not None:
        # every count of transitions with its time beside it (durations differ between
        # designs of a physical scene whose cells or D vary)
        d["compromise"] = r["compromise"]
        d["compromise_time"] = r.get("compromise_time")
        d["spec_windows"] = r.get("spec_windows")
        d["spec_windows_time"] = r.get("spec_windows_time")
    d["still_improving"] = ex.get("at_end") if ok else None
    d["status"] = (
        r["status"]
        if (not ok or value is not None)
        else f"the run ends before time {time:g}; run longer (a larger steps or duration)"
    )
    d["_member"] = member
    return d


def _rank(d: dict[str, Any], higher_is_better: bool) -> tuple[Any, ...]:
    """Sort key: valid designs first, by objective, then by the earlier optimum."""
    if d["status"] != "ok":
        return (1, 0.0, 0.0, d["_member"])
    t = d["optimum_time"] if d["optimum_time"] is not None else d["optimum"]
    return (0, -d["objective"] if higher_is_better else d["objective"], t, d["_member"])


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
