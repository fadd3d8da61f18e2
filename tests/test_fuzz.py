"""Fuzz: no input crashes the loader, the validator or the CLI.

Arbitrary JSON values (``st.recursive``), arbitrary text and bytes, and
mutations of valid scenes are fed to :func:`markovmix.load_scene`,
:meth:`markovmix.Scene.model_validate` and ``markovmix.cli.main`` (in-process).
The only outcomes allowed are the documented ones: a valid scene, a pydantic
``ValidationError`` or a :class:`~markovmix.errors.MarkovmixError`; from the CLI,
exit status 0 or 2 with a one-line-per-problem message, never a traceback, and
no output file written (an existing one left untouched) on bad input.
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path

import pytest
from cli_run import run_cli as _cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import scenes

from markovmix import (
    MarkovmixError,
    PhysicalScene,
    Scene,
    builtin_scenes,
    load_scene,
    paper_experiment,
)
from markovmix.io.files import parse_json

FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# -- strategies -------------------------------------------------------------------

scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0, 1, -1, 0.5, 1e-300, 5e-324, 1 - 1e-17, 1.0000001, 2, 1e308])
    | st.text(max_size=12)
)
json_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=6)
        | st.dictionaries(
            st.text(max_size=10) | st.sampled_from(sorted(Scene.model_fields)), children, max_size=6
        )
    ),
    max_leaves=40,
)

BASES = [json.loads(load_scene(n).to_json()) for n in builtin_scenes()]


def _paths(obj, prefix=()):
    """Every path to a node of a JSON value (dict keys and list indices)."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


@st.composite
def mutated_scenes(draw):
    """A valid scene (built-in or generated) with one to three mutations."""
    if draw(st.booleans()):
        data = copy.deepcopy(draw(st.sampled_from(BASES)))
    else:
        data = json.loads(draw(scenes(max_n=4, max_m=8)).to_json())
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(data))[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        key = path[-1]
        op = draw(st.sampled_from(["replace", "delete", "duplicate", "add_key", "scale", "nudge"]))
        if op == "replace":
            parent[key] = draw(json_values)
        elif op == "delete":
            del parent[key]
        elif op == "duplicate" and isinstance(parent, list):
            parent.insert(key, copy.deepcopy(parent[key]))
        elif op == "add_key" and isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = draw(scalars)
        elif (
            op in ("scale", "nudge")
            and isinstance(parent[key], (int, float))
            and not isinstance(parent[key], bool)
        ):
            x = parent[key]
            parent[key] = (
                x * draw(st.sampled_from([-1, 0, 2, 1e300, 1e-300]))
                if op == "scale"
                else x + draw(st.sampled_from([1e-17, 1e-10, 1e-8, -1e-8, 0.5]))
            )
    return data


# -- helpers ------------------------------------------------------------------------


def _python_api_outcome(data) -> str:
    try:
        load_scene(data) if isinstance(data, dict) else Scene.model_validate(data)
    except ValidationError as exc:
        assert exc.error_count() >= 1
        return "invalid"
    except MarkovmixError as exc:
        assert str(exc)
        return "error"
    return "valid"


def _assert_cli_bad_input(rc, err):
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.startswith("markovmix: error:") or "error:" in err
    assert err.strip(), "an error needs a message"


SENTINEL = '{"untouched": true}'

#: Lines an error may take: the problems of a scene (at most 20) and their header.
MAX_LINES = 22


def _run_cli_on_file(tmp: Path, payload: bytes) -> None:
    scene = tmp / "scene.json"
    scene.write_bytes(payload)
    out = tmp / "result.json"
    out.write_text(SENTINEL)
    rc, _, err = _cli(["validate", scene])
    assert rc in (0, 2) and "Traceback" not in err
    if rc == 2:
        _assert_cli_bad_input(rc, err)
    rc_run, _, err_run = _cli(["run", scene, "--steps", "3", "--output", out])
    if rc_run == 2:
        _assert_cli_bad_input(rc_run, err_run)
        assert out.read_text() == SENTINEL, "bad input must leave an existing output untouched"
    else:
        assert rc_run == 0 and rc == 0, err_run
        assert json.loads(out.read_text())["steps"] == 3
    assert sorted(p.name for p in tmp.iterdir()) == ["result.json", "scene.json"], (
        "no temporary or partial files left behind"
    )


# -- the Python API -------------------------------------------------------------


@FUZZ
@given(json_values)
def test_arbitrary_json_only_documented_errors(data):
    _python_api_outcome(data)


@FUZZ
@given(mutated_scenes())
def test_mutated_scenes_only_documented_errors(data):
    outcome = _python_api_outcome(data)
    if outcome == "valid":  # a mutation may keep the scene valid: then it must load the same way
        s = load_scene(data)
        assert load_scene(json.loads(s.to_json())) == s


@FUZZ
@given(st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
def test_parse_json_of_arbitrary_text(text):
    try:
        parse_json(text, "text")
    except MarkovmixError as exc:
        assert str(exc).startswith("text: not valid JSON")


# -- the CLI, in-process ----------------------------------------------------------


@settings(FUZZ, max_examples=120)
@given(mutated_scenes())
def test_cli_on_mutated_scenes(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("fuzz")
    try:
        payload = json.dumps(data, allow_nan=True).encode()
    except (ValueError, OverflowError):
        payload = repr(data).encode()
    _run_cli_on_file(tmp, payload)


@settings(FUZZ, max_examples=100)
@given(
    json_values.map(lambda v: json.dumps(v).encode())
    | st.binary(max_size=300)
    | st.text(max_size=300).map(str.encode)
)
def test_cli_on_arbitrary_bytes(tmp_path_factory, payload):
    tmp = tmp_path_factory.mktemp("fuzz")
    _run_cli_on_file(tmp, payload)


def test_valid_mutation_still_runs(tmp_path):
    """Control for the fuzz helpers: a valid scene gives 0 and writes the result."""
    _run_cli_on_file(tmp_path, json.dumps(BASES[0]).encode())


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_python_floats_are_validation_errors(value):
    data = copy.deepcopy(BASES[0])
    data["initial_state"][0][0] = value
    data["segregation_rates"][0][1] = value
    with pytest.raises(ValidationError) as exc:
        load_scene(data)
    locs = {e["loc"][0] for e in exc.value.errors()}
    assert {"initial_state", "segregation_rates"} <= locs
    assert str(exc.value).count("give a finite") == 2


def test_cli_run_too_large_for_memory_is_exit_2(tmp_path):
    """10^15 transitions: the sigma history alone exceeds any address space."""
    out = tmp_path / "r.json"
    rc, stdout, err = _cli(["run", "paper-ternary", "--steps", 10**15, "--output", out])
    assert rc == 2 and "not enough memory" in err and "Traceback" not in err
    assert not out.exists()


# -- every field of every scene model, and every option of every command ---------------
#
# Each field and each option has its own hostile values here, beside values every slot
# gets; a new field or option with no entry fails the coverage tests below, as a new
# command does in test_faults.


def _mixer() -> dict:
    """A chain scene on a grid of 3 columns with a fluctuating feed and a profile."""
    data = json.loads(load_scene("binary").to_json())
    m = len(data["initial_state"][0])
    data.update(
        columns=3,
        length=3.0,
        lateral_dispersion=0.1,
        flow={
            "throughput": 0.3,
            "feed": {"fine": 0.4, "coarse": 0.6},
            "feed_sd": {"fine": 0.01},
            "seed": 1,
            "profile": [1.0] * m,
        },
    )
    return data


def _physical_grid() -> dict:
    """The paper's physical scene on 2 columns, with a flow."""
    data = json.loads(paper_experiment().to_json())
    data.update(columns=2, length=10.0, flow={"velocity": 0.5, "feed": {"fine": 1.0}})
    return data


def _scheduled() -> dict:
    """The mixer run in three stages: one that changes its fields, an inversion, a plain one."""
    data = _mixer()
    del data["steps"]  # the schedule's total
    data["schedule"] = [
        {
            "steps": 10,
            "dispersion": 0.1,
            "segregation_rates": [[0.0, 0.1], [0.0, 0.0]],
            "lateral_dispersion": 0.2,
            "flow": {"throughput": 0.2, "feed": {"fine": 0.5, "coarse": 0.5}},
        },
        {"invert": True},
        {"steps": 5},
    ]
    return data


def _physical_scheduled() -> dict:
    """The physical grid in three stages, as :func:`_scheduled`."""
    data = _physical_grid()
    del data["duration"]
    data["schedule"] = [
        {
            "duration": 1.0,
            "dispersion_coefficient": 1.0,
            "segregation_velocities": [[0.0, 1.0, 1.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]],
            "axial_dispersion_coefficient": 0.1,
            "flow": {"velocity": 0.3, "feed": {"fine": 1.0}},
        },
        {"invert": True},
        {"duration": 0.5},
    ]
    return data


# where each model sits in a base scene: (base, path to one instance of it)
MODEL_PLACES = {
    "RunStage": (_scheduled, ("schedule", 0)),
    "StageFlow": (_scheduled, ("schedule", 0, "flow")),
    "InvertStage": (_scheduled, ("schedule", 1)),
    "PhysicalRunStage": (_physical_scheduled, ("schedule", 0)),
    "PhysicalStageFlow": (_physical_scheduled, ("schedule", 0, "flow")),
    "PhysicalInvertStage": (_physical_scheduled, ("schedule", 1)),
    "Scene": (_mixer, ()),
    "Flow": (_mixer, ("flow",)),
    "Component": (_mixer, ("components", 0)),
    "PhysicalScene": (_physical_grid, ()),
    "PhysicalFlow": (_physical_grid, ("flow",)),
    "Layer": (_physical_grid, ("initial_layers", 0)),
}

# values any field gets: wrong types, edges of the numbers, empty containers
ANY_FIELD = [None, True, "x", "", -1, 0, 0.5, 1e308, 10**30, [], {}, [[1]], {"a": 1}]
ROW7 = [0.0] * 7

FIELD_VALUES: dict[str, list] = {
    "Scene.name": ["a" * 201, "\x00"],
    "Scene.description": [["x"]],
    "Scene.references": [[1], "x", [None]],
    "Scene.components": [[{"name": "fine"}], [{"name": "a;b"}, {"name": "c"}], [{}, {}]],
    "Scene.rule": ["gravity", "auto", "Proportional"],
    "Scene.segregation_rates": [
        [[0, 0.3], [0.1, 0]],
        [[0, 2], [0, 0]],
        [[0, 0.3]],
        [[0, "x"], [0, 0]],
    ],
    "Scene.dispersion": [0.51, -1e-9, 5e-324],
    "Scene.initial_state": [
        [ROW7, ROW7],
        [[1.0] * 7],
        [[[1.0, 1.0, 1.0]] * 7, [[0.0, 0.0, 0.0]] * 7],  # N x m x w
        [[[1.0, 1.0]] * 7, [[0.0, 0.0]] * 7],  # w = 2 on a grid of 3 columns
        [[1.0] * 7, [0.0] * 6],
    ],
    "Scene.steps": [10**8 + 1, 1.5, -3],
    "Scene.transition_duration": [-1.0, 1e308, 5e-324],
    "Scene.time_unit": ["x" * 500],
    "Scene.bed_height": [-1.0, 1e308],
    "Scene.length_unit": ["\n"],
    "Scene.columns": [10**9, 2, 1.5],
    "Scene.length": [-1.0, 5e-324, 1e308],
    "Scene.lateral_dispersion": [0.6, -0.1, 1e308],
    "Scene.flow": [{"throughput": 0.3}, {"feed": {"fine": 1.0}}, {"throughput": -1, "feed": {}}],
    "Flow.feed": [{"fine": 2.0}, {"nope": 1.0}, {"fine": 0.5}, {"fine": -0.5, "coarse": 1.5}],
    "Flow.feed_sd": [{"fine": -1.0}, {"coarse": 0.1}, {"nope": 0.1}, {"fine": 1e308}],
    "Flow.seed": [-1, 2**70, 1.5],
    "Flow.profile": [[0.0] * 7, [1.0] * 8, [-1.0] + [1.0] * 6, [1e308] * 7],
    "Flow.feed_file": ["/dev/zero", "missing.csv", "/", "x" * 5000],
    "Flow.throughput": [5e-324, 1e308, -0.1, 10.0],
    "Component.name": ["a=b", "x[1]", "2", " a", "a" * 201],
    "Component.description": [["x"]],
    "PhysicalScene.name": ["a" * 201],
    "PhysicalScene.description": [["x"]],
    "PhysicalScene.references": [[1]],
    "PhysicalScene.components": [[{"name": "fine"}], [{"name": "fine"}] * 3],
    "PhysicalScene.rule": ["gravity"],
    "PhysicalScene.height": [-1.0, 1e308, 5e-324],
    "PhysicalScene.cells": [10**7 + 1, 1.5, 10**6],
    "PhysicalScene.dispersion_coefficient": [-1.0, 1e308],
    "PhysicalScene.segregation_velocities": [
        [[0, 1], [0, 0]],
        [[0, 1e308, 0], [0, 0, 0], [0, 0, 0]],
    ],
    "PhysicalScene.dt": [-1.0, 1e308, 5e-324, "auto", "fast"],
    "PhysicalScene.safety": [-1.0, 2.0, 0.0],
    "PhysicalScene.initial_layers": [[], [["fine", 7.0]], [["nope", 7.0]], [[["fine", 7.0]]] * 3],
    "PhysicalScene.initial_state": [[[1.0] * 7, [0.0] * 7, [0.0] * 7], [[1.0] * 6] * 3],
    "PhysicalScene.duration": [-1.0, 1e308, 5e-324],
    "PhysicalScene.time_unit": ["x" * 500],
    "PhysicalScene.length_unit": ["\n"],
    "PhysicalScene.length": [-1.0, 1e308],
    "PhysicalScene.columns": [10**9, 3],
    "PhysicalScene.axial_dispersion_coefficient": [-1.0, 1e308],
    "PhysicalScene.flow": [{"velocity": 0.5}, {"throughput": 0.3, "feed": {"fine": 1.0}}],
    "PhysicalScene.numerical_dispersion": ["ignore", "Report"],
    "PhysicalFlow.feed": [{"fine": 2.0}, {"nope": 1.0}],
    "PhysicalFlow.feed_sd": [{"coarse": 0.1}, {"fine": -1.0}],
    "PhysicalFlow.seed": [-1, 2**70],
    "PhysicalFlow.profile": [[0.0] * 7, [1.0] * 3],
    "PhysicalFlow.feed_file": ["/dev/zero", "missing.csv"],
    "PhysicalFlow.velocity": [5e-324, 1e308, -0.5],
    "Scene.schedule": [[], [{"steps": 5}, {"invert": False}], [{"steps": 10**8}, {"steps": 1}]],
    "PhysicalScene.schedule": [[], [{"duration": 1e308}], [{"steps": 5}]],
    "RunStage.steps": [10**8 + 1, -1, 1.5, 0],
    "RunStage.dispersion": [0.6, -0.1, 5e-324],
    "RunStage.segregation_rates": [[[0, 2.0], [0, 0]], [[0, 0.1], [0.1, 0]], [[0, 0.1, 0]]],
    "RunStage.lateral_dispersion": [0.6, -0.1],
    "RunStage.flow": [{"throughput": 2.0}, {"velocity": 0.1}, {"feed": {"nope": 1.0}}],
    "StageFlow.throughput": [5e-324, 1e308, -0.1, 10.0],
    "StageFlow.feed": [{"fine": 2.0}, {"nope": 1.0}, {"fine": 0.3}],
    "InvertStage.invert": [False, "yes", 1],
    "PhysicalRunStage.duration": [-1.0, 1e308, 5e-324],
    "PhysicalRunStage.dispersion_coefficient": [-1.0, 1e308],
    "PhysicalRunStage.segregation_velocities": [[[0, 1e308, 0], [0, 0, 0], [0, 0, 0]], [[0, 1]]],
    "PhysicalRunStage.axial_dispersion_coefficient": [-1.0, 1e308],
    "PhysicalRunStage.flow": [{"velocity": -1.0}, {"throughput": 0.1}],
    "PhysicalStageFlow.velocity": [5e-324, 1e308, -0.5],
    "PhysicalStageFlow.feed": [{"fine": 2.0}, {"nope": 1.0}],
    "PhysicalInvertStage.invert": [False, "yes"],
    "Layer.component": ["nope", "", 3],
    "Layer.thickness": [-1.0, 0.0, 1e308, 5e-324],
}


def _models_of(annotation, seen: dict) -> None:
    """Every pydantic model reachable from ``annotation`` (through unions, lists, dicts,
    Annotated), by class name."""
    import typing

    from pydantic import BaseModel

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        if annotation.__name__ not in seen:
            seen[annotation.__name__] = annotation
            for f in annotation.model_fields.values():
                _models_of(f.annotation, seen)
        return
    for arg in typing.get_args(annotation):
        _models_of(arg, seen)


def _scene_models() -> dict:
    seen: dict = {}
    _models_of(Scene, seen)
    _models_of(PhysicalScene, seen)
    return seen


def test_every_field_of_every_scene_model_has_fuzz_values():
    models = _scene_models()
    assert sorted(MODEL_PLACES) == sorted(models), "a model without a place in MODEL_PLACES"
    fields = {f"{name}.{f}" for name, model in models.items() for f in model.model_fields}
    assert sorted(fields - set(FIELD_VALUES)) == [], "fields without fuzz values"
    assert sorted(set(FIELD_VALUES) - fields) == [], "fuzz values of fields that are gone"


def _with(field: str, value) -> dict:
    model, name = field.split(".")
    base, path = MODEL_PLACES[model]
    data = base()
    _get(data, path)[name] = copy.deepcopy(value)
    return data


@pytest.mark.parametrize("field", sorted(FIELD_VALUES))
def test_hostile_values_in_every_field_give_exit_2_naming_it_or_a_run(tmp_path, field):
    name = field.split(".")[1]
    for value in ANY_FIELD + FIELD_VALUES[field]:
        scene = tmp_path / "scene.json"
        scene.write_text(json.dumps(_with(field, value)))
        out = tmp_path / "r.json"
        out.write_text(SENTINEL)
        rc, _, err = _cli(["validate", scene])
        assert rc in (0, 2) and "Traceback" not in err, (value, err)
        if rc == 2:
            _assert_cli_bad_input(rc, err)
            said = err.lower().replace(" ", "_")
            assert name.lower() in said or "component_name" in said, (field, value, err)
            continue
        steps = [] if "schedule" in _with(field, value) else ["--steps", "3"]
        rc, _, err = _cli(["run", scene, *steps, "--output", out, "-q"])
        assert rc in (0, 2) and "Traceback" not in err, (value, err)
        if rc == 2:
            assert out.read_text() == SENTINEL


# a quick valid invocation of each command, to which one hostile option is added
def _base_argv(cmd: str, tmp: Path) -> list:
    scene, mixer = tmp / "scene.json", tmp / "mixer.json"
    scene.write_text(load_scene("binary").to_json())
    mixer.write_text(json.dumps(_mixer()))
    return {
        "run": ["run", scene, "--steps", "5", "-q"],
        "plot": ["plot", scene, "--steps", "5", "-q", "-o", tmp / "figs", "--format", "svg"],
        "validate": ["validate", scene],
        "schema": ["schema"],
        "compile": ["compile", "--check", "--serial-only"],
        "rtd": ["rtd", mixer, "--steps", "20", "-q"],
        "steady": ["steady", scene],
        "converge": ["converge", "--levels", "7,14,28", "--times", "1", "--backend", "numpy"],
        "fit": ["fit", scene, tmp / "data.csv", "--free", "dispersion"],
        "sweep": ["sweep", scene, "--vary", "dispersion=0.1,0.2", "-q", "--backend", "numpy"],
        "design": ["design", scene, "--repeats", "1", "-q", "--backend", "numpy"],
    }[cmd]


def _data_csv(tmp: Path) -> None:
    scene = load_scene("binary")
    from markovmix import simulate

    r = simulate(scene, steps=20, store_states=True)
    rows = ["step,component,cell,fraction"] + [
        f"{k},{name},{j + 1},{float(r.states[k, a, j])!r}"
        for k in (5, 20)
        for a, name in enumerate(r.components)
        for j in range(scene.cells)
    ]
    (tmp / "data.csv").write_text("\n".join(rows) + "\n")


# values any option gets: empty, signs, non-finite, huge, text, separators
ANY_OPTION = ["", "-1", "0", "nan", "inf", "1e308", "9" * 400, "x", "a,b;c", "=", "[", "1.5"]

# each option of each command and its own hostile values (a flag: [] or values to put after
# it, as a stray argument)
OPTION_VALUES: dict[tuple[str, str], list[str]] = {
    ("compile", "--serial-only"): [],
    ("compile", "--check"): [],
    ("converge", "scene"): ["binary", "nope", "/dev/zero"],
    ("converge", "--levels"): ["7,14", "7,15,30", "1,2,4", "7," * 50],
    ("converge", "--times"): ["-1", "1,1", "1e308"],
    ("converge", "--coarse"): ["3", "14", "-7"],
    ("converge", "--output"): ["/", "x.txt"],
    ("converge", "--model"): ["both"],
    ("converge", "--integrator"): ["RK45", "bdf"],
    ("converge", "--scheme"): ["weno"],
    ("converge", "--rtol"): ["1e-300", "2"],
    ("converge", "--atol"): ["-1e-9", "1e-320"],
    ("converge", "--backend"): ["numpy"],
    ("design", "scene"): ["nope", "/"],
    ("design", "--vary"): ["dispersion=0.1:0.3:2", "cells=3", "steps=1e9", "nope=1"],
    ("design", "--measure"): ["lacey", "rsd"],
    ("design", "--spec"): ["fine=0.1", "nope=1", "fine=-1", "fine=0.1,fine=0.2"],
    ("design", "--particles"): ["0", "1e308", "10"],
    ("design", "--substeps"): ["auto", "0", "2.5"],
    ("design", "--workers"): ["0", "-2", "1.5"],
    ("design", "--scheduler"): ["bogus", "tcp://host:port"],
    ("design", "--chunk"): ["0", "10**9"],
    ("design", "-q"): [],
    ("design", "--backend"): ["numba", "gpu"],
    ("design", "--orders"): ["fine,coarse;coarse,fine", "fine", "fine,fine", ";", "heuristic"],
    ("design", "--repeats"): ["0", "1001", "1..0", "2.5", "10**18"],
    ("design", "--objective"): ["time", "spec"],
    ("design", "--time"): ["-1", "1e308", "nan"],
    ("design", "-o"): ["/", "x.txt", "d.json"],
    ("design", "--inversions"): ["0", "1", "2", "-1", "10**9"],
    ("design", "--style"): ["paper", "journal"],
    ("design", "--dpi"): ["9", "2401", "300"],
    ("design", "--scene-output"): ["/", "x.txt"],
    ("design", "--figure"): ["/", "x.txt"],
    ("design", "--top"): ["0", "-1", "10**9"],
    ("fit", "inputs"): ["binary", "/dev/zero"],
    ("fit", "--free"): ["nope", "segregation_rates[fine][coarse]", "dispersion,dispersion"],
    ("fit", "--bound"): ["dispersion=0,0.3", "dispersion=0.3,0", "dispersion=nan,1", "x=0,1"],
    ("fit", "--cells"): ["0", "7", "10**9"],
    ("fit", "--optimum-samples"): ["-1", "0", "2", "10**9"],
    ("fit", "--model"): ["physical", "continuous"],
    ("fit", "--scheme"): ["muscl", "weno", ""],
    ("fit", "--output"): ["/", "x.txt"],
    ("fit", "--scene-output"): ["/", "x.txt"],
    ("fit", "--plot"): ["/", "x.txt"],
    ("fit", "--backend"): ["numba"],
    ("plot", "scene"): ["nope", "/"],
    ("plot", "--steps"): ["auto", "10**18"],
    ("plot", "--substeps"): ["auto", "0"],
    ("plot", "-q"): [],
    ("plot", "-o"): ["/dev/null", ""],
    ("plot", "--xmax"): ["1e308", "-1", "5e-324"],
    ("plot", "--format"): ["jpg"],
    ("plot", "--times"): ["1,2", "-1", "1e308"],
    ("plot", "--measure"): ["lacey", "intensity"],
    ("plot", "--tolerance"): ["-1", "2", "1e-320"],
    ("plot", "--spec"): ["fine=0.1", "nope=1"],
    ("plot", "--weights"): ["fine=1,coarse=1", "fine=-1", "nope=1"],
    ("plot", "--particles"): ["0", "10"],
    ("plot", "--backend"): ["numba"],
    ("plot", "--model"): ["continuous"],
    ("plot", "--integrator"): ["LSODA", "euler"],
    ("plot", "--scheme"): ["muscl"],
    ("plot", "--rtol"): ["1e-300", "2"],
    ("plot", "--atol"): ["-1", "1e-320"],
    ("plot", "--sample-volume"): ["-1", "1e308", "0"],
    ("plot", "--sample-mass"): ["-1", "1e308"],
    ("plot", "--particle-diameter"): ["fine=1,coarse=2", "fine=-1", "nope=1"],
    ("plot", "--particle-density"): ["fine=1,coarse=2", "fine=0"],
    ("plot", "--style"): ["paper", "journal"],
    ("plot", "--dpi"): ["9", "2401", "300"],
    ("rtd", "scene"): ["binary", "nope"],
    ("rtd", "--steps"): ["0", "10**9", "auto"],
    ("rtd", "--pulse"): ["0", "10**9"],
    ("rtd", "--feed-sd"): ["fine=0.01", "coarse=0.1", "fine=-1", "nope=0.1", "fine=1e308"],
    ("rtd", "--vrr-steps"): ["1", "10**9"],
    ("rtd", "--output"): ["/", "x.txt"],
    ("rtd", "--figure"): ["/", "x.txt"],
    ("rtd", "--substeps"): ["auto", "0"],
    ("rtd", "-q"): [],
    ("rtd", "--backend"): ["numba"],
    ("rtd", "--style"): ["paper", "journal"],
    ("rtd", "--dpi"): ["9", "2401"],
    ("run", "scene"): ["nope", "/", "paper-ternary"],
    ("run", "--steps"): ["auto", "10**18", "2**63"],
    ("run", "--substeps"): ["auto", "0", "10**9"],
    ("run", "-q"): [],
    ("run", "--output"): ["/", "x.txt", "r.npz"],
    ("run", "--states"): [],
    ("run", "--measure"): ["lacey", "intensity"],
    ("run", "--tolerance"): ["-1", "2"],
    ("run", "--spec"): ["fine=0.1", "nope=1", "fine"],
    ("run", "--weights"): ["fine=1", "fine=0,coarse=0"],
    ("run", "--particles"): ["0", "10"],
    ("run", "--backend"): ["numba"],
    ("run", "--model"): ["continuous"],
    ("run", "--integrator"): ["LSODA", "euler"],
    ("run", "--scheme"): ["muscl"],
    ("run", "--rtol"): ["1e-300", "2", "0"],
    ("run", "--atol"): ["-1", "1e-320"],
    ("run", "--sample-volume"): ["-1", "1e308", "0", "1"],
    ("run", "--sample-mass"): ["-1", "1e308", "1"],
    ("run", "--particle-diameter"): ["fine=1,coarse=2", "fine=-1", "nope=1", "fine=1e308"],
    ("run", "--particle-density"): ["fine=1,coarse=2", "fine=0", "fine=1e-320"],
    ("schema", "--physical"): [],
    ("steady", "scene"): ["nope", "paper-ternary"],
    ("steady", "--output"): ["/", "x.txt"],
    ("steady", "--model"): ["continuous"],
    ("steady", "--scheme"): ["muscl"],
    ("steady", "--substeps"): ["auto", "0", "3"],
    ("steady", "--backend"): ["numba"],
    ("sweep", "scene"): ["nope", "/"],
    ("sweep", "--vary"): ["dispersion=0.1:0.3:0", "steps=1:10:3", "segregation_rates[1][0]=0.1"],
    ("sweep", "--measure"): ["lacey", "rsd"],
    ("sweep", "--spec"): ["fine=0.1", "nope=1"],
    ("sweep", "--particles"): ["0", "10"],
    ("sweep", "--substeps"): ["auto", "0"],
    ("sweep", "--workers"): ["0", "-1"],
    ("sweep", "--scheduler"): ["bogus", "tcp://[::1"],
    ("sweep", "--chunk"): ["0", "10**9"],
    ("sweep", "-q"): [],
    ("sweep", "--backend"): ["numba"],
    ("sweep", "--samples"): ["0", "10**8", "3"],
    ("sweep", "--seed"): ["-5", "1.5", "x"],
    ("sweep", "-o"): ["/", "x.txt", "t.json"],
    ("validate", "scene"): ["nope", "/", "/dev/zero", "binary"],
}


def _options() -> set[tuple[str, str]]:
    """(command, option) for every option and positional of every command, but --help
    and --debug (which every command has, and which only adds a traceback to exit 1)."""
    import argparse

    from markovmix.cli import app as cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = set()
    for cmd, sp in sub.choices.items():
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction) or "--debug" in a.option_strings:
                continue
            out.add((cmd, a.option_strings[-1] if a.option_strings else a.dest))
    return out


def test_every_option_of_every_command_has_fuzz_values():
    options = _options()
    assert sorted(options - set(OPTION_VALUES)) == [], "options without fuzz values"
    assert sorted(set(OPTION_VALUES) - options) == [], "fuzz values of options that are gone"


# per command, so that each test stays short: a convergence study takes ~0.5 s, and plot
# draws its figures (~2 s), so it gets fewer examples
FIGURES = ["plot"]
COMMANDS = sorted({cmd for cmd, _ in OPTION_VALUES} - set(FIGURES))


@pytest.mark.parametrize("cmd", COMMANDS)
@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_hostile_values_in_every_option_give_exit_0_or_2(tmp_path_factory, cmd, data):
    _hostile_option(tmp_path_factory, cmd, data)


@pytest.mark.parametrize("cmd", FIGURES)
@settings(FUZZ, max_examples=3)
@given(data=st.data())
def test_hostile_values_in_every_option_of_a_figure_command(tmp_path_factory, cmd, data):
    _hostile_option(tmp_path_factory, cmd, data)


def _hostile_option(tmp_path_factory, cmd: str, data) -> None:
    """One option of ``cmd`` with one of its hostile values, added to a valid call."""
    opt = data.draw(st.sampled_from(sorted(o for c, o in OPTION_VALUES if c == cmd)))
    pick = data.draw(st.integers(0, 10**6))
    option = (cmd, opt)
    tmp = tmp_path_factory.mktemp("opt")
    _data_csv(tmp)
    argv = _base_argv(cmd, tmp)
    pool = OPTION_VALUES[option] + (
        [] if not OPTION_VALUES[option] and opt.startswith("-") else ANY_OPTION
    )
    value = [pool[pick % len(pool)]] if pool else []
    value = [
        v.replace("10**9", str(10**9))
        .replace("10**18", str(10**18))
        .replace("10**8", str(10**8))
        .replace("2**63", str(2**63))
        for v in value
    ]
    if opt.startswith("--") and value:  # --opt=VALUE: a value may start with "-"
        argv = [*argv, f"{opt}={value[0]}"]
    elif opt.startswith("-"):
        argv = [*argv, opt, *value]
    else:  # a positional: in place of the valid one
        at = 1 if cmd != "fit" else 1 + pick % 2
        argv = [*argv[:at], *value, *argv[at + 1 :]] if value else argv
    here = os.getcwd()
    os.chdir(tmp)  # relative outputs land in the scratch directory
    try:
        rc, _, err = _cli(argv)
    finally:
        os.chdir(here)
    assert rc in (0, 2), (argv, err)
    assert "Traceback" not in err, (argv, err)
    if rc == 2:
        first = err.splitlines()[0]
        assert first.startswith("markovmix") and ": error:" in first, err
        assert len(err.splitlines()) <= MAX_LINES, err
