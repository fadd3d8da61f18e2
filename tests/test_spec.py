"""Scene specs: the canonical JSON loads, round-trips, and bad specs are named precisely."""

import json

import pytest
from hypothesis import given
from pydantic import ValidationError
from strategies import scenes

import markovmix as mm

CANONICAL = {
    "name": "paper-ternary",
    "components": [{"name": "fine"}, {"name": "middle"}, {"name": "coarse"}],
    "segregation_rates": [[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]],
    "dispersion": 0.2,
    "initial_state": [[1, 0, 0, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1, 1]],
    "steps": 300,
}


def test_canonical_form_loads():
    s = mm.load_scene(CANONICAL)
    assert s.component_names == ["fine", "middle", "coarse"]
    assert (s.n_components, s.cells, s.steps, s.dispersion) == (3, 7, 300, 0.2)


def test_builtin_paper_ternary_is_the_canonical_case():
    s = mm.load_scene("paper-ternary")
    for key, value in CANONICAL.items():
        got = getattr(s, key)
        if key == "components":
            got = [c.model_dump(exclude_none=True) for c in got]
        assert got == value, key


@pytest.mark.parametrize("name", ["paper-ternary", "paper-experiment", "binary"])
def test_builtin_round_trip(name, tmp_path):
    s = mm.load_scene(name)
    f = tmp_path / "s.json"
    f.write_text(s.to_json())
    again = mm.load_scene(f)
    assert again == s
    assert again.to_json() == s.to_json()


@given(scenes())
def test_round_trip_property(scene):
    again = mm.Scene.model_validate(json.loads(scene.to_json()))
    assert again == scene


def test_examples_scene_files_are_the_builtins():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "examples" / "scenes"
    for name in mm.builtin_scenes():
        assert mm.load_scene(root / f"{name}.json") == mm.load_scene(name)


def test_schema_lists_fields_and_forbids_extras():
    schema = mm.Scene.model_json_schema()
    assert {"components", "segregation_rates", "dispersion", "initial_state", "steps"} <= set(
        schema["required"]
    )
    assert schema["additionalProperties"] is False


def errors(data):
    with pytest.raises(ValidationError) as info:
        mm.Scene.model_validate(data)
    return {".".join(map(str, e["loc"])): e["msg"] for e in info.value.errors()}


def test_rate_below_diagonal_says_the_order_is_wrong():
    bad = dict(CANONICAL, segregation_rates=[[0, 0.2, 0.3], [0.1, 0, 0.1], [0, 0, 0]])
    msg = errors(bad)["segregation_rates"]
    assert "[1][0]" in msg and "middle into fine" in msg and "sinks most" in msg


def test_all_problems_are_reported_at_once():
    bad = dict(
        CANONICAL,
        components=[{"name": "fine"}, {"name": "fine"}, {"name": "coarse"}],
        dispersion=0.7,
        initial_state=[[1, 0.5], [0, 0.2], [0, 0]],
        steps=-3,
        colour="red",
    )
    errs = errors(bad)
    assert set(errs) == {"components", "dispersion", "initial_state", "steps", "colour"}
    assert "duplicate" in errs["components"] and "'fine'" in errs["components"]
    assert "cell 2 (column [1])" in errs["initial_state"] and "0.7" in errs["initial_state"]


@pytest.mark.parametrize(
    "change, field, text",
    [
        ({"segregation_rates": [[0, 0.2], [0, 0]]}, "segregation_rates", "3 components"),
        (
            {"segregation_rates": [[0, 0.2, 1.5], [0, 0, 0.1], [0, 0, 0]]},
            "segregation_rates",
            "[0][2] is 1.5",
        ),
        ({"initial_state": [[1, 0], [0, 1]]}, "initial_state", "2 rows but there are 3"),
        ({"initial_state": [[1, 0, 0], [0, 1], [0, 0, 1]]}, "initial_state", "row 1 has 2 cells"),
        ({"initial_state": [[1.2, 0], [-0.2, 1], [0, 0]]}, "initial_state", "[0][0] is 1.2"),
        ({"initial_state": [[], [], []]}, "initial_state", "at least one cell"),
        ({"components": []}, "components", "at least 1"),
        ({"dispersion": "0.2"}, "dispersion", "valid number"),
        ({"steps": 3.5}, "steps", "valid integer"),
    ],
)
def test_field_errors_name_the_field_and_value(change, field, text):
    errs = errors(dict(CANONICAL, **change))
    assert field in errs, errs
    assert text in errs[field], errs[field]


def test_missing_field_is_named():
    data = dict(CANONICAL)
    del data["dispersion"]
    assert "dispersion" in errors(data)


def test_cell_sums_within_tolerance_are_accepted_and_normalised():
    S = [[1, 0, 0, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1, 1 - 5e-10]]
    s = mm.load_scene(dict(CANONICAL, initial_state=S))
    c = mm.compile_scene(s)
    assert c.cell_sum_deviation == pytest.approx(5e-10, rel=1e-3)
    assert abs(c.state.sum(axis=0) - 1).max() <= 1e-15
    r = mm.simulate(s, steps=3)
    assert r.cell_sum_deviation > 0 and any("normalised" in n for n in r.notes)


def test_formatted_error_names_field_value_and_fix():
    with pytest.raises(ValidationError) as info:
        mm.Scene.model_validate(dict(CANONICAL, dispersion=0.9, extra_key=1))
    text = mm.format_validation_error(info.value, "my.json")
    assert text.startswith("my.json: 2 problem(s)")
    assert "dispersion" in text and "0.9" in text and "0 <= d <= 0.5" in text
    assert "extra_key" in text and "remove it" in text


def test_load_errors(tmp_path):
    with pytest.raises(mm.SceneLoadError, match="no such file"):
        mm.load_scene(tmp_path / "nope.json")
    with pytest.raises(mm.SceneLoadError, match="directory"):
        mm.load_scene(tmp_path)
    f = tmp_path / "x.json"
    f.write_text("{not json")
    with pytest.raises(mm.SceneLoadError, match="not valid JSON"):
        mm.load_scene(f)
    f.write_text('{"dispersion": NaN}')
    with pytest.raises(mm.SceneLoadError, match="NaN"):
        mm.load_scene(f)
    f.write_text("[1, 2]")
    with pytest.raises(mm.SceneLoadError, match="JSON object"):
        mm.load_scene(f)


def test_decimal_rounding_is_rescaled_without_a_note():
    # 0.2 + 0.7 + 0.1 is 1 - 1.1e-16 in binary: rescaled and recorded, but not worth a note
    S = [[0.2, 0, 0, 0, 0, 0, 0], [0.7, 1, 1, 0, 0, 0, 0], [0.1, 0, 0, 1, 1, 1, 1]]
    r = mm.simulate(mm.load_scene(dict(CANONICAL, initial_state=S)), steps=3)
    assert 0 < r.cell_sum_deviation < 1e-15
    assert not r.notes


def test_chain_and_physical_scenes_share_one_base():

    from markovmix.scene.spec import SceneBase

    chain, phys = mm.load_scene("paper-ternary"), mm.paper_experiment(7)
    for scene in (chain, phys):
        assert isinstance(scene, SceneBase)
        assert scene.component_names == ["fine", "middle", "coarse"]
        assert scene.n_components == 3
        renamed = scene.replace(name="variant")
        assert type(renamed) is type(scene) and renamed.name == "variant"
        assert repr(renamed).startswith(f"{type(scene).__name__}('variant', components=[")
        twice = [c.model_dump() for c in scene.components]
        twice[1]["name"] = "fine"
        with pytest.raises(ValidationError, match="duplicate component names"):
            scene.replace(components=twice)
        with pytest.raises(ValidationError, match="rule"):
            scene.replace(rule="gravity")
