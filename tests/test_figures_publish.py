"""Figures for a journal: the paper style's size and fonts, legends outside the data,
thresholds in the legend, the compromise's own colour, the chosen measure in every label,
units on every time, an x range that shows the dynamics, vector files, ``--dpi`` and
``--style`` on every command that draws; and the continuous model's figures."""

from __future__ import annotations

import io

import numpy as np
import pytest
from cli_run import run_cli

import markovmix as mm

matplotlib = pytest.importorskip("matplotlib")

from markovmix.plot.base import COLUMN_WIDTH, COMPROMISE_COLOR, PAGE_WIDTH  # noqa: E402
from markovmix.plot.run import (  # noqa: E402
    dynamics_end,
    figures,
    plot_profiles,
    plot_sigma,
    plot_snapshots,
    save_figures,
)

SPEC = {"fine": 0.05, "coarse": 0.06}


@pytest.fixture(scope="module")
def ternary():
    return mm.simulate("paper-ternary", store_states=True)  # 300 transitions


@pytest.fixture(scope="module")
def timed():
    return mm.simulate("paper-experiment", store_states=True)  # 100 transitions of 0.1 min


def _legend_texts(fig) -> list[str]:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for lg in legends for t in lg.get_texts()]


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize("style", ["default", "paper"])
def test_legends_are_outside_every_axes(ternary, style):
    q = ternary.measure(spec=SPEC)
    for fig in figures(ternary, quality=q, times=[10, 50], style=style).values():
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        assert legends
        for lg in legends:
            box = lg.get_window_extent(renderer)
            for ax in fig.axes:
                if not ax.get_visible():
                    continue
                # neither on the data nor on the axes' labels and ticks
                assert not _overlaps(box, ax.get_window_extent(renderer))
                assert not _overlaps(box, ax.xaxis.label.get_window_extent(renderer))


def test_thresholds_and_compromise_in_the_legend_with_a_colour_of_its_own(ternary):
    q = ternary.measure(spec=SPEC)
    fig = plot_sigma(ternary, quality=q)
    ax = fig.axes[0]
    labels = _legend_texts(fig)
    assert "spec: fine ≤ 0.05" in labels and "spec: coarse ≤ 0.06" in labels
    assert f"compromise, k = {q.compromise}" in labels
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    comp = lines[f"compromise, k = {q.compromise}"]
    assert matplotlib.colors.same_color(comp.get_color(), COMPROMISE_COLOR)
    used = [ln.get_color() for name, ln in lines.items() if not name.startswith("compromise")]
    used += [p.get_facecolor() for p in ax.patches]  # the spec's shading
    assert not any(matplotlib.colors.same_color(c, COMPROMISE_COLOR) for c in used)
    # a threshold line in its component's colour
    fine = lines["spec: fine ≤ 0.05"]
    assert matplotlib.colors.same_color(fine.get_color(), ax.get_lines()[0].get_color())
    lacey = ternary.measure("lacey", spec={"fine": 0.9})
    assert "spec: fine ≥ 0.9" in _legend_texts(plot_sigma(ternary, quality=lacey))


def test_snapshots_give_the_chosen_measure(ternary):
    q = ternary.measure("lacey")
    titles = [ax.get_title() for ax in plot_snapshots(ternary, quality=q).axes]
    k = q.optimum["mixture"]
    assert titles[0] == "initial (k = 0), M = 0"  # a pure bed's -2.2e-16 is 0
    assert titles[1] == "perfectly mixed, M = 1"
    assert titles[2].startswith(f"whole-mixture optimum on lacey (k = {k}), M = ")
    assert f"M = {q.mixture[k]:.3g}" in titles[2]
    assert not any("σ" in t for t in titles)


def test_every_time_has_its_unit(timed):
    q = timed.measure(spec={"fine": 0.05})
    fig = plot_sigma(timed, quality=q)
    assert fig.axes[0].get_xlabel() == "time (min)"
    labels = _legend_texts(fig)
    assert any(lab.startswith(f"compromise, k = {q.compromise}, ") for lab in labels)
    assert all("min" in lab for lab in labels if " at k = " in lab or "compromise" in lab)
    for ax in plot_profiles(timed).axes:
        if ax.get_visible() and ax.get_title():
            assert ax.get_title().endswith(" min)")


def test_the_x_range_shows_the_dynamics_not_the_tail(ternary):
    q = ternary.measure()
    last = max([q.optimum["mixture"], *q.optimum["components"].values()])
    end = dynamics_end(q)
    assert last < end < ternary.steps  # the 300 transitions are mostly a flat tail
    for fig in (plot_sigma(ternary), plot_profiles(ternary)):
        lo, hi = fig.axes[0].get_xlim()
        assert (lo, hi) == (0.0, float(end))
    # every curve is within 1 % of its range of its final value from the end on
    curves = np.column_stack([q.mixture, q.values])
    span = curves.max(axis=0) - curves.min(axis=0)
    assert np.all(np.abs(curves[end:] - curves[-1]) <= 0.01 * span)
    # a run whose optimum is its last step keeps its whole axis
    short = mm.simulate("paper-ternary", steps=15, store_states=True)
    assert plot_sigma(short).axes[0].get_xlim()[1] == 15.0


def test_the_paper_style_is_a_journal_column_with_small_fonts(ternary):
    figs = figures(ternary, quality=ternary.measure(spec=SPEC), style="paper")
    w, _ = figs["sigma"].get_size_inches()
    assert w == COLUMN_WIDTH
    assert figs["profiles"].get_size_inches()[0] == PAGE_WIDTH  # three panels side by side
    ax = figs["sigma"].axes[0]
    assert ax.xaxis.label.get_fontsize() == 8 and ax.get_xticklabels()[0].get_fontsize() == 7
    assert figs["sigma"].get_suptitle() == "" and ax.get_title() == ""
    assert ax.get_xlabel() == "transitions k"
    # the default style is unchanged for the screen
    assert plot_sigma(ternary).get_size_inches()[0] == 8.5


def test_vector_files_keep_their_text_and_the_dpi_sets_a_png(ternary, tmp_path):
    figs = {"sigma": plot_sigma(ternary, style="paper")}
    (pdf,) = save_figures(figs, tmp_path, "pdf")
    assert b"/FontFile2" in pdf.read_bytes()  # TrueType embedded: text stays text
    (svg,) = save_figures(figs, tmp_path, "svg")
    assert "<text" in svg.read_text()
    from matplotlib.image import imread

    (png,) = save_figures(figs, tmp_path, "png", dpi=300)
    h, w = imread(png).shape[:2]
    assert w == pytest.approx(COLUMN_WIDTH * 300, abs=2)
    with pytest.raises(mm.MarkovmixError, match="dpi"):
        save_figures(figs, tmp_path, "png", dpi=0)


def test_the_continuous_model_draws_its_profiles_and_measure_with_optima():
    c = mm.solve_continuous(mm.paper_experiment(14))
    q = c.measure("lacey", spec={"fine": 0.9})
    figs = figures(c, quality=q, times=[1.0, 2.0])
    assert list(figs) == ["profiles", "snapshots", "sigma", "depth"]
    ax = figs["sigma"].axes[0]
    assert ax.get_xlabel() == "time (min)"
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), c.time)
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), q.values[:, 0])
    labels = _legend_texts(figs["sigma"])
    k = q.optimum["mixture"]
    assert any(
        lab.startswith("whole mixture: max") and f"t = {c.time[k]:.4g} min" in lab for lab in labels
    )
    assert "spec: fine ≥ 0.9" in labels
    profiles = [ax for ax in figs["profiles"].axes if ax.get_visible() and ax.get_title()]
    assert len(profiles) == 3 and profiles[0].get_xlabel() == "time (min)"
    np.testing.assert_array_equal(profiles[0].get_lines()[0].get_ydata(), c.states[:, 0, 0])
    depth = [a for a in figs["depth"].axes if a.get_visible()][0]
    assert depth.get_ylabel() == "depth (cm)"
    assert any(lab.startswith("t = 1 min") for lab in _legend_texts(figs["depth"]))


def test_design_points_are_labelled():
    from markovmix.plot.design import design_axes

    r = mm.design("paper-experiment", repeats=2, vary={"dispersion": [0.1, 0.2]})
    fig = design_axes(r)
    ax1 = fig.axes[0]
    texts = [t.get_text() for t in ax1.texts]
    for i in r.pareto:
        d = r.designs[i]
        assert f"{'/'.join(d['order'])} x{d['repeats']}, dispersion = {d['dispersion']:g}" in texts
    assert {"1", "2", "3"} <= set(texts)  # the ranks of the curves on the right
    assert ax1.get_xlabel() == "optimum mixing time (min)"
    assert fig.axes[1].get_xlabel() == "time (min)"


@pytest.mark.parametrize("fmt", ["pdf", "svg", "png"])
def test_cli_plot_style_and_dpi(tmp_path, fmt):
    out = tmp_path / "f"
    argv = ["plot", "paper-experiment", "-o", out, "--format", fmt, "--style", "paper", "-q"]
    rc, _, err = run_cli([*argv, "--dpi", "200", "--spec", "fine=0.05"])
    assert rc == 0, err
    data = (out / f"sigma.{fmt}").read_bytes()
    if fmt == "png":
        from matplotlib.image import imread

        assert imread(io.BytesIO(data)).shape[1] == pytest.approx(COLUMN_WIDTH * 200, abs=2)
    else:
        assert (b"/FontFile2" in data) if fmt == "pdf" else (b"<text" in data)
    rc, _, err = run_cli([*argv[:-1], "--dpi", "5"])
    assert rc == 2 and "--dpi" in err


def test_cli_plot_and_run_of_the_continuous_model(tmp_path):
    import json

    out = tmp_path / "f"
    rc, text, err = run_cli(
        ["plot", "paper-experiment", "--model", "continuous", "-o", out, "--measure", "rsd"]
    )
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["profiles.png", "sigma.png", "snapshots.png"]
    assert "optima between the output times" in text
    js = tmp_path / "c.json"
    rc, _, err = run_cli(
        ["run", "paper-experiment", "--model", "continuous", "--scheme", "muscl", "--rtol",
         "1e-8", "--atol", "1e-10", "--integrator", "Radau", "--output", js, "--spec", "fine=0.3",
         "--measure", "rsd", "-q"]
    )  # fmt: skip
    assert rc == 0, err
    data = json.loads(js.read_text())
    assert data["kind"] == "continuous run" and data["measure"] == "rsd"
    assert data["solver"]["scheme"] == "muscl" and data["solver"]["integrator"] == "Radau"
    assert (data["solver"]["rtol"], data["solver"]["atol"]) == (1e-8, 1e-10)
    t = data["time"]
    assert data["compromise_time"] == t[data["compromise"]]
    assert data["spec_windows_time"] == [[t[a], t[b]] for a, b in data["spec_windows"]]


@pytest.mark.parametrize("cmd", ["design", "rtd"])
def test_cli_every_figure_command_takes_style_and_dpi(tmp_path, cmd):
    fig = tmp_path / "f.png"
    if cmd == "design":
        argv = ["design", "paper-experiment", "--repeats", "1", "--figure", fig, "-q"]
    else:
        mixer = mm.load_scene("binary").model_dump(exclude_none=True)
        mixer.update(columns=3, flow={"throughput": 0.3, "feed": {"fine": 0.5, "coarse": 0.5}})
        path = tmp_path / "mixer.json"
        path.write_text(mm.Scene.model_validate(mixer).to_json())
        argv = ["rtd", path, "--steps", 20, "--figure", fig, "-q"]
    rc, _, err = run_cli([*argv, "--style", "paper", "--dpi", "150"])
    assert rc == 0, err
    from matplotlib.image import imread

    w = imread(fig).shape[1]
    assert w == pytest.approx((PAGE_WIDTH if cmd == "design" else COLUMN_WIDTH) * 150, abs=2)
