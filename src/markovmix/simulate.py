"""The facade: run scenes, get results.

``simulate(scene)`` runs one scene; ``simulate_batch(scenes)`` advances many
scenes of one shape (N, m) together along a batch axis. Both compile the
specs once and march the kernel on plain arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .compile import Compiled, compile_scene
from .errors import MarkovmixError, ValidityError
from .kernel import displaceable, rebalance, step, validity_bound
from .observables import optimum, sigma, sigma_mixture
from .limits import check_run
from .spec import Scene, as_scene, as_scenes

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


def resolve_substeps(bound: float, substeps: Substeps) -> int:
    """Number of substeps: an integer >= 1 as given, or for ``"auto"`` the smallest
    ``n`` with ``bound / n <= 1`` (each substep uses ``d/n`` and ``nu/n``)."""
    if substeps == "auto":
        return max(1, math.ceil(bound * (1 - 1e-15)))
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise MarkovmixError(f"substeps is {substeps!r}; give a positive integer or 'auto'")
    return int(substeps)


def march(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    steps: int,
    *,
    substeps: int = 1,
    store_states: bool = False,
    check: bool | None = None,
    progress: Callable[[int], None] | None = None,
    names: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """March the kernel on arrays with a batch axis.

    After every kernel step :func:`~markovmix.kernel.rebalance` puts each
    component back to its initial total and each cell back to 1, so rounding
    does not accumulate over long runs (a change at ulp level per step).

    Parameters
    ----------
    S0 : array (B, N, m); nu : array (B, N, N); d : array (B,)
    steps : transitions to run; each is ``substeps`` kernel steps with ``d/n``, ``nu/n``
    check : run-time validity checks; default: only where :func:`validity_bound` > 1
    progress : called with the number of transitions done, every few hundred
    names : component names, used in the message of a :class:`ValidityError`

    Returns
    -------
    sigma : array (steps+1, B, N)
    final : array (B, N, m)
    states : array (steps+1, B, N, m) or None

    Raises
    ------
    ValidityError
        A probability left [0, 1] (only when checking).
    """
    S = np.array(S0, dtype=float)
    nu_s = np.asarray(nu, dtype=float) / substeps
    d_s = np.asarray(d, dtype=float).reshape(-1, 1, 1) / substeps
    # from the scene's own rates: nu/n may underflow to 0 for a denormal rate, and
    # must not change which components are displaceable
    lift = displaceable(np.asarray(nu, dtype=float)).astype(float)[..., None]
    totals = S.sum(axis=-1, keepdims=True)
    if check is None:
        check = bool(np.any(validity_bound(nu_s, d_s[:, 0, 0]) > 1.0))
    sig = np.empty((steps + 1,) + S.shape[:-1])
    sig[0] = sigma(S)
    states = None
    if store_states:
        states = np.empty((steps + 1,) + S.shape)
        states[0] = S
    every = 256
    for k in range(1, steps + 1):
        for _ in range(substeps):
            S, bad = step(S, nu_s, d_s, lift, check)
            if bad is not None:
                raise _validity_error(bad, k, substeps, names)
            S = rebalance(S, totals)
        sig[k] = sigma(S)
        if states is not None:
            states[k] = S
        if progress is not None and k % every == 0:
            progress(k)
    if progress is not None:
        progress(steps)
    return sig, S, states


def _validity_error(bad: Any, k: int, substeps: int,
                    names: Sequence[str] | None = None) -> ValidityError:
    where = f"transition {k}, cell {bad.cell} (0 = top)"
    if bad.batch:
        where = f"scene {bad.batch} of the batch, " + where
    who = None
    if bad.component is not None:
        who = f"component {bad.component}"
        if names is not None and bad.component < len(names):
            who += f" ({names[bad.component]})"
    if bad.what == "diagonal":
        msg = (
            f"{where}, {who}: the stay probability P[{bad.cell},{bad.cell}] "
            f"= 1 - (up) - (down) is {bad.value:.3g} < 0"
        )
    elif who is not None:
        msg = (
            f"{where}, {who}: the upward fill into cell {bad.cell - 1} takes more displaceable "
            f"volume than cell {bad.cell} holds after stage 1 and would leave this component "
            f"a fraction of {bad.value:.3g} < 0"
        )
    else:
        msg = (
            f"{where}: cell {bad.cell} holds no displaceable component after stage 1, so the "
            f"void of {-bad.value:.3g} left in cell {bad.cell - 1} cannot be filled"
        )
    msg += (
        f" ({substeps} substep(s) per transition). Fix: a smaller transition duration "
        "(smaller dispersion and segregation_rates), or substeps='auto' (CLI: --substeps auto), "
        "which splits each transition into n substeps with d/n and nu/n."
    )
    return ValidityError(msg, transition=k, cell=bad.cell, component=bad.component,
                         value=bad.value, batch=bad.batch)


def _result(c: Compiled, steps: int, sig: np.ndarray, final: np.ndarray,
            states: np.ndarray | None, n: int) -> Result:
    notes = []
    # a decimal file such as 0.1 + 0.2 + 0.7 misses 1 by an ulp or two: rescaled, recorded in
    # Result.normalization, but not worth a note
    if c.normalization > 8 * np.finfo(float).eps:
        notes.append(
            f"initial state normalised: cells summed to 1 within {c.normalization:.3g} and were rescaled"
        )
    if n != 1:
        notes.append(f"{n} substeps per transition with d/{n} and rates/{n}")
    return Result(
        scene=c.name,
        components=c.names,
        steps=steps,
        sigma=sig,
        sigma_mixture=sigma_mixture(sig),
        final_state=final,
        states=states,
        substeps=n,
        normalization=c.normalization,
        transition_duration=c.transition_duration,
        time_unit=c.time_unit,
        notes=tuple(notes),
    )


def simulate(
    scene: Scene,
    *,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
) -> Result:
    """Run a scene for ``steps`` transitions (default: the scene's ``steps``).

    Parameters
    ----------
    scene : a validated :class:`~markovmix.spec.Scene`, or what
        :func:`~markovmix.spec.as_scene` takes (a built-in name, a path, a dict)
    steps : horizon; ``None`` uses ``scene.steps``
    store_states : keep the full state history (``Result.states``); off by default
    substeps : ``1`` (the scene's time step), an integer ``n`` or ``"auto"``: each
        transition is ``n`` kernel steps with ``d/n`` and ``nu/n``. This changes the
        model's time step and is stated in the result.
    progress : optional callback with the number of transitions done

    Raises
    ------
    ValidityError
        The scene leaves the validity region during the run (see docs/numerics.md).
    ResourceError
        The run would not fit in memory, or its times would overflow (checked first).
    """
    c = compile_scene(as_scene(scene))
    k = c.steps if steps is None else _check_steps(steps)
    check_run(k, *c.state.shape, store_states=store_states, transition_duration=c.transition_duration)
    n = resolve_substeps(c.bound, substeps)
    sig, final, states = march(
        c.state[None], c.nu[None], np.array([c.d]), k,
        substeps=n, store_states=store_states, progress=progress, names=c.names,
    )
    return _result(c, k, sig[:, 0], final[0], None if states is None else states[:, 0], n)


def simulate_batch(
    scenes: Sequence[Scene],
    *,
    steps: int | None = None,
    store_states: bool = False,
    substeps: Substeps = 1,
    progress: Callable[[int], None] | None = None,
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
    k = max(c.steps for c in cs) if steps is None else _check_steps(steps)
    check_run(k, *cs[0].state.shape, batch=len(cs), store_states=store_states,
              transition_duration=max(c.transition_duration or 0.0 for c in cs) or None)
    n = resolve_substeps(max(c.bound for c in cs), substeps)
    sig, final, states = march(
        np.stack([c.state for c in cs]), np.stack([c.nu for c in cs]),
        np.array([c.d for c in cs]), k, substeps=n, store_states=store_states, progress=progress,
    )
    return [
        _result(c, k, sig[:, i], final[i], None if states is None else states[:, i], n)
        for i, c in enumerate(cs)
    ]


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise MarkovmixError(f"steps is {steps!r}; give a non-negative integer")
    return int(steps)
