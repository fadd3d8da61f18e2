"""Writing results to files, atomically: a failed write leaves no partial file
and never clobbers a good one."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from .errors import MarkovmixError

#: Output formats by file extension.
FORMATS = (".json",)


def check_output_path(path: str | Path, formats: tuple[str, ...] = FORMATS) -> Path:
    """Fail early (before any work) if ``path`` cannot be written as a result file."""
    p = Path(path)
    if p.suffix.lower() not in formats:
        raise MarkovmixError(
            f"--output {path}: unknown extension {p.suffix!r}; use one of {', '.join(formats)}"
        )
    if p.is_dir():
        raise MarkovmixError(f"--output {path}: is a directory; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise MarkovmixError(f"--output {path}: directory {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK):
        raise MarkovmixError(f"--output {path}: directory {parent} is not writable")
    return p


def atomic_write(path: str | Path, write: Callable[[IO[Any]], None], binary: bool = False) -> None:
    """Write through ``write(fileobj)`` into a temporary file beside ``path``, then
    rename it over ``path``. On any error the temporary file is removed and an
    existing ``path`` is left as it was."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json(path: str | Path, data: Any) -> None:
    """Atomically write ``data`` as JSON (strict: NaN or infinity is an error)."""
    text = json.dumps(data, allow_nan=False)
    atomic_write(path, lambda f: f.write(text))
