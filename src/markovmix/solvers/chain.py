"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and hand the arrays to the engine (:func:`markovmix.engine.march.march`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import SETTLE_TOL, Observe, Run, march, resolve_substeps, settle
from markovmix.errors import MarkovmixError
from markovmix.io.limits import check_run
from markovmix.measures.observables import sigma_mixture
from markovmix.results.chain import Result
from markovmix.scene.compile import Compiled, compile_scene
from markovmix.scene.loaders import SceneLike, as_scene, as_scenes

Substeps = int | Literal["auto"]


def rule_notes(rules: Iterable[str]) -> list[str]:
    """The note of each exchange rule other than the paper's (whose results say nothing new)."""
    return [
        f"{r} exchange rule, not the paper's proportional fill (docs/model.md)"
        for r in sorted(set(rules))
        if r != "proportional"
    ]


def _result(c: Compiled, steps: int, run: Run, i: int) -> Result:
    notes = []
    # a decimal file such as 0.1 + 0.2 + 0.7 misses 1 by an ulp or two: rescaled, recorded in
    # Result.cell_sum_deviation, but not worth a note
    if c.cell_sum_deviation > 8 * np.finfo(float).eps:
        notes.append(
            f"initial state normalised: cells summed to 1 within {c.cell_sum_deviation:.3g} "
            "and were rescaled"
        )
    n = run.substeps
    if n != 1:
        notes.append(f"{n} substeps per transition with d/{n} and rates/{n}")
    notes.extend(rule_notes([c.rule]))
    notes.extend(run.notes)
    assert run.sigma is not None
    sig = run.sigma[:, i]
    return Result(
        scene_name=c.name,
        components=c.names,
        steps=steps,
        sigma=sig,
        sigma_mixture=sigma_mixture(sig),
        final_state=run.final[i],
        states=None if run.states is None else run.states[:, i],
        substeps=n,
        cell_sum_deviation=c.cell_sum_deviation,
        transition_duration=c.transition_duration,
        time_unit=c.time_unit,
        notes=tuple(notes),
        backend=run.backend,
        # the chain keeps each component's volume, so the initial means are the means
        means=c.state.sum(axis=1) / c.state.shape[1],
        depth=None
        if c.height is None
        else (np.arange(c.state.shape[-1]) + 0.5) * (c.height / c.state.shape[-1]),
        length_unit=c.length_unit,
    )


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
    c = compile_scene(scene)
    settled = None
    if isinstance(steps, str) and steps == "auto":
        steps, ok, note = settling_steps(scene, substeps=substeps, backend=backend)
        settled = (ok, note)
    k = c.steps if steps is None else _check_steps(steps)
    check_run(
        k, *c.state.shape, store_states=store_states, transition_duration=c.transition_duration
    )
    n = resolve_substeps(c.bound, substeps)
    run = march(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        k,
        substeps=n,
        observe=Observe(states="all" if store_states else None),
        check=c.bound / n > 1.0,
        progress=progress,
        names=c.names,
        backend=backend,
        rule=c.rule,
    )
    result = _result(c, k, run, 0)
    return result if settled is None else result.with_settling(*settled)


def simulate_batch(
    scenes: Sequence[SceneLike],
    *,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: Backend = "auto",
) -> list[Result]:
    """Advance many scenes of one shape (same N and m) together.

    Equal, scene by scene, to :func:`simulate` on each; ``steps`` defaults to
    the largest of the scenes' horizons and is shared by all. One substep count
    serves the whole batch (``"auto"``: enough for the hardest scene).
    """
    if not scenes:
        raise MarkovmixError("simulate_batch got no scenes; give at least one")
    cs = [compile_scene(s) for s in as_scenes(scenes)]
    shapes = {c.state.shape for c in cs}
    if len(shapes) != 1:
        raise MarkovmixError(
            "a batch needs scenes of one shape (N components, m cells); "
            f"got shapes {sorted(shapes)}"
        )
    rules = sorted({c.rule for c in cs})
    if len(rules) != 1:
        raise MarkovmixError(
            f"a batch needs scenes of one rule; got rules {rules}: run each rule as its own batch"
        )
    k = max(c.steps for c in cs) if steps is None else _check_steps(steps)
    check_run(
        k,
        *cs[0].state.shape,
        batch=len(cs),
        store_states=store_states,
        transition_duration=max(c.transition_duration or 0.0 for c in cs) or None,
    )
    n = resolve_substeps(max(c.bound for c in cs), substeps)
    run = march(
        np.stack([c.state for c in cs]),
        np.stack([c.nu for c in cs]),
        np.array([c.d for c in cs]),
        k,
        substeps=n,
        observe=Observe(states="all" if store_states else None),
        progress=progress,
        # a validity error names the component where every scene calls it the same
        names=cs[0].names if len({c.names for c in cs}) == 1 else None,
        backend=backend,
        rule=rules[0],
    )
    return [_result(c, k, run, i) for i, c in enumerate(cs)]


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)
