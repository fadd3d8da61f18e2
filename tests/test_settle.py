"""``steps="auto"``: run until the state has settled, so the optima do not depend on the
horizon someone happened to choose."""

from __future__ import annotations

import json

import numpy as np
import pytest

import markovmix as mm
from markovmix.cli import main
from markovmix.engine import march as engine
from markovmix.measures.quality import AT_END_NOTE, SETTLED_NOTE
from markovmix.solvers.chain import settling_steps
from markovmix.solvers.steady import solve_steady


def test_auto_runs_until_every_fraction_is_near_the_steady_state():
    scene = mm.load_scene("paper-ternary")
    r = mm.simulate(scene, steps="auto")
    assert r.settled
    target = solve_steady(scene).state
    assert np.abs(r.final_state - target).max() <= engine.SETTLE_TOL
    # chunks grow by a quarter: the run is not much longer than it needs to be
    short = mm.simulate(scene, steps=int(r.steps * 0.75))
    assert np.abs(short.final_state - target).max() > engine.SETTLE_TOL / 100
    assert any("within 1e-06 of the steady state" in n for n in r.notes)


def test_auto_optima_agree_with_a_much_longer_run():
    scene = mm.load_scene("paper-experiment")
    auto = mm.simulate(scene, steps="auto")
    long = mm.simulate(scene, steps=20 * auto.steps)
    for name in ("sigma", "rsd", "intensity", "lacey"):
        assert auto.measure(name).optimum == long.measure(name).optimum, name


def test_a_curve_that_only_falls_is_best_when_settled_not_still_improving():
    # the fine component starts at the bottom, more segregated than the steady state
    # that dispersion sets against segregation: sigma falls all the way to its asymptote
    scene = mm.Scene(
        components=[{"name": "fine"}, {"name": "coarse"}],
        segregation_rates=[[0, 0.1], [0, 0]],
        dispersion=0.3,
        initial_state=[[0, 0, 1, 1], [1, 1, 0, 0]],
        steps=10,
    )
    r = mm.simulate(scene, steps="auto")
    q = r.measure()
    assert r.settled and q.details["mixture"]["at_end"]
    text = "\n".join(q.lines())
    assert SETTLED_NOTE in text and AT_END_NOTE not in text
    fixed = mm.simulate(scene, steps=10).measure()
    assert AT_END_NOTE in "\n".join(fixed.lines())


def test_a_run_that_cannot_settle_in_time_says_so(monkeypatch):
    monkeypatch.setattr(engine, "SETTLE_MAX", 300)
    # without dispersion the approach to the sorted layering is algebraic: slow, and not
    # yet in its power-law tail after 300 transitions
    scene = mm.load_scene("paper-ternary").replace(dispersion=0.0)
    k, ok, note = settling_steps(scene)
    assert (k, ok) == (300, False) and "not settled after 300" in note
    # with a little dispersion the approach is exponential but slow
    slow = mm.load_scene("paper-ternary").replace(dispersion=1e-4)
    k, ok, note = settling_steps(slow)
    assert (k, ok) == (300, False) and "not settled after 300" in note


@pytest.mark.parametrize("name", ["binary", "paper-ternary"])
def test_auto_at_d0_settles_in_the_algebraic_tail_with_the_optima_of_a_longer_run(name):
    # every pair segregates: the steady state is the sorted layering, approached as a power
    # of k; the run stops in that tail instead of marching 10^6 transitions in vain
    scene = mm.load_scene(name).replace(dispersion=0.0)
    r = mm.simulate(scene, steps="auto")
    assert r.settled and r.status == "ok" and r.steps < 10**5
    note = next(n for n in r.notes if n.startswith("steps auto:"))
    assert "algebraically" in note
    # the tail has no optimum: a run four times as long finds the same ones
    long = mm.simulate(scene, steps=4 * r.steps)
    for measure in ("sigma", "rsd", "intensity", "lacey"):
        assert r.measure(measure).optimum == long.measure(measure).optimum, measure
    # and it is the power law the note states: e(4k) = e(k) 4^-p within the 0.02 that
    # the exponent was allowed to vary over one doubling (two doublings here: 0.04)
    target = solve_steady(scene).state
    p = float(note.split("as k^-")[1].split(" ")[0])
    e1 = np.abs(r.final_state - target).max()
    e4 = np.abs(long.final_state - target).max()
    assert abs(np.log(e1 / e4) / np.log(4) - p) <= 0.04 + 0.005  # + the note's rounding


def test_cli_steps_auto_at_d0_is_settled(tmp_path, capsys):
    scene = tmp_path / "d0.json"
    spec = mm.load_scene("binary").replace(dispersion=0.0)
    scene.write_text(spec.model_dump_json())
    assert main(["run", str(scene), "--steps", "auto"]) == 0
    text = capsys.readouterr().out
    assert "not settled" not in text and "algebraically" in text


def test_cli_steps_auto(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["run", "binary", "--steps", "auto", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "note: steps auto:" in text
    data = json.loads(out.read_text())
    assert data["steps"] == len(data["sigma"]) - 1 > 0
    assert any(n.startswith("steps auto:") for n in data["notes"])
    with pytest.raises(SystemExit) as info:  # argparse's own exit for a bad option
        main(["run", "binary", "--steps", "soon"])
    assert info.value.code == 2
