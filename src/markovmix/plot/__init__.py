"""Figures, after the paper's Figs. 2-4, of runs, fits and designs (the ``plot`` extra).

matplotlib loads on the first figure drawn, not on import, so that this namespace is cheap
to import; without matplotlib a figure raises :class:`PlottingUnavailable` with the install
hint. Every figure is a ``matplotlib.figure.Figure`` of its own (pyplot's global state is
never touched), so a notebook's backend and open figures are left alone.
"""

from markovmix.plot.design import design_figure
from markovmix.plot.fit import plot_fit, save_fit_plot
from markovmix.plot.grid import plot_maps, plot_outflow, plot_rtd
from markovmix.plot.run import (
    PlottingUnavailable,
    figures,
    plot_depth,
    plot_profiles,
    plot_sigma,
    plot_snapshots,
    require_matplotlib,
    save_figures,
)

__all__ = [
    "PlottingUnavailable",
    "design_figure",
    "figures",
    "plot_depth",
    "plot_fit",
    "plot_maps",
    "plot_outflow",
    "plot_profiles",
    "plot_rtd",
    "plot_sigma",
    "plot_snapshots",
    "require_matplotlib",
    "save_figures",
    "save_fit_plot",
]
