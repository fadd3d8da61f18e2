"""Hard cases: the corners of the model where a naive implementation breaks.

Each named case runs through the production path (:func:`markovmix.engine.march.march`,
with its per-step rebalance, on every backend) *and* the bare kernel
(:func:`markovmix.engine.kernel.step`, flux form only, so that the rebalance cannot hide a kernel
error), and is compared with the paper-literal oracle
:func:`markovmix.engine.reference.reference_step` where the size allows.
Invariants are held to ``TOL = 1e-12``: each component's volume, full cells, fractions in
[0, 1] to rounding. Hypothesis strategies below aim at the same corners.

``python tests/test_hard_cases.py`` prints the measured worst errors quoted in
docs/numerics.md.
"""

from __future__ import annotations

import sys
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import scene_of, shrink_into_bound

from markovmix import compile_scene, simulate, validity_bound
from markovmix.engine.kernel import displaceable, step
from markovmix.engine.march import Observe, march
from markovmix.engine.reference import reference_run
from markovmix.scene.spec import CELL_SUM_TOL

TOL = 1e-12
#: fractions may leave [0, 1] by rounding only (a few ulps)
ROUND = 1e-15
PAPER_NU = np.array([[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]])


# -- running and measuring ---------------------------------------------------------


def kernel_run(S0, nu, d, steps):
    """States 0..steps from the bare kernel (no rebalance), shape (steps+1, N, m)."""
    E = displaceable(nu).astype(float)[:, None]
    out = [np.array(S0, dtype=float)]
    S = out[0]
    for _ in range(steps):
        S, bad = step(S, nu, np.array([[d]]), E, check=True)
        assert bad is None, bad
        out.append(S)
    return np.array(out)


def march_run(S0, nu, d, steps, backend):
    """States 0..steps from the engine (step + rebalance) on ``backend``."""
    run = march(
        np.asarray(S0, float)[None],
        np.asarray(nu, float)[None],
        np.array([d]),
        steps,
        observe=Observe(states="all"),
        backend=backend,
    )
    assert run.backend == backend
    return run.states[:, 0]


def worst(X, S0):
    """(conservation, full cells, below 0, above 1) worst errors of a run X (k, N, m).

    Conservation is ``|T_a(k) - T_a(0)| / max(1, T_a(0))`` with ``T_a = sum_j S[a, j]``:
    in cell volumes for a component of at most one cell's volume, relative above that
    (a total of 3e4 cells cannot be stored to better than ~4e-12 absolute).
    """
    S0 = np.asarray(S0, dtype=float)
    T0 = S0.sum(axis=-1)
    return (
        float((np.abs(X.sum(axis=-1) - T0) / np.maximum(1.0, T0)).max()),
        float(np.abs(X.sum(axis=-2) - 1.0).max()),
        float(max(0.0, -X.min())),
        float(max(0.0, X.max() - 1.0)),
    )


def assert_invariants(X, S0):
    cons, full, below, above = worst(X, S0)
    assert cons <= TOL, f"conservation error {cons:.3g}"
    assert full <= TOL, f"full-cell error {full:.3g}"
    assert below <= ROUND and above <= ROUND, (below, above)


def check_case(S0, nu, d, steps, backend, reference: bool = True) -> dict[str, float]:
    """Run both paths, assert the invariants and agreement; return the measured errors."""
    S0 = np.asarray(S0, dtype=float)
    nu = np.asarray(nu, dtype=float)
    K = kernel_run(S0, nu, d, steps)
    M = march_run(S0, nu, d, steps, backend)
    assert_invariants(K, S0)
    assert_invariants(M, S0)
    assert np.isfinite(K).all() and np.isfinite(M).all()
    out = dict(zip(("cons", "full", "below", "above"), worst(M, S0)))
    out["kernel_cons"], out["kernel_full"] = worst(K, S0)[:2]
    out["march_vs_kernel"] = float(np.abs(M - K).max())
    assert out["march_vs_kernel"] <= TOL
    if reference:
        R = reference_run(S0, nu, d, steps)
        out["vs_reference"] = float(np.abs(M - R).max())
        if out["vs_reference"] > TOL:
            # the paper-literal sequential fill cancels catastrophically where a stay
            # probability is 0 to rounding and a cell empties (docs/numerics.md): there the
            # judge is exact arithmetic, and it must be the reference that was off
            exact = [S0]
            for _ in range(steps):
                exact.append(exact_step(exact[-1], nu, d))
            X = np.array(exact)
            out["vs_exact"] = float(np.abs(M - X).max())
            assert out["vs_exact"] <= 1e-14, out
            assert np.abs(R - X).max() > TOL, out
    return out


def layered(thick, order=None):
    """Pure layers: component order[k] fills the k-th block of thick[k] cells from the top."""
    n = len(thick)
    order = list(range(n)) if order is None else order
    S = np.zeros((n, sum(thick)))
    edges = np.cumsum([0, *thick])
    for k, a in enumerate(order):
        S[a, edges[k] : edges[k + 1]] = 1.0
    return S


def random_rates_within(rng, n, d):
    nu = np.triu(rng.random((n, n)), 1)
    b = float(validity_bound(nu, d))
    return nu * min(1.0, (1 - 2 * d) / (b - 2 * d)) if b > 1 else nu


# -- the named regression cases ----------------------------------------------------


def case_pure_cells():
    """Every cell holds one component: 0/0 in the paper's eqs. (7), (9)."""
    S = np.zeros((3, 6))
    S[[2, 0, 1, 2, 0, 1], np.arange(6)] = 1.0
    return S, PAPER_NU, 0.2, 30


def case_zero_volume():
    """The middle component has no volume at all."""
    S = layered([2, 0, 5])
    return S, PAPER_NU, 0.2, 60


def case_single_cell():
    return np.array([[0.2], [0.3], [0.5]]), PAPER_NU, 0.2, 20


def case_single_component():
    return np.ones((1, 7)), np.zeros((1, 1)), 0.3, 20


def case_twenty_components():
    rng = np.random.default_rng(20)
    n, m, d = 20, 10, 0.1
    nu = random_rates_within(rng, n, d)
    S = rng.random((n, m)) ** 3
    return S / S.sum(axis=0), nu, d, 15


def case_boundary_binary():
    """2d + v = 1 exactly (0.35 + 0.35 + 0.3 rounds to 1.0): stay probabilities are 0."""
    return layered([3, 4]), np.array([[0, 0.3], [0, 0]]), 0.35, 60


def case_boundary_ternary():
    """The paper's rates scaled so that the bound (middle's fill) is exactly 1."""
    d = 0.2
    X = float(validity_bound(PAPER_NU, d)) - 2 * d
    nu = PAPER_NU * ((1 - 2 * d) / X)
    nu = shrink_into_bound(nu, d)
    return layered([1, 2, 4]), nu, d, 60


def case_full_dispersion():
    """d = 1/2, no segregation: interior stay probability 0."""
    return layered([3, 4]), np.zeros((2, 2)), 0.5, 60


def case_no_dispersion():
    return layered([1, 2, 4]), PAPER_NU, 0.0, 200


def case_pure_dispersion():
    rng = np.random.default_rng(5)
    S = rng.random((3, 15))
    return S / S.sum(axis=0), np.zeros((3, 3)), 0.3, 200


def case_extreme_ratios():
    """A rate of 1e-12 next to 0.5, fractions of 1e-12 next to 0.5."""
    nu = np.array([[0, 1e-12, 0.5], [0, 0, 0.5], [0, 0, 0]])
    S = np.array(
        [
            [0.5, 1e-12, 0.0, 0.5, 1e-12, 0.0],
            [1e-12, 0.5, 1.0, 0.5 - 1e-12, 0.0, 1e-12],
            [0.5 - 1e-12, 0.5 - 1e-12, 0.0, 0.0, 1 - 1e-12, 1 - 1e-12],
        ]
    )
    return S / S.sum(axis=0), nu, 0.2, 60


def case_denormals():
    """Subnormal fractions and rates, and 1 - 1e-17 (which is 1.0 in binary64)."""
    tiny = 5e-324
    S = np.array(
        [
            [tiny, 1e-310, 0.0, 1 - 1e-17, 0.0],
            [1.0, 1 - 1e-17, 1e-310, 0.0, tiny],
            [0.0, 0.0, 1.0, 1e-300, 1.0],
        ]
    )
    nu = np.array([[0, tiny, 0.3], [0, 0, 1e-310], [0, 0, 0]])
    return S, nu, 0.2, 60


CASES = {
    "pure cells (0/0)": case_pure_cells,
    "zero-volume component": case_zero_volume,
    "m = 1": case_single_cell,
    "N = 1": case_single_component,
    "N = 20": case_twenty_components,
    "2d + v = 1, binary": case_boundary_binary,
    "bound = 1, ternary": case_boundary_ternary,
    "d = 1/2, no rates": case_full_dispersion,
    "d = 0": case_no_dispersion,
    "all rates zero": case_pure_dispersion,
    "extreme ratios": case_extreme_ratios,
    "denormals, 1 - 1e-17": case_denormals,
}


@pytest.mark.parametrize("name", list(CASES))
def test_named_case(backend, name):
    S0, nu, d, steps = CASES[name]()
    assert float(validity_bound(nu, d)) <= 1.0
    check_case(S0, nu, d, steps, backend)


def test_single_cell_and_single_component_do_not_move(backend):
    for case in (case_single_cell, case_single_component):
        S0, nu, d, steps = case()
        X = march_run(S0, nu, d, steps, backend)
        np.testing.assert_array_equal(X[-1], S0)
    r = simulate(scene_of(*case_single_cell()[:3]))
    assert (r.sigma == 0).all() and r.optimum_mixture == 0


def test_zero_volume_component_stays_exactly_zero(backend):
    S0, nu, d, steps = case_zero_volume()
    X = march_run(S0, nu, d, steps, backend)
    assert (X[:, 1] == 0).all()
    # and it equals the binary run without it: the middle is displaceable (nu01 > 0) but
    # holds nothing, so the fill gives it nothing
    small = march_run(S0[[0, 2]], nu[np.ix_([0, 2], [0, 2])], d, steps, backend)
    np.testing.assert_allclose(X[:, [0, 2]], small, rtol=0, atol=1e-15)


def test_zero_volume_is_not_absence_when_it_makes_a_component_displaceable(backend):
    """A component that holds nothing still counts in E = {b : sum_{a<b} nu[a,b] > 0}:
    if it is the only one sinking into some b, deleting it removes b from E and the
    result changes. A property of the model's fill rule, tested so it stays visible."""
    nu = np.array([[0, 0.3, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0.3], [0, 0, 0, 0]])
    S0 = layered([0, 2, 2, 3])  # component 0 empty; it alone makes component 1 displaceable
    X = march_run(S0, nu, 0.2, 40, backend)
    keep = [1, 2, 3]
    Y = march_run(S0[keep], nu[np.ix_(keep, keep)], 0.2, 40, backend)
    assert (X[:, 0] == 0).all()
    assert np.abs(X[:, keep] - Y).max() > 0.01


def test_pure_dispersion_is_the_matrix_power_of_a_linear_chain(backend):
    S0, nu, d, steps = case_pure_dispersion()
    check_case(S0, nu, d, steps, backend)
    P = dense_dispersion(S0.shape[1], d)
    X = march_run(S0, nu, d, steps, backend)
    for k in (1, 7, 50, steps):
        np.testing.assert_allclose(X[k], S0 @ np.linalg.matrix_power(P, k).T, rtol=0, atol=TOL)


def dense_dispersion(m, d):
    """The symmetric stage-1 matrix with no segregation: d off the diagonal, rows sum to 1."""
    P = np.diag(np.full(m - 1, d), 1) + np.diag(np.full(m - 1, d), -1)
    P += np.diag(1.0 - P.sum(axis=0))
    return P


@settings(max_examples=30)
@given(st.integers(1, 4), st.integers(1, 25), st.floats(0, 0.5), st.integers(1, 120), st.data())
def test_pure_dispersion_property(backend, n, m, d, k, data):
    raw = np.array(data.draw(st.lists(st.floats(0, 1), min_size=n * m, max_size=n * m)))
    S0 = raw.reshape(n, m) + 1e-3
    S0 /= S0.sum(axis=0)
    X = march_run(S0, np.zeros((n, n)), d, k, backend)
    P = dense_dispersion(m, d)
    np.testing.assert_allclose(X[-1], S0 @ np.linalg.matrix_power(P, k).T, rtol=0, atol=TOL)
    assert_invariants(X, S0)


def test_boundary_stay_probability_is_zero_and_harmless():
    S0, nu, d, steps = case_boundary_binary()
    assert 2 * d + nu[0, 1] == 1.0
    r = simulate(scene_of(S0, nu, d, steps=steps))
    assert r.substeps == 1 and not r.notes
    assert r.final_state.min() >= -ROUND


def test_large_m_few_steps_equals_small_m_where_anything_moves(backend):
    """m = 10^5: five transitions only change cells within five of a layer interface, and
    a pure layer with pure neighbours moves nothing; so the big run must equal, window by
    window, a small run with 20-cell layers (which fits the reference)."""
    thick_big = [30_000, 30_000, 40_000]
    big0 = layered(thick_big)
    k = 5
    big = march_run(big0, PAPER_NU, 0.2, k, backend)[-1]
    small0 = layered([20, 20, 20])
    small = reference_run(small0, PAPER_NU, 0.2, k)[-1]
    a, b = 30_000, 60_000
    # a disturbance travels at most one cell per transition: windows of +-10 cells
    np.testing.assert_allclose(big[:, a - 10 : a + 10], small[:, 10:30], rtol=0, atol=TOL)
    np.testing.assert_allclose(big[:, b - 10 : b + 10], small[:, 30:50], rtol=0, atol=TOL)
    moved = np.zeros(big.shape[1], bool)
    moved[a - 10 : a + 10] = moved[b - 10 : b + 10] = True
    np.testing.assert_array_equal(big[:, ~moved], big0[:, ~moved])
    assert_invariants(big[None], big0)


def test_large_m_kernel_invariants_random_state(rng):
    m = 10**5
    S0 = rng.random((3, m)) ** 4
    S0 /= S0.sum(axis=0)
    K = kernel_run(S0, PAPER_NU, 0.2, 3)
    assert_invariants(K, S0)


# -- the discontinuity -------------------------------------------------------------


def lumping_ternary(eps):
    """Fine and middle identical except for a rate eps of fine into middle."""
    nu = np.array([[0, eps, 0.3], [0, 0, 0.3], [0, 0, 0]])
    return layered([1, 2, 4]), nu, 0.2


def test_a_tiny_rate_into_a_component_makes_the_result_jump(backend):
    """With nu01 = 0 the ternary run lumps exactly into the binary model; any positive
    nu01, however small (even the smallest subnormal), makes the middle component
    displaceable and the result jumps by about 0.2 in volume fraction. On either side of
    0 the result is continuous in the rate."""
    S0, nu0, d = lumping_ternary(0.0)
    base = march_run(S0, nu0, d, 300, backend)[-1]
    binary = march_run(layered([3, 4]), np.array([[0, 0.3], [0, 0]]), d, 300, backend)[-1]
    lumped = np.array([base[0] + base[1], base[2]])
    np.testing.assert_allclose(lumped, binary, rtol=0, atol=TOL)
    jumps = {}
    for eps in (5e-324, 1e-300, 1e-12, 1e-6):
        X = march_run(S0, lumping_ternary(eps)[1], d, 300, backend)[-1]
        jumps[eps] = np.abs(X - base).max()
        assert jumps[eps] > 0.1, (eps, jumps[eps])
    # the jump is the same (to first order in eps) however small eps is
    assert abs(jumps[5e-324] - jumps[1e-12]) <= 1e-10
    # and beyond 0, a change of the rate by 1e-12 changes the result by O(1e-12)
    X1 = march_run(S0, lumping_ternary(1e-12)[1], d, 300, backend)[-1]
    X2 = march_run(S0, lumping_ternary(2e-12)[1], d, 300, backend)[-1]
    assert np.abs(X2 - X1).max() <= 1e-10


def test_discontinuity_survives_substeps():
    """nu/n may underflow to 0 for a subnormal rate; the displaceable set must still come
    from the scene's own rates, or substeps would silently switch the model."""
    S0, nu, d = lumping_ternary(5e-324)
    assert (nu / 2)[0, 1] == 0.0
    sc = scene_of(S0, nu, d, steps=100)
    ref = scene_of(*lumping_ternary(1e-12), steps=100)
    np.testing.assert_allclose(
        simulate(sc, substeps=2).final_state,
        simulate(ref, substeps=2).final_state,
        rtol=0,
        atol=1e-9,
    )


# -- near-normalised input -----------------------------------------------------------


def test_cells_summing_to_one_within_tolerance_are_normalised_and_said_so():
    S = layered([1, 2, 4])
    S[2, 3] += 5e-10  # cell 3 sums to 1 + 5e-10 (a fraction above 1 by rounding)
    S[0, 0] -= 3e-10  # cell 0 to 1 - 3e-10
    S[1, 1], S[2, 1] = 0.7 + 2e-10, 0.3  # a mixed cell, 1 + 2e-10
    sc = scene_of(S, PAPER_NU, 0.2, steps=10)
    c = compile_scene(sc)
    np.testing.assert_allclose(c.state.sum(axis=0), 1.0, rtol=0, atol=2.3e-16)
    assert c.cell_sum_deviation == pytest.approx(5e-10, rel=1e-6)
    r = simulate(sc)
    assert r.cell_sum_deviation == c.cell_sum_deviation
    assert any("normalised" in n for n in r.notes)
    assert r.to_dict()["cell_sum_deviation"] == c.cell_sum_deviation
    assert "normalised" in r.summary()
    assert c.state.max() <= 1.0
    assert_invariants(np.array([r.final_state]), c.state)


def test_exact_input_is_not_reported_as_normalised():
    r = simulate(scene_of(layered([1, 2, 4]), PAPER_NU, 0.2, steps=3))
    assert r.cell_sum_deviation == 0.0 and not r.notes and "cell_sum_deviation" not in r.to_dict()


def test_cells_outside_the_tolerance_are_rejected():
    S = layered([1, 2, 4])
    S[2, 3] += 2 * CELL_SUM_TOL
    S[1, 1] = 0.5
    with pytest.raises(ValidationError) as exc:
        scene_of(S, PAPER_NU, 0.2)
    msg = str(exc.value)
    assert "[2][3] is 1.000000002; a volume fraction lies in [0, 1]" in msg
    assert "sums to" not in msg  # sums are checked once every fraction is in range
    S[2, 3] = 1.0
    with pytest.raises(ValidationError, match=r"cell 2 \(column \[1\]\) sums to 0.5"):
        scene_of(S, PAPER_NU, 0.2)


def test_one_minus_1e17_is_exactly_one():
    assert 1 - 1e-17 == 1.0  # so such a state is exact, not "normalised"
    S0, nu, d, _ = case_denormals()
    assert compile_scene(scene_of(S0, nu, d)).cell_sum_deviation == 0.0


# -- hypothesis strategies aimed at the corners --------------------------------------

EXTREME = [0.0, 5e-324, 1e-310, 1e-300, 1e-12, 0.5, 1.0]


@st.composite
def hard_states(draw, n, m):
    """Cells that are pure, or mixtures of extreme values; some components may be empty."""
    empty = draw(st.sets(st.integers(0, n - 1), max_size=n - 1))
    S = np.zeros((n, m))
    live = [a for a in range(n) if a not in empty]
    for j in range(m):
        if draw(st.booleans()):
            S[draw(st.sampled_from(live)), j] = 1.0
        else:
            for a in live:
                S[a, j] = draw(st.sampled_from(EXTREME) | st.floats(0, 1))
            if S[:, j].sum() == 0:
                S[live[0], j] = 1.0
            S[:, j] /= S[:, j].sum()
    return S


@st.composite
def hard_chains(draw):
    n = draw(st.sampled_from([1, 2, 3, 4, 20]))
    m = draw(st.sampled_from([1, 2, 3, 5, 12]))
    if n == 20:
        m = min(m, 5)
    d = draw(st.sampled_from([0.0, 1e-12, 0.1, 0.35, 0.5]) | st.floats(0, 0.5))
    nu = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            nu[a, b] = draw(st.sampled_from(EXTREME) | st.floats(0, 1))
    b = float(validity_bound(nu, d))
    if b > 1 or (b > 2 * d and draw(st.booleans())):  # inside, often exactly at the bound
        X = b - 2 * d
        # X >= max(nu), so nu / X <= 1 cannot overflow even for a subnormal X
        nu = (nu / X) * (1 - 2 * d) if X > 0 else np.zeros((n, n))
        nu = shrink_into_bound(nu, d)  # not ulp by ulp: that can take ~2**52 rounds
    S = draw(hard_states(n, m))
    return S, nu, d


@settings(max_examples=60)
@given(hard_chains(), st.integers(1, 6))
def test_hard_chains_keep_invariants_and_match_reference(backend, chain, steps):
    S0, nu, d = chain
    check_case(S0, nu, d, steps, backend, reference=S0.shape[0] * S0.shape[1] <= 60)


def exact_step(S0, nu, d) -> np.ndarray:
    """One transition in exact rational arithmetic (the closed form of markovmix.engine.kernel,
    equal to the sequential eqs. 13-18 in exact arithmetic), rounded once at the end."""
    N, m = S0.shape
    S = [[Fraction(float(x)) for x in row] for row in S0]
    NU = [[Fraction(float(x)) for x in row] for row in nu]
    D = Fraction(float(d))
    E = [b for b in range(N) if sum(NU[a][b] for a in range(b)) > 0]
    v = [
        [sum((NU[a][b] * S[b][j + 1] for b in range(a + 1, N)), Fraction(0)) for j in range(m - 1)]
        for a in range(N)
    ]
    G = [[D * (S[a][j] - S[a][j + 1]) + v[a][j] * S[a][j] for j in range(m - 1)] for a in range(N)]
    S1 = [
        [S[a][j] - (G[a][j] if j < m - 1 else 0) + (G[a][j - 1] if j > 0 else 0) for j in range(m)]
        for a in range(N)
    ]
    for j in range(m - 1):
        F = sum(v[a][j] * S[a][j] for a in range(N))
        supply = sum(S1[b][j + 1] for b in E)
        if supply > 0:
            for b in E:
                G[b][j] -= F * S1[b][j + 1] / supply
    return np.array(
        [
            [
                float(S[a][j] - (G[a][j] if j < m - 1 else 0) + (G[a][j - 1] if j > 0 else 0))
                for j in range(m)
            ]
            for a in range(N)
        ]
    )


@settings(max_examples=30)
@given(hard_chains(), st.integers(1, 2))
def test_kernel_equals_exact_rational_arithmetic(backend, chain, steps):
    """An oracle without rounding: the engine (kernel and rebalance) agrees with exact
    arithmetic to a few ulps, step by step, on the hard chains (the float reference can be
    worse there, see docs/numerics.md, known limits)."""
    S, nu, d = chain
    if S.shape[0] * S.shape[1] > 30:  # exact arithmetic on subnormals is slow
        S = S[:, : max(1, 30 // S.shape[0])]
        S = S / S.sum(axis=0)
    for _ in range(steps):
        X = exact_step(S, nu, d)
        S = march(
            S[None], nu[None], np.array([d]), 1, observe=Observe(sigma=False), backend=backend
        ).final[0]
        assert np.abs(S - X).max() <= 1e-15
        assert S.min() >= -ROUND  # e.g. -1.1e-16: one rounding of a cancelling sum


# -- the figures of docs/numerics.md -------------------------------------------------


def _table(backend: str = "numpy") -> None:  # pragma: no cover - a measurement script
    np.seterr(all="raise", under="ignore")
    print(
        f"{'case':24} {'conservation':>12} {'full cells':>10} {'below 0':>8} {'above 1':>8} "
        f"{'kernel cons':>11} {'vs reference':>12}"
    )
    for name, case in CASES.items():
        S0, nu, d, steps = case()
        r = check_case(S0, nu, d, steps, backend)
        print(
            f"{name:24} {r['cons']:12.2e} {r['full']:10.2e} {r['below']:8.1e} "
            f"{r['above']:8.1e} {r['kernel_cons']:11.2e} {r['vs_reference']:12.2e}"
        )
    big0 = layered([30_000, 30_000, 40_000])
    X = march_run(big0, PAPER_NU, 0.2, 5, backend)
    c, f, lo, hi = worst(X, big0)
    print(f"{'m = 10^5 (5 steps)':24} {c:12.2e} {f:10.2e} {lo:8.1e} {hi:8.1e}")
    S0, nu0, d = lumping_ternary(0.0)
    base = march_run(S0, nu0, d, 300, backend)[-1]
    for eps in (5e-324, 1e-300, 1e-12, 1e-6, 1e-3):
        X = march_run(S0, lumping_ternary(eps)[1], d, 300, backend)[-1]
        print(
            f"discontinuity: nu01 = {eps:g}: max |S - S(nu01=0)| after 300 = "
            f"{np.abs(X - base).max():.4f}"
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_table())
