"""Continuous-time limit: the ODE right-hand side, its Jacobian pattern, the solvers,
and first-order convergence of the chain to it as dt -> 0 at fixed cells."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import chains, states

from markovmix import MarkovmixError, load_scene, simulate
from markovmix.engine.kernel import displaceable, step
from markovmix.engine.march import layer_average
from markovmix.fitting.experiments import layer_weights
from markovmix.scene.physical import paper_experiment
from markovmix.solvers.continuous import (
    continuous_rhs,
    integrate,
    interval_average,
    jacobian_sparsity,
    solve_continuous,
)


@settings(max_examples=50)
@given(chains(max_n=5, max_m=20))
def test_rhs_conserves_volume_and_keeps_cells_full(chain):
    S, nu, d = chain
    dS = continuous_rhs(S, nu, d)
    scale = 1.0 + nu.sum() + d
    np.testing.assert_allclose(dS.sum(axis=1), 0.0, atol=1e-13 * scale * S.shape[1])
    np.testing.assert_allclose(dS.sum(axis=0), 0.0, atol=1e-13 * scale * S.shape[0])


def _no_near_empty(chain, floor=1e-2):
    """Drop fractions below ``floor``. One transition is a rational function of h whose
    denominator is the displaceable supply of a cell, so its Taylor series in h converges only
    for h below ~ that supply: a 1e-12 entry puts h = 1e-3 far outside it, and "halving h halves
    the error" is then not a property of the model at that h."""
    S, A, k = chain
    S = np.where(S < floor, 0.0, S)
    for j in np.flatnonzero(S.sum(axis=0) == 0):
        S[-1, j] = 1.0
    return S / S.sum(axis=0), A, k


@settings(max_examples=30)
@given(chains(max_n=5, max_m=15, tiny=False).map(_no_near_empty))
def test_rhs_is_the_dt_to_zero_limit_of_one_transition(chain):
    """(step(S; d = k h, nu = A h) - S) / h = rhs(S) + O(h): the chain's local error is O(h^2)."""
    S, A, k = chain
    E = displaceable(A).astype(float)[:, None]
    rhs = continuous_rhs(S, A, k)
    errs = []
    for h in (1e-4, 5e-5):
        S1, _ = step(S[None], A[None] * h, np.full((1, 1, 1), k * h), E[None])
        errs.append(np.abs((S1[0] - S) / h - rhs).max())
    # the difference is c2 h + c3 h^2 (+ rounding ~1e-16/h, far below the 1e-9 slack): halving h
    # halves it up to a relative c3 h / (4 c2). The slack of 1 % at h = 1e-4 admits |c3/c2| up
    # to ~400; the example that failed a 0.1 % slack at h = 1e-3 had |c3/c2| ~ 2.
    assert errs[1] <= 0.5 * errs[0] * (1 + 1e-2) + 1e-9


def test_jacobian_pattern_covers_the_dense_jacobian(rng):
    n, m = 3, 6
    S = rng.random((n, m))
    S /= S.sum(axis=0)
    A = np.triu(rng.random((n, n)), 1)
    k = 0.3
    pattern = jacobian_sparsity(n, m).toarray() != 0
    y0 = S.T.reshape(-1)
    J = np.zeros((n * m, n * m))
    for c in range(n * m):
        e = np.zeros(n * m)
        e[c] = 1e-7
        f = lambda y: continuous_rhs(y.reshape(m, n).T, A, k).T.reshape(-1)  # noqa: E731
        J[:, c] = (f(y0 + e) - f(y0 - e)) / 2e-7
    assert np.all(pattern[np.abs(J) > 1e-9])
    assert pattern.sum() == n * n * (3 * m - 2)  # block tridiagonal, bandwidth 2n - 1


@pytest.fixture(scope="module")
def reference():
    """Paper experiment at 7 cells over 2 min, integrated very tightly."""
    p = paper_experiment(7, duration=2.0)
    return p, solve_continuous(
        p, integrator="LSODA", rtol=1e-11, atol=1e-13, t_eval=[0.0, 1.0, 2.0]
    )


@pytest.mark.parametrize("integrator", ["BDF", "Radau", "LSODA"])
def test_stiff_solvers_agree_and_tolerance_controls_error(reference, integrator):
    p, ref = reference
    errs = []
    for rtol in (1e-4, 1e-8):
        r = solve_continuous(p, integrator=integrator, rtol=rtol, atol=rtol * 1e-2, t_eval=ref.time)
        errs.append(np.abs(r.states - ref.states).max())
        assert r.nfev > 0 and r.states.shape == (3, 3, 7)
    assert errs[1] < 1e-6
    assert errs[1] < errs[0]
    np.testing.assert_allclose(ref.states[-1].sum(axis=1), [1.0, 2.0, 4.0], rtol=1e-12)


def test_chain_converges_to_the_ode_at_first_order_in_dt(reference):
    """Substeps n split each 0.1 min transition into n of dt/n: error = C dt + O(dt^2).

    Measured (n = 8..64): orders 1.008, 1.004, 1.002, so the observed order is 1 up to the
    O(dt) correction of the next term; 0.05 is ten times the deviation seen at n = 16.
    """
    p, ref = reference
    scene = p.to_scene()
    errs = []
    for n in (8, 16, 32, 64):
        res = simulate(scene, steps=20, substeps=n)
        errs.append(np.abs(res.final_state - ref.final_state).max())
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(order - 1.0) < 0.05), order
    assert errs[-1] < 2e-4


def test_chain_scene_with_transition_duration_gives_the_same_ode():
    chain = load_scene("paper-experiment")
    a = solve_continuous(chain, integrator="LSODA", rtol=1e-9, atol=1e-11)
    b = solve_continuous(
        paper_experiment(7), integrator="LSODA", rtol=1e-9, atol=1e-11, t_eval=a.time
    )
    assert a.time.size == 101 and a.time[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(a.states, b.states, atol=1e-8)
    # the continuum optimum is near the chain's (2 min at dt = 0.1 min, an O(dt) shift)
    chain_run = simulate(chain)
    assert abs(a.optimum_time["mixture"] - chain_run.optimum_time["mixture"]) <= 0.3
    assert chain_run.optimum_time["mixture"] == chain_run.time[20]  # optimum after 20
    assert set(a.optimum_time["components"]) == {"fine", "middle", "coarse"}
    d = a.to_dict()
    assert d["solver"]["integrator"] == "LSODA" and len(d["sigma_mixture"]) == 101
    assert (d["kind"], d["status"], d["optimum_method"]) == ("continuous run", "ok", "parabola")


def test_bad_solver_input_is_refused():
    chain = load_scene("paper-ternary")  # no transition duration
    with pytest.raises(MarkovmixError, match="no transition_duration"):
        solve_continuous(chain)
    p = paper_experiment(7)
    with pytest.raises(MarkovmixError, match="integrator is 'RK45'"):
        solve_continuous(p, integrator="RK45")
    with pytest.raises(MarkovmixError, match="rtol is -1"):
        solve_continuous(p, rtol=-1)
    with pytest.raises(MarkovmixError, match="increasing"):
        integrate(p.profile(), *p.rates(), t_eval=np.array([1.0, 0.5]), rule=p.rule)


# -- averages over depth intervals that need not fall on cell faces --------------------


@st.composite
def profile_and_partition(draw):
    """A full state of 1-4 components on 1-40 cells and a partition of the bed (height
    0.5-20) into 1-8 intervals cut at arbitrary depths."""
    n, m = draw(st.integers(1, 4)), draw(st.integers(1, 40))
    S = draw(states(n, m, tiny=False))
    H = draw(st.floats(0.5, 20.0))
    cuts = draw(st.lists(st.floats(0.001, 0.999), max_size=7, unique=True))
    edges = np.concatenate([[0.0], np.sort(cuts), [1.0]]) * H
    edges = edges[np.concatenate([[True], np.diff(edges) > 1e-9 * H])]
    edges[-1] = H
    return S, H, edges


@settings(max_examples=200)
@given(profile_and_partition())
def test_interval_averages_keep_volumes_full_intervals_and_bounds(case):
    S, H, edges = case
    dx = H / S.shape[1]
    avg = interval_average(S, H, edges[:-1], edges[1:])
    # intervals that partition the bed hold each component's volume: each cell's linear
    # profile integrates to its fraction (rounding only: a few ulp per cell)
    np.testing.assert_allclose(avg @ np.diff(edges), S.sum(axis=1) * dx, atol=1e-13 * H)
    # the slopes of a cell sum to 0 over its components, so every interval is full
    np.testing.assert_allclose(avg.sum(axis=0), 1.0, atol=1e-13)
    # the common slope factor keeps each cell's profile, hence every average, in [0, 1]
    # (to rounding)
    assert avg.min() >= -1e-15 and avg.max() <= 1 + 1e-15


def test_interval_averages_on_cell_faces_are_block_averages():
    rng = np.random.default_rng(7)
    S = rng.dirichlet(np.ones(3), size=(2, 35)).transpose(0, 2, 1)  # (2, 3, 35)
    e = np.arange(8.0)
    np.testing.assert_allclose(interval_average(S, 7.0, e[:-1], e[1:]), layer_average(S, 7))


def test_interval_averages_are_exact_for_a_linear_profile():
    # cell averages of 0.2 + 0.06 z are its values at the centres; the central (and
    # one-sided, at the ends) differences give its slope exactly, in any cut cell
    m, H = 13, 10.0
    z = (np.arange(m) + 0.5) * H / m
    S = np.stack([0.2 + 0.06 * z, 0.8 - 0.06 * z])
    top, bottom = np.array([0.0, 0.31, 2.5, 7.77, 9.9]), np.array([0.4, 5.0, 2.6, 10.0, 10.0])
    np.testing.assert_allclose(
        interval_average(S, H, top, bottom)[0], 0.2 + 0.03 * (top + bottom), rtol=1e-14
    )


def test_interval_averages_are_third_order_where_the_cell_average_is_second():
    # exact cell averages of 0.5 + 0.3 sin z on 9 .. 144 cells (no face on the 1 cm
    # layers' inner boundaries but at 36, 72 and 144 cells), averaged over 1 cm layers:
    # measured error / dx^3 = 0.0063, 0.0054, 0.0027, 0.0032, 0.0040 with the linear
    # profile; a cut cell's fraction times its part (the fits' layer_weights) gives
    # 0.017 .. 8e-5 (error / dx^2 about 0.03), 5.7, 17, 62, 100 and 182 times larger
    H = 7.0
    top = np.arange(7.0)
    bottom = top + 1

    def primitive(z):
        return 0.5 * z - 0.3 * np.cos(z)

    exact = primitive(bottom) - primitive(top)
    for m in (9, 18, 36, 72, 144):
        e = np.linspace(0.0, H, m + 1)
        s = (primitive(e[1:]) - primitive(e[:-1])) / (H / m)
        S = np.stack([s, 1 - s])
        dx = H / m
        err = np.abs(interval_average(S, H, top, bottom)[0] - exact).max()
        piecewise = np.abs(s @ layer_weights(top, bottom, H, m).T - exact).max()
        assert err < 0.01 * dx**3
        assert piecewise > 5 * err


def test_interval_average_refuses_bad_intervals():
    S = np.full((2, 4), 0.5)
    for top, bottom in (([0.0], [5.0]), ([1.0], [1.0]), ([-0.1], [1.0]), ([0.0, 1.0], [1.0])):
        with pytest.raises(MarkovmixError, match="0 <= top < bottom <= height"):
            interval_average(S, 4.0, top, bottom)
