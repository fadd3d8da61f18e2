"""The engine: the compiled backend against the numpy oracle, observation, backend choice.

The numba backend is a second implementation of the transition (a blocked sweep that
applies the rebalance lazily, :mod:`markovmix.engine.compiled`); the numpy backend is the
readable one. They must agree to 1e-13 on everything a run returns. The property tests of
the model itself (conservation, full cells, bounds, the literal reference, lumping,
d = 0, long runs, hard cases) run on both backends through the ``backend`` fixture.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import chains, rates, states

import markovmix as mm
from markovmix.engine import march as engine
from markovmix.engine.compiled import BLOCK, SMALL
from markovmix.engine.march import Observe, march

AGREE = 1e-13


def both(S0, nu, d, steps, **kw):
    """The same march on both backends."""
    a = march(S0, nu, d, steps, backend="numpy", **kw)
    b = march(S0, nu, d, steps, backend="numba", **kw)
    assert (a.backend, b.backend) == ("numpy", "numba")
    return a, b


def assert_agree(a, b):
    np.testing.assert_allclose(b.final, a.final, rtol=0, atol=AGREE)
    if a.sigma is not None:
        np.testing.assert_allclose(b.sigma, a.sigma, rtol=0, atol=AGREE)
    if a.states is not None:
        np.testing.assert_array_equal(b.state_steps, a.state_steps)
        np.testing.assert_allclose(b.states, a.states, rtol=0, atol=AGREE)


@given(chains(), st.integers(0, 40), st.integers(1, 3))
def test_backends_agree_on_random_scenes(chain, steps, substeps):
    S0, nu, d = chain
    a, b = both(
        S0[None], nu[None], np.array([d]), steps, substeps=substeps, observe=Observe(states="all")
    )
    assert_agree(a, b)


@settings(max_examples=20)
@given(st.integers(1, 5), st.integers(1, 12), st.integers(1, 40), st.data())
def test_backends_agree_on_batches(n, m, batch, data):
    # a batch of 40 scenes of 12 cells is not yet threaded; see the next test for that
    ds = [data.draw(st.floats(0, 0.5)) for _ in range(batch)]
    nus = np.stack([data.draw(rates(n, d)) for d in ds])
    S0 = np.stack([data.draw(states(n, m)) for _ in range(batch)])
    a, b = both(S0, nus, np.array(ds), 25, observe=Observe(states=(0, 7, 25)))
    assert_agree(a, b)


def test_backends_agree_on_a_threaded_batch(rng):
    B, n, m = 256, 3, 24  # large enough for the threaded path (engine.march)
    S0 = rng.random((B, n, m)) ** 4
    S0 /= S0.sum(axis=1, keepdims=True)
    nu = np.triu(rng.random((B, n, n)), 1) * 0.25
    d = rng.random(B) * 0.25
    assert mm.validity_bound(nu, d).max() <= 1
    a, b = both(S0, nu, d, 60)
    assert_agree(a, b)


@pytest.mark.parametrize(
    "m", [SMALL, SMALL + 1, BLOCK, BLOCK + 1, BLOCK + 2, BLOCK + 3, 3 * BLOCK + 7]
)
def test_blocked_sweep_agrees_at_block_edges(m, rng):
    """Scenes above SMALL cells take the blocked sweep: every block boundary must carry the
    flux and the rebalance exactly as the one-block path does."""
    n = 4
    S0 = rng.random((1, n, m)) ** 3
    S0[0, 1, m // 3 : m // 2] = 0.0  # a zero stretch crossing blocks
    S0 /= S0.sum(axis=1, keepdims=True)
    nu = np.triu(rng.random((1, n, n)), 1) * 0.25
    a, b = both(S0, nu, np.array([0.2]), 30, observe=Observe(states=(0, 1, 29, 30)))
    assert_agree(a, b)


@pytest.mark.parametrize("layers", [1, 3, 7])
def test_layer_observation_agrees_and_averages_the_cells(layers, rng):
    m = 21
    S0 = rng.random((2, 3, m))
    S0 /= S0.sum(axis=1, keepdims=True)
    nu = np.triu(rng.random((2, 3, 3)), 1) * 0.3
    obs = Observe(states=(0, 5, 40), layers=layers)
    a, b = both(S0, nu, np.array([0.1, 0.3]), 40, observe=obs)
    assert_agree(a, b)
    assert a.states.shape == (3, 2, 3, layers)
    full = march(
        S0, nu, np.array([0.1, 0.3]), 40, backend="numpy", observe=Observe(states=(0, 5, 40))
    )
    blocks = engine.layer_average(full.states, layers)
    np.testing.assert_allclose(a.states, blocks, rtol=0, atol=1e-15)
    # sigma of the layer averages: the sigma of the averaged states
    np.testing.assert_allclose(a.sigma[[0, 5, 40]], np.std(blocks, axis=-1), rtol=0, atol=1e-15)


def test_nothing_is_stored_that_was_not_asked_for():
    c = mm.compile_scene(mm.load_scene("paper-ternary"))
    for backend in ("numpy", "numba"):
        r = march(
            c.state[None],
            c.nu[None],
            np.array([c.d]),
            50,
            observe=Observe(sigma=False),
            backend=backend,
        )
        assert r.sigma is None and r.states is None and r.state_steps.size == 0
        r = march(
            c.state[None],
            c.nu[None],
            np.array([c.d]),
            50,
            observe=Observe(sigma=False, states=[50, 10, 10]),
            backend=backend,
        )
        assert r.sigma is None
        assert r.state_steps.tolist() == [10, 50] and r.states.shape == (2, 1, 3, 7)
        np.testing.assert_array_equal(r.states[-1], r.final)


def test_bad_observations_are_refused():
    S0 = np.ones((1, 1, 6))
    with pytest.raises(mm.MarkovmixError, match="multiple"):
        march(S0, np.zeros((1, 1, 1)), np.array([0.1]), 3, observe=Observe(layers=4))
    with pytest.raises(mm.MarkovmixError, match="between 0 and steps = 3"):
        march(S0, np.zeros((1, 1, 1)), np.array([0.1]), 3, observe=Observe(states=[4]))
    with pytest.raises(mm.MarkovmixError, match="backend is 'fast'"):
        march(S0, np.zeros((1, 1, 1)), np.array([0.1]), 3, backend="fast")


# -- validity: the compiled check reports what the numpy check reports --------------------


def outside(rng, n, m, d, scale):
    nu = np.triu(rng.random((n, n)), 1) * scale
    S = rng.random((n, m)) ** 3
    return S / S.sum(axis=0), nu, d


def first_violation(S, nu, d, backend):
    try:
        march(
            S[None],
            nu[None],
            np.array([d]),
            200,
            check=True,
            backend=backend,
            names=[f"c{a}" for a in range(S.shape[0])],
        )
    except mm.ValidityError as exc:
        return exc
    return None


def scene_outside(seed, kind):
    """A random scene outside the validity bound: ``"diagonal"``, with rates large enough
    for a negative stay probability; ``"fill"``, with valid matrices (2d + max rate <= 1)
    but a fill that can take more than the cell below holds."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 6)), int(rng.integers(2, 70))
    if kind == "diagonal":
        return outside(rng, n, m, float(rng.uniform(0, 0.45)), float(rng.uniform(0.8, 2.5)))
    d = float(rng.uniform(0, 0.1))
    nu = np.minimum(np.triu(rng.uniform(0.2, 1, (n, n)), 1), 1 - 2 * d)
    S = rng.random((n, m)) ** 6
    return S / S.sum(axis=0), nu, d


@pytest.mark.parametrize("kind", ["diagonal", "fill"])
def test_validity_errors_are_the_same_on_both_backends(kind):
    raised = 0
    for seed in range(24):
        S, nu, d = scene_outside(seed, kind)
        a, b = (first_violation(S, nu, d, backend) for backend in ("numpy", "numba"))
        if a is None:  # a scene outside the bound need not leave the region: then neither does
            assert b is None, seed
            continue
        raised += 1
        assert b is not None, seed
        assert (a.transition, a.cell, a.component, a.batch) == (
            b.transition,
            b.cell,
            b.component,
            b.batch,
        ), seed
        assert b.value == pytest.approx(a.value, abs=1e-12)
        assert (
            str(a).split(" is ")[0].split(" a fraction of ")[0]
            == str(b).split(" is ")[0].split(" a fraction of ")[0]
        )
        assert kind in str(a) or (kind == "diagonal" and "stay probability" in str(a))
    assert raised >= 5  # the comparison was made, not skipped


def batch_with_a_bad_last_scene(rng):
    """Two scenes inside the validity bound and, last, one that leaves the region."""
    good = outside(rng, 3, 7, 0.1, 0.1)
    bad = outside(rng, 3, 7, 0.4, 1.0)
    return tuple(np.stack([good[i], good[i], bad[i]]) for i in range(3))


def test_validity_error_names_the_scene_of_a_batch(rng):
    S, nu, d = batch_with_a_bad_last_scene(rng)
    for backend in ("numpy", "numba"):
        with pytest.raises(mm.ValidityError, match="scene 2 of the batch") as exc:
            march(S, nu, d, 50, backend=backend)
        assert exc.value.batch == 2


def test_per_scene_check_flags_check_the_flagged_scenes(rng):
    # a caller that knows each scene's bound passes the flags itself; the scenes flagged
    # are checked as the engine's own bound would have them checked
    S, nu, d = batch_with_a_bad_last_scene(rng)
    for backend in ("numpy", "numba"):
        with pytest.raises(mm.ValidityError, match="scene 2 of the batch"):
            march(S, nu, d, 50, check=np.array([False, False, True]), backend=backend)
        # flagged nowhere: run unchecked, as check=False runs it (one transition: the
        # bad scene's fractions leave [0, 1] but stay finite)
        with pytest.raises(mm.ValidityError):
            march(S, nu, d, 1, check=True, backend=backend)
        unchecked = march(S, nu, d, 1, check=np.zeros(3, dtype=bool), backend=backend)
        same = march(S, nu, d, 1, check=False, backend=backend)
        assert unchecked.final.min() < 0
        np.testing.assert_array_equal(unchecked.final, same.final)
        with pytest.raises(mm.MarkovmixError, match="2 flags for a batch of 3"):
            march(S, nu, d, 5, check=np.array([True, False]), backend=backend)


# -- choosing a backend ---------------------------------------------------------------------


def test_auto_takes_numpy_for_a_short_run_in_a_fresh_process():
    code = (
        "import markovmix as mm; r = mm.simulate(mm.load_scene('paper-ternary')); "
        "import sys; print(r.backend, 'markovmix.engine.compiled' in sys.modules, "
        "'numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["numpy", "False", "False"]  # numba is not even imported


def test_auto_takes_numba_for_a_long_run():
    from markovmix.engine import backend as _backend

    r = mm.simulate(mm.load_scene("paper-ternary"), steps=40_000)
    assert r.backend == "numba"
    assert _backend.estimated_numpy_seconds(1, 3, 7, 40_000) >= _backend.LOAD_SECONDS


def test_without_numba_everything_runs_on_numpy_with_one_note():
    code = """
import sys
sys.modules["numba"] = None  # any import of numba now fails
import markovmix as mm
scene = mm.load_scene("paper-ternary")
r = mm.simulate(scene, steps=20000)
print(r.backend, r.optimum_mixture, len([n for n in r.notes if "numba" in n]))
try:
    mm.simulate(scene, backend="numba")
except mm.MarkovmixError as exc:
    print("refused:", exc)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert out[0] == "numpy 20 1"
    assert out[1].startswith("refused: backend 'numba'") and "install numba" in out[1]


@pytest.mark.slow
def test_compiled_code_is_cached_for_the_next_process():
    code = (
        "import markovmix as mm; from markovmix.engine import compiled as c; "
        "mm.simulate(mm.load_scene('binary'), backend='numba'); "
        "print(sum(c.run_serial.stats.cache_hits.values()), "
        "sum(c.run_serial.stats.cache_misses.values()))"
    )
    run = [sys.executable, "-c", code]
    subprocess.run(run, capture_output=True, check=True)  # compiles if nothing was cached
    hits, misses = subprocess.run(run, capture_output=True, text=True, check=True).stdout.split()
    assert (hits, misses) == ("1", "0")


def test_result_and_json_record_the_backend(tmp_path):
    from markovmix.cli import main

    for backend in ("numpy", "numba"):
        out = tmp_path / f"{backend}.json"
        assert (
            main(["run", "paper-ternary", "--backend", backend, "--output", str(out), "--quiet"])
            == 0
        )
        import json

        assert json.loads(out.read_text())["backend"] == backend


def test_simulate_agrees_across_backends_on_the_paper_case():
    scene = mm.load_scene("paper-ternary")
    a = mm.simulate(scene, backend="numpy", store_states=True)
    b = mm.simulate(scene, backend="numba", store_states=True)
    np.testing.assert_allclose(b.states, a.states, rtol=0, atol=AGREE)
    np.testing.assert_allclose(b.sigma, a.sigma, rtol=0, atol=AGREE)
    assert (
        a.optimum
        == b.optimum
        == {"mixture": 20, "components": {"fine": 12, "middle": 41, "coarse": 21}}
    )


def test_the_loop_over_transitions_counts_no_references():
    # Reference counting in the loop over transitions cost half the time of a paper-size
    # run; only the functions that allocate (the scene's work arrays, the batch loops) may
    # count references. Structural, not timed: a speed regression would otherwise be silent.
    from numba.core.registry import CPUDispatcher

    from markovmix.engine import compiled as c

    counting = {"_work", "run_serial", "run_parallel", "measure_optima"}
    compiled = {n: f for n, f in vars(c).items() if isinstance(f, CPUDispatcher)}
    assert {"_transitions", "_sweep", "_sweep_pairwise", "_finish"} <= set(compiled)
    for name, f in compiled.items():
        if f.targetoptions.get("inline") != "always":  # inlined: counts as its caller does
            assert f.targetoptions.get("_nrt", True) == (name in counting), name


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("check", [False, True])
def test_every_component_count_of_the_small_sweep_agrees(n, check, rng):
    # the small sweep is compiled apart for N = 2 and N = 3 (constants, so that its loops
    # over components unroll) and for any other N; a checked run takes other branches
    S = rng.dirichlet(np.ones(n), size=(4, 7)).transpose(0, 2, 1)
    nu = np.triu(rng.uniform(0, 0.2, (4, n, n)), 1)
    d = rng.uniform(0, 0.3, 4)
    a, b = both(S, nu, d, 30, check=check, observe=Observe(states=(0, 3, 30)))
    assert_agree(a, b)
