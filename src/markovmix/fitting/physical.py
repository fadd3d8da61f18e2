"""Fitting physical scenes to measurements as they are taken, several experiments at once.

The free parameters are physical: ``dispersion_coefficient`` ``D`` (length^2/time) and
velocities ``segregation_velocities[a][b]`` ``V`` (length/time), shared by every
experiment of the fit (repeats, other loadings, thin-layer runs). See docs/fitting.md.

:func:`fit_physical` minimises ``S(x) = sum_i r_i^2``, ``r_i = (f_model,i - f_i) / s_i``
over all points of all experiments (``s_i`` the ``sd``; 1 without one: then one common
scatter is estimated from the residuals) within box bounds. Its parts live in modules of
their own:

- the parameters and their box: :mod:`markovmix.fitting.physical_parameters`;
- each experiment's model (the chain at a fixed ``dt`` or the continuum, layer averages of
  its cells) and the box an explicit ``dt`` allows: :mod:`markovmix.fitting.experiments`;
- the stacked least-squares problem and its Jacobian: :mod:`markovmix.fitting.global_model`;
- uncertainties: linearised, ``cov = s^2 (J^T J)^-1`` (``s^2 = 1`` with ``sd``, ``S_min / (n
  - p)`` without; :func:`~markovmix.fitting.model.linear_covariance`), and the linearised
  and profile-likelihood 95 % intervals: :mod:`markovmix.fitting.intervals`;
- the optimum mixing time and its interval: :mod:`markovmix.fitting.optimum`;
- the result: :class:`~markovmix.fitting.result.PhysicalFitResult`.

Here: the set-up (:func:`_problem`), the search, the linearised errors
(:func:`_linearised`), the notes on where the search ended (:func:`_ends_on_bounds`,
:func:`_dt_note`), the fitted scenes (:func:`_fitted_scene`) and the result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend
from markovmix.errors import FitError
from markovmix.fitting.data import DepthMeasurements
from markovmix.fitting.experiments import (
    Experiment,
    box_for_dt,
    build_experiments,
    check_experiments,
)
from markovmix.fitting.global_model import GlobalModel
from markovmix.fitting.intervals import interval_z, linear_intervals, profile_intervals
from markovmix.fitting.model import linear_covariance
from markovmix.fitting.optimum import N_SAMPLES, optimum_time
from markovmix.fitting.parameters import Bounds
from markovmix.fitting.physical_parameters import (
    PhysParameter,
    physical_bounds,
    resolve_physical_free,
)
from markovmix.fitting.result import PhysicalFitResult
from markovmix.scene.physical import PhysicalScene


@dataclass
class _Problem:
    """A physical fit set up: the experiments and their models, the free parameters, the
    start, the requested box ``(lo, hi_req)`` and the one searched ``(lo, hi)``, and the
    notes gathered so far."""

    pairs: list[tuple[PhysicalScene, DepthMeasurements]]
    first: PhysicalScene
    params: list[PhysParameter]
    weighted: bool
    model: str
    cells: int | None
    lo: np.ndarray
    hi_req: np.ndarray
    hi: np.ndarray
    lowered: tuple[str, ...]
    x0: np.ndarray
    exps: list[Experiment]
    gm: GlobalModel
    notes: list[str]


@dataclass
class _Linearised:
    """The residuals ``r`` at the solution, ``S = r.r``, ``dof = n - p``, ``s^2`` and the
    linearised covariance, standard errors and correlations, and the interval factor ``z``."""

    r: np.ndarray
    ss: float
    dof: int
    s2: float
    cov: np.ndarray
    se: np.ndarray
    corr: np.ndarray
    z: float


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

    Minimises ``sum_i r_i^2`` over the points of every experiment, starting from the first
    scene's values clipped into the box; then the linearised errors, the 95 % intervals
    (:mod:`markovmix.fitting.intervals`) and the optimum mixing time of the first scene
    with its interval (:mod:`markovmix.fitting.optimum`).

    Parameters
    ----------
    experiments : (physical scene, its measurements) pairs; the scenes must have the same
        components and units; the first one starts the fit and is the one predicted
    free : names (:func:`~markovmix.fitting.physical_parameters.resolve_physical_free`), at
        least one
    bounds : {name or 'segregation_velocities': (lo, hi)}, or (name, (lo, hi)) pairs; names
        as in ``free`` (component names too), each at most once; default ``[0, 4 x start]``
    cells : the model's cells ``m`` for every experiment (default: each scene's ``cells``)
    model : "chain" or "continuous"
    intervals : compute the profile-likelihood intervals (else they are NaN)
    n_samples, seed : parameter sets drawn for the optimum time's interval (default
        :data:`~markovmix.fitting.optimum.N_SAMPLES`; below 2: no interval)
    max_nfev : cap on the main fit's evaluations
    backend : the engine's backend

    Raises
    ------
    FitError
        Bad names, bounds, model or cells; scenes that do not go together; too few points.
    """
    pb = _problem(experiments, free, bounds=bounds, cells=cells, model=model, backend=backend)
    x, sol = pb.gm.solve(pb.x0, max_nfev=max_nfev)
    assert sol is not None
    lin = _linearised(pb, x)
    at = _ends_on_bounds(pb, x)
    _dt_note(pb)
    profile = profile_intervals(
        pb.gm, x, pb.params, lin.se, lin.ss, lin.dof, pb.weighted, intervals, pb.notes
    )
    optimum = _optimum(pb, x, lin, n_samples, seed)
    scenes = _fitted_scenes(pb, x)
    return _result(pb, x, sol, lin, at, profile, optimum, scenes)


def _result(
    pb: _Problem,
    x: np.ndarray,
    sol: Any,
    lin: _Linearised,
    at: tuple[str, ...],
    profile: tuple[dict[str, tuple[float, float]], list[str]],
    optimum: dict[str, Any],
    scenes: tuple[PhysicalScene, ...],
) -> PhysicalFitResult:
    """The result's fields from the fit's parts (``profile``: the profile-likelihood
    intervals and the names whose interval is open); the model's states at the first
    experiment's times are evaluated after ``nfev`` is counted."""
    prof, opened = profile
    nfev = int(sum(e.n_evaluations for e in pb.exps) / len(pb.exps))
    return PhysicalFitResult(
        parameters={pp.name: float(x[i]) for i, pp in enumerate(pb.params)},
        standard_errors={pp.name: float(lin.se[i]) for i, pp in enumerate(pb.params)},
        intervals=prof,
        linear_intervals=linear_intervals(pb.params, x, lin.se, lin.z),
        open_intervals=tuple(opened),
        units={pp.name: pp.unit(pb.first) for pp in pb.params},
        covariance=lin.cov,
        correlation=lin.corr,
        optimum_time=optimum,
        residual_norm=math.sqrt(lin.ss),
        residuals=lin.r,
        residual_variance=float(lin.s2),
        weighted=pb.weighted,
        n_points=lin.r.size,
        dof=lin.dof,
        model=pb.model,
        cells=pb.cells or pb.first.cells,
        scenes=scenes,
        experiments=_per_experiment(pb.pairs, pb.exps, lin.r),
        bounds={pp.name: (float(pb.lo[i]), float(pb.hi[i])) for i, pp in enumerate(pb.params)},
        bounds_lowered=pb.lowered,
        at_bound=at,
        success=bool(sol.success),
        solver_message=str(sol.message),
        nfev=nfev,
        notes=tuple(pb.notes),
        data=pb.pairs[0][1],
        profile_times=pb.exps[0].times,
        profiles=pb.exps[0].states(x[None])[0],
    )


def _problem(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]],
    free: Sequence[str],
    *,
    bounds: Bounds | None,
    cells: int | None,
    model: str,
    backend: Backend,
) -> _Problem:
    """The fit set up, after every check: experiments that go together, free names, one
    kind of weighting, the box (lowered where an explicit ``dt`` needs it), each
    experiment's model, and enough points for the free parameters.

    Raises
    ------
    FitError
        As :func:`fit_physical` says.
    """
    pairs, first = check_experiments(experiments, model, cells)
    params = resolve_physical_free(first, free)
    if not params:
        raise FitError("nothing free; give --free dispersion_coefficient and/or velocities")
    has_sd = {data.sd is not None for _, data in pairs}
    if len(has_sd) > 1:
        raise FitError(
            "some measurement files have an sd column and some do not; give sd in "
            "every file (absolute errors) or in none (one scatter is estimated)"
        )
    weighted = has_sd.pop()
    lo, hi_req = physical_bounds(params, first, bounds)
    x0 = np.clip(np.array([p.value(first) for p in params]), lo, hi_req)
    notes: list[str] = []
    hi, lowered = box_for_dt(pairs, params, cells, model, x0, hi_req, notes)
    exps = build_experiments(pairs, params, cells, model, hi, backend)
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
    return _Problem(
        pairs, first, params, weighted, model, cells, lo, hi_req, hi, lowered, x0, exps, gm, notes
    )


def _linearised(pb: _Problem, x: np.ndarray) -> _Linearised:
    """The residuals at ``x`` and the linearised errors: ``cov = s^2 (J^T J)^-1`` with
    ``s^2 = 1`` (``sd`` given) or ``S / (n - p)``; a note where ``J`` is rank deficient."""
    r = pb.gm.residuals(x)
    ss = float(r @ r)
    dof = r.size - len(pb.params)
    s2 = 1.0 if pb.weighted else (ss / dof if dof > 0 else math.inf)
    cov, se, corr, determined = linear_covariance(pb.gm.jacobian(x), s2)
    if not determined:
        pb.notes.append(
            "the Jacobian is rank deficient: these data do not determine every free "
            "parameter (standard errors are infinite)"
        )
    return _Linearised(r, ss, dof, s2, cov, se, corr, interval_z(pb.weighted, dof))


def _ends_on_bounds(pb: _Problem, x: np.ndarray) -> tuple[str, ...]:
    """The names that ended on a bound of the box (within 1e-7 of its span), with a note;
    and a note for those on an upper bound lowered for an explicit ``dt``."""
    params, lo, hi, p = pb.params, pb.lo, pb.hi, len(pb.params)
    span = hi - lo
    at = tuple(
        params[i].name
        for i in range(p)
        if x[i] - lo[i] <= 1e-7 * span[i] or hi[i] - x[i] <= 1e-7 * span[i]
    )
    if at:
        pb.notes.append(
            f"{', '.join(at)} ended on a bound of the box; the linearised error assumes "
            "an interior optimum"
        )
    pinned = [
        i for i in range(p) if params[i].name in pb.lowered and hi[i] - x[i] <= 1e-7 * span[i]
    ]
    if pinned:
        # a wider --bound does not help here: the explicit dt is what lowered the bound
        pb.notes.append(
            "; ".join(f"{params[i].name} ended on {hi[i]:.4g}" for i in pinned)
            + ", an upper bound lowered (from "
            + ", ".join(f"{pb.hi_req[i]:g}" for i in pinned)
            + ") to keep the scene's explicit dt valid: the best value may lie above it; "
            "give a smaller dt, or dt 'auto', to search further"
        )
    return at


def _dt_note(pb: _Problem) -> None:
    """A note where the fit chose a chain ``dt`` (not the scene's own): the fitted values
    belong to that ``dt``, which follows the box."""
    chosen = sorted(
        {
            f"{e.dt:.4g} {sc.time_unit}"
            for (sc, _), e in zip(pb.pairs, pb.exps)
            if e.dt is not None and e.dt != sc.dt  # an explicit dt kept is the user's
        }
    )
    if chosen:
        pb.notes.append(
            f"dt {', '.join(chosen)} was chosen for the box's upper corner, so that every "
            "parameter set in the box is valid; the fitted values belong to this dt (the "
            "chain's d absorbs its numerical diffusion), so another --bound can move them "
            "a little: for values that do not depend on the box, give the scene an "
            "explicit dt, or use --model continuous"
        )


def _optimum(
    pb: _Problem, x: np.ndarray, lin: _Linearised, n_samples: int | None, seed: int
) -> dict[str, Any]:
    """The first scene's optimum mixing time and its interval, the draws spread as
    ``N(x, c^2 cov)`` with ``c = z / z(0.975)``: 1 with ``sd``, Student's t over the normal
    quantile without, so that the sampled interval agrees with the linearised ones."""
    n_draw = N_SAMPLES[pb.model] if n_samples is None else int(n_samples)
    widen = 1.0 if pb.weighted else lin.z / interval_z(True, lin.dof)
    out = optimum_time(
        pb.gm.experiments[0],
        x,
        lin.cov,
        (pb.lo, pb.hi),
        pb.first.duration,
        n_samples=n_draw,
        seed=seed,
        widen=widen,
        notes=pb.notes,
    )
    if widen != 1.0 and out["method"].startswith("2.5"):
        out["method"] += f" x (t_{lin.dof} / z)^2 = {widen**2:.4f}"
    return out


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


def _fitted_scenes(pb: _Problem, x: np.ndarray) -> tuple[PhysicalScene, ...]:
    """Every experiment's scene with the fitted values (:func:`_fitted_scene`), and a note
    where the chain's states were interpolated between transitions."""
    scenes = tuple(
        _fitted_scene(sc, e, pb.params, x, pb.notes) for (sc, _), e in zip(pb.pairs, pb.exps)
    )
    if any(e.time_mode == "interpolate" for e in pb.exps):
        pb.notes.append(
            "some measured times are not whole transitions: the chain's states are "
            "interpolated linearly between the transitions around them "
            "(docs/fitting.md gives the error this adds)"
        )
    return scenes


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
