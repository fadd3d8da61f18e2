"""Long runs: conservation and full cells must not drift.

How it is ensured (docs/numerics.md, "Long runs"):

1. The kernel is in flux form: what leaves a cell enters its neighbour, so one
   step changes a component's total only by rounding, and an error in a cell
   sum is spread by dispersion, never amplified.
2. Those roundings still add up like a random walk (``~sqrt(k)`` ulps, faster
   for many cells and small ``d``), so :func:`markovmix.engine.march.march` calls
   :func:`markovmix.engine.kernel.rebalance` after every step, which puts every
   component back to its initial total and every cell back to 1. The errors then
   stay at a few ulps.

Run ``python tests/test_long_run.py`` for the drift tables of the docs
(``--full`` also runs the paper case through all 10^6 transitions on the numpy
backend; about 40 s).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from markovmix import compile_scene, load_scene, simulate
from markovmix.engine.kernel import displaceable, rebalance, step, validity_bound
from markovmix.engine.march import Observe, march
from markovmix.engine.reference import reference_run

CHECKPOINTS = (10**3, 10**4, 10**5, 10**6)


def errors(S: np.ndarray, totals: np.ndarray) -> tuple[float, float]:
    """(worst |component total - initial|, worst |cell sum - 1|)."""
    return (float(np.abs(S.sum(axis=-1) - totals).max()), float(np.abs(S.sum(axis=-2) - 1.0).max()))


def paper_run(steps: int, backend: str, checkpoints=CHECKPOINTS):
    """March paper-ternary through the engine (step, then rebalance, every transition),
    keeping only the states at ``checkpoints``. Returns ``{k: (cons, full, min, max)}``."""
    c = compile_scene(load_scene("paper-ternary"))
    at = [k for k in checkpoints if k <= steps]
    r = march(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        steps,
        observe=Observe(sigma=False, states=at),
        backend=backend,
    )
    totals = c.state.sum(axis=-1)
    return {
        int(k): (*errors(X, totals), float(X.min()), float(X.max()))
        for k, X in zip(r.state_steps, r.states[:, 0])
    }


@pytest.mark.slow
def test_paper_ternary_long_run_holds_invariants(backend):
    # the compiled backend runs all 10^6 transitions in about a second; the numpy one,
    # about 35 us a transition, is held to 10^4 here and to 10^6 by `python
    # tests/test_long_run.py --full`
    steps = 10**6 if backend == "numba" else 10**4
    out = paper_run(steps, backend)
    assert sorted(out) == [k for k in CHECKPOINTS if k <= steps]
    for k, (cons, full, lo, hi) in out.items():
        assert cons <= 1e-12, (k, cons)
        assert full <= 1e-12, (k, full)
        assert lo >= 0.0 and hi <= 1.0
    # no growth: the last checkpoint is no worse than the first
    assert out[steps][0] <= max(out[10**3][0], 4.5e-16)
    assert out[steps][1] <= max(out[10**3][1], 4.5e-16)


def test_simulate_long_run_matches_reference_and_holds_invariants(backend):
    sc = load_scene("paper-ternary")
    r = simulate(sc, steps=1000, store_states=True, backend=backend)
    c = compile_scene(sc)
    ref = reference_run(c.state, c.nu, c.d, 1000)
    np.testing.assert_allclose(r.states, ref, rtol=0, atol=1e-12)
    X = r.states
    assert np.abs(X.sum(axis=-1) - c.state.sum(axis=-1)).max() <= 1e-12
    assert np.abs(X.sum(axis=-2) - 1).max() <= 1e-12


def moving_rates_run(
    steps: int,
    checkpoints,
    *,
    correct: bool = True,
    B: int = 8,
    N: int = 4,
    m: int = 40,
    dmax: float = 0.01,
    seed: int = 2,
):
    """A batch whose rates change every transition (drawn from 64 valid sets), so the
    state never settles and every step adds fresh rounding: the hard case for drift.
    Returns ``{k: (cons, full)}``."""
    rng = np.random.default_rng(seed)
    S = rng.random((B, N, m))
    S /= S.sum(axis=-2, keepdims=True)
    totals = S.sum(axis=-1, keepdims=True)
    pool = []
    for _ in range(64):
        nu = np.triu(rng.random((B, N, N)), 1)
        d = rng.random(B) * dmax
        b = validity_bound(nu, d)
        s = np.where(b > 1, 1 / b, 1.0)
        nu, d = nu * s[:, None, None], d * s
        pool.append((nu, d.reshape(B, 1, 1), displaceable(nu).astype(float)[..., None]))
    seq = rng.integers(64, size=steps + 1)
    out = {}
    for k in range(1, steps + 1):
        nu, d, E = pool[seq[k]]
        S, _ = step(S, nu, d, E)
        if correct:
            S = rebalance(S, totals)
        if k in checkpoints:
            out[k] = errors(S, totals[..., 0])
    assert S.min() >= 0.0
    return out


@pytest.mark.slow
def test_drift_does_not_grow_when_the_state_keeps_changing():
    cps = (100, 1000, 10**4, 2 * 10**4)
    out = moving_rates_run(2 * 10**4, cps)
    first = out[100]
    for k, (cons, full) in out.items():
        assert cons <= 1e-14 and full <= 1e-14, (k, cons, full)
        # a few ulps of the sums at most, not sqrt(k) growth
        assert cons <= max(2 * first[0], 8.9e-16) and full <= max(2 * first[1], 4.5e-16), out


def test_rebalance_changes_a_state_only_at_rounding_level(rng):
    S = rng.random((3, 4, 50)) ** 3
    S /= S.sum(axis=-2, keepdims=True)
    S[0, 1, :10] = 0.0  # zeros stay exactly zero
    S /= S.sum(axis=-2, keepdims=True)
    totals = S.sum(axis=-1, keepdims=True)
    noisy = S * (1 + 1e-15 * rng.standard_normal(S.shape))
    X = rebalance(noisy, totals)
    assert np.abs(X - S).max() <= 1e-14
    assert (X[0, 1, :10] == 0).all()
    assert np.abs(X.sum(axis=-2) - 1).max() <= 2.3e-16
    assert np.abs(X.sum(axis=-1) - totals[..., 0]).max() <= 1e-14
    # a component with zero total stays zero, no 0/0
    Z = np.zeros((1, 2, 5))
    Z[0, 1] = 1.0
    np.testing.assert_array_equal(rebalance(Z, Z.sum(axis=-1, keepdims=True)), Z)


def _table(full: bool) -> None:  # pragma: no cover - a measurement script
    for backend in ("numba", "numpy") if full else ("numba",):
        t = time.perf_counter()
        out = paper_run(10**6, backend)
        dt = time.perf_counter() - t
        print(f"paper-ternary through the engine, backend {backend} ({dt:.1f} s)")
        print("  transitions  conservation  full cells  min fraction  max fraction")
        for k, (cons, fc, lo, hi) in sorted(out.items()):
            print(f"  {k:>11}  {cons:12.2e}  {fc:10.2e}  {lo:12.4g}  {hi:12.4g}")
    cps = (10**2, 10**3, 10**4, 10**5)
    for correct in (False, True):
        t = time.perf_counter()
        o = moving_rates_run(10**5, cps, correct=correct)
        dt = time.perf_counter() - t
        print(
            f"moving rates, B=8 N=4 m=40 d<=0.01, {'with' if correct else 'without'} "
            f"rebalance ({dt:.1f} s)"
        )
        for k, (cons, fc) in sorted(o.items()):
            print(f"  {k:>11}  {cons:12.2e}  {fc:10.2e}")


if __name__ == "__main__":  # pragma: no cover
    np.seterr(all="raise", under="ignore")
    _table("--full" in sys.argv)
