"""The file formats of a chain result, written through the one atomic writer
(:mod:`markovmix.io.atomic`): a failed write leaves no partial file and never clobbers a
good one.

Formats, chosen by the extension of the output path (:func:`write_result`):

- ``.json``: :meth:`Result.to_dict` (the keys of ``markovmix run --output``);
- ``.csv``: a tidy long table of the state history, header
  ``step,component,cell,fraction`` (component by name, cells 1..m from the
  top), with a ``time`` column after ``step`` when the scene gives a transition
  duration and a ``depth`` column after ``cell`` when it gives a bed height
  (in the scene's ``time_unit`` and ``length_unit``), and the sigma curves in a
  second file beside it, ``OUT.sigma.csv``, header
  ``step,<component names...>,mixture`` plus a last column ``time`` when the
  scene gives a transition duration;
- ``.npz``: numpy arrays (loadable with ``allow_pickle=False``).

``to_dataframe`` / ``to_xarray`` build pandas / xarray objects lazily; neither
library is needed by anything else.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.io.atomic import atomic_write, atomic_write_many, check_writable, write_json
from markovmix.io.files import optional_module

if TYPE_CHECKING:  # pragma: no cover
    from markovmix.measures.quality import Quality
    from markovmix.results.chain import Result

#: Output formats by file extension.
FORMATS = (".json", ".csv", ".npz")
#: Largest number of rows (steps+1) * N * m that a CSV state table may have.
MAX_CSV_ROWS = 10_000_000


def check_output_path(
    path: str | Path,
    formats: tuple[str, ...] = FORMATS,
    *,
    inputs: Sequence[str | Path] = (),
    option: str = "--output",
) -> Path:
    """:func:`markovmix.io.atomic.check_writable` for a result file: a ``.csv`` also
    writes its sigma table beside it (:func:`sigma_csv_path`)."""
    p = Path(path)
    beside = [(sigma_csv_path(p), "the sigma table")] if p.suffix.lower() == ".csv" else []
    return check_writable(p, formats, inputs=inputs, option=option, beside=beside)


def needs_states(path: str | Path) -> bool:
    """Whether writing ``path`` needs the state history (true for ``.csv``)."""
    return Path(path).suffix.lower() == ".csv"


def sigma_csv_path(path: str | Path) -> Path:
    """Where the sigma table of a CSV export goes: ``OUT.csv`` -> ``OUT.sigma.csv``."""
    p = Path(path)
    return p.with_name(p.stem + ".sigma" + p.suffix)


def check_csv_size(steps: int, n_components: int, cells: int) -> None:
    """Refuse (before the run) a CSV state table of more than :data:`MAX_CSV_ROWS` rows."""
    rows = (steps + 1) * n_components * cells
    if rows > MAX_CSV_ROWS:
        raise MarkovmixError(
            f"a CSV of {steps} transitions x {n_components} components x {cells} cells would "
            f"have {rows} rows, more than {MAX_CSV_ROWS}; use fewer --steps, or write .npz or "
            ".json (sigma only, unless --states)"
        )


def check_csv_names(names: tuple[str, ...] | list[str], time_column: str | None = None) -> None:
    """Component names must not clash with the other columns of the sigma table."""
    taken = {"step", "mixture"} | ({time_column} if time_column else set())
    clash = sorted(taken & set(names))
    if clash:
        raise MarkovmixError(
            f"component name(s) {clash} clash with the columns of the sigma table "
            f"({', '.join(sorted(taken))}); rename the component(s) or write .json or .npz"
        )


def _time_column(result: Result) -> str | None:
    # time is called ``time`` in every output; its unit is the scene's time_unit, which the
    # JSON, npz and xarray outputs carry alongside
    return None if result.transition_duration is None else "time"


def _grid_states(result: Result) -> np.ndarray:
    """The stored states as (steps+1, N, m, w): a chain's with one column."""
    states = result.states
    assert states is not None
    return states if states.ndim == 4 else states[..., None]


def _write_states_csv(f: IO[str], result: Result) -> None:
    """Tidy long table ``step[,time],component[,column[,position]],cell[,depth],fraction``
    (``repr`` floats: exact round trip), written step by step so that a long history is
    never one string in memory; the column (1 = the feed end) only for a grid."""
    states = _grid_states(result)
    K, N, m, w = states.shape
    grid = result.columns > 1
    timed = result.transition_duration is not None
    f.write(
        "step,"
        + ("time," if timed else "")
        + "component,"
        + ("column," if grid else "")
        + ("position," if grid and result.position is not None else "")
        + "cell,"
        + ("depth," if result.depth is not None else "")
        + "fraction\n"
    )
    # names have no comma or newline (the spec forbids them); quote one with a '"'
    names = [('"' + n.replace('"', '""') + '"') if '"' in n else n for n in result.components]
    cells = (
        [f"{j + 1}," for j in range(m)]
        if result.depth is None
        else [f"{j + 1},{float(z)!r}," for j, z in enumerate(result.depth)]
    )
    if not grid:
        cols = [""]
    elif result.position is None:
        cols = [f"{c + 1}," for c in range(w)]
    else:
        cols = [f"{c + 1},{float(x)!r}," for c, x in enumerate(result.position)]
    t = result.time
    for k in range(K):
        Sk = states[k]
        head = f"{k},{float(t[k])!r}," if t is not None else f"{k},"
        f.write(
            "".join(
                f"{head}{names[a]},{cols[c]}{cells[j]}{float(Sk[a, j, c])!r}\n"
                for a in range(N)
                for c in range(w)
                for j in range(m)
            )
        )


def _csv_text_sigma(result: Result) -> str:
    tcol = _time_column(result)
    header = ["step", *result.components, "mixture"] + ([tcol] if tcol else [])
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    t = result.time
    for k in range(result.steps + 1):
        row: list[Any] = [
            k,
            *(repr(float(x)) for x in result.sigma[k]),
            repr(float(result.sigma_mixture[k])),
        ]
        if t is not None:
            row.append(repr(float(t[k])))
        w.writerow(row)
    return buf.getvalue()


def write_csv(path: str | Path, result: Result) -> list[Path]:
    """Write the state history of ``result`` as CSV and its sigma curves beside it.

    ``path`` gets the tidy long table with header ``step,component,cell,fraction``:
    one row per transition ``k`` (0 = initial), component (by name) and cell ``j``
    (1..m from the top), with the fraction ``S_a^k[j]``; a ``time`` column
    (``k * transition_duration``) follows ``step`` when the scene gives a transition
    duration, and a ``depth`` column (the cell centre's depth) follows ``cell`` when it
    gives a bed height. ``OUT.sigma.csv`` gets one row per step: ``step``, the
    per-component ``sigma_a(k)``, the whole mixture ``sqrt(mean_a sigma_a^2)`` and,
    when the scene gives a transition duration, ``time``. Both files are written all
    or nothing.

    Returns the two paths written.

    Raises
    ------
    MarkovmixError
        ``result`` has no state history (run with ``store_states=True``), or a
        component name clashes with a sigma column.
    """
    if result.states is None:
        raise MarkovmixError(
            "a CSV export needs the state history; run simulate(..., store_states=True) "
            "(the CLI does this for .csv outputs)"
        )
    check_csv_names(result.components, _time_column(result))
    p = Path(path)
    q = sigma_csv_path(p)
    sigma_text = _csv_text_sigma(result)
    atomic_write_many(
        [
            (p, lambda f: _write_states_csv(f, result), False),
            (q, lambda f: f.write(sigma_text), False),
        ]
    )
    return [p, q]


def npz_arrays(result: Result, quality: Quality | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` export (no object arrays: ``allow_pickle=False`` loads them).

    Keys: ``scene`` (str), ``components`` (str, N), ``steps``, ``sigma`` (steps+1, N),
    ``sigma_mixture`` (steps+1,), ``final_state`` (N, m), ``optimum_mixture``,
    ``optimum_components`` (N,) (both on sigma), ``substeps``, ``cell_sum_deviation``,
    ``measure`` (str), ``measure_values`` (steps+1, N), ``measure_mixture`` (steps+1,)
    (``quality``'s measure, default sigma); ``states`` (steps+1, N, m) when stored;
    ``time`` (steps+1,), ``transition_duration`` and ``time_unit`` when the scene gives a
    transition duration; ``depth`` (m,) and ``length_unit`` when it gives a bed height;
    for a grid ``columns``, the states (steps+1, N, m, w) and ``final_state`` (N, m, w),
    and ``position`` (w,) when the scene gives its length; with flow ``outflow`` (steps, N).
    """
    q = result.measure() if quality is None else quality
    out: dict[str, np.ndarray] = {
        "scene": np.array(result.scene_name),
        "components": np.array(list(result.components), dtype=str),
        "steps": np.array(result.steps),
        "sigma": np.asarray(result.sigma, dtype=float),
        "sigma_mixture": np.asarray(result.sigma_mixture, dtype=float),
        "final_state": np.asarray(result.final_state, dtype=float),
        "optimum_mixture": np.array(result.optimum_mixture),
        "optimum_components": np.array(list(result.optimum_components.values()), dtype=np.int64),
        "substeps": np.array(result.substeps),
        "cell_sum_deviation": np.array(float(result.cell_sum_deviation)),
        "measure": np.array(q.measure),
        "measure_values": np.asarray(q.values, dtype=float),
        "measure_mixture": np.asarray(q.mixture, dtype=float),
    }
    if result.states is not None:
        out["states"] = np.asarray(result.states, dtype=float)
    if result.transition_duration is not None:
        out["time"] = np.asarray(result.time, dtype=float)
        out["transition_duration"] = np.array(float(result.transition_duration))
        out["time_unit"] = np.array(result.time_unit)
    if result.depth is not None:
        out["depth"] = np.asarray(result.depth, dtype=float)
        out["length_unit"] = np.array(result.length_unit)
    if result.columns > 1 or result.outflow is not None:
        out["columns"] = np.array(result.columns)
    if result.position is not None:
        out["position"] = np.asarray(result.position, dtype=float)
        out["length_unit"] = np.array(result.length_unit)
    if result.outflow is not None:
        out["outflow"] = np.asarray(result.outflow, dtype=float)
    return out


def write_npz(path: str | Path, result: Result, quality: Quality | None = None) -> list[Path]:
    """Atomically write :func:`npz_arrays` of ``result`` as an uncompressed ``.npz``."""
    arrays = npz_arrays(result, quality)
    p = Path(path)
    # allow_pickle is numpy's default, given so that it cannot be taken from **arrays
    atomic_write(p, lambda f: np.savez(f, allow_pickle=True, **arrays), binary=True)
    return [p]


def write_result(path: str | Path, result: Result, quality: Quality | None = None) -> list[Path]:
    """Write ``result`` in the format given by the extension of ``path``.

    ``.json``: :meth:`Result.to_dict` (with the measure, optima and spec of ``quality``,
    default sigma); ``.csv``: :func:`write_csv` (two files); ``.npz``: :func:`write_npz`
    (with the measure's curves). Returns the paths written.
    """
    p = check_output_path(path)
    ext = p.suffix.lower()
    if ext == ".csv":
        return write_csv(p, result)
    if ext == ".npz":
        return write_npz(p, result, quality)
    write_json(p, result.to_dict(quality))
    return [p]


def to_dataframe(result: Result, what: Literal["sigma", "states"] = "sigma") -> Any:
    """The result as a pandas DataFrame (pandas is imported only here).

    ``what="sigma"``: one row per step, columns ``step``, the component names,
    ``mixture`` (and ``time`` when the scene gives a transition duration).
    ``what="states"``: the tidy long table of the CSV export, columns
    ``step, component, cell, fraction``, with ``time`` and ``depth`` as in the CSV
    export (needs ``store_states=True``). ``DataFrame.attrs`` holds ``time_unit`` and
    ``length_unit`` when they apply.
    """
    pd = optional_module("pandas")
    df = _dataframe(pd, result, what)
    if result.transition_duration is not None:
        df.attrs["time_unit"] = result.time_unit
    if result.depth is not None:
        df.attrs["length_unit"] = result.length_unit
    return df


def _dataframe(pd: Any, result: Result, what: str) -> Any:
    if what == "sigma":
        check_csv_names(result.components, "time" if result.transition_duration else None)
        cols: dict[str, Any] = {"step": np.arange(result.steps + 1)}
        for a, name in enumerate(result.components):
            cols[name] = result.sigma[:, a]
        cols["mixture"] = result.sigma_mixture
        if result.transition_duration is not None:
            cols["time"] = result.time
        return pd.DataFrame(cols)
    if what == "states":
        if result.states is None:
            raise MarkovmixError(
                "to_dataframe('states') needs the state history; "
                "run simulate(..., store_states=True)"
            )
        states = _grid_states(result)  # (K, N, m, w), rows in the CSV export's order
        K, N, m, w = states.shape
        step, comp, col, cell = np.meshgrid(
            np.arange(K), np.arange(N), np.arange(1, w + 1), np.arange(1, m + 1), indexing="ij"
        )
        names = np.array(result.components, dtype=object)
        table: dict[str, Any] = {"step": step.ravel()}
        if result.transition_duration is not None:
            table["time"] = step.ravel() * result.transition_duration
        table["component"] = pd.Categorical(names[comp.ravel()], categories=list(result.components))
        if result.columns > 1:
            table["column"] = col.ravel()
            if result.position is not None:
                table["position"] = np.asarray(result.position)[col.ravel() - 1]
        table["cell"] = cell.ravel()
        if result.depth is not None:
            table["depth"] = np.asarray(result.depth)[cell.ravel() - 1]
        table["fraction"] = states.transpose(0, 1, 3, 2).ravel()
        return pd.DataFrame(table)
    raise MarkovmixError(f"to_dataframe: what is {what!r}; use 'sigma' or 'states'")


def to_xarray(result: Result) -> Any:
    """The result as an xarray Dataset (xarray is imported only here).

    Variables ``sigma`` (step, component), ``sigma_mixture`` (step),
    ``final_state`` (component, cell) and ``states`` (step, component, cell) when
    stored; coordinates ``step``, ``component`` (names), ``cell`` (1..m from the
    top), ``time`` (along step) when the scene gives a transition duration and
    ``depth`` (along cell, the cell centres) when it gives a bed height, each with its
    unit in the attribute ``units``; attributes ``scene``, ``optimum_mixture``,
    ``substeps``, ``time_unit``, ``length_unit``.
    """
    xr = optional_module("xarray")
    m = result.final_state.shape[1]
    grid = result.columns > 1
    coords: dict[str, Any] = {
        "step": np.arange(result.steps + 1),
        "component": list(result.components),
        "cell": np.arange(1, m + 1),
    }
    if grid:
        coords["column"] = np.arange(1, result.columns + 1)
        if result.position is not None:
            coords["position"] = ("column", result.position, {"units": result.length_unit})
    if result.transition_duration is not None:
        coords["time"] = ("step", result.time, {"units": result.time_unit})
    if result.depth is not None:
        coords["depth"] = ("cell", result.depth, {"units": result.length_unit})
    space = ("cell", "column") if grid else ("cell",)
    data: dict[str, Any] = {
        "sigma": (("step", "component"), result.sigma),
        "sigma_mixture": (("step",), result.sigma_mixture),
        "final_state": (("component", *space), result.final_state),
    }
    if result.states is not None:
        data["states"] = (("step", "component", *space), result.states)
    if result.outflow is not None:
        coords["outflow_step"] = np.arange(1, result.steps + 1)
        data["outflow"] = (("outflow_step", "component"), result.outflow)
    attrs: dict[str, Any] = {
        "scene": result.scene_name,
        "optimum_mixture": result.optimum_mixture,
        "substeps": result.substeps,
    }
    if result.transition_duration is not None:
        attrs["transition_duration"] = result.transition_duration
        attrs["time_unit"] = result.time_unit
    if result.depth is not None:
        attrs["length_unit"] = result.length_unit
    return xr.Dataset(data, coords=coords, attrs=attrs)
