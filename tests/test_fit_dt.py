"""The time step of a physical chain fit: a scene's explicit dt is the model the user chose
and is kept; an automatic dt divides the duration, so that the fitted scene runs the fitted
chain; and where the dt shapes the result, a note says how."""

from __future__ import annotations

import numpy as np
from test_physfit import D_TRUE, PHOTOS, bed, start_of

from markovmix.fitting.experiments import Experiment
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.synthetic import synthesize_physical


def _experiment(sc, times):
    data = synthesize_physical(bed(dt=0.05), times, sd=0.01, seed=np.random.default_rng(0))
    return Experiment(
        sc,
        data,
        [],
        m=sc.cells,
        model="chain",
        corner=(D_TRUE, np.array(sc.segregation_velocities)),
    )


def test_an_explicit_dt_is_kept_when_the_photographs_are_not_whole_transitions_of_it():
    # photographs every 0.35 min with dt 0.1: the user's dt, with interpolated times
    # (before, the fit ran at 0.35 / 4 = 0.0875 and wrote dt 0.1 into the fitted scene)
    times = np.arange(1, 11) * 0.35
    e = _experiment(bed(dt=0.1), times)
    assert (e.dt, e.time_mode) == (0.1, "interpolate")
    # photographs every 0.25 min: still 0.1 (before, 0.25 / 3 = 0.0833)
    e = _experiment(bed(dt=0.1), np.arange(1, 11) * 0.25)
    assert (e.dt, e.time_mode) == (0.1, "interpolate")
    # photographs every 0.5 min are whole transitions of 0.1
    e = _experiment(bed(dt=0.1), PHOTOS)
    assert (e.dt, e.time_mode) == (0.1, "hit")


def test_an_automatic_dt_without_a_common_spacing_divides_the_duration():
    sc = bed(dt="auto")
    e = _experiment(sc, np.array([0.31, 0.97, 1.4, 4.2]))
    assert e.time_mode == "interpolate"
    k = sc.duration / e.dt
    assert abs(k - round(k)) <= 1e-9 * k
    assert e.dt <= 0.9 / (2 * D_TRUE + 2.0)  # still valid at the box's corner (dx = 1 cm)


def test_measurements_at_time_zero_only_are_transition_zero():
    e = _experiment(bed(dt="auto"), np.array([0.0]))
    assert e.time_mode == "hit"


def test_the_fitted_scene_carries_the_dt_the_fit_ran():
    truth = bed(dt=0.1)
    times = np.arange(1, 11) * 0.35
    data = synthesize_physical(truth, times, sd=0.02, seed=np.random.default_rng(2))
    r = fit_physical(
        [(start_of(truth, velocity=False), data)], ["dispersion_coefficient"], intervals=False
    )
    assert r.experiments[0]["dt"] == 0.1
    assert r.scenes[0].dt == 0.1
    r = fit_physical(
        [(start_of(bed(dt="auto"), velocity=False), data)],
        ["dispersion_coefficient"],
        intervals=False,
    )
    assert r.scenes[0].dt == r.experiments[0]["dt"]


def test_an_automatic_dt_says_the_estimates_belong_to_it():
    truth = bed(dt="auto")
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(3))
    r = fit_physical(
        [(start_of(truth, velocity=False), data)], ["dispersion_coefficient"], intervals=False
    )
    assert any("was chosen for the box's upper corner" in n for n in r.notes)
    # an explicit dt is the user's: no such note
    truth = bed(dt=0.05)
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(3))
    r = fit_physical(
        [(start_of(truth, velocity=False), data)], ["dispersion_coefficient"], intervals=False
    )
    assert not any("was chosen for the box's upper corner" in n for n in r.notes)


def test_an_estimate_on_a_bound_the_explicit_dt_lowered_says_to_give_a_smaller_dt():
    # D = 2.4 with dt 0.1 on this bed: the start (0.6) leaves room, but keeping dt 0.1 valid
    # over the box lowers D's upper bound below the truth, and the fit ends on it
    truth = bed(D=2.4, V=1.0, dt=0.1)
    data = synthesize_physical(truth, PHOTOS, sd=0.005, seed=np.random.default_rng(4))
    start = start_of(truth)
    r = fit_physical([(start, data)], ["dispersion_coefficient", "segregation_velocities[0][1]"])
    hi = r.bounds["dispersion_coefficient"][1]
    assert hi < 2.4 and hi - r.parameters["dispersion_coefficient"] <= 1e-7 * hi
    pinned = [n for n in r.notes if "an upper bound lowered" in n]
    assert pinned and "give a smaller dt" in pinned[0]
