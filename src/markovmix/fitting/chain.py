"""Fitting a chain scene to measured profiles by least squares.

The paper (Mizonov et al. 2017) measured the segregation velocities in separate
thin-layer experiments (:mod:`markovmix.fitting.thin_layer`) and then fitted the dispersion
probability ``d`` by least squares to photographed fraction profiles. :func:`fit` does the
second step for any set of free parameters (:mod:`markovmix.fitting.parameters`), on the
model of :mod:`markovmix.fitting.model`. Physical scenes with physical free parameters (D,
V), measurements at any times over depth intervals and several experiments at once are
fitted by :mod:`markovmix.fitting.physical`.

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
  :func:`~markovmix.engine.kernel.validity_bound` ``<= 1``, so no run needs a run-time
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
  errors are ``sqrt(diag cov)``, correlations ``cov_ij / sqrt(cov_ii cov_jj)``;
- a free rate that ends at 0, or starts there, under the proportional rule (where the
  model jumps at 0) is also fitted held at exactly 0 and the better fit reported
  (:mod:`markovmix.fitting.zero_rates`, :func:`_held_at_zero`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from markovmix.arguments import Backend
from markovmix.engine.kernel import validity_bound
from markovmix.errors import FitError
from markovmix.fitting.data import Measurements
from markovmix.fitting.model import FitModel, linear_covariance
from markovmix.fitting.parameters import (
    Bounds,
    Parameter,
    bounds_of,
    resolve_free,
    with_values,
)
from markovmix.fitting.result import FitResult
from markovmix.fitting.zero_rates import (
    START_SHARE,
    candidates,
    comparison_note,
    embed,
    flipping,
    start_note,
    zero_wins,
)
from markovmix.scene.loaders import as_scene
from markovmix.scene.spec import Scene

#: How many times the search box may be rebuilt around the current optimum (see :func:`fit`).
MAX_BOX_ROUNDS = 20
#: least_squares method: "dogbox" (active-set, small problems with bounds) handles optima on a
#: bound, e.g. d on the validity limit, far better than "trf" here.
LSQ_METHOD = "dogbox"


def _effective_upper(x0: np.ndarray, hi: np.ndarray, model: FitModel) -> np.ndarray:
    """Largest ``hi(t) = x0 + t (hi - x0)``, ``t`` in [0, 1], with validity_bound(hi(t)) <= 1
    (by bisection: the bound is non-decreasing in every rate)."""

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


class _Coordinates:
    """The optimiser's coordinates ``y``: the rates as they are, and a free ``d`` as its
    share ``u`` in [0, 1] of the room the rates leave it,
    ``d = lo_d + u (room(nu) - lo_d)`` with ``room = min(hi_d, (1 - G(nu)) / 2)``, since
    ``validity_bound(nu, d) = 2 d + G(nu)`` (every piece of the bound carries ``2 d``)."""

    def __init__(
        self, model: FitModel, params: list[Parameter], lo: np.ndarray, hi: np.ndarray
    ) -> None:
        self.model, self.params, self.lo, self.hi = model, params, lo, hi
        self.jd = next((i for i, pp in enumerate(params) if not pp.is_rate), None)

    def room(self, X: np.ndarray) -> np.ndarray:
        """The largest allowed ``d`` for the rates of each row of ``X``."""
        nu, _ = self.model.arrays(X)
        g = validity_bound(nu, np.zeros(len(nu)))
        return np.minimum(self.hi[self.jd], (1.0 - g) / 2)

    def to_x(self, Y: np.ndarray) -> np.ndarray:
        """Optimiser coordinates (B, p) to parameter vectors (B, p)."""
        Y = np.atleast_2d(Y)
        if self.jd is None:
            return Y
        X = Y.copy()
        jd, lo = self.jd, self.lo
        X[:, jd] = lo[jd] + Y[:, jd] * (self.room(Y) - lo[jd])
        return X

    def of(self, x: np.ndarray) -> np.ndarray:
        """The coordinates of the parameter vector ``x`` (its ``d`` as a share of its room)."""
        y = x.copy()
        if self.jd is not None:
            jd, lo = self.jd, self.lo
            r = float(self.room(x[None])[0])
            y[jd] = 0.0 if r <= lo[jd] else min(1.0, (x[jd] - lo[jd]) / (r - lo[jd]))
        return y

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The requested box in coordinates: ``d``'s share in [0, 1]."""
        lo, hi = self.lo.copy(), self.hi.copy()
        if self.jd is not None:
            lo[self.jd], hi[self.jd] = 0.0, 1.0
        return lo, hi

    def rates_only(self, y: np.ndarray) -> np.ndarray:
        """``y`` with ``d`` at its lower bound: the corner whose validity the rates' box keeps."""
        y = y.copy()
        if self.jd is not None:
            y[self.jd] = self.lo[self.jd]
        return y

    def valid(self, x: np.ndarray) -> bool:
        nu, d = self.model.arrays(x[None])
        return float(validity_bound(nu[0], d[0])) <= 1.0

    def at_limit(self, x: np.ndarray) -> bool:
        nu, d = self.model.arrays(x[None])
        return float(validity_bound(nu[0], d[0])) >= 1.0 - 1e-9


def _search(
    c: _Coordinates, y0: np.ndarray, max_nfev: int | None
) -> tuple[Any, np.ndarray, np.ndarray, int, list[str]]:
    """least_squares in a moving box: the rates' upper bounds are pulled from the requested
    ones towards the current point until validity_bound <= 1 on the whole box; when the
    optimum lands on such a lowered bound, the box is rebuilt around it and the search
    goes on (at most :data:`MAX_BOX_ROUNDS` times). Returns the last solution, its point
    (clipped into its box), that box's upper corner, the evaluations and notes."""
    model, params, p = c.model, c.params, len(c.params)
    lo_y, hi_y_req = c.box()
    nfev, notes = 0, []
    for _round in range(MAX_BOX_ROUNDS):
        hi_y = _effective_upper(c.rates_only(y0), c.rates_only(hi_y_req), model)
        if c.jd is not None:
            hi_y[c.jd] = 1.0
        degenerate = [params[i].name for i in range(p) if not hi_y[i] > lo_y[i]]
        if degenerate:
            raise FitError(
                f"no room to fit {degenerate}: the start already sits on the validity limit "
                "(validity_bound = 1) at the lower bound; start from smaller values"
            )
        y0 = np.clip(y0, lo_y, hi_y)
        box = (lo_y, hi_y)
        sol = least_squares(
            lambda y: model.residuals(c.to_x(y)[0]),
            y0,
            jac=lambda y, box=box: model.jacobian(y, *box, transform=c.to_x),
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
        out_of_budget = max_nfev is not None and nfev >= max_nfev
        if not pinned or c.at_limit(c.rates_only(ys)) or out_of_budget:
            break
        y0 = ys
    else:
        notes.append(
            f"the search box was moved {MAX_BOX_ROUNDS} times and the optimum still "
            "sits on a bound lowered for validity; the fit may not be finished"
        )
    return sol, ys, hi_y, nfev, notes


def _nothing_free(scene: Scene, data: Measurements, model: FitModel) -> FitResult:
    """The scene evaluated as it is, when no parameter is free."""
    r = model.residuals(np.empty(0))
    n = data.n
    weighted = data.sd is not None
    return FitResult(
        parameters={},
        standard_errors={},
        covariance=np.empty((0, 0)),
        correlation=np.empty((0, 0)),
        residual_norm=float(np.sqrt(r @ r)),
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
        solver_message="nothing free",
        nfev=1,
        data=data,
        profile_steps=model.steps,
        profiles=model.profiles(np.empty((1, 0)))[0],
        notes=(),
    )


def _lowered_note(
    params: list[Parameter], hi: np.ndarray, hi_req: np.ndarray, jd: int | None
) -> str:
    lowered = [i for i in range(len(params)) if hi[i] < hi_req[i]]
    return (
        "upper bound(s) lowered to keep validity_bound <= 1: "
        + ", ".join(f"{params[i].name} {hi_req[i]:g} -> {hi[i]:.4g}" for i in lowered)
        + (" (d: the room (1 - G(nu)) / 2 the fitted rates leave)" if jd in lowered else "")
    )


def _where_it_ended(
    c: _Coordinates, sol: Any, ys: np.ndarray, hi_y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], tuple[str, ...], list[str]]:
    """The fitted parameters; their last box in parameter space (``d``'s upper bound is
    the room the fitted rates leave it); the names whose upper bounds were lowered for
    validity, and those that ended on a bound; and the notes that say so."""
    params, lo, hi_req, p = c.params, c.lo, c.hi, len(c.params)
    x = c.to_x(ys)[0]
    hi = hi_y.copy()
    if c.jd is not None:
        hi[c.jd] = float(c.room(x[None])[0])
    notes = []
    if c.at_limit(x):
        notes.append(
            "the fit ended on the validity limit (validity_bound = 1): the data pull "
            "2d + rates to the edge where a probability could leave [0, 1]"
        )
    lowered = tuple(params[i].name for i in range(p) if hi[i] < hi_req[i])
    if lowered:
        notes.append(_lowered_note(params, hi, hi_req, c.jd))
    span = np.maximum(hi - lo, 1e-300)
    at = tuple(
        params[i].name
        for i in range(p)
        if (i != c.jd and sol.active_mask[i] != 0)
        or x[i] - lo[i] <= 1e-9 * span[i]
        or hi[i] - x[i] <= 1e-9 * span[i]
    )
    return x, hi, lowered, at, notes


def fit(
    scene: Scene,
    data: Measurements,
    free: Sequence[str] = (),
    *,
    bounds: Bounds | None = None,
    max_nfev: int | None = None,
    backend: Backend = "auto",
) -> FitResult:
    """Fit the free parameters of ``scene`` to measured profiles by least squares.

    Minimises ``sum_i r_i^2`` with ``r_i = (model_i(x) - f_i) / s_i`` (``s_i`` the
    data's ``sd``, or 1) over the box ``bounds`` with
    :func:`scipy.optimize.least_squares` (method :data:`LSQ_METHOD`), starting
    from the scene's own values (clipped into the box). The search is :func:`_search`,
    its end :func:`_where_it_ended`, the errors :func:`_fitted`.

    Parameters
    ----------
    scene : the scene: initial state, fixed parameters and starting values
    data : measurements loaded for this scene (:func:`~markovmix.fitting.data.load_measurements`)
    free : parameter names (see :func:`resolve_free`); empty: nothing is fitted and the
        scene is returned unchanged with its residual norm
    bounds : {name or group: (lo, hi)}, or (name, (lo, hi)) pairs; names as in ``free``
        (``segregation_rates[fine][coarse]`` too), each parameter or group at most once
        (an entry's bound overrides its group's); defaults ``dispersion`` (0, 0.5) and
        ``segregation_rates`` (0, 1). Upper bounds are lowered, towards the current
        point, as far as needed for validity_bound <= 1 on the whole box; the box
        is moved when the optimum lands on such a lowered bound (module docstring).
    max_nfev : cap on residual evaluations (least_squares' default when None)
    backend : the engine's backend for the model evaluations (:mod:`markovmix.engine.march`)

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
    if not params:
        return _nothing_free(scene, data, model)
    _check_points(data, len(params))
    lo, hi_req = bounds_of(scene, params, bounds)
    return _fit_in_box(scene, data, params, model, (lo, hi_req), max_nfev, backend)


def _fit_in_box(
    scene: Scene,
    data: Measurements,
    params: list[Parameter],
    model: FitModel,
    box: tuple[np.ndarray, np.ndarray],
    max_nfev: int | None,
    backend: Backend,
) -> FitResult:
    """The search in the requested ``box`` (:func:`_search`), its end, the result, and the
    comparison with the free rates that matter held at 0 (:func:`_held_at_zero`)."""
    lo, hi_req = box
    c = _Coordinates(model, params, lo, hi_req)
    x0, at_zero, notes = _start(c, scene.rule)
    sol, ys, hi_y, nfev, search_notes = _search(c, c.of(x0), max_nfev)
    x, hi, lowered, at, end_notes = _where_it_ended(c, sol, ys, hi_y)
    notes += search_notes + end_notes
    result = _fitted(scene, data, c, x, (hi, lowered, at), sol, nfev, notes)
    return _held_at_zero(scene, data, params, box, result, at_zero, max_nfev, backend)


def _held_at_zero(
    scene: Scene,
    data: Measurements,
    params: list[Parameter],
    box: tuple[np.ndarray, np.ndarray],
    result: FitResult,
    at_zero: list[int],
    max_nfev: int | None,
    backend: Backend,
) -> FitResult:
    """``result``, or the fit with the free rates that ended at 0 (or started there) held
    at exactly 0 where that is a jump of the model (:mod:`markovmix.fitting.zero_rates`),
    whichever has the smaller sum of squares; the other is named in a note. The fit held
    at 0 is itself a fit (this function again, for the rates still free)."""
    lo, hi_req = box
    x = np.array([result.parameters[pp.name] for pp in params])
    rates = [i for i, pp in enumerate(params) if pp.is_rate]
    cand = candidates(x, lo, hi_req, rates, 1e-9, at_zero)
    nu = np.array(result.scene.segregation_rates, dtype=float)
    held = [cand[k] for k in flipping(scene.rule, nu, [(params[i].a, params[i].b) for i in cand])]
    if not held:
        return result
    names = [params[i].name for i in held]
    rest = [i for i in range(len(params)) if i not in held]
    start = with_values(result.scene, [params[i] for i in held], np.zeros(len(held)))
    free = [params[i] for i in rest]
    model = FitModel(start, data, free, backend=backend)
    zero = (
        _fit_in_box(start, data, free, model, (lo[rest], hi_req[rest]), max_nfev, backend)
        if free
        else _nothing_free(start, data, model)
    )
    ss, ss0 = result.residual_norm**2, zero.residual_norm**2
    won = zero_wins(ss, ss0)
    note = comparison_note(names, x[held], (ss, ss0), (result.dof, zero.dof), result.weighted, won)
    nfev = result.nfev + zero.nfev
    if not won:
        return replace(result, notes=result.notes + (note,), nfev=nfev)
    order = [pp.name for pp in params]
    fixed = tuple(n for n in order if n in names or n in zero.fixed)
    keep = [i for i, n in enumerate(order) if n not in fixed]
    cov, corr = embed(
        zero.covariance[np.ix_(_sub(zero, order, keep), _sub(zero, order, keep))],
        zero.correlation[np.ix_(_sub(zero, order, keep), _sub(zero, order, keep))],
        keep,
        len(order),
    )
    return replace(
        zero,
        parameters={n: float(zero.parameters.get(n, 0.0)) for n in order},
        standard_errors={n: 0.0 if n in fixed else zero.standard_errors[n] for n in order},
        covariance=cov,
        correlation=corr,
        bounds={pp.name: zero.bounds.get(pp.name, result.bounds[pp.name]) for pp in params},
        fixed=fixed,
        initial=scene,
        nfev=nfev,
        notes=zero.notes + (note,),
    )


def _sub(r: FitResult, order: list[str], keep: list[int]) -> list[int]:
    """The positions in ``r.parameters`` of the names ``order[keep]``."""
    names = list(r.parameters)
    return [names.index(order[i]) for i in keep]


def _check_points(data: Measurements, p: int) -> None:
    """Refuse fewer points than free parameters (one more without ``sd``: the scatter is
    estimated from the residuals)."""
    weighted = data.sd is not None
    need = p if weighted else p + 1
    if data.n < need:
        raise FitError(
            f"{data.source}: {data.n} point(s) for {p} free parameter(s); need at least {need}"
            + (
                ""
                if weighted
                else " (without an sd column the scatter is estimated from the "
                "residuals, which takes one more point)"
            )
        )


def _start(c: _Coordinates, rule: str) -> tuple[np.ndarray, list[int], list[str]]:
    """The scene's values clipped into the box, refused outside the validity region; a
    free rate at 0 where the model jumps (:mod:`markovmix.fitting.zero_rates`) moved to
    :data:`~markovmix.fitting.zero_rates.START_SHARE` of its box (halved until valid).
    Returns the start, the indices of the rates that were at 0 and the note on them."""
    x0 = np.clip(c.model.x0, c.lo, c.hi)
    _check_start(c, x0)
    zero = [i for i, pp in enumerate(c.params) if pp.is_rate and x0[i] == 0.0]
    nu0 = c.model.arrays(x0[None])[0][0]
    entries = [(c.params[i].a, c.params[i].b) for i in zero]
    at_zero = [zero[k] for k in flipping(rule, nu0, entries)]
    if not at_zero:
        return x0, [], []
    x = x0.copy()
    share = START_SHARE
    for _ in range(30):
        x[at_zero] = c.lo[at_zero] + share * (c.hi[at_zero] - c.lo[at_zero])
        if c.valid(x):
            names = [c.params[i].name for i in at_zero]
            return x, at_zero, [start_note(names, x[at_zero])]
        share /= 2
    return x0, at_zero, []


def _check_start(c: _Coordinates, x0: np.ndarray) -> None:
    """Refuse a start outside the validity region."""
    if not c.valid(x0):
        nu0, d0 = c.model.arrays(x0[None])
        raise FitError(
            f"the start (the scene's values clipped into the bounds) has validity_bound "
            f"{float(validity_bound(nu0[0], d0[0])):.4g} > 1: some transition probability "
            "could leave [0, 1]. Start from a scene with 2d + rates inside the validity "
            "region (markovmix validate, docs/numerics.md), or lower the bounds"
        )


def _fitted(
    scene: Scene,
    data: Measurements,
    c: _Coordinates,
    x: np.ndarray,
    box: tuple[np.ndarray, tuple[str, ...], tuple[str, ...]],
    sol: Any,
    nfev: int,
    notes: list[str],
) -> FitResult:
    """The result at the fitted ``x``: residuals, the linearised errors ``cov = s^2 (J^T
    J)^-1`` (``s^2 = 1`` with ``sd``, ``S / (n - p)`` without), and the notes on what they
    assume. ``box`` is the last box's upper corner, the lowered and the at-bound names."""
    model, params, lo = c.model, c.params, c.lo
    hi, lowered, at = box
    n, p, weighted = data.n, len(params), data.sd is not None
    r = model.residuals(x)
    ss = float(r @ r)
    s2 = 1.0 if weighted else ss / (n - p)
    cov, se, corr, determined = linear_covariance(model.jacobian(x, lo, c.hi, valid=c.valid), s2)
    if not determined:
        notes.append(
            "the Jacobian is rank deficient: the free parameters cannot all be "
            "determined from these data (standard errors are infinite)"
        )
    if at:
        notes.append(
            f"{', '.join(at)} ended on a bound; the standard error assumes an interior "
            "optimum and is not a confidence interval there"
        )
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
        dof=n - p,
        scene=with_values(scene, params, x),
        initial=scene,
        bounds={pp.name: (float(lo[i]), float(hi[i])) for i, pp in enumerate(params)},
        bounds_lowered=lowered,
        at_bound=at,
        success=bool(sol.success),
        solver_message=str(sol.message),
        nfev=nfev,
        data=data,
        profile_steps=model.steps,
        profiles=model.profiles(x[None])[0],
        notes=tuple(notes),
    )
