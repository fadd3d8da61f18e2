"""The optional numba kernel against the numpy kernel (skipped when numba is absent)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import chains

import markovmix as mm
from markovmix import fastkernel
from markovmix.kernel import displaceable, step

needs_numba = pytest.mark.skipif(not fastkernel.AVAILABLE, reason="numba is not installed")


def random_batch(rng, B, N, m):
    S = rng.random((B, N, m)) ** 3  # uneven fractions, some near zero
    S /= S.sum(axis=-2, keepdims=True)
    nu = np.triu(rng.random((B, N, N)), 1)
    nu[rng.random((B, N, N)) < 0.3] = 0.0  # some rates zero: some components not displaceable
    d = rng.uniform(0, 0.2, (B, 1, 1))
    nu *= (1 - 2 * d) / (2 * nu.max(axis=(-2, -1), keepdims=True) + 1e-300)  # inside the bound
    lift = displaceable(nu).astype(float)[..., None]
    return S, nu, d, lift


@needs_numba
@settings(max_examples=60, deadline=None)
@given(chains(), st.integers(1, 8))
def test_fast_step_equals_numpy_step(chain, steps):
    S, nu, d = chain
    lift = displaceable(nu).astype(float)[:, None]
    dd = np.array([[d]])
    for _ in range(steps):
        ref, _ = step(S, nu, dd, lift)
        fast, bad = fastkernel.step(S, nu, dd, lift)
        assert bad is None and fast.shape == ref.shape
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-14)
        S = ref


@needs_numba
@pytest.mark.parametrize("m", [2, 3, fastkernel.BLOCK, fastkernel.BLOCK + 1, fastkernel.BLOCK + 2,
                               3 * fastkernel.BLOCK + 7])
def test_fast_step_across_block_edges(rng, m):
    S, nu, d, lift = random_batch(rng, 4, 5, m)
    for _ in range(5):
        ref, _ = step(S, nu, d, lift)
        fast, _ = fastkernel.step(S, nu, d, lift)
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-14)
        # conservation holds for the compiled kernel by itself
        np.testing.assert_allclose(fast.sum(axis=-1), S.sum(axis=-1), rtol=0, atol=1e-12)
        S = ref


@needs_numba
def test_fast_step_batch_shapes_and_out(rng):
    S, nu, d, lift = random_batch(rng, 6, 3, 9)
    S2 = S.reshape(2, 3, 3, 9)
    ref, _ = step(S2, nu.reshape(2, 3, 3, 3), d.reshape(2, 3, 1, 1), lift.reshape(2, 3, 3, 1))
    out = np.empty_like(S2)
    fast, _ = fastkernel.step(S2, nu.reshape(2, 3, 3, 3), d.reshape(2, 3, 1, 1),
                              lift.reshape(2, 3, 3, 1), out=out)
    assert fast.shape == S2.shape and np.shares_memory(fast, out)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-14)
    with pytest.raises(mm.MarkovmixError, match="share memory"):
        fastkernel.step(S, nu, d, lift, out=S)
    with pytest.raises(mm.MarkovmixError, match="shape"):
        fastkernel.step(S, nu, d, lift, out=np.empty((6, 3, 8)))


@needs_numba
def test_fast_step_check_delegates_to_numpy():
    # outside the validity region the checked step reports the same violation as numpy
    S = np.array([[1.0, 0.0], [0.0, 1.0]])
    nu = np.array([[0.0, 0.9], [0.0, 0.0]])
    lift = displaceable(nu).astype(float)[:, None]
    d = np.array([[0.3]])
    _, bad_np = step(S, nu, d, lift, check=True)
    _, bad_fast = fastkernel.step(S, nu, d, lift, check=True)
    assert bad_np is not None and bad_fast == bad_np


def test_without_numba_the_error_says_how_to_install(monkeypatch):
    monkeypatch.setattr(fastkernel, "AVAILABLE", False)
    with pytest.raises(mm.MarkovmixError, match="numba"):
        fastkernel.step(np.ones((1, 3)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
