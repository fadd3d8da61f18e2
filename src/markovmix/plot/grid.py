"""Figures of a grid and of a continuous mixer: each component as a map of levels by
columns, the outflow's composition against time, and the residence time distribution.

Each is a ``matplotlib.figure.Figure`` of its own (pyplot's state is never touched).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.plot.base import _colors, _need_states, _title, mark_stages, new_figure

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from markovmix.results.chain import Result
    from markovmix.solvers.rtd import ResidenceTime


def _map_times(result: Result, times: list[float] | None) -> list[int]:
    """The transitions of the maps: ``times`` (nearest transitions), else the start, the
    whole mixture's optimum and the end."""
    if times is None:
        return sorted({0, result.optimum_mixture, result.steps})
    if not len(times):
        raise MarkovmixError("plot_maps: times is empty; give at least one time, e.g. [1, 2, 5]")
    return [result.step_at(float(t)) for t in times]


def plot_maps(result: Result, times: list[float] | None = None) -> Figure:
    """Each component's volume fraction over the grid, levels (top at the top) by columns
    (the feed end on the left), at the given times: one row of panels per time, one column
    per component, one colour scale from 0 to 1.

    ``times`` are in the scene's time unit when it has a transition duration, else in
    transitions (each drawn at the nearest transition); default: the start, the optimum
    of the whole mixture and the end of the run.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history, or a time is outside the run.
    """
    states = _need_states(result, "plot_maps")
    grid = states if states.ndim == 4 else states[..., None]  # (K, N, m, w)
    ks = _map_times(result, times)
    N, m, w = grid.shape[1:]
    fig = new_figure(min(2.2 * N + 1.5, 16), 2.0 * len(ks) + 1.0)
    axes = np.atleast_2d(fig.subplots(len(ks), N, squeeze=False))
    image: Any = None
    # the whole grid: columns 0..w (or 0..L), levels from the top 0..m (or 0..H)
    width = float(w) if result.position is None else float(result.position[-1] * w / (w - 0.5))
    height = float(m) if result.depth is None else float(result.depth[-1] * m / (m - 0.5))
    zlabel = "level" if result.depth is None else f"depth ({result.length_unit})"
    xlabel = "column" if result.position is None else f"position ({result.length_unit})"
    for i, k in enumerate(ks):
        for a in range(N):
            ax = axes[i, a]
            image = ax.imshow(
                grid[k, a], vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto", origin="upper",
                extent=(0.0, width, height, 0.0), interpolation="nearest",
            )  # fmt: skip
            if i == 0:
                ax.set_title(result.components[a], fontsize=10)
            if a == 0:
                when = f"k = {k}"
                if result.transition_duration is not None:
                    when = f"t = {k * result.transition_duration:g} {result.time_unit}"
                ax.set_ylabel(f"{when}\n{zlabel}")
            if i == len(ks) - 1:
                ax.set_xlabel(xlabel)
    fig.colorbar(image, ax=axes, label="volume fraction", shrink=0.8)
    fig.suptitle(_title(result, "each component over levels and columns"), fontsize=12)
    return fig


def plot_outflow(result: Result) -> Figure:
    """The composition of what the last column discharges, against time (one curve per
    component), with the window of :meth:`Result.outflow_rsd` shaded and its RSD in the
    legend (a scheduled run: its stages marked instead).

    Raises
    ------
    MarkovmixError
        ``result`` has no outflow (its scene has no flow).
    """
    if result.outflow is None:
        raise MarkovmixError("plot_outflow: this run has no outflow; give the scene a flow")
    t = result.outflow_time
    assert t is not None
    unit = "transition" if result.transition_duration is None else f"time ({result.time_unit})"
    rsd = result.outflow_rsd()
    fig = new_figure(8.5, 4.6)
    ax = fig.subplots()
    # a schedule's stages are marked instead of the RSD window: its second half may span
    # stages of different feeds, where one RSD says little
    window = not result.stages
    for a, (name, c) in enumerate(zip(result.components, _colors(len(result.components)))):
        label = f"{name} (RSD {rsd[name]:.3g})" if window else name
        ax.plot(t, result.outflow[:, a], color=c, lw=1.4, label=label)
    k0 = result.steps // 2
    if result.steps and window:
        ax.axvspan(float(t[k0]), float(t[-1]), color="0.9", zorder=0, label="RSD window")
    mark_stages(ax, result)
    ax.set_xlabel(unit)
    ax.set_ylabel("volume fraction in the outflow")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=9)
    fig.suptitle(_title(result, "outflow composition"), fontsize=12)
    return fig


def plot_rtd(rt: ResidenceTime) -> Figure:
    """The residence time distribution ``E`` of each component against the residence time,
    its mean marked by a vertical line of the component's colour."""
    fig = new_figure(8.5, 4.6)
    ax = fig.subplots()
    dt = rt.transition_duration
    r = np.arange(rt.E.shape[0], dtype=float)
    x = r if dt is None else r * dt
    unit = "transitions" if dt is None else rt.time_unit
    for a, (name, c) in enumerate(zip(rt.components, _colors(len(rt.components)))):
        if not np.isfinite(rt.mean[name]):
            continue
        mean = rt.mean[name] * (1.0 if dt is None else dt)
        density = rt.E[:, a] / (1.0 if dt is None else dt)  # per unit of the x axis
        ax.plot(x, density, color=c, lw=1.5, label=f"{name}: mean {mean:.4g} {unit}")
        ax.axvline(mean, color=c, ls="--", lw=1.0)
    # the dynamics, not the empty tail: up to where 99.9 % of every pulse has left
    left = 1.0 - np.nancumsum(np.nan_to_num(rt.E, nan=0.0), axis=0)
    busy = np.flatnonzero((left > 1e-3).any(axis=1))
    end = min(x[-1], 1.25 * x[busy[-1] + 1]) if busy.size and busy[-1] + 1 < x.size else x[-1]
    ax.set_xlim(0.0, end if end > 0 else 1.0)
    ax.set_xlabel(f"residence time ({unit})")
    ax.set_ylabel("E" if dt is None else f"E (1/{rt.time_unit})")
    ax.grid(True, alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=9)
    fig.suptitle(f"{rt.scene_name}: residence time distribution", fontsize=12)
    return fig
