"""The yardstick of the speed goals: the plain compiled loop a user could write.

The goals of docs/performance.md are ratios to this loop, measured in the same run, so
that they say how much of a compiled loop's speed the public API keeps, whatever the
machine. It is the paper's chain (the kernel's equations (1) to (3) of
:mod:`markovmix.engine.kernel`) for one scene, written the simple way: whole-column loops
for each stage, the rebalance after every transition, sigma of every component after
every transition; no blocking, no fusion of the stages, no batch, no tuning.

It is a measuring stick, not a path of markovmix: no run of the package goes through it.
``tests/test_benchmarks.py`` holds it to ``markovmix.simulate`` (sigma and the final state,
to rounding), so that the goals compare like with like.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def march(
    S0: np.ndarray, nu: np.ndarray, d: float, lift: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` transitions of the chain from ``S0`` (N, m), with sigma after each.

    Across interface ``j`` component ``a`` moves down ``G1[a, j] = d (S[a, j] - S[a, j+1])
    + v[a, j] S[a, j]`` with ``v[a, j] = sum_{b>a} nu[a, b] S[b, j+1]`` (stage 1); the void
    ``F[j] = sum_a v[a, j] S[a, j]`` is filled from cell ``j+1`` by the components with
    ``lift[a] = 1``, in proportion to their stage-1 content ``S1[a, j+1]``:
    ``G[a, j] = G1[a, j] - F[j] lift[a] S1[a, j+1] / sum_b lift[b] S1[b, j+1]``; the new
    state is ``S - G`` above and ``S + G`` below each interface. Then each component is
    scaled back to its initial total and each cell to 1 (the rebalance), and
    ``sigma[k, a] = sqrt(mean_j (S[a, j] - T_a / m)^2)``.

    Parameters
    ----------
    S0 : array (N, m), every cell summing to 1; nu : array (N, N), upper triangular
    d : the dispersion; lift : array (N,) of 0 and 1, the displaceable components
    steps : transitions

    Returns
    -------
    (sigma, S) : array (steps + 1, N), and the final state (N, m)
    """
    N, m = S0.shape
    S = S0.copy()
    T = S.sum(axis=1)
    sig = np.empty((steps + 1, N))
    G = np.empty((N, m - 1))
    S1 = np.empty((N, m))
    out = np.empty((N, m))
    mean = T / m
    for a in range(N):
        acc = 0.0
        for j in range(m):
            acc += (S[a, j] - mean[a]) ** 2
        sig[0, a] = np.sqrt(acc / m)
    for k in range(steps):
        # stage 1: dispersion and sinking, and the void each sinking leaves
        F = np.zeros(m - 1)
        for a in range(N):
            for j in range(m - 1):
                v = 0.0
                for b in range(a + 1, N):
                    v += nu[a, b] * S[b, j + 1]
                dn = v * S[a, j]
                G[a, j] = d * (S[a, j] - S[a, j + 1]) + dn
                F[j] += dn
        for a in range(N):
            for j in range(m):
                S1[a, j] = S[a, j]
            for j in range(m - 1):
                S1[a, j] -= G[a, j]
                S1[a, j + 1] += G[a, j]
        # stage 2: the void filled from below
        for j in range(m - 1):
            sup = 0.0
            for a in range(N):
                sup += lift[a] * S1[a, j + 1]
            r = F[j] / sup if sup > 0 else 0.0
            for a in range(N):
                G[a, j] -= r * lift[a] * S1[a, j + 1]
        for a in range(N):
            for j in range(m):
                out[a, j] = S[a, j]
            for j in range(m - 1):
                out[a, j] -= G[a, j]
                out[a, j + 1] += G[a, j]
        # the rebalance: each component to its total, then each cell to 1
        for a in range(N):
            s = 0.0
            for j in range(m):
                s += out[a, j]
            f = T[a] / s if s > 0 else 0.0
            for j in range(m):
                out[a, j] *= f
        for j in range(m):
            s = 0.0
            for a in range(N):
                s += out[a, j]
            for a in range(N):
                out[a, j] /= s
        for a in range(N):
            acc = 0.0
            for j in range(m):
                S[a, j] = out[a, j]
                acc += (out[a, j] - mean[a]) ** 2
            sig[k + 1, a] = np.sqrt(acc / m)
    return sig, S


def arrays(scene: object) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """``(S0, nu, d, lift)`` of a chain scene, as :func:`march` takes them."""
    import markovmix as mm

    c = mm.compile_scene(scene)
    nu = np.ascontiguousarray(c.nu, dtype=np.float64)
    lift = mm.displaceable(nu).astype(np.float64)
    return np.ascontiguousarray(c.state, dtype=np.float64), nu, float(c.d), lift
