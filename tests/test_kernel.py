"""The production kernel against the paper-literal reference, and the model's invariants."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import chains, rates

# imported here, not in the test that needs it: a module that defines @given tests, imported
# while a @given test runs, fails hypothesis's nested-@given health check
from test_hard_cases import exact_step

import markovmix as mm
from markovmix.engine.kernel import dense, step, transition_matrices
from markovmix.engine.march import Observe, march
from markovmix.engine.reference import reference_matrices, reference_run, reference_step


def run(S, nu, d, steps, backend):
    """States 0..steps from the engine on ``backend``, one scene."""
    r = march(
        S[None], nu[None], np.array([d]), steps, observe=Observe(states="all"), backend=backend
    )
    return r.states[:, 0]


@given(chains(), st.integers(1, 12))
def test_invariants_hold(backend, chain, steps):
    S0, nu, d = chain
    X = run(S0, nu, d, steps, backend)
    # each component's total volume is conserved
    assert np.abs(X.sum(axis=-1) - S0.sum(axis=-1)).max() <= 1e-12
    # every cell stays full
    assert np.abs(X.sum(axis=-2) - 1.0).max() <= 1e-12
    # fractions stay in [0, 1] (to rounding) while the probabilities are valid
    assert X.min() >= -1e-15
    assert X.max() <= 1 + 1e-15


# No 1e-300 entries here: the paper's eq. (13) computes the void as 1 - sum_a S[a, j], whose
# rounding (~1e-16) the literal fill then takes from a displaceable supply of ~1e-300, so the
# reference itself goes wrong by far more than the kernel there. Those near-empty cells are
# checked against exact rational arithmetic in test_hard_cases.py instead. They also arise
# during a run at the validity bound, where a stay probability is exactly 0 and a cell gives
# away all of a component (measured: the reference 5.4e-7 off after 3 transitions, the
# engine 4.4e-16 off the exact arithmetic); there exact arithmetic decides.
@given(chains(tiny=False), st.integers(1, 6))
def test_production_equals_reference(backend, chain, steps):
    S0, nu, d = chain
    if S0.shape[1] > 25:  # the reference is O(N m^2) per step in pure Python
        S0 = S0[:, :25] / S0[:, :25].sum(axis=0)
    X = run(S0, nu, d, steps, backend)
    R = reference_run(S0, nu, d, steps)
    if np.abs(X - R).max() <= 1e-12:
        return
    exact = [S0]
    for _ in range(steps):
        exact.append(exact_step(exact[-1], nu, d))
    exact = np.array(exact)
    np.testing.assert_allclose(X, exact, rtol=0, atol=1e-14)
    assert np.abs(R - exact).max() > 1e-12  # the reference, not the engine, was off


@given(chains())
def test_matrices_are_column_stochastic(chain):
    S, nu, d = chain
    B = transition_matrices(S, nu, d)
    P = dense(B)
    assert P.shape == (S.shape[0], S.shape[1], S.shape[1])
    assert P.min() >= -1e-15 and P.max() <= 1 + 1e-15
    np.testing.assert_allclose(P.sum(axis=-2), 1.0, rtol=0, atol=1e-14)
    # tridiagonal, and equal to the paper-literal eqs. (7)-(12)
    m = S.shape[1]
    far = np.abs(np.subtract.outer(np.arange(m), np.arange(m))) > 1
    assert not P[:, far].any()
    np.testing.assert_allclose(P, np.array(reference_matrices(S, nu, d)), rtol=0, atol=1e-14)


def test_banded_layout_is_scipys():
    # solve_banded with the banded form must solve the dense system
    from scipy.linalg import solve_banded

    c = mm.compile_scene(mm.load_scene("paper-ternary"))
    B = transition_matrices(c.state, c.nu, c.d)
    P = dense(B)
    rhs = np.arange(1.0, 8.0)
    for a in range(3):
        np.testing.assert_allclose(solve_banded((1, 1), B[a], rhs), np.linalg.solve(P[a], rhs))


@settings(max_examples=25)
@given(st.integers(1, 6), st.integers(1, 30), st.integers(1, 8), st.data())
def test_batch_equals_separate_runs(backend, n, m, batch, data):
    from strategies import states

    ds = [data.draw(st.floats(0, 0.5)) for _ in range(batch)]
    nus = [data.draw(rates(n, d)) for d in ds]
    Ss = [data.draw(states(n, m)) for _ in range(batch)]
    every = Observe(states="all")
    whole = march(np.stack(Ss), np.stack(nus), np.array(ds), 15, observe=every, backend=backend)
    for i in range(batch):
        one = march(
            Ss[i][None], nus[i][None], np.array([ds[i]]), 15, observe=every, backend=backend
        )
        np.testing.assert_allclose(whole.states[:, i], one.states[:, 0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(whole.sigma[:, i], one.sigma[:, 0], rtol=0, atol=1e-15)


def test_simulate_batch_matches_simulate(backend):
    base = mm.load_scene("paper-ternary")
    other = base.replace(dispersion=0.1, segregation_rates=[[0, 0.1, 0.2], [0, 0, 0.3], [0, 0, 0]])
    rb = mm.simulate_batch([base, other], steps=50, backend=backend)
    for scene, r in zip([base, other], rb):
        r1 = mm.simulate(scene, steps=50, backend=backend)
        assert r.backend == r1.backend == backend
        np.testing.assert_allclose(r.sigma, r1.sigma, rtol=0, atol=1e-15)
        assert r.optimum == r1.optimum


@settings(max_examples=10, deadline=None)
@given(
    # within the paper's own d and rates, so every member is inside the validity bound
    st.lists(st.floats(0.0, 0.2, allow_subnormal=False), min_size=1, max_size=6),
    st.floats(0.0, 0.1, allow_subnormal=False),
)
def test_variants_of_one_scene_are_each_simulated(backend, ds, rate):
    """One scene with arrays of varied fields: each member equals simulate of the edited
    scene, bit for bit where the batch and the scene run the same rounding (numpy's
    sequential sums over a few terms), and the result keeps the values."""
    base = mm.load_scene("paper-ternary")
    vary = {"dispersion": ds, "segregation_rates[middle][coarse]": [rate] * len(ds)}
    nu = [[0, 0.2, 0.3], [0, 0, rate], [0, 0, 0]]
    rb = mm.simulate_batch(base, vary=vary, steps=40, backend=backend)
    assert len(rb) == len(ds)
    np.testing.assert_array_equal(rb.values["dispersion"], ds)
    for i, d in enumerate(ds):
        one = mm.simulate(base.replace(dispersion=d, segregation_rates=nu), steps=40,
                          backend=backend)  # fmt: skip
        np.testing.assert_allclose(rb[i].sigma, one.sigma, rtol=0, atol=1e-15)
        np.testing.assert_allclose(rb[i].final_state, one.final_state, rtol=0, atol=1e-15)


def test_variants_refuse_what_their_scene_refuses():
    base = mm.load_scene("paper-ternary")
    with pytest.raises(
        mm.MarkovmixError, match=r"(?s)variant 1 \(dispersion = 0.7\).*0 <= d <= 0.5"
    ):
        mm.simulate_batch(base, vary={"dispersion": [0.1, 0.7]})
    with pytest.raises(mm.MarkovmixError, match="varies dispersion and segregation_rates"):
        mm.simulate_batch(base, vary={"steps": [1, 2]})
    with pytest.raises(mm.MarkovmixError, match="lengths"):
        mm.simulate_batch(base, vary={"dispersion": [0.1], "segregation_rates[0][1]": [0.1, 0.2]})
    with pytest.raises(mm.MarkovmixError, match="not a list of scenes"):
        mm.simulate_batch(base)
    with pytest.raises(mm.MarkovmixError, match="takes one scene"):
        mm.simulate_batch([base, base], vary={"dispersion": [0.1]})


def test_batch_rejects_mixed_shapes():
    with pytest.raises(mm.MarkovmixError, match="one shape"):
        mm.simulate_batch([mm.load_scene("paper-ternary"), mm.load_scene("binary")])


# -- d = 0: segregation alone inverts a layered start ----------------------------------


@settings(max_examples=5)
@given(st.integers(2, 4), st.data())
def test_d0_inverts_layered_order(n, data):
    _d0_inverts_layered_order("numba", n, data)


# numpy takes 20 000 transitions at a time as long as the five numba examples together, so
# it draws 2: that numpy and numba march the same chains to rounding is its own property,
# on random scenes in test_engine.py (test_backends_agree_on_random_scenes)
@settings(max_examples=2)
@given(st.integers(2, 4), st.data())
def test_d0_inverts_layered_order_numpy(n, data):
    _d0_inverts_layered_order("numpy", n, data)


def _d0_inverts_layered_order(backend: str, n: int, data: st.DataObject) -> None:
    """d = 0 over 20 000 transitions: segregation alone inverts a layered start of n
    components of random thickness and rates."""
    thick = data.draw(st.lists(st.integers(1, 3), min_size=n, max_size=n))
    m = sum(thick)
    nu = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            nu[a, b] = data.draw(st.floats(0.1, 1.0 / 3.0))
    S0 = np.zeros((n, m))
    edges = np.cumsum([0, *thick])
    for a in range(n):  # component 0 (sinks most) on top
        S0[a, edges[a] : edges[a + 1]] = 1.0
    inverted = np.zeros((n, m))
    edges_inv = np.cumsum([0, *thick[::-1]])
    for k, a in enumerate(range(n - 1, -1, -1)):
        inverted[a, edges_inv[k] : edges_inv[k + 1]] = 1.0
    r = march(
        S0[None],
        nu[None],
        np.zeros(1),
        20_000,
        observe=Observe(sigma=False, states=(300, 3_000, 20_000)),
        backend=backend,
    )
    err = [np.abs(X - inverted).max() for X in r.states[:, 0]]
    X = r.final[0]
    assert err[0] > err[1] > err[2]  # approaching the inversion ...
    assert err[2] < 0.1  # ... and close to it (the approach is algebraic, not geometric)
    depth = (X * np.arange(m)).sum(axis=1) / X.sum(axis=1)
    assert np.all(np.diff(depth) < 0)  # centroids in inverted order
    np.testing.assert_allclose(X.sum(axis=1), thick, atol=1e-12)  # layer volumes kept


# -- lumping: two identical neighbours give the (N-1)-component model ---------------------


def split(nu_small, S_small, p, frac):
    """Split component p of an (N-1)-component chain into two identical neighbours."""
    n = nu_small.shape[0] + 1
    idx = [a if a <= p else a - 1 for a in range(n)]  # big index -> small index
    nu = np.array([[nu_small[idx[a], idx[b]] for b in range(n)] for a in range(n)])
    nu[p, p + 1] = 0.0
    S = S_small[idx].copy()
    S[p] *= frac
    S[p + 1] *= 1 - frac
    return nu, S


def lump(X, p):
    return np.concatenate(
        [X[..., :p, :], X[..., p : p + 1, :] + X[..., p + 1 : p + 2, :], X[..., p + 2 :, :]],
        axis=-2,
    )


@given(chains(max_n=6, max_m=30), st.data())
def test_identical_neighbours_lump(backend, chain, data):
    S_small, nu_small, d = chain
    p = data.draw(st.integers(0, S_small.shape[0] - 1))
    frac = np.array(
        data.draw(st.lists(st.floats(0, 1), min_size=S_small.shape[1], max_size=S_small.shape[1]))
    )
    nu, S = split(nu_small, S_small, p, frac)
    big = run(S, nu, d, 10, backend)
    small = run(S_small, nu_small, d, 10, backend)
    np.testing.assert_allclose(lump(big, p), small, rtol=0, atol=1e-12)


def test_ternary_with_identical_fine_and_middle_is_the_binary_model():
    """The paper's check: nu12 = 0, nu13 = nu23 turns the ternary model into the binary one."""
    binary = mm.load_scene("binary")
    ternary = mm.Scene(
        name="ternary-as-binary",
        components=[{"name": "fine"}, {"name": "middle"}, {"name": "coarse"}],
        segregation_rates=[[0, 0, 0.3], [0, 0, 0.3], [0, 0, 0]],
        dispersion=0.2,
        initial_state=[[1, 0, 0, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1, 1]],
        steps=300,
    )
    rb = mm.simulate(binary, store_states=True)
    rt = mm.simulate(ternary, store_states=True)
    np.testing.assert_allclose(lump(rt.states, 0), rb.states, rtol=0, atol=1e-12)
    # the same holds for the literal reference (which uses the same displaceable set)
    ref = reference_run(
        np.array(ternary.initial_state, float), np.array(ternary.segregation_rates), 0.2, 40
    )
    np.testing.assert_allclose(lump(ref, 0), rb.states[:41], rtol=0, atol=1e-12)


def test_literal_fill_set_would_break_the_reduction():
    """Why the fill uses E = {b : sum_{a<b} nu[a,b] > 0}: lifting the middle component too (the
    literal reading of eqs. 14-17) makes the ternary result differ from the binary model."""
    S0 = np.array([[1, 0, 0, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1, 1.0]])
    nu = np.array([[0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.0]])
    literal = np.array([[0.0], [1.0], [1.0]])  # lift middle and coarse
    X = S0.copy()
    for _ in range(300):
        X, _ = step(X, nu, np.array([[0.2]]), literal)
    binary = mm.simulate(mm.load_scene("binary"), steps=300).final_state
    assert np.abs(lump(X, 0) - binary).max() > 0.05


def test_reference_step_handles_cells_with_nothing_coarser():
    # fine over fine: 0/0 in eq. (7) means no segregation, not NaN
    S = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    nu = np.array([[0, 0.3], [0, 0]])
    X = reference_step(S, nu, 0.0)
    assert np.isfinite(X).all()
    np.testing.assert_allclose(X[:, 0], [1.0, 0.0])  # nothing moves across the fine/fine interface
