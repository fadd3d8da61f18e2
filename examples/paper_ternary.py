"""The paper's ternary case (Mizonov et al., Particuology 31, 2017, Figs. 2-4), reproduced.

m = 7 cells, nu12 = 0.2, nu13 = 0.3, nu23 = 0.1, d = 0.2; fine in cell 1, middle in
cells 2-3, coarse in cells 4-7. The whole mixture is most homogeneous after 20
transitions; each component has its own optimum elsewhere; a long run segregates
to an asymptote less homogeneous than the optimum.

Run:  python examples/paper_ternary.py [--output-dir DIR]
Needs the plot extra for the figures: pip install "markovmix[plot]".
"""

from __future__ import annotations

import argparse
from pathlib import Path

import markovmix
from markovmix import write_result
from markovmix.plot import figures, save_figures


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("paper_ternary_output"))
    args = ap.parse_args(argv)

    scene = markovmix.load_scene("paper-ternary")  # also in examples/scenes/paper-ternary.json
    result = markovmix.simulate(scene, store_states=True)  # the scene's 300 transitions
    print(result.summary())
    k = result.optimum_mixture
    print(f"whole-mixture optimum: {k} transitions (the paper: 20)")
    print("state at the optimum (rows: components, columns: cells from the top):")
    for name, row in zip(result.components, result.states[k]):
        print(f"  {name:>7}: " + " ".join(f"{x:.3f}" for x in row))

    args.output_dir.mkdir(parents=True, exist_ok=True)
    for path in save_figures(figures(result), args.output_dir, "png"):
        print(f"wrote {path}")
    for path in write_result(args.output_dir / "paper-ternary.csv", result):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
