"""Optional compiled kernel (numba): the transition of :mod:`markovmix.kernel` in one pass.

The numpy kernel (:func:`markovmix.kernel.step`) is the default and the oracle.
This module computes the same transition, eqs. (1)-(3) of :mod:`markovmix.kernel`,

    v[a, j]  = sum_{b > a} nu[a, b] S[b, j+1]
    G1[a, j] = d (S[a, j] - S[a, j+1]) + v[a, j] S[a, j]
    F[j]     = sum_a v[a, j] S[a, j]
    S1[a, j+1] = S[a, j+1] - G1[a, j+1] + G1[a, j]
    G[a, j]  = G1[a, j] - F[j] lift[a] S1[a, j+1] / sum_b lift[b] S1[b, j+1]
    S_new[a, j] = S[a, j] - G[a, j] + G[a, j-1]

in one compiled sweep over blocks of :data:`BLOCK` cells: the block's work arrays
stay in cache, so the state is read once and the new state written once, without
the full-size temporaries of the numpy version. It agrees with
the numpy kernel to rounding (~1e-16; tests/test_fastkernel.py).

Install with ``pip install "markovmix[numba]"``. Without numba, :data:`AVAILABLE`
is False and :func:`step` raises :class:`~markovmix.errors.MarkovmixError`.
The run-time validity check is not compiled: ``check=True`` delegates to the
numpy kernel.
"""

from __future__ import annotations

import numpy as np

from . import kernel as _np_kernel
from .errors import MarkovmixError
from .kernel import Violation

try:  # pragma: no cover - depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

#: True when numba is importable and the compiled kernel can be used.
AVAILABLE: bool = _numba is not None


#: Cells per block: the per-block work arrays (about 3 N K doubles) stay in L1/L2
#: cache and every inner loop runs over contiguous cells, so it vectorizes.
BLOCK = 256


def _step_impl(S, nu, d, lift, out):  # pragma: no cover - compiled
    B, N, m = S.shape
    K = BLOCK
    ni = m - 1  # interfaces
    G1 = np.empty((N, K + 1))  # stage-1 flux G1[a, j0 + k]
    V = np.empty(K + 1)  # v[a, j0 + k] of the current component
    F = np.empty(K + 1)  # F[j0 + k], then the fill ratio F / supply
    sup = np.empty(K)
    W = np.empty((N, K))  # lift[a] S1[a, j0 + k + 1], then the final flux G
    carry = np.empty(N)  # G[a, j0 - 1] from the previous block
    for b in range(B):
        Sb = S[b]
        ob = out[b]
        nub = nu[b]
        db = d[b]
        for a in range(N):
            carry[a] = 0.0
        for j0 in range(0, ni, K):
            n = min(K, ni - j0)  # interfaces finished in this block
            ne = min(n + 1, ni - j0)  # G1 also needed one interface further
            F[:ne] = 0.0
            for a in range(N):
                Sa = Sb[a, j0:j0 + ne + 1]
                V[:ne] = 0.0
                for c in range(a + 1, N):
                    nac = nub[a, c]
                    Sc = Sb[c, j0 + 1:j0 + ne + 1]
                    for k in range(ne):
                        V[k] += nac * Sc[k]
                G1a = G1[a]
                for k in range(ne):
                    dn = V[k] * Sa[k]
                    G1a[k] = db * (Sa[k] - Sa[k + 1]) + dn
                    F[k] += dn
                for k in range(ne, n + 1):
                    G1a[k] = 0.0  # no interface below the bottom cell
            sup[:n] = 0.0
            for a in range(N):
                la = lift[b, a]
                Sa1 = Sb[a, j0 + 1:j0 + n + 1]
                G1a = G1[a]
                Wa = W[a]
                for k in range(n):
                    wv = la * ((Sa1[k] - G1a[k + 1]) + G1a[k])
                    Wa[k] = wv
                    sup[k] += wv
            for k in range(n):
                s = sup[k]
                F[k] = F[k] / s if s > 0.0 else 0.0
            for a in range(N):
                G1a = G1[a]
                Wa = W[a]
                Sa = Sb[a, j0:j0 + n]
                oa = ob[a, j0:j0 + n]
                for k in range(n):
                    Wa[k] = G1a[k] - F[k] * Wa[k]
                oa[0] = (Sa[0] - Wa[0]) + carry[a]
                for k in range(1, n):
                    oa[k] = (Sa[k] - Wa[k]) + Wa[k - 1]
                carry[a] = Wa[n - 1]
        for a in range(N):
            ob[a, m - 1] = Sb[a, m - 1] + carry[a]


if AVAILABLE:  # pragma: no branch
    # error_model="numpy": no zero-division branch in the loops (the ratio is guarded)
    _compiled = _numba.njit(cache=False, fastmath=False, error_model="numpy")(_step_impl)
else:  # pragma: no cover
    _compiled = None


def _flat(x: np.ndarray, shape: tuple[int, ...], flat: tuple[int, ...]) -> np.ndarray:
    """``x`` broadcast to ``shape`` as a C-contiguous float64 array, reshaped to ``flat``
    (no copy when it already is one)."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape != shape:
        x = np.broadcast_to(x, shape)
    if not x.flags.c_contiguous:
        x = np.ascontiguousarray(x)
    return x.reshape(flat)


def step(S: np.ndarray, nu: np.ndarray, d: np.ndarray, lift: np.ndarray,
         check: bool = False, out: np.ndarray | None = None) -> tuple[np.ndarray, Violation | None]:
    """One transition, same arguments and result as :func:`markovmix.kernel.step`.

    Parameters
    ----------
    S : array (..., N, m); nu : array (..., N, N); d : array (..., 1, 1);
    lift : array (..., N, 1)
        Leading batch shapes must agree (no broadcasting of the state).
    check : bool
        Delegates the whole step to the numpy kernel, which checks validity.
    out : array like ``S``, optional
        Where to write the new state (must not be ``S``); a new array if None.

    Raises
    ------
    MarkovmixError
        numba is not installed.
    """
    if not AVAILABLE:
        raise MarkovmixError(
            "the compiled kernel needs numba; install it with pip install 'markovmix[numba]' "
            "or use markovmix.kernel.step"
        )
    if check or S.shape[-1] < 2:
        return _np_kernel.step(S, nu, d, lift, check)
    shape = S.shape
    N, m = shape[-2:]
    S3 = _flat(S, shape, (-1, N, m))
    B = S3.shape[0]
    nu3 = _flat(nu, shape[:-2] + (N, N), (B, N, N))
    d1 = _flat(d, shape[:-2] + (1, 1), (B,))
    lift2 = _flat(lift, shape[:-2] + (N, 1), (B, N))
    if out is None:
        res = np.empty((B, N, m))
    else:
        if out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise MarkovmixError(f"out must be a C-contiguous float64 array of shape {shape}")
        if np.may_share_memory(out, S):
            raise MarkovmixError("out must not share memory with S")
        res = out.reshape(B, N, m)
    _compiled(S3, nu3, d1, lift2, res)
    return res.reshape(shape), None
