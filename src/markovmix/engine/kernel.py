"""Production kernel: one transition of the N-component chain on plain arrays.

Everything here is a pure function of numpy arrays with a leading batch shape
``...``: state ``S`` is ``(..., N, m)`` (components by cells from the top),
rates ``nu`` are ``(..., N, N)`` (strictly upper triangular), the dispersion
``d`` is ``(..., 1, 1)`` and the displaceable mask ``E`` is ``(..., N, 1)``.
No m x m matrix is formed; a transition costs O(N^2 m) per scene.

The rule (see docs/model.md). Across interface ``j`` (between cells ``j`` and
``j+1``) component ``a`` sinks with probability

    v[a, j] = sum_{b > a} nu[a, b] * S[b, j+1]                         (1)

so stage 1 moves, per component, the net volume

    G1[a, j] = d * (S[a, j] - S[a, j+1]) + v[a, j] * S[a, j]            (2)

down across ``j``. Cell ``j`` is then short of ``F[j] = sum_a v[a, j] S[a, j]``
and stage 2 lifts exactly that volume from ``j+1``, split over the
displaceable components ``E`` in proportion to their stage-1 content there:

    G[a, j] = G1[a, j] - F[j] * E[a] S1[a, j+1] / sum_{b in E} S1[b, j+1]   (3)

The new state is ``S - G`` at the upper cell and ``S + G`` at the lower one:
a flux form, so each component's volume is conserved to rounding.

The pairwise rule (``rule="pairwise"``, not the paper's; docs/model.md). For every pair
``a < b`` the volume ``nu[a, b] S[a, j] S[b, j+1]`` of ``a`` moves down across ``j`` and
the same volume of ``b`` moves up, in one stage:

    G[c, j] = d (S[c, j] - S[c, j+1]) + S[c, j] sum_{b>c} nu[c, b] S[b, j+1]
                                      - S[c, j+1] sum_{a<c} nu[a, c] S[a, j]   (4)

``sum_c G[c, j] = 0`` term by term, so the cells stay full with no second stage, and
``G`` is a polynomial in the rates (continuous where a rate leaves 0).

Over long runs those roundings add up like a random walk (about ``sqrt(k)``
ulps after ``k`` transitions, faster for many cells and small ``d``), so the
loop that owns the run (:func:`markovmix.solvers.chain.march`) calls
:func:`rebalance` after every step: one multiplicative sweep that puts every
component back to its initial total and every cell back to 1. The errors then
stay at a few ulps however long the run (docs/numerics.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from markovmix.errors import MarkovmixError

#: A probability or volume below ``-NEG_TOL`` is a validity violation; above it,
#: a negative value is rounding (e.g. ``1 - 2d - v`` with ``2d + v = 1``, a few ulps).
NEG_TOL = 1e-14

#: The exchange rules: the paper's proportional fill, eqs. (1)-(3), and the pairwise
#: exchange, eq. (4).
RULES: tuple[str, ...] = ("proportional", "pairwise")


def check_rule(rule: str) -> str:
    """``rule`` itself if it is one of :data:`RULES`; otherwise a clear error."""
    if rule not in RULES:
        raise MarkovmixError(
            f"rule is {rule!r}; use one of {', '.join(RULES)} (proportional is the paper's)"
        )
    return rule


def displaceable(nu: np.ndarray) -> np.ndarray:
    """Mask of the components the upward fill may lift: ``E = {b : sum_{a<b} nu[a,b] > 0}``.

    Parameters
    ----------
    nu : array (..., N, N)

    Returns
    -------
    array (..., N) of bool
    """
    # the ufunc's own reduce: the array method's wrapper costs as much again on a 3 x 3
    return np.add.reduce(np.asarray(nu), axis=-2) > 0


def validity_bound(nu: np.ndarray, d: float | np.ndarray, rule: str = "proportional") -> np.ndarray:
    """The largest left-hand side of the sufficient validity conditions.

    The transition is valid for every full state when this is ``<= 1``.

    Pairwise rule, eq. (4): cell ``j`` loses ``S[c, j] (2 d + v[c, j] + u[c, j-1])`` of
    ``c`` and gains only non-negative volumes, with ``v[c, j] = sum_{b>c} nu[c, b]
    S[b, j+1] <= max_b nu[c, b]`` and ``u[c, j-1] = sum_{a<c} nu[a, c] S[a, j-1] <= max_a
    nu[a, c]``. So ``2 d + max_b nu[c, b] + max_a nu[a, c] <= 1`` for every ``c`` keeps every
    fraction in ``[0, 1]``; it is sharp for ``m >= 3`` (cells ``j-1`` and ``j+1`` pure in the
    maximising partners). It equals the proportional rule's bound below: for a ``c`` that
    nothing sinks into, ``max_a nu[a, c] = 0`` and the term is the matrices' one.

    Proportional rule:

    - matrices:  ``2 d + max_b nu[a, b] <= 1`` for every ``a`` (``v_a <= max_b nu[a, b]``);
    - fill: for every displaceable ``b``,
      ``2 d + max_c nu[b, c] + max_a nu[a, b] <= 1``: after stage 1 cell ``j+1``
      keeps at least ``S[b, j+1] (1 - 2d - max_c nu[b, c])`` of ``b``, and the void
      above is at most ``sum_b S[b, j+1] max_a nu[a, b]``.

    Parameters
    ----------
    nu : array (..., N, N)
    d : float or array (...)
    rule : "proportional" or "pairwise"

    Returns
    -------
    array (...): the bound's left-hand side (a scalar array for a single scene).
    """
    check_rule(rule)  # both rules have the same bound (docstring)
    nu = np.asarray(nu, dtype=float)
    d = np.asarray(d, dtype=float)
    row = nu.max(axis=-1)  # max_c nu[b, c]
    col = nu.max(axis=-2)  # max_a nu[a, b]
    matrices = 2 * d + row.max(axis=-1)
    fill = np.where(displaceable(nu), 2 * d[..., None] + row + col, 0.0).max(axis=-1)
    return np.maximum(matrices, fill)


def segregation_probabilities(S: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``v[..., a, j] = sum_{b>a} nu[a, b] S[b, j+1]``, eq. (1); shape ``(..., N, m-1)``."""
    return nu @ S[..., 1:]


def transition_matrices(S: np.ndarray, nu: np.ndarray, d: float | np.ndarray) -> np.ndarray:
    """The stage-1 matrices ``P_a`` of state ``S``, in banded form.

    ``P_a[j, j+1] = d`` (up), ``P_a[j+1, j] = d + v_a[j]`` (down) and the
    diagonal is one minus the rest of its column, so every ``P_a`` is
    column-stochastic. The layout is scipy's ``solve_banded`` layout with
    ``(l, u) = (1, 1)``: ``B[..., a, 1 + i - j, j] = P_a[i, j]``, i.e. row 0 the
    super-diagonal (``B[..., 0, 0]`` unused), row 1 the diagonal, row 2 the
    sub-diagonal (``B[..., 2, m-1]`` unused, both zero).

    Parameters
    ----------
    S : array (..., N, m)
    nu : array (..., N, N)
    d : float or array (...)

    Returns
    -------
    array (..., N, 3, m)
    """
    S = np.asarray(S, dtype=float)
    d = np.asarray(d, dtype=float)[..., None, None]
    m = S.shape[-1]
    v = segregation_probabilities(S, np.asarray(nu, dtype=float))
    B = np.zeros(S.shape[:-1] + (3, m))
    B[..., 0, 1:] = d
    B[..., 2, :-1] = d + v
    B[..., 1, :] = 1.0 - B[..., 2, :]
    B[..., 1, 1:] -= d
    return B


def dense(banded: np.ndarray) -> np.ndarray:
    """Dense ``(..., m, m)`` view of banded matrices from :func:`transition_matrices`."""
    m = banded.shape[-1]
    P = np.zeros(banded.shape[:-2] + (m, m))
    j = np.arange(m)
    P[..., j, j] = banded[..., 1, :]
    P[..., j[:-1], j[1:]] = banded[..., 0, 1:]
    P[..., j[1:], j[:-1]] = banded[..., 2, :-1]
    return P


@dataclass(frozen=True)
class Violation:
    """Where a transition left the validity region (first offending entry)."""

    batch: int
    cell: int
    component: int | None
    value: float
    what: str  # "diagonal" (stay probability) or "fill"
    column: int = 0  # the grid column (0: the feed end; a chain has one)
    # "diagonal": value is the stay probability P_a[j, j] < 0 of component ``component``.
    # "fill": cell ``cell`` cannot supply the void of the cell above; value is the
    # fraction the fill would leave to ``component`` (the one going most negative),
    # or, when the cell holds no displaceable volume at all (component None), -F.


def _first(mask_vals: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.unravel_index(int(np.argmin(mask_vals)), mask_vals.shape))


def _flux(
    S: np.ndarray,
    nu: np.ndarray,
    d: Any,
    E: np.ndarray,
    stage1: bool,
    faces: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``G`` of eq. (3) and its parts ``v``, ``F``, the supply ``sum_E w`` and ``w``;
    ``faces``: the states either side of each interface in the segregation terms (the
    cells' own by default), see :func:`interface_flux`."""
    upper, lower = S[..., :-1], S[..., 1:]
    fu, fl = (upper, lower) if faces is None else faces
    v = nu @ fl
    down = v * fu
    G = d * (upper - lower) + down
    flux = down.sum(axis=-2, keepdims=True)  # F[j], (..., 1, m-1)
    if stage1:
        # stage-1 content of the lower cell: S1[j+1] = (S[j+1] - G1[j+1]) + G1[j]
        w = lower.copy()
        w[..., :-1] -= G[..., 1:]
        w += G
        w *= E
    else:
        w = E * fl
    supply = w.sum(axis=-2, keepdims=True)
    # supply == 0 implies flux == 0 inside the validity region (nothing coarser to sink into)
    pos = supply.real > 0 if np.iscomplexobj(supply) else supply > 0
    ratio = np.divide(flux, supply, out=np.zeros_like(flux), where=pos)
    return G - ratio * w, v, flux, supply, w


def _pairwise_flux(
    upper: np.ndarray,
    lower: np.ndarray,
    nu: np.ndarray,
    d: Any,
    faces: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``G`` of eq. (4) between the states ``upper`` (above the interfaces) and ``lower``
    (below), with its parts ``v = nu lower`` (down) and ``u = nu^T upper`` (up); ``faces``
    as in :func:`_flux`."""
    fu, fl = (upper, lower) if faces is None else faces
    v = nu @ fl  # v[c] = sum_{b>c} nu[c, b] lower[b]
    u = np.swapaxes(nu, -1, -2) @ fu  # u[c] = sum_{a<c} nu[a, c] upper[a]
    return d * (upper - lower) + v * fu - u * fl, v, u


def interface_flux(
    S: np.ndarray,
    nu: np.ndarray,
    d: Any,
    E: np.ndarray,
    stage1: bool = True,
    rule: str = "proportional",
    faces: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Net volume ``G[..., a, j]`` moved down across interface ``j`` in one transition.

    The one formula of the model, eqs. (1)-(3) of this module:

        G[a, j] = d (S[a, j] - S[a, j+1]) + v[a, j] S[a, j] - F[j] E[a] w[a, j+1] / W[j+1]

    with ``w`` the stage-1 content ``S1`` (``stage1=True``, the chain) or the state itself
    (``stage1=False``: with ``nu``, ``d`` rates per unit time, the interface rate ``g`` of
    the continuous-time limit, :mod:`markovmix.solvers.continuous`). The chain's transition is
    ``S - G`` at the upper cell and ``+ G`` at the lower one (:func:`step`); the steady
    state is ``G = 0`` (:mod:`markovmix.solvers.steady`). Real or complex ``S`` (complex-step
    derivatives).

    With ``rule="pairwise"`` it is eq. (4), one stage, the same formula for the chain and
    the continuous-time limit (``stage1`` and ``E`` are not used).

    ``faces = (upper, lower)``, each ``(..., N, m-1)``: the states just above and just
    below every interface, used in the segregation terms (``v``, ``F``, ``w``) in place of
    the cells' own; the dispersion term keeps the cell values. This is how a
    reconstructing finite-volume scheme evaluates the same flux
    (:func:`markovmix.solvers.continuous.interface_rate`, ``scheme="muscl"``); continuous model
    only (``stage1=False``).

    Parameters
    ----------
    S : array (..., N, m); nu : array (..., N, N); d : float or array (..., 1, 1);
    E : array (..., N, 1) of 0/1 floats (:func:`displaceable`)
    rule : "proportional" (eqs. (1)-(3), the paper's) or "pairwise" (eq. (4))

    Returns
    -------
    array (..., N, m-1)
    """
    if faces is not None and stage1 and rule == "proportional":
        raise MarkovmixError("faces are for the continuous model (stage1=False)")
    if rule == "pairwise":
        return _pairwise_flux(S[..., :-1], S[..., 1:], nu, d, faces)[0]
    check_rule(rule)
    return _flux(S, nu, d, E, stage1, faces)[0]


def apply_flux(S: np.ndarray, G: np.ndarray) -> np.ndarray:
    """``S - G`` at the upper cell of every interface and ``+ G`` at the lower one."""
    out = S.copy()
    out[..., :-1] -= G
    out[..., 1:] += G
    return out


def step(
    S: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    E: np.ndarray,
    check: bool = False,
    rule: str = "proportional",
) -> tuple[np.ndarray, Violation | None]:
    """Advance the state by one transition, eqs. (1)-(3) of this module (eq. (4) for
    ``rule="pairwise"``).

    Parameters
    ----------
    S : array (..., N, m), every cell full
    nu : array (..., N, N)
    d : array (..., 1, 1)
    E : array (..., N, 1) of 0/1 floats (:func:`displaceable`)
    check : bool
        Also check that every stay probability ``P_a[j, j]`` is ``>= 0`` and
        that the cell below holds enough displaceable volume for the fill. Only
        needed where :func:`validity_bound` exceeds 1.

    Returns
    -------
    S_new : array (..., N, m)
    violation : Violation or None (always None when ``check`` is False)
    """
    if S.shape[-1] < 2:
        return S.copy(), None
    if rule == "pairwise":
        G, v, u = _pairwise_flux(S[..., :-1], S[..., 1:], nu, d)
        violation = _check_pairwise(S, v, u, d) if check else None
        return apply_flux(S, G), violation
    check_rule(rule)
    G, v, flux, supply, w = _flux(S, nu, d, E, stage1=True)
    violation = _check(S, v, d, flux, supply, w) if check else None
    return apply_flux(S, G), violation


def rebalance(S: np.ndarray, totals: np.ndarray) -> np.ndarray:
    """Undo accumulated rounding: each component back to its total, each cell back to 1.

    ``S[a, :] *= T[a] / sum_j S[a, j]`` for every component (one with a zero sum
    stays zero), then ``S[:, j] /= sum_a S[a, j]``: one multiplicative sweep of iterative
    proportional fitting. Both factors are ``1 + O(ulp)`` on a state that the
    kernel produced from a rebalanced one, so it changes the state only at
    rounding level; zeros stay exactly zero and no fraction changes sign.

    Parameters
    ----------
    S : array (..., N, m), cells full to rounding (sums > 0)
    totals : array (..., N, 1): the component volumes ``sum_j S0[a, j]`` to keep

    Returns
    -------
    array (..., N, m), a new array
    """
    # a component with R == 0 has T == 0 (it is exactly zero throughout): the floor turns
    # 0/0 into 0/5e-324 = 0 without a branch; a subnormal R >= 5e-324 is divided exactly
    S = S * (totals / np.maximum(np.add.reduce(S, axis=-1, keepdims=True), 5e-324))
    np.divide(S, np.add.reduce(S, axis=-2, keepdims=True), out=S)
    return S


def _check_pairwise(S: np.ndarray, v: np.ndarray, u: np.ndarray, d: np.ndarray) -> Violation | None:
    # cell j keeps the fraction 1 - (d + v[c, j]) down - (d + u[c, j-1]) up of component c
    batch_shape = S.shape[:-2]
    stay = np.ones(S.shape)
    stay[..., :-1] -= d + v
    stay[..., 1:] -= d + u
    if stay.min() < -NEG_TOL:
        idx = _first(stay)
        b = int(np.ravel_multi_index(idx[:-2], batch_shape)) if batch_shape else 0
        return Violation(b, idx[-1], idx[-2], float(stay[idx]), "diagonal")
    return None


def _check(
    S: np.ndarray, v: np.ndarray, d: np.ndarray, flux: np.ndarray, supply: np.ndarray, w: np.ndarray
) -> Violation | None:
    batch_shape = S.shape[:-2]
    stay = np.empty(S.shape)
    stay[..., :-1] = 1.0 - d - v
    stay[..., -1] = 1.0
    stay[..., 1:] -= d
    if stay.min() < -NEG_TOL:
        idx = _first(stay)
        b = int(np.ravel_multi_index(idx[:-2], batch_shape)) if batch_shape else 0
        return Violation(b, idx[-1], idx[-2], float(stay[idx]), "diagonal")
    short = supply - flux  # displaceable volume left in cell j+1 after the fill
    if short.size and short.min() < -NEG_TOL:
        idx = _first(short)
        b = int(np.ravel_multi_index(idx[:-2], batch_shape)) if batch_shape else 0
        # the fill leaves component c of cell j+1 with w_c (1 - F/supply) = w_c short/supply:
        # name the one that goes most negative, and that fraction
        key: tuple[int | slice, ...] = (*idx[:-2], slice(None), idx[-1])
        wj = w[key]
        if supply[idx] > 0:
            c = int(np.argmax(wj))
            return Violation(b, idx[-1] + 1, c, float(wj[c] * short[idx] / supply[idx]), "fill")
        return Violation(b, idx[-1] + 1, None, float(short[idx]), "fill")
    return None


# -- the grid of cells: lateral exchange and transport --------------------------------
#
# A grid state is (..., w, N, m): w columns side by side (column 0 at the feed end), each a
# chain of m cells. One transition is the column step above in every column, then these
# two operators, in this order (docs/model.md, "The grid of cells"). Both are linear and
# move each component in proportion to its amount in a cell, so they keep cells full and
# each component's volume (but for what the flow feeds and discharges).


def lateral_exchange(A: np.ndarray, dh: np.ndarray | float) -> np.ndarray:
    """Every cell exchanges the fraction ``dh`` of its content with each horizontal
    neighbour at its level, from the state ``A`` (..., w, N, m) after the column step:

        L[k] = A[k] + dh (A[k-1] - A[k]) + dh (A[k+1] - A[k])

    with one neighbour for the end columns (nothing crosses the walls). In ``[0, 1]`` for
    ``2 dh <= 1``. ``dh``: a number or an array broadcasting against ``(..., 1, 1, 1)``.
    """
    A = np.asarray(A, dtype=float)
    L = A.copy()
    if A.shape[-3] < 2:
        return L
    dh = np.asarray(dh, dtype=float)
    L[..., 1:, :, :] += dh * (A[..., :-1, :, :] - A[..., 1:, :, :])
    L[..., :-1, :, :] += dh * (A[..., 1:, :, :] - A[..., :-1, :, :])
    return L


def transport(
    L: np.ndarray, f: np.ndarray | float, feed: np.ndarray, profile: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Every cell of column ``k`` passes the fraction ``f_j`` of its content to the same
    level of column ``k+1``; the last column discharges ``f_j`` of each cell and the first
    receives a volume ``f_j`` of ``feed`` at each level ``j``:

        S[k] = L[k] + f_j (L[k-1] - L[k]),     S[0] = L[0] + f_j (feed - L[0])

    with ``f_j = f p_j``, ``p`` the level profile (1 at every level by default).

    Parameters
    ----------
    L : array (..., w, N, m), after the lateral exchange
    f : the throughput, a number or an array broadcasting against ``(..., 1, 1, 1)``
    feed : array (..., N), the feed's composition (fractions summing to 1)
    profile : array (..., m) or None, the relative throughput ``p_j`` of each level

    Returns
    -------
    S : array (..., w, N, m), cells full, in ``[0, 1]`` for ``0 <= f_j <= 1``
    outflow : array (..., N), the composition of what the last column discharged: its
        levels' content weighted by their discharge, ``sum_j p_j L[w-1, :, j] / sum_j p_j``
        (the mean over levels for a uniform profile)
    """
    L = np.asarray(L, dtype=float)
    f = np.asarray(f, dtype=float)
    inflow = np.empty_like(L)
    inflow[..., 1:, :, :] = L[..., :-1, :, :]
    inflow[..., 0, :, :] = np.asarray(feed, dtype=float)[..., :, None]
    last = L[..., -1, :, :]
    if profile is None:
        return L + f * (inflow - L), last.mean(axis=-1)
    p = np.asarray(profile, dtype=float)[..., None, None, :]
    S = L + (f * p) * (inflow - L)
    pl = p[..., 0, :, :]  # (..., 1, m)
    return S, (pl * last).sum(axis=-1) / pl.sum(axis=-1)


def rebalance_grid(S: np.ndarray, totals: np.ndarray) -> np.ndarray:
    """:func:`rebalance` of grid states ``S`` (..., w, N, m): each component back to its
    total ``totals`` (..., N) over the whole grid, then each cell back to 1."""
    sums = np.add.reduce(np.add.reduce(S, axis=-1), axis=-2)  # (..., N)
    factor = totals / np.maximum(sums, 5e-324)
    S = S * factor[..., None, :, None]
    np.divide(S, np.add.reduce(S, axis=-2, keepdims=True), out=S)
    return S
