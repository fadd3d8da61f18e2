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

import io
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError, PlottingUnavailable
from markovmix.io.atomic import atomic_write_many
from markovmix.plot.base import (
    INSTALL_HINT,  # noqa: F401 - part of this module's interface
    _colors,
    _need_states,
    _title,
    new_figure,
    require_matplotlib,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from markovmix.measures.quality import Quality
    from markovmix.results.chain import Result
    from markovmix.scene.spec import Scene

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


def _xaxis(result: Result) -> tuple[np.ndarray, str]:
    t = result.time
    if t is None:
        return np.arange(result.steps + 1, dtype=float), "transitions k"
    return np.asarray(t, dtype=float), f"time ({result.time_unit})"


def _when(result: Result, k: int) -> str:
    if result.transition_duration is None:
        return f"k = {k}"
    return f"k = {k}, {k * result.transition_duration:g} {result.time_unit}"


def _x_of(result: Result, k: int) -> float:
    return float(k if result.transition_duration is None else k * result.transition_duration)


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


def _xlim(x: np.ndarray, xmax: float | None) -> tuple[float, float]:
    """The x range of a figure: from the start to ``xmax``, but never past the run's
    end (nothing is drawn there, and an axis to 1e308 overflows matplotlib's ticks)."""
    end = float(x[-1] if x[-1] > x[0] else x[0] + 1)
    if xmax is not None:
        if not xmax > x[0]:
            raise MarkovmixError(f"xmax is {xmax!r}; give a value above {x[0]:g}")
        return float(x[0]), min(float(xmax), end)
    return float(x[0]), end


def _quality_of(result: Result, quality: Quality | str | None) -> Quality:
    if quality is None:
        return result.measure()
    return result.measure(quality) if isinstance(quality, str) else quality


def _on(q: Quality) -> str:
    """``""`` for sigma (the paper's figures), else ``" on rsd"``: which measure an optimum
    is of."""
    return "" if q.measure == "sigma" else f" on {q.measure}"


def plot_profiles(
    result: Result, *, xmax: float | None = None, quality: Quality | str | None = None
) -> Figure:
    """Content of each component in each cell against transitions (the paper's Fig. 2).

    One panel per component ``a``; in it one line per cell ``j`` (1 = top) of
    ``S_a^k[j]`` against ``k`` (or time). A dashed vertical line marks the
    whole-mixture optimum, a dotted one the component's own optimum (on the measure of
    ``quality``, as in :func:`plot_sigma`; default sigma). ``xmax``
    ends the x axis earlier (in transitions, or in time units when the scene
    has a transition duration); default: the whole run.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history (run with ``store_states=True``).
    PlottingUnavailable
        matplotlib is not installed.
    """
    states = _need_states(result, "plot_profiles")
    N, m = states.shape[1:]
    x, xlabel = _xaxis(result)
    ncols = min(N, 3)
    nrows = -(-N // ncols)
    fig = new_figure(4.2 * ncols + 1.4, 3.4 * nrows + 0.6)
    axes = np.atleast_1d(
        fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    ).ravel()
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    cell_colors = [cmap(v) for v in np.linspace(0.0, 0.9, m)]
    q = _quality_of(result, quality)
    kopt = q.optimum["mixture"]
    own = list(q.optimum["components"].values())
    for a, ax in enumerate(axes):
        if a >= N:
            ax.set_visible(False)
            continue
        for j in range(m):
            ax.plot(
                x,
                states[:, a, j],
                color=cell_colors[j],
                lw=1.4,
                label=_cell_label(result, j, m),
            )
        ax.axvline(
            _x_of(result, kopt),
            color="k",
            ls="--",
            lw=1.0,
            label=f"mixture optimum{_on(q)} ({_when(result, kopt)})" if a == 0 else None,
        )
        ax.axvline(
            _x_of(result, own[a]),
            color="0.45",
            ls=":",
            lw=1.4,
            label=f"component's own optimum{_on(q)}" if a == 0 else None,
        )
        ax.set_title(f"{result.components[a]} (own optimum {_when(result, own[a])})", fontsize=10)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(*_xlim(x, xmax))
        ax.grid(True, alpha=0.3)
        if a % ncols == 0:
            ax.set_ylabel("volume fraction in the cell")
        if a >= N - ncols:
            ax.set_xlabel(xlabel)
            ax.tick_params(labelbottom=True)
    _cell_legend(fig, axes[:N], cell_colors)
    fig.suptitle(_title(result, "content of each component per cell"), fontsize=12)
    return fig


def _cell_label(result: Result, j: int, m: int) -> str:
    where = " (top)" if j == 0 else " (bottom)" if j == m - 1 else ""
    if result.depth is not None:
        where += f", depth {result.depth[j]:.3g} {result.length_unit}"
    return f"cell {j + 1}{where}"


def _cell_legend(fig: Figure, axes: Any, cell_colors: list[Any]) -> None:
    """The legend of per-cell lines: one entry per cell, or for more than
    :data:`MAX_CELL_LEGEND` cells a colour bar of the cells and a legend of the rest."""
    m = len(cell_colors)
    handles, labels = axes[0].get_legend_handles_labels()
    if m <= MAX_CELL_LEGEND:
        fig.legend(handles, labels, loc="outside right upper", fontsize=9)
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
    fig.legend(handles[m:], labels[m:], loc="outside lower center", fontsize=9, ncols=2)


def _asymptote_label(result: Result, states: np.ndarray) -> str:
    K = result.steps
    sig = f"σ = {result.sigma_mixture[-1]:.3g}"
    if K == 0:
        return f"last step ({_when(result, K)}), {sig}"
    change = float(np.max(np.abs(states[-1] - states[-2])))
    if change <= STEADY_TOL:
        return f"asymptote ({_when(result, K)}), {sig}"
    return (
        f"last step ({_when(result, K)}), {sig}\n"
        f"not yet steady: fractions change {change:.1e} per transition"
    )


def plot_snapshots(
    result: Result, *, at: int | None = None, quality: Quality | str | None = None
) -> Figure:
    """The state at four moments as stacked bars per cell (the paper's Fig. 3).

    Panels: initial state ``S^0``; perfectly mixed state (each cell holds the
    mean content ``mean_j S_a^0[j]`` of every component, sigma = 0); the state
    after ``at`` transitions (default: the whole-mixture optimum, on the measure of
    ``quality``, default sigma); the last step
    of the run, labelled "asymptote" when no fraction changed by more than
    :data:`STEADY_TOL` in the last transition. Cells are drawn top to bottom as
    in the vessel (cell 1 at the top); each bar is split into the components'
    volume fractions, which sum to 1.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history, or ``at`` is outside ``0..steps``.
    """
    states = _need_states(result, "plot_snapshots")
    N, m = states.shape[1:]
    q = _quality_of(result, quality)
    kopt = q.optimum["mixture"] if at is None else int(at)
    if not 0 <= kopt <= result.steps:
        raise MarkovmixError(f"plot_snapshots: at is {at!r}; give a step in 0..{result.steps}")
    mixed = np.repeat(states[0].mean(axis=1, keepdims=True), m, axis=1)
    sig = result.sigma_mixture
    what = f"whole-mixture optimum{_on(q)}" if at is None else "after"
    panels = [
        (f"initial ({_when(result, 0)}), σ = {sig[0]:.3g}", states[0]),
        ("perfectly mixed, σ = 0", mixed),
        (f"{what} ({_when(result, kopt)}), σ = {sig[kopt]:.3g}", states[kopt]),
        (_asymptote_label(result, states), states[-1]),
    ]
    fig = new_figure(10.5, min(2.2 + 1.1 * m, 12.0))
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
        ax.set_title(title, fontsize=10)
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
    fig.legend(handles, labels, loc="outside right upper", title="component", fontsize=9)
    fig.suptitle(_title(result, "state of the mixture at different moments"), fontsize=12)
    return fig


#: Axis labels of the measures of mixing quality.
MEASURE_LABELS = {
    "sigma": "σ, standard deviation from the ideal mixture",
    "rsd": "RSD = σ / mean fraction",
    "intensity": "Danckwerts' intensity of segregation σ² / (p (1 − p))",
    "lacey": "Lacey's index M (1 = random mixture)",
}


def plot_sigma(
    result: Result, *, xmax: float | None = None, quality: Quality | str | None = None
) -> Figure:
    """Non-homogeneity against transitions (the paper's Fig. 4), optima marked.

    One curve per component and the whole mixture in black of the measure of
    ``quality`` (a :class:`~markovmix.measures.quality.Quality` from :meth:`Result.measure`, or a
    measure's name; default: ``sigma_a(k)``, the population standard deviation over
    cells, and ``sqrt(mean_a sigma_a^2)``); a marker and a label at each curve's optimum.
    With a specification, the windows in which every specified component meets it are
    shaded, each threshold is a dashed line in its component's colour and the compromise
    is marked; with weights, the weighted compromise is marked. ``xmax`` as in
    :func:`plot_profiles`.

    Long because it is one figure drawn top to bottom (curves, optima, thresholds, windows,
    compromise), each call a line of matplotlib; splitting would only pass the axes around.
    """
    q = _quality_of(result, quality)
    x, xlabel = _xaxis(result)
    N = len(result.components)
    fig = new_figure(8.5, 5.0)
    ax = fig.subplots()
    colors = _colors(N)
    own = q.optimum["components"]
    name = q.measure
    sym = "σ" if name == "sigma" else name
    for a, comp in enumerate(result.components):
        k = own[comp]
        ax.plot(
            x,
            q.values[:, a],
            color=colors[a],
            lw=1.6,
            label=f"{comp}: {'max' if q.higher_is_better else 'min'} {q.values[k, a]:.3g} "
            f"at {_when(result, k)}",
        )
        ax.plot([_x_of(result, k)], [q.values[k, a]], "o", color=colors[a], ms=7, mec="k", mew=0.8)
    k = q.optimum["mixture"]
    ax.plot(
        x,
        q.mixture,
        color="k",
        lw=2.4,
        label=f"whole mixture: {'max' if q.higher_is_better else 'min'} {q.mixture[k]:.3g} "
        f"at {_when(result, k)}",
    )
    ax.plot(
        [_x_of(result, k)], [q.mixture[k]], "*", color="gold", ms=16, mec="k", mew=0.8, zorder=5
    )
    ax.axvline(_x_of(result, k), color="k", ls="--", lw=0.8, alpha=0.6)
    ax.annotate(
        f"whole-mixture optimum, {_when(result, k)}",
        xy=(_x_of(result, k), 1.0),
        xycoords=("data", "axes fraction"),
        xytext=(4, -14),
        textcoords="offset points",
        fontsize=9,
        annotation_clip=True,
    )
    if q.spec is not None:
        for i, (k0, k1) in enumerate(q.spec_windows or []):
            ax.axvspan(
                _x_of(result, k0),
                _x_of(result, k1),
                color="tab:green",
                alpha=0.15,
                label="every component meets the spec" if i == 0 else None,
            )
        for comp, thr in q.spec.items():
            ax.axhline(thr, color=colors[result.components.index(comp)], ls="--", lw=1.0)
    if q.compromise is not None:
        kc = q.compromise
        what = "compromise" if q.spec is not None else "weighted compromise"
        ax.axvline(
            _x_of(result, kc),
            color="tab:green",
            ls="-.",
            lw=1.4,
            label=f"{what}, {_when(result, kc)}",
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel(MEASURE_LABELS[name])
    ax.set_xlim(*_xlim(x, xmax))
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9, loc="lower right" if q.higher_is_better else "upper right")
    what = "non-homogeneity σ" if name == "sigma" else f"mixing quality ({sym})"
    ax.set_title(_title(result, f"{what} against " + xlabel.split(" (")[0]), fontsize=12)
    return fig


def plot_depth(result: Result, times: list[float]) -> Figure:
    """The content of each component against depth at the given times, one panel per component.

    ``times`` are in the scene's time unit when it gives a transition duration, in
    transitions otherwise; each is drawn at the nearest transition
    (:meth:`Result.step_at`). Depth runs downwards (the top of the bed at the top); each
    point is a cell's content at its centre's depth (``Result.depth``, in the scene's
    length unit), or at its number when the scene gives no bed height.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history, ``times`` is empty, or a time is outside the run.
    """
    states = _need_states(result, "plot_depth")
    if not len(times):
        raise MarkovmixError("plot_depth: times is empty; give at least one time, e.g. [1, 2, 5]")
    ks = [result.step_at(float(t)) for t in times]
    N, m = states.shape[1:]
    if result.depth is None:
        z, zlabel = np.arange(1, m + 1, dtype=float), "cell (1 = top)"
    else:
        z, zlabel = np.asarray(result.depth, dtype=float), f"depth ({result.length_unit})"
    ncols = min(N, 3)
    nrows = -(-N // ncols)
    fig = new_figure(3.6 * ncols + 1.6, 3.8 * nrows + 0.6)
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
            label = (
                f"t = {t:g} {result.time_unit} (k = {k})"
                if result.transition_duration is not None
                else f"k = {k}"
            )
            ax.plot(states[k, a], z, "o-", color=c, lw=1.4, ms=4, label=label if a == 0 else None)
        ax.set_title(result.components[a], fontsize=10)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("volume fraction")
        ax.grid(True, alpha=0.3)
        if a % ncols == 0:
            ax.set_ylabel(zlabel)
    # the whole bed, depth growing downwards: 0 to H = last centre + half a cell
    half = 0.5 if result.depth is None else float(z[0])
    axes[0].set_ylim(float(z[-1]) + half, float(z[0]) - half)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=9)
    fig.suptitle(_title(result, "content of each component against depth"), fontsize=12)
    return fig


def figures(
    source: Result | Scene,
    *,
    steps: int | None = None,
    xmax: float | None = None,
    quality: Quality | str | None = None,
    times: list[float] | None = None,
    **simulate_kw: Any,
) -> dict[str, Figure]:
    """All three figures, by name (:data:`FIGURES`), and ``"depth"`` with ``times``; for a
    grid ``"maps"`` (at ``times``, :func:`markovmix.plot.grid.plot_maps`) and ``"sigma"``,
    and with flow also ``"outflow"`` (:func:`markovmix.plot.grid.plot_outflow`).

    ``source`` is a :class:`~markovmix.results.chain.Result` with a state history or a
    :class:`~markovmix.scene.spec.Scene`, which is run here with ``store_states=True``
    for ``steps`` transitions (default: the scene's) and ``simulate_kw``.
    ``xmax`` ends the x axis of the profiles and sigma figures earlier; the
    snapshots still show the last step of the run. ``quality`` is the measure (and
    spec) of the sigma figure (:func:`plot_sigma`); ``times`` adds :func:`plot_depth`.
    """
    require_matplotlib()
    from markovmix.results.chain import Result
    from markovmix.solvers.chain import simulate

    if isinstance(source, Result):
        result = source
    else:
        result = simulate(source, steps=steps, store_states=True, **simulate_kw)
    q = _quality_of(result, quality)
    if result.columns > 1:  # a grid: maps of levels by columns instead of cell profiles
        from markovmix.plot.grid import plot_maps

        figs = {"maps": plot_maps(result, times), "sigma": plot_sigma(result, xmax=xmax, quality=q)}
    else:
        figs = {
            "profiles": plot_profiles(result, xmax=xmax, quality=q),
            "snapshots": plot_snapshots(result, quality=q),
            "sigma": plot_sigma(result, xmax=xmax, quality=q),
        }
        if times is not None:
            figs["depth"] = plot_depth(result, times)
    if result.outflow is not None:
        from markovmix.plot.grid import plot_outflow

        figs["outflow"] = plot_outflow(result)
    return figs


def _bytes_writer(data: bytes) -> Callable[[IO[Any]], object]:
    """A writer for :func:`~markovmix.io.atomic.atomic_write_many` of ``data``."""
    return lambda f: f.write(data)


def save_figures(
    figs: dict[str, Figure], output_dir: str | Path, fmt: str = "png", *, dpi: float = 100
) -> list[Path]:
    """Write ``figs`` as ``output_dir/<name>.<fmt>``, all or nothing.

    Every figure is rendered in memory first; only then is ``output_dir``
    created (with its parents) if missing and are the files written atomically
    (temporary file + rename), replacing existing files of the same names. PNG
    files carry no time stamp, so the same figure gives the same bytes.
    """
    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise MarkovmixError(f"format {fmt!r} is not supported; use one of {', '.join(FORMATS)}")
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
