"""Make the figures embedded in docs/ (docs/figures/*.png) and print the numbers quoted
in docs/validation.md.

Run from anywhere:  python docs/make_figures.py
Needs the plot extra: pip install "markovmix[plot]". The PNGs carry no time stamp,
so re-running with the same matplotlib gives the same files.
"""

from __future__ import annotations

from pathlib import Path

import markovmix
from markovmix.plotting import figures, save_figures

OUT = Path(__file__).resolve().parent / "figures"


def main() -> None:
    # the paper's numerical case (Figs. 2-4): 300 transitions, long enough to settle;
    # the curves are shown up to k = 120 (nothing changes visibly later), the snapshot of
    # the asymptote is the state after 300 (markovmix plot paper-ternary --xmax 120)
    r = markovmix.simulate(markovmix.load_scene("paper-ternary"), store_states=True)
    figs = {f"paper-ternary-{name}": fig for name, fig in figures(r, xmax=120).items()}
    # the experiment's scene: physical time (dt = 0.1 min) on the axis
    e = markovmix.simulate(markovmix.load_scene("paper-experiment"), store_states=True)
    figs["paper-experiment-sigma"] = figures(e)["sigma"]
    for path in save_figures(figs, OUT, "png"):
        print(f"wrote {path.relative_to(OUT.parent.parent)}")
    print()
    print(r.summary())
    print()
    print(e.summary())


if __name__ == "__main__":
    main()
