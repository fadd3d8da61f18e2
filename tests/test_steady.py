"""Direct steady state: agrees with long marching, is a fixed point, keeps volumes; d = 0;
the continuous model; the ``markovmix steady`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import rates, scene_of, states

from markovmix import load_scene
from markovmix.cli import main
from markovmix.engine.kernel import displaceable, step
from markovmix.scene.physical import paper_experiment
from markovmix.solvers.continuous import continuous_rhs
from markovmix.solvers.steady import (
    SteadyStateError,
    interface_flux,
    solve_steady,
    solve_steady_arrays,
    sorted_layering,
)


def march_to_rest(S, nu, d, tol=1e-14, cap=200_000):
    """March the production kernel until one transition changes the state by < tol."""
    E = displaceable(nu).astype(float)[None, :, None]
    dd = np.full((1, 1, 1), d)
    X = S[None].astype(float)
    for k in range(0, cap, 250):
        for _ in range(250):
            X, _ = step(X, nu[None], dd, E)
        Y, _ = step(X, nu[None], dd, E)
        if np.abs(Y - X).max() < tol:
            return X[0], k + 250
    raise AssertionError(f"march did not come to rest in {cap} transitions")


@st.composite
def dispersive_chains(draw):
    n = draw(st.integers(2, 4))
    m = draw(st.integers(2, 10))
    d = draw(st.floats(0.05, 0.5))
    return draw(states(n, m)), draw(rates(n, d)), d


@settings(max_examples=30)
@given(dispersive_chains(), st.sampled_from([0, 200]))
def test_steady_state_agrees_with_long_marching(chain, warmup):
    S0, nu, d = chain
    r = solve_steady_arrays(S0, nu, d, warmup=warmup)
    Sm, _ = march_to_rest(S0, nu, d)
    np.testing.assert_allclose(r.state, Sm, rtol=0, atol=1e-9)
    # a fixed point, with each component's volume and every cell full
    assert r.residual < 1e-12
    np.testing.assert_allclose(r.state.sum(axis=1), S0.sum(axis=1), atol=1e-12)
    np.testing.assert_allclose(r.state.sum(axis=0), 1.0, atol=1e-14)
    assert r.state.min() >= 0.0


def test_interface_flux_is_the_kernel_transfer(rng):
    S = rng.random((4, 9))
    S /= S.sum(axis=0)
    nu = np.triu(rng.random((4, 4)), 1) * 0.3
    d = 0.2
    E = displaceable(nu).astype(float)[:, None]
    G = interface_flux(S, nu, d, E)
    new = S.copy()
    new[:, :-1] -= G
    new[:, 1:] += G
    np.testing.assert_allclose(
        new, step(S[None], nu[None], np.full((1, 1, 1), d), E[None])[0][0], atol=1e-15
    )
    g = interface_flux(S, nu, d, E, stage1=False)
    dS = np.zeros_like(S)
    dS[:, :-1] -= g
    dS[:, 1:] += g
    np.testing.assert_allclose(dS, continuous_rhs(S, nu, d), atol=1e-15)


@pytest.mark.parametrize("name", ["paper-ternary", "paper-experiment", "binary"])
def test_builtin_scenes_match_marching(name):
    scene = load_scene(name)
    S = solve_steady(scene).state
    Sm, k = march_to_rest(
        np.array(scene.initial_state, dtype=float),
        np.array(scene.segregation_rates),
        scene.dispersion,
    )
    np.testing.assert_allclose(S, Sm, atol=1e-12)
    assert k >= 250  # marching needs hundreds of transitions; Newton a few iterations
    assert solve_steady(scene).iterations <= 10


def test_absent_component_stays_absent_and_keeps_its_lift():
    # component 1 has no volume but is displaceable (nu[0][1] > 0): dropping it from the
    # equations must not change who the fill lifts
    S0 = np.array([[1, 1, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 1, 1, 1.0]])
    nu = np.array([[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]])
    r = solve_steady_arrays(S0, nu, 0.2)
    assert np.all(r.state[1] == 0)
    Sm, _ = march_to_rest(S0, nu, 0.2)
    np.testing.assert_allclose(r.state, Sm, atol=1e-12)


def test_d_zero_gives_the_sorted_layering_that_marching_approaches_slowly():
    S0 = np.array([[0.5, 0.5, 0, 0, 0, 0, 0], [0, 0.5, 1, 0.5, 0, 0, 0], [0.5, 0, 0, 0.5, 1, 1, 1]])
    nu = np.array([[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]])
    r = solve_steady_arrays(S0, nu, 0.0)
    assert r.method == "sorted layering (d = 0)"
    # volumes 1, 2, 4 cells' worth: fine at the bottom, middle above it, coarse on top
    expect = np.zeros((3, 7))
    expect[0, 6] = 1.0
    expect[1, 4:6] = 1.0
    expect[2, :4] = 1.0
    np.testing.assert_allclose(r.state, expect, atol=1e-15)
    assert r.residual == 0.0  # an exact fixed point
    # marching approaches it only algebraically (measured: 0.49, 0.093, 0.024 after
    # 10^2, 10^3, 10^4 transitions for the paper's start): never to 1e-9 in practice
    E = displaceable(nu).astype(float)[None, :, None]
    X, dist = S0[None], []
    for k in range(1, 10_001):
        X, _ = step(X, nu[None], np.zeros((1, 1, 1)), E)
        if k in (100, 1000, 10_000):
            dist.append(np.abs(X[0] - expect).max())
    assert dist[0] > dist[1] > dist[2] > 1e-3


def test_sorted_layering_mixes_boundary_cells():
    S = sorted_layering(np.array([0.5, 1.25, 1.25]), 3)
    np.testing.assert_allclose(S, [[0, 0, 0.5], [0, 0.75, 0.5], [1, 0.25, 0]], atol=1e-15)


def test_d_zero_with_a_pair_that_does_not_separate_is_refused():
    S0 = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    nu = np.array([[0, 0.0, 0.3], [0, 0, 0.1], [0, 0, 0]])
    with pytest.raises(SteadyStateError, match=r"nu\[0\]\[1\] between present components 0 and 1"):
        solve_steady_arrays(S0, nu, 0.0)


def test_continuous_steady_state_is_a_zero_of_the_ode_and_the_chain_limit():
    p = paper_experiment(7)
    Sc = solve_steady(p, model="continuous").state
    A, k = p.rates()
    assert np.abs(continuous_rhs(Sc, A, k)).max() < 1e-12 * k
    # the chain's fixed point tends to it at first order in dt (substeps n: dt/n)
    errs = [np.abs(solve_steady(p, substeps=n).state - Sc).max() for n in (4, 8, 16)]
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(order - 1) < 0.1), order
    # a chain scene with the same rates per unit time gives the same continuous steady state
    np.testing.assert_allclose(
        solve_steady(load_scene("paper-experiment"), model="continuous").state, Sc, atol=1e-12
    )


def test_cli_steady_writes_state_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["steady", "paper-ternary", "--output", str(out)]) == 0
    data = json.loads(out.read_text())
    np.testing.assert_allclose(
        data["state"], solve_steady(load_scene("paper-ternary")).state, atol=0
    )
    assert np.array(data["state"]).shape == (3, 7)
    assert "newton" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(
        scene_of(np.eye(3), np.zeros((3, 3)), 0.1)
        .to_json()
        .replace('"dispersion": 0.1', '"dispersion": 0.7')
    )
    out2 = tmp_path / "t.json"
    assert main(["steady", str(bad), "--output", str(out2)]) == 2
    assert "dispersion" in capsys.readouterr().err
    assert not out2.exists()
    assert main(["steady", "paper-ternary", "--output", str(tmp_path / "s.txt")]) == 2
    assert not (tmp_path / "s.txt").exists()


def test_cli_steady_substeps_auto_solves_the_substepped_chain(tmp_path):
    # d = 0.45 with rates 0.3: bound 1.2 > 1, so 'auto' takes 2 substeps of d/2, nu/2
    S0 = np.array([[1, 1, 0, 0], [0, 0, 1, 1.0]])
    scene = scene_of(S0, np.array([[0, 0.3], [0, 0]]), 0.45)
    f = tmp_path / "s.json"
    f.write_text(scene.to_json())
    out = tmp_path / "o.json"
    assert main(["steady", str(f), "--substeps", "auto", "--output", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["substeps"] == 2
    np.testing.assert_allclose(data["state"], solve_steady(scene, substeps=2).state, atol=0)
    Sm, _ = march_to_rest(S0, np.array([[0, 0.15], [0, 0]]), 0.225)
    np.testing.assert_allclose(data["state"], Sm, atol=1e-12)


def test_d_zero_random_scenes_approach_the_sorted_layering(rng):
    """d = 0, all rates positive: a batch of random full states tends to the sorted layering
    (measured for these scenes: largest distance 0.27, 0.043, 0.005 after 10^2, 10^3, 10^4
    transitions; algebraic, not geometric, convergence)."""
    B, n, m = 6, 4, 7
    nu = np.triu(rng.uniform(0.05, 1.0, (B, n, n)), 1)
    from markovmix.engine.kernel import validity_bound

    nu *= np.minimum(1.0, 0.95 / validity_bound(nu, np.zeros(B)))[:, None, None]
    S = rng.random((B, n, m))
    S /= S.sum(axis=1, keepdims=True)
    target = np.stack([solve_steady_arrays(S[i], nu[i], 0.0).state for i in range(B)])
    for i in range(B):
        np.testing.assert_allclose(target[i], sorted_layering(S[i].sum(axis=1), m))
    E = displaceable(nu).astype(float)[..., None]
    X, dist = S.copy(), []
    for k in range(1, 10_001):
        X, _ = step(X, nu, np.zeros((B, 1, 1)), E)
        if k in (100, 1000, 10_000):
            dist.append(np.abs(X - target).max(axis=(1, 2)))
    dist = np.array(dist)
    assert np.all(dist[1] <= dist[0]) and np.all(dist[2] <= dist[1])
    assert dist[2].max() < 0.25 * dist[1].max() < 0.25 * 0.25 * dist[0].max()


# -- slow scenes: the tolerance is relative to the size of the moves --------------------


def _binary_exact(d: float, nu: float, m: int = 7, volume: float = 3.0) -> np.ndarray:
    """Exact steady fine profile of the binary scene. Only the coarse component is
    displaceable, so the fine one's flux is d (a_j - a_{j+1}) + nu a_j (1 - a_{j+1}) with no
    fill term, in the chain and its continuous limit alike; zero flux gives a_j from
    a_{j+1}, and the bottom value is fixed by the fine volume."""
    from scipy.optimize import brentq

    def profile(bottom: float) -> np.ndarray:
        a = [bottom]
        for _ in range(m - 1):
            a.insert(0, d * a[0] / (d + nu * (1 - a[0])))
        return np.array(a)

    return profile(brentq(lambda x: profile(x).sum() - volume, 0.0, 1.0, xtol=1e-17, rtol=1e-15))


@pytest.mark.parametrize("d, nu", [(1e-14, 1e-14), (1e-12, 1e-12), (1e-14, 3e-14), (0.2, 0.3)])
def test_slow_binary_scene_is_solved_not_returned_as_it_started(d, nu):
    """With an absolute tolerance, d = nu = 1e-14 came back as the initial state after 0
    iterations (0.9 away) and 1e-12 was 7.5e-4 off."""
    base = json.loads(load_scene("binary").to_json())
    scene = load_scene(dict(base, dispersion=d, segregation_rates=[[0, nu], [0, 0]]))
    r = solve_steady(scene)
    assert r.method == "newton" and r.iterations > 0
    np.testing.assert_allclose(r.state[0], _binary_exact(d, nu), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.state.sum(axis=0), 1.0, rtol=0, atol=1e-15)


def test_moves_too_small_to_certify_raise():
    base = json.loads(load_scene("binary").to_json())
    scene = load_scene(dict(base, dispersion=1e-300, segregation_rates=[[0, 1e-300], [0, 0]]))
    with pytest.raises(SteadyStateError, match="cannot|certified"):
        solve_steady(scene)
