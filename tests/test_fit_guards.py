"""Fits that must not give a wrong answer silently: the exchange rule, the horizon, bound
names, step columns of physical data, the explicit-dt message, the API's type checks."""

from __future__ import annotations

import numpy as np
import pytest

from markovmix import load_scene, simulate
from markovmix.cli import main
from markovmix.errors import FitError, MarkovmixError
from markovmix.fitting.chain import fit
from markovmix.fitting.data import (
    DataError,
    load_depth_measurements,
    load_measurements,
    make_depth_measurements,
    make_measurements,
    parse_depth_measurements,
    parse_measurements,
)
from markovmix.fitting.experiments import Experiment
from markovmix.fitting.model import profiles
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.synthetic import synthesize, synthesize_physical
from markovmix.results.export import write_result
from markovmix.scene.compile import compile_scene
from markovmix.scene.physical import paper_experiment
from markovmix.solvers.continuous import solve_continuous

#: photographs of the paper's bed (dt 0.1 min): whole transitions, so the chain hits them
TIMES = np.array([0.5, 1.0, 1.5, 2.0, 3.0])


def _depth_data(ps, S):
    """Every cell of every component at :data:`TIMES` from the states ``S (T, N, m)``."""
    N, m = S.shape[1:]
    t, a, j = (g.ravel() for g in np.meshgrid(TIMES, np.arange(N), np.arange(m), indexing="ij"))
    return make_depth_measurements(
        ps, t, a, j * ps.dx(), (j + 1) * ps.dx(), S[np.searchsorted(TIMES, t), a, j]
    )


@pytest.fixture(scope="module")
def pairwise():
    return paper_experiment(duration=3.0).replace(rule="pairwise")


@pytest.fixture(scope="module")
def pairwise_chain_data(pairwise):
    """Exact data from the scene's own chain (the engine with the scene's rule)."""
    c = compile_scene(pairwise.to_scene())
    steps = np.rint(TIMES / c.transition_duration).astype(np.int64)
    S = profiles(c.state, c.nu[None], np.array([c.d]), steps, rule=c.rule)[0]
    return _depth_data(pairwise, S)


# -- the exchange rule -----------------------------------------------------------


def test_a_pairwise_physical_fit_recovers_its_truth_with_the_chain(pairwise, pairwise_chain_data):
    # exact data of the model itself: the optimum is the truth, up to the optimiser's
    # tolerances (xtol 1e-10, ftol 1e-12); 1e-8 leaves room for them and is far below the
    # 30 % the proportional rule moves D (next test)
    start = pairwise.replace(
        dispersion_coefficient=1.0, segregation_velocities=[[0, 2.1, 2.0], [0, 0, 1.1], [0, 0, 0]]
    )
    r = fit_physical(
        [(start, pairwise_chain_data)],
        ["dispersion_coefficient", "segregation_velocities[fine][coarse]"],
        intervals=False,
        n_samples=0,
    )
    assert r.experiments[0]["dt"] == pytest.approx(0.1)
    assert r.parameters["dispersion_coefficient"] == pytest.approx(2.0, rel=1e-8)
    assert r.parameters["segregation_velocities[0][2]"] == pytest.approx(2.95, rel=1e-8)
    assert r.residual_norm < 1e-9
    assert r.scene.rule == "pairwise"


def test_the_rule_changes_the_fit(pairwise, pairwise_chain_data):
    """The same pairwise data fitted with the proportional rule need another D: the rule
    reaches the model."""
    fits = {
        rule: fit_physical(
            [(pairwise.replace(rule=rule, dispersion_coefficient=1.0), pairwise_chain_data)],
            ["dispersion_coefficient"],
            intervals=False,
            n_samples=0,
        )
        for rule in ("pairwise", "proportional")
    }
    assert fits["pairwise"].parameters["dispersion_coefficient"] == pytest.approx(2.0, rel=1e-8)
    proportional = fits["proportional"].parameters["dispersion_coefficient"]
    assert abs(proportional - 2.0) > 0.3  # measured 2.73: the rule is not a detail
    assert fits["proportional"].residual_norm > 1e3 * fits["pairwise"].residual_norm


@pytest.mark.slow
def test_a_pairwise_continuous_fit_recovers_its_truth(pairwise):
    # data from solve_continuous (which takes the scene's rule) at the fit's own ODE
    # tolerances (rtol 1e-9, atol 1e-11): the same solve, so the truth is the optimum up
    # to the solver's noise, which a relative 1e-6 in D covers with margin
    S = solve_continuous(pairwise, t_eval=TIMES, rtol=1e-9, atol=1e-11).states
    data = _depth_data(pairwise, S)
    r = fit_physical(
        [(pairwise.replace(dispersion_coefficient=1.0), data)],
        ["dispersion_coefficient"],
        model="continuous",
        intervals=False,
        n_samples=0,
    )
    assert r.parameters["dispersion_coefficient"] == pytest.approx(2.0, rel=1e-6)


def test_synthesize_physical_uses_the_scenes_rule(pairwise, pairwise_chain_data):
    syn = synthesize_physical(pairwise, TIMES, sd=0.0, seed=np.random.default_rng(0), with_sd=False)
    np.testing.assert_allclose(syn.fraction, pairwise_chain_data.fraction, rtol=0, atol=1e-13)
    cont = synthesize_physical(pairwise, TIMES, sd=0.0, seed=0, with_sd=False, model="continuous")
    S = solve_continuous(pairwise, t_eval=TIMES, rtol=1e-9, atol=1e-11).states
    np.testing.assert_allclose(cont.fraction, _depth_data(pairwise, S).fraction, atol=1e-9)


def test_the_sigma_curve_of_the_optimum_time_follows_the_rule(pairwise, pairwise_chain_data):
    """The optimum mixing time comes from :meth:`Experiment.sigma_curve`: it is the
    pairwise scene's own sigma, as its run and its continuum give it."""
    V = np.array(pairwise.segregation_velocities)
    chain = Experiment(pairwise, pairwise_chain_data, [], m=7, model="chain", corner=(2.0, V))
    t, sig = chain.sigma_curve(np.empty((1, 0)), 3.0)
    run = simulate(pairwise.to_scene(), steps=30)
    np.testing.assert_allclose(t, run.time)
    np.testing.assert_allclose(sig[0], run.sigma_mixture, rtol=1e-12, atol=1e-14)
    cont = Experiment(pairwise, pairwise_chain_data, [], m=7, model="continuous")
    t, sig = cont.sigma_curve(np.empty((1, 0)), 3.0)
    ref = solve_continuous(pairwise, t_eval=t, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(sig[0], ref.sigma_mixture, rtol=1e-9, atol=1e-12)


# -- the horizon of chain data ---------------------------------------------------


@pytest.fixture(scope="module")
def paper():
    return load_scene("paper-experiment")  # 100 transitions of 0.1 min


def test_times_in_seconds_are_refused_with_the_unit(paper):
    text = "time,component,cell,fraction\n0.5,fine,1,0.3\n30,fine,1,0.3\n"
    with pytest.raises(DataError) as exc:
        parse_measurements(text, paper, "secs.csv")
    msg = str(exc.value)
    assert "line 3, column time: '30'" in msg and "1 problem(s)" in msg
    assert "transition 300, beyond the scene's last transition 100" in msg
    assert "times in seconds? the scene's time unit is min" in msg
    assert "raise the scene's steps" in msg


def test_a_step_beyond_the_horizon_is_refused_before_any_march(paper):
    with pytest.raises(
        DataError,
        match=r"point, column step: '1000000' is beyond the scene's "
        r"last transition 100 .*give steps 0\.\.100",
    ):
        make_measurements(paper, [5, 1000000], ["fine", "fine"], [1, 1], [0.3, 0.3])
    last = make_measurements(paper, [100], ["fine"], [1], [0.3])  # the last transition is fine
    assert last.max_step == 100
    longer = paper.model_copy(update={"steps": 1000000})
    assert make_measurements(longer, [1000000], ["fine"], [1], [0.3]).max_step == 1000000


# -- bound names -----------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_data(paper):
    return synthesize(paper, [5, 10, 20, 40], sd=0.03, seed=np.random.default_rng(3))


def test_a_bound_takes_the_names_free_takes(paper, paper_data):
    free = ["segregation_rates[fine][coarse]"]
    by_name = fit(paper, paper_data, free, bounds={"segregation_rates[fine][coarse]": (0, 0.2)})
    by_index = fit(paper, paper_data, free, bounds={"segregation_rates[ 0 ][2]": (0, 0.2)})
    assert by_name.bounds == by_index.bounds == {"segregation_rates[0][2]": (0.0, 0.2)}
    assert by_name.parameters == by_index.parameters


def test_a_parameter_bounded_twice_is_refused(paper, paper_data):
    free = ["dispersion", "segregation_rates"]
    twice = [("segregation_rates[fine][coarse]", (0, 0.5)), ("segregation_rates[0][2]", (0, 0.4))]
    with pytest.raises(
        FitError,
        match=r"segregation_rates\[0\]\[2\] is bounded twice: segregation_rates\[fine\]\[coarse\]"
        r"=0,0.5 and segregation_rates\[0\]\[2\]=0,0.4; give one bound",
    ):
        fit(paper, paper_data, free, bounds=twice)
    with pytest.raises(FitError, match="dispersion is bounded twice"):
        fit(paper, paper_data, free, bounds=[("dispersion", (0, 0.3)), (" dispersion", (0, 0.4))])
    # a group and one of its entries are two bounds: the entry's wins for that entry
    r = fit(
        paper,
        paper_data,
        free,
        bounds=[("segregation_rates", (0, 0.45)), ("segregation_rates[fine][middle]", (0, 0.3))],
    )
    assert r.bounds["segregation_rates[0][1]"][1] <= 0.3
    assert r.bounds["segregation_rates[1][2]"][1] <= 0.45


def test_the_command_line_resolves_and_refuses_bounds_as_the_api(tmp_path, paper, capsys):
    data = tmp_path / "d.csv"
    synthesize(paper, [5, 10, 20], sd=0.03, seed=np.random.default_rng(4)).write_csv(data)
    free = ["--free", "segregation_rates[fine][coarse]"]
    args = ["fit", "paper-experiment", str(data), *free]
    assert main([*args, "--bound", "segregation_rates[fine][coarse]=0,0.5"]) == 0
    capsys.readouterr()
    twice = ["--bound", "segregation_rates[0][2]=0,0.5", "--bound", "segregation_rates[0][2]=0,0.4"]
    code = main([*args, *twice])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "segregation_rates[0][2] is bounded twice" in err


def test_a_physical_bound_takes_component_names(pairwise, pairwise_chain_data):
    free = ["dispersion_coefficient", "segregation_velocities[fine][coarse]"]
    r = fit_physical(
        [(pairwise, pairwise_chain_data)],
        free,
        bounds={"segregation_velocities[fine][coarse]": (2.5, 3.5)},
        model="continuous",
        intervals=False,
        n_samples=0,
        max_nfev=1,
    )
    assert r.bounds["segregation_velocities[0][2]"] == (2.5, 3.5)
    with pytest.raises(FitError, match=r"segregation_velocities\[0\]\[2\] is bounded twice"):
        fit_physical(
            [(pairwise, pairwise_chain_data)],
            free,
            bounds=[
                ("segregation_velocities[fine][coarse]", (2.5, 3.5)),
                ("segregation_velocities[0][2]", (2.0, 3.5)),
            ],
        )
    with pytest.raises(FitError, match=r"bounds given for \['segregation_rates\[0\]\[2\]'\]"):
        fit_physical(
            [(pairwise, pairwise_chain_data)], free, bounds={"segregation_rates[0][2]": (0, 1)}
        )


# -- a step column in physical data ----------------------------------------------


def test_a_step_that_contradicts_the_time_is_refused(pairwise):
    text = "step,time,component,cell,fraction\n5,0.5,fine,1,0.3\n999,0.5,fine,2,0.3\n"
    with pytest.raises(DataError) as exc:
        parse_depth_measurements(text, pairwise, "p.csv")
    msg = str(exc.value)
    assert "1 problem(s)" in msg and "line 3, column step: '999'" in msg
    assert "t = 99.9 min at the scene's dt 0.1 min, but the time column says 0.5" in msg
    assert "drop the step column" in msg
    ok = parse_depth_measurements(text.replace("999", "5"), pairwise, "p.csv")
    np.testing.assert_array_equal(ok.time, [0.5, 0.5])


def test_a_run_export_of_the_physical_scene_is_its_data(tmp_path, pairwise):
    """``markovmix run`` writes step and time: they agree, and the fit reads the times;
    the same file with its steps shifted by one is refused."""
    run = simulate(pairwise.to_scene(), steps=30, store_states=True)
    write_result(tmp_path / "run.csv", run)
    data = load_depth_measurements(tmp_path / "run.csv", pairwise)
    assert data.n == 31 * 3 * 7 and data.times[-1] == pytest.approx(3.0)
    r = fit_physical(
        [(pairwise.replace(dispersion_coefficient=1.0), data)],
        ["dispersion_coefficient"],
        intervals=False,
        n_samples=0,
    )
    assert r.parameters["dispersion_coefficient"] == pytest.approx(2.0, rel=1e-8)
    lines = (tmp_path / "run.csv").read_text().splitlines()
    shifted = [lines[0]] + [
        str(int(x.split(",", 1)[0]) + 1) + "," + x.split(",", 1)[1] for x in lines[1:]
    ]
    with pytest.raises(DataError, match="line 2, column step: '1' is t = 0.1 min"):
        parse_depth_measurements("\n".join(shifted), pairwise, "shifted.csv")


# -- an explicit dt at the edge ----------------------------------------------------


def test_an_explicit_dt_refused_for_the_fits_margin_says_so(pairwise, pairwise_chain_data):
    start = pairwise.replace(dispersion_coefficient=3.0)  # 2 d + ... = 0.92 at dt 0.1
    start.to_scene()  # a valid scene: its chain runs
    with pytest.raises(FitError) as exc:
        fit_physical([(start, pairwise_chain_data)], ["dispersion_coefficient"])
    msg = str(exc.value)
    assert "dt = 0.1 min gives validity bound 0.92 at the start values (valid as a scene" in msg
    assert "keeps the bound under SAFETY = 0.9" in msg
    assert "at most duration / 31 = 0.0967742 min), or dt 'auto'" in msg
    r = fit_physical(  # the advice is taken (the times then set the fit's own dt)
        [(start.replace(dt=3.0 / 31), pairwise_chain_data)],
        ["dispersion_coefficient"],
        intervals=False,
        n_samples=0,
    )
    assert r.experiments[0]["dt"] <= 3.0 / 31


# -- the Python API's checks of its arguments ----------------------------------------


def test_each_loader_names_the_other_for_the_other_kind_of_scene(tmp_path, paper, pairwise):
    csv = tmp_path / "d.csv"
    csv.write_text("step,component,cell,fraction\n5,fine,1,0.3\n")
    with pytest.raises(DataError, match="not a chain Scene.*use load_depth_measurements"):
        load_measurements(csv, pairwise)
    with pytest.raises(DataError, match=r"or give scene\.to_scene\(\)"):
        make_measurements(pairwise, [5], ["fine"], [1], [0.3])
    with pytest.raises(DataError, match="not a PhysicalScene.*use load_measurements"):
        load_depth_measurements(csv, paper)
    with pytest.raises(DataError, match="not a PhysicalScene"):
        make_depth_measurements(paper, [0.5], ["fine"], [0.0], [1.0], [0.3])
    assert load_measurements(csv, pairwise.to_scene()).n == 1  # the fix the message names


def test_each_synthesizer_names_the_other_for_the_other_kind_of_scene(paper, pairwise):
    rng = np.random.default_rng(0)
    with pytest.raises(MarkovmixError, match="a physical scene: use synthesize_physical"):
        synthesize(pairwise, [5], sd=0.03, seed=rng)
    with pytest.raises(MarkovmixError, match=r"a chain scene: use synthesize\(scene, steps"):
        synthesize_physical(paper, [0.5], sd=0.03, seed=rng)


@pytest.mark.parametrize("sd", [-0.03, float("nan"), float("inf"), "0.03", None, True])
def test_a_bad_noise_sd_is_refused_by_name(paper, pairwise, sd):
    rng = np.random.default_rng(0)
    with pytest.raises(MarkovmixError, match=r"sd is .*; give the noise's standard deviation"):
        synthesize(paper, [5], sd=sd, seed=rng)
    with pytest.raises(MarkovmixError, match=r"sd is .*; give the noise's standard deviation"):
        synthesize_physical(pairwise, [0.5], sd=sd, seed=rng)


def test_sd_zero_gives_exact_data_without_an_sd_column(paper, pairwise):
    rng = np.random.default_rng(0)
    for make, when in ((synthesize, [5]), (synthesize_physical, [0.5])):
        scene = paper if make is synthesize else pairwise
        with pytest.raises(MarkovmixError, match="sd is 0 .*pass with_sd=False"):
            make(scene, when, sd=0.0, seed=rng)
        exact = make(scene, when, sd=0.0, seed=rng, with_sd=False)
        assert exact.sd is None and exact.n > 0
    exact = synthesize(paper, [5, 10], sd=0, seed=rng, with_sd=False)
    c = compile_scene(paper)
    P = profiles(c.state, c.nu[None], np.array([c.d]), np.array([5, 10]), rule=c.rule)[0]
    np.testing.assert_array_equal(exact.fraction, P.ravel())


# -- how the times are met ---------------------------------------------------------


def test_data_at_t0_alone_are_transition_0_not_interpolated(pairwise):
    def fitted(times):
        S = np.repeat(pairwise.profile()[None], len(times), axis=0)
        N, m = S.shape[1:]
        t, a, j = (g.ravel() for g in np.meshgrid(times, np.arange(N), np.arange(m), indexing="ij"))
        data = make_depth_measurements(pairwise, t, a, j * 1.0, j + 1.0, S[0, a, j], 0.03)
        return fit_physical(
            [(pairwise, data)], ["dispersion_coefficient"], intervals=False, n_samples=0
        )

    note = "some measured times are not whole transitions"
    at0 = fitted([0.0])
    assert at0.experiments[0]["times"] == "hit"
    assert not any(note in n for n in at0.notes)
    between = fitted([0.25, 0.55])  # no common spacing, and between transitions
    assert between.experiments[0]["times"] == "interpolate"
    assert any(note in n for n in between.notes)


def test_data_loaded_for_a_longer_scene_do_not_pass_the_fits_horizon(paper):
    longer = paper.model_copy(update={"steps": 1000000})
    data = make_measurements(longer, [5, 1000000], ["fine", "fine"], [1, 1], [0.3, 0.3], 0.03)
    past = "reach transition 1000000, past the scene's last transition 100"
    with pytest.raises(FitError, match=past):
        fit(paper, data, ["dispersion"])


def test_the_command_line_refuses_seconds_and_a_tight_dt_with_exit_2(tmp_path, pairwise, capsys):
    secs = tmp_path / "secs.csv"
    secs.write_text("time,component,cell,fraction\n30,fine,1,0.3\n")
    assert main(["fit", "paper-experiment", str(secs), "--free", "dispersion"]) == 2
    err = capsys.readouterr().err
    assert "times in seconds? the scene's time unit is min" in err and "Traceback" not in err
    scene, data = tmp_path / "bed.json", tmp_path / "bed.csv"
    scene.write_text(pairwise.replace(dispersion_coefficient=3.0).to_json())
    synthesize_physical(pairwise, TIMES, sd=0.03, seed=np.random.default_rng(5)).write_csv(data)
    assert main(["fit", str(scene), str(data), "--free", "dispersion_coefficient"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "SAFETY = 0.9" in err and "Traceback" not in err


# -- a schedule: the fits run one stage, so a scheduled scene is refused --------------


def test_a_scene_with_a_schedule_is_refused_by_the_fits_and_the_synthetic_data(tmp_path, capsys):
    # the fits march the scene's own fields from its initial state: a schedule's stages
    # and inversions would be dropped and another run fitted (a fit of the paper's scene
    # turned over at transition 10 reported d 0.199 and "ok" before)
    sc = load_scene("paper-experiment")
    turned = load_scene(
        {
            **sc.model_dump(exclude={"steps"}),
            "schedule": [{"steps": 10}, {"invert": True}, {"steps": sc.steps - 10}],
        }
    )
    data = synthesize(sc, [5, 20, 30], sd=0.02, seed=1)
    why = r"scene paper-experiment has a schedule of 3 stage\(s\), but {} runs the scene's own"
    with pytest.raises(FitError, match=why.format("a fit")):
        fit(turned, data, ["dispersion"])
    with pytest.raises(FitError, match=why.format("synthesize")):
        synthesize(turned, [5], sd=0.02, seed=1)
    ps = paper_experiment()
    half = ps.duration / 2
    pturned = ps.replace(schedule=[{"duration": half}, {"invert": True}, {"duration": half}])
    pdata = synthesize_physical(ps, TIMES, sd=0.02, seed=1)
    with pytest.raises(FitError, match="has a schedule of 3 stage.*but a fit runs"):
        fit_physical([(pturned, pdata)], ["dispersion_coefficient"], n_samples=0)
    with pytest.raises(FitError, match="but synthesize_physical runs the scene's own fields"):
        synthesize_physical(pturned, TIMES, sd=0.02, seed=1)
    # the command line: exit 2, one line, nothing written
    (tmp_path / "turned.json").write_text(turned.to_json())
    data.write_csv(tmp_path / "d.csv")
    out = tmp_path / "fit.json"
    rc = main(
        ["fit", str(tmp_path / "turned.json"), str(tmp_path / "d.csv"), "--free", "dispersion"]
        + ["--output", str(out)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "has a schedule of 3 stage(s)" in err and len(err.splitlines()) == 1
    assert not out.exists()
