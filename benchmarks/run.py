"""Speed against error, and the engine's cost, of markovmix. One command:

    python benchmarks/run.py            # full run (about 15 min on 2 cores)
    python benchmarks/run.py --quick    # smaller sizes, a smoke test (a few minutes;
                                        # --only engine: about a minute);
                                        # writes to /tmp/markovmix-quick/, not docs/

Writes docs/performance.md, docs/figures/work_precision.png, docs/figures/engine.png
and the raw numbers to benchmarks/results.json. Not part of the test suite.

What is measured
----------------
Work-precision, on the paper's experiment at fixed physics (``paper_experiment(m)``:
H = 7 cm, D = 2 cm^2/min, V = 2.1, 2.95, 1.1 cm/min, layers 1/2/4 cm, dt = 0.1 (7/m)^2 min,
10 min): the error of

- ``t*``: the optimum mixing time (minimum of the whole-mixture sigma, located by a
  parabola through the sampled minimum and its two neighbours),
- the sigma curve: ``max_t |sigma_mix(t) - sigma_ref(t)|`` on t = 0, 0.1, ..., 10 min,
- the profiles: ``max |P(t) - P_ref(t)|`` over components and the seven 1-cm layers
  (cell averages) at t = 1, 2 and 5 min,

against the wall time of one run, for: the discrete chain (``simulate`` itself, on each
backend) at each m; the chain with Richardson extrapolation over (m, 2m); the continuous-time ODE
(``solve_continuous``, BDF with banded Jacobian) at several m and tolerances, also with
Richardson over (m, 2m); the same ODE with the second-order ``scheme="muscl"``; and FiPy
solving the continuum PDE (benchmarks/fipy_solver.py).
The reference is the ODE at m = 7*2^k for three fine grids with tight tolerances,
extrapolated to dx -> 0 by two Richardson levels (orders 1 and 2).

The engine (benchmarks/engine_bench.py): the speed goals, each a ratio measured in the
same run through the public API against a yardstick timed beside it (the plain compiled
loop of benchmarks/yardstick.py, a copy of the state, the numpy backend, a bare Python):
``simulate`` in a loop, ``simulate_batch`` of 10^4 paper scenes, ``markovmix run`` on a
cold cache, one transition at m = 10^6, the cold compile and the command's start-up, a
64 x 64 grid against a chain; with the parts and profiles that show what bounds each, and
the cost per transition of ``march`` on arrays against m (the internal path).

The public path of many scenes (:func:`api_benchmarks`): ``simulate_batch`` on 10^4
paper-size scenes on each backend, what a user calls for a batch: it compiles each scene,
checks the batch, marches it and builds one result per scene.

Timings: time.perf_counter, the median (and min) of repeated runs; os.getloadavg() is
recorded next to each group because the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from engine_bench import engine_benchmarks  # noqa: E402

from markovmix import compile_scene, load_scene, simulate, simulate_batch  # noqa: E402
from markovmix.engine.march import Observe, layer_average, march  # noqa: E402
from markovmix.measures.observables import sigma_mixture  # noqa: E402
from markovmix.scene.physical import paper_experiment  # noqa: E402
from markovmix.solvers.continuous import solve_continuous  # noqa: E402
from markovmix.solvers.convergence import coarse_sigma, parabola_minimum  # noqa: E402

T_END = 10.0
T_GRID = np.round(np.arange(0, 101) * 0.1, 12)  # sigma-curve comparison times (min)
T_FINE = np.round(np.arange(0, 1001) * 0.01, 12)  # ODE output times
T_PROFILE = (1.0, 2.0, 5.0)
LAYERS = 7  # profiles are compared as averages over the seven 1-cm layers
#: The parts of a run, each measurable alone with ``--only``.
PARTS = ("engine", "api", "precision")


# -- timing -----------------------------------------------------------------------------


def measure(
    fn: Callable[[], Any], repeats: int, inner: int = 1, *, warmup: bool = True, keep: bool = False
) -> Any:
    """Median and min wall time (perf_counter) of ``fn`` over ``repeats`` runs, each
    ``inner`` calls, divided by ``inner``; plus CPU time and the load average.
    With ``keep``, returns ``(timing, result of the last call)``."""
    if warmup:
        fn()  # imports, numba compilation, caches
    wall, cpu = [], []
    load0 = os.getloadavg()[0]
    result = None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(inner):
            result = fn()
        wall.append((time.perf_counter() - t0) / inner)
        cpu.append((time.process_time() - c0) / inner)
    timing = {
        "median": float(np.median(wall)),
        "min": float(np.min(wall)),
        "cpu_median": float(np.median(cpu)),
        "repeats": repeats,
        "inner": inner,
        "load": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }
    return (timing, result) if keep else timing


def machine() -> dict[str, Any]:
    model = "unknown"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        model = platform.processor() or "unknown"
    info = {
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }
    import scipy

    info["scipy"] = scipy.__version__
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:
        info["numba"] = None
    try:
        import fipy

        info["fipy"] = fipy.__version__
    except ImportError:
        info["fipy"] = None
    return info


# -- error measures -----------------------------------------------------------------------


def layers(S: np.ndarray) -> np.ndarray:
    """(..., N, m) -> (..., N, 7): averages over the seven 1-cm layers (m a multiple of 7)."""
    return layer_average(S, LAYERS)


def observables(t: np.ndarray, curve: np.ndarray, profiles: np.ndarray) -> dict[str, Any]:
    """What is compared: ``t*`` (parabola vertex of the coarse sigma curve), the coarse
    sigma on T_GRID, and the 7-layer profiles at T_PROFILE (given)."""
    idx = [int(np.argmin(np.abs(t - s))) for s in T_GRID]
    assert np.allclose(t[idx], T_GRID, atol=1e-9), "output times must contain T_GRID"
    return {"t_opt": parabola_minimum(t, curve)[0], "sigma": curve[idx], "profiles": profiles}


def observe_states(t: np.ndarray, states: np.ndarray) -> dict[str, Any]:
    pidx = [int(np.argmin(np.abs(t - s))) for s in T_PROFILE]
    return observables(t, coarse_sigma(states, LAYERS), layers(states[pidx]))


def errors(obs: dict[str, Any], ref: dict[str, Any]) -> dict[str, float]:
    return {
        "t_opt": abs(obs["t_opt"] - ref["t_opt"]),
        "t_opt_signed": float(obs["t_opt"] - ref["t_opt"]),
        "sigma": float(np.max(np.abs(obs["sigma"] - ref["sigma"]))),
        "profiles": float(np.max(np.abs(obs["profiles"] - ref["profiles"]))),
    }


def richardson(fine: dict[str, Any], coarse: dict[str, Any], p: float = 1.0) -> dict[str, Any]:
    """Extrapolate the observables of (2m, m) to dx -> 0 for an error ~ dx^p."""
    f = 2.0**p
    return {k: (f * np.asarray(fine[k]) - np.asarray(coarse[k])) / (f - 1) for k in fine}


# -- the methods -------------------------------------------------------------------------


def run_chain(m: int, backend: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The discrete chain at m cells through the engine on ``backend``, observed on the
    seven layers (the sigma of the layer averages every transition, the layer averages at
    T_PROFILE); returns (times, curve, profiles)."""
    sc = paper_experiment(m).to_scene()
    c = compile_scene(sc)
    dt = sc.transition_duration
    at = [int(round(tp / dt)) for tp in T_PROFILE]
    run = march(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        c.steps,
        observe=Observe(states=at, layers=LAYERS),
        backend=backend,
    )
    return np.arange(sc.steps + 1) * dt, sigma_mixture(run.sigma[:, 0]), run.states[:, 0]


def time_chain(m: int, backend: str, repeats: int) -> dict[str, Any]:
    """Wall time of ``simulate`` itself (sigma every transition) at m cells on ``backend``."""
    sc = paper_experiment(m).to_scene()
    return measure(lambda: simulate(sc, backend=backend), repeats)


def run_ode(
    m: int, rtol: float, atol: float | None = None, scheme: str = "upwind"
) -> dict[str, Any]:
    r = solve_continuous(
        paper_experiment(m),
        t_eval=T_FINE,
        rtol=rtol,
        atol=rtol * 1e-3 if atol is None else atol,
        scheme=scheme,
    )
    return {"t": r.time, "states": r.states, "nfev": r.nfev}


def run_fipy(nx: int, dt: float, sweeps: int) -> np.ndarray:
    from fipy_solver import solve_fipy

    ps = paper_experiment(nx)
    t_out = np.arange(round(T_END / dt) + 1) * dt
    return t_out, solve_fipy(
        ps.height,
        ps.dispersion_coefficient,
        np.array(ps.segregation_velocities),
        ps.profile(nx),
        t_out,
        dt,
        sweeps=sweeps,
    )


def reference(ms: list[int], rtol: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """Two-level Richardson (orders 1, 2) of the ODE at three grids ``ms``."""
    obs, cost = [], []
    for m in ms:
        t0 = time.perf_counter()
        r = run_ode(m, rtol, atol=rtol * 1e-2)
        cost.append(time.perf_counter() - t0)
        obs.append(observe_states(r["t"], r["states"]))
    r1 = richardson(obs[1], obs[0], 1)
    r2 = richardson(obs[2], obs[1], 1)
    ref = richardson(r2, r1, 2)
    spread = errors(r2, ref)  # how far the one-level extrapolation is from the two-level one
    return ref, {
        "grids": ms,
        "rtol": rtol,
        "seconds": cost,
        "one_vs_two_level": spread,
        "finest_raw_error": errors(obs[2], ref),
    }


# -- work-precision ------------------------------------------------------------------------


def work_precision(args: argparse.Namespace) -> dict[str, Any]:
    ref_ms = [7 * 2**k for k in ((5, 6, 7) if args.quick else (7, 8, 9))]
    print(f"reference: ODE at m = {ref_ms}", flush=True)
    ref, ref_info = reference(ref_ms, 1e-10)
    rows: list[dict[str, Any]] = []

    def add(
        method: str, label: str, timing: dict[str, Any], obs: dict[str, Any], **extra: Any
    ) -> None:
        e = errors(obs, ref)
        rows.append(
            {
                "method": method,
                "label": label,
                "seconds": timing["median"],
                "seconds_min": timing["min"],
                "repeats": timing["repeats"],
                "load": timing["load"],
                "errors": e,
                **extra,
            }
        )
        print(
            f"  {method:18s} {label:22s} {timing['median']:9.4f} s   t* {e['t_opt']:.2e}  "
            f"sigma {e['sigma']:.2e}  profiles {e['profiles']:.2e}",
            flush=True,
        )

    chain_ms = [7, 14, 28, 56] if args.quick else [7, 14, 28, 56, 112, 224]
    chain_obs: dict[int, dict[str, Any]] = {}
    chain_time: dict[int, dict[str, Any]] = {}
    print("discrete chain (simulate, each backend)", flush=True)
    for m in chain_ms:
        for backend, family in (("numpy", "chain"), ("numba", "chain (numba)")):
            if backend == "numpy" and m > 112:
                continue  # about 20 min a run at m = 224: the numba row stands for it
            reps = args.repeats if m <= 56 else max(1, min(args.repeats, 3))
            t, curve, prof = run_chain(m, backend)
            obs = observables(t, curve, prof)
            tm = time_chain(m, backend, reps)
            add(family, f"m={m}", tm, obs, m=m, steps=len(t) - 1)
            if backend == "numba":
                chain_obs[m], chain_time[m] = obs, tm
    for m in chain_ms[:-1]:
        tm = {
            "median": chain_time[m]["median"] + chain_time[2 * m]["median"],
            "min": chain_time[m]["min"] + chain_time[2 * m]["min"],
            "repeats": chain_time[m]["repeats"],
            "load": chain_time[2 * m]["load"],
        }
        add(
            "chain+Richardson",
            f"m={m},{2 * m}",
            tm,
            richardson(chain_obs[2 * m], chain_obs[m]),
            m=2 * m,
        )

    print("continuous-time ODE (BDF)", flush=True)
    ode_ms = [7, 14, 28, 56, 112] if args.quick else [7, 14, 28, 56, 112, 224, 448, 896]
    ode_obs: dict[tuple[int, float], dict[str, Any]] = {}
    ode_time: dict[tuple[int, float], dict[str, Any]] = {}
    for rtol in (1e-3, 1e-6, 1e-9):
        for m in ode_ms:
            tm, r = measure(
                lambda m=m, rtol=rtol: run_ode(m, rtol), args.repeats if m <= 224 else 3, keep=True
            )
            ode_obs[m, rtol] = observe_states(r["t"], r["states"])
            ode_time[m, rtol] = tm
            add(
                f"ODE rtol={rtol:g}", f"m={m}", tm, ode_obs[m, rtol], m=m, rtol=rtol, nfev=r["nfev"]
            )
    for rtol in (1e-6, 1e-9):
        for m in ode_ms:
            if (2 * m, rtol) in ode_obs:
                tm = {
                    "median": ode_time[m, rtol]["median"] + ode_time[2 * m, rtol]["median"],
                    "min": ode_time[m, rtol]["min"] + ode_time[2 * m, rtol]["min"],
                    "repeats": ode_time[m, rtol]["repeats"],
                    "load": ode_time[2 * m, rtol]["load"],
                }
                add(
                    f"ODE+Richardson rtol={rtol:g}",
                    f"m={m},{2 * m}",
                    tm,
                    richardson(ode_obs[2 * m, rtol], ode_obs[m, rtol]),
                    m=2 * m,
                    rtol=rtol,
                )

    print("continuous-time ODE, muscl scheme (BDF)", flush=True)
    muscl_ms = [7, 14, 28, 56] if args.quick else [7, 14, 28, 56, 112, 224]
    for rtol in (1e-6, 1e-9):
        for m in muscl_ms:
            tm, r = measure(
                lambda m=m, rtol=rtol: run_ode(m, rtol, scheme="muscl"),
                args.repeats if m <= 56 else 3,
                keep=True,
            )
            add(
                f"ODE muscl rtol={rtol:g}",
                f"m={m}",
                tm,
                observe_states(r["t"], r["states"]),
                m=m,
                rtol=rtol,
                nfev=r["nfev"],
                scheme="muscl",
            )

    fipy_info: dict[str, Any] = {"available": False}
    try:
        import fipy  # noqa: F401

        fipy_info = {"available": True, "version": fipy.__version__, "sweeps": args.sweeps}
    except ImportError as exc:
        fipy_info["reason"] = str(exc)
    if fipy_info["available"] and not args.skip_fipy:
        print("FiPy (continuum PDE)", flush=True)
        configs = (
            [(14, 0.1), (28, 0.05)]
            if args.quick
            else [(14, 0.1), (28, 0.05), (28, 0.025), (56, 0.025)]
        )
        from fipy_solver import solve_fipy

        # warm-up
        solve_fipy(7.0, 2.0, np.zeros((2, 2)), np.ones((2, 7)) / 2, np.array([0.1]), 0.05)
        fipy_obs: dict[tuple[int, float], Any] = {}
        for nx, dt in configs:
            tm, (t_out, X) = measure(
                lambda nx=nx, dt=dt: run_fipy(nx, dt, args.sweeps),
                args.fipy_repeats,
                warmup=False,
                keep=True,
            )
            obs = observe_states(t_out, X)
            fipy_obs[nx, dt] = (tm, obs)
            add(
                "FiPy",
                f"nx={nx},dt={dt:g}",
                tm,
                obs,
                m=nx,
                dt=dt,
                fullness=float(np.abs(X.sum(axis=1) - 1).max()),
                volume=float(np.abs(X.mean(axis=-1) - X[0].mean(axis=-1)).max()),
            )
        # implicit Euler is first order in dt: Richardson in time at fixed nx
        for (nx, dt), (tm, obs) in list(fipy_obs.items()):
            if (nx, dt / 2) in fipy_obs:
                tm2, obs2 = fipy_obs[nx, dt / 2]
                tmr = {
                    "median": tm["median"] + tm2["median"],
                    "min": tm["min"] + tm2["min"],
                    "repeats": tm["repeats"],
                    "load": tm2["load"],
                }
                add(
                    "FiPy+Richardson(dt)",
                    f"nx={nx},dt={dt:g},{dt / 2:g}",
                    tmr,
                    richardson(obs2, obs, 1),
                    m=nx,
                    dt=dt / 2,
                )
    return {
        "reference": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in ref.items()},
        "reference_info": ref_info,
        "rows": rows,
        "fipy": fipy_info,
    }


# -- the public path of many scenes -----------------------------------------------------------


def api_benchmarks(quick: bool, repeats: int) -> dict[str, Any]:
    """``simulate_batch`` on B paper-size scenes (the paper's ternary case with its
    dispersion drawn in [0.1, 0.25], 300 transitions each) on each backend: the wall time
    of the call, scenes built beforehand (their validation is timed apart, ``build_s``);
    and ``march`` on their compiled arrays (numba), the internal path beneath it."""
    B, T = (10**3 if quick else 10**4), 300
    base = load_scene("paper-ternary")
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    scenes = [base.replace(dispersion=float(d)) for d in rng.uniform(0.1, 0.25, B)]
    out: dict[str, Any] = {"B": B, "transitions": T, "build_s": time.perf_counter() - t0}
    print(f"simulate_batch of {B} paper-size scenes x {T} transitions", flush=True)
    for backend in ("numba", "numpy", "auto"):
        tm, results = measure(
            lambda b=backend: simulate_batch(scenes, steps=T, backend=b),
            max(3, repeats // 2),
            keep=True,
        )
        out[backend] = tm | {
            "rate_median": B * T / tm["median"],
            "rate": B * T / tm["min"],
            "ran_on": results[0].backend,
        }
        print(
            f"  {backend}: {tm['median']:.3f} s, {out[backend]['rate_median']:.3g} "
            f"scene-transitions/s (ran on {results[0].backend})",
            flush=True,
        )
    # the internal path beneath it, in the same run: march on the compiled arrays of the
    # same scenes, so that the two figures compare like with like
    cs = [compile_scene(sc) for sc in scenes]
    S, nu = np.stack([c.state for c in cs]), np.stack([c.nu for c in cs])
    d = np.array([c.d for c in cs])
    tm = measure(lambda: march(S, nu, d, T, backend="numba"), max(3, repeats // 2))
    out["march"] = tm | {"rate_median": B * T / tm["median"], "rate": B * T / tm["min"]}
    print(f"  march on the arrays, numba: {tm['median']:.3f} s", flush=True)
    return out


# -- report ---------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke test)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats per measurement (median)")
    ap.add_argument("--fipy-repeats", type=int, default=3)
    ap.add_argument("--sweeps", type=int, default=2, help="FiPy Picard sweeps per time step")
    ap.add_argument("--skip-fipy", action="store_true")
    ap.add_argument("--only", choices=["engine", "precision", "api"], default=None)
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="default benchmarks/results.json (--quick: /tmp/markovmix-quick/)",
    )
    ap.add_argument("--doc", type=Path, default=None, help="default docs/performance.md")
    ap.add_argument("--figures", type=Path, default=None, help="default docs/figures")
    args = ap.parse_args(argv)
    # a smoke test must not overwrite the committed report
    out = Path("/tmp/markovmix-quick") if args.quick else None
    if args.results is None:
        args.results = out / "results.json" if out else HERE / "results.json"
    if args.doc is None:
        args.doc = out / "performance.md" if out else ROOT / "docs" / "performance.md"
    if args.figures is None:
        args.figures = out / "figures" if out else ROOT / "docs" / "figures"
    args.results.parent.mkdir(parents=True, exist_ok=True)
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "machine": machine(),
        "started": started,
        "command": "python benchmarks/run.py " + " ".join(argv or sys.argv[1:]),
        "load_start": os.getloadavg(),
    }
    res["parts"] = {}
    if args.results.exists() and args.only:
        old = json.loads(args.results.read_text())
        res.update({k: old[k] for k in PARTS if k in old})
        res["parts"] = {k: v for k, v in old.get("parts", {}).items() if k in old}
        for v in res["parts"].values():  # results written before each part kept its machine
            v.setdefault("machine", old["machine"])

    def part(name: str) -> None:  # what measured each part, and where, for the report
        res["parts"][name] = {
            "command": res["command"],
            "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
            "load_start": os.getloadavg()[0],
            "machine": res["machine"],
        }

    if args.only in (None, "engine"):
        part("engine")
        res["engine"] = engine_benchmarks(args.quick, args.repeats)
    if args.only in (None, "api"):
        part("api")
        res["api"] = api_benchmarks(args.quick, args.repeats)
    if args.only in (None, "precision"):
        part("precision")
        res["precision"] = work_precision(args)
    res["load_end"] = os.getloadavg()
    res["elapsed_s"] = time.perf_counter() - t0
    args.results.write_text(json.dumps(res, indent=1, default=float))
    from report import write_report

    # the README's speed figures follow the committed results, never a smoke test's
    committed = args.results.resolve() == (HERE / "results.json").resolve()
    write_report(res, args.doc, args.figures, ROOT / "README.md" if committed else None)
    print(
        f"wrote {args.results}, {args.doc} and figures in {args.figures} ({res['elapsed_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
