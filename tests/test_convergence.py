"""Convergence of the chain at fixed physics (the paper's experiment) as m is refined."""

from __future__ import annotations

import json

import numpy as np
import pytest

from markovmix import MarkovmixError, load_scene, simulate
from markovmix.engine.march import layer_average
from markovmix.measures.observables import sigma, sigma_mixture
from markovmix.scene.physical import paper_experiment
from markovmix.solvers.convergence import (
    coarse_layers,
    coarse_sigma,
    convergence_study,
    observed_orders,
    parabola_minimum,
    richardson,
    run_continuous_level,
    run_level,
)


@pytest.fixture(scope="module")
def study():
    return convergence_study(levels=(7, 14, 28, 56, 112))


def test_observed_order_is_one(study):
    """The chain is first order in dx at dt ~ dx^2 (upwind segregation flux and upwind
    fill proportions; the O(dt) = O(dx^2) time error is of higher order).

    Measured (markovmix converge --levels 7,14,28,56,112,224): orders
    optimum time 1.164, 1.115, 1.050, 1.019; sigma_min 0.630, 0.916, 0.981, 0.996;
    profiles 0.623, 0.766, 0.865, 0.928. The deviation from 1 about halves per level,
    as for an error C1 dx + C2 dx^2, so the test asserts that it shrinks and what it is at
    the finest triple (28/56/112) with room for the next correction, not a loose band.
    """
    p = study.orders
    for q in ("optimum_time", "sigma_min", "profiles"):
        dev = np.abs(p[q] - 1.0)
        assert np.all(np.diff(dev) < 0), (q, p[q])  # approaching order 1
    assert abs(p["optimum_time"][-1] - 1.0) < 0.1
    assert abs(p["sigma_min"][-1] - 1.0) < 0.05
    assert 0.8 < p["profiles"][-1] < 1.0


def test_richardson_reference_beats_the_finest_level(study):
    # the reference from (28, 56) and from (56, 112) agree better than level 112 agrees
    # with either: extrapolation removes the leading error term
    lv = study.levels
    for q in ("optimum_time", "sigma_min", "profiles"):
        r_fine = np.asarray(study.richardson[q])
        r_prev = richardson(np.asarray(getattr(lv[2], q)), np.asarray(getattr(lv[3], q)))
        finest = np.asarray(getattr(lv[4], q))
        assert np.max(np.abs(r_fine - r_prev)) < 0.5 * np.max(np.abs(finest - r_fine)), q
    # errors against the reference halve per level (first order)
    e = study.errors["sigma_min"]
    np.testing.assert_allclose(e[1:-1] / e[2:], 2.0, rtol=0.15)


def test_level_seven_is_the_paper_chain_observed_on_its_own_cells(study):
    res = simulate(load_scene("paper-experiment"))
    lv = study.levels[0]
    assert lv.steps == 100 and lv.dt == pytest.approx(0.1)
    assert lv.sigma_min == pytest.approx(res.sigma_mixture[20], abs=2e-3)
    assert abs(lv.optimum_time - 2.0) < 0.1  # parabola vertex near the sample k = 20
    np.testing.assert_allclose(lv.profiles[-1], res.final_state, atol=1e-14)  # t = 10 min
    # every level keeps d = 0.2 (dt ~ dx^2) and conserves the volumes on the coarse grid
    for x in study.levels:
        assert 2.0 * x.dt / x.dx**2 == pytest.approx(0.2)
        np.testing.assert_allclose(x.profiles.sum(axis=-1), [[1.0, 2.0, 4.0]] * 4, rtol=1e-12)


def test_fine_cells_resolve_more_variance_than_the_coarse_layers():
    """Why the study compares sigma on the common 7-layer grid: at m = 28 the sigma over
    its own cells is never below the coarse-layer sigma (variance = between-layer part +
    within-layer part), and it is markedly larger at the start (sharp layers)."""
    sc = paper_experiment(28).to_scene()
    res = simulate(sc, store_states=True)
    fine = res.sigma_mixture
    coarse = sigma_mixture(sigma(layer_average(res.states, 7)))
    assert np.all(fine >= coarse - 1e-15)
    assert np.max(fine - coarse) > 0.01


def test_helpers_and_bad_input():
    assert layer_average(np.arange(12.0).reshape(1, 12), 3).tolist() == [[1.5, 5.5, 9.5]]
    np.testing.assert_allclose(
        observed_orders([np.array(1.0), np.array(0.5), np.array(0.25)]), [1.0]
    )
    np.testing.assert_allclose(observed_orders([4.0, 2.0, 1.0, 0.5]), [1.0, 1.0])
    np.testing.assert_allclose(observed_orders([1.0, 0.5, 0.375]), [2.0])
    assert richardson(2.0, 1.5) == pytest.approx(1.0)
    t = np.array([0.0, 1.0, 2.5, 3.0, 4.0])  # uneven spacing: exact for a parabola
    assert parabola_minimum(t, 3 * (t - 2.2) ** 2 + 1) == pytest.approx((2.2, 1.0))
    assert parabola_minimum(t, t) == (0.0, 0.0)  # minimum at an end: the sample itself
    y = np.array([1.0, 2.0, 2.0, 3.0, 4.0])
    assert parabola_minimum(t, y) == (0.0, 1.0)
    with pytest.raises(MarkovmixError, match="each twice the previous"):
        convergence_study(levels=(7, 14, 21))
    with pytest.raises(MarkovmixError, match="not a multiple"):
        run_level(paper_experiment(7), 10, dt=0.01)
    with pytest.raises(MarkovmixError, match="not a transition time"):
        run_level(paper_experiment(7), 7, times=(0.25,))


def test_chain_level_tends_to_the_continuous_level_at_first_order_in_dt():
    """At fixed 7 cells, dt = 0.1/n min: optimum time, sigma_min and profiles of the chain
    approach those of the ODE (LSODA, rtol 1e-11) at first order. Measured orders for
    n = 2/4/8/16: optimum time 0.978, 0.991, 0.997; sigma_min 1.044, 1.019, 1.009;
    profiles 0.993, 0.995, 0.998 (the deviation halves per level); asserted for the last
    two triples within 0.03."""
    p = paper_experiment(7)
    ref = run_continuous_level(p, 7, times=(1.0, 2.0), integrator="LSODA", rtol=1e-11, atol=1e-13)
    assert ref.integrator == "LSODA" and ref.nfev > 0 and ref.profiles.shape == (2, 3, 7)
    errs = []
    for n in (2, 4, 8, 16):
        lv = run_level(p, 7, dt=0.1 / n, times=(1.0, 2.0))
        errs.append(
            [
                abs(lv.optimum_time - ref.optimum_time),
                abs(lv.sigma_min - ref.sigma_min),
                np.abs(lv.profiles - ref.profiles).max(),
            ]
        )
    errs = np.array(errs)
    order = np.log2(errs[:-1] / errs[1:])
    assert np.all(np.abs(order[1:] - 1.0) < 0.03), order
    # the ODE's own optimum is independent of the solver tolerance to ~1e-6 min
    loose = run_continuous_level(p, 7, integrator="BDF", rtol=1e-6, atol=1e-8)
    assert abs(loose.optimum_time - ref.optimum_time) < 1e-4
    assert abs(loose.sigma_min - ref.sigma_min) < 1e-6


def test_study_of_the_continuous_limit_reports_solver_columns():
    study = convergence_study(
        levels=(7, 14, 28),
        times=(2.0,),
        model="continuous",
        integrator="LSODA",
        rtol=1e-8,
        atol=1e-10,
    )
    assert [lv.integrator for lv in study.levels] == ["LSODA"] * 3
    assert "| rhs calls |" in study.to_markdown()
    assert study.orders["sigma_min"].shape == (1,)
    # measured: 0.983 (the ODE's sigma_min is in its asymptotic range already at 7/14/28)
    assert abs(study.orders["sigma_min"][0] - 1.0) < 0.05


def test_orders_against_the_reference_approach_one(study):
    # measured (levels 7..112): optimum time 1.121, 1.072, 1.025; sigma_min 0.806, 0.954,
    # 0.990; profiles 0.755, 0.854, 0.934
    for q in ("optimum_time", "sigma_min", "profiles"):
        r = study.reference_orders(q)
        assert r.shape == (3,)
        assert np.all(np.diff(np.abs(r - 1.0)) < 0), (q, r)
        assert abs(r[-1] - 1.0) < 0.1, (q, r)
    assert "against the Richardson reference" in study.to_markdown()


def test_profile_table_numbers_cells_from_1(study):
    # the coarse cells of the table are numbered like the CSV files, 1 = top
    head = (
        "| t (min) | component | " + " | ".join(str(j) for j in range(1, study.coarse + 1)) + " |"
    )
    assert head in study.to_markdown().splitlines()


def test_study_with_the_muscl_scheme_converges_at_second_order():
    # measured at 14/28/56 (rtol 1e-8): optimum time 1.85, sigma_min 2.12, profiles at
    # t = 2 min 1.62 (still pre-asymptotic: 2.2 to 2.4 against a fine reference, docs)
    study = convergence_study(
        levels=(14, 28, 56),
        times=(2.0,),
        model="continuous",
        rtol=1e-8,
        atol=1e-10,
        scheme="muscl",
        order=2,
    )
    assert [lv.scheme for lv in study.levels] == ["muscl"] * 3
    assert study.orders["optimum_time"][0] > 1.8 and study.orders["sigma_min"][0] > 1.8
    assert study.orders["profiles"][0] > 1.5
    # at 28 cells the optimum time is within 0.3 % (upwind: 1.3 %, docs/continuum.md)
    assert study.errors["optimum_time"][1] / float(study.richardson["optimum_time"]) < 3e-3


def test_scheme_errors_name_the_value_and_the_fix():
    with pytest.raises(MarkovmixError, match="scheme is 'weno'; use one of upwind, muscl"):
        convergence_study(levels=(7, 14, 28), model="continuous", scheme="weno")
    with pytest.raises(MarkovmixError, match="with model 'chain'"):
        convergence_study(levels=(7, 14, 28), scheme="muscl")
    from markovmix.solvers.continuous import solve_continuous

    with pytest.raises(MarkovmixError, match="scheme is 'MUSCL'"):
        solve_continuous(paper_experiment(7), scheme="MUSCL")


@pytest.mark.slow
def test_continuous_level_on_cells_that_cut_the_layers_meets_1e_3_at_40_cells():
    # 40 cells of 0.175 cm: only the bed's ends are faces of both grids. The initial
    # cells are the exact averages of the loading and the 1 cm layers are observed by
    # the cells' linear profiles, so the profile error is second order on this grid too.
    # Measured against the muscl reference at 56/112 cells (order 2; it differs from the
    # 224/448 one by 2.8e-5): 6.1e-4 at 40 cells (9.1e-4 at 36; 1.22e-3 at 35, where the
    # faces are the loading's boundaries)
    sc = paper_experiment(7)
    kw = dict(times=(1.0, 2.0, 5.0, 10.0), rtol=1e-9, atol=1e-11, scheme="muscl")
    lv = run_continuous_level(sc, 40, **kw)
    P = lv.profiles
    # full, in [0, 1], and each component's volume that of its layers: 1, 2 and 4 cm of
    # 7 (to the solver's tolerance; the layers partition the bed)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-11)
    np.testing.assert_allclose(
        P.mean(axis=2), np.broadcast_to([1 / 7, 2 / 7, 4 / 7], (4, 3)), atol=1e-11
    )
    assert P.min() >= 0 and P.max() <= 1
    # the reference needs no tighter solver: at rtol 1e-7 its time error (about 1e-9)
    # is far below its grid error, and it costs a quarter of the time
    ref_kw = {**kw, "rtol": 1e-7, "atol": 1e-9}
    ref = richardson(
        run_continuous_level(sc, 56, **ref_kw).profiles,
        run_continuous_level(sc, 112, **ref_kw).profiles,
        order=2,
    )
    assert np.abs(P - ref).max() < 1e-3


def test_coarse_layers_of_a_cut_grid_keep_volumes_and_agree_with_whole_cells():
    rng = np.random.default_rng(3)
    S = rng.dirichlet(np.ones(3), size=(5, 38)).transpose(0, 2, 1)  # (5, 3, 38)
    C = coarse_layers(S, 7)
    np.testing.assert_allclose(C.mean(axis=-1), S.mean(axis=-1), atol=1e-15)  # volumes
    np.testing.assert_allclose(C.sum(axis=-2), 1.0, atol=1e-15)
    np.testing.assert_allclose(coarse_sigma(S, 7), np.sqrt(np.var(C, axis=-1).mean(axis=-1)))
    # on 35 cells the layers are blocks of 5 cells
    S35 = S[..., :35] / S[..., :35].sum(axis=-2, keepdims=True)
    np.testing.assert_array_equal(coarse_layers(S35, 7), layer_average(S35, 7))


def test_chain_levels_must_observe_whole_cells():
    with pytest.raises(
        MarkovmixError, match="not a multiple of the 7 coarse layers, which the chain"
    ):
        run_level(paper_experiment(7), 38)


def test_a_study_has_the_shape_of_every_result(study):
    """kind, status, summary and a strict-JSON dict, as every result of markovmix
    (markovmix.results.base)."""
    d = study.to_dict()
    assert (d["kind"], d["status"], d["message"]) == ("convergence study", "ok", "")
    assert d["scene"] == "paper-experiment-physical"
    assert d["components"] == ["fine", "middle", "coarse"]
    json.dumps(d, allow_nan=False)  # strict JSON: no NaN anywhere
    assert [lv["cells"] for lv in d["levels"]] == [7, 14, 28, 56, 112]
    np.testing.assert_array_equal(d["orders"]["profiles"], study.orders["profiles"])
    np.testing.assert_array_equal(d["richardson"]["profiles"], study.richardson["profiles"])
    assert d["reference_orders"]["sigma_min"] == study.reference_orders("sigma_min").tolist()
    text = study.summary()
    assert text.splitlines()[0] == (
        "scene paper-experiment-physical: convergence of the chain over m = 7/14/28/56/112, "
        "observed on 7 layers"
    )
    assert f"observed order at m = 28/56/112: {study.orders['sigma_min'][-1]:.3f}" in text
    assert repr(study).startswith("<ConvergenceStudy scene paper-experiment-physical")


def test_a_wrongly_assumed_order_is_reported_as_not_converged():
    """The chain is first order (observed 1.16, 0.63, 0.62 at 7/14/28): assuming order 3
    puts every observed order outside half of it, so the study says it has not converged
    and what to add."""
    study = convergence_study(levels=(7, 14, 28), times=(2.0,), order=3)
    assert study.status == "not converged"
    assert "add a finer level (56 cells)" in study.message
    assert study.to_dict()["status"] == "not converged"
    assert "status: not converged" in study.summary()
    assert convergence_study(levels=(7, 14, 28), times=(2.0,)).status == "ok"


def test_two_levels_that_agree_give_orders_that_are_not_numbers_in_json():
    """No segregation and no dispersion: nothing moves, every level gives the same numbers,
    the orders are 0/0 and the JSON holds null for them (strict JSON has no NaN)."""
    still = paper_experiment(7).replace(
        dispersion_coefficient=0.0, segregation_velocities=[[0, 0, 0], [0, 0, 0], [0, 0, 0]], dt=0.1
    )
    study = convergence_study(still, levels=(7, 14, 28), times=(1.0,))
    assert np.all(np.isnan(study.orders["sigma_min"]))
    assert study.status == "not converged"
    assert json.loads(json.dumps(study.to_dict(), allow_nan=False))["orders"]["sigma_min"] == [None]
