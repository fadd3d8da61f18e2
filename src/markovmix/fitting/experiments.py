"""One experiment of a physical fit: a physical scene and its measurements at the fit's
resolution, and the chain's time step that makes every parameter set of the box valid.

Model of one experiment (a :class:`~markovmix.scene.physical.PhysicalScene` and its
:class:`~markovmix.fitting.data.DepthMeasurements`) at ``m`` cells, ``dx = H / m``:

- ``model="chain"``: the chain with ``d = D dt / dx^2``, ``nu = V dt / dx`` and a
  ``dt`` fixed for the whole fit (:func:`chain_dt`), marched by the engine, which
  stores the states at the transitions next to the measured times and nothing else.
  When every measured time is a whole multiple of a common spacing ``g``, ``dt = g /
  n`` (the times are hit exactly); otherwise the state at ``t`` in ``[k dt, (k+1) dt]``
  is interpolated linearly, ``S(t) = (1 - w) S_k + w S_{k+1}``, ``w = t / dt - k``.
- ``model="continuous"``: the chain's continuous-time limit at ``m`` cells (the ODE of
  :mod:`markovmix.solvers.continuous`, with its ``scheme``: ``"upwind"``, the chain's own
  limit, or the second-order ``"muscl"``), evaluated at exactly the measured times. It
  is converged in time, not in space: its estimates still depend on ``m``
  (``cells="auto"`` of :func:`~markovmix.fitting.physical.fit_physical` refines them).

A measured layer ``[top, bottom]`` is compared with the model's volume average over it,
``f_model = sum_j W_j S[a, j]``, ``W_j = |[top, bottom] & cell j| / (bottom - top)``
(:func:`layer_weights`), so the model may have more (or fewer) cells than the measurement.
With ``scheme="muscl"`` the average is that of the limited linear profile in each cell
(:func:`~markovmix.solvers.continuous.interval_average`): where a layer cuts a cell, the
block average would add an error of order ``dx``, more than the scheme's ``dx^2``.

The chain is valid on the whole box when it is valid at the box's upper corner: the
validity bound is linear in ``dt`` and non-decreasing in ``D`` and ``V``. So ``dt =
SAFETY / validity_bound(V_hi / dx, D_hi / dx^2)`` or less (:func:`chain_dt`). Two ``dt``
are kept instead, and the box's upper corner pulled towards the start until that ``dt``
is valid on it (:func:`box_for_dt`): a scene's explicit ``dt`` (within ``SAFETY``), and
the ``dt`` the data carry from their run (:func:`data_dts`, within validity itself: the
data are what that chain made).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.kernel import validity_bound
from markovmix.engine.march import Observe, march
from markovmix.errors import FitError, PhysicalSceneError
from markovmix.fitting.data import DepthMeasurements
from markovmix.fitting.model import check_unscheduled, profiles
from markovmix.fitting.physical_parameters import PhysParameter, rates_at
from markovmix.measures.observables import sigma, sigma_mixture
from markovmix.scene.physical import PhysicalScene
from markovmix.solvers.continuous import check_scheme, integrate, interval_average

#: The models a physical fit can evaluate.
MODELS = ("chain", "continuous")
#: Fraction of the largest valid dt the chain uses at the box's upper corner.
SAFETY = 0.9
#: Tolerances of the continuum model's ODE solves (they set its finite-difference noise).
ODE_RTOL, ODE_ATOL = 1e-9, 1e-11
#: Two times are "a whole multiple" of the spacing within this relative tolerance.
GRID_TOL = 1e-9
#: Most transitions a chain fit may march over a scene's duration (each evaluation does).
MAX_FIT_STEPS = 1_000_000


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
    scene: PhysicalScene,
    m: int,
    corner: tuple[float, np.ndarray],
    times: np.ndarray,
    data_dt: float | None = None,
) -> tuple[float, str]:
    """The chain's fixed ``dt`` for a fit and how the measured times are met.

    ``dt_lim = SAFETY / validity_bound(V/dx, D/dx^2)`` at the box's upper corner
    ``corner = (D, V)`` (validity is linear in ``dt`` and non-decreasing in ``D`` and
    ``V``, so every parameter set of the box is then valid).

    - An explicit ``dt`` of the scene, at the scene's own cells and below ``dt_lim``, is
      the model the user chose and is kept as it is: the times "hit" where each is a whole
      number of transitions, else they "interpolate".
    - ``data_dt``, the ``dt`` of the run that wrote the data (:func:`data_dts`), is kept
      likewise where it is valid at the corner (below ``dt_lim / SAFETY``).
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
    kept = None
    if scene.dt != "auto" and m == scene.cells and scene.dt <= dt_lim:
        kept = float(scene.dt)
    elif data_dt is not None and data_dt * b <= 1.0 + 1e-12:
        kept = float(data_dt)
    if kept is not None:
        dt = kept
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
        scheme: str = "upwind",
        data_dt: float | None = None,
    ) -> None:
        if tuple(scene.component_names) != tuple(data.names) or data.height != scene.height:
            raise FitError(
                f"{data.source}: the measurements were read for another scene; load "
                "them with the scene they belong to"
            )
        self.scene, self.data, self.params, self.m, self.model = scene, data, list(params), m, model
        self.backend = backend
        self.scheme = check_scheme(scheme)
        self.dx = scene.dx(m)
        self.S0 = scene.profile(m)
        self.V0 = np.array(scene.segregation_velocities, dtype=float)
        self.D0 = float(scene.dispersion_coefficient)
        self.W = layer_weights(data.top, data.bottom, scene.height, m)
        layers = np.stack([data.top, data.bottom], axis=1)
        self._layers, self._layer = np.unique(layers, axis=0, return_inverse=True)
        self._layer = self._layer.reshape(-1)
        self.times = data.times
        self._pos = np.searchsorted(self.times, data.time)
        self.comp = data.component
        self.fraction = data.fraction
        self.weights = 1.0 / data.sd if data.sd is not None else np.ones(data.n)
        self.dt: float | None = None
        self.time_mode = "exact"
        if model == "chain":
            assert corner is not None
            self.dt, self.time_mode = chain_dt(scene, m, corner, self.times, data_dt)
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
                scheme=self.scheme,
            )
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Model layer averages at the measured points, ``(B, n)`` (module docstring: the
        block average of the cells, or with ``muscl`` that of its linear profiles)."""
        P = self.states(X)  # (B, T, N, m)
        if self.scheme == "muscl":
            A = interval_average(P, self.scene.height, self._layers[:, 0], self._layers[:, 1])
            return A[:, self._pos, self.comp, self._layer]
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
                scheme=self.scheme,
            )
            out[b] = sigma_mixture(sigma(S))
        return t, out


def check_experiments(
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
        check_unscheduled(sc, "a fit")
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
        raise FitError(f"cells is {cells!r}; give a whole number of cells >= 1, or 'auto'")
    return experiments, first


def data_dts(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    params: Sequence[PhysParameter],
    ms: Sequence[int],
    model: str,
    x0: np.ndarray,
    refine: bool,
    notes: list[str],
) -> list[float | None]:
    """Per experiment, the ``dt`` of the run that wrote its data (their step column), where
    the chain fit runs at it; None elsewhere, with a note saying why where the data carry one.

    The data's ``dt`` is their model's: a chain fitted at another ``dt`` has another
    numerical diffusion, so its ``D`` differs from the one that made the data. It is used
    for the chain at the scene's own cells (those of the run) with the scene's ``dt
    "auto"`` (an explicit ``dt`` is the scene's, and the loader checked that the steps
    agree with it), when it is valid at the start values.
    """
    out: list[float | None] = []
    for (sc, data), m in zip(experiments, ms):
        ddt = data.dt
        if ddt is None or sc.dt != "auto":
            out.append(None)
            continue
        why = None
        if model != "chain":
            why = (
                "the continuous model has no time step, so its estimates are the "
                "continuum's, not those of the chain that wrote the data"
            )
        elif refine:
            why = "cells 'auto' refines the cells, and each level's dt follows its cells"
        elif m != sc.cells:
            why = f"the fit runs at {m} cells, their run at the scene's {sc.cells}"
        else:
            dx = sc.dx(m)
            D, V = rates_at(sc, params, x0)
            b = ddt * float(validity_bound(V / dx, D / dx / dx))
            if b > 1.0:
                why = (
                    f"at the start values it gives validity bound {b:.3g} > 1 (start "
                    "nearer the data's values)"
                )
        if why:
            notes.append(
                f"{sc.name or 'scene'}: the data carry the dt {ddt:.6g} {sc.time_unit} of "
                f"their run (their step column), but the fit does not run at it: {why}"
            )
        out.append(None if why else ddt)
    return out


def box_for_dt(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    params: list[PhysParameter],
    ms: Sequence[int],
    model: str,
    x0: np.ndarray,
    hi_req: np.ndarray,
    notes: list[str],
    run_dts: Sequence[float | None] = (),
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The box's upper corner and the names whose bound was lowered: an explicit ``dt`` is
    kept only where the chain is valid at the upper corner within :data:`SAFETY`, and the
    data's ``dt`` (``run_dts``, :func:`data_dts`) where it is valid there at all, so the
    box is pulled towards the start until it is (every set of the box must give a valid
    chain)."""
    hi = hi_req.copy()
    if model != "chain":
        return hi, ()
    run_dts = list(run_dts) or [None] * len(experiments)
    by = set()
    for (sc, _), m, ddt in zip(experiments, ms, run_dts):
        if sc.dt != "auto" and m == sc.cells:
            dt, limit = float(sc.dt), SAFETY
        elif ddt is not None:
            dt, limit = ddt, 1.0
        else:
            continue
        dx = sc.dx(m)

        def ok(
            x: np.ndarray,
            sc: PhysicalScene = sc,
            dx: float = dx,
            dt: float = dt,
            lim: float = limit,
        ) -> bool:
            D, V = rates_at(sc, params, x)
            return dt * float(validity_bound(V / dx, D / dx / dx)) <= lim

        if not ok(x0):
            raise FitError(_dt_too_large_at_start(sc, params, x0))
        low = scale_down(x0, hi, ok)
        if np.any(low < hi):
            by.add("the explicit dt" if limit == SAFETY else "the data's dt")
        hi = np.minimum(hi, low)
    lowered = tuple(p.name for i, p in enumerate(params) if hi[i] < hi_req[i])
    if lowered:
        notes.append(
            f"upper bound(s) lowered to keep {' and '.join(sorted(by))} valid: "
            + ", ".join(
                f"{params[i].name} {hi_req[i]:g} -> {hi[i]:.4g}"
                for i in range(len(params))
                if hi[i] < hi_req[i]
            )
            + (
                " (use dt 'auto' to keep the requested box)"
                if "the explicit dt" in by
                else " (beyond them the chain at the data's dt is not valid)"
            )
        )
    return hi, lowered


def _dt_too_large_at_start(
    sc: PhysicalScene, params: Sequence[PhysParameter], x0: np.ndarray
) -> str:
    """Why an explicit ``dt`` that passes ``markovmix validate`` (bound <= 1) may still be
    refused: the fit keeps the bound under :data:`SAFETY` so that the search has room."""
    dx = sc.dx()
    D, V = rates_at(sc, params, x0)
    b = float(sc.dt) * float(validity_bound(V / dx, D / dx / dx))
    n = math.ceil(sc.duration / (SAFETY * float(sc.dt) / b))  # a dt must divide the duration
    return (
        f"{sc.name or 'scene'}: dt = {sc.dt:g} {sc.time_unit} gives validity bound {b:.3g} at "
        f"the start values ({'valid' if b <= 1 else 'not valid'} as a scene, which needs "
        f"<= 1), but a fit keeps the bound under SAFETY = {SAFETY:g} on its whole box so "
        f"that the search has room; give a smaller dt (at most duration / {n} = "
        f"{sc.duration / n:.6g} {sc.time_unit}), or dt 'auto'"
    )


def build_experiments(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    params: list[PhysParameter],
    ms: Sequence[int],
    model: str,
    hi: np.ndarray,
    backend: Backend,
    scheme: str = "upwind",
    run_dts: Sequence[float | None] = (),
) -> list[Experiment]:
    """Each experiment's model at its cells ``ms`` (the chain's ``dt`` chosen for the box's
    upper corner, or the data's, ``run_dts``)."""
    exps = []
    run_dts = list(run_dts) or [None] * len(experiments)
    for (sc, data), m, ddt in zip(experiments, ms, run_dts):
        try:
            exps.append(
                Experiment(
                    sc,
                    data,
                    params,
                    m=m,
                    model=model,
                    corner=rates_at(sc, params, hi) if model == "chain" else None,
                    backend=backend,
                    scheme=scheme,
                    data_dt=ddt,
                )
            )
        except PhysicalSceneError as exc:
            raise FitError(f"{sc.name or 'scene'} at {m} cells: {exc}") from None
    return exps


def scale_down(x0: np.ndarray, hi: np.ndarray, ok: Callable[[np.ndarray], bool]) -> np.ndarray:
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
