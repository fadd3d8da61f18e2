"""Sweeps, design search, executors and uncertainty: each row is what a single run of that
member gives, invalid members never stop a sweep, and the table is the same bit for bit on
every executor."""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import strategies
from cli_run import run_cli as _cli
from hypothesis import given, settings
from hypothesis import strategies as st

import markovmix as mm
from markovmix.cli.parsing import parse_vary
from markovmix.scene.fields import vary_scene
from markovmix.scene.physical import paper_experiment
from markovmix.studies.design import MAX_ALL_ORDERS, heuristic_orders, layered_state
from markovmix.studies.executors import executor_for

NAMES = ["fine", "middle", "coarse"]


# -- the values -------------------------------------------------------------------------


def test_parse_vary_range_and_list():
    v = parse_vary("dispersion=0.1:0.3:3")
    assert v.name == "dispersion" and v.values == pytest.approx((0.1, 0.2, 0.3), abs=1e-15)
    assert v.span == (0.1, 0.3)
    v = parse_vary("segregation_rates[0][2]=0.1,0.5")
    assert v.name == "segregation_rates[0][2]" and v.values == (0.1, 0.5) and v.span is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("dispersion", "not FIELD=START:STOP:COUNT"),
        # START:STOP is now a range for --samples (it was refused: "three parts"); four
        # parts are still no form
        ("dispersion=0.1:0.2:3:4", "START:STOP:COUNT"),
        ("dispersion=0.1:0.2:x", "COUNT"),
        ("dispersion=0.1:0.2:0", "COUNT is 0"),
        ("dispersion=a,b", "'a' is not a number"),
        ("dispersion=nan", "not a finite number"),
    ],
)
def test_parse_vary_refuses_bad_text(text, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        parse_vary(text)


def test_parse_vary_keeps_the_form_it_was_given_in():
    grid, rng, vals = (
        parse_vary("dispersion=0.1:0.3:3"),
        parse_vary("dispersion=0.1:0.3"),
        parse_vary("dispersion=0.1,0.3"),
    )
    assert (grid.form, rng.form, vals.form) == ("grid", "range", "values")
    assert rng.span == (0.1, 0.3) and rng.values == (0.1, 0.3) and vals.span is None


def test_unknown_field_and_index_are_refused_before_any_run():
    with pytest.raises(mm.MarkovmixError, match="may vary: dispersion"):
        mm.sweep("paper-experiment", vary={"colour": [1, 2]})
    with pytest.raises(mm.MarkovmixError, match="out of range"):
        mm.sweep("paper-experiment", vary={"segregation_rates[0][3]": [0.1]})
    with pytest.raises(mm.MarkovmixError, match="physical scene may vary"):
        mm.sweep(paper_experiment(), vary={"dispersion": [0.1]})


# -- rows are single runs ------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize(
    "measure, particles",
    [("sigma", None), ("rsd", None), ("intensity", None), ("lacey", 50.0), ("lacey", None)],
)
def test_each_row_is_the_single_run_of_its_member(measure, particles, backend):
    # on numba the optima of the rows come from one compiled pass over the curves, on
    # numpy from the measures' own functions: both must be what the member's run says
    vary = {"dispersion": [0.1, 0.25], "segregation_rates[fine][coarse]": [0.2, 0.4]}
    spec = {"fine": 0.3, "coarse": 0.3}
    r = mm.sweep(
        "paper-experiment",
        vary=vary,
        measure=measure,
        spec=spec,
        backend=backend,
        particles=particles,
    )
    assert r.columns == [
        "dispersion",
        "segregation_rates[fine][coarse]",
        "status",
        "optimum_mixture",
        *[f"optimum_{n}" for n in NAMES],
        "min_mixture",
        *[f"min_{n}" for n in NAMES],
        "optimum_time_mixture",
        *[f"optimum_time_{n}" for n in NAMES],
        "compromise",
        "compromise_time",
        "spec_windows",
        "spec_windows_time",
    ]
    base = mm.load_scene("paper-experiment")
    assert len(r.rows) == 4
    for row, (d, nu) in zip(r.rows, itertools.product(*vary.values())):
        assert (row["dispersion"], row["segregation_rates[fine][coarse]"]) == (d, nu)
        rates = [list(x) for x in base.segregation_rates]
        rates[0][2] = nu
        q = mm.simulate(
            base.replace(dispersion=d, segregation_rates=rates), backend=backend
        ).measure(measure, spec=spec, particles=particles)
        assert row["status"] == "ok"
        assert row["optimum_mixture"] == q.optimum["mixture"]
        assert row["min_mixture"] == float(q.mixture[q.optimum["mixture"]])
        for a, n in enumerate(NAMES):
            k = q.optimum["components"][n]
            assert row[f"optimum_{n}"] == k
            assert row[f"min_{n}"] == float(q.values[k, a])
            assert row[f"optimum_time_{n}"] == pytest.approx(k * 0.1, rel=1e-15)
        assert row["compromise"] == q.compromise
        assert row["compromise_time"] == pytest.approx(q.compromise * 0.1, rel=1e-15)
        assert row["spec_windows"] == q.spec_windows


def test_invalid_members_are_rows_with_their_message_and_never_stop_the_sweep():
    r = mm.sweep(
        "paper-experiment",
        vary={"dispersion": [0.2, 0.7, 0.1], "segregation_rates[0][2]": [0.295, 0.9]},
    )
    status = {(row["dispersion"], row["segregation_rates[0][2]"]): row["status"] for row in r.rows}
    assert "dispersion" in status[(0.7, 0.295)] and "0.5" in status[(0.7, 0.295)]
    # the validity check of the run: 1 - 2d - nu < 0 for d = 0.1 and nu = 0.9
    assert "stay probability" in status[(0.1, 0.9)]
    assert status[(0.2, 0.295)] == "ok" and status[(0.1, 0.295)] == "ok"
    bad = [row for row in r.rows if row["status"] != "ok"]
    assert bad and all(row.get("optimum_mixture") is None for row in bad)
    alone = mm.sweep("paper-experiment", vary={"dispersion": [0.2]})
    same = next(
        row for row in r.rows if (row["dispersion"], row["segregation_rates[0][2]"]) == (0.2, 0.295)
    )
    assert same["min_mixture"] == alone.rows[0]["min_mixture"]


def test_substeps_auto_rescues_members_outside_the_validity_region():
    r = mm.sweep("paper-experiment", vary={"segregation_rates[0][2]": [0.9]}, substeps="auto")
    assert r.rows[0]["status"] == "ok"


def test_every_member_runs_its_own_steps():
    r = mm.sweep("paper-experiment", vary={"steps": [5, 100, 12]}, chunk=3, backend="numpy")
    base = mm.load_scene("paper-experiment")
    for row in r.rows:
        q = mm.simulate(base, steps=row["steps"], backend="numpy").measure()
        assert isinstance(row["steps"], int)
        assert row["optimum_mixture"] == q.optimum["mixture"]
        assert row["min_mixture"] == float(q.mixture[q.optimum["mixture"]])
    assert r.rows[0]["optimum_mixture"] == 5  # still improving when its own run ends


def test_samples_are_reproducible_and_inside_the_ranges():
    # the command line's ranges (START:STOP:COUNT) draw what Python's (lo, hi) draw
    a = mm.sweep(
        "paper-experiment",
        vary=[parse_vary("dispersion=0.1:0.3:2"), parse_vary("steps=20:40:2")],
        samples=12,
        seed=3,
    )
    b = mm.sweep(
        "paper-experiment", vary={"dispersion": (0.1, 0.3), "steps": (20, 40)}, samples=12, seed=3
    )
    assert a.rows == b.rows and len(a.rows) == 12
    d = a.column("dispersion")
    assert np.all((d >= 0.1) & (d <= 0.3)) and len(set(d)) == 12
    assert all(isinstance(row["steps"], int) and 20 <= row["steps"] <= 40 for row in a.rows)
    c = mm.sweep("paper-experiment", vary={"dispersion": (0.1, 0.3)}, samples=12, seed=4)
    assert c.column("dispersion").tolist() != d.tolist()


def test_physical_fields_vary_in_physical_units():
    p = paper_experiment(dt="auto")
    s = vary_scene(p, {"height": 14.0})  # every layer scaled: the bed keeps its proportions
    assert s.bed_height == 14.0
    assert np.allclose(np.array(s.initial_state).mean(axis=1), [1 / 7, 2 / 7, 4 / 7])
    s = vary_scene(p, {"initial_layers[0]": 2.0})  # a thicker top layer makes a taller bed
    assert s.bed_height == 8.0
    assert np.allclose(np.array(s.initial_state).mean(axis=1), [2 / 8, 2 / 8, 4 / 8])
    r = mm.sweep(
        p,
        vary={
            "cells": [7, 14],
            "dispersion_coefficient": [1.0, 2.0],
            "segregation_velocities[0][1]": [2.1],
        },
    )
    assert all(row["status"] == "ok" for row in r.rows)
    one = mm.simulate(p.replace(cells=14, dispersion_coefficient=1.0).to_scene()).measure()
    row = r.rows[2]
    assert (row["cells"], row["dispersion_coefficient"]) == (14, 1.0)
    assert row["optimum_time_mixture"] == one.optimum["mixture"] * one.transition_duration


def test_a_physical_sweep_gives_every_transition_count_its_time():
    # the transition duration changes with the cells: a compromise in transitions does not
    # compare the rows, its time does
    p = paper_experiment(dt="auto")
    spec = {"fine": 0.1, "coarse": 0.2}
    r = mm.sweep(p, vary={"cells": [7, 14, 28]}, spec=spec)
    assert r.time_unit == p.time_unit and r.to_dict()["time_unit"] == p.time_unit
    durations = set()
    for row in r.rows:
        one = mm.simulate(p.replace(cells=row["cells"]).to_scene())
        q = one.measure(spec=spec)
        dt = one.transition_duration
        durations.add(dt)
        assert row["compromise"] == q.compromise
        assert row["compromise_time"] == q.compromise * dt
        assert row["spec_windows"] == q.spec_windows
        assert row["spec_windows_time"] == [[k0 * dt, k1 * dt] for k0, k1 in q.spec_windows]
        assert q.to_dict()["spec_windows_time"] == row["spec_windows_time"]
        assert q.to_dict()["compromise_time"] == row["compromise_time"]
    assert len(durations) == 3
    with pytest.raises(mm.MarkovmixError, match="lists of windows"):
        r.column("spec_windows")
    np.testing.assert_array_equal(
        r.column("compromise_time"), [row["compromise_time"] for row in r.rows]
    )
    # the summary gives the best row's optimum time with its unit, in four digits
    best = min(r.rows, key=lambda row: row["min_mixture"])
    t = best["optimum_time_mixture"]
    assert f"{t:.4g} {p.time_unit})" in r.summary()
    # a chain scene without a transition duration: no time columns, no unit
    chain = mm.load_scene("binary")
    r = mm.sweep(chain, vary={"dispersion": [0.1, 0.2]}, spec={"fine": 0.3})
    assert r.columns[-2:] == ["compromise", "spec_windows"] and r.time_unit is None


def test_a_design_gives_the_compromise_and_spec_windows_with_their_times():
    p = paper_experiment(dt="auto")
    spec = {"fine": 0.1, "middle": 0.1, "coarse": 0.2}
    r = mm.design(p, orders=[NAMES], repeats=2, objective="spec", spec=spec)
    assert r.time_unit == p.time_unit and r.to_dict()["time_unit"] == p.time_unit
    for i, d in enumerate(r.designs):
        one = mm.simulate(r.scene_of(i))
        q = one.measure(spec=spec)
        dt = one.transition_duration
        assert (d["compromise"], d["spec_windows"]) == (q.compromise, q.spec_windows)
        assert d["compromise_time"] == q.compromise * dt
        assert d["spec_windows_time"] == [[a * dt, b * dt] for a, b in q.spec_windows]
    text = r.summary()
    assert f"compromise at {r.best['compromise_time']:.4g} {p.time_unit}" in text
    assert f"optimum at {r.best['optimum_time']:.4g} {p.time_unit}" in text


def test_to_dataframe_is_the_same_table():
    pd = pytest.importorskip("pandas")
    r = mm.sweep("paper-experiment", vary={"dispersion": [0.2, 0.9]})
    df = r.to_dataframe()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == r.columns
    assert df["status"].tolist()[0] == "ok" and df["status"].tolist()[1] != "ok"
    assert df["min_mixture"].iloc[0] == r.rows[0]["min_mixture"]


# -- executors: the same table, bit for bit ----------------------------------------------

VARY = {"dispersion": np.linspace(0.05, 0.3, 6), "segregation_rates[0][2]": [0.2, 0.295, 0.9]}


def _table(**kw):
    return mm.sweep("paper-experiment", vary=VARY, backend="numba", **kw).to_dict()


def test_results_are_bit_identical_on_every_executor_and_chunking():
    here = _table()
    assert here["backend"] == "numba"
    assert any(row["status"] != "ok" for row in here["rows"])  # a failing chunk reruns
    assert _table(chunk=1) == here
    assert _table(chunk=5) == here
    with ThreadPoolExecutor(3) as ex:
        assert _table(executor=ex, chunk=4) == here
    with executor_for(workers=2) as ex:
        assert _table(executor=ex, chunk=4) == here


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"substeps": "auto"},
        {"substeps": 2},
        {"measure": "rsd", "spec": {"fine": 0.6, "middle": 0.6, "coarse": 0.3}},
        {"measure": "lacey", "particles": 1000.0},
    ],
)
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_members_built_as_arrays_give_the_table_of_members_built_one_by_one(
    monkeypatch, options, backend
):
    # dispersion and segregation rates of a chain scene are built as arrays for all
    # members at once (compile_variants); every member validated and compiled on its own
    # must give the same table, invalid members (refused values, runs that leave the
    # validity region) and their messages included
    from markovmix.studies import members as _members

    options = {**options, "backend": backend}

    vary = {
        "dispersion": [0.2, 0.7, 0.1, -0.1, 0.0, 0.45],
        "segregation_rates[0][2]": [0.295, 0.9, 1.2, 0.0, 0.6],
        "segregation_rates[coarse][fine]": [0.0, 0.1],
    }
    fast = mm.sweep("paper-experiment", vary=vary, chunk=7, **options).to_dict()
    monkeypatch.setattr(_members, "batchable", lambda scene, names: False)
    slow = mm.sweep("paper-experiment", vary=vary, chunk=7, **options).to_dict()
    assert json.dumps(fast) == json.dumps(slow)
    # several kinds of message: refused dispersions, rates above 1, rates below the
    # diagonal, runs that leave the validity region
    assert len({row["status"] for row in fast["rows"]}) > 4


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_designs_built_as_arrays_give_the_designs_built_one_by_one(monkeypatch, backend):
    # each loading of the bed is compiled once with its varied dispersions
    # (compile_variants); building every design on its own must give the same result
    from markovmix.studies import members as _members

    kw = dict(
        repeats=[1, 2],
        vary={"dispersion": [0.1, 0.6, 0.3]},
        objective="spec",
        spec={"fine": 0.3},
        backend=backend,
        chunk=5,
    )
    fast = mm.design("paper-experiment", **kw).to_dict()
    monkeypatch.setattr(_members, "batchable", lambda scene, names: False)
    slow = mm.design("paper-experiment", **kw).to_dict()
    assert json.dumps(fast) == json.dumps(slow)
    assert sum(d["status"] != "ok" for d in fast["designs"]) == 12  # d = 0.6, all refused


def test_threaded_and_serial_batches_give_the_same_bits(monkeypatch):
    # a chunk of 250 paper-size scenes is large enough for the engine's threaded loop over
    # scenes; chunks of 7 run serially: each scene must still get the same numbers
    from markovmix.engine import compiled as _compiled
    from markovmix.engine.march import numba_threads

    calls = []
    real = _compiled.run_parallel
    monkeypatch.setattr(_compiled, "run_parallel", lambda *a: calls.append(1) or real(*a))
    kw = dict(
        vary={"dispersion": (0.05, 0.3), "segregation_rates[0][2]": (0.1, 0.4)},
        samples=250,
        seed=5,
        backend="numba",
    )
    big = mm.sweep("paper-experiment", chunk=250, **kw)
    assert bool(calls) == (numba_threads() > 1)
    assert big.to_dict() == mm.sweep("paper-experiment", chunk=7, **kw).to_dict()


def test_dask_local_cluster_runs_a_sweep_on_loopback():
    distributed = pytest.importorskip("distributed")
    here = _table()
    cluster = distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=None,
    )
    try:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with executor_for(scheduler=cluster.scheduler_address) as ex:
            assert _table(executor=ex, chunk=4) == here
        rc, out, err = _cli(
            [
                "sweep",
                "paper-experiment",
                "--vary",
                "dispersion=0.1,0.2",
                "--scheduler",
                cluster.scheduler_address,
                "--backend",
                "numba",
            ]
        )
        assert rc == 0, err
        assert (
            out
            == mm.sweep(
                "paper-experiment", vary={"dispersion": [0.1, 0.2]}, backend="numba"
            ).to_csv()
        )
    finally:
        cluster.close()


def test_no_scheduler_at_the_address_is_bad_input(monkeypatch):
    pytest.importorskip("distributed")
    with pytest.raises(mm.MarkovmixError, match="--workers and --scheduler"):
        with executor_for(workers=2, scheduler="tcp://127.0.0.1:1"):
            pass
    rc, _, err = _cli(
        [
            "sweep",
            "paper-experiment",
            "--vary",
            "dispersion=0.1",
            "--scheduler",
            "tcp://127.0.0.1:1",
            "--chunk",
            "1",
        ]
    )
    assert rc == 2 and "cannot connect" in err and "Traceback" not in err


def test_progress_counts_members():
    seen = []
    mm.sweep(
        "paper-experiment", vary={"dispersion": [0.1, 0.9, 0.2, 0.3]}, chunk=2, progress=seen.append
    )
    assert seen[0] == 1 and seen[-1] == 4 and seen == sorted(seen)  # the invalid one first
    from markovmix.io.progress import ProgressBar

    stream = io.StringIO()
    with ProgressBar(4, stream=stream, delay=0, enabled=True, unit="members") as bar:
        mm.sweep(
            "paper-experiment", vary={"dispersion": [0.1, 0.9, 0.2, 0.3]}, chunk=2, progress=bar
        )
    assert "4/4 members" in stream.getvalue()


# -- output -----------------------------------------------------------------------------


def test_cli_sweep_writes_csv_and_json_with_the_contract(tmp_path):
    out = tmp_path / "t.csv"
    rc, _, err = _cli(
        [
            "sweep",
            "paper-experiment",
            "--vary",
            "dispersion=0.1:0.2:2",
            "--vary",
            "segregation_rates[0][2]=0.295,0.95",
            "--spec",
            "fine=0.3",
            "-o",
            out,
            "-q",
        ]
    )
    assert rc == 0, err
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:4] == [
        "dispersion",
        "segregation_rates[0][2]",
        "status",
        "optimum_mixture",
    ]
    # the compromise and the spec windows, each with its time (the scene has a transition
    # duration); this was "compromise" last, in transitions only
    assert list(rows[0])[-4:] == [
        "compromise",
        "compromise_time",
        "spec_windows",
        "spec_windows_time",
    ]
    assert len(rows) == 4
    assert json.loads(rows[0]["spec_windows"])[0][0] <= int(rows[0]["compromise"])
    assert rows[0]["status"] == "ok" and rows[1]["status"] != "ok" and rows[1]["min_fine"] == ""
    js = tmp_path / "t.json"
    rc, _, err = _cli(
        [
            "sweep",
            "paper-experiment",
            "--vary",
            "dispersion=0.1:0.2:2",
            "--vary",
            "segregation_rates[0][2]=0.295,0.95",
            "--spec",
            "fine=0.3",
            "-o",
            js,
            "-q",
        ]
    )
    data = json.loads(js.read_text())
    assert list(data["rows"][0]) == data["columns"] == list(rows[0])
    assert data["rows"][0]["min_mixture"] == float(rows[0]["min_mixture"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--vary", "colour=1"], "not a numeric field"),
        (["--vary", "dispersion=0.1", "--spec", "sand=0.1"], "unknown component"),
        (["--vary", "dispersion=0.1", "--seed", "3"], "--seed is used only with --samples"),
        (["--vary", "dispersion=0.1", "--workers", "0"], "below 1"),
        (["--vary", "dispersion=0.1:0.2:99999999999"], "COUNT"),
        # COUNT would be ignored by random points, and a range alone gives a grid no values
        (["--vary", "dispersion=0.1:0.3:5", "--samples", "4"], "give --vary dispersion=0.1:0.3"),
        (["--vary", "dispersion=0.1:0.3"], "a grid needs its number of values"),
        (["--vary", "dispersion=0.1:0.1", "--samples", "4"], "is empty"),
        (["--vary", "dispersion=0.1:0.2:3:4"], "START:STOP:COUNT (a grid of COUNT values)"),
    ],
)
def test_cli_sweep_bad_options_exit_2_and_write_nothing(tmp_path, argv, message):
    rc, _, err = _cli(["sweep", "paper-experiment", *argv, "-o", tmp_path / "t.csv"])
    assert rc == 2 and message in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_cli_samples_are_uniform_in_a_range_and_drawn_from_listed_values(tmp_path):
    out = tmp_path / "s.json"
    argv = ["sweep", "paper-experiment", "--samples", "40", "--seed", "7", "-o", out, "-q"]
    rc, _, err = _cli(
        [*argv, "--vary", "dispersion=0.1:0.3", "--vary", "segregation_rates[0][2]=0.2,0.25"]
    )
    assert rc == 0, err
    rows = json.loads(out.read_text())["rows"]
    d = [r["dispersion"] for r in rows]
    nu = {r["segregation_rates[0][2]"] for r in rows}
    assert len(rows) == 40 and all(0.1 <= x <= 0.3 for x in d) and len(set(d)) == 40
    assert nu == {0.2, 0.25}
    # the same points as the Python API's (lo, hi) range and list of values
    py = mm.sweep(
        "paper-experiment",
        vary={"dispersion": (0.1, 0.3), "segregation_rates[0][2]": [0.2, 0.25]},
        samples=40,
        seed=7,
    )
    assert [r["dispersion"] for r in py.rows] == d


def test_cli_design_takes_the_grid_forms_only(tmp_path):
    rc, _, err = _cli(["design", "paper-experiment", "--vary", "dispersion=0.1:0.3"])
    assert rc == 2 and "a grid needs its number of values" in err


# -- design -----------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    vols=st.lists(st.floats(0.05, 5), min_size=2, max_size=5),
    k=st.integers(1, 4),
    cells=st.integers(1, 30),
    seed=st.integers(0, 1000),
)
def test_layered_state_keeps_every_volume_and_fills_every_cell(vols, k, cells, seed):
    v = np.array(vols) / sum(vols) * cells
    order = np.random.default_rng(seed).permutation(len(v))
    S = layered_state(order, v, k, cells)
    assert S.shape == (len(v), cells)
    assert np.allclose(S.sum(axis=0), 1, atol=1e-12)
    assert np.allclose(S.sum(axis=1), v, rtol=1e-9, atol=1e-9)


def test_layered_state_is_the_paper_layering():
    S = layered_state([0, 1, 2], [1, 2, 4], 1, 7)
    assert S.tolist() == mm.load_scene("paper-experiment").model_dump()["initial_state"]
    S2 = layered_state([0, 1, 2], [1, 2, 4], 2, 14)
    assert S2[:, :7].tolist() == [
        [1, 0, 0, 0, 0, 0, 0],
        [0, 1, 1, 0, 0, 0, 0],
        [0, 0, 0, 1, 1, 1, 1],
    ]


def test_heuristic_orders_beyond_six_components():
    for n in (2, 7, 12):
        orders = heuristic_orders(n)
        assert len(orders) == len(set(orders)) <= 4 + 2 * (n - 1)
        assert all(sorted(o) == list(range(n)) for o in orders)
        assert tuple(range(n)) in orders and tuple(range(n))[::-1] in orders
    assert MAX_ALL_ORDERS == 6


def test_design_ranks_every_order_and_repeat():
    r = mm.design("paper-experiment", repeats=2, vary={"dispersion": [0.1, 0.2]})
    assert len(r.designs) == 6 * 2 * 2
    assert {tuple(d["order"]) for d in r.designs} == set(itertools.permutations(NAMES))
    obj = [d["objective"] for d in r.designs]
    assert obj == sorted(obj)
    best = r.best
    # the best scene is a loadable scene whose own run gives the best design's numbers
    scene = mm.load_scene(json.loads(r.best_scene.to_json()))
    q = mm.simulate(scene, backend=r.backend).measure()
    assert q.optimum["mixture"] == best["optimum"]
    assert float(q.mixture[best["optimum"]]) == best["min_mixture"] == best["objective"]
    assert scene.dispersion == best["dispersion"]
    # the Pareto front: by increasing time, strictly better measure, and nothing dominates it
    fr = [r.designs[i] for i in r.pareto]
    assert [d["optimum_time"] for d in fr] == sorted(d["optimum_time"] for d in fr)
    assert all(a["min_mixture"] > b["min_mixture"] for a, b in zip(fr, fr[1:]))
    for d in r.designs:
        for f in fr:
            assert not (
                d["optimum_time"] <= f["optimum_time"] and d["min_mixture"] < f["min_mixture"]
            )
    assert r.pareto[-1] == 0 or r.designs[r.pareto[-1]]["min_mixture"] == best["min_mixture"]


def test_design_refuses_a_bool_for_repeats():
    # a bool is not a count, alone as in a list
    for bad in (True, [True]):
        with pytest.raises(mm.MarkovmixError, match="repeats: True is not a whole number"):
            mm.design("paper-experiment", repeats=bad)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_design_objectives_time_and_spec(backend):
    # on numba the optima come from the compiled pass and the curves a time or a spec
    # needs from numpy: each design must still be what its own run gives
    r = mm.design(
        "paper-experiment",
        orders=[NAMES, NAMES[::-1]],
        repeats=[1, 3],
        objective="time",
        time=2.0,
        backend=backend,
    )
    assert r.backend == backend
    for d in r.designs:
        s = mm.load_scene("paper-experiment")
        q = mm.simulate(r.scene_of(r.designs.index(d)), backend=r.backend).measure()
        assert d["objective"] == float(q.mixture[20])
        assert s.cells == 7
    spec = {"fine": 0.3, "middle": 0.3, "coarse": 0.3}
    r = mm.design("paper-experiment", repeats=2, objective="spec", spec=spec, backend=backend)
    for i, d in enumerate(r.designs):
        q = mm.simulate(r.scene_of(i), backend=r.backend).measure(spec=spec)
        assert d["compromise"] == q.compromise
        assert d["objective"] == float(np.max(q.spec_ratios[q.compromise]))
    with pytest.raises(mm.MarkovmixError, match="needs a time"):
        mm.design("paper-experiment", objective="time")
    with pytest.raises(mm.MarkovmixError, match="not an order of the components"):
        mm.design("paper-experiment", orders=[["fine", "coarse"]])


def test_design_of_a_physical_scene_keeps_it_physical():
    r = mm.design(paper_experiment(dt="auto"), orders=[NAMES], repeats=2)
    assert hasattr(r.best_scene, "height")
    assert [x.component for x in r.best_scene.initial_layers] == NAMES * r.best["repeats"]
    assert math.isclose(sum(x.thickness for x in r.best_scene.initial_layers), 7.0)


def test_cli_design_writes_all_outputs(tmp_path):
    pytest.importorskip("matplotlib")
    d, b, f = tmp_path / "d.json", tmp_path / "b.json", tmp_path / "f.png"
    rc, out, err = _cli(
        [
            "design",
            "paper-experiment",
            "--repeats",
            "2",
            "--vary",
            "dispersion=0.1,0.2",
            "-o",
            d,
            "--scene-output",
            b,
            "--figure",
            f,
        ]
    )
    assert rc == 0, err
    data = json.loads(d.read_text())
    assert set(data) >= {"designs", "best_scene", "pareto"}
    assert set(data["designs"][0]) >= {"order", "repeats", "objective", "optimum", "dispersion"}
    assert mm.load_scene(json.loads(b.read_text())) == mm.load_scene(data["best_scene"])
    assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Pareto front" in out


# -- uncertainty --------------------------------------------------------------------------


def test_predict_from_ranges_and_from_a_covariance():
    p = mm.predict("paper-experiment", ranges={"dispersion": (0.15, 0.25)}, samples=60, seed=1)
    assert p.valid == 60 and p.unit == "min"
    t = p.table.column("optimum_time_mixture")
    assert p.optimum_time.median == float(np.median(t))
    assert p.optimum_time.low == float(np.quantile(t, 0.025))
    assert p.optimum_time.low <= p.optimum_time.median <= p.optimum_time.high
    # no uncertainty: every draw is the scene itself
    z = mm.predict("paper-experiment", mean={"dispersion": 0.2}, covariance=[[0.0]], samples=5)
    q = mm.simulate("paper-experiment").measure()
    assert z.optimum_time.low == z.optimum_time.high == q.optimum["mixture"] * 0.1
    assert z.minimum.median == pytest.approx(float(q.mixture.min()), rel=1e-13)
    with pytest.raises(mm.MarkovmixError, match="positive semi-definite"):
        mm.predict(
            "paper-experiment",
            mean={"dispersion": 0.2, "segregation_rates[0][1]": 0.2},
            covariance=[[1e-4, 1e-3], [1e-3, 1e-4]],
        )
    with pytest.raises(mm.MarkovmixError, match="exactly one"):
        mm.predict("paper-experiment")


@settings(max_examples=60, deadline=None)
@given(
    curves=st.lists(st.lists(st.floats(0, 1), min_size=3, max_size=3), min_size=1, max_size=30),
    hib=st.booleans(),
    plateau=st.booleans(),
)
def test_global_optima_is_the_global_optimum_of_optimum_details(curves, hib, plateau):
    from markovmix.measures.observables import optimum_details
    from markovmix.studies.optima import global_optima

    c = np.array(curves)
    if plateau:  # ulp-level wiggles on a settled tail must not move the optimum
        c = np.vstack([c, np.repeat(c[-1:], 5, axis=0) * (1 + 1e-15 * np.arange(5))[:, None]])
    g = global_optima(c, hib)
    assert g.tolist() == [
        optimum_details(c[:, j], higher_is_better=hib)["global"] for j in range(c.shape[1])
    ]


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 7),
    k=st.integers(1, 40),
    members=st.integers(1, 4),
    measure=st.sampled_from(["sigma", "rsd", "intensity", "lacey"]),
    particles=st.sampled_from([None, 1.5, 50.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_compiled_optima_are_the_bits_of_the_numpy_measures(
    n, k, members, measure, particles, seed
):
    # the compiled pass a sweep makes over its members' sigma curves must give the steps
    # and values the numpy measures and the noise floor of optimum_details give: absent
    # and lone components (p = 0 or 1), ulp-level plateaus and exact ties included
    pytest.importorskip("numba")
    from markovmix.engine.compiled import MEASURE_CODES, measure_optima
    from markovmix.measures.observables import HIGHER_IS_BETTER, NOISE, optimum_details
    from markovmix.studies.optima import first_best

    rng = np.random.default_rng(seed)
    sig = rng.uniform(0, 0.5, (members, k, n)) * 10.0 ** rng.integers(-12, 1, (members, 1, n))
    if k > 3:  # a settled tail: ulp-level wiggles, then an exact tie with the minimum
        sig[:, -3:] = sig[:, -4:-3] * (1 + 1e-16 * rng.integers(-2, 3, (members, 3, n)))
    p = rng.dirichlet(np.ones(n), members)
    p[rng.random((members, n)) < 0.25] = 0.0
    if n > 1 and rng.random() < 0.3:
        p[0] = 0.0
        p[0, 0] = 1.0  # a component alone in the bed: the others absent
    sig *= ((p > 0) & (p < 1))[:, None, :]  # nothing of such a component is uneven
    hib = measure in HIGHER_IS_BETTER
    g = np.empty((members, n + 1), dtype=np.int64)
    best = np.empty((members, n + 1))
    measure_optima(
        sig, p, MEASURE_CODES[measure], 0.0 if particles is None else particles, hib, NOISE, g, best
    )
    for b in range(members):
        values = mm.measure_components(measure, sig[b], p[b], particles)
        mixture = mm.measure_mixture(measure, sig[b], p[b], particles)
        curves = np.column_stack([mixture, values]).T  # (n + 1, k)
        want = first_best(curves, hib)
        assert g[b].tolist() == want.tolist()
        assert g[b].tolist() == [optimum_details(c, higher_is_better=hib)["global"] for c in curves]
        got = best[b].tolist()
        assert got == curves[np.arange(n + 1), want].tolist()


def test_predict_from_a_fit_uses_its_parameters_and_covariance(tmp_path):
    from markovmix.fitting.chain import fit
    from markovmix.fitting.data import load_measurements

    scene = mm.load_scene("paper-experiment")
    r = mm.simulate(scene, steps=30, store_states=True)
    noise = np.random.default_rng(0).normal(0, 0.01, r.states.shape)
    rows = ["step,component,cell,fraction"] + [
        f"{k},{n},{j + 1},{float(r.states[k, a, j] + noise[k, a, j])!r}"
        for k in (5, 15, 30)
        for a, n in enumerate(r.components)
        for j in range(7)
    ]
    path = tmp_path / "data.csv"
    path.write_text("\n".join(rows) + "\n")
    res = fit(scene, load_measurements(path, scene), ["dispersion"])
    p = mm.predict(fit=res, samples=300, seed=2)
    assert p.parameters == ["dispersion"] and p.valid == 300
    d = p.table.column("dispersion")
    se = res.standard_errors["dispersion"]
    assert 0 < se < 0.05
    assert abs(d.mean() - res.parameters["dispersion"]) < 4 * se / np.sqrt(300)
    assert abs(d.std() / se - 1) < 0.2
    t0 = mm.simulate(res.scene).measure().optimum["mixture"] * 0.1
    assert p.optimum_time.low <= t0 <= p.optimum_time.high


def test_a_sweep_leaves_the_garbage_collector_as_it_was():
    # a sweep of 10^5 members keeps its speed without switching the collector off (it once
    # did): the collector's state is the caller's
    import gc

    was = gc.isenabled()
    try:
        for enabled in (True, False):
            (gc.enable if enabled else gc.disable)()
            mm.sweep("binary", vary={"dispersion": [0.1, 0.2]}, backend="numpy")
            assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()


@pytest.mark.parametrize(
    "address", ["bogus", "not-an-address://x", "tcp://host:port", "tcp://[::1", "inproc://x"]
)
def test_a_scheduler_address_that_is_not_one_fails_fast_with_one_line(address):
    # as a real process: a half-built dask Client would print its traceback at exit, after
    # a 20 s wait to close, and only a process of its own shows that
    pytest.importorskip("distributed")
    import subprocess
    import sys
    import time

    argv = ["sweep", "paper-experiment", "--vary", "dispersion=0.2", "--scheduler", address]
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "markovmix", *argv],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert time.monotonic() - start < 15
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith(f"markovmix: error: --scheduler {address}: not an address")
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert "tcp://127.0.0.1:8786" in proc.stderr


def test_cli_sweep_without_output_prints_the_csv_alone_on_stdout():
    argv = ["sweep", "paper-experiment", "--vary", "dispersion=0.1,0.9,0.2", "--backend", "numpy"]
    table = mm.sweep(
        "paper-experiment", vary={"dispersion": [0.1, 0.9, 0.2]}, backend="numpy"
    ).to_csv()
    rc, out, err = _cli(argv)
    assert rc == 0, err
    assert out == table  # `markovmix sweep ... > t.csv` is a clean CSV file
    assert err.splitlines() == ["3 members (1 invalid), measure sigma, backend numpy"]
    rc, out, err = _cli([*argv, "-q"])
    assert rc == 0 and out == table and err == ""  # --quiet drops the summary, not the table


def test_cli_sweep_with_output_keeps_the_summary_on_stdout(tmp_path):
    out_csv = tmp_path / "t.csv"
    argv = ["sweep", "paper-experiment", "--vary", "dispersion=0.2", "--backend", "numpy"]
    rc, out, err = _cli([*argv, "-o", out_csv])
    assert rc == 0 and err == ""
    assert out.splitlines() == [
        "1 member (0 invalid), measure sigma, backend numpy",
        f"wrote {out_csv}",
    ]
    rc, out, err = _cli([*argv, "-o", out_csv, "-q"])
    assert rc == 0 and out == "" and err == ""


def test_cli_sweep_samples_without_seed_show_and_record_the_seed_that_repeats_them(tmp_path):
    import re

    # START:STOP: with --samples a range has no COUNT (one given was silently ignored)
    argv = ["sweep", "paper-experiment", "--vary", "dispersion=0.1:0.3", "--samples", "4"]
    first = tmp_path / "a.json"
    rc, out, err = _cli([*argv, "-o", first])
    assert rc == 0, err
    m = re.search(r"; seed (\d+) \(give --seed (\d+) to repeat\)$", out.splitlines()[0])
    assert m and m.group(1) == m.group(2), out
    seed = int(m.group(1))
    data = json.loads(first.read_text())
    assert f"4 random points drawn with seed {seed}" in data["notes"]
    again = tmp_path / "b.json"
    rc, out, err = _cli([*argv, "--seed", seed, "-o", again])
    assert rc == 0, err
    assert "give --seed" not in out  # a seed the user gave is not shown back
    assert json.loads(again.read_text()) == data
    # to stdout, the seed goes with the summary to stderr and the table stays a clean CSV
    rc, out, err = _cli(argv)
    assert rc == 0 and "give --seed" in err and out.startswith("dispersion,status,")


def test_cli_design_without_outputs_prints_its_ranking_even_quiet(tmp_path):
    argv = ["design", "paper-experiment", "--orders", "fine,middle,coarse", "--backend", "numpy"]
    rc, loud, err = _cli(argv)
    assert rc == 0 and err == ""
    assert "(0 invalid), objective best on sigma" in loud.splitlines()[0]
    assert loud.splitlines()[1].startswith("  1. fine / middle / coarse x1: objective ")
    rc, quiet, err = _cli([*argv, "-q"])
    assert rc == 0 and err == "" and quiet == loud  # the ranking is the only result here
    rc, out, err = _cli([*argv, "-q", "-o", tmp_path / "d.json"])
    assert rc == 0 and out == "" and err == "" and (tmp_path / "d.json").exists()


@pytest.mark.parametrize("command", ["sweep", "design"])
def test_vary_help_lists_every_field_that_may_usefully_vary(command):
    import argparse

    from markovmix.cli.app import build_parser
    from markovmix.scene.fields import numeric_fields

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    vary = next(a for a in sub.choices[command]._actions if "--vary" in a.option_strings)
    listed = set()
    for base in (mm.load_scene("paper-experiment"), paper_experiment()):
        for entry in numeric_fields(base):
            listed.add(entry.split("[")[0])
    # one entry of initial_state alone breaks its cell's sum of 1: no member could be valid
    assert "initial_state" in listed and "initial_state" not in vary.help
    import re

    for head in sorted(listed - {"initial_state"}):
        assert re.search(rf"(^|[ ,:;]){head}\b", vary.help), head


@pytest.mark.parametrize(
    "kw, label",
    [
        (dict(), "best sigma"),
        (dict(measure="lacey"), "best lacey"),
        (dict(objective="time", time=1.0), "best sigma at the given time"),
        (dict(objective="spec", spec={"fine": 0.05}), "best compromise on the spec"),
    ],
)
def test_design_figure_legend_says_what_the_best_design_is_best_at(kw, label):
    matplotlib = pytest.importorskip("matplotlib")
    from markovmix.plot import design_figure

    r = mm.design("paper-experiment", orders=[NAMES, NAMES[::-1]], **kw)
    with matplotlib.rc_context({"svg.fonttype": "none"}):  # legend text as text, not paths
        svg = design_figure(r, "svg", curves=1).decode()
    assert f">{label}: fine/middle/coarse x1<" in svg  # what it is best at, then the design
    assert "best (" not in svg


# -- many variants at once: compile_variants against each variant alone ---------------------

_VALUES = st.one_of(
    st.floats(-0.2, 1.3),  # in range and out of it, on both sides
    st.sampled_from([0.0, -0.0, 0.5, 0.5000000000000001, 1.0, 1e308, np.nan, np.inf, -np.inf]),
)


def _same_bits(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


@settings(max_examples=120, deadline=None)
@given(
    scene=strategies.scenes(max_n=4, max_m=6),
    rule=st.sampled_from(["proportional", "pairwise"]),
    data=st.data(),
)
def test_compile_variants_is_each_variant_validated_and_compiled_alone(scene, rule, data):
    # the batch must accept exactly the variants the scene's validation accepts, with the
    # arrays compile_scene makes of each (bit for bit), and refuse the others with the
    # message that validating that variant alone gives
    from pydantic import ValidationError

    from markovmix.scene.batch import compile_variants
    from markovmix.scene.compile import Compiled

    scene = scene.replace(rule=rule)
    n = scene.n_components
    entries = [(a, b) for a in range(n) for b in range(n)]  # the diagonal and below too
    chosen = data.draw(st.lists(st.sampled_from(entries), unique=True, max_size=3))
    fields = ["dispersion"] if data.draw(st.booleans()) else []
    fields += [f"segregation_rates[{a}][{b}]" for a, b in chosen]
    P = data.draw(st.integers(1, 6))
    values = {f: np.array(data.draw(st.lists(_VALUES, min_size=P, max_size=P))) for f in fields}
    v = compile_variants(scene, values)
    assert v.size == (P if fields else 1)
    for i in range(v.size):
        point = {f: float(x[i]) for f, x in values.items()}
        try:
            alone = mm.compile_scene(vary_scene(scene, point))
        except ValidationError as exc:
            assert not v.ok[i] and np.isnan(v.bound[i])
            assert v.message(i) == mm.format_validation_error(exc)
            continue
        assert v.ok[i]
        got = v.member(i)
        for f in dataclasses.fields(Compiled):
            assert _same_bits(getattr(got, f.name), getattr(alone, f.name)), f.name
        assert _same_bits(float(v.bound[i]), alone.bound)
    assert set(v.errors) == set(np.flatnonzero(~v.ok).tolist())


@pytest.mark.parametrize(
    "scene, values, message",
    [
        (paper_experiment(), {"dispersion": [0.1]}, "takes a chain Scene"),
        ("paper-experiment", {"steps": [10]}, "varies dispersion and segregation_rates"),
        (
            "paper-experiment",
            {"segregation_rates[0][2]": [0.1], "segregation_rates[fine][coarse]": [0.2]},
            "given twice",
        ),
        (
            "paper-experiment",
            {"dispersion": [0.1, 0.2], "segregation_rates[0][2]": [0.1]},
            "lengths",
        ),
        ("paper-experiment", {"dispersion": [True]}, "1-D array of numbers"),
        ("paper-experiment", {"dispersion": [[0.1]]}, "1-D array of numbers"),
        ("paper-experiment", {"colour": [0.1]}, "may vary: dispersion"),
    ],
)
def test_compile_variants_refuses_what_it_cannot_take(scene, values, message):
    from markovmix.scene.batch import compile_variants

    base = mm.load_scene(scene) if isinstance(scene, str) else scene
    with pytest.raises(mm.MarkovmixError, match=message):
        compile_variants(base, values)


# -- results: the shared shape, and pickling -------------------------------------------------


def _three_results():
    sweep = mm.sweep("paper-experiment", vary={"dispersion": [0.1, 0.7]}, backend="numpy")
    design = mm.design("paper-experiment", orders=[NAMES, NAMES[::-1]], backend="numpy")
    prediction = mm.predict(
        "paper-experiment", ranges={"dispersion": (0.15, 0.25)}, samples=8, backend="numpy"
    )
    return sweep, design, prediction


def test_study_results_have_the_shape_of_every_result():
    from markovmix.results.base import ResultBase

    for r, kind in zip(_three_results(), ["sweep", "design", "prediction"]):
        assert isinstance(r, ResultBase) and r.kind == kind
        d = r.to_dict()
        assert list(d)[:5] == ["kind", "scene", "components", "status", "message"]
        assert (d["kind"], d["scene"], d["components"]) == (kind, "paper-experiment", NAMES)
        assert (d["status"], d["message"]) == ("ok", "")
        assert r.summary().startswith("scene paper-experiment: ")
        assert repr(r).startswith(f"<{type(r).__name__} scene paper-experiment: ")
        json.dumps(d, allow_nan=False)
    sweep, design, prediction = _three_results()
    assert {"columns", "rows", "measure", "backend"} <= set(sweep.to_dict())
    assert {"designs", "best_scene", "pareto", "objective", "higher_is_better"} <= set(
        design.to_dict()
    )
    assert {"parameters", "samples", "valid", "optimum_time", "minimum", "unit"} <= set(
        prediction.to_dict()
    )


def test_a_study_where_nothing_runs_says_it_failed():
    r = mm.sweep("paper-experiment", vary={"dispersion": [0.7, 0.9]})
    assert r.status == "failed" and "no member ran; the first says:" in r.message
    assert "status: failed" in r.summary()
    d = mm.design("paper-experiment", orders=[NAMES], vary={"dispersion": [0.7]})
    assert d.status == "failed" and d.best_scene is None


def test_study_results_pickle_and_keep_what_they_can_do():
    import pickle

    for r in _three_results():
        back = pickle.loads(pickle.dumps(r))
        assert type(back) is type(r) and back.to_dict() == r.to_dict()
    design = _three_results()[1]
    back = pickle.loads(pickle.dumps(design))
    for i in (0, len(design.designs) - 1):  # the scene each design ran, rebuilt
        assert back.scene_of(i) == design.scene_of(i)
        q = mm.simulate(back.scene_of(i), backend="numpy").measure()
        assert q.optimum["mixture"] == design.designs[i]["optimum"]
