"""Fitting a scene to measured profiles, and the thin-layer segregation velocity.

The paper (Mizonov et al. 2017) measured the segregation velocities in separate
thin-layer experiments and then fitted the dispersion probability ``d`` by least
squares to photographed fraction profiles. :func:`fit` does the second step for
any set of free parameters; :func:`half_arrival_time`,
:func:`segregation_velocity` and :func:`segregation_rate` do the first. Physical scenes
with physical free parameters (D, V), measurements at any times over depth intervals and
several experiments at once are fitted by :mod:`markovmix._physfit`, which reuses
:func:`profiles` for the chain.

The fit (see docs/fitting.md):

- residuals ``r_i = (model_i(x) - f_i) / s_i`` over the measured points, with
  ``s_i`` the point's ``sd`` (``s_i = 1`` when the data give no ``sd``),
  minimised by :func:`scipy.optimize.least_squares` inside box bounds;
- the scene is compiled once; each evaluation is one march of the engine on plain
  arrays up to the largest measured step only, which keeps the states at the
  measured steps and nothing else, and reads out the measured points. The
  Jacobian is computed by central differences as **one batched march** of
  ``2p + 1`` parameter sets (one-sided near a bound or the validity limit);
- validity: every parameter set the optimiser may try has
  :func:`~markovmix._kernel.validity_bound` ``<= 1``, so no run needs a run-time
  check, no run is sub-stepped and no penalty is needed. Every piece of the
  bound carries ``2 d``: ``validity_bound(nu, d) = 2 d + G(nu)``. So a free ``d``
  is searched as its share ``u`` in [0, 1] of the room the rates leave it,
  ``d = lo + u (min(hi, (1 - G(nu)) / 2) - lo)``; the free rates get a box whose
  upper corner, with ``d`` at its lower bound (or fixed), is valid (``G`` is
  non-decreasing in every rate). Where the requested corner is not, the
  rates' upper bounds are pulled towards the current values until it is
  (``bounds_lowered``); if the optimum lands on such a lowered bound, the box
  is rebuilt around it and the search goes on (at most :data:`MAX_BOX_ROUNDS`
  times). An optimum on the validity limit is reported;
- uncertainties from the Jacobian ``J`` of the residuals at the solution:
  ``cov = s^2 (J^T J)^-1`` with ``s^2 = sum r_i^2 / (n - p)`` when the data give
  no ``sd`` (the scatter is estimated from the residuals), and
  ``cov = (J^T J)^-1`` when they do (the ``sd`` are taken as absolute). Standard
  errors are ``sqrt(diag cov)``, correlations ``cov_ij / sqrt(cov_ii cov_jj)``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from markovmix._compile import compile_scene
from markovmix._data import Measurements, make_measurements
from markovmix._engine import Observe, march
from markovmix._errors import MarkovmixError, ValidityError
from markovmix._kernel import validity_bound
from markovmix._loaders import as_scene
from markovmix._spec import Scene

#: Default bounds of the free parameters (the spec's own ranges).
DEFAULT_BOUNDS = {"dispersion": (0.0, 0.5), "segregation_rates": (0.0, 1.0)}
#: Finite-difference step of the Jacobian (parameters are probabilities of order 0.1).
FD_STEP = 1e-6
#: How many times the search box may be rebuilt around the current optimum (see :func:`fit`).
MAX_BOX_ROUNDS = 20
#: least_squares method: "dogbox" (active-set, small problems with bounds) handles optima on a
#: bound, e.g. d on the validity limit, far better than "trf" here.
LSQ_METHOD = "dogbox"

_RATE = re.compile(r"^segregation_rates\[\s*([^\]]+?)\s*\]\[\s*([^\]]+?)\s*\]$")


class FitError(MarkovmixError):
    """A fit cannot be set up or run: unknown parameter, bad bounds, too few points."""


@dataclass(frozen=True)
class Parameter:
    """A free parameter: ``dispersion`` or one rate ``segregation_rates[a][b]``."""

    name: str
    a: int = -1  # rate entry (row, column); -1 for the dispersion
    b: int = -1

    @property
    def is_rate(self) -> bool:
        return self.a >= 0

    @property
    def group(self) -> str:
        return "segregation_rates" if self.is_rate else "dispersion"

    def value(self, scene: Scene) -> float:
        return float(scene.segregation_rates[self.a][self.b] if self.is_rate else scene.dispersion)


def _rate(a: int, b: int) -> Parameter:
    return Parameter(f"segregation_rates[{a}][{b}]", a, b)


def component_index(tok: str, whole: str, names: Sequence[str]) -> int:
    """The component named or numbered ``tok`` in the free parameter ``whole``.

    Raises
    ------
    FitError
        ``tok`` is neither one of ``names`` nor an index into them.
    """
    n = len(names)
    if tok in names:
        return list(names).index(tok)
    try:
        i = int(tok)
    except ValueError:
        raise FitError(
            f"free parameter {whole!r}: {tok!r} is neither a component "
            f"({', '.join(names)}) nor an index 0..{n - 1}"
        ) from None
    if not 0 <= i < n:
        raise FitError(f"free parameter {whole!r}: index {i} is out of range 0..{n - 1}")
    return i


def resolve_free(scene: Scene, free: Sequence[str]) -> list[Parameter]:
    """The free parameters named by ``free``, in order, without repeats.

    Accepted names: ``dispersion``; ``segregation_rates`` (every entry ``a < b``
    that is non-zero in the scene); ``segregation_rates[a][b]`` with indices or
    component names, e.g. ``segregation_rates[0][2]`` or
    ``segregation_rates[fine][coarse]`` (``a < b``; a zero entry may be freed,
    but note that the model jumps where a rate into a component leaves 0, see
    docs/model.md).
    """
    if isinstance(free, str):
        free = [free]
    names = scene.component_names
    n = scene.n_components
    out: list[Parameter] = []

    for raw in free:
        name = raw.strip()
        if name == "dispersion":
            new = [Parameter("dispersion")]
        elif name == "segregation_rates":
            new = [
                _rate(a, b)
                for a in range(n)
                for b in range(a + 1, n)
                if scene.segregation_rates[a][b] != 0
            ]
            if not new:
                raise FitError(
                    "free parameter 'segregation_rates': the scene has no non-zero rate; "
                    "name the entries to free, e.g. segregation_rates[0][1]"
                )
        else:
            mt = _RATE.match(name)
            if not mt:
                raise FitError(
                    f"unknown free parameter {raw!r}; use 'dispersion', 'segregation_rates' "
                    "(all non-zero rates) or one entry such as 'segregation_rates[0][1]'"
                )
            a, b = (
                component_index(mt.group(1), raw, names),
                component_index(mt.group(2), raw, names),
            )
            if a >= b:
                raise FitError(
                    f"free parameter {raw!r}: only entries above the diagonal (a < b) are rates; "
                    f"'{names[a]}' into '{names[b]}' is not one (list components from the one "
                    "that sinks most)"
                )
            new = [_rate(a, b)]
        out.extend(p for p in new if p not in out)
    return out


def _bounds(
    params: list[Parameter], bounds: Mapping[str, Sequence[float]] | None
) -> tuple[np.ndarray, np.ndarray]:
    bounds = dict(bounds or {})
    known = {p.name for p in params} | {p.group for p in params}
    unknown = sorted(set(bounds) - known)
    if unknown:
        raise FitError(
            f"bounds given for {unknown}, which are not free parameters; "
            f"free ones: {', '.join(p.name for p in params) or 'none'}"
        )
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for i, p in enumerate(params):
        limit = DEFAULT_BOUNDS[p.group]
        pair = bounds.get(p.name, bounds.get(p.group, limit))
        try:
            a, b = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise FitError(
                f"bounds of {p.name}: {pair!r} is not a pair of numbers (lo, hi)"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b) and limit[0] <= a < b <= limit[1]):
            raise FitError(
                f"bounds of {p.name}: ({a:g}, {b:g}) must satisfy {limit[0]:g} <= lo < hi <= "
                f"{limit[1]:g} ({p.group} is a probability in that range)"
            )
        lo[i], hi[i] = a, b
    return lo, hi


# -- the model, compiled once -------------------------------------------------


def profiles(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    steps: np.ndarray,
    *,
    backend: str = "auto",
    rule: str = "proportional",
) -> np.ndarray:
    """States after each of the sorted, distinct ``steps``, for a batch of parameter sets.

    One march of the engine (:func:`markovmix._engine.march`) to ``steps[-1]``, which
    stores the states at ``steps`` and nothing else.

    Parameters
    ----------
    S0 : array (N, m), every cell full
    nu : array (B, N, N); d : array (B,)
    steps : sorted distinct ints >= 0
    backend : the engine's backend
    rule : the exchange rule (the scene's ``rule``)

    Returns
    -------
    array (B, K, N, m) with ``K = len(steps)``

    Raises
    ------
    FitError
        A parameter set outside :func:`validity_bound` <= 1 left the validity
        region during the march (cannot happen inside a fit's box).
    """
    B = nu.shape[0]
    steps = np.asarray(steps, dtype=np.int64)
    if steps.size == 0:
        return np.empty((B, 0) + S0.shape)
    try:
        run = march(
            np.broadcast_to(S0, (B,) + S0.shape),
            nu,
            d,
            int(steps[-1]),
            observe=Observe(sigma=False, states=steps),
            backend=backend,
            rule=rule,
        )
    except ValidityError as exc:
        raise FitError(
            f"parameter set {exc.batch} left the validity region at transition "
            f"{exc.transition}, cell {exc.cell} (value {exc.value:.3g}); keep 2d + rates "
            "within validity_bound <= 1 (docs/numerics.md)"
        ) from None
    assert run.states is not None
    return np.ascontiguousarray(run.states.transpose(1, 0, 2, 3))


class FitModel:
    """A scene and a data set compiled once: predictions for batches of parameter vectors.

    ``predict(X)`` with ``X`` of shape ``(B, p)`` (values of the free parameters)
    returns the model's fractions at the measured points, ``(B, n)``; no
    :class:`~markovmix._spec.Scene` is built or validated on the way.
    """

    def __init__(
        self,
        scene: Scene,
        data: Measurements,
        params: Sequence[Parameter],
        *,
        backend: str = "auto",
    ) -> None:
        if tuple(scene.component_names) != tuple(data.names) or scene.n_cells != data.n_cells:
            raise FitError(
                f"{data.source}: the measurements were read for components {list(data.names)} "
                f"and {data.n_cells} cells, but the scene has {scene.component_names} and "
                f"{scene.n_cells}; load the data with the scene you fit"
            )
        c = compile_scene(scene)
        self.S0, self.nu0, self.d0 = c.state, c.nu, c.d
        self.params = list(params)
        self.steps = data.steps
        self._pos = np.searchsorted(self.steps, data.step)
        self._comp, self._cell = data.component, data.cell
        self.fraction = data.fraction
        self.sd = data.sd
        self.weights = 1.0 / data.sd if data.sd is not None else np.ones(data.n)
        self.backend = backend
        self.rule = scene.rule

    @property
    def x0(self) -> np.ndarray:
        """The scene's values of the free parameters."""
        return np.array([self.d0 if not p.is_rate else self.nu0[p.a, p.b] for p in self.params])

    def arrays(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rates ``(B, N, N)`` and dispersions ``(B,)`` for parameter vectors ``X (B, p)``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        B = X.shape[0]
        nu = np.broadcast_to(self.nu0, (B,) + self.nu0.shape).copy()
        d = np.full(B, self.d0)
        for i, p in enumerate(self.params):
            if p.is_rate:
                nu[:, p.a, p.b] = X[:, i]
            else:
                d[:] = X[:, i]
        return nu, d

    def profiles(self, X: np.ndarray) -> np.ndarray:
        """States at the measured steps, ``(B, K, N, m)``."""
        nu, d = self.arrays(X)
        return profiles(self.S0, nu, d, self.steps, backend=self.backend, rule=self.rule)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Model fractions at the measured points, ``(B, n)``."""
        P = self.profiles(X)
        return P[:, self._pos, self._comp, self._cell]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """``r_i = (model_i(x) - f_i) / s_i``, shape ``(n,)``."""
        return (self.predict(np.asarray(x)[None])[0] - self.fraction) * self.weights

    def jacobian(
        self,
        x: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        *,
        transform: Callable[[np.ndarray], np.ndarray] | None = None,
        valid: Callable[[np.ndarray], bool] | None = None,
    ) -> np.ndarray:
        """``dr/dx`` by second-order differences from one batched march.

        Central ``(r(x+h) - r(x-h)) / 2h`` inside the box; at a bound the
        one-sided ``(-3 r(x) + 4 r(x+-h) - r(x+-2h)) / (+-2h)``, so no point
        leaves the box. ``h`` is :data:`FD_STEP`.

        Parameters
        ----------
        x, lo, hi : the point and its box
        transform : maps a batch of vectors ``(B, p)`` to parameter vectors, when ``x``
            lives in the optimiser's coordinates (the fit's reparametrisation of ``d``)
        valid : a test of a parameter vector; where ``x + h e_i`` fails it, the
            backward formula is used (the validity bound is non-decreasing, so
            the lower side stays valid)
        """
        x = np.asarray(x, dtype=float)
        p = x.size
        h = FD_STEP
        X = np.repeat(x[None], 2 * p + 1, axis=0)
        mode = np.zeros(p, dtype=int)  # 0 central, +1 forward, -1 backward
        for i in range(p):
            up = x.copy()
            up[i] += h
            if x[i] - h < lo[i]:
                mode[i] = 1
            elif x[i] + h > hi[i] or (valid is not None and not valid(up)):
                mode[i] = -1
            if mode[i] == 0:
                X[2 * i, i] += h
                X[2 * i + 1, i] -= h
            else:
                X[2 * i, i] += mode[i] * h
                X[2 * i + 1, i] += mode[i] * 2 * h
        R = (self.predict(X if transform is None else transform(X)) - self.fraction) * self.weights
        J = np.empty((R.shape[1], p))
        for i in range(p):
            if mode[i] == 0:
                J[:, i] = (R[2 * i] - R[2 * i + 1]) / (2 * h)
            else:
                J[:, i] = (-3 * R[-1] + 4 * R[2 * i] - R[2 * i + 1]) / (mode[i] * 2 * h)
        return J


# -- the fit -----------------------------------------------------------------


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit` found.

    Attributes
    ----------
    parameters : {name: fitted value}
    standard_errors : {name: standard error} (``inf`` when not identifiable)
    covariance, correlation : arrays (p, p) in the order of ``parameters``
    residual_norm : ``sqrt(sum r_i^2)`` of the (weighted) residuals at the solution
    residuals : array (n,) of ``r_i``; predicted : array (n,) model fractions
    residual_variance : ``s^2`` used in the covariance (1.0 when weighted)
    weighted : True when the data gave ``sd`` (cov = (J^T J)^-1), else cov = s^2 (J^T J)^-1
    n_points, dof : number of points and ``n - p``
    scene : the fitted :class:`Scene` (valid; ``scene.to_json()`` writes it)
    initial : the scene fitted from
    bounds : {name: (lo, hi)} the (last) box the optimiser used
    bounds_lowered : names whose upper bound in that box was lowered to stay inside
        validity_bound <= 1
    at_bound : names that ended on a bound (their standard errors assume an interior optimum)
    success, message, nfev : from least_squares (nfev counts residual evaluations)
    data : the measurements; profile_steps, profiles : model states (K, N, m) at the
        measured steps, at the fitted values (for plots)
    """

    parameters: dict[str, float]
    standard_errors: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    residual_norm: float
    residuals: np.ndarray
    predicted: np.ndarray
    residual_variance: float
    weighted: bool
    n_points: int
    dof: int
    scene: Scene
    initial: Scene
    bounds: dict[str, tuple[float, float]]
    bounds_lowered: tuple[str, ...]
    at_bound: tuple[str, ...]
    success: bool
    message: str
    nfev: int
    data: Measurements
    profile_steps: np.ndarray
    profiles: np.ndarray
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: ``parameters``, ``standard_errors``, ``residual_norm``, ``scene``, ...

        Non-finite numbers (a standard error of a non-identifiable parameter)
        are written as ``null``.
        """

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        names = list(self.parameters)
        return {
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "standard_errors": {k: num(v) for k, v in self.standard_errors.items()},
            "residual_norm": float(self.residual_norm),
            "scene": self.scene.model_dump(mode="json", exclude_none=True, exclude_defaults=True),
            "correlation": {
                "names": names,
                "matrix": [[num(x) for x in row] for row in self.correlation],
            },
            "weighted": self.weighted,
            "residual_variance": float(self.residual_variance),
            "n_points": self.n_points,
            "dof": self.dof,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "bounds_lowered": list(self.bounds_lowered),
            "at_bound": list(self.at_bound),
            "success": self.success,
            "message": self.message,
            "nfev": self.nfev,
            "data": self.data.source,
            "notes": list(self.notes),
        }

    def summary(self) -> str:
        """A few lines for a human: values with standard errors, residuals, correlations."""
        names = self.scene.component_names
        scene = self.scene.name or "scene"
        k = len(self.profile_steps)
        w = "weighted by the data's sd" if self.weighted else "unweighted (no sd column)"
        ks = self.profile_steps
        dt = self.scene.transition_duration
        span = (
            f", t = {ks[0] * dt:g}..{ks[-1] * dt:g} {self.scene.time_unit}"
            if dt is not None
            else f", steps {ks[0]}..{ks[-1]}"
        )
        lines = [
            f"fit of {scene} to {self.data.source}: {self.n_points} points at {k} "
            f"measured step(s){span}, {len(self.parameters)} free parameter(s), {w}"
        ]
        for name, v in self.parameters.items():
            se = self.standard_errors[name]
            label = name
            mt = _RATE.match(name)
            if mt:
                label += f" ({names[int(mt.group(1))]} into {names[int(mt.group(2))]})"
            flag = "  [at bound]" if name in self.at_bound else ""
            lines.append(f"  {label} = {v:.6g} +- {se:#.2g}{flag}")
        if not self.parameters:
            lines.append("  nothing free: the scene is evaluated as it is")
        chi = "chi2" if self.weighted else "sum of squares"
        lines.append(
            f"  residual norm {self.residual_norm:.6g} ({chi} {self.residual_norm**2:.6g}, "
            f"{self.dof} dof, per dof {self.residual_norm**2 / max(self.dof, 1):.4g})"
        )
        if not self.weighted and self.dof > 0:
            lines.append(
                f"  estimated scatter of a point s = {math.sqrt(self.residual_variance):.4g} "
                "(used for the standard errors)"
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
        if self.parameters:
            lines.append(
                f"  {'converged' if self.success else 'NOT converged'}: {self.message} "
                f"({self.nfev} evaluations)"
            )
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def _effective_upper(
    params: list[Parameter], x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, model: FitModel
) -> np.ndarray:
    """Largest ``hi(t) = x0 + t (hi - x0)``, ``t`` in [0, 1], with validity_bound(hi(t)) <= 1."""

    def bound(x: np.ndarray) -> float:
        nu, d = model.arrays(x[None])
        return float(validity_bound(nu[0], d[0]))

    if bound(hi) <= 1.0:
        return hi
    a, b = 0.0, 1.0  # bound(x0 + a (hi - x0)) <= 1 < bound(x0 + b (hi - x0))
    for _ in range(60):
        t = 0.5 * (a + b)
        if bound(x0 + t * (hi - x0)) <= 1.0:
            a = t
        else:
            b = t
    return x0 + a * (hi - x0)


def fit(
    scene: Scene,
    data: Measurements,
    free: Sequence[str] = (),
    *,
    bounds: Mapping[str, Sequence[float]] | None = None,
    max_nfev: int | None = None,
    backend: str = "auto",
) -> FitResult:
    """Fit the free parameters of ``scene`` to measured profiles by least squares.

    Minimises ``sum_i r_i^2`` with ``r_i = (model_i(x) - f_i) / s_i`` (``s_i`` the
    data's ``sd``, or 1) over the box ``bounds`` with
    :func:`scipy.optimize.least_squares` (method :data:`LSQ_METHOD`), starting
    from the scene's own values (clipped into the box).

    Parameters
    ----------
    scene : the scene: initial state, fixed parameters and starting values
    data : measurements loaded for this scene (:func:`~markovmix._data.load_measurements`)
    free : parameter names (see :func:`resolve_free`); empty: nothing is fitted and the
        scene is returned unchanged with its residual norm
    bounds : {name or group: (lo, hi)}; defaults ``dispersion`` (0, 0.5) and
        ``segregation_rates`` (0, 1). Upper bounds are lowered, towards the current
        point, as far as needed for validity_bound <= 1 on the whole box; the box
        is moved when the optimum lands on such a lowered bound (module docstring).
    max_nfev : cap on residual evaluations (least_squares' default when None)
    backend : the engine's backend for the model evaluations (:mod:`markovmix._engine`)

    Returns
    -------
    FitResult
        Covariance ``(J^T J)^-1`` when the data give ``sd``, otherwise
        ``s^2 (J^T J)^-1`` with ``s^2 = sum r_i^2 / (n - p)``.

    Raises
    ------
    FitError
        Unknown parameter, bad bounds, too few points, or a start outside the
        validity region.
    """
    scene = as_scene(scene)
    if not isinstance(data, Measurements):
        raise FitError(
            f"data is {type(data).__name__}, not measurements; give load_measurements(path, "
            "scene) or make_measurements(scene, step, component, cell, fraction)"
        )
    params = resolve_free(scene, free)
    model = FitModel(scene, data, params, backend=backend)
    p, n = len(params), data.n
    weighted = data.sd is not None
    notes: list[str] = []
    if p == 0:
        r = model.residuals(np.empty(0))
        P = model.profiles(np.empty((1, 0)))[0]
        norm = float(np.sqrt(r @ r))
        return FitResult(
            parameters={},
            standard_errors={},
            covariance=np.empty((0, 0)),
            correlation=np.empty((0, 0)),
            residual_norm=norm,
            residuals=r,
            predicted=r / model.weights + model.fraction,
            residual_variance=1.0 if weighted else float(r @ r / max(n, 1)),
            weighted=weighted,
            n_points=n,
            dof=n,
            scene=scene,
            initial=scene,
            bounds={},
            bounds_lowered=(),
            at_bound=(),
            success=True,
            message="nothing free",
            nfev=1,
            data=data,
            profile_steps=model.steps,
            profiles=P,
            notes=(),
        )
    need = p if weighted else p + 1
    if n < need:
        raise FitError(
            f"{data.source}: {n} point(s) for {p} free parameter(s); need at least {need}"
            + (
                ""
                if weighted
                else " (without an sd column the scatter is estimated from the "
                "residuals, which takes one more point)"
            )
        )
    lo, hi_req = _bounds(params, bounds)
    x0 = np.clip(model.x0, lo, hi_req)
    nu0, d0 = model.arrays(x0[None])
    b0 = float(validity_bound(nu0[0], d0[0]))
    if b0 > 1.0:
        raise FitError(
            f"the start (the scene's values clipped into the bounds) has validity_bound {b0:.4g} "
            "> 1: some transition probability could leave [0, 1]. Start from a scene with "
            "2d + rates inside the validity region (markovmix validate, docs/numerics.md), or "
            "lower the bounds"
        )
    jd = next((i for i, pp in enumerate(params) if not pp.is_rate), None)

    def room(X: np.ndarray) -> np.ndarray:
        """Largest allowed d for the rates of each row: min(hi_d, (1 - G(nu)) / 2), where
        validity_bound(nu, d) = 2 d + G(nu) (every piece of the bound carries 2 d)."""
        nu, _ = model.arrays(X)
        g = validity_bound(nu, np.zeros(len(nu)))
        return np.minimum(hi_req[jd], (1.0 - g) / 2)

    def to_x(Y: np.ndarray) -> np.ndarray:
        """Optimiser coordinates to parameters: d = lo_d + u (room - lo_d), rates as they are."""
        Y = np.atleast_2d(Y)
        if jd is None:
            return Y
        X = Y.copy()
        X[:, jd] = lo[jd] + Y[:, jd] * (room(Y) - lo[jd])
        return X

    def valid(xv: np.ndarray) -> bool:
        nu, d = model.arrays(xv[None])
        return float(validity_bound(nu[0], d[0])) <= 1.0

    def rates_only(y: np.ndarray) -> np.ndarray:
        y = y.copy()
        if jd is not None:
            y[jd] = lo[jd]
        return y

    # optimiser coordinates y: the rates themselves, and d as its share u in [0, 1] of the
    # room the rates leave it; the rates' box is kept valid with d at its lower bound
    lo_y, hi_y_req, y0 = lo.copy(), hi_req.copy(), x0.copy()
    if jd is not None:
        lo_y[jd], hi_y_req[jd] = 0.0, 1.0
        r0 = float(room(x0[None])[0])
        y0[jd] = 0.0 if r0 <= lo[jd] else min(1.0, (x0[jd] - lo[jd]) / (r0 - lo[jd]))
    # the moving box of the rates: hi pulled from the requested bounds towards the current
    # point until validity_bound <= 1 on the whole box; when the optimum lands on such a
    # lowered bound, the box is rebuilt around it and the search continues from there
    nfev = 0
    for _round in range(MAX_BOX_ROUNDS):
        hi_y = _effective_upper(params, rates_only(y0), lo_y, rates_only(hi_y_req), model)
        if jd is not None:
            hi_y[jd] = 1.0
        degenerate = [params[i].name for i in range(p) if not hi_y[i] > lo_y[i]]
        if degenerate:
            raise FitError(
                f"no room to fit {degenerate}: the start already sits on the validity limit "
                "(validity_bound = 1) at the lower bound; start from smaller values"
            )
        y0 = np.clip(y0, lo_y, hi_y)
        box = (lo_y, hi_y)
        sol = least_squares(
            lambda y: model.residuals(to_x(y)[0]),
            y0,
            jac=lambda y, box=box: model.jacobian(y, *box, transform=to_x),
            bounds=box,
            method=LSQ_METHOD,
            x_scale=1.0,
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
            max_nfev=None if max_nfev is None else max(1, max_nfev - nfev),
        )
        nfev += int(sol.nfev)
        ys = np.clip(sol.x, lo_y, hi_y)
        pinned = [
            i
            for i in range(p)
            if hi_y[i] < hi_y_req[i]
            and (sol.active_mask[i] == 1 or hi_y[i] - ys[i] <= 1e-9 * (hi_y[i] - lo_y[i]))
        ]
        nu_s, d_s = model.arrays(rates_only(ys)[None])
        rates_at_limit = float(validity_bound(nu_s[0], d_s[0])) >= 1.0 - 1e-9
        if not pinned or rates_at_limit or (max_nfev is not None and nfev >= max_nfev):
            break
        y0 = ys
    else:
        notes.append(
            f"the search box was moved {MAX_BOX_ROUNDS} times and the optimum still "
            "sits on a bound lowered for validity; the fit may not be finished"
        )
    x = to_x(ys)[0]
    # the box in parameter space; d's upper bound is the room the fitted rates leave it
    hi = hi_y.copy()
    if jd is not None:
        hi[jd] = float(room(x[None])[0])
    nu_x, d_x = model.arrays(x[None])
    at_limit = float(validity_bound(nu_x[0], d_x[0])) >= 1.0 - 1e-9
    if at_limit:
        notes.append(
            "the fit ended on the validity limit (validity_bound = 1): the data pull "
            "2d + rates to the edge where a probability could leave [0, 1]"
        )
    lowered = tuple(params[i].name for i in range(p) if hi[i] < hi_req[i])
    if lowered:
        notes.append(
            "upper bound(s) lowered to keep validity_bound <= 1: "
            + ", ".join(
                f"{params[i].name} {hi_req[i]:g} -> {hi[i]:.4g}"
                for i in range(p)
                if hi[i] < hi_req[i]
            )
            + (
                " (d: the room (1 - G(nu)) / 2 the fitted rates leave)"
                if jd is not None and params[jd].name in lowered
                else ""
            )
        )
    span = np.maximum(hi - lo, 1e-300)
    at = tuple(
        params[i].name
        for i in range(p)
        if (i != jd and sol.active_mask[i] != 0)
        or x[i] - lo[i] <= 1e-9 * span[i]
        or hi[i] - x[i] <= 1e-9 * span[i]
    )
    r = model.residuals(x)
    J = model.jacobian(x, lo, hi_req, valid=valid)
    ss = float(r @ r)
    dof = n - p
    s2 = 1.0 if weighted else ss / dof
    # (J^T J)^-1 through the SVD of J, which keeps the conditioning of J, not of J^T J
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = np.finfo(float).eps * max(J.shape) * (sv[0] if sv.size else 0.0)
    if sv.size == p and sv[-1] > tol:
        cov = (Vt.T / sv**2) @ Vt * s2
        se = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(se, se)
    else:
        cov = np.full((p, p), np.inf)
        se = np.full(p, np.inf)
        corr = np.full((p, p), np.nan)
        notes.append(
            "the Jacobian is rank deficient: the free parameters cannot all be "
            "determined from these data (standard errors are infinite)"
        )
    np.fill_diagonal(corr, 1.0)
    if at:
        notes.append(
            f"{', '.join(at)} ended on a bound; the standard error assumes an interior "
            "optimum and is not a confidence interval there"
        )
    if any(pp.is_rate and scene.segregation_rates[pp.a][pp.b] == 0 for pp in params):
        notes.append(
            "a rate that is 0 in the scene was freed: the model jumps where it leaves 0 "
            "(the set of displaceable components changes)"
        )
    fitted = _with_values(scene, params, x)
    P = model.profiles(x[None])[0]
    return FitResult(
        parameters={pp.name: float(x[i]) for i, pp in enumerate(params)},
        standard_errors={pp.name: float(se[i]) for i, pp in enumerate(params)},
        covariance=cov,
        correlation=corr,
        residual_norm=math.sqrt(ss),
        residuals=r,
        predicted=r / model.weights + model.fraction,
        residual_variance=s2,
        weighted=weighted,
        n_points=n,
        dof=dof,
        scene=fitted,
        initial=scene,
        bounds={pp.name: (float(lo[i]), float(hi[i])) for i, pp in enumerate(params)},
        bounds_lowered=lowered,
        at_bound=at,
        success=bool(sol.success),
        message=str(sol.message),
        nfev=nfev,
        data=data,
        profile_steps=model.steps,
        profiles=P,
        notes=tuple(notes),
    )


def _with_values(scene: Scene, params: Sequence[Parameter], x: np.ndarray) -> Scene:
    """A validated copy of ``scene`` with the parameters set to ``x``."""
    spec = scene.model_dump()
    rates = [list(row) for row in spec["segregation_rates"]]
    for pp, v in zip(params, x):
        if pp.is_rate:
            rates[pp.a][pp.b] = float(v)
        else:
            spec["dispersion"] = float(v)
    spec["segregation_rates"] = rates
    return Scene.model_validate(spec)


def synthesize(
    scene: Scene,
    steps: Sequence[int],
    *,
    sd: float,
    rng: np.random.Generator,
    repeats: int = 1,
    with_sd: bool = True,
) -> Measurements:
    """Synthetic measurements: the scene's profiles at ``steps`` plus Gaussian noise.

    ``f = S_k[a, j] + e`` with ``e ~ N(0, sd^2)`` independently for every
    component, cell, step and repeat (no clipping, so the noise model is exact).

    Parameters
    ----------
    scene : the "true" scene
    steps : measured transitions (distinct, >= 0)
    sd : noise standard deviation (>= 0)
    rng : the random generator (explicit: no hidden seed)
    repeats : rows per (step, component, cell)
    with_sd : write the ``sd`` column (else the fit must estimate the scatter)
    """
    ks = np.unique(np.asarray(steps, dtype=np.int64))
    c = compile_scene(scene)
    P = profiles(c.state, c.nu[None], np.array([c.d]), ks, rule=c.rule)[0]  # (K, N, m)
    K, N, m = P.shape
    kk, aa, jj = (
        g.ravel() for g in np.meshgrid(np.arange(K), np.arange(N), np.arange(m), indexing="ij")
    )
    kk, aa, jj = (np.tile(g, repeats) for g in (kk, aa, jj))
    f = P[kk, aa, jj] + rng.normal(0.0, sd, size=kk.size)
    return make_measurements(
        scene,
        ks[kk],
        aa,
        jj + 1,
        f,
        sd if with_sd else None,
        source=f"synthetic ({scene.name or 'scene'}, sd {sd:g})",
    )


# -- thin-layer segregation velocity (the paper's procedure) -----------------


def half_arrival_time(
    times: Sequence[float], fractions: Sequence[float], *, level: float = 0.5, total: float = 1.0
) -> float:
    """Time at which ``level`` (50 %) of the tested material has reached the bottom cell.

    ``fractions[i] / total`` is the share of the thin layer found in the bottom
    cell at ``times[i]``. The result is the first crossing of ``level``, by
    linear interpolation between the two bracketing samples:

        t50 = t[i-1] + (level - q[i-1]) (t[i] - t[i-1]) / (q[i] - q[i-1]),   q = fractions / total

    with ``i`` the first sample where ``q[i] >= level``.

    Parameters
    ----------
    times : strictly increasing, finite
    fractions : finite, one per time
    level : the share that defines arrival (0 < level < 1)
    total : the value of ``fractions`` that means "all of it has arrived"
        (e.g. the bottom-cell volume fraction of a complete arrival)

    Raises
    ------
    MarkovmixError
        Bad input, the level already reached at the first sample (the crossing
        is not resolved), or never reached.
    """
    t = np.asarray(times, dtype=float)
    q = np.asarray(fractions, dtype=float)
    if t.ndim != 1 or q.shape != t.shape or t.size < 2:
        raise MarkovmixError(
            "half_arrival_time: give times and fractions as two 1-d sequences of "
            "equal length, at least 2 samples"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise MarkovmixError("half_arrival_time: times and fractions must be finite numbers")
    if np.any(np.diff(t) <= 0):
        raise MarkovmixError("half_arrival_time: times must be strictly increasing")
    if not (0 < level < 1) or not (math.isfinite(total) and total > 0):
        raise MarkovmixError(
            f"half_arrival_time: level {level!r} must be in (0, 1) and total {total!r} > 0"
        )
    q = q / total
    above = np.nonzero(q >= level)[0]
    if above.size == 0:
        raise MarkovmixError(
            f"half_arrival_time: the share in the bottom cell never reaches {level:g} (largest "
            f"{q.max():.3g} at t = {t[np.argmax(q)]:g}); measure longer, or check 'total'"
        )
    i = int(above[0])
    if i == 0:
        raise MarkovmixError(
            f"half_arrival_time: the share is already {q[0]:.3g} >= {level:g} at the first "
            f"sample t = {t[0]:g}; the crossing is not resolved, add earlier samples"
        )
    return float(t[i - 1] + (level - q[i - 1]) * (t[i] - t[i - 1]) / (q[i] - q[i - 1]))


def segregation_velocity(
    distance: float,
    t50: float | None = None,
    *,
    times: Sequence[float] | None = None,
    fractions: Sequence[float] | None = None,
    total: float = 1.0,
) -> float:
    """Segregation velocity from a thin-layer experiment: ``V = distance / t50``.

    ``distance`` is the distance between the coarse bed's top and bottom cells
    (the path the tested layer travels); ``t50`` the time at which 50 % of it
    has arrived in the bottom cell, given directly or found from a time series
    by :func:`half_arrival_time`. V is in distance units per time unit.
    """
    if (t50 is None) == (times is None or fractions is None):
        raise MarkovmixError("segregation_velocity: give either t50, or times and fractions")
    if t50 is None:
        t50 = half_arrival_time(times, fractions, total=total)  # type: ignore[arg-type]
    if not (math.isfinite(distance) and distance > 0):
        raise MarkovmixError(
            f"segregation_velocity: distance {distance!r} must be a positive number"
        )
    if not (math.isfinite(t50) and t50 > 0):
        raise MarkovmixError(f"segregation_velocity: t50 {t50!r} must be a positive time")
    return float(distance / t50)


def segregation_rate(velocity: float, dt: float, dx: float) -> float:
    """The model's rate from a velocity: ``nu = V dt / dx`` (a probability per transition).

    E.g. the paper's ``V13 = 2.95 cm/min`` with ``dt = 0.1 min``, ``dx = 1 cm``
    gives ``nu13 = 0.295``. A result above 1 is refused: shorten ``dt``.
    """
    for name, v in (("velocity", velocity), ("dt", dt), ("dx", dx)):
        if not math.isfinite(v) or v < 0 or (name != "velocity" and v == 0):
            raise MarkovmixError(f"segregation_rate: {name} {v!r} must be a finite number > 0")
    nu = velocity * dt / dx
    if nu > 1:
        raise MarkovmixError(
            f"segregation_rate: V dt / dx = {nu:.4g} > 1 is not a probability; "
            "choose a shorter transition duration dt or larger cells dx"
        )
    return float(nu)
