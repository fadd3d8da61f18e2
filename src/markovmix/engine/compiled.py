"""The numba backend of the engine: a whole run compiled, no Python per transition.

This is the second implementation of the interface flux of :mod:`markovmix.engine.kernel`
(the numpy one is the readable oracle; ``tests/test_engine.py`` holds the two to
1e-13). Imported only when a run resolves to the numba backend, so that importing
markovmix never pays for numba.

One sweep down the column per (sub)step, in blocks of :data:`BLOCK` interfaces whose
work arrays stay in cache. For the interfaces ``j`` of a block:

- the cells are read once. The previous step's rebalance is applied to them as they are
  read (lazily, see below), giving ``R``, which is observed (sigma sums, layer averages,
  snapshots) when the sweep is the first of a transition;
- the stage-1 flux ``G1[a, j] = d (R[a, j] - R[a, j+1]) + v[a, j] R[a, j]`` with
  ``v[a, j] = sum_{b>a} nu[a, b] R[b, j+1]``, and the void ``F[j] = sum_a v[a, j] R[a, j]``;
- the stage-1 content of cell ``j+1``, ``S1 = (R[:, j+1] - G1(j+1)) + G1(j)``, the fill
  ratio ``F[j] / sum_{b in E} S1[b]`` and the final flux
  ``G[a, j] = G1[a, j] - ratio E[a] S1[a]``;
- the new cell ``out[:, j] = (R[:, j] - G(j)) + G(j-1)``, and each component's running
  total of ``out``.

Rebalance (:func:`markovmix.engine.kernel.rebalance`) multiplies component ``a`` by
``T_a / sum_j out[a, j]`` and then divides every cell by its sum. The factors are known
only at the end of a sweep, so they are kept pending and applied cell by cell when the
next sweep reads the state; a last pass applies them before the state leaves the
engine. The state is thus read once and written once per step, and sigma of the
rebalanced state comes out of the next read at no extra pass.

Sigma uses the component means ``mu_a = T_a / m``, which the rebalance keeps
exactly constant, so it is accumulated in one pass as ``sum (x - mu_a)^2`` with no
cancellation. With ``layers = L < m`` it is the sigma of the averages over ``L`` equal
blocks of cells (the observation grid of the convergence study and of fitting).

Observations are written scene-major (``sigma_out[b, k, a]``, ``layers_out[b, i, a, l]``):
each scene's rows are contiguous, which keeps the threads of a large batch out of each
other's cache lines; the engine hands them out as transposed views.

With three components and no check, the blocked sweep runs as :func:`_sweep3`: the same
blocks and arithmetic in the same order (the same bits), each block's loops fused into
four with the components written out. A grid of at least :data:`COLUMNS` columns takes
:func:`_sweep_columns` instead (three components: :func:`_sweep_columns3`): every column
swept together, level by level, the innermost loops over the columns, so that a short
column no longer pays a sweep's fixed cost of its own.

The pairwise rule (``rule`` code :data:`RULE_PAIRWISE`, eq. (4) of the kernel) has one
stage and no fill; :func:`_sweep_pairwise` runs it over the whole column, with the same
lazy rebalance and observation. The proportional sweeps above are not touched by it.

Rounding differs from the numpy backend only in the order of sums (running and
per-column partial sums here, pairwise sums there) and in one reciprocal per cell in
the normalisation: a few ulps per step, which the rebalance keeps from accumulating.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numba.extending import overload

#: Below ``-NEG_TOL`` a probability or a volume is a validity violation (as in the kernel).
NEG_TOL = 1e-14

#: Interfaces per block of a sweep: the block's work arrays (about 8 N BLOCK doubles) stay
#: in cache, and every inner loop runs over contiguous cells, so it vectorizes.
BLOCK = 256

#: Scenes with at most this many cells take :func:`_sweep_cells`: for a few cells the
#: loops over cells are too short to repay vectorizing them, and a plain loop over the
#: cells with the components inside is faster (docs/performance.md).
SMALL = 48

# rows of the per-scene work array (N columns each)
_F, _T, _MU, _ACC, _E, _CARRY, _SQ, _RSUM = range(8)
_ROWS = 8

# layout of a scene's violation record (a row of floats)
_V_SWEEP, _V_KIND, _V_CELL, _V_COMP, _V_VALUE, _V_RAW, _V_COL = range(7)
VIOLATION_FIELDS = 7
KIND_DIAGONAL, KIND_FILL = 1.0, 2.0


_jit = numba.njit(cache=True, error_model="numpy")

# Functions that allocate nothing run without reference counting. Each array a function
# binds (an argument, an inlined helper's parameter, the swapped X and Z) costs an atomic
# increment and decrement of its owner's count; numba prunes those pairs only where no
# branch lies between them, and in the loop over transitions the branches on observe,
# check and the stored steps left about 20 such calls per transition: for a paper-size
# scene (21 entries) half the run's time. Here the callers own every array, so the
# counts are never needed. (numba compiles its own string helpers the same way.)
_borrow = numba.njit(cache=True, error_model="numpy", _nrt=False)

# Small helpers of the loops are inlined into them (numba's IR inlining, before typing),
# so that LLVM optimises each loop as one function. Not the column sweep: numba's type
# inference grows faster than the function it types, so the loop over transitions with
# the sweep inlined took about twice as long to compile as the two typed apart (a cold
# compile for the paper's case fell from about 30 s to 13 s of CPU, measured on this
# project's 2-core machine under load), at about 60 ns per call (a paper-size transition
# takes about 220 ns instead of 160; docs/performance.md).
_inline = numba.njit(cache=True, error_model="numpy", inline="always")


@_borrow
def _load(src, j0, c0, c1, R, cs, wk, pending):  # pragma: no cover
    """Cells ``j0 + c0 .. j0 + c1 - 1`` of ``src`` into columns ``c0 .. c1 - 1`` of ``R``,
    with the pending rebalance applied: ``x_a = src[a] f_a``, then ``x / sum_a x``."""
    # rows are taken as 1-d views once per block, from the first cell read: unit stride
    # and indices from 0, which LLVM knows are never negative (numba's wraparound of a
    # negative index would otherwise keep the loops scalar), so the loops vectorize
    N = src.shape[0]
    n = c1 - c0
    c = cs[c0:]
    if not pending:
        for a in range(N):
            sa = src[a, j0 + c0 :]
            Ra = R[a, c0:]
            for k in range(n):
                Ra[k] = sa[k]
        return
    for k in range(n):
        c[k] = 0.0
    for a in range(N):
        f = wk[_F, a]
        sa = src[a, j0 + c0 :]
        Ra = R[a, c0:]
        for k in range(n):
            x = sa[k] * f
            Ra[k] = x
            c[k] += x
    for k in range(n):
        c[k] = 1.0 / c[k]
    for a in range(N):
        Ra = R[a, c0:]
        for k in range(n):
            Ra[k] *= c[k]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _observe(R, j0, c0, c1, wk, SQc, q, layers_out, srow, b, col, scalar):  # pragma: no cover
    """Add columns ``c0 .. c1 - 1`` of ``R`` (cells ``j0 + c0 ..`` of grid column ``col``)
    to the observation:
    ``(x - mu)^2`` into the per-column partial sums ``SQc`` (layers of one cell), or
    layer averages into ``wk[_ACC]`` and their squared deviations into ``wk[_SQ]``. With
    ``scalar`` (small scenes, which have no ``SQc``), every sum goes into ``wk[_SQ]``.
    Stored states go to rows ``col N .. col N + N - 1`` of ``layers_out[b, srow]``."""
    N = R.shape[0]
    aoff = col * N
    if q == 1 and scalar:
        for a in range(N):
            mu = wk[_MU, a]
            sq = wk[_SQ, a]
            for k in range(c0, c1):
                dev = R[a, k] - mu
                sq += dev * dev
            wk[_SQ, a] = sq
        if srow >= 0:
            for a in range(N):
                for k in range(c0, c1):
                    layers_out[b, srow, aoff + a, j0 + k] = R[a, k]
        return
    if q == 1:
        # rows as views from the first cell observed: indices from 0, so the loop
        # vectorizes (as in _load); the callers count no references, so a view is free
        n = c1 - c0
        for a in range(N):
            mu = wk[_MU, a]
            Ra = R[a, c0:]
            Qa = SQc[a, c0:]
            for k in range(n):
                dev = Ra[k] - mu
                Qa[k] += dev * dev
        if srow >= 0:
            for a in range(N):
                for k in range(c0, c1):
                    layers_out[b, srow, aoff + a, j0 + k] = R[a, k]
        return
    for a in range(N):
        mu = wk[_MU, a]
        acc = wk[_ACC, a]
        sq = wk[_SQ, a]
        for k in range(c0, c1):
            acc += R[a, k]
            j = j0 + k
            if (j + 1) % q == 0:
                avg = acc / q
                dev = avg - mu
                sq += dev * dev
                acc = 0.0
                if srow >= 0:
                    layers_out[b, srow, aoff + a, j // q] = avg
        wk[_ACC, a] = acc
        wk[_SQ, a] = sq


#: :func:`_observe` as a function of its own, for callers that run it once per block of
#: cells (the blocked sweep, the last pass), where a call costs nothing against the block
#: and inlining it would only lengthen their compile.
_observe_block = _borrow(_observe.py_func)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _begin(wk, SQc, N):  # pragma: no cover
    for a in range(N):
        wk[_ACC, a] = 0.0
        wk[_SQ, a] = 0.0
        for k in range(SQc.shape[1]):
            SQc[a, k] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sigma_sums(wk, SQc, N):  # pragma: no cover
    """``wk[_SQ]``: the sums of squared deviations of the observation just made."""
    for a in range(N):
        s = wk[_SQ, a]
        for k in range(SQc.shape[1]):
            s += SQc[a, k]
        wk[_SQ, a] = s


@_borrow
def _note_stay(best, stay, j, a, m):  # pragma: no cover
    # the numpy check reports the smallest stay probability, first in (component, cell)
    # order on ties; best = [value, flat index]
    flat = a * m + j
    if stay < best[0] or (stay == best[0] and flat < best[1]):
        best[0] = stay
        best[1] = flat


@_borrow
def _note_fill(best, short, sup, W, N, k, cell):  # pragma: no cover
    # the fill leaves component c of the cell with w_c short / supply: keep the one going
    # most negative (the largest w_c), as the numpy check does; best = [short, cell, c, value].
    # On a tie the smaller cell wins, the one numpy names: the column sweeps meet cells in
    # order, so only the sweep of all columns together, level by level, needs the test
    if short < best[0] or (short == best[0] and cell < best[1]):
        best[0] = short
        best[1] = cell
        if sup > 0.0:
            c = 0
            for a in range(1, N):
                if W[a, k] > W[c, k]:
                    c = a
            best[2] = c
            best[3] = W[c, k] * short / sup
        else:
            best[2] = -1.0
            best[3] = short


@_borrow
def _sweep(
    src,
    dst,
    wk,
    R,
    G1,
    V,
    F,
    W,
    cs,
    RSc,
    SQc,
    nu,
    d,
    pending,
    observe,
    q,
    layers_out,
    srow,
    b,
    col,
    check,
    stay_best,
    fill_best,
):  # pragma: no cover
    """One step of the chain from ``src`` (pending rebalance applied as it is read) into
    ``dst`` (not rebalanced); ``wk[_RSUM]`` gets the component totals of ``dst``.

    Blocks of ``K`` interfaces ``j0 .. j0 + n - 1``: ``R`` holds the rebalanced cells
    ``j0 .. j0 + n + 1`` (columns 0 .. n + 1), ``G1`` and ``F`` the stage-1 flux and void at
    interfaces ``j0 .. j0 + n``, ``W`` the displaceable stage-1 content and then the final
    flux ``G``; ``wk[_CARRY]`` is ``G`` at the interface above the block. Totals go into
    per-column partial sums ``RSc``, so that the loops over cells vectorize.

    Long by one loop per stage of the transition over each block of cells: each runs over
    contiguous cells, so it vectorizes, where one fused loop would not.
    """
    N, m = src.shape
    K = W.shape[1]
    aoff = col * N  # the grid column's offset in the flat (column, component, cell) index
    for a in range(N):
        wk[_CARRY, a] = 0.0
        for k in range(K):
            RSc[a, k] = 0.0
    ni = m - 1  # interfaces; m > SMALL, so at least one full block
    _load(src, 0, 0, 2, R, cs, wk, pending)
    if observe:
        _observe_block(R, 0, 0, 2, wk, SQc, q, layers_out, srow, b, col, False)
    for j0 in range(0, ni, K):
        n = min(K, ni - j0)  # interfaces finished in this block
        ncell = min(n + 2, m - j0)  # cells j0 .. j0 + ncell - 1 exist
        if j0 > 0:  # the last two cells of the previous block are this block's first two
            for a in range(N):
                R[a, 0] = R[a, K]
                R[a, 1] = R[a, K + 1]
        _load(src, j0, 2, ncell, R, cs, wk, pending)
        if observe:
            _observe_block(R, j0, 2, ncell, wk, SQc, q, layers_out, srow, b, col, False)
        ne = min(n + 1, ni - j0)  # stage-1 flux is needed one interface below the block
        for k in range(ne):
            F[k] = 0.0
        for a in range(N):
            Ra = R[a]
            G1a = G1[a]
            for k in range(ne):
                V[k] = 0.0
            for c in range(a + 1, N):
                nac = nu[a, c]
                Rc = R[c]
                for k in range(ne):
                    V[k] += nac * Rc[k + 1]
            for k in range(ne):
                dn = V[k] * Ra[k]
                G1a[k] = d * (Ra[k] - Ra[k + 1]) + dn
                F[k] += dn
            for k in range(ne, n + 1):
                G1a[k] = 0.0  # no interface below the bottom cell
            if check:
                for k in range(ne):
                    stay = 1.0 - d - V[k]
                    if j0 + k > 0:
                        stay -= d
                    _note_stay(stay_best, stay, j0 + k, aoff + a, m)
        for k in range(n):
            cs[k] = 0.0
        for a in range(N):
            la = wk[_E, a]
            Ra = R[a]
            G1a = G1[a]
            Wa = W[a]
            for k in range(n):
                x = la * ((Ra[k + 1] - G1a[k + 1]) + G1a[k])
                Wa[k] = x
                cs[k] += x
        if check:
            for k in range(n):
                _note_fill(fill_best, cs[k] - F[k], cs[k], W, N, k, col * m + j0 + k + 1)
        for k in range(n):
            s = cs[k]
            F[k] = F[k] / s if s > 0.0 else 0.0
        for a in range(N):
            Ra = R[a]
            G1a = G1[a]
            Wa = W[a]
            da = dst[a, j0:]  # from the block's first cell: indices from 0, as in _load
            RSa = RSc[a]
            for k in range(n):
                Wa[k] = G1a[k] - F[k] * Wa[k]
            y = (Ra[0] - Wa[0]) + wk[_CARRY, a]
            da[0] = y
            RSa[0] += y
            for k in range(1, n):
                y = (Ra[k] - Wa[k]) + Wa[k - 1]
                da[k] = y
                RSa[k] += y
            wk[_CARRY, a] = Wa[n - 1]
    last = m - 1 - (ni - 1) // K * K  # column of the bottom cell in the last block
    for a in range(N):
        s = R[a, last] + wk[_CARRY, a]
        dst[a, m - 1] = s
        for k in range(K):
            s += RSc[a, k]
        wk[_RSUM, a] += s
    if check:
        # the bottom cell's stay probability, 1 - d (nothing sinks out of it)
        for a in range(N):
            _note_stay(stay_best, 1.0 - d, m - 1, aoff + a, m)


@_borrow
def _sweep3(
    src, dst, wk, R, G1, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo, srow, b, col
):  # pragma: no cover
    """:func:`_sweep` for three components, unchecked: the same blocks, work arrays and
    arithmetic in the same order (so the same bits), with each block's loops fused into
    four (read and observe, stage-1 flux, fill, write) over its cells, the components
    written out. The loops over cells of :func:`_sweep` are short and many (about twenty a
    block), and at m = 10^6 their arithmetic, not the memory traffic, bounds the sweep.

    Long by the three components written out in each of the four loops. Every loop
    indexes from 0 or 1, with the block's offset in a view: LLVM then knows an index is
    never negative and drops numba's wraparound of negative indices, which let it
    vectorize the read and observe loop (a third less at m = 10^6). The flux and fill
    loops touch more rows than LLVM will check for overlap at run time, and stay scalar.
    """
    m = src.shape[1]
    K = W.shape[1]
    s0, s1, s2 = src[0], src[1], src[2]
    d0, d1, d2 = dst[0], dst[1], dst[2]
    R0, R1, R2 = R[0], R[1], R[2]
    H0, H1, H2 = G1[0], G1[1], G1[2]
    W0, W1, W2 = W[0], W[1], W[2]
    Q0, Q1, Q2 = SQc[0], SQc[1], SQc[2]
    f0, f1, f2 = wk[_F, 0], wk[_F, 1], wk[_F, 2]
    mu0, mu1, mu2 = wk[_MU, 0], wk[_MU, 1], wk[_MU, 2]
    e0, e1, e2 = wk[_E, 0], wk[_E, 1], wk[_E, 2]
    n01, n02, n12 = nu[0, 1], nu[0, 2], nu[1, 2]
    # the fused observation is sigma of the cells; layer averages and stored states are
    # observed by _observe_block after the read, as _sweep does
    fused_obs = observe and q == 1 and srow < 0
    for k in range(K):
        RSc[0, k] = 0.0
        RSc[1, k] = 0.0
        RSc[2, k] = 0.0
    c0, c1, c2 = 0.0, 0.0, 0.0  # the final flux at the interface above the block
    ni = m - 1  # interfaces; m > SMALL, so at least one full block
    for j0 in range(0, ni, K):
        n = min(K, ni - j0)
        ncell = min(n + 2, m - j0)
        lo_k = 0 if j0 == 0 else 2
        if j0 > 0:
            R0[0], R1[0], R2[0] = R0[K], R1[K], R2[K]
            R0[1], R1[1], R2[1] = R0[K + 1], R1[K + 1], R2[K + 1]
        # the cells read, as views from their first: indices from 0 (see above)
        nr = ncell - lo_k
        a0, a1, a2 = s0[j0 + lo_k :], s1[j0 + lo_k :], s2[j0 + lo_k :]
        T0, T1, T2 = R0[lo_k:], R1[lo_k:], R2[lo_k:]
        P0, P1, P2 = Q0[lo_k:], Q1[lo_k:], Q2[lo_k:]
        if pending and fused_obs:
            for k in range(nr):
                x0 = a0[k] * f0
                x1 = a1[k] * f1
                x2 = a2[k] * f2
                r = 1.0 / (((0.0 + x0) + x1) + x2)
                x0 *= r
                x1 *= r
                x2 *= r
                T0[k] = x0
                T1[k] = x1
                T2[k] = x2
                P0[k] += (x0 - mu0) * (x0 - mu0)
                P1[k] += (x1 - mu1) * (x1 - mu1)
                P2[k] += (x2 - mu2) * (x2 - mu2)
        elif pending:
            for k in range(nr):
                x0 = a0[k] * f0
                x1 = a1[k] * f1
                x2 = a2[k] * f2
                r = 1.0 / (((0.0 + x0) + x1) + x2)
                T0[k] = x0 * r
                T1[k] = x1 * r
                T2[k] = x2 * r
        else:
            for k in range(nr):
                T0[k] = a0[k]
                T1[k] = a1[k]
                T2[k] = a2[k]
        if fused_obs and not pending:
            for k in range(nr):
                dev = T0[k] - mu0
                P0[k] += dev * dev
                dev = T1[k] - mu1
                P1[k] += dev * dev
                dev = T2[k] - mu2
                P2[k] += dev * dev
        elif observe and not fused_obs:
            _observe_block(R, j0, lo_k, ncell, wk, SQc, q, lo, srow, b, col, False)
        ne = min(n + 1, ni - j0)
        for k in range(ne):
            r0, r1, r2 = R0[k], R1[k], R2[k]
            u0, u1, u2 = R0[k + 1], R1[k + 1], R2[k + 1]
            v0 = (0.0 + n01 * u1) + n02 * u2
            v1 = 0.0 + n12 * u2
            dn0 = v0 * r0
            dn1 = v1 * r1
            dn2 = 0.0 * r2
            H0[k] = d * (r0 - u0) + dn0
            H1[k] = d * (r1 - u1) + dn1
            H2[k] = d * (r2 - u2) + dn2
            F[k] = ((0.0 + dn0) + dn1) + dn2
        for k in range(ne, n + 1):
            H0[k] = 0.0
            H1[k] = 0.0
            H2[k] = 0.0
        for k in range(n):
            x0 = e0 * ((R0[k + 1] - H0[k + 1]) + H0[k])
            x1 = e1 * ((R1[k + 1] - H1[k + 1]) + H1[k])
            x2 = e2 * ((R2[k + 1] - H2[k + 1]) + H2[k])
            s = ((0.0 + x0) + x1) + x2
            ratio = F[k] / s if s > 0.0 else 0.0
            W0[k] = H0[k] - ratio * x0
            W1[k] = H1[k] - ratio * x1
            W2[k] = H2[k] - ratio * x2
        y0 = (R0[0] - W0[0]) + c0
        y1 = (R1[0] - W1[0]) + c1
        y2 = (R2[0] - W2[0]) + c2
        d0[j0], d1[j0], d2[j0] = y0, y1, y2
        RSc[0, 0] += y0
        RSc[1, 0] += y1
        RSc[2, 0] += y2
        o0, o1, o2 = d0[j0:], d1[j0:], d2[j0:]
        for k in range(1, n):
            y0 = (R0[k] - W0[k]) + W0[k - 1]
            y1 = (R1[k] - W1[k]) + W1[k - 1]
            y2 = (R2[k] - W2[k]) + W2[k - 1]
            o0[k] = y0
            o1[k] = y1
            o2[k] = y2
            RSc[0, k] += y0
            RSc[1, k] += y1
            RSc[2, k] += y2
        c0, c1, c2 = W0[n - 1], W1[n - 1], W2[n - 1]
    last = m - 1 - (ni - 1) // K * K
    for a, c in ((0, c0), (1, c1), (2, c2)):
        s = R[a, last] + c
        dst[a, m - 1] = s
        for k in range(K):
            s += RSc[a, k]
        wk[_RSUM, a] += s


@numba.njit(cache=True, error_model="numpy", inline="always")
def _read_column(src, R, wk, pending, N):  # pragma: no cover
    """The whole column of a small scene into ``R``, with the pending rebalance applied
    (:func:`_load` in one block, its loops over cells with the components inside); ``N``
    the number of components (a constant where the caller knows it, see :func:`_sweep_cells`)."""
    m = src.shape[1]
    if pending:
        for j in range(m):
            s = 0.0
            for a in range(N):
                x = src[a, j] * wk[_F, a]
                R[a, j] = x
                s += x
            r = 1.0 / s
            for a in range(N):
                R[a, j] *= r
    else:
        for j in range(m):
            for a in range(N):
                R[a, j] = src[a, j]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sweep_cells(
    N,
    src,
    dst,
    wk,
    R,
    G1,
    W,
    SQc,
    nu,
    d,
    pending,
    observe,
    q,
    layers_out,
    srow,
    b,
    col,
    check,
    stay_best,
    fill_best,
):  # pragma: no cover
    """:func:`_sweep` for small scenes: the whole column is one block, and the loops run
    over cells with the components inside (same arithmetic, same order). ``N`` is the
    number of components, passed so that a caller can make it a constant.

    One loop nest on purpose: numba inlines it into its caller for small scenes, where a
    call between its stages would cost more than the stage (a paper-size transition takes
    about 90 ns).
    """
    m = src.shape[1]
    aoff = col * N
    _read_column(src, R, wk, pending, N)
    if observe:
        _observe(R, 0, 0, m, wk, SQc, q, layers_out, srow, b, col, True)
    for j in range(m - 1):
        Fj = 0.0
        for a in range(N):
            v = 0.0
            for c in range(a + 1, N):
                v += nu[a, c] * R[c, j + 1]
            dn = v * R[a, j]
            G1[a, j] = d * (R[a, j] - R[a, j + 1]) + dn
            Fj += dn
            if check:
                stay = 1.0 - d - v
                if j > 0:
                    stay -= d
                _note_stay(stay_best, stay, j, aoff + a, m)
        W[N, j] = Fj
    for a in range(N):
        G1[a, m - 1] = 0.0
    for j in range(m - 1):
        sup = 0.0
        for a in range(N):
            x = wk[_E, a] * ((R[a, j + 1] - G1[a, j + 1]) + G1[a, j])
            W[a, j] = x
            sup += x
        if check:
            _note_fill(fill_best, sup - W[N, j], sup, W, N, j, col * m + j + 1)
        ratio = W[N, j] / sup if sup > 0.0 else 0.0
        for a in range(N):
            W[a, j] = G1[a, j] - ratio * W[a, j]
    for a in range(N):
        rs = 0.0
        carry = 0.0
        for j in range(m - 1):
            y = (R[a, j] - W[a, j]) + carry
            dst[a, j] = y
            rs += y
            carry = W[a, j]
        y = R[a, m - 1] + carry
        dst[a, m - 1] = y
        wk[_RSUM, a] += rs + y
    if check:
        for a in range(N):
            _note_stay(stay_best, 1.0 - d, m - 1, aoff + a, m)


@_borrow
def _sweep_pairwise(
    src,
    dst,
    wk,
    R,
    G,
    W,
    U,
    SQc,
    nu,
    d,
    pending,
    observe,
    q,
    layers_out,
    srow,
    b,
    col,
    check,
    stay_best,
):  # pragma: no cover
    """One step of the pairwise rule (eq. (4) of :mod:`markovmix.engine.kernel`), whole column:

    ``G[c, j] = d (R[c, j] - R[c, j+1]) + v R[c, j] - u R[c, j+1]`` with
    ``v = sum_{b>c} nu[c, b] R[b, j+1]`` and ``u = sum_{a<c} nu[a, c] R[a, j]``; one stage,
    so no fill. When checking, ``W`` and ``U`` keep ``v`` and ``u`` for the stay
    probability ``1 - (d + v[c, j]) - (d + u[c, j-1])``, subtracted in the numpy check's
    order so that ties name the same component. The pending rebalance is applied as the cells
    are read, as in :func:`_sweep_cells`."""
    N, m = src.shape
    aoff = col * N
    _read_column(src, R, wk, pending, N)
    if observe:
        _observe(R, 0, 0, m, wk, SQc, q, layers_out, srow, b, col, True)
    for j in range(m - 1):
        for c in range(N):
            v = 0.0
            for e in range(c + 1, N):
                v += nu[c, e] * R[e, j + 1]
            u = 0.0
            for a in range(c):
                u += nu[a, c] * R[a, j]
            G[c, j] = d * (R[c, j] - R[c, j + 1]) + v * R[c, j] - u * R[c, j + 1]
            if check:
                W[c, j] = v
                U[c, j] = u
    if check:
        for c in range(N):
            for j in range(m):
                stay = 1.0
                if j < m - 1:
                    stay -= d + W[c, j]
                if j > 0:
                    stay -= d + U[c, j - 1]
                _note_stay(stay_best, stay, j, aoff + c, m)
    for c in range(N):
        rs = 0.0
        carry = 0.0
        for j in range(m - 1):
            y = (R[c, j] - G[c, j]) + carry
            dst[c, j] = y
            rs += y
            carry = G[c, j]
        y = R[c, m - 1] + carry
        dst[c, m - 1] = y
        wk[_RSUM, c] += rs + y


@_borrow
def _finish(
    src, dst, wk, R, cs, SQc, pending, observe, q, layers_out, srow, b, col
):  # pragma: no cover
    """Apply the pending rebalance to one grid column: ``dst`` gets the rebalanced ``src``
    (may be ``src``), observed on the way.

    Once a run, so cell by cell, with the arithmetic of :func:`_load` and the observation
    inlined: a small scene's run then compiles neither :func:`_load` nor
    :func:`_observe_block`, which only the blocked sweeps call (the cold compile)."""
    N, m = src.shape
    for j in range(m):
        if pending:
            s = 0.0
            for a in range(N):
                s += src[a, j] * wk[_F, a]
            r = 1.0 / s
            for a in range(N):
                dst[a, j] = (src[a, j] * wk[_F, a]) * r
        else:
            for a in range(N):
                dst[a, j] = src[a, j]
    if observe:
        _observe(dst, 0, 0, m, wk, SQc, q, layers_out, srow, b, col, True)


# -- the grid's columns swept together --------------------------------------------------
#
# A grid of many short columns pays the blocked sweep's fixed cost once per column and
# step (a 64-cell column costs about 2.5 times a long chain per cell). Here the columns
# are swept together, level by level, with the innermost loops over the columns: the
# flux at interface j needs only cells j, j+1 of the same column and the fill of
# interface j the stage-1 flux at j+1, so three levels of rebalanced cells and two of
# stage-1 flux are all a step holds. The arithmetic of every cell is that of
# _sweep_cells, in the same order; only the sums over cells (the totals of the
# rebalance, sigma) are added in another order.

#: Grids of at least this many columns take the sweep of all columns together: its
#: innermost loops run over the columns, and below this they are too short to vectorize.
COLUMNS = 8

# rows of the work array of the sweep of all columns together (each N x w; the 1-d ones
# use component row 0)
_C_R = 0  # three levels of rebalanced cells: level j in row j % 3
_C_G1 = 3  # two levels of stage-1 flux: interface j in row _C_G1 + j % 2
_C_G = 5  # the final flux at the interface above the level being finished
_C_W = 6  # the displaceable stage-1 content of the cell below the interface
_C_RS = 7  # running totals of the new cells, per component and column
_C_SQ = 8  # sigma's sums of squared deviations, per component and column
_C_ACC = 9  # the running sums of the layer being averaged
_C_V = 10  # v[a] at one interface (1-d)
_C_F = 11  # the void F at interface j in row _C_F + j % 2 (1-d)
_C_CS = 13  # the per-cell sums (1-d)
# eight levels of the input and of the output, staged: a column's eight levels are one
# cache line, and for a column of 64 cells the columns' rows lie 1536 bytes apart, so
# that reading one level of every column straight from the state would keep 192 lines
# in a few of the cache's sets
_C_IN = 14
_C_OUT = 22
_STAGE = 8
_C_ROWS = 30


@_inline
def _level_in(X, L, Cw, wk, pending, observe, q, lo, srow, b):  # pragma: no cover
    """Level ``L`` of every column of ``X`` into row ``L % 3`` of ``Cw``, with the pending
    rebalance applied as in :func:`_load` (``x_a = X[a] f_a``, then ``x / sum_a x``), and
    observed as in :func:`_observe`."""
    w, N, m = X.shape
    Rl = Cw[_C_R + L % 3]
    if pending:
        cs = Cw[_C_CS, 0]
        for col in range(w):
            cs[col] = 0.0
        for a in range(N):
            f = wk[_F, a]
            Ra = Rl[a]
            for col in range(w):
                x = X[col, a, L] * f
                Ra[col] = x
                cs[col] += x
        for col in range(w):
            cs[col] = 1.0 / cs[col]
        for a in range(N):
            Ra = Rl[a]
            for col in range(w):
                Ra[col] *= cs[col]
    else:
        for a in range(N):
            Ra = Rl[a]
            for col in range(w):
                Ra[col] = X[col, a, L]
    if not observe:
        return
    if q == 1:
        for a in range(N):
            mu = wk[_MU, a]
            Ra = Rl[a]
            SQa = Cw[_C_SQ, a]
            for col in range(w):
                dev = Ra[col] - mu
                SQa[col] += dev * dev
        if srow >= 0:
            for a in range(N):
                for col in range(w):
                    lo[b, srow, col * N + a, L] = Rl[a, col]
        return
    for a in range(N):
        Ra = Rl[a]
        ACCa = Cw[_C_ACC, a]
        for col in range(w):
            ACCa[col] += Ra[col]
    if (L + 1) % q == 0:
        for a in range(N):
            mu = wk[_MU, a]
            ACCa = Cw[_C_ACC, a]
            SQa = Cw[_C_SQ, a]
            for col in range(w):
                avg = ACCa[col] / q
                dev = avg - mu
                SQa[col] += dev * dev
                ACCa[col] = 0.0
                if srow >= 0:
                    lo[b, srow, col * N + a, L // q] = avg


@_inline
def _stage1_level(Cw, L, nu, d, m, check, stay_best):  # pragma: no cover
    """The stage-1 flux ``G1[a] = d (R[a, L] - R[a, L+1]) + v[a] R[a, L]`` at interface
    ``L`` of every column, ``v[a] = sum_{c>a} nu[a, c] R[c, L+1]``, and the void
    ``F = sum_a v[a] R[a, L]``, as in :func:`_sweep_cells`."""
    N, w = Cw.shape[1], Cw.shape[2]
    Ru = Cw[_C_R + L % 3]
    Rd = Cw[_C_R + (L + 1) % 3]
    G1 = Cw[_C_G1 + L % 2]
    Fl = Cw[_C_F + L % 2, 0]
    V = Cw[_C_V, 0]
    for col in range(w):
        Fl[col] = 0.0
    for a in range(N):
        for col in range(w):
            V[col] = 0.0
        for c in range(a + 1, N):
            nac = nu[a, c]
            Rc = Rd[c]
            for col in range(w):
                V[col] += nac * Rc[col]
        Rua = Ru[a]
        Rda = Rd[a]
        G1a = G1[a]
        for col in range(w):
            dn = V[col] * Rua[col]
            G1a[col] = d * (Rua[col] - Rda[col]) + dn
            Fl[col] += dn
        if check:
            for col in range(w):
                stay = 1.0 - d - V[col]
                if L > 0:
                    stay -= d
                _note_stay(stay_best, stay, L, col * N + a, m)


@_borrow
def _sweep_columns(
    X, Z, wk, Cw, nu, d, pending, observe, q, lo, srow, b, check, stay_best, fill_best
):  # pragma: no cover
    """One column step of every column of the grid ``X`` (w, N, m) into ``Z``, the columns
    swept together (see above); ``wk[_RSUM]`` gets the component totals of ``Z``.

    For each interface ``j``: level ``j + 2`` is read and the stage-1 flux at ``j + 1``
    made; then the fill of interface ``j``, ``G[a] = G1[a, j] - (F[j] / sum_b S1[b]) S1[a]``
    over the displaceable stage-1 content ``S1 = E ((R[:, j+1] - G1(j+1)) + G1(j))``, and
    the new cell ``Z[:, :, j] = (R[:, j] - G(j)) + G(j-1)``.

    Long by the fill and the write-back written out over the columns; the reading and the
    stage-1 flux are the inlined helpers above.
    """
    w, N, m = X.shape
    Gp = Cw[_C_G]
    Wc = Cw[_C_W]
    RS = Cw[_C_RS]
    cs = Cw[_C_CS, 0]
    for a in range(N):
        for col in range(w):
            Gp[a, col] = 0.0
            RS[a, col] = 0.0
            if observe:
                Cw[_C_SQ, a, col] = 0.0
                Cw[_C_ACC, a, col] = 0.0
    _level_in(X, 0, Cw, wk, pending, observe, q, lo, srow, b)
    if m > 1:
        _level_in(X, 1, Cw, wk, pending, observe, q, lo, srow, b)
        _stage1_level(Cw, 0, nu, d, m, check, stay_best)
    for j in range(m - 1):
        G1n = Cw[_C_G1 + (j + 1) % 2]
        if j + 2 < m:
            _level_in(X, j + 2, Cw, wk, pending, observe, q, lo, srow, b)
            _stage1_level(Cw, j + 1, nu, d, m, check, stay_best)
        else:
            for a in range(N):
                for col in range(w):
                    G1n[a, col] = 0.0  # no interface below the bottom cell
        R0 = Cw[_C_R + j % 3]
        R1 = Cw[_C_R + (j + 1) % 3]
        G1j = Cw[_C_G1 + j % 2]
        Fj = Cw[_C_F + j % 2, 0]
        for col in range(w):
            cs[col] = 0.0
        for a in range(N):
            la = wk[_E, a]
            R1a = R1[a]
            G1na = G1n[a]
            G1ja = G1j[a]
            Wa = Wc[a]
            for col in range(w):
                x = la * ((R1a[col] - G1na[col]) + G1ja[col])
                Wa[col] = x
                cs[col] += x
        if check:
            for col in range(w):
                _note_fill(fill_best, cs[col] - Fj[col], cs[col], Wc, N, col, col * m + j + 1)
        for col in range(w):
            s = cs[col]
            Fj[col] = Fj[col] / s if s > 0.0 else 0.0
        for a in range(N):
            R0a = R0[a]
            G1ja = G1j[a]
            Wa = Wc[a]
            Gpa = Gp[a]
            RSa = RS[a]
            for col in range(w):
                g = G1ja[col] - Fj[col] * Wa[col]
                y = (R0a[col] - g) + Gpa[col]
                Z[col, a, j] = y
                RSa[col] += y
                Gpa[col] = g
    Rb = Cw[_C_R + (m - 1) % 3]
    for a in range(N):
        s = wk[_RSUM, a]
        for col in range(w):
            y = Rb[a, col] + Gp[a, col]
            Z[col, a, m - 1] = y
            s += RS[a, col] + y
        wk[_RSUM, a] = s
        if observe:
            sq = wk[_SQ, a]
            for col in range(w):
                sq += Cw[_C_SQ, a, col]
            wk[_SQ, a] = sq
    if check:
        # the bottom cells' stay probability, 1 - d (nothing sinks out of them)
        for a in range(N):
            for col in range(w):
                _note_stay(stay_best, 1.0 - d, m - 1, col * N + a, m)


@_borrow
def _sweep_columns3(X, Z, wk, Cw, nu, d, pending, observe):  # pragma: no cover
    """:func:`_sweep_columns` for three components, unchecked, observing sigma of the
    cells (or nothing): the same arithmetic in the same order (so the same bits), with
    the loops of each level fused into three over the columns (read and observe, stage-1
    flux, fill and write), the components written out.

    Long by the three components written out in each of the three loops.
    """
    w, N, m = X.shape
    Gp, RS, SQ = Cw[_C_G], Cw[_C_RS], Cw[_C_SQ]
    f0, f1, f2 = wk[_F, 0], wk[_F, 1], wk[_F, 2]
    mu0, mu1, mu2 = wk[_MU, 0], wk[_MU, 1], wk[_MU, 2]
    e0, e1, e2 = wk[_E, 0], wk[_E, 1], wk[_E, 2]
    n01, n02, n12 = nu[0, 1], nu[0, 2], nu[1, 2]
    for a in range(3):
        for col in range(w):
            Gp[a, col] = 0.0
            RS[a, col] = 0.0
            SQ[a, col] = 0.0
    for j in range(-2, m - 1):
        L = j + 2  # the level read, and the interface below it whose stage-1 flux is made
        if L < m:
            if L % _STAGE == 0:  # the next eight levels of every column, a line at a time
                top = min(_STAGE, m - L)
                for col in range(w):
                    for a in range(3):
                        xa = X[col, a, L:]  # a view: indices from 0 (see _load)
                        for i in range(top):
                            Cw[_C_IN + i, a, col] = xa[i]
            T = Cw[_C_IN + L % _STAGE]
            Rl = Cw[_C_R + L % 3]
            for col in range(w):
                x0 = T[0, col]
                x1 = T[1, col]
                x2 = T[2, col]
                if pending:
                    x0 *= f0
                    x1 *= f1
                    x2 *= f2
                    r = 1.0 / (((0.0 + x0) + x1) + x2)
                    x0 *= r
                    x1 *= r
                    x2 *= r
                Rl[0, col] = x0
                Rl[1, col] = x1
                Rl[2, col] = x2
                if observe:
                    SQ[0, col] += (x0 - mu0) * (x0 - mu0)
                    SQ[1, col] += (x1 - mu1) * (x1 - mu1)
                    SQ[2, col] += (x2 - mu2) * (x2 - mu2)
        face = L - 1  # the interface whose stage-1 flux is made
        if face >= 0:
            Ru = Cw[_C_R + face % 3]
            H = Cw[_C_G1 + face % 2]
            Fl = Cw[_C_F + face % 2, 0]
            if L < m:
                Rd = Cw[_C_R + L % 3]
                for col in range(w):
                    r0, r1, r2 = Ru[0, col], Ru[1, col], Ru[2, col]
                    u0, u1, u2 = Rd[0, col], Rd[1, col], Rd[2, col]
                    v0 = (0.0 + n01 * u1) + n02 * u2
                    v1 = 0.0 + n12 * u2
                    dn0 = v0 * r0
                    dn1 = v1 * r1
                    dn2 = 0.0 * r2
                    H[0, col] = d * (r0 - u0) + dn0
                    H[1, col] = d * (r1 - u1) + dn1
                    H[2, col] = d * (r2 - u2) + dn2
                    Fl[col] = ((0.0 + dn0) + dn1) + dn2
            else:
                for col in range(w):
                    H[0, col] = 0.0  # no interface below the bottom cell
                    H[1, col] = 0.0
                    H[2, col] = 0.0
        if j < 0:
            continue
        R0 = Cw[_C_R + j % 3]
        R1 = Cw[_C_R + (j + 1) % 3]
        Hj = Cw[_C_G1 + j % 2]
        Hn = Cw[_C_G1 + (j + 1) % 2]
        Fj = Cw[_C_F + j % 2, 0]
        Out = Cw[_C_OUT + j % _STAGE]
        for col in range(w):
            x0 = e0 * ((R1[0, col] - Hn[0, col]) + Hj[0, col])
            x1 = e1 * ((R1[1, col] - Hn[1, col]) + Hj[1, col])
            x2 = e2 * ((R1[2, col] - Hn[2, col]) + Hj[2, col])
            s = ((0.0 + x0) + x1) + x2
            ratio = Fj[col] / s if s > 0.0 else 0.0
            g0 = Hj[0, col] - ratio * x0
            g1 = Hj[1, col] - ratio * x1
            g2 = Hj[2, col] - ratio * x2
            y0 = (R0[0, col] - g0) + Gp[0, col]
            y1 = (R0[1, col] - g1) + Gp[1, col]
            y2 = (R0[2, col] - g2) + Gp[2, col]
            Out[0, col] = y0
            Out[1, col] = y1
            Out[2, col] = y2
            RS[0, col] += y0
            RS[1, col] += y1
            RS[2, col] += y2
            Gp[0, col] = g0
            Gp[1, col] = g1
            Gp[2, col] = g2
        if j % _STAGE == _STAGE - 1 or j == m - 2:  # eight levels out, a line at a time
            first = j - j % _STAGE
            for col in range(w):
                for a in range(3):
                    za = Z[col, a, first:]
                    for i in range(j - first + 1):
                        za[i] = Cw[_C_OUT + i, a, col]
    Rb = Cw[_C_R + (m - 1) % 3]
    for a in range(3):
        s = wk[_RSUM, a]
        for col in range(w):
            y = Rb[a, col] + Gp[a, col]
            Z[col, a, m - 1] = y
            s += RS[a, col] + y
        wk[_RSUM, a] = s
        if observe:
            sq = wk[_SQ, a]
            for col in range(w):
                sq += SQ[a, col]
            wk[_SQ, a] = sq


# -- the column step, chosen when the engine is compiled -----------------------------
#
# Each run needs one column sweep: the small-scene sweep with two or three components
# as constants (LLVM then unrolls the loops over components, which halves a paper-size
# transition), the small sweep for any number of components, the blocked sweep of large
# columns, or the pairwise rule. The loop over transitions is written once
# (_transitions); which sweep it calls is decided by the *type* of a marker argument, a
# zero-length array whose dtype names the sweep (VARIANTS). numba compiles and caches one
# specialisation of the loop per marker type and only the sweep that it calls, so a run
# compiles what it needs and nothing else.


# fmt: off
# (the argument lists stay on a few lines: they are the same list, seven times)
def column_step(
    marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo, srow, b,
    col, Cw, check, stay_best, fill_best,
):  # pragma: no cover
    """One column step of grid column ``col`` from ``X[col]`` into ``Z[col]`` or, for the
    sweep of all columns together (whose work array ``Cw`` is not empty), of every column;
    the sweep is chosen by the dtype of ``marker`` at compile time (:data:`VARIANTS`)."""
    raise NotImplementedError("compiled only")


@overload(
    column_step,
    inline="never",  # a function of its own: see _inline above
    jit_options={"cache": True, "error_model": "numpy", "_nrt": False},
)
def _column_step(
    marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo, srow, b,
    col, Cw, check, stay_best, fill_best,
):  # pragma: no cover
    """The implementation of :func:`column_step` for the marker's dtype.

    Long by its six implementations, each one call of a sweep with the column step's
    argument list; which one is compiled is decided here, at compile time.
    """
    kind = marker.dtype
    if kind == types.int8 or kind == types.int16:
        n = 2 if kind == types.int8 else 3

        def small_const(
            marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo,
            srow, b, col, Cw, check, stay_best, fill_best,
        ):
            _sweep_cells(
                n, X[col], Z[col], wk, R, G1, W, SQc, nu, d, pending, observe, q, lo, srow,
                b, col, check, stay_best, fill_best,
            )

        return small_const
    if kind == types.int32:

        def small(
            marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo,
            srow, b, col, Cw, check, stay_best, fill_best,
        ):
            _sweep_cells(
                X.shape[1], X[col], Z[col], wk, R, G1, W, SQc, nu, d, pending, observe, q,
                lo, srow, b, col, check, stay_best, fill_best,
            )

        return small
    if kind == types.int64:

        def blocked(
            marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo,
            srow, b, col, Cw, check, stay_best, fill_best,
        ):
            if X.shape[1] == 3 and not check:
                _sweep3(
                    X[col], Z[col], wk, R, G1, F, W, cs, RSc, SQc, nu, d, pending, observe,
                    q, lo, srow, b, col,
                )
            else:
                _sweep(
                    X[col], Z[col], wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending,
                    observe, q, lo, srow, b, col, check, stay_best, fill_best,
                )

        return blocked
    if kind == types.uint16:

        def columns(
            marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo,
            srow, b, col, Cw, check, stay_best, fill_best,
        ):
            if X.shape[1] == 3 and not check and (not observe or (q == 1 and srow < 0)):
                _sweep_columns3(X, Z, wk, Cw, nu, d, pending, observe)
            else:
                _sweep_columns(
                    X, Z, wk, Cw, nu, d, pending, observe, q, lo, srow, b, check, stay_best,
                    fill_best,
                )

        return columns

    def pairwise(
        marker, X, Z, wk, R, G1, V, F, W, cs, RSc, SQc, nu, d, pending, observe, q, lo, srow,
        b, col, Cw, check, stay_best, fill_best,
    ):
        # the pairwise sweep keeps v and u of the check in W and RSc (whole-column arrays)
        _sweep_pairwise(
            X[col], Z[col], wk, R, G1, W, RSc, SQc, nu, d, pending, observe, q, lo, srow,
            b, col, check, stay_best,
        )

    return pairwise
# fmt: on


#: The column sweeps, by the dtype of their marker (see :func:`column_step`).
VARIANTS = {
    "cells2": np.int8,  # small columns, 2 components as a constant
    "cells3": np.int16,  # small columns, 3 components as a constant
    "cells": np.int32,  # small columns, any number of components
    "blocked": np.int64,  # large columns, blocks of BLOCK interfaces
    "pairwise": np.uint8,  # the pairwise rule, whole columns
    "columns": np.uint16,  # grids of at least COLUMNS columns, swept together
}


def variant(rule: str, n: int, m: int, w: int = 1) -> str:
    """The column sweep of a run of the ``rule`` with ``n`` components and ``w`` columns
    of ``m`` cells."""
    if rule == "pairwise":
        return "pairwise"
    if w >= COLUMNS:
        return "columns"
    if m > SMALL:
        return "blocked"
    return {2: "cells2", 3: "cells3"}.get(n, "cells")


def block_of(name: str) -> int:
    """The ``block`` argument of :func:`run_serial` for the column sweep ``name``."""
    return {"blocked": BLOCK, "columns": -1}.get(name, 0)


def marker(name: str) -> np.ndarray:
    """The marker array that selects the column sweep ``name`` (:data:`VARIANTS`)."""
    return np.empty(0, dtype=VARIANTS[name])


# -- the grid's lateral exchange and transport ----------------------------------------


@_borrow
def _rebalanced_column(src, dst, wk, pending, cs):  # pragma: no cover
    """``dst`` = grid column ``src`` with the pending rebalance applied (the arithmetic of
    :func:`_load`, per cell), ``cs`` a work row of ``m``."""
    N, m = src.shape
    if not pending:
        for a in range(N):
            sa = src[a]
            da = dst[a]
            for j in range(m):
                da[j] = sa[j]
        return
    for j in range(m):
        cs[j] = 0.0
    for a in range(N):
        f = wk[_F, a]
        sa = src[a]
        da = dst[a]
        for j in range(m):
            x = sa[j] * f
            da[j] = x
            cs[j] += x
    for j in range(m):
        cs[j] = 1.0 / cs[j]
    for a in range(N):
        da = dst[a]
        for j in range(m):
            da[j] *= cs[j]


@_borrow
def _grid_pass(X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k):  # pragma: no cover
    """Lateral exchange and transport of one transition, from the column steps' output
    ``X`` (pending rebalance applied as it is read) into ``Z``; the operators of
    :func:`markovmix.engine.kernel.lateral_exchange` and :func:`~markovmix.engine.kernel.transport`
    in their order of operations.

    ``A`` is a ring of three rebalanced columns (previous, current, next) and two work rows,
    ``L`` a ring of two laterally exchanged ones, so every column is read once.
    ``wk[_RSUM]`` gets the component totals of ``Z``; with flow (``f >= 0``) ``wk[_T]``
    (the totals every rebalance restores) loses what the last column discharged and gains
    the feed, and ``outflow[b, k]`` gets the last column's exchanged content weighted by
    the levels' discharge; level ``j`` passes ``f prof[j]``.

    Long by the edge columns' cases written apart: with the branches out of the loops over
    levels, every loop vectorizes (totals go into per-level partial sums for that reason).
    """
    w, N, m = X.shape
    flow = f >= 0.0
    RSg = A[3]
    cs = A[4, 0]
    for a in range(N):
        for j in range(m):
            RSg[a, j] = 0.0
    _rebalanced_column(X[0], A[0], wk, pending, cs)
    for col in range(w):
        cur = A[col % 3]
        prv = A[(col + 2) % 3]
        nxt = A[(col + 1) % 3]
        if col + 1 < w:
            _rebalanced_column(X[col + 1], nxt, wk, pending, cs)
        Lc = L[col % 2]
        Lp = L[(col + 1) % 2]
        out = Z[col]
        for a in range(N):
            ca = cur[a]
            pa = prv[a]
            na = nxt[a]
            La = Lc[a]
            if col > 0 and col + 1 < w:
                for j in range(m):
                    x = ca[j]
                    y = x + dh * (pa[j] - x)
                    La[j] = y + dh * (na[j] - x)
            elif col > 0:
                for j in range(m):
                    x = ca[j]
                    La[j] = x + dh * (pa[j] - x)
            elif col + 1 < w:
                for j in range(m):
                    x = ca[j]
                    La[j] = x + dh * (na[j] - x)
            else:
                for j in range(m):
                    La[j] = ca[j]
            oa = out[a]
            RSa = RSg[a]
            if flow and col > 0:
                Lpa = Lp[a]
                for j in range(m):
                    y = La[j]
                    y = y + (f * prof[j]) * (Lpa[j] - y)
                    oa[j] = y
                    RSa[j] += y
            elif flow:
                fa = feed[a]
                for j in range(m):
                    y = La[j]
                    y = y + (f * prof[j]) * (fa - y)
                    oa[j] = y
                    RSa[j] += y
            else:
                for j in range(m):
                    y = La[j]
                    oa[j] = y
                    RSa[j] += y
    for a in range(N):
        s = 0.0
        for j in range(m):
            s += RSg[a, j]
        wk[_RSUM, a] = s
    if flow:
        last = L[(w - 1) % 2]
        P = 0.0
        for j in range(m):
            P += prof[j]
        for a in range(N):
            s = 0.0
            for j in range(m):
                s += prof[j] * last[a, j]
            outflow[b, k, a] = s / P
            wk[_T, a] += f * (P * feed[a] - s)
            wk[_MU, a] = wk[_T, a] / (m * w)


def grid_step(
    gridmark, X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k
):  # pragma: no cover
    """:func:`_grid_pass` where ``gridmark`` (a zero-length array) is float64; nothing
    where it is float32, so that a chain's run does not compile the grid's operators."""
    raise NotImplementedError("compiled only")


@overload(grid_step, jit_options={"cache": True, "error_model": "numpy", "_nrt": False})
def _grid_step(
    gridmark, X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k
):  # pragma: no cover
    if gridmark.dtype == types.float32:
        return lambda gridmark, X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k: None

    def impl(gridmark, X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k):
        _grid_pass(X, Z, wk, A, L, pending, dh, f, prof, feed, outflow, b, k)

    return impl


def grid_marker(grid: bool) -> np.ndarray:
    """The marker of :func:`grid_step`: whether the run has grid operators."""
    return np.empty(0, dtype=np.float64 if grid else np.float32)


# -- the run ----------------------------------------------------------------------------


@_jit
def _work(w, N, m, block, grid):  # pragma: no cover
    """A scene's work arrays, sized for one column of ``m`` cells: blocks of ``block``
    interfaces for the blocked sweep, the whole column (``block = 0``) for the small ones,
    and three levels of every column (``block < 0``) for the sweep of all columns together."""
    # (the sweep of all columns together, block < 0, uses only Cw, and R in the last pass)
    # a column shorter than a block takes one block of its own length: the loops over a
    # block's partial sums are the blocked sweep's fixed cost per column
    K = min(block, m - 1) if block > 0 else (min(m, BLOCK) if block < 0 else m)
    other = np.empty((w, N, m))
    wk = np.zeros((_ROWS, N))
    R = np.empty((N, K + 2))
    G1 = np.empty((N, K + 1))
    V = np.empty(K + 1)
    F = np.empty(K + 1)
    W = np.empty((N + 1, K))  # the small sweep keeps the voids F in its last row
    cs = np.empty(K + 2)
    RSc = np.empty((N, K))
    # per-column partial sums of sigma, for the blocked sweep only
    SQc = np.empty((N, K + 2 if block > 0 else 0))
    stay_best = np.empty(2)
    fill_best = np.empty(4)
    A = np.empty((5 if grid else 0, N, m))
    L = np.empty((2 if grid else 0, N, m))
    Cw = np.empty((_C_ROWS if block < 0 else 0, N, w))
    return other, wk, R, G1, V, F, W, cs, RSc, SQc, stay_best, fill_best, A, L, Cw


@_borrow
def _transitions(
    marker,
    gridmark,
    Sb,
    other,
    wk,
    R,
    G1,
    V,
    F,
    W,
    cs,
    RSc,
    SQc,
    stay_best,
    fill_best,
    A,
    L,
    Cw,
    nub,
    db,
    k0,
    k1,
    nsub,
    check,
    sigma_out,
    steps_at,
    layers_out,
    layers,
    viol,
    b,
    dh,
    f,
    prof,
    feed,
    outflow,
    means_out,
):  # pragma: no cover
    """The loop over transitions of :func:`run_serial`, on the work arrays it allocated.

    One transition: ``nsub`` column steps of every grid column (each followed, lazily, by
    the rebalance), then for a grid the lateral exchange and the transport
    (:func:`_grid_pass`). The state after ``k`` transitions is observed as the first
    column step of transition ``k+1`` reads it.

    Long by the argument lists it passes on; the loop is kept in one function so that it
    runs without reference counting.
    """
    w, N, m = Sb.shape
    q = m // layers
    cells = layers * w  # the observation's cells over the whole grid
    want_sigma = sigma_out.shape[1] > 0
    want = want_sigma or steps_at.shape[0] > 0
    grid = A.shape[0] > 0
    nfeed = feed.shape[0]
    p = 0
    while p < steps_at.shape[0] and steps_at[p] < k0 + (1 if k0 > 0 else 0):
        p += 1
    X, Z = Sb, other
    # False, as a value known only at run time: a literal False would have numba type the
    # calls that take it twice (as Literal[bool] and as bool), compiling _finish twice
    pending = k0 < 0
    for k in range(k0, k1):
        for s in range(nsub):
            # the state after k transitions is read by the first sweep of transition k+1;
            # at k0 > 0 the previous chunk has observed it already
            observe = want and s == 0 and (k == 0 or k > k0)
            srow = -1
            if observe:
                _begin(wk, SQc, N)
                if p < steps_at.shape[0] and steps_at[p] == k:
                    srow = p
            if check:
                stay_best[0] = np.inf
                stay_best[1] = 0.0
                fill_best[0] = np.inf
            for a in range(N):
                wk[_RSUM, a] = 0.0
            # one call per column, or one for all of them (the columns' sweep)
            for col in range(1 if Cw.shape[0] > 0 else w):
                column_step(
                    marker,
                    X,
                    Z,
                    wk,
                    R,
                    G1,
                    V,
                    F,
                    W,
                    cs,
                    RSc,
                    SQc,
                    nub,
                    db,
                    pending,
                    observe,
                    q,
                    layers_out,
                    srow,
                    b,
                    col,
                    Cw,
                    check,
                    stay_best,
                    fill_best,
                )
            if observe:
                if want_sigma:
                    _sigma_sums(wk, SQc, N)
                    for a in range(N):
                        sigma_out[b, k, a] = math.sqrt(wk[_SQ, a] / cells)
                    if means_out.shape[1] > 0:  # with flow the mean content changes
                        for a in range(N):
                            means_out[b, k, a] = wk[_MU, a]
                if srow >= 0:
                    p += 1
            if check and (stay_best[0] < -NEG_TOL or fill_best[0] < -NEG_TOL):
                _record(viol, b, k * nsub + s, N, m, stay_best, fill_best)
                return
            _pending_factors(wk, N)
            pending = True
            X, Z = Z, X
        if grid:
            fk = feed[min(k, nfeed - 1)]
            grid_step(gridmark, X, Z, wk, A, L, pending, dh, f, prof, fk, outflow, b, k)
            _pending_factors(wk, N)
            X, Z = Z, X
    observe = want and (k1 == 0 or k1 > k0)
    srow = -1
    if observe:
        _begin(wk, SQc, N)
        if p < steps_at.shape[0] and steps_at[p] == k1:
            srow = p
    for col in range(w):
        _finish(X[col], Sb[col], wk, R, cs, SQc, pending, observe, q, layers_out, srow, b, col)
    if observe and want_sigma:
        _sigma_sums(wk, SQc, N)
        for a in range(N):
            sigma_out[b, k1, a] = math.sqrt(wk[_SQ, a] / cells)
        if means_out.shape[1] > 0:
            for a in range(N):
                means_out[b, k1, a] = wk[_MU, a]


@_borrow
def _pending_factors(wk, N):  # pragma: no cover
    """The rebalance's component factors ``T_a / sum(state_a)``, applied at the next read."""
    for a in range(N):
        r = wk[_RSUM, a]
        wk[_F, a] = wk[_T, a] / (r if r > 5e-324 else 5e-324)


@_borrow
def _record(viol, b, sweep, N, m, stay_best, fill_best):  # pragma: no cover
    """The first violation of scene ``b``: a stay probability before a fill shortage."""
    viol[b, _V_SWEEP] = sweep
    if stay_best[0] < -NEG_TOL:
        flat = int(stay_best[1])  # (column, component, cell), C order
        viol[b, _V_KIND] = KIND_DIAGONAL
        viol[b, _V_COL] = flat // (N * m)
        viol[b, _V_CELL] = flat % m
        viol[b, _V_COMP] = (flat // m) % N
        viol[b, _V_VALUE] = stay_best[0]
        viol[b, _V_RAW] = stay_best[0]
    else:
        cell = int(fill_best[1])  # column m + cell
        viol[b, _V_KIND] = KIND_FILL
        viol[b, _V_COL] = cell // m
        viol[b, _V_CELL] = cell % m
        viol[b, _V_COMP] = fill_best[2]
        viol[b, _V_VALUE] = fill_best[3]
        viol[b, _V_RAW] = fill_best[0]


@_jit
def run_serial(
    marker,
    gridmark,
    S,
    nu,
    d,
    E,
    totals,
    k0,
    k1,
    nsub,
    check,
    sigma_out,
    steps_at,
    layers_out,
    layers,
    viol,
    dh,
    f,
    prof,
    feed,
    outflow,
    means_out,
    block,
):  # pragma: no cover
    """Scenes one after the other (small batches, and one large scene); ``block`` is the
    blocked sweep's :data:`BLOCK` (0 for the other sweeps)."""
    for b in range(S.shape[0]):
        w, N, m = S.shape[1], S.shape[2], S.shape[3]
        other, wk, R, G1, V, F, W, cs, RSc, SQc, stay_best, fill_best, A, L, Cw = _work(
            w, N, m, block, w > 1 or f[b] >= 0.0
        )
        for a in range(N):
            wk[_T, a] = totals[b, a]
            wk[_MU, a] = totals[b, a] / (m * w)
            wk[_E, a] = E[b, a]
        _transitions(
            marker, gridmark, S[b], other, wk, R, G1, V, F, W, cs, RSc, SQc, stay_best,
            fill_best, A, L, Cw, nu[b], d[b], k0, k1, nsub, check[b], sigma_out, steps_at,
            layers_out, layers, viol, b, dh[b], f[b], prof[b], feed[b], outflow, means_out,
        )  # fmt: skip
        for a in range(N):
            totals[b, a] = wk[_T, a]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def run_parallel(
    marker,
    gridmark,
    S,
    nu,
    d,
    E,
    totals,
    k0,
    k1,
    nsub,
    check,
    sigma_out,
    steps_at,
    layers_out,
    layers,
    viol,
    dh,
    f,
    prof,
    feed,
    outflow,
    means_out,
    block,
):  # pragma: no cover
    """Scenes in parallel over the machine's threads (large batches); ``block`` as in
    :func:`run_serial`."""
    # b is unsigned here, so numba types the loop over transitions a second time for it
    # (PARALLEL_SECONDS): as int64, typed once with run_serial, the batch of 10^4 paper
    # scenes ran 10 to 20 % slower (A/B medians 0.67-0.70 s against 0.53-0.63 s)
    for b in numba.prange(S.shape[0]):
        w, N, m = S.shape[1], S.shape[2], S.shape[3]
        other, wk, R, G1, V, F, W, cs, RSc, SQc, stay_best, fill_best, A, L, Cw = _work(
            w, N, m, block, w > 1 or f[b] >= 0.0
        )
        for a in range(N):
            wk[_T, a] = totals[b, a]
            wk[_MU, a] = totals[b, a] / (m * w)
            wk[_E, a] = E[b, a]
        _transitions(
            marker, gridmark, S[b], other, wk, R, G1, V, F, W, cs, RSc, SQc, stay_best,
            fill_best, A, L, Cw, nu[b], d[b], k0, k1, nsub, check[b], sigma_out, steps_at,
            layers_out, layers, viol, b, dh[b], f[b], prof[b], feed[b], outflow, means_out,
        )  # fmt: skip
        for a in range(N):
            totals[b, a] = wk[_T, a]


# -- the optima of many sigma curves -------------------------------------------------
#
# A sweep reduces each member's sigma curve to the step and value of the best measure,
# for the mixture and every component. These are the formulas of
# markovmix.measures.observables (measure_components, measure_mixture and the noise floor of
# optimum_details) in the same order of operations, so the numbers are the same bits:
# numpy's sums over fewer than 8 terms are sequential, which is why the callers keep
# this for N < 8 (tests/test_sweeps.py holds the two equal).

#: The measures as :func:`measure_optima` takes them (``markovmix.measures.observables.MEASURES``).
MEASURE_CODES = {"sigma": 0, "rsd": 1, "intensity": 2, "lacey": 3}


@_borrow
def _scene_optima(
    sig, means, b, code, particles, higher_is_better, noise, vals, optimum_out, best_out
):  # pragma: no cover
    """:func:`measure_optima` of scene ``b``, with the work array ``vals`` (N + 1, K).

    Long by the four measures' formulas, written out in the order of operations of
    :mod:`markovmix.measures.observables` so that the numbers are the same bits.
    """
    K, N = sig.shape[1], sig.shape[2]
    scaled = particles > 0
    scale = 1.0 - 1.0 / particles if scaled else 1.0
    s0_total = 0.0
    present = 0
    for a in range(N):
        p = means[b, a]
        s0_total += p * (1.0 - p)
        if p > 0:
            present += 1
    for k in range(K):
        tot = 0.0
        for a in range(N):
            s = sig[b, k, a]
            p = means[b, a]
            if code == 0:
                vals[1 + a, k] = s
                tot += s * s
            elif code == 1:
                r = s / p if p > 0 else 0.0
                vals[1 + a, k] = r
                if p > 0:
                    tot += r * r
            else:
                sq = s * s
                tot += sq
                s0 = p * (1.0 - p)
                i = sq / s0 if s0 > 0 else 0.0
                if code == 2:
                    vals[1 + a, k] = i
                elif scaled:
                    vals[1 + a, k] = (1.0 - i) / scale
                else:
                    vals[1 + a, k] = 1.0 - i
        if code == 0:
            vals[0, k] = math.sqrt(tot / N)
        elif code == 1:
            vals[0, k] = math.sqrt(tot / present) if present > 0 else 0.0
        else:
            i = tot / s0_total if s0_total > 0 else 0.0
            if code == 2:
                vals[0, k] = i
            elif scaled:
                vals[0, k] = (1.0 - i) / scale
            else:
                vals[0, k] = 1.0 - i
    for i in range(N + 1):
        row = vals[i]
        lo = np.inf
        hi = -np.inf
        for k in range(K):
            x = -row[k] if higher_is_better else row[k]
            if x < lo:
                lo = x
            if x > hi:
                hi = x
        limit = lo + noise * (hi - lo)
        for k in range(K):
            x = -row[k] if higher_is_better else row[k]
            if x <= limit:
                optimum_out[b, i] = k
                best_out[b, i] = row[k]
                break


@numba.njit(cache=True, parallel=True, error_model="numpy")
def measure_optima(
    sig, means, code, particles, higher_is_better, noise, optimum_out, best_out
):  # pragma: no cover
    """The global optimum of every curve of a batch of sigma histories.

    For scene ``b`` with measure curves ``c_0`` (the mixture) and ``c_{1+a}`` (component
    ``a``), badness ``x = c`` (``-c`` when higher is better), ``lo = min_k x[k]`` and
    ``e = noise (max_k x[k] - lo)``: ``optimum_out[b, i]`` is the first ``k`` with
    ``x[k] <= lo + e`` and ``best_out[b, i] = c_i[k]`` there.

    Parameters
    ----------
    sig : (B, K, N) per-component sigma, row ``k`` after ``k`` transitions
    means : (B, N) mean content of each component
    code : :data:`MEASURE_CODES` of the measure
    particles : Lacey's particles per cell (> 1), or 0 for none
    optimum_out : (B, N + 1) int64; best_out : (B, N + 1) float64
    """
    B, K, N = sig.shape
    for b in numba.prange(B):
        vals = np.empty((N + 1, K))
        _scene_optima(
            sig, means, b, code, particles, higher_is_better, noise, vals, optimum_out, best_out
        )


def warm(name: str, parallel: bool = False) -> None:
    """Run a tiny scene through the column sweep ``name`` (and with ``parallel`` the
    parallel loop over scenes), so that numba compiles it, or loads it from the cache,
    with the argument types :func:`markovmix.engine.march.march` passes (a grid's, for
    the sweep of all columns together, which only grids take)."""
    n = {"cells2": 2, "cells3": 3}.get(name, 4)
    m = BLOCK + 9 if name == "blocked" else 5
    w = COLUMNS if name == "columns" else 1
    B = 2
    S = np.full((B, w, n, m), 1.0 / n)
    nu = np.zeros((B, n, n))
    nu[:, 0, n - 1] = 0.1
    d = np.full(B, 0.1)
    E = (nu.sum(axis=1) > 0).astype(np.float64)
    totals = np.ascontiguousarray(S.sum(axis=-1).sum(axis=1))
    args = (
        marker(name), grid_marker(w > 1), S, nu, d, E, totals, 0, 2, 1, np.zeros(B, np.bool_),
        np.empty((B, 3, n)), np.empty(0, np.int64), np.empty((B, 0, w * n, m)), m,
        np.full((B, VIOLATION_FIELDS), -1.0), np.zeros(B), np.full(B, -1.0), np.ones((B, m)),
        np.zeros((B, 1, n)), np.empty((B, 0, n)), np.empty((B, 0, n)), block_of(name),
    )  # fmt: skip
    (run_parallel if parallel else run_serial)(*args)
