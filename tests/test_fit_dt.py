"""The time step of a physical chain fit: a scene's explicit dt is the model the user chose
and is kept; an automatic dt divides the duration, so that the fitted scene runs the fitted
chain; and where the dt shapes the result, a note says how."""

from __future__ import annotations

import numpy as np
import pytest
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


# -- the data's dt: a run export carries the dt of its run ------------------------------


def _run_export(tmp_path, truth):
    from markovmix import simulate, write_result

    run = simulate(truth.to_scene(), store_states=True)  # the whole duration
    write_result(tmp_path / "run.csv", run)
    return tmp_path / "run.csv"


def test_a_run_export_is_fitted_at_the_dt_of_its_run(tmp_path):
    from markovmix.fitting.data import load_depth_measurements

    truth = bed(dt="auto", D=1.5)
    path = _run_export(tmp_path, truth)
    start = start_of(truth, velocity=False)  # dt 'auto' too, from other values
    data = load_depth_measurements(path, start)
    # the file's own dt (time / step), not the start scene's automatic one
    assert data.dt == pytest.approx(truth.transition_duration(), rel=1e-12)
    assert data.dt != pytest.approx(start.transition_duration(), rel=1e-3)
    r = fit_physical([(start, data)], ["dispersion_coefficient"], n_samples=0)
    e = r.experiments[0]
    assert (e["dt"], e["dt_from"], e["times"]) == (data.dt, "data", "hit")
    # noise-free data of that very chain: the truth, to the search's tolerance
    assert r.parameters["dispersion_coefficient"] == pytest.approx(1.5, rel=1e-8)
    assert not any("was chosen for the box's upper corner" in n for n in r.notes)
    # without the step column the fit chooses its own dt for the box (before, always):
    # another chain, another numerical diffusion, and an interval that misses the truth
    text = path.read_text().splitlines()
    no_step = "\n".join(line.split(",", 1)[1] for line in text)
    from markovmix.fitting.data import parse_depth_measurements

    plain = parse_depth_measurements(no_step, start, "no-step.csv")
    assert plain.dt is None
    r2 = fit_physical([(start, plain)], ["dispersion_coefficient"], n_samples=0)
    lo, hi = r2.intervals["dispersion_coefficient"]
    assert r2.experiments[0]["dt_from"] == "fit" and not lo <= 1.5 <= hi
    assert any("was chosen for the box's upper corner" in n for n in r2.notes)


def test_the_datas_dt_where_the_fit_cannot_run_at_it_says_why(tmp_path):
    from markovmix.fitting.data import load_depth_measurements

    truth = bed(dt="auto", D=1.5)
    start = start_of(truth, velocity=False)
    data = load_depth_measurements(_run_export(tmp_path, truth), start)
    # the note is decided before the search, so the continuum's (an ODE solve per
    # evaluation, seconds per search) is cut short at 2 evaluations: its status is then
    # "not converged", which this test does not look at
    for kw, why in (
        ({"cells": 20}, "the fit runs at 20 cells, their run at the scene's 10"),
        ({"model": "continuous", "max_nfev": 2}, "the continuous model has no time step"),
    ):
        r = fit_physical(
            [(start, data)], ["dispersion_coefficient"], intervals=False, n_samples=0, **kw
        )
        note = next(n for n in r.notes if "the data carry the dt" in n)
        assert why in note and r.experiments[0]["dt_from"] != "data"


def test_a_step_that_contradicts_the_files_own_dt_is_refused():
    from markovmix.fitting.data import DataError, parse_depth_measurements

    sc = bed(dt="auto")
    rows = [f"{4 * k},{0.2 * k!r},fine,1,0.5" for k in range(6)]
    good = "step,time,component,cell,fraction\n" + "\n".join(rows) + "\n"
    # the file's dt is the median of time / step over its rows past step 0
    assert parse_depth_measurements(good, sc).dt == pytest.approx(0.05, rel=1e-12)
    bad = good.replace("12,0.6000000000000001", "13,0.6000000000000001")
    assert bad != good
    with pytest.raises(
        DataError, match=r"line 5, column step: '13' is t = 0.65 min at the file's dt 0.05 min"
    ):
        parse_depth_measurements(bad, sc)
    # the dt survives a round trip through the CSV (written as a step column)
    data = parse_depth_measurements(good, sc)
    back = parse_depth_measurements(data.to_csv_text(), sc)
    assert back.dt == data.dt and back.to_csv_text().startswith("step,time,")
