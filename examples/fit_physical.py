"""Fit D and a segregation velocity in cm^2/min and cm/min to photographs of a bed.

The setting: a 10 cm bed of fine over coarse beads, photographed every 30 s for 10 min
and read as 10 layers of 1 cm; the experiment is repeated three times, and a thin-layer
run (1 cm of fine on 9 cm of coarse) is photographed the same way. The data here are
synthetic, drawn from a known truth (D = 1.2 cm^2/min, V = 2.0 cm/min, noise sd 0.03),
so the script can show that the fitted intervals contain it. The fit runs the chain at
20 cells (finer than the photographs: each photographed layer is compared with the
average of the model's cells in it), combines the four runs in one global fit, and
predicts the optimum mixing time with its interval.

Usage: python examples/fit_physical.py [--output-dir DIR]   (writes the data, the fitted
scene and the fit's JSON there; also runnable as ``markovmix fit MANIFEST.json ...``)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from markovmix import Component, Layer, PhysicalScene, fit_physical, synthesize_physical

TRUTH = {"dispersion_coefficient": 1.2, "segregation_velocities[0][1]": 2.0}


def bed(name: str, fine_cm: float, D: float, V: float) -> PhysicalScene:
    """A 10 cm bed, fine_cm of fine on top of coarse, at 20 cells, dt 0.025 min."""
    return PhysicalScene(
        name=name,
        components=[Component(name="fine"), Component(name="coarse")],
        height=10.0,
        cells=20,
        dispersion_coefficient=D,
        segregation_velocities=[[0.0, V], [0.0, 0.0]],
        dt=0.025,
        initial_layers=[
            Layer(component="fine", thickness=fine_cm),
            Layer(component="coarse", thickness=10.0 - fine_cm),
        ],
        duration=10.0,
        time_unit="min",
        length_unit="cm",
    )


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", default=None, help="write data, manifest and results here")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(2024)
    photos = np.arange(1, 21) * 0.5  # every 30 s for 10 min
    layers = [(float(j), float(j + 1)) for j in range(10)]  # 10 layers of 1 cm, from the top
    D, V = TRUTH.values()
    runs = [(bed("mixing", 3.0, D, V), f"repeat {r + 1}") for r in range(3)]
    runs.append((bed("thin-layer", 1.0, D, V), "thin layer"))
    experiments = [
        (sc, synthesize_physical(sc, photos, layers, sd=0.03, seed=rng, source=label))
        for sc, label in runs
    ]
    # start the fit away from the truth: the scenes the user would write before fitting
    start = [
        (sc.replace(dispersion_coefficient=0.5, segregation_velocities=[[0, 1.0], [0, 0]]), data)
        for sc, data in experiments
    ]
    r = fit_physical(start, ["dispersion_coefficient", "segregation_velocities[0][1]"])
    print(r.summary())
    inside = {k: r.intervals[k][0] <= TRUTH[k] <= r.intervals[k][1] for k in TRUTH}
    print(
        "truth inside the 95 % profile-likelihood intervals: "
        + ", ".join(f"{k} {v}" for k, v in inside.items())
    )
    ot = r.optimum_time
    print(
        f"predicted optimum mixing time {ot['mixture']:.3f} min, 95 % "
        f"[{ot['interval'][0]:.3f}, {ot['interval'][1]:.3f}] min"
    )
    if args.output_dir:
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        entries = []
        for i, ((_, data), (sc0, _)) in enumerate(zip(experiments, start)):
            text = sc0.to_json()
            (out / f"scene{i}.json").write_text(text)
            data.write_csv(out / f"data{i}.csv")
            entries.append({"scene": f"scene{i}.json", "data": f"data{i}.csv"})
        (out / "manifest.json").write_text(json.dumps({"experiments": entries}))
        (out / "fit.json").write_text(json.dumps(r.to_dict(), allow_nan=False))
        (out / "fitted.json").write_text(r.scene.to_json())
        print(
            f"wrote {out}/manifest.json, data0..3.csv, fit.json, fitted.json; the same fit: "
            f"markovmix fit {out}/manifest.json --free dispersion_coefficient "
            "--free segregation_velocities[0][1]"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
