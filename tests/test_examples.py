"""Every script in examples/ runs (the Agg backend, a temporary output directory) and shows
what it claims.

Each runs in this process as ``python examples/NAME.py`` would run it (``__main__``, its
arguments in ``sys.argv``, its folder first on ``sys.path``, the working directory a temporary
one), since a new interpreter spent most of each test importing numpy, numba and matplotlib
again; ``test_examples_run_without_figures`` runs two of them in a subprocess exactly as a user
does, so the script boundary (exit status, a fresh interpreter) stays tested."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from markovmix import load_scene, simulate

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CHECKED = {
    "paper_ternary.py",
    "five_components.py",
    "binary_reduction.py",
    "design_paper_experiment.py",
    "fit_physical.py",
    "continuous_operation.py",
    "continuous_channel.py",
    "grid_vessel.py",
    "design_inversion.py",
    "two_stage_schedule.py",
}


def run_example_as_script(name: str, cwd: Path, *args: str) -> str:
    """``python examples/NAME ARGS`` in a new process, as a user runs it; its stdout."""
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def run_example(name: str, cwd: Path, *args: str) -> str:
    """``python examples/NAME ARGS`` run in this process; its stdout.

    What a script run sets up is set up here and undone after: ``__name__ == "__main__"``,
    ``sys.argv``, the script's folder first on ``sys.path``, the working directory, the Agg
    backend; an exit status other than 0 fails as the script's would."""
    try:
        import matplotlib
    except ImportError:
        pass
    else:
        matplotlib.use("Agg")
    argv, path, here = sys.argv[:], sys.path[:], os.getcwd()
    out = io.StringIO()
    sys.argv = [str(EXAMPLES / name), *args]
    sys.path.insert(0, str(EXAMPLES))
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out):
            try:
                runpy.run_path(str(EXAMPLES / name), run_name="__main__")
            except SystemExit as exc:  # sys.exit(main(...)): 0 or None is success
                assert exc.code in (0, None), f"{name} exited {exc.code}:\n{out.getvalue()}"
    finally:
        sys.argv[:], sys.path[:] = argv, path
        os.chdir(here)
        if "matplotlib.pyplot" in sys.modules:
            sys.modules["matplotlib.pyplot"].close("all")
    return out.getvalue()


def _pngs(d: Path, names: list[str]) -> None:
    for n in names:
        data = (d / f"{n}.png").read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, n


@pytest.mark.slow
def test_paper_ternary(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    text = run_example("paper_ternary.py", tmp_path, "--output-dir", str(out))
    assert re.search(r"whole-mixture optimum: 20 transitions", text)
    assert "fine: optimum after 12 transitions" in text
    assert "middle: optimum after 41 transitions" in text
    assert "coarse: optimum after 21 transitions" in text
    _pngs(out, ["profiles", "snapshots", "sigma"])
    header = (out / "paper-ternary.csv").read_text().splitlines()[0]
    assert header == "step,component,cell,fraction"
    sig = np.loadtxt(out / "paper-ternary.sigma.csv", delimiter=",", skiprows=1)
    assert int(sig[np.argmin(sig[:, -1]), 0]) == 20


@pytest.mark.slow
def test_five_components_code_and_json_agree(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    text = run_example("five_components.py", tmp_path, "--output-dir", str(out))
    assert "scene built in code equals the JSON scene: True" in text
    assert "identical results from code and JSON: True" in text
    assert "5 components, 10 cells" in text
    # the printed optimum is the one of the JSON scene, computed here independently
    r = simulate(load_scene(EXAMPLES / "five_components.json"))
    assert f"whole mixture: optimum after {r.optimum_mixture} transitions" in text
    assert f"component optima (transitions): {r.optimum_components}" in text
    assert len(set(r.optimum_components.values()) | {r.optimum_mixture}) > 2  # optima differ
    _pngs(out, ["profiles", "snapshots", "sigma"])


def test_binary_reduction_agrees_to_rounding(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    text = run_example("binary_reduction.py", tmp_path, "--output-dir", str(out))
    m = re.search(r"over all 301 steps and cells: (\S+)", text)
    assert m, text
    assert float(m.group(1)) < 1e-13
    _pngs(out, ["binary_reduction"])
    # the table shows the same column twice
    rows = [ln.split() for ln in text.splitlines() if re.match(r"\s+\d+\s+[\d.]+\s+[\d.]+$", ln)]
    assert len(rows) == 7 and all(r[1] == r[2] for r in rows)


@pytest.mark.slow
def test_fit_physical_recovers_its_truth_and_writes_a_runnable_fit(tmp_path):
    from markovmix import load_physical

    out = tmp_path / "out"
    text = run_example("fit_physical.py", tmp_path, "--output-dir", str(out))
    assert (
        "truth inside the 95 % profile-likelihood intervals: dispersion_coefficient True, "
        "segregation_velocities[0][1] True"
    ) in text
    m = re.search(r"optimum mixing time (\S+) min, 95 % \[(\S+), (\S+)\] min", text)
    assert m and float(m.group(2)) < float(m.group(1)) < float(m.group(3))
    fitted = load_physical(out / "fitted.json")
    assert (fitted.cells, fitted.height, fitted.length_unit) == (20, 10.0, "cm")
    fit = json.loads((out / "fit.json").read_text())
    assert fit["units"]["dispersion_coefficient"] == "cm^2/min"
    assert len(json.loads((out / "manifest.json").read_text())["experiments"]) == 4


def test_examples_run_without_figures(tmp_path):
    # the one test that runs examples as a user does, each in a new interpreter
    for name in ("five_components.py", "binary_reduction.py"):
        text = run_example_as_script(name, tmp_path, "--no-figures")
        assert "wrote" not in text
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", sorted(p.name for p in EXAMPLES.glob("*.py") if p.name not in CHECKED)
)
def test_other_examples_run(tmp_path, name):
    # every example takes --output-dir (the convention of examples/); run as __main__
    run_example(name, tmp_path, "--output-dir", str(tmp_path / "out"))


@pytest.mark.slow
def test_design_paper_experiment(tmp_path):
    pytest.importorskip("matplotlib")
    import markovmix as mm
    from markovmix.scene.physical import paper_experiment

    text = run_example("design_paper_experiment.py", tmp_path, "--output-dir", str(tmp_path))
    fig = tmp_path / "design-paper-experiment.png"
    best = mm.design(paper_experiment(28), repeats=4).best
    assert (
        f"best: {' / '.join(best['order'])} x{best['repeats']}, sigma "
        f"{best['min_mixture']:.4g} at {best['optimum_time']:g} min"
    ) in text
    assert "(200 of 200 draws of dispersion_coefficient valid)" in text
    assert fig.read_bytes().startswith(PNG_MAGIC)


def test_continuous_operation_reaches_each_feed(tmp_path):
    pytest.importorskip("matplotlib")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import continuous_operation as ex
    finally:
        sys.path.remove(str(EXAMPLES))
    text = run_example("continuous_operation.py", tmp_path, "--output-dir", str(tmp_path))
    r = simulate(ex.channel())
    for stage, feed in zip(r.stages, ex.FEEDS):
        fine = r.outflow[stage["start"] : stage["end"], 0]
        k = ex.settling_transitions(fine, feed["fine"])
        # every stage is long enough for the outflow to settle on its feed
        assert k is not None and k < stage["end"] - stage["start"]
        assert np.all(np.abs(fine[k:] - feed["fine"]) <= 0.01)
        assert abs(fine[k - 1] - feed["fine"]) > 0.01
        assert f"within 0.01 of it after {k} transitions" in text
    assert (tmp_path / "continuous_operation.png").read_bytes().startswith(PNG_MAGIC)


def _parse_rows(text: str, n: int) -> list[list[float]]:
    rows = [ln.split() for ln in text.splitlines() if re.match(r"\s*[\d.]+\s+\d+ tr", ln)]
    return [[float(x) for x in r if x != "tr"] for r in rows][:n]


@pytest.mark.slow
def test_continuous_channel_smooths_the_feed_more_at_lower_throughput(tmp_path):
    pytest.importorskip("matplotlib")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import continuous_channel as ex
    finally:
        sys.path.remove(str(EXAMPLES))
    text = run_example("continuous_channel.py", tmp_path, "--output-dir", str(tmp_path))
    rows = _parse_rows(text, len(ex.THROUGHPUTS))
    assert [r[0] for r in rows] == list(ex.THROUGHPUTS)
    for f, row in zip(ex.THROUGHPUTS, rows):  # the table is what simulate gives each scene
        rsd = simulate(ex.channel(f)).outflow_rsd()
        # printed to 4 decimals
        assert row[2:] == [round(rsd[n], 4) for n in ex.FEED]
    for a in range(2, 5):  # slower throughput, longer residence: a smoother outflow
        col = [r[a] for r in rows]
        assert col == sorted(col)
    fed = re.search(r"feed RSD: fine (\S+),", text)
    assert fed and rows[-1][2] < float(fed.group(1)) / 5  # the mixer damps the feeder's noise
    _pngs(tmp_path, ["outflow_rsd", "rtd"])


@pytest.mark.slow
def test_grid_vessel_layers_beat_side_by_side(tmp_path):
    pytest.importorskip("matplotlib")
    text = run_example("grid_vessel.py", tmp_path, "--output-dir", str(tmp_path))
    sys.path.insert(0, str(EXAMPLES))
    try:
        import grid_vessel as ex
    finally:
        sys.path.remove(str(EXAMPLES))
    layers, side = simulate(ex.vessel("layers")), simulate(ex.vessel("side by side"))
    for name, r in (("layers", layers), ("side by side", side)):
        k = r.optimum_mixture
        assert f"{name}: whole-mixture optimum after {k} transitions, sigma " in text
        assert f"sigma {r.sigma_mixture[k]:.4g}" in text
    assert layers.sigma_mixture.min() < side.sigma_mixture.min() / 5
    m = re.search(r"one-column chain: max \|sigma difference\| (\S+)", text)
    assert m and float(m.group(1)) < 1e-15
    _pngs(tmp_path, ["vessel_sigma", "vessel_maps"])


@pytest.mark.slow
def test_design_inversion_finds_the_best_single_inversion(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    text = run_example("design_inversion.py", tmp_path, "--output-dir", str(out))
    # the times printed are those of an exact search, redone here by brute force: every
    # inversion time simulated alone. The brute force runs on numba (on numpy it was most of
    # this test's time): the backends agree to 6e-17 on these 602 runs, and the best time
    # beats the runner-up by 9e-3 (binary) and 6.7e-6 (paper-ternary), so the time and the
    # four printed digits are those numpy gives (the backends' agreement: test_engine.py)
    from markovmix.studies.design import inverted_at

    for name in ("binary", "paper-ternary"):
        scene = load_scene(name)
        best = min(
            (float(simulate(inverted_at(scene, [t]), backend="numba").sigma_mixture.min()), t)
            for t in range(scene.steps + 1)
        )
        assert f"{name}: without inversion" in text
        assert f"turned over after {best[1]}: {best[0]:.4g}" in text
    assert text.count("the best scene run again gives the same numbers: True") == 2
    _pngs(out, ["design-inversion"])


def test_two_stage_schedule_sweeps_its_stages(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    text = run_example("two_stage_schedule.py", tmp_path, "--output-dir", str(out))
    assert "is its edited scene simulated: True" in text
    assert len(re.findall(r"^ +\d+, 0\.\d\d: ", text, flags=re.M)) == 10
    _pngs(out, ["two-stage-schedule"])
