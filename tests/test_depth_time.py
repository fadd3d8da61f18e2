"""Depth and time in every output: a physical scene keeps its bed height and length unit
through loading and running; time is called ``time`` everywhere, with its unit beside it."""

import csv

import numpy as np
import pytest

import markovmix as mm
from markovmix.fitting.data import load_measurements
from markovmix.results.export import write_result
from markovmix.scene.physical import paper_experiment


@pytest.fixture(scope="module")
def physical():
    # 14 cells of 0.5 cm in a bed of 7 cm, dt = 0.025 min
    return mm.simulate(paper_experiment(cells=14, duration=1.0).to_scene(), store_states=True)


def test_physical_scene_keeps_height_and_unit(physical):
    scene = paper_experiment(cells=14).to_scene()
    assert scene.bed_height == 7.0 and scene.length_unit == "cm"
    again = mm.load_scene(__import__("json").loads(scene.to_json()))
    assert again == scene  # the chain scene's JSON keeps the geometry too
    np.testing.assert_allclose(physical.depth, 0.25 + 0.5 * np.arange(14), rtol=1e-15)
    assert physical.length_unit == "cm" and physical.time_unit == "min"


def test_chain_scene_has_no_depth():
    r = mm.simulate(mm.load_scene("paper-ternary"), steps=2)
    assert r.depth is None and r.length_unit is None and "depth" not in r.to_dict()


def test_length_unit_without_height_is_refused():
    data = mm.load_scene("binary").model_dump()
    with pytest.raises(ValueError, match="length_unit is only used with bed_height"):
        mm.Scene.model_validate({**data, "length_unit": "cm"})


def test_csv_carries_time_and_depth_and_reads_back_as_measurements(tmp_path, physical):
    write_result(tmp_path / "r.csv", physical)
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["step", "time", "component", "cell", "depth", "fraction"]
    m = 14
    second = rows[1 + 3 * m + 1]  # step 1, fine, cell 2
    assert second[:5] == ["1", repr(float(physical.time[1])), "fine", "2", "0.75"]
    assert float(second[5]) == physical.states[1, 0, 1]
    with open(tmp_path / "r.sigma.csv", newline="") as f:
        assert next(csv.reader(f))[-1] == "time"
    # a run's export is a valid measurement file for its own scene (time agrees with step)
    data = load_measurements(
        tmp_path / "r.csv", paper_experiment(cells=14, duration=1.0).to_scene()
    )
    assert data.n == (physical.steps + 1) * 3 * m


def test_npz_xarray_and_dataframe_carry_units(tmp_path, physical):
    write_result(tmp_path / "r.npz", physical)
    with np.load(tmp_path / "r.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["depth"], physical.depth)
        assert str(z["length_unit"]) == "cm" and str(z["measure"]) == "sigma"
        np.testing.assert_array_equal(z["measure_values"], physical.sigma)
    xr = pytest.importorskip("xarray")
    ds = physical.to_xarray()
    assert isinstance(ds, xr.Dataset)
    np.testing.assert_array_equal(ds["depth"].values, physical.depth)
    assert ds["depth"].dims == ("cell",) and ds["depth"].attrs["units"] == "cm"
    assert ds["time"].attrs["units"] == "min" and ds.attrs["length_unit"] == "cm"
    df = physical.to_dataframe("states")
    assert list(df.columns) == ["step", "time", "component", "cell", "depth", "fraction"]
    assert df.attrs == {"time_unit": "min", "length_unit": "cm"}
    row = df.iloc[3 * 14 + 1]
    assert (row["step"], row["cell"], row["depth"]) == (1, 2, 0.75)
    assert row["fraction"] == physical.states[1, 0, 1]


def test_step_at(physical):
    assert physical.step_at(0.5) == 20 and physical.step_at(0.0) == 0
    with pytest.raises(mm.MarkovmixError, match="outside the run"):
        physical.step_at(2.0)


def test_plot_depth_and_notebook_display(physical):
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure

    from markovmix.plot.run import plot_depth, plot_sigma

    fig = plot_depth(physical, [0, 0.5, 1.0])
    assert isinstance(fig, Figure)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["fine", "middle", "coarse"]
    assert axes[0].get_ylabel() == "depth (cm)"
    assert axes[0].get_ylim() == pytest.approx((7.0, 0.0))  # depth grows downwards
    fine = axes[0].get_lines()[1:]  # after the perfectly mixed line
    np.testing.assert_array_equal(fine[1].get_xdata(), physical.states[20, 0])
    np.testing.assert_array_equal(fine[1].get_ydata(), physical.depth)
    # a returned figure displays in a notebook without pyplot: it renders itself to PNG
    assert fig._repr_png_().startswith(b"\x89PNG\r\n\x1a\n")
    q = physical.measure("rsd", spec={"fine": 2.0, "middle": 2.0})
    fig = plot_sigma(physical, quality=q)
    ax = fig.axes[0]
    assert ax.get_ylabel().startswith("RSD")
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), q.values[:, 0])
    labels = ax.get_legend_handles_labels()[1]
    assert "every component meets the spec" in labels
    assert any(lab.startswith(f"compromise, k = {q.compromise}") for lab in labels)
    with pytest.raises(mm.MarkovmixError, match="outside the run"):
        plot_depth(physical, [5.0])


def test_cells_are_labelled_with_depth(physical):
    pytest.importorskip("matplotlib")
    from markovmix.plot.run import plot_profiles, plot_snapshots

    fig = plot_snapshots(physical)
    right = [c for ax in fig.axes for c in ax.child_axes]
    assert [c.get_ylabel() for c in right] == ["depth (cm)", "depth (cm)"]
    fig._repr_png_()  # a secondary axis takes its limits when drawn
    # cells 1..14 of 0.5 cm, drawn from 0.5 to 14.5: the whole bed, 0 to 7 cm
    assert right[0].get_ylim() == pytest.approx((7.0, 0.0))
    labels = plot_profiles(physical).axes[0].get_legend_handles_labels()[1]
    assert labels[0] == "cell 1 (top), depth 0.25 cm"


def test_profiles_and_snapshots_mark_the_optimum_of_the_chosen_measure():
    pytest.importorskip("matplotlib")
    from markovmix.plot.run import figures

    r = mm.simulate(mm.load_scene("paper-ternary"), steps=60, store_states=True)
    figs = figures(r, quality="rsd")
    k = r.measure("rsd").optimum["mixture"]
    assert k == 14 != r.optimum_mixture
    labels = figs["profiles"].axes[0].get_legend_handles_labels()[1]
    assert "mixture optimum on rsd (k = 14)" in labels
    titles = [ax.get_title() for ax in figs["snapshots"].axes]
    assert any(t.startswith("whole-mixture optimum on rsd (k = 14)") for t in titles)
    # sigma, the default, keeps the paper's figures as they were
    titles = [ax.get_title() for ax in figures(r)["snapshots"].axes]
    assert any(t.startswith("whole-mixture optimum (k = 20)") for t in titles)
