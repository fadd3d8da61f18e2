"""Operating schedules: stages marched in order through the one engine, with the bed turned
over between them; their checks, their physical form and what a result says of them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import chains, rates, scene_of

import markovmix as mm
from markovmix.engine.march import Grid, march
from markovmix.scene.compile import compile_scene
from markovmix.scene.loaders import as_scene
from markovmix.scene.physical import PhysicalScene, paper_experiment
from markovmix.solvers.chain import invert_levels

TIGHT = 1e-14


def scheduled(scene: mm.Scene, schedule: list[dict], **fields) -> mm.Scene:
    """``scene`` with ``schedule`` (and its steps left to the schedule)."""
    data = scene.model_dump(exclude_none=True)
    data.pop("steps")
    return mm.Scene.model_validate({**data, **fields, "schedule": schedule})


@st.composite
def programs(draw):
    """A random chain scene and a schedule of 1-4 stages: runs that change d and the rates,
    and inversions."""
    S, nu, d = draw(chains(max_n=4, max_m=12))
    n = S.shape[0]
    stages = []
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.booleans()):
            stages.append({"invert": True})
            continue
        stage: dict = {"steps": draw(st.integers(0, 12))}
        if draw(st.booleans()):  # new rates, valid at the stage's d
            stage["dispersion"] = draw(st.floats(0.0, 0.5, allow_subnormal=False))
            stage["segregation_rates"] = draw(rates(n, stage["dispersion"])).tolist()
        elif draw(st.booleans()):  # a gentler d alone keeps the scene's rates valid
            stage["dispersion"] = draw(st.floats(0.0, d, allow_subnormal=False))
        stages.append(stage)
    rule = draw(st.sampled_from(["proportional", "pairwise"]))
    return scene_of(S, nu, d), stages, rule


def by_hand(scene: mm.Scene, backend: str = "numpy") -> tuple[np.ndarray, np.ndarray]:
    """The schedule of ``scene`` marched stage by stage through ``march``: (sigma, final)."""
    c = compile_scene(scene)
    S = c.state[None]
    sigmas: list[np.ndarray] = []
    for stage in scene.schedule:
        if isinstance(stage, mm.scene.schedule.InvertStage):
            S = S[..., ::-1].copy()
            continue
        nu = c.nu if stage.segregation_rates is None else np.array(stage.segregation_rates)
        d = c.d if stage.dispersion is None else stage.dispersion
        run = march(S, nu[None], np.array([d]), stage.steps, backend=backend, rule=scene.rule)
        sigmas.append(run.sigma[1:, 0] if sigmas else run.sigma[:, 0])  # row 0: the last end
        S = run.final
    if not sigmas:  # inversions alone
        sigmas.append(march(S, c.nu[None], np.array([c.d]), 0).sigma[:, 0])
    return np.concatenate(sigmas), S[0]


@settings(max_examples=60, deadline=None)
@given(programs())
def test_a_schedule_is_its_stages_marched_by_hand(program):
    scene, stages, rule = program
    s = scheduled(scene, stages, rule=rule)
    r = mm.simulate(s, backend="numpy")
    sigma, final = by_hand(s)
    assert r.steps == sum(x.get("steps", 0) for x in stages)
    assert r.sigma.shape == sigma.shape
    np.testing.assert_allclose(r.sigma, sigma, rtol=0, atol=TIGHT)
    np.testing.assert_allclose(r.final_state, final, rtol=0, atol=TIGHT)
    # every cell stays full and every component keeps its volume through every stage
    np.testing.assert_allclose(r.final_state.sum(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        r.final_state.sum(axis=1), compile_scene(s).state.sum(axis=1), atol=1e-11
    )


@pytest.mark.parametrize("rule", ["proportional", "pairwise"])
def test_the_compiled_backend_runs_a_schedule_as_numpy_does(rule):
    s = scheduled(
        as_scene("paper-ternary"),
        [{"steps": 15}, {"invert": True}, {"steps": 25, "dispersion": 0.1}, {"invert": True}],
        rule=rule,
    )
    a = mm.simulate(s, backend="numpy", store_states=True)
    b = mm.simulate(s, backend="numba", store_states=True)
    assert b.backend == "numba"
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-13)


def test_an_inversion_twice_is_the_identity():
    base = as_scene("paper-ternary")
    twice = mm.simulate(scheduled(base, [{"steps": 10}, {"invert": True}, {"invert": True},
                                         {"steps": 20}]), backend="numpy")  # fmt: skip
    plain = mm.simulate(base, steps=30, backend="numpy")
    np.testing.assert_array_equal(twice.final_state, plain.final_state)
    np.testing.assert_array_equal(twice.sigma, plain.sigma)
    S = np.random.default_rng(1).random((3, 3, 7))
    np.testing.assert_array_equal(invert_levels(invert_levels(S)), S)


def test_an_inversion_turns_the_stored_state_over():
    s = scheduled(as_scene("paper-ternary"), [{"steps": 5}, {"invert": True}, {"steps": 5}])
    r = mm.simulate(s, store_states=True, backend="numpy")
    plain = mm.simulate(as_scene("paper-ternary"), steps=5, store_states=True, backend="numpy")
    np.testing.assert_array_equal(r.states[:5], plain.states[:5])
    np.testing.assert_array_equal(r.states[5], plain.states[5][:, ::-1])
    assert r.states.shape[0] == 11


def test_the_total_and_steps_are_checked():
    base = as_scene("paper-ternary")
    data = base.model_dump(exclude_none=True)
    with pytest.raises(ValidationError, match="schedule runs 30 transitions but steps is 50"):
        mm.Scene.model_validate({**data, "steps": 50, "schedule": [{"steps": 10}, {"steps": 20}]})
    ok = mm.Scene.model_validate({**data, "steps": 30, "schedule": [{"steps": 10}, {"steps": 20}]})
    assert ok.steps == 30
    s = scheduled(base, [{"steps": 10}, {"steps": 20}])
    assert s.steps == 30
    with pytest.raises(mm.MarkovmixError, match="steps is 12, but the scene's schedule runs 30"):
        mm.simulate(s, steps=12)
    with pytest.raises(mm.MarkovmixError, match="schedule, which fixes its length"):
        mm.simulate(s, steps="auto")
    assert mm.simulate(s, steps=30).steps == 30


@pytest.mark.parametrize(
    ("stage", "names"),
    [
        ({"steps": 5, "dispersion": 0.7}, "schedule[1].dispersion"),
        ({"steps": 5, "segregation_rates": [[0, 1]]}, "schedule[1].segregation_rates"),
        ({"steps": 5, "lateral_dispersion": 0.1}, "schedule[1].lateral_dispersion"),
        ({"steps": 5, "flow": {"throughput": 0.1}}, "schedule[1].flow"),
        ({"steps": -1}, "schedule.1.run.steps"),
        ({"invert": False}, "schedule.1.invert"),
        ({"steps": 5, "speed": 2}, "speed"),
    ],
)
def test_a_bad_stage_is_refused_by_its_place(stage, names):
    data = as_scene("paper-ternary").model_dump(exclude_none=True)
    data.pop("steps")
    with pytest.raises(ValidationError) as err:
        mm.Scene.model_validate({**data, "schedule": [{"steps": 3}, stage]})
    assert names in str(err.value)


def test_each_stage_gets_substeps_by_its_own_bound():
    base = as_scene("paper-ternary")
    nu = (np.array(base.segregation_rates) * 3).tolist()  # beyond the bound at this d
    s = scheduled(base, [{"steps": 10}, {"steps": 10, "segregation_rates": nu}])
    with pytest.raises(mm.ValidityError):
        mm.simulate(s, backend="numpy")
    r = mm.simulate(s, substeps="auto", backend="numpy")
    assert r.substeps > 1
    # the first stage at its own substeps: one, as the scene alone runs it
    np.testing.assert_array_equal(r.sigma[:11], mm.simulate(base, steps=10, backend="numpy").sigma)


def test_a_batch_of_schedules_is_each_run_alone():
    base = as_scene("paper-ternary")
    stages = [{"steps": 8}, {"invert": True}, {"steps": 12, "dispersion": 0.3}]
    a = scheduled(base, stages)
    b = scheduled(base, stages, dispersion=0.15)
    batch = mm.simulate_batch([a, b], backend="numpy")
    for i, s in enumerate((a, b)):
        alone = mm.simulate(s, backend="numpy")
        np.testing.assert_array_equal(batch[i].sigma, alone.sigma)
        assert batch[i].stages == alone.stages
    other = scheduled(base, [{"steps": 20}])
    with pytest.raises(mm.MarkovmixError, match="one schedule"):
        mm.simulate_batch([a, other])
    with pytest.raises(mm.MarkovmixError, match="all have a schedule or none"):
        mm.simulate_batch([a, base])


def test_a_result_lists_its_stages():
    s = scheduled(as_scene("paper-ternary"), [{"steps": 20}, {"invert": True},
                                              {"steps": 30, "dispersion": 0.1}])  # fmt: skip
    r = mm.simulate(s)
    assert r.stages == (
        {"kind": "run", "start": 0, "end": 20},
        {"kind": "invert", "start": 20, "end": 20},
        {"kind": "run", "start": 20, "end": 50, "dispersion": 0.1},
    )
    assert json.loads(json.dumps(r.to_dict()))["stages"] == [dict(x) for x in r.stages]
    assert "schedule: 1-20; invert after 20; 21-50 with dispersion 0.1" in r.summary()
    assert mm.simulate(as_scene("paper-ternary")).stages is None
    # a scheduled scene round-trips through its JSON
    assert mm.Scene.model_validate_json(s.to_json()) == s


def test_a_flow_stage_changes_the_feed_from_its_first_transition():
    data = {
        "components": [{"name": "a"}, {"name": "b"}],
        "segregation_rates": [[0, 0.1], [0, 0]],
        "dispersion": 0.2,
        "initial_state": [[[0.5] * 4] * 3, [[0.5] * 4] * 3],
        "columns": 4,
        "flow": {"throughput": 0.5, "feed": {"a": 0.5, "b": 0.5}},
        "schedule": [
            {"steps": 10},
            {"steps": 10, "flow": {"feed": {"a": 1.0, "b": 0.0}}},
            {"steps": 30, "flow": {"throughput": 0.0}},
        ],
    }
    r = mm.simulate(mm.Scene.model_validate(data), backend="numpy")
    c = compile_scene(mm.Scene.model_validate({**data, "schedule": None, "steps": 10}))
    # by hand: the same three marches
    S = c.grid_state[None].copy()
    outs = []
    for steps, f, feed in ((10, 0.5, [0.5, 0.5]), (10, 0.5, [1.0, 0.0]), (30, 0.0, [1.0, 0.0])):
        grid = Grid(np.array([0.0]), np.array([f]), np.array([[feed]], dtype=float))
        run = march(S, c.nu[None], np.array([c.d]), steps, grid=grid, backend="numpy",
                    observe=mm.engine.march.Observe(outflow=True))  # fmt: skip
        outs.append(run.outflow[:, 0])
        S = run.final
    np.testing.assert_allclose(r.outflow, np.concatenate(outs), atol=TIGHT, rtol=0)
    assert r.means[10, 0] == pytest.approx(0.5)
    assert r.means[20, 0] > 0.6  # the pure feed of a came in during the second stage
    # with no throughput nothing enters or leaves: the last stage keeps the bed's contents
    np.testing.assert_allclose(r.means[20:] - r.means[20], 0.0, atol=1e-12, rtol=0)


class TestPhysical:
    def scene(self, **fields) -> PhysicalScene:
        data = json.loads(paper_experiment().to_json())
        data.pop("duration")
        data.pop("dt")
        stages = [{"duration": 2.0}, {"invert": True},
                  {"duration": 3.0, "dispersion_coefficient": 1.0}]  # fmt: skip
        return PhysicalScene.model_validate({"schedule": stages, **data, **fields})

    def test_vibrate_turn_over_vibrate_gently(self):
        ps = self.scene()
        assert ps.duration == 5.0
        chain = ps.to_scene()
        dt = chain.transition_duration
        stages = [x.model_dump(exclude_none=True) for x in chain.schedule]
        assert stages[0] == {"steps": round(2.0 / dt)}
        assert stages[1] == {"invert": True}
        assert stages[2]["steps"] == round(3.0 / dt)
        assert stages[2]["dispersion"] == pytest.approx(1.0 * dt / (7 / 7) ** 2)
        assert chain.dispersion == pytest.approx(2.0 * dt)
        assert chain.steps * dt == pytest.approx(5.0)
        r = mm.simulate(ps)
        assert r.stages[1] == {"kind": "invert", "start": round(2.0 / dt), "end": round(2.0 / dt)}
        assert r.transition_duration == dt

    def test_auto_dt_divides_every_stage_and_keeps_each_valid(self):
        ps = self.scene(schedule=[{"duration": 1.0}, {"duration": 0.3,
                                  "dispersion_coefficient": 6.0}])  # fmt: skip
        dt = ps.transition_duration()
        for duration in (1.0, 0.3):
            assert abs(duration / dt - round(duration / dt)) < 1e-9
        # the gentler first stage alone would allow a larger step: the rule takes the hardest
        alone = self.scene(schedule=[{"duration": 1.3}])
        assert dt < alone.transition_duration()
        assert dt <= 0.9 * ps.dt_max() * (1 + 1e-12)

    def test_bad_physical_schedules_name_the_stage(self):
        with pytest.raises(ValidationError, match=r"schedule\[0\] \(duration 2.0\): dt = 0.07"):
            self.scene(dt=0.07)
        with pytest.raises(ValidationError, match="lasts 5.0 but duration is 6.0"):
            self.scene(duration=6.0)
        with pytest.raises(ValidationError, match="no common time step"):
            self.scene(schedule=[{"duration": 1.0}, {"duration": 2**0.5}])
        with pytest.raises(ValidationError, match=r"schedule\[1\]\.flow changes a flow"):
            self.scene(schedule=[{"duration": 1.0}, {"duration": 1.0, "flow": {"velocity": 1}}])


def test_figures_mark_the_stages():
    pytest.importorskip("matplotlib")
    from markovmix.plot.run import plot_sigma

    s = scheduled(as_scene("paper-ternary"), [{"steps": 20}, {"invert": True},
                                              {"steps": 30, "dispersion": 0.1}])  # fmt: skip
    fig = plot_sigma(mm.simulate(s))
    ax = fig.axes[0]
    labels = {h.get_label(): h for h in ax.get_legend().legend_handles}
    assert "bed turned over" in labels and "stage: dispersion 0.1" in labels
    turned = [ln for ln in ax.get_lines() if ln.get_label() == "bed turned over"]
    assert [float(ln.get_xdata()[0]) for ln in turned] == [20.0]


def test_the_command_line_runs_and_checks_a_schedule(tmp_path, capsys):
    from markovmix.cli.app import main

    s = scheduled(as_scene("paper-ternary"), [{"steps": 20}, {"invert": True}, {"steps": 30}])
    path = tmp_path / "turned.json"
    path.write_text(s.to_json())
    assert main(["validate", str(path)]) == 0
    said = capsys.readouterr().out
    assert "schedule: 2 run stages and 1 inversion, 50 transitions in all" in said
    out = tmp_path / "r.json"
    assert main(["run", str(path), "-q", "--output", str(out)]) == 0
    assert json.loads(out.read_text())["stages"][1] == {"kind": "invert", "start": 20, "end": 20}
    assert main(["run", str(path), "-q", "--steps", "7"]) == 2
    assert "schedule runs 50 transitions" in capsys.readouterr().err


@pytest.mark.parametrize("schedule", [True, 5, "ab", {"steps": 3}, [1, 2]])
@pytest.mark.parametrize("physical", [False, True])
def test_a_schedule_that_is_not_a_list_of_stages_is_a_problem_of_the_field(
    tmp_path, capsys, schedule, physical
):
    """The schedule's total is read before the fields are checked (a scene may leave out its
    steps); a schedule of the wrong type reaches the field's own check, not a TypeError."""
    from markovmix.cli.app import main

    data = json.loads((paper_experiment() if physical else as_scene("paper-ternary")).to_json())
    data["schedule"] = schedule
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "schedule" in err and "internal error" not in err
