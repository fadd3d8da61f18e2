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
import copy
import errno
import io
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
from pydantic import ValidationError

import markovmix as mm
from markovmix import cli, spec
from markovmix.data import DataError, load_measurements
from markovmix.errors import MAX_PROBLEMS, ResourceError
from markovmix.export import atomic_write, atomic_write_many
from markovmix.physical import PhysicalScene, PhysicalSceneError, paper_experiment

# -- helpers ------------------------------------------------------------------------


def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse's own errors
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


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
        for k in (5, 20) for a, name in enumerate(r.components) for j in range(7)]
    data = tmp_path / "data.csv"
    data.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out"
    out.mkdir()
    return scene, data, out


def _valid_args(cmd: str, scene: Path, data: Path, out: Path) -> list:
    """A valid invocation of each command, with every output option it has."""
    return {
        "run": ["run", scene, "--steps", 5, "--output", out / "r.json", "-q"],
        "plot": ["plot", scene, "--steps", 5, "--output-dir", out / "figs", "-q"],
        "validate": ["validate", scene],
        "schema": ["schema"],
        "steady": ["steady", scene, "--output", out / "s.json"],
        "fit": ["fit", scene, data, "--free", "dispersion", "--output", out / "f.json"],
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


# -- 2. paths: too long, not permitted, special files ----------------------------------

LONG = "d" * 300  # longer than a file name may be (255)


def _path_probes(scene, data, out):
    """(argv, text in the message) for bad paths in every path argument of every command."""
    long_in = out / (LONG + ".json")
    long_out = out / (LONG + ".json")
    nul = str(out / "a\0b.json")
    under_file = scene / "x.json"  # a path through a regular file: ENOTDIR
    probes = []
    for bad, text in [(long_in, "File name too long"), (nul, "null"), (under_file, "Not a directory")]:
        probes += [(["run", bad], text), (["plot", bad, "-o", out / "f"], text),
                   (["validate", bad], text), (["steady", bad], text),
                   (["fit", bad, data], text), (["fit", scene, bad], text)]
    for bad, text in [(long_out, "File name too long"), (nul, "null"),
                      (under_file, "Not a directory")]:
        probes += [(["run", scene, "--output", bad], text),
                   (["steady", scene, "--output", bad], text),
                   (["fit", scene, data, "--output", bad], text),
                   (["fit", scene, data, "--plot", str(bad)[:-5] + ".png"], text)]
    probes += [(["plot", scene, "-o", out / LONG], "File name too long")]
    return probes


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
    import markovmix.data as data_module

    monkeypatch.setattr(data_module, "MAX_DATA_BYTES", 100)
    _bad_input(["fit", scene, data], "larger than the 100 bytes")


# -- 3. writes: failures, outputs naming inputs, extensions -----------------------------

def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_special_file_as_output_is_refused(files):
    scene, _, _ = files
    fifo_dir = files[2]
    if hasattr(os, "mkfifo"):
        os.mkfifo(fifo_dir / "r.json")
        _bad_input(["run", scene, "--output", fifo_dir / "r.json"], "not a regular file")


# -- 4. signals and racing writers ----------------------------------------------------

CHILD = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from markovmix.export import atomic_write_many
    d = Path(sys.argv[1])
    def slow(f):
        f.write("partial")
        f.flush()
        (d / "ready").write_text("x")
        time.sleep(30)
    atomic_write_many([(d / "r.csv", slow, False), (d / "r.sigma.csv", lambda f: f.write("s"), False)])
""")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_during_a_write_leaves_no_temporary_and_the_old_files(tmp_path, sig):
    signum = getattr(signal, sig, None)
    if signum is None:
        pytest.skip(f"no {sig} here")
    (tmp_path / "r.csv").write_text("old")
    (tmp_path / "r.sigma.csv").write_text("old sigma")
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)],
                            stderr=subprocess.PIPE, text=True)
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

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, write)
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
    data = {"components": [{"name": "same"}] * 50_000 + [{"name": f"c{i}"} for i in range(50_000)],
            "segregation_rates": ["x"] * 5000, "dispersion": 0.1,
            "initial_state": [[1.0]], "steps": 1}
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
    (dict(segregation_velocities=[[0, 1e308, 2.95], [0, 0, 1.1], [0, 0, 0]], dt="auto"),
     "segregation_velocities"),
    (dict(segregation_velocities=[[0, 1e308, 2.95], [0, 0, 1.1], [0, 0, 0]]),
     "segregation_velocities[0][1]"),
    (dict(height=1e-200, initial_layers=[["fine", 1e-200 / 7], ["middle", 2e-200 / 7],
                                         ["coarse", 4e-200 / 7]]), "dispersion_coefficient"),
    (dict(dt=5e-324), "dt = 5e-324"),
    (dict(duration=1e308), "duration = 1e+308"),
    (dict(dispersion_coefficient=5e-324), "dispersion_coefficient: d = D dt/dx^2 underflows"),
    (dict(height=1e300, initial_layers=[["fine", 1e300 / 7], ["middle", 2e300 / 7],
                                        ["coarse", 4e300 / 7]], dt=0.1), "underflows to 0"),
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


# -- 7. the Python API ------------------------------------------------------------


def test_numpy_arrays_are_accepted_in_scene_fields():
    data = json.loads(mm.load_scene("paper-ternary").to_json())
    ref = mm.Scene.model_validate(data)
    arr = dict(data, initial_state=np.array(data["initial_state"]),
               segregation_rates=np.array(data["segregation_rates"]),
               dispersion=np.float64(data["dispersion"]), steps=np.int64(data["steps"]))
    assert mm.Scene.model_validate(arr) == ref
    rows = dict(data, initial_state=[np.array(r) for r in data["initial_state"]])
    assert mm.Scene(**rows) == ref
    # still strict: a boolean array is not a matrix of rates
    with pytest.raises(ValidationError):
        mm.Scene.model_validate(dict(data, segregation_rates=np.zeros((3, 3), dtype=bool)))
    p = json.loads(paper_experiment().to_json())
    v = np.array(p["segregation_velocities"])
    assert PhysicalScene.model_validate(dict(p, segregation_velocities=v)) == paper_experiment()
