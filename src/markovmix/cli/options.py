"""Option types and options shared by the subcommands of ``markovmix`` (markovmix.cli,
markovmix.cli.fit, markovmix.cli.studies): each parses one kind of value and says what is wrong
with a bad one, so that argparse exits with status 2 and that message. ``NAME=VALUE,...``
(``--spec``, ``--weights`` and the like) is :func:`parse_assignments`."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import BACKENDS
from markovmix.errors import MarkovmixError, format_validation_error, shorten
from markovmix.io.files import builtin_scenes
from markovmix.results.export import FORMATS, check_output_path
from markovmix.scene.loaders import load_any, load_scene


def count_arg(what: str, low: int = 1, high: int | None = None) -> Callable[[str], int]:
    """The type of an option that takes a whole number in ``[low, high]``; a bad value is
    refused with what to give (``what``, e.g. "a number of processes >= 1")."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a whole number; give {what}"
            ) from None
        if n < low:
            raise argparse.ArgumentTypeError(f"{n} is below {low}; give {what}")
        if high is not None and n > high:
            raise argparse.ArgumentTypeError(f"{n} is above {high}; give {what}")
        return n

    return parse


def parse_assignments(text: str, option: str) -> dict[str, float]:
    """``"fine=0.05,middle=0.08"`` -> ``{"fine": 0.05, "middle": 0.08}``.

    Component names hold none of ``, ; = [ ]`` (the scene refuses them:
    :data:`markovmix.scene.spec.NAME_SEPARATORS`), so every name can be given here. Raises
    :class:`MarkovmixError` naming ``option``, the bad item and the expected form.
    """
    out: dict[str, float] = {}
    for item in text.split(","):
        name, eq, value = item.strip().rpartition("=")
        name = name.strip()
        if not eq or not name:
            raise MarkovmixError(
                f"{option} {text!r}: item {item.strip()!r} is not NAME=VALUE; "
                f"give e.g. {option} fine=0.05,middle=0.08"
            )
        try:
            x = float(value)
        except ValueError:
            raise MarkovmixError(
                f"{option} {text!r}: {value.strip()!r} (for {name}) is not a "
                f"number; give e.g. {option} {name}=0.05"
            ) from None
        if name in out:
            raise MarkovmixError(f"{option} {text!r}: {name} is given twice; give it once")
        out[name] = x
    return out


#: ``--steps``-like options: a number of transitions.
nonneg_arg = count_arg("a number of transitions >= 0", low=0)


def substeps_arg(text: str) -> int | str:
    """``--substeps``: ``auto`` or a whole number >= 1."""
    if text == "auto":
        return "auto"
    return count_arg("a number of substeps >= 1 or 'auto'")(text)


def positive_float_arg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} is not a positive finite number")
    return x


def times_arg(text: str) -> list[float]:
    """``--times T1,T2,...``: times >= 0, comma-separated."""
    out = []
    for item in text.split(","):
        try:
            t = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {item.strip()!r} is not a number; give times such as 1,2,5"
            ) from None
        if not (t >= 0 and t < float("inf")):
            raise argparse.ArgumentTypeError(
                f"{text!r}: {item.strip()} is not a time >= 0; give times such as 1,2,5"
            )
        out.append(t)
    return out


def cells_list_arg(text: str) -> list[int]:
    """``--levels M1,M2,...``: whole numbers of cells >= 1, comma-separated."""
    out = []
    for item in text.split(","):
        try:
            m = int(item)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {item.strip()!r} is not a whole number; give cell counts such as "
                "7,14,28"
            ) from None
        if m < 1:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {m} is not a number of cells >= 1; give cell counts such as 7,14,28"
            )
        out.append(m)
    return out


#: The smallest relative tolerance an ODE solver of scipy meets (100 machine epsilons;
#: below it scipy raises it to this with a warning, so a smaller one would be ignored).
RTOL_MIN = 100 * float(np.finfo(float).eps)


def rtol_arg(text: str) -> float:
    """``--rtol``: a relative tolerance in [:data:`RTOL_MIN`, 1)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a number; give a relative tolerance such as 1e-9"
        ) from None
    if not RTOL_MIN <= x < 1:
        raise argparse.ArgumentTypeError(
            f"{text} is outside [{RTOL_MIN:.2g}, 1): below it the solver cannot meet it, "
            "above it nothing is resolved; give a relative tolerance such as 1e-9"
        )
    return x


def particles_arg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a number; give the number of particles per cell, > 1"
        ) from None
    if not (x > 1 and x < float("inf")):
        raise argparse.ArgumentTypeError(
            f"{text} is not a finite number > 1; give the number of particles per cell"
        )
    return x


def path_arg(text: str) -> str:
    """A path given on the command line; an empty one is refused, because argparse would
    otherwise take it as "not given" (no file written) or as the working directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty; give a file or directory name")
    return text


def output_file(
    path: str,
    formats: tuple[str, ...] = FORMATS,
    *,
    inputs: Sequence[str | Path] = (),
    option: str = "--output",
    stem: str = "result",
) -> Path:
    """:func:`markovmix.results.export.check_output_path`, but an existing directory is named as
    such, with a file name in it to give (``stem`` and the first of ``formats``).

    A directory has no extension, so the extension check would otherwise answer first, with
    "unknown extension ''", which sends the user looking for the wrong fix.

    Raises
    ------
    MarkovmixError
        As :func:`markovmix.results.export.check_output_path`, or ``path`` is a directory.
    """
    if os.path.isdir(path):  # False, not an error, for a name the file system refuses
        example = Path(path) / f"{stem}{formats[0]}"
        raise MarkovmixError(
            f"{option} {shorten(path, 200)}: is a directory; give a file name, "
            f"e.g. {shorten(str(example), 220)}"
        )
    return check_output_path(path, formats, inputs=inputs, option=option)


def add_backend_option(parser: argparse._ActionsContainer) -> None:
    """``--backend``, for every command that marches the chain (markovmix.engine.march)."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="the engine's backend: numba (compiled) or numpy; auto (default) "
        "takes numba for runs long enough to repay loading it",
    )


def scene_label(source: str) -> str:
    """How a message names the scene ``source``: a built-in by name, else its path."""
    return f"built-in scene {source!r}" if source in builtin_scenes() else source


def load_cli_scene(source: str, *, keep_physical: bool = False) -> Any:
    """The scene of a command: a chain scene (a physical one discretised at its cells), or
    with ``keep_physical`` as its file declares it; an invalid one is a
    :class:`MarkovmixError` that lists every problem under the scene's name."""
    try:
        return load_any(source) if keep_physical else load_scene(source)
    except ValidationError as exc:
        raise MarkovmixError(format_validation_error(exc, scene_label(source))) from None


def dpi_arg(text: str) -> float:
    """``--dpi``: a raster resolution in [10, 2400]."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; give e.g. 300") from None
    if not 10 <= x <= 2400:
        raise argparse.ArgumentTypeError(f"{text} is outside [10, 2400]; give e.g. 300")
    return x


def add_figure_options(p: Any) -> None:
    """``--style`` and ``--dpi``, the options of every command that writes a figure."""
    p.add_argument(
        "--style",
        choices=("default", "paper"),
        default="default",
        help="figure style: default (for the screen) or paper (a journal's 3.5 in column, "
        "7-8 pt fonts, text kept as text in .pdf and .svg)",
    )
    p.add_argument(
        "--dpi",
        type=dpi_arg,
        default=None,
        metavar="D",
        help="resolution of a .png figure in dots per inch (default 100; 300 in the paper "
        "style); .pdf and .svg are vector",
    )


def figure_dpi(args: Any) -> float:
    """The ``--dpi`` given, or the style's default (300 for paper, 100 otherwise)."""
    if args.dpi is not None:
        return float(args.dpi)
    return 300.0 if args.style == "paper" else 100.0
