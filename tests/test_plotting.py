"""Figures (the paper's Figs. 2-4), `markovmix plot`, and the core without matplotlib."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import markovmix as mm
import markovmix.plot.run as plotting
from markovmix import MarkovmixError, load_scene, simulate
from markovmix.cli import main
from markovmix.plot.run import figures, plot_profiles, plot_sigma, plot_snapshots, save_figures

try:
    from matplotlib.figure import Figure
except ImportError:  # the plot extra is not installed: only the test without it runs
    Figure = None

# every test but the last needs matplotlib; the last checks the core without it
needs_mpl = pytest.mark.skipif(
    Figure is None, reason='needs matplotlib: pip install "markovmix[plot]"'
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def ternary():
    return simulate(load_scene("paper-ternary"), store_states=True)  # 300 transitions


@pytest.fixture(scope="module")
def timed():
    return simulate(load_scene("paper-experiment"), steps=40, store_states=True)


def _visible(fig: Figure):
    return [ax for ax in fig.axes if ax.get_visible()]


@needs_mpl
def test_profiles_one_panel_per_component_one_line_per_cell(ternary):
    fig = plot_profiles(ternary)
    axes = _visible(fig)
    assert [ax.get_title().split(" (")[0] for ax in axes] == ["fine", "middle", "coarse"]
    assert "paper-ternary" in fig.get_suptitle()
    for a, ax in enumerate(axes):
        lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
        assert len(lines) == 7
        for j, ln in enumerate(lines):
            np.testing.assert_array_equal(ln.get_ydata(), ternary.states[:, a, j])
        assert ax.get_xlabel() == "transitions k"
    # the mixture optimum (dashed) and the component's own optimum (dotted) are marked
    fine_marks = sorted(ln.get_xdata()[0] for ln in axes[0].get_lines() if len(ln.get_xdata()) == 2)
    assert fine_marks == [12, 20]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "cell 1 (top)" and labels[6] == "cell 7 (bottom)"
    assert "mixture optimum (k = 20)" in labels


@needs_mpl
def test_many_cells_get_a_colour_bar_instead_of_a_legend_entry_each():
    m = plotting.MAX_CELL_LEGEND + 1
    r = simulate(mm.paper_experiment(m).to_scene(), steps=30, store_states=True)
    fig = plot_profiles(r)
    bar = [ax for ax in fig.axes if ax.get_ylabel() == "cell (1 = top)"]
    assert len(bar) == 1 and len(_visible(fig)) == 3 + 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(labels) == 2 and labels[0].startswith("mixture optimum")
    assert not any(t.startswith("cell ") for t in labels)


@needs_mpl
def test_physical_time_on_the_axis(timed):
    fig = plot_profiles(timed)
    ax = _visible(fig)[0]
    assert ax.get_xlabel() == "time (min)"
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), timed.time)
    sig = plot_sigma(timed)
    assert sig.axes[0].get_xlabel() == "time (min)"
    assert any("k = 20, 2 min" in t.get_text() for t in sig.axes[0].get_legend().get_texts())


@needs_mpl
def test_snapshots_four_moments_cells_top_to_bottom(ternary):
    fig = plot_snapshots(ternary)
    axes = fig.axes
    assert len(axes) == 4
    titles = [ax.get_title() for ax in axes]
    assert titles[0].startswith("initial (k = 0)")
    assert titles[1].startswith("perfectly mixed")
    assert titles[2].startswith("whole-mixture optimum (k = 20)")
    assert titles[3].startswith("asymptote (k = 300)")  # settled: changes < STEADY_TOL
    expected = [
        ternary.states[0],
        np.repeat(ternary.states[0].mean(axis=1, keepdims=True), 7, 1),
        ternary.states[20],
        ternary.states[300],
    ]
    for ax, S in zip(axes, expected):
        lo, hi = ax.get_ylim()
        assert lo > hi  # inverted: cell 1 is drawn at the top
        bars = ax.patches
        assert len(bars) == 3 * 7
        widths = np.array([b.get_width() for b in bars]).reshape(3, 7)
        np.testing.assert_allclose(widths, S, rtol=0, atol=1e-15)
        lefts = np.array([b.get_x() for b in bars]).reshape(3, 7)
        np.testing.assert_allclose(lefts[0], 0.0)
        np.testing.assert_allclose(lefts[2] + widths[2], 1.0, atol=1e-12)  # each cell is full
        ys = np.array([b.get_y() + b.get_height() / 2 for b in bars]).reshape(3, 7)
        np.testing.assert_allclose(ys[0], np.arange(1, 8))
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["fine", "middle", "coarse"]


@needs_mpl
def test_snapshot_of_an_unsettled_run_is_not_called_asymptote():
    r = simulate(load_scene("paper-ternary"), steps=30, store_states=True)
    title = plot_snapshots(r).axes[3].get_title()
    assert title.startswith("last step (k = 30)") and "not yet steady" in title
    assert plot_snapshots(r, at=5).axes[2].get_title().startswith("after (k = 5)")
    with pytest.raises(MarkovmixError, match="0..30"):
        plot_snapshots(r, at=31)


@needs_mpl
def test_sigma_curves_and_optima_marked(ternary):
    fig = plot_sigma(ternary)
    ax = fig.axes[0]
    assert "paper-ternary" in ax.get_title()
    curves = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    for a in range(3):
        np.testing.assert_array_equal(curves[a].get_ydata(), ternary.sigma[:, a])
    np.testing.assert_array_equal(curves[3].get_ydata(), ternary.sigma_mixture)
    marks = {
        (float(ln.get_xdata()[0]), float(ln.get_ydata()[0]))
        for ln in ax.get_lines()
        if len(ln.get_xdata()) == 1
    }
    expected = {
        (12, ternary.sigma[12, 0]),
        (41, ternary.sigma[41, 1]),
        (21, ternary.sigma[21, 2]),
        (20, ternary.sigma_mixture[20]),
    }
    assert marks == {(float(x), float(y)) for x, y in expected}
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[0].startswith("fine: min 0.0221 at k = 12")
    assert legend[3].startswith("whole mixture: min 0.0814 at k = 20")


@needs_mpl
def test_figures_need_the_state_history():
    r = simulate(load_scene("binary"), steps=10)
    with pytest.raises(MarkovmixError, match="store_states=True"):
        plot_profiles(r)
    with pytest.raises(MarkovmixError, match="store_states=True"):
        plot_snapshots(r)
    assert isinstance(plot_sigma(r), Figure)  # sigma is always there


@needs_mpl
def test_figures_of_a_scene_and_many_components():
    scene = load_scene(Path(__file__).parent.parent / "examples" / "five_components.json")
    figs = figures(scene, steps=30)
    assert list(figs) == ["profiles", "snapshots", "sigma"]
    assert len(_visible(figs["profiles"])) == scene.n_components
    assert all(isinstance(f, Figure) for f in figs.values())


@pytest.mark.slow
@needs_mpl
def test_save_figures_atomic_and_reproducible(tmp_path, monkeypatch):
    r = simulate(load_scene("binary"), steps=40, store_states=True)
    figs = figures(r)
    out = tmp_path / "new" / "dir"
    paths = save_figures(figs, out, "png")
    assert paths == [out / "profiles.png", out / "snapshots.png", out / "sigma.png"]
    first = [p.read_bytes() for p in paths]
    assert all(b.startswith(PNG_MAGIC) and len(b) > 10_000 for b in first)
    again = save_figures({"sigma": figs["sigma"]}, out, "png")
    assert again[0].read_bytes() == first[2]  # no time stamps: the same bytes
    (svg,) = save_figures({"sigma": figs["sigma"]}, tmp_path, "svg")
    assert svg.read_text().lstrip().startswith("<?xml") and "<svg" in svg.read_text()
    with pytest.raises(MarkovmixError, match="png, svg, pdf"):
        save_figures(figs, tmp_path / "x", "jpg")

    # one figure failing to render writes none of them (the others are rendered first)
    def boom(*a, **k):
        raise RuntimeError("render failed")

    monkeypatch.setattr(figs["sigma"], "savefig", boom)
    failing = {
        "profiles": Figure(figsize=(1, 1)),
        "snapshots": Figure(figsize=(1, 1)),
        "sigma": figs["sigma"],
    }
    with pytest.raises(RuntimeError):
        save_figures(failing, tmp_path / "never", "png")
    assert not (tmp_path / "never").exists()
    with pytest.raises(RuntimeError):
        save_figures(failing, out, "png")
    assert [p.read_bytes() for p in paths] == first
    assert sorted(p.name for p in out.iterdir()) == ["profiles.png", "sigma.png", "snapshots.png"]


# -- markovmix plot -----------------------------------------------------------------


@needs_mpl
def test_cli_plot_writes_three_figures(tmp_path, capsys):
    out = tmp_path / "figs"
    assert (
        main(
            ["plot", "paper-ternary", "--steps", "60", "--output-dir", str(out), "--format", "pdf"]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "optimum after 20 transitions" in text
    assert sorted(p.name for p in out.iterdir()) == ["profiles.pdf", "sigma.pdf", "snapshots.pdf"]
    assert all(p.read_bytes().startswith(b"%PDF") for p in out.iterdir())


@needs_mpl
@pytest.mark.parametrize(
    "argv, msg",
    [
        (["plot", "no-such-scene", "-o", "{d}"], "not a built-in scene"),
        (["plot", "paper-ternary", "-o", "{d}", "--format", "jpg"], "invalid choice"),
        (["plot", "paper-ternary", "-o", "{d}", "--steps", "-3"], "-3 is below 0"),
        (["plot", "paper-ternary"], "--output-dir"),
    ],
)
def test_cli_plot_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, argv, msg):
    d = tmp_path / "figs"
    argv = [a.format(d=d) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    assert msg in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@needs_mpl
def test_cli_plot_output_dir_is_a_file(tmp_path, capsys):
    f = tmp_path / "figs"
    f.write_text("keep me")
    assert main(["plot", "paper-ternary", "-o", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert f.read_text() == "keep me"


@needs_mpl
def test_cli_plot_scene_with_too_long_history(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plotting, "MAX_PLOT_ENTRIES", 100)
    assert main(["plot", "paper-ternary", "-o", str(tmp_path / "f")]) == 2
    assert "fewer --steps" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# -- the core without matplotlib ------------------------------------------------------

_BLOCK = textwrap.dedent("""
    import sys, importlib.abc

    class _Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "matplotlib" or name.startswith("matplotlib."):
                raise ImportError(f"No module named {name!r} (blocked by the test)")
            return None

    sys.meta_path.insert(0, _Block())
""")


def test_core_runs_and_plot_says_how_to_install_without_matplotlib(tmp_path):
    script = _BLOCK + textwrap.dedent(f"""
        import markovmix, markovmix.cli, markovmix.plot
        import markovmix.results.export, markovmix.io.progress
        r = markovmix.simulate(markovmix.load_scene("paper-ternary"))
        assert r.optimum_mixture == 20, r.optimum_mixture
        from markovmix.results.export import write_result
        write_result({str(tmp_path / "r.csv")!r}, markovmix.simulate(
            markovmix.load_scene("binary"), steps=5, store_states=True))
        assert "matplotlib" not in sys.modules
        try:
            markovmix.plot.run.plot_sigma(r)
        except markovmix.MarkovmixError as exc:
            assert 'pip install "markovmix[plot]"' in str(exc), exc
        else:
            raise AssertionError("plot_sigma worked without matplotlib")
        rc = markovmix.cli.main(["run", "paper-ternary", "--steps", "25"])
        assert rc == 0
        sys.exit(markovmix.cli.main(["plot", "paper-ternary", "-o", {str(tmp_path / "figs")!r}]))
    """)
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env
    )
    assert proc.returncode == 2, proc.stderr
    assert 'pip install "markovmix[plot]"' in proc.stderr
    assert "Traceback" not in proc.stderr
    assert "optimum after 20 transitions" in proc.stdout
    assert not (tmp_path / "figs").exists()
    assert (tmp_path / "r.csv").exists() and (tmp_path / "r.sigma.csv").exists()


@needs_mpl
def test_many_cells_get_a_colour_bar_instead_of_a_legend():
    from markovmix import Component, Scene

    m = 30
    state = np.zeros((2, m))
    state[0, :10] = 1
    state[1, 10:] = 1
    scene = Scene(
        name="thirty",
        components=[Component(name="a"), Component(name="b")],
        segregation_rates=[[0, 0.1], [0, 0]],
        dispersion=0.3,
        initial_state=state.tolist(),
        steps=50,
    )
    fig = plot_profiles(simulate(scene, store_states=True))
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(labels) == 2 and labels[0].startswith("mixture optimum")
    cbar_axes = [ax for ax in fig.axes if ax.get_ylabel() == "cell (1 = top)"]
    assert len(cbar_axes) == 1
    assert len([ln for ln in fig.axes[0].get_lines() if len(ln.get_xdata()) > 2]) == m


@needs_mpl
def test_xmax_ends_the_axis_but_keeps_the_data(ternary, timed, tmp_path, capsys):
    fig = plot_profiles(ternary, xmax=120)
    for ax in _visible(fig):
        assert ax.get_xlim() == (0.0, 120.0)
        assert len(ax.get_lines()[0].get_xdata()) == 301  # the data are all there
    assert plot_sigma(timed, xmax=2.5).axes[0].get_xlim() == (0.0, 2.5)  # time units
    with pytest.raises(MarkovmixError, match="xmax"):
        plot_sigma(ternary, xmax=0)
    figs = figures(ternary, xmax=50)
    assert figs["sigma"].axes[0].get_xlim() == (0.0, 50.0)
    assert figs["snapshots"].axes[3].get_title().startswith("asymptote (k = 300)")
    try:
        rc = main(["plot", "paper-ternary", "-o", str(tmp_path / "f"), "--xmax", "-1"])
    except SystemExit as exc:
        rc = exc.code
    assert rc == 2 and "positive" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@needs_mpl
def test_xmax_beyond_the_run_is_clamped_to_its_end(ternary, tmp_path):
    # --xmax 1e308 once spilled matplotlib's overflow warnings from its tick locator
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        figs = figures(ternary, xmax=1e308)
        for fig in figs.values():
            fig.canvas.draw()  # the ticks are computed here
    assert figs["sigma"].axes[0].get_xlim() == (0.0, 300.0)
    assert plot_profiles(ternary, xmax=1e308).axes[0].get_xlim() == (0.0, 300.0)
