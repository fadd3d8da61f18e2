"""Scene specs: the canonical JSON loads, round-trips, and bad specs are named precisely."""

import json

import numpy as np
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
    got = mm.load_scene("paper-ternary").model_dump(exclude_none=True)
    for key, value in CANONICAL.items():
        assert got[key] == value, key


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


# -- immutable all the way down ------------------------------------------------------------


def _mixer() -> mm.Scene:
    data = json.loads(mm.load_scene("paper-ternary").to_json())
    data.update(
        columns=3,
        flow={
            "throughput": 0.3,
            "feed": {"fine": 0.2, "middle": 0.3, "coarse": 0.5},
            "feed_sd": {"fine": 0.01},
            "profile": [1, 1, 1, 1, 1, 1, 2],
        },
    )
    return mm.Scene.model_validate(data)


def _physical_grid() -> mm.PhysicalScene:
    data = json.loads(mm.paper_experiment().to_json())
    layers = data["initial_layers"]
    data.update(
        columns=2,
        length=10.0,
        flow={"velocity": 0.5, "feed": {"fine": 1.0}},
        initial_layers=[layers, layers[::-1]],
    )
    return mm.PhysicalScene.model_validate(data)


# each: how a caller could once change a validated scene in place, and so run data that
# no check had seen
MUTATIONS = [
    ("initial_state", lambda s: s.initial_state[0].__setitem__(0, float("nan"))),
    ("segregation_rates", lambda s: s.segregation_rates[2].__setitem__(0, 0.1)),
    ("segregation_rates", lambda s: s.segregation_rates.append([0, 0, 0])),
    ("components", lambda s: s.components.append(mm.Component(name="extra"))),
    ("references", lambda s: s.references.append("x")),
    ("flow.feed", lambda s: s.flow.feed.__setitem__("fine", 2.0)),
    ("flow.feed", lambda s: s.flow.feed.update(fine=2.0)),
    ("flow.feed", lambda s: s.flow.feed.pop("fine")),
    ("flow.feed_sd", lambda s: s.flow.feed_sd.__setitem__("fine", -1.0)),
    ("flow.profile", lambda s: s.flow.profile.__setitem__(0, -5.0)),
]


@pytest.mark.parametrize(
    "field, mutate", MUTATIONS, ids=[f"{m[0]}-{i}" for i, m in enumerate(MUTATIONS)]
)
def test_nested_fields_of_a_scene_cannot_be_changed_in_place(field, mutate):
    scene = _mixer().replace(references=["a paper"])
    before = scene.to_json()
    with pytest.raises((TypeError, AttributeError)):
        mutate(scene)
    assert scene.to_json() == before


def test_nested_fields_of_a_physical_scene_cannot_be_changed_in_place():
    p = _physical_grid()
    before = p.to_json()
    for mutate in (
        lambda: p.segregation_velocities[0].__setitem__(1, -1.0),
        lambda: p.initial_layers[0].__setitem__(0, mm.Layer(component="fine", thickness=99)),
        lambda: p.initial_layers.append(()),
        lambda: p.flow.feed.__setitem__("coarse", 1.0),
        lambda: p.components.append(mm.Component(name="x")),
    ):
        with pytest.raises((TypeError, AttributeError)):
            mutate()
    assert p.to_json() == before
    s = mm.paper_experiment().replace(
        initial_layers=None, initial_state=[[1.0] * 7, [0.0] * 7, [0.0] * 7]
    )
    with pytest.raises(TypeError):
        s.initial_state[0][0] = 0.5


def test_a_changed_copy_is_made_by_replace_and_validated():
    scene = _mixer()
    rates = scene.model_dump()["segregation_rates"]  # a dump is plain lists, to edit
    assert isinstance(rates, list) and isinstance(rates[0], list)
    rates[2][0] = 0.1
    with pytest.raises(ValidationError, match="only entries above the diagonal"):
        scene.replace(segregation_rates=rates)
    feed = dict(scene.flow.feed, fine=2.0)
    with pytest.raises(ValidationError, match="feed"):
        scene.replace(flow={**scene.flow.model_dump(exclude_none=True), "feed": feed})
    ok = scene.replace(dispersion=0.1)
    assert ok.dispersion == 0.1 and ok.initial_state == scene.initial_state


def test_lists_tuples_and_arrays_validate_to_the_same_scene():
    data = json.loads(mm.load_scene("paper-ternary").to_json())
    as_tuples = {
        k: tuple(map(tuple, v)) if k in ("initial_state", "segregation_rates") else v
        for k, v in data.items()
    }
    as_arrays = dict(data, initial_state=np.array(data["initial_state"]))
    ref = mm.Scene.model_validate(data)
    assert mm.Scene.model_validate(as_tuples) == ref == mm.Scene.model_validate(as_arrays)
    assert mm.Scene.model_validate_json(json.dumps(data)) == ref


def test_json_dump_and_schema_are_those_of_lists():
    # the file format does not change: JSON arrays and objects, as before
    for scene in (_mixer(), _physical_grid()):
        text = scene.to_json()
        again = type(scene).model_validate(json.loads(text))
        assert again == scene and again.to_json() == text
        assert json.loads(json.dumps(scene.model_dump(mode="json"))) == scene.model_dump(
            mode="json"
        )
    schema = mm.Scene.model_json_schema()
    rates = schema["properties"]["segregation_rates"]
    assert rates["type"] == "array" and rates["items"]["type"] == "array"
    assert rates["items"]["items"]["type"] == "number"
    flow = schema["$defs"]["Flow"]["properties"]
    assert flow["feed"]["anyOf"][0] == {
        "additionalProperties": {"type": "number"},
        "type": "object",
    }
    assert "prefixItems" not in json.dumps(schema)  # a tuple of fixed length would add them


def test_a_scene_hashes_by_content_and_can_be_weakly_referenced():
    import pickle
    import weakref

    a, b = _mixer(), _mixer()
    assert a is not b and a == b and hash(a) == hash(b)
    assert {a: 1}[b] == 1
    assert a.replace(dispersion=0.1) != a
    ref = weakref.ref(a)
    assert ref() is a
    for scene in (a, _physical_grid(), mm.paper_experiment()):
        again = pickle.loads(pickle.dumps(scene))
        assert again == scene and hash(again) == hash(scene)
    assert pickle.loads(pickle.dumps(a.flow.feed)) == dict(a.flow.feed)


def test_the_stages_of_a_schedule_cannot_be_changed_in_place():
    data = json.loads(_mixer().to_json())
    del data["steps"]
    data["schedule"] = [
        {
            "steps": 10,
            "segregation_rates": [[0, 0.1, 0.1], [0, 0, 0.1], [0, 0, 0]],
            "flow": {"throughput": 0.2, "feed": {"fine": 0.5, "middle": 0.2, "coarse": 0.3}},
        },
        {"invert": True},
        {"steps": 5},
    ]
    scene = mm.Scene.model_validate(data)
    before = scene.to_json()
    run, inv = scene.schedule[0], scene.schedule[1]
    for mutate in (
        lambda: scene.schedule.append(inv),
        lambda: run.segregation_rates[1].__setitem__(0, 0.5),
        lambda: run.flow.feed.__setitem__("fine", 2.0),
        lambda: setattr(run, "steps", 10**9),
        lambda: setattr(inv, "invert", False),
    ):
        with pytest.raises((TypeError, AttributeError, ValidationError)):
            mutate()
    assert scene.to_json() == before
    p = json.loads(mm.paper_experiment().to_json())
    del p["duration"]
    p["schedule"] = [{"duration": 1.0, "segregation_velocities": [[0, 1, 1], [0, 0, 1], [0, 0, 0]]}]
    phys = mm.PhysicalScene.model_validate(p)
    with pytest.raises(TypeError):
        phys.schedule[0].segregation_velocities[0][1] = -1.0
    assert isinstance(phys.schedule, tuple)
