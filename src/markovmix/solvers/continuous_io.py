"""The files and tables of a continuous-time run
(:class:`~markovmix.solvers.continuous.ContinuousResult`), in the formats of a chain run
(:mod:`markovmix.results.export`) with time in place of the transition:

- ``.json``: :meth:`ContinuousResult.to_dict` (with the chosen measure, its optima refined
  between the output times, the windows and the compromise with their times);
- ``.csv``: the tidy table ``time,component,cell[,depth],fraction`` of the states, and
  ``OUT.sigma.csv`` beside it with ``time``, each component's curve and ``mixture`` of the
  chosen measure (sigma by default; the JSON and npz name it);
- ``.npz``: numpy arrays (``time``, ``states``, ``sigma``, ``sigma_mixture``, ``measure_values``,
  ``measure_mixture``, ``depth`` ...), loadable with ``allow_pickle=False``.

Every file is written through the one atomic writer: all or nothing.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.io.atomic import atomic_write, atomic_write_many, write_json
from markovmix.io.files import optional_module
from markovmix.results.export import MAX_CSV_ROWS, check_output_path, sigma_csv_path

if TYPE_CHECKING:  # pragma: no cover
    from markovmix.measures.quality import Quality
    from markovmix.solvers.continuous import ContinuousResult

__all__ = ["check_curve_names", "to_dataframe", "to_xarray", "write_continuous"]


def check_curve_names(names: tuple[str, ...] | list[str]) -> None:
    """Component names must not clash with the other columns of the curve table."""
    clash = sorted({"time", "mixture"} & set(names))
    if clash:
        raise MarkovmixError(
            f"component name(s) {clash} clash with the columns time and mixture of the curve "
            "table; rename the component(s) or write .json or .npz"
        )


def _curves(result: ContinuousResult, quality: Quality | None) -> tuple[np.ndarray, np.ndarray]:
    if quality is None:
        return result.sigma, result.sigma_mixture
    return quality.values, quality.mixture


def to_dataframe(
    result: ContinuousResult, what: str = "sigma", quality: Quality | None = None
) -> Any:
    """The tables of :meth:`ContinuousResult.to_dataframe`."""
    pd = optional_module("pandas")
    if what in ("sigma", "measure"):
        check_curve_names(result.components)
        values, mixture = _curves(result, quality if what == "measure" else None)
        if what == "measure" and quality is None:
            raise MarkovmixError("to_dataframe('measure') needs quality=result.measure(...)")
        cols: dict[str, Any] = {"time": result.time}
        for a, n in enumerate(result.components):
            cols[n] = values[:, a]
        cols["mixture"] = mixture
        df = pd.DataFrame(cols)
        if what == "measure":
            assert quality is not None
            df.attrs["measure"] = quality.measure
    elif what == "states":
        K, N, m = result.states.shape
        t, comp, cell = np.meshgrid(np.arange(K), np.arange(N), np.arange(1, m + 1), indexing="ij")
        names = np.array(result.components, dtype=object)
        table: dict[str, Any] = {
            "time": result.time[t.ravel()],
            "component": pd.Categorical(names[comp.ravel()], categories=list(result.components)),
            "cell": cell.ravel(),
        }
        if result.depth is not None:
            table["depth"] = result.depth[cell.ravel() - 1]
        table["fraction"] = result.states.ravel()
        df = pd.DataFrame(table)
    else:
        raise MarkovmixError(f"to_dataframe: what is {what!r}; use 'sigma', 'measure' or 'states'")
    df.attrs["time_unit"] = result.time_unit
    if result.depth is not None:
        df.attrs["length_unit"] = result.length_unit
    return df


def to_xarray(result: ContinuousResult, quality: Quality | None = None) -> Any:
    """The Dataset of :meth:`ContinuousResult.to_xarray`."""
    xr = optional_module("xarray")
    m = result.cells
    coords: dict[str, Any] = {
        "time": ("time", result.time, {"units": result.time_unit}),
        "component": list(result.components),
        "cell": np.arange(1, m + 1),
    }
    if result.depth is not None:
        coords["depth"] = ("cell", result.depth, {"units": result.length_unit})
    data: dict[str, Any] = {
        "sigma": (("time", "component"), result.sigma),
        "sigma_mixture": (("time",), result.sigma_mixture),
        "states": (("time", "component", "cell"), result.states),
        "final_state": (("component", "cell"), result.final_state),
    }
    attrs: dict[str, Any] = {
        "scene": result.scene_name,
        "model": "continuous",
        "scheme": result.scheme,
        "integrator": result.integrator,
        "time_unit": result.time_unit,
    }
    if quality is not None:
        data["measure"] = (("time", "component"), quality.values)
        data["measure_mixture"] = (("time",), quality.mixture)
        attrs["measure"] = quality.measure
        attrs["optimum_time_mixture"] = result.optimum_time_of(quality)["mixture"]
    if result.depth is not None:
        attrs["length_unit"] = result.length_unit
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _write_states(f: IO[str], result: ContinuousResult) -> None:
    """``time,component,cell[,depth],fraction``, row by row (``repr`` floats)."""
    depth = result.depth
    f.write("time,component,cell," + ("depth," if depth is not None else "") + "fraction\n")
    for k, t in enumerate(result.time.tolist()):
        tt = repr(float(t))
        for a, n in enumerate(result.components):
            row = result.states[k, a].tolist()
            for j, x in enumerate(row):
                d = f"{float(depth[j])!r}," if depth is not None else ""
                f.write(f"{tt},{n},{j + 1},{d}{x!r}\n")


def _curve_text(result: ContinuousResult, quality: Quality | None) -> str:
    values, mixture = _curves(result, quality)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time", *result.components, "mixture"])
    for k, t in enumerate(result.time.tolist()):
        w.writerow([repr(float(t)), *(repr(float(x)) for x in values[k]), repr(float(mixture[k]))])
    return buf.getvalue()


def npz_arrays(result: ContinuousResult, quality: Quality | None = None) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` file (module docstring)."""
    q = result.measure() if quality is None else quality
    t = result.optimum_time_of(q)
    out: dict[str, np.ndarray] = {
        "time": result.time,
        "time_unit": np.array(result.time_unit),
        "components": np.array(result.components),
        "states": result.states,
        "final_state": result.final_state,
        "sigma": result.sigma,
        "sigma_mixture": result.sigma_mixture,
        "measure": np.array(q.measure),
        "measure_values": q.values,
        "measure_mixture": q.mixture,
        "optimum_time_mixture": np.array(t["mixture"]),
        "optimum_time_components": np.array([t["components"][n] for n in result.components]),
    }
    if result.depth is not None:
        out["depth"] = result.depth
        out["length_unit"] = np.array(result.length_unit)
    return out


def write_continuous(
    path: str | Path, result: ContinuousResult, quality: Quality | None = None
) -> list[Path]:
    """Write ``result`` in the format of the extension of ``path`` (module docstring),
    on the measure of ``quality`` (default sigma); the paths written.

    Raises
    ------
    MarkovmixError
        A path that cannot be written, a CSV of more than
        :data:`markovmix.results.export.MAX_CSV_ROWS` rows, or a component name that clashes
        with a column.
    """
    p = check_output_path(path)
    ext = p.suffix.lower()
    if ext == ".csv":
        rows = result.states.size
        if rows > MAX_CSV_ROWS:
            raise MarkovmixError(
                f"a CSV of {rows} rows is more than {MAX_CSV_ROWS}; give fewer output times "
                "or cells, or write .npz"
            )
        check_curve_names(result.components)
        text = _curve_text(result, quality)
        atomic_write_many(
            [
                (p, lambda f: _write_states(f, result), False),
                (sigma_csv_path(p), lambda f: f.write(text), False),
            ]
        )
        return [p, sigma_csv_path(p)]
    if ext == ".npz":
        arrays = npz_arrays(result, quality)
        atomic_write(p, lambda f: np.savez(f, allow_pickle=True, **arrays), binary=True)
        return [p]
    write_json(p, result.to_dict(quality))
    return [p]
