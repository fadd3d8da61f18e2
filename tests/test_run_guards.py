"""Single runs never give a silently wrong answer or hang: steps='auto' settles the scene's
own rule, an option a model cannot use is refused, extreme weights and thresholds keep the
compromise right, and validate warns of a scene whose runs may stop."""

from __future__ import annotations

import numpy as np
import pytest
from cli_run import run_cli as _cli

import markovmix as mm


def test_steps_auto_settles_a_pairwise_scene_of_three_components():
    # the target is the pairwise steady state, so the march must be the pairwise rule too
    # (with the paper's fill it never came within 1e-6 and ran 10^6 transitions)
    s = mm.load_scene("paper-ternary").replace(rule="pairwise")
    r = mm.simulate(s, steps="auto")
    assert r.settled and r.steps < 5000
    target = mm.solve_steady(s).state
    assert np.abs(r.final_state - target).max() <= 1e-6


def test_steady_continuous_refuses_substeps_it_would_ignore():
    with pytest.raises(mm.MarkovmixError, match="no transitions to split"):
        mm.solve_steady("paper-ternary", model="continuous", substeps=4)
    rc, _, err = _cli(["steady", "paper-ternary", "--model", "continuous", "--substeps", "4"])
    assert rc == 2 and "no transitions to split" in err
    # 'auto' is ignored by the continuous model as much as 4 is: refused alike
    rc, out, err = _cli(["steady", "paper-ternary", "--model", "continuous", "--substeps", "auto"])
    assert rc == 2 and out == "" and "no transitions to split" in err


def test_substeps_beyond_any_need_are_refused_before_running():
    rc, _, err = _cli(["run", "paper-ternary", "--substeps", 10**9, "--steps", 10, "-q"])
    assert rc == 2 and "more than 1000000" in err
    with pytest.raises(mm.MarkovmixError, match="more than 1000000"):
        mm.simulate("paper-ternary", substeps=10**6 + 1)


def test_huge_weights_give_the_compromise_of_their_ratio():
    q = mm.simulate("paper-ternary").measure
    same = q(weights={"fine": 1.0, "middle": 1.0}).compromise
    assert q(weights={"fine": 1e308, "middle": 1e308}).compromise == same
    assert q(weights={"fine": 1e-300, "middle": 1e-300}).compromise == same


def test_a_threshold_so_small_that_every_ratio_overflows_is_refused():
    r = mm.simulate("paper-ternary")
    with pytest.raises(mm.MarkovmixError, match="below 1e-300"):
        r.measure(spec={"fine": 1e-320})
    assert r.measure(spec={"fine": 1e-300}).compromise == r.measure().optimum["components"]["fine"]


def test_validate_warns_of_a_scene_whose_runs_may_stop(tmp_path):
    s = mm.load_scene("binary")
    bad = s.replace(dispersion=0.3, segregation_rates=[[0.0, 0.9], [0.0, 0.0]])
    path = tmp_path / "s.json"
    path.write_text(bad.to_json())
    rc, out, _ = _cli(["validate", path])
    assert rc == 0 and "validity bound 2d + max rates is 1.5 > 1" in out
    assert "--substeps auto splits each transition into 2" in out
    rc, out, _ = _cli(["validate", "paper-ternary"])
    assert rc == 0 and "note" not in out
