"""The text of command-line options, parsed into the values the Python API takes.

``--vary FIELD=START:STOP:COUNT``, ``FIELD=START:STOP`` or ``FIELD=a,b,c``
(:func:`parse_vary`, a :class:`VaryText`, the :class:`~markovmix.studies.points.Vary` with the
form it was given in; :func:`check_vary_forms` checks the forms against ``--samples``),
``--orders a,b,c;c,b,a`` (:func:`parse_orders`) and ``--repeats K|A..B|a,b,c``
(:func:`parse_repeats`): the options of the studies (``NAME=VALUE,...`` options, which
every command may take, are :func:`markovmix.cli.options.parse_assignments`). Each
raises :class:`~markovmix.errors.MarkovmixError` naming the option, the bad text and the form
to give; the Python API never parses text.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.studies.design import MAX_REPEATS
from markovmix.studies.points import MAX_MEMBERS, Vary

__all__ = [
    "VaryText",
    "check_vary_forms",
    "parse_orders",
    "parse_repeats",
    "parse_vary",
]


@dataclass(frozen=True)
class VaryText(Vary):
    """A :class:`~markovmix.studies.points.Vary` parsed from ``--vary`` text, with its form:
    ``"grid"`` (``START:STOP:COUNT``: ``COUNT`` values), ``"range"`` (``START:STOP``: for
    random points only) or ``"values"`` (``a,b,c``), and the text itself."""

    form: str = "values"
    text: str = ""


def check_vary_forms(vary: Sequence[Vary], samples: bool) -> None:
    """The ``--vary`` forms against ``--samples``: a grid takes ``START:STOP:COUNT`` or
    ``a,b,c``; random points take ``START:STOP`` (uniform in it) or ``a,b,c`` (one of them,
    each as likely). ``COUNT`` with ``--samples`` would be ignored, and ``START:STOP`` without
    it has no values: both are refused, with the form to give.

    Raises
    ------
    MarkovmixError
        The first ``--vary`` of the wrong form.
    """
    for v in vary:
        if not isinstance(v, VaryText):
            continue
        if samples and v.form == "grid":
            lo, hi = v.span or (0.0, 0.0)
            raise MarkovmixError(
                f"--vary {v.text!r}: COUNT is for the grid, and --samples draws uniformly in "
                f"the range instead; give --vary {v.name}={lo:g}:{hi:g} (or drop --samples)"
            )
        if not samples and v.form == "range":
            lo, hi = v.span or (0.0, 0.0)
            raise MarkovmixError(
                f"--vary {v.text!r}: START:STOP is a range for --samples random points; "
                f"a grid needs its number of values, e.g. --vary {v.name}={lo:g}:{hi:g}:5 "
                "(or add --samples N)"
            )


def _number(text: str, name: str) -> float:
    """A finite number of ``--vary name``."""
    try:
        x = float(text)
    except ValueError:
        raise MarkovmixError(
            f"--vary {name}: {text.strip()!r} is not a number; give e.g. "
            f"{name}=0.1:0.3:5 or {name}=0.1,0.2,0.3"
        ) from None
    if not math.isfinite(x):
        raise MarkovmixError(f"--vary {name}: {text.strip()} is not a finite number")
    return x


def _range(text: str, name: str, parts: list[str]) -> VaryText:
    """``START:STOP:COUNT`` of ``--vary text``: ``COUNT`` evenly spaced values, both ends
    included; ``START:STOP``: the range itself, for random points."""
    if len(parts) not in (2, 3):
        raise MarkovmixError(
            f"--vary {text!r}: a range is START:STOP:COUNT (a grid of COUNT values) or "
            f"START:STOP (with --samples); give e.g. {name}=0.1:0.3:5"
        )
    lo, hi = _number(parts[0], name), _number(parts[1], name)
    if len(parts) == 2:
        if lo == hi:
            raise MarkovmixError(
                f"--vary {text!r}: the range {lo:g}:{hi:g} is empty; give START < STOP, "
                f"or the one value as {name}={lo:g}"
            )
        return VaryText(name, (lo, hi), (lo, hi), form="range", text=text)
    try:
        x = float(parts[2])  # 1e3 is a whole number too
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x.is_integer()):
        raise MarkovmixError(
            f"--vary {text!r}: COUNT {parts[2].strip()!r} is not a whole "
            f"number; give e.g. {name}=0.1:0.3:5"
        )
    count = int(x)
    # one value spans no range: START = STOP is the only use of COUNT 1
    least = 1 if lo == hi else 2
    if not least <= count <= MAX_MEMBERS:
        raise MarkovmixError(
            f"--vary {text!r}: COUNT is {count}; give {least} to {MAX_MEMBERS}"
            + ("" if least == 1 else f" values from {lo:g} to {hi:g}")
        )
    return VaryText(
        name, tuple(np.linspace(lo, hi, count).tolist()), (lo, hi), form="grid", text=text
    )


def parse_vary(text: str) -> VaryText:
    """``"FIELD=START:STOP:COUNT"``, ``"FIELD=START:STOP"`` or ``"FIELD=a,b,c"`` as a
    :class:`VaryText` (a range keeps its ends, for random points).

    Raises
    ------
    MarkovmixError
        Not of these forms, a value that is not a finite number, or a count out of range.
    """
    name, eq, rest = text.partition("=")
    name = name.strip()
    if not eq or not name or not rest.strip():
        raise MarkovmixError(
            f"--vary {text!r} is not FIELD=START:STOP:COUNT, FIELD=START:STOP or "
            "FIELD=a,b,c; give e.g. --vary dispersion=0.1:0.3:5"
        )
    if ":" in rest:
        return _range(text, name, rest.split(":"))
    return VaryText(name, tuple(_number(x, name) for x in rest.split(",")), text=text)


def parse_orders(text: str) -> str | list[list[str]]:
    """``--orders``: ``all``, ``heuristic``, or orders of component names from the top,
    ``"fine,middle,coarse;coarse,middle,fine"``, as :func:`markovmix.design` takes them
    (the names are checked there)."""
    if text in ("all", "heuristic"):
        return text
    return [[x.strip() for x in o.split(",")] for o in text.split(";")]


def parse_repeats(text: str) -> list[int]:
    """``--repeats``: ``3`` (1..3), ``1..4`` or ``1,2,4``.

    Raises
    ------
    MarkovmixError
        Not of these forms, a count out of ``1..MAX_REPEATS``, or an empty range.
    """
    try:
        if ".." in text:
            a, b = (int(x) for x in text.split(".."))
            ends = [a, b]
        elif "," in text:
            ends = [int(x) for x in text.split(",")]
        else:
            a, b = 1, int(text)
            ends = [b]
    except ValueError:
        raise MarkovmixError(
            f"{text!r} is not K, A..B or a,b,c (whole numbers); give e.g. 3 for 1, 2, 3"
        ) from None
    # bounds before the list is built: 10**18 repeats must be refused, not allocated
    if not ends or min(ends) < 1 or max(ends) > MAX_REPEATS:
        raise MarkovmixError(
            f"{text!r}: repeats must be whole numbers in 1..{MAX_REPEATS}; give e.g. 3 for 1, 2, 3"
        )
    ks = ends if "," in text else list(range(a, b + 1))
    if not ks:
        raise MarkovmixError(f"{text!r} is an empty range; give A..B with A <= B")
    return ks
