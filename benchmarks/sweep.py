"""Throughput of a sweep: 10^5 paper-size members in process, and on a local dask cluster.

    python benchmarks/sweep.py                  # 10^5 members (minutes; run on a quiet machine)
    python benchmarks/sweep.py --members 2000   # a smoke test
    python benchmarks/sweep.py --output results-sweep.json
    python benchmarks/sweep.py --no-dask --repeats 3   # in process only, three times

On a shared machine single runs scatter; ``--repeats R`` times the in-process sweep ``R``
times in one process and reports each and the fastest. With ``--no-dask`` the script needs
only ``markovmix.scene.loaders.load_any`` and ``markovmix.studies.sweep.sweep_points``, so it
also times an older checkout: ``PYTHONPATH=<old checkout>/src python benchmarks/sweep.py
--no-dask --repeats 3``, run alternately with the current one.

Not part of the test suite. Each member is the paper's experiment (3 components, 7 cells,
100 transitions) with its own ``dispersion`` and ``segregation_rates[0][2]``, drawn at random
inside the validity region; the sweep is ``markovmix.sweep(..., backend="numba")``. Timed:

- ``in_process``: no executor (one chunk after the other in this process; numba's own
  threads work across the scenes of a chunk);
- ``dask_2_workers``: a ``distributed.LocalCluster`` on 127.0.0.1 with 2 worker processes
  of 1 thread each, started and warmed up (numba loaded in each worker) before the clock
  starts.

For each: the wall time, the throughput in scene-transitions per second (members x 100 /
wall time, the whole sweep: building and compiling members, running, evaluating the
optima), and ``os.getloadavg()`` before and after, since the machine may be shared. The
scale-out efficiency is ``speedup / workers`` with ``speedup = t_in_process / t_dask``; on a
machine with 2 cores the in-process run already uses both through numba's threads, so the
efficiency measures the cost of the cluster (pickling, scheduling) rather than the gain of
cores. The tables are compared: they must be identical, bit for bit.

Needs numba and distributed: pip install -e ".[dask]".
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from markovmix.scene.loaders import load_any
from markovmix.studies.sweep import sweep_points

#: Members per task of the benchmark (four times the default chunk of a sweep).
CHUNK = 1024


def points(members: int, seed: int) -> dict[str, np.ndarray]:
    """Random (d, nu13) with 2 d + nu12 + nu13 <= 1 (no run-time check needed)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.05, 0.3, members)
    nu = rng.uniform(0.05, 1.0 - 0.21 - 2 * d)
    return {"dispersion": d, "segregation_rates[0][2]": nu}


def run(members: int, chunk: int, seed: int, repeats: int, dask: bool) -> dict[str, object]:
    """Time the sweep in process (``repeats`` times) and, with ``dask``, on a local
    cluster; the numbers as a dict."""
    import markovmix

    base = load_any("paper-experiment")
    p = points(members, seed)
    names = list(p)
    pts = [dict(zip(names, map(float, row))) for row in zip(*p.values())]
    steps = base.steps
    out: dict[str, object] = {
        "members": members,
        "steps": steps,
        "chunk": chunk,
        "cells": base.cells,
        "components": base.n_components,
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "markovmix": markovmix.__file__,
    }

    def timed(label: str, executor: object) -> object:
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        r = sweep_points(base, names, pts, backend="numba", executor=executor, chunk=chunk)
        t = time.perf_counter() - t0
        out[label] = {
            "seconds": t,
            "scene_transitions_per_second": members * steps / t,
            "loadavg_before": load0,
            "loadavg_after": os.getloadavg(),
        }
        print(
            f"{label}: {t:.2f} s, {members * steps / t:.3g} scene-transitions/s "
            f"(load {load0[0]:.2f} -> {os.getloadavg()[0]:.2f})"
        )
        return r

    # warm up: numba loaded and its machine code in memory before the clock starts; one
    # whole chunk, so that the threaded loop a chunk runs is loaded too, not only the
    # serial one of a few scenes
    sweep_points(base, names, pts[:chunk], backend="numba", chunk=chunk)
    here = timed("in_process", None)
    for k in range(1, repeats):
        timed(f"in_process_{k + 1}", None)
    if repeats > 1:
        fastest = min(
            v["seconds"]  # type: ignore[index]
            for key, v in out.items()
            if key.startswith("in_process")
        )
        out["in_process_fastest"] = fastest
        print(f"in_process fastest of {repeats}: {fastest:.2f} s")
    if not dask:
        return out

    from distributed import LocalCluster

    from markovmix.studies.executors import executor_for

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    try:
        with executor_for(scheduler=cluster.scheduler_address) as ex:
            sweep_points(
                base, names, pts[: 4 * chunk], backend="numba", executor=ex, chunk=chunk
            )  # warm up every worker
            there = timed("dask_2_workers", ex)
    finally:
        cluster.close()
    a, b = out["in_process"], out["dask_2_workers"]
    speedup = a["seconds"] / b["seconds"]  # type: ignore[index]
    out["speedup"] = speedup
    out["efficiency"] = speedup / 2
    out["identical"] = here.to_dict() == there.to_dict()  # type: ignore[attr-defined]
    print(
        f"speedup {speedup:.2f} on 2 workers, efficiency {speedup / 2:.2f}; tables "
        f"identical: {out['identical']}"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=100_000)
    ap.add_argument("--chunk", type=int, default=CHUNK)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1, help="in-process runs (default 1)")
    ap.add_argument("--no-dask", action="store_true", help="time in process only")
    ap.add_argument("--output", type=Path, default=None, help="write the numbers as JSON here")
    args = ap.parse_args()
    out = run(args.members, args.chunk, args.seed, args.repeats, not args.no_dask)
    if args.output is not None:
        from markovmix.io.atomic import write_json

        write_json(args.output, out)
        print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
