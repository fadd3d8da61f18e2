"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and hand the arrays to the engine (:func:`markovmix.engine.march`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .compile import Compiled, compile_scene
from .engine import Observe, Run, march, resolve_substeps
from .errors import MarkovmixError
from .observables import optimum, sigma_mixture
from .spec import Scene

Substeps = int | Literal["auto"]


@dataclass(frozen=True)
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

    @property
    def optimum_mixture(self) -> int:
        """Transitions after which the whole mixture is most homogeneous (argmin sigma)."""
        return int(optimum(self.sigma_mixture))

    @property
    def optimum_components(self) -> dict[str, int]:
        """Per component: transitions after which its own sigma is smallest."""
        return {n: int(k) for n, k in zip(self.components, optimum(self.sigma))}

    @property
    def optimum(self) -> dict[str, Any]:
        return {"mixture": self.optimum_mixture, "components": self.optimum_components}

    @property
    def time(self) -> np.ndarray | None:
        """Physical time of rows 0..steps, or None when the scene has no transition duration."""
        if self.transition_duration is None:
            return None
        return np.arange(self.steps + 1) * self.transition_duration

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the keys of ``markovmix run --output``."""
        out: dict[str, Any] = {
            "scene": self.scene,
            "steps": self.steps,
            "components": list(self.components),
            "sigma": self.sigma.tolist(),
            "sigma_mixture": self.sigma_mixture.tolist(),
            "optimum": self.optimum,
            "final_state": self.final_state.tolist(),
            "backend": self.backend,
        }
        if self.states is not None:
            out["states"] = self.states.tolist()
        if self.substeps != 1:
            out["substeps"] = self.substeps
        if self.normalization:
            out["normalization"] = self.normalization
        if self.transition_duration is not None:
            out["transition_duration"] = self.transition_duration
            out["time_unit"] = self.time_unit
        if self.notes:
            out["notes"] = list(self.notes)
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

    def summary(self) -> str:
        """A few lines for a human: optima and minimum sigma, mixture and per component."""

        def when(k: int) -> str:
            if self.transition_duration is None:
                return f"{k} transitions"
            return f"{k} transitions ({k * self.transition_duration:g} {self.time_unit})"

        k = self.optimum_mixture
        lines = [
            f"scene {self.scene}: {len(self.components)} components, "
            f"{self.final_state.shape[1]} cells, {self.steps} transitions",
            f"  whole mixture: optimum after {when(k)}, "
            f"sigma min {self.sigma_mixture[k]:.6g} (initial {self.sigma_mixture[0]:.6g}, "
            f"final {self.sigma_mixture[-1]:.6g})",
        ]
        for a, (name, ka) in enumerate(self.optimum_components.items()):
            lines.append(
                f"  {name}: optimum after {when(ka)}, sigma min {self.sigma[ka, a]:.6g}"
            )
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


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
    )


def simulate(
    scene: Scene,
    *,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
    backend: str = "auto",
) -> Result:
    """Run a scene for ``steps`` transitions (default: the scene's ``steps``).

    Parameters
    ----------
    scene : a validated :class:`~markovmix.spec.Scene`
    steps : horizon; ``None`` uses ``scene.steps``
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
    """
    c = compile_scene(scene)
    k = c.steps if steps is None else _check_steps(steps)
    n = resolve_substeps(c.bound, substeps)
    run = march(c.state[None], c.nu[None], np.array([c.d]), k, substeps=n,
                observe=Observe(states="all" if store_states else None), progress=progress,
                names=c.names, backend=backend)
    return _result(c, k, run, 0)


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
    cs = [compile_scene(s) for s in scenes]
    shapes = {c.state.shape for c in cs}
    if len(shapes) != 1:
        raise MarkovmixError(
            f"a batch needs scenes of one shape (N components, m cells); got shapes {sorted(shapes)}"
        )
    k = max(c.steps for c in cs) if steps is None else _check_steps(steps)
    n = resolve_substeps(max(c.bound for c in cs), substeps)
    run = march(np.stack([c.state for c in cs]), np.stack([c.nu for c in cs]),
                np.array([c.d for c in cs]), k, substeps=n,
                observe=Observe(states="all" if store_states else None), progress=progress,
                backend=backend)
    return [_result(c, k, run, i) for i, c in enumerate(cs)]


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)
