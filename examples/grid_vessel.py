"""A 2D batch vessel: the same two powders loaded side by side against in layers.

A vessel of 8 columns of 8 levels (a grid of cells, docs/continuous.md) holds equal volumes
of a fine powder, which sinks into the coarse one (nu = 0.2 per transition), and the coarse
one, with vertical dispersion d = 0.2 and horizontal exchange d_h = 0.1 between
neighbouring columns. Two loadings:

- in layers: fine in the upper four levels, coarse in the lower four, every column alike
  (this is the chain of 8 cells in every column, as the paper's binary bed);
- side by side: fine in the left four columns, coarse in the right four.

In layers, segregation drives the fine powder down through the coarse one, and on its
way the bed passes through a well mixed state (the paper's optimum): sigma falls to 0.040
after 18 transitions before the fine collects at the bottom. Side by side, segregation acts
in every column at once and sorts each one vertically long before the horizontal exchange
has mixed the two halves: the best sigma, 0.296 after 69 transitions, is hardly below the
segregated state's 0.30. Loading matters more than mixing time here. The script prints
each loading's whole-mixture optimum, checks that the layered vessel is the chain of 8
cells in every column, and draws sigma against transitions for both and the maps of the
side-by-side loading.

Run:  python examples/grid_vessel.py [--output-dir DIR] [--no-figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import markovmix as mm

W = M = 8
STEPS = 200


def vessel(loading: str) -> mm.Scene:
    """The vessel loaded ``"layers"`` or ``"side by side"``."""
    if loading == "layers":
        fine = [[1.0 if j < M // 2 else 0.0] * W for j in range(M)]
    else:
        fine = [[1.0 if k < W // 2 else 0.0 for k in range(W)] for _ in range(M)]
    coarse = [[1.0 - x for x in row] for row in fine]
    return mm.Scene.model_validate(
        {
            "name": f"vessel, {loading}",
            "components": [{"name": "fine"}, {"name": "coarse"}],
            "segregation_rates": [[0.0, 0.2], [0.0, 0.0]],
            "dispersion": 0.2,
            "initial_state": [fine, coarse],
            "steps": STEPS,
            "columns": W,
            "lateral_dispersion": 0.1,
        }
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("grid_vessel_output"))
    ap.add_argument("--no-figures", action="store_true", help="skip the figures (no matplotlib)")
    args = ap.parse_args(argv)

    results = {
        name: mm.simulate(vessel(name), store_states=True) for name in ("layers", "side by side")
    }
    for name, r in results.items():
        k = r.optimum_mixture
        print(
            f"{name}: whole-mixture optimum after {k} transitions, sigma {r.sigma_mixture[k]:.4g} "
            f"(final {r.sigma_mixture[-1]:.4g})"
        )
    # in layers every column is the same chain, so the grid is the chain of 8 cells
    chain = mm.simulate(
        vessel("layers").replace(columns=1, lateral_dispersion=0.0, initial_state=[
            [row[0] for row in vessel("layers").initial_state[a]] for a in range(2)
        ]),
    )  # fmt: skip
    same = abs(chain.sigma_mixture - results["layers"].sigma_mixture).max()
    print(f"layers against the one-column chain: max |sigma difference| {same:.3g}")

    if not args.no_figures:
        from markovmix.plot import plot_maps, require_matplotlib
        from markovmix.plot.base import new_figure

        require_matplotlib()
        args.output_dir.mkdir(parents=True, exist_ok=True)
        fig = new_figure(7.0, 4.2)
        ax = fig.subplots()
        for name, r in results.items():
            k = r.optimum_mixture
            ax.plot(
                r.sigma_mixture, lw=1.8, label=f"{name}: min {r.sigma_mixture[k]:.3g} at k = {k}"
            )
            ax.plot([k], [r.sigma_mixture[k]], "o", color=ax.lines[-1].get_color())
        ax.set_xlabel("transitions k")
        ax.set_ylabel("σ of the whole mixture")
        ax.set_title("8 x 8 vessel: loaded in layers against side by side")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=9)
        side = results["side by side"]
        for name, figure in (
            ("vessel_sigma", fig),
            ("vessel_maps", plot_maps(side, times=[0, side.optimum_mixture, STEPS])),
        ):
            path = args.output_dir / f"{name}.png"
            figure.savefig(path, dpi=100)
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
