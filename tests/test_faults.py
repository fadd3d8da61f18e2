"""Hostile use: every kind of fault ends in exit 2 and a short message (or, for a bug,
exit 1 and one line), never a traceback, a hang, a wrong answer or a damaged file.

The classes, each with its own section below: the error boundary of every command;
paths (too long, not permitted, special files); writes (failures, signals, racing
writers, outputs that name an input, extensions); resources (memory, error output,
validator cost); physical conversions; the Python API.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli as _cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

import markovmix as mm
from markovmix.cli import app as cli
from markovmix.errors import (
    MAX_LINE_CHARS,
    MAX_PROBLEMS,
    DataError,
    FitError,
    PhysicalSceneError,
    ResourceError,
)
from markovmix.fitting.chain import fit
from markovmix.fitting.data import load_measurements
from markovmix.io import limits
from markovmix.io.atomic import atomic_write, atomic_write_many
from markovmix.scene import spec
from markovmix.scene.physical import PhysicalScene, paper_experiment

# -- helpers ------------------------------------------------------------------------


def _bad_input(argv, *texts: str) -> str:
    rc, _, err = _cli(argv)
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.startswith("markovmix: error:") or ": error:" in err, err
    for t in texts:
        assert t.lower() in err.lower(), err
    return err


def _subcommands() -> list[str]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


@pytest.fixture
def files(tmp_path):
    """A scene file, a measurement file for it and an output directory."""
    scene = tmp_path / "scene.json"
    scene.write_text(mm.load_scene("binary").to_json())
    r = mm.simulate(mm.load_scene("binary"), steps=20, store_states=True)
    rows = ["step,component,cell,fraction"] + [
        f"{k},{name},{j + 1},{float(r.states[k, a, j])!r}"
        for k in (5, 20)
        for a, name in enumerate(r.components)
        for j in range(7)
    ]
    data = tmp_path / "data.csv"
    data.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out"
    out.mkdir()
    # a continuous mixer (for rtd) beside the scene, where "<in:flow>" finds it
    mixer = mm.load_scene("binary").model_dump(exclude_none=True)
    names = [c["name"] for c in mixer["components"]]
    mixer.update(columns=3, flow={"throughput": 0.3, "feed": {names[0]: 0.5, names[1]: 0.5}})
    (tmp_path / "flow.json").write_text(mm.Scene.model_validate(mixer).to_json())
    return scene, data, out


def _valid_args(cmd: str, scene: Path, data: Path, out: Path) -> list:
    """A valid invocation of each command, with every output option it has."""
    return {
        "run": ["run", scene, "--steps", 5, "--output", out / "r.json", "-q"],
        "plot": ["plot", scene, "--steps", 5, "--output-dir", out / "figs", "-q"],
        "validate": ["validate", scene],
        "schema": ["schema"],
        "compile": ["compile", "--check"],
        "rtd": [
            "rtd",
            scene.parent / "flow.json",
            "--steps",
            20,
            "--output",
            out / "rtd.json",
            "-q",
        ],
        "steady": ["steady", scene, "--output", out / "s.json"],
        # the paper's experiment (the default scene): the fixture's scene has no physics
        "converge": [
            "converge",
            "--levels",
            "7,14,28",
            "--times",
            "1,2",
            "--output",
            out / "c.json",
        ],
        "fit": [
            "fit",
            scene,
            data,
            "--free",
            "dispersion",
            "--output",
            out / "f.json",
            "--scene-output",
            out / "fs.json",
        ],
        "sweep": ["sweep", scene, "--vary", "dispersion=0.1,0.2", "--output", out / "t.csv", "-q"],
        "design": [
            "design",
            scene,
            "--repeats",
            2,
            "--output",
            out / "d.json",
            "--scene-output",
            out / "b.json",
            "-q",
        ],
    }[cmd]


def test_every_command_has_probes(files):
    """A new command must be added to the tables here, and so to every probe below."""
    for cmd in _subcommands():
        _valid_args(cmd, *files)


# -- 1. one error boundary for every command ------------------------------------------


def _validation_error() -> ValidationError:
    try:
        mm.Scene.model_validate({})
    except ValidationError as exc:
        return exc
    raise AssertionError("an empty scene must not validate")


FAULTS = [
    (mm.MarkovmixError("dispersion is 2; give 0 <= d <= 0.5"), 2, "dispersion is 2"),
    (_validation_error(), 2, "Field required"),
    (OSError(errno.ENAMETOOLONG, "File name too long", "x" * 300), 2, "File name too long"),
    (PermissionError(errno.EACCES, "Permission denied", "/root/x.json"), 2, "Permission denied"),
    (OSError(errno.ENOSPC, "No space left on device", "r.json"), 2, "No space left"),
    (MemoryError(), 2, "not enough memory"),
    (OverflowError("cannot convert float infinity to integer"), 2, "out of range"),
    (ZeroDivisionError("float division by zero"), 2, "out of range"),
    (ResourceError("not enough memory: 10 GB"), 2, "10 GB"),
    (RuntimeError("boom\nsecond line"), 1, "internal error: RuntimeError: boom second line"),
    (KeyError("state"), 1, "internal error: KeyError"),
]


@pytest.mark.parametrize("cmd", _subcommands())
@pytest.mark.parametrize("exc, status, text", FAULTS, ids=[type(f[0]).__name__ for f in FAULTS])
def test_boundary_maps_every_failure_of_every_command(monkeypatch, files, cmd, exc, status, text):
    real = cli.build_parser

    def raising(args):
        raise exc

    def build(command=None):
        p = real(command)
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        for sp in sub.choices.values():
            sp.set_defaults(func=raising)
        return p

    monkeypatch.setattr(cli, "build_parser", build)
    argv = _valid_args(cmd, *files)
    rc, _, err = _cli(argv)
    assert rc == status
    assert "Traceback" not in err and err.startswith("markovmix: error: ")
    assert text in err
    if status == 1:
        assert err.count("\n") == 1 and "--debug" in err  # one line, and how to see more
        rc, _, err = _cli(["--debug", *argv])
        assert rc == 1 and "Traceback" in err and text in err
        rc, _, err = _cli([*argv, "--debug"])  # also after the command
        assert rc == 1 and "Traceback" in err


def test_error_output_is_capped_in_lines_and_length(monkeypatch, files):
    monkeypatch.setattr(
        cli,
        "_cmd_validate",
        lambda args: (_ for _ in ()).throw(mm.MarkovmixError("x" * 10**6 + "\n" + "y\n" * 10**5)),
    )
    real = cli.build_parser

    def build(command=None):
        p = real(command)
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices["validate"].set_defaults(func=cli._cmd_validate)
        return p

    monkeypatch.setattr(cli, "build_parser", build)
    rc, _, err = _cli(["validate", files[0]])
    assert rc == 2
    lines = err.splitlines()
    assert len(lines) <= MAX_PROBLEMS + 6 and "more lines" in lines[-1]
    assert max(map(len, lines)) <= MAX_LINE_CHARS + 40


# the slots of each command that take a path or a number, for the fuzz below; each slot
# names its valid value, used half of the time so that the fuzz also reaches deep paths
SLOTS = {
    "run": ["run", "<in:scene>", "--steps", "<num:3>", "--output", "<out:r.json>", "-q"],
    "plot": [
        "plot",
        "<in:scene>",
        "--steps",
        "<num:3>",
        "-o",
        "<out:figs>",
        "--format",
        "svg",
        "-q",
    ],
    "validate": ["validate", "<in:scene>"],
    "schema": ["schema", "--physical"],
    "compile": ["compile", "--check", "--serial-only"],
    "rtd": [
        "rtd",
        "<in:flow>",
        "--steps",
        "<num:20>",
        "--pulse",
        "<num:2>",
        "--feed-sd",
        "fine=<num:0.01>",
        "--vrr-steps",
        "<num:50>",
        "--output",
        "<out:rtd.json>",
        "-q",
    ],
    "steady": [
        "steady",
        "<in:scene>",
        "--output",
        "<out:s.json>",
        "--substeps",
        "<num:1>",
        "--model",
        "continuous",
        "--scheme",
        "muscl",
    ],
    "converge": [
        "converge",
        "--levels",
        "<num:7>,14,28",
        "--times",
        "<num:1>,2",
        "--coarse",
        "<num:7>",
        "--output",
        "<out:c.json>",
        "--backend",
        "numpy",
    ],
    "fit": [
        "fit",
        "<in:scene>",
        "<in:data>",
        "--free",
        "dispersion",
        "--output",
        "<out:f.json>",
        "--bound",
        "dispersion=0,<num:0.3>",
        "--scene-output",
        "<out:fs.json>",
    ],
    "sweep": [
        "sweep",
        "<in:scene>",
        "--vary",
        "dispersion=0.1:0.3:<num:3>",
        "--output",
        "<out:t.csv>",
        "--chunk",
        "<num:2>",
        "-q",
    ],
    "design": [
        "design",
        "<in:scene>",
        "--repeats",
        "<num:2>",
        "--output",
        "<out:d.json>",
        "--scene-output",
        "<out:b.json>",
        "-q",
    ],
}


def _hostile_paths(scene: Path, data: Path, out: Path) -> list[str]:
    return [
        str(scene),
        str(data),
        "",
        "/",
        "/dev/zero",
        "/dev/null",
        str(out / "fifo"),
        str(out / LONG),
        str(out / (LONG + ".json")),
        "/proc/self/mem",
        str(out),
        str(out / "a\0b.json"),
        str(out / "missing" / "x.json"),
        str(scene / "x.json"),
        str(out / "r.json"),
        str(out / "r.csv"),
        str(out / "r.npz"),
        str(out / "f.svg"),
        "paper-ternary",
        "../" * 2000 + "x.json",
        str(out / "\udcff.json"),
    ]


NUMBERS = ["0", "3", "-1", "nan", "inf", "", "auto", "9" * 400, str(10**18), "1e-320"]


def _fill(slot: str, pick: int, scene: Path, data: Path, out: Path) -> str:
    if "<" not in slot:
        return slot
    head, _, rest = slot.partition("<")
    kind, _, valid = rest.rstrip(">").partition(":")
    if pick % 2 == 0:
        value = (
            {"scene": str(scene), "data": str(data), "flow": str(scene.parent / "flow.json")}.get(
                valid, str(out / valid)
            )
            if kind != "num"
            else valid
        )
    else:
        ins = _hostile_paths(scene, data, out)
        pool = {"in": ins, "out": ins[2:], "num": NUMBERS}[kind]  # another command may
        value = pool[pick // 2 % len(pool)]  # legitimately replace the scene; these may not
    return head + value


_FUZZ_PASSED: set[tuple[str, ...]] = set()


@pytest.mark.slow
@settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    cmd=st.sampled_from(sorted(SLOTS)),
    picks=st.lists(st.integers(0, 10**6), min_size=10, max_size=10),
)
def test_fuzz_hostile_paths_and_numbers_in_every_slot(files, cmd, picks):
    scene, data, out = files
    if hasattr(os, "mkfifo") and not (out / "fifo").exists():
        os.mkfifo(out / "fifo")
    argv = [_fill(slot, pick, *files) for slot, pick in zip(SLOTS[cmd], picks)]
    # picks that fill every slot validly give one command line whatever their values, and
    # hypothesis draws such picks often: a command line that already passed here is not
    # run again (a valid plot costs seconds, and one draw ran the same one eleven times;
    # a failing one is never skipped, so hypothesis can replay it)
    if tuple(argv) in _FUZZ_PASSED:
        return
    precious = scene.read_bytes(), data.read_bytes()
    here = os.getcwd()
    os.chdir(out)  # relative hostile paths ("paper-ternary") then land in the scratch directory
    try:
        with _no_hang(60):
            rc, _, err = _cli(argv)
    finally:
        os.chdir(here)
    assert rc in (0, 2), err
    assert "Traceback" not in err
    assert rc == 0 or err.strip()
    assert (scene.read_bytes(), data.read_bytes()) == precious, "an input was overwritten"
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")], "a temporary was left"
    _FUZZ_PASSED.add(tuple(argv))


def test_every_command_has_fuzz_slots():
    assert sorted(SLOTS) == _subcommands()


# -- 2. paths: too long, not permitted, special files ----------------------------------

LONG = "d" * 300  # longer than a file name may be (255)


def _path_probes(scene, data, out):
    """(argv, text in the message) for bad paths in every path argument of every command."""
    long_in = out / (LONG + ".json")
    long_out = out / (LONG + ".json")
    nul = str(out / "a\0b.json")
    under_file = scene / "x.json"  # a path through a regular file: ENOTDIR
    probes = []
    for bad, text in [
        (long_in, "File name too long"),
        (nul, "null"),
        (under_file, "Not a directory"),
    ]:
        probes += [
            (["run", bad], text),
            (["plot", bad, "-o", out / "f"], text),
            (["validate", bad], text),
            (["steady", bad], text),
            (["converge", bad], text),
            (["rtd", bad], text),
            (["fit", bad, data], text),
            (["fit", scene, bad], text),
            (["sweep", bad, "--vary", "dispersion=0.1"], text),
            (["design", bad], text),
        ]
    for bad, text in [
        (long_out, "File name too long"),
        (nul, "null"),
        (under_file, "Not a directory"),
    ]:
        probes += [
            (["run", scene, "--output", bad], text),
            (["steady", scene, "--output", bad], text),
            (["converge", "--output", bad], text),
            (["rtd", scene.parent / "flow.json", "--output", bad], text),
            (["rtd", scene.parent / "flow.json", "--figure", str(bad)[:-5] + ".png"], text),
            (["fit", scene, data, "--output", bad], text),
            (["fit", scene, data, "--scene-output", bad], text),
            (["fit", scene, data, "--plot", str(bad)[:-5] + ".png"], text),
            (["sweep", scene, "--vary", "dispersion=0.1", "--output", bad], text),
            (["design", scene, "--output", bad], text),
            (["design", scene, "--scene-output", bad], text),
            (["design", scene, "--figure", str(bad)[:-5] + ".png"], text),
        ]
    probes += [
        (["plot", scene, "-o", out / LONG], "File name too long"),
        (["plot", scene, "-o", nul], "null"),
    ]
    # an empty path would otherwise read as "not given" (nothing written) or as the cwd
    empty = "the path is empty"
    probes += [
        (["run", scene, "--output", ""], empty),
        (["plot", scene, "-o", ""], empty),
        (["steady", scene, "--output", ""], empty),
        (["converge", "--output", ""], empty),
        (["rtd", scene.parent / "flow.json", "--output", ""], empty),
        (["rtd", scene.parent / "flow.json", "--figure", ""], empty),
        (["fit", scene, data, "--output", ""], empty),
        (["fit", scene, data, "--scene-output", ""], empty),
        (["fit", scene, data, "--plot", ""], empty),
        (["sweep", scene, "--vary", "dispersion=0.1", "--output", ""], empty),
        (["design", scene, "--output", ""], empty),
        (["design", scene, "--scene-output", ""], empty),
        (["design", scene, "--figure", ""], empty),
    ]
    return probes


def test_bad_paths_in_every_path_argument_exit_2(files):
    scene, data, out = files
    probes = _path_probes(*files)
    covered = {argv[0] for argv, _ in probes}
    assert covered == set(_subcommands()) - {"schema", "compile"}  # they take no path
    for argv, text in probes:
        _bad_input(argv, text)
    assert sorted(p.name for p in out.iterdir()) == [], "nothing written on bad input"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_and_unreadable_paths_exit_2(files):
    scene, data, out = files
    locked = out / "locked"
    locked.mkdir()
    secret = out / "secret.csv"
    secret.write_text(data.read_text())
    os.chmod(locked, 0o500)
    os.chmod(secret, 0)
    try:
        _bad_input(["run", scene, "--output", locked / "r.json"], "not writable")
        _bad_input(["steady", scene, "--output", locked / "r.json"], "not writable")
        _bad_input(["fit", scene, secret], "Permission denied")
    finally:
        os.chmod(locked, 0o700)
        os.chmod(secret, 0o600)


@contextlib.contextmanager
def _no_hang(seconds: int = 10):
    """Fail instead of hanging the suite (a FIFO read would block for ever)."""

    def alarm(signum, frame):
        raise AssertionError(f"hung for {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fit_data_fifo_and_device_are_refused_without_reading(files):
    scene, data, out = files
    fifo = out / "data.csv"
    os.mkfifo(fifo)
    with _no_hang():
        _bad_input(["fit", scene, fifo], "not a regular file")
        _bad_input(["fit", scene, "/dev/zero"], "not a regular file")
        _bad_input(["fit", scene, out], "is a directory")
        _bad_input(["run", fifo], "not a regular file")
    s = mm.load_scene(scene)
    with _no_hang(), pytest.raises(DataError, match="not a regular file"):
        load_measurements("/dev/zero", s)


def test_fit_data_size_is_capped(files, monkeypatch):
    scene, data, _ = files
    import markovmix.fitting.data as data_module

    monkeypatch.setattr(data_module, "MAX_DATA_BYTES", 100)
    _bad_input(["fit", scene, data], "larger than the 100 bytes")


# -- 3. writes: failures, outputs naming inputs, extensions -----------------------------


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.slow
def test_write_failures_exit_2_and_keep_old_outputs(files, monkeypatch):
    scene, data, out = files
    argvs = {
        cmd: _valid_args(cmd, *files)
        for cmd in ("run", "steady", "converge", "fit", "sweep", "design")
    }
    argvs["fit"] = argvs["fit"] + ["--plot", out / "fig.png"]
    argvs["run_csv"] = ["run", scene, "--steps", 5, "--output", out / "r.csv", "-q"]
    for name, argv in argvs.items():
        assert _cli(argv)[0] == 0, name
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    monkeypatch.setattr(os, "fsync", _disk_full)
    for argv in argvs.values():
        _bad_input(argv, "No space left on device")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    _bad_input(_valid_args("plot", *files), "No space left on device")
    assert not (out / "figs").exists() or not any((out / "figs").iterdir())


def test_output_naming_an_input_is_refused(files):
    scene, data, out = files
    precious = {p: p.read_bytes() for p in (scene, data)}
    link = out / "alias.json"
    os.link(scene, link)  # another name for the same file
    as_json = out / "data.json"
    as_json.write_text(data.read_text())  # a measurement file with a .json name
    sigma_named = out / "r.sigma.csv"
    sigma_named.write_text(scene.read_text())  # a scene named like a CSV export's sigma table
    _bad_input(["run", scene, "--output", scene], "is the input file")
    _bad_input(["run", scene, "--output", link], "is the input file")
    _bad_input(["run", sigma_named, "--output", out / "r.csv"], "is the input file")
    _bad_input(["steady", scene, "--output", scene], "is the input file")
    _bad_input(["converge", scene, "--output", link], "is the input file")
    _bad_input(["fit", scene, as_json, "--output", as_json], "is the input file")
    _bad_input(["fit", scene, data, "--output", scene], "is the input file")
    _bad_input(["sweep", scene, "--vary", "dispersion=0.1", "--output", link], "is the input file")
    _bad_input(["design", scene, "--scene-output", link], "is the input file")
    _bad_input(
        ["design", scene, "--output", out / "x.json", "--scene-output", out / "x.json"], "both name"
    )
    fig_scene = out / "figs"
    fig_scene.mkdir()
    (fig_scene / "sigma.png").write_text(scene.read_text())
    _bad_input(["plot", fig_scene / "sigma.png", "-o", fig_scene], "is the input file")
    assert {p: p.read_bytes() for p in (scene, data)} == precious
    assert link.read_bytes() == precious[scene]


@pytest.mark.parametrize(
    "argv_tail, text",
    [
        (["fit", "{scene}", "{data}", "--output", "{out}/x.npz"], "unknown extension '.npz'"),
        (["fit", "{scene}", "{data}", "--output", "{out}/x.csv"], "unknown extension '.csv'"),
        (["fit", "{scene}", "{data}", "--plot", "{out}/x.json"], "unknown extension '.json'"),
        (["steady", "{scene}", "--output", "{out}/x.npz"], "unknown extension '.npz'"),
        (["converge", "--output", "{out}/x.csv"], "unknown extension '.csv'"),
        (["run", "{scene}", "--output", "{out}/x.txt"], "unknown extension '.txt'"),
        (
            ["sweep", "{scene}", "--vary", "dispersion=0.1", "--output", "{out}/x.npz"],
            "unknown extension '.npz'",
        ),
        (["design", "{scene}", "--output", "{out}/x.csv"], "unknown extension '.csv'"),
        (["design", "{scene}", "--figure", "{out}/x.json"], "unknown extension '.json'"),
    ],
)
def test_format_follows_the_extension_or_is_refused(files, argv_tail, text):
    scene, data, out = files
    argv = [a.format(scene=scene, data=data, out=out) for a in argv_tail]
    _bad_input(argv, text)
    assert not any(out.iterdir())


def test_special_file_as_output_is_refused(files):
    scene, _, _ = files
    fifo_dir = files[2]
    if hasattr(os, "mkfifo"):
        os.mkfifo(fifo_dir / "r.json")
        _bad_input(["run", scene, "--output", fifo_dir / "r.json"], "not a regular file")


# -- 4. signals and racing writers ----------------------------------------------------

# the child starts with SIGINT as a foreground process has it: a shell that runs the suite
# as a background job hands its children SIGINT ignored, and an ignored signal stays ignored
# The child starts from Python's own dispositions: an ignored signal is inherited across
# exec and stays ignored by design, and the test runner's worker may have been left with one.
CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    from markovmix.io.atomic import atomic_write_many
    d = Path(sys.argv[1])
    def slow(f):
        f.write("partial")
        f.flush()
        (d / "ready").write_text("x")
        time.sleep(30)
    atomic_write_many([(d / "r.csv", slow, False),
                       (d / "r.sigma.csv", lambda f: f.write("s"), False)])
""")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_during_a_write_leaves_no_temporary_and_the_old_files(tmp_path, sig):
    signum = getattr(signal, sig, None)
    if signum is None:
        pytest.skip(f"no {sig} here")
    (tmp_path / "r.csv").write_text("old")
    (tmp_path / "r.sigma.csv").write_text("old sigma")
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(tmp_path)], stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 20
        while not (tmp_path / "ready").exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "child never started writing"
            time.sleep(0.02)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    # the signal keeps its usual effect: killed by it (for SIGINT through KeyboardInterrupt,
    # after which the interpreter ends by the signal too)
    assert proc.returncode == -signum, err
    if sig == "SIGINT":
        assert "KeyboardInterrupt" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.sigma.csv", "ready"]
    assert (tmp_path / "r.csv").read_text() == "old"
    assert (tmp_path / "r.sigma.csv").read_text() == "old sigma"


def test_writer_restores_signal_handlers_and_keeps_ignored_signals_ignored(tmp_path):
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        seen = {}

        def write(f):
            seen.update({s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)})
            os.kill(os.getpid(), signal.SIGHUP)  # ignored before the write: ignored during it
            f.write("done")

        atomic_write(tmp_path / "x.json", write)
        assert (tmp_path / "x.json").read_text() == "done"
        assert seen[signal.SIGHUP] is signal.SIG_IGN and seen[signal.SIGTERM] not in before.values()
        assert {s: signal.getsignal(s) for s in before} == before
    finally:
        signal.signal(signal.SIGHUP, old)


def test_sigint_in_process_removes_the_temporaries_and_raises_keyboardinterrupt(tmp_path):
    target = tmp_path / "r.json"
    target.write_text("old")

    def write(f):
        f.write("partial")
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # the handler interrupts this

    # Python's own SIGINT handler, whatever this process inherited: an ignored SIGINT stays
    # ignored by design, and a test runner's worker may have been started with it ignored
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            atomic_write(target, write)
    finally:
        signal.signal(signal.SIGINT, old)
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"] and target.read_text() == "old"


def test_racing_writers_cannot_mix_their_pairs(tmp_path, monkeypatch):
    """Writer B starts its pair while writer A is between its two renames: without the lock
    the pair ends up as B's table with A's sigma file."""
    real_replace = os.replace
    halfway = threading.Event()

    def slow_replace(src, dst):
        real_replace(src, dst)
        if threading.current_thread().name == "A" and str(dst).endswith("r.csv"):
            halfway.set()
            time.sleep(0.3)  # between the two renames of A's pair

    monkeypatch.setattr(os, "replace", slow_replace)
    a, b = tmp_path / "r.csv", tmp_path / "r.sigma.csv"

    def writer(tag):
        if tag == "B":
            assert halfway.wait(10)
        atomic_write_many([(a, lambda f: f.write(tag), False), (b, lambda f: f.write(tag), False)])

    threads = [threading.Thread(target=writer, args=(t,), name=t) for t in "AB"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert (a.read_text(), b.read_text()) == ("B", "B")  # B waited for A's pair, then wrote its own
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.sigma.csv"]


# -- 5. resources ------------------------------------------------------------------


def test_steps_beyond_any_memory_are_refused_before_work(files, monkeypatch):
    scene, _, out = files
    monkeypatch.setattr(cli, "simulate", lambda *a, **k: pytest.fail("marched"))
    for steps in (10**18, 10**19, 2**63):
        _bad_input(["run", scene, "--steps", steps], "not enough memory")
        _bad_input(["plot", scene, "--steps", steps, "-o", out / "f"], "")
    with pytest.raises(ResourceError, match="not enough memory"):
        mm.simulate(mm.load_scene(scene), steps=10**18)


@pytest.mark.parametrize(
    "ext, store, refused",
    [
        (".json", True, True),  # the JSON export peaks at ~16 times the state array
        (".json", False, False),
        (".npz", True, False),
        (".csv", True, False),
    ],
)
def test_memory_for_states_and_each_format_is_checked_before_marching(
    files, monkeypatch, ext, store, refused
):
    scene, _, out = files
    steps = 5000  # states: 5001 x 2 x 7 x 8 B = 0.56 MB; as JSON ~11 MB
    monkeypatch.setattr(limits, "available_memory", lambda: 4_000_000)
    monkeypatch.setattr(limits, "SMALL_BYTES", 0)  # needs this small are not checked
    marched = []
    real = cli.simulate
    monkeypatch.setattr(cli, "simulate", lambda *a, **k: marched.append(1) or real(*a, **k))
    argv = ["run", scene, "--steps", steps, "--output", out / f"r{ext}", "-q"] + (
        ["--states"] if store else []
    )
    if refused:
        _bad_input(argv, "not enough memory", ext, "GB")
        assert not marched and not any(out.iterdir())
    else:
        assert _cli(argv)[0] == 0 and marched


def test_small_needs_do_not_read_the_available_memory(monkeypatch):
    def unknown():
        raise AssertionError("read the available memory for a small run")

    monkeypatch.setattr(limits, "available_memory", unknown)
    mm.simulate(mm.load_scene("paper-ternary"))  # a few kB
    monkeypatch.setattr(limits, "available_memory", lambda: 4_000_000)
    with pytest.raises(mm.MarkovmixError, match="not enough memory"):
        limits.check_memory(limits.SMALL_BYTES + 1, "this", "less")


def test_huge_bad_matrix_gives_a_short_message(tmp_path):
    n = 400  # 160 000 bad entries; the listing once was one 115 MB line for 1000 x 1000
    data = json.loads(mm.load_scene("binary").to_json())
    data["components"] = [{"name": f"c{i}"} for i in range(n)]
    data["segregation_rates"] = [[2.0] * n for _ in range(n)]
    data["initial_state"] = [[1.0 / n] * 3 for _ in range(n)]
    f = tmp_path / "big.json"
    f.write_text(json.dumps(data))
    err = _bad_input(["validate", f], "more")
    assert len(err) < 20_000 and len(err.splitlines()) <= MAX_PROBLEMS + 6
    assert f"... and {n * n - MAX_PROBLEMS} more" in err  # the count is exact


def test_many_duplicates_and_errors_give_a_short_message(tmp_path):
    data = {
        "components": [{"name": "same"}] * 50_000 + [{"name": f"c{i}"} for i in range(50_000)],
        "segregation_rates": ["x"] * 5000,
        "dispersion": 0.1,
        "initial_state": [[1.0]],
        "steps": 1,
    }
    f = tmp_path / "dups.json"
    f.write_text(json.dumps(data))
    err = _bad_input(["validate", f], "duplicate component names ['same']", "... and")
    assert len(err) < 20_000


class _CountingStr(str):
    comparisons = 0

    def __eq__(self, other):
        _CountingStr.comparisons += 1
        return str.__eq__(self, other)

    __hash__ = str.__hash__


def test_duplicate_name_check_is_linear():
    """Counted comparisons, not time: the old check compared every pair (N^2 / 2)."""

    class C:
        def __init__(self, name):
            self.name = name

    n = 5000
    comps = [C(_CountingStr(f"n{i}")) for i in range(n)] + [C(_CountingStr("n7"))]
    _CountingStr.comparisons = 0
    with pytest.raises(ValueError, match="duplicate component names \\['n7'\\]"):
        spec.check_unique_names(comps)
    assert _CountingStr.comparisons < 10 * n


# -- 6. physical conversions ----------------------------------------------------------


def _physical(**changes) -> dict:
    data = json.loads(paper_experiment().to_json())
    data.update(changes)
    return data


PHYSICAL = [
    (
        dict(segregation_velocities=[[0, 1e308, 2.95], [0, 0, 1.1], [0, 0, 0]], dt="auto"),
        "segregation_velocities",
    ),
    (
        dict(segregation_velocities=[[0, 1e308, 2.95], [0, 0, 1.1], [0, 0, 0]]),
        "segregation_velocities[0][1]",
    ),
    (
        dict(
            height=1e-200,
            initial_layers=[["fine", 1e-200 / 7], ["middle", 2e-200 / 7], ["coarse", 4e-200 / 7]],
        ),
        "dispersion_coefficient",
    ),
    (dict(dt=5e-324), "dt = 5e-324"),
    (dict(duration=1e308), "duration = 1e+308"),
    (dict(dispersion_coefficient=5e-324), "dispersion_coefficient: d = D dt/dx^2 underflows"),
    (
        dict(
            height=1e300,
            initial_layers=[["fine", 1e300 / 7], ["middle", 2e300 / 7], ["coarse", 4e300 / 7]],
            dt=0.1,
        ),
        "underflows to 0",
    ),
]


@pytest.mark.parametrize("changes, field", PHYSICAL, ids=[str(i) for i in range(len(PHYSICAL))])
def test_physical_conversion_overflow_and_underflow_name_the_field(tmp_path, changes, field):
    data = _physical(**changes)
    with pytest.raises(ValidationError) as info:
        mm.load_scene(data)
    assert field in str(info.value)
    f = tmp_path / "p.json"
    f.write_text(json.dumps(data))
    for cmd in ("run", "steady", "validate"):
        _bad_input([cmd, f], field)


def test_dt_max_and_dx_of_a_bad_cell_count_are_clear_errors():
    p = paper_experiment()
    for m in (0, -3, 2.5, True, "7"):
        with pytest.raises(PhysicalSceneError, match="whole number of cells"):
            p.dt_max(m)
        with pytest.raises(PhysicalSceneError, match="whole number of cells"):
            p.dx(m)


def test_times_that_would_overflow_are_refused(tmp_path):
    data = json.loads(mm.load_scene("binary").to_json())
    with pytest.raises(ValidationError, match="transition_duration is 1e\\+308.*overflow"):
        mm.Scene.model_validate(dict(data, transition_duration=1e308))
    f = tmp_path / "s.json"
    f.write_text(json.dumps(dict(data, transition_duration=1e308)))
    _bad_input(["run", f, "--output", tmp_path / "r.csv"], "transition_duration")
    assert not (tmp_path / "r.csv").exists()
    # a valid duration, but a --steps override that would carry the times to infinity
    f.write_text(json.dumps(dict(data, transition_duration=1e300)))
    _bad_input(["run", f, "--steps", 10**9], "overflows to infinity")
    s = mm.load_scene(f)
    with pytest.raises(ResourceError, match="overflows"):
        mm.simulate(s, steps=10**9)
    assert np.isfinite(mm.simulate(s, steps=5).time).all()


# -- 7. the Python API ------------------------------------------------------------


def test_simulate_accepts_a_name_a_dict_a_path_and_a_physical_scene(tmp_path):
    scene = mm.load_scene("paper-ternary")
    ref = mm.simulate(scene, steps=10)
    f = tmp_path / "s.json"
    f.write_text(scene.to_json())
    for src in ("paper-ternary", json.loads(scene.to_json()), f, str(f)):
        np.testing.assert_array_equal(mm.simulate(src, steps=10).sigma, ref.sigma)
    p = paper_experiment()
    np.testing.assert_array_equal(
        mm.simulate(p, steps=3).sigma, mm.simulate(p.to_scene(), steps=3).sigma
    )
    batch = mm.simulate_batch(["paper-ternary", scene], steps=10)
    np.testing.assert_array_equal(batch[0].sigma, ref.sigma)


@pytest.mark.parametrize(
    "bad, text",
    [
        (42, "scene is int"),
        (None, "scene is NoneType"),
        (["paper-ternary"], "scene is list"),
        ("no-such-scene", "no such file"),
    ],
)
def test_simulate_refuses_what_is_not_a_scene(bad, text):
    with pytest.raises(mm.MarkovmixError, match=text):
        mm.simulate(bad)


def test_simulate_batch_refuses_a_single_scene():
    for bad in ("paper-ternary", mm.load_scene("binary"), 3):
        with pytest.raises(mm.MarkovmixError, match="not a list of scenes"):
            mm.simulate_batch(bad)


def test_steady_accepts_a_name_and_refuses_what_is_not_a_scene():
    from markovmix.solvers.steady import solve_steady

    np.testing.assert_array_equal(
        solve_steady("binary").state, solve_steady(mm.load_scene("binary")).state
    )
    with pytest.raises(mm.MarkovmixError, match="scene is int"):
        solve_steady(7)


def test_fit_refuses_missing_data():
    scene = mm.load_scene("binary")
    for bad in (None, "data.csv", [1, 2]):
        with pytest.raises(FitError, match="not measurements"):
            fit(scene, bad, ["dispersion"])


def test_numpy_arrays_are_accepted_in_scene_fields():
    data = json.loads(mm.load_scene("paper-ternary").to_json())
    ref = mm.Scene.model_validate(data)
    arr = dict(
        data,
        initial_state=np.array(data["initial_state"]),
        segregation_rates=np.array(data["segregation_rates"]),
        dispersion=np.float64(data["dispersion"]),
        steps=np.int64(data["steps"]),
    )
    assert mm.Scene.model_validate(arr) == ref
    rows = dict(data, initial_state=[np.array(r) for r in data["initial_state"]])
    assert mm.Scene(**rows) == ref
    # still strict: a boolean array is not a matrix of rates
    with pytest.raises(ValidationError):
        mm.Scene.model_validate(dict(data, segregation_rates=np.zeros((3, 3), dtype=bool)))
    p = json.loads(paper_experiment().to_json())
    v = np.array(p["segregation_velocities"])
    assert PhysicalScene.model_validate(dict(p, segregation_velocities=v)) == paper_experiment()


@pytest.mark.parametrize(
    "argv_tail, text",
    [
        (["--scheme", "weno"], "invalid choice: 'weno'"),
        (["--scheme", ""], "invalid choice: ''"),
        (["--scheme", "muscl"], "scheme is 'muscl' with model 'chain'"),
        (["--model", "continuous", "--scheme", "MUSCL"], "invalid choice: 'MUSCL'"),
    ],
)
def test_steady_scheme_option_refuses_bad_values(files, argv_tail, text):
    scene, _, out = files
    _bad_input(["steady", scene, *argv_tail], text)


def test_steady_scheme_option_runs_and_is_recorded(files):
    scene, _, out = files
    rc, text, err = _cli(
        ["steady", scene, "--model", "continuous", "--scheme", "muscl", "--output", out / "s.json"]
    )
    assert rc == 0, err
    assert "muscl scheme" in text
    data = json.loads((out / "s.json").read_text())
    assert (data["scheme"], data["rule"]) == ("muscl", "proportional")


@pytest.mark.parametrize("rule", ["both", "", "Pairwise", 1, None])
def test_bad_rule_in_a_scene_names_the_field_and_the_choices(tmp_path, rule):
    d = json.loads(mm.load_scene("binary").to_json())
    d["rule"] = rule
    path = tmp_path / "s.json"
    path.write_text(json.dumps(d))
    for cmd in (["validate", path], ["run", path, "-q"], ["steady", path]):
        _bad_input(cmd, "rule")


def test_fit_outputs_that_are_directories_are_named_so(files):
    # a directory has no extension: the message must say what it is, not "unknown extension"
    scene, data, out = files
    for option, name in (
        ("--output", "fit.json"),
        ("--scene-output", "scene.json"),
        ("--plot", "fit.png"),
    ):
        err = _bad_input(["fit", scene, data, option, out], "is a directory")
        assert f"e.g. {out / name}" in err and "unknown extension" not in err
    assert list(out.iterdir()) == []
