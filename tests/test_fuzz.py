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
from pathlib import Path

import pytest
from cli_run import run_cli as _cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import scenes

from markovmix import MarkovmixError, Scene, builtin_scenes, load_scene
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
