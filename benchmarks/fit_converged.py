"""Fit D and three velocities to photographs of a powder, converged in the grid.

The setting: a 10 cm bed of fine (2 cm) over middle (3 cm) over coarse (5 cm) beads,
photographed every 30 s for 4 min and read as 10 layers of 1 cm, noise sd 0.02. The
"powder" is a fine continuum no coarse model reproduces exactly: the second-order
(muscl) continuous model at 80 cells, with D = 1.5 cm^2/min, V[fine][coarse] = 2.0 and
V[middle][coarse] = 1.0 cm/min, and fine does not sink into middle: V[fine][middle] = 0,
where the proportional rule's model jumps. All four are free in the fit, which starts
from D = 1.0, V = (0.5, 1.5, 0.8), at the scene's 20 cells.

The script fits twice: at the scene's cells alone (the noise's interval of D only, which
misses the truth: the model's numerical diffusion is part of its fitted D), and with
``cells="auto"`` (20, 40, 80 cells, extrapolated, the discretization error in every
interval). Both hold V[fine][middle] at exactly 0 after comparing the fit with it free.

Usage: python benchmarks/fit_converged.py [--output-dir DIR] [--model chain|continuous]
[--scheme upwind|muscl] [--seed S]  (with --output-dir: the scene, the data and both
fits' JSON, so that the same fit runs as ``markovmix fit DIR/scene.json DIR/data.csv
--free dispersion_coefficient --free segregation_velocities --bound
segregation_velocities=0,5 --cells auto``)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from markovmix import Component, Layer, PhysicalScene, fit_physical, synthesize_physical

TRUTH = {
    "dispersion_coefficient": 1.5,
    "segregation_velocities[0][1]": 0.0,
    "segregation_velocities[0][2]": 2.0,
    "segregation_velocities[1][2]": 1.0,
}
FREE = ["dispersion_coefficient", "segregation_velocities"]
BOUNDS = {"segregation_velocities": (0.0, 5.0)}


def bed(D: float, V01: float, V02: float, V12: float) -> PhysicalScene:
    """The 10 cm bed at 20 cells, dt 'auto'."""
    return PhysicalScene(
        name="three-powders",
        components=[Component(name=n) for n in ("fine", "middle", "coarse")],
        height=10.0,
        cells=20,
        dispersion_coefficient=D,
        segregation_velocities=[[0.0, V01, V02], [0.0, 0.0, V12], [0.0, 0.0, 0.0]],
        initial_layers=[
            Layer(component="fine", thickness=2.0),
            Layer(component="middle", thickness=3.0),
            Layer(component="coarse", thickness=5.0),
        ],
        duration=4.0,
        time_unit="min",
        length_unit="cm",
    )


def report(label: str, r, seconds: tuple[float, float]) -> None:
    """Each parameter, its 95 % profile interval and whether it holds the truth."""
    print(
        f"{label} ({seconds[0]:.0f} s, {seconds[1]:.0f} s CPU): chi2 per dof "
        f"{r.chi2_per_dof:.3f}, status {r.status}"
    )
    for name, true in TRUTH.items():
        lo, hi = r.intervals[name]
        held = " (held at 0)" if name in r.fixed else ""
        inside = lo <= true <= hi
        print(
            f"  {name} = {r.parameters[name]:.4g}{held}, 95 % [{lo:.4g}, {hi:.4g}], "
            f"truth {true:g} inside: {inside}"
        )
    for note in r.notes:
        if "held at exactly 0" in note:
            print(f"  note: {note}")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", default=None, help="write the scene, data and fits here")
    ap.add_argument("--model", choices=("chain", "continuous"), default="chain")
    ap.add_argument("--scheme", choices=("upwind", "muscl"), default="upwind")
    ap.add_argument("--seed", type=int, default=2017, help="the noise's seed")
    args = ap.parse_args(argv)
    print(
        f"{time.strftime('%Y-%m-%d')}, load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores"
    )
    truth = bed(*TRUTH.values())
    photos = [0.5 * k for k in range(1, 9)]  # every 30 s for 4 min
    data = synthesize_physical(
        truth, photos, sd=0.02, seed=args.seed, model="continuous", scheme="muscl", cells=80
    )
    print(
        f"data: {data.n} points, the muscl continuum at 80 cells, D = 1.5 cm^2/min, "
        f"V[fine][middle] = 0, sd 0.02, seed {args.seed}"
    )
    start = bed(1.0, 0.5, 1.5, 0.8)
    fits = {}
    for label, cells in (("at the scene's 20 cells", None), ("cells auto", "auto")):
        t0, c0 = time.perf_counter(), time.process_time()
        r = fit_physical(
            [(start, data)],
            FREE,
            bounds=BOUNDS,
            cells=cells,
            model=args.model,
            scheme=args.scheme,
            n_samples=0,
        )
        took = (time.perf_counter() - t0, time.process_time() - c0)
        report(f"{args.model} model ({args.scheme}), {label}", r, took)
        fits[label] = r
    dz = fits["cells auto"].discretization
    est = ", ".join(f"{v:.4g}" for v in dz["estimates"]["dispersion_coefficient"])
    print(
        f"D at {', '.join(map(str, dz['cells']))} cells: {est}; observed order "
        f"{dz['order']['observed']['dispersion_coefficient']:.2f} (formal "
        f"{dz['order']['formal']}), discretization error "
        f"{dz['error']['dispersion_coefficient']:.3g}"
    )
    if args.output_dir:
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "scene.json").write_text(start.to_json())
        data.write_csv(out / "data.csv")
        for name, r in (
            ("fit-20.json", fits["at the scene's 20 cells"]),
            ("fit-auto.json", fits["cells auto"]),
        ):
            (out / name).write_text(json.dumps(r.to_dict(), allow_nan=False, indent=1))
        print(f"wrote {out}/scene.json, data.csv, fit-20.json, fit-auto.json")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
