"""The command line as a user runs it: outputs, and bad input that exits 2 and writes nothing."""

import json
import subprocess
import sys

import numpy as np
import pytest

import markovmix as mm
from markovmix.cli import main


def test_run_prints_summary_and_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["run", "paper-ternary", "--steps", "60", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "optimum after 20 transitions" in text
    data = json.loads(out.read_text())
    assert set(data) == {
        "kind",
        "status",
        "message",
        "scene",
        "steps",
        "components",
        "sigma",
        "sigma_mixture",
        "optimum",
        "final_state",
        "backend",
        "measure",
        "measure_values",
        "measure_mixture",
        "optimum_details",
        "tolerance",
    }
    assert data["backend"] in ("numpy", "numba")
    assert (data["kind"], data["status"], data["message"]) == ("chain run", "ok", "")
    assert data["measure"] == "sigma"
    assert data["measure_values"] == data["sigma"]  # the default measure is the paper's sigma
    assert data["scene"] == "paper-ternary" and data["steps"] == 60
    assert data["components"] == ["fine", "middle", "coarse"]
    assert np.array(data["sigma"]).shape == (61, 3)
    assert len(data["sigma_mixture"]) == 61
    assert np.array(data["final_state"]).shape == (3, 7)
    assert data["optimum"]["mixture"] == 20
    assert set(data["optimum"]["components"]) == {"fine", "middle", "coarse"}
    r = mm.simulate(mm.load_scene("paper-ternary"), steps=60)
    np.testing.assert_array_equal(np.array(data["sigma"]), r.sigma)


def test_run_states_on_request(tmp_path):
    out = tmp_path / "r.json"
    assert main(["run", "binary", "--steps", "5", "--states", "--output", str(out)]) == 0
    states = np.array(json.loads(out.read_text())["states"])
    assert states.shape == (6, 2, 7)
    np.testing.assert_array_equal(states[0], np.array(mm.load_scene("binary").initial_state))


def test_validate_and_schema(capsys):
    assert main(["validate", "paper-experiment"]) == 0
    assert "valid" in capsys.readouterr().out
    assert main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out)["title"] == "Scene"


def bad_scene(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(
        json.dumps(
            {
                "components": [{"name": "a"}, {"name": "b"}],
                "segregation_rates": [[0, 0.2], [0.3, 0]],
                "dispersion": 0.2,
                "initial_state": [[1, 0.4], [0, 0.4]],
                "steps": 10,
            }
        )
    )
    return f


@pytest.mark.parametrize("cmd", ["run", "validate"])
def test_bad_scene_exits_2_with_all_problems(tmp_path, capsys, cmd):
    out = tmp_path / "o.json"
    args = [cmd, str(bad_scene(tmp_path))] + (["--output", str(out)] if cmd == "run" else [])
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "2 problem(s)" in err
    assert "segregation_rates: [1][0] (b into a) is 0.3" in err and "order" in err
    assert "initial_state: cell 2 (column [1])" in err and "0.8" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_failure_leaves_existing_output_untouched(tmp_path):
    out = tmp_path / "o.json"
    out.write_text("precious")
    assert main(["run", str(bad_scene(tmp_path)), "--output", str(out)]) == 2
    assert out.read_text() == "precious"


@pytest.mark.parametrize(
    "args, text",
    [
        (["run", "no-such-scene"], "no such file"),
        (["run", "paper-ternary", "--output", "/nonexistent-dir/x.json"], "does not exist"),
        (["run", "paper-ternary", "--output", "x.txt"], "unknown extension"),
    ],
)
def test_error_paths(args, text, capsys):
    assert main(args) == 2
    assert text in capsys.readouterr().err


@pytest.mark.parametrize(
    "args",
    [
        ["run", "paper-ternary", "--steps", "-1"],
        ["run", "paper-ternary", "--steps", "ten"],
        ["run", "paper-ternary", "--substeps", "0"],
        ["frobnicate"],
    ],
)
def test_argument_errors_exit_2(args, capsys):
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, prog, text",
    [
        (["sweep", "paper-experiment", "--vary", "dispersion=nan,0.2"], "markovmix sweep", "nan"),
        (["run", "paper-ternary", "--steps", "ten"], "markovmix run", "'ten'"),
        (["design", "paper-experiment", "--frobnicate"], "markovmix", "--frobnicate"),
        (["frobnicate"], "markovmix", "frobnicate"),
    ],
)
def test_argument_errors_are_one_line_and_a_pointer_to_help(args, prog, text, capsys):
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    first, hint = captured.err.splitlines()  # exactly two lines: no usage block
    assert first.startswith(f"{prog}: error: ") and text in first
    assert hint == f"({prog} --help shows the options)"


@pytest.mark.parametrize(
    "args, option, name",
    [
        (["sweep", "paper-experiment", "--vary", "dispersion=0.2", "-o"], "--output", "table.csv"),
        (["design", "paper-experiment", "-o"], "--output", "designs.json"),
        (["design", "paper-experiment", "--scene-output"], "--scene-output", "best.json"),
        (["design", "paper-experiment", "--figure"], "--figure", "designs.png"),
        (["run", "paper-ternary", "--output"], "--output", "result.json"),
        (["steady", "paper-ternary", "--output"], "--output", "steady.json"),
    ],
)
def test_an_output_that_is_a_directory_is_named_so_with_a_file_to_give(
    tmp_path, capsys, args, option, name
):
    target = tmp_path / "adir"
    target.mkdir()
    assert main([*args, str(target)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"markovmix: error: {option} {target}: is a directory; give a file name, "
        f"e.g. {target / name}\n"
    )
    assert list(target.iterdir()) == []


def test_console_script_end_to_end(tmp_path):
    """What the README tells a user to run, as a real process."""
    proc = subprocess.run(
        [sys.executable, "-m", "markovmix", "run", "paper-ternary"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "whole mixture: optimum after 20 transitions" in proc.stdout
    proc = subprocess.run(
        [sys.executable, "-m", "markovmix", "run", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "no such file" in proc.stderr


# -- markovmix converge ---------------------------------------------------------------


def _without_seconds(study: dict) -> dict:
    """A study's JSON without the wall times of its levels (the one thing two runs differ in)."""
    return {
        **study,
        "levels": [{k: v for k, v in lv.items() if k != "seconds"} for lv in study["levels"]],
    }


def test_converge_prints_and_writes_the_library_study(tmp_path, capsys):
    out = tmp_path / "c.json"
    argv = ["converge", "--levels", "7,14,28", "--times", "1,2", "--backend", "numpy"]
    assert main([*argv, "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    study = mm.convergence_study(levels=(7, 14, 28), times=(1.0, 2.0), backend="numpy")
    data = json.loads(out.read_text())
    assert data["kind"] == "convergence study" and data["status"] == "ok"
    # the same numbers bit for bit: one backend, one engine, the same levels
    assert _without_seconds(data) == _without_seconds(study.to_dict())
    # the printed tables are the library's, but for the run-time column
    ours, theirs = (
        printed.split("\nwrote ")[0].strip().splitlines(),
        study.to_markdown().splitlines(),
    )
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        assert a.rsplit("|", 2)[0] == b.rsplit("|", 2)[0] or a == b
    assert printed.strip().endswith(f"wrote {out}")


def test_converge_writes_the_printed_tables_as_markdown(tmp_path, capsys):
    out = tmp_path / "c.md"
    assert main(["converge", "--levels", "7,14,28", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(out.read_text())
    assert "| Richardson |" in out.read_text()


@pytest.mark.slow
def test_converge_defaults_are_the_papers_experiment_at_7_to_112_cells(tmp_path, capsys):
    """The default scene is the paper's experiment in physical units (a physical scene file
    of it gives the same study), its levels 7..112 and its profile times 1, 2, 5, 10 min."""
    scene = tmp_path / "bed.json"
    scene.write_text(mm.paper_experiment(7).to_json())
    outs = []
    # on numba: the backend is not what is compared (the three runs share it), and the 112-cell
    # level's 25600 transitions took 3 times as long on numpy (5.0 against 1.9 s of CPU a run)
    for source in ([], ["paper-experiment"], [str(scene)]):
        out = tmp_path / f"c{len(outs)}.json"
        assert main(["converge", *source, "--backend", "numba", "--output", str(out)]) == 0
        outs.append(_without_seconds(json.loads(out.read_text())))
    capsys.readouterr()
    assert outs[0] == outs[1] == outs[2]
    assert [lv["cells"] for lv in outs[0]["levels"]] == [7, 14, 28, 56, 112]
    assert outs[0]["times"] == [1.0, 2.0, 5.0, 10.0]


def test_converge_runs_the_continuous_model_with_its_solver_options(tmp_path, capsys):
    out = tmp_path / "c.json"
    argv = ["converge", "--model", "continuous", "--integrator", "LSODA", "--scheme", "muscl"]
    argv += ["--rtol", "1e-6", "--atol", "1e-9", "--levels", "7,14,28", "--times", "2"]
    assert main([*argv, "--coarse", "7", "--output", str(out)]) == 0
    assert "| LSODA, muscl |" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert (data["model"], data["integrator"], data["scheme"], data["order"]) == (
        "continuous",
        "LSODA",
        "muscl",
        2.0,
    )
    assert [lv["steps"] for lv in data["levels"]] == [None] * 3  # the ODE has no transitions


@pytest.mark.parametrize(
    "args, text",
    [
        (["paper-ternary"], "is a chain scene (no height)"),
        (["--levels", "7,14,21"], "each twice the previous"),
        (["--levels", "7,x,28"], "'x' is not a whole number"),
        (["--times", "nan"], "nan is not a time >= 0"),
        (["--times", "1,1"], "give each profile time once"),
        (["--times", "0"], "give profile times > 0"),
        (["--times", "11"], "11 is after the end of the scene (duration 10 min)"),
        (["--coarse", "3"], "not a multiple of the 3 coarse layers"),
        (["--coarse", "8"], "more layers than the 7 cells of the first level"),
        (["--rtol", "1e-6"], "--rtol is used only with --model continuous"),
        (["--integrator", "Radau"], "--integrator is used only with --model continuous"),
        (["--model", "continuous", "--backend", "numba"], "--backend is used only with"),
        (["--model", "continuous", "--rtol", "1e-20"], "outside [2.2e-14, 1)"),
        (["--model", "continuous", "--atol", "0"], "0 is not a positive finite number"),
        (["--scheme", "muscl"], "with model 'chain': the chain is its own scheme"),
        (["--scheme", "weno"], "invalid choice: 'weno'"),
    ],
)
def test_converge_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, args, text):
    from cli_run import run_cli

    out = tmp_path / "c.json"
    rc, stdout, err = run_cli(["converge", *args, "--output", out])
    assert rc == 2 and stdout == "" and "Traceback" not in err
    assert text in err.splitlines()[0], err  # one line (argparse adds its pointer to --help)
    assert not out.exists()
