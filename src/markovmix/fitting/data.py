"""Measured profiles: the CSV format and its loader.

A measurement file is a tidy long table, the same layout as the run export
(``markovmix run --output run.csv``): one row per measured point ::

    step,component,cell,fraction[,sd][,any other columns]
    5,fine,1,0.61,0.03
    5,fine,2,0.27,0.03
    ...

- ``step``: the transition number ``k >= 0`` (0: the initial state), or instead
  a ``time`` column when the scene has a ``transition_duration`` ``dt``; a time
  must be a whole number of transitions, ``t = k dt`` within
  :data:`TIME_REL_TOL` (relative). If both columns are present, ``step`` is used
  and ``time`` must agree with it. No step may pass the scene's ``steps``: the fit
  takes its horizon from the scene.
- ``component``: the component's name, as in the scene.
- ``cell``: 1..m, counted from the top (as in the paper).
- ``fraction``: the measured volume fraction of that component in that cell.
  Measurement noise may push it slightly outside [0, 1]; a value outside
  [:data:`FRACTION_MIN`, :data:`FRACTION_MAX`] is taken as a unit mistake (percent?).
- ``sd`` (optional): the standard deviation of the point, ``> 0``; when the
  column is present every row must give one.

Other columns (``repeat``, ``note``, ...) are ignored; the same
(step, component, cell) may appear in several rows (repeated experiments).
Column names are matched without regard to case or surrounding spaces.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from markovmix.errors import DataError, shorten
from markovmix.io.atomic import atomic_write
from markovmix.io.files import read_regular_file
from markovmix.scene.spec import Scene

if TYPE_CHECKING:  # pragma: no cover
    from markovmix.scene.physical import PhysicalScene

#: A time must equal ``k * dt`` within this relative tolerance.
TIME_REL_TOL = 1e-9
#: Measured fractions outside [FRACTION_MIN, FRACTION_MAX] are refused (unit mistake).
FRACTION_MIN = -0.5
FRACTION_MAX = 1.5
#: Largest measurement file the loader reads (bytes).
MAX_DATA_BYTES = 100_000_000
#: Largest step a measurement may refer to (the scene's own limit on ``steps``).
MAX_STEP = 100_000_000
#: At most this many problems are listed in one error message.
MAX_PROBLEMS = 20

REQUIRED = ("component", "cell", "fraction")


@dataclass(frozen=True)
class Measurements:
    """Measured points, checked against a scene.

    Attributes
    ----------
    step : int array (n,), transition number of each point
    component : int array (n,), component index (0 sinks most)
    cell : int array (n,), cell index, **0-based** from the top (the file's ``cell - 1``)
    fraction : float array (n,)
    sd : float array (n,) or None (no ``sd`` column)
    line : int array (n,), line number of each point in its file (0 when built in code)
    names : component names of the scene
    cells : number of cells of the scene
    source : where the points came from (a path or a label)
    time_column : True when the file gave times rather than steps
    """

    step: np.ndarray
    component: np.ndarray
    cell: np.ndarray
    fraction: np.ndarray
    sd: np.ndarray | None
    line: np.ndarray
    names: tuple[str, ...]
    cells: int
    source: str = "measurements"
    time_column: bool = False

    @property
    def n(self) -> int:
        """Number of measured points."""
        return int(self.fraction.size)

    @property
    def steps(self) -> np.ndarray:
        """The distinct measured steps, ascending."""
        return np.unique(self.step)

    @property
    def max_step(self) -> int:
        return int(self.step.max())

    def to_csv_text(self, transition_duration: float | None = None) -> str:
        """The points as CSV text in the documented format.

        With ``transition_duration`` a ``time`` column (``k dt``) is written after ``step``.
        """
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        header = ["step"] + (["time"] if transition_duration is not None else [])
        header += ["component", "cell", "fraction"] + (["sd"] if self.sd is not None else [])
        w.writerow(header)
        for i in range(self.n):
            k = int(self.step[i])
            row: list[object] = [k]
            if transition_duration is not None:
                row.append(repr(k * transition_duration))
            row += [
                self.names[self.component[i]],
                int(self.cell[i]) + 1,
                repr(float(self.fraction[i])),
            ]
            if self.sd is not None:
                row.append(repr(float(self.sd[i])))
            w.writerow(row)
        return buf.getvalue()

    def write_csv(self, path: str | Path, transition_duration: float | None = None) -> None:
        """Atomically write the points to ``path`` (see :meth:`to_csv_text`)."""
        text = self.to_csv_text(transition_duration)
        atomic_write(path, lambda f: f.write(text))


def make_measurements(
    scene: Scene, step, component, cell, fraction, sd=None, *, source: str = "measurements"
) -> Measurements:
    """Measurements from arrays, with exactly the loader's checks.

    Parameters
    ----------
    scene : the scene the points belong to
    step : ints >= 0, one per point
    component : component names (or indices), one per point
    cell : cells **1..m from the top** (as in the file), one per point
    fraction : measured fractions, one per point
    sd : standard deviations (> 0): one per point, a scalar for all, or None
    """
    _check_scene(scene, physical=False)
    header, rows = _rows_of_arrays(
        ["step", "component", "cell", "fraction"],
        [step, component, cell, fraction],
        sd,
        scene.component_names,
        source,
    )
    return _parse(header, rows, scene, source)


def _rows_of_arrays(
    header: list[str], columns: list, sd, names: list[str], source: str
) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Arrays given in code as the rows of a file (line 0), so that they pass exactly the
    loader's checks. The component column may hold indices; ``sd`` may be a scalar."""
    cols = [list(np.atleast_1d(c)) for c in columns]
    n = len(cols[0])
    a = header.index("component")
    cols[a] = [
        names[c] if isinstance(c, (int, np.integer)) and 0 <= c < len(names) else str(c)
        for c in np.atleast_1d(np.asarray(columns[a], dtype=object))
    ]
    if sd is not None:
        cols.append(list(np.broadcast_to(np.asarray(sd, dtype=float), (n,))))
    if any(len(c) != n for c in cols):
        raise DataError(f"{source}: {', '.join(header)} (and sd) need one entry per point")
    rows = [
        (0, [x if isinstance(x, str) else repr(x.item() if hasattr(x, "item") else x) for x in r])
        for r in zip(*cols)
    ]
    return header + (["sd"] if sd is not None else []), rows


def load_measurements(path: str | Path, scene: Scene) -> Measurements:
    """Read and check a measurement CSV file against ``scene``.

    Raises
    ------
    DataError
        Missing or unreadable file, missing columns, no rows, or bad values; the
        message names the line, the column, the value and the fix (up to
        :data:`MAX_PROBLEMS` problems at once).
    """
    return parse_measurements(_read_text(path), scene, str(path))


def _read_text(path: str | Path) -> str:
    try:
        raw = read_regular_file(
            path, MAX_DATA_BYTES, kind="a measurement CSV file", error=DataError
        )
    except FileNotFoundError:
        raise DataError(
            f"{str(path)[:200]}: no such file; give the path of a measurement CSV file"
        ) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); give a CSV file"
        ) from None


def parse_measurements(text: str, scene: Scene, source: str = "measurements") -> Measurements:
    """Parse measurement CSV ``text`` (see the module docstring) against ``scene``."""
    header, rows = _csv_rows(text, source)
    return _parse(header, rows, scene, source)


def _csv_rows(text: str, source: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The lower-cased header and the (line number, fields) of every non-blank row."""
    if text.startswith("\ufeff"):
        text = text[1:]
    reader = csv.reader(io.StringIO(text, newline=""))
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    try:
        for fields in reader:
            if not fields or all(not f.strip() for f in fields):
                continue  # blank line
            if header is None:
                header = [f.strip().lower() for f in fields]
                header_line = reader.line_num
                continue
            rows.append((reader.line_num, fields))
    except csv.Error as exc:
        raise DataError(f"{source}: line {reader.line_num}: not valid CSV ({exc})") from None
    if header is None:
        raise DataError(
            f"{source}: the file is empty; give a header line 'step,component,cell,fraction' "
            "(optionally ',sd') and one row per measured point"
        )
    del header_line
    return header, rows


class _Table:
    """The rows of a measurement table, checked column by column: every problem names its
    line, column, value and fix; after :data:`MAX_PROBLEMS` the rows stop."""

    def __init__(
        self, header: list[str], rows: list[tuple[int, list[str]]], source: str, names: list[str]
    ) -> None:
        dup = sorted(h for h, k in Counter(header).items() if h and k > 1)
        if dup:
            raise DataError(
                f"{source}: line 1: column(s) {dup} appear more than once; keep one of each"
            )
        self.header, self.rows, self.source, self.names = header, rows, source, names
        self.index_of = {name: a for a, name in enumerate(names)}  # not a scan of N names
        self.has_sd = "sd" in header
        self.problems: list[str] = []

    def require_rows(self) -> None:
        if not self.rows:
            raise DataError(
                f"{self.source}: the file has a header but no data rows; add one row per "
                "measured point"
            )

    def bad(self, line: int, name: str, value: str, why: str) -> None:
        where = f"line {line}" if line else "point"
        self.problems.append(f"{where}, column {name}: {value!r} {why}")

    def __iter__(self) -> Iterator[tuple[int, dict[str, str]]]:
        """(line, {column: stripped value}) of every row with one value per column."""
        col = {h: i for i, h in enumerate(self.header)}
        for line, fields in self.rows:
            if len(self.problems) > MAX_PROBLEMS:
                return
            if len(fields) != len(self.header):
                self.problems.append(
                    f"line {line}: {len(fields)} fields but the header has "
                    f"{len(self.header)}; give one value per column"
                )
                continue
            yield line, {h: fields[i].strip() for h, i in col.items()}

    def component(self, line: int, get: dict[str, str]) -> int | None:
        c = get["component"]
        if c not in self.index_of:
            self.bad(
                line,
                "component",
                c,
                "is not a component of the scene; use one of "
                + shorten(", ".join(self.names), 300),
            )
            return None
        return self.index_of[c]

    def cell(self, line: int, get: dict[str, str], m: int, other: str = "") -> int | None:
        """The 1-based cell of the row, or None (``other``: another way to give it)."""
        j = _int(get["cell"])
        if j is None or not 1 <= j <= m:
            self.bad(
                line,
                "cell",
                get["cell"],
                f"is not a cell of the scene; give an integer 1..{m} (1 = top){other}",
            )
            return None
        return j

    def fraction(self, line: int, get: dict[str, str]) -> float | None:
        f = _float(get["fraction"])
        if f is None or not math.isfinite(f):
            self.bad(
                line,
                "fraction",
                get["fraction"],
                "is not a finite number; give the measured volume fraction",
            )
            return None
        if not FRACTION_MIN <= f <= FRACTION_MAX:
            self.bad(
                line,
                "fraction",
                get["fraction"],
                f"is far outside [0, 1] (allowed for noise: [{FRACTION_MIN}, {FRACTION_MAX}]); "
                "give a volume fraction, not a percentage",
            )
            return None
        return f

    def sd(self, line: int, get: dict[str, str]) -> tuple[bool, float | None]:
        """(ok, the point's sd): (True, None) when the table has no sd column."""
        if not self.has_sd:
            return True, None
        s = _float(get["sd"])
        if s is None or not math.isfinite(s) or s <= 0:
            self.bad(
                line,
                "sd",
                get["sd"],
                "is not a positive finite number; give the standard deviation of the point "
                "(> 0) in every row, or remove the sd column",
            )
            return False, None
        return True, s

    def raise_problems(self) -> None:
        if not self.problems:
            return
        more = len(self.problems) > MAX_PROBLEMS
        msg = (
            f"{self.source}: {min(len(self.problems), MAX_PROBLEMS)}{'+' if more else ''} "
            "problem(s) in the measurements:\n  " + "\n  ".join(self.problems[:MAX_PROBLEMS])
        )
        if more:
            msg += "\n  ... (stopped after the first problems; fix these and retry)"
        raise DataError(msg)


def _check_scene(scene: object, physical: bool) -> None:
    """Refuse the other kind of scene before its missing fields fail deep inside."""
    from markovmix.scene.physical import PhysicalScene

    if physical and not isinstance(scene, PhysicalScene):
        raise DataError(
            f"scene is {type(scene).__name__}, not a PhysicalScene; depth measurements "
            "(times, depth intervals) belong to a physical scene: for a chain Scene use "
            "load_measurements / make_measurements (steps and cells)"
        )
    if not physical and not isinstance(scene, Scene):
        hint = (
            "; for a physical fit use load_depth_measurements / make_depth_measurements, "
            "or give scene.to_scene() for the chain it discretises to"
            if isinstance(scene, PhysicalScene)
            else "; give the chain Scene the data belong to (load_scene)"
        )
        raise DataError(
            f"scene is {type(scene).__name__}, not a chain Scene; measurements by step and "
            f"cell belong to a chain scene{hint}"
        )


def _parse(
    header: list[str], rows: list[tuple[int, list[str]]], scene: Scene, source: str
) -> Measurements:
    _check_scene(scene, physical=False)
    table = _Table(header, rows, source, scene.component_names)
    missing = [c for c in REQUIRED if c not in header]
    has_step, has_time = "step" in header, "time" in header
    if not (has_step or has_time):
        missing.insert(0, "step (or time)")
    if missing:
        raise DataError(
            f"{source}: line 1: missing column(s) {', '.join(missing)} (header is "
            f"{','.join(header)!r}); the header must contain step (or time),component,cell,fraction"
        )
    dt = scene.transition_duration
    if has_time and not has_step and dt is None:
        raise DataError(
            f"{source}: line 1: the file gives 'time' but the scene has no transition_duration, "
            "so times cannot be converted to transitions; give a 'step' column instead, or add "
            "transition_duration to the scene"
        )
    table.require_rows()
    m = scene.cells
    out: dict[str, list] = {k: [] for k in ("k", "a", "j", "f", "s", "line")}
    for line, get in table:
        k = _step_of(table, line, get, has_step, has_time, dt, scene.time_unit)
        if k is not None and k > scene.steps:
            _beyond_horizon(table, line, get, k, has_step, scene)
            k = None
        a = table.component(line, get)
        j = table.cell(line, get, m)
        f = table.fraction(line, get)
        sd_ok, s = table.sd(line, get)
        if k is not None and a is not None and j is not None and f is not None and sd_ok:
            for key, v in zip(out, (k, a, j - 1, f, s, line)):
                out[key].append(v)
    table.raise_problems()
    return Measurements(
        step=np.array(out["k"], dtype=np.int64),
        component=np.array(out["a"], dtype=np.int64),
        cell=np.array(out["j"], dtype=np.int64),
        fraction=np.array(out["f"], dtype=float),
        sd=np.array(out["s"], dtype=float) if table.has_sd else None,
        line=np.array(out["line"], dtype=np.int64),
        names=tuple(scene.component_names),
        cells=m,
        source=source,
        time_column=has_time and not has_step,
    )


def _step_of(
    table: _Table,
    line: int,
    get: dict[str, str],
    has_step: bool,
    has_time: bool,
    dt: float | None,
    unit: str,
) -> int | None:
    """The transition of a row: its step, or its time as a whole number of transitions
    (both, when given, must agree); None, with the problem noted, when it is neither."""
    k: int | None = None
    if has_step:
        k = _int(get["step"])
        if k is None or k < 0 or k > MAX_STEP:
            table.bad(
                line,
                "step",
                get["step"],
                f"is not a transition number; give an integer 0..{MAX_STEP}",
            )
            return None
    if not (has_time and dt is not None):
        return k
    t = _float(get["time"])
    if t is None or not math.isfinite(t) or t < 0:
        table.bad(line, "time", get["time"], "is not a time; give a finite number >= 0")
        return None
    kt = round(t / dt)
    if abs(t - kt * dt) > TIME_REL_TOL * max(abs(t), dt) or kt > MAX_STEP:
        table.bad(
            line,
            "time",
            get["time"],
            f"is not a whole number of transitions of {dt:g} {unit} "
            f"(t/dt = {t / dt:.12g}); give times k*{dt:g} or a 'step' column",
        )
        return None
    if k is not None and kt != k:
        table.bad(
            line,
            "time",
            get["time"],
            f"is transition {kt} but the step column says {k}; make them agree or drop one column",
        )
        return None
    return int(kt)


def _beyond_horizon(
    table: _Table, line: int, get: dict[str, str], k: int, has_step: bool, scene: Scene
) -> None:
    """Note a row past the scene's last transition: the fit takes its horizon from the
    scene, and such a row is nearly always a unit mistake or a typo that would make
    every evaluation march that far."""
    dt = scene.transition_duration
    if has_step or dt is None:
        table.bad(
            line,
            "step",
            get["step"],
            f"is beyond the scene's last transition {scene.steps} (its steps); give steps "
            f"0..{scene.steps}, or raise the scene's steps if the run was that long",
        )
    else:
        table.bad(
            line,
            "time",
            get["time"],
            f"is transition {k}, beyond the scene's last transition {scene.steps} "
            f"(t = {scene.steps * dt:g} {scene.time_unit}); times in seconds? the scene's "
            f"time unit is {scene.time_unit}: give times 0..{scene.steps * dt:g} "
            f"{scene.time_unit}, or raise the scene's steps if the run was that long",
        )


def _float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _int(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        pass
    x = _float(text)
    if x is not None and math.isfinite(x) and x.is_integer():
        return int(x)
    return None


# -- measurements as taken: times and depth intervals of a physical scene ------------

#: A depth or time may pass the bed's height or the duration by this relative amount (rounding).
DEPTH_REL_TOL = 1e-9


@dataclass(frozen=True)
class DepthMeasurements:
    """Measured points of a physical scene, at any times, over depth intervals.

    The CSV layout is that of :class:`Measurements` with ``time`` (required, the scene's
    time unit, ``0 <= t <= duration``) instead of ``step`` (a ``step`` column beside it, as a
    run export of the scene writes, must agree with it at the scene's own ``dt``), and
    either ``cell``
    (1..``cells`` of the scene: the depth interval ``[(cell - 1) dx, cell dx]`` with
    ``dx = height / cells``) or the two columns ``depth_top,depth_bottom`` (length unit
    of the scene, measured from the top, ``0 <= top < bottom <= height``) ::

        time,component,depth_top,depth_bottom,fraction[,sd]
        0.5,fine,0.0,1.0,0.61,0.03

    A ``step`` column beside ``time`` makes the data carry the time step of the run that
    wrote them, ``dt = t / step``: a chain fit at the scene's cells then
    runs at that ``dt`` (docs/fitting.md, "The data's dt").

    Attributes
    ----------
    time : float array (n,); component : int array (n,)
    top, bottom : float arrays (n,), the measured layer of each point
    fraction : float array (n,); sd : float array (n,) or None
    line : int array (n,), line number in the file (0 when built in code)
    names : component names; height, duration : the scene's; source : path or label
    dt : the time step of the run the data come from (a ``step`` column beside ``time``),
        or None
    """

    time: np.ndarray
    component: np.ndarray
    top: np.ndarray
    bottom: np.ndarray
    fraction: np.ndarray
    sd: np.ndarray | None
    line: np.ndarray
    names: tuple[str, ...]
    height: float
    duration: float
    source: str = "measurements"
    dt: float | None = None

    @property
    def n(self) -> int:
        """Number of measured points."""
        return int(self.fraction.size)

    @property
    def times(self) -> np.ndarray:
        """The distinct measured times, ascending."""
        return np.unique(self.time)

    def to_csv_text(self) -> str:
        """The points as CSV text with ``time`` and ``depth_top,depth_bottom`` columns (and
        ``step`` first, ``t / dt``, when the data carry the ``dt`` of their run)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(
            (["step"] if self.dt is not None else [])
            + ["time", "component", "depth_top", "depth_bottom", "fraction"]
            + (["sd"] if self.sd is not None else [])
        )
        for i in range(self.n):
            row: list[object] = [round(float(self.time[i]) / self.dt)] if self.dt else []
            row += [
                repr(float(self.time[i])),
                self.names[self.component[i]],
                repr(float(self.top[i])),
                repr(float(self.bottom[i])),
                repr(float(self.fraction[i])),
            ]
            if self.sd is not None:
                row.append(repr(float(self.sd[i])))
            w.writerow(row)
        return buf.getvalue()

    def write_csv(self, path: str | Path) -> None:
        """Atomically write the points to ``path`` (see :meth:`to_csv_text`)."""
        text = self.to_csv_text()
        atomic_write(path, lambda f: f.write(text))


def load_depth_measurements(path: str | Path, scene: PhysicalScene) -> DepthMeasurements:
    """Read and check a measurement CSV of a physical scene (:class:`DepthMeasurements`).

    Raises
    ------
    DataError
        Missing or unreadable file, missing columns, or bad values (line, column,
        value and fix; up to :data:`MAX_PROBLEMS` at once).
    """
    return parse_depth_measurements(_read_text(path), scene, str(path))


def make_depth_measurements(
    scene: PhysicalScene,
    time,
    component,
    top,
    bottom,
    fraction,
    sd=None,
    *,
    source: str = "measurements",
) -> DepthMeasurements:
    """:class:`DepthMeasurements` from arrays, with exactly the loader's checks."""
    _check_scene(scene, physical=True)
    header, rows = _rows_of_arrays(
        ["time", "component", "depth_top", "depth_bottom", "fraction"],
        [time, component, top, bottom, fraction],
        sd,
        scene.component_names,
        source,
    )
    return _parse_depth(header, rows, scene, source)


def parse_depth_measurements(
    text: str, scene: PhysicalScene, source: str = "measurements"
) -> DepthMeasurements:
    """Parse measurement CSV ``text`` of a physical scene (see :class:`DepthMeasurements`)."""
    header, rows = _csv_rows(text, source)
    return _parse_depth(header, rows, scene, source)


def _parse_depth(
    header: list[str], rows: list[tuple[int, list[str]]], scene: PhysicalScene, source: str
) -> DepthMeasurements:
    """Long by its header checks, each with its own message; the rows go through
    :class:`_Table` and :func:`_layer_of`.
    """
    _check_scene(scene, physical=True)
    table = _Table(header, rows, source, scene.component_names)
    has_cell = "cell" in header
    has_depth = "depth_top" in header or "depth_bottom" in header
    missing = [c for c in ("time", "component", "fraction") if c not in header]
    if has_cell and has_depth:
        raise DataError(
            f"{source}: line 1: give either 'cell' or 'depth_top,depth_bottom', not both"
        )
    if has_depth:
        missing += [c for c in ("depth_top", "depth_bottom") if c not in header]
    elif not has_cell:
        missing.append("cell (or depth_top,depth_bottom)")
    if missing:
        hint = (
            " (a physical scene is fitted at any times: give 'time' in "
            f"{scene.time_unit}, not 'step')"
            if "step" in header and "time" not in header
            else ""
        )
        raise DataError(
            f"{source}: line 1: missing column(s) {', '.join(missing)} (header is "
            f"{','.join(header)!r}); a physical scene's measurements need time,component,"
            f"cell,fraction or time,component,depth_top,depth_bottom,fraction{hint}"
        )
    table.require_rows()
    steps = _RunSteps(header, scene, source)
    H, T = float(scene.height), float(scene.duration)
    out: dict[str, list] = {k: [] for k in ("t", "a", "top", "bot", "f", "s", "line")}
    for line, get in table:
        t = _float(get["time"])
        if t is None or not math.isfinite(t) or t < 0 or t > T * (1 + DEPTH_REL_TOL):
            table.bad(
                line,
                "time",
                get["time"],
                f"is not a time within the scene's duration; give a "
                f"number 0..{T:g} ({scene.time_unit}), or lengthen the scene's duration",
            )
            t = None
        elif not steps.agree(table, line, get, t):
            t = None
        a = table.component(line, get)
        if has_cell:
            other = f", or depth_top,depth_bottom in {scene.length_unit}"
            j = table.cell(line, get, scene.cells, other)
            dx = H / scene.cells
            layer = None if j is None else ((j - 1) * dx, j * dx)
        else:
            layer = _layer_of(table, line, get, scene)
        f = table.fraction(line, get)
        sd_ok, s = table.sd(line, get)
        if t is not None and a is not None and layer is not None and f is not None and sd_ok:
            top, bot = layer
            for key, v in zip(out, (min(t, T), a, top, min(bot, H), f, s, line)):
                out[key].append(v)
    run_dt = steps.run_dt(table)
    table.raise_problems()
    return DepthMeasurements(
        time=np.array(out["t"], dtype=float),
        component=np.array(out["a"], dtype=np.int64),
        top=np.array(out["top"], dtype=float),
        bottom=np.array(out["bot"], dtype=float),
        fraction=np.array(out["f"], dtype=float),
        sd=np.array(out["s"], dtype=float) if table.has_sd else None,
        line=np.array(out["line"], dtype=np.int64),
        names=tuple(scene.component_names),
        height=H,
        duration=T,
        source=source,
        dt=run_dt,
    )


class _RunSteps:
    """A ``step`` column beside ``time``, as a run export writes: the data then carry the
    time step of their run.

    With an explicit ``dt`` the scene states the run's step: every row's step is checked
    against it. With ``dt "auto"`` the run's step followed the values it ran with (the
    truth's, not the fit's start), so the file's own ``dt`` is the median of ``t / step``
    over its rows with ``step > 0``, and every row is checked against that: a row whose
    step contradicts its time is a file mixed up with another one.
    """

    def __init__(self, header: list[str], scene: PhysicalScene, source: str) -> None:
        self.on = "step" in header
        self.scene = scene
        self.dt = _step_dt(scene, source) if self.on and scene.dt != "auto" else None
        self.seen: list[tuple[int, dict[str, str], float, int]] = []

    def agree(self, table: _Table, line: int, get: dict[str, str], t: float) -> bool:
        """Whether the row's step may stand beside its time (noted if not)."""
        if not self.on:
            return True
        if self.dt is not None:
            return _step_agrees(table, line, get, t, self.dt, self.scene)
        k = _step_number(table, line, get)
        if k is None:
            return False
        self.seen.append((line, get, t, k))
        return True

    def run_dt(self, table: _Table) -> float | None:
        """The run's ``dt`` (None without a step column or a row past step 0), after the
        check of every row against the file's own ``dt``."""
        if not self.on or self.dt is not None:
            return self.dt
        ratios = [t / k for _, _, t, k in self.seen if k > 0]
        if not ratios:
            return None
        dt = float(np.median(ratios))
        for line, get, t, _ in self.seen:
            if not _step_agrees(table, line, get, t, dt, self.scene, whose="the file's"):
                break  # one contradiction names the mix-up; the rest would repeat it
        return dt if dt > 0 else None


def _step_number(table: _Table, line: int, get: dict[str, str]) -> int | None:
    """The row's step, a whole number >= 0, or None (noted)."""
    k = _int(get["step"])
    if k is None or k < 0:
        table.bad(
            line,
            "step",
            get["step"],
            "is not a transition number; give an integer >= 0 or drop the step column "
            "(a physical fit reads the time)",
        )
        return None
    return k


def _step_dt(scene: PhysicalScene, source: str) -> float:
    """The scene's own ``dt``, against which a ``step`` column beside ``time`` is checked
    (a run export of the scene carries both; the fit reads only the time)."""
    from markovmix.errors import PhysicalSceneError

    try:
        return float(scene.transition_duration())
    except PhysicalSceneError as exc:
        raise DataError(
            f"{source}: line 1: a 'step' column beside 'time', but the scene has no dt at its "
            f"own cells to check it against ({exc}); drop the step column (a physical fit "
            "reads the time)"
        ) from None


def _step_agrees(
    table: _Table,
    line: int,
    get: dict[str, str],
    t: float,
    dt: float,
    scene: PhysicalScene,
    *,
    whose: str = "the scene's",
) -> bool:
    """Whether the row's step is its time at ``dt`` (``whose`` dt it is, for the message);
    the problem noted if not: a step that contradicts the time is a file mixed up with
    another one."""
    k = _step_number(table, line, get)
    if k is None:
        return False
    if abs(t - k * dt) > TIME_REL_TOL * max(t, dt):
        table.bad(
            line,
            "step",
            get["step"],
            f"is t = {k * dt:.12g} {scene.time_unit} at {whose} dt {dt:g} "
            f"{scene.time_unit}, but the time column says {get['time']}; make them agree or "
            "drop the step column (a physical fit reads the time)",
        )
        return False
    return True


def _layer_of(
    table: _Table, line: int, get: dict[str, str], scene: PhysicalScene
) -> tuple[float, float] | None:
    """The measured layer ``(depth_top, depth_bottom)`` of a row, or None (noted)."""
    H, L = float(scene.height), scene.length_unit
    top, bot = _float(get["depth_top"]), _float(get["depth_bottom"])
    ok = True
    for name, v in (("depth_top", top), ("depth_bottom", bot)):
        if v is None or not math.isfinite(v) or v < 0 or v > H * (1 + DEPTH_REL_TOL):
            table.bad(
                line,
                name,
                get[name],
                f"is not a depth in the bed; give a number 0..{H:g} ({L}, from the top)",
            )
            ok = False
    if not ok or top is None or bot is None:
        return None
    if not top < bot:
        table.bad(
            line,
            "depth_bottom",
            get["depth_bottom"],
            f"is not below depth_top {get['depth_top']}; give the layer as top < bottom "
            "(depths from the top)",
        )
        return None
    return top, bot
