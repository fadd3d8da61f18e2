"""A small text progress bar for long runs, on stderr.

It is a plain callable ``bar(k)`` for the ``progress=`` argument of
:func:`markovmix.simulate` and :func:`markovmix.simulate_batch`, which call it
with the number of transitions done every 256 transitions and once at the end.
The kernel loop itself only keeps that counter; all the work (clock, drawing)
happens here, at most once per 256 transitions.

The bar stays invisible for the first ``delay`` seconds (default 1 s), so quick
runs print nothing, and it is never drawn when the stream is not a terminal.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["ProgressBar", "progress_bar"]


def _is_tty(stream: IO[Any]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class ProgressBar:
    """Progress of ``total`` transitions, drawn on ``stream`` after ``delay`` seconds.

    Parameters
    ----------
    total : transitions the run will make (the bar's 100 %)
    stream : where to draw; default ``sys.stderr``
    delay : seconds before anything is drawn (quick runs print nothing)
    width : characters of the bar itself
    enabled : ``None`` (default): draw only when ``stream`` is a terminal;
        ``False``: never; ``True``: always (for tests and logs)
    label : text before the bar
    interval : least seconds between two redraws (the last one is always drawn)
    unit : what is counted ("transitions"; a sweep counts "members")

    Examples
    --------
    >>> bar = ProgressBar(1000, enabled=False)
    >>> result = simulate(scene, steps=1000, progress=bar)  # doctest: +SKIP
    >>> bar.close()
    """

    def __init__(
        self,
        total: int,
        *,
        stream: IO[Any] | None = None,
        delay: float = 1.0,
        width: int = 30,
        enabled: bool | None = None,
        label: str = "markovmix",
        interval: float = 0.1,
        unit: str = "transitions",
    ) -> None:
        self.total = max(int(total), 0)
        self.stream = sys.stderr if stream is None else stream
        self.delay = float(delay)
        self.width = int(width)
        self.enabled = _is_tty(self.stream) if enabled is None else bool(enabled)
        self.label = label
        self.interval = float(interval)
        self.unit = unit
        self.last = -float("inf")
        self.start = time.monotonic()
        self.drawn = False
        self.done = 0

    def __call__(self, k: int) -> None:
        """Record ``k`` transitions done; redraw if the bar is due."""
        self.done = int(k)
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.start
        if elapsed < self.delay or (elapsed - self.last < self.interval and self.done < self.total):
            return
        self.last = elapsed
        self._draw(elapsed)

    def _draw(self, elapsed: float) -> None:
        frac = 1.0 if self.total == 0 else min(self.done / self.total, 1.0)
        full = int(round(frac * self.width))
        bar = "#" * full + "-" * (self.width - full)
        rate = self.done / elapsed if elapsed > 0 else 0.0
        if 0 < frac < 1 and rate > 0:
            tail = f"eta {(self.total - self.done) / rate:5.0f} s"
        else:
            tail = f"{elapsed:5.1f} s"
        self.stream.write(
            f"\r{self.label} [{bar}] {100 * frac:5.1f}% {self.done}/{self.total} {self.unit}, "
            f"{tail}"
        )
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        """End the bar's line (only if something was drawn)."""
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress_bar(
    total: int, *, quiet: bool = False, stream: IO[Any] | None = None, delay: float = 1.0
) -> ProgressBar:
    """The bar the CLI uses: off with ``quiet``, otherwise on only for a terminal."""
    return ProgressBar(total, stream=stream, delay=delay, enabled=False if quiet else None)
