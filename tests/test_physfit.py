"""Physical fits: physical units, measurements as taken, several experiments, intervals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from markovmix import cli, load_physical
from markovmix.engine.march import Observe, march
from markovmix.errors import FitError
from markovmix.fitting.data import (
    DataError,
    load_depth_measurements,
    make_depth_measurements,
    parse_depth_measurements,
)
from markovmix.fitting.experiments import Experiment, common_spacing, layer_weights
from markovmix.fitting.optimum import smooth_minimum
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.physical_parameters import PhysParameter
from markovmix.fitting.synthetic import synthesize_physical
from markovmix.scene.physical import Layer, PhysicalScene
from markovmix.scene.spec import Component
from markovmix.studies.uncertainty import normal_draws

D_TRUE, V_TRUE = 1.2, 2.0
FREE = ["dispersion_coefficient", "segregation_velocities[0][1]"]


def bed(
    fine: float = 3.0,
    D: float = D_TRUE,
    V: float = V_TRUE,
    *,
    cells: int = 10,
    dt: float | str = 0.05,
    duration: float = 5.0,
) -> PhysicalScene:
    return PhysicalScene(
        name=f"bed{fine:g}",
        components=[Component(name="fine"), Component(name="coarse")],
        height=10.0,
        cells=cells,
        dispersion_coefficient=D,
        segregation_velocities=[[0.0, V], [0.0, 0.0]],
        dt=dt,
        initial_layers=[
            Layer(component="fine", thickness=fine),
            Layer(component="coarse", thickness=10.0 - fine),
        ],
        duration=duration,
        time_unit="min",
        length_unit="cm",
    )


PHOTOS = np.arange(1, 11) * 0.5


def start_of(sc: PhysicalScene, *, velocity: bool = True) -> PhysicalScene:
    """The scene a user writes before fitting: D (and V, when it is free) away from the truth."""
    V = 1.2 if velocity else sc.segregation_velocities[0][1]
    return sc.replace(dispersion_coefficient=0.6, segregation_velocities=[[0, V], [0, 0]])


# -- measurements as taken -----------------------------------------------------------------


def test_depth_csv_round_trip_and_cells_as_depths(tmp_path):
    sc = bed()
    text = "time,component,cell,fraction\n0.5,fine,2,0.4\n"
    m = parse_depth_measurements(text, sc)
    assert (m.top[0], m.bottom[0]) == (1.0, 2.0)
    data = synthesize_physical(sc, [0.5, 1.25], [(0.0, 2.5), (2.5, 10.0)], sd=0.01, seed=0)
    data.write_csv(tmp_path / "d.csv")
    back = load_depth_measurements(tmp_path / "d.csv", sc)
    for k in ("time", "component", "top", "bottom", "fraction", "sd"):
        np.testing.assert_array_equal(getattr(back, k), getattr(data, k))


@pytest.mark.parametrize(
    "row, text",
    [
        ("6.0,fine,0,1,0.5", "within the scene's duration"),
        ("-1,fine,0,1,0.5", "within the scene's duration"),
        ("1.0,fine,2,1,0.5", "is not below depth_top"),
        ("1.0,fine,0,11,0.5", "is not a depth in the bed"),
        ("1.0,sand,0,1,0.5", "is not a component"),
        ("1.0,fine,0,1,50", "not a percentage"),
    ],
)
def test_bad_depth_rows_name_line_column_value_and_fix(row, text):
    with pytest.raises(DataError, match="line 2") as exc:
        parse_depth_measurements("time,component,depth_top,depth_bottom,fraction\n" + row, bed())
    assert text in str(exc.value)


def test_a_step_column_is_refused_with_the_reason():
    with pytest.raises(DataError, match="give 'time' in min, not 'step'"):
        parse_depth_measurements("step,component,cell,fraction\n1,fine,1,0.5\n", bed())
    with pytest.raises(DataError, match="either 'cell' or 'depth_top,depth_bottom'"):
        parse_depth_measurements("time,component,cell,depth_top,depth_bottom,fraction\n", bed())


def test_layer_weights_average_the_cells_a_layer_covers():
    W = layer_weights(np.array([0.0, 0.25, 1.0]), np.array([1.0, 0.75, 10.0]), 10.0, 20)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    np.testing.assert_allclose(W[0, :2], [0.5, 0.5])
    np.testing.assert_allclose(W[1, :2], [0.5, 0.5])  # [0.25, 0.75] is half of each cell
    assert W[2, :2].sum() == 0 and np.allclose(W[2, 2:], 1 / 18)


def test_common_spacing_finds_the_photograph_interval():
    assert common_spacing(np.array([0.5, 1.0, 1.5, 3.0])) == 0.5
    assert common_spacing(np.array([0.0, 1.5, 2.0, 2.5])) == 0.5  # smallest gap
    assert common_spacing(np.array([0.31, 0.97, 1.4])) is None


def test_times_between_transitions_are_interpolated_from_the_engines_states():
    sc = bed(dt="auto")
    times = np.array([0.31, 0.97, 1.4])
    data = make_depth_measurements(sc, times, [0, 0, 1], [0, 2, 5], [1, 3, 10], [0.5] * 3)
    e = Experiment(
        sc, data, [], m=10, model="chain", corner=(D_TRUE, np.array(sc.segregation_velocities))
    )
    assert e.time_mode == "interpolate"
    got = e.predict(np.empty((1, 0)))[0]
    nu = np.array(sc.segregation_velocities)[None] * e.dt / 1.0
    d = np.array([D_TRUE * e.dt])
    run = march(
        sc.profile(10)[None],
        nu,
        d,
        int(times[-1] / e.dt) + 2,
        observe=Observe(sigma=False, states="all"),
    )
    S = run.states[:, 0]
    for i, (t, a, lo, hi) in enumerate(zip(times, [0, 0, 1], [0, 2, 5], [1, 3, 10])):
        k = int(np.floor(t / e.dt))
        w = t / e.dt - k
        cellavg = S[:, a, lo:hi].mean(axis=-1)
        assert got[i] == pytest.approx((1 - w) * cellavg[k] + w * cellavg[k + 1], rel=1e-12)
        assert 0 < w < 1


def test_photographs_every_30s_are_hit_exactly():
    sc = bed(dt="auto")
    data = synthesize_physical(sc, PHOTOS, sd=0.01, seed=np.random.default_rng(0))
    e = Experiment(
        sc, data, [], m=10, model="chain", corner=(D_TRUE, np.array(sc.segregation_velocities))
    )
    assert e.time_mode == "hit"
    q = PHOTOS / e.dt
    np.testing.assert_allclose(q, np.round(q), rtol=0, atol=1e-9)
    assert e.dt <= 0.9 / (2 * D_TRUE + V_TRUE)  # valid at the box's corner (dx = 1 cm)


def test_smooth_minimum_finds_the_vertex_between_samples():
    t = np.arange(0.0, 2.0, 0.1)
    for t0 in (0.73, 0.75, 1.01):
        y = np.cosh(3 * (t - t0))  # smooth, not a parabola
        assert smooth_minimum(t, y) == pytest.approx(t0, abs=2e-4)
    assert smooth_minimum(t, t) == 0.0  # at an end: the end


# -- the fit -------------------------------------------------------------------------------


def test_fit_recovers_d_and_v_in_physical_units_within_their_intervals():
    truth = bed()
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5))
    r = fit_physical([(start_of(truth), data)], FREE)
    assert r.units == {
        "dispersion_coefficient": "cm^2/min",
        "segregation_velocities[0][1]": "cm/min",
    }
    for name, true in zip(FREE, (D_TRUE, V_TRUE)):
        lo, hi = r.intervals[name]
        assert lo < true < hi, (name, r.intervals)
        assert lo < r.parameters[name] < hi
        # the profile interval and the linearised one agree where the model is near linear
        la, lb = r.linear_intervals[name]
        assert abs((hi - lo) / (lb - la) - 1) < 0.2
        assert r.standard_errors[name] > 0
    assert r.profiles.shape == (len(PHOTOS), 2, 10) and r.data is data
    fitted = r.scene
    assert isinstance(fitted, PhysicalScene)
    assert (fitted.height, fitted.cells, fitted.length_unit, fitted.time_unit) == (
        10.0,
        10,
        "cm",
        "min",
    )
    assert fitted.dispersion_coefficient == r.parameters["dispersion_coefficient"]
    ot = r.optimum_time
    assert ot["interval"][0] < ot["mixture"] < ot["interval"][1]
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    for key in (
        "parameters",
        "standard_errors",
        "intervals",
        "units",
        "optimum_time",
        "residual_norm",
        "scene",
        "correlation",
        "notes",
        "bounds",
    ):
        assert key in d


def test_optimum_time_interval_contains_the_truths_optimum():
    truth = bed()
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5))
    r = fit_physical([(start_of(truth, velocity=False), data)], ["dispersion_coefficient"])
    e = Experiment(
        truth,
        data,
        [PhysParameter("dispersion_coefficient")],
        m=10,
        model="chain",
        corner=(4 * 0.6, np.array(truth.segregation_velocities)),
    )
    t, s = e.sigma_curve(np.array([[D_TRUE]]), truth.duration)
    t_true = smooth_minimum(t, s[0])
    a, b = r.optimum_time["interval"]
    assert a < t_true < b


def test_parameter_draws_have_the_normal_quantiles_in_every_direction():
    # a covariance as correlated as the fitted D and V (-0.70): the percentile interval of
    # every projection u.x must be +-1.96 sd(u.x); independent draws (400) miss by about
    # 5 % (sd over seeds), and with the fit's fixed seed that miss is the same in every fit
    cov = np.array([[0.073**2, -0.7 * 0.073 * 0.022], [-0.7 * 0.073 * 0.022, 0.022**2]])
    x = np.array([1.2, 2.0])
    Y = normal_draws(x, cov, 512, seed=0)
    L = np.linalg.cholesky(cov)
    for a in np.linspace(0, np.pi, 12, endpoint=False):
        u = np.linalg.solve(L.T, [np.cos(a), np.sin(a)])  # all directions in whitened space
        lo, hi = np.percentile((Y - x) @ u, [2.5, 97.5], method="hazen")
        # measured over 50 scrambling seeds: sd 1.2 %, worst 4 %; seed 0 within 2.5 %
        assert (hi - lo) / (2 * 1.959964 * np.sqrt(u @ cov @ u)) == pytest.approx(1, abs=0.025)
    np.testing.assert_allclose(np.cov(Y.T), cov, rtol=0.05)


@pytest.mark.parametrize("with_sd", [True, False])
def test_one_parameter_optimum_interval_is_the_image_of_the_linear_interval(with_sd):
    # with one free parameter the optimum time is a monotone function of it, so the
    # percentiles of t_opt(D) over N(D_hat, se^2) are t_opt at D_hat -+ 1.96 se, and without
    # sd (24 points, 23 dof) at D_hat -+ t_23 se: the linearised interval's ends, mapped
    truth = bed()
    data = synthesize_physical(
        truth,
        [0.5, 1.0, 2.0, 4.0],
        [(0, 2), (2, 5), (5, 10)],
        sd=0.06,
        seed=8,
        with_sd=with_sd,
    )
    r = fit_physical(
        [(start_of(truth, velocity=False), data)], ["dispersion_coefficient"], intervals=False
    )
    e = Experiment(
        truth,
        data,
        [PhysParameter("dispersion_coefficient")],
        m=10,
        model="chain",
        corner=(4 * 0.6, np.array(truth.segregation_velocities)),
    )
    la, lb = r.linear_intervals["dispersion_coefficient"]
    t, s = e.sigma_curve(np.array([[lb], [la]]), truth.duration)  # t_opt falls with D
    image = [smooth_minimum(t, s[0]), smooth_minimum(t, s[1])]
    a, b = r.optimum_time["interval"]
    # 512 stratified draws put a quantile within half a stratum (0.5 / 512) of its place,
    # 0.017 sd at the 2.5 % point (0.9 % of the half-width; measured 1.2 % and 0.5 %);
    # 400 independent draws missed by 6 % here, and normal quantiles without sd by 10 %
    half = (image[1] - image[0]) / 2
    assert abs(a - image[0]) < 0.02 * half and abs(b - image[1]) < 0.02 * half


def test_more_cells_than_photographed_layers():
    truth = bed(cells=20, dt=0.025)
    layers = [(2.0 * j, 2.0 * (j + 1)) for j in range(5)]  # five 2 cm layers
    data = synthesize_physical(truth, PHOTOS, layers, sd=0.02, seed=np.random.default_rng(3))
    r = fit_physical([(start_of(truth, velocity=False), data)], ["dispersion_coefficient"])
    lo, hi = r.intervals["dispersion_coefficient"]
    assert lo < D_TRUE < hi
    assert r.scene.cells == 20


def test_global_fit_of_repeats_and_a_thin_layer_run():
    rng = np.random.default_rng(11)
    runs = [bed(3.0), bed(3.0), bed(1.0)]
    exps = [(start_of(sc), synthesize_physical(sc, PHOTOS, sd=0.03, seed=rng)) for sc in runs]
    r = fit_physical(exps, FREE)
    alone = fit_physical(exps[:1], FREE)
    for name, true in zip(FREE, (D_TRUE, V_TRUE)):
        lo, hi = r.intervals[name]
        assert lo < true < hi
        # three runs determine the parameters better than one
        assert r.standard_errors[name] < alone.standard_errors[name]
    assert len(r.scenes) == 3 and r.scenes[2].initial_layers[0].thickness == 1.0
    assert [e["n_points"] for e in r.experiments] == [200, 200, 200]


@pytest.mark.slow
def test_continuous_model_recovers_its_own_truth():
    truth = bed(duration=3.0)
    times = [0.5, 1.0, 2.0, 3.0]
    data = synthesize_physical(
        truth,
        times,
        [(0, 2), (2, 5), (5, 10)],
        sd=0.01,
        seed=2,
        model="continuous",
    )
    r = fit_physical(
        [(start_of(truth, velocity=False), data)],
        ["dispersion_coefficient"],
        model="continuous",
        n_samples=8,
    )
    lo, hi = r.intervals["dispersion_coefficient"]
    assert lo < D_TRUE < hi
    assert r.experiments[0]["times"] == "exact" and r.experiments[0]["dt"] is None


@pytest.mark.parametrize(
    "kwargs, text",
    [
        ({"free": ["dispersion"]}, "dispersion_coefficient"),
        ({"free": ["segregation_velocities[1][0]"]}, "above the diagonal"),
        ({"free": FREE, "bounds": {"dispersion_coefficient": (2, 1)}}, "0 <= lo < hi"),
        ({"free": FREE, "bounds": {"dispersion": (0, 1)}}, "not free parameters"),
        ({"free": FREE, "model": "pde"}, "chain, continuous"),
        ({"free": FREE, "cells": 0}, "whole number of cells"),
    ],
)
def test_bad_fit_arguments_are_clear_errors(kwargs, text):
    truth = bed()
    data = synthesize_physical(truth, [1.0], sd=0.02, seed=np.random.default_rng(0))
    free = kwargs.pop("free")
    with pytest.raises(FitError, match=text):
        fit_physical([(truth, data)], free, **kwargs)


def test_mixed_sd_and_mismatched_scenes_are_refused():
    rng = np.random.default_rng(0)
    a = synthesize_physical(bed(), [1.0], sd=0.02, seed=rng)
    b = synthesize_physical(bed(), [1.0], sd=0.02, seed=rng, with_sd=False)
    with pytest.raises(FitError, match="some measurement files have an sd column"):
        fit_physical([(bed(), a), (bed(), b)], FREE)
    other = bed().replace(time_unit="s")
    with pytest.raises(FitError, match="same components and units"):
        fit_physical([(bed(), a), (other, a)], FREE)


def test_an_explicit_dt_lowers_the_box_and_says_so():
    truth = bed(dt=0.1)
    data = synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(1))
    r = fit_physical([(truth, data)], ["dispersion_coefficient"], intervals=False)
    assert r.bounds["dispersion_coefficient"][1] < 4 * D_TRUE
    assert any("lowered to keep the explicit dt valid" in n for n in r.notes)
    assert r.experiments[0]["dt"] == 0.1


def test_an_interval_that_reaches_the_box_is_open_and_says_so():
    truth = bed(D=0.02)
    data = synthesize_physical(truth, [0.5, 1.0], [(0, 5), (5, 10)], sd=0.05, seed=7)
    r = fit_physical(
        [(truth, data)],
        ["dispersion_coefficient"],
        bounds={"dispersion_coefficient": (0.0, 3.0)},
        n_samples=20,
    )
    lo, hi = r.intervals["dispersion_coefficient"]
    assert "dispersion_coefficient" in r.open_intervals
    assert lo == 0.0 and 0.02 < hi < 3.0
    assert any("stays below the 95 % level up to a bound" in n for n in r.notes)
    # the linearised interval is symmetric and so reaches below the physical range
    assert (
        r.linear_intervals["dispersion_coefficient"][0] < 0
        or "dispersion_coefficient" in r.at_bound
    )


# -- the command line ------------------------------------------------------------------------


def _cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    return rc, capsys.readouterr()


def test_cli_physical_fit_writes_json_and_physical_scene(tmp_path, capsys):
    truth = bed()
    (tmp_path / "bed.json").write_text(start_of(truth, velocity=False).to_json())
    synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5)).write_csv(
        tmp_path / "d.csv"
    )
    rc, cap = _cli(
        [
            "fit",
            tmp_path / "bed.json",
            tmp_path / "d.csv",
            "--free",
            "dispersion_coefficient",
            "--output",
            tmp_path / "f.json",
            "--scene-output",
            tmp_path / "fitted.json",
            "--cells",
            "10",
        ],
        capsys,
    )
    assert rc == 0, cap.err
    assert "profile-likelihood" in cap.out and "optimum mixing time" in cap.out
    out = json.loads((tmp_path / "f.json").read_text())
    assert out["units"] == {"dispersion_coefficient": "cm^2/min"}
    lo, hi = out["intervals"]["dispersion_coefficient"]
    assert lo < D_TRUE < hi
    assert set(out["optimum_time"]) >= {"mixture", "interval"}
    fitted = load_physical(tmp_path / "fitted.json")
    assert fitted.dispersion_coefficient == out["parameters"]["dispersion_coefficient"]


def test_cli_optimum_samples_set_the_optimum_times_interval(tmp_path, capsys):
    truth = bed()
    (tmp_path / "bed.json").write_text(start_of(truth, velocity=False).to_json())
    synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5)).write_csv(
        tmp_path / "d.csv"
    )
    got = {}
    for n in ("0", "16"):
        out = tmp_path / f"f{n}.json"
        rc, cap = _cli(
            ["fit", tmp_path / "bed.json", tmp_path / "d.csv", "--free",
             "dispersion_coefficient", "--optimum-samples", n, "--output", out],
            capsys,
        )  # fmt: skip
        assert rc == 0, cap.err
        got[n] = json.loads(out.read_text())
    # no sets: the optimum time without its interval; the fit itself is the same
    assert got["0"]["optimum_time"]["method"] == "not computed"
    assert got["0"]["optimum_time"]["interval"] == [None, None]
    assert got["0"]["parameters"] == got["16"]["parameters"]
    lo, hi = got["16"]["optimum_time"]["interval"]
    assert lo <= got["16"]["optimum_time"]["mixture"] <= hi
    assert "16 quasi-random parameter sets" in got["16"]["optimum_time"]["method"]
    with pytest.raises(SystemExit) as exc:
        cli.main(["fit", str(tmp_path / "bed.json"), str(tmp_path / "d.csv"),
                  "--optimum-samples", "-1"])  # fmt: skip
    assert exc.value.code == 2


def test_cli_physical_fit_draws_its_first_experiment(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    truth = bed()
    (tmp_path / "bed.json").write_text(truth.to_json())
    synthesize_physical(truth, [1.0, 2.0], [(0, 4), (4, 10)], sd=0.02, seed=5).write_csv(
        tmp_path / "d.csv"
    )
    rc, cap = _cli(
        [
            "fit",
            tmp_path / "bed.json",
            tmp_path / "d.csv",
            "--free",
            "dispersion_coefficient",
            "--cells",
            "20",
            "--plot",
            tmp_path / "f.png",
        ],
        capsys,
    )
    assert rc == 0, cap.err
    assert (tmp_path / "f.png").read_bytes().startswith(b"\x89PNG")


def test_cli_manifest_is_a_global_fit(tmp_path, capsys):
    rng = np.random.default_rng(4)
    entries = []
    for i, fine in enumerate((3.0, 1.0)):
        sc = bed(fine)
        (tmp_path / f"s{i}.json").write_text(start_of(sc, velocity=False).to_json())
        synthesize_physical(sc, PHOTOS, sd=0.02, seed=rng).write_csv(tmp_path / f"d{i}.csv")
        entries.append({"scene": f"s{i}.json", "data": f"d{i}.csv"})
    (tmp_path / "m.json").write_text(json.dumps({"experiments": entries}))
    rc, cap = _cli(
        [
            "fit",
            tmp_path / "m.json",
            "--free",
            "dispersion_coefficient",
            "--output",
            tmp_path / "f.json",
        ],
        capsys,
    )
    assert rc == 0, cap.err
    assert json.loads((tmp_path / "f.json").read_text())["n_points"] == 400


def test_cli_bad_physical_inputs_exit_2_and_write_nothing(tmp_path, capsys):
    truth = bed()
    (tmp_path / "bed.json").write_text(truth.to_json())
    (tmp_path / "chain.json").write_text(truth.to_scene().to_json())
    (tmp_path / "auto.json").write_text(bed(dt="auto").to_json())
    synthesize_physical(truth, PHOTOS, sd=0.02, seed=np.random.default_rng(5)).write_csv(
        tmp_path / "d.csv"
    )
    (tmp_path / "late.csv").write_text("time,component,cell,fraction\n9,fine,1,0.5\n")
    (tmp_path / "bad.json").write_text('{"experiments": [{"scene": "bed.json"}]}')
    b, d = tmp_path / "bed.json", tmp_path / "d.csv"
    out = tmp_path / "f.json"
    free = ["--free", "dispersion_coefficient"]
    for argv, text in [
        ([b, d, b], "give SCENE DATA.csv pairs"),
        ([tmp_path / "bad.json"], "manifest"),
        (
            [tmp_path / "chain.json", d] + free,
            "a chain scene, but the free parameters are physical",
        ),
        ([b, tmp_path / "late.csv"] + free, "within the scene's duration"),
        ([b, d, "--cells", "20", "--free", "dispersion"], "--cells applies to physical fits"),
        ([b, d, "--model", "continuous", "--free", "dispersion"], "--model applies"),
        ([b, d, "--optimum-samples", "8", "--free", "dispersion"], "--optimum-samples applies"),
        ([b, d, b, d, "--free", "dispersion"], "a global fit shares physical parameters"),
        ([b, d, "--output", out, "--scene-output", out] + free, "two different files"),
        ([b, d, "--scene-output", tmp_path / "x.csv"] + free, "unknown extension"),
        (
            [tmp_path / "auto.json", d, "--bound", "dispersion_coefficient=0,1e18"] + free,
            "lower the upper bounds",
        ),
    ]:
        rc, cap = _cli(
            ["fit", *argv, "--output", out] if "--output" not in argv else ["fit", *argv], capsys
        )
        assert rc == 2, (argv, cap.err)
        assert text in cap.err, (argv, cap.err)
        assert not out.exists()
    with pytest.raises(SystemExit) as exc:
        cli.main(["fit", str(b), str(d), "--cells", "0"])
    assert exc.value.code == 2


def test_cli_chain_fit_can_write_the_fitted_scene(tmp_path, capsys):
    sc = bed().to_scene()
    (tmp_path / "s.json").write_text(sc.to_json())
    rows = ["time,component,cell,fraction"] + [
        f"1.0,fine,{j + 1},{0.3 if j < 3 else 0.0}" for j in range(10)
    ]
    (tmp_path / "d.csv").write_text("\n".join(rows) + "\n")
    rc, cap = _cli(
        [
            "fit",
            tmp_path / "s.json",
            tmp_path / "d.csv",
            "--free",
            "dispersion",
            "--scene-output",
            tmp_path / "fs.json",
        ],
        capsys,
    )
    assert rc == 0, cap.err
    assert "segregation_rates" in (tmp_path / "fs.json").read_text()


NUMBERS = ["0", "3", "-1", "nan", "inf", "", "auto", "9" * 400, str(10**18), "1e-320", "20"]


@pytest.mark.slow
@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    cells=st.sampled_from(NUMBERS),
    model=st.sampled_from(["chain", "continuous", "pde", ""]),
    hi=st.sampled_from(NUMBERS),
    free=st.sampled_from(
        [
            "dispersion_coefficient",
            "segregation_velocities",
            "segregation_velocities[0][0]",
            "segregation_velocities[fine][coarse]",
            "dispersion_coefficient[0]",
        ]
    ),
)
def test_fuzz_physical_options_exit_0_or_2(tmp_path, cells, model, hi, free):
    truth = bed(duration=1.0)
    b, d = tmp_path / "bed.json", tmp_path / "d.csv"
    if not b.exists():
        b.write_text(truth.to_json())
        synthesize_physical(truth, [0.5, 1.0], [(0, 5), (5, 10)], sd=0.02, seed=0).write_csv(d)
    argv = [
        "fit",
        str(b),
        str(d),
        "--free",
        free,
        "--cells",
        cells,
        "--model",
        model,
        "--bound",
        f"{free}=0,{hi}",
        # two parameter sets for the optimum time's interval, not 64 to 512: the options
        # fuzzed here decide how the fit is set up, and the sampled runs were most of a
        # continuous fit's 3 to 20 s
        "--optimum-samples",
        "2",
        "--output",
        str(tmp_path / "f.json"),
    ]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse refuses an option's value
        rc = exc.code
    assert rc in (0, 2)
