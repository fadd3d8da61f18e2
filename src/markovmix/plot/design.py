"""The figure of a design search (markovmix.design): measure against mixing time, with the
Pareto front, and the whole-mixture measure of the best designs against time."""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from markovmix.plot.run import new_figure
from markovmix.solvers.chain import simulate
from markovmix.studies.design import DesignResult


def design_figure(result: DesignResult, fmt: str = "png", *, curves: int = 3) -> bytes:
    """The figure of a design search as ``fmt`` bytes (png, svg or pdf): the designs (best
    measure against optimum mixing time, the Pareto front joined, the best marked) and the
    whole-mixture measure of the ``curves`` best designs against time.

    Needs matplotlib (``pip install "markovmix[plot]"``).

    Long because it is two panels drawn top to bottom, each call a line of matplotlib;
    splitting would only pass the axes around.
    """
    ok = [i for i, d in enumerate(result.designs) if d["status"] == "ok"]
    timed = any(result.designs[i]["optimum_time"] is not None for i in ok)

    def t_of(d: dict[str, Any]) -> float:
        return d["optimum_time"] if d["optimum_time"] is not None else d["optimum"]

    # a Figure of its own, not pyplot's: no global state to close
    fig = new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    try:
        ax1.scatter(
            [t_of(result.designs[i]) for i in ok],
            [result.designs[i]["min_mixture"] for i in ok],
            s=12,
            c="0.6",
            label="designs",
        )
        fr = result.pareto
        ax1.plot(
            [t_of(result.designs[i]) for i in fr],
            [result.designs[i]["min_mixture"] for i in fr],
            "o-",
            color="C3",
            ms=5,
            label="Pareto front",
        )
        if ok:
            b = result.designs[0]
            ax1.plot(
                [t_of(b)],
                [b["min_mixture"]],
                "*",
                color="C0",
                ms=14,
                label=_best_label(result.objective, result.measure),
            )
        unit = "transitions"
        shown = 0
        for i in ok[:curves]:
            if result.scene_of is None:
                break
            r = simulate(result.scene_of(i), backend=result.backend)
            q = r.measure(result.measure)
            x = r.time if r.time is not None else np.arange(r.steps + 1)
            unit = r.time_unit if r.time is not None else "transitions"
            ax2.plot(x, q.mixture, label=result.describe(result.designs[i], short=True))
            shown += 1
        ax1.set_xlabel(f"optimum mixing time ({unit})" if timed else "optimum (transitions)")
        ax1.set_ylabel(f"best whole-mixture {result.measure}")
        ax1.legend(fontsize=8)
        ax1.set_title("designs: best measure against mixing time", fontsize=10)
        ax2.set_xlabel(f"time ({unit})" if timed else "transitions")
        ax2.set_ylabel(f"whole-mixture {result.measure}")
        if shown:
            ax2.legend(fontsize=7)
        ax2.set_title(f"the {shown} best designs", fontsize=10)
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=110)
        return buf.getvalue()
    finally:
        fig.clear()


def _best_label(objective: str, measure: str) -> str:
    """The legend of the best design: what it is best at, in words (the objective's name
    alone would read "best (best)")."""
    return {
        "best": f"best {measure}",
        "time": f"best {measure} at the given time",
        "spec": "best compromise on the spec",
    }.get(objective, f"best by {objective}")
