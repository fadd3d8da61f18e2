"""Strong vibration, then gentle: how long should the strong stage last?

The scene examples/scenes/two-stage.json is the paper's ternary vibrated in two stages:
first at its own intensity (d = 0.2 and the paper's rates), then gently, where the bed
barely dilates (a lower d and a tenth of the segregation rates: an assumption of this
example, that percolation falls off faster than dispersion as the vibration weakens). A
sweep of the stages' own fields, ``schedule[0].steps`` (how long the strong stage lasts)
and ``schedule[1].dispersion`` (how gentle the second is), ranks the schedules by the best
sigma of the whole mixture and the time to reach it; one row is checked against simulating
its edited scene. The figure shows the curves of a few schedules, the switch marked.

    python examples/two_stage_schedule.py [--output-dir DIR]

Writes DIR/two-stage-schedule.png (default DIR: docs/figures). Needs the plot extra.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import markovmix as mm
from markovmix.plot.base import new_figure, write_figure
from markovmix.scene.fields import vary_scene

HERE = Path(__file__).resolve().parent
DEFAULT = HERE.parent / "docs" / "figures"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=DEFAULT)
    args = ap.parse_args()

    scene = mm.load_scene(HERE / "scenes" / "two-stage.json")
    vary = {"schedule[0].steps": [0, 5, 10, 15, 20], "schedule[1].dispersion": [0.05, 0.1]}
    table = mm.sweep(scene, vary, backend="numpy")
    print("strong steps, gentle d: best sigma, after transitions")
    for row in table.rows:
        print(
            f"  {row['schedule[0].steps']:2d}, {row['schedule[1].dispersion']:.2f}: "
            f"{row['min_mixture']:.4f}, {row['optimum_mixture']}"
        )
    row = table.rows[5]  # 10 strong transitions, then d = 0.05
    edited = vary_scene(scene, {k: row[k] for k in vary})
    again = mm.simulate(edited, backend="numpy")
    print(
        "the row of 10 strong transitions, then d = 0.05, is its edited scene simulated: "
        f"{float(again.sigma_mixture.min()) == row['min_mixture']}"
    )
    strong = mm.simulate(scene.replace(schedule=None, steps=scene.steps), backend="numpy")
    print(
        f"strong vibration throughout: best sigma {strong.sigma_mixture.min():.4f} after "
        f"{strong.optimum_mixture} transitions"
    )

    fig = new_figure(6.5, 4)
    ax = fig.subplots()
    ax.plot(strong.sigma_mixture, color="0.5", label="strong throughout")
    ax.plot(strong.optimum_mixture, strong.sigma_mixture.min(), "o", color="0.5", ms=5)
    for t1, c in ((0, "C0"), (10, "C1"), (20, "C2")):
        r = mm.simulate(
            vary_scene(scene, {"schedule[0].steps": t1, "schedule[1].dispersion": 0.1}),
            backend="numpy",
        )
        ax.plot(np.arange(r.sigma_mixture.size), r.sigma_mixture, color=c,
                label=f"{t1} strong, then gentle (d = 0.1)")  # fmt: skip
        ax.plot(r.optimum_mixture, r.sigma_mixture.min(), "o", color=c, ms=5)
        if t1:
            ax.axvline(t1, color=c, ls="--", lw=1)
    ax.set_xlim(0, 160)
    ax.set_ylim(0, None)
    ax.set_xlabel("transitions")
    ax.set_ylabel("sigma of the whole mixture")
    ax.set_title("paper-ternary: strong vibration, then gentle")
    ax.legend(frameon=False)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    out = args.output_dir / "two-stage-schedule.png"
    write_figure(fig, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
