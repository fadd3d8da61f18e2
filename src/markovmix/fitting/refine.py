"""Fits converged in the grid: the estimates at successive refinements, extrapolated.

A model at ``m`` cells carries a discretization error (the chain's and the upwind
scheme's numerical diffusion is about ``V dx / 2``), and a fitted ``D`` absorbs it: the
estimates move with ``m`` while their intervals, which know only the noise, do not.
``cells="auto"`` (:func:`~markovmix.fitting.physical.fit_physical`) fits at each
experiment's cells times ``1, 2, 4`` (``h``, ``h/2``, ``h/4``), and at ``8`` where the
estimates still change by more than their standard errors without showing the scheme's
order (:func:`settled`; at most :data:`MAX_LEVELS` levels). From the last three levels
``theta_1, theta_2, theta_3`` of each parameter (:func:`extrapolate`):

- the **observed order** ``p_obs = log2((theta_2 - theta_1) / (theta_3 - theta_2))``
  (when the two changes have one sign), checked against the scheme's **formal order**
  ``p`` (:data:`FORMAL_ORDER`: 1 for the chain and the upwind continuum, 2 for muscl):
  they agree when ``|p_obs - p| <= ORDER_TOL p``;
- **Richardson's extrapolation** with the formal order,
  ``theta_R = theta_3 + (theta_3 - theta_2) / (2^p - 1)``;
- its **error** (a 95 % band, after Roache's grid convergence index),
  ``e = F |theta_3 - theta_2| / (2^p - 1)`` with the safety factor ``F = 1.25`` where the
  order is confirmed (:func:`confirmed`: the observed order agrees, or the estimates move
  one way by a last change within the standard error, converged within the noise) and
  ``F = 3`` where it is not.

The rule that combines it with the statistics (:func:`widen`): each 95 % interval of
the finest level, ``[theta_3 - a, theta_3 + b]`` (profile likelihood; the linearised one
likewise), becomes ``[theta_R - sqrt(a^2 + e^2), theta_R + sqrt(b^2 + e^2)]``, clipped to
the box; the standard error becomes ``sqrt(se_3^2 + (e / 1.96)^2)`` and the covariance
gains ``(e / 1.96)^2`` on its diagonal. The noise moves the estimates of all levels
alike (they fit the same points), so the finest level's statistical error stands for
that of ``theta_R``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: The refinement factors of the levels always fitted (times each experiment's cells).
FACTORS = (1, 2, 4)
#: Most levels (factors 1, 2, 4, 8).
MAX_LEVELS = 4
#: The formal order in ``dx`` of each model (``model`` or ``model/scheme``).
FORMAL_ORDER = {"chain": 1, "continuous/upwind": 1, "continuous/muscl": 2}
#: The observed order agrees with the formal ``p`` within ``ORDER_TOL * p``.
ORDER_TOL = 0.5
#: Roache's safety factors: the order confirmed, and not.
SAFETY_CONFIRMED, SAFETY_UNCONFIRMED = 1.25, 3.0
#: The normal quantile that turns the 95 % error band into a standard error.
Z95 = 1.959963984540054
#: The rule, as a fit's ``discretization`` states it.
RULE = (
    "Richardson's extrapolation of the last three levels with the formal order p, "
    "theta_R = theta_3 + (theta_3 - theta_2) / (2^p - 1); error e = F |theta_3 - theta_2| / "
    "(2^p - 1), F = 1.25 where the observed order agrees with p (within 0.5 p) or the "
    "estimates move one way by a last change within the standard error, else 3; each 95 % "
    "interval [theta_3 - a, theta_3 + b] of the finest level becomes "
    "[theta_R - sqrt(a^2 + e^2), theta_R + sqrt(b^2 + e^2)], the standard error "
    "sqrt(se^2 + (e / 1.96)^2)"
)


def formal_order(model: str, scheme: str) -> int:
    """The formal order in ``dx`` of ``model`` with ``scheme`` (:data:`FORMAL_ORDER`)."""
    return FORMAL_ORDER["chain" if model == "chain" else f"continuous/{scheme}"]


def observed_order(theta: Sequence[float] | np.ndarray) -> float | None:
    """``log2((theta_2 - theta_1) / (theta_3 - theta_2))`` of the last three estimates
    (refinement ratio 2); None where the changes differ in sign or one is 0."""
    t1, t2, t3 = (float(v) for v in theta[-3:])
    d1, d2 = t2 - t1, t3 - t2
    if d1 == 0 or d2 == 0 or (d1 > 0) != (d2 > 0):
        return None
    return math.log2(d1 / d2)


def agrees(observed: float | None, p: int) -> bool:
    """Whether the observed order is the formal ``p`` within ``ORDER_TOL p``."""
    return observed is not None and abs(observed - p) <= ORDER_TOL * p


def confirmed(theta: Sequence[float] | np.ndarray, se_last: float, p: int) -> bool:
    """Whether the last three estimates ``theta`` confirm the scheme's order: the observed
    order agrees with ``p``, or they move one way (an observed order exists) by a last
    change within the finest standard error. The noise moves every level alike, so the
    changes are the discretization's; a change of sign (levels outside the asymptotic
    range, where a small change is a coincidence) confirms nothing."""
    obs = observed_order(theta) if len(theta) >= 3 else None
    if obs is None:
        return False
    return agrees(obs, p) or abs(float(theta[-1]) - float(theta[-2])) <= se_last


def settled(estimates: np.ndarray, se: np.ndarray, p: int) -> bool:
    """Whether the levels so far (``estimates``, ``se`` of shape (L, k)) need no finer one:
    every parameter's last three levels :func:`confirmed` the order."""
    if estimates.shape[0] < 3:
        return False
    return all(confirmed(estimates[:, j], float(se[-1, j]), p) for j in range(estimates.shape[1]))


def extrapolate(estimates: Sequence[float] | np.ndarray, se_last: float, p: int) -> dict[str, Any]:
    """Richardson's extrapolation of one parameter's estimates at refinement ratio 2 and
    its error (module docstring): ``{"value", "error", "observed", "confirmed"}``."""
    t = [float(v) for v in estimates]
    obs = observed_order(t) if len(t) >= 3 else None
    change = t[-1] - t[-2]
    confirmed_ = confirmed(t, se_last, p)
    factor = SAFETY_CONFIRMED if confirmed_ else SAFETY_UNCONFIRMED
    return {
        "value": t[-1] + change / (2**p - 1),
        "error": factor * abs(change) / (2**p - 1),
        "observed": obs,
        "confirmed": confirmed_,
    }


def widen(
    estimate: float,
    interval: tuple[float, float],
    value: float,
    error: float,
    box: tuple[float, float],
) -> tuple[float, float]:
    """The interval ``[estimate - a, estimate + b]`` of the finest level moved to the
    extrapolated ``value`` and widened by ``error`` in quadrature on each side, clipped to
    the ``box`` (NaN ends stay NaN: no interval was computed)."""
    a, b = estimate - interval[0], interval[1] - estimate
    lo = value - math.hypot(a, error)
    hi = value + math.hypot(b, error)
    return (
        lo if math.isnan(lo) else max(box[0], lo),
        hi if math.isnan(hi) else min(box[1], hi),
    )
