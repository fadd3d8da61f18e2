"""Option types and options shared by the subcommands of ``markovmix`` (markovmix.cli,
markovmix.cli._fit, markovmix.cli._sweep): each parses one kind of value and says what is wrong
with a bad one, so that argparse exits with status 2 and that message."""

from __future__ import annotations

import argparse

from markovmix._engine import BACKENDS


def substeps_arg(text: str) -> int | str:
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer or 'auto'") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} is not a positive integer; give n >= 1 or 'auto'")
    return n


def nonneg_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a non-negative integer") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{n} is negative; give a number of transitions >= 0")
    return n


def positive_float_arg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} is not a positive finite number")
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


def add_backend_option(parser: argparse.ArgumentParser) -> None:
    """``--backend``, for every command that marches the chain (markovmix._engine)."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="the engine's backend: numba (compiled) or numpy; auto (default) "
        "takes numba for runs long enough to repay loading it",
    )
