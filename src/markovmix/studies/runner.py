"""Running a study's members: chunks, tasks on an executor, and the rows they give back.

The :class:`~markovmix.studies.members.Block` s of a study are sorted by each member's own
number of steps and cut into chunks of members with one substep count; each chunk is a
:class:`Task` of plain arrays (so it pickles small and runs the same anywhere), one call of
:func:`markovmix.engine.march.march` on a batch, run to the largest horizon in the chunk,
and each member's curves are cut at its own ``steps``. The backend is resolved once, for the
whole study, and passed to every chunk. On the numba backend each scene of a batch is
marched by its own loop, so a member's numbers do not depend on which members share its
chunk: the table is the same, bit for bit, whichever executor ran it.

Members with a schedule are chunked by their schedule's structure and each stage's
substeps, and a chunk runs through :func:`markovmix.solvers.chain.march_schedule` (a march
per stage). A member that leaves the validity region during its run gets the engine's
message, and its chunk runs again without it. :func:`run_members` runs every task (here, or on a
``concurrent.futures.Executor``) and gives the rows in member order.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import Observe, march
from markovmix.errors import ValidityError
from markovmix.measures.observables import HIGHER_IS_BETTER
from markovmix.scene.compile import Compiled, CompiledStage
from markovmix.solvers.chain import march_schedule, rule_notes
from markovmix.studies.executors import concurrency
from markovmix.studies.members import Block, Members
from markovmix.studies.optima import compromises, extras, group_optima, measure_curves
from markovmix.studies.table import columns, is_time_column

__all__ = [
    "DEFAULT_CHUNK",
    "Outcome",
    "Reading",
    "Rows",
    "Task",
    "chunk_tasks",
    "run_members",
    "run_task",
]

#: Members per task: large enough that a task's overhead (pickling, scheduling) is small
#: against its run, small enough that a few tasks keep every worker busy.
DEFAULT_CHUNK = 256


@dataclass(frozen=True)
class Task:
    """What one chunk needs: plain arrays, so it pickles small and the same everywhere."""

    indices: tuple[int, ...]
    state: np.ndarray  # (B, N, m)
    nu: np.ndarray  # (B, N, N)
    d: np.ndarray  # (B,)
    steps: tuple[int, ...]
    substeps: int
    names: tuple[str, ...]
    durations: tuple[float | None, ...]
    backend: Backend
    measure: str
    spec: dict[str, float] | None
    particles: float | None
    at_time: float | None
    rule: str  # the exchange rule of every member of the chunk (no default: the scene's own)
    extras: bool = True  # what a design ranks by; a sweep's table has no use for them
    # per member, whether its run is checked (validity_bound of its step's rates > 1),
    # where the study has the bounds already; None: the engine finds out
    check: np.ndarray | None = None
    # with a schedule: each member's stages (one structure), and the substeps as the study
    # gave them (every member of the chunk resolves them to the same per stage)
    schedules: tuple[tuple[CompiledStage, ...], ...] | None = None
    substeps_given: int | Literal["auto"] = 1
    bound: np.ndarray | None = None


def scheduled_compiled(
    state: np.ndarray,
    nu: np.ndarray,
    d: float,
    bound: float,
    steps: int,
    names: tuple[str, ...],
    rule: str,
    duration: float | None,
    schedule: tuple[CompiledStage, ...],
) -> Compiled:
    """A member of a study as the compiled scheduled scene that
    :func:`markovmix.solvers.chain.march_schedule` marches (a closed chain)."""
    return Compiled(
        name="member",
        names=names,
        nu=nu,
        d=d,
        state=state,
        steps=steps,
        bound=bound,
        cell_sum_deviation=0.0,
        transition_duration=duration,
        time_unit="",
        rule=rule,
        schedule=schedule,
    )


def _march_task(t: Task, keep: list[int], k: int) -> Any:
    """The run of the members ``keep`` of a task: one march, or a schedule's stages."""
    if t.schedules is None:
        return march(
            t.state[keep],
            t.nu[keep],
            t.d[keep],
            k,
            substeps=t.substeps,
            observe=Observe(sigma=True),
            check=None if t.check is None else t.check[keep],
            backend=t.backend,
            names=t.names,
            rule=t.rule,
        )
    assert t.bound is not None
    cs = [
        scheduled_compiled(
            t.state[i],
            t.nu[i],
            float(t.d[i]),
            float(t.bound[i]),
            t.steps[i],
            t.names,
            t.rule,
            t.durations[i],
            t.schedules[i],
        )  # fmt: skip
        for i in keep
    ]
    return march_schedule(cs, substeps=t.substeps_given, backend=t.backend)


@dataclass(frozen=True)
class Reading:
    """How a study reads its members' curves, for curves that were not marched by a
    :class:`Task` (the inversion search composes them from several marches): the fields
    of a task that :func:`evaluate` uses, and nothing else."""

    names: tuple[str, ...]
    backend: Backend
    measure: str
    spec: dict[str, float] | None
    particles: float | None
    at_time: float | None
    extras: bool = True


@dataclass(frozen=True)
class Rows:
    """Rows of a chunk as columns: ``columns[k]`` holds the values of ``keys[k]``, one per
    member of ``indices``. A few lists per chunk instead of a list (or a dict) per member:
    the table makes one dict per member once, from these, and the garbage collector has
    almost nothing new to track while a sweep of millions of members runs. ``timeless``:
    rows whose member has no transition duration, and so no time cells (``optimum_time_*``,
    ``compromise_time``, ``spec_windows_time``),
    where ``keys`` has them."""

    keys: tuple[str, ...]
    indices: list[int]
    columns: list[list[Any]]
    extras: list[dict[str, Any]] | None = None
    timeless: frozenset[int] = frozenset()
    at_end: int = 0  # members whose mixture is best at their last transition


def _row_columns(
    g: np.ndarray,
    best: np.ndarray,
    durations: Sequence[float | None],
    comp: list[int] | None,
    spans: list[list[list[int]]] | None = None,
) -> tuple[list[list[Any]], bool]:
    """The columns of a group's rows (status, optima, best values, optimum times and, with
    a spec, the compromise and the spec windows, each with its time) as lists of plain
    Python numbers, and whether the times are there."""
    G = g.shape[0]
    cols: list[list[Any]] = [["ok"] * G, *g.T.tolist(), *best.T.tolist()]
    kinds = set(map(type, durations))
    timed = kinds != {type(None)}
    if timed:
        if kinds == {float}:
            # numpy products where every duration is a float: the same rounding as
            # int * float, one operation for the group
            cols += (g * np.array(durations)[:, None]).T.tolist()
        else:
            cols += [
                [None if dt is None else k * dt for k, dt in zip(column, durations)]
                for column in g.T.tolist()
            ]
    if comp is not None:
        assert spans is not None
        cols.append(comp)
        if timed:
            cols.append([None if dt is None else k * dt for k, dt in zip(comp, durations)])
        cols.append(spans)
        if timed:
            cols.append(
                [
                    None if dt is None else [[k0 * dt, k1 * dt] for k0, k1 in w]
                    for w, dt in zip(spans, durations)
                ]
            )
    return cols, timed


def evaluate(
    sig: np.ndarray, means: np.ndarray, durations: Sequence[float | None], t: Task | Reading
) -> tuple[tuple[str, ...], list[list[Any]], list[dict[str, Any]] | None, frozenset[int], int]:
    """The rows of a group of members with the same number of steps: ``sig`` (K, G, N),
    ``means`` (G, N). Every measure is elementwise in the members, so the group is
    evaluated at once; a row holds what :func:`markovmix.measures.quality.quality` gives that
    member alone (``tests/test_sweeps.py``). Returns the keys, the columns of values
    under them, each member's extras (when the task asks for them), the positions of members
    without a transition duration and how many members are best at their last step."""
    K = sig.shape[0]
    hib = t.measure in HIGHER_IS_BETTER
    g, best, curves = group_optima(sig, means, t.measure, t.particles, t.backend == "numba")
    if curves is None and (t.spec is not None or (t.extras and t.at_time is not None)):
        curves = measure_curves(sig, means, t.measure, t.particles)
    comp = ratios = spans = None
    if t.spec is not None:
        assert curves is not None
        comp, ratios, spans = compromises(curves[0], t.names, t.spec, hib)
    cols, timed = _row_columns(g, best, durations, comp, spans)
    keys = tuple(columns([], t.names, timed=timed, spec=comp is not None))
    timeless = (
        frozenset(j for j, dt in enumerate(durations) if dt is None)
        if None in durations
        else frozenset()
    )
    ex = None
    if t.extras:
        ex = extras(g, K, ratios, None if curves is None else curves[1], durations, t.at_time)
    # members whose mixture is best at the last of 2+ transitions: it may still improve
    at_end = int(np.count_nonzero(g[:, 0] == K - 1)) if K > 1 else 0
    return keys, cols, ex, timeless, at_end


def run_task(t: Task) -> list[Rows]:
    """Run one chunk and evaluate each member; a member that leaves the validity region
    gets its message and the chunk runs again without it (the others' numbers do not
    change: see the module docstring)."""
    keep = list(range(len(t.indices)))
    out: list[Rows] = []
    while keep:
        k = max(t.steps) if len(keep) == len(t.indices) else max(t.steps[i] for i in keep)
        try:
            run = _march_task(t, keep, k)
        except ValidityError as exc:
            b = 0 if exc.batch is None else int(exc.batch)
            msg = re.sub(r"^scene \d+ of the batch, ", "", str(exc))
            out.append(Rows(("status",), [t.indices[keep[b]]], [[" ".join(msg.split())]]))
            del keep[b]
            continue
        assert run.sigma is not None
        out += _chunk_rows(run.sigma, keep, t)
        break
    return out


def _chunk_rows(sigma: np.ndarray, keep: list[int], t: Task) -> list[Rows]:
    """The rows of the members ``keep`` of a chunk that ran (``sigma`` (K, B, N)): each
    run of neighbours with one horizon is evaluated as a group, through slices (views) of
    the run; :func:`chunk_tasks` sorts a chunk by steps, so there is one group per horizon
    (and a horizon split over several groups gives the same rows)."""
    out = []
    whole = len(keep) == len(t.indices)  # nobody dropped: positions are members
    st = np.asarray(t.steps if whole else [t.steps[i] for i in keep])
    # the runs of equal neighbours, found at once (a chunk has a member per row)
    cuts = [0, *(np.flatnonzero(st[1:] != st[:-1]) + 1).tolist(), len(keep)]
    for j0, j1 in zip(cuts[:-1], cuts[1:]):
        steps = int(st[j0])
        members = range(j0, j1) if whole else keep[j0:j1]
        keys, rows, ex, timeless, at_end = evaluate(
            sigma[: steps + 1, j0:j1],
            (t.state[j0:j1] if whole else t.state[members]).mean(axis=2),
            t.durations[j0:j1] if whole else [t.durations[i] for i in members],
            t,
        )
        who = list(t.indices[j0:j1]) if whole else [t.indices[i] for i in members]
        out.append(Rows(keys, who, rows, ex, timeless, at_end))
    return out


def chunk_tasks(members: Members, chunk: int, backend: Backend, **kw: Any) -> list[Task]:
    """The tasks of every block: members of one substep count, sorted by their steps (then
    by number), ``chunk`` at a time; ``kw`` are the :class:`Task` fields the study sets."""
    tasks = []
    for b in members.blocks:
        durations = np.array(b.durations, dtype=object)  # sliced per chunk below
        for nsub, sel in _substep_groups(b):
            # similar horizons together: a chunk runs to its longest member
            sel = sel[np.lexsort((b.index[sel], b.steps[sel]))]
            for s in range(0, sel.size, chunk):
                part = sel[s : s + chunk]
                tasks.append(
                    Task(
                        indices=tuple(b.index[part].tolist()),
                        state=b.state[part],
                        nu=b.nu[part],
                        d=b.d[part],
                        steps=tuple(b.steps[part].tolist()),
                        substeps=int(nsub),
                        names=b.names,
                        durations=tuple(durations[part].tolist()),
                        backend=backend,
                        rule=b.rule,
                        # the engine's own test, on the same rates (with one substep they
                        # are the members' own, whose bounds are known)
                        check=b.bound[part] > 1.0 if nsub == 1 else None,
                        schedules=None
                        if b.schedules is None
                        else tuple(b.schedules[i] for i in part.tolist()),
                        substeps_given="auto" if b.spec == "auto" else int(b.spec),
                        bound=b.bound[part],
                        **kw,
                    )
                )
    return tasks


def _substep_groups(b: Block) -> list[tuple[int, np.ndarray]]:
    """The members of a block by their substeps (with a schedule, by those of every
    stage), as ``(substeps, positions)``."""
    if b.stage_substeps is None:
        return [(n, np.flatnonzero(b.substeps == n)) for n in np.unique(b.substeps).tolist()]
    keys: dict[tuple[int, ...], list[int]] = {}
    for i, k in enumerate(b.stage_substeps):
        keys.setdefault(k, []).append(i)
    return [(max(k, default=1), np.array(v, dtype=np.int64)) for k, v in sorted(keys.items())]


def run_tasks(
    tasks: Sequence[Task],
    executor: Executor | None,
    progress: Callable[[int], None] | None,
    done: int,
) -> Iterator[Rows]:
    """The rows of every task (on ``executor`` or here), in the order they finish;
    ``progress`` is called with ``done`` (the members already settled) and then with the
    members done after each task."""
    if progress is not None:
        progress(done)
    if executor is None:
        for t in tasks:
            yield from run_task(t)
            done += len(t.indices)
            if progress is not None:
                progress(done)
        return
    pending: set[Future[Any]] = {executor.submit(run_task, t) for t in tasks}
    try:
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                got = f.result()
                yield from got
                done += sum(len(g.indices) for g in got)
            if progress is not None:
                progress(done)
    finally:
        for f in pending:
            f.cancel()


@dataclass(frozen=True)
class Outcome:
    """What :func:`run_members` gives: a row per member (in member order), the extras of
    each member that ran (by member number, when asked for), the backend and the notes."""

    rows: list[dict[str, Any]]
    backend: Backend
    notes: tuple[str, ...]
    extras: dict[int, dict[str, Any]] = field(default_factory=dict)


def run_members(
    members: Members,
    *,
    measure: str,
    spec: Mapping[str, float] | None,
    particles: float | None,
    executor: Executor | None,
    chunk: int,
    backend: Backend,
    progress: Callable[[int], None] | None,
    at_time: float | None = None,
    extras: bool = False,
    prefix: Sequence[Mapping[str, Any]] | None = None,
    what: str = "members",
) -> Outcome:
    """Run every member (chunked, on ``executor`` or here): each row is ``prefix[i]`` (the
    member's varied values; nothing without it) followed by the keys of the table, or its
    ``status`` message alone for a member that could not run. The notes name the members
    ``what``. Arguments are checked by the caller; the memory of the largest chunks that
    run at once (one per worker of a pool) is checked here, before any run."""
    members.check_memory(chunk, concurrency(executor))
    name, notes = members.backend(backend)
    notes += tuple(rule_notes(members.rules))
    tasks = chunk_tasks(
        members,
        chunk,
        name,
        measure=measure,
        spec=None if spec is None else dict(spec),
        particles=particles,
        at_time=at_time,
        extras=extras,
    )
    rows: list[Any] = [None] * members.size
    for i, msg in members.errors.items():
        rows[i] = {**prefix[i], "status": msg} if prefix is not None else {"status": msg}
    found: dict[int, dict[str, Any]] = {}
    at_end = 0
    for group in run_tasks(tasks, executor, progress, len(members.errors)):
        at_end += group.at_end
        keys = group.keys
        for i, vals in zip(group.indices, zip(*group.columns)):
            row = dict(prefix[i]) if prefix is not None else {}
            row.update(zip(keys, vals))
            rows[i] = row
        drop = [k for k in keys if is_time_column(k)]
        for j in group.timeless if drop else ():
            for k in drop:
                del rows[group.indices[j]][k]
        if group.extras is not None:
            found.update(zip(group.indices, group.extras))
    return Outcome(rows, name, notes + at_end_notes(at_end, members.size, what), found)


def at_end_notes(at_end: int, members: int, what: str = "members") -> tuple[str, ...]:
    """The note that some members are best at their last transition (none: no note)."""
    if not at_end:
        return ()
    return (
        f"{at_end} of {members} {what} have the mixture's optimum at their last "
        "transition: it may still be improving there; run longer (a larger steps or "
        "duration) to find its optimum",
    )
