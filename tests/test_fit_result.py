"""One result shape for both fits: the shared fields, keys and lines, the status a fit
reports, and results that pickle."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
from test_physfit import PHOTOS, bed, start_of

from markovmix import load_scene
from markovmix.errors import MarkovmixError
from markovmix.fitting.chain import fit
from markovmix.fitting.data import make_measurements
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.result import (
    POOR_FIT_P,
    FitResult,
    FitResultBase,
    PhysicalFitResult,
    fit_status,
)
from markovmix.fitting.synthetic import synthesize, synthesize_physical
from markovmix.results.base import OPTIMUM_METHODS, STATUSES, ResultBase

#: photographed every 30 s = 5 transitions of 0.1 min, for 6 min (as tests/test_fit.py)
STEPS = list(range(5, 61, 5))
SD = 0.03

#: the keys every fit's JSON has, whichever kind
SHARED_KEYS = {
    "kind",
    "scene",
    "components",
    "status",
    "message",
    "parameters",
    "standard_errors",
    "residual_norm",
    "correlation",
    "weighted",
    "residual_variance",
    "n_points",
    "dof",
    "bounds",
    "bounds_lowered",
    "at_bound",
    "success",
    "solver_message",
    "nfev",
    "data",
    "notes",
}


@pytest.fixture(scope="module")
def scene():
    return load_scene("paper-experiment")


@pytest.fixture(scope="module")
def data(scene):
    return synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(11))


@pytest.fixture(scope="module")
def chain_fit(scene, data):
    return fit(load_scene({**scene.model_dump(), "dispersion": 0.1}), data, ["dispersion"])


@pytest.fixture(scope="module")
def physical_fit():
    truth = bed()
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5))
    return fit_physical(
        [(start_of(truth, velocity=False), data)], ["dispersion_coefficient"], n_samples=16
    )


def with_sd(scene, data, sd):
    """``data`` with another sd column (the same points)."""
    return make_measurements(
        scene, data.step, data.component, data.cell + 1, data.fraction, np.full(data.n, sd)
    )


def test_both_fits_have_the_shape_of_every_result(chain_fit, physical_fit):
    for r, kind in ((chain_fit, "fit"), (physical_fit, "physical fit")):
        assert isinstance(r, FitResultBase) and isinstance(r, ResultBase)
        assert r.kind == kind and r.status in STATUSES
        assert (r.status, r.message) == ("ok", r.solver_message)
        assert r.scene_name == r.scene.name and r.components == tuple(r.scene.component_names)
        assert r.states is r.profiles
        np.testing.assert_array_equal(r.final_state, r.profiles[-1])
        d = r.to_dict()
        json.dumps(d, allow_nan=False)
        assert SHARED_KEYS <= set(d), SHARED_KEYS - set(d)
        assert (d["kind"], d["status"], d["components"]) == (kind, "ok", list(r.components))
        # a fit's answer is a scene: "scene" is the fitted scene itself, with its name
        assert d["scene"]["name"] == r.scene_name
        assert d["message"] == d["solver_message"] == r.solver_message
        assert r.summary().splitlines()[0] == r._header()
        assert repr(r) == f"<{type(r).__name__} {r._header()}>"


def test_the_times_of_the_states_are_the_measured_times(chain_fit, physical_fit, scene):
    # the chain: the measured steps times the transition duration (0.1 min)
    np.testing.assert_allclose(chain_fit.time, np.array(STEPS) * 0.1, rtol=1e-12)
    assert chain_fit.states.shape == (len(STEPS), 3, scene.cells)
    no_dt = load_scene({**scene.model_dump(), "transition_duration": None})
    r = fit(no_dt, make_measurements(no_dt, [5], [0], [1], [0.3]))
    assert r.time is None  # rows are transitions: no time axis
    np.testing.assert_array_equal(physical_fit.time, PHOTOS)
    assert physical_fit.states.shape == (len(PHOTOS), 2, 10)


def test_the_physical_optimum_time_speaks_the_shared_vocabulary(physical_fit):
    ot = physical_fit.optimum_time
    assert set(ot) == {"mixture", "interval", "method"}
    assert ot["interval"][0] < ot["mixture"] < ot["interval"][1]
    assert physical_fit.optimum_method == "smoothed" and "smoothed" in OPTIMUM_METHODS
    d = physical_fit.to_dict()
    assert d["optimum_method"] == "smoothed" and d["optimum_time"]["mixture"] == ot["mixture"]


def test_both_results_pickle(chain_fit, physical_fit):
    for r in (chain_fit, physical_fit):
        back = pickle.loads(pickle.dumps(r))
        assert type(back) is type(r)
        assert back.to_dict() == r.to_dict() and back.summary() == r.summary()
        np.testing.assert_array_equal(back.profiles, r.profiles)


def test_the_kinds_hold_only_their_own_fields():
    import dataclasses

    shared = {f.name for f in dataclasses.fields(FitResultBase)}
    own = {
        cls: {f.name for f in dataclasses.fields(cls)} - shared
        for cls in (FitResult, PhysicalFitResult)
    }
    assert own[FitResult] == {"predicted", "scene", "initial", "profile_steps"}
    assert own[PhysicalFitResult] == {
        "intervals",
        "linear_intervals",
        "open_intervals",
        "units",
        "optimum_time",
        "model",
        "cells",
        "scenes",
        "experiments",
        "profile_times",
    }


# -- the status --------------------------------------------------------------------------


def test_poor_fit_threshold_against_the_closed_form_chi2_tail():
    # P(chi2_2 >= s) = exp(-s / 2): the threshold POOR_FIT_P is crossed at s = -2 ln(p)
    s = -2 * math.log(POOR_FIT_P)
    assert fit_status(True, "done", 5, True, s * (1 - 1e-6), 2) == ("ok", "done")
    status, message = fit_status(True, "done", 5, True, s * (1 + 1e-6), 2)
    assert status == "poor fit" and "check the sd column" in message
    # without sd the scatter is estimated from the residuals: no test of the fit exists
    assert fit_status(True, "done", 5, False, 1e6, 2) == ("ok", "done")
    status, message = fit_status(False, "max_nfev reached", 1, True, 0.0, 2)
    assert status == "not converged" and "max_nfev reached" in message and "max_nfev" in message


def test_sd_ten_times_too_small_is_a_poor_fit(scene, data, chain_fit):
    # the noise is N(0, 0.03^2); an sd column of 0.003 makes chi2 about 100 x dof
    start = load_scene({**scene.model_dump(), "dispersion": 0.1})
    r = fit(start, with_sd(scene, data, SD / 10), ["dispersion"])
    assert r.success and r.status == "poor fit"
    assert r.residual_norm**2 > 50 * r.dof
    assert "status: poor fit: chi2" in r.summary() and r.to_dict()["status"] == "poor fit"
    # the same points with their true sd: chi2 per dof near 1 (this seed: checked ok)
    assert chain_fit.status == "ok" and 0.8 < chain_fit.residual_norm**2 / chain_fit.dof < 1.2


def test_a_search_out_of_evaluations_is_not_converged(scene, data):
    start = load_scene({**scene.model_dump(), "dispersion": 0.1})
    r = fit(start, data, ["dispersion", "segregation_rates"], max_nfev=1)
    assert not r.success and r.status == "not converged"
    assert r.solver_message in r.message and "max_nfev" in r.message
    assert f"status: not converged: {r.message}" in r.summary()
    truth = bed()
    pdata = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5))
    p = fit_physical(
        [(start_of(truth), pdata)],
        ["dispersion_coefficient", "segregation_velocities[0][1]"],
        intervals=False,
        n_samples=0,
        max_nfev=1,
    )
    assert not p.success and p.status == "not converged"
    assert p.to_dict()["status"] == "not converged"


def test_plot_fit_names_what_it_was_given():
    from markovmix.plot.fit import plot_fit

    with pytest.raises(MarkovmixError, match="result is dict, not a fit's result"):
        plot_fit({})  # type: ignore[arg-type]


# -- chi2 per degree of freedom: one rule, stated two ways ---------------------------


@pytest.mark.parametrize("dof", [1, 2, 10, 214, 2000])
def test_the_poor_fit_limit_per_dof_is_the_tail_probability(dof):
    from scipy import stats

    from markovmix.fitting.result import poor_fit_limit

    limit = poor_fit_limit(dof)
    # the limit is where P(chi2_dof >= S) crosses POOR_FIT_P: the same rule either way
    assert stats.chi2.sf(limit * dof, dof) == pytest.approx(POOR_FIT_P, rel=1e-9)
    assert fit_status(True, "done", 5, True, limit * dof * (1 - 1e-9), dof)[0] == "ok"
    assert fit_status(True, "done", 5, True, limit * dof * (1 + 1e-9), dof)[0] == "poor fit"
    # "about 3 per dof" holds near 10 dof only; with many points the limit nears 1
    assert {1: 10.83, 2: 6.91, 10: 2.96, 214: 1.33, 2000: 1.10}[dof] == pytest.approx(
        limit, abs=0.01
    )


def test_every_fit_reports_chi2_per_dof(chain_fit, physical_fit):
    from scipy import stats

    for r in (chain_fit, physical_fit):
        d = r.to_dict()
        ss = r.residual_norm**2
        assert d["chi2"] == pytest.approx(ss, rel=1e-15)
        assert d["chi2_per_dof"] == pytest.approx(ss / r.dof, rel=1e-15) == r.chi2_per_dof
        assert d["chi2_probability"] == pytest.approx(stats.chi2.sf(ss, r.dof), rel=1e-12)
        assert d["poor_fit_limit"] > 1 and d["fixed"] == [] and d["scheme"] == "upwind"
        assert "against the sd: P(chi2_" in r.summary()
    # without sd there is no test: the sum of squares per dof is the estimated scatter
    start = load_scene({**chain_fit.initial.model_dump()})
    data = chain_fit.data
    plain = make_measurements(start, data.step, data.component, data.cell + 1, data.fraction)
    r = fit(start, plain, ["dispersion"])
    d = r.to_dict()
    assert d["chi2_probability"] is None and d["poor_fit_limit"] is None
    assert d["chi2_per_dof"] == pytest.approx(r.residual_variance, rel=1e-12)


def test_a_poor_fit_names_its_likely_causes(scene, data):
    start = load_scene({**scene.model_dump(), "dispersion": 0.1})
    r = fit(start, with_sd(scene, data, SD / 10), ["dispersion"])
    msg = r.message
    assert (
        r.status == "poor fit" and f"above the {r.to_dict()['poor_fit_limit']:.3g} per dof" in msg
    )
    for cause in (
        "(1) a rate whose truth is zero: under the proportional rule the model jumps",
        "(2) the wrong exchange rule: the scene's is 'proportional'; try 'pairwise'",
        "(3) the chain's own resolution",
        "(4) the sd understate the scatter (check the sd column",
    ):
        assert cause in msg, cause
    truth = bed()
    pdata = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5))
    small = make_depth_measurements_like(truth, pdata, 0.002)
    p = fit_physical(
        [(start_of(truth, velocity=False), small)],
        ["dispersion_coefficient"],
        intervals=False,
        n_samples=0,
    )
    assert p.status == "poor fit"
    assert "(2) the discretization: the model at 10 cells is not converged in space" in p.message
    assert "fit with cells 'auto'" in p.message


def make_depth_measurements_like(scene, data, sd):
    from markovmix.fitting.data import make_depth_measurements

    return make_depth_measurements(
        scene, data.time, data.component, data.top, data.bottom, data.fraction, sd
    )
