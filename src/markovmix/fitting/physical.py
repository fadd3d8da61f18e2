"""Fitting physical scenes to measurements as they are taken, several experiments at once.

The free parameters are physical: ``dispersion_coefficient`` ``D`` (length^2/time) and
velocities ``segregation_velocities[a][b]`` ``V`` (length/time), shared by every
experiment of the fit (repeats, other loadings, thin-layer runs). See docs/fitting.md.

Model of one experiment (a :class:`~markovmix.scene.physical.PhysicalScene` and its
:class:`~markovmix.fitting.data.DepthMeasurements`) at ``m`` cells, ``dx = H / m``:

- ``model="chain"``: the chain with ``d = D dt / dx^2``, ``nu = V dt / dx`` and a
  ``dt`` fixed for the whole fit (:func:`chain_dt`), marched by the engine, which
  stores the states at the transitions next to the measured times and nothing else.
  When every measured time is a whole multiple of a common spacing ``g``, ``dt = g /
  n`` (the times are hit exactly); otherwise the state at ``t`` in ``[k dt, (k+1) dt]``
  is interpolated linearly, ``S(t) = (1 - w) S_k + w S_{k+1}``, ``w = t / dt - k``.
- ``model="continuous"``: the converged continuum of the chain at ``m`` cells (the ODE
  of :mod:`markovmix.solvers.continuous`), evaluated at exactly the measured times.

A measured layer ``[top, bottom]`` is compared with the model's volume average over it,
``f_model = sum_j W_j S[a, j]``, ``W_j = |[top, bottom] & cell j| / (bottom - top)``, so
the model may have more (or fewer) cells than the measurement.

The fit minimises ``sum_i r_i^2``, ``r_i = (f_model,i - f_i) / s_i`` over all points of
all experiments (``s_i`` the ``sd``; 1 without one: then one common scatter is estimated
from the residuals) within box bounds, by :func:`scipy.optimize.least_squares`. The
Jacobian is by central differences, one batched evaluation per experiment.

Uncertainties:

- linearised: ``cov = s^2 (J^T J)^-1`` (``s^2 = 1`` with ``sd``), standard errors and
  correlations in physical units;
- profile likelihood at 95 %: the set of values ``v`` of one parameter for which the
  sum of squares minimised over the others, ``S_p(v)``, stays below
  ``S_min + chi2_1(0.95)`` (with ``sd``: a likelihood-ratio interval), or
  ``S_min (1 + F_{1, n-p}(0.95) / (n - p))`` without ``sd`` (the scatter estimated);
- the optimum mixing time (the minimum of the whole-mixture sigma of the first
  experiment's scene, refined by :func:`smooth_minimum`) at the fitted
  values, and its 95 % interval from the 2.5 and 97.5 percentiles over parameter sets
  spread as ``N(x_hat, c^2 cov)`` (quasi-random,
  :func:`~markovmix.studies.uncertainty.normal_draws`; kept inside the box), ``c = 1``
  with ``sd`` and ``c = t_{n-p}(0.975) / z(0.975)`` without, so that where the optimum
  time is linear in the parameters the interval is ``t_hat +- c z se(t_hat)``, as the
  linearised intervals are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
from pydantic import ValidationError
from scipy import stats
from scipy.optimize import brentq, least_squares

from markovmix.arguments import Backend, check_seed
from markovmix.engine.kernel import validity_bound
from markovmix.engine.march import Observe, march
from markovmix.errors import FitError, PhysicalSceneError
from markovmix.fitting.data import DepthMeasurements
from markovmix.fitting.model import linear_covariance, profiles
from markovmix.fitting.parameters import Bounds, named_bounds, resolve_entries
from markovmix.measures.observables import sigma, sigma_mixture
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene
from markovmix.solvers.continuous import integrate
from markovmix.studies.uncertainty import normal_draws

MODELS = ("chain", "continuous")
#: Default box of a free parameter: ``[0, DEFAULT_SPAN * start]``.
DEFAULT_SPAN = 4.0
#: Fraction of the largest valid dt the chain uses at the box's upper corner.
SAFETY = 0.9
#: Relative finite-difference steps: the chain is smooth to rounding; the ODE solver's
#: tolerance (:data:`ODE_RTOL`) sets the continuum model's noise floor.
FD_REL = {"chain": 1e-6, "continuous": 1e-4}
ODE_RTOL, ODE_ATOL = 1e-9, 1e-11
#: Two times are "a whole multiple" of the spacing within this relative tolerance.
GRID_TOL = 1e-9
#: Confidence level of the intervals.
LEVEL = 0.95
#: Most transitions a chain fit may march over a scene's duration (each evaluation does).
MAX_FIT_STEPS = 1_000_000
#: Largest sigma history one batch of the optimum-time sampling may hold (bytes).
SIGMA_BYTES = 50_000_000
#: Parameter sets drawn for the optimum time's interval (per model).
N_SAMPLES = {"chain": 512, "continuous": 64}


@dataclass(frozen=True)
class PhysParameter:
    """A free physical parameter: ``dispersion_coefficient`` or one velocity ``[a][b]``."""

    name: str
    a: int = -1
    b: int = -1

    @property
    def is_velocity(self) -> bool:
        return self.a >= 0

    def value(self, scene: PhysicalScene) -> float:
        return float(
            scene.segregation_velocities[self.a][self.b]
            if self.is_velocity
            else scene.dispersion_coefficient
        )

    def unit(self, scene: PhysicalScene) -> str:
        L, T = scene.length_unit, scene.time_unit
        return f"{L}/{T}" if self.is_velocity else f"{L}^2/{T}"


def resolve_physical_free(scene: PhysicalScene, free: Sequence[str]) -> list[PhysParameter]:
    """The free parameters named by ``free``, in order, without repeats.

    Accepted: ``dispersion_coefficient``; ``segregation_velocities`` (every non-zero
    entry ``a < b``); ``segregation_velocities[a][b]`` by index or component name.
    """

    def unknown(raw: str) -> str:
        name = raw.strip()
        chain = name == "dispersion" or name.startswith("segregation_rates")
        return (
            f"unknown free parameter {raw!r} for a physical scene; use "
            "'dispersion_coefficient', 'segregation_velocities' (all non-zero) or one "
            "entry such as 'segregation_velocities[0][2]'"
            + (" (the chain's dispersion and rates follow from these)" if chain else "")
        )

    return resolve_entries(
        free,
        scalar="dispersion_coefficient",
        matrix="segregation_velocities",
        values=scene.segregation_velocities,
        names=scene.component_names,
        make=lambda name, a, b: PhysParameter(name, a, b),
        what=("velocity", "velocities"),
        unknown=unknown,
    )


def _physical_bounds(
    params: Sequence[PhysParameter],
    scene: PhysicalScene,
    bounds: Bounds | None,
) -> tuple[np.ndarray, np.ndarray]:
    groups = {"segregation_velocities"} if any(p.is_velocity for p in params) else set()
    bounds = named_bounds(
        bounds,
        [p.name for p in params],
        groups,
        lambda name: [p.name for p in resolve_physical_free(scene, [name])],
    )
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for i, p in enumerate(params):
        pair = bounds.get(p.name, bounds.get("segregation_velocities") if p.is_velocity else None)
        if pair is None:
            v = p.value(scene)
            if not v > 0:
                raise FitError(
                    f"{p.name} starts at {v:g}, so no default range [0, "
                    f"{DEFAULT_SPAN:g} x start] exists; give --bound "
                    f"{p.name}=LO,HI or a positive start value in the scene"
                )
            pair = (0.0, DEFAULT_SPAN * v)
        try:
            a, b = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise FitError(
                f"bounds of {p.name}: {pair!r} is not a pair of numbers (lo, hi)"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise FitError(
                f"bounds of {p.name}: ({a:g}, {b:g}) must satisfy 0 <= lo < hi, "
                f"finite ({p.unit(scene)})"
            )
        lo[i], hi[i] = a, b
    return lo, hi


def layer_weights(top: np.ndarray, bottom: np.ndarray, height: float, m: int) -> np.ndarray:
    """``W (n, m)``: the share of each measured layer ``[top, bottom]`` in each cell.

    ``W[i, j] = |[top_i, bottom_i] & [j dx, (j+1) dx]| / (bottom_i - top_i)``, so
    ``W @ S[a]`` is the volume average of the cell profile over the layer.
    """
    edges = np.linspace(0.0, height, m + 1)
    lo = np.maximum(top[:, None], edges[None, :-1])
    hi = np.minimum(bottom[:, None], edges[None, 1:])
    return np.clip(hi - lo, 0.0, None) / (bottom - top)[:, None]


def common_spacing(times: np.ndarray) -> float | None:
    """The largest ``g`` of which every positive time is a whole multiple, when the
    smallest positive time or the smallest gap is one (photographs at a fixed interval);
    else None."""
    t = np.unique(times[times > 0])
    if t.size == 0:
        return None
    for g in sorted({float(t[0])} | ({float(np.diff(t).min())} if t.size > 1 else set())):
        q = t / g
        if g > 0 and np.all(np.abs(q - np.round(q)) <= GRID_TOL * np.maximum(q, 1.0)):
            return g
    return None


def _shared_with(g: float, duration: float) -> float | None:
    """The largest spacing of which both ``g`` and ``duration`` are whole multiples, when
    both are ratios of whole numbers up to 10^6 (within :data:`GRID_TOL`); else None."""
    a = Fraction(g).limit_denominator(10**6)
    b = Fraction(duration).limit_denominator(10**6)
    if a <= 0 or b <= 0 or abs(float(a) - g) > GRID_TOL * g:
        return None
    if abs(float(b) - duration) > GRID_TOL * duration:
        return None
    den = a.denominator * b.denominator // math.gcd(a.denominator, b.denominator)
    num = math.gcd(a.numerator * (den // a.denominator), b.numerator * (den // b.denominator))
    return num / den


def chain_dt(
    scene: PhysicalScene, m: int, corner: tuple[float, np.ndarray], times: np.ndarray
) -> tuple[float, str]:
    """The chain's fixed ``dt`` for a fit and how the measured times are met.

    ``dt_lim = SAFETY / validity_bound(V/dx, D/dx^2)`` at the box's upper corner
    ``corner = (D, V)`` (validity is linear in ``dt`` and non-decreasing in ``D`` and
    ``V``, so every parameter set of the box is then valid).

    - An explicit ``dt`` of the scene, at the scene's own cells and below ``dt_lim``, is
      the model the user chose and is kept as it is: the times "hit" where each is a whole
      number of transitions, else they "interpolate".
    - Otherwise, when the times share a spacing ``g``: ``dt = g / ceil(g / dt_lim)``
      ("hit"; from the spacing ``g`` shares with the duration where that costs at most 4
      times the transitions, so that ``dt`` divides the duration); else
      ``dt = duration / ceil(duration / dt_lim)`` ("interpolate"), which divides the
      duration too. A ``dt`` that divides the duration lets the fitted scene carry it
      and run the fitted chain.
    """
    D, V = corner
    dx = scene.dx(m)
    b = float(validity_bound(np.asarray(V) / dx, D / dx / dx))
    if not (math.isfinite(b) and b > 0):
        raise FitError(
            f"{scene.name or 'scene'}: the box's upper corner gives no finite "
            "time step (nothing moves or the rates overflow); check the bounds"
        )
    dt_lim = SAFETY / b
    if scene.dt != "auto" and m == scene.cells and scene.dt <= dt_lim:
        dt = float(scene.dt)
        q = times[times > 0] / dt
        whole = np.all(np.abs(q - np.round(q)) <= GRID_TOL * np.maximum(q, 1.0))
        mode = "hit" if whole else "interpolate"
    else:
        g = common_spacing(times)
        if g is not None:
            dt, mode = g / math.ceil(g / dt_lim * (1 - 1e-12)), "hit"
            # a spacing the duration shares too makes a dt that divides the duration, so
            # that the fitted scene can carry it: worth up to 4 times the transitions
            h = _shared_with(g, scene.duration)
            if h is not None:
                dt_h = h / math.ceil(h / dt_lim * (1 - 1e-12))
                if dt_h >= dt / 4:
                    dt = dt_h
        else:
            n = math.ceil(scene.duration / dt_lim * (1 - 1e-12))
            dt, mode = scene.duration / n, "interpolate"
    if not scene.duration / dt <= MAX_FIT_STEPS:
        raise FitError(
            f"{scene.name or 'scene'}: the box's upper corner (D = {D:.3g}, largest V = "
            f"{float(np.max(V)):.3g}) at {m} cells needs dt = {dt:.3g}, i.e. "
            f"{scene.duration / dt:.3g} transitions over the duration, more than the "
            f"{MAX_FIT_STEPS} a fit may march; lower the upper bounds (--bound) or the cells"
        )
    return dt, mode


class Experiment:
    """One physical scene and its measurements at the fit's resolution: predictions for
    batches of parameter vectors (``predict(X)``, ``X (B, p)`` -> ``(B, n)``)."""

    def __init__(
        self,
        scene: PhysicalScene,
        data: DepthMeasurements,
        params: Sequence[PhysParameter],
        *,
        m: int,
        model: str,
        corner: tuple[float, np.ndarray] | None = None,
        backend: Backend = "auto",
    ) -> None:
        if tuple(scene.component_names) != tuple(data.names) or data.height != scene.height:
            raise FitError(
                f"{data.source}: the measurements were read for another scene; load "
                "them with the scene they belong to"
            )
        self.scene, self.data, self.params, self.m, self.model = scene, data, list(params), m, model
        self.backend = backend
        self.dx = scene.dx(m)
        self.S0 = scene.profile(m)
        self.V0 = np.array(scene.segregation_velocities, dtype=float)
        self.D0 = float(scene.dispersion_coefficient)
        self.W = layer_weights(data.top, data.bottom, scene.height, m)
        self.times = data.times
        self._pos = np.searchsorted(self.times, data.time)
        self.comp = data.component
        self.fraction = data.fraction
        self.weights = 1.0 / data.sd if data.sd is not None else np.ones(data.n)
        self.dt: float | None = None
        self.time_mode = "exact"
        if model == "chain":
            assert corner is not None
            self.dt, self.time_mode = chain_dt(scene, m, corner, self.times)
            q = self.times / self.dt
            k0 = np.floor(q * (1 + 1e-12)).astype(np.int64)
            self._w = np.clip(q - k0, 0.0, 1.0)
            self._w[self._w < 1e-9] = 0.0
            if not np.any(self._w > 0):  # e.g. t = 0 alone: no spacing, but nothing between
                self.time_mode = "hit"
            self._k0 = k0
            self._k1 = k0 + (self._w > 0)
            self.steps = np.unique(np.concatenate([k0, self._k1]))
        self.n_evaluations = 0

    def rates(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physical ``V (B, N, N)`` and ``D (B,)`` for parameter vectors ``X (B, p)``."""
        X = np.atleast_2d(X)
        V = np.broadcast_to(self.V0, (X.shape[0],) + self.V0.shape).copy()
        D = np.full(X.shape[0], self.D0)
        for i, p in enumerate(self.params):
            if p.is_velocity:
                V[:, p.a, p.b] = X[:, i]
            else:
                D[:] = X[:, i]
        return V, D

    def states(self, X: np.ndarray) -> np.ndarray:
        """Model states at the measured times, ``(B, T, N, m)``."""
        V, D = self.rates(X)
        B = V.shape[0]
        self.n_evaluations += B
        if self.model == "chain":
            assert self.dt is not None
            nu, d = V * (self.dt / self.dx), D * (self.dt / self.dx**2)
            P = profiles(
                self.S0, nu, d, self.steps, backend=self.backend, rule=self.scene.rule
            )  # (B, K, N, m)
            i0 = np.searchsorted(self.steps, self._k0)
            i1 = np.searchsorted(self.steps, self._k1)
            w = self._w[None, :, None, None]
            return (1.0 - w) * P[:, i0] + w * P[:, i1]
        out = np.empty((B, self.times.size) + self.S0.shape)
        for b in range(B):  # one ODE solve per parameter set (no chain loop here)
            out[b], _ = integrate(
                self.S0,
                V[b] / self.dx,
                D[b] / self.dx**2,
                self.times,
                rtol=ODE_RTOL,
                atol=ODE_ATOL,
                rule=self.scene.rule,
            )
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Model layer averages at the measured points, ``(B, n)``."""
        P = self.states(X)  # (B, T, N, m)
        rows = P[:, self._pos, self.comp, :]  # (B, n, m)
        return np.einsum("bnm,nm->bn", rows, self.W)

    def sigma_curve(self, X: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """Times ``(T,)`` and whole-mixture sigma over the cells ``(B, T)`` from 0 to
        ``duration`` (the chain: after every transition; the continuum: 401 times)."""
        V, D = self.rates(X)
        if self.model == "chain":
            assert self.dt is not None
            steps = max(2, math.ceil(duration / self.dt))
            nu, d = V * (self.dt / self.dx), D * (self.dt / self.dx**2)
            run = march(
                np.broadcast_to(self.S0, (V.shape[0],) + self.S0.shape),
                nu,
                d,
                steps,
                observe=Observe(sigma=True, states=None),
                backend=self.backend,
                rule=self.scene.rule,
            )
            assert run.sigma is not None
            return np.arange(steps + 1) * self.dt, sigma_mixture(run.sigma).T
        t = np.linspace(0.0, duration, 401)
        out = np.empty((V.shape[0], t.size))
        for b in range(V.shape[0]):
            S, _ = integrate(
                self.S0,
                V[b] / self.dx,
                D[b] / self.dx**2,
                t,
                rtol=ODE_RTOL,
                atol=ODE_ATOL,
                rule=self.scene.rule,
            )
            out[b] = sigma_mixture(sigma(S))
        return t, out


class GlobalModel:
    """The experiments of a global fit: stacked weighted residuals and their Jacobian."""

    def __init__(self, experiments: Sequence[Experiment], lo: np.ndarray, hi: np.ndarray) -> None:
        self.experiments = list(experiments)
        self.lo, self.hi = lo, hi
        self.fraction = np.concatenate([e.fraction for e in experiments])
        self.weights = np.concatenate([e.weights for e in experiments])
        self.h_rel = FD_REL[experiments[0].model]

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        return np.concatenate([e.predict(X) for e in self.experiments], axis=1)

    def residuals_batch(self, X: np.ndarray) -> np.ndarray:
        return (self.predict(X) - self.fraction) * self.weights

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self.residuals_batch(np.asarray(x)[None])[0]

    def ss(self, x: np.ndarray) -> float:
        r = self.residuals(x)
        return float(r @ r)

    def jacobian(self, x: np.ndarray, cols: Sequence[int] | None = None) -> np.ndarray:
        """``dr/dx[cols]``: central differences with ``h_i = h_rel max(|x_i|, 1e-3 span_i)``,
        one-sided (second order) where ``x +- h`` would leave the box; one batched
        evaluation for all columns."""
        x = np.asarray(x, dtype=float)
        cols = list(range(x.size)) if cols is None else list(cols)
        span = self.hi - self.lo
        X = [x]
        plan = []
        for i in cols:
            h = self.h_rel * max(abs(x[i]), 1e-3 * span[i])
            if x[i] + h > self.hi[i]:
                s = -1
            elif x[i] - h < self.lo[i]:
                s = 1
            else:
                s = 0
            a, b = x.copy(), x.copy()
            if s == 0:
                a[i] += h
                b[i] -= h
            else:
                a[i] += s * h
                b[i] += 2 * s * h
            X += [a, b]
            plan.append((s, h))
        R = self.residuals_batch(np.array(X))
        J = np.empty((R.shape[1], len(cols)))
        for c, (s, h) in enumerate(plan):
            ra, rb = R[1 + 2 * c], R[2 + 2 * c]
            J[:, c] = (ra - rb) / (2 * h) if s == 0 else (-3 * R[0] + 4 * ra - rb) / (2 * s * h)
        return J

    def solve(
        self, x0: np.ndarray, fixed: Mapping[int, float] | None = None, max_nfev: int | None = None
    ) -> tuple[np.ndarray, Any]:
        """Least squares over the parameters not in ``fixed`` (index -> value), from ``x0``."""
        fixed = dict(fixed or {})
        x0 = np.clip(np.asarray(x0, dtype=float), self.lo, self.hi)
        for i, v in fixed.items():
            x0[i] = v
        free = [i for i in range(x0.size) if i not in fixed]
        if not free:
            return x0, None

        def full(y: np.ndarray) -> np.ndarray:
            x = x0.copy()
            x[free] = y
            return x

        lo, hi = self.lo[free], self.hi[free]
        scale = np.maximum(np.abs(x0[free]), 1e-3 * (hi - lo))
        sol = least_squares(
            lambda y: self.residuals(full(y)),
            x0[free],
            jac=lambda y: self.jacobian(full(y), free),
            bounds=(lo, hi),
            method="trf",
            x_scale=scale,
            ftol=1e-12,
            xtol=1e-10,
            gtol=1e-12,
            max_nfev=max_nfev,
        )
        return full(np.clip(sol.x, lo, hi)), sol


# -- the result ------------------------------------------------------------------


@dataclass(frozen=True)
class PhysicalFitResult:
    """What :func:`fit_physical` found (all values in the scene's physical units).

    Attributes
    ----------
    parameters, standard_errors : {name: value} (linearised; ``inf`` when not identifiable)
    intervals : {name: (low, high)} profile-likelihood 95 % intervals (a bound of the box
        where the profile does not rise far enough inside it, see ``open_intervals``)
    linear_intervals : {name: (x - z se, x + z se)}, z = 1.96 (with sd) or Student t
    units : {name: unit}
    covariance, correlation : (p, p) in the order of ``parameters``
    optimum_time : {"value": t, "interval": [t0, t1]} of the first experiment's scene
    scenes : the fitted physical scenes, one per experiment (``scenes[0]`` is ``scene``)
    experiments : per experiment: scene name, data source, points, residual norm,
        dt and time handling
    nfev : parameter sets evaluated per experiment (the fit, its Jacobians, the profiles)
    """

    parameters: dict[str, float]
    standard_errors: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    linear_intervals: dict[str, tuple[float, float]]
    open_intervals: tuple[str, ...]
    units: dict[str, str]
    covariance: np.ndarray
    correlation: np.ndarray
    optimum_time: dict[str, Any]
    residual_norm: float
    residuals: np.ndarray
    residual_variance: float
    weighted: bool
    n_points: int
    dof: int
    model: str
    cells: int
    scenes: tuple[PhysicalScene, ...]
    experiments: tuple[dict[str, Any], ...]
    bounds: dict[str, tuple[float, float]]
    bounds_lowered: tuple[str, ...]
    at_bound: tuple[str, ...]
    success: bool
    message: str
    nfev: int
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: the first experiment's data, and the fitted model's states (T, N, m) at its times
    data: DepthMeasurements | None = None
    profile_times: np.ndarray | None = None
    profiles: np.ndarray | None = None

    @property
    def scene(self) -> PhysicalScene:
        return self.scenes[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the chain fit's keys, plus ``intervals``, ``units``,
        ``optimum_time`` and the physical details); non-finite numbers are ``null``."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        names = list(self.parameters)
        return {
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "standard_errors": {k: num(v) for k, v in self.standard_errors.items()},
            "intervals": {k: [num(a), num(b)] for k, (a, b) in self.intervals.items()},
            "interval_method": "profile likelihood",
            "linear_intervals": {
                k: [num(a), num(b)] for k, (a, b) in self.linear_intervals.items()
            },
            "open_intervals": list(self.open_intervals),
            "units": dict(self.units),
            "optimum_time": {
                k: (
                    num(v)
                    if isinstance(v, float)
                    else [num(x) for x in v]
                    if isinstance(v, list)
                    else v
                )
                for k, v in self.optimum_time.items()
            },
            "residual_norm": float(self.residual_norm),
            "scene": self.scene.model_dump(mode="json", exclude_none=True),
            "scenes": [s.model_dump(mode="json", exclude_none=True) for s in self.scenes],
            "correlation": {
                "names": names,
                "matrix": [[num(x) for x in row] for row in self.correlation],
            },
            "weighted": self.weighted,
            "residual_variance": float(self.residual_variance),
            "n_points": self.n_points,
            "dof": self.dof,
            "model": self.model,
            "cells": self.cells,
            "experiments": [dict(e) for e in self.experiments],
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "bounds_lowered": list(self.bounds_lowered),
            "at_bound": list(self.at_bound),
            "success": self.success,
            "message": self.message,
            "nfev": self.nfev,
            "data": [e["data"] for e in self.experiments],
            "notes": list(self.notes),
        }

    def summary(self) -> str:
        """A few lines for a human: values, both intervals, correlations, optimum time.

        One statement per line of the report, in its order; splitting it would only scatter
        the report.
        """
        sc = self.scene
        w = "weighted by the data's sd" if self.weighted else "unweighted (no sd column)"
        lines = [
            f"physical fit ({self.model} model, {self.cells} cells) of "
            f"{len(self.experiments)} experiment(s), {self.n_points} points, "
            f"{len(self.parameters)} free parameter(s), {w}"
        ]
        for e in self.experiments:
            how = (
                f"dt {e['dt']:.4g} {sc.time_unit}, times {e['times']}"
                if e["dt"] is not None
                else "times exact"
            )
            lines.append(
                f"  {e['scene']} / {e['data']}: {e['n_points']} points, residual norm "
                f"{e['residual_norm']:.4g} ({how})"
            )
        for k, v in self.parameters.items():
            lo, hi = self.intervals[k]
            la, lb = self.linear_intervals[k]
            flag = "  [at bound]" if k in self.at_bound else ""
            opn = " (open: reaches the box)" if k in self.open_intervals else ""
            lines.append(f"  {k} = {v:.6g} +- {self.standard_errors[k]:#.2g} {self.units[k]}{flag}")
            lines.append(
                f"    95 % profile-likelihood [{lo:.5g}, {hi:.5g}]{opn}; linearised "
                f"[{la:.5g}, {lb:.5g}]"
            )
        chi = "chi2" if self.weighted else "sum of squares"
        lines.append(
            f"  residual norm {self.residual_norm:.6g} ({chi} "
            f"{self.residual_norm**2:.6g}, {self.dof} dof)"
        )
        if not self.weighted and self.dof > 0:
            lines.append(
                f"  estimated scatter of a point s = {math.sqrt(self.residual_variance):.4g}"
            )
        p = len(self.parameters)
        if p > 1:
            pn = list(self.parameters)
            lines.append("  correlations:")
            lines.extend(
                f"    {pn[i]} / {pn[j]}: {self.correlation[i, j]:+.2f}"
                for i in range(p)
                for j in range(i + 1, p)
            )
        ot = self.optimum_time
        if ot.get("value") is not None:
            iv = ot.get("interval")
            ivs = (
                f", 95 % [{iv[0]:.4g}, {iv[1]:.4g}]"
                if iv and None not in iv and all(math.isfinite(x) for x in iv)
                else ""
            )
            lines.append(
                f"  optimum mixing time of {sc.name or 'the first scene'}: "
                f"{ot['value']:.4g} {sc.time_unit}{ivs} ({ot.get('method', '')})"
            )
        lines.append(
            f"  {'converged' if self.success else 'NOT converged'}: {self.message} "
            f"({self.nfev} evaluations)"
        )
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


# -- the fit ---------------------------------------------------------------------


def _scale_down(x0: np.ndarray, hi: np.ndarray, ok: Callable[[np.ndarray], bool]) -> np.ndarray:
    """Largest ``x0 + t (hi - x0)``, ``t`` in [0, 1], that passes ``ok``."""
    if ok(hi):
        return hi
    a, b = 0.0, 1.0
    for _ in range(60):
        t = 0.5 * (a + b)
        if ok(x0 + t * (hi - x0)):
            a = t
        else:
            b = t
    return x0 + a * (hi - x0)


def fit_physical(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]],
    free: Sequence[str],
    *,
    bounds: Bounds | None = None,
    cells: int | None = None,
    model: str = "chain",
    intervals: bool = True,
    n_samples: int | None = None,
    seed: int = 0,
    max_nfev: int | None = None,
    backend: Backend = "auto",
) -> PhysicalFitResult:
    """Fit shared physical parameters to several experiments at once (module docstring).

    Long by its checks and the fields of the :class:`PhysicalFitResult`; the box, the
    models, the search, the intervals and the optimum time are each a call.

    Parameters
    ----------
    experiments : (physical scene, its measurements) pairs; the scenes must have the same
        components and units; the first one starts the fit and is the one predicted
    free : names (:func:`resolve_physical_free`), at least one
    bounds : {name or 'segregation_velocities': (lo, hi)}, or (name, (lo, hi)) pairs; names
        as in ``free`` (component names too), each at most once; default ``[0, 4 x start]``
    cells : the model's cells ``m`` for every experiment (default: each scene's ``cells``)
    model : "chain" or "continuous"
    intervals : compute the profile-likelihood intervals (else they are NaN)
    n_samples, seed : parameter sets drawn for the optimum time's interval (default
        :data:`N_SAMPLES`; below 2: no interval)
    max_nfev : cap on the main fit's evaluations
    backend : the engine's backend

    Raises
    ------
    FitError
        Bad names, bounds, model or cells; scenes that do not go together; too few points.
    """
    experiments, first = _check_experiments(experiments, model, cells)
    params = resolve_physical_free(first, free)
    if not params:
        raise FitError("nothing free; give --free dispersion_coefficient and/or velocities")
    has_sd = {data.sd is not None for _, data in experiments}
    if len(has_sd) > 1:
        raise FitError(
            "some measurement files have an sd column and some do not; give sd in "
            "every file (absolute errors) or in none (one scatter is estimated)"
        )
    weighted = has_sd.pop()
    lo, hi_req = _physical_bounds(params, first, bounds)
    x0 = np.clip(np.array([p.value(first) for p in params]), lo, hi_req)
    notes: list[str] = []
    hi, lowered = _box_for_dt(experiments, params, cells, model, x0, hi_req, notes)
    exps = _experiments(experiments, params, cells, model, hi, backend)
    gm = GlobalModel(exps, lo, hi)
    n, p = gm.fraction.size, len(params)
    need = p if weighted else p + 1
    if n < need:
        raise FitError(
            f"{n} point(s) for {p} free parameter(s); need at least {need}"
            + (
                ""
                if weighted
                else " (without sd the scatter is estimated, which takes one more point)"
            )
        )
    x, sol = gm.solve(x0, max_nfev=max_nfev)
    assert sol is not None
    r = gm.residuals(x)
    ss = float(r @ r)
    dof = n - p
    s2 = 1.0 if weighted else (ss / dof if dof > 0 else math.inf)
    cov, se, corr, determined = linear_covariance(gm.jacobian(x), s2)
    if not determined:
        notes.append(
            "the Jacobian is rank deficient: these data do not determine every free "
            "parameter (standard errors are infinite)"
        )
    span = hi - lo
    at = tuple(
        params[i].name
        for i in range(p)
        if x[i] - lo[i] <= 1e-7 * span[i] or hi[i] - x[i] <= 1e-7 * span[i]
    )
    if at:
        notes.append(
            f"{', '.join(at)} ended on a bound of the box; the linearised error assumes "
            "an interior optimum"
        )
    pinned = [i for i in range(p) if params[i].name in lowered and hi[i] - x[i] <= 1e-7 * span[i]]
    if pinned:
        # a wider --bound does not help here: the explicit dt is what lowered the bound
        notes.append(
            "; ".join(f"{params[i].name} ended on {hi[i]:.4g}" for i in pinned)
            + ", an upper bound lowered (from "
            + ", ".join(f"{hi_req[i]:g}" for i in pinned)
            + ") to keep the scene's explicit dt valid: the best value may lie above it; "
            "give a smaller dt, or dt 'auto', to search further"
        )
    chosen = sorted(
        {
            f"{e.dt:.4g} {sc.time_unit}"
            for (sc, _), e in zip(experiments, exps)
            if e.dt is not None and e.dt != sc.dt  # an explicit dt kept is the user's
        }
    )
    if chosen:
        notes.append(
            f"dt {', '.join(chosen)} was chosen for the box's upper corner, so that every "
            "parameter set in the box is valid; the fitted values belong to this dt (the "
            "chain's d absorbs its numerical diffusion), so another --bound can move them "
            "a little: for values that do not depend on the box, give the scene an "
            "explicit dt, or use --model continuous"
        )
    z = stats.norm.ppf(0.5 + LEVEL / 2) if weighted else stats.t.ppf(0.5 + LEVEL / 2, max(dof, 1))
    linear = {
        pp.name: (float(x[i] - z * se[i]), float(x[i] + z * se[i])) for i, pp in enumerate(params)
    }
    prof, opened = _profile_intervals(gm, x, params, se, ss, dof, weighted, intervals, notes)
    n_draw = N_SAMPLES[model] if n_samples is None else int(n_samples)
    # without sd the linear intervals take Student's t; the sampled one must agree with them
    widen = 1.0 if weighted else float(z / stats.norm.ppf(0.5 + LEVEL / 2))
    optimum = _optimum_time(
        gm.experiments[0],
        x,
        cov * widen**2,
        lo,
        hi,
        first.duration,
        n_draw >= 2,
        n_draw,
        seed,
        notes,
    )
    if widen != 1.0 and optimum["method"].startswith("2.5"):
        optimum["method"] += f" x (t_{dof} / z)^2 = {widen**2:.4f}"
    scenes = tuple(_fitted_scene(sc, e, params, x, notes) for (sc, _), e in zip(experiments, exps))
    if any(e.time_mode == "interpolate" for e in exps):
        notes.append(
            "some measured times are not whole transitions: the chain's states are "
            "interpolated linearly between the transitions around them "
            "(docs/fitting.md gives the error this adds)"
        )
    return PhysicalFitResult(
        parameters={pp.name: float(x[i]) for i, pp in enumerate(params)},
        standard_errors={pp.name: float(se[i]) for i, pp in enumerate(params)},
        intervals=prof,
        linear_intervals=linear,
        open_intervals=tuple(opened),
        units={pp.name: pp.unit(first) for pp in params},
        covariance=cov,
        correlation=corr,
        optimum_time=optimum,
        residual_norm=math.sqrt(ss),
        residuals=r,
        residual_variance=float(s2),
        weighted=weighted,
        n_points=n,
        dof=dof,
        model=model,
        cells=cells or first.cells,
        scenes=scenes,
        experiments=_per_experiment(experiments, exps, r),
        bounds={pp.name: (float(lo[i]), float(hi[i])) for i, pp in enumerate(params)},
        bounds_lowered=lowered,
        at_bound=at,
        success=bool(sol.success),
        message=str(sol.message),
        nfev=int(sum(e.n_evaluations for e in exps) / len(exps)),
        notes=tuple(notes),
        data=experiments[0][1],
        profile_times=exps[0].times,
        profiles=exps[0].states(x[None])[0],
    )


def _check_experiments(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]], model: str, cells: Any
) -> tuple[list[tuple[PhysicalScene, DepthMeasurements]], PhysicalScene]:
    """The experiments as a list and the first scene, after the checks that they go
    together (physical scenes with depth measurements, the same components and units)."""
    if model not in MODELS:
        raise FitError(f"model is {model!r}; use one of {', '.join(MODELS)}")
    experiments = list(experiments)
    if not experiments:
        raise FitError("no experiments to fit; give at least one scene and its measurements")
    first = experiments[0][0]
    for sc, data in experiments:
        if not isinstance(sc, PhysicalScene) or not isinstance(data, DepthMeasurements):
            raise FitError(
                "every experiment must be a physical scene and its depth "
                "measurements (load_depth_measurements)"
            )
        if sc.component_names != first.component_names or (sc.length_unit, sc.time_unit) != (
            first.length_unit,
            first.time_unit,
        ):
            raise FitError(
                f"scene {sc.name or '?'} has components {sc.component_names} in "
                f"{sc.length_unit}, {sc.time_unit}, but the first scene has "
                f"{first.component_names} in {first.length_unit}, {first.time_unit}; a global "
                "fit shares its parameters, so give every scene the same components and units"
            )
    if cells is not None and (
        isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or cells < 1
    ):
        raise FitError(f"cells is {cells!r}; give a whole number of cells >= 1")
    return experiments, first


def _corner(
    sc: PhysicalScene, params: Sequence[PhysParameter], x: np.ndarray
) -> tuple[float, np.ndarray]:
    """(D, V) of ``sc`` with the free parameters set to ``x``."""
    V = np.array(sc.segregation_velocities, dtype=float)
    D = float(sc.dispersion_coefficient)
    for i, p in enumerate(params):
        if p.is_velocity:
            V[p.a, p.b] = x[i]
        else:
            D = float(x[i])
    return D, V


def _box_for_dt(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    params: list[PhysParameter],
    cells: int | None,
    model: str,
    x0: np.ndarray,
    hi_req: np.ndarray,
    notes: list[str],
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The box's upper corner and the names whose bound was lowered: an explicit ``dt`` is
    kept only where the chain is valid at the upper corner, so the box is pulled towards
    the start until it is (every set of the box must give a valid chain)."""
    hi = hi_req.copy()
    if model != "chain":
        return hi, ()
    for sc, _ in experiments:
        m = cells or sc.cells
        if sc.dt != "auto" and m == sc.cells:
            dx = sc.dx(m)

            def ok(x: np.ndarray, sc: PhysicalScene = sc, dx: float = dx) -> bool:
                D, V = _corner(sc, params, x)
                return float(sc.dt) * float(validity_bound(V / dx, D / dx / dx)) <= SAFETY

            if not ok(x0):
                raise FitError(_dt_too_large_at_start(sc, params, x0))
            hi = np.minimum(hi, _scale_down(x0, hi, ok))
    lowered = tuple(p.name for i, p in enumerate(params) if hi[i] < hi_req[i])
    if lowered:
        notes.append(
            "upper bound(s) lowered to keep the explicit dt valid: "
            + ", ".join(
                f"{params[i].name} {hi_req[i]:g} -> {hi[i]:.4g}"
                for i in range(len(params))
                if hi[i] < hi_req[i]
            )
            + " (use dt 'auto' to keep the requested box)"
        )
    return hi, lowered


def _dt_too_large_at_start(
    sc: PhysicalScene, params: Sequence[PhysParameter], x0: np.ndarray
) -> str:
    """Why an explicit ``dt`` that passes ``markovmix validate`` (bound <= 1) may still be
    refused: the fit keeps the bound under :data:`SAFETY` so that the search has room."""
    dx = sc.dx()
    D, V = _corner(sc, params, x0)
    b = float(sc.dt) * float(validity_bound(V / dx, D / dx / dx))
    n = math.ceil(sc.duration / (SAFETY * float(sc.dt) / b))  # a dt must divide the duration
    return (
        f"{sc.name or 'scene'}: dt = {sc.dt:g} {sc.time_unit} gives validity bound {b:.3g} at "
        f"the start values ({'valid' if b <= 1 else 'not valid'} as a scene, which needs "
        f"<= 1), but a fit keeps the bound under SAFETY = {SAFETY:g} on its whole box so "
        f"that the search has room; give a smaller dt (at most duration / {n} = "
        f"{sc.duration / n:.6g} {sc.time_unit}), or dt 'auto'"
    )


def _experiments(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    params: list[PhysParameter],
    cells: int | None,
    model: str,
    hi: np.ndarray,
    backend: Backend,
) -> list[Experiment]:
    """Each experiment's model at its cells (the chain's ``dt`` chosen for the box's upper
    corner)."""
    exps = []
    for sc, data in experiments:
        m = cells or sc.cells
        try:
            exps.append(
                Experiment(
                    sc,
                    data,
                    params,
                    m=m,
                    model=model,
                    corner=_corner(sc, params, hi) if model == "chain" else None,
                    backend=backend,
                )
            )
        except PhysicalSceneError as exc:
            raise FitError(f"{sc.name or 'scene'} at {m} cells: {exc}") from None
    return exps


def _profile_intervals(
    gm: GlobalModel,
    x: np.ndarray,
    params: list[PhysParameter],
    se: np.ndarray,
    ss: float,
    dof: int,
    weighted: bool,
    wanted: bool,
    notes: list[str],
) -> tuple[dict[str, tuple[float, float]], list[str]]:
    """The 95 % profile-likelihood interval of each parameter (NaN when not ``wanted``)
    and the names whose profile stays below the level up to a bound of the box. The level
    is ``S_min + chi2_1(0.95)`` with ``sd``, ``S_min (1 + F_{1,n-p}(0.95) / (n - p))``
    without."""
    if not wanted:
        return {pp.name: (math.nan, math.nan) for pp in params}, []
    crit = (
        ss + stats.chi2.ppf(LEVEL, 1)
        if weighted
        else ss * (1 + stats.f.ppf(LEVEL, 1, max(dof, 1)) / max(dof, 1))
    )
    prof: dict[str, tuple[float, float]] = {}
    opened: list[str] = []
    for i, pp in enumerate(params):
        (a, b), was_open = _profile_interval(gm, x, i, se[i], crit)
        prof[pp.name] = (a, b)
        if was_open:
            opened.append(pp.name)
    if opened:
        notes.append(
            f"the profile of {', '.join(opened)} stays below the 95 % level up to "
            "a bound of the box: that side of the interval is the bound (widen "
            "--bound to see further; where the bound was lowered for an explicit dt, give "
            "a smaller dt)"
        )
    return prof, opened


def _per_experiment(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    exps: list[Experiment],
    r: np.ndarray,
) -> tuple[dict[str, Any], ...]:
    """Each experiment's share of the fit: its points, residual norm, cells, dt, times."""
    per = []
    start = 0
    for (sc, data), e in zip(experiments, exps):
        re_ = r[start : start + data.n]
        start += data.n
        per.append(
            {
                "scene": sc.name or "scene",
                "data": data.source,
                "n_points": data.n,
                "residual_norm": float(np.sqrt(re_ @ re_)),
                "cells": e.m,
                "dt": e.dt,
                "times": e.time_mode,
            }
        )
    return tuple(per)


def _profile_interval(
    gm: GlobalModel, x: np.ndarray, i: int, se: float, crit: float
) -> tuple[tuple[float, float], bool]:
    """Where the profile ``S_p(v)`` of parameter ``i`` crosses ``crit`` on each side of
    the optimum: steps of 1, 2, 4, ... standard errors outwards until it is above,
    then Brent's method on ``S_p(v) - crit``; the box's bound where it never is."""
    lo, hi = gm.lo[i], gm.hi[i]
    start = {"x": x.copy()}
    p = x.size

    def profile(v: float) -> float:
        if p == 1:
            xv = x.copy()
            xv[i] = v
            return gm.ss(xv)
        xv, _ = gm.solve(start["x"], fixed={i: v})
        start["x"] = xv
        return gm.ss(xv)

    step0 = se if math.isfinite(se) and se > 0 else 0.05 * (hi - lo)
    ends, was_open = [], False
    for s in (-1.0, 1.0):
        start["x"] = x.copy()
        inner, k, end = float(x[i]), step0, None
        for _ in range(30):
            v = float(np.clip(x[i] + s * k, lo, hi))
            if profile(v) >= crit:
                try:
                    end = brentq(
                        lambda u: profile(u) - crit,
                        min(inner, v),
                        max(inner, v),
                        xtol=1e-4 * step0,
                        rtol=1e-8,
                        maxiter=50,
                    )
                except ValueError:  # the nested fits' warm starts moved the profile at
                    end = v  # the inner end above the level: keep the outer, wider end
                break
            if v in (lo, hi):
                end, was_open = v, True
                break
            inner, k = v, 2 * k
        ends.append(float(x[i] if end is None else end))
    return (ends[0], ends[1]), was_open


def smooth_minimum(t: np.ndarray, y: np.ndarray) -> float:
    """Time of the minimum of samples ``y(t)``: the minimum of the cubic spline through the
    seven samples around the smallest one, between that sample's neighbours.

    A parabola through three samples moves with the parameters in steps tied to the
    sampling grid; the spline's minimum moves smoothly, which the sampled interval of
    the optimum time needs. At an end of the range: the end.
    """
    from scipy.interpolate import CubicSpline

    k = int(np.argmin(y))
    if k == 0 or k == y.size - 1:
        return float(t[k])
    a, b = max(0, k - 3), min(y.size, k + 4)
    cs = CubicSpline(t[a:b], y[a:b])
    roots = cs.derivative().roots(extrapolate=False)
    cand = [float(r) for r in np.atleast_1d(roots) if t[k - 1] <= r <= t[k + 1]] + [float(t[k])]
    return min(cand, key=lambda r: float(cs(r)))


def _optimum_time(
    e: Experiment,
    x: np.ndarray,
    cov: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    duration: float,
    with_interval: bool,
    n_samples: int,
    seed: int,
    notes: list[str],
) -> dict[str, Any]:
    """The optimum mixing time at ``x`` and its 95 % interval over ``N(x, cov)``.

    The interval is ``[Q(0.025), Q(0.975)]`` of ``t_opt(x_k)`` over the parameter sets
    :func:`~markovmix.studies.uncertainty.normal_draws` gives that fall inside the box, ``Q`` the
    empirical quantile at plotting positions ``(i - 1/2) / n`` (the centre of the share ``1/n`` each
    quasi-random point stands for; linear interpolation between order statistics
    narrows a 95 % interval by about 1 %).
    """
    t, sig = e.sigma_curve(x[None], duration)
    value = smooth_minimum(t, sig[0])
    out: dict[str, Any] = {
        "value": float(value),
        "interval": [math.nan, math.nan],
        "method": f"2.5..97.5 percentiles over {n_samples} quasi-random parameter sets "
        "spread as N(fit, covariance)",
    }
    if value >= t[-1]:
        notes.append(
            f"the whole-mixture sigma still falls at the end of the duration "
            f"({duration:g}): the optimum lies later; lengthen the first scene's "
            "duration"
        )
    if not with_interval or n_samples < 2 or not np.all(np.isfinite(cov)):
        out["method"] = "not computed"
        return out
    for k in range(6):  # draw more where the box cuts the distribution, as far as 32 n
        Y = normal_draws(x, cov, n_samples * 2**k, seed)
        Y = Y[np.all((Y >= lo) & (Y <= hi), axis=1)][:n_samples]
        if len(Y) == n_samples:
            break
    if len(Y) < n_samples:
        notes.append(
            f"only {len(Y)} of the {n_samples} parameter sets fall inside the box; the "
            "optimum time's interval uses those"
        )
    if len(Y) < 2:
        out["method"] = "not computed (samples outside the box)"
        return out
    # in batches, so that the sigma history (steps x batch x N) stays small
    per = max(1, int(SIGMA_BYTES // (8 * t.size * max(1, e.S0.shape[0]))))
    topt = np.concatenate(
        [
            [smooth_minimum(t, s) for s in e.sigma_curve(Y[i : i + per], duration)[1]]
            for i in range(0, len(Y), per)
        ]
    )
    a, b = np.percentile(topt, [100 * (1 - LEVEL) / 2, 100 * (1 + LEVEL) / 2], method="hazen")
    out["interval"] = [float(a), float(b)]
    return out


def _fitted_scene(
    sc: PhysicalScene,
    e: Experiment,
    params: Sequence[PhysParameter],
    x: np.ndarray,
    notes: list[str],
) -> PhysicalScene:
    """``sc`` with the fitted values at the fit's cells; its dt is the fit's when that
    divides the duration (so that the scene runs exactly the fitted chain), else kept."""
    V = [list(row) for row in sc.segregation_velocities]
    D = sc.dispersion_coefficient
    for pp, v in zip(params, x):
        if pp.is_velocity:
            V[pp.a][pp.b] = float(v)
        else:
            D = float(v)
    changes: dict[str, Any] = {
        "dispersion_coefficient": D,
        "segregation_velocities": V,
        "cells": e.m,
    }
    if e.m != sc.cells and sc.initial_state is not None:
        changes["initial_state"] = e.S0.tolist()
    if e.dt is not None:
        k = round(sc.duration / e.dt)
        if k >= 1 and abs(k * e.dt - sc.duration) <= 1e-9 * sc.duration:
            changes.update(dt=e.dt, safety=None)
    try:
        out = sc.replace(**changes)
    except ValidationError:  # the fit's dt may not suit the scene: keep the scene's own rule
        changes.pop("dt", None)
        changes.pop("safety", None)
        try:
            out = sc.replace(**changes, dt="auto")
        except ValidationError as exc:
            raise FitError(
                f"the fitted values do not make a valid scene of {sc.name or '?'}: {exc}"
            ) from None
    if e.dt is not None and out.dt != e.dt:
        notes.append(
            f"the fitted scene of {sc.name or '?'} runs at its own dt {out.dt!r}, not the "
            f"fit's {e.dt:.4g} (which does not divide the duration): its states differ from "
            "the fitted chain's by the chain's time-step error"
        )
    return out


def synthesize_physical(
    scene: PhysicalScene,
    times: Sequence[float],
    layers: Sequence[tuple[float, float]] | None = None,
    *,
    sd: float,
    seed: int | np.random.Generator | None,
    model: str = "chain",
    cells: int | None = None,
    repeats: int = 1,
    with_sd: bool = True,
    source: str | None = None,
) -> DepthMeasurements:
    """Synthetic measurements of a physical scene: layer averages plus Gaussian noise.

    ``f = sum_j W_j S(t)[a, j] + e``, ``e ~ N(0, sd^2)`` independently for every time,
    component, layer and repeat (no clipping). The model is that of a fit with the same
    ``model`` and ``cells`` whose box is the scene's own values (so a chain scene with an
    explicit ``dt`` is marched with that ``dt``). With ``dt = "auto"`` that is the ``dt``
    of the truth's own corner, which a fit chooses for its box instead: to fit synthetic
    chain data back without a ``dt`` mismatch, give the scene an explicit ``dt``.

    Parameters
    ----------
    scene : the truth
    times : measurement times (0..duration)
    layers : measured layers ``(top, bottom)``; default the scene's cells
    sd, seed, repeats, with_sd : the noise (sd >= 0; 0 gives exact data and needs
        ``with_sd=False``), the generator, rows per point, write an sd column
    model, cells : the model that generates the data and its cells (default the scene's)
    """
    from markovmix.fitting.data import make_depth_measurements
    from markovmix.fitting.synthetic import noise_sd

    if not isinstance(scene, PhysicalScene):
        raise FitError(
            f"scene is {type(scene).__name__}, not a PhysicalScene; "
            + (
                "a chain scene: use synthesize(scene, steps, ...)"
                if isinstance(scene, Scene)
                else "give the physical scene that is the truth (load_physical)"
            )
        )
    noise_sd(sd, with_sd)
    if layers is None:
        dx = scene.dx()
        layers = [(j * dx, (j + 1) * dx) for j in range(scene.cells)]
    t = np.asarray(times, dtype=float)
    lay = np.asarray(layers, dtype=float).reshape(-1, 2)
    N = scene.n_components
    tt, aa, ll = (
        g.ravel() for g in np.meshgrid(t, np.arange(N), np.arange(len(lay)), indexing="ij")
    )
    tt, aa, ll = (np.tile(g, repeats) for g in (tt, aa, ll))
    label = source or f"synthetic ({scene.name or 'scene'}, sd {sd:g})"
    probe = make_depth_measurements(
        scene, tt, aa, lay[ll, 0], lay[ll, 1], np.zeros(tt.size), source=label
    )
    V = np.array(scene.segregation_velocities, dtype=float)
    e = Experiment(
        scene,
        probe,
        [],
        m=cells or scene.cells,
        model=model,
        corner=(float(scene.dispersion_coefficient), V),
        backend="auto",
    )
    f = e.predict(np.empty((1, 0)))[0] + check_seed(seed).normal(0.0, sd, size=tt.size)
    return make_depth_measurements(
        scene, tt, aa, lay[ll, 0], lay[ll, 1], f, sd if with_sd else None, source=label
    )
