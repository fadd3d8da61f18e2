"""Figure of a fit: model profiles against the measured points (like the paper's Fig. 7).

Needs matplotlib (the ``plot`` extra: ``pip install markovmix[plot]``); it is
imported only when a figure is made, so the rest of markovmix works without it.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.fitting.result import FitResult, FitResultBase, PhysicalFitResult
from markovmix.io.atomic import atomic_write, check_writable
from markovmix.plot.run import new_figure, require_matplotlib

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

#: Figure formats :func:`save_fit_plot` writes, by extension.
PLOT_FORMATS = (".png", ".svg", ".pdf")


def _panels(steps: np.ndarray, max_panels: int) -> np.ndarray:
    if len(steps) <= max_panels:
        return np.arange(len(steps))
    return np.unique(np.round(np.linspace(0, len(steps) - 1, max_panels)).astype(int))


def _grid(count: int, max_panels: int, ncols: int | None) -> tuple[np.ndarray, Figure, Any, list]:
    """The panels shown (indices of ``count`` measured times), a figure of its own (not
    pyplot's: no global backend or state is touched, and it shows itself in a notebook)
    with one axis per panel, and the colour cycle."""
    mpl = require_matplotlib()
    show = _panels(np.arange(count), max_panels)
    ncols = ncols or min(len(show), 4)
    nrows = -(-len(show) // ncols)
    fig = new_figure(3.3 * ncols + 0.6, 2.8 * nrows + 1.1, layout=None)
    axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    for ax in axes.ravel()[len(show) :]:
        ax.set_visible(False)
    return show, fig, axes, mpl.rcParams["axes.prop_cycle"].by_key()["color"]


def _points(
    ax: Any, x: np.ndarray, y: np.ndarray, color: Any, label: str | None, **err: Any
) -> None:
    """Measured points of one component: markers of its colour, error bars from ``err``."""
    ax.errorbar(
        x,
        y,
        fmt="o",
        ms=4.5,
        mfc=color,
        mec="black",
        mew=0.6,
        ecolor=color,
        elinewidth=0.9,
        capsize=2,
        alpha=0.85,
        label=label,
        **err,
    )


def _finish(fig: Figure, axes: Any, xlabel: str, title: str, n_names: int) -> Figure:
    """Axis labels, the title and one legend below the panels."""
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    for ax in axes[:, 0]:
        ax.set_ylabel("volume fraction")
    fig.suptitle(title, fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=min(len(labels), 2 * n_names),
        fontsize=9,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0.05 if axes.shape[0] > 1 else 0.1, 1, 1))
    return fig


def plot_fit(result: FitResultBase, *, max_panels: int = 12, ncols: int | None = None) -> Figure:
    """Model (lines) and data (points, error bars = sd) at the measured steps.

    One panel per measured step (at most ``max_panels``, evenly chosen when there
    are more); in each, the volume fraction of every component against the cell
    number (1 = top): the fitted model's profile as a line, each measured point
    as a marker of the same colour with its ``sd`` as an error bar (no bar when
    the data give no ``sd``). Repeated rows are all shown. A physical fit shows its
    first experiment against depth, each measured layer as a bar over its depths.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if isinstance(result, PhysicalFitResult):
        return _plot_physical(result, max_panels=max_panels, ncols=ncols)
    if isinstance(result, FitResult):
        return _plot_chain(result, max_panels=max_panels, ncols=ncols)
    raise MarkovmixError(
        f"result is {type(result).__name__}, not a fit's result; give what fit(...) or "
        "fit_physical(...) returned"
    )


def _plot_chain(result: FitResult, *, max_panels: int, ncols: int | None) -> Figure:
    """A chain fit: per measured step, the fitted profile against the cell number and the
    measured points with their ``sd``."""
    data, scene = result.data, result.scene
    names = scene.component_names
    steps = result.profile_steps
    show, fig, axes, colors = _grid(len(steps), max_panels, ncols)
    cells = np.arange(1, scene.cells + 1)
    dt, unit = scene.transition_duration, scene.time_unit
    sd = 0 if data.sd is None else data.sd
    ylo = min(-0.05, float((data.fraction - sd).min()) - 0.03)
    yhi = max(1.05, float((data.fraction + sd).max()) + 0.03)
    for panel, ki in enumerate(show):
        ax = axes.ravel()[panel]
        k = int(steps[ki])
        sel = data.step == k
        for a, name in enumerate(names):
            col = colors[a % len(colors)]
            first = panel == 0
            ax.plot(
                cells,
                result.profiles[ki, a],
                "-",
                color=col,
                lw=1.8,
                label=f"{name} (model)" if first else None,
            )
            pts = sel & (data.component == a)
            if pts.any():
                yerr = None if data.sd is None else data.sd[pts]
                _points(
                    ax,
                    data.cell[pts] + 1,
                    data.fraction[pts],
                    col,
                    f"{name} (data)" if first else None,
                    yerr=yerr,
                )
        ax.set_title(
            f"t = {k * dt:g} {unit} (step {k})" if dt is not None else f"step {k}", fontsize=10
        )
        ax.grid(alpha=0.3)
        ax.set_xticks(cells)
        ax.set_ylim(ylo, yhi)
    fitted = (
        ", ".join(_value(result, k, v) for k, v in result.parameters.items()) or "nothing fitted"
    )
    n = len(show)
    more = f" ({n} of {len(steps)} measured steps shown)" if n < len(steps) else ""
    title = f"{scene.name or 'scene'}: model (lines) against data (points){more}\n" + textwrap.fill(
        fitted, width=40 * axes.shape[1]
    )
    return _finish(fig, axes, "cell (1 = top)", title, len(names))


def _plot_physical(result: PhysicalFitResult, *, max_panels: int, ncols: int | None) -> Figure:
    """A physical fit's first experiment: per measured time, the fitted model's cell
    profile against depth (steps) and each measured layer as a bar over its depths at the
    measured fraction (error bar = sd)."""
    data, scene = result.data, result.scene
    names = scene.component_names
    times = result.profile_times
    P = result.profiles  # (T, N, m)
    m = P.shape[-1]
    edges = np.linspace(0.0, scene.height, m + 1)
    show, fig, axes, colors = _grid(len(times), max_panels, ncols)
    for panel, ti in enumerate(show):
        ax = axes.ravel()[panel]
        sel = data.time == times[ti]
        for a, name in enumerate(names):
            col = colors[a % len(colors)]
            first = panel == 0
            ax.stairs(
                P[ti, a],
                edges,
                baseline=None,
                color=col,
                lw=1.6,
                label=f"{name} (model)" if first else None,
            )
            pts = sel & (data.component == a)
            if pts.any():
                _points(
                    ax,
                    0.5 * (data.top[pts] + data.bottom[pts]),
                    data.fraction[pts],
                    col,
                    f"{name} (data)" if first else None,
                    xerr=0.5 * (data.bottom[pts] - data.top[pts]),
                    yerr=None if data.sd is None else data.sd[pts],
                )
        ax.set_title(f"t = {times[ti]:g} {scene.time_unit}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_ylim(-0.05, 1.05)
    fitted = ", ".join(_value(result, k, v, result.units[k]) for k, v in result.parameters.items())
    title = (
        f"{scene.name or 'scene'} ({data.source}): model at {m} cells (lines) against "
        f"data (bars over each measured layer)\n{textwrap.fill(fitted, width=40 * axes.shape[1])}"
    )
    return _finish(fig, axes, f"depth from the top ({scene.length_unit})", title, len(names))


def _value(result: FitResultBase, name: str, value: float, unit: str = "") -> str:
    """``name = value +- se unit``, or ``name = 0 (held)`` for a rate held at 0."""
    unit = f" {unit}" if unit else ""
    if name in result.fixed:
        return f"{name} = 0{unit} (held)"
    return f"{name} = {value:.4g} ± {result.standard_errors[name]:#.2g}{unit}"


def check_plot_path(path: str | Path, *, inputs: Sequence[str | Path] = ()) -> Path:
    """Fail early (before any work) if ``path`` cannot be written as a figure (the checks
    of :func:`~markovmix.io.atomic.check_writable`, with the figure extensions)."""
    return check_writable(path, PLOT_FORMATS, inputs=inputs, option="--plot")


def save_fit_plot(path: str | Path, result: FitResultBase, **kwargs: Any) -> Path:
    """Draw :func:`plot_fit` and write it atomically to ``path`` (.png, .svg or .pdf)."""
    p = check_plot_path(path)
    require_matplotlib()
    fig = plot_fit(result, **kwargs)
    fmt = p.suffix.lower()[1:]
    atomic_write(p, lambda f: fig.savefig(f, format=fmt, dpi=130), binary=True)
    return p
