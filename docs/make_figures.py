"""Make the figures embedded in docs/ (docs/figures/*.png) and print the numbers quoted
in docs/validation.md.

Run from anywhere:  python docs/make_figures.py
Needs the plot extra: pip install "markovmix[plot]". The PNGs carry no time stamp,
so re-running with the same matplotlib gives the same files.
"""

from __future__ import annotations

from pathlib import Path

import markovmix
from markovmix.plot.run import figures, save_figures

OUT = Path(__file__).resolve().parent / "figures"


def rules_comparison(out: Path = OUT) -> dict:
    """The paper's experiment under the two exchange rules: a figure and the numbers quoted
    in docs/model.md (optimum times, profile differences, the cross fits)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from markovmix import fit, synthesize
    from markovmix.scene.physical import paper_experiment
    from markovmix.solvers.continuous import solve_continuous
    from markovmix.solvers.convergence import parabola_minimum

    rules = ("proportional", "pairwise")
    base = markovmix.load_scene("paper-experiment")
    tau = base.transition_duration
    chain = {r: markovmix.simulate(base.replace(rule=r), store_states=True) for r in rules}
    # the continuum limit of each rule: the second-order scheme at 56 cells (profile error
    # about 5e-4, docs/continuum.md), observed on the seven 1-cm layers
    t = np.linspace(0.0, 10.0, 401)
    limit = {
        r: solve_continuous(
            paper_experiment(56).replace(rule=r), t_eval=t, scheme="muscl", rtol=1e-9, atol=1e-11
        )
        for r in rules
    }
    numbers: dict = {"chain": {}, "continuum": {}}
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4), constrained_layout=True)
    colours = {"proportional": "C0", "pairwise": "C3"}
    names = base.component_names
    depth = np.arange(7) + 0.5
    for r in rules:
        c = chain[r]
        k = np.arange(c.sigma_mixture.size)
        t_opt, s_min = parabola_minimum(k * tau, c.sigma_mixture)
        L = limit[r]
        layers = L.states.reshape(t.size, 3, 7, 8).mean(axis=-1)
        curve = np.sqrt(np.mean(np.var(layers, axis=-1), axis=-1))
        tl, sl = parabola_minimum(t, curve)
        numbers["chain"][r] = {
            "optimum_time": t_opt,
            "sigma_min": s_min,
            "optimum_components": {n: v * tau for n, v in c.optimum_components.items()},
        }
        numbers["continuum"][r] = {"optimum_time": tl, "sigma_min": sl}
        ax[0].plot(k * tau, c.sigma_mixture, color=colours[r], label=f"{r}, chain (7 cells)")
        ax[0].plot(t, curve, color=colours[r], linestyle="--", label=f"{r}, continuum limit")
        ax[0].plot([t_opt], [s_min], "o", color=colours[r])
        i2 = int(round(2.0 / tau))
        for a, n in enumerate(names):
            ls = ("-", "--", ":")[a]
            ax[1].plot(
                c.states[i2, a],
                depth,
                color=colours[r],
                linestyle=ls,
                marker="o",
                label=f"{n} ({r})",
            )
            ax[2].plot(
                c.states[-1, a],
                depth,
                color=colours[r],
                linestyle=ls,
                marker="o",
                label=f"{n} ({r})",
            )
    a, b = (chain[r].states for r in rules)
    numbers["chain"]["max_profile_difference"] = float(np.abs(a - b).max())
    numbers["chain"]["final_profile_difference"] = float(np.abs(a[-1] - b[-1]).max())
    ax[0].set_xlabel("t (min)")
    ax[0].set_ylabel("whole-mixture sigma")
    ax[0].set_title("sigma; dots: optimum of the chain")
    ax[0].legend(fontsize=7)
    for axis, title in (
        (ax[1], "profiles at t = 2 min (near the optimum)"),
        (ax[2], "profiles at t = 10 min"),
    ):
        axis.set_xlabel("volume fraction")
        axis.set_ylabel("depth (cm)")
        axis.invert_yaxis()
        axis.set_title(title)
    ax[2].legend(fontsize=7, ncol=2)
    fig.suptitle("The paper's experiment under the proportional fill and the pairwise exchange")
    out.mkdir(parents=True, exist_ok=True)
    path = out / "rules-paper-experiment.png"
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    print(f"wrote {path.relative_to(out.parent.parent)}")

    # which rule fits the synthetic experiment of the other: noiseless data for the
    # misfit alone, and sd = 0.01 noise against the chi-square of a correct model
    steps = [10, 20, 50, 100]
    free = ["dispersion", "segregation_rates"]
    fits = {}
    for truth in rules:
        for sd in (0.0, 0.01):
            data = synthesize(base.replace(rule=truth), steps, sd=sd, seed=7, with_sd=sd > 0)
            for model in rules:
                f = fit(base.replace(rule=model), data, free)
                fits[f"{truth} data (sd {sd:g}), {model} model"] = {
                    "parameters": f.parameters,
                    "rms_residual": f.residual_norm / np.sqrt(f.n_points),
                    "chi2": f.residual_norm**2 if sd > 0 else None,
                    "dof": f.dof,
                }
    numbers["fits"] = fits
    return numbers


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
    print()
    import json

    print(json.dumps(rules_comparison(), indent=1, default=float))


if __name__ == "__main__":
    main()
