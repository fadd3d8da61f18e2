"""Design over schedules: when to turn the bed over.

For a member of a design (a loading of the bed, with its varied values) of ``T``
transitions, a schedule with the inversions ``t_1 < ... < t_j`` runs ``t_1`` transitions,
turns the bed over (:func:`markovmix.solvers.chain.invert_levels`: the level order of
every column reversed), runs ``t_2 - t_1`` transitions, and so on to ``T``. Its objective
is the design's own (:mod:`markovmix.studies.design`), read from the curve of the whole
schedule.

**One inversion, exactly.** The inversion at ``t`` gives the curve

    sigma_t(k) = sigma_base(k)                          for k <= t,
    sigma_t(k) = sigma_cont(t)(k - t)                   for k > t,

where the base run is the scene without inversion and ``cont(t)`` is the run of
``T - t`` transitions from the base state after ``t`` transitions, turned over. The base
is marched once with every state stored; the ``T + 1`` turned-over states are marched
together as a batch (:func:`markovmix.engine.march.march` on ``B = T + 1`` members, cut
into chunks that fit in memory, each run to its first member's horizon), and member
``t``'s curve is cut at its own horizon. Every ``t`` in ``0 .. T`` is read, and the scene
without inversion: the best of them is the exact best schedule with at most one
inversion. The work is about ``T^2 / 2`` member transitions, the same as running each
candidate alone, in ``T / chunk`` engine calls instead of ``T``.

**More inversions, greedily.** With ``K > 1`` the search adds one inversion at a time:
given the inversions chosen so far, the next is placed at its exact best time after the
last of them (the same batch, from the stored states of the schedule so far), and kept only
where it improves the objective strictly; the search stops at the first round that does
not, or after ``K`` inversions. Guarantee: the schedule found is never worse than the best
one with fewer inversions that the same search finds (in particular never worse than the
exact best single inversion, nor than no inversion), each inversion is at its exact best
time given the earlier ones, and with ``K = 1`` it is the exact optimum. It is not the
global optimum over all schedules of ``K`` inversions (that would try ``C(T + 1, K)`` of
them).

The curves are the engine's own, stage by stage as :func:`markovmix.simulate` marches
the schedule (:func:`markovmix.solvers.chain.march_schedule`), so the best schedule run
again with ``simulate(..., backend=result.backend)`` gives the same numbers, bit for bit
(``tests/test_design_schedules.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import Observe, march, resolve_backend
from markovmix.errors import MarkovmixError, ValidityError
from markovmix.io.limits import check_run
from markovmix.scene.compile import Compiled, CompiledStage
from markovmix.solvers.chain import invert_levels, march_schedule, rule_notes
from markovmix.studies.members import Members
from markovmix.studies.runner import Outcome, Reading, at_end_notes, evaluate

__all__ = ["MAX_INVERSIONS", "MAX_INVERSION_STEPS", "Searched", "search_inversions"]

#: Most inversions a search may add (each is a round as costly as the first).
MAX_INVERSIONS = 50
#: Longest horizon searched: a round marches about ``T^2 / 2`` member transitions.
MAX_INVERSION_STEPS = 50_000
#: Memory of one chunk of candidates' sigma curves (the batch's and the composed ones).
_CHUNK_BYTES = 32 * 2**20

#: A candidate's score, lower is better (None: no value, the candidate is ranked out).
Score = Callable[[Mapping[str, Any], Mapping[str, Any]], float | None]


@dataclass(frozen=True)
class _Member:
    """One member of a design as the arrays of its run."""

    index: int
    state: np.ndarray  # (N, m)
    nu: np.ndarray
    d: float
    bound: float
    steps: int
    substeps: int
    duration: float | None
    names: tuple[str, ...]
    rule: str


@dataclass(frozen=True)
class _Candidate:
    """A schedule read: its inversions, its sweep row and extras, and its rank key."""

    inversions: tuple[int, ...]
    row: dict[str, Any]
    extras: dict[str, Any]
    key: tuple[float, int, int, int]  # (score, optimum, inversions, last inversion)

    @property
    def score(self) -> float:
        return self.key[0]


@dataclass(frozen=True)
class Searched:
    """What :func:`search_inversions` gives: the rows of the best schedule of every member
    (as :func:`markovmix.studies.runner.run_members` gives rows), its inversions and the
    score of the member without inversion, by member number."""

    outcome: Outcome
    inversions: dict[int, tuple[int, ...]]
    uninverted: dict[int, tuple[dict[str, Any], dict[str, Any]]]


def _members(members: Members) -> Iterator[_Member]:
    """Every member that can run, in member order."""
    rows = []
    for b in members.blocks:
        for k in range(b.size):
            rows.append(
                _Member(
                    int(b.index[k]),
                    np.ascontiguousarray(b.state[k]),
                    b.nu[k],
                    float(b.d[k]),
                    float(b.bound[k]),
                    int(b.steps[k]),
                    int(b.substeps[k]),
                    b.durations[k],
                    b.names,
                    b.rule,
                )
            )
    yield from sorted(rows, key=lambda r: r.index)


def _compiled(mb: _Member, times: Sequence[int], steps: int) -> Compiled:
    """The member as a compiled scene of ``steps`` transitions with the schedule that
    inverts after each of ``times``: what :func:`markovmix.scene.compile.compile_scene`
    makes of the scheduled scene (stages keep the scene's own rates)."""
    stages: list[CompiledStage] = []
    k = 0
    for t in [*times, steps]:
        stages.append(CompiledStage("run", k, t - k))
        k = t
        if len(stages) < len(times) * 2 + 1:
            stages.append(CompiledStage("invert", k))
    return Compiled(
        name="design",
        names=mb.names,
        nu=mb.nu,
        d=mb.d,
        state=mb.state,
        steps=steps,
        bound=mb.bound,
        cell_sum_deviation=0.0,
        transition_duration=mb.duration,
        time_unit="",
        rule=mb.rule,
        schedule=tuple(stages),
    )


def _prefix(
    mb: _Member, times: tuple[int, ...], backend: Backend
) -> tuple[np.ndarray, np.ndarray, int, str | None]:
    """The schedule ``times`` marched with every state stored: sigma (K + 1, N) and the
    states (K + 1, N, m), where ``K = T``, or where the run leaves the validity region at
    transition ``k``, ``K = k - 1`` (the states before it) and the message."""
    try:
        run = march_schedule(
            [_compiled(mb, times, mb.steps)],
            store_states=True,
            substeps=mb.substeps,
            backend=backend,
        )
        failed = None
        last = mb.steps
    except ValidityError as exc:
        if times:  # a schedule chosen by the search ran to its end once already
            raise
        failed = " ".join(str(exc).split())
        last = int(exc.transition) - 1
        run = march_schedule(
            [_compiled(mb, times, last)], store_states=True, substeps=mb.substeps, backend=backend
        )
    assert run.sigma is not None and run.states is not None
    return run.sigma[:, 0], run.states[:, 0], last, failed


def _chunk_size(steps: int, n: int, m: int) -> int:
    """Candidates per batch: their curves (the batch's and the composed ones) in
    :data:`_CHUNK_BYTES`, and at least one."""
    per = (steps + 1) * n * 8 * 3 + n * m * 8 * 2
    return max(1, _CHUNK_BYTES // per)


def _march_batch(mb: _Member, S: np.ndarray, horizon: int, backend: Backend) -> np.ndarray:
    """``S`` (C, N, m) marched ``horizon`` transitions with the member's rates: sigma
    (horizon + 1, C, N), as the last stage of the scheduled scene marches each alone."""
    C = S.shape[0]
    run = march(
        S,
        np.repeat(mb.nu[None], C, axis=0),
        np.full(C, mb.d),
        horizon,
        substeps=mb.substeps,
        observe=Observe(sigma=True),
        check=np.full(C, mb.bound / mb.substeps > 1.0),
        names=mb.names,
        backend=backend,
        rule=mb.rule,
    )
    assert run.sigma is not None
    return run.sigma


def _continuations(
    mb: _Member, ts: list[int], states: np.ndarray, backend: Backend
) -> tuple[dict[int, np.ndarray], dict[int, str]]:
    """For each inversion time of ``ts`` (increasing), the sigma curve (T - t + 1, N) of
    the run from the stored state after ``t`` transitions, turned over, to the horizon
    ``T``: the candidates marched as one batch to the first one's horizon. A candidate
    that leaves the validity region is run alone to its own horizon (a failure after it
    does not concern it) and, where it fails within it, gets the message instead."""
    T = mb.steps
    keep = list(ts)
    curves: dict[int, np.ndarray] = {}
    failed: dict[int, str] = {}
    while keep:
        S = invert_levels(states[np.array(keep)])
        try:
            sig = _march_batch(mb, S, T - keep[0], backend)
        except ValidityError as exc:
            b = 0 if exc.batch is None else int(exc.batch)
            t = keep.pop(b)
            try:
                curves[t] = _march_batch(mb, invert_levels(states[t : t + 1]), T - t, backend)[:, 0]
            except ValidityError as alone:
                failed[t] = " ".join(str(alone).split())
            continue
        for j, t in enumerate(keep):
            curves[t] = sig[: T - t + 1, j]
        break
    return curves, failed


def _read(
    mb: _Member,
    prefix: np.ndarray,
    times: tuple[int, ...],
    ts: list[int],
    curves: Mapping[int, np.ndarray],
    reading: Reading,
    score: Score,
) -> list[_Candidate]:
    """The candidates ``times + (t,)`` of ``ts`` read as one group: each one's whole curve
    (the prefix to ``t``, then its continuation) evaluated as a study's rows are."""
    T = mb.steps
    C = len(ts)
    n = prefix.shape[-1]
    sig = np.empty((T + 1, C, n))
    for j, t in enumerate(ts):
        sig[: t + 1, j] = prefix[: t + 1]
        sig[t + 1 :, j] = curves[t][1:]
    return _candidates(mb, sig, [(*times, t) for t in ts], reading, score)


def _candidates(
    mb: _Member,
    sig: np.ndarray,
    schedules: list[tuple[int, ...]],
    reading: Reading,
    score: Score,
) -> list[_Candidate]:
    """The candidates of the curves ``sig`` (T + 1, C, N), one per schedule."""
    C = sig.shape[1]
    means = np.broadcast_to(mb.state.mean(axis=-1), (C, mb.state.shape[0]))
    keys, cols, ex, _timeless, _at_end = evaluate(sig, means, [mb.duration] * C, reading)
    assert ex is not None
    out = []
    for j, (inv, vals) in enumerate(zip(schedules, zip(*cols))):
        row = dict(zip(keys, vals))
        if mb.duration is None:
            for k in [k for k in row if k.startswith("optimum_time_")]:
                del row[k]
        s = score(row, ex[j])
        if s is None:
            continue
        last = inv[-1] if inv else -1
        out.append(_Candidate(inv, row, ex[j], (s, int(row["optimum_mixture"]), len(inv), last)))
    return out


def _round(
    mb: _Member, times: tuple[int, ...], reading: Reading, score: Score, backend: Backend
) -> tuple[_Candidate | None, _Candidate | None, str | None]:
    """One round of the search: the schedule ``times`` itself, and the best schedule that
    adds one inversion after its last (each time tried, the earliest best on ties), and the
    message of the schedule ``times`` where it cannot run."""
    prefix, states, last, failed = _prefix(mb, times, backend)
    here = None
    if failed is None:
        found = _candidates(mb, prefix[:, None], [times], reading, score)
        here = found[0] if found else None
    lo = times[-1] + 1 if times else 0
    ts_all = list(range(lo, last + 1))
    best: _Candidate | None = None
    size = _chunk_size(mb.steps, *mb.state.shape)
    for s in range(0, len(ts_all), size):
        ts = ts_all[s : s + size]
        curves, _bad = _continuations(mb, ts, states, backend)
        ran = [t for t in ts if t in curves]
        if not ran:
            continue
        for c in _read(mb, prefix, times, ran, curves, reading, score):
            if best is None or c.key < best.key:
                best = c
    return here, best, failed


def _search(
    mb: _Member, K: int, reading: Reading, score: Score, backend: Backend
) -> tuple[_Candidate | None, _Candidate | None, str | None]:
    """The greedy search of one member (module docstring): the schedule chosen, the
    member without inversion, and the message where no schedule could run."""
    here, best, failed = _round(mb, (), reading, score, backend)
    current, none = here, here
    for r in range(K):
        if best is None or (current is not None and not best.score < current.score):
            break
        current = best
        if r + 1 < K:
            _, best, _ = _round(mb, current.inversions, reading, score, backend)
    return current, none, failed


def search_inversions(
    members: Members,
    *,
    inversions: int,
    reading: Reading,
    score: Score,
    backend: Backend,
    progress: Callable[[int], None] | None = None,
) -> Searched:
    """The best schedule of at most ``inversions`` inversions of every member (module
    docstring), with the rows a study gives (``score`` turns a row and its extras into the
    design's objective, lower is better; None: the schedule has none and is ranked out).

    Raises
    ------
    MarkovmixError
        A member's horizon is longer than :data:`MAX_INVERSION_STEPS`.
    ResourceError
        A member's stored states would not fit in memory.
    """
    ms = list(_members(members))
    for mb in ms:
        if mb.steps > MAX_INVERSION_STEPS:
            raise MarkovmixError(
                f"inversions: the run has {mb.steps} transitions, more than the "
                f"{MAX_INVERSION_STEPS} an inversion search takes (it marches about "
                "steps^2 / 2 transitions per inversion); give fewer steps, or a larger "
                "transition duration"
            )
        check_run(mb.steps, *mb.state.shape, store_states=True)
    work = sum(mb.steps * (mb.steps + 1) // 2 * mb.substeps for mb in ms)
    n, m = ms[0].state.shape if ms else (1, 1)
    name, notes = resolve_backend(backend, 1, n, m, work, ms[0].rule if ms else "proportional")
    notes += tuple(rule_notes(members.rules))
    reading = Reading(
        reading.names, name, reading.measure, reading.spec, reading.particles, reading.at_time
    )
    rows: list[Any] = [None] * members.size
    for i, msg in members.errors.items():
        rows[i] = {"status": msg}
    found: dict[int, dict[str, Any]] = {}
    chosen: dict[int, tuple[int, ...]] = {}
    uninverted: dict[int, tuple[dict[str, Any], dict[str, Any]]] = {}
    done = len(members.errors)
    if progress is not None:
        progress(done)
    at_end = 0
    for mb in ms:
        best, none, failed = _search(mb, inversions, reading, score, name)
        if best is None:
            rows[mb.index] = {"status": failed or "no schedule of this design has a value"}
        else:
            rows[mb.index] = {
                "status": "ok",
                **{k: v for k, v in best.row.items() if k != "status"},
            }
            found[mb.index] = best.extras
            chosen[mb.index] = best.inversions
            at_end += bool(best.extras.get("at_end"))
        if none is not None:
            uninverted[mb.index] = (none.row, none.extras)
        done += 1
        if progress is not None:
            progress(done)
    out = Outcome(rows, name, notes + at_end_notes(at_end, members.size, "designs"), found)
    return Searched(out, chosen, uninverted)
