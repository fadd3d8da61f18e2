"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and hand the arrays to the engine (:func:`markovmix.engine.march.march`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np

from markovmix.arguments import Backend, check_flag, check_progress
from markovmix.engine.march import SETTLE_TOL, Grid, Observe, march, resolve_substeps, settle
from markovmix.errors import MarkovmixError
from markovmix.io.limits import check_run
from markovmix.results.batch import BatchResult
from markovmix.results.chain import Result, result_of, rule_notes  # noqa: F401 - studies use it
from markovmix.scene.compile import Compiled, compile_batch, compile_scene
from markovmix.scene.loaders import SceneLike, as_scene, as_scenes

Substeps = int | Literal["auto"]


def grid_of(cs: Sequence[Compiled], steps: int) -> Grid | None:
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
    rows = [f.rows(steps) for f in flows if f is not None]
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


def settling_steps(
    scene: SceneLike, *, substeps: Substeps = 1, tol: float = SETTLE_TOL, backend: Backend = "auto"
) -> tuple[int, bool, str]:
    """Transitions after which ``scene`` has settled: what ``steps="auto"`` runs.

    The target is the chain's steady state (:func:`markovmix.solvers.steady.solve_steady`, at the
    same substeps); the scene is marched until every fraction is within ``tol`` of it
    (:func:`markovmix.engine.march.settle`). Without a steady state (``d = 0`` with a pair of
    components that never separates, or Newton failing) the run stops when one chunk of
    transitions changes no fraction by more than ``tol``.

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
    scenes: Sequence[SceneLike],
    *,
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
    """
    if not scenes:
        raise MarkovmixError("simulate_batch got no scenes; give at least one")
    check_progress(progress)
    store_states = check_flag(store_states, "store_states")
    batch = compile_batch(as_scenes(scenes))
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


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)
