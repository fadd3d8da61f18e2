"""What every figure shares: matplotlib imported on first use, figures made without
pyplot that display themselves in a notebook, colours, titles."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError, PlottingUnavailable
from markovmix.results.chain import stage_changes

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from markovmix.results.chain import Result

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
            def _repr_png_(self) -> bytes:
                buf = io.BytesIO()
                self.savefig(buf, format="png", dpi=100, metadata={"Software": None})
                return buf.getvalue()

        _FIGURE_CLASS = MarkovmixFigure
    return _FIGURE_CLASS


def new_figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    """A figure of ``width`` x ``height`` inches that displays itself in a notebook; made
    without pyplot, so no backend or global state changes. ``layout``: matplotlib's layout
    engine (None for a figure that calls ``tight_layout`` itself)."""
    require_matplotlib()
    return _figure_class()(figsize=(width, height), dpi=100, layout=layout)


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    if n <= 10:
        return [colormaps["tab10"](i) for i in range(n)]
    cmap = colormaps["turbo"]
    return [cmap(x) for x in np.linspace(0.05, 0.95, n)]


def _title(result: Result, what: str) -> str:
    return f"{result.scene_name or 'scene'}: {what}"


def mark_stages(ax: Any, result: Result, label: bool = True) -> None:
    """Mark a scheduled run's stages on ``ax`` (x in transitions, or in time where the
    scene has a transition duration): a red line where the bed is turned over, and a
    shaded band over each run stage that changes the scene's values, labelled with them."""
    if not result.stages:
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


def _need_states(result: Result, what: str) -> np.ndarray:
    if result.states is None:
        raise MarkovmixError(
            f"{what} needs the state history; run simulate(..., store_states=True) "
            "or use markovmix.plot.run.figures(scene)"
        )
    return result.states


def write_figure(fig: Figure, path: Any, dpi: float = 100) -> None:
    """Write ``fig`` to ``path`` in the format of its extension, all or nothing
    (:func:`markovmix.io.atomic.atomic_write`)."""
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
