"""Hypothesis strategies shared by the test suite: valid scenes as arrays and as specs."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from markovmix import Scene
from markovmix.engine.kernel import validity_bound

MAX_N = 8
MAX_M = 60


@st.composite
def states(draw, n: int, m: int, tiny: bool = True) -> np.ndarray:
    """(n, m) full states: each cell sums to 1; many zeros, some near-empty entries
    (1e-12; with ``tiny`` also 1e-300 and any smaller normal float)."""
    fractions = st.floats(0.0, 1.0, allow_subnormal=False)
    if not tiny:  # nothing between 0 and 1e-12
        fractions = fractions.map(lambda x: x if x >= 1e-12 else 0.0)
    values = [st.just(0.0), st.just(1e-12), fractions]
    if tiny:
        values.append(st.just(1e-300))
    raw = draw(
        st.lists(
            st.lists(
                st.one_of(*values),
                min_size=n,
                max_size=n,
            ),
            min_size=m,
            max_size=m,
        )
    )
    S = np.array(raw, dtype=float).T.reshape(n, m)
    for j in range(m):
        if S[:, j].sum() <= 0:
            S[draw(st.integers(0, n - 1)), j] = 1.0
    return S / S.sum(axis=0)


@st.composite
def layered_states(draw, n: int, m: int) -> np.ndarray:
    """Layered start: component a fills a contiguous block of cells, in any order."""
    cuts = sorted(draw(st.lists(st.integers(0, m), min_size=n - 1, max_size=n - 1)))
    bounds = [0, *cuts, m]
    order = draw(st.permutations(range(n)))
    S = np.zeros((n, m))
    for k, a in enumerate(order):
        S[a, bounds[k] : bounds[k + 1]] = 1.0
    S[:, S.sum(axis=0) == 0] = 0.0
    empty = S.sum(axis=0) == 0
    S[order[-1], empty] = 1.0
    return S


def shrink_into_bound(nu: np.ndarray, d: float) -> np.ndarray:
    """Shrink rates scaled onto the bound until rounding no longer puts them above it.

    The overshoot is a few ulps of 1, which can be many ulps of small rates, so the
    shrink factor doubles each time (at most ~50 rounds) instead of stepping by one ulp.
    """
    eps = 2.0**-52
    while float(validity_bound(nu, d)) > 1.0:
        nu = nu * (1.0 - eps)
        eps *= 2.0
    return nu


@st.composite
def rates(draw, n: int, d: float, at_boundary: bool | None = None) -> np.ndarray:
    """Strictly upper-triangular rates within the sufficient validity bound for ``d``."""
    nu = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            nu[a, b] = draw(st.one_of(st.just(0.0), st.floats(0.0, 1.0, allow_subnormal=False)))
    if not nu.any():
        return nu
    bound = float(validity_bound(nu, d))
    if at_boundary is None:
        at_boundary = draw(st.booleans())
    if bound > 1.0 or at_boundary:
        # scale so that 2d + c * X = 1 exactly at the boundary (X = bound - 2d)
        X = bound - 2 * d
        if X <= 0:  # rates below the rounding of 2d: nothing valid to scale to
            return nu if bound <= 1.0 else np.zeros((n, n))
        c = (1.0 - 2 * d) / X
        nu = nu * (c if at_boundary else min(1.0, c))
        nu = shrink_into_bound(nu, d)
    return nu


@st.composite
def chains(
    draw,
    max_n: int = MAX_N,
    max_m: int = MAX_M,
    min_n: int = 1,
    layered: bool = False,
    tiny: bool = True,
):
    """(S, nu, d) for a random valid scene (``tiny``: allow 1e-300 entries in the state)."""
    n = draw(st.integers(min_n, max_n))
    m = draw(st.integers(1, max_m))
    d = draw(st.one_of(st.just(0.0), st.just(0.5), st.floats(0.0, 0.5, allow_subnormal=False)))
    nu = draw(rates(n, d))
    S = draw(layered_states(n, m) if layered else states(n, m, tiny))
    return S, nu, d


def scene_of(S: np.ndarray, nu: np.ndarray, d: float, steps: int = 10, names=None) -> Scene:
    n = S.shape[0]
    names = names or [f"c{a}" for a in range(n)]
    return Scene(
        components=[{"name": x} for x in names],
        segregation_rates=nu.tolist(),
        dispersion=float(d),
        initial_state=S.tolist(),
        steps=steps,
    )


@st.composite
def scenes(draw, **kw) -> Scene:
    S, nu, d = draw(chains(**kw))
    return scene_of(S, nu, d, steps=draw(st.integers(0, 30)))
