"""Non-homogeneity of a state and the optimum mixing step."""

from __future__ import annotations

from typing import TypedDict, cast

import numpy as np

from markovmix.measures.lacey import random_variance


def sigma(S: np.ndarray) -> np.ndarray:
    """Per-component standard deviation over cells around the component's mean.

    ``sigma_a = sqrt( (1/m) sum_j (S[a, j] - mean_j S[a, :])^2 )`` (population).

    Parameters
    ----------
    S : array (..., N, m)

    Returns
    -------
    array (..., N)
    """
    return np.std(S, axis=-1)


def sigma_mixture(sig: np.ndarray) -> np.ndarray:
    """Whole-mixture standard deviation from the per-component ones.

    The standard deviation of all ``N m`` entries around their ideals,
    ``sqrt(mean_a sigma_a^2)``.

    Parameters
    ----------
    sig : array (..., N), as returned by :func:`sigma`
    """
    sig = np.asarray(sig)
    n = sig.shape[-1]
    if sig.dtype == np.float64 and 1 <= n < SEQUENTIAL:
        # the sum np.mean makes, term by term from the first: numpy adds fewer than 8
        # terms of its fast axis one after the other. Adding whole columns instead costs
        # one vectorised add per component rather than one reduction per row, which
        # counts where a sweep evaluates 10^7 rows.
        total = np.square(sig[..., 0])
        for a in range(1, n):
            total += np.square(sig[..., a])
        return np.sqrt(total / n)
    return np.sqrt(np.mean(np.square(sig), axis=-1))


#: Below this many terms numpy's sum along the fast axis is sequential (its pairwise
#: summation starts at 8).
SEQUENTIAL = 8


def optimum(curve: np.ndarray) -> np.ndarray:
    """Step of the minimum of a sigma curve (first one on ties); axis 0 is the step."""
    return np.argmin(curve, axis=0)


# -- relative measures of mixing quality -------------------------------------
#
# Every component's mean content p_a = mean_j S[a, j] is constant in time (the chain
# conserves each component's volume), so every measure below follows from the sigma
# curve and the means alone.

#: Measures of mixing quality, by name. ``lacey`` is the only one for which higher is
#: better (1 = random mixture); for the others 0 is perfect and lower is better.
MEASURES = ("sigma", "rsd", "intensity", "lacey")
#: Measures for which a larger value means a better mixture.
HIGHER_IS_BETTER = frozenset({"lacey"})


def _segregated_variance(means: np.ndarray) -> np.ndarray:
    """``p_a (1 - p_a)``: the variance over cells of component ``a`` when every cell is pure."""
    p = np.asarray(means, dtype=float)
    return p * (1.0 - p)


def _safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` where ``den > 0``, else 0 (a component that is absent or alone has
    ``num = 0`` too: nothing of it can be unevenly spread)."""
    num, den = np.broadcast_arrays(np.asarray(num, dtype=float), np.asarray(den, dtype=float))
    out = np.zeros(num.shape)
    ok = den > 0
    with np.errstate(over="ignore"):
        np.divide(num, den, out=out, where=ok)
    return out


def check_particles(particles: float | None) -> float | None:
    """Validate Lacey's number of particles per cell: ``None`` or a finite number ``> 1``."""
    if particles is None:
        return None
    if (
        isinstance(particles, bool)
        or not isinstance(particles, (int, float, np.number))
        or not np.isfinite(particles)
        or particles <= 1
    ):
        raise ValueError(
            f"particles is {particles!r}; give the number of particles per cell, "
            "a finite number > 1 (or None for a random-mixture variance of 0)"
        )
    return float(particles)


def measure_components(
    name: str, sig: np.ndarray, means: np.ndarray, particles: float | np.ndarray | None = None
) -> np.ndarray:
    """A measure of mixing quality per component, from its sigma curve and mean content.

    With ``p_a`` the mean fraction of component ``a`` and ``sigma_a`` its standard
    deviation over cells (:func:`sigma`):

    - ``sigma``: ``sigma_a`` itself;
    - ``rsd``: the relative standard deviation ``sigma_a / p_a``;
    - ``intensity``: Danckwerts' intensity of segregation ``I_a = sigma_a^2 / (p_a (1 - p_a))``,
      1 when every cell is pure, 0 when perfectly mixed;
    - ``lacey``: Lacey's index ``M_a = (s0^2 - sigma_a^2) / (s0^2 - sr^2)`` with
      ``s0^2 = p_a (1 - p_a)`` (fully segregated) and ``sr^2`` the variance of a random
      mixture: ``s0^2 / n`` for ``n = particles`` particles per cell of one size; with an
      array ``particles`` (``n_b``, the particles of each component that fill a cell)
      Stange's ``sr_a^2`` (:func:`markovmix.measures.lacey.random_variance`); 0 when
      ``particles`` is None, so that ``M_a = 1 - I_a``. 0 when fully segregated, 1 at a
      random mixture.

    A component with ``p_a`` = 0 or 1 (absent, or alone in the bed) has ``sigma_a = 0`` at
    every step; its ``rsd`` and ``intensity`` are then taken as 0 and its ``lacey`` as 1
    (perfectly mixed), never NaN.

    Parameters
    ----------
    name : one of :data:`MEASURES`
    sig : array (..., N), the per-component sigma
    means : array (N,), the mean fraction of each component
    particles : Lacey's number of particles per cell (> 1), an array (N,) (or broadcast
        with ``means``) of each component's particles per cell (each > 1), or None

    Returns
    -------
    array of the shape of ``sig``
    """
    sig = np.asarray(sig, dtype=float)
    if name == "sigma":
        return sig
    p = np.asarray(means, dtype=float)
    if name == "rsd":
        return _safe_ratio(sig, p)
    s0 = _segregated_variance(p)
    intensity = _safe_ratio(np.square(sig), s0)
    if name == "intensity":
        return intensity
    if name == "lacey":
        if particles is not None and np.ndim(particles) > 0:
            # per component: 1 - sr^2 / s0^2 in place of 1 - 1/n (s0 = 0 gives r = 0, M = 1)
            r = _safe_ratio(random_variance(p, np.asarray(particles)), s0)
            return (1.0 - intensity) / (1.0 - r)
        n = check_particles(cast(float | None, particles))
        scale = 1.0 if n is None else 1.0 - 1.0 / n
        # components with s0 = 0 have intensity 0 by the convention above: M = 1
        return (1.0 - intensity) / scale if n is not None else 1.0 - intensity
    raise ValueError(f"measure is {name!r}; use one of {', '.join(MEASURES)}")


def measure_mixture(
    name: str, sig: np.ndarray, means: np.ndarray, particles: float | np.ndarray | None = None
) -> np.ndarray:
    """The whole-mixture version of a measure (docs/model.md gives the reasons).

    - ``sigma``: ``sqrt(mean_a sigma_a^2)``, the standard deviation of all ``N m`` entries
      around their ideals (:func:`sigma_mixture`; unchanged);
    - ``rsd``: ``sqrt(mean_a rsd_a^2)`` over the components present (``0 < p_a``), the
      root mean square of the components' relative deviations, so that a minor component
      weighs as much as a major one;
    - ``intensity``: ``sum_a sigma_a^2 / sum_a p_a (1 - p_a)``, the total variance over the
      total variance of the fully segregated bed: 1 when every cell is pure, 0 when
      perfectly mixed, and for N = 2 equal to each component's intensity;
    - ``lacey``: ``(sum_a s0_a^2 - sum_a sigma_a^2) / (sum_a s0_a^2 - sum_a sr_a^2)``, Lacey's
      index of the total variance (``sr_a^2`` as in :func:`measure_components`);
      ``1 - intensity`` without ``particles``.

    With no component whose ``p_a (1 - p_a) > 0`` (a bed of one component) every relative
    measure is that of a perfect mixture (0, or 1 for ``lacey``).

    Parameters
    ----------
    sig : array (..., N); means : array (N,), or (..., N) where they change (a scene with
        flow); particles : as in :func:`measure_components`

    Returns
    -------
    array (...)
    """
    sig = np.asarray(sig, dtype=float)
    p = np.asarray(means, dtype=float)
    if name == "sigma":
        return sigma_mixture(sig)
    if name == "rsd":
        present = p > 0
        if p.ndim == 1:
            if not np.any(present):
                return np.zeros(sig.shape[:-1])
            r = measure_components("rsd", sig, p)[..., present]
            return np.sqrt(np.mean(np.square(r), axis=-1))
        # means per row (a scene with flow): the components present in each row
        r2 = np.where(present, np.square(measure_components("rsd", sig, p)), 0.0)
        count = present.sum(axis=-1)
        return np.sqrt(_safe_ratio(r2.sum(axis=-1), count))
    s0 = _segregated_variance(p).sum(axis=-1)
    intensity = _safe_ratio(np.square(sig).sum(axis=-1), np.broadcast_to(s0, sig.shape[:-1]))
    if name == "intensity":
        return intensity
    if name == "lacey":
        if particles is not None and np.ndim(particles) > 0:
            sr = random_variance(p, np.asarray(particles)).sum(axis=-1)
            r = _safe_ratio(
                np.broadcast_to(sr, sig.shape[:-1]), np.broadcast_to(s0, sig.shape[:-1])
            )
            return (1.0 - intensity) / (1.0 - r)
        n = check_particles(cast(float | None, particles))
        return 1.0 - intensity if n is None else (1.0 - intensity) / (1.0 - 1.0 / n)
    raise ValueError(f"measure is {name!r}; use one of {', '.join(MEASURES)}")


#: Values of a measure smaller in size than this print as 0: every measure is of order 1
#: (fractions, their spread, ratios to the segregated variance), so this is far above the
#: round-off of a pure cell (``1 - 1.0000000000000002``) and far below any mixing that
#: can be measured.
ROUNDOFF = 1e-12


def format_value(x: float, digits: int = 6) -> str:
    """``x`` with ``digits`` significant digits, and ``"0"`` where ``|x| <`` :data:`ROUNDOFF`
    (a Lacey index of ``-2.2e-16`` is a pure cell's 0 up to round-off)."""
    x = float(x)
    if abs(x) < ROUNDOFF:
        return "0"
    return f"{x:.{digits}g}"


def format_time(t: float, unit: str | None) -> str:
    """A time for a summary: four significant digits and its unit (``"32.2 s"``; ``k dt``
    in floating point is ``32.199999999999996``, and a transition duration is rarely known
    to more than four digits)."""
    text = f"{float(t):.4g}"
    return text if unit is None else f"{text} {unit}"


# -- optimum, robustness window, specification, compromise --------------------

#: A rise or fall of a curve counts only when larger than this fraction of the curve's
#: range: the rebalance after every step leaves ulp-level wiggles in a settled tail,
#: which must not make a spurious minimum.
NOISE = 1e-10


def _badness(curve: np.ndarray, higher_is_better: bool) -> np.ndarray:
    c = np.asarray(curve, dtype=float)
    if c.ndim != 1 or c.size == 0:
        raise ValueError(f"a curve is a non-empty 1-d array; got shape {c.shape}")
    return -c if higher_is_better else c


#: What :func:`optimum_details` returns (a plain dict at run time); the functional form
#: because ``global`` is a keyword.
OptimumDetails = TypedDict(
    "OptimumDetails", {"global": int, "first_local": int, "window": list[int], "at_end": bool}
)


def optimum_details(
    curve: np.ndarray, tolerance: float = 0.05, *, higher_is_better: bool = False
) -> OptimumDetails:
    """Where a curve of mixing quality (row ``k`` after ``k`` transitions) is best, and how
    robustly.

    With ``b = curve`` (``-curve`` when higher is better), ``b* = min_k b`` and the noise
    floor ``e = NOISE (max b - min b)``:

    - ``global``: the first ``k`` with ``b[k] <= b* + e`` (the global optimum; ties and
      ulp-level wiggles go to the earliest step);
    - ``first_local``: the first local optimum: for the first ``k`` after which the curve
      rises above its running minimum by more than ``e`` (``b[k+1] > min b[0..k] + e``),
      the first step of ``0..k`` within ``e`` of ``min b[0..k]``; equal to ``global`` when
      the curve never rises;
    - ``window``: ``[k0, k1]``, the longest run of consecutive steps containing
      ``global`` in which ``|b[k] - b*| <= tolerance |b[0] - b*|``, i.e. the measure has
      kept all but ``tolerance`` of its improvement from the initial value to the optimum
      (docs/model.md, "Optima and how robust they are"). One definition for every measure:
      it is unchanged by a shift or a rescaling of the measure (Lacey's index, ``1 -
      intensity`` rescaled by its particles, has the windows of the intensity; a band
      relative to ``|b*|`` would be about ``tolerance`` wide on Lacey's ``M* ~ 1`` and
      empty on a sigma whose optimum is 0), and it is in the measure's own scale;
    - ``at_end``: whether ``global`` is the last step of a run of at least one
      transition (the curve may still be improving: run longer).

    Parameters
    ----------
    curve : array (K,), finite
    tolerance : fraction of the initial-to-optimum change that the window may give up,
        in [0, 1)
    higher_is_better : True for a measure such as Lacey's index

    Returns
    -------
    dict with keys ``global``, ``first_local`` (ints), ``window`` (list of two ints),
    ``at_end`` (bool)
    """
    check_tolerance(tolerance)
    b = _badness(curve, higher_is_better)
    lo = float(b.min())
    eps = NOISE * (float(b.max()) - lo)
    g = int(np.flatnonzero(b <= lo + eps)[0])
    run_min = np.minimum.accumulate(b)
    rises = np.flatnonzero(b[1:] > run_min[:-1] + eps)
    if rises.size == 0:
        first = g
    else:
        head = b[: rises[0] + 1]
        first = int(np.flatnonzero(head <= head.min() + eps)[0])
    inside = np.abs(b - lo) <= tolerance * abs(float(b[0]) - lo) + eps
    k0 = g
    while k0 > 0 and inside[k0 - 1]:
        k0 -= 1
    k1 = g
    while k1 < b.size - 1 and inside[k1 + 1]:
        k1 += 1
    return {
        "global": g,
        "first_local": first,
        "window": [k0, k1],
        "at_end": bool(b.size > 1 and g == b.size - 1),
    }


def check_tolerance(tolerance: float) -> float:
    """Validate a relative tolerance: a finite number in [0, 1)."""
    if (
        isinstance(tolerance, bool)
        or not isinstance(tolerance, (int, float, np.number))
        or not 0 <= tolerance < 1
    ):
        raise ValueError(
            f"tolerance is {tolerance!r}; give a fraction in [0, 1), such as 0.05 for 5 %"
        )
    return float(tolerance)


def spec_ratios(
    values: np.ndarray, thresholds: np.ndarray, *, higher_is_better: bool = False
) -> np.ndarray:
    """Each component's measure relative to its threshold; ``<= 1`` meets the specification.

    ``r[k, a] = values[k, a] / thresholds[a]`` (lower is better), or
    ``thresholds[a] / values[k, a]`` when higher is better (``inf`` where the value is not
    positive: a Lacey index of 0 is infinitely far from any positive threshold).

    Parameters
    ----------
    values : array (K, n) of the specified components; thresholds : array (n,), > 0
    """
    v = np.asarray(values, dtype=float)
    t = np.asarray(thresholds, dtype=float)
    if np.any(~(t > 0)) or not np.all(np.isfinite(t)):
        raise ValueError(f"thresholds {t.tolist()} must be finite and > 0")
    if not higher_is_better:
        return v / t
    out = np.full(v.shape, np.inf)
    np.divide(np.broadcast_to(t, v.shape), v, out=out, where=v > 0)
    return out


def windows(ok: np.ndarray) -> list[list[int]]:
    """Maximal runs of consecutive ``True`` in a boolean curve, as inclusive ``[k0, k1]``."""
    ok = np.asarray(ok, dtype=bool)
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [[int(a), int(b)] for a, b in zip(starts, ends)]


def spec_windows(ratios: np.ndarray) -> list[list[int]]:
    """Transitions at which every specified component meets its threshold:
    the runs of ``max_a r[k, a] <= 1`` (:func:`spec_ratios`), inclusive ``[k0, k1]``."""
    r = np.asarray(ratios, dtype=float)
    return windows(np.max(r, axis=-1) <= 1.0)


def compromise(ratios: np.ndarray) -> int:
    """The minimax compromise: ``argmin_k max_a r[k, a]`` (first on ties), the step at
    which the component furthest from its threshold is closest to it."""
    return int(np.argmin(np.max(np.asarray(ratios, dtype=float), axis=-1)))


def weighted_compromise(
    values: np.ndarray, weights: np.ndarray, *, higher_is_better: bool = False
) -> int:
    """The weighted compromise: ``argmin_k sum_a w_a m_a(k)`` (``argmax`` when higher is
    better), first on ties.

    Parameters
    ----------
    values : array (K, N); weights : array (N,), >= 0, not all 0
    """
    w = np.asarray(weights, dtype=float)
    if np.any(~(w >= 0)) or not np.all(np.isfinite(w)) or not np.any(w > 0):
        raise ValueError(f"weights {w.tolist()} must be finite, >= 0 and not all 0")
    w = w / w.max()  # so that the sum cannot overflow (1e308 + 1e308 is inf)
    score = np.asarray(values, dtype=float) @ (w / w.sum())
    return int(np.argmax(score) if higher_is_better else np.argmin(score))


def parabola_minimum(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Time and value of the minimum of samples ``y(t)``, refined by the parabola through
    the smallest sample and its two neighbours (any spacing). At an end of the range, or
    where the three points are not convex, the smallest sample itself."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    k = int(np.argmin(y))
    if k == 0 or k == y.size - 1:
        return float(t[k]), float(y[k])
    (t0, t1, t2), (y0, y1, y2) = t[k - 1 : k + 2], y[k - 1 : k + 2]
    s01, s12 = (y1 - y0) / (t1 - t0), (y2 - y1) / (t2 - t1)
    a = (s12 - s01) / (t2 - t0)  # y = y1 + b (t - t1) + a (t - t1)^2
    if not a > 0:
        return float(t1), float(y1)
    b = s01 + a * (t1 - t0)
    tv = t1 - b / (2 * a)
    return float(tv), float(y1 - b * b / (4 * a))
