"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and hand the arrays to the engine (:func:`markovmix.engine.march`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from .compile import Compiled, compile_scene
from .engine import SETTLE_TOL, Observe, Run, march, resolve_substeps, settle
from .errors import MarkovmixError
from .limits import check_run
from .observables import optimum_details, sigma_mixture
from .quality import DEFAULT_TOLERANCE, Quality, quality
from .spec import Scene, as_scene, as_scenes

Substeps = int | Literal["auto"]


@dataclass(frozen=True, repr=False)
class Result:
    """What a run produced.

    Attributes
    ----------
    scene, components : the scene's name and its component names
    steps : number of transitions run
    sigma : array (steps+1, N); row ``k`` is after ``k`` transitions (row 0: initial)
    sigma_mixture : array (steps+1,)
    final_state : array (N, m)
    states : array (steps+1, N, m) or None (only when asked for)
    substeps : substeps per transition (1: the scene's own time step)
    normalization : largest ``|cell sum - 1|`` of the initial state before it was
        normalised (0.0: it was exact)
    transition_duration, time_unit : physical time of one transition, if the scene gives it
    means : array (N,), each component's mean fraction over the cells (constant in time:
        the chain conserves every component's volume); None: taken from ``final_state``
    depth : array (m,), the depth of each cell's centre below the top of the bed, when the
        scene gives its height (a physical scene); else None
    length_unit : the unit of ``depth``, or None
    backend : the engine's backend that ran ("numpy" or "numba")
    notes : what a user should know about how the run was made
    """

    scene: str
    components: tuple[str, ...]
    steps: int
    sigma: np.ndarray
    sigma_mixture: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None = None
    substeps: int = 1
    normalization: float = 0.0
    transition_duration: float | None = None
    time_unit: str = "s"
    notes: tuple[str, ...] = field(default_factory=tuple)
    backend: str = "numpy"
    means: np.ndarray | None = None
    depth: np.ndarray | None = None
    length_unit: str | None = None
    settled: bool = False

    def with_settling(self, settled: bool, note: str) -> Result:
        """This result as the run of ``steps="auto"``: ``settled`` and how it was decided."""
        return replace(self, settled=settled, notes=self.notes + (note,))

    @property
    def mean_fractions(self) -> np.ndarray:
        """Array (N,): each component's mean fraction ``p_a = mean_j S[a, j]``."""
        if self.means is not None:
            return np.asarray(self.means, dtype=float)
        return np.asarray(self.final_state, dtype=float).mean(axis=1)

    def measure(self, name: str = "sigma", *, tolerance: float = DEFAULT_TOLERANCE,
                spec: Mapping[str, float] | None = None,
                weights: Mapping[str, float] | None = None,
                particles: float | None = None) -> Quality:
        """The run seen through a measure of mixing quality, with its optima.

        Parameters
        ----------
        name : ``"sigma"`` (the default, the paper's), ``"rsd"``, ``"intensity"``
            (Danckwerts) or ``"lacey"``; see :func:`markovmix.observables.measure_components`
        tolerance : relative width of the window around each optimum (default 5 %)
        spec : thresholds by component name on this measure; the result then has the
            windows in which all specified components meet them and the minimax compromise
        weights : without ``spec``, weights by component name for a weighted compromise
            (components not named weigh 0)
        particles : Lacey's number of particles per cell (> 1); None: random variance 0

        Raises
        ------
        MarkovmixError
            An unknown measure or component, or a value out of range.
        """
        return quality(self.sigma, self.mean_fractions, self.components, name,
                       tolerance=tolerance, spec=spec, weights=weights, particles=particles,
                       transition_duration=self.transition_duration, time_unit=self.time_unit,
                       settled=self.settled)

    @property
    def optimum_mixture(self) -> int:
        """Transitions after which the whole mixture is most homogeneous (min sigma; the
        first one on ties, see :func:`markovmix.observables.optimum_details`)."""
        return int(optimum_details(self.sigma_mixture)["global"])

    @property
    def optimum_components(self) -> dict[str, int]:
        """Per component: transitions after which its own sigma is smallest."""
        return {n: int(optimum_details(self.sigma[:, a])["global"])
                for a, n in enumerate(self.components)}

    @property
    def optimum(self) -> dict[str, Any]:
        return {"mixture": self.optimum_mixture, "components": self.optimum_components}

    @property
    def time(self) -> np.ndarray | None:
        """Physical time of rows 0..steps, or None when the scene has no transition duration."""
        if self.transition_duration is None:
            return None
        return np.arange(self.steps + 1) * self.transition_duration

    def step_at(self, t: float) -> int:
        """The transition nearest to time ``t`` (in ``time_unit``; a transition number when
        the scene has no transition duration).

        Raises
        ------
        MarkovmixError
            ``t`` is not a finite number in ``[0, steps]`` transitions.
        """
        dt = 1.0 if self.transition_duration is None else self.transition_duration
        k = round(t / dt) if math.isfinite(t) else -1
        if not 0 <= k <= self.steps:
            unit = "transitions" if self.transition_duration is None else self.time_unit
            raise MarkovmixError(f"time {t!r} is outside the run (0 to {self.steps * dt:g} "
                                 f"{unit}); give a time inside it or run longer")
        return int(k)

    def to_dict(self, quality: Quality | None = None) -> dict[str, Any]:
        """JSON-ready dict with the keys of ``markovmix run --output``; ``quality``
        (default: ``self.measure()``, sigma) adds ``measure``, ``measure_values``,
        ``measure_mixture``, ``optimum_details`` and, with a spec or weights, the windows
        and the compromise; ``optimum`` is on that measure."""
        q = self.measure() if quality is None else quality
        out: dict[str, Any] = {
            "scene": self.scene,
            "steps": self.steps,
            "components": list(self.components),
            "sigma": self.sigma.tolist(),
            "sigma_mixture": self.sigma_mixture.tolist(),
            "final_state": self.final_state.tolist(),
            "backend": self.backend,
        }
        out.update(q.to_dict())
        if self.states is not None:
            out["states"] = self.states.tolist()
        if self.substeps != 1:
            out["substeps"] = self.substeps
        if self.normalization:
            out["normalization"] = self.normalization
        if self.transition_duration is not None:
            out["transition_duration"] = self.transition_duration
            out["time_unit"] = self.time_unit
        if self.depth is not None:
            out["depth"] = self.depth.tolist()
            out["length_unit"] = self.length_unit
        if self.notes or q.notes:
            out["notes"] = list(self.notes + q.notes)
        return out

    def to_dataframe(self, what: Literal["sigma", "states"] = "sigma") -> Any:
        """pandas DataFrame of the sigma curves or (``what="states"``) the tidy state
        table; pandas is imported only here (see :func:`markovmix.export.to_dataframe`)."""
        from .export import to_dataframe

        return to_dataframe(self, what)

    def to_xarray(self) -> Any:
        """xarray Dataset of the result; xarray is imported only here
        (see :func:`markovmix.export.to_xarray`)."""
        from .export import to_xarray

        return to_xarray(self)

    def _header(self) -> str:
        return (f"scene {self.scene}: {len(self.components)} components, "
                f"{self.final_state.shape[1]} cells, {self.steps} transitions")

    def summary(self, quality: Quality | None = None) -> str:
        """A few lines for a human: on ``quality``'s measure (default: sigma), the optimum
        of the whole mixture and of each component, the first local optimum where it
        differs, the window within the tolerance, a spec and its compromise, and notes."""
        q = self.measure() if quality is None else quality
        lines = [self._header(), *q.lines()]
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"<Result {self.scene!r}: {len(self.components)} components, "
                f"{self.final_state.shape[1]} cells, {self.steps} transitions, "
                f"optimum {self.optimum_mixture}>")

    def _repr_html_(self) -> str:
        import html

        notes = "".join(f"<br>note: {html.escape(n)}" for n in self.notes)
        return (f"<p><b>{html.escape(self._header())}</b>{notes}</p>"
                + self.measure()._repr_html_())


def _result(c: Compiled, steps: int, run: Run, i: int) -> Result:
    notes = []
    # a decimal file such as 0.1 + 0.2 + 0.7 misses 1 by an ulp or two: rescaled, recorded in
    # Result.normalization, but not worth a note
    if c.normalization > 8 * np.finfo(float).eps:
        notes.append(
            f"initial state normalised: cells summed to 1 within {c.normalization:.3g} and were rescaled"
        )
    n = run.substeps
    if n != 1:
        notes.append(f"{n} substeps per transition with d/{n} and rates/{n}")
    if c.rule != "proportional":  # results of the paper's rule say nothing new
        notes.append(f"{c.rule} exchange rule, not the paper's proportional fill (docs/model.md)")
    notes.extend(run.notes)
    assert run.sigma is not None
    sig = run.sigma[:, i]
    return Result(
        scene=c.name,
        components=c.names,
        steps=steps,
        sigma=sig,
        sigma_mixture=sigma_mixture(sig),
        final_state=run.final[i],
        states=None if run.states is None else run.states[:, i],
        substeps=n,
        normalization=c.normalization,
        transition_duration=c.transition_duration,
        time_unit=c.time_unit,
        notes=tuple(notes),
        backend=run.backend,
        # the chain keeps each component's volume, so the initial means are the means
        means=c.state.sum(axis=1) / c.state.shape[1],
        depth=None if c.height is None else
        (np.arange(c.state.shape[-1]) + 0.5) * (c.height / c.state.shape[-1]),
        length_unit=c.length_unit,
    )


def settling_steps(scene: Scene, *, substeps: Substeps = 1, tol: float = SETTLE_TOL,
                   backend: str = "auto") -> tuple[int, bool, str]:
    """Transitions after which ``scene`` has settled: what ``steps="auto"`` runs.

    The target is the chain's steady state (:func:`markovmix.steady.solve_steady`, at the
    same substeps); the scene is marched until every fraction is within ``tol`` of it
    (:func:`markovmix.engine.settle`). Without a steady state (``d = 0`` with a pair of
    components that never separates, or Newton failing) the run stops when one chunk of
    transitions changes no fraction by more than ``tol``.

    Returns
    -------
    (steps, settled, note) : the number of transitions, whether the scene settled within
        :data:`markovmix.engine.SETTLE_MAX` of them, and a note saying how it was decided
    """
    from .steady import SteadyStateError, solve_steady

    c = compile_scene(as_scene(scene))
    n = resolve_substeps(c.bound, substeps)
    try:
        target = solve_steady(as_scene(scene), substeps=n, backend=backend).state[None]
        how = f"within {tol:g} of the steady state"
    except SteadyStateError:
        target = None
        how = f"changing by less than {tol:g} over a chunk of transitions (no steady state)"
    k, ok = settle(c.state[None], c.nu[None], np.array([c.d]), target, tol=tol, substeps=n,
                   backend=backend)
    if not ok:
        return k, False, f"steps auto: not settled after {k} transitions; the run stops there"
    return k, True, f"steps auto: {k} transitions, every fraction {how}"


def simulate(
    scene: Scene,
    *,
    steps: int | Literal["auto"] | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: str = "auto",
) -> Result:
    """Run a scene for ``steps`` transitions (default: the scene's ``steps``).

    Parameters
    ----------
    scene : a validated :class:`~markovmix.spec.Scene`, or what
        :func:`~markovmix.spec.as_scene` takes (a built-in name, a path, a dict)
    steps : horizon; ``None`` uses ``scene.steps``; ``"auto"`` runs until the state has
        settled (:func:`settling_steps`), so every minimum of the curves lies inside the run
    store_states : keep the full state history (``Result.states``); off by default
    substeps : ``1`` (the scene's time step), an integer ``n`` or ``"auto"``: each
        transition is ``n`` kernel steps with ``d/n`` and ``nu/n``. This changes the
        model's time step and is stated in the result.
    progress : optional callback with the number of transitions done
    backend : "auto" (default), "numpy" or "numba": the engine's backend
        (:mod:`markovmix.engine`); ``Result.backend`` says which one ran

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
    check_run(k, *c.state.shape, store_states=store_states, transition_duration=c.transition_duration)
    n = resolve_substeps(c.bound, substeps)
    run = march(c.state[None], c.nu[None], np.array([c.d]), k, substeps=n,
                observe=Observe(states="all" if store_states else None),
                check=c.bound / n > 1.0, progress=progress, names=c.names, backend=backend,
                rule=c.rule)
    result = _result(c, k, run, 0)
    return result if settled is None else result.with_settling(*settled)


def simulate_batch(
    scenes: Sequence[Scene],
    *,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: str = "auto",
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
            f"a batch needs scenes of one shape (N components, m cells); got shapes {sorted(shapes)}"
        )
    rules = sorted({c.rule for c in cs})
    if len(rules) != 1:
        raise MarkovmixError(f"a batch needs scenes of one rule; got rules {rules}: run each "
                             "rule as its own batch")
    k = max(c.steps for c in cs) if steps is None else _check_steps(steps)
    check_run(k, *cs[0].state.shape, batch=len(cs), store_states=store_states,
              transition_duration=max(c.transition_duration or 0.0 for c in cs) or None)
    n = resolve_substeps(max(c.bound for c in cs), substeps)
    run = march(np.stack([c.state for c in cs]), np.stack([c.nu for c in cs]),
                np.array([c.d for c in cs]), k, substeps=n,
                observe=Observe(states="all" if store_states else None), progress=progress,
                backend=backend, rule=rules[0])
    return [_result(c, k, run, i) for i, c in enumerate(cs)]


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)
