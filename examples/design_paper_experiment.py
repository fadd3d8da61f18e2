"""How should the paper's glass-bead bed be loaded, and for how long mixed?

The worked example of docs/design.md: every order of the three layers (fine 1 cm, middle
2 cm, coarse 4 cm of the 7 cm bed) and 1 to 4 repeated thinner layer sets, on the
experiment in physical units at 28 cells (dx = 0.25 cm, so that the thinnest layer of four
repeats, 0.25 cm of fine, is still a whole cell; dt = 0.1 (7/28)^2 min keeps d = 0.2),
ranked by the best whole-mixture sigma; then the uncertainty of the best design's optimum
time when the dispersion coefficient is only known to +-25 %. Writes the figure of
docs/design.md.

    python examples/design_paper_experiment.py [--output-dir DIR]

Writes DIR/design-paper-experiment.png (default DIR: docs/figures). Needs the plot extra.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import markovmix as mm
from markovmix import paper_experiment
from markovmix.plot import design_figure

DEFAULT = Path(__file__).resolve().parent.parent / "docs" / "figures"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=DEFAULT)
    args = ap.parse_args()

    scene = paper_experiment(28)
    r = mm.design(scene, orders="all", repeats=4)
    print(r.summary(top=6))
    given = next(
        d for d in r.designs if d["order"] == ["fine", "middle", "coarse"] and d["repeats"] == 1
    )
    print(
        f"the paper's loading (fine / middle / coarse x1): rank "
        f"{r.designs.index(given) + 1} of {len(r.designs)}, best sigma "
        f"{given['min_mixture']:.4g} at {given['optimum_time']:g} min"
    )
    best = r.best
    print(
        f"best: {' / '.join(best['order'])} x{best['repeats']}, sigma "
        f"{best['min_mixture']:.4g} at {best['optimum_time']:g} min "
        f"({best['optimum']} transitions)"
    )

    # how sure is the best design's optimum time if D is known only to +-25 %?
    p = mm.predict(r.best_scene, ranges={"dispersion_coefficient": (1.5, 2.5)}, samples=200, seed=1)
    print("best design with D in [1.5, 2.5] cm^2/min:")
    print("  " + p.summary().replace("\n", "\n  "))

    data = design_figure(r, "png")
    args.output_dir.mkdir(parents=True, exist_ok=True)
    out = args.output_dir / "design-paper-experiment.png"
    out.write_bytes(data)
    print(f"wrote {out}")
    print(json.dumps({"best_order": best["order"], "best_repeats": best["repeats"]}))


if __name__ == "__main__":
    main()
