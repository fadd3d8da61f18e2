"""A continuous channel fed a segregating ternary mixture: outflow RSD against throughput,
and the residence time distribution.

The paper's three glass beads (rates nu12 = 0.2, nu13 = 0.3, nu23 = 0.1, d = 0.2) in a
channel of 16 columns of 6 levels, with axial exchange d_h = 0.05 between neighbouring
columns. The feed is 20 : 30 : 50 with white-noise fluctuations (sd 0.03 of fine and of
middle, coarse takes the rest), as a feeder delivers it. The upper levels move twice as
fast as the lower ones (a level profile), so the fine beads, which sink, travel slower.

For every throughput f the channel runs 4000 transitions; the outflow RSD of each component
is taken after the start-up (the second half), and compared with the feed's own RSD: their
ratio is the measured variance reduction. Slower throughput means longer residence and a
smoother outflow. Then the RTD of each component at f = 0.2 (a pulse of labelled feed).

Run:  python examples/continuous_channel.py [--output-dir DIR] [--no-figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import markovmix as mm

THROUGHPUTS = (0.05, 0.1, 0.2, 0.4)
STEPS = 4000
COLUMNS, LEVELS = 16, 6
FEED = {"fine": 0.2, "middle": 0.3, "coarse": 0.5}
FEED_SD = {"fine": 0.03, "middle": 0.03}


def channel(throughput: float) -> mm.Scene:
    """The channel at ``throughput``, full of coarse beads at the start."""
    empty, full = [[0.0] * COLUMNS] * LEVELS, [[1.0] * COLUMNS] * LEVELS
    return mm.Scene.model_validate(
        {
            "name": f"channel f = {throughput:g}",
            "components": [{"name": n} for n in FEED],
            "segregation_rates": [[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]],
            "dispersion": 0.2,
            "initial_state": [empty, empty, full],
            "steps": STEPS,
            "columns": COLUMNS,
            "lateral_dispersion": 0.05,
            "flow": {
                "throughput": throughput,
                "feed": FEED,
                "feed_sd": FEED_SD,
                "seed": 7,
                "profile": np.linspace(2.0, 1.0, LEVELS).tolist(),
            },
        }
    )


def feed_rsd(scene: mm.Scene) -> dict[str, float]:
    """The RSD of the feed the channel actually received (its draws), per component."""
    from markovmix.scene.compile import compile_scene

    flow = compile_scene(scene).flow
    assert flow is not None
    x = flow.rows(scene.steps)[scene.steps // 2 :]
    return {n: float(x[:, a].std() / x[:, a].mean()) for a, n in enumerate(FEED)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("continuous_channel_output"))
    ap.add_argument("--no-figures", action="store_true", help="skip the figures (no matplotlib)")
    args = ap.parse_args(argv)

    scenes = [channel(f) for f in THROUGHPUTS]
    batch = mm.simulate_batch(scenes)  # one march for every throughput
    fed = feed_rsd(scenes[0])  # one seed: every throughput received the same draws
    print("feed RSD: " + ", ".join(f"{n} {x:.4f}" for n, x in fed.items()))
    print(f"{'f':>5} {'w / f':>10}  " + "  ".join(f"{'RSD ' + n:>12}" for n in FEED))
    rows = []
    for f, r in zip(THROUGHPUTS, batch):
        rsd = r.outflow_rsd()
        tau = COLUMNS / f
        rows.append(rsd)
        print(f"{f:5.2f} {tau:7.0f} tr  " + "  ".join(f"{rsd[n]:12.4f}" for n in FEED))

    rt = mm.rtd(channel(0.2), vrr_steps=STEPS)
    print(rt.summary())

    if not args.no_figures:
        from markovmix.plot import plot_rtd, require_matplotlib
        from markovmix.plot.base import new_figure

        require_matplotlib()
        args.output_dir.mkdir(parents=True, exist_ok=True)
        fig = new_figure(7.0, 4.4)
        ax = fig.subplots()
        for n in FEED:
            ax.plot(THROUGHPUTS, [r[n] for r in rows], "o-", label=f"outflow, {n}")
            ax.axhline(fed[n], ls=":", color=ax.lines[-1].get_color(), lw=1.0)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("throughput f (fraction of a column per transition)")
        ax.set_ylabel("RSD of the composition")
        ax.set_title("outflow RSD against throughput (dotted: the feed's)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=9)
        for name, figure in (("outflow_rsd", fig), ("rtd", plot_rtd(rt))):
            path = args.output_dir / f"{name}.png"
            figure.savefig(path, dpi=100)
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
