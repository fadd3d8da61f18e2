"""Fitting scenes to measurements, the uncertainties, and the thin-layer velocity."""

import json

import numpy as np
import pytest
from scipy.stats import binom

from markovmix import load_scene, simulate, validity_bound
from markovmix.cli import main
from markovmix.errors import DataError, FitError, MarkovmixError
from markovmix.fitting.chain import fit
from markovmix.fitting.data import make_measurements
from markovmix.fitting.model import FitModel
from markovmix.fitting.parameters import resolve_free
from markovmix.fitting.synthetic import synthesize
from markovmix.fitting.thin_layer import half_arrival_time, segregation_rate, segregation_velocity

TRUTH = {
    "dispersion": 0.2,
    "segregation_rates[0][1]": 0.21,
    "segregation_rates[0][2]": 0.295,
    "segregation_rates[1][2]": 0.11,
}
#: photographed every 30 s = 5 transitions of 0.1 min, for 6 min
STEPS = list(range(5, 61, 5))
SD = 0.03


@pytest.fixture(scope="module")
def scene():
    return load_scene("paper-experiment")


def with_values(scene, **kw):
    return load_scene({**scene.model_dump(), **kw})


# -- parameters ---------------------------------------------------------------


def test_resolve_free_names(scene):
    names = [p.name for p in resolve_free(scene, ["dispersion", "segregation_rates"])]
    assert names == [
        "dispersion",
        "segregation_rates[0][1]",
        "segregation_rates[0][2]",
        "segregation_rates[1][2]",
    ]
    same = resolve_free(
        scene, ["segregation_rates[fine][coarse]", "segregation_rates[ 0 ][2]", "segregation_rates"]
    )
    assert [p.name for p in same] == [
        "segregation_rates[0][2]",
        "segregation_rates[0][1]",
        "segregation_rates[1][2]",
    ]
    only_nonzero = with_values(scene, segregation_rates=[[0, 0.0, 0.3], [0, 0, 0.1], [0, 0, 0]])
    assert [p.name for p in resolve_free(only_nonzero, "segregation_rates")] == [
        "segregation_rates[0][2]",
        "segregation_rates[1][2]",
    ]


@pytest.mark.parametrize(
    "name, match",
    [
        ("d", "unknown free parameter 'd'"),
        ("segregation_rates[2][0]", "only entries above the diagonal"),
        ("segregation_rates[1][1]", "only entries above the diagonal"),
        ("segregation_rates[0][5]", "out of range 0..2"),
        ("segregation_rates[sand][coarse]", "neither a component"),
    ],
)
def test_resolve_free_errors(scene, name, match):
    with pytest.raises(FitError, match=match):
        resolve_free(scene, [name])


def test_no_rates_to_free():
    s = load_scene(
        {
            "components": [{"name": "a"}, {"name": "b"}],
            "segregation_rates": [[0, 0], [0, 0]],
            "dispersion": 0.1,
            "initial_state": [[1, 0], [0, 1]],
            "steps": 1,
        }
    )
    with pytest.raises(FitError, match="no non-zero rate"):
        resolve_free(s, ["segregation_rates"])


@pytest.mark.parametrize(
    "bounds, match",
    [
        ({"dispersion": (0.3, 0.1)}, "lo < hi"),
        ({"dispersion": (0, 0.7)}, "<= 0.5"),
        ({"dispersion": (0.1, float("nan"))}, "lo < hi"),
        ({"dispersion": "ab"}, "not a pair"),
        ({"segregation_rates": (0, 1)}, "not free parameters"),
    ],
)
def test_bad_bounds(scene, bounds, match):
    data = synthesize(scene, [10], sd=SD, seed=np.random.default_rng(0))
    with pytest.raises(FitError, match=match):
        fit(scene, data, ["dispersion"], bounds=bounds)


# -- the compiled model -------------------------------------------------------


def test_model_predictions_equal_simulate(scene, rng):
    data = make_measurements(
        scene, [0, 7, 7, 30, 3], [0, 1, 2, 0, 2], [1, 3, 7, 5, 2], rng.random(5)
    )
    model = FitModel(scene, data, resolve_free(scene, ["dispersion", "segregation_rates[0][2]"]))
    X = np.array([[0.2, 0.295], [0.15, 0.25], [0.05, 0.0]])
    pred = model.predict(X)
    for row, (d, r) in zip(pred, X):
        s = with_values(
            scene,
            dispersion=float(d),
            segregation_rates=[[0, 0.21, float(r)], [0, 0, 0.11], [0, 0, 0]],
        )
        states = simulate(s, steps=30, store_states=True).states
        want = states[data.step, data.component, data.cell]
        np.testing.assert_allclose(row, want, rtol=0, atol=1e-14)


def test_batched_jacobian_matches_plain_differences(scene):
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(1))
    params = resolve_free(scene, ["dispersion", "segregation_rates"])
    model = FitModel(scene, data, params)
    lo, hi = np.zeros(4), np.array([0.3, 0.3, 0.4, 0.2])
    for x in (
        np.array([0.2, 0.21, 0.295, 0.11]),  # interior: central differences
        np.array([0.0, 0.21, 0.4, 0.11]),
    ):  # on bounds: one-sided
        J = model.jacobian(x, lo, hi)
        for i in range(4):
            h = 1e-5 * (1 if x[i] < hi[i] else -1)
            e = np.zeros(4)
            e[i] = h
            fd = (model.residuals(x + e) - model.residuals(x)) / h
            # forward differences are first order: error ~ h |r''| ~ 1e-5 * 1e2
            np.testing.assert_allclose(J[:, i], fd, atol=2e-3 * np.abs(fd).max())


# -- fits ---------------------------------------------------------------------


def test_nothing_free_returns_the_scene_unchanged(scene):
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(2))
    r = fit(scene, data, [])
    assert r.scene is scene
    assert r.parameters == {} and r.standard_errors == {}
    pred = simulate(scene, steps=60, store_states=True).states[data.step, data.component, data.cell]
    want = np.sqrt(np.sum(((pred - data.fraction) / SD) ** 2))
    assert r.residual_norm == pytest.approx(want, rel=1e-12)
    d = r.to_dict()
    assert d["parameters"] == {} and d["scene"] == json.loads(scene.to_json())


@pytest.mark.parametrize("free", [["dispersion"], ["dispersion", "segregation_rates"]])
def test_exact_data_are_recovered_from_a_distant_start(scene, free):
    data = synthesize(scene, STEPS, sd=0.0, seed=np.random.default_rng(0), with_sd=False)
    start = with_values(
        scene, dispersion=0.1, segregation_rates=[[0, 0.15, 0.25], [0, 0, 0.15], [0, 0, 0]]
    )
    if free == ["dispersion"]:
        start = with_values(scene, dispersion=0.1)
    r = fit(start, data, free)
    assert r.success
    for k, v in r.parameters.items():
        assert v == pytest.approx(TRUTH[k], abs=1e-8)
    assert r.residual_norm < 1e-8


def test_fitted_scene_is_valid_and_round_trips(scene):
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(3))
    r = fit(scene, data, ["dispersion", "segregation_rates[1][2]"])
    assert r.scene.dispersion == r.parameters["dispersion"]
    assert r.scene.segregation_rates[1][2] == r.parameters["segregation_rates[1][2]"]
    assert r.scene.segregation_rates[0][1] == scene.segregation_rates[0][1]  # fixed stays
    assert load_scene(json.loads(r.scene.to_json())) == r.scene
    out = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert set(out) >= {"parameters", "standard_errors", "residual_norm", "scene"}
    assert load_scene(out["scene"]) == r.scene
    assert out["correlation"]["names"] == list(r.parameters)


def test_covariance_formulas(scene):
    """cov = (J^T J)^-1 with sd, s^2 (J^T J)^-1 without, J recomputed independently here."""
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(4))
    free = ["dispersion", "segregation_rates[0][2]"]
    weighted = fit(scene, data, free)
    plain_data = make_measurements(scene, data.step, data.component, data.cell + 1, data.fraction)
    plain = fit(scene, plain_data, free)
    # same point estimate: constant weights do not move the minimum
    for k in weighted.parameters:
        assert plain.parameters[k] == pytest.approx(weighted.parameters[k], abs=1e-9)
    x = np.array(list(weighted.parameters.values()))
    model = FitModel(scene, plain_data, resolve_free(scene, free))
    J = np.empty((data.n, 2))
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-6
        J[:, i] = (model.residuals(x + e) - model.residuals(x - e)) / 2e-6
    inv = np.linalg.inv(J.T @ J)
    # weighted residuals are the plain ones / SD, so (J_w^T J_w)^-1 = SD^2 (J^T J)^-1
    np.testing.assert_allclose(weighted.covariance, inv * SD**2, rtol=1e-5)
    s2 = np.sum(model.residuals(x) ** 2) / (data.n - 2)
    assert plain.residual_variance == pytest.approx(s2, rel=1e-9)
    np.testing.assert_allclose(plain.covariance, s2 * inv, rtol=1e-5)
    se = np.sqrt(np.diag(weighted.covariance))
    np.testing.assert_allclose(weighted.correlation, weighted.covariance / np.outer(se, se))
    assert weighted.weighted and not plain.weighted


def _coverage(scene, free, seeds, with_sd=True):
    z = []
    for seed in seeds:
        data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(seed), with_sd=with_sd)
        r = fit(scene, data, free)
        assert r.success and not r.at_bound
        z.append([(r.parameters[k] - TRUTH[k]) / r.standard_errors[k] for k in r.parameters])
    return np.abs(np.array(z))


def _binomial_range(n, p, alpha=1e-3):
    """Counts outside [lo, hi] have probability < alpha (two-sided) if the coverage is p."""
    return binom.ppf(alpha / 2, n, p), binom.isf(alpha / 2, n, p)


SEEDS = range(100, 130)


@pytest.mark.parametrize("with_sd", [True, False])
def test_coverage_of_dispersion(scene, with_sd):
    """Over 30 noise seeds the +-1 se interval covers the true d about 68 % of the time
    and the +-1.96 se interval about 95 %: counts inside the 99.9 % binomial range."""
    z = _coverage(scene, ["dispersion"], SEEDS, with_sd)[:, 0]
    n = len(z)
    lo, hi = _binomial_range(n, 0.6827)
    assert lo <= np.sum(z < 1) <= hi
    lo95, hi95 = _binomial_range(n, 0.95)
    assert lo95 <= np.sum(z < 1.96) <= hi95


def test_coverage_of_dispersion_and_rates(scene):
    z = _coverage(scene, ["dispersion", "segregation_rates"], SEEDS)
    n = len(z)
    lo, hi = _binomial_range(n, 0.6827)
    lo95, hi95 = _binomial_range(n, 0.95)
    for i, name in enumerate(TRUTH):
        assert lo <= np.sum(z[:, i] < 1) <= hi, name
        assert lo95 <= np.sum(z[:, i] < 1.96) <= hi95, name


def test_validity_box(scene):
    """Every parameter set tried is inside validity_bound <= 1: the rates' box is valid at its
    upper corner with d at its lower bound, and d is searched up to the room the rates leave,
    (1 - G(nu)) / 2 with validity_bound(nu, d) = 2 d + G(nu)."""
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(5))
    r = fit(scene, data, ["dispersion", "segregation_rates"])
    assert set(r.bounds_lowered) == set(TRUTH)
    model = FitModel(scene, data, resolve_free(scene, list(TRUTH)))
    corner = np.array([r.bounds[k][1] for k in r.parameters])
    corner[0] = r.bounds["dispersion"][0]
    nu, d = model.arrays(corner[None])
    assert 1 - 1e-9 <= validity_bound(nu[0], d[0]) <= 1.0
    fitted = np.array(list(r.parameters.values()))
    fitted[0] = r.bounds["dispersion"][1]
    nu, d = model.arrays(fitted[None])
    assert validity_bound(nu[0], d[0]) == pytest.approx(1.0, abs=1e-12)
    # d alone: its largest valid value is (1 - 0.21 - 0.11) / 2 = 0.34 (fill of 'middle')
    r1 = fit(scene, data, ["dispersion"])
    assert r1.bounds["dispersion"][1] == pytest.approx(0.34, abs=1e-12)
    # explicit bounds inside the region are kept
    r2 = fit(scene, data, ["dispersion"], bounds={"dispersion": (0.1, 0.3)})
    assert r2.bounds == {"dispersion": (0.1, 0.3)} and r2.bounds_lowered == ()


def test_optimum_on_the_validity_limit(scene):
    """Exact data from d = 0.34, which puts the paper's rates on validity_bound = 1: fitting d
    and the rates finds it on the limit, reports that, and stays valid."""
    truth = with_values(scene, dispersion=0.34)
    data = synthesize(truth, STEPS, sd=0.0, seed=np.random.default_rng(0), with_sd=False)
    r = fit(scene, data, ["dispersion", "segregation_rates"])
    assert r.success
    for k, v in r.parameters.items():
        want = 0.34 if k == "dispersion" else TRUTH[k]
        assert v == pytest.approx(want, abs=1e-8)
    assert "dispersion" in r.at_bound and "validity limit" in r.summary()
    assert validity_bound(np.array(r.scene.segregation_rates), r.scene.dispersion) <= 1 + 1e-12


def test_model_built_once_and_every_trial_inside_the_validity_region(scene, monkeypatch):
    """One compile per fit; every parameter set the optimiser or the Jacobian evaluates has
    validity_bound <= 1 and lies in the reported box (no run-time check ever needed)."""
    import markovmix.fitting.model as fitmod

    compiles, trials = [], []
    real_compile, real_profiles = fitmod.compile_scene, fitmod.FitModel.profiles

    def counting_compile(s):
        compiles.append(s)
        return real_compile(s)

    def recording_profiles(self, X):
        nu, d = self.arrays(X)
        trials.extend(validity_bound(nu, d).tolist())
        return real_profiles(self, X)

    monkeypatch.setattr(fitmod, "compile_scene", counting_compile)
    monkeypatch.setattr(fitmod.FitModel, "profiles", recording_profiles)
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(9))
    compiles.clear()
    start = with_values(
        scene, dispersion=0.1, segregation_rates=[[0, 0.15, 0.25], [0, 0, 0.15], [0, 0, 0]]
    )
    r = fit(start, data, ["dispersion", "segregation_rates"])
    assert len(compiles) == 1
    assert len(trials) > 20 and max(trials) <= 1.0
    assert r.success and not r.at_bound


def test_optimum_outside_the_bounds_is_reported(scene):
    data = synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(6))
    r = fit(scene, data, ["dispersion"], bounds={"dispersion": (0.0, 0.1)})
    assert r.parameters["dispersion"] == pytest.approx(0.1)
    assert r.at_bound == ("dispersion",)
    assert "ended on a bound" in r.summary()


def test_start_outside_validity_region_is_refused():
    s = load_scene(
        {
            "components": [{"name": "a"}, {"name": "b"}],
            "segregation_rates": [[0, 0.5], [0, 0]],
            "dispersion": 0.4,
            "initial_state": [[1, 0], [0, 1]],
            "steps": 1,
        }
    )
    data = make_measurements(s, [1, 1], ["a", "a"], [1, 2], [0.5, 0.5])
    with pytest.raises(FitError, match="validity_bound 1.3 > 1"):
        fit(s, data, ["dispersion"])


def test_unidentifiable_parameter(scene):
    data = synthesize(scene, [0], sd=SD, seed=np.random.default_rng(7))  # initial state only
    r = fit(scene, data, ["dispersion"])
    assert r.standard_errors["dispersion"] == np.inf
    assert "rank deficient" in r.summary()
    assert r.to_dict()["standard_errors"] == {"dispersion": None}


def test_too_few_points_and_wrong_scene(scene):
    data = make_measurements(scene, [5], ["fine"], [1], [0.5])
    with pytest.raises(FitError, match="need at least 2"):
        fit(scene, data, ["dispersion"])
    other = load_scene("binary")
    with pytest.raises(FitError, match="load the data with the scene you fit"):
        fit(other, data, ["dispersion"])


# -- thin-layer velocity -------------------------------------------------------


def test_half_arrival_time_interpolates():
    t = [0, 1, 2, 3, 4]
    q = [0, 0.1, 0.4, 0.8, 0.9]
    assert half_arrival_time(t, q) == pytest.approx(2 + (0.5 - 0.4) / (0.8 - 0.4))
    assert half_arrival_time(t, np.array(q) * 0.2, total=0.2) == pytest.approx(2.25)
    assert half_arrival_time(t, q, level=0.1) == pytest.approx(1.0)
    # the first crossing counts (noise may dip back)
    assert half_arrival_time([0, 1, 2, 3], [0, 0.6, 0.45, 0.7]) == pytest.approx(0.5 / 0.6)


@pytest.mark.parametrize(
    "t, q, match",
    [
        ([0, 1, 2], [0, 0.2, 0.4], "never reaches 0.5"),
        ([0, 1, 2], [0.6, 0.7, 0.8], "already 0.6"),
        ([0, 2, 1], [0, 0.4, 0.8], "strictly increasing"),
        ([0, 1], [0, float("nan")], "finite"),
        ([0], [0], "at least 2"),
    ],
)
def test_half_arrival_time_errors(t, q, match):
    with pytest.raises(MarkovmixError, match=match):
        half_arrival_time(t, q)


def test_paper_velocities_give_the_paper_rates():
    # V12 = 2.1, V13 = 2.95, V23 = 1.1 cm/min, dt = 0.1 min, dx = 1 cm -> 0.21, 0.295, 0.11
    for V, nu in ((2.1, 0.21), (2.95, 0.295), (1.1, 0.11)):
        assert segregation_rate(V, 0.1, 1.0) == pytest.approx(nu)
    assert segregation_velocity(6.0, 2.0) == 3.0
    assert segregation_velocity(
        6.0, times=[0, 1, 2, 3], fractions=[0, 0.2, 0.4, 0.6]
    ) == pytest.approx(6.0 / 2.5)
    with pytest.raises(MarkovmixError, match="not a probability"):
        segregation_rate(20, 0.1, 1.0)
    with pytest.raises(MarkovmixError, match="either t50"):
        segregation_velocity(6.0)
    with pytest.raises(MarkovmixError, match="distance"):
        segregation_velocity(-1.0, 2.0)


@pytest.mark.parametrize("nu", [0.1, 0.3])
def test_thin_layer_procedure_on_the_model(nu):
    """A thin layer (eps of the top cell) of the fine component on a coarse bed, d = 0.

    To first order in eps the chain moves a share nu of each cell's layer down per
    transition, so the share in the bottom cell after k transitions is
    P(Binomial(k, nu) >= m - 1); the procedure's t50 is then the median of that
    arrival time, near (m - 1) / nu transitions, and nu is recovered within 5 %.
    """
    m, eps = 11, 0.01
    S = np.zeros((2, m))
    S[1] = 1
    S[0, 0], S[1, 0] = eps, 1 - eps
    s = load_scene(
        {
            "components": [{"name": "fine"}, {"name": "coarse"}],
            "segregation_rates": [[0, nu], [0, 0]],
            "dispersion": 0.0,
            "initial_state": S.tolist(),
            "steps": int(4 * (m - 1) / nu),
            "transition_duration": 0.1,
            "time_unit": "min",
        }
    )
    res = simulate(s, store_states=True)
    share = res.states[:, 0, -1] / eps
    k = np.arange(len(share))
    np.testing.assert_allclose(share, binom.sf(m - 2, k, nu), atol=3 * eps)
    V = segregation_velocity((m - 1) * 1.0, times=res.time, fractions=share)  # cm/min, dx = 1 cm
    assert segregation_rate(V, 0.1, 1.0) == pytest.approx(nu, rel=0.05)


# -- CLI ----------------------------------------------------------------------


@pytest.fixture
def data_csv(scene, tmp_path):
    path = tmp_path / "data.csv"
    synthesize(scene, STEPS, sd=SD, seed=np.random.default_rng(8)).write_csv(path)
    return path


def test_cli_fit_writes_json(data_csv, tmp_path, capsys):
    out = tmp_path / "fit.json"
    assert (
        main(
            ["fit", "paper-experiment", str(data_csv), "--free", "dispersion", "--output", str(out)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "dispersion = 0.2" in text and "+-" in text and f"wrote {out}" in text
    res = json.loads(out.read_text())
    assert set(res) >= {"parameters", "standard_errors", "residual_norm", "scene"}
    assert abs(res["parameters"]["dispersion"] - 0.2) < 4 * res["standard_errors"]["dispersion"]
    assert load_scene(res["scene"]).dispersion == res["parameters"]["dispersion"]


def test_cli_fit_bound_and_names(data_csv, capsys):
    assert (
        main(
            [
                "fit",
                "paper-experiment",
                str(data_csv),
                "--free",
                "dispersion",
                "--free",
                "segregation_rates[middle][coarse]",
                "--bound",
                "dispersion=0.1,0.3",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "segregation_rates[1][2] (middle into coarse)" in text


@pytest.mark.parametrize(
    "args, match",
    [
        (["--free", "d"], "unknown free parameter"),
        (["--bound", "dispersion=0.3"], "NAME=LO,HI"),
        (["--bound", "dispersion=0.3,0.1"], "lo < hi"),
        (["--output", "x.txt"], "unknown extension"),
        (["--plot", "x.bmp"], "unknown extension"),
    ],
)
def test_cli_fit_bad_options_exit_2(data_csv, tmp_path, capsys, args, match):
    args = [a.replace("x.", str(tmp_path / "x.")) for a in args]
    try:
        code = main(["fit", "paper-experiment", str(data_csv), "--free", "dispersion", *args])
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    assert code == 2
    assert match in capsys.readouterr().err
    assert list(tmp_path.glob("x.*")) == []


def test_cli_fit_bad_data_exit_2_nothing_written(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,component,cell,fraction\n5,fine,1,0.5\n5,sand,9,nan\n")
    out, fig = tmp_path / "o.json", tmp_path / "o.png"
    code = main(
        [
            "fit",
            "paper-experiment",
            str(bad),
            "--free",
            "dispersion",
            "--output",
            str(out),
            "--plot",
            str(fig),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "line 3, column component: 'sand'" in err and "line 3, column cell: '9'" in err
    assert "line 3, column fraction: 'nan'" in err
    assert not out.exists() and not fig.exists()
    assert main(["fit", "paper-experiment", str(tmp_path / "missing.csv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_cli_fit_plot(data_csv, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    fig = tmp_path / "fit.png"
    assert (
        main(["fit", "paper-experiment", str(data_csv), "--free", "dispersion", "--plot", str(fig)])
        == 0
    )
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {fig}" in capsys.readouterr().out


def test_data_error_is_a_markovmix_error():
    assert issubclass(DataError, MarkovmixError) and issubclass(FitError, MarkovmixError)


def test_example_script_runs(tmp_path, capsys):
    """examples/fit_experiment.py recovers d = 0.2 within 3 of its own standard errors."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("matplotlib")
    path = Path(__file__).parent.parent / "examples" / "fit_experiment.py"
    spec = importlib.util.spec_from_file_location("fit_experiment", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["fit_experiment.py", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "fit.json").read_text())
    d, se = res["parameters"]["dispersion"], res["standard_errors"]["dispersion"]
    assert abs(d - 0.2) < 3 * se
    assert (tmp_path / "fit.png").read_bytes()[:4] == b"\x89PNG"
    assert "d = " in capsys.readouterr().out
