"""Figures of a run, after the paper's Figs. 2-4 (matplotlib, an optional extra).

``pip install "markovmix[plot]"`` installs matplotlib; the rest of markovmix
never imports it. The functions here build :class:`matplotlib.figure.Figure`
objects directly (no ``pyplot``, no global figure registry, no ``show``), so
they work on any backend and in scripts without a display; saving uses the
Agg renderer. In a notebook a returned figure displays as usual.

- :func:`plot_profiles`: content ``S_a^k[j]`` of each component in each cell
  against the transition number ``k`` (Fig. 2), one panel per component;
- :func:`plot_snapshots`: stacked bars per cell, cells top to bottom as in the
  vessel, at four moments (Fig. 3): the initial state, the perfectly mixed state
  (every cell holds the mean content ``mean_j S_a^0[j]`` of every component),
  the whole-mixture optimum and the last step of the run (the asymptote of a
  long run);
- :func:`plot_sigma`: ``sigma_a(k)`` of every component and the whole mixture
  ``sqrt(mean_a sigma_a^2)`` with each curve's minimum marked (Fig. 4), or any
  other measure of :meth:`Result.measure`, with a specification's windows shaded
  and the compromise marked;
- :func:`plot_depth`: the content of each component against depth at chosen
  times, one panel per component, as in the segregation literature.

The x axis is physical time when the scene gives a transition duration, the
transition number otherwise; depth is the cell centre's depth in the scene's
length unit when it gives a bed height, the cell number otherwise.

Figures are instances of a subclass of :class:`matplotlib.figure.Figure` with a
``_repr_png_``: a notebook displays a returned figure even though nothing here
touches ``pyplot`` (which is what normally registers the inline display).
"""

from __future__ import annotations

import functools
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

import numpy as np

from markovmix.errors import MarkovmixError, PlottingUnavailable
from markovmix.io.atomic import atomic_write_many
from markovmix.measures.observables import format_time, format_value
from markovmix.plot.base import (
    COMPROMISE_COLOR,
    INSTALL_HINT,  # noqa: F401 - part of this module's interface
    SPEC_SHADE,
    _colors,
    _need_states,
    _title,
    check_dpi,
    current_style,
    mark_stages,
    new_figure,
    outside_legend,
    require_matplotlib,
    styled,
    suptitle,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from markovmix.measures.quality import Quality
    from markovmix.results.chain import Result
    from markovmix.scene.spec import Scene
    from markovmix.solvers.continuous import ContinuousResult

    AnyResult = Result | ContinuousResult

F = TypeVar("F", bound=Callable[..., Any])


def with_style(func: F) -> F:
    """Make a figure function's figure inside :func:`markovmix.plot.base.styled` of its
    keyword ``style`` (:data:`markovmix.plot.base.STYLES`; the function declares it, so
    that its signature shows it, and reads nothing else of it)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with styled(kwargs.get("style", "default")):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


__all__ = [
    "FIGURES",
    "FORMATS",
    "MAX_PLOT_ENTRIES",
    "PlottingUnavailable",
    "STEADY_TOL",
    "check_plot_size",
    "figures",
    "plot_depth",
    "plot_profiles",
    "plot_sigma",
    "plot_snapshots",
    "require_matplotlib",
    "save_figures",
]

#: Names of the figures :func:`figures` makes, in order.
FIGURES = ("profiles", "snapshots", "sigma")
#: File formats :func:`save_figures` writes.
FORMATS = ("png", "svg", "pdf")
#: The last state counts as the asymptote when no fraction changed by more than
#: this in the last transition; otherwise the panel says "last step".
STEADY_TOL = 1e-6


@dataclass(frozen=True)
class Timeline:
    """The x axis of a result's rows: after ``k`` transitions of the chain, or at the
    ``k``-th output time of the continuous model.

    Attributes
    ----------
    x : array (rows,), each row's position on the axis
    label : the axis label, with its unit
    unit : the time unit, or None (transitions)
    times : whether the rows are output times (the continuous model) rather than transitions
    dt : the chain's transition duration, or None
    """

    x: np.ndarray
    label: str
    unit: str | None
    times: bool = False
    dt: float | None = None

    def when(self, k: int) -> str:
        """A row in words, with its unit: ``k = 12``, ``k = 12, 1.2 min`` or ``t = 1.2 min``."""
        if self.times:
            return f"t = {format_time(self.x[k], self.unit)}"
        if self.dt is None:
            return f"k = {k}"
        return f"k = {k}, {format_time(k * self.dt, self.unit)}"

    def x_of(self, k: int) -> float:
        return float(self.x[k])

    def index_at(self, t: float) -> int:
        """The row nearest to ``t`` (in the axis' unit).

        Raises
        ------
        MarkovmixError
            ``t`` is not a finite number inside the rows' range.
        """
        x = self.x
        half = 0.5 * (float(x[1] - x[0]) if x.size > 1 else 1.0)
        if not (math.isfinite(t) and x[0] - half <= t <= x[-1] + half):
            unit = self.unit or "transitions"
            raise MarkovmixError(
                f"time {t!r} is outside the run (0 to {x[-1]:g} {unit}); give a time inside "
                "it or run longer"
            )
        return int(np.argmin(np.abs(x - t)))


def timeline(result: AnyResult) -> Timeline:
    """The :class:`Timeline` of a chain run or a continuous run."""
    if not hasattr(result, "transition_duration"):  # the continuous model: output times
        out = np.asarray(result.time, dtype=float)
        return Timeline(out, f"time ({result.time_unit})", result.time_unit, times=True)
    t = result.time
    if t is None:
        return Timeline(np.arange(result.steps + 1, dtype=float), "transitions k", None)
    return Timeline(
        np.asarray(t, dtype=float),
        f"time ({result.time_unit})",
        result.time_unit,
        dt=result.transition_duration,
    )


def _xaxis(result: AnyResult) -> tuple[np.ndarray, str]:
    tl = timeline(result)
    return tl.x, tl.label


def _when(result: AnyResult, k: int) -> str:
    return timeline(result).when(k)


def _x_of(result: AnyResult, k: int) -> float:
    return timeline(result).x_of(k)


#: The x axis ends this much after the last optimum (or the settling) by default.
TAIL_MARGIN = 0.5
#: A curve has settled once it stays within this fraction of its range of its final value.
SETTLED_FRACTION = 0.01


def dynamics_end(q: Quality) -> int:
    """The last row worth drawing by default: a little after the last optimum of any curve
    of ``q`` and after every curve has settled, so that the axis shows the dynamics and not
    an empty tail.

    ``k_opt`` is the latest global optimum of the mixture and the components; ``k_set`` the
    first row from which every curve stays within :data:`SETTLED_FRACTION` of its range of
    its final value; the end is ``max((1 + TAIL_MARGIN) k_opt, (1 + TAIL_MARGIN) k_set)``,
    at most the last row, at least 10 rows."""
    K = q.mixture.shape[0] - 1
    opt = [q.details["mixture"]["global"], *(d["global"] for d in q.details["components"].values())]
    curves = np.column_stack([q.mixture, q.values])
    span = curves.max(axis=0) - curves.min(axis=0)
    off = np.abs(curves - curves[-1]) > SETTLED_FRACTION * np.where(span > 0, span, 1.0)
    moving = np.flatnonzero(off.any(axis=1))
    k_set = int(moving[-1]) + 1 if moving.size else 0
    end = math.ceil((1 + TAIL_MARGIN) * max(max(opt), k_set))
    return int(min(K, max(end, 10)))


#: With more cells than this the profiles show a colour bar instead of a legend of cells.
MAX_CELL_LEGEND = 12
#: Largest state history (entries (steps+1) * N * m) that ``markovmix plot`` keeps.
MAX_PLOT_ENTRIES = 50_000_000


def check_plot_size(steps: int, n_components: int, cells: int) -> None:
    """Refuse (before the run) a state history too large to keep for the figures."""
    n = (steps + 1) * n_components * cells
    if n > MAX_PLOT_ENTRIES:
        raise MarkovmixError(
            f"the figures need the state history: {steps} transitions x {n_components} "
            f"components x {cells} cells = {n} values, more than {MAX_PLOT_ENTRIES} "
            f"({8 * MAX_PLOT_ENTRIES // 10**6} MB); use fewer --steps"
        )


def _xlim(x: np.ndarray, xmax: float | None, q: Quality | None = None) -> tuple[float, float]:
    """The x range: ``(x[0], xmax)``; by default up to :func:`dynamics_end` of ``q`` (the
    whole run without ``q``). Never past the run's end: nothing is drawn there, and an
    axis to 1e308 overflows matplotlib's ticks."""
    run_end = float(x[-1]) if x[-1] > x[0] else float(x[0] + 1)
    if xmax is not None:
        if not xmax > x[0]:
            raise MarkovmixError(f"xmax is {xmax!r}; give a value above {x[0]:g}")
        return float(x[0]), min(float(xmax), run_end)
    end = float(x[-1]) if q is None else float(x[dynamics_end(q)])
    return float(x[0]), end if end > x[0] else float(x[0] + 1)


def _quality_of(result: AnyResult, quality: Quality | str | None) -> Quality:
    if quality is None:
        return result.measure()
    return result.measure(quality) if isinstance(quality, str) else quality


def _on(q: Quality) -> str:
    """``""`` for sigma (the paper's figures), else ``" on rsd"``: which measure an optimum
    is of."""
    return "" if q.measure == "sigma" else f" on {q.measure}"


#: The symbol of each measure in labels.
SYMBOLS = {"sigma": "σ", "rsd": "RSD", "intensity": "I", "lacey": "M"}


def _value(q: Quality, k: int) -> str:
    """The whole mixture's measure at row ``k``, as a label: ``σ = 0.0814``, ``M = 0.99``."""
    return f"{SYMBOLS[q.measure]} = {format_value(q.mixture[k], 3)}"


@with_style
def plot_profiles(
    result: AnyResult,
    *,
    xmax: float | None = None,
    quality: Quality | str | None = None,
    style: str = "default",
) -> Figure:
    """Content of each component in each cell against transitions (the paper's Fig. 2), or
    against time for the continuous model.

    One panel per component ``a``; in it one line per cell ``j`` (1 = top) of
    ``S_a^k[j]`` against ``k`` (or time). A dashed vertical line marks the
    whole-mixture optimum, a dotted one the component's own optimum (on the measure of
    ``quality``, as in :func:`plot_sigma`; default sigma). ``xmax``
    ends the x axis (in transitions, or in time units when the scene
    has a transition duration); default: a little after the last optimum and the
    settling (:func:`dynamics_end`). ``style``: ``"default"`` or ``"paper"``
    (:mod:`markovmix.plot.base`).

    Long because it is one figure drawn panel by panel, each call a line of matplotlib;
    splitting would only pass the axes around.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history (run with ``store_states=True``).
    PlottingUnavailable
        matplotlib is not installed.
    """
    states = _need_states(result, "plot_profiles")
    N, m = states.shape[1:]
    tl = timeline(result)
    x, xlabel = tl.x, tl.label
    ncols = min(N, 3)
    nrows = -(-N // ncols)
    legend_rows = -(
        -(min(m, MAX_CELL_LEGEND + 1) + 2) // 2
    )  # two columns below, in the paper style
    fig = new_figure(
        4.2 * ncols + 1.4,
        3.4 * nrows + 0.6,
        wide=ncols > 1,
        paper_height=2.0 * nrows + 0.6 + 0.14 * legend_rows,
    )
    axes = np.atleast_1d(
        fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    ).ravel()
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    cell_colors = [cmap(v) for v in np.linspace(0.0, 0.9, m)]
    q = _quality_of(result, quality)
    kopt = q.optimum["mixture"]
    own = list(q.optimum["components"].values())
    small = current_style() == "paper"
    for a, ax in enumerate(axes):
        if a >= N:
            ax.set_visible(False)
            continue
        for j in range(m):
            ax.plot(
                x,
                states[:, a, j],
                color=cell_colors[j],
                lw=1.0 if small else 1.4,
                label=_cell_label(result, j, m),
            )
        ax.axvline(
            tl.x_of(kopt),
            color="k",
            ls="--",
            lw=1.0,
            label=f"mixture optimum{_on(q)} ({tl.when(kopt)})" if a == 0 else None,
        )
        ax.axvline(
            tl.x_of(own[a]),
            color="0.45",
            ls=":",
            lw=1.4,
            label=f"component's own optimum{_on(q)}" if a == 0 else None,
        )
        mark_stages(ax, result, label=a == 0)
        ax.set_title(
            f"{result.components[a]} (own optimum {tl.when(own[a])})",
            fontsize=None if small else 10,
        )
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(*_xlim(x, xmax, q))
        ax.grid(True, alpha=0.3)
        if a % ncols == 0:
            ax.set_ylabel("volume fraction" if small else "volume fraction in the cell")
        if a >= N - ncols:
            ax.set_xlabel(xlabel)
            ax.tick_params(labelbottom=True)
    _cell_legend(fig, axes[:N], cell_colors)
    suptitle(fig, _title(result, "content of each component per cell"))
    return fig


def _cell_label(result: AnyResult, j: int, m: int) -> str:
    where = " (top)" if j == 0 else " (bottom)" if j == m - 1 else ""
    if result.depth is not None:
        where += f", depth {result.depth[j]:.3g} {result.length_unit}"
    return f"cell {j + 1}{where}"


def _cell_legend(fig: Figure, axes: Any, cell_colors: list[Any]) -> None:
    """The legend of per-cell lines, outside the axes: one entry per cell, or for more than
    :data:`MAX_CELL_LEGEND` cells a colour bar of the cells and a legend of the rest."""
    m = len(cell_colors)
    handles, labels = axes[0].get_legend_handles_labels()
    if m <= MAX_CELL_LEGEND:
        outside_legend(fig, handles, labels)
        return
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap

    norm = BoundaryNorm(np.arange(0.5, m + 1.5), m)
    cbar = fig.colorbar(
        ScalarMappable(norm=norm, cmap=ListedColormap(cell_colors)),
        ax=list(axes),
        location="right",
        shrink=0.8,
        pad=0.02,
    )
    cbar.set_ticks(np.unique(np.linspace(1, m, 6).round().astype(int)).tolist())
    cbar.set_label("cell (1 = top)")
    cbar.ax.invert_yaxis()
    fig.legend(
        handles[m:],
        labels[m:],
        loc="outside lower center",
        fontsize=None if current_style() == "paper" else 9,
        ncols=2,
    )


def _asymptote_label(result: AnyResult, states: np.ndarray, q: Quality) -> str:
    tl = timeline(result)
    K = states.shape[0] - 1
    value = _value(q, K)
    if K == 0:
        return f"last step ({tl.when(K)}), {value}"
    change = float(np.max(np.abs(states[-1] - states[-2])))
    per = "output time" if tl.times else "transition"
    if change <= STEADY_TOL:
        return f"asymptote ({tl.when(K)}), {value}"
    return (
        f"last step ({tl.when(K)}), {value}\n"
        f"not yet steady: fractions change {change:.1e} per {per}"
    )


@with_style
def plot_snapshots(
    result: AnyResult,
    *,
    at: int | None = None,
    quality: Quality | str | None = None,
    style: str = "default",
) -> Figure:
    """The state at four moments as stacked bars per cell (the paper's Fig. 3).

    Panels: initial state ``S^0``; perfectly mixed state (each cell holds the
    mean content ``mean_j S_a^0[j]`` of every component); the state
    after ``at`` transitions (default: the whole-mixture optimum, on the measure of
    ``quality``, default sigma); the last step
    of the run, labelled "asymptote" when no fraction changed by more than
    :data:`STEADY_TOL` in the last transition. Each panel gives the whole mixture's value
    of the chosen measure (``σ = ...``, ``M = ...``). Cells are drawn top to bottom as
    in the vessel (cell 1 at the top); each bar is split into the components'
    volume fractions, which sum to 1. ``at`` is a row: a transition, or the index of an
    output time of the continuous model.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history, or ``at`` is outside ``0..steps``.
    """
    states = _need_states(result, "plot_snapshots")
    N, m = states.shape[1:]
    K = states.shape[0] - 1
    tl = timeline(result)
    q = _quality_of(result, quality)
    kopt = q.optimum["mixture"] if at is None else int(at)
    if not 0 <= kopt <= K:
        raise MarkovmixError(f"plot_snapshots: at is {at!r}; give a step in 0..{K}")
    mixed = np.repeat(states[0].mean(axis=1, keepdims=True), m, axis=1)
    perfect = 1 if q.higher_is_better else 0
    what = f"whole-mixture optimum{_on(q)}" if at is None else "after"
    panels = [
        (f"initial ({tl.when(0)}), {_value(q, 0)}", states[0]),
        (f"perfectly mixed, {SYMBOLS[q.measure]} = {perfect}", mixed),
        (f"{what} ({tl.when(kopt)}), {_value(q, kopt)}", states[kopt]),
        (_asymptote_label(result, states, q), states[-1]),
    ]
    small = current_style() == "paper"
    fig = new_figure(10.5, min(2.2 + 1.1 * m, 12.0), wide=True)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    colors = _colors(N)
    cells = np.arange(1, m + 1)
    for ax, (title, S) in zip(axes, panels):
        left = np.zeros(m)
        for a in range(N):
            ax.barh(
                cells,
                S[a],
                left=left,
                height=0.9 if m <= 20 else 1.0,
                color=colors[a],
                edgecolor="white",
                linewidth=0.6 if m <= 20 else 0.0,
                label=result.components[a],
            )
            left = left + S[a]
        ax.set_title(title, fontsize=None if small else 10)
        ax.set_xlim(0, 1)
        ax.set_ylim(m + 0.5, 0.5)  # cell 1 at the top, as in the vessel
        every = max(1, -(-m // 12))
        ax.set_yticks(cells[::every] if every > 1 else cells)
        ax.set_yticks(cells, minor=True)
    for ax in axes[::2]:
        ax.set_ylabel("cell (1 = top)")
    if result.depth is not None:  # the bed's own depth scale beside the cell numbers
        dx = 2 * float(result.depth[0])
        for ax in axes[1::2]:
            sec = ax.secondary_yaxis(
                "right", functions=(lambda c: (c - 0.5) * dx, lambda z: z / dx + 0.5)
            )
            sec.set_ylabel(f"depth ({result.length_unit})")
    for ax in axes[2:]:
        ax.set_xlabel("volume fraction in the cell")
    handles, labels = axes[0].get_legend_handles_labels()
    outside_legend(fig, handles, labels, title="component")
    suptitle(fig, _title(result, "state of the mixture at different moments"))
    return fig


#: Axis labels of the measures of mixing quality.
MEASURE_LABELS = {
    "sigma": "σ, standard deviation from the ideal mixture",
    "rsd": "RSD = σ / mean fraction",
    "intensity": "Danckwerts' intensity of segregation σ² / (p (1 − p))",
    "lacey": "Lacey's index M (1 = random mixture)",
}
#: The same, short enough for a journal's column (the paper style).
SHORT_MEASURE_LABELS = {
    "sigma": "σ",
    "rsd": "RSD",
    "intensity": "intensity of segregation I",
    "lacey": "Lacey's index M",
}


@with_style
def plot_sigma(
    result: AnyResult,
    *,
    xmax: float | None = None,
    quality: Quality | str | None = None,
    style: str = "default",
) -> Figure:
    """Non-homogeneity against transitions (the paper's Fig. 4), optima marked.

    One curve per component and the whole mixture in black of the measure of
    ``quality`` (a :class:`~markovmix.measures.quality.Quality` from :meth:`Result.measure`, or a
    measure's name; default: ``sigma_a(k)``, the population standard deviation over
    cells, and ``sqrt(mean_a sigma_a^2)``); a marker and a label at each curve's optimum.
    With a specification, the windows in which every specified component meets it are
    shaded, each threshold is a dashed line in its component's colour with its own legend
    entry and the compromise is marked in a colour of its own
    (:data:`markovmix.plot.base.COMPROMISE_COLOR`); with weights, the weighted compromise
    is marked. The legend is outside the axes. ``xmax`` as in :func:`plot_profiles`.

    Long because it is one figure drawn top to bottom (curves, optima, thresholds, windows,
    compromise), each call a line of matplotlib; splitting would only pass the axes around.
    """
    q = _quality_of(result, quality)
    tl = timeline(result)
    x, xlabel = tl.x, tl.label
    N = len(result.components)
    small = current_style() == "paper"
    entries = N + 1 + (len(q.spec) + 1 if q.spec is not None else 0) + (q.compromise is not None)
    fig = new_figure(8.5, 5.0, paper_height=2.4 + 0.14 * entries + 0.3)
    ax = fig.subplots()
    colors = _colors(N)
    own = q.optimum["components"]
    name = q.measure
    best = "max" if q.higher_is_better else "min"
    for a, comp in enumerate(result.components):
        k = own[comp]
        ax.plot(
            x,
            q.values[:, a],
            color=colors[a],
            lw=1.2 if small else 1.6,
            label=f"{comp}: {best} {q.values[k, a]:.3g} at {tl.when(k)}",
        )
        ax.plot(
            [tl.x_of(k)], [q.values[k, a]], "o", color=colors[a], ms=4 if small else 7, mec="k",
            mew=0.6,
        )  # fmt: skip
    k = q.optimum["mixture"]
    ax.plot(
        x,
        q.mixture,
        color="k",
        lw=1.8 if small else 2.4,
        label=f"whole mixture: {best} {q.mixture[k]:.3g} at {tl.when(k)}",
    )
    ax.plot(
        [tl.x_of(k)],
        [q.mixture[k]],
        "*",
        color="gold",
        ms=9 if small else 16,
        mec="k",
        mew=0.6,
        zorder=5,
    )
    ax.axvline(tl.x_of(k), color="k", ls="--", lw=0.8, alpha=0.6)
    if q.spec is not None:
        for i, (k0, k1) in enumerate(q.spec_windows or []):
            ax.axvspan(
                tl.x_of(k0),
                tl.x_of(k1),
                color=SPEC_SHADE,
                alpha=0.2,
                lw=0,
                label="every component meets the spec" if i == 0 else None,
            )
        op = "≥" if q.higher_is_better else "≤"
        for comp, thr in q.spec.items():
            ax.axhline(
                thr,
                color=colors[result.components.index(comp)],
                ls="--",
                lw=1.0,
                label=f"spec: {comp} {op} {thr:g}",
            )
    if q.compromise is not None:
        kc = q.compromise
        what = "compromise" if q.spec is not None else "weighted compromise"
        ax.axvline(
            tl.x_of(kc),
            color=COMPROMISE_COLOR,
            ls="-.",
            lw=1.4,
            label=f"{what}, {tl.when(kc)}",
        )
    mark_stages(ax, result)
    ax.set_xlabel(xlabel)
    ax.set_ylabel((SHORT_MEASURE_LABELS if small else MEASURE_LABELS)[name])
    ax.set_xlim(*_xlim(x, xmax, q))
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    _axes_legend(fig, ax)
    sym = "non-homogeneity σ" if name == "sigma" else f"mixing quality ({name})"
    if not small:
        ax.set_title(_title(result, f"{sym} against " + xlabel.split(" (")[0]), fontsize=12)
    return fig


def _axes_legend(fig: Figure, ax: Any) -> Any:
    """The legend of one axes, outside it: the axes' own on its right, or the figure's
    below everything in the paper style (a column is too narrow for one beside it); the
    layout makes room for it either way."""
    if current_style() == "paper":
        return fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=1)
    return ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


@with_style
def plot_depth(result: AnyResult, times: list[float], *, style: str = "default") -> Figure:
    """The content of each component against depth at the given times, one panel per component.

    ``times`` are in the scene's time unit when it gives a transition duration, in
    transitions otherwise; each is drawn at the nearest transition
    (:meth:`Result.step_at`), or the nearest output time of the continuous model. Depth runs
    downwards (the top of the bed at the top); each point is a cell's content at its
    centre's depth (``Result.depth``, in the scene's length unit), or at its number when
    the scene gives no bed height.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history, ``times`` is empty, or a time is outside the run.
    """
    states = _need_states(result, "plot_depth")
    if not len(times):
        raise MarkovmixError("plot_depth: times is empty; give at least one time, e.g. [1, 2, 5]")
    tl = timeline(result)
    if tl.times:
        ks = [tl.index_at(float(t)) for t in times]
    else:
        ks = [result.step_at(float(t)) for t in times]  # type: ignore[union-attr]
    N, m = states.shape[1:]
    if result.depth is None:
        z, zlabel = np.arange(1, m + 1, dtype=float), "cell (1 = top)"
    else:
        z, zlabel = np.asarray(result.depth, dtype=float), f"depth ({result.length_unit})"
    ncols = min(N, 3)
    nrows = -(-N // ncols)
    fig = new_figure(3.6 * ncols + 1.6, 3.8 * nrows + 0.6, wide=ncols > 1)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharey=True, squeeze=False)).ravel()
    from matplotlib import colormaps

    cmap = colormaps["plasma"]
    shades = [cmap(v) for v in np.linspace(0.0, 0.85, len(ks))]
    for a, ax in enumerate(axes):
        if a >= N:
            ax.set_visible(False)
            continue
        ax.axvline(
            float(states[0, a].mean()),
            color="0.6",
            ls=":",
            lw=1.2,
            label="perfectly mixed" if a == 0 else None,
        )
        for k, t, c in zip(ks, times, shades):
            if tl.times:
                label = f"t = {format_time(tl.x[k], tl.unit)}"
            elif tl.dt is not None:
                label = f"t = {t:g} {tl.unit} (k = {k})"
            else:
                label = f"k = {k}"
            ax.plot(states[k, a], z, "o-", color=c, lw=1.4, ms=4, label=label if a == 0 else None)
        ax.set_title(result.components[a], fontsize=None if current_style() == "paper" else 10)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("volume fraction")
        ax.grid(True, alpha=0.3)
        if a % ncols == 0:
            ax.set_ylabel(zlabel)
    # the whole bed, depth growing downwards: 0 to H = last centre + half a cell
    half = 0.5 if result.depth is None else float(z[0])
    axes[0].set_ylim(float(z[-1]) + half, float(z[0]) - half)
    handles, labels = axes[0].get_legend_handles_labels()
    outside_legend(fig, handles, labels)
    suptitle(fig, _title(result, "content of each component against depth"))
    return fig


def figures(
    source: AnyResult | Scene,
    *,
    steps: int | None = None,
    xmax: float | None = None,
    quality: Quality | str | None = None,
    times: list[float] | None = None,
    style: str = "default",
    **simulate_kw: Any,
) -> dict[str, Figure]:
    """All three figures, by name (:data:`FIGURES`), and ``"depth"`` with ``times``; for a
    grid ``"maps"`` (at ``times``, :func:`markovmix.plot.grid.plot_maps`) and ``"sigma"``,
    and with flow also ``"outflow"`` (:func:`markovmix.plot.grid.plot_outflow`).

    ``source`` is a :class:`~markovmix.results.chain.Result` with a state history, a
    :class:`~markovmix.solvers.continuous.ContinuousResult` (the profiles of the continuum,
    its snapshots and its measure with optima) or a :class:`~markovmix.scene.spec.Scene`,
    which is run here with ``store_states=True`` for ``steps`` transitions (default: the
    scene's) and ``simulate_kw``. ``xmax`` ends the x axis of the profiles and sigma figures
    (default: a little after the last optimum and the settling, :func:`dynamics_end`); the
    snapshots still show the last step of the run. ``quality`` is the measure (and spec) of
    every figure; ``times`` adds :func:`plot_depth`. ``style``: ``"default"`` or
    ``"paper"`` (:mod:`markovmix.plot.base`).
    """
    require_matplotlib()
    from markovmix.results.chain import Result
    from markovmix.solvers.chain import simulate
    from markovmix.solvers.continuous import ContinuousResult

    if isinstance(source, (Result, ContinuousResult)):
        result = source
    else:
        result = simulate(source, steps=steps, store_states=True, **simulate_kw)
    q = _quality_of(result, quality)
    if isinstance(result, Result) and result.columns > 1:  # a grid: maps of levels by columns
        from markovmix.plot.grid import plot_maps

        with styled(style):
            maps = plot_maps(result, times)
        figs = {"maps": maps, "sigma": plot_sigma(result, xmax=xmax, quality=q, style=style)}
    else:
        figs = {
            "profiles": plot_profiles(result, xmax=xmax, quality=q, style=style),
            "snapshots": plot_snapshots(result, quality=q, style=style),
            "sigma": plot_sigma(result, xmax=xmax, quality=q, style=style),
        }
        if times is not None:
            figs["depth"] = plot_depth(result, times, style=style)
    if isinstance(result, Result) and result.outflow is not None:
        from markovmix.plot.grid import plot_outflow

        with styled(style):
            figs["outflow"] = plot_outflow(result)
    return figs


def _bytes_writer(data: bytes) -> Callable[[IO[Any]], object]:
    """A writer for :func:`~markovmix.io.atomic.atomic_write_many` of ``data``."""
    return lambda f: f.write(data)


def save_figures(
    figs: dict[str, Figure], output_dir: str | Path, fmt: str = "png", *, dpi: float = 100
) -> list[Path]:
    """Write ``figs`` as ``output_dir/<name>.<fmt>``, all or nothing.

    ``png`` is a raster at ``dpi`` dots per inch; ``pdf`` and ``svg`` are vector (their
    text stays text in the paper style). Every figure is rendered in memory first; only
    then is ``output_dir`` created (with its parents) if missing and are the files written
    atomically (temporary file + rename), replacing existing files of the same names. The
    files carry no time stamp, so the same figure gives the same bytes.
    """
    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise MarkovmixError(f"format {fmt!r} is not supported; use one of {', '.join(FORMATS)}")
    dpi = check_dpi(dpi)
    out = Path(output_dir)
    if out.exists() and not out.is_dir():
        raise MarkovmixError(f"--output-dir {out}: exists and is not a directory")
    meta = {"png": {"Software": None}, "svg": {"Date": None}, "pdf": {"CreationDate": None}}[fmt]
    rendered: list[tuple[Path, bytes]] = []
    for name, fig in figs.items():
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=dpi, metadata=meta)
        rendered.append((out / f"{name}.{fmt}", buf.getvalue()))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_many([(p, _bytes_writer(b), True) for p, b in rendered])
    return [p for p, _ in rendered]
