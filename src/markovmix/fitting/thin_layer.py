"""The paper's thin-layer procedure for the segregation velocities (Mizonov et al. 2017):
the time at which half of a thin tested layer has reached the bottom of a coarse bed, the
velocity ``V = distance / t50`` and the model's rate ``nu = V dt / dx``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from markovmix.errors import MarkovmixError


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
