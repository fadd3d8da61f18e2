"""The grid of cells and the continuous mixer, against oracles: the chain it reduces to,
conservation with feed and discharge, tanks in series, the closed-vessel axial dispersion
model, and the variance reduction of a linear mixer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import rates, states

import markovmix as mm
from markovmix.engine.march import Grid, Observe, march
from markovmix.solvers.rtd import measured_vrr, moments, pulse_response, vrr_white

#: The grid's operators are a few more roundings per transition than the chain's: runs of
#: tens of transitions agree to a few ulps (measured 2e-16 to 5e-16).
AGREE = 1e-13


def ternary(**changes):
    d = mm.load_scene("paper-ternary").model_dump(exclude_none=True)
    d.update(changes)
    return mm.Scene.model_validate(d)


FEED = {"fine": 0.2, "middle": 0.3, "coarse": 0.5}


def test_a_one_column_scene_is_todays_chain_bit_for_bit(backend):
    chain = mm.simulate("paper-ternary", backend=backend, store_states=True)
    one = mm.simulate(
        ternary(columns=1, lateral_dispersion=0.0), backend=backend, store_states=True
    )
    assert np.array_equal(one.states, chain.states) and np.array_equal(one.sigma, chain.sigma)
    assert one.optimum == chain.optimum and one.final_state.shape == (3, 7)


@settings(max_examples=25)
@given(st.integers(1, 4), st.integers(1, 9), st.integers(2, 5), st.floats(0, 0.5), st.data())
def test_a_one_column_grid_and_a_uniform_grid_march_as_the_chain(n, m, w, dh, data):
    """The grid path with one column, or with w identical columns (whose lateral exchange
    moves nothing), equals the chain in every column, on both rules and backends."""
    d = data.draw(st.floats(0, 0.5))
    nu = data.draw(rates(n, d))
    S0 = data.draw(states(n, m))
    rule = data.draw(st.sampled_from(["proportional", "pairwise"]))
    for backend in ("numpy", "numba"):
        chain = march(S0[None], nu[None], [d], 12, backend=backend, rule=rule)
        one = march(
            S0[None, None], nu[None], [d], 12, grid=Grid(np.zeros(1)), backend=backend, rule=rule
        )
        wide = march(
            np.repeat(S0[None, None], w, axis=1), nu[None], [d], 12, grid=Grid(np.array([dh])),
            backend=backend, rule=rule,
        )  # fmt: skip
        np.testing.assert_allclose(one.final[:, 0], chain.final, atol=AGREE, rtol=0)
        np.testing.assert_allclose(one.sigma, chain.sigma, atol=AGREE, rtol=0)
        for k in range(w):
            np.testing.assert_allclose(wide.final[:, k], chain.final, atol=AGREE, rtol=0)
        np.testing.assert_allclose(wide.sigma, chain.sigma, atol=AGREE, rtol=0)


@settings(max_examples=25)
@given(
    st.integers(2, 4), st.integers(1, 8), st.integers(1, 5), st.floats(0, 0.5),
    st.floats(0, 1, allow_subnormal=False), st.data(),
)  # fmt: skip
def test_volume_is_initial_plus_fed_minus_discharged_and_cells_stay_full(n, m, w, dh, f, data):
    """Conservation with feed and discharge, on segregating scenes with a changing feed and
    any level profile: each component's volume after k transitions is the initial volume
    plus f P sum(feed) less f P sum(outflow) (P = sum of the profile, m without one), to
    1e-12; every cell full and every fraction in [0, 1]."""
    d = data.draw(st.floats(0, 0.5))
    nu = data.draw(rates(n, d))
    S0 = np.stack([data.draw(states(n, m)) for _ in range(w)])
    K = 40
    rng = np.random.default_rng(data.draw(st.integers(0, 99)))
    feed = rng.dirichlet(np.ones(n), size=K)
    # a level profile with its fastest level at the transport's bound, or none (a subnormal f
    # would put that level at 1/f = inf)
    profile = None
    if data.draw(st.booleans()) and f > 0:
        profile = np.minimum(rng.random(m), 1.0 / f)
        profile[rng.integers(m)] = 1.0 / f
    levels = None if profile is None else profile[None]
    for backend in ("numpy", "numba"):
        grid = Grid(np.array([dh]), np.array([f]), feed[None], levels)
        run = march(
            S0[None], nu[None], [d], K, grid=grid, observe=Observe(outflow=True, states="all"),
            backend=backend,
        )  # fmt: skip
        vol = run.states[:, 0].sum(axis=(1, 3))  # (K+1, N)
        P = m if profile is None else profile.sum()  # the volume fed and discharged is f P
        expected = S0.sum(axis=(0, 2)) + f * P * np.cumsum(
            np.vstack([np.zeros(n), feed - run.outflow[:, 0]]), axis=0
        )
        np.testing.assert_allclose(vol, expected, atol=1e-12, rtol=0)
        np.testing.assert_allclose(run.states.sum(axis=3), 1.0, atol=1e-13)
        assert run.states.min() >= -1e-15 and run.states.max() <= 1 + 1e-15
        np.testing.assert_allclose(run.means[:, 0], vol / (m * w), atol=1e-13)


@pytest.mark.parametrize("w, f", [(1, 0.3), (4, 0.3), (6, 0.85)])
def test_tanks_in_series_have_the_negative_binomial_rtd(w, f, backend):
    """One level, no lateral exchange, no segregation: w tanks in series,
    E[r] = C(r-1, w-1) f^w (1-f)^(r-w), mean w/f."""
    K = 400
    S0 = np.zeros((w, 2, 1))
    S0[:, 0] = 1.0
    E, fed, _ = pulse_response(
        S0, np.zeros((2, 2)), 0.0, 0.0, f, np.array([[0.4, 0.6]]), K, backend=backend,
        rule="proportional",
    )  # fmt: skip
    r = np.arange(K)
    exact = np.array(
        [math.comb(k - 1, w - 1) * f**w * (1 - f) ** (k - w) if k >= w else 0.0 for k in r]
    )
    np.testing.assert_allclose(E[:, 0], exact, atol=1e-12, rtol=0)
    np.testing.assert_allclose(E[:, 1], exact, atol=1e-12, rtol=0)
    mean, variance, recovered = moments(E[:, 0])
    assert abs(mean - w / f) < 1e-9 and abs(variance - w * (1 - f) / f**2) < 1e-8
    assert abs(recovered - 1) < 1e-12 and E[0, 0] == 0.0  # the discharge precedes the feed


def test_with_a_uniform_transport_segregation_moves_no_component_out_of_its_turn():
    """Where the transport passes the same fraction of every level, the column step (which
    only moves material up and down a column) cannot change a column's content: the
    outflow and the residence times are those of the mixture without segregation, for
    every component. Measured: identical to 1e-15."""
    seg = ternary(columns=4, lateral_dispersion=0.1, flow={"throughput": 0.3, "feed": FEED})
    flat = seg.replace(segregation_rates=[[0.0] * 3] * 3)
    a, b = mm.rtd(seg, steps=200), mm.rtd(flat, steps=200)
    np.testing.assert_allclose(a.E, b.E, atol=1e-15, rtol=0)
    ra, rb = mm.simulate(seg), mm.simulate(flat)
    np.testing.assert_allclose(ra.outflow, rb.outflow, atol=1e-15, rtol=0)
    assert not np.allclose(ra.final_state, rb.final_state)  # the levels do differ


def test_with_a_level_profile_the_segregated_components_leave_in_turn():
    """Faster upper levels: the coarse component, which rises, leaves sooner than the fine
    one, which sinks (where the transport is uniform every component's mean is w / f). A
    uniform profile is no profile, to the last bit."""
    profile = [3, 2.5, 2, 1.5, 1, 0.5, 0.2]
    flow = {"throughput": 0.3, "feed": FEED, "profile": profile}
    r = mm.rtd(ternary(columns=6, lateral_dispersion=0.05, flow=flow))
    assert r.mean["fine"] > 6 / 0.3 > r.mean["coarse"]  # measured 38.3 and 16.8
    assert r.mean["fine"] > r.mean["middle"] > r.mean["coarse"]
    flat = {**flow, "profile": [1.0] * 7}
    a = mm.simulate(ternary(columns=3, flow=flat), steps=50)
    b = mm.simulate(ternary(columns=3, flow={"throughput": 0.3, "feed": FEED}), steps=50)
    assert np.array_equal(a.outflow, b.outflow) and np.array_equal(a.sigma, b.sigma)


def channel(w: int, mode: str = "report") -> mm.PhysicalScene:
    """A closed channel of length 1 (one level), u = 1, D_ax = 0.1: Pe = 10."""
    return mm.PhysicalScene.model_validate(
        {
            "name": "channel",
            "components": [{"name": "a"}, {"name": "b"}],
            "height": 1.0,
            "cells": 1,
            "dispersion_coefficient": 0.0,
            "segregation_velocities": [[0, 0], [0, 0]],
            "initial_state": [[0.5], [0.5]],
            "duration": 1.0,
            "length": 1.0,
            "columns": w,
            "axial_dispersion_coefficient": 0.1,
            "flow": {"velocity": 1.0, "feed": {"a": 0.5, "b": 0.5}},
            "numerical_dispersion": mode,
            "safety": 0.5,
        }
    )


def test_the_channel_tends_to_the_closed_vessel_axial_dispersion_model():
    """As the columns grow, the RTD's mean is L/u (exactly: a closed vessel) and its
    variance tends to tau^2 (2/Pe - 2/Pe^2 (1 - exp(-Pe))) (Levenspiel). Reporting the
    upwind transport's numerical dispersion u dx (1 - f)/2 (the default), the variance
    converges at first order (measured errors 6.0e-2, 3.6e-2, 1.9e-2, 9.8e-3 at 10, 20, 40,
    80 columns: orders 0.77, 0.90, 0.96); subtracting it from D_ax, the errors are 2.3e-3,
    1.2e-3, 4.3e-4, 1.3e-4, orders 0.90, 1.48, 1.74, towards 2."""
    Pe, tau = 10.0, 1.0
    exact = tau**2 * (2 / Pe - 2 / Pe**2 * (1 - math.exp(-Pe)))
    errors = {}
    for mode in ("report", "subtract"):
        errs = []
        for w in (10, 20, 40, 80):
            r = mm.rtd(channel(w, mode))
            dt = r.transition_duration
            assert abs(r.mean["a"] * dt - tau) < 1e-9 and r.status == "ok"
            assert r.peclet == pytest.approx(Pe)
            errs.append(abs(r.variance["a"] * dt**2 - exact))
        errors[mode] = np.array(errs)
    orders = {k: np.log2(e[:-1] / e[1:]) for k, e in errors.items()}
    assert np.all(np.diff(errors["report"]) < 0) and abs(orders["report"][-1] - 1) < 0.1
    assert np.all(errors["subtract"] < errors["report"] / 4)
    assert orders["subtract"][-1] > 1.6  # second order in the limit (measured 1.74)


def test_subtracting_more_dispersion_than_there_is_is_refused():
    sc = channel(10).model_dump(exclude_none=True)
    sc.update(axial_dispersion_coefficient=1e-4, numerical_dispersion="subtract")
    with pytest.raises(ValidationError, match="cannot be subtracted"):
        mm.PhysicalScene.model_validate(sc)


def test_the_measured_vrr_of_a_linear_mixer_is_one_over_the_sum_of_e_squared():
    """A non-segregating mixer fed with white noise: the outflow is the feed convolved
    with E, so var(out) = var(feed) sum E^2. Over 40000 transitions the measured ratio
    scatters by its statistical error, estimated from 20 consecutive batches of the run.
    Measured over 20 seeds and both fluctuating components, (measured - predicted) / error
    has mean 0.13 and sd 1.00 (largest 2.7): the prediction holds to the run's statistics,
    and 4 errors is a bound a correct mixer misses about once in 10^4."""
    sc = ternary(
        segregation_rates=[[0.0] * 3] * 3,
        columns=5,
        lateral_dispersion=0.2,
        flow={
            "throughput": 0.4,
            "feed": FEED,
            "feed_sd": {"fine": 0.03, "middle": 0.02},
            "seed": 3,
        },
    )
    r = mm.rtd(sc, vrr_steps=40_000)
    c = mm.compile_scene(sc)
    rows = c.flow.rows(r.vrr_window[1])
    run = mm.simulate(sc, steps=r.vrr_window[1])
    start = r.vrr_window[0] - 1
    batches = np.array_split(np.arange(start, r.vrr_window[1]), 20)
    for a, name in enumerate(["fine", "middle"]):
        predicted = r.vrr_white[name]
        assert r.vrr_measured[name] == pytest.approx(
            measured_vrr(rows, run.outflow, start)[a], rel=1e-12
        )
        parts = [measured_vrr(rows[q], run.outflow[q], 0)[a] for q in batches]
        se = np.std(parts, ddof=1) / np.sqrt(len(parts))  # the whole run's standard error
        assert abs(r.vrr_measured[name] - predicted) < 4 * se, (
            name,
            r.vrr_measured[name],
            predicted,
            se,
        )
        assert predicted == pytest.approx(vrr_white(r.E[:, a]))


def test_feed_fluctuations_follow_their_documented_rule():
    """Draws below 0 become 0, the last component takes the rest, and drawn fractions
    summing to more than 1 are scaled to 1 (the last then gets 0)."""
    sc = ternary(flow={"throughput": 0.2, "feed": FEED, "feed_sd": {"fine": 0.5, "middle": 0.5}})
    rows = mm.compile_scene(sc).flow.rows(20_000)
    assert rows.min() >= 0 and np.allclose(rows.sum(axis=1), 1, atol=1e-15)
    assert (rows[:, 0] == 0).any() and (rows[:, 2] == 0).any()  # both ends of the rule met
    same = mm.compile_scene(sc).flow.rows(20_000)
    assert np.array_equal(rows, same)  # seeded: the same run every time


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"flow": {"throughput": 0.2, "feed": {"fine": 0.2, "coarse": 0.7}}}, "sums to 0.9"),
        ({"flow": {"throughput": -0.1, "feed": FEED}}, "0 <= f <= 1"),
        ({"flow": {"throughput": 0.2, "feed": {"fine": 1.0, "sand": 0.0}}}, "'sand'"),
        ({"flow": {"throughput": 0.2, "feed": FEED, "feed_sd": {"coarse": 0.1}}}, "last component"),
        ({"lateral_dispersion": 0.6, "columns": 2}, "2 d_h <= 1"),
        (
            {"columns": 2, "initial_state": [[[1, 0, 0]] * 7, [[0, 1, 0]] * 7, [[0, 0, 1]] * 7]},
            "gives 3 columns",
        ),
        ({"flow": {"throughput": 0.2}}, "exactly one of feed and feed_file"),
    ],
)
def test_bad_grid_and_flow_input_names_the_field(changes, message):
    with pytest.raises(ValidationError, match=message):
        ternary(**changes)


def test_a_physical_flow_needs_a_length_to_flow_through():
    sc = channel(4).model_dump(exclude_none=True)
    del sc["length"]
    with pytest.raises(ValidationError, match="needs length"):
        mm.PhysicalScene.model_validate(sc)


def test_a_feed_file_gives_the_feed_from_each_row_on(tmp_path):
    path = tmp_path / "feed.csv"
    path.write_text("transition,fine,middle,coarse\n1,0.2,0.3,0.5\n5,1,0,0\n")
    sc = ternary(columns=2, flow={"throughput": 0.5, "feed_file": str(path)})
    rows = mm.compile_scene(sc).flow.rows(8)
    assert np.array_equal(rows[:4], np.tile([0.2, 0.3, 0.5], (4, 1)))
    assert np.array_equal(rows[4:], np.tile([1.0, 0, 0], (4, 1)))
    path.write_text("transition,fine,middle,coarse\n2,0.2,0.3,0.5\n")
    with pytest.raises(mm.DataError, match="start at transition 1"):
        mm.compile_scene(sc)


def test_grid_results_carry_levels_columns_positions_and_outflow(tmp_path):
    sc = channel(6).model_copy()
    r = mm.simulate(sc, store_states=True)
    assert r.states.shape == (r.steps + 1, 2, 1, 6) and r.columns == 6
    np.testing.assert_allclose(r.position, (np.arange(6) + 0.5) / 6)
    d = r.to_dict()
    assert d["columns"] == 6 and len(d["outflow"]) == r.steps and "outflow_rsd" in d
    written = mm.write_result(tmp_path / "r.csv", r)
    head = written[0].read_text().splitlines()[0]
    assert head == "step,time,component,column,position,cell,depth,fraction"
    npz = np.load(mm.write_result(tmp_path / "r.npz", r)[0])
    assert npz["states"].shape == (r.steps + 1, 2, 1, 6) and npz["outflow"].shape == (r.steps, 2)
