"""The continuous model's result answers what a chain run answers: every measure, spec
and compromise at its output times, the optima refined between them, tables, files and
the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_run import run_cli

import markovmix as mm
from markovmix.measures.observables import parabola_minimum
from markovmix.measures.quality import quality
from markovmix.solvers.continuous_io import write_continuous


@pytest.fixture(scope="module")
def physical():
    return mm.solve_continuous(mm.paper_experiment(14))


def test_every_measure_is_the_chains_formula_on_its_curves(physical):
    p = physical.states[0].mean(axis=1)
    for name in ("sigma", "rsd", "intensity", "lacey"):
        q = physical.measure(name, spec={"fine": 0.9 if name == "lacey" else 0.1})
        ref = quality(physical.sigma, p, physical.components, name, spec=dict(q.spec or {}))
        np.testing.assert_array_equal(q.values, ref.values)
        assert q.details == ref.details and q.compromise == ref.compromise
        assert q.spec_windows == ref.spec_windows
        d = q.to_dict()
        assert d["compromise_time"] == physical.time[q.compromise]
        assert d["spec_windows_time"] == [
            [physical.time[a], physical.time[b]] for a, b in q.spec_windows
        ]


def test_the_optima_are_refined_on_the_chosen_measure(physical):
    q = physical.measure("lacey")
    t = physical.optimum_time_of(q)
    assert t["mixture"] == parabola_minimum(physical.time, -q.mixture)[0]
    k = q.optimum["mixture"]
    # the vertex lies within one output step of the best output time
    assert abs(t["mixture"] - physical.time[k]) <= physical.time[1] - physical.time[0]
    assert physical.optimum_time == physical.optimum_time_of(physical.measure())


def test_the_continuous_measure_is_the_chains_in_the_limit():
    # the chain is a first-order one-step method for the ODE: its Lacey curve differs from
    # the continuous model's by O(dt). Measured at the paper's 7 cells, the largest gap over
    # 0..10 min is 0.0436, 0.0225, 0.0108, 0.0053 for dt = 0.1 .. 0.0125 min: each halving
    # of dt halves it (observed order 0.95-1.06); 1.8 per halving leaves room for noise
    # in the last digits without admitting a non-convergent curve (which would give ~1)
    p = mm.paper_experiment(7)
    t = np.linspace(0, 10, 101)
    c = mm.solve_continuous(p, t_eval=t, rtol=1e-10, atol=1e-12)
    qc = c.measure("lacey").mixture
    gaps = []
    for dt in (0.05, 0.025):
        r = mm.simulate(p.replace(dt=dt).to_scene())
        gaps.append(np.abs(r.measure("lacey").mixture[:: round(0.1 / dt)] - qc).max())
    assert gaps[0] / gaps[1] > 1.8


def test_summary_reads_times_with_units(physical):
    q = physical.measure("rsd", spec={"fine": 0.5})
    text = physical.summary(q)
    k = q.optimum["mixture"]
    assert f"whole mixture: optimum after {physical.time[k]:.4g} min" in text
    assert "compromise: after" in text and "min" in text.split("compromise: after")[1]
    assert "optima between the output times (parabola): whole mixture" in text
    assert "transitions" not in text


def test_tables(physical):
    pytest.importorskip("pandas")
    q = physical.measure("lacey")
    df = physical.to_dataframe()
    np.testing.assert_array_equal(df["time"], physical.time)
    np.testing.assert_array_equal(df["mixture"], physical.sigma_mixture)
    m = physical.to_dataframe("measure", q)
    np.testing.assert_array_equal(m["fine"], q.values[:, 0])
    assert m.attrs == {"measure": "lacey", "time_unit": "min", "length_unit": "cm"}
    st = physical.to_dataframe("states")
    assert len(st) == physical.states.size
    row = st[(st.component == "middle") & (st.cell == 3)].iloc[5]
    assert row.fraction == physical.states[5, 1, 2] and row.time == physical.time[5]
    assert row.depth == physical.depth[2]
    with pytest.raises(mm.MarkovmixError, match="'sigma', 'measure' or 'states'"):
        physical.to_dataframe("curves")
    pytest.importorskip("xarray")
    ds = physical.to_xarray(q)
    np.testing.assert_array_equal(ds["measure_mixture"], q.mixture)
    assert ds["time"].attrs["units"] == "min" and ds.attrs["measure"] == "lacey"


def test_files_round_trip(physical, tmp_path):
    q = physical.measure("intensity", spec={"fine": 0.05})
    (js,) = write_continuous(tmp_path / "c.json", physical, q)
    data = json.loads(js.read_text())
    assert data["kind"] == "continuous run" and data["measure"] == "intensity"
    assert data["measure_mixture"] == q.mixture.tolist()
    assert data["optimum_time"] == physical.optimum_time_of(q)
    assert "optimum" not in data  # indices into time are optimum_details', not transitions
    assert data["depth"] == physical.depth.tolist() and data["length_unit"] == "cm"
    csv_path, curves = write_continuous(tmp_path / "c.csv", physical, q)
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "time,component,cell,depth,fraction"
    assert len(lines) == 1 + physical.states.size
    head = curves.read_text().splitlines()
    assert head[0] == "time,fine,middle,coarse,mixture"
    assert float(head[1].split(",")[-1]) == q.mixture[0]
    (npz,) = write_continuous(tmp_path / "c.npz", physical, q)
    with np.load(npz, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["states"], physical.states)
        np.testing.assert_array_equal(z["measure_values"], q.values)
        assert str(z["measure"]) == "intensity"


def test_cli_run_continuous_csv_and_refusals(tmp_path):
    out = tmp_path / "c.csv"
    rc, text, err = run_cli(
        ["run", "paper-experiment", "--model", "continuous", "--steps", "50", "--output", out]
    )
    assert rc == 0, err
    assert f"wrote {out}" in text and "t = 0..5 min" in text
    assert (tmp_path / "c.sigma.csv").exists()
    for extra, message in [
        (["--substeps", "2"], "--substeps is used only with --model chain"),
        (["--steps", "auto"], "--steps auto is used only with --model chain"),
        (["--states"], "--states is used only with --model chain"),
    ]:
        rc, _, err = run_cli(["run", "paper-experiment", "--model", "continuous", *extra])
        assert rc == 2 and message in err
    rc, _, err = run_cli(["run", "paper-experiment", "--atol", "1e-9"])
    assert rc == 2 and "--atol is used only with --model continuous" in err
    rc, _, err = run_cli(["run", "binary", "--model", "continuous"])
    assert rc == 2 and "transition_duration" in err
