"""Reference implementation: the paper's equations term by term, generalized to N.

This is the test oracle for :mod:`markovmix.engine.kernel`. It is deliberately slow
and literal: dense m x m matrices built entry by entry from eqs. (7)-(12) and
the sequential, cell-by-cell upward fill of eqs. (13)-(18) (Mizonov et al.,
Particuology 31, 2017). Do not optimise it.
"""

from __future__ import annotations

import numpy as np


def reference_matrices(S: np.ndarray, nu: np.ndarray, d: float) -> list[np.ndarray]:
    """Dense stage-1 matrices ``P_a``, eqs. (7)-(12) generalized to N components.

    Eq. (7) generalized: the downward probability of ``a`` from cell ``j`` is

        P_a[j+1, j] = d + (1 - sum_{c<=a} S[c, j+1])
                          * sum_{b>a} nu[a,b] S[b,j+1] / sum_{b>a} S[b,j+1]

    (eq. (9) is the case a = 1, eq. (11) the last component, with no
    segregation); a cell below with nothing coarser (0/0) gives no segregation.
    ``P_a[j, j+1] = d`` (eqs. 8, 10, 11) and the diagonal closes each column (eq. 12).
    """
    N, m = S.shape
    mats = []
    for a in range(N):
        P = np.zeros((m, m))
        for j in range(m - 1):
            coarser = 0.0
            weighted = 0.0
            for b in range(a + 1, N):
                coarser += S[b, j + 1]
                weighted += nu[a][b] * S[b, j + 1]
            free = 1.0
            for c in range(a + 1):
                free -= S[c, j + 1]
            v = free * weighted / coarser if coarser > 0 else 0.0
            P[j + 1, j] = d + v
            P[j, j + 1] = d
        for j in range(m):
            off = 0.0
            for i in range(m):
                if i != j:
                    off += P[i, j]
            P[j, j] = 1.0 - off
        mats.append(P)
    return mats


def reference_step(S: np.ndarray, nu: np.ndarray, d: float) -> np.ndarray:
    """One transition: ``S_a <- P_a S_a`` (eqs. 2-4), then the upward fill (13)-(18).

    The fill runs top-down: the void ``1 - sum_a S[a, j]`` of cell ``j`` (eq. 13)
    is filled from cell ``j+1`` by the displaceable components
    ``E = {b : sum_{a<b} nu[a, b] > 0}`` in proportion to their content in
    cell ``j+1`` (eqs. 14-17); eq. (18) closes the bottom cell with the last
    component.
    """
    S = np.asarray(S, dtype=float)
    N, m = S.shape
    mats = reference_matrices(S, nu, d)
    X = np.zeros_like(S)
    for a in range(N):
        for i in range(m):
            for j in range(m):
                X[a, i] += mats[a][i, j] * S[a, j]
    E = [b for b in range(N) if sum(nu[a][b] for a in range(b)) > 0]
    for j in range(m - 1):
        void = 1.0
        for a in range(N):
            void -= X[a, j]
        total = 0.0
        for b in E:
            total += X[b, j + 1]
        if total <= 0:
            continue
        shares = {b: X[b, j + 1] / total for b in E}
        for b in E:
            X[b, j] += void * shares[b]
            X[b, j + 1] -= void * shares[b]
    X[N - 1, m - 1] = 1.0 - sum(X[a, m - 1] for a in range(N - 1))
    return X


def reference_run(S0: np.ndarray, nu: np.ndarray, d: float, steps: int) -> np.ndarray:
    """States after 0..steps transitions, shape ``(steps+1, N, m)``."""
    out = [np.array(S0, dtype=float)]
    for _ in range(steps):
        out.append(reference_step(out[-1], nu, d))
    return np.array(out)
