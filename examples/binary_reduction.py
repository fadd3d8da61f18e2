"""The ternary model reduces to the binary one (Mizonov et al. 2017, last paragraph of
the numerical results): give the first two components identical rates and their sum
follows the binary model exactly.

Ternary: nu12 = 0 (fine does not sink into middle), nu13 = nu23 = 0.3, d = 0.2; fine
in cell 1, middle in cells 2-3, coarse in cells 4-7. Binary (built-in scene
"binary", Mizonov, Berthiaux & Gatumel 2016): fine in cells 1-3, coarse in cells
4-7, v0 = 0.3, d = 0.2. Then fine + middle of the ternary run equals fine of the
binary run, and coarse equals coarse, at every transition, to rounding (~1e-16).

Run:  python examples/binary_reduction.py [--output-dir DIR] [--no-figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from markovmix import Component, Scene, load_scene, simulate


def ternary_with_identical_pair() -> Scene:
    return Scene(
        name="ternary, fine = middle",
        components=[Component(name="fine"), Component(name="middle"), Component(name="coarse")],
        segregation_rates=[[0.0, 0.0, 0.3], [0.0, 0.0, 0.3], [0.0, 0.0, 0.0]],
        dispersion=0.2,
        initial_state=[[1, 0, 0, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1, 1]],
        steps=300,
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("binary_reduction_output"))
    ap.add_argument("--no-figures", action="store_true", help="skip the figure (no matplotlib)")
    args = ap.parse_args(argv)

    binary = simulate(load_scene("binary"), store_states=True)
    ternary = simulate(ternary_with_identical_pair(), store_states=True)
    lumped = np.stack([ternary.states[:, 0] + ternary.states[:, 1], ternary.states[:, 2]], axis=1)
    diff = float(np.max(np.abs(lumped - binary.states)))

    m = binary.final_state.shape[1]
    print(
        f"{'cell':>4}  {'binary fine':>12} {'ternary fine+middle':>20}   "
        f"(after {binary.steps} transitions)"
    )
    for j in range(m):
        print(f"{j + 1:>4}  {binary.final_state[0, j]:12.6f} {lumped[-1, 0, j]:20.6f}")
    print(f"binary whole-mixture optimum: {binary.optimum_mixture} transitions")
    print(
        f"max |ternary (fine+middle, coarse) - binary (fine, coarse)| over all "
        f"{binary.steps + 1} steps and cells: {diff:.3g}"
    )

    if not args.no_figures:
        from markovmix.plot import require_matplotlib, save_figures

        require_matplotlib()
        from matplotlib import colormaps
        from matplotlib.figure import Figure

        fig = Figure(figsize=(11, 4.2), layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        shown = min(binary.steps, 100)  # the first 100 transitions; later nothing changes
        k = np.arange(shown + 1)
        colors = [colormaps["viridis"](v) for v in np.linspace(0, 0.9, m)]
        for ax, data, title in [
            (axes[0], binary.states[:, 0], "binary model: fine"),
            (axes[1], lumped[:, 0], "ternary model: fine + middle\n(nu12 = 0, nu13 = nu23 = 0.3)"),
        ]:
            for j in range(m):
                ax.plot(k, data[: shown + 1, j], color=colors[j], label=f"cell {j + 1}")
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("transitions k")
            ax.grid(True, alpha=0.3)
        axes[0].set_ylabel("volume fraction in the cell")
        handles, labels = axes[0].get_legend_handles_labels()
        labels[0], labels[-1] = labels[0] + " (top)", labels[-1] + " (bottom)"
        fig.legend(handles, labels, loc="outside right upper", fontsize=9)
        fig.suptitle(f"binary reduction: the two runs agree to {diff:.1e}", fontsize=12)
        args.output_dir.mkdir(parents=True, exist_ok=True)
        for path in save_figures({"binary_reduction": fig}, args.output_dir, "png"):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
