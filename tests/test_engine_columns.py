"""The compiled sweep of a grid's columns together, and the fused three-component sweeps,
against the numpy oracle.

A grid of at least ``COLUMNS`` columns takes its own compiled sweep
(:func:`markovmix.engine.compiled._sweep_columns`): the columns swept level by level, the
innermost loops over the columns. Its arithmetic per cell is that of the small-scene
sweep, so against the numpy backend it must agree to the engine's 1e-13 (the rest of
the engine's tests hold the other sweeps to the same), on random grids with near-empty
cells and components of zero volume, with every observation a run can make, and it must
report a violation exactly as the numpy check does: the same transition, column, cell
and component.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import rates, states

import markovmix as mm
from markovmix.engine import march as engine
from markovmix.engine.compiled import BLOCK, COLUMNS, SMALL
from markovmix.engine.march import Grid, Observe, march

# the tolerance of the other sweeps against numpy (tests/test_engine.py): the two
# backends differ only in the order of the sums over cells, a few ulps per step
AGREE = 1e-13


def assert_agree(a, b):
    assert (a.backend, b.backend) == ("numpy", "numba")
    np.testing.assert_allclose(b.final, a.final, rtol=0, atol=AGREE)
    if a.sigma is not None:
        np.testing.assert_allclose(b.sigma, a.sigma, rtol=0, atol=AGREE)
    if a.states is not None:
        np.testing.assert_array_equal(b.state_steps, a.state_steps)
        np.testing.assert_allclose(b.states, a.states, rtol=0, atol=AGREE)
    if a.outflow is not None:
        np.testing.assert_allclose(b.outflow, a.outflow, rtol=0, atol=AGREE)


@st.composite
def grids(draw):
    """A valid grid scene as arrays: (S (1, w, N, m), nu, d, Grid, Observe, rule, steps)."""
    steps = draw(st.integers(0, 12))
    n = draw(st.integers(2, 6))
    m = draw(st.integers(1, 16))
    w = draw(st.integers(COLUMNS, COLUMNS + 5))
    rule = draw(st.sampled_from(["proportional", "pairwise"]))
    d = draw(st.floats(0.0, 0.25, allow_subnormal=False))
    nu = draw(rates(n, d))
    if rule == "pairwise":  # its own sufficient bound: 2 d + max in + max out <= 1
        nu = nu * 0.5 * (1 - 2 * d) / max(float(nu.max()), 1e-300)
    S = np.stack([draw(states(n, m)) for _ in range(w)])
    if draw(st.booleans()):  # a component of zero volume in the whole grid
        gone = draw(st.integers(0, n - 1))
        S[:, gone] = 0.0
        S[:, (gone + 1) % n] += S.sum(axis=1) == 0  # cells left empty take the next one
        S /= S.sum(axis=1, keepdims=True)
    dh = draw(st.sampled_from([0.0, 0.5, draw(st.floats(0.0, 0.5, allow_subnormal=False))]))
    flow = draw(st.booleans())
    grid = Grid(
        lateral=np.array([dh]),
        throughput=np.array([draw(st.floats(0.0, 1.0))]) if flow else None,
        feed=np.array([draw(states(n, 1))[:, 0]])[None] if flow else None,
    )
    divisors = [q for q in range(1, m + 1) if m % q == 0]
    observe = Observe(
        sigma=draw(st.booleans()),
        states=draw(st.sampled_from([(), (0,), (0, steps // 2, steps), "all"])),
        layers=draw(st.sampled_from([None, *divisors])),
        outflow=flow and draw(st.booleans()),
    )
    return S[None], nu[None], np.array([d]), grid, observe, rule, steps


@settings(max_examples=40, deadline=None)
@given(grids(), st.integers(1, 2))
def test_columns_together_agree_with_numpy_on_random_grids(scene, substeps):
    S, nu, d, grid, observe, rule, steps = scene
    w, n, m = S.shape[1:]
    if rule == "proportional":
        assert engine._variant(rule, n, m, w) == "columns"
    kw = dict(grid=grid, substeps=substeps, observe=observe, rule=rule, check=True)
    a = march(S, nu, d, steps, backend="numpy", **kw)
    b = march(S, nu, d, steps, backend="numba", **kw)
    assert_agree(a, b)


def test_a_batch_of_grids_agrees_with_numpy(rng):
    """Scenes of a batch keep their own rates, dispersion and totals in the columns' sweep."""
    B, w, n, m = 3, COLUMNS + 3, 3, 40
    S = rng.random((B, w, n, m)) ** 4
    S /= S.sum(axis=2, keepdims=True)
    nu = np.triu(rng.random((B, n, n)), 1) * 0.3
    d = rng.random(B) * 0.2
    grid = Grid(lateral=rng.random(B) * 0.5)
    a = march(S, nu, d, 60, grid=grid, backend="numpy", observe=Observe(states=(0, 30, 60)))
    b = march(S, nu, d, 60, grid=grid, backend="numba", observe=Observe(states=(0, 30, 60)))
    assert_agree(a, b)


def first_violation(S, nu, d, dh, backend):
    try:
        march(
            S[None],
            nu[None],
            np.array([d]),
            200,
            grid=Grid(lateral=np.array([dh])),
            check=True,
            backend=backend,
            names=[f"c{a}" for a in range(S.shape[1])],
        )
    except mm.ValidityError as exc:
        return exc
    return None


@pytest.mark.parametrize("kind", ["diagonal", "fill"])
def test_violations_in_the_columns_sweep_are_the_numpy_checks(kind):
    """Rates that leave the region (``"diagonal"``: a negative stay probability; ``"fill"``:
    valid matrices but a fill that takes more than the cell below holds): both backends
    name the same transition, column, cell and component. The columns' sweep meets the
    cells level by level, so a tie must go to the cell the numpy check names first."""
    raised = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        n, m, w = int(rng.integers(2, 6)), int(rng.integers(2, 30)), COLUMNS + int(seed % 3)
        if kind == "diagonal":
            d = float(rng.uniform(0, 0.45))
            nu = np.triu(rng.random((n, n)), 1) * float(rng.uniform(0.8, 2.5))
            S = rng.random((w, n, m)) ** 3
        else:
            d = float(rng.uniform(0, 0.1))
            nu = np.minimum(np.triu(rng.uniform(0.2, 1, (n, n)), 1), 1 - 2 * d)
            S = rng.random((w, n, m)) ** 6
        S /= S.sum(axis=1, keepdims=True)
        if seed % 2:  # identical columns: ties between columns, which the order must break
            S[:] = S[0]
        dh = float(rng.uniform(0, 0.5))
        a, b = (first_violation(S, nu, d, dh, be) for be in ("numpy", "numba"))
        if a is None:
            assert b is None, seed
            continue
        raised += 1
        assert b is not None, seed
        assert (a.transition, a.column, a.cell, a.component) == (
            b.transition,
            b.column,
            b.cell,
            b.component,
        ), seed
        assert b.value == pytest.approx(a.value, abs=1e-12)
    assert raised >= 4  # the comparison was made, not skipped


# -- the three-component sweeps ---------------------------------------------------------
#
# With three components and no check, the blocked sweep and the sweep of all columns
# together take a fused copy of themselves (markovmix.engine.compiled._sweep3 and
# _sweep_columns3): the same arithmetic in the same order, so the same bits. A checked
# run takes the general sweep (checking changes no arithmetic), so the two paths are
# held equal exactly, and each to the numpy oracle.


def _checked_and_not(S, nu, d, steps, **kw):
    fused = march(S, nu, d, steps, backend="numba", check=False, **kw)
    general = march(S, nu, d, steps, backend="numba", check=True, **kw)
    np.testing.assert_array_equal(fused.final, general.final)
    for field in ("sigma", "states", "outflow"):
        if getattr(general, field) is not None:
            np.testing.assert_array_equal(getattr(fused, field), getattr(general, field))
    assert_agree(march(S, nu, d, steps, backend="numpy", **kw), fused)


@settings(max_examples=15, deadline=None)
@given(
    st.sampled_from([SMALL + 1, BLOCK, BLOCK + 1, BLOCK + 2, 2 * BLOCK + 5]),
    st.sampled_from([Observe(), Observe(sigma=False), Observe(states=(0, 1, 7))]),
    st.data(),
)
def test_three_components_blocked_fused_is_the_general_sweep_bit_for_bit(m, observe, data):
    d = data.draw(st.floats(0.0, 0.5, allow_subnormal=False))
    nu = data.draw(rates(3, d))
    S = data.draw(states(3, m))
    _checked_and_not(S[None], nu[None], np.array([d]), 7, observe=observe)


@settings(max_examples=15, deadline=None)
@given(
    st.sampled_from([1, 2, 9, 17]),
    st.integers(COLUMNS, COLUMNS + 3),
    st.booleans(),
    st.sampled_from([Observe(), Observe(sigma=False)]),
    st.data(),
)
def test_three_components_columns_fused_is_the_general_sweep_bit_for_bit(m, w, flow, observe, data):
    d = data.draw(st.floats(0.0, 0.25, allow_subnormal=False))
    nu = data.draw(rates(3, d))
    S = np.stack([data.draw(states(3, m)) for _ in range(w)])
    grid = Grid(
        lateral=np.array([data.draw(st.floats(0.0, 0.5))]),
        throughput=np.array([0.3]) if flow else None,
        feed=np.array([[[0.2, 0.3, 0.5]]]) if flow else None,
    )
    _checked_and_not(S[None], nu[None], np.array([d]), 9, grid=grid, observe=observe)
