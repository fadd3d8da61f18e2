"""Free rates whose best value is zero, under the proportional rule.

Under the proportional fill a component is displaceable when some rate into it is
positive, ``E = {b : sum_{a<b} nu[a, b] > 0}`` (docs/numerics.md, section 5): the model
jumps where such a rate leaves 0 and is smooth on either side. A least-squares search
lives on the positive side, so a rate that ends on its lower bound 0 has found the limit
``0+``, which is another model than the rate at 0; no search can "write 0". Hence:

- a free rate that ends on the lower bound 0 (within the search's tolerance), or that
  starts at 0 in the scene, is also fitted held at exactly 0, when holding it there
  changes the displaceable set (:func:`flipping`; otherwise the model is continuous
  at 0 and the search's end is already the answer);
- the two fits are compared by their sum of squares ``S`` (chi2 with ``sd``): the zero fit
  is reported unless the free one is lower by more than :data:`TIE` (relative), and the
  other is named in a note with both values (:func:`comparison_note`);
- a free rate that starts at 0 would send the first Jacobian across the jump (one-sided
  differences from 0 step onto the other model): its search starts at
  :data:`START_SHARE` of its box instead, on the smooth side (:func:`positive_start`).

The pairwise rule is continuous in the rates, so none of this applies to it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from markovmix.engine.kernel import displaceable

#: A free rate that starts at 0 where the model jumps is searched from this share of its box.
START_SHARE = 0.1
#: The zero fit is reported unless the free fit's ``S`` is lower by more than this share:
#: both searches stop at a relative change of ``S`` of 1e-12 (``ftol``), so a smaller
#: difference is no evidence for the extra parameter.
TIE = 1e-9


def flipping(rule: str, nu: np.ndarray, entries: Sequence[tuple[int, int]]) -> list[int]:
    """The positions in ``entries`` whose component is displaceable on the positive side
    of the rates ``entries`` of ``nu (N, N)`` and not with all of them at exactly 0: the
    rates where the model jumps, which must be held at 0 to reach the other side. Two
    rates into one component that both end at 0 flip it only together; a rate into a
    component that another positive rate keeps displaceable is continuous at 0; and a
    rate that is exactly 0 in ``nu`` (a search that landed on the bound, a start) counts
    on the side it is searched from, the positive one. Never under the pairwise rule
    (continuous in the rates)."""
    if rule != "proportional" or not entries:
        return []
    plus = np.array(nu, dtype=float)
    zero = plus.copy()
    for a, b in entries:
        plus[a, b] = max(plus[a, b], 1.0)
        zero[a, b] = 0.0
    flipped = displaceable(plus) & ~displaceable(zero)
    return [k for k, (_, b) in enumerate(entries) if flipped[b]]


def embed(
    cov: np.ndarray, corr: np.ndarray, keep: Sequence[int], p: int
) -> tuple[np.ndarray, np.ndarray]:
    """The covariance and correlations ``(p, p)`` of all parameters from those of the free
    ones, ``keep``: zero (co)variance for a parameter held fixed, NaN correlations with it
    (1 on the diagonal)."""
    full_cov = np.zeros((p, p))
    full_corr = np.full((p, p), np.nan)
    ix = np.ix_(list(keep), list(keep))
    full_cov[ix] = cov
    full_corr[ix] = corr
    np.fill_diagonal(full_corr, 1.0)
    return full_cov, full_corr


def candidates(
    x: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    rates: Sequence[int],
    tol: float,
    started_at_zero: Sequence[int] = (),
) -> list[int]:
    """The indices of ``rates`` (indices into ``x``) whose box starts at 0 and that ended on
    it, ``x_i - lo_i <= tol (hi_i - lo_i)``, or started at 0 (``started_at_zero``): the
    rates to try at exactly 0 (the caller keeps those that are :func:`flipping`)."""
    return [
        i for i in rates if lo[i] == 0.0 and (x[i] <= tol * (hi[i] - lo[i]) or i in started_at_zero)
    ]


def zero_wins(ss_free: float, ss_zero: float) -> bool:
    """Whether the fit with the rates held at 0 is reported: unless the free fit's sum of
    squares is lower by more than :data:`TIE` (relative)."""
    return bool(ss_zero <= ss_free * (1.0 + TIE))


def comparison_note(
    names: Sequence[str],
    free_values: Sequence[float] | np.ndarray,
    ss: tuple[float, float],
    dof: tuple[int, int],
    weighted: bool,
    zero_won: bool,
) -> str:
    """The note that names the fit not reported, with both sums of squares ``ss = (free,
    held at 0)`` and their ``dof``; ``free_values`` are where the free fit ended."""
    what = "chi2" if weighted else "sum of squares"
    one = len(names) == 1
    it, its = ("it", "its") if one else ("them", "their")
    ended = ", ".join(f"{v:.3g}" for v in free_values)
    limit = (
        f", {its} lower bound: the limit 0+ of the other side of the jump"
        if all(v <= 1e-6 for v in free_values)
        else ""
    )
    free = f"{what} {ss[0]:.6g} ({dof[0]} dof) with {it} free (ending at {ended}{limit})"
    zero = f"{what} {ss[1]:.6g} ({dof[1]} dof) with {it} held at exactly 0"
    if zero_won:
        return (
            f"{', '.join(names)} {'is' if one else 'are'} held at exactly 0, not free: under "
            f"the proportional rule the model jumps where {it} {'leaves' if one else 'leave'} "
            f"0, and the fit has {zero} against {free}"
        )
    return (
        f"{', '.join(names)} {'is' if one else 'are'} reported free: the fit has {free} "
        f"against {zero} (where the proportional rule's model jumps)"
    )


def positive_start(
    x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, at_zero: Sequence[int]
) -> np.ndarray:
    """``x0`` with the rates ``at_zero`` (which start at 0, on the jump) moved to
    ``lo + START_SHARE (hi - lo)``, on the side of the jump where the model is smooth."""
    x = np.array(x0, dtype=float)
    for i in at_zero:
        x[i] = lo[i] + START_SHARE * (hi[i] - lo[i])
    return x


def start_note(names: Sequence[str], values: Sequence[float] | np.ndarray) -> str:
    """The note on rates whose search did not start at the scene's 0."""
    starts = ", ".join(f"{n} from {v:.4g}" for n, v in zip(names, values))
    return (
        f"the search started {starts}, not from 0: under "
        "the proportional rule the model jumps where a rate into a component leaves 0, so "
        "differences taken at 0 would step across the jump; the fit with the rate held at "
        "exactly 0 was made as well and the two compared"
    )
