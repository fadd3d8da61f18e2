"""Sweeps, design searches and predictions never give a silently wrong table: the scene's
exchange rule is the one that runs, a field varied twice or a component name that would
share a column is refused, whole-number fields drawn at random are whole, and what a user
should know about the runs (optimum at the end, layers thinner than a cell) is a note."""

from __future__ import annotations

import time

import numpy as np
import pytest
from cli_run import run_cli as _cli

import markovmix as mm


def _renamed(scene: mm.Scene, first: str) -> mm.Scene:
    comps = [
        c.model_copy(update={"name": first}) if i == 0 else c
        for i, c in enumerate(scene.components)
    ]
    return scene.replace(components=comps)


# -- the exchange rule --------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_pairwise_scene_runs_the_pairwise_rule_in_sweeps_designs_and_predictions(backend):
    # the pairwise rule's optimum (17 transitions here) differs from the paper's fill (20):
    # every path that runs members must run the scene's own rule
    s = mm.load_scene("paper-experiment").replace(rule="pairwise")
    q = mm.simulate(s, backend=backend).measure()
    k = q.optimum["mixture"]
    assert (
        k
        != mm.simulate(s.replace(rule="proportional"), backend=backend).measure().optimum["mixture"]
    )
    note = "pairwise exchange rule, not the paper's proportional fill (docs/model.md)"
    r = mm.sweep(s, vary={"dispersion": [s.dispersion]}, backend=backend)
    assert (r.rows[0]["optimum_mixture"], r.rows[0]["min_mixture"]) == (k, float(q.mixture[k]))
    assert note in r.notes
    # members built one by one (a field the array path does not take) run it too
    r = mm.sweep(s, vary={"steps": [s.steps]}, backend=backend)
    assert (r.rows[0]["optimum_mixture"], r.rows[0]["min_mixture"]) == (k, float(q.mixture[k]))
    d = mm.design(s, orders=[s.component_names], backend=backend)
    assert (d.best["optimum"], d.best["min_mixture"]) == (k, float(q.mixture[k]))
    assert note in d.notes
    p = mm.predict(
        s, ranges={"dispersion": (s.dispersion, s.dispersion)}, samples=4, backend=backend
    )
    assert p.minimum.median == float(q.mixture[k])


def test_a_physical_pairwise_scene_runs_the_pairwise_rule():
    p = mm.paper_experiment().model_copy(update={"rule": "pairwise"})
    q = mm.simulate(p.to_scene()).measure()
    r = mm.sweep(p, vary={"dispersion_coefficient": [p.dispersion_coefficient]})
    k = q.optimum["mixture"]
    assert (r.rows[0]["optimum_mixture"], r.rows[0]["min_mixture"]) == (k, float(q.mixture[k]))


# -- one field, one column -----------------------------------------------------------------


def test_one_field_under_two_names_is_refused():
    with pytest.raises(
        mm.MarkovmixError, match=r"segregation_rates\[0\]\[2\] and --vary .* one field"
    ):
        mm.sweep(
            "paper-experiment",
            vary={"segregation_rates[fine][coarse]": [0.2, 0.4], "segregation_rates[0][2]": [0.3]},
        )
    rc, out, err = _cli(
        [
            "sweep",
            "paper-experiment",
            "--vary",
            "segregation_rates[fine][coarse]=0.2,0.4",
            "--vary",
            "segregation_rates[0][2]=0.295",
        ]
    )
    assert rc == 2 and "one field" in err and out == ""


def test_design_refuses_a_field_given_twice():
    rc, out, err = _cli(
        ["design", "paper-experiment", "--vary", "dispersion=0.1", "--vary", "dispersion=0.2"]
    )
    assert rc == 2 and "dispersion is given twice" in err
    with pytest.raises(mm.MarkovmixError, match="one field"):
        mm.design(
            "paper-experiment",
            vary={"segregation_rates[0][2]": [0.2], "segregation_rates[fine][coarse]": [0.3]},
        )


@pytest.mark.parametrize(
    "name, columns",
    [
        ("mixture", "'min_mixture', 'optimum_mixture', 'optimum_time_mixture'"),
        ("time_mixture", "'optimum_time_mixture'"),
        ("time_middle", "'optimum_time_middle'"),  # beside the component middle
    ],
)
def test_a_component_name_that_would_share_a_column_is_refused(name, columns):
    s = _renamed(mm.load_scene("paper-experiment"), name)
    for run in (lambda: mm.sweep(s, vary={"dispersion": [0.2]}), lambda: mm.design(s)):
        with pytest.raises(mm.MarkovmixError, match=f"column\\(s\\) \\[{columns}\\] twice"):
            run()


# -- bad arguments from Python ---------------------------------------------------------------


@pytest.mark.parametrize(
    "vary, message",
    [
        (None, "vary is None"),
        ("dispersion", "vary is 'dispersion'"),
        ([("dispersion", [0.1])], r"vary is \[\('dispersion', \[0.1\]\)\]; give \{field: values\}"),
        ({1: [0.1]}, "vary has the key 1; a field is named by text"),
        ({"dispersion": "0.1:0.3:3"}, "is the text '0.1:0.3:3'; give the values"),
        ({"dispersion": [True, 0.2]}, "True and False are not values"),
        ({"dispersion": (True, 0.2)}, "True and False are not values"),
        ({"dispersion": ["a"]}, "non-empty list of finite numbers"),
        ({"dispersion": []}, "non-empty list of finite numbers"),
        ({"dispersion": (0.1, float("inf"))}, "a range of finite numbers"),
        ({}, "vary is empty"),
    ],
)
def test_bad_vary_from_python_is_a_clear_error(vary, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        mm.sweep("paper-experiment", vary=vary)


def test_vary_takes_lists_tuples_ranges_and_arrays_of_values():
    # every form of values gives the same table as the list of those values
    want = mm.sweep("paper-experiment", vary={"steps": [10, 20, 30]}, backend="numpy").rows
    for given in (
        (10, 20, 30),
        range(10, 31, 10),
        np.array([10, 20, 30]),
        np.array([10.0, 20, 30]),
    ):
        r = mm.sweep("paper-experiment", vary={"steps": given}, backend="numpy")
        assert r.rows == want, given


_D = {"dispersion": [0.1]}


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: mm.sweep("paper-experiment", _D, samples=2, seed=-5), "seed is -5; give a whole"),
        (
            lambda: mm.sweep("paper-experiment", _D, samples=2, seed=1.5),
            "seed is 1.5; give a whole",
        ),
        (lambda: mm.sweep("paper-experiment", _D, samples=2.5), "samples is 2.5; give a whole"),
        (lambda: mm.sweep("paper-experiment", _D, samples=0), "samples is 0; give a whole"),
        (
            lambda: mm.sweep("paper-experiment", _D, executor="threads"),
            "executor is 'threads'; give a concurrent.futures.Executor",
        ),
        (lambda: mm.sweep("paper-experiment", _D, chunk=0), "chunk is 0; give a whole number"),
        (lambda: mm.sweep("paper-experiment", _D, chunk=2.0), "chunk is 2.0; give a whole"),
        (lambda: mm.sweep("paper-experiment", _D, backend="gpu"), "backend is 'gpu'; use one of"),
        (lambda: mm.sweep("paper-experiment", _D, progress=3), "progress is 3; give a function"),
        (lambda: mm.sweep("paper-experiment", _D, substeps=0), "substeps is 0; give a positive"),
        (lambda: mm.sweep("paper-experiment", _D, measure="mean"), "measure is 'mean'; use one"),
        (lambda: mm.design("paper-experiment", repeats=2.5), "repeats: 2.5 is not a whole"),
        (lambda: mm.design("paper-experiment", repeats=0), "repeats: 0 is not a whole"),
        (lambda: mm.design("paper-experiment", repeats="3"), "repeats: '3' is not a whole"),
        (lambda: mm.design("paper-experiment", repeats=[]), "repeats is empty"),
        (
            lambda: mm.design("paper-experiment", orders="fine,middle,coarse"),
            "text such as 'a,b;b,a' is for the command line",
        ),
        (lambda: mm.design("paper-experiment", orders=["fine"]), "not an order of the components"),
        (lambda: mm.design("paper-experiment", orders=[]), "orders is empty"),
        (lambda: mm.design("paper-experiment", orders=3), "orders is 3; give 'all'"),
        (lambda: mm.design("paper-experiment", executor=1), "executor is 1; give"),
        (lambda: mm.design("paper-experiment", objective="time", time=True), "needs a time"),
        (
            lambda: mm.predict("paper-experiment", ranges={"dispersion": (0.1, 0.2)}, seed=-1),
            "seed is -1",
        ),
        (
            lambda: mm.predict("paper-experiment", ranges={"dispersion": (0.1, 0.2)}, samples=2.5),
            "samples is 2.5",
        ),
        (
            lambda: mm.predict("paper-experiment", ranges={"dispersion": 0.1}),
            r"ranges\['dispersion'\] is 0.1",
        ),
        (lambda: mm.predict("paper-experiment", ranges=[("dispersion", 0.1)]), "ranges is"),
        (lambda: mm.predict("paper-experiment", mean=[0.2], covariance=[[1.0]]), "mean is"),
        (
            lambda: mm.predict("paper-experiment", ranges={"dispersion": (0.1, 0.2)}, level=True),
            "level is True",
        ),
        (
            lambda: mm.predict("paper-experiment", ranges={"dispersion": (0.1, 0.2)}, chunk=-1),
            "chunk is -1",
        ),
    ],
)
def test_bad_arguments_from_python_are_clear_errors(call, message):
    # refused before any member is built, with the argument, the value and what to give
    with pytest.raises(mm.MarkovmixError, match=message):
        call()


def test_a_seed_without_samples_is_refused():
    with pytest.raises(mm.MarkovmixError, match="samples is not given"):
        mm.sweep("paper-experiment", vary={"dispersion": [0.1]}, seed=3)


# -- design: size and horizon, checked before any run ---------------------------------------


def test_a_design_search_too_large_is_refused_before_it_runs():
    t0 = time.perf_counter()
    with pytest.raises(mm.MarkovmixError, match="120000000 designs .* more than 10000000"):
        mm.design("paper-experiment", repeats=1000, vary={"dispersion": np.linspace(0, 0.5, 20000)})
    assert time.perf_counter() - t0 < 30  # refused, not run: a run would take hours


def test_a_time_after_the_end_of_every_run_is_refused():
    with pytest.raises(mm.MarkovmixError, match=r"time 100 is after the end of the run \(10 min"):
        mm.design("paper-experiment", objective="time", time=100.0)
    rc, _, err = _cli(["design", "paper-experiment", "--objective", "time", "--time", "100"])
    assert rc == 2 and "after the end of the run" in err
    # where the horizon varies, each design ends on its own: rows say which ran too short
    r = mm.design(
        "paper-experiment",
        orders=[["fine", "middle", "coarse"]],
        objective="time",
        time=5.0,
        vary={"steps": [20, 100]},
    )
    by_steps = {d["steps"]: d for d in r.designs}
    assert by_steps[100]["status"] == "ok"
    assert "ends before time 5" in by_steps[20]["status"]


# -- predict ---------------------------------------------------------------------------------


def test_predict_rounds_draws_of_whole_number_fields():
    p = mm.predict("paper-experiment", ranges={"steps": (10, 30)}, samples=40)
    assert p.valid == 40
    steps = [row["steps"] for row in p.table.rows]
    assert all(float(k).is_integer() and 10 <= k <= 30 for k in steps)
    assert len(set(steps)) > 5


# -- notes -------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_members_best_at_their_last_transition_are_counted_in_a_note(backend):
    # the paper's ternary case improves for 20 transitions: a run of 10 ends still improving
    r = mm.sweep("paper-ternary", vary={"steps": [10, 400]}, backend=backend)
    ends = [row["optimum_mixture"] == row["steps"] for row in r.rows]
    assert ends == [True, False]
    assert any(
        n.startswith("1 of 2 members have the mixture's optimum at their last") for n in r.notes
    )
    r = mm.sweep("paper-ternary", vary={"steps": [400]}, backend=backend)
    assert not any("last transition" in n for n in r.notes)


def test_designs_with_layers_thinner_than_a_cell_say_so():
    # the paper's bed at 7 cells: 1 cell of fine, so 2 repeats make half-cell layers
    r = mm.design("paper-experiment", repeats=2)
    assert any("with 2 or more repeats the thinnest layer is 0.5 cells thick" in n for n in r.notes)
    assert not any("thinnest layer" in n for n in mm.design("paper-experiment").notes)
    # at 28 cells the fine layer of 4 repeats is still a whole cell (docs/design.md)
    assert not any(
        "thinnest layer" in n for n in mm.design(mm.paper_experiment(28), repeats=4).notes
    )


# -- counts and columns ----------------------------------------------------------------------


def test_count_says_one_range_of_counts():
    from markovmix.cli.parsing import parse_vary

    # a range of two different ends needs two values; one value is a range of equal ends
    for text in ("dispersion=0.1:0.3:0", "dispersion=0.1:0.3:1"):
        with pytest.raises(mm.MarkovmixError, match="give 2 to 10000000 values from 0.1 to 0.3"):
            parse_vary(text)
    assert parse_vary("dispersion=0.2:0.2:1").values == (0.2,)
    # a whole number written as a float is a whole number
    assert len(parse_vary("dispersion=0.1:0.3:1e3").values) == 1000
    with pytest.raises(mm.MarkovmixError, match="COUNT '2.5' is not a whole number"):
        parse_vary("dispersion=0.1:0.3:2.5")


def test_the_status_column_is_text_and_says_so():
    r = mm.sweep("paper-experiment", vary={"dispersion": [0.1, 0.7]})
    with pytest.raises(mm.MarkovmixError, match="status is a column of text"):
        r.column("status")
    assert r.ok == [True, False]


def test_the_commands_print_the_notes_with_their_summary():
    rc, out, err = _cli(["sweep", "paper-ternary", "--vary", "steps=10,400"])
    assert rc == 0 and out.startswith("steps,status,")  # stdout is the table alone
    assert "  note: 1 of 2 members have the mixture's optimum at their last" in err
    rc, out, _ = _cli(
        ["design", "paper-experiment", "--orders", "fine,middle,coarse", "--repeats", "2..2"]
    )
    assert rc == 0 and out.startswith("scene paper-experiment: 1 design (0 invalid)")
    assert "  note: with 2 or more repeats the thinnest layer is 0.5 cells thick" in out
