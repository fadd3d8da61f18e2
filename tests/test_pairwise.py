"""The pairwise-exchange rule: its invariants on both backends, where it equals the
paper's proportional fill and where not, continuity in the rates, validity, steady state.

For every pair ``a < b`` the volume ``nu[a, b] S[a, j] S[b, j+1]`` of ``a`` moves down
across interface ``j`` and the same volume of ``b`` moves up (markovmix.engine.kernel, eq. (4)).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import chains
from test_kernel import lump, split

import markovmix as mm
from markovmix.engine.kernel import displaceable, interface_flux, step, validity_bound
from markovmix.engine.march import Observe, march
from markovmix.errors import MarkovmixError, ValidityError
from markovmix.solvers.continuous import continuous_rhs
from markovmix.solvers.steady import solve_steady, solve_steady_arrays, sorted_layering


def run(S, nu, d, steps, backend, rule="pairwise"):
    r = march(
        S[None],
        nu[None],
        np.array([d]),
        steps,
        observe=Observe(states="all"),
        backend=backend,
        rule=rule,
    )
    return r.states[:, 0]


def lift_of(nu):
    return displaceable(nu).astype(float)[:, None]


@settings(max_examples=40)
@given(chains(), st.integers(1, 12))
def test_invariants_hold(backend, chain, steps):
    S0, nu, d = chain
    X = run(S0, nu, d, steps, backend)
    assert np.abs(X.sum(axis=-1) - S0.sum(axis=-1)).max() <= 1e-12  # volumes conserved
    assert np.abs(X.sum(axis=-2) - 1.0).max() <= 1e-12  # cells full
    # within validity_bound <= 1 (the same bound as the proportional rule's) every
    # fraction stays in [0, 1] to rounding
    assert X.min() >= -1e-15 and X.max() <= 1 + 1e-15


def test_one_stage_flux_sums_to_zero_for_any_faces(rng):
    # eq. (4) is antisymmetric pair by pair, so sum_c G[c, j] = 0 whatever states meet at
    # the interface: the cells stay full without a second stage (and for any reconstruction)
    S = rng.random((5, 9))
    nu = np.triu(rng.random((5, 5)), 1)
    G = interface_flux(S, nu, 0.0, lift_of(nu), rule="pairwise")
    assert np.abs(G.sum(axis=0)).max() < 1e-15


@settings(max_examples=30)
@given(chains(max_n=6, max_m=30), st.data())
def test_identical_neighbours_lump(backend, chain, data):
    S_small, nu_small, d = chain
    p = data.draw(st.integers(0, S_small.shape[0] - 1))
    frac = np.array(
        data.draw(st.lists(st.floats(0, 1), min_size=S_small.shape[1], max_size=S_small.shape[1]))
    )
    nu, S = split(nu_small, S_small, p, frac)
    np.testing.assert_allclose(
        lump(run(S, nu, d, 10, backend), p),
        run(S_small, nu_small, d, 10, backend),
        rtol=0,
        atol=1e-12,
    )


@settings(max_examples=20)
@given(chains(min_n=2, max_n=6, max_m=80), st.integers(1, 30))
def test_backends_agree(chain, steps):
    S0, nu, d = chain
    a = march(
        S0[None],
        nu[None],
        np.array([d]),
        steps,
        backend="numpy",
        rule="pairwise",
        observe=Observe(states=[0, steps // 2, steps]),
    )
    b = march(
        S0[None],
        nu[None],
        np.array([d]),
        steps,
        backend="numba",
        rule="pairwise",
        observe=Observe(states=[0, steps // 2, steps]),
    )
    for x, y in ((a.final, b.final), (a.sigma, b.sigma), (a.states, b.states)):
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-13)


def test_backends_agree_on_a_batch_with_substeps_and_layers(rng):
    B, n, m = 12, 4, 120  # more cells than a block of the proportional sweep
    S = rng.random((B, n, m))
    S /= S.sum(axis=1, keepdims=True)
    nu = np.triu(rng.random((B, n, n)), 1) * 0.6
    d = rng.random(B) * 0.3
    kw = dict(substeps=2, observe=Observe(states=[0, 3, 40], layers=12), rule="pairwise")
    a = march(S, nu, d, 40, backend="numpy", **kw)
    b = march(S, nu, d, 40, backend="numba", **kw)
    np.testing.assert_allclose(b.final, a.final, rtol=0, atol=1e-13)
    np.testing.assert_allclose(b.sigma, a.sigma, rtol=0, atol=1e-13)
    np.testing.assert_allclose(b.states, a.states, rtol=0, atol=1e-13)


def test_violation_is_the_same_on_both_backends():
    # beyond the bound: 2d + nu[0][1] + 0 = 1.3 for component 0 meeting pure 1 below it
    S0 = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    nu = np.array([[0.0, 0.9], [0.0, 0.0]])
    assert float(validity_bound(nu, 0.2, "pairwise")) == pytest.approx(1.3)
    errs = []
    for backend in ("numpy", "numba"):
        with pytest.raises(ValidityError) as e:
            march(S0[None], nu[None], np.array([0.2]), 5, backend=backend, rule="pairwise")
        errs.append((e.value.transition, e.value.cell, e.value.component, e.value.value))
    assert errs[0][:3] == errs[1][:3]
    assert errs[0][3] == pytest.approx(errs[1][3], abs=1e-15) and errs[0][3] < 0


def test_bound_is_sharp_for_three_cells():
    # the stay probability of the middle cell is 1 - 2d - nu[0][1] S1(below) - 0 and of
    # component 1 in it 1 - 2d - nu[0][1] S0(above): both reach 0 at the bound
    nu = np.array([[0.0, 0.6], [0.0, 0.0]])
    d = 0.2
    assert float(validity_bound(nu, d, "pairwise")) == pytest.approx(1.0)
    S = np.array([[1.0, 0.5, 0.0], [0.0, 0.5, 1.0]])
    X, bad = step(S, nu, d, lift_of(nu), check=True, rule="pairwise")
    assert bad is None and X.min() >= -1e-15
    _, bad = step(S, nu * 1.01, d, lift_of(nu), check=True, rule="pairwise")
    assert bad is not None and bad.what == "diagonal"


def test_two_components_equal_the_proportional_rule_step_for_step(rng):
    # for N = 2 the fill can lift only the one rising component, exactly the volume that
    # sank: the two rules are the same transition (measured: 2.2e-16 over 200 random scenes)
    worst = 0.0
    for _ in range(50):
        m = int(rng.integers(2, 30))
        S = rng.random((2, m))
        S /= S.sum(axis=0)
        nu = np.array([[0.0, 0.5 * rng.random()], [0.0, 0.0]])
        d = 0.25 * rng.random()
        a, _ = step(S, nu, d, lift_of(nu))
        b, _ = step(S, nu, d, lift_of(nu), rule="pairwise")
        worst = max(worst, float(np.abs(a - b).max()))
        rp = continuous_rhs(S, nu, d)
        rq = continuous_rhs(S, nu, d, rule="pairwise")
        worst = max(worst, float(np.abs(rp - rq).max()))
    assert worst < 1e-15


def test_three_components_differ_from_the_proportional_rule():
    # paper-ternary: the fill lifts middle and fine in proportion to their content, the
    # pairwise rule in proportion to what sank into each (measured 0.027 after one
    # transition, 0.081 at most over the 300)
    sc = mm.load_scene("paper-ternary")
    a = mm.simulate(sc, store_states=True).states
    b = mm.simulate(sc.replace(rule="pairwise"), store_states=True).states
    assert 0.02 < np.abs(a[1] - b[1]).max() < 0.04
    assert 0.07 < np.abs(a - b).max() < 0.09


@pytest.mark.parametrize("pair", [(0, 1), (1, 2)])
def test_continuous_in_the_rates(pair):
    # a rate from 0 to 1e-12 changes the pairwise run by O(1e-12) (measured 8e-13 and
    # 2.7e-12 after 300 transitions); the proportional fill jumps by 0.15 when nu[0][1]
    # leaves 0, because the middle component becomes displaceable
    sc = mm.load_scene("paper-ternary")
    S0 = np.array(sc.initial_state)
    out = {}
    for rule in ("proportional", "pairwise"):
        X = []
        for eps in (0.0, 1e-12):
            nu = np.array(sc.segregation_rates)
            nu[pair] = eps
            X.append(
                march(
                    S0[None],
                    nu[None],
                    np.array([sc.dispersion]),
                    sc.steps,
                    observe=Observe(sigma=False),
                    rule=rule,
                ).final[0]
            )
        out[rule] = float(np.abs(X[0] - X[1]).max())
    assert out["pairwise"] < 1e-11
    if pair == (0, 1):
        assert out["proportional"] > 0.1


def test_d0_separates_only_pairs_with_a_rate(backend):
    # without dispersion the pairwise rule moves c only in exchange with a partner of
    # positive rate: 0 above 1 with nu[0][1] = 0 stays put, although 0 would sink into 2
    nu = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.3], [0.0, 0.0, 0.0]])
    S0 = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(run(S0, nu, 0.0, 50, backend)[-1], S0)
    # and the sorted layering is a fixed point, exactly
    S = sorted_layering(np.array([1.5, 1.0, 1.5]), 4)
    nu[0, 1] = 0.2
    np.testing.assert_allclose(run(S, nu, 0.0, 50, backend)[-1], S, rtol=0, atol=1e-16)


def test_d0_inverts_a_layered_start(backend):
    n, thick = 3, (2, 1, 2)
    m = sum(thick)
    nu = np.array([[0.0, 0.3, 0.3], [0.0, 0.0, 0.3], [0.0, 0.0, 0.0]])
    S0 = np.zeros((n, m))
    edges = np.cumsum([0, *thick])
    for a in range(n):  # component 0 (sinks most) on top
        S0[a, edges[a] : edges[a + 1]] = 1.0
    X = run(S0, nu, 0.0, 3000, backend)[-1]
    np.testing.assert_allclose(X, sorted_layering(np.array(thick, float), m), atol=0.05)


def test_muscl_steady_state_of_the_pairwise_rule():
    # the second-order scheme with the pairwise flux: a zero of its rate, volumes kept,
    # close to the upwind one at 7 cells (measured 0.060 apart; the upwind numerical
    # diffusion V dx / 2 is comparable with D there) and within [0, 1]
    from markovmix.solvers.continuous import interface_rate

    sc = mm.load_scene("paper-ternary").replace(rule="pairwise")
    r = solve_steady(sc, model="continuous", scheme="muscl")
    nu = np.array(sc.segregation_rates)
    g = interface_rate(r.state, nu, sc.dispersion, lift_of(nu), "pairwise", "muscl")
    assert np.abs(g).max() < 1e-14 and r.state.min() >= 0
    np.testing.assert_allclose(
        r.state.sum(axis=1), np.array(sc.initial_state).sum(axis=1), atol=1e-12
    )
    up = solve_steady(sc, model="continuous").state
    assert 0.01 < np.abs(r.state - up).max() < 0.1


@pytest.mark.parametrize("model", ["chain", "continuous"])
def test_steady_state_is_a_zero_of_the_pairwise_flux(model):
    sc = mm.load_scene("paper-ternary").replace(rule="pairwise")
    r = solve_steady(sc, model=model)
    nu = np.array(sc.segregation_rates)
    G = interface_flux(
        r.state, nu, sc.dispersion, lift_of(nu), stage1=model == "chain", rule="pairwise"
    )
    assert np.abs(G).max() < 1e-14
    np.testing.assert_allclose(
        r.state.sum(axis=1), np.array(sc.initial_state).sum(axis=1), atol=1e-12
    )
    # and it is where the march goes (slowest mode: 1e-10 after 20 000 transitions)
    if model == "chain":
        X = march(
            np.array(sc.initial_state)[None],
            nu[None],
            np.array([sc.dispersion]),
            20_000,
            observe=Observe(sigma=False),
            rule="pairwise",
        ).final[0]
        np.testing.assert_allclose(X, r.state, atol=1e-9)
    # different from the proportional rule's
    assert (
        np.abs(r.state - solve_steady(mm.load_scene("paper-ternary"), model=model).state).max()
        > 1e-2
    )


def test_a_pairwise_result_says_so():
    sc = mm.load_scene("binary")
    assert not any("rule" in n for n in mm.simulate(sc, steps=3).notes)
    r = mm.simulate(sc.replace(rule="pairwise"), steps=3)
    assert "pairwise exchange rule, not the paper's" in r.summary()


def test_rule_field_and_bad_rules():
    sc = mm.load_scene("binary")
    assert sc.rule == "proportional"
    with pytest.raises(ValidationError, match="'proportional' or 'pairwise'"):
        sc.replace(rule="both")
    with pytest.raises(MarkovmixError, match="rule is 'both'"):
        march(np.ones((1, 1, 3)), np.zeros((1, 1, 1)), np.zeros(1), 1, rule="both")
    with pytest.raises(MarkovmixError, match="one rule"):
        mm.simulate_batch([sc, sc.replace(rule="pairwise")])
    with pytest.raises(MarkovmixError, match="rule is 'x'"):
        solve_steady_arrays(np.ones((1, 3)), np.zeros((1, 1)), 0.1, rule="x")
    # a physical scene carries its rule to the chain
    ph = mm.paper_experiment(7).replace(rule="pairwise")
    assert ph.to_scene().rule == "pairwise"


def test_fitting_uses_the_scenes_rule():
    # noiseless synthetic profiles of the pairwise rule (paper's experiment, 10..100
    # transitions): the pairwise model recovers the rates, the proportional one cannot
    # (measured rms misfit 0.0113 in volume fraction; 0.0061 the other way round)
    from markovmix import fit, synthesize

    base = mm.load_scene("paper-experiment")
    truth = base.replace(rule="pairwise")
    data = synthesize(
        truth, [10, 20, 50, 100], sd=0.0, seed=np.random.default_rng(7), with_sd=False
    )
    free = ["dispersion", "segregation_rates"]
    same = fit(truth, data, free)
    for name, value in same.parameters.items():
        assert value == pytest.approx(
            dict(
                dispersion=0.2,
                **{
                    "segregation_rates[0][1]": 0.21,
                    "segregation_rates[0][2]": 0.295,
                    "segregation_rates[1][2]": 0.11,
                },
            )[name],
            abs=1e-8,
        )
    other = fit(base, data, free)
    assert 0.009 < other.residual_norm / np.sqrt(other.n_points) < 0.014
