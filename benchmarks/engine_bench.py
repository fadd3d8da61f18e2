"""The speed goals of markovmix, measured through the public API, and their report.

Every goal is a ratio, measured in one run of this module (``python benchmarks/run.py
--only engine``), so that it says how much of the machine's speed a user gets, whatever
the machine and mostly whatever its load:

1. ``simulate(scene)`` with default arguments in a loop (after ``auto`` has switched to
   numba) against the plain compiled loop of :mod:`yardstick` on the same scene;
2. 10^4 paper scenes through ``simulate_batch(scenes)`` and ``simulate_batch(scene,
   vary=...)``: scene-transitions per second against one compiled scene's rate (the
   yardstick's); ``march`` on the compiled arrays is shown beside it as the internal path;
3. ``markovmix run paper-ternary --steps 200000`` as a whole process on a cold numba
   cache, default backend, against ``--backend numpy``;
4. one transition at m = 10^6 (N = 3, sigma included) through ``simulate``, from the
   difference of two run lengths, in copies of the state (``np.copyto``);
5. the cold compile of what ``markovmix run paper-ternary --backend numba`` needs (the
   process on an empty cache minus the same process on the cache it left), and the warm
   ``markovmix run paper-ternary`` against a bare ``python -c "import numpy, scipy,
   pydantic"``;
6. on numba, the cost per cell-transition of a 64 x 64 grid (lateral dispersion 0.1, with
   and without a flow) against a chain of 4096 cells, both through ``simulate``.

Beside them: where the time goes (cProfile of the public calls, and timings of their parts:
``march`` on arrays, without sigma, one rebalance pass), and the cost per transition against
m of ``march`` on arrays (the internal path). Timings alternate the two sides of a ratio
repeat by repeat, so that a change of the load falls on both; every group records
``os.getloadavg()``. Used by ``benchmarks/run.py``; :func:`engine_text` writes the engine
section of docs/performance.md from the numbers.
"""

from __future__ import annotations

import compileall
import contextlib
import cProfile
import json
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yardstick
from report import _count, _rate, fmt_t, goal_limit, goal_value, goals

import markovmix as mm
from markovmix.engine import march as engine
from markovmix.engine.march import Observe, march

BACKENDS = ("numpy", "numba")
PAPER = "paper-ternary"
#: The paper's rates and dispersion, for the scenes of other sizes (the grid, m = 10^6).
RATES = [[0.0, 0.2, 0.3], [0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]
FEED = {"fine": 0.2, "middle": 0.3, "coarse": 0.5}


# -- timing ---------------------------------------------------------------------------


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _stats(wall: list[float], load0: float, inner: int) -> dict[str, Any]:
    return {
        "median": float(np.median(wall)),
        "min": float(np.min(wall)),
        "max": float(np.max(wall)),
        "repeats": len(wall),
        "inner": inner,
        "load": [load0, _load()],
    }


def timed(fn: Callable[[], Any], repeats: int, inner: int = 1) -> dict[str, Any]:
    """Median and min wall time of ``fn`` (after one warm-up call), per call."""
    return paired({"only": (fn, inner)}, repeats)["only"]


def paired(fns: dict[str, tuple[Callable[[], Any], int]], repeats: int) -> dict[str, Any]:
    """Wall time per call of each ``name: (fn, inner)``, after one warm-up call of each:
    ``repeats`` rounds, each timing ``inner`` calls of every function in turn, so that the
    two sides of a ratio see the same load."""
    for fn, _ in fns.values():
        fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    load0 = _load()
    for _ in range(repeats):
        for name, (fn, inner) in fns.items():
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            wall[name].append((time.perf_counter() - t0) / inner)
    return {k: _stats(wall[k], load0, fns[k][1]) for k in fns}


def difference(fns: dict[str, tuple[Callable[[int], Any], int, int]], repeats: int) -> dict:
    """Seconds per transition of each ``name: (run, short, long)``, where ``run(k)`` runs
    ``k`` transitions: ``(t(long) - t(short)) / (long - short)`` from the minima of
    alternated repeats, so that a call's fixed cost (compiling the scene, the checks, the
    result) is not counted."""
    calls = {}
    for name, (run, short, long_) in fns.items():
        calls[f"{name}/short"] = ((lambda r=run, k=short: r(k)), 1)
        calls[f"{name}/long"] = ((lambda r=run, k=long_: r(k)), 1)
    t = paired(calls, repeats)
    out = {}
    for name, (_, short, long_) in fns.items():
        a, b = t[f"{name}/short"], t[f"{name}/long"]
        out[name] = {
            "per": max(b["min"] - a["min"], 0.0) / (long_ - short),
            "per_median": max(b["median"] - a["median"], 0.0) / (long_ - short),
            "short": a | {"transitions": short},
            "long": b | {"transitions": long_},
        }
    return out


def copy_time(S: np.ndarray, repeats: int) -> float:
    """Seconds of ``np.copyto`` of the state: the unit of goal 4."""
    buf = np.empty_like(S)
    return timed(lambda: np.copyto(buf, S), repeats, 5)["min"]


def profile_top(fn: Callable[[], Any], calls: int, n: int = 8) -> dict[str, Any]:
    """cProfile of ``calls`` calls of ``fn``: the ``n`` functions with the most time of their
    own, per call. (cProfile slows Python code, not compiled code, so it overstates the
    Python's share; the timings of the parts beside it do not.)"""
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in stats.values()) or 1.0
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:n]
    return {
        "calls": calls,
        "per_call_s": total / calls,
        "top": [
            {
                "function": _where(path, line, name),
                "own_s": tt / calls,
                "cum_s": ct / calls,
                "share": tt / total,
            }
            for (path, line, name), (_, _, tt, ct, _) in rows
        ],
    }


def _where(path: str, line: int, name: str) -> str:
    """``markovmix/engine/march.py:march`` for the package's functions, else the name."""
    p = Path(path)
    if "markovmix" in p.parts:
        rel = "/".join(p.parts[p.parts.index("markovmix") :])
        return f"{rel}:{name}"
    if path == "~":
        return name  # a builtin, such as <built-in method numpy...>
    return f"{p.name}:{name}"


# -- processes ------------------------------------------------------------------------


def markovmix_command() -> list[str]:
    """The ``markovmix`` script beside this Python (what a user types), else ``-m``."""
    script = Path(sys.executable).with_name("markovmix")
    return [str(script)] if script.exists() else [sys.executable, "-m", "markovmix"]


def run_process(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, str, str]:
    """Wall time, stdout and stderr of ``cmd`` as a whole process."""
    wall, _, out, err = run_process_cpu(cmd, env)
    return wall, out, err


def run_process_cpu(
    cmd: list[str], env: dict[str, str] | None = None
) -> tuple[float, float, str, str]:
    """Wall time, CPU time (user and system, of the process and its children), stdout and
    stderr of ``cmd`` as a whole process."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, p.stdout, p.stderr


@contextlib.contextmanager
def cold_cache() -> Iterator[dict[str, str]]:
    """An environment whose numba cache is a new empty directory (a fresh install)."""
    with tempfile.TemporaryDirectory(prefix="markovmix-cold-") as cache:
        yield dict(os.environ, NUMBA_CACHE_DIR=cache)


def _summary(ts: list[float], cmd: list[str], load0: float) -> dict[str, Any]:
    return {
        "min": min(ts),
        "median": float(np.median(ts)),
        "max": max(ts),
        "runs": len(ts),
        "times": ts,
        "command": " ".join(["markovmix"] + cmd[1:] if cmd[0].endswith("markovmix") else cmd),
        "load": [load0, _load()],
    }


def cli_cold(steps: int, runs: int) -> dict[str, Any]:
    """Goal 3: ``markovmix run paper-ternary --steps N`` on a cold cache, default backend,
    against ``--backend numpy`` (each run on its own empty cache, the two alternated)."""
    base = markovmix_command() + ["run", PAPER, "--steps", str(steps)]
    cmds = {"default": base, "numpy": base + ["--backend", "numpy"]}
    ts: dict[str, list[float]] = {k: [] for k in cmds}
    ran, notes = [], []
    load0 = _load()
    for _ in range(runs):
        for name, cmd in cmds.items():
            with cold_cache() as env:
                t, out, err = run_process(cmd, env)
            ts[name].append(t)
            if name == "default":
                ran.append("numba" if "backend auto: numba" in out else "numpy")
                notes += [x.strip() for x in (out + err).splitlines() if "compil" in x]
    res = {k: _summary(ts[k], cmds[k], load0) for k in cmds}
    return res | {"steps": steps, "ran_on": sorted(set(ran)), "notes": sorted(set(notes))}


def compile_time(runs: int, warm_runs: int) -> dict[str, Any]:
    """Goal 5a: ``markovmix run paper-ternary --backend numba`` on an empty cache, minus the
    same process on the cache that run left (the median of ``warm_runs``); wall and CPU
    time, and which compiled functions the time goes to (:func:`compile_profile`)."""
    cmd = markovmix_command() + ["run", PAPER, "--backend", "numba"]
    rows = []
    load0 = _load()
    for _ in range(runs):
        with cold_cache() as env:
            cold, cold_cpu, _, err = run_process_cpu(cmd, env)
            warm = [run_process_cpu(cmd, env)[:2] for _ in range(warm_runs)]
        wall = float(np.median([w for w, _ in warm]))
        cpu = float(np.median([c for _, c in warm]))
        rows.append(
            {
                "cold_s": cold,
                "cold_cpu_s": cold_cpu,
                "warm_median_s": wall,
                "warm_cpu_s": cpu,
                "warm_min_s": min(w for w, _ in warm),
                "warm_runs": len(warm),
                "compile_s": cold - wall,
                "compile_cpu_s": cold_cpu - cpu,
                "note": next((x.strip() for x in err.splitlines() if "compil" in x), ""),
            }
        )
    return {
        "runs": rows,
        "compile_s": float(np.median([r["compile_s"] for r in rows])),
        "compile_cpu_s": float(np.median([r["compile_cpu_s"] for r in rows])),
        "command": "markovmix run paper-ternary --backend numba",
        "cores": os.cpu_count(),
        "load": [load0, _load()],
        "profile": compile_profile(),
    }


#: Run in a new process on an empty cache: numba's compile events around the paper's case
#: on numba, reduced to each compiled function's own seconds (its compile minus the
#: compiles nested in it), as JSON.
_COMPILE_PROFILE = """
import json, time
from numba.core import event
import markovmix as mm
scene = mm.load_scene("paper-ternary")
with event.install_recorder("numba:compile") as rec:
    t0 = time.perf_counter()
    mm.simulate(scene, backend="numba")
    total = time.perf_counter() - t0
stack, own = [], {}
for ts, ev in rec.buffer:
    f = getattr(ev.data.get("dispatcher"), "py_func", None)
    name = getattr(f, "__qualname__", None) or str(ev.data.get("dispatcher"))
    if ev.is_start:
        stack.append([name, ts, 0.0])
        continue
    name, start, nested = stack.pop()
    own[name] = own.get(name, 0.0) + (ts - start) - nested
    if stack:
        stack[-1][2] += ts - start
print(json.dumps({"total_s": total, "own": own}))
"""


def compile_profile(n: int = 8) -> dict[str, Any]:
    """Where a cold compile's time goes: the ``n`` compiled functions with the most
    compile time of their own, in one new process on an empty cache."""
    with cold_cache() as env:
        wall, cpu, out, _ = run_process_cpu([sys.executable, "-c", _COMPILE_PROFILE], env)
    data = json.loads(out.strip().splitlines()[-1])
    own = sorted(data["own"].items(), key=lambda kv: -kv[1])
    return {
        "process_s": wall,
        "process_cpu_s": cpu,
        "compile_s": data["total_s"],
        "events_s": sum(data["own"].values()),
        "top": [{"function": k, "s": v} for k, v in own[:n]],
    }


def startup(runs: int) -> dict[str, Any]:
    """Goal 5b: ``markovmix run paper-ternary`` (warm cache) against a bare Python that
    imports markovmix's three dependencies, alternated; with the steps between them
    (Python alone, ``import markovmix``, the command's module) and the import times by
    package (``python -X importtime``)."""
    py = sys.executable
    cmds = {
        "run": markovmix_command() + ["run", PAPER],
        "bare": [py, "-c", "import numpy, scipy, pydantic"],
        "python": [py, "-c", "pass"],
        "import": [py, "-c", "import markovmix"],
        "import_cli": [py, "-c", "import markovmix.cli.app"],
    }
    # markovmix's bytecode is written first, as pip install writes it (and Python on a first
    # import where it may): numpy, scipy and pydantic start from their bytecode, and with
    # PYTHONDONTWRITEBYTECODE over a source tree every start would also compile markovmix
    compileall.compile_dir(str(Path(mm.__file__).parent), quiet=1)
    for cmd in cmds.values():
        run_process(cmd)  # warm the file cache
    ts: dict[str, list[float]] = {k: [] for k in cmds}
    load0 = _load()
    for _ in range(runs):
        for name, cmd in cmds.items():
            ts[name].append(run_process(cmd)[0])
    out = {k: _summary(ts[k], cmds[k], load0) for k in cmds}
    for k, code in (("bare", "import numpy, scipy, pydantic"), ("python", "pass")):
        out[k]["command"] = f'python -c "{code}"'
    out["import"]["command"] = 'python -c "import markovmix"'
    out["import_cli"]["command"] = 'python -c "import markovmix.cli.app"'
    out["imports"] = import_times(["run", PAPER])
    out["bytecode"] = "markovmix compiled before the timing (compileall), as pip install does"
    return out


def import_times(args: list[str]) -> dict[str, Any]:
    """Seconds of import by top-level package (the sum of each module's own time) in one
    ``markovmix ARGS`` process under ``python -X importtime``, and markovmix's slowest
    modules (their own time: a pydantic model's schema is built as its class is made)."""
    base = markovmix_command()
    script = base[1:] if base[0] == sys.executable else base
    err = run_process([sys.executable, "-X", "importtime", *script, *args])[2]
    own: dict[str, float] = {}
    mods = []
    for line in err.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _, name = line[len("import time:") :].split("|")
        name = name.strip()
        top = name.split(".")[0]
        own[top] = own.get(top, 0.0) + float(self_us) * 1e-6
        if top == "markovmix":
            mods.append((float(self_us) * 1e-6, name))
    ranked = sorted(own.items(), key=lambda kv: -kv[1])
    return {
        "total_s": sum(own.values()),
        "by_package": [{"package": k, "s": v} for k, v in ranked[:8]],
        "markovmix_modules": [{"module": n, "s": s} for s, n in sorted(mods, reverse=True)[:6]],
    }


# -- scenes ---------------------------------------------------------------------------


def layered(m: int) -> list[list[float]]:
    """The paper's loading on ``m`` cells: fine in the top seventh, middle in the next two,
    coarse below (cell ``j`` by the position of its centre)."""
    pos = (np.arange(m) + 0.5) / m * 7
    rows = [pos < 1, (pos >= 1) & (pos < 3), pos >= 3]
    return [r.astype(float).tolist() for r in rows]


def scene_of(
    name: str,
    cells: int,
    *,
    columns: int = 1,
    lateral: float = 0.0,
    flow: dict[str, Any] | None = None,
    state: np.ndarray | None = None,
) -> Any:
    """A ternary scene with the paper's rates and dispersion on ``cells`` cells (``columns``
    of them side by side), loaded as the paper's unless ``state`` is given."""
    spec: dict[str, Any] = {
        "name": name,
        "components": [{"name": x} for x in FEED],
        "segregation_rates": RATES,
        "dispersion": 0.2,
        "initial_state": layered(cells) if state is None else state.tolist(),
        "steps": 1,
    }
    if columns > 1:
        spec |= {"columns": columns, "lateral_dispersion": lateral}
    if flow is not None:
        spec["flow"] = flow
    return mm.load_scene(spec)


# -- the goals ------------------------------------------------------------------------


def compiled_run(scene: Any) -> Callable[[], Any]:
    """The compiled run alone for a chain scene (internal): the call that
    ``markovmix.engine.march._march_numba`` makes, with its arrays made once, so that
    what ``march`` adds around it can be told apart. The function returns the final state."""
    from markovmix.engine import compiled as cm

    c = mm.compile_scene(scene)
    S = np.ascontiguousarray(c.state[None, None], dtype=np.float64)  # (B, w, N, m)
    B, w, n, m = S.shape
    nu, d = np.ascontiguousarray(c.nu[None]), np.array([c.d])
    E = mm.displaceable(nu).astype(np.float64)
    totals = S.sum(axis=(1, 3))
    steps = c.steps
    viol = np.full((B, cm.VIOLATION_FIELDS), -1.0)
    dh, f, feed, prof = np.zeros(B), np.full(B, -1.0), np.zeros((B, 1, n)), np.ones((B, m))
    name = cm.variant(c.rule, n, m)
    block = cm.BLOCK if name == "blocked" else 0
    rest = (
        d, E, totals, 0, steps, 1, np.zeros(B, np.bool_), np.empty((B, steps + 1, n)),
        np.empty(0, np.int64), np.empty((B, 0, w * n, m)), m, viol, dh, f, prof, feed,
        np.empty((B, 0, n)), np.empty((B, 0, n)), block,
    )  # fmt: skip
    mark, gmark = cm.marker(name), cm.grid_marker(False)

    def run() -> np.ndarray:
        X = S.copy()
        cm.run_serial(mark, gmark, X, nu, *rest)
        return X[0, 0]

    return run


def paper_loop(repeats: int) -> dict[str, Any]:
    """Goal 1: ``simulate(scene)`` in a loop against the yardstick, after ``auto`` switched;
    and its parts (``march`` on arrays, the compiled run alone, ``compile_scene``)."""
    scene = mm.load_scene(PAPER)
    t0, calls, backend = time.perf_counter(), 0, ""
    while backend != "numba" and calls < 10_000:
        backend = mm.simulate(scene).backend
        calls += 1
    switch_s = time.perf_counter() - t0
    S0, nu, d, lift = yardstick.arrays(scene)
    steps = scene.steps
    c = mm.compile_scene(scene)
    S, nuB, dB = c.state[None], c.nu[None], np.array([c.d])
    t = paired(
        {
            "simulate": (lambda: mm.simulate(scene), 200),
            "yardstick": (lambda: yardstick.march(S0, nu, d, lift, steps), 200),
            "march": (lambda: march(S, nuB, dB, steps, backend="numba"), 200),
            "compiled": (compiled_run(scene), 200),
            "compile_scene": (lambda: mm.compile_scene(scene), 200),
        },
        repeats,
    )
    t["numpy"] = timed(lambda: mm.simulate(scene, backend="numpy"), max(3, repeats // 2), 5)
    return t | {
        "steps": steps,
        "backend": mm.simulate(scene).backend,
        "calls_to_switch": calls,
        "seconds_to_switch": switch_s,
        "profile": profile_top(lambda: mm.simulate(scene), 2000),
    }


def batch(quick: bool, repeats: int) -> dict[str, Any]:
    """Goal 2: B paper scenes (dispersion drawn in [0.1, 0.25]) through ``simulate_batch``,
    as a list and as ``vary``, against one compiled scene's rate (the yardstick, timed in
    the same rounds); ``march`` on their compiled arrays is the internal path."""
    B = 10**3 if quick else 10**4
    base = mm.load_scene(PAPER)
    T = base.steps
    ds = np.random.default_rng(1).uniform(0.1, 0.25, B)
    t0 = time.perf_counter()
    scenes = [base.replace(dispersion=float(x)) for x in ds]
    build = time.perf_counter() - t0
    cs = [mm.compile_scene(sc) for sc in scenes]
    S, nu = np.stack([c.state for c in cs]), np.stack([c.nu for c in cs])
    d = np.array([c.d for c in cs])
    S0, nu0, d0, lift = yardstick.arrays(base)
    reps = max(3, repeats // 2) if quick else repeats
    t = paired(
        {
            "scenes": (lambda: mm.simulate_batch(scenes), 1),
            "vary": (lambda: mm.simulate_batch(base, vary={"dispersion": ds}), 1),
            "march": (lambda: march(S, nu, d, T, backend="numba"), 1),
            "yardstick": (lambda: yardstick.march(S0, nu0, d0, lift, T), 200),
        },
        reps,
    )
    out: dict[str, Any] = {"B": B, "transitions": T, "build_s": build}
    for k in ("scenes", "vary", "march"):
        out[k] = t[k] | {"rate": B * T / t[k]["median"], "rate_max": B * T / t[k]["min"]}
    out["yardstick"] = t["yardstick"] | {"rate": T / t["yardstick"]["median"]}
    out["ran_on"] = mm.simulate_batch(scenes).backend
    out["profile"] = profile_top(lambda: mm.simulate_batch(scenes), 1, 10)
    out["profile_vary"] = profile_top(
        lambda: mm.simulate_batch(base, vary={"dispersion": ds}), 1, 10
    )
    return out


def rebalance_pass_of(S: np.ndarray) -> tuple[Callable[[], None], np.ndarray]:
    """One compiled pass over a copy ``X`` of scene 0 of ``S`` that reads every cell, applies
    the pending rebalance to it (factors 1: each cell divided by its sum) and writes it back
    (``markovmix.engine.compiled._finish``, internal): the memory traffic of a sweep without
    its arithmetic. Returns the pass and ``X``."""
    from markovmix.engine import compiled as cm

    X = np.array(S[0], dtype=np.float64)
    N = X.shape[0]
    wk = np.zeros((8, N))
    wk[cm._F] = 1.0
    K = cm.BLOCK
    R, cs, SQc = np.empty((N, K + 2)), np.empty(K + 2), np.empty((N, K + 2))
    empty = np.empty((1, 0, N, 1))
    return (lambda: cm._finish(X, X, wk, R, cs, SQc, True, False, 1, empty, -1, 0, 0)), X


def rebalance_pass(S: np.ndarray, repeats: int) -> float:
    """Seconds of :func:`rebalance_pass_of`'s pass, to set a sweep's cost against."""
    return timed(rebalance_pass_of(S)[0], repeats)["min"]


def per_transition_march(
    S: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    backend: str,
    steps: int,
    repeats: int,
    observe: Observe = Observe(),
) -> dict[str, Any]:
    """Seconds per transition of ``march`` on arrays (the internal path), from a run of
    ``steps + 1`` transitions and a run of 1."""
    run = lambda k: march(S, nu, d, k, backend=backend, observe=observe)  # noqa: E731
    return difference({"run": (run, 1, steps + 1)}, repeats)["run"]


def big_transition(quick: bool, repeats: int) -> dict[str, Any]:
    """Goal 4: one transition at m = 10^6 (N = 3, sigma included) through ``simulate``,
    in copies of the state; and the parts that bound it."""
    m = 10**5 if quick else 10**6
    S = np.random.default_rng(4).dirichlet(np.ones(3), size=m).T.copy()
    t0 = time.perf_counter()
    big = scene_of("big", m, state=S)
    build = time.perf_counter() - t0
    # the long run is about twice the fixed cost of a call (the scene's 3 m fractions made
    # an array), so that the noise of that cost is small against the difference; the
    # plain loop, several times slower a transition and with no fixed cost, runs fewer
    short, long_ = (4, 24) if quick else (4, 84)
    ys, yl = (1, 6) if quick else (1, 11)
    S0, nu0, d0, lift = yardstick.arrays(big)
    reps = 3
    diff = difference(
        {
            "simulate": (lambda k: mm.simulate(big, steps=k), short, long_),
            "march": (
                lambda k: march(S0[None], nu0[None], np.array([d0]), k, backend="numba"),
                short,
                long_,
            ),
            "march_no_sigma": (
                lambda k: march(
                    S0[None],
                    nu0[None],
                    np.array([d0]),
                    k,
                    backend="numba",
                    observe=Observe(sigma=False),
                ),  # fmt: skip
                short,
                long_,
            ),
            "yardstick": (lambda k: yardstick.march(S0, nu0, d0, lift, k), ys, yl),
        },
        reps,
    )
    from markovmix.engine.compiled import BLOCK

    return {
        "m": m,
        "block": BLOCK,
        "build_s": build,
        "backend": mm.simulate(big, steps=2).backend,
        "copy": copy_time(S, repeats),
        "rebalance_pass": rebalance_pass(S0[None], repeats),
        **diff,
        "profile": profile_top(lambda: mm.simulate(big, steps=long_), 1),
    }


def per_m_table(quick: bool, repeats: int) -> list[dict[str, Any]]:
    """Cost per transition of ``march`` on arrays against m (N = 3, sigma every transition),
    each backend, against ``np.copyto`` of the state and one rebalance pass."""
    rng = np.random.default_rng(1)
    rows = []
    for m in [7, 100, 1000, 10**4, 10**5] + ([] if quick else [10**6]):
        S = rng.random((1, 3, m))
        S /= S.sum(axis=-2, keepdims=True)
        nu = np.array(RATES)[None]
        d = np.array([0.2])
        row: dict[str, Any] = {"m": m, "copy": copy_time(S, repeats)}
        reps = max(3, repeats // 2)
        for backend in BACKENDS:
            work = 2e4 if backend == "numpy" else 2e6
            steps = int(max(2, min(2000, work // m)))
            row[backend] = per_transition_march(S, nu, d, backend, steps, reps)
        row["numba_no_sigma"] = per_transition_march(
            S, nu, d, "numba", row["numba"]["long"]["transitions"] - 1, reps, Observe(sigma=False)
        )
        row["rebalance_pass"] = rebalance_pass(S, reps)
        rows.append(row)
        print(
            f"  m={m:>8d}: copy {row['copy']:.3e}  numpy {row['numpy']['per']:.3e}  "
            f"numba {row['numba']['per']:.3e} s ({row['numba']['per'] / row['copy']:.2f} copies)",
            flush=True,
        )
    return rows


def grid_against_chain(quick: bool, repeats: int) -> dict[str, Any]:
    """Goal 6: on numba, seconds per cell-transition of a 64 x 64 grid (lateral dispersion
    0.1, with and without a flow) and of a chain of 4096 cells, through ``simulate``."""
    w = m = 64
    scenes = {
        "chain": scene_of("chain", w * m),
        "column": scene_of("column", m),
        "grid_closed": scene_of("grid-no-exchange", m, columns=w, lateral=0.0),
        "grid": scene_of("grid", m, columns=w, lateral=0.1),
        "grid_flow": scene_of(
            "grid-flow", m, columns=w, lateral=0.1, flow={"throughput": 0.05, "feed": FEED}
        ),
    }
    short, long_ = (5, 105) if quick else (20, 820)
    diff = difference(
        {
            k: ((lambda n, sc=sc: mm.simulate(sc, steps=n, backend="numba")), short, long_)
            for k, sc in scenes.items()
        },
        max(3, repeats // 2) if quick else repeats,
    )
    out: dict[str, Any] = {"columns": w, "cells_per_column": m, "cells": w * m}
    for k, v in diff.items():
        cells = m if k == "column" else w * m
        out[k] = v | {"per_cell": v["per"] / cells, "per_cell_median": v["per_median"] / cells}
    out["profile_grid"] = profile_top(lambda: mm.simulate(scenes["grid"], steps=long_), 1)
    return out


def engine_benchmarks(quick: bool, repeats: int) -> dict[str, Any]:
    """Every goal, and the table against m, in one run (``quick``: smaller sizes and fewer
    runs, a smoke test of every piece)."""
    out: dict[str, Any] = {"cores": os.cpu_count(), "quick": quick}
    print("engine 1: simulate(paper-ternary) in a loop against the yardstick", flush=True)
    out["loop"] = paper_loop(repeats)
    out["numba_threads"] = engine.numba_threads()
    lp = out["loop"]
    print(
        f"  simulate {fmt_t(lp['simulate']['median'])} ({lp['backend']}, switched after "
        f"{lp['calls_to_switch']} calls), yardstick {fmt_t(lp['yardstick']['median'])}",
        flush=True,
    )
    print("engine 2: simulate_batch of paper scenes against one compiled scene", flush=True)
    out["batch"] = batch(quick, repeats)
    b = out["batch"]
    print(
        f"  scenes {b['scenes']['rate']:.3g}/s, vary {b['vary']['rate']:.3g}/s, march "
        f"{b['march']['rate']:.3g}/s, yardstick {b['yardstick']['rate']:.3g}/s",
        flush=True,
    )
    print("engine 3: markovmix run --steps N on a cold cache against numpy", flush=True)
    out["cli_cold"] = cli_cold(20_000 if quick else 200_000, 1 if quick else 3)
    cc = out["cli_cold"]
    print(
        f"  default {cc['default']['median']:.2f} s (ran on {cc['ran_on']}), numpy "
        f"{cc['numpy']['median']:.2f} s",
        flush=True,
    )
    print("engine 4: one transition at large m through simulate", flush=True)
    out["big"] = big_transition(quick, repeats)
    g = out["big"]
    print(
        f"  m = {g['m']:g}: {g['simulate']['per'] / g['copy']:.1f} copies "
        f"({fmt_t(g['simulate']['per'])} a transition)",
        flush=True,
    )
    print("engine 4b: march on arrays against m (internal)", flush=True)
    out["per_m"] = per_m_table(quick, repeats)
    print("engine 5: the cold compile, and the command's start-up", flush=True)
    out["compile"] = compile_time(1 if quick else 2, 2 if quick else 5)
    out["startup"] = startup(3 if quick else 15)
    st = out["startup"]
    print(
        f"  compile {out['compile']['compile_s']:.1f} s; run {st['run']['median']:.3f} s, bare "
        f"{st['bare']['median']:.3f} s",
        flush=True,
    )
    print("engine 6: a 64 x 64 grid against a chain of 4096 cells", flush=True)
    out["grid"] = grid_against_chain(quick, repeats)
    gr = out["grid"]
    print(
        "  per cell-transition: "
        + ", ".join(f"{k} {fmt_t(gr[k]['per_cell'])}" for k in ("chain", "grid", "grid_flow")),
        flush=True,
    )
    return out


# -- the report -----------------------------------------------------------------------


def _verdict(ok: bool) -> str:
    return "met" if ok else "**not met**"


def _top(p: dict[str, Any], n: int = 4) -> str:
    """The first ``n`` rows of a profile, as ``name (share, own time per call)``."""
    return "; ".join(
        f"`{r['function']}` {100 * r['share']:.0f} % ({fmt_t(r['own_s'])})" for r in p["top"][:n]
    )


def engine_text(res: dict[str, Any]) -> list[str]:
    """The engine section of docs/performance.md: the goals, what bounds those missed, and
    the tables of the measurements."""
    E = res["engine"]
    G = goals(E)
    L = [
        "## The engine: backends, goals and where time goes",
        "",
        'Every run goes through `markovmix.march`; `backend="numpy"` is the vectorized '
        'kernel (the readable oracle), `backend="numba"` the whole run compiled (scenes on '
        f'{E["numba_threads"]} threads for large batches), `"auto"` the rule of '
        "`markovmix.engine.backend` (numba once loading or compiling it is repaid). The goals "
        "are ratios measured in one run of `python benchmarks/run.py --only engine` "
        "(`benchmarks/engine_bench.py`), each through the public API against a yardstick "
        "measured beside it: the plain compiled loop a user could write "
        "(`benchmarks/yardstick.py`: one scene, the paper's two stages, the rebalance and "
        "sigma every transition, no tuning; `tests/test_benchmarks.py` holds it to "
        "`simulate`), a copy of the state, the numpy backend, a bare Python. The two sides "
        "of a ratio are timed in alternation, repeat by repeat.",
        "",
        "### Goals",
        "",
        "| goal | limit | measured | | detail | load |",
        "|---|---|---|---|---|---|",
    ]
    loads = _group_loads(E)
    for g in G:
        L.append(
            f"| {g['what']} | {goal_limit(g)} | {goal_value(g)} | {_verdict(g['met'])} | "
            f"{g['detail']} | {loads[g['key']]} |"
        )
    L += ["", "### What bounds the goals that are missed", ""] + bounds_text(E, G) + [""]
    L += tables_text(E)
    return L


def _group_loads(E: dict[str, Any]) -> dict[str, str]:
    """The load average (1 min) at the start and end of each goal's group."""

    def f(load: list[float]) -> str:
        return f"{load[0]:.2f}–{load[1]:.2f}"

    gr = E["grid"]
    return {
        "loop": f(E["loop"]["simulate"]["load"]),
        "batch": f(E["batch"]["scenes"]["load"]),
        "vary": f(E["batch"]["vary"]["load"]),
        "cold": f(E["cli_cold"]["default"]["load"]),
        "big": f(E["big"]["simulate"]["long"]["load"]),
        "compile": f(E["compile"]["load"]),
        "startup": f(E["startup"]["run"]["load"]),
        "grid": f(gr["grid"]["long"]["load"]),
        "grid_flow": f(gr["grid_flow"]["long"]["load"]),
    }


def bounds_text(E: dict[str, Any], G: list[dict[str, Any]]) -> list[str]:
    """For each missed goal: by how much, and what the profile and the parts show bounds it.

    Long by one paragraph per goal, each computed from that goal's measurements.
    """
    missed = {g["key"]: g for g in G if not g["met"]}
    out = []
    lp = E["loop"]
    if "loop" in missed:
        g = missed["loop"]
        py = lp["simulate"]["median"] - lp["march"]["median"]
        y = lp["yardstick"]["median"]
        around = lp["simulate"]["median"] - lp["compiled"]["median"]
        out.append(
            f"- **`simulate` in a loop** is {g['ratio']:.2f}× the plain loop, {g['off']:.2f}× "
            f"over the goal (the goal is {fmt_t(2 * lp['yardstick']['median'])} a call). Timed "
            f"by parts: of its {fmt_t(lp['simulate']['median'])}, the compiled run alone "
            f"(internal) takes {fmt_t(lp['compiled']['median'])} (the plain loop "
            f"{fmt_t(lp['yardstick']['median'])}), `march` around it "
            f"{fmt_t(lp['march']['median'] - lp['compiled']['median'])} more (the validity "
            "bound, the mask, the buffers, the backend rule), and the facade the other "
            f"{fmt_t(py)}, of which compiling the scene from its spec is "
            f"{fmt_t(lp['compile_scene']['median'])}. cProfile of the call (own time): "
            f"{_top(lp['profile'], 6)}. "
            + (
                f"The Python around the compiled run, {fmt_t(around)}, is {around / y:.1f} "
                "times the plain loop's whole run: the goal needs a thinner path from a "
                "scene to the compiled run (its compiled arrays kept with the scene, fewer "
                "checks and buffers per call), a facade and engine change."
                if lp["compiled"]["median"] <= g["limit"] * y
                else f"The compiled run alone is {lp['compiled']['median'] / y:.1f}× the plain "
                "loop, over the goal by itself: the paper-size sweep needs to be faster, "
                "besides a thinner path to it."
            )
        )
    b = E["batch"]
    for key in ("batch", "vary"):
        if key in missed:
            g = missed[key]
            path = b["scenes" if key == "batch" else "vary"]
            prof = b["profile" if key == "batch" else "profile_vary"]
            out.append(
                f"- **`simulate_batch`{' with vary' if key == 'vary' else ''}** runs at "
                f"{g['ratio']:.2f}× one compiled scene's rate, {g['off']:.2f}× short of the "
                f"goal. `march` on the same compiled arrays alone (internal) runs at "
                f"{b['march']['rate'] / b['yardstick']['rate']:.2f}×: of the call's "
                f"{fmt_t(path['median'])}, the march is {fmt_t(b['march']['median'])} and the "
                f"rest, {fmt_t(path['median'] - b['march']['median'])}, is the facade. "
                f"cProfile (own time): {_top(prof, 5)}."
            )
    cc = E["cli_cold"]
    if "cold" in missed:
        g = missed["cold"]
        out.append(
            f"- **The long run on a cold cache** takes {g['ratio']:.2f}× numpy's time, "
            f"{g['off']:.2f}× over the goal; it ran on {', '.join(cc['ran_on'])}"
            + (f" ({'; '.join(cc['notes'])})" if cc["notes"] else "")
            + f". The cold compile alone is {E['compile']['compile_s']:.1f} s (goal 5)."
        )
    g4 = E["big"]
    if "big" in missed:
        g = missed["big"]
        c = g4["copy"]
        out.append(
            f"- **One transition at m = {_count(g4['m'])}** costs {g['ratio']:.1f} copies, "
            f"{g['off']:.1f}× over the goal ({g4['simulate']['per'] / (3 * g4['m']) * 1e9:.1f} ns "
            "per entry). Timed by parts: `march` on the arrays "
            f"{g4['march']['per'] / c:.1f} copies (the facade's cost is per call, not per "
            "transition: the two differ by the noise of that fixed cost); "
            f"without sigma {g4['march_no_sigma']['per'] / c:.1f} copies; one rebalance pass "
            "(read, rebalance and write every cell, no flux, cell by cell and not vectorized) "
            f"{g4['rebalance_pass'] / c:.1f} copies; the plain loop "
            f"{g4['yardstick']['per'] / c:.1f} copies. cProfile of the call: "
            f"{_top(g4['profile'], 3)} (the rest of the call's fixed cost is making the "
            "scene's arrays). The copy is what one read and one write of the state cost, so "
            "the rest is the sweep's arithmetic. The fused three-component sweep vectorizes "
            "its read and observation; its flux, fill and write loops touch about a dozen "
            "rows each, and LLVM declines the runtime overlap checks that many rows need "
            "(its remark 'too many memory checks needed', seen on the grid sweep's fill "
            "loop), so they stay scalar."
        )
    gr = E["grid"]
    w, mc = gr["columns"], gr["cells_per_column"]
    sweeps = w * gr["column"]["per"]
    for key in ("grid", "grid_flow"):
        if key in missed:
            g = missed[key]
            total = gr[key]["per"]
            share = min(sweeps / total, 1.0)
            head = (
                f"- **The grid{' with a flow' if key == 'grid_flow' else ''}** costs "
                f"{g['ratio']:.2f}× the chain per cell-transition, {g['off']:.2f}× over the "
                f"goal. Timed by parts, through `simulate`: one column of {mc} cells alone "
                f"costs {fmt_t(gr['column']['per_cell'])} per cell-transition, "
                f"{gr['column']['per_cell'] / gr['chain']['per_cell']:.2f}× the chain of "
                f"{gr['cells']}, so {w} such sweeps ({fmt_t(sweeps)} a transition) make "
                f"{100 * share:.0f} % of the grid's {fmt_t(total)}; the grid costs "
                f"{fmt_t(gr['grid_closed']['per'])} a transition with a lateral dispersion "
                f"of 0, {fmt_t(gr['grid']['per'])} with 0.1"
                + (
                    f" and {fmt_t(gr['grid_flow']['per'])} with the flow"
                    if key == "grid_flow"
                    else ""
                )
                + f". cProfile of the grid run: {_top(gr['profile_grid'], 2)}: all of it is "
                "the compiled run. "
            )
            if share >= 0.75:
                tail = (
                    "So the sweeps of short columns bound it, not the grid pass after them "
                    "(the lateral exchange, the transport and their rebalance): the blocked "
                    "sweep has a fixed cost per column sweep that a 4096-cell column spreads "
                    f"over 4096 cells and a {mc}-cell one over {mc}. The goal needs the grid's "
                    "columns swept together (or the small-column sweep for columns this "
                    "short), an engine change."
                )
            else:
                tail = (
                    "So the grid pass after the sweeps (the lateral exchange"
                    + (", the transport" if key == "grid_flow" else "")
                    + " and its rebalance, `markovmix.engine.compiled._grid_pass`), about "
                    f"{fmt_t(total - sweeps)} a transition, is a large part of it besides the "
                    "short columns' sweeps: the goal needs that pass fused into the sweeps, an "
                    "engine change."
                )
            out.append(head + tail)
    if "compile" in missed:
        g = missed["compile"]
        cp = E["compile"]
        runs = ", ".join(f"{r['compile_s']:.1f} s" for r in cp["runs"])
        top = "; ".join(f"`{r['function']}` {r['s']:.1f} s" for r in cp["profile"]["top"][:5])
        out.append(
            f"- **The cold compile** takes {g['ratio']:.1f} s, {g['off']:.1f}× the goal "
            f"(runs: {runs}; {cp['compile_cpu_s']:.1f} s of CPU, "
            + (
                "so it is one core's work, not spread over the cores"
                if cp["compile_cpu_s"] >= 0.8 * cp["compile_s"]
                else "less than its wall time: the rest waited (the machine's load, the disk)"
            )
            + "). numba's compile events in a new process on an empty "
            f"cache ({cp['profile']['compile_s']:.1f} s of compiling there), each compiled "
            f"function's own time: {top}. The goal needs less code for numba to type and "
            "optimise on the first run (fewer, smaller specialisations of the loop and the "
            "sweep), an engine change; `markovmix compile` pays it ahead of time."
        )
    if "startup" in missed:
        g = missed["startup"]
        st = E["startup"]
        im = st["imports"]
        pk = "; ".join(f"{r['package']} {fmt_t(r['s'])}" for r in im["by_package"][:4])
        mods = "; ".join(f"`{r['module']}` {fmt_t(r['s'])}" for r in im["markovmix_modules"][:4])
        out.append(
            f"- **The command's start-up** is {g['ratio']:.2f}× a bare Python importing "
            f"numpy, scipy and pydantic, {g['off']:.2f}× over the goal. Whole processes, "
            f"medians: Python alone {st['python']['median']:.3f} s, the three dependencies "
            f"{st['bare']['median']:.3f} s, `import markovmix` {st['import']['median']:.3f} s, "
            f"the command's module {st['import_cli']['median']:.3f} s, the run "
            f"{st['run']['median']:.3f} s. `python -X importtime` of the run (own time by "
            f"package, {fmt_t(im['total_s'])} in all): {pk}; markovmix's slowest modules: "
            f"{mods} (a pydantic model's schema is built as its class is made). So importing "
            "markovmix itself, not the run, is what the goal needs cut: fewer modules "
            "loaded by `markovmix run` (the studies, fitting and physical scenes it does not "
            "use) and lighter model classes, a change in the package."
        )
    return out or ["Every goal above is met."]


def tables_text(E: dict[str, Any]) -> list[str]:
    """The measurements behind the goals, and the cost per transition against m.

    Long by the tables it writes, one block each.
    """
    lp, b, g4, gr = E["loop"], E["batch"], E["big"], E["grid"]
    L = [
        "### The paper's case in-process",
        "",
        f"`simulate(scene)` on `paper-ternary` ({lp['steps']} transitions, sigma every "
        f"transition) with default arguments: `auto` ran numpy for the first "
        f"{lp['calls_to_switch'] - 1} calls ({lp['seconds_to_switch']:.2f} s) and numba from "
        "then on. Medians of alternated repeats, each of 200 calls:",
        "",
        "| path | per call | vs the plain loop |",
        "|---|---|---|",
    ]
    y = lp["yardstick"]["median"]
    for label, key in (
        ("`simulate(scene)`, auto (numba)", "simulate"),
        ('`simulate(scene, backend="numpy")`', "numpy"),
        ("`march` on the compiled arrays, numba (internal)", "march"),
        ("the compiled run alone, numba (internal)", "compiled"),
        ("`compile_scene(scene)` (part of `simulate`)", "compile_scene"),
        ("the plain compiled loop (`benchmarks/yardstick.py`)", "yardstick"),
    ):
        L.append(f"| {label} | {fmt_t(lp[key]['median'])} | {lp[key]['median'] / y:.2f}× |")
    L += [
        "",
        f"### {_count(b['B'])} paper scenes in one call",
        "",
        f"The paper's case with its dispersion drawn in [0.1, 0.25], {b['transitions']} "
        f"transitions each, built before the call (building {b['B']} scenes with "
        f"`scene.replace` took {b['build_s']:.2f} s more); `simulate_batch` ran on "
        f"{b['ran_on']}. Scene-transitions per second from the median wall time:",
        "",
        "| path | wall time | scene-transitions/s | vs one compiled scene |",
        "|---|---|---|---|",
    ]
    yr = b["yardstick"]["rate"]
    for label, key in (
        ("`simulate_batch(scenes)`", "scenes"),
        ('`simulate_batch(scene, vary={"dispersion": array})`', "vary"),
        ("`march` on the compiled arrays, numba (internal path)", "march"),
    ):
        L.append(
            f"| {label} | {fmt_t(b[key]['median'])} | {_rate(b[key]['rate'])} | "
            f"{b[key]['rate'] / yr:.2f}× |"
        )
    L.append(
        f"| one scene, the plain compiled loop | {fmt_t(b['yardstick']['median'])} | "
        f"{_rate(yr)} | 1× |"
    )
    c = g4["copy"]
    L += [
        "",
        f"### One transition at m = {_count(g4['m'])}",
        "",
        f"N = 3, random full cells, the paper's rates; seconds per transition from runs of "
        f"{g4['simulate']['short']['transitions']} and {g4['simulate']['long']['transitions']} "
        f"transitions (minima of {g4['simulate']['long']['repeats']} alternated repeats); "
        f"`np.copyto` of the state takes {fmt_t(c)}. `simulate` ran on {g4['backend']}.",
        "",
        "| path | per transition | copies |",
        "|---|---|---|",
    ]
    for label, key in (
        ("`simulate(scene, steps=k)`", "simulate"),
        ("`march` on the arrays, numba (internal)", "march"),
        ("`march`, numba, without sigma (internal)", "march_no_sigma"),
        ("the plain compiled loop", "yardstick"),
    ):
        L.append(f"| {label} | {fmt_t(g4[key]['per'])} | {g4[key]['per'] / c:.1f} |")
    L.append(
        f"| one rebalance pass, no flux (internal) | {fmt_t(g4['rebalance_pass'])} | "
        f"{g4['rebalance_pass'] / c:.1f} |"
    )
    L += [
        "",
        "### A grid against a chain of as many cells",
        "",
        f"On numba, through `simulate`: seconds per cell-transition (sigma included) from "
        f"runs of {gr['chain']['short']['transitions']} and {gr['chain']['long']['transitions']} "
        "transitions; the paper's rates and loading.",
        "",
        "| scene | per transition | per cell-transition | vs the chain |",
        "|---|---|---|---|",
    ]
    ch = gr["chain"]["per_cell"]
    for label, key in (
        (f"chain of {gr['cells']} cells", "chain"),
        (f"one column of {gr['cells_per_column']} cells alone", "column"),
        (f"{gr['columns']} columns of {gr['cells_per_column']} cells, lateral 0", "grid_closed"),
        (f"{gr['columns']} columns of {gr['cells_per_column']} cells, lateral 0.1", "grid"),
        ("the same with a flow (throughput 0.05)", "grid_flow"),
    ):
        L.append(
            f"| {label} | {fmt_t(gr[key]['per'])} | {fmt_t(gr[key]['per_cell'])} | "
            f"{gr[key]['per_cell'] / ch:.2f}× |"
        )
    cc, cp, st = E["cli_cold"], E["compile"], E["startup"]
    L += [
        "",
        "### The first call",
        "",
        "Whole processes (`markovmix` as a user types it), each cold run on its own empty "
        "`NUMBA_CACHE_DIR`:",
        "",
        "| process | median | runs |",
        "|---|---|---|",
        f"| `{cc['default']['command']}`, cold cache, default backend (ran on "
        f"{', '.join(cc['ran_on'])}) | {cc['default']['median']:.2f} s | {cc['default']['runs']} |",
        f"| `{cc['numpy']['command']}` | {cc['numpy']['median']:.2f} s | {cc['numpy']['runs']} |",
    ]
    for r in cp["runs"]:
        L.append(
            f"| `{cp['command']}`, cold cache, then warm | {r['cold_s']:.1f} s, then "
            f"{r['warm_median_s']:.2f} s: compile {r['compile_s']:.1f} s "
            f"({r['compile_cpu_s']:.1f} s of CPU) | 1 + "
            f"{r['warm_runs']} |"
        )
    L += []
    for key in ("run", "import_cli", "import", "bare", "python"):
        warm = ", warm" if key == "run" else ""
        L.append(
            f"| `{st[key]['command']}`{warm} | {st[key]['median']:.3f} s | {st[key]['runs']} |"
        )
    warm_numba = float(np.median([r["warm_median_s"] for r in cp["runs"]]))
    L += [
        "",
        f"Loading the compiled engine from a warm cache costs about "
        f"{warm_numba - st['run']['median']:.2f} s in a new process: the warm `--backend "
        f"numba` run ({warm_numba:.2f} s) minus the default run, which stays on numpy for "
        "the paper's 300 transitions. That load, and on a cold cache the compile, is what "
        "`auto` weighs against the run's estimated numpy time (`markovmix.engine.backend`).",
        "",
    ]
    said = sorted(set(cc["notes"]) | {r["note"] for r in cp["runs"] if r["note"]})
    if said:
        # double backticks: the notes quote a command in single ones
        L += ["What the cold runs said: " + "; ".join(f"`` {n} ``" for n in said) + ".", ""]
    L += [
        "### Cost per transition against m (N = 3), internal",
        "",
        "Seconds per transition of `march` on arrays (the internal path beneath `simulate`), "
        "sigma every transition, from the difference of a long and a one-transition run; "
        "*copies* is that over `np.copyto` of the state.",
        "",
        "| m | copy | rebalance pass | numpy | numba | numba, no sigma | numpy / copy | "
        "numba / copy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in E["per_m"]:
        L.append(
            f"| {r['m']:g} | {fmt_t(r['copy'])} | {fmt_t(r['rebalance_pass'])} | "
            f"{fmt_t(r['numpy']['per'])} | {fmt_t(r['numba']['per'])} | "
            f"{fmt_t(r['numba_no_sigma']['per'])} | {r['numpy']['per'] / r['copy']:.0f} | "
            f"{r['numba']['per'] / r['copy']:.1f} |"
        )
    L += [
        "",
        "*Rebalance pass*: one compiled pass that reads each cell, applies the pending "
        "rebalance and writes it back (`markovmix.engine.compiled._finish`): the memory "
        "traffic of a sweep without its arithmetic. Where a transition costs many times that "
        "pass, the sweep is bound by its arithmetic, not by memory.",
        "",
    ]
    return L


def engine_figure(res: dict[str, Any], ax_m: Any, ax_g: Any) -> None:
    """Left: cost per transition against m (``march``, internal); right: each goal's
    measured ratio over its limit (below 1: met)."""
    E = res["engine"]
    ms = [r["m"] for r in E["per_m"]]
    for key, lab in (("numpy", "numpy backend"), ("numba", "numba backend")):
        ax_m.loglog(ms, [r[key]["per"] for r in E["per_m"]], marker="o", label=lab)
    ax_m.loglog(ms, [r["copy"] for r in E["per_m"]], marker=".", label="np.copyto of the state")
    ax_m.set_xlabel("cells m (N = 3)")
    ax_m.set_ylabel("seconds per transition (with sigma)")
    ax_m.set_title("march on arrays (internal): one transition against m")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=7)
    G = goals(E)
    y = np.arange(len(G))
    ax_g.barh(y, [g["off"] for g in G], color=["C2" if g["met"] else "C3" for g in G])
    ax_g.axvline(1.0, color="k", lw=1)
    ax_g.set_xscale("log")
    ax_g.set_yticks(y, [g["label"].replace("`", "") for g in G], fontsize=8)
    ax_g.invert_yaxis()
    ax_g.set_xlabel("measured / goal (≤ 1: met)")
    ax_g.set_title("the goals, through the public API")
    ax_g.grid(True, axis="x", which="both", alpha=0.3)
