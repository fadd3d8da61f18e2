"""Measurements of the engine (markovmix.engine.march.march) for each backend, and their report.

Everything is timed through the public entry points a user calls: ``simulate`` for one
scene, ``march`` (what ``simulate`` and ``simulate_batch`` call) for arrays, and the
``markovmix`` command as a whole process. Used by ``benchmarks/run.py``; the text of
docs/performance.md's engine section is written by :func:`engine_text` from the numbers.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from report import fmt_t

import markovmix as mm
from markovmix.engine import march as engine
from markovmix.engine.march import Observe, march

BACKENDS = ("numpy", "numba")


def timed(fn: Callable[[], Any], repeats: int, inner: int = 1) -> dict[str, Any]:
    """Median and min wall time of ``fn`` (after one warm-up call), per call."""
    fn()
    wall = []
    load0 = os.getloadavg()[0]
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        wall.append((time.perf_counter() - t0) / inner)
    return {
        "median": float(np.median(wall)),
        "min": float(np.min(wall)),
        "max": float(np.max(wall)),
        "repeats": repeats,
        "inner": inner,
        "load": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }


def scenes(rng: np.random.Generator, B: int, N: int, m: int):
    """``B`` valid random scenes: states, rates within the validity bound, d = 0.2."""
    S = rng.random((B, N, m))
    S /= S.sum(axis=-2, keepdims=True)
    nu = np.triu(rng.uniform(0.05, 1.0, (B, N, N)), 1)
    nu *= 0.25 / nu.max(axis=(-2, -1), keepdims=True)  # 2d + 2 max nu <= 0.9
    return S, nu, np.full(B, 0.2)


def per_transition(
    S, nu, d, backend: str, steps: int, repeats: int, observe: Observe = Observe()
) -> dict[str, Any]:
    """Seconds per transition of ``march`` with sigma every transition (what ``simulate``
    asks), from the difference of a run of ``steps + 1`` and a run of 1 transition, so that
    the fixed cost of a call is not counted."""
    one = timed(lambda: march(S, nu, d, 1, backend=backend, observe=observe), repeats)
    many = timed(lambda: march(S, nu, d, steps + 1, backend=backend, observe=observe), repeats)
    per = max(many["min"] - one["min"], 0.0) / steps
    return {"per": per, "call_1": one, "call_n": many, "steps": steps}


def rebalance_pass(S: np.ndarray, repeats: int) -> float:
    """Seconds of one compiled pass that reads every cell, applies a rebalance to it and
    writes it back (``markovmix.engine.compiled._finish``): the memory traffic of a sweep
    without its arithmetic, to set the sweep's cost against."""
    from markovmix.engine import compiled as cm

    X = S[0].copy()
    N, m = X.shape
    wk = np.zeros((8, N))
    wk[cm._F] = 1.0
    R, cs = np.empty((N, cm.BLOCK + 2)), np.empty(cm.BLOCK + 2)
    empty = np.empty((1, 0, N, m))
    return timed(
        lambda: cm._finish(X, X, wk, R, cs, np.empty((N, 0)), True, False, 1, empty, -1, 0), repeats
    )["min"]


def copy_time(S: np.ndarray, repeats: int) -> float:
    buf = np.empty_like(S)
    return timed(lambda: np.copyto(buf, S), repeats, 5)["min"]


def process_times(cmd: list[str], runs: int) -> dict[str, Any]:
    """Wall time of ``cmd`` as a whole process (after one warm-up run), ``runs`` times."""
    subprocess.run(cmd, check=True, capture_output=True)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        ts.append(time.perf_counter() - t0)
    return {
        "min": min(ts),
        "median": float(np.median(ts)),
        "max": max(ts),
        "runs": runs,
        "command": " ".join(["markovmix"] + cmd[3:]),
    }


def compile_seconds() -> dict[str, Any]:
    """First call of the numba backend in a new process with an empty cache (compiles),
    and again with that cache (loads), as whole-process time of a one-line script."""
    code = (
        "import time, markovmix as mm; s = mm.load_scene('paper-ternary'); "
        "t = time.perf_counter(); mm.simulate(s, backend='numba'); "
        "print(time.perf_counter() - t)"
    )
    cache = tempfile.mkdtemp(prefix="markovmix-numba-cache-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    try:
        first = float(
            subprocess.run(
                [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
            ).stdout
        )
        again = [
            float(
                subprocess.run(
                    [sys.executable, "-c", code],
                    env=env,
                    check=True,
                    capture_output=True,
                    text=True,
                ).stdout
            )
            for _ in range(3)
        ]
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return {"first_call_s": first, "cached_first_call_s": min(again)}


def engine_benchmarks(quick: bool, repeats: int) -> dict[str, Any]:
    rng = np.random.default_rng(1)
    out: dict[str, Any] = {
        "numba_threads": engine.numba_threads(),
        "auto_seconds": engine.AUTO_SECONDS,
    }
    scene = mm.load_scene("paper-ternary")

    print("engine: the paper's case in-process (300 transitions, sigma)", flush=True)
    paper = {}
    for backend in BACKENDS:
        inner = 5 if backend == "numpy" else 200
        paper[backend] = timed(lambda b=backend: mm.simulate(scene, backend=b), repeats, inner)
    paper["auto"] = timed(lambda: mm.simulate(scene), repeats, 200)
    paper["auto_backend"] = mm.simulate(scene).backend
    # where the time of the numba case goes: march on arrays, and the compiled run alone
    c = mm.compile_scene(scene)
    S0, nu0, d0 = c.state[None], c.nu[None], np.array([c.d])
    paper["march"] = timed(lambda: march(S0, nu0, d0, 300, backend="numba"), repeats, 200)
    from markovmix.engine import compiled as cm

    E = engine.displaceable(nu0).astype(float)
    sig_b = np.empty((1, 301, 3))
    args = (
        nu0,
        d0,
        E,
        S0.sum(axis=-1),
        0,
        300,
        1,
        np.zeros(1, bool),
        sig_b,
        np.empty(0, np.int64),
        np.empty((1, 0, 3, 7)),
        7,
        np.zeros((1, 6)),
    )
    paper["compiled"] = timed(lambda: cm.run_serial(S0.copy(), *args), repeats, 200)
    out["paper"] = paper
    for k in ("numpy", "numba", "auto", "march", "compiled"):
        print(f"  {k}: {paper[k]['median'] * 1e3:.3f} ms", flush=True)

    print("engine: cost per transition against m (N = 3), sigma every transition", flush=True)
    per_m = []
    ms = [7, 100, 1000, 10**4, 10**5] + ([] if quick else [10**6])
    for m in ms:
        S, nu, d = scenes(rng, 1, 3, m)
        row: dict[str, Any] = {"m": m, "copy": copy_time(S, repeats)}
        for backend in BACKENDS:
            work = 2e4 if backend == "numpy" else 2e6
            steps = int(max(2, min(2000, work // m)))
            row[backend] = per_transition(S, nu, d, backend, steps, max(3, repeats // 2))
        row["numba_no_sigma"] = per_transition(
            S, nu, d, "numba", row["numba"]["steps"], max(3, repeats // 2), Observe(sigma=False)
        )
        row["rebalance_pass"] = rebalance_pass(S, max(3, repeats // 2))
        per_m.append(row)
        print(
            f"  m={m:>8d}: copy {row['copy']:.3e}  numpy {row['numpy']['per']:.3e}  "
            f"numba {row['numba']['per']:.3e} s  ({row['numba']['per'] / row['copy']:.2f} "
            "copies)",
            flush=True,
        )
    out["per_m"] = per_m

    print("engine: cost against N", flush=True)
    m_n = 10**4 if quick else 10**5
    per_n = []
    for N in (2, 3, 4, 6, 8):
        S, nu, d = scenes(rng, 1, N, m_n)
        row = {"N": N, "copy": copy_time(S, repeats)}
        for backend in BACKENDS:
            row[backend] = per_transition(
                S, nu, d, backend, 4 if backend == "numpy" else 40, max(3, repeats // 2)
            )
        per_n.append(row)
        print(
            f"  N={N}: numpy {row['numpy']['per']:.3e}  numba {row['numba']['per']:.3e} s",
            flush=True,
        )
    out["per_n"] = per_n
    out["m_for_n"] = m_n

    print("engine: cost per scene-transition against the batch size (N = 3, m = 7)", flush=True)
    per_b = []
    for B in (1, 10, 100, 1000, 10**4) + (() if quick else (10**5,)):
        S, nu, d = scenes(rng, B, 3, 7)
        row = {"B": B}
        for backend in BACKENDS:
            T = int(max(2, min(300, (3e4 if backend == "numpy" else 3e6) // B)))
            tm = timed(
                lambda S=S, nu=nu, d=d, b=backend, T=T: march(S, nu, d, T, backend=b),
                max(3, repeats // 2),
            )
            row[backend] = tm | {"transitions": T, "per_scene_transition": tm["min"] / (T * B)}
        per_b.append(row)
        print(
            f"  B={B:>6d}: numpy {row['numpy']['per_scene_transition']:.3e}  numba "
            f"{row['numba']['per_scene_transition']:.3e} s",
            flush=True,
        )
    out["per_b"] = per_b

    B, T = 10**4, 300
    S, nu, d = scenes(rng, B, 3, 7)
    tb = timed(lambda: march(S, nu, d, T, backend="numba"), max(3, repeats // 2))
    out["batch"] = {
        "B": B,
        "transitions": T,
        "numba": tb,
        "rate": B * T / tb["min"],
        "rate_median": B * T / tb["median"],
    }
    print(f"engine: batch of {B} x {T}: {out['batch']['rate']:.3g} scene-transitions/s", flush=True)

    print("engine: where auto switches", flush=True)
    auto = []
    for steps in (100, 300, 1000, 3000, 10_000, 30_000):
        est = engine.estimated_numpy_seconds(1, 3, 7, steps)
        meas = timed(lambda s=steps: mm.simulate(scene, steps=s, backend="numpy"), 3)["min"]
        auto.append(
            {
                "steps": steps,
                "estimate_s": est,
                "numpy_s": meas,
                "picks": "numba" if est >= engine.AUTO_SECONDS else "numpy",
            }
        )
    out["auto"] = auto

    print("engine: compile and load", flush=True)
    out["compile"] = compile_seconds()
    print(
        f"  first call {out['compile']['first_call_s']:.1f} s, from the cache "
        f"{out['compile']['cached_first_call_s']:.2f} s",
        flush=True,
    )

    print("engine: markovmix run paper-ternary as a whole process", flush=True)
    exe = [sys.executable, "-m", "markovmix", "run", "paper-ternary"]
    runs = 5 if quick else 15
    out["cli"] = {
        "auto": process_times(exe, runs),
        "numba": process_times(exe + ["--backend", "numba"], runs),
        "numpy": process_times(exe + ["--backend", "numpy"], runs),
    }
    for k, v in out["cli"].items():
        print(f"  {k}: min {v['min']:.3f} s, median {v['median']:.3f} s", flush=True)
    return out


# -- the report -----------------------------------------------------------------------


def _verdict(ok: bool) -> str:
    return "met" if ok else "**not met**"


def engine_text(res: dict[str, Any]) -> list[str]:
    E = res["engine"]
    p = E["paper"]
    big = E["per_m"][-1]
    copies = big["numba"]["per"] / big["copy"]
    b = E["batch"]
    cli = E["cli"]
    L = [
        "## The engine: backends, goals and where time goes",
        "",
        'Every run goes through `markovmix.march`; `backend="numpy"` is the '
        'vectorized kernel (the readable oracle), `backend="numba"` the whole run compiled '
        f"(one sweep of the state per step, scenes on {E['numba_threads']} threads for "
        'large batches), `"auto"` picks numba where it is loaded or the run\'s estimated numpy '
        f"time is at least {E['auto_seconds']:g} s. Measured with `python benchmarks/run.py` "
        "(the engine section is `benchmarks/engine_bench.py`).",
        "",
        "### Goals",
        "",
        "| goal | measured | |",
        "|---|---|---|",
        f"| the paper's case (300 transitions with sigma) in-process after the first call, "
        f"≤ 0.1 ms | numba {fmt_t(p['numba']['median'])} (min {fmt_t(p['numba']['min'])}); "
        f"auto ({p['auto_backend']}) {fmt_t(p['auto']['median'])}; numpy "
        f"{fmt_t(p['numpy']['median'])}. Of the numba time, `march` on the compiled arrays "
        f"takes {fmt_t(p['march']['median'])} and the compiled run itself "
        f"{fmt_t(p['compiled']['median'])}; the rest is the facade (compiling the scene, "
        f"checks, the result) | {_verdict(p['numba']['median'] <= 1e-4)} |",
        f"| one transition at m = {big['m']:g}, N = 3, rebalance and sigma included, ≤ 3 "
        f"copies of the state | numba {fmt_t(big['numba']['per'])} = {copies:.1f} copies "
        f"(copy {fmt_t(big['copy'])}); numpy {big['numpy']['per'] / big['copy']:.0f} copies "
        f"| {_verdict(copies <= 3)} |",
        f"| {b['B']} paper-size scenes in one batch, ≥ 10⁷ scene-transitions/s | "
        f"{b['rate']:.3g}/s (median {b['rate_median']:.3g}/s) | {_verdict(b['rate'] >= 1e7)} |",
        f"| `markovmix run paper-ternary` as a whole process, cache warm, ≤ 0.6 s | auto "
        f"{cli['auto']['median']:.3f} s, `--backend numba` {cli['numba']['median']:.3f} s, "
        f"`--backend numpy` {cli['numpy']['median']:.3f} s (medians of {cli['auto']['runs']}) "
        f"| {_verdict(cli['auto']['median'] <= 0.6)} (auto) |",
        "",
        f"First call of the numba backend in a new process: {E['compile']['first_call_s']:.1f} s "
        "with an empty cache (numba compiles the engine once, then writes it next to the "
        f"module), {E['compile']['cached_first_call_s']:.2f} s when the cache is there "
        "(importing numba and loading the machine code). That load is why `auto` stays on "
        "numpy for short runs in a process that has not loaded numba yet.",
        "",
    ]
    L += ["### What bounds the goals that are missed", ""] + bounds_text(E) + [""]
    L += [
        "### Cost per transition against m (N = 3)",
        "",
        "Seconds per transition of `march` with sigma every transition (as `simulate`), from "
        "the difference of a long and a one-transition run; *copies* is that over "
        "`np.copyto` of the state.",
        "",
        "| m | copy | rebalance pass | numpy | numba | numba, no sigma | numpy / copy | "
        "numba / copy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in E["per_m"]:
        L.append(
            f"| {r['m']:g} | {fmt_t(r['copy'])} | {fmt_t(r['rebalance_pass'])} | "
            f"{fmt_t(r['numpy']['per'])} | "
            f"{fmt_t(r['numba']['per'])} | {fmt_t(r['numba_no_sigma']['per'])} | "
            f"{r['numpy']['per'] / r['copy']:.0f} | {r['numba']['per'] / r['copy']:.1f} |"
        )
    L += [
        "",
        "*Rebalance pass*: one compiled pass that reads each cell, applies the "
        "rebalance and writes it back (`markovmix.engine.compiled._finish`): the memory "
        "traffic of a sweep "
        "without its arithmetic. Where the numba transition costs many times that pass, "
        "the sweep is bound by its arithmetic (about a dozen short vectorized loops over "
        "each block of cells), not by memory.",
    ]
    L += [
        "",
        f"### Cost against N (m = {E['m_for_n']:g})",
        "",
        "| N | numpy | numba | numba per entry |",
        "|---|---|---|---|",
    ]
    for r in E["per_n"]:
        L.append(
            f"| {r['N']} | {fmt_t(r['numpy']['per'])} | {fmt_t(r['numba']['per'])} | "
            f"{r['numba']['per'] / (r['N'] * E['m_for_n']) * 1e9:.2f} ns |"
        )
    L += [
        "",
        "### Cost per scene-transition against the batch size (N = 3, m = 7)",
        "",
        "| scenes | numpy | numba |",
        "|---|---|---|",
    ]
    for r in E["per_b"]:
        L.append(
            f"| {r['B']:g} | {fmt_t(r['numpy']['per_scene_transition'])} | "
            f"{fmt_t(r['numba']['per_scene_transition'])} |"
        )
    L += [
        "",
        "### Where `auto` switches",
        "",
        "`auto` loads numba when the estimated numpy time of the run reaches "
        f"{E['auto_seconds']:g} s (about what importing numba and loading the cached engine "
        "cost, above). For one paper-size scene:",
        "",
        "| transitions | estimated numpy time | measured numpy time | auto picks |",
        "|---|---|---|---|",
    ]
    for r in E["auto"]:
        L.append(
            f"| {r['steps']} | {fmt_t(r['estimate_s'])} | {fmt_t(r['numpy_s'])} | {r['picks']} |"
        )
    L.append("")
    return L


def bounds_text(E: dict[str, Any]) -> list[str]:
    """Where the time of each engine goal goes, from the measurements (a profile by parts:
    the facade against march against the compiled run, sigma against no sigma, the
    rebalance pass against the whole transition, one thread against two)."""
    p = E["paper"]
    big = E["per_m"][-1]
    n_entries = 3 * big["m"]
    per_entry = big["numba"]["per"] / n_entries * 1e9
    small = E["per_m"][0]
    serial = min(r["numba"]["per_scene_transition"] for r in E["per_b"] if r["B"] <= 100)
    batch = E["batch"]["numba"]["min"] / (E["batch"]["B"] * E["batch"]["transitions"])
    out = []
    if p["numba"]["median"] > 1e-4:
        out.append(
            f"- **The paper's case** ({fmt_t(p['numba']['median'])} against 0.1 ms): the compiled "
            f"run itself takes {fmt_t(p['compiled']['median'])}, "
            f"{small['numba']['per'] * 1e9:.0f} ns a transition of 21 entries; `march` adds "
            f"{fmt_t(p['march']['median'] - p['compiled']['median'])} of Python (the validity "
            "bound, the displaceable mask, buffers, the call) and `simulate` another "
            f"{fmt_t(p['numba']['median'] - p['march']['median'])} (compiling the scene from its "
            "spec, the memory check, the result). "
            + (
                "The Python around the run, "
                f"{fmt_t(p['numba']['median'] - p['compiled']['median'])}, is itself more "
                "than the goal: it needs the compiled arrays kept with the scene "
                "and a thinner path into the compiled code, besides a faster small-scene sweep."
                if p["numba"]["median"] - p["compiled"]["median"] >= 1e-4
                else "The compiled run fits in the goal; the Python around it does not."
            )
        )
    if big["numba"]["per"] / big["copy"] > 3:
        out.append(
            f"- **One transition at m = {big['m']:g}** ({big['numba']['per'] / big['copy']:.1f} "
            f"copies against 3): {per_entry:.1f} ns per entry. Without sigma it costs "
            f"{big['numba_no_sigma']['per'] / big['copy']:.1f} copies, so the observation is "
            f"{100 * (1 - big['numba_no_sigma']['per'] / big['numba']['per']):.0f} % of it; the "
            "rebalance pass alone (read, rebalance and write every cell, no flux) costs "
            f"{big['rebalance_pass'] / big['copy']:.1f} copies. The sweep reads and writes the "
            "state once, as designed, but its arithmetic (a dozen vectorized loops over each "
            "block of 256 cells: the rebalance, the stage-1 flux, the fill, the final flux, "
            "the totals) costs several times the memory traffic: the goal needs the block's "
            "loops fused, which for a general N means code specialised to N."
        )
    if E["batch"]["rate"] < 1e7:
        out.append(
            f"- **10⁴ paper-size scenes** ({E['batch']['rate']:.3g}/s against 10⁷/s): "
            f"{batch * 1e9:.0f} ns per scene-transition on {E['numba_threads']} threads against "
            f"{serial * 1e9:.0f} ns on one (batches of up to 100 scenes), so the threads scale; "
            "what is missing is the cost of one small transition, the same bound as the paper's "
            "case."
        )
    return out or ["Every goal above is met."]


def engine_figure(res: dict[str, Any], ax_m: Any, ax_b: Any) -> None:
    E = res["engine"]
    ms = [r["m"] for r in E["per_m"]]
    for key, lab in (("numpy", "numpy backend"), ("numba", "numba backend")):
        ax_m.loglog(ms, [r[key]["per"] for r in E["per_m"]], marker="o", label=lab)
    ax_m.loglog(ms, [r["copy"] for r in E["per_m"]], marker=".", label="np.copyto of the state")
    ax_m.set_xlabel("cells m (N = 3)")
    ax_m.set_ylabel("seconds per transition (with sigma)")
    ax_m.set_title("one transition against m")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=7)
    bs = [r["B"] for r in E["per_b"]]
    for key, lab in (("numpy", "numpy backend"), ("numba", "numba backend")):
        ax_b.loglog(bs, [r[key]["per_scene_transition"] for r in E["per_b"]], marker="o", label=lab)
    ax_b.set_xlabel("scenes in the batch (N = 3, m = 7)")
    ax_b.set_ylabel("seconds per scene-transition")
    ax_b.set_title("batches of paper-size scenes")
    ax_b.grid(True, which="both", alpha=0.3)
    ax_b.legend(fontsize=7)
