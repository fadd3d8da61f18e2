"""Measures, optima, specs and depth from the command line: the JSON contract, the
summary, the figures, and bad input that exits 2 and writes nothing."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import markovmix as mm
from markovmix.cli import main
from markovmix.scene.physical import paper_experiment

README = Path(__file__).resolve().parents[1] / "README.md"


def test_run_json_with_measure_spec_and_physical_time(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "run",
                "paper-experiment",
                "--measure",
                "rsd",
                "--tolerance",
                "0.1",
                "--spec",
                "fine=0.6,middle=0.6,coarse=0.3",
                "--output",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert (
        "spec on rsd (fine <= 0.6, middle <= 0.6, coarse <= 0.3): met during 11-18 "
        "(1.1-1.8 min)" in text
    )
    assert "compromise: after 16 transitions (1.6 min)" in text
    data = json.loads(out.read_text())
    r = mm.simulate(mm.load_scene("paper-experiment"))
    q = r.measure("rsd", tolerance=0.1, spec={"fine": 0.6, "middle": 0.6, "coarse": 0.3})
    assert data["measure"] == "rsd" and data["tolerance"] == 0.1
    np.testing.assert_array_equal(data["measure_values"], q.values)
    np.testing.assert_array_equal(data["measure_mixture"], q.mixture)
    assert np.array(data["measure_values"]).shape == (101, 3)
    assert (
        data["optimum"]
        == q.optimum
        == {"mixture": 14, "components": {"fine": 12, "middle": 38, "coarse": 20}}
    )
    d = data["optimum_details"]
    assert set(d) == {"mixture", "components"}
    assert set(d["components"]) == {"fine", "middle", "coarse"}
    for D in [d["mixture"], *d["components"].values()]:
        assert set(D) == {"global", "first_local", "window", "at_end"}
        assert D["window"][0] <= D["global"] <= D["window"][1]
    assert data["spec_windows"] == [[11, 18]]
    assert data["compromise"] == 16 and data["compromise_time"] == pytest.approx(1.6)
    # the sigma curves and their keys are as before
    np.testing.assert_array_equal(data["sigma"], r.sigma)
    assert data["depth"] == pytest.approx([0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5])
    assert data["length_unit"] == "cm"


def test_physical_scene_file_keeps_its_geometry(tmp_path):
    f = tmp_path / "phys.json"
    f.write_text(paper_experiment(cells=14).to_json())
    out = tmp_path / "r.json"
    assert main(["run", str(f), "--quiet", "--output", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["length_unit"] == "cm" and data["time_unit"] == "min"
    np.testing.assert_allclose(data["depth"], (np.arange(14) + 0.5) * 0.5)


def test_weights_give_a_weighted_compromise(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "run",
                "paper-ternary",
                "--steps",
                "100",
                "--weights",
                "coarse=1",
                "--output",
                str(out),
            ]
        )
        == 0
    )
    assert "weighted compromise (coarse 1): after 21 transitions" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["compromise"] == 21 and "spec_windows" not in data
    assert "compromise_time" not in data  # no transition duration


def test_short_run_says_run_longer(capsys):
    assert main(["run", "paper-ternary", "--steps", "8"]) == 0
    text = capsys.readouterr().out
    assert "whole mixture: optimum after 8 transitions" in text
    assert "still improving at the end of the run: run longer" in text


@pytest.mark.parametrize(
    "args, words",
    [
        (["--measure", "homogeneity"], ["--measure", "'homogeneity'", "sigma", "lacey"]),
        (["--spec", "fine"], ["--spec", "'fine'", "NAME=VALUE", "fine=0.05"]),
        (["--spec", "fine=abc"], ["--spec", "'abc'", "not a number"]),
        (["--spec", "dust=0.1"], ["--spec", "'dust'", "the components are ['fine', 'middle'"]),
        (["--spec", "fine=-1"], ["--spec", "threshold of fine is -1", "> 0"]),
        (["--spec", "fine=0.1,fine=0.2"], ["--spec", "fine is given twice"]),
        (["--weights", "fine=-2"], ["--weights", "weight of fine is -2", ">= 0"]),
        (["--weights", "fine=0"], ["--weights", "every weight is 0"]),
        (["--tolerance", "1.5"], ["--tolerance", "1.5", "[0, 1)", "0.05"]),
        (["--tolerance", "five"], ["--tolerance", "'five'", "0.05"]),
        (["--particles", "1"], ["--particles", "1", "> 1"]),
        (["--particles", "50"], ["--particles 50", "--measure lacey"]),
        (["--spec", "fine=0.1", "--weights", "fine=1"], ["--spec and --weights", "only one"]),
    ],
)
@pytest.mark.parametrize("cmd", ["run", "plot"])
def test_bad_measure_options_exit_2_and_write_nothing(tmp_path, capsys, args, words, cmd):
    out = tmp_path / ("r.json" if cmd == "run" else "figs")
    where = ["--output", str(out)] if cmd == "run" else ["-o", str(out)]
    try:
        rc = main([cmd, "paper-ternary", "--steps", "5", *where, *args])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.slow
def test_plot_depth_at_times_and_measure(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    assert (
        main(
            [
                "plot",
                "paper-experiment",
                "-o",
                str(out),
                "--times",
                "1,2,5",
                "--measure",
                "intensity",
                "--spec",
                "fine=0.2,coarse=0.2",
            ]
        )
        == 0
    )
    names = sorted(p.name for p in out.iterdir())
    assert names == ["depth.png", "profiles.png", "sigma.png", "snapshots.png"]
    text = capsys.readouterr().out
    assert "spec on intensity (fine <= 0.2, coarse <= 0.2)" in text
    assert f"wrote {out / 'depth.png'}" in text


@pytest.mark.parametrize(
    "times, words",
    [
        ("1,x", ["--times", "'x'", "1,2,5"]),
        ("-1", ["--times", "-1", ">= 0"]),
        ("2,50", ["--times", "50", "after the end", "10 min"]),
    ],
)
def test_plot_bad_times(tmp_path, capsys, times, words):
    out = tmp_path / "figs"
    try:
        rc = main(["plot", "paper-experiment", "-o", str(out), "--times", times])
    except SystemExit as exc:
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err
    assert not out.exists()


@pytest.mark.parametrize("doc", [README, README.parent / "docs" / "validation.md"])
def test_printed_example_output_is_what_the_cli_prints(capsys, doc):
    m = re.search(r"`markovmix run paper-ternary` prints:\n\n```\n(.*?)```", doc.read_text(), re.S)
    assert m, f"{doc.name} lost its example"
    assert main(["run", "paper-ternary"]) == 0
    assert capsys.readouterr().out == m.group(1)


def test_usage_example_output_is_what_the_cli_prints(capsys):
    usage = (README.parent / "docs" / "usage.md").read_text()
    m = re.search(r"```\n\$ markovmix (run paper-experiment [^\n]*)\n(.*?)```", usage, re.S)
    assert m, "usage.md lost its example"
    assert main(m.group(1).split()) == 0
    assert capsys.readouterr().out == m.group(2)


@pytest.mark.parametrize("cmd", ["run", "plot"])
def test_help_lists_the_measure_options(cmd, capsys):
    with pytest.raises(SystemExit) as info:
        main([cmd, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--measure", "--tolerance", "--spec", "--weights", "--particles"):
        assert opt in text
    assert ("--times" in text) == (cmd == "plot")
