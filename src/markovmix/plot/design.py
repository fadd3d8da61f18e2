"""The figure of a design search (markovmix.design): measure against mixing time, with the
Pareto front, and the whole-mixture measure of the best designs against time."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np

from markovmix.plot.base import check_dpi, current_style, new_figure, styled
from markovmix.solvers.chain import simulate
from markovmix.studies.design import DesignResult

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


def design_figure(
    result: DesignResult,
    fmt: str = "png",
    *,
    curves: int = 3,
    style: str = "default",
    dpi: float | None = None,
) -> bytes:
    """The figure of a design search as ``fmt`` bytes (png, svg or pdf): the designs (best
    measure against optimum mixing time, the Pareto front joined and each of its designs
    labelled with its loading, the best marked) and the whole-mixture measure of the
    ``curves`` best designs against time. ``style`` as in :mod:`markovmix.plot.base`;
    ``dpi`` of a png (default 100, 300 in the paper style).

    Needs matplotlib (``pip install "markovmix[plot]"``).
    """
    with styled(style):
        fig = design_axes(result, curves=curves)
    try:
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=check_dpi(dpi or (300 if style == "paper" else 110)))
        return buf.getvalue()
    finally:
        fig.clear()


def _label(result: DesignResult, d: dict[str, Any]) -> str:
    """A design's loading in short: ``fine/middle/coarse x2`` and the varied values."""
    extra = "".join(f", {k} = {d[k]:g}" for k in result.varied)
    return f"{'/'.join(d['order'])} x{d['repeats']}{extra}"


def design_axes(result: DesignResult, *, curves: int = 3) -> Figure:
    """The :class:`~matplotlib.figure.Figure` of :func:`design_figure` (made in the current
    style).

    Long because it is two panels drawn top to bottom, each call a line of matplotlib;
    splitting would only pass the axes around.
    """
    ok = [i for i, d in enumerate(result.designs) if d["status"] == "ok"]
    timed = any(result.designs[i]["optimum_time"] is not None for i in ok)
    unit = result.time_unit if timed and result.time_unit else None

    def t_of(d: dict[str, Any]) -> float:
        return d["optimum_time"] if d["optimum_time"] is not None else d["optimum"]

    paper = current_style() == "paper"
    # a Figure of its own, not pyplot's: no global state to close
    fig = new_figure(11, 4.2, wide=True, paper_height=3.4)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.scatter(
        [t_of(result.designs[i]) for i in ok],
        [result.designs[i]["min_mixture"] for i in ok],
        s=6 if paper else 12,
        c="0.6",
        label="designs",
    )
    fr = result.pareto
    ax1.plot(
        [t_of(result.designs[i]) for i in fr],
        [result.designs[i]["min_mixture"] for i in fr],
        "o-",
        color="C3",
        ms=3 if paper else 5,
        label="Pareto front",
    )
    # every design of the front by its loading, set off up and to the right of its point,
    # the earlier (higher) ones further, so that the labels neither sit on the markers nor
    # on each other
    size = 6 if paper else 8
    for n, i in enumerate(fr):
        d = result.designs[i]
        ax1.annotate(
            _label(result, d),
            (t_of(d), d["min_mixture"]),
            xytext=(14, 6 + (size + 4) * (len(fr) - 1 - n)),
            textcoords="offset points",
            fontsize=size,
            color="C3",
            arrowprops={"arrowstyle": "-", "color": "0.6", "lw": 0.5},
        )
    # the rank of each design drawn on the right, beside its point
    for i in ok[:curves]:
        d = result.designs[i]
        ax1.annotate(
            f"{i + 1}",
            (t_of(d), d["min_mixture"]),
            xytext=(-4, -4),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=size,
        )
    if ok:
        b = result.designs[0]
        ax1.plot(
            [t_of(b)],
            [b["min_mixture"]],
            "*",
            color="C0",
            ms=9 if paper else 14,
            label=f"{_best_label(result.objective, result.measure)}: {_label(result, b)}",
        )
    shown = 0
    for i in ok[:curves]:
        if result.scenes is None:
            break
        r = simulate(result.scene_of(i), backend=result.backend)
        q = r.measure(result.measure)
        x = r.time if r.time is not None else np.arange(r.steps + 1)
        ax2.plot(x, q.mixture, label=f"{i + 1}. {_label(result, result.designs[i])}")
        shown += 1
    ax1.set_xlabel(f"optimum mixing time ({unit})" if unit else "optimum (transitions)")
    ax1.set_ylabel(f"best whole-mixture {result.measure}")
    ax2.set_xlabel(f"time ({unit})" if unit else "transitions")
    ax2.set_ylabel(f"whole-mixture {result.measure}")
    ax1.grid(True, alpha=0.3)
    ax2.grid(True, alpha=0.3)
    # the legends under the panels, outside the data
    ax1.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=6 if paper else 8)
    if shown:
        ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=6 if paper else 8)
    if not paper:
        ax1.set_title("designs: best measure against mixing time", fontsize=10)
        ax2.set_title(f"the {shown} best designs", fontsize=10)
    return fig


def _best_label(objective: str, measure: str) -> str:
    """The legend of the best design: what it is best at, in words (the objective's name
    alone would read "best (best)")."""
    return {
        "best": f"best {measure}",
        "time": f"best {measure} at the given time",
        "spec": "best compromise on the spec",
    }.get(objective, f"best by {objective}")
