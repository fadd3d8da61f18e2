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
6. ``compromise`` (the minimax transition of :func:`markovmix.measures.observables.compromise`),
   when a spec is given.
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
from markovmix.measures.observables import HIGHER_IS_BETTER
from markovmix.results.base import ResultBase

__all__ = ["SweepResult", "check_columns", "columns", "write_table"]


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
        cols.append("compromise")
    return cols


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
        return np.array(
            [np.nan if r.get(name) is None else r[name] for r in self.rows], dtype=float
        )

    def _own_dict(self) -> dict[str, Any]:
        """``columns``, ``rows`` (dicts in column order), ``measure``, ``backend``."""
        return {
            "columns": list(self.columns),
            "rows": [{c: r.get(c) for c in self.columns} for r in self.rows],
            "measure": self.measure,
            "backend": self.backend,
        }

    def to_csv(self) -> str:
        """The table as CSV text (an invalid member's numbers are empty cells)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow(
                [
                    "" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                    for c in self.columns
                ]
            )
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
            lines.append(
                f"  best whole-mixture {self.measure}: {best['min_mixture']:.6g} at {at} "
                f"(optimum at transition {best['optimum_mixture']})"
            )
        return lines


def write_table(path: str | Path, result: SweepResult) -> None:
    """Write the table atomically: ``.csv`` or ``.json`` (the rows under ``rows``)."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        text = json.dumps(result.to_dict(), allow_nan=False)
    else:
        text = result.to_csv()
    atomic_write(p, lambda f: f.write(text))
