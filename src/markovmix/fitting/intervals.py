"""The 95 % intervals of a physical fit's parameters: linearised and profile likelihood.

- linearised (:func:`linear_intervals`): ``x_i +- z se_i`` with ``se`` from ``cov = s^2
  (J^T J)^-1`` (:func:`~markovmix.fitting.model.linear_covariance`), ``z = z(0.975) =
  1.96`` with ``sd`` (``s^2 = 1``), Student's ``t_{n-p}(0.975)`` without (``s^2 = S_min /
  (n - p)``, the scatter estimated);
- profile likelihood (:func:`profile_intervals`): the set of values ``v`` of one
  parameter for which the sum of squares minimised over the others, ``S_p(v)``, stays
  below ``S_min + chi2_1(0.95)`` (with ``sd``: a likelihood-ratio interval), or
  ``S_min (1 + F_{1, n-p}(0.95) / (n - p))`` without ``sd``. Each end is found by steps
  of 1, 2, 4, ... standard errors outwards until ``S_p`` is above the level, then Brent's
  method on ``S_p(v) - level``; where ``S_p`` stays below it up to a bound of the box,
  that end is the bound and the interval is "open".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy import stats
from scipy.optimize import brentq

from markovmix.fitting.global_model import GlobalModel
from markovmix.fitting.physical_parameters import PhysParameter

#: Confidence level of the intervals.
LEVEL = 0.95


def interval_z(weighted: bool, dof: int) -> float:
    """The factor of a linearised two-sided :data:`LEVEL` interval: the normal quantile
    ``z(0.975)`` with ``sd`` (the scale known), Student's ``t_{dof}(0.975)`` without."""
    q = 0.5 + LEVEL / 2
    return float(stats.norm.ppf(q) if weighted else stats.t.ppf(q, max(dof, 1)))


def linear_intervals(
    params: Sequence[PhysParameter], x: np.ndarray, se: np.ndarray, z: float
) -> dict[str, tuple[float, float]]:
    """``{name: (x_i - z se_i, x_i + z se_i)}``, the linearised intervals."""
    return {
        pp.name: (float(x[i] - z * se[i]), float(x[i] + z * se[i])) for i, pp in enumerate(params)
    }


def profile_level(ss: float, dof: int, weighted: bool) -> float:
    """The level ``S_p`` stays below inside a 95 % profile interval: ``S_min +
    chi2_1(0.95)`` with ``sd``, ``S_min (1 + F_{1,n-p}(0.95) / (n - p))`` without."""
    if weighted:
        return float(ss + stats.chi2.ppf(LEVEL, 1))
    return float(ss * (1 + stats.f.ppf(LEVEL, 1, max(dof, 1)) / max(dof, 1)))


def profile_intervals(
    gm: GlobalModel,
    x: np.ndarray,
    params: list[PhysParameter],
    se: np.ndarray,
    ss: float,
    dof: int,
    weighted: bool,
    wanted: bool,
    notes: list[str],
    held: Mapping[int, float] | None = None,
) -> tuple[dict[str, tuple[float, float]], list[str]]:
    """The 95 % profile-likelihood interval of each parameter not ``held`` fixed (NaN when
    not ``wanted``) and the names whose profile stays below the level up to a bound of the
    box. The level is :func:`profile_level`; the parameters ``held`` (index -> value)
    stay at their values in every nested fit, and get no interval here."""
    held = dict(held or {})
    if not wanted:
        return {pp.name: (math.nan, math.nan) for pp in params}, []
    crit = profile_level(ss, dof, weighted)
    prof: dict[str, tuple[float, float]] = {}
    opened: list[str] = []
    for i, pp in enumerate(params):
        if i in held:
            continue
        (a, b), was_open = profile_interval(gm, x, i, se[i], crit, held)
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


def profile_interval(
    gm: GlobalModel,
    x: np.ndarray,
    i: int,
    se: float,
    crit: float,
    held: Mapping[int, float] | None = None,
) -> tuple[tuple[float, float], bool]:
    """Where the profile ``S_p(v)`` of parameter ``i`` crosses ``crit`` on each side of
    the optimum: steps of 1, 2, 4, ... standard errors outwards until it is above,
    then Brent's method on ``S_p(v) - crit``; the box's bound where it never is. The
    parameters ``held`` stay at their values."""
    lo, hi = gm.lo[i], gm.hi[i]
    start = {"x": x.copy()}
    held = dict(held or {})
    alone = x.size - len(held) == 1

    def profile(v: float) -> float:
        if alone:
            xv = x.copy()
            xv[i] = v
            return gm.ss(xv)
        xv, _ = gm.solve(start["x"], fixed={**held, i: v})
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
