"""The one writer every output goes through: all or nothing, never a partial file.

:func:`atomic_write_many` writes each file in full to a temporary file beside its target,
syncs it, and only when all succeeded renames them over the targets, with SIGTERM, SIGHUP
and SIGINT held back and the target directories locked against another writer doing the
same. On any error, and on those signals, the temporary files are removed and the targets
are left as they were. :func:`check_writable` refuses, before any work, a path that
cannot be written or that is one of the command's inputs.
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
from typing import IO, Any

from markovmix.errors import MarkovmixError, shorten

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: renames go ahead unlocked
    fcntl = None  # type: ignore[assignment]


def same_file(a: str | Path, b: str | Path) -> bool:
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
            if inp is not None and same_file(out, inp):
                raise MarkovmixError(
                    f"{option} {out}: is the input file {inp}; writing it would replace the "
                    "input, so give another output name"
                )


def check_writable(
    path: str | Path,
    formats: tuple[str, ...],
    *,
    inputs: Sequence[str | Path] = (),
    option: str = "--output",
    beside: Sequence[tuple[Path, str]] = (),
) -> Path:
    """Fail early (before any work) if ``path`` cannot be written.

    The extension must be one of ``formats`` (the format follows it), the directory must
    exist and be writable, and neither ``path`` nor a file written beside it may be one of
    ``inputs``. ``beside`` lists the other files the same write makes, each with what it
    holds (for the message when one of them is a directory).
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
    for q, what in beside:
        if q.is_dir():
            raise MarkovmixError(f"{option} {shown}: {what} goes to {q}, which is a directory")
        targets.append(q)
    refuse_inputs(targets, inputs, option)
    return p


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
    """Raised by the temporary signal handlers of :func:`interruptible`."""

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
def interruptible(abandoned: str = "the output was not written") -> Iterator[None]:
    """While the block runs, SIGTERM, SIGHUP and SIGINT raise an exception (a
    ``BaseException``, so no ``except Exception`` swallows it), so that every cleanup on
    the way out runs: the writer removes its temporary files, a process pool ends its
    workers (:func:`markovmix.studies.executors.executor_for`). Afterwards the previous
    handlers are back and the signal is delivered again, to do what it would have done (end
    the process, or raise KeyboardInterrupt). An ignored signal stays ignored.

    Only the outermost block of nested ones installs handlers (and only in the main
    thread, where Python runs them); an inner block's cleanup runs on the way out all the
    same. ``abandoned`` says what was lost, for the ``InterruptedError`` raised where a
    previous handler returned instead of ending the process.
    """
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
        raise InterruptedError(errno.EINTR, f"interrupted by signal {interrupted}; {abandoned}")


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
        with interruptible():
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
