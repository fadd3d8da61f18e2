"""The table of a sweep: :class:`SweepResult`, its columns and its files.

One row per member, in a fixed column order (:func:`columns`):

1. one column per varied field, named as given (``dispersion``, ``segregation_rates[0][2]``);
2. ``status``: ``"ok"``, or the member's own validation or validity message;
3. ``optimum_mixture`` and ``optimum_<component>``: the transition of the optimum on the
   chosen measure (:func:`markovmix.measures.observables.optimum_details`, ``global``);
4. ``min_mixture`` and ``min_<component>``: the measure's best value there (the minimum;
   the maximum for ``lacey``, where higher is better);
5. for scenes with a transition duration, ``optimum_time_mixture`` and
   ``optimum_time_<component>``;
6. when a spec is given, ``compromise`` (the minimax transition of
   :func:`markovmix.measures.observables.compromise`), with a transition duration
   ``compromise_time``, then ``spec_windows`` (the inclusive ``[k0, k1]`` runs of transitions
   in which every specified component meets it, as
   :func:`markovmix.measures.observables.spec_windows`) and with a transition duration
   ``spec_windows_time`` (the same in time units).

Every count of transitions has its time beside it where the members have a transition
duration: in a physical sweep the duration changes from row to row (with ``D``, ``V`` or
``cells``), so a column of transitions alone does not compare rows. A CSV cell of windows is
their JSON text (``[[14, 17]]``).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from markovmix.arguments import Backend
from markovmix.errors import MarkovmixError
from markovmix.io.atomic import atomic_write
from markovmix.measures.observables import HIGHER_IS_BETTER, format_time, format_value
from markovmix.results.base import ResultBase

__all__ = ["SweepResult", "check_columns", "columns", "write_table"]


#: The columns of the spec whose cells are lists of windows, not numbers.
WINDOW_COLUMNS = ("spec_windows", "spec_windows_time")


def columns(
    varied: Sequence[str], components: Sequence[str], *, timed: bool, spec: bool
) -> list[str]:
    """The table's columns, in their fixed order (module docstring)."""
    cols = list(varied) + ["status", "optimum_mixture"]
    cols += [f"optimum_{n}" for n in components]
    cols += ["min_mixture"] + [f"min_{n}" for n in components]
    if timed:
        cols += ["optimum_time_mixture"] + [f"optimum_time_{n}" for n in components]
    if spec:
        cols += ["compromise", "compromise_time"] if timed else ["compromise"]
        cols += list(WINDOW_COLUMNS) if timed else ["spec_windows"]
    return cols


def is_time_column(name: str) -> bool:
    """Whether a column of the table (not a varied field) is in time units: its cells are
    empty for a member without a transition duration."""
    return name.startswith("optimum_time_") or name in ("compromise_time", "spec_windows_time")


def check_columns(varied: Sequence[str], components: Sequence[str]) -> None:
    """No two columns of the table share a name: a component named ``mixture`` (or
    ``time_x``, beside a component ``x``) would put its cells under the whole mixture's
    column (or another's time), and every row would be wrong without a word."""
    cols = columns(varied, components, timed=True, spec=True)
    dup = sorted({c for c in cols if cols.count(c) > 1})
    if dup:
        who = sorted(n for n in components if any(c.endswith(f"_{n}") or c == n for c in dup))
        raise MarkovmixError(
            f"component name(s) {who} make the table's column(s) {dup} twice "
            "(optimum_<component>, min_<component>, optimum_time_<component> beside "
            "optimum_mixture, ...); rename the component(s) in the scene"
        )


@dataclass(frozen=True, repr=False)
class SweepResult(ResultBase):
    """The table of a sweep: one row per member, columns in :attr:`columns` order (the
    shape of every result: :mod:`markovmix.results.base`; a sweep has no time axis of its
    own and no states).

    Attributes
    ----------
    columns : column names (module docstring)
    rows : one dict per member (a missing key is an empty cell: an invalid member)
    varied : the varied fields, as named
    components : component names
    measure : the measure of the optima and best values
    backend : the engine's backend that ran every chunk
    notes : what a user should know about how the sweep was made
    scene_name : the name of the varied scene
    status, message : ``"ok"``, or ``"failed"`` when no member ran, and why
    time_unit : the unit of the time columns, or None where the table has none
    """

    kind = "sweep"

    columns: list[str]
    rows: list[dict[str, Any]]
    varied: list[str]
    components: tuple[str, ...]
    measure: str
    backend: Backend
    notes: tuple[str, ...] = field(default_factory=tuple)
    scene_name: str = "scene"
    status: str = "ok"
    message: str = ""
    time_unit: str | None = None
    time = None  # a study has no time axis of its own
    states = None
    final_state = None

    @property
    def ok(self) -> list[bool]:
        """Per row: whether the member ran."""
        return [r["status"] == "ok" for r in self.rows]

    def column(self, name: str) -> np.ndarray:
        """A numeric column as floats (NaN for an invalid member)."""
        if name not in self.columns:
            raise MarkovmixError(f"no column {name!r}; the columns are {self.columns}")
        if name == "status":
            raise MarkovmixError(
                "status is a column of text, not numbers; read it from rows, or use .ok"
            )
        if name in WINDOW_COLUMNS:
            raise MarkovmixError(
                f"{name} is a column of lists of windows, not numbers; read it from rows"
            )
        return np.array(
            [np.nan if r.get(name) is None else r[name] for r in self.rows], dtype=float
        )

    def _own_dict(self) -> dict[str, Any]:
        """``columns``, ``rows`` (dicts in column order), ``measure``, ``backend`` and, with
        time columns, their ``time_unit``."""
        out: dict[str, Any] = {
            "columns": list(self.columns),
            "rows": [{c: r.get(c) for c in self.columns} for r in self.rows],
            "measure": self.measure,
            "backend": self.backend,
        }
        if self.time_unit is not None:
            out["time_unit"] = self.time_unit
        return out

    def to_csv(self) -> str:
        """The table as CSV text (an invalid member's numbers are empty cells)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow([_cell(r.get(c)) for c in self.columns])
        return buf.getvalue()

    def to_dataframe(self) -> Any:
        """The same table as a pandas DataFrame; pandas is imported only here."""
        from markovmix.io.files import optional_module

        pd = optional_module("pandas")
        return pd.DataFrame(
            [{c: r.get(c) for c in self.columns} for r in self.rows], columns=self.columns
        )

    def _header(self) -> str:
        n = len(self.rows)
        bad = n - sum(self.ok)
        return (
            f"scene {self.scene_name}: {n} member{'' if n == 1 else 's'} ({bad} invalid), "
            f"varied {', '.join(self.varied)}, measure {self.measure}"
        )

    def _lines(self) -> list[str]:
        lines = [f"  backend {self.backend}"]
        good = [r for r in self.rows if r["status"] == "ok"]
        if good:
            sign = -1.0 if self.measure in HIGHER_IS_BETTER else 1.0
            best = min(good, key=lambda r: sign * r["min_mixture"])
            at = ", ".join(f"{k} = {best[k]:g}" for k in self.varied)
            when = f"transition {best['optimum_mixture']}"
            t = best.get("optimum_time_mixture")
            if t is not None:
                when += f", {format_time(t, self.time_unit)}"
            lines.append(
                f"  best whole-mixture {self.measure}: {format_value(best['min_mixture'])} at "
                f"{at} (optimum at {when})"
            )
        return lines


def _cell(x: Any) -> Any:
    """A CSV cell: empty for None, floats by ``repr`` (every digit), windows as JSON text."""
    if x is None:
        return ""
    if isinstance(x, float):
        return repr(x)
    if isinstance(x, list):
        return json.dumps(x)
    return x


def write_table(path: str | Path, result: SweepResult) -> None:
    """Write the table atomically: ``.csv`` or ``.json`` (the rows under ``rows``)."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        text = json.dumps(result.to_dict(), allow_nan=False)
    else:
        text = result.to_csv()
    atomic_write(p, lambda f: f.write(text))
