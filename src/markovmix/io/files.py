"""Reading the files users give: built-in scene names, scene and data files, JSON.

Pure file handling with no knowledge of scene models, so that the chain's spec, the
physical scene and the loaders can all use it without importing each other.
"""

from __future__ import annotations

import json
import os
import stat
from importlib import resources
from pathlib import Path
from typing import Any

from markovmix.errors import MarkovmixError, SceneLoadError, shorten

#: Largest scene file read (50 MB: a scene of ~10^6 cells as JSON text).
MAX_SCENE_BYTES = 50_000_000

#: The package folder of the built-in scene files.
_BUILTIN = ("markovmix.scene", "builtin")


def builtin_scenes() -> list[str]:
    """Names of the built-in scenes (``paper-ternary``, ...)."""
    files = resources.files(_BUILTIN[0]).joinpath(_BUILTIN[1]).iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".json"))


def read_regular_file(
    path: str | Path, limit: int, *, kind: str, error: type[MarkovmixError] = SceneLoadError
) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    The file is opened without blocking and checked on the open descriptor, so that a
    FIFO (which would hang), a device (``/dev/zero`` never ends) or a directory is
    refused even if it replaced a regular file after a check by name. ``kind`` names
    what the file should be in the messages ("a scene JSON file").

    Raises
    ------
    error
        Missing (``FileNotFoundError`` is raised as such for the caller to word), not a
        regular file, larger than ``limit`` bytes, or unreadable.
    """
    s = str(path)
    shown = s if len(s) <= 200 else s[:200] + "..."
    try:
        fd = os.open(s, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise
    except IsADirectoryError:
        raise error(f"{shown}: is a directory; give {kind}") from None
    except (OSError, ValueError) as exc:  # name too long, permission denied, NUL in the name
        raise error(f"{shown}: cannot open ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise error(f"{shown}: is a directory; give {kind}")
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{shown}: not a regular file; give {kind}")
        if st.st_size > limit:
            raise error(
                f"{shown}: file is {st.st_size} bytes, larger than the {limit} bytes {kind} may be"
            )
        chunks, total = [], 0
        while total <= limit:  # bounded even if the file grows while it is read
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > limit:
            raise error(f"{shown}: file is larger than the {limit} bytes {kind} may be")
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{shown}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def read_source(source: str | os.PathLike[str]) -> tuple[str, str]:
    """Return (text, label) for a built-in name or a path."""
    s = os.fspath(source)
    if isinstance(source, str) and s in builtin_scenes():
        # one segment per joinpath: importlib.resources.abc.Traversable takes only one
        # before Python 3.11
        path = resources.files(_BUILTIN[0]).joinpath(_BUILTIN[1]).joinpath(s + ".json")
        text = path.read_text("utf-8")
        return text, f"built-in scene {s!r}"
    try:
        raw = read_regular_file(s, MAX_SCENE_BYTES, kind="a scene JSON file")
    except FileNotFoundError:
        known = ", ".join(builtin_scenes())
        raise SceneLoadError(
            f"{s[:200]}: no such file, and not a built-in scene name; give a path to a scene "
            f"JSON file or one of: {known}"
        ) from None
    try:
        # a byte order mark is allowed (editors on Windows write one), as in the data files
        return raw.decode("utf-8-sig"), s
    except UnicodeDecodeError as exc:
        raise SceneLoadError(
            f"{s}: not UTF-8 text ({exc.reason} at byte {exc.start}); give a JSON file"
        ) from None


def parse_json(text: str, label: str) -> Any:
    """Parse JSON text strictly, with a clear error: no NaN/Infinity literals, no integer
    of more than 100 digits, and no key given twice in one object (JSON readers differ in
    which of the two they keep, and a silent choice is a wrong answer for someone; the
    measurement CSV refuses a repeated column the same way). A leading byte order mark
    is skipped.

    Raises
    ------
    SceneLoadError
        The text is not such JSON; the message names the place or the key.
    """

    def _no_constants(c: str) -> Any:
        raise ValueError(f"{c} is not valid JSON; give finite numbers")

    def _int(digits: str) -> int:
        if len(digits) > 100:
            raise ValueError(f"an integer of {len(digits)} digits is too long; give a plain number")
        return int(digits)

    def _once(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                first, then = (shorten(json.dumps(v), 40) for v in (out[key], value))
                raise SceneLoadError(
                    f"{label}: the key {shorten(json.dumps(key), 60)} appears more than once "
                    f"in one object ({first}, then {then}); keep one of each"
                )
            out[key] = value
        return out

    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        return json.loads(
            text, parse_constant=_no_constants, parse_int=_int, object_pairs_hook=_once
        )
    except json.JSONDecodeError as exc:
        raise SceneLoadError(
            f"{label}: not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise SceneLoadError(f"{label}: not valid JSON: {exc}") from None


def optional_module(module: str) -> Any:
    """The optional package ``module`` (pandas, xarray), or a clear error saying how to
    install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MarkovmixError(
            f"this needs {module}, which is not installed; pip install {module} "
            "(it is optional: markovmix itself never needs it)"
        ) from None
