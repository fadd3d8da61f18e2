"""Writing results to files, atomically: a failed write leaves no partial file
and never clobbers a good one.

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

import errno
import json
import os
import signal
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

import numpy as np

from markovmix.errors import MarkovmixError, shorten

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: renames go ahead unlocked
    fcntl = None  # type: ignore[assignment]

if TYPE_CHECKING:  # pragma: no cover
    from markovmix.measures.quality import Quality
    from markovmix.results.chain import Result

#: Output formats by file extension.
FORMATS = (".json", ".csv", ".npz")
#: Largest number of rows (steps+1) * N * m that a CSV state table may have.
MAX_CSV_ROWS = 10_000_000


def _same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file (by inode when both exist, else by resolved path)."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        pass
    try:
        return os.path.realpath(a) == os.path.realpath(b)
    except (OSError, ValueError):
        return False


def refuse_inputs(
    outputs: Sequence[str | Path], inputs: Sequence[str | Path], option: str = "--output"
) -> None:
    """Refuse an output that is one of the command's input files: writing it would destroy
    the input (a scene or a measurement file) before anyone noticed."""
    for out in outputs:
        for inp in inputs:
            if inp is not None and _same_file(out, inp):
                raise MarkovmixError(
                    f"{option} {out}: is the input file {inp}; writing it would replace the "
                    "input, so give another output name"
                )


def check_output_path(
    path: str | Path,
    formats: tuple[str, ...] = FORMATS,
    *,
    inputs: Sequence[str | Path] = (),
    option: str = "--output",
) -> Path:
    """Fail early (before any work) if ``path`` cannot be written as a result file.

    The extension must be one of ``formats`` (the format follows it), the directory must
    exist and be writable, and neither ``path`` nor a file written beside it may be one of
    ``inputs``.
    """
    p = Path(path)
    shown = shorten(str(path), 200)
    if p.suffix.lower() not in formats:
        raise MarkovmixError(
            f"{option} {shown}: unknown extension {shorten(p.suffix, 40)!r}; use one of "
            f"{', '.join(formats)}"
        )
    parent = p.parent if str(p.parent) else Path(".")
    try:
        if not os.path.isdir(parent):
            where = shorten(str(parent), 200)
            why = (
                f"{where} is not a directory"
                if os.path.lexists(parent)
                else f"directory {where} does not exist; create it first"
            )
            raise MarkovmixError(f"{option} {shown}: {why}")
        mode = os.stat(p).st_mode  # a name the file system refuses fails here, not after the run
        if stat.S_ISDIR(mode):
            raise MarkovmixError(f"{option} {shown}: is a directory; give a file name")
        if not stat.S_ISREG(mode):  # renaming over a device or FIFO would replace it
            raise MarkovmixError(
                f"{option} {shown}: exists and is not a regular file; give the name of a file"
            )
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:  # name too long, NUL byte, permission denied on a parent
        raise MarkovmixError(
            f"{option} {shown}: cannot write there ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    if not os.access(parent, os.W_OK):
        raise MarkovmixError(
            f"{option} {shown}: directory {shorten(str(parent), 200)} is not writable"
        )
    targets = [p]
    if p.suffix.lower() == ".csv":
        q = sigma_csv_path(p)
        if q.is_dir():
            raise MarkovmixError(
                f"{option} {shown}: the sigma table goes to {q}, which is a directory"
            )
        targets.append(q)
    refuse_inputs(targets, inputs, option)
    return p


def needs_states(path: str | Path) -> bool:
    """Whether writing ``path`` needs the state history (true for ``.csv``)."""
    return Path(path).suffix.lower() == ".csv"


def sigma_csv_path(path: str | Path) -> Path:
    """Where the sigma table of a CSV export goes: ``OUT.csv`` -> ``OUT.sigma.csv``."""
    p = Path(path)
    return p.with_name(p.stem + ".sigma" + p.suffix)


def check_csv_size(steps: int, n_components: int, n_cells: int) -> None:
    """Refuse (before the run) a CSV state table of more than :data:`MAX_CSV_ROWS` rows."""
    rows = (steps + 1) * n_components * n_cells
    if rows > MAX_CSV_ROWS:
        raise MarkovmixError(
            f"a CSV of {steps} transitions x {n_components} components x {n_cells} cells would "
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


def _file_mode(target: Path) -> int:
    """Permissions for a new file at ``target``: those of the file it replaces, else
    ``0o666`` less the umask (what ``open`` would give; ``mkstemp`` alone gives 0o600)."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _temp_prefix(target: Path) -> str:
    # cut the name: a target near the file system's name limit must still get a temporary
    return f".{target.name[:100]}."


_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP", "SIGINT") if hasattr(signal, n))


class _Interrupted(BaseException):
    """Raised by the temporary signal handlers of :func:`_signals_abort_write`."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


class _WriteSignals:
    """State of the temporary handlers (main thread only, where Python runs handlers)."""

    active = False  # the handlers are installed
    hold = 0  # inside a step that must not be cut in half
    pending: int | None = None  # a signal that came during such a step


def _on_signal(signum: int, frame: Any) -> None:
    if _WriteSignals.hold:
        _WriteSignals.pending = signum
        return
    raise _Interrupted(signum)


@contextmanager
def _signals_abort_write() -> Iterator[None]:
    """While the block runs, SIGTERM, SIGHUP and SIGINT raise :class:`_Interrupted`, so that
    the writer's cleanup removes its temporary files; afterwards the previous handlers are
    back and the signal is delivered again, to do what it would have done (end the process,
    or raise KeyboardInterrupt). An ignored signal stays ignored."""
    if not _in_main_thread() or _WriteSignals.active:  # handlers: main thread only, once
        yield
        return
    previous: dict[int, Any] = {}
    interrupted: int | None = None
    try:
        for sig in _SIGNALS:
            old = signal.getsignal(sig)
            if old in (signal.SIG_IGN, None):  # None: set outside Python; leave it alone
                continue
            previous[sig] = old
            signal.signal(sig, _on_signal)
        _WriteSignals.active = True
        yield
    except _Interrupted as exc:
        interrupted = exc.signum
    finally:
        _WriteSignals.active, _WriteSignals.hold, _WriteSignals.pending = False, 0, None
        for sig, old in previous.items():
            signal.signal(sig, old)
    if interrupted is not None:
        os.kill(os.getpid(), interrupted)  # the previous disposition acts now
        # a previous handler that returned: the write was still abandoned
        raise InterruptedError(
            errno.EINTR, f"interrupted by signal {interrupted}; the output was not written"
        )


@contextmanager
def _signals_held() -> Iterator[None]:
    """Defer SIGTERM, SIGHUP and SIGINT during a short step that must not be cut in half
    (creating and recording a temporary file, renaming a set of files); a signal that
    came meanwhile interrupts right after it."""
    if not (_in_main_thread() and _WriteSignals.active):
        yield
        return
    _WriteSignals.hold += 1
    try:
        yield
    finally:
        _WriteSignals.hold -= 1
        if not _WriteSignals.hold and _WriteSignals.pending is not None:
            signum, _WriteSignals.pending = _WriteSignals.pending, None
            raise _Interrupted(signum)


@contextmanager
def _directory_lock(directories: Sequence[Path]) -> Iterator[None]:
    """Exclusive ``flock`` on each directory, so that two processes renaming their sets of
    files into one directory cannot interleave (a CSV from one with the sigma table of the
    other). Where locking is not supported the renames go ahead unlocked."""
    fds = []
    try:
        for d in sorted({os.path.realpath(x) for x in directories}):  # one order: no deadlock
            try:
                fd = os.open(d, os.O_RDONLY)
            except OSError:
                continue
            fds.append(fd)
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX)
                except OSError:
                    pass
        yield
    finally:
        for fd in fds:
            os.close(fd)  # closing releases the lock


def atomic_write(
    path: str | Path, write: Callable[[IO[Any]], object], binary: bool = False
) -> None:
    """Write through ``write(fileobj)`` into a temporary file beside ``path``, then
    rename it over ``path`` (:func:`atomic_write_many` with one file)."""
    atomic_write_many([(Path(path), write, binary)])


def write_json(path: str | Path, data: Any) -> None:
    """Atomically write ``data`` as JSON (strict: NaN or infinity is an error)."""
    text = json.dumps(data, allow_nan=False)
    atomic_write(path, lambda f: f.write(text))


def atomic_write_many(items: Sequence[tuple[Path, Callable[[IO[Any]], object], bool]]) -> None:
    """Write one or several files, all or nothing: the one writer every output goes through.

    Each item is ``(path, write, binary)``. Every file is first written in full (and
    synced) to a temporary file beside its target; only when all succeeded are they
    renamed over the targets, with signals held back and, for several files, the target
    directories locked against another writer doing the same. On any error, and on
    SIGTERM, SIGHUP or SIGINT, the temporary files are removed and the targets are left as
    they were (then the signal takes its usual effect). Signal handlers can only be set in
    the main thread; a write from another thread is atomic but not guarded against signals.

    Raises
    ------
    OSError
        A file could not be written; ``filename`` is the target (not the temporary).
    """
    tmps: list[tuple[str, Path]] = []
    target = Path(".")
    try:
        with _signals_abort_write():
            try:
                for path, write, binary in items:
                    target = Path(path)
                    parent = target.parent if str(target.parent) else Path(".")
                    with _signals_held():
                        fd, tmp = tempfile.mkstemp(
                            prefix=_temp_prefix(target), suffix=".tmp", dir=parent
                        )
                        tmps.append((tmp, target))
                    os.chmod(tmp, _file_mode(target))
                    mode = "wb" if binary else "w"
                    kw: dict[str, Any] = {} if binary else {"encoding": "utf-8", "newline": ""}
                    with os.fdopen(fd, mode, **kw) as f:
                        write(f)
                        f.flush()
                        os.fsync(f.fileno())
                with _signals_held():
                    lock = (
                        _directory_lock([t.parent if str(t.parent) else Path(".") for _, t in tmps])
                        if len(tmps) > 1
                        else nullcontext()
                    )
                    with lock:
                        for tmp, target in tmps:
                            os.replace(tmp, target)
                    tmps.clear()
            except BaseException:
                with _signals_held():
                    for tmp, _ in tmps:
                        try:
                            os.unlink(tmp)
                        except FileNotFoundError:
                            pass
                raise
    except OSError as exc:
        if exc.errno is None or exc.filename == str(target):
            raise
        try:  # name the target the user gave, not the temporary
            named = type(exc)(exc.errno, exc.strerror, str(target))
        except Exception:  # noqa: BLE001 - a subclass with another signature: keep it as it is
            raise exc from None
        raise named from exc


def _time_column(result: Result) -> str | None:
    # time is called ``time`` in every output; its unit is the scene's time_unit, which the
    # JSON, npz and xarray outputs carry alongside
    return None if result.transition_duration is None else "time"


def _write_states_csv(f: IO[str], result: Result) -> None:
    """Tidy long table ``step[,time],component,cell[,depth],fraction`` (``repr`` floats:
    exact round trip), written step by step so that a long history is never one string in
    memory."""
    states = result.states
    assert states is not None
    K, N, m = states.shape
    timed = result.transition_duration is not None
    f.write(
        "step,"
        + ("time," if timed else "")
        + "component,cell,"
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
    t = result.time
    for k in range(K):
        Sk = states[k]
        head = f"{k},{float(t[k])!r}," if t is not None else f"{k},"
        f.write(
            "".join(
                f"{head}{names[a]},{cells[j]}{float(Sk[a, j])!r}\n"
                for a in range(N)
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
    transition duration; ``depth`` (m,) and ``length_unit`` when it gives a bed height.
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


def _optional(module: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MarkovmixError(
            f"this needs {module}, which is not installed; pip install {module} "
            "(it is optional: markovmix itself never needs it)"
        ) from None


def to_dataframe(result: Result, what: Literal["sigma", "states"] = "sigma") -> Any:
    """The result as a pandas DataFrame (pandas is imported only here).

    ``what="sigma"``: one row per step, columns ``step``, the component names,
    ``mixture`` (and ``time`` when the scene gives a transition duration).
    ``what="states"``: the tidy long table of the CSV export, columns
    ``step, component, cell, fraction``, with ``time`` and ``depth`` as in the CSV
    export (needs ``store_states=True``). ``DataFrame.attrs`` holds ``time_unit`` and
    ``length_unit`` when they apply.
    """
    pd = _optional("pandas")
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
        K, N, m = result.states.shape
        step, comp, cell = np.meshgrid(
            np.arange(K), np.arange(N), np.arange(1, m + 1), indexing="ij"
        )
        names = np.array(result.components, dtype=object)
        table: dict[str, Any] = {"step": step.ravel()}
        if result.transition_duration is not None:
            table["time"] = step.ravel() * result.transition_duration
        table["component"] = pd.Categorical(names[comp.ravel()], categories=list(result.components))
        table["cell"] = cell.ravel()
        if result.depth is not None:
            table["depth"] = np.asarray(result.depth)[cell.ravel() - 1]
        table["fraction"] = result.states.ravel()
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
    xr = _optional("xarray")
    m = result.final_state.shape[1]
    coords: dict[str, Any] = {
        "step": np.arange(result.steps + 1),
        "component": list(result.components),
        "cell": np.arange(1, m + 1),
    }
    if result.transition_duration is not None:
        coords["time"] = ("step", result.time, {"units": result.time_unit})
    if result.depth is not None:
        coords["depth"] = ("cell", result.depth, {"units": result.length_unit})
    data: dict[str, Any] = {
        "sigma": (("step", "component"), result.sigma),
        "sigma_mixture": (("step",), result.sigma_mixture),
        "final_state": (("component", "cell"), result.final_state),
    }
    if result.states is not None:
        data["states"] = (("step", "component", "cell"), result.states)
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
