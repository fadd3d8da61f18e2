"""Which backend runs: the rule of ``backend="auto"``, the compiled engine's cache, and the
compile note.

The numba backend runs a transition in a fraction of the numpy backend's time, but it
costs something before its first run in a process: importing numba and loading the
compiled machine code from the disk cache (:data:`LOAD_SECONDS`), and on a cold cache
compiling it first (:data:`COMPILE_SECONDS`, per column sweep). ``"auto"`` takes numba as
soon as that cost is repaid:

1. numba already ran the run's column sweep in this process: numba (nothing more to pay);
2. otherwise the cost is :data:`LOAD_SECONDS`, plus the sweep's compile time when the
   cache holds no machine code for it (:func:`cache_is_warm`);
3. numba when this run's estimated numpy time, or the numpy time this process has spent
   so far plus this run's, is at least that cost; numpy otherwise.

So a long run compiles at once when compiling is cheaper than running on numpy, and a
loop of short runs switches to numba after about a second of numpy time (warm cache),
or after as much numpy time as compiling costs (cold cache): a run is never much slower
than numpy would have been. The choice is recorded in ``Run.backend``, and the run on
which ``auto`` switched says why in its notes.

Compiling prints one line on stderr, with the time it usually takes; ``markovmix
compile`` (:func:`warm_cache`) compiles every sweep ahead of time, for containers, CI and
cluster workers. The cache is numba's (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside
:mod:`markovmix.engine.compiled`); beside it a small file records which sweeps were
compiled for this source and numba version, so that ``auto`` can tell a warm cache from a
cold one without importing numba.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from markovmix.arguments import Backend, check_backend
from markovmix.errors import MarkovmixError

#: Seconds to import numba and load the compiled engine from a warm cache in a new
#: process (1.04 s on a quiet 2-core machine, docs/performance.md, "The first call").
LOAD_SECONDS = 1.0

#: Seconds to compile each column sweep and the loop around it on a cold cache, measured
#: on a quiet 2-core machine (docs/performance.md, "The first call"); under load it takes
#: longer. A sweep with a batch of many scenes also compiles the parallel loop
#: (:data:`PARALLEL_SECONDS` more, per sweep).
# (in process 9.8 to 10.8 s per small sweep and 15.3 s for the blocked one at load 0.9; as a
# whole cold process 11.2 to 14.5 s for cells3, docs/performance.md)
# The sweep of a grid's columns together ("columns") is an estimate: compiled beside cells3
# on a loaded machine (load 7 to 8 on 2 cores) it took 50 s of CPU against cells3's 16 s,
# about three times, grid operators included.
COMPILE_SECONDS = {
    "cells2": 12.0, "cells3": 12.0, "cells": 12.0, "blocked": 16.0, "pairwise": 12.0,
    "columns": 36.0,
}  # fmt: skip
#: Seconds more for the parallel loop over scenes around each column sweep: numba types
#: the loop over transitions again for it (its scene number is unsigned there; typed
#: once, as int64, the batch ran 10 to 20 % slower) and optimises its body with the sweep
#: linked in.
# (`markovmix compile` on an empty NUMBA_CACHE_DIR prints each; 2026-12-20, load about 1:
# 11.4 to 12.9 s for the small sweeps and the pairwise one, 34.7 s blocked, 43.5 s columns)
PARALLEL_SECONDS = {
    "cells2": 12.0, "cells3": 12.0, "cells": 12.0, "blocked": 34.0, "pairwise": 12.0,
    "columns": 43.0,
}  # fmt: skip

# the numpy backend's cost model, fitted to docs/performance.md: a fixed cost per kernel
# step (numpy call overhead) plus a cost per entry of the state
_NUMPY_STEP_SECONDS = 4e-5
_NUMPY_ENTRY_SECONDS = 3e-8
_GRID_STEP_SECONDS = 3e-5  # lateral exchange, transport and their rebalance, per step

_STATE: dict[str, Any] = {
    "numpy_seconds": 0.0,  # time this process spent marching on numpy
    "compiled": None,  # the compiled module, once imported
    "failed": None,  # why numba could not be imported, once known
    "ready": set(),  # (variant, parallel) that ran on numba in this process
}


def numpy_seconds_spent() -> float:
    """Seconds this process has spent marching on the numpy backend (the ``auto`` rule's
    memory)."""
    return float(_STATE["numpy_seconds"])


def record_numpy_seconds(seconds: float) -> None:
    """Add a numpy run's wall time to :func:`numpy_seconds_spent`."""
    _STATE["numpy_seconds"] += max(0.0, float(seconds))


def estimated_numpy_seconds(
    batch: int, n: int, cells: int, kernel_steps: int, grid_steps: int = 0
) -> float:
    """A rough estimate of the numpy backend's time for a run of ``kernel_steps`` column
    steps of ``batch x n x cells`` entries (and ``grid_steps`` grid passes)."""
    entries = batch * n * cells
    return kernel_steps * (_NUMPY_STEP_SECONDS + _NUMPY_ENTRY_SECONDS * entries) + grid_steps * (
        _GRID_STEP_SECONDS + _NUMPY_ENTRY_SECONDS * entries
    )


def numba_importable() -> bool:
    """Whether numba can be used, without importing it unless it was tried before."""
    if _STATE["failed"] is not None:
        return False
    if _STATE["compiled"] is not None:
        return True
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # a blocked or half-installed package
        return False


def load_compiled() -> Any:
    """The compiled backend module (:mod:`markovmix.engine.compiled`), or None (and the
    reason kept) where numba cannot be imported."""
    if _STATE["compiled"] is not None:
        return _STATE["compiled"]
    if _STATE["failed"] is not None:
        return None
    try:
        from markovmix.engine import compiled
    except Exception as exc:  # ImportError, or a broken numba / llvmlite install
        _STATE["failed"] = (
            f"numba could not be imported ({type(exc).__name__}: {exc}); ran on numpy"
        )
        return None
    _STATE["compiled"] = compiled
    return compiled


def unavailable_note() -> str:
    """Why numba is not used (for the note of a run that fell back to numpy)."""
    return str(_STATE["failed"] or "numba is not installed; ran on numpy")


# -- the cache ---------------------------------------------------------------------------


def _source() -> Path:
    spec = importlib.util.find_spec("markovmix.engine.compiled")
    assert spec is not None and spec.origin is not None
    return Path(spec.origin)


def _numba_version() -> str:
    try:
        return metadata.version("numba")
    except metadata.PackageNotFoundError:
        return "none"


def _stamp() -> str:
    """What a cache entry is valid for: the compiled module's source and numba's version."""
    src = _source()
    st = src.stat()
    key = f"{src}|{st.st_mtime_ns}|{st.st_size}|{_numba_version()}|{sys.version_info[:2]}"
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def cache_dir() -> Path:
    """Where numba keeps the compiled engine: ``NUMBA_CACHE_DIR`` when set, else the
    ``__pycache__`` beside :mod:`markovmix.engine.compiled` (numba's own rule; where that is
    not writable numba falls back to a directory of its own, and this record to
    ``~/.cache/markovmix``)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    here = _source().parent / "__pycache__"
    if os.access(here if here.exists() else here.parent, os.W_OK):
        return here
    return Path.home() / ".cache" / "markovmix"


def _record_path() -> Path:
    return cache_dir() / "markovmix-compiled.json"


def _warm_record() -> set[str]:
    """The sweeps recorded as compiled for this source and numba version."""
    try:
        data = json.loads(_record_path().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    if not isinstance(data, dict) or data.get("stamp") != _stamp():
        return set()
    return {str(x) for x in data.get("compiled", ())}


def _write_record(names: set[str]) -> None:
    path = _record_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(
            json.dumps({"stamp": _stamp(), "compiled": sorted(_warm_record() | names)}),
            encoding="utf-8",
        )
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache: auto then assumes it cold, which only costs caution


def _key(variant: str, parallel: bool) -> str:
    return f"{variant}+parallel" if parallel else variant


def cache_is_warm(variant: str, parallel: bool = False) -> bool:
    """Whether the disk cache holds the compiled sweep ``variant`` (and, with ``parallel``,
    the parallel loop over scenes) for this source and numba version."""
    return _key(variant, parallel) in _warm_record()


def compile_cost(variant: str, parallel: bool = False) -> float:
    """Seconds before the first numba run of ``variant`` in this process: nothing when it
    ran already, :data:`LOAD_SECONDS` from a warm cache, plus the compile time on a cold
    one."""
    if (variant, parallel) in _STATE["ready"]:
        return 0.0
    cost = 0.0 if _STATE["compiled"] is not None else LOAD_SECONDS
    if not cache_is_warm(variant, parallel):
        cost += COMPILE_SECONDS[variant] + (PARALLEL_SECONDS[variant] if parallel else 0.0)
    return cost


def resolve_backend(
    backend: Backend, estimate: float, variant: str, parallel: bool = False
) -> tuple[Backend, tuple[str, ...]]:
    """The backend a run uses, and any note about the choice (module docstring).

    Parameters
    ----------
    backend : "auto", "numpy" or "numba"
    estimate : the run's estimated numpy seconds (:func:`estimated_numpy_seconds`)
    variant, parallel : the column sweep the run needs, and whether it runs scenes in
        parallel

    Raises
    ------
    MarkovmixError
        An unknown backend, or ``"numba"`` asked for where numba cannot be imported.
    """
    check_backend(backend)
    if backend == "numpy":
        return "numpy", ()
    if backend == "numba":
        if load_compiled() is None:
            raise MarkovmixError(
                f"backend 'numba': {unavailable_note()}; install numba "
                "(pip install numba) or use backend 'auto' or 'numpy'"
            )
        return "numba", ()
    if not numba_importable():
        return "numpy", (unavailable_note(),)
    cost = compile_cost(variant, parallel)
    if cost == 0.0:
        return "numba", ()
    spent = numpy_seconds_spent()
    if estimate < cost and spent + estimate < cost:
        return "numpy", ()
    if load_compiled() is None:
        return "numpy", (unavailable_note(),)
    why = (
        f"this run would take about {estimate:.2g} s on numpy"
        if estimate >= cost
        else f"this process has spent {spent:.2g} s on numpy runs"
    )
    cold = "" if cache_is_warm(variant, parallel) else "compiling and "
    return "numba", (
        f"backend auto: numba, since {why}, more than {cold}loading the compiled engine "
        f"costs (about {cost:.2g} s; docs/usage.md, backends)",
    )


def prepare(variant: str, parallel: bool, *, quiet: bool = False) -> None:
    """Before the first numba run of ``variant`` in this process: on a cold cache, say on
    stderr that the engine compiles and about how long it takes; afterwards record the
    sweep as compiled."""
    if (variant, parallel) in _STATE["ready"]:
        return
    if not quiet and not cache_is_warm(variant, parallel):
        seconds = COMPILE_SECONDS[variant] + (PARALLEL_SECONDS[variant] if parallel else 0.0)
        print(
            f"markovmix: compiling the engine for this machine ({variant}"
            f"{', parallel' if parallel else ''}), about {seconds:.0f} s on 2 quiet cores, "
            "once; `markovmix compile` does it ahead of time",
            file=sys.stderr,
            flush=True,
        )


def mark_ready(variant: str, parallel: bool) -> None:
    """``variant`` ran on numba in this process (and so is in the disk cache)."""
    if (variant, parallel) not in _STATE["ready"]:
        _STATE["ready"].add((variant, parallel))
        if not cache_is_warm(variant, parallel):
            _write_record({_key(variant, parallel)})


def warm_cache(variants: tuple[str, ...] | None = None, parallel: bool = True) -> list[str]:
    """Compile (or load) every column sweep now, so that later processes load them from the
    cache: what ``markovmix compile`` runs. Returns the sweeps made ready.

    Raises
    ------
    MarkovmixError
        numba cannot be imported.
    """
    cm = load_compiled()
    if cm is None:
        raise MarkovmixError(f"cannot compile: {unavailable_note()}; install numba")
    names = list(cm.VARIANTS if variants is None else variants)
    done = []
    for name in names:
        for par in (False, True) if parallel else (False,):
            t0 = time.perf_counter()
            cm.warm(name, par)
            mark_ready(name, par)
            done.append(f"{_key(name, par)} ({time.perf_counter() - t0:.1f} s)")
    return done
