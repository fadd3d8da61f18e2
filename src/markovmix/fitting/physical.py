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
  its cells), the box an explicit ``dt`` allows and the data's own ``dt``:
  :mod:`markovmix.fitting.experiments`;
- the stacked least-squares problem and its Jacobian: :mod:`markovmix.fitting.global_model`;
- a free velocity that ends at 0 (or starts there) under the proportional rule, where the
  model jumps: also fitted held at exactly 0, the better fit reported
  (:mod:`markovmix.fitting.zero_rates`, :func:`_held_at_zero`);
- uncertainties: linearised, ``cov = s^2 (J^T J)^-1`` (``s^2 = 1`` with ``sd``, ``S_min / (n
  - p)`` without; :func:`~markovmix.fitting.model.linear_covariance`), and the linearised
  and profile-likelihood 95 % intervals: :mod:`markovmix.fitting.intervals`;
- ``cells="auto"``: fits at successive refinements, extrapolated, with the discretization
  error in every interval (:mod:`markovmix.fitting.refine`, :func:`_refined`);
- the optimum mixing time and its interval: :mod:`markovmix.fitting.optimum`;
- the result: :class:`~markovmix.fitting.result.PhysicalFitResult`.

Here: the set-up (:func:`_problem`), the search (:func:`_search`), the linearised errors
(:func:`_linearised`), the notes on where the search ended (:func:`_ends_on_bounds`,
:func:`_dt_note`), the fitted scenes (:func:`_fitted_scene`) and the result
(:func:`_finish`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend
from markovmix.errors import FitError, MarkovmixError
from markovmix.fitting.data import DepthMeasurements
from markovmix.fitting.experiments import (
    Experiment,
    box_for_dt,
    build_experiments,
    check_experiments,
    data_dts,
)
from markovmix.fitting.global_model import GlobalModel
from markovmix.fitting.intervals import (
    interval_z,
    linear_intervals,
    profile_interval,
    profile_intervals,
    profile_level,
)
from markovmix.fitting.model import linear_covariance
from markovmix.fitting.optimum import N_SAMPLES, optimum_time
from markovmix.fitting.parameters import Bounds
from markovmix.fitting.physical_parameters import (
    PhysParameter,
    physical_bounds,
    rates_at,
    resolve_physical_free,
)
from markovmix.fitting.refine import (
    FACTORS,
    MAX_LEVELS,
    RULE,
    Z95,
    extrapolate,
    formal_order,
    settled,
    widen,
)
from markovmix.fitting.result import PhysicalFitResult
from markovmix.fitting.zero_rates import (
    candidates,
    comparison_note,
    embed,
    flipping,
    positive_start,
    start_note,
    zero_wins,
)
from markovmix.scene.physical import PhysicalScene
from markovmix.solvers.continuous import check_scheme

#: A search ended on a bound when within this share of the box's span of it.
BOUND_TOL = 1e-7


@dataclass
class _Problem:
    """A physical fit set up: the experiments and their models, the free parameters, the
    start, the requested box ``(lo, hi_req)`` and the one searched ``(lo, hi)``, the rates
    that started at 0 where the model jumps (``at_zero``), the data's ``dt`` each chain
    runs at (``run_dts``), and the notes gathered so far."""

    pairs: list[tuple[PhysicalScene, DepthMeasurements]]
    first: PhysicalScene
    params: list[PhysParameter]
    weighted: bool
    model: str
    scheme: str
    cells: int | None
    lo: np.ndarray
    hi_req: np.ndarray
    hi: np.ndarray
    lowered: tuple[str, ...]
    x0: np.ndarray
    exps: list[Experiment]
    gm: GlobalModel
    notes: list[str]
    at_zero: list[int] = field(default_factory=list)
    run_dts: list[float | None] = field(default_factory=list)


@dataclass
class _Searched:
    """Where the search of a problem ended: ``x``, the optimiser's answer ``sol``, the
    parameters held at 0 (index -> 0.0) and, for each, the free fit it was compared with
    (``x`` there, its ``S`` and the parameters held before it)."""

    pb: _Problem
    x: np.ndarray
    sol: Any
    held: dict[int, float]
    rivals: dict[int, tuple[np.ndarray, float, dict[int, float]]]


@dataclass
class _Linearised:
    """The residuals ``r`` at the solution, ``S = r.r``, ``dof = n - p`` (``p`` the free
    parameters not held), ``s^2`` and the linearised covariance, standard errors and
    correlations (zero and NaN for a parameter held), and the interval factor ``z``."""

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
    cells: int | str | None = None,
    model: str = "chain",
    scheme: str = "upwind",
    intervals: bool = True,
    n_samples: int | None = None,
    seed: int = 0,
    max_nfev: int | None = None,
    backend: Backend = "auto",
) -> PhysicalFitResult:
    """Fit shared physical parameters to several experiments at once (module docstring).

    Minimises ``sum_i r_i^2`` over the points of every experiment, starting from the first
    scene's values clipped into the box (a velocity at 0 where the model jumps from a tenth
    of its box); compares a velocity that ends at 0 with the fit that holds it there; then
    the linearised errors, the 95 % intervals (:mod:`markovmix.fitting.intervals`) and the
    optimum mixing time of the first scene with its interval
    (:mod:`markovmix.fitting.optimum`).

    Parameters
    ----------
    experiments : (physical scene, its measurements) pairs; the scenes must have the same
        components and units; the first one starts the fit and is the one predicted
    free : names (:func:`~markovmix.fitting.physical_parameters.resolve_physical_free`), at
        least one
    bounds : {name or 'segregation_velocities': (lo, hi)}, or (name, (lo, hi)) pairs; names
        as in ``free`` (component names too), each at most once; default ``[0, 4 x start]``
    cells : the model's cells ``m`` for every experiment (default: each scene's ``cells``),
        or ``"auto"``: fits at each scene's cells times 1, 2, 4 (and 8 where needed),
        extrapolated, with the discretization error in the intervals
        (:mod:`markovmix.fitting.refine`)
    model : "chain" or "continuous"
    scheme : the continuous model's scheme, "upwind" (the chain's limit) or "muscl"
        (second order); the chain is upwind
    intervals : compute the profile-likelihood intervals (else they are NaN)
    n_samples, seed : parameter sets drawn for the optimum time's interval (default
        :data:`~markovmix.fitting.optimum.N_SAMPLES`; below 2: no interval)
    max_nfev : cap on the main fit's evaluations (per search)
    backend : the engine's backend

    Raises
    ------
    FitError
        Bad names, bounds, model, scheme or cells; scenes that do not go together; too few
        points.
    """
    setup = dict(bounds=bounds, model=model, scheme=scheme, max_nfev=max_nfev, backend=backend)
    if isinstance(cells, str):
        if cells != "auto":
            raise FitError(f"cells is {cells!r}; give a whole number of cells >= 1, or 'auto'")
        return _refined(experiments, free, setup, intervals, n_samples, seed)
    searched = _search(experiments, free, setup, cells=cells)
    return _finish(searched, intervals, n_samples, seed)


def _refined(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]],
    free: Sequence[str],
    setup: dict[str, Any],
    intervals: bool,
    n_samples: int | None,
    seed: int,
) -> PhysicalFitResult:
    """``cells="auto"``: searches at each scene's cells times 1, 2, 4 (and 8, where
    :func:`~markovmix.fitting.refine.settled` asks for it), each level started from the
    one before and made to hold the same velocities at 0 as the finest; the finest level
    finished (:func:`_finish`) and its values, errors and intervals replaced by the
    extrapolated ones (:func:`_extrapolated`)."""
    pairs, notes = _auto_dt(list(experiments), setup["model"])
    p = formal_order(setup["model"], setup["scheme"])
    levels: list[_Searched] = []
    factors = list(FACTORS)
    stopped = False  # a finer level beyond FACTORS could not be fitted: keep those before
    while True:
        for f in factors[len(levels) :]:
            start = levels[-1].x if levels else None
            try:
                levels.append(
                    _search(pairs, free, setup, cells=None, factor=f, start=start, refine=True)
                )
            except FitError as exc:
                if len(levels) < len(FACTORS):
                    raise FitError(f"cells 'auto', the level at x{f} the cells: {exc}") from None
                notes.append(f"cells 'auto' stopped before the level at x{f} the cells: {exc}")
                factors = factors[: len(levels)]
                stopped = True
                break
        hold = frozenset(levels[-1].pb.params[i].name for i in levels[-1].held)
        for k, lev in enumerate(levels[:-1]):
            if frozenset(lev.pb.params[i].name for i in lev.held) != hold:
                levels[k] = _search(
                    pairs,
                    free,
                    setup,
                    cells=None,
                    factor=factors[k],
                    start=lev.x,
                    refine=True,
                    hold=hold,
                )
        est, se = _level_estimates(levels)
        cols = [j for j in range(est.shape[1]) if j not in levels[-1].held]
        if stopped or len(levels) >= MAX_LEVELS or settled(est[:, cols], se[:, cols], p):
            break
        factors.append(2 * factors[-1])
    finest = _finish(levels[-1], intervals, n_samples, seed)
    return _extrapolated(finest, levels, factors, est, se, p, notes)


def _auto_dt(
    pairs: list[tuple[PhysicalScene, DepthMeasurements]], model: str
) -> tuple[list[tuple[PhysicalScene, DepthMeasurements]], list[str]]:
    """The experiments for a refinement: a chain's ``dt`` follows each level's cells, so an
    explicit ``dt`` (which belongs to the scene's own cells) becomes ``"auto"``, with a
    note."""
    if model != "chain" or all(sc.dt == "auto" for sc, _ in pairs):
        return pairs, []
    out = []
    for sc, data in pairs:
        try:
            out.append((sc if sc.dt == "auto" else sc.replace(dt="auto", safety=None), data))
        except ValidationError as exc:
            raise FitError(
                f"cells 'auto' runs the chain of {sc.name or 'scene'} at dt 'auto' (each "
                f"level's dt follows its cells), which this scene cannot take: {exc}"
            ) from None
    return out, [
        "cells 'auto': the scenes' explicit dt belongs to their own cells, so every level "
        "runs the chain at dt 'auto', which follows its cells"
    ]


def _level_estimates(levels: list[_Searched]) -> tuple[np.ndarray, np.ndarray]:
    """The estimates and standard errors of every level, ``(L, p)`` each."""
    est = np.array([lev.x for lev in levels])
    se = np.array([_linearised(lev.pb, lev.x, lev.held).se for lev in levels])
    return est, se


def _extrapolated(
    finest: PhysicalFitResult,
    levels: list[_Searched],
    factors: list[int],
    est: np.ndarray,
    se: np.ndarray,
    p: int,
    notes: list[str],
) -> PhysicalFitResult:
    """The finest level's result with every free value extrapolated and its errors and
    intervals widened by the discretization error (:mod:`markovmix.fitting.refine`); the
    scenes carry the extrapolated values at the finest cells; the residuals, the profiles
    and the optimum time stay the finest level's (its model at its own estimates)."""
    pb = levels[-1].pb
    names = [pp.name for pp in pb.params]
    free = [j for j in range(len(names)) if j not in levels[-1].held]
    x, err, observed = _extrapolate_levels(levels, est, se, p, free, notes)
    cov = finest.covariance + np.diag((err / Z95) ** 2)
    sd = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    np.fill_diagonal(corr, 1.0)

    def moved(j: int, iv: tuple[float, float]) -> tuple[float, float]:
        box = (float(pb.lo[j]), float(pb.hi[j]))
        return widen(float(est[-1, j]), iv, float(x[j]), float(err[j]), box) if j in free else iv

    cells = [lev.pb.exps[0].m for lev in levels]
    dz = {
        "cells": cells,
        "factors": factors[: len(levels)],
        "estimates": {names[j]: [float(v) for v in est[:, j]] for j in free},
        "standard_errors": {names[j]: [float(v) for v in se[:, j]] for j in free},
        "chi2": [float(lev.pb.gm.ss(lev.x)) for lev in levels],
        "extrapolated": {names[j]: float(x[j]) for j in free},
        "error": {names[j]: float(err[j]) for j in free},
        "order": {"formal": p, "observed": {names[j]: observed[j] for j in free}},
        "held": [names[j] for j in sorted(levels[-1].held)],
        "rule": RULE,
    }
    notes.append(
        f"cells 'auto': fitted at {', '.join(map(str, cells))} cells and extrapolated; the "
        "values, errors and intervals include the discretization error (discretization "
        "above); the residuals, the profiles and the optimum time are those of the finest "
        f"level, {cells[-1]} cells, at its own estimates, and the fitted scenes carry the "
        "extrapolated values at its cells"
    )
    scene_notes: list[str] = []
    scenes = _fitted_scenes(pb, x, scene_notes)
    return replace(
        finest,
        parameters={n: float(x[j]) for j, n in enumerate(names)},
        standard_errors={n: float(sd[j]) for j, n in enumerate(names)},
        covariance=cov,
        correlation=corr,
        intervals={n: moved(j, finest.intervals[n]) for j, n in enumerate(names)},
        linear_intervals={n: moved(j, finest.linear_intervals[n]) for j, n in enumerate(names)},
        scenes=scenes,
        notes=tuple(notes) + finest.notes + tuple(scene_notes),
        discretization=dz,
    )


def _extrapolate_levels(
    levels: list[_Searched],
    est: np.ndarray,
    se: np.ndarray,
    p: int,
    free: list[int],
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray, dict[int, float | None]]:
    """The extrapolated values (clipped to the box), their discretization errors and
    observed orders (:func:`~markovmix.fitting.refine.extrapolate`) of the ``free``
    columns of ``est``; a note for each order not confirmed and each value clipped."""
    pb = levels[-1].pb
    names = [pp.name for pp in pb.params]
    x = est[-1].copy()
    err = np.zeros(len(names))
    observed: dict[int, float | None] = {}
    last = ", ".join(str(lev.pb.exps[0].m) for lev in levels[-3:])
    for j in free:
        ext = extrapolate(est[:, j], float(se[-1, j]), p)
        x[j], err[j], observed[j] = ext["value"], ext["error"], ext["observed"]
        if not ext["confirmed"]:
            seen = "none" if ext["observed"] is None else f"{ext['observed']:.2f}"
            notes.append(
                f"{names[j]}: the estimates at {last} cells do not confirm the scheme's "
                f"order {p} (observed: {seen}): the discretization error takes Roache's "
                "safety factor 3; more cells in the scene make it smaller"
            )
    clipped = np.clip(x, pb.lo, pb.hi)
    for j in map(int, np.nonzero(clipped != x)[0]):
        notes.append(
            f"{names[j]}: the extrapolated value {x[j]:.4g} lies outside its box; reported "
            f"as {clipped[j]:.4g}"
        )
    return clipped, err, observed


def _search(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]],
    free: Sequence[str],
    setup: dict[str, Any],
    *,
    cells: int | None,
    factor: int = 1,
    start: np.ndarray | None = None,
    refine: bool = False,
    hold: frozenset[str] | None = None,
) -> _Searched:
    """The problem set up (:func:`_problem`) and searched; the velocities that matter held
    at 0 where that fits better (:func:`_held_at_zero`), or exactly those named in
    ``hold`` (None: decide; a level of ``cells="auto"`` made to agree with the finest)."""
    pb = _problem(
        experiments,
        free,
        bounds=setup["bounds"],
        cells=cells,
        model=setup["model"],
        scheme=setup["scheme"],
        backend=setup["backend"],
        factor=factor,
        start=start,
        refine=refine,
    )
    max_nfev = setup["max_nfev"]
    if hold is not None:
        fixed = {i: 0.0 for i, pp in enumerate(pb.params) if pp.name in hold}
        x0 = pb.x0.copy()
        x0[list(fixed)] = 0.0
        x, sol = pb.gm.solve(x0, fixed=fixed, max_nfev=max_nfev)
        return _Searched(pb, x, _answer(sol), fixed, {})
    x, sol = pb.gm.solve(pb.x0, max_nfev=max_nfev)
    return _held_at_zero(pb, x, _answer(sol), max_nfev)


def _answer(sol: Any) -> Any:
    """The optimiser's answer, or one for a search with nothing left free."""
    if sol is not None:
        return sol
    return SimpleNamespace(success=True, message="nothing free: every free rate is held at 0")


def _held_at_zero(pb: _Problem, x: np.ndarray, sol: Any, max_nfev: int | None) -> _Searched:
    """Compare the search's end with the fit that holds at exactly 0 the velocities that
    ended at 0 (or started there) where the model jumps (:mod:`markovmix.fitting.zero_rates`),
    and keep the better; again for the velocities still free, until none is left to try.
    A note names the fit not kept, with both sums of squares."""
    held: dict[int, float] = {}
    rivals: dict[int, tuple[np.ndarray, float, dict[int, float]]] = {}
    n = pb.gm.fraction.size
    while True:
        rates = [i for i, pp in enumerate(pb.params) if pp.is_velocity and i not in held]
        cand = candidates(x, pb.lo, pb.hi, rates, BOUND_TOL, pb.at_zero)
        entries = [(pb.params[i].a, pb.params[i].b) for i in cand]
        flips = set()
        for sc, _ in pb.pairs:
            V = rates_at(sc, pb.params, x)[1]
            flips.update(flipping(sc.rule, V, entries))
        new = [cand[k] for k in sorted(flips)]
        if not new:
            return _Searched(pb, x, sol, held, rivals)
        trial = {**held, **{i: 0.0 for i in new}}
        xt = x.copy()
        xt[new] = 0.0
        x0, sol0 = pb.gm.solve(xt, fixed=trial, max_nfev=max_nfev)
        ss, ss0 = pb.gm.ss(x), pb.gm.ss(x0)
        p = len(pb.params) - len(held)
        won = zero_wins(ss, ss0)
        pb.notes.append(
            comparison_note(
                [pb.params[i].name for i in new],
                x[new],
                (ss, ss0),
                (n - p, n - p + len(new)),
                pb.weighted,
                won,
            )
        )
        if not won:
            return _Searched(pb, x, sol, held, rivals)
        for i in new:
            rivals[i] = (x.copy(), ss, dict(held))
        held, x, sol = trial, x0, _answer(sol0)


def _finish(s: _Searched, intervals: bool, n_samples: int | None, seed: int) -> PhysicalFitResult:
    """The result of a search: the linearised errors, the intervals, the optimum time, the
    fitted scenes (the notes on the way)."""
    pb, x = s.pb, s.x
    lin = _linearised(pb, x, s.held)
    at = _ends_on_bounds(pb, x, s.held)
    _dt_note(pb)
    prof, opened = profile_intervals(
        pb.gm, x, pb.params, lin.se, lin.ss, lin.dof, pb.weighted, intervals, pb.notes, s.held
    )
    prof.update(_held_intervals(s, lin, intervals))
    optimum = _optimum(pb, x, lin, n_samples, seed, s.held)
    scenes = _fitted_scenes(pb, x)
    return _result(pb, x, s.sol, lin, at, (prof, opened), optimum, scenes, s.held)


def _held_intervals(s: _Searched, lin: _Linearised, wanted: bool) -> dict[str, tuple[float, float]]:
    """The 95 % interval of each velocity held at 0: the values ``v`` whose profile stays
    below the level of the reported fit. At 0 it is the held fit itself; on the positive
    side it is the profile of the free fit it was compared with, ``[0, b]`` where that fit
    is within the level (up to where its profile crosses it), else nothing: ``[0, 0]``."""
    out: dict[str, tuple[float, float]] = {}
    pb = s.pb
    crit = profile_level(lin.ss, lin.dof, pb.weighted)
    for i in s.held:
        name = pb.params[i].name
        if not wanted:
            out[name] = (math.nan, math.nan)
            continue
        x_free, ss_free, before = s.rivals.get(i, (s.x, math.inf, {}))
        if not ss_free <= crit:
            out[name] = (0.0, 0.0)
            continue
        (_, b), _ = profile_interval(pb.gm, x_free, i, math.nan, crit, before)
        out[name] = (0.0, b)
    return out


def _result(
    pb: _Problem,
    x: np.ndarray,
    sol: Any,
    lin: _Linearised,
    at: tuple[str, ...],
    profile: tuple[dict[str, tuple[float, float]], list[str]],
    optimum: dict[str, Any],
    scenes: tuple[PhysicalScene, ...],
    held: dict[int, float],
) -> PhysicalFitResult:
    """The result's fields from the fit's parts (``profile``: the profile-likelihood
    intervals and the names whose interval is open); the model's states at the first
    experiment's times are evaluated after ``nfev`` is counted."""
    prof, opened = profile
    nfev = int(sum(e.n_evaluations for e in pb.exps) / len(pb.exps))
    names = [pp.name for pp in pb.params]
    linear = linear_intervals(pb.params, x, lin.se, lin.z)
    return PhysicalFitResult(
        parameters={n: float(x[i]) for i, n in enumerate(names)},
        standard_errors={n: float(lin.se[i]) for i, n in enumerate(names)},
        intervals={n: prof[n] for n in names},
        linear_intervals=linear,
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
        cells=pb.exps[0].m,
        scenes=scenes,
        experiments=_per_experiment(pb.pairs, pb.exps, lin.r, pb.run_dts),
        bounds={n: (float(pb.lo[i]), float(pb.hi[i])) for i, n in enumerate(names)},
        bounds_lowered=pb.lowered,
        at_bound=at,
        success=bool(sol.success),
        solver_message=str(sol.message),
        nfev=nfev,
        notes=tuple(pb.notes),
        data=pb.pairs[0][1],
        profile_times=pb.exps[0].times,
        profiles=pb.exps[0].states(x[None])[0],
        fixed=tuple(names[i] for i in sorted(held)),
        scheme=pb.scheme,
    )


def _problem(
    experiments: Sequence[tuple[PhysicalScene, DepthMeasurements]],
    free: Sequence[str],
    *,
    bounds: Bounds | None,
    cells: int | None,
    model: str,
    scheme: str,
    backend: Backend,
    factor: int = 1,
    start: np.ndarray | None = None,
    refine: bool = False,
) -> _Problem:
    """The fit set up, after every check: experiments that go together, free names, one
    kind of weighting, the box (lowered where an explicit ``dt`` or the data's ``dt``
    needs it), the start (``start``, else the first scene's values; a velocity at 0 where
    the model jumps moved onto the smooth side), each experiment's model at its cells
    times ``factor``, and enough points for the free parameters.

    Long because it is the one place where every argument of a fit meets every other
    (each check a few lines, in the order their messages read best).

    Raises
    ------
    FitError
        As :func:`fit_physical` says.
    """
    pairs, first = check_experiments(experiments, model, cells)
    try:
        check_scheme(scheme)
    except MarkovmixError as exc:
        raise FitError(str(exc)) from None
    if model == "chain" and scheme != "upwind":
        raise FitError(
            f"scheme {scheme!r} is a scheme of the continuous model; the chain is upwind by "
            "its construction: give model 'continuous' with it, or scheme 'upwind'"
        )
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
    x0 = np.clip(np.array([p.value(first) for p in params]) if start is None else start, lo, hi_req)
    notes: list[str] = []
    ms = [(cells or sc.cells) * factor for sc, _ in pairs]
    run_dts = data_dts(pairs, params, ms, model, x0, refine, notes)
    hi, lowered = box_for_dt(pairs, params, ms, model, x0, hi_req, notes, run_dts)
    x0, at_zero = _positive_start(pairs, params, x0, lo, hi, notes)
    exps = build_experiments(pairs, params, ms, model, hi, backend, scheme, run_dts)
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
        pairs,
        first,
        params,
        weighted,
        model,
        scheme,
        cells,
        lo,
        hi_req,
        hi,
        lowered,
        x0,
        exps,
        gm,
        notes,
        at_zero,
        run_dts,
    )


def _positive_start(
    pairs: list[tuple[PhysicalScene, DepthMeasurements]],
    params: list[PhysParameter],
    x0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    notes: list[str],
) -> tuple[np.ndarray, list[int]]:
    """``x0`` with each velocity that starts at 0 where the model jumps moved to a tenth
    of its box (:func:`~markovmix.fitting.zero_rates.positive_start`), and their indices."""
    zero = [i for i, pp in enumerate(params) if pp.is_velocity and x0[i] == 0.0]
    entries = [(params[i].a, params[i].b) for i in zero]
    flips: set[int] = set()
    for sc, _ in pairs:
        flips.update(flipping(sc.rule, rates_at(sc, params, x0)[1], entries))
    at_zero = [zero[k] for k in sorted(flips)]
    if not at_zero:
        return x0, []
    x = positive_start(x0, lo, hi, at_zero)
    notes.append(start_note([params[i].name for i in at_zero], x[at_zero]))
    return x, at_zero


def _linearised(pb: _Problem, x: np.ndarray, held: dict[int, float]) -> _Linearised:
    """The residuals at ``x`` and the linearised errors of the parameters not ``held``:
    ``cov = s^2 (J^T J)^-1`` with ``s^2 = 1`` (``sd`` given) or ``S / (n - p)``, embedded
    in the whole parameter vector (a held parameter has zero variance); a note where ``J``
    is rank deficient."""
    r = pb.gm.residuals(x)
    ss = float(r @ r)
    keep = [i for i in range(len(pb.params)) if i not in held]
    dof = r.size - len(keep)
    s2 = 1.0 if pb.weighted else (ss / dof if dof > 0 else math.inf)
    if keep:
        cov_k, _, corr_k, determined = linear_covariance(pb.gm.jacobian(x, keep), s2)
    else:
        cov_k, corr_k, determined = np.empty((0, 0)), np.empty((0, 0)), True
    cov, corr = embed(cov_k, corr_k, keep, len(pb.params))
    se = np.sqrt(np.diag(cov))
    if not determined:
        pb.notes.append(
            "the Jacobian is rank deficient: these data do not determine every free "
            "parameter (standard errors are infinite)"
        )
    return _Linearised(r, ss, dof, s2, cov, se, corr, interval_z(pb.weighted, dof))


def _ends_on_bounds(pb: _Problem, x: np.ndarray, held: dict[int, float]) -> tuple[str, ...]:
    """The names that ended on a bound of the box (within :data:`BOUND_TOL` of its span),
    with a note; and a note for those on an upper bound lowered for an explicit ``dt`` or
    the data's. A velocity held at 0 is not searched, so it ends on no bound."""
    params, lo, hi, p = pb.params, pb.lo, pb.hi, len(pb.params)
    span = hi - lo
    at = tuple(
        params[i].name
        for i in range(p)
        if i not in held
        and (x[i] - lo[i] <= BOUND_TOL * span[i] or hi[i] - x[i] <= BOUND_TOL * span[i])
    )
    if at:
        pb.notes.append(
            f"{', '.join(at)} ended on a bound of the box; the linearised error assumes "
            "an interior optimum"
        )
    pinned = [
        i for i in range(p) if params[i].name in pb.lowered and hi[i] - x[i] <= BOUND_TOL * span[i]
    ]
    if pinned:
        by_data = any(d is not None for d in pb.run_dts)
        # a wider --bound does not help here: the explicit dt is what lowered the bound
        pb.notes.append(
            "; ".join(f"{params[i].name} ended on {hi[i]:.4g}" for i in pinned)
            + ", an upper bound lowered (from "
            + ", ".join(f"{pb.hi_req[i]:g}" for i in pinned)
            + (
                ") to keep the chain at the data's dt valid (their step column): the best "
                "value may lie above it, where that chain is not valid; drop the step column "
                "to fit at the fit's own dt"
                if by_data
                else ") to keep the scene's explicit dt valid: the best value may lie above "
                "it; give a smaller dt, or dt 'auto', to search further"
            )
        )
    return at


def _dt_note(pb: _Problem) -> None:
    """A note where the fit chose a chain ``dt`` (not the scene's own, nor the data's):
    the fitted values belong to that ``dt``, which follows the box."""
    chosen = sorted(
        {
            f"{e.dt:.4g} {sc.time_unit}"
            for (sc, _), e, ddt in zip(pb.pairs, pb.exps, pb.run_dts)
            # an explicit dt kept is the user's, and the data's is their run's
            if e.dt is not None and e.dt != sc.dt and e.dt != ddt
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
    pb: _Problem,
    x: np.ndarray,
    lin: _Linearised,
    n_samples: int | None,
    seed: int,
    held: dict[int, float],
) -> dict[str, Any]:
    """The first scene's optimum mixing time and its interval, the draws spread as
    ``N(x, c^2 cov)`` with ``c = z / z(0.975)``: 1 with ``sd``, Student's t over the normal
    quantile without, so that the sampled interval agrees with the linearised ones; the
    velocities ``held`` at 0 stay there."""
    n_draw = N_SAMPLES[pb.model] if n_samples is None else int(n_samples)
    widen_by = 1.0 if pb.weighted else lin.z / interval_z(True, lin.dof)
    out = optimum_time(
        pb.gm.experiments[0],
        x,
        lin.cov,
        (pb.lo, pb.hi),
        pb.first.duration,
        n_samples=n_draw,
        seed=seed,
        widen=widen_by,
        notes=pb.notes,
        held=sorted(held),
    )
    if widen_by != 1.0 and out["method"].startswith("2.5"):
        out["method"] += f" x (t_{lin.dof} / z)^2 = {widen_by**2:.4f}"
    return out


def _per_experiment(
    experiments: list[tuple[PhysicalScene, DepthMeasurements]],
    exps: list[Experiment],
    r: np.ndarray,
    run_dts: Sequence[float | None],
) -> tuple[dict[str, Any], ...]:
    """Each experiment's share of the fit: its points, residual norm, cells, dt (and where
    it came from), times."""
    per = []
    start = 0
    for (sc, data), e, ddt in zip(experiments, exps, run_dts):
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
                "dt_from": _dt_from(sc, e, ddt),
                "times": e.time_mode,
            }
        )
    return tuple(per)


def _dt_from(sc: PhysicalScene, e: Experiment, run_dt: float | None) -> str | None:
    """Where a chain's ``dt`` came from: ``"scene"`` (explicit), ``"data"`` (their run's) or
    ``"fit"`` (the box's upper corner); None for the continuum."""
    if e.dt is None:
        return None
    if e.dt == run_dt:
        return "data"
    return "scene" if e.dt == sc.dt else "fit"


def _fitted_scenes(
    pb: _Problem, x: np.ndarray, notes: list[str] | None = None
) -> tuple[PhysicalScene, ...]:
    """Every experiment's scene with the fitted values (:func:`_fitted_scene`), and a note
    (in ``notes``, default the problem's) where the chain's states were interpolated
    between transitions."""
    notes = pb.notes if notes is None else notes
    scenes = tuple(
        _fitted_scene(sc, e, pb.params, x, notes) for (sc, _), e in zip(pb.pairs, pb.exps)
    )
    if any(e.time_mode == "interpolate" for e in pb.exps):
        notes.append(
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
