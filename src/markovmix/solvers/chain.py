"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and hand the arrays to the engine (:func:`markovmix.engine.march.march`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from markovmix.arguments import Backend, check_flag, check_progress
from markovmix.engine.march import (
    SETTLE_TOL,
    Grid,
    Observe,
    Run,
    march,
    resolve_backend,
    resolve_substeps,
    settle,
)
from markovmix.errors import MarkovmixError
from markovmix.io.limits import check_run
from markovmix.results.batch import BatchResult
from markovmix.results.chain import Result, result_of, rule_notes  # noqa: F401 - studies use it
from markovmix.scene.batch import compile_variants
from markovmix.scene.compile import Compiled, CompiledStage, compile_batch, compile_scene
from markovmix.scene.loaders import SceneLike, as_scene, as_scenes
from markovmix.scene.spec import SceneBase

Substeps = int | Literal["auto"]


def grid_of(cs: Sequence[Compiled], steps: int, start: int = 0) -> Grid | None:
    """The :class:`~markovmix.engine.march.Grid` of compiled scenes of one shape (None for
    closed chains): their lateral dispersions, and with flow their throughputs and the feed
    of every transition.

    Raises
    ------
    MarkovmixError
        Some scenes of the batch have a flow and others not.
    """
    if not any(c.grid for c in cs):
        return None
    flows = [c.flow for c in cs]
    lateral = np.array([c.lateral for c in cs])
    if all(f is None for f in flows):
        return Grid(lateral)
    if any(f is None for f in flows):
        raise MarkovmixError(
            "a batch needs scenes that all have a flow or none; run them as two batches"
        )
    rows = [f.rows(steps, start) for f in flows if f is not None]
    K = max(r.shape[0] for r in rows)
    feed = np.stack(
        [
            r if r.shape[0] == K else np.concatenate([r, np.repeat(r[-1:], K - r.shape[0], axis=0)])
            for r in rows
        ]
    )
    f = np.array([fl.throughput for fl in flows if fl is not None])
    profiles = [fl.profile for fl in flows if fl is not None]
    if all(p is None for p in profiles):
        return Grid(lateral, f, feed)
    m = cs[0].cells
    prof = np.stack([np.ones(m) if p is None else p for p in profiles])
    return Grid(lateral, f, feed, prof)


#: ``steps="auto"`` at ``d = 0``: the run has reached the algebraic tail of its approach to
#: the sorted layering when the local exponent of ``max|S_k - S*| ~ k^-p`` changes by less
#: than this over a doubling of ``k`` (:func:`settling_steps`).
TAIL_EXPONENT_TOL = 0.02


def settling_steps(
    scene: SceneLike, *, substeps: Substeps = 1, tol: float = SETTLE_TOL, backend: Backend = "auto"
) -> tuple[int, bool, str]:
    """Transitions after which ``scene`` has settled: what ``steps="auto"`` runs.

    The target is the chain's steady state (:func:`markovmix.solvers.steady.solve_steady`, at the
    same substeps); the scene is marched until every fraction is within ``tol`` of it
    (:func:`markovmix.engine.march.settle`). Without a steady state (``d = 0`` with a pair of
    components that never separates, or Newton failing) the run stops when one chunk of
    transitions changes no fraction by more than ``tol``.

    At ``d = 0`` with a steady state (every pair segregates: the sorted layering) the
    approach is algebraic, not exponential: at an interface between a nearly pure cell of
    ``a`` above and one of ``b`` below, the impurity ``e`` falls as ``de/dk = -nu e^2``, so
    ``e_k ~ 1 / (nu k)`` (two components; three or more can be slower, e.g. ``k^-1/2``), and
    ``tol = 1e-6`` would take millions of transitions in which nothing but that trace
    changes. The run then counts as settled once it is in that tail: with
    ``e_k = max |S_k - S*|`` at ``k = 64, 128, 256, ...`` and the local exponent
    ``p_k = log2(e_{k/2} / e_k)``, when ``p_k > 0`` and ``|p_k - p_{k/2}|`` is below
    :data:`TAIL_EXPONENT_TOL`: from there on the state follows a power-law decay, which has
    no extremum, so every optimum of the curves lies inside the run. The note gives ``p``,
    ``e_k`` and how many transitions ``tol`` would take (``k (e_k / tol)^(1/p)``).

    Returns
    -------
    (steps, settled, note) : the number of transitions, whether the scene settled within
        :data:`markovmix.engine.march.SETTLE_MAX` of them, and a note saying how it was decided
    """
    from markovmix.errors import SteadyStateError
    from markovmix.solvers.steady import solve_steady

    c = compile_scene(as_scene(scene))
    n = resolve_substeps(c.bound, substeps)
    try:
        target = solve_steady(as_scene(scene), substeps=n, backend=backend).state[None]
        how = f"within {tol:g} of the steady state"
    except SteadyStateError:
        target = None
        how = f"changing by less than {tol:g} over a chunk of transitions (no steady state)"
    if target is not None and c.d == 0 and c.state.ndim == 2:
        return _settle_sorted(c, target, n, tol, backend)
    k, ok = settle(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        target,
        tol=tol,
        substeps=n,
        backend=backend,
        rule=c.rule,
    )
    if not ok:
        return k, False, f"steps auto: not settled after {k} transitions; the run stops there"
    return k, True, f"steps auto: {k} transitions, every fraction {how}"


def _settle_sorted(
    c: Compiled, target: np.ndarray, n: int, tol: float, backend: Backend
) -> tuple[int, bool, str]:
    """:func:`settling_steps` at ``d = 0`` towards the sorted layering ``target`` (1, N, m):
    chunks that double the transitions done, until within ``tol`` or in the algebraic tail."""
    from markovmix.engine import march as engine

    limit = engine.SETTLE_MAX  # read here, so that a caller (a test) can lower it
    S = np.array(c.state[None], dtype=np.float64)
    done = 0
    errors: list[float] = []  # e_k at k = 64, 128, 256, ...
    while done < limit:
        chunk = min(max(64, done), limit - done)
        S = march(
            S,
            c.nu[None],
            np.array([0.0]),
            chunk,
            substeps=n,
            observe=Observe(sigma=False),
            backend=backend,
            rule=c.rule,
        ).final
        done += chunk
        e = float(np.abs(S - target).max())
        if e <= tol:
            how = f"every fraction within {tol:g} of the steady state"
            return done, True, f"steps auto: {done} transitions, {how}"
        if chunk != max(64, done - chunk):  # cut short by the limit: not a doubling
            continue
        errors.append(e)
        if len(errors) >= 3:
            p1 = float(np.log2(errors[-3] / errors[-2]))
            p2 = float(np.log2(errors[-2] / e))
            if p2 > 0 and abs(p2 - p1) <= TAIL_EXPONENT_TOL:
                need = done * (e / tol) ** (1 / p2)
                return (
                    done,
                    True,
                    (
                        f"steps auto: {done} transitions; with d = 0 the state approaches the "
                        f"sorted layering algebraically, as k^-{p2:.2f} (largest difference "
                        f"{e:.2g} here, within {tol:g} only after about {need:.2g} transitions), "
                        "a tail without optima"
                    ),
                )
    return done, False, f"steps auto: not settled after {done} transitions; the run stops there"


def simulate(
    scene: SceneLike,
    *,
    steps: int | Literal["auto"] | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: Backend = "auto",
) -> Result:
    """Run a scene for ``steps`` transitions (default: the scene's ``steps``).

    Parameters
    ----------
    scene : a validated :class:`~markovmix.scene.spec.Scene`, or what
        :func:`~markovmix.scene.loaders.as_scene` takes (a built-in name, a path, a dict)
    steps : horizon; ``None`` uses ``scene.steps``; ``"auto"`` runs until the state has
        settled (:func:`settling_steps`), so every minimum of the curves lies inside the run
    store_states : keep the full state history (``Result.states``); off by default
    substeps : ``1`` (the scene's time step), an integer ``n`` or ``"auto"``: each
        transition is ``n`` kernel steps with ``d/n`` and ``nu/n``. This changes the
        model's time step and is stated in the result.
    progress : optional callback with the number of transitions done
    backend : "auto" (default), "numpy" or "numba": the engine's backend
        (:mod:`markovmix.engine.march`); ``Result.backend`` says which one ran

    Raises
    ------
    ValidityError
        The scene leaves the validity region during the run (see docs/numerics.md).
    ResourceError
        The run would not fit in memory, or its times would overflow (checked first).
    """
    scene = as_scene(scene)
    check_progress(progress)  # here, not as a TypeError from inside the run
    store_states = check_flag(store_states, "store_states")
    c = compile_scene(scene)
    if c.schedule is not None:
        return _simulate_schedule(c, steps, store_states, substeps, progress, backend)
    settled = None
    if isinstance(steps, str) and steps == "auto":
        steps, ok, note = settling_steps(scene, substeps=substeps, backend=backend)
        settled = (ok, note)
    k = c.steps if steps is None else _check_steps(steps)
    n_comp, m = c.state.shape[-2:]
    check_run(
        k,
        n_comp,
        m * c.columns,
        store_states=store_states,
        transition_duration=c.transition_duration,
    )
    n = resolve_substeps(c.bound, substeps)
    run = march(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        k,
        grid=grid_of([c], k),
        substeps=n,
        observe=Observe(states="all" if store_states else None, outflow=c.flow is not None),
        check=c.bound / n > 1.0,
        progress=progress,
        names=c.names,
        backend=backend,
        rule=c.rule,
    )
    result = result_of(c, k, run, 0)
    return result if settled is None else result.with_settling(*settled)


def simulate_batch(
    scenes: Sequence[SceneLike] | SceneLike,
    *,
    vary: Mapping[str, ArrayLike] | None = None,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: Backend = "auto",
) -> BatchResult:
    """Advance many scenes of one shape (same N, m and columns) together.

    Equal, scene by scene, to :func:`simulate` on each; ``steps`` defaults to
    the largest of the scenes' horizons and is shared by all. One substep count
    serves the whole batch (``"auto"``: enough for the hardest scene). The scenes are
    compiled as one batch (:func:`~markovmix.scene.compile.compile_batch`) and the
    result keeps the batch's arrays; ``result[i]`` makes member ``i``'s
    :class:`~markovmix.results.chain.Result` when it is asked for
    (:class:`~markovmix.results.batch.BatchResult`).

    Parameters
    ----------
    scenes : the scenes; with ``vary``, one scene
    vary : ``{field: array (B,)}``: the batch is ``B`` variants of the one scene, member
        ``i`` with the ``i``-th value of every field (``dispersion`` and
        ``segregation_rates[a][b]``, by index or by name, as sweeps name them). They are
        validated and compiled as arrays (:func:`~markovmix.scene.batch.compile_variants`),
        the path sweeps and designs take; ``result.values`` keeps the values.

    Raises
    ------
    MarkovmixError
        No scenes, scenes of different shapes or rules, a variant that its scene refuses
        (the message names the variant and the scene's own error), or ``vary`` with a
        list of scenes.
    """
    if vary is not None:
        return _simulate_variants(scenes, vary, steps, store_states, substeps, progress, backend)
    if isinstance(scenes, (SceneBase, str, dict, os.PathLike)):
        raise MarkovmixError(
            f"simulate_batch got a {type(scenes).__name__}, not a list of scenes; give a list, "
            "or one scene with vary={field: values}"
        )
    if not scenes:
        raise MarkovmixError("simulate_batch got no scenes; give at least one")
    check_progress(progress)
    store_states = check_flag(store_states, "store_states")
    batch = compile_batch(as_scenes(scenes))
    scheduled = [s.schedule is not None for s in batch.scenes]
    if any(scheduled):
        if not all(scheduled):
            raise MarkovmixError(
                "a batch needs scenes that all have a schedule or none; run them as two batches"
            )
        members = [batch.member(i) for i in range(len(batch))]
        k = _schedule_steps(members[0], steps)
        _check_schedule_run(members[0], k, store_states, len(members))
        run = march_schedule(
            members, store_states=store_states, substeps=substeps, progress=progress,
            backend=backend,
        )  # fmt: skip
        return BatchResult(batch=batch, steps=k, run=run)
    k = max(s.steps for s in batch.scenes) if steps is None else _check_steps(steps)
    B, n_comp, m = batch.state.shape[0], batch.state.shape[-2], batch.state.shape[-1]
    first = batch.scenes[0]
    check_run(
        k,
        n_comp,
        m * first.columns,
        batch=B,
        store_states=store_states,
        transition_duration=max(s.transition_duration or 0.0 for s in batch.scenes) or None,
    )
    n = resolve_substeps(float(batch.bound.max()), substeps)
    grid = (
        grid_of([batch.member(i) for i in range(B)], k)
        if first.columns > 1 or any(s.flow is not None for s in batch.scenes)
        else None
    )
    names = {tuple(s.component_names) for s in batch.scenes}
    run = march(
        batch.state,
        batch.nu,
        batch.d,
        k,
        grid=grid,
        substeps=n,
        observe=Observe(states="all" if store_states else None, outflow=first.flow is not None),
        check=batch.bound / n > 1.0,
        progress=progress,
        # a validity error names the component where every scene calls it the same
        names=next(iter(names)) if len(names) == 1 else None,
        backend=backend,
        rule=first.rule,
    )
    return BatchResult(batch=batch, steps=k, run=run)


def _simulate_variants(
    scene: Any,
    vary: Mapping[str, ArrayLike],
    steps: int | None,
    store_states: bool,
    substeps: Substeps,
    progress: Callable[[int], None] | None,
    backend: Backend,
) -> BatchResult:
    """:func:`simulate_batch` of the variants of one scene (its ``vary``)."""
    if not isinstance(scene, (SceneBase, str, dict, os.PathLike)):
        raise MarkovmixError(
            "simulate_batch with vary takes one scene, whose fields it varies; got "
            f"{type(scene).__name__}"
        )
    base = as_scene(scene)
    if base.schedule is not None or base.flow is not None or base.columns > 1:
        raise MarkovmixError(
            "simulate_batch with vary varies a closed chain scene; for a schedule, a grid or "
            "a flow give the scenes as a list (Scene.replace makes each)"
        )
    v = compile_variants(base, vary)
    if not v.ok.all():
        i = int(np.flatnonzero(~v.ok)[0])
        said = ", ".join(f"{k} = {float(np.asarray(x)[i])!r}" for k, x in vary.items())
        raise MarkovmixError(
            f"variant {i} ({said}) is not a valid scene: {v.message(i, 'the variant')}"
        )
    k = v.base.steps if steps is None else _check_steps(steps)
    B = v.size
    n_comp, m = v.state.shape
    check_run(k, n_comp, m, batch=B, store_states=store_states,
              transition_duration=v.base.transition_duration)  # fmt: skip
    n = resolve_substeps(float(v.bound.max()), substeps)
    run = march(
        np.broadcast_to(v.state, (B, n_comp, m)),
        v.nu,
        v.d,
        k,
        substeps=n,
        observe=Observe(states="all" if store_states else None),
        check=v.bound / n > 1.0,
        progress=progress,
        names=v.names,
        backend=backend,
        rule=v.base.rule,
    )
    values = {name: np.asarray(x, dtype=float) for name, x in vary.items()}
    return BatchResult(batch=v, steps=k, run=run, values=values)


def _schedule_steps(c: Compiled, steps: int | str | None) -> int:
    """The transitions of a scheduled scene's run: its schedule's total, which ``steps``
    may repeat but not change."""
    total = c.steps
    if steps is None:
        return total
    if isinstance(steps, str):
        raise MarkovmixError(
            f"steps is {steps!r}, but the scene has a schedule, which fixes its length "
            f"({total} transitions); leave steps out, or change the schedule's stages"
        )
    if _check_steps(steps) != total:
        raise MarkovmixError(
            f"steps is {steps}, but the scene's schedule runs {total} transitions; leave steps "
            "out, or change the schedule's stages"
        )
    return total


def _check_schedule_run(c: Compiled, k: int, store_states: bool, batch: int = 1) -> None:
    """The resource check of a scheduled run, as :func:`simulate` makes for one stage."""
    n_comp, m = c.state.shape[-2:]
    check_run(
        k,
        n_comp,
        m * c.columns,
        batch=batch,
        store_states=store_states,
        transition_duration=c.transition_duration,
    )


def _simulate_schedule(
    c: Compiled,
    steps: int | str | None,
    store_states: bool,
    substeps: Substeps,
    progress: Callable[[int], None] | None,
    backend: Backend,
) -> Result:
    """:func:`simulate` of a scene with a schedule: its stages through :func:`march_schedule`."""
    k = _schedule_steps(c, steps)
    _check_schedule_run(c, k, store_states)
    run = march_schedule(
        [c], store_states=store_states, substeps=substeps, progress=progress, backend=backend
    )
    return result_of(c, k, run, 0)


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)


def invert_levels(S: np.ndarray) -> np.ndarray:
    """The bed turned upside down: the level order of every column reversed (states of any
    batch shape ``(..., N, m)``)."""
    return np.ascontiguousarray(S[..., ::-1])


def march_schedule(
    cs: Sequence[Compiled],
    *,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: Backend = "auto",
) -> Run:
    """March compiled scenes with one schedule's structure (the same stages, each of the
    same length) through their stages: a sequence of marches, with the bed turned over
    between them where a stage says so; no loop over transitions of its own.

    The observations are those of one run: sigma (and the states, the outflow and the
    means) after every transition, row ``k`` after ``k`` transitions of the whole schedule;
    at an inversion the stored state is the bed turned over. Each stage's substeps follow
    its own validity bound (``"auto"``), and one backend, chosen for the whole schedule,
    runs every stage.

    Raises
    ------
    MarkovmixError
        The scenes' schedules differ in their stages.
    ValidityError
        A stage leaves the validity region.
    """
    first = cs[0].schedule
    assert first is not None
    shape = [(st.kind, st.steps) for st in first]
    if any([(st.kind, st.steps) for st in (c.schedule or ())] != shape for c in cs):
        raise MarkovmixError(
            "a batch of scheduled scenes needs one schedule: the same stages, of the same "
            "lengths; run the others as their own batch"
        )
    total = sum(st.steps for st in first)
    n_comp, m = cs[0].state.shape[-2:]
    work = total * (1 if substeps == "auto" else int(substeps))
    chosen, notes = resolve_backend(backend, len(cs) * cs[0].columns, n_comp, m, work, cs[0].rule)
    S = np.stack([c.state for c in cs])
    runs: list[Run] = []
    for i, st in enumerate(first):
        if st.kind == "invert":
            S = invert_levels(S)
            if runs and runs[-1].states is not None:  # the stored end is the bed turned over
                runs[-1].states[-1] = invert_levels(runs[-1].states[-1])
            continue
        stages = [c.schedule[i] for c in cs]  # type: ignore[index]
        runs.append(_march_stage(cs, stages, S, substeps, store_states, progress, chosen))
        S = runs[-1].final
    if not runs:  # a schedule of inversions alone: the initial state, observed
        runs.append(_march_stage(cs, [CompiledStage("run", 0)] * len(cs), S, 1,
                                 store_states, None, chosen))  # fmt: skip
    return _joined(runs, S, notes, chosen, total, store_states)


def _march_stage(
    cs: Sequence[Compiled],
    stages: Sequence[CompiledStage],
    S: np.ndarray,
    substeps: Substeps,
    store_states: bool,
    progress: Callable[[int], None] | None,
    backend: Backend,
) -> Run:
    """One stage of a schedule through :func:`~markovmix.engine.march.march`, from ``S``:
    each scene's values where its stage keeps them."""
    st = stages[0]
    n = resolve_substeps(max(s.bound for s in stages), substeps)
    nus = [c.nu if s.nu is None else s.nu for c, s in zip(cs, stages)]
    ds = [c.d if s.nu is None else s.d for c, s in zip(cs, stages)]
    stage_cs = [
        replace(c, nu=nu, d=s.d, lateral=s.lateral, flow=s.flow) if s.nu is not None else c
        for c, s, nu in zip(cs, stages, nus)
    ]
    return march(
        S,
        np.stack(nus),
        np.array(ds),
        st.steps,
        grid=grid_of(stage_cs, st.steps, start=st.start),
        substeps=n,
        observe=Observe(states="all" if store_states else None, outflow=cs[0].flow is not None),
        check=np.array(
            [(s.bound if s.nu is not None else c.bound) / n > 1.0 for c, s in zip(cs, stages)]
        ),  # fmt: skip
        progress=None if progress is None else _offset(progress, st.start),
        names=cs[0].names,
        backend=backend,
        rule=cs[0].rule,
    )


def _joined(
    runs: Sequence[Run],
    final: np.ndarray,
    notes: tuple[str, ...],
    backend: Backend,
    total: int,
    store_states: bool,
) -> Run:
    """The stages' runs as one: their rows concatenated, each stage's row 0 (the previous
    stage's end) dropped after the first."""

    def cat(name: str, drop: int = 1) -> np.ndarray | None:
        parts = [getattr(r, name) for r in runs]
        if parts[0] is None:
            return None
        return np.concatenate([parts[0]] + [p[drop:] for p in parts[1:]])

    return Run(
        sigma=cat("sigma"),
        final=final,
        states=cat("states"),
        state_steps=np.arange(total + 1) if store_states else np.empty(0, np.int64),
        backend=backend,
        substeps=max(r.substeps for r in runs),
        notes=tuple(dict.fromkeys(notes + sum((r.notes for r in runs), ()))),
        outflow=cat("outflow", drop=0),
        means=cat("means"),
    )


def _offset(progress: Callable[[int], None], start: int) -> Callable[[int], None]:
    """``progress`` of a stage that begins at transition ``start`` of the schedule."""
    return lambda k: progress(start + k)
