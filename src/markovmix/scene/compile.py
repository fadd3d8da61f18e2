"""From a validated :class:`~markovmix.scene.spec.Scene` to the plain arrays the kernel uses."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from markovmix.arguments import check_seed
from markovmix.engine.kernel import validity_bound
from markovmix.errors import DataError, MarkovmixError
from markovmix.io.files import read_regular_file
from markovmix.scene.frozen import PerObject
from markovmix.scene.grid import FEED_SUM_TOL, Flow
from markovmix.scene.schedule import RunStage
from markovmix.scene.spec import Scene

#: Largest feed file read.
MAX_FEED_BYTES = 50_000_000


@dataclass(frozen=True)
class CompiledFlow:
    """A scene's flow as arrays: the throughput ``f`` and the feed.

    ``feed`` (N,) is the composition; with ``sd`` (N,) each transition's feed fluctuates
    (:meth:`rows`); ``series`` (K, N) with ``starts`` (K,) is a feed file's composition
    from transition ``starts[i]`` on.
    """

    throughput: float
    feed: np.ndarray | None
    sd: np.ndarray | None
    seed: int
    series: np.ndarray | None = None
    starts: np.ndarray | None = None
    profile: np.ndarray | None = None  # (m,) relative throughput by level, mean 1

    def rows(self, steps: int, start: int = 0) -> np.ndarray:
        """The feed of transitions ``start + 1 .. start + steps``, (K, N): row ``k`` is
        transition ``start + k + 1``'s; one row where it never changes.

        Fluctuations: for each transition and each component ``a`` with an sd, a draw
        ``x_a ~ N(feed_a, sd_a^2)`` (independent; seeded by the flow's ``seed``); a draw
        below 0 is 0; the last component takes the rest, ``1 - sum_a x_a``, and where the
        draws add up to more than 1 they are scaled to sum to 1 and the last gets 0.
        """
        steps = max(int(steps), 1)
        if self.series is not None:
            assert self.starts is not None
            k = np.arange(start + 1, start + steps + 1)
            return self.series[np.searchsorted(self.starts, k, side="right") - 1]
        assert self.feed is not None
        if self.sd is None or not np.any(self.sd > 0):
            return self.feed[None].copy()
        n = self.feed.size
        rng = check_seed(self.seed)
        x = np.broadcast_to(self.feed, (steps, n)).copy()
        noisy = np.flatnonzero(self.sd > 0)
        # the draws of the whole run from its seed, so that a stage that starts at
        # transition `start` continues the same fluctuations instead of repeating them
        z = rng.standard_normal((start + steps, noisy.size))[start:]
        x[:, noisy] += self.sd[noisy] * z
        head = np.clip(x[:, :-1], 0.0, None)
        total = head.sum(axis=1, keepdims=True)
        over = total[:, 0] > 1.0
        head[over] /= total[over]
        out = np.empty((steps, n))
        out[:, :-1] = head
        out[:, -1] = np.clip(1.0 - head.sum(axis=1), 0.0, None)
        return out


@dataclass(frozen=True)
class CompiledStage:
    """A stage of a schedule as arrays: an inversion, or ``steps`` transitions with the
    stage's ``nu``, ``d``, validity ``bound``, ``lateral`` and ``flow`` (the scene's where the
    stage keeps them). ``start`` is the transition at which it begins."""

    kind: str  # "run" or "invert"
    start: int
    steps: int = 0
    nu: np.ndarray | None = None
    d: float = 0.0
    bound: float = 0.0
    lateral: float = 0.0
    flow: CompiledFlow | None = None
    overrides: tuple[tuple[str, Any], ...] = ()

    def describe(self) -> dict[str, Any]:
        """``{kind, start, end}`` with the stage's changes, as ``Result.stages`` lists it."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "start": self.start,
            "end": self.start + self.steps,
        }
        out.update(dict(self.overrides))
        return out


@dataclass(frozen=True)
class Compiled:
    """A scene as arrays. ``state`` is normalised so that every cell sums to 1: (N, m) for a
    chain, (w, N, m) for a grid of ``w`` columns (column 0 at the feed end).

    ``cell_sum_deviation`` is the largest ``|sum_a S[a, j] - 1|`` of the scene's
    initial state before normalising (0.0 when it was exact to rounding).
    """

    name: str
    names: tuple[str, ...]
    nu: np.ndarray  # (N, N)
    d: float
    state: np.ndarray  # (N, m) or (w, N, m)
    steps: int
    bound: float  # validity_bound(nu, d); <= 1 means no run-time check is needed
    cell_sum_deviation: float
    transition_duration: float | None
    time_unit: str
    height: float | None = None  # bed height, when the scene gives it (physical scenes)
    length_unit: str | None = None
    rule: str = "proportional"  # the exchange rule (markovmix.engine.kernel.RULES)
    columns: int = 1
    lateral: float = 0.0  # d_h
    flow: CompiledFlow | None = None
    length: float | None = None  # the columns' axial length, when the scene gives it
    schedule: tuple[CompiledStage, ...] | None = None

    @property
    def grid(self) -> bool:
        """Whether the scene runs the grid's operators (columns or a flow)."""
        return self.columns > 1 or self.flow is not None

    @property
    def cells(self) -> int:
        """The levels ``m`` of every column."""
        return int(self.state.shape[-1])

    @property
    def grid_state(self) -> np.ndarray:
        """The initial state as (w, N, m), a chain's with one column."""
        return self.state if self.state.ndim == 3 else self.state[None]

    @cached_property
    def means(self) -> np.ndarray:
        """Each component's mean fraction over every cell of the initial state, (N,)
        (read-only: shared by every run of the scene)."""
        S = self.grid_state
        p = S.sum(axis=(0, 2)) / (S.shape[0] * S.shape[2])
        p.flags.writeable = False
        return p


def compile_scene(scene: Scene) -> Compiled:
    """Arrays for ``scene``; the initial state's cells are rescaled to sum to exactly 1.

    A scene is immutable, so its arrays are made once and kept while the scene lives
    (read-only, since every caller shares them): a loop of small runs of one scene would
    otherwise spend more on remaking them than on its transitions. A scene that reads a
    feed file is compiled afresh every time, so that a file changed between runs is read.

    Raises
    ------
    DataError
        The scene's feed file cannot be read or does not fit the scene.
    """
    keep = scene.flow is None or scene.flow.feed_file is None
    return _COMPILED(scene, keep)


def _read_only(c: Compiled) -> None:
    """Make the arrays of a shared :class:`Compiled` read-only, so that no caller can change
    another's scene by writing into them."""
    flows = [c.flow] + [st.flow for st in c.schedule or ()]
    arrays = [c.nu, c.state] + [st.nu for st in c.schedule or ()]
    for fl in flows:
        if fl is not None:
            arrays += [fl.feed, fl.sd, fl.series, fl.starts, fl.profile]
    for a in arrays:
        if a is not None:
            a.flags.writeable = False


def _compile(scene: Scene) -> Compiled:
    """:func:`compile_scene` without the cache."""
    nu = np.array(scene.segregation_rates, dtype=float)
    S = np.array(scene.initial_state, dtype=float)
    if S.ndim == 3:  # N x m x w: to the engine's (w, N, m)
        S = np.ascontiguousarray(S.transpose(2, 0, 1))
    elif scene.columns > 1:
        S = np.repeat(S[None], scene.columns, axis=0)
    sums = S.sum(axis=-2, keepdims=True)
    dev = float(np.max(np.abs(sums - 1.0)))
    if dev > 0:
        S = S / sums
    c = Compiled(
        nu=nu,
        d=float(scene.dispersion),
        state=S,
        bound=float(validity_bound(nu, scene.dispersion)),
        cell_sum_deviation=dev,
        **_scene_fields(scene, nu),
    )
    _read_only(c)
    return c


#: Every live scene's arrays (:func:`compile_scene`).
_COMPILED: PerObject[Scene, Compiled] = PerObject(_compile)


def _scene_fields(scene: Scene, nu: np.ndarray) -> dict[str, Any]:
    """The fields of a :class:`Compiled` that come from the scene as they are, shared by
    :func:`compile_scene` and a batch's members (which take their arrays from the batch)."""
    has_length = scene.bed_height is not None or scene.length is not None
    return {
        "name": scene.name or "scene",
        "names": tuple(scene.component_names),
        "steps": scene.steps,
        "transition_duration": scene.transition_duration,
        "time_unit": scene.time_unit,
        "height": scene.bed_height,
        "length_unit": (scene.length_unit or "m") if has_length else None,
        "rule": scene.rule,
        "columns": scene.columns,
        "lateral": float(scene.lateral_dispersion),
        "flow": None if scene.flow is None else compile_flow(scene, scene.flow),
        "length": scene.length,
        "schedule": None if scene.schedule is None else compile_schedule(scene, nu),
    }


def compile_schedule(scene: Scene, nu: np.ndarray) -> tuple[CompiledStage, ...]:
    """The stages of ``scene``'s schedule as arrays, each with the scene's values where it
    changes none."""
    assert scene.schedule is not None
    base_flow = None if scene.flow is None else compile_flow(scene, scene.flow)
    stages = []
    k = 0
    for st in scene.schedule:
        if not isinstance(st, RunStage):
            stages.append(CompiledStage("invert", k))
            continue
        snu = nu if st.segregation_rates is None else np.array(st.segregation_rates, dtype=float)
        d = float(scene.dispersion if st.dispersion is None else st.dispersion)
        flow = base_flow
        if st.flow is not None and base_flow is not None:
            feed = base_flow.feed
            if st.flow.feed is not None:
                feed = np.array([st.flow.feed.get(n, 0.0) for n in scene.component_names])
                feed = feed / feed.sum()
            f = base_flow.throughput if st.flow.throughput is None else st.flow.throughput
            series = None if st.flow.feed is not None else base_flow.series
            starts = None if st.flow.feed is not None else base_flow.starts
            flow = replace(base_flow, throughput=f, feed=feed, series=series, starts=starts)
        stages.append(
            CompiledStage(
                "run",
                k,
                st.steps,
                snu,
                d,
                float(validity_bound(snu, d)),
                float(
                    scene.lateral_dispersion
                    if st.lateral_dispersion is None
                    else st.lateral_dispersion
                ),
                flow,
                tuple(sorted(st.overrides().items())),
            )
        )
        k += st.steps
    return tuple(stages)


def compile_flow(scene: Scene, flow: Flow) -> CompiledFlow:
    """The flow of ``scene`` as arrays (a feed file read and checked here)."""
    names = scene.component_names
    levels = flow.levels(scene.cells)
    profile = None if levels is None else np.array(levels)
    if flow.feed_file is not None:
        starts, series = read_feed_file(flow.feed_file, names, scene.transition_duration)
        return CompiledFlow(flow.throughput, None, None, flow.seed, series, starts, profile)
    assert flow.feed is not None
    feed = np.array([flow.feed.get(n, 0.0) for n in names])
    feed /= feed.sum()
    sd = None
    if flow.feed_sd is not None:
        sd = np.array([flow.feed_sd.get(n, 0.0) for n in names])
    return CompiledFlow(flow.throughput, feed, sd, flow.seed, profile=profile)


def read_feed_file(
    path: str, names: tuple[str, ...] | list[str], dt: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """A feed file: its first column is ``transition`` (from which transition, 1 for the
    first, each row's composition is fed) or ``time`` (from which time; transition ``k``
    takes the row in effect at its start, ``(k - 1) dt``), then one column per component
    (components not named are not fed). Rows sum to 1.

    Returns
    -------
    starts : array (K,) of int, the first transition of each row, increasing, from 1
    series : array (K, N), the compositions

    Raises
    ------
    DataError
        Unreadable, not such a table, or a row that does not fit.
    """
    try:
        raw = read_regular_file(path, MAX_FEED_BYTES, kind="a feed CSV file", error=DataError)
    except FileNotFoundError:
        raise DataError(f"flow.feed_file {path}: no such file") from None
    text = raw.decode("utf-8-sig", errors="replace")
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(x.strip() for x in r)]
    if len(rows) < 2:
        raise DataError(f"flow.feed_file {path}: give a header and at least one row")
    head = [h.strip() for h in rows[0]]
    key = head[0]
    if key not in ("transition", "time"):
        raise DataError(
            f"flow.feed_file {path}: the first column is {key!r}; name it 'transition' or "
            "'time', then one column per component"
        )
    if key == "time" and dt is None:
        raise DataError(
            f"flow.feed_file {path}: times need the scene's transition_duration; give it, or "
            "a 'transition' column"
        )
    comps = head[1:]
    unknown = [c for c in comps if c not in names]
    if unknown or len(set(comps)) != len(comps) or not comps:
        raise DataError(
            f"flow.feed_file {path}: the columns after {key!r} must be components of the "
            f"scene, each once; got {comps} (the components are {list(names)})"
        )
    starts, series = [], []
    for i, row in enumerate(rows[1:], start=2):
        try:
            vals = [float(x) for x in row]
        except ValueError:
            raise DataError(
                f"flow.feed_file {path}: line {i} holds a value that is not a number"
            ) from None
        if len(vals) != len(head) or not all(math.isfinite(x) for x in vals):
            raise DataError(f"flow.feed_file {path}: line {i} needs {len(head)} finite numbers")
        when, fr = vals[0], vals[1:]
        if any(not 0 <= x <= 1 for x in fr) or abs(math.fsum(fr) - 1.0) > FEED_SUM_TOL:
            raise DataError(
                f"flow.feed_file {path}: line {i}: the fractions must lie in [0, 1] and sum to 1"
            )
        k = int(round(when)) if key == "transition" else int(math.floor(when / dt + 1e-9)) + 1  # type: ignore[operator]
        if key == "transition" and (k != when or k < 1):
            raise DataError(f"flow.feed_file {path}: line {i}: give a whole transition >= 1")
        starts.append(k)
        row_full = np.zeros(len(names))
        for c, x in zip(comps, fr):
            row_full[list(names).index(c)] = x
        series.append(row_full)
    st = np.array(starts)
    if st[0] != 1 or np.any(np.diff(st) <= 0):
        raise DataError(
            f"flow.feed_file {path}: the rows must start at transition 1 (time 0) and their "
            "transitions (times) increase"
        )
    return st, np.array(series)


@dataclass(frozen=True)
class CompiledBatch:
    """Many scenes of one shape as the arrays of one march, validated and compiled together:
    no per-scene round trip through :func:`compile_scene`.

    Attributes
    ----------
    scenes : the scenes, in order (their names, units and flows)
    state : array (B, N, m) or (B, w, N, m), every cell normalised to 1
    nu : array (B, N, N); d : array (B,); bound : array (B,), ``validity_bound(nu, d)``
    deviation : array (B,), each scene's ``cell_sum_deviation``
    """

    scenes: tuple[Scene, ...]
    state: np.ndarray
    nu: np.ndarray
    d: np.ndarray
    bound: np.ndarray
    deviation: np.ndarray

    def __len__(self) -> int:
        return len(self.scenes)

    @property
    def names(self) -> tuple[str, ...]:
        """The component names of the members where they all share them, else ``()``."""
        names = {tuple(s.component_names) for s in self.scenes}
        return next(iter(names)) if len(names) == 1 else ()

    def member(self, i: int) -> Compiled:
        """Scene ``i`` as :func:`compile_scene` compiles it, from the batch's arrays."""
        return Compiled(
            nu=self.nu[i],
            d=float(self.d[i]),
            state=self.state[i],
            bound=float(self.bound[i]),
            cell_sum_deviation=float(self.deviation[i]),
            **_scene_fields(self.scenes[i], self.nu[i]),
        )


def compile_batch(scenes: Sequence[Scene]) -> CompiledBatch:
    """The scenes' arrays, stacked: what :func:`compile_scene` gives each, for the batch at
    once (one conversion of the nested lists, one vectorized validity bound).

    Raises
    ------
    MarkovmixError
        The scenes are not of one shape (components, cells, columns) and one rule.
    """
    scenes = tuple(scenes)
    shapes = {(s.n_components, s.cells, s.columns) for s in scenes}
    if len(shapes) != 1:
        raise MarkovmixError(
            "a batch needs scenes of one shape (N components, m cells, w columns); "
            f"got {sorted(shapes)}"
        )
    rules = sorted({s.rule for s in scenes})
    if len(rules) != 1:
        raise MarkovmixError(
            f"a batch needs scenes of one rule; got rules {rules}: run each rule as its own batch"
        )
    ((n, m, w),) = shapes
    # a cell of N x m x w is a tuple of w columns (np.shape would make an array of each)
    forms = {isinstance(s.initial_state[0][0], (tuple, list)) for s in scenes}
    if len(forms) == 1:
        S = np.array([s.initial_state for s in scenes], dtype=float)
    else:  # some scenes give every column, others one for all: one form for the stack
        S = np.stack(
            [
                np.broadcast_to(np.array(s.initial_state, dtype=float).reshape(n, m, -1), (n, m, w))
                for s in scenes
            ]
        )
    if S.ndim == 4:  # B x N x m x w: to the engine's (B, w, N, m)
        S = np.ascontiguousarray(S.transpose(0, 3, 1, 2))
    elif w > 1:
        S = np.repeat(S[:, None], w, axis=1)
    sums = S.sum(axis=-2, keepdims=True)
    dev = np.abs(sums - 1.0).reshape(len(scenes), -1).max(axis=1)
    if dev.any():
        S = S / sums
    nu = np.array([s.segregation_rates for s in scenes], dtype=float)
    d = np.array([s.dispersion for s in scenes], dtype=float)
    return CompiledBatch(
        scenes=scenes,
        state=S,
        nu=nu,
        d=d,
        bound=np.asarray(validity_bound(nu, d), dtype=float).reshape(-1),
        deviation=dev,
    )
