"""What every figure shares: matplotlib imported on first use, figures made without
pyplot that display themselves in a notebook, colours, titles, and the styles.

Styles (:data:`STYLES`): ``"default"`` draws for the screen; ``"paper"`` for a journal: a
single column of about 3.5 in (two columns, 7 in, for figures of several panels), fonts of
7-8 pt, thin lines, fonts embedded as text in PDF and SVG (TrueType, editable), no
figure title (a caption says it). Every figure function takes ``style=``; a figure is made
inside :func:`styled`, so its fonts and sizes come from the style whatever the caller's
matplotlib settings are. Legends go outside the axes (beside them, or below them in the
paper style), so they never cover data or labels.
"""

from __future__ import annotations

import contextlib
import contextvars
import io
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError, PlottingUnavailable
from markovmix.results.chain import stage_changes

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


INSTALL_HINT = 'pip install "markovmix[plot]"'


def require_matplotlib() -> Any:
    """Import matplotlib or raise :class:`PlottingUnavailable` with the install command."""
    try:
        import matplotlib
        from matplotlib.figure import Figure  # noqa: F401
    except ImportError:
        raise PlottingUnavailable(
            f"plotting needs matplotlib, which is not installed; {INSTALL_HINT}"
        ) from None
    return matplotlib


_FIGURE_CLASS: Any = None


def _figure_class() -> Any:
    """A Figure that renders itself for a notebook (``_repr_png_``). IPython registers its
    own display of figures only once ``pyplot`` or ``%matplotlib`` set up the inline
    backend; a figure built without them would otherwise show as ``<Figure size ...>``."""
    global _FIGURE_CLASS
    if _FIGURE_CLASS is None:
        from matplotlib.figure import Figure

        class MarkovmixFigure(Figure):
            #: The style the figure was made in (:func:`styled`): its file is written
            #: with that style's settings too (PDF and SVG fonts as text, say).
            markovmix_style = "default"

            def savefig(self, *args: Any, **kwargs: Any) -> None:
                import matplotlib

                with matplotlib.rc_context(_RC[self.markovmix_style]):
                    engine = self.get_layout_engine()
                    if engine is None:
                        super().savefig(*args, **kwargs)
                        return
                    dpi = kwargs.get("dpi") or matplotlib.rcParams["savefig.dpi"]
                    shown = self.dpi
                    self.dpi = shown if dpi == "figure" else dpi
                    try:  # laid out at the dpi of the file, where text has its size
                        self._settle_layout()
                    finally:
                        self.dpi = shown
                    # settled, the layout would not move: saved without its engine, the
                    # figure skips the draw in which matplotlib lays it out once more
                    with matplotlib.rc_context(
                        {"figure.autolayout": False, "figure.constrained_layout.use": False}
                    ):
                        self.set_layout_engine(None)
                    try:
                        super().savefig(*args, **kwargs)
                    finally:
                        self.set_layout_engine(engine)

            def _settle_layout(self) -> None:
                """Draw until the constrained layout stops moving the axes: it places a
                legend outside the axes from the previous draw, so the first few draws
                move them by a fraction of a pixel each, and two saves of one figure
                would not be the same bytes."""
                if self.get_layout_engine() is None:
                    return
                last = None
                for _ in range(8):
                    self.draw_without_rendering()
                    now = np.array([ax.get_position().bounds for ax in self.axes])
                    if last is not None and np.allclose(now, last, rtol=0, atol=1e-9):
                        return
                    last = now

            def _repr_png_(self) -> bytes:
                buf = io.BytesIO()
                self.savefig(buf, format="png", dpi=100, metadata={"Software": None})
                return buf.getvalue()

        _FIGURE_CLASS = MarkovmixFigure
    return _FIGURE_CLASS


#: The styles of every figure (module docstring).
STYLES = ("default", "paper")
#: Width of a journal's single column and of a full page width, in inches.
COLUMN_WIDTH = 3.5
PAGE_WIDTH = 7.0

#: matplotlib settings of each style (the default style keeps matplotlib's own, bar a few).
_RC: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {
        "font.size": 8,
        "axes.titlesize": 8,
        "axes.labelsize": 8,
        "xtick.labelsize": 7,
        "ytick.labelsize": 7,
        "legend.fontsize": 7,
        "legend.title_fontsize": 7,
        "figure.titlesize": 8,
        "lines.linewidth": 1.0,
        "lines.markersize": 4,
        "axes.linewidth": 0.6,
        "grid.linewidth": 0.4,
        "xtick.major.width": 0.6,
        "ytick.major.width": 0.6,
        "legend.frameon": False,
        "pdf.fonttype": 42,  # TrueType: text stays text in the PDF
        "ps.fonttype": 42,
        "svg.fonttype": "none",  # text as text in the SVG
    },
}

_STYLE: contextvars.ContextVar[str] = contextvars.ContextVar("markovmix_style", default="default")


def check_style(style: str) -> str:
    """``style`` if it is one of :data:`STYLES`, else a :class:`MarkovmixError` naming them."""
    if style not in STYLES:
        raise MarkovmixError(f"style is {style!r}; use one of {', '.join(STYLES)}")
    return style


def current_style() -> str:
    """The style of the figure being made (:func:`styled`)."""
    return _STYLE.get()


@contextlib.contextmanager
def styled(style: str = "default") -> Iterator[None]:
    """Make figures in ``style``: matplotlib's settings of the style for the artists made
    inside, and :func:`new_figure` sized for it."""
    mpl = require_matplotlib()
    token = _STYLE.set(check_style(style))
    try:
        with mpl.rc_context(_RC[style]):
            yield
    finally:
        _STYLE.reset(token)


def new_figure(
    width: float,
    height: float,
    layout: str | None = "constrained",
    *,
    wide: bool = False,
    paper_height: float | None = None,
) -> Figure:
    """A figure of ``width`` x ``height`` inches that displays itself in a notebook; made
    without pyplot, so no backend or global state changes. ``layout``: matplotlib's layout
    engine (None for a figure that calls ``tight_layout`` itself).

    In the paper style the width is a journal's column (:data:`COLUMN_WIDTH`), or the page
    (:data:`PAGE_WIDTH`) for a ``wide`` figure of several panels side by side, and the
    height is ``paper_height`` (room for the legend below the axes), or keeps the
    proportions, within 2 and 9 in."""
    require_matplotlib()
    if current_style() == "paper":
        w = PAGE_WIDTH if wide else COLUMN_WIDTH
        h = height * w / width if paper_height is None else paper_height
        height = min(max(h, 2.0), 9.0)
        width = w
    fig = _figure_class()(figsize=(width, height), dpi=100, layout=layout)
    fig.markovmix_style = current_style()
    return fig


def outside_legend(
    fig: Figure, handles: list[Any], labels: list[str], *, title: str | None = None
) -> Any:
    """The figure's legend outside every axes: beside them on the right, or below them in
    the paper style (a column is too narrow for a legend beside it)."""
    if current_style() == "paper":
        return fig.legend(
            handles, labels, loc="outside lower center", ncols=2, title=title, frameon=False
        )
    return fig.legend(handles, labels, loc="outside right upper", title=title, fontsize=9)


def suptitle(fig: Figure, text: str) -> None:
    """A figure title, except in the paper style (a caption says it there)."""
    if current_style() != "paper":
        fig.suptitle(text, fontsize=12)


#: The colour of a compromise: none of the components' (tab10) colours, nor the spec's
#: shading or the mixture's black.
COMPROMISE_COLOR = "#e6007e"
#: The shading of the windows in which a spec is met.
SPEC_SHADE = "0.55"


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    if n <= 10:
        return [colormaps["tab10"](i) for i in range(n)]
    cmap = colormaps["turbo"]
    return [cmap(x) for x in np.linspace(0.05, 0.95, n)]


def _title(result: Any, what: str) -> str:
    return f"{result.scene_name or 'scene'}: {what}"


def mark_stages(ax: Any, result: Any, label: bool = True) -> None:
    """Mark a scheduled run's stages on ``ax`` (x in transitions, or in time where the
    scene has a transition duration): a red line where the bed is turned over, and a
    shaded band over each run stage that changes the scene's values, labelled with them."""
    if not getattr(result, "stages", None):  # a continuous result has no stages
        return
    dt = 1.0 if result.transition_duration is None else result.transition_duration
    turned = False
    shades = ("0.88", "0.94")
    for st in result.stages:
        if st["kind"] == "invert":
            ax.axvline(st["start"] * dt, color="tab:red", lw=1.4, alpha=0.85, zorder=1,
                       label="bed turned over" if label and not turned else None)  # fmt: skip
            turned = True
            continue
        what = stage_changes(st)
        if what and st["end"] > st["start"]:
            ax.axvspan(st["start"] * dt, st["end"] * dt, color=shades[0], zorder=0,
                       label=f"stage: {what}" if label else None)  # fmt: skip
            shades = shades[::-1]


def _need_states(result: Any, what: str) -> np.ndarray:
    if result.states is None:
        raise MarkovmixError(
            f"{what} needs the state history; run simulate(..., store_states=True) "
            "or use markovmix.plot.run.figures(scene)"
        )
    return result.states


def check_dpi(dpi: Any) -> float:
    """``dpi`` if it is a finite number in [10, 2400] (raster formats only: a PDF or SVG is
    vector whatever it is)."""
    if (
        isinstance(dpi, bool)
        or not isinstance(dpi, (int, float, np.integer, np.floating))
        or not 10 <= dpi <= 2400
    ):
        raise MarkovmixError(f"dpi is {dpi!r}; give a resolution from 10 to 2400, e.g. 300")
    return float(dpi)


def write_figure(fig: Figure, path: Any, dpi: float = 100) -> None:
    """Write ``fig`` to ``path`` in the format of its extension (``.png`` raster at ``dpi``;
    ``.pdf`` and ``.svg`` vector), all or nothing (:func:`markovmix.io.atomic.atomic_write`)."""
    check_dpi(dpi)
    from pathlib import Path

    from markovmix.io.atomic import atomic_write

    p = Path(path)
    fmt = p.suffix.lower().lstrip(".")
    atomic_write(
        p,
        lambda f: fig.savefig(
            f, format=fmt, dpi=dpi, metadata={"Software": None} if fmt == "png" else None
        ),
        binary=True,
    )
