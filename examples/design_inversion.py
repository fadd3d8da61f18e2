"""When should a segregating bed be turned over?

The segregating binary of Mizonov et al. (2016) (the "binary" scene: fine on top of coarse,
the fine sinking into the coarse) and the paper's ternary ("paper-ternary") are each loaded
as their scenes are, and ``design(..., inversions=1)`` tries every transition of the run as
the moment to turn the bed over (and none): the exact best schedule with one inversion.
Each best schedule is run again with ``simulate`` to show that it gives the reported
numbers, and the figure shows the whole mixture's sigma with and without the inversion.

    python examples/design_inversion.py [--output-dir DIR]

Writes DIR/design-inversion.png (default DIR: docs/figures). Needs the plot extra.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import markovmix as mm
from markovmix.plot.base import new_figure, write_figure

DEFAULT = Path(__file__).resolve().parent.parent / "docs" / "figures"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=DEFAULT)
    args = ap.parse_args()

    fig = new_figure(10, 3.8)
    axes = fig.subplots(1, 2)
    for ax, name in zip(axes, ["binary", "paper-ternary"]):
        scene = mm.load_scene(name)
        r = mm.design(scene, orders=[scene.component_names], inversions=1, backend="numpy")
        best = r.best
        (t,) = best["inversions"]
        plain = mm.simulate(scene, backend="numpy")
        turned = mm.simulate(r.best_scene, backend="numpy")
        again = float(turned.sigma_mixture.min())
        print(
            f"{name}: without inversion best sigma {best['objective_without_inversion']:.4g} "
            f"after {plain.optimum_mixture} transitions; turned over after {t}: "
            f"{best['objective']:.4g} after {best['optimum']} transitions "
            f"({best['objective_without_inversion'] / best['objective']:.2f} times lower)"
        )
        print(f"  the best scene run again gives the same numbers: {again == best['objective']}")
        k = np.arange(turned.sigma_mixture.size)
        ax.plot(k, plain.sigma_mixture, color="0.5", label="no inversion")
        ax.plot(k, turned.sigma_mixture, color="C0", label=f"turned over after {t}")
        ax.axvline(t, color="C3", ls="--", lw=1, label="inversion")
        for res, c in ((plain, "0.5"), (turned, "C0")):
            ax.plot(res.optimum_mixture, res.sigma_mixture.min(), "o", color=c, ms=5)
        ax.set_xlim(0, min(k[-1], 4 * max(t, plain.optimum_mixture)))
        ax.set_ylim(0, None)
        ax.set_xlabel("transitions")
        ax.set_ylabel("sigma of the whole mixture")
        ax.set_title(f"{name}: best single inversion")
        ax.legend(frameon=False)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    out = args.output_dir / "design-inversion.png"
    write_figure(fig, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
