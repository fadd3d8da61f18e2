"""The benchmark's pieces work and measure what they say (no timing is asserted here: speed
goals live in benchmarks/, measured by ``python benchmarks/run.py``).

The yardstick of the speed goals is a second copy of the chain's equations, so it is held to
``simulate`` like any fast path to its oracle; the benchmark's internal probes (the compiled
run alone, one rebalance pass) call the engine's compiled functions with their argument lists,
so a change of those lists fails here rather than in the middle of a benchmark run.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import markovmix as mm

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("numba")


@pytest.fixture(scope="module")
def bench():
    """benchmarks/engine_bench.py (not a package: imported from its folder)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import engine_bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return engine_bench


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_yardstick_is_the_chain_of_simulate(bench, backend):
    """The plain loop gives simulate's sigma curves and final state on the paper's case and on
    a 64-cell chain: the same equations with sums in another order, and the rebalance every
    transition keeps rounding at a few ulps (measured: below 2e-16), so 1e-13 is the
    engine's own agreement between its backends (tests/test_engine.py)."""
    for scene in (mm.load_scene("paper-ternary"), bench.scene_of("column", 64)):
        S0, nu, d, lift = bench.yardstick.arrays(scene)
        sig, final = bench.yardstick.march(S0, nu, d, lift, 300)
        r = mm.simulate(scene, steps=300, backend=backend)
        assert np.abs(sig - r.sigma).max() < 1e-13
        assert np.abs(final - r.final_state).max() < 1e-13


def test_the_compiled_run_alone_is_the_run_of_simulate(bench):
    """The probe that times the compiled run without march around it makes march's own call:
    the same compiled function on the same arrays, so the same bits."""
    scene = mm.load_scene("paper-ternary")
    final = bench.compiled_run(scene)()
    assert np.array_equal(final, mm.simulate(scene, backend="numba").final_state)


def test_the_rebalance_pass_leaves_a_full_state_full(bench):
    """The pass divides each cell by its sum (the factors are 1): a state of full cells comes
    back within rounding (one division per entry, < 4 ulps), and a scaled one comes back full."""
    rng = np.random.default_rng(3)
    S = rng.dirichlet(np.ones(3), size=1000).T[None].copy()
    run, X = bench.rebalance_pass_of(S)
    run()
    assert np.abs(X - S[0]).max() < 1e-15
    run, X = bench.rebalance_pass_of(2.5 * S)
    run()
    assert np.abs(X.sum(axis=0) - 1).max() < 1e-15


def test_the_benchmark_scenes_are_the_paper_s_on_more_cells(bench):
    """At m = 7 the loading is the paper's; on more cells it is full and keeps the paper's
    layer fractions 1/7, 2/7, 4/7 (to one cell); the grids have the asked columns."""
    paper = mm.compile_scene(mm.load_scene("paper-ternary"))
    assert np.array_equal(np.array(bench.layered(7)), paper.state)
    L = np.array(bench.layered(4096))
    assert np.all(L.sum(axis=0) == 1)
    assert np.abs(L.sum(axis=1) / 4096 - np.array([1, 2, 4]) / 7).max() <= 1 / 4096
    grid = bench.scene_of(
        "g", 64, columns=64, lateral=0.1, flow={"throughput": 0.05, "feed": bench.FEED}
    )
    c = mm.compile_scene(grid)
    assert c.columns == 64 and c.cells == 64 and c.flow is not None


def test_the_timers_difference_and_profile_report_what_ran(bench):
    """``difference`` times both run lengths (each call counted), and the profile's shares
    of own time add up to at most 1, largest first."""
    seen = []
    out = bench.difference({"x": (lambda k: seen.append(k), 2, 5)}, repeats=3)["x"]
    # one warm-up call of each length, then 3 alternated repeats of each
    assert seen == [2, 5] + [2, 5] * 3
    assert out["short"]["transitions"] == 2 and out["long"]["transitions"] == 5
    assert out["short"]["repeats"] == out["long"]["repeats"] == 3
    p = bench.profile_top(lambda: mm.compile_scene(mm.load_scene("paper-ternary")), 5, 4)
    shares = [r["share"] for r in p["top"]]
    assert len(shares) == 4 and shares == sorted(shares, reverse=True) and sum(shares) <= 1


def test_a_cold_cache_is_empty_and_removed(bench):
    with bench.cold_cache() as env:
        cache = Path(env["NUMBA_CACHE_DIR"])
        assert cache.is_dir() and not any(cache.iterdir())
        assert env["PATH"] == os.environ["PATH"]
    assert not cache.exists()


def test_the_report_reads_the_committed_results(bench):
    """The engine section and its goals are written from benchmarks/results.json as
    committed: one row per goal, each met or not."""
    res = json.loads((ROOT / "benchmarks" / "results.json").read_text(encoding="utf-8"))
    goals = bench.goals(res["engine"])
    text = "\n".join(bench.engine_text(res))
    assert {g["key"] for g in goals} == {
        "loop", "batch", "vary", "cold", "big", "compile", "startup", "grid", "grid_flow",
    }  # fmt: skip
    for g in goals:
        assert g["what"] in text
        assert g["met"] == (g["off"] <= 1)
