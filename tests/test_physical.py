"""Physical scenes: conversion d = D dt/dx^2, nu = V dt/dx, dt rule, layers, loading."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from markovmix import load_physical, load_scene, simulate
from markovmix.cli import main
from markovmix.engine.kernel import validity_bound
from markovmix.errors import UNION_TAGS, PhysicalSceneError
from markovmix.scene.physical import PhysicalScene, paper_experiment


def base(**over) -> dict:
    data = {
        "name": "t",
        "components": [{"name": "fine"}, {"name": "middle"}, {"name": "coarse"}],
        "height": 7.0,
        "cells": 7,
        "dispersion_coefficient": 2.0,
        "segregation_velocities": [[0, 2.1, 2.95], [0, 0, 1.1], [0, 0, 0]],
        "dt": 0.1,
        "initial_layers": [["fine", 1.0], ["middle", 2.0], ["coarse", 4.0]],
        "duration": 10.0,
        "time_unit": "min",
        "length_unit": "cm",
    }
    data.update(over)
    return {k: v for k, v in data.items() if v is not None}


def test_paper_experiment_matches_builtin_chain_scene():
    chain = load_scene("paper-experiment")
    s = paper_experiment(7).to_scene()
    np.testing.assert_allclose(s.segregation_rates, chain.segregation_rates, rtol=1e-14)
    assert s.dispersion == pytest.approx(chain.dispersion, rel=1e-14)
    np.testing.assert_array_equal(s.initial_state, chain.initial_state)
    assert s.steps == chain.steps and s.transition_duration == pytest.approx(0.1)
    a, b = simulate(s), simulate(chain)
    np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-13)
    assert a.optimum_mixture == 20
    assert a.time[20] == pytest.approx(2.0)


@pytest.mark.parametrize("m", [5, 14, 28])
def test_conversion_at_other_resolutions(m):
    p = PhysicalScene.model_validate(base(dt="auto"))
    s = p.to_scene(m)
    dx, dt = 7.0 / m, s.transition_duration
    assert s.dispersion == pytest.approx(2.0 * dt / dx**2, rel=1e-14)
    np.testing.assert_allclose(
        s.segregation_rates, np.array(p.segregation_velocities) * dt / dx, rtol=1e-14
    )
    assert s.steps * dt == pytest.approx(10.0, rel=1e-12)
    assert s.cells == m


@pytest.mark.parametrize("safety", [1.0, 0.5, 0.9])
@pytest.mark.parametrize("m", [3, 7, 20])
def test_auto_dt_is_the_largest_valid_step_within_safety(safety, m):
    p = PhysicalScene.model_validate(base(dt="auto", safety=safety))
    s = p.to_scene(m)
    bound = float(validity_bound(np.array(s.segregation_rates), s.dispersion))
    assert bound <= safety * (1 + 1e-12)
    # one transition fewer would need a step beyond safety * dt_max
    assert 10.0 / (s.steps - 1) > safety * p.dt_max(m) if s.steps > 1 else True
    # the bound is linear in dt: dt_max is where it reaches 1 exactly
    nu = np.array(p.segregation_velocities) / p.dx(m) * p.dt_max(m)
    assert float(validity_bound(nu, 2.0 / p.dx(m) ** 2 * p.dt_max(m))) == pytest.approx(1.0)


def test_auto_dt_default_safety_and_explicit_dt_cannot_refine_far():
    p = PhysicalScene.model_validate(base(dt="auto"))
    assert p.transition_duration(7) <= 0.9 * p.dt_max(7)
    q = PhysicalScene.model_validate(base())
    with pytest.raises(PhysicalSceneError, match=r"dt <= 0\.0446429"):
        q.to_scene(14)  # dt = 0.1 at dx = 0.5 gives d = 0.8
    assert q.to_scene(14, dt=0.025).dispersion == pytest.approx(0.2)


def test_layers_cut_cells_get_volume_weighted_mix():
    p = PhysicalScene.model_validate(base())
    S = p.profile(5)  # dx = 1.4: cell 0 holds 1 cm fine + 0.4 cm middle
    np.testing.assert_allclose(S[:, 0], [1 / 1.4, 0.4 / 1.4, 0.0], rtol=1e-14)
    np.testing.assert_allclose(S[:, 2], [0.0, 0.2 / 1.4, 1.2 / 1.4], rtol=1e-14)


@settings(max_examples=40)
@given(
    st.lists(st.tuples(st.integers(0, 2), st.floats(0.01, 5.0)), min_size=1, max_size=6),
    st.integers(1, 80),
)
def test_layers_are_resolution_independent(layers, m):
    names = ["fine", "middle", "coarse"]
    H = math.fsum(t for _, t in layers)
    p = PhysicalScene.model_validate(
        base(height=H, dt="auto", initial_layers=[[names[a], t] for a, t in layers])
    )
    S = p.profile(m)
    assert S.shape == (3, m)
    np.testing.assert_allclose(S.sum(axis=0), 1.0, atol=1e-14)
    assert S.min() >= 0
    vol = [math.fsum(t for a, t in layers if a == c) for c in range(3)]
    np.testing.assert_allclose(S.sum(axis=1) * H / m, vol, atol=1e-12 * H)


def test_explicit_state_is_kept_and_averaged_on_refinement():
    S = [[1, 0.5, 0, 0], [0, 0.5, 1, 0], [0, 0, 0, 1]]
    p = PhysicalScene.model_validate(
        base(cells=4, height=4.0, initial_layers=None, initial_state=S, dt="auto")
    )
    np.testing.assert_array_equal(p.profile(), np.array(S, dtype=float))
    np.testing.assert_allclose(p.profile(8), np.repeat(np.array(S, dtype=float), 2, axis=1))
    np.testing.assert_allclose(p.profile(2), [[0.75, 0], [0.25, 0.5], [0, 0.5]])


@pytest.mark.parametrize(
    "over, loc, where",
    [
        (
            {"segregation_velocities": [[0, 2.1, 2.95], [1.0, 0, 1.1], [0, 0, 0]]},
            "segregation_velocities",
            r"\[1\]\[0\] \(middle into fine\) is 1.0 but only entries above",
        ),
        (
            {"segregation_velocities": [[0, -1, 0], [0, 0, 0], [0, 0, 0]]},
            "segregation_velocities",
            r"\[0\]\[1\] is -1.0; give a finite velocity >= 0",
        ),
        ({"segregation_velocities": [[0, 1], [0, 0]]}, "segregation_velocities", "must be 3 x 3"),
        (
            {"initial_layers": [["fine", 1.0], ["middle", 2.0]]},
            "initial_layers",
            "sum to 3.0 but height is 7.0",
        ),
        (
            {"initial_layers": [["fines", 7.0]]},
            "initial_layers",
            r"\[0\].component is 'fines', not one of the components",
        ),
        (
            {"initial_layers": [["fine", 0.0], ["coarse", 7.0]]},
            "initial_layers.0.thickness",
            "greater than 0",
        ),
        (
            {"initial_layers": None, "initial_state": [[1] * 6, [0] * 6, [0] * 6]},
            "initial_state",
            "must be 3 x 7",
        ),
        (
            {"initial_layers": None, "initial_state": [[0.5] * 7, [0] * 7, [0] * 7]},
            "initial_state",
            r"cells \[1, 2, 3, 4, 5, 6, 7\] \(1 = top\) do not sum to 1",
        ),
        ({"initial_state": [[1] * 7, [0] * 7, [0] * 7]}, "", "exactly one of initial_layers"),
        ({"dt": 0.5}, "", r"d = 1 and largest rate 1\.475.*dt <= 0\.1388"),
        ({"dt": 0.03}, "", "does not divide duration"),
        ({"safety": 0.5}, "", "safety is only used with dt 'auto'"),
        (
            {
                "dt": "auto",
                "dispersion_coefficient": 0.0,
                "segregation_velocities": [[0, 0, 0], [0, 0, 0], [0, 0, 0]],
            },
            "",
            "nothing moves",
        ),
        ({"dt": "auto", "safety": 1.5}, "safety", "less than or equal to 1"),
        ({"heigth": 7.0}, "heigth", "Extra inputs are not permitted"),
    ],
)
def test_bad_physical_scenes_say_where_what_and_how_to_fix(over, loc, where):
    with pytest.raises(ValidationError) as info:
        PhysicalScene.model_validate(base(**over))
    # a field of two forms (every column alike, or one by one) is tagged in pydantic's
    # location; the messages a user reads leave the tag out (markovmix.errors.UNION_TAGS)
    errs = [
        e
        for e in info.value.errors()
        if ".".join(str(p) for i, p in enumerate(e["loc"]) if not (i == 1 and p in UNION_TAGS))
        == loc
    ]
    assert errs, info.value.errors()
    assert any(re.search(where, e["msg"]) for e in errs), errs


def test_every_field_problem_is_reported_at_once():
    bad = base(
        cells=0,
        initial_layers=[["fine", 1.0]],
        segregation_velocities=[[0, 2.1, 2.95], [1.0, 0, 1.1], [0, 0, 0]],
    )
    with pytest.raises(ValidationError) as info:
        PhysicalScene.model_validate(bad)
    assert {e["loc"][0] for e in info.value.errors()} == {
        "cells",
        "initial_layers",
        "segregation_velocities",
    }


def test_json_round_trip_and_load_scene_dispatch(tmp_path):
    p = PhysicalScene.model_validate(base(dt="auto", safety=0.8))
    assert PhysicalScene.model_validate_json(p.to_json()) == p
    f = tmp_path / "phys.json"
    f.write_text(p.to_json())
    assert load_physical(str(f)) == p
    assert load_scene(str(f)) == p.to_scene()
    assert load_scene(json.loads(p.to_json())) == p.to_scene()


def test_cli_runs_a_physical_scene_and_rejects_a_bad_one(tmp_path, capsys):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(base()))
    assert main(["run", str(good)]) == 0
    assert "optimum after 20 transitions (2 min)" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(base(dt=0.5)))
    out = tmp_path / "out.json"
    assert main(["run", str(bad), "--output", str(out)]) == 2
    assert "dt <= 0.138889" in capsys.readouterr().err
    assert not out.exists()


def test_cli_schema_physical_lists_the_physical_fields(capsys):
    assert main(["schema", "--physical"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert {
        "height",
        "cells",
        "dispersion_coefficient",
        "segregation_velocities",
        "dt",
        "initial_layers",
        "duration",
    } <= set(schema["properties"])
    assert schema["additionalProperties"] is False


def test_paper_experiment_at_any_cells_divides_its_duration():
    # d = 0.2 exactly where dt = 0.1 (7/m)^2 min divides the 10 minutes (m a multiple of
    # 7); elsewhere the largest dt below it that does, so that d stays just below 0.2
    for m in (7, 14, 28):
        s = paper_experiment(m).to_scene()
        assert s.dispersion == pytest.approx(0.2, rel=1e-12)
        assert s.steps == round(10 / (0.1 * (7 / m) ** 2))
    for m in (13, 36, 40):
        s = paper_experiment(m).to_scene()
        dt0 = 0.1 * (7 / m) ** 2
        assert s.steps == math.ceil(10 / dt0)
        assert s.steps * s.transition_duration == pytest.approx(10.0, rel=1e-12)
        assert 0.2 * (1 - 1 / s.steps) < s.dispersion < 0.2
