"""The optimum mixing time a physical fit predicts, and its 95 % interval.

The optimum time is the minimum of the whole-mixture sigma of the first experiment's
scene at the fitted values, refined by :func:`smooth_minimum`. Its 95 % interval is
``[Q(0.025), Q(0.975)]`` of ``t_opt(x_k)`` over parameter sets ``x_k`` spread as
``N(x_hat, c^2 cov)`` (quasi-random, :func:`~markovmix.studies.uncertainty.normal_draws`;
those outside the box are dropped), ``Q`` the empirical quantile at plotting positions
``(i - 1/2) / n`` (the centre of the share ``1/n`` each quasi-random point stands for;
linear interpolation between order statistics narrows a 95 % interval by about 1 %).
``c = 1`` with ``sd`` and ``c = t_{n-p}(0.975) / z(0.975)`` without, so that where the
optimum time is linear in the parameters the interval is ``t_hat +- c z se(t_hat)``, as
the linearised intervals are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from markovmix.fitting.experiments import Experiment
from markovmix.fitting.intervals import LEVEL
from markovmix.studies.uncertainty import normal_draws

#: Parameter sets drawn for the optimum time's interval (per model).
N_SAMPLES = {"chain": 512, "continuous": 64}
#: Largest sigma history one batch of the optimum-time sampling may hold (bytes).
SIGMA_BYTES = 50_000_000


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


def optimum_time(
    e: Experiment,
    x: np.ndarray,
    cov: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    duration: float,
    *,
    n_samples: int,
    seed: int,
    widen: float,
    notes: list[str],
    held: Sequence[int] = (),
) -> dict[str, Any]:
    """The optimum mixing time of ``e`` at ``x`` and its 95 % interval over
    ``N(x, widen^2 cov)`` in the ``box`` ``(lo, hi)`` (module docstring):
    ``{"mixture": t, "interval": [t0, t1], "method": how}`` (NaN ends when not computed:
    fewer than 2 samples, or a covariance that is not finite). The parameters ``held``
    (a rate held at exactly 0, with zero variance) keep the value of ``x`` in every draw:
    a draw's rounding would otherwise make them tiny and positive, the other side of the
    proportional rule's jump.
    """
    t, sig = e.sigma_curve(x[None], duration)
    value = smooth_minimum(t, sig[0])
    out: dict[str, Any] = {
        "mixture": float(value),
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
    if n_samples < 2 or not np.all(np.isfinite(cov)):
        out["method"] = "not computed"
        return out
    Y = _draws_in_box(x, cov * widen**2, box, n_samples, seed, notes, held)
    if len(Y) < 2:
        out["method"] = "not computed (samples outside the box)"
        return out
    topt = _sampled_optima(e, Y, t, duration)
    a, b = np.percentile(topt, [100 * (1 - LEVEL) / 2, 100 * (1 + LEVEL) / 2], method="hazen")
    out["interval"] = [float(a), float(b)]
    return out


def _draws_in_box(
    x: np.ndarray,
    cov: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    n: int,
    seed: int,
    notes: list[str],
    held: Sequence[int] = (),
) -> np.ndarray:
    """``n`` quasi-random draws of ``N(x, cov)`` that fall inside the box: more are drawn
    where the box cuts the distribution, as far as ``32 n``; fewer, with a note, where
    even those leave too few inside. The parameters ``held`` keep their value in ``x``."""
    lo, hi = box
    for k in range(6):
        Y = normal_draws(x, cov, n * 2**k, seed)
        Y[:, list(held)] = x[list(held)]
        Y = Y[np.all((Y >= lo) & (Y <= hi), axis=1)][:n]
        if len(Y) == n:
            break
    if len(Y) < n:
        notes.append(
            f"only {len(Y)} of the {n} parameter sets fall inside the box; the "
            "optimum time's interval uses those"
        )
    return Y


def _sampled_optima(e: Experiment, Y: np.ndarray, t: np.ndarray, duration: float) -> np.ndarray:
    """``t_opt(y)`` for every row ``y`` of ``Y`` on the times ``t`` of the sigma curve, in
    batches so that the sigma history (times x batch x components) stays within
    :data:`SIGMA_BYTES`."""
    per = max(1, int(SIGMA_BYTES // (8 * t.size * max(1, e.S0.shape[0]))))
    return np.concatenate(
        [
            [smooth_minimum(t, s) for s in e.sigma_curve(Y[i : i + per], duration)[1]]
            for i in range(0, len(Y), per)
        ]
    )
