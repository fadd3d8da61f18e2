"""The measurement CSV loader: round trips, the accepted variants, and clear errors."""

import numpy as np
import pytest

from markovmix import load_scene
from markovmix.fitting.data import (
    DataError,
    load_measurements,
    make_measurements,
    parse_measurements,
)

HEAD = "step,component,cell,fraction,sd\n"


@pytest.fixture
def scene():
    return load_scene("paper-experiment")  # fine, middle, coarse; 7 cells; dt = 0.1 min


@pytest.fixture
def binary():
    return load_scene("binary")


def parse(text, scene):
    return parse_measurements(text, scene, "data.csv")


def error(text, scene):
    with pytest.raises(DataError) as exc:
        parse(text, scene)
    return str(exc.value)


def test_round_trip_through_a_file(scene, tmp_path, rng):
    n = 30
    m = make_measurements(
        scene,
        rng.integers(0, 50, n),
        rng.integers(0, 3, n),
        rng.integers(1, 8, n),
        rng.random(n),
        rng.random(n) + 0.01,
    )
    path = tmp_path / "d.csv"
    m.write_csv(path)
    back = load_measurements(path, scene)
    for f in ("step", "component", "cell", "fraction", "sd"):
        np.testing.assert_array_equal(getattr(back, f), getattr(m, f))
    assert back.line.tolist() == list(range(2, n + 2))
    # with a time column too (step wins, time must agree)
    m.write_csv(path, transition_duration=scene.transition_duration)
    again = load_measurements(path, scene)
    np.testing.assert_array_equal(again.step, m.step)
    np.testing.assert_array_equal(again.fraction, m.fraction)


def test_the_run_export_layout_is_read(scene):
    text = "step,component,cell,fraction\n0,fine,1,1.0\n0,middle,2,1\n10,coarse,7,0.5\n"
    m = parse(text, scene)
    assert m.step.tolist() == [0, 0, 10]
    assert m.component.tolist() == [0, 1, 2]
    assert m.cell.tolist() == [0, 1, 6]  # 0-based inside
    assert m.sd is None
    assert m.steps.tolist() == [0, 10] and m.max_step == 10


def test_time_column_converts_to_steps(scene):
    # 0.3 / 0.1 is 2.9999999999999996 in floating point: still transition 3
    m = parse("time,component,cell,fraction\n0.3,fine,1,0.2\n0.5,fine,1,0.1\n0,fine,1,1\n", scene)
    assert m.step.tolist() == [3, 5, 0]
    assert m.time_column


def test_time_must_land_on_a_transition(scene):
    msg = error("time,component,cell,fraction\n0.35,fine,1,0.2\n", scene)
    assert "line 2" in msg and "column time" in msg and "'0.35'" in msg
    assert "whole number of transitions" in msg and "t/dt = 3.5" in msg


def test_time_needs_a_transition_duration(binary):
    msg = error("time,component,cell,fraction\n1,fine,1,0.2\n", binary)
    assert "transition_duration" in msg and "step" in msg


def test_time_and_step_must_agree(scene):
    msg = error("step,time,component,cell,fraction\n5,0.6,fine,1,0.2\n", scene)
    assert "line 2" in msg and "transition 6" in msg and "says 5" in msg


def test_extra_columns_repeats_case_spaces_bom_blank_lines(scene):
    text = (
        "\ufeff Step , Component,CELL,Fraction,repeat,note\n"
        "5, fine ,1,0.5,1,first\n\n"
        "5,fine,1,0.52,2,second\n"
        "5.0,coarse,7,0.4,1,\n"
    )
    m = parse(text, scene)
    assert m.step.tolist() == [5, 5, 5]
    assert m.component.tolist() == [0, 0, 2]
    assert m.fraction.tolist() == [0.5, 0.52, 0.4]
    assert m.line.tolist() == [2, 4, 5]


def test_noise_outside_unit_interval_is_accepted_but_percent_is_not(scene):
    m = parse("step,component,cell,fraction\n1,fine,1,-0.03\n1,fine,2,1.04\n", scene)
    assert m.fraction.tolist() == [-0.03, 1.04]
    msg = error("step,component,cell,fraction\n1,fine,1,45\n", scene)
    assert "line 2, column fraction: '45'" in msg and "percentage" in msg


def test_unknown_component(scene):
    msg = error(HEAD + "5,fine,1,0.5,0.1\n5,sand,2,0.5,0.1\n", scene)
    assert "line 3, column component: 'sand'" in msg
    assert "fine, middle, coarse" in msg


@pytest.mark.parametrize("cell", ["0", "8", "-1", "x", "1.5", ""])
def test_cell_out_of_range(scene, cell):
    msg = error(HEAD + f"5,fine,{cell},0.5,0.1\n", scene)
    assert f"line 2, column cell: {cell!r}" in msg and "1..7" in msg


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "abc", ""])
def test_fraction_must_be_a_finite_number(scene, value):
    msg = error(HEAD + f"5,fine,1,{value},0.1\n", scene)
    assert f"line 2, column fraction: {value!r}" in msg and "finite number" in msg


@pytest.mark.parametrize("value", ["-0.1", "0", "nan", "inf", ""])
def test_sd_must_be_positive(scene, value):
    msg = error(HEAD + f"5,fine,1,0.5,{value}\n", scene)
    assert f"line 2, column sd: {value!r}" in msg and "> 0" in msg and "remove the sd column" in msg


@pytest.mark.parametrize("value", ["-1", "1.5", "x", "1e9"])
def test_bad_step(scene, value):
    msg = error(HEAD + f"{value},fine,1,0.5,0.1\n", scene)
    assert f"line 2, column step: {value!r}" in msg and "integer" in msg


def test_missing_columns(scene):
    msg = error("step,component,fraction\n5,fine,0.5\n", scene)
    assert "line 1" in msg and "missing column(s) cell" in msg
    msg = error("component,cell,fraction\nfine,1,0.5\n", scene)
    assert "step (or time)" in msg


def test_duplicate_columns(scene):
    assert "more than once" in error("step,step,component,cell,fraction\n", scene)


def test_empty_file_and_header_only(scene, tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("")
    with pytest.raises(DataError, match="the file is empty; give a header line"):
        load_measurements(p, scene)
    p.write_text("\n\n")
    with pytest.raises(DataError, match="the file is empty"):
        load_measurements(p, scene)
    p.write_text("step,component,cell,fraction\n")
    with pytest.raises(DataError, match="no data rows"):
        load_measurements(p, scene)


def test_wrong_number_of_fields(scene):
    msg = error(HEAD + "5,fine,1,0.5\n", scene)
    assert "line 2: 4 fields but the header has 5" in msg


def test_all_problems_reported_at_once(scene):
    msg = error(HEAD + "5,sand,1,0.5,0.1\n5,fine,9,0.5,0.1\n5,fine,1,nan,0.1\n", scene)
    assert "3 problem(s)" in msg
    for line in ("line 2", "line 3", "line 4"):
        assert line in msg


def test_many_problems_are_capped(scene):
    msg = error(HEAD + "5,sand,1,0.5,0.1\n" * 50, scene)
    assert "21+ problem(s)" not in msg and "20+ problem(s)" in msg and "stopped after" in msg


def test_missing_file_directory_and_binary(scene, tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_measurements(tmp_path / "nope.csv", scene)
    with pytest.raises(DataError, match="is a directory"):
        load_measurements(tmp_path, scene)
    p = tmp_path / "b.csv"
    p.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(DataError, match="not UTF-8"):
        load_measurements(p, scene)


def test_make_measurements_uses_the_same_checks(scene):
    with pytest.raises(DataError, match="column cell: '0'"):
        make_measurements(scene, [1], ["fine"], [0], [0.5])
    with pytest.raises(DataError, match="column component: 'sand'"):
        make_measurements(scene, [1], ["sand"], [1], [0.5])
    with pytest.raises(DataError, match="one entry per point"):
        make_measurements(scene, [1, 2], ["fine"], [1], [0.5])
    m = make_measurements(scene, [1, 2], [0, "coarse"], [1, 7], [0.5, 0.25], 0.02)
    assert m.component.tolist() == [0, 2] and m.sd.tolist() == [0.02, 0.02]


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from markovmix.scene.spec import NAME_SEPARATORS, name_problem  # noqa: E402

_names = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters=NAME_SEPARATORS),
    min_size=1,
    max_size=12,
).filter(lambda s: name_problem(s) is None)


@settings(max_examples=40)
@given(
    names=st.lists(_names, min_size=1, max_size=4, unique=True), m=st.integers(1, 6), data=st.data()
)
def test_csv_round_trip_any_names(names, m, data):
    """Whatever names a scene allows (quotes, unicode, spaces inside), write -> read is identity."""
    N = len(names)
    state = [[1.0 if a == 0 else 0.0 for _ in range(m)] for a in range(N)]
    scene = load_scene(
        {
            "components": [{"name": n} for n in names],
            "segregation_rates": [[0.0] * N for _ in range(N)],
            "dispersion": 0.1,
            "initial_state": state,
            "steps": 1000,
            "transition_duration": 0.25,
        }
    )
    n = data.draw(st.integers(1, 15))
    ints = lambda lo, hi: data.draw(st.lists(st.integers(lo, hi), min_size=n, max_size=n))  # noqa: E731
    fr = data.draw(st.lists(st.floats(-0.5, 1.5), min_size=n, max_size=n))
    sd = data.draw(st.one_of(st.none(), st.lists(st.floats(1e-6, 10), min_size=n, max_size=n)))
    meas = make_measurements(scene, ints(0, 1000), ints(0, N - 1), ints(1, m), fr, sd)
    for dt in (None, 0.25):
        back = parse_measurements(meas.to_csv_text(dt), scene, "x.csv")
        for f in ("step", "component", "cell", "fraction"):
            np.testing.assert_array_equal(getattr(back, f), getattr(meas, f))
        assert (back.sd is None) == (sd is None)
        if sd is not None:
            np.testing.assert_array_equal(back.sd, meas.sd)
