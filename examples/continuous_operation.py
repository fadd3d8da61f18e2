"""A continuous mixer's transitory regimes: start-up, a feed change and flushing out.

A channel of 12 columns of 6 levels (a continuous mixer along its axis), where the upper
levels move twice as fast as the lower ones (a level profile, as in a drum: so the fine
component, which sinks, leaves later). The mixer starts full of coarse material; the
schedule then

1. starts up: feeds fine : coarse = 30 : 70 for 150 transitions;
2. changes the feed to 50 : 50 for 150 transitions;
3. flushes: feeds pure coarse for 150 transitions, the cell model's emptying (every cell
   stays full, so emptying the fine component is flushing it out with the carrier).

It prints, for each stage, how many transitions the outflow took to come within 1 % (of the
whole) of the stage's feed composition: the transitory regimes of Ammarcha et al.
(2012-2013), and draws the outflow composition with the stages marked.

Run:  python examples/continuous_operation.py [--output-dir DIR] [--no-figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from markovmix import Scene, simulate

COLUMNS, LEVELS, STAGE = 12, 6, 150
FEEDS = ({"fine": 0.3, "coarse": 0.7}, {"fine": 0.5, "coarse": 0.5}, {"fine": 0.0, "coarse": 1.0})


def channel() -> Scene:
    """The mixer and its three stages."""
    coarse = [[0.0] * COLUMNS] * LEVELS, [[1.0] * COLUMNS] * LEVELS  # full of coarse
    return Scene.model_validate(
        {
            "name": "channel start-up",
            "components": [{"name": "fine"}, {"name": "coarse"}],
            "segregation_rates": [[0.0, 0.2], [0.0, 0.0]],
            "dispersion": 0.2,
            "initial_state": [list(coarse[0]), list(coarse[1])],
            "columns": COLUMNS,
            "lateral_dispersion": 0.05,
            "flow": {
                "throughput": 0.2,
                "feed": FEEDS[0],
                "profile": np.linspace(2.0, 1.0, LEVELS).tolist(),  # the top moves fastest
            },
            "schedule": [
                {"steps": STAGE},
                {"steps": STAGE, "flow": {"feed": FEEDS[1]}},
                {"steps": STAGE, "flow": {"feed": FEEDS[2]}},
            ],
        }
    )


def settling_transitions(outflow: np.ndarray, target: float, tol: float = 0.01) -> int | None:
    """Transitions into a stage after which the fine fraction of the outflow stays within
    ``tol`` of ``target`` to the stage's end (None: it never does)."""
    off = np.abs(outflow - target) > tol
    if off[-1]:
        return None
    return int(np.flatnonzero(off)[-1] + 1) if off.any() else 0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("continuous_operation_output"))
    ap.add_argument("--no-figures", action="store_true", help="skip the figure (no matplotlib)")
    args = ap.parse_args(argv)

    r = simulate(channel())
    assert r.outflow is not None and r.stages is not None
    print(r.summary())
    for stage, feed in zip(r.stages, FEEDS):
        fine = r.outflow[stage["start"] : stage["end"], 0]
        k = settling_transitions(fine, feed["fine"])
        when = "never, within the stage" if k is None else f"after {k} transitions"
        print(
            f"stage {stage['start'] + 1}-{stage['end']}, feed fine {feed['fine']:.2f}: outflow "
            f"within 0.01 of it {when}; fine leaving at the stage's end {fine[-1]:.4f}"
        )

    if not args.no_figures:
        from markovmix.plot import plot_outflow, require_matplotlib

        require_matplotlib()
        args.output_dir.mkdir(parents=True, exist_ok=True)
        path = args.output_dir / "continuous_operation.png"
        plot_outflow(r).savefig(path, dpi=100)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
