"""The rule of ``backend="auto"`` (markovmix.engine.backend): numba as soon as loading, or
compiling, it is repaid by this run or by this process's numpy time so far; a note when it
switches; one line on stderr when the engine compiles."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import markovmix as mm
from markovmix.engine import backend as be


@pytest.fixture
def fresh(monkeypatch):
    """The rule's memory as in a new process, with numba importable but not yet loaded."""
    state = {"numpy_seconds": 0.0, "compiled": None, "failed": None, "ready": set()}
    monkeypatch.setattr(be, "_STATE", state)
    monkeypatch.setattr(be, "numba_importable", lambda: True)
    monkeypatch.setattr(be, "load_compiled", lambda: object())
    return state


def _warm(monkeypatch, warm: bool) -> None:
    monkeypatch.setattr(be, "cache_is_warm", lambda variant, parallel=False: warm)


def test_a_warm_cache_costs_the_load_only(fresh, monkeypatch):
    _warm(monkeypatch, True)
    assert be.compile_cost("cells3") == be.LOAD_SECONDS
    assert be.resolve_backend("auto", 0.1, "cells3") == ("numpy", ())
    run = 1.2 * be.LOAD_SECONDS  # a run that repays the load
    name, notes = be.resolve_backend("auto", run, "cells3")
    assert name == "numba" and f"this run would take about {run:.2g} s on numpy" in notes[0]
    assert "compiling" not in notes[0]


def test_a_cold_cache_counts_the_compile(fresh, monkeypatch):
    _warm(monkeypatch, False)
    cost = be.LOAD_SECONDS + be.COMPILE_SECONDS["cells3"]
    assert be.compile_cost("cells3") == cost
    # a run that numpy does faster than numba compiles stays on numpy ...
    assert be.resolve_backend("auto", cost - 0.1, "cells3")[0] == "numpy"
    # ... and one that takes longer compiles, and says why
    name, notes = be.resolve_backend("auto", cost + 0.1, "cells3")
    assert name == "numba" and "compiling and loading" in notes[0]
    parallel = be.compile_cost("cells3", parallel=True)
    assert parallel == cost + be.PARALLEL_SECONDS["cells3"]


def test_the_process_time_spent_on_numpy_makes_the_switch(fresh, monkeypatch):
    _warm(monkeypatch, True)
    runs = []
    for _ in range(round(2 * be.LOAD_SECONDS / 0.02)):  # short runs, 20 ms each on numpy
        name, notes = be.resolve_backend("auto", 0.02, "cells3")
        runs.append(name)
        if name == "numpy":
            be.record_numpy_seconds(0.02)
        else:
            fresh["ready"].add(("cells3", False))  # what the first numba run records
            if len(runs) == runs.index("numba") + 1:
                assert "this process has spent" in notes[0]
            else:
                assert notes == ()  # only the switching run says why
    first = runs.index("numba")
    assert set(runs[first:]) == {"numba"}  # once switched, every later run is compiled
    # it switches as soon as the numpy time spent, with this run's, repays the load
    assert first == round(be.LOAD_SECONDS / 0.02) - 1


def test_an_explicit_backend_is_obeyed_and_a_bad_one_refused(fresh, monkeypatch):
    _warm(monkeypatch, False)
    assert be.resolve_backend("numpy", 1e9, "cells3") == ("numpy", ())
    assert be.resolve_backend("numba", 0.0, "cells3") == ("numba", ())
    with pytest.raises(mm.MarkovmixError, match="backend is 'gpu'; use one of auto, numpy"):
        be.resolve_backend("gpu", 0.0, "cells3")  # type: ignore[arg-type]


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, **env},
    )


@pytest.mark.slow
def test_with_numba_blocked_auto_runs_numpy_with_one_note():
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import markovmix as mm\n"
        "r = mm.simulate(mm.load_scene('paper-ternary'), steps=50000)\n"
        "print(r.backend, len([n for n in r.notes if 'ran on numpy' in n]))"
    )
    assert _python(code).stdout.split() == ["numpy", "1"]


def test_a_loop_of_simulate_switches_to_numba_and_stays(tmp_path):
    """In a new process with a warm cache: simulate the paper's case until auto takes
    numba; the switch comes after about LOAD_SECONDS of numpy time, and says so."""
    be.warm_cache(("cells3",), parallel=False)  # this process's cache is the subprocess's
    code = (
        "import markovmix as mm\n"
        "from markovmix.engine import backend as be\n"
        "sc = mm.load_scene('paper-ternary')\n"
        "seen = []\n"
        "for i in range(400):\n"
        "    r = mm.simulate(sc)\n"
        "    seen.append(r.backend)\n"
        "    if r.backend == 'numba' and seen.count('numba') == 1:\n"
        "        spent = be.numpy_seconds_spent()\n"
        "        note = [n for n in r.notes if n.startswith('backend auto')]\n"
        "first = seen.index('numba')\n"
        "print(first, set(seen[first:]) == {'numba'}, round(spent, 3), len(note))\n"
    )
    first, stays, spent, notes = _python(code).stdout.split()
    assert int(first) > 0 and stays == "True" and notes == "1"
    # the numpy time spent before the switch, with the switching run's estimate, repays
    # the load: at least LOAD_SECONDS less one run's estimate (a run is about 10 ms)
    assert float(spent) >= be.LOAD_SECONDS - 0.05


@pytest.mark.slow
def test_a_cold_compile_says_so_on_stderr_once(tmp_path):
    """A new process with an empty cache compiles the engine and says so in one line; the
    next process loads it from the cache and prints nothing."""
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    code = (
        "import markovmix as mm\n"
        "r = mm.simulate(mm.load_scene('binary'), steps=5, backend='numba')\n"
        "print(r.backend)"
    )
    first = _python(code, **env)
    assert first.stdout.strip() == "numba"
    lines = [ln for ln in first.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("markovmix: compiling the engine"), lines
    assert "markovmix compile" in lines[0]
    second = _python(code, **env)
    assert second.stdout.strip() == "numba" and second.stderr.strip() == ""
