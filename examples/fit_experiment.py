"""Fit the dispersion probability d to "measured" profiles, as the paper did.

Mizonov et al. (2017) measured the segregation velocities in thin-layer
experiments (V12 = 2.1, V13 = 2.95, V23 = 1.1 cm/min), converted them to rates
with nu = V dt / dx, photographed the mixture every 30 s and fitted d by least
squares. Here the photographs are synthetic: the built-in ``paper-experiment``
scene (d = 0.2) is run, Gaussian noise of sd 0.03 is added to every fraction,
five repeats per photograph, and the result is written as a measurement CSV.
The fit then starts from d = 0.1 and recovers d with its standard error.

Usage: python examples/fit_experiment.py [OUTPUT_DIR | --output-dir OUTPUT_DIR]
(default: a new temporary directory). Writes OUTPUT_DIR/measurements.csv, OUTPUT_DIR/fit.json
and OUTPUT_DIR/fit.png (the figure needs matplotlib: pip install "markovmix[plot]").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from markovmix import fit, load_measurements, load_scene, segregation_rate, synthesize

SEED = 2017
SD = 0.03
REPEATS = 5


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "output_dir", nargs="?", default=None, help="where to write (default: a temp dir)"
    )
    ap.add_argument(
        "--output-dir", dest="output_dir_opt", default=None, help="the same, as an option"
    )
    args = ap.parse_args(argv[1:])
    where = args.output_dir_opt or args.output_dir
    out = Path(where) if where else Path(tempfile.mkdtemp(prefix="markovmix-fit-"))
    out.mkdir(parents=True, exist_ok=True)

    # 1. the rates from the thin-layer velocities: nu = V dt / dx, dt = 0.1 min, dx = 1 cm
    rates = {
        pair: segregation_rate(V, 0.1, 1.0)
        for pair, V in {"12": 2.1, "13": 2.95, "23": 1.1}.items()
    }
    print(
        "rates from the thin-layer velocities: "
        + ", ".join(f"nu{k} = {v:.3g}" for k, v in rates.items())
    )

    # 2. synthetic photographs every 30 s (5 transitions) for 10 min, 5 repeats each
    truth = load_scene("paper-experiment")
    dt = truth.transition_duration
    data = synthesize(truth, range(5, 101, 5), sd=SD, seed=SEED, repeats=REPEATS)
    csv_path = out / "measurements.csv"
    data.write_csv(csv_path, transition_duration=dt)
    print(
        f"wrote {csv_path}: {data.n} points (sd {SD}) at {len(data.steps)} times, "
        f"{REPEATS} repeats, true d = {truth.dispersion}"
    )

    # 3. fit d from a wrong start, reading the CSV back as a user would
    start = load_scene({**truth.model_dump(), "dispersion": 0.1})
    measured = load_measurements(csv_path, start)
    result = fit(start, measured, ["dispersion"])
    print(result.summary())
    d, se = result.parameters["dispersion"], result.standard_errors["dispersion"]
    print(
        f"d = {d:.4f} +- {se:.4f} (95 % interval {d - 1.96 * se:.4f} .. {d + 1.96 * se:.4f}; "
        f"true {truth.dispersion}, off by {(d - truth.dispersion) / se:+.2f} standard errors)"
    )
    (out / "fit.json").write_text(json.dumps(result.to_dict(), allow_nan=False))
    print(f"wrote {out / 'fit.json'}")

    # 4. the figure: model against data at the measured times (the paper's Fig. 7)
    try:
        from markovmix.plot import save_fit_plot

        fig = save_fit_plot(out / "fit.png", result, max_panels=8)
        print(f"wrote {fig}")
    except ImportError:
        print("matplotlib is not installed: no figure (pip install 'markovmix[plot]')")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
