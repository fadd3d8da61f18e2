"""What a study varies, and its points: the grid of given values, or random points in
given ranges.

A varied field is a :class:`Vary`: its name (as :func:`markovmix.scene.fields.resolve_field`
reads it) and its values, or a range. From Python, :func:`check_vary` builds them from
``{field: values}``; the command line parses ``--vary`` text into the same objects
(:mod:`markovmix.cli.parsing`). A point is ``{field: value}``: :func:`grid_points` gives
every combination of the values, :func:`sample_points` random points.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from markovmix.arguments import Seed, check_count, check_seed
from markovmix.errors import MarkovmixError, shorten
from markovmix.scene.fields import WHOLE_FIELDS, AnyScene, resolve_field

__all__ = [
    "MAX_MEMBERS",
    "Vary",
    "check_fields",
    "check_size",
    "check_vary",
    "grid_points",
    "points_for",
    "sample_points",
    "whole_range",
]

#: Largest number of members one sweep may have.
MAX_MEMBERS = 10_000_000

#: A point of a study: the value of each varied field.
Point = dict[str, float]


@dataclass(frozen=True)
class Vary:
    """A varied field: its ``name`` and its ``values``; ``span`` is ``(start, stop)`` when
    the values were given as a range (random points are then drawn in it; a grid takes the
    ``values``)."""

    name: str
    values: tuple[float, ...]
    span: tuple[float, float] | None = None


def _real(x: Any) -> bool:
    """Whether ``x`` is a real number a field can take (a bool is not)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(
        x, (bool, np.bool_)
    )


def _vary_of(name: Any, given: Any) -> Vary:
    """The :class:`Vary` of one entry ``name: given`` of a ``vary`` mapping."""
    if not isinstance(name, str):
        raise MarkovmixError(
            f"vary has the key {shorten(repr(name), 60)}; a field is named by text, "
            "e.g. 'dispersion' or 'segregation_rates[0][2]'"
        )
    if isinstance(given, (str, bytes)):
        raise MarkovmixError(
            f"vary[{name!r}] is the text {shorten(repr(given), 60)}; give the values, e.g. "
            "[0.1, 0.2] or numpy.linspace(0.1, 0.3, 5) (text such as START:STOP:COUNT is "
            "for the command line's --vary)"
        )
    if isinstance(given, tuple) and len(given) == 2 and all(_real(x) for x in given):
        lo, hi = float(given[0]), float(given[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise MarkovmixError(f"vary[{name!r}] is {given!r}; give a range of finite numbers")
        return Vary(name, (lo, hi), (lo, hi))
    flat = list(np.atleast_1d(np.asarray(given, dtype=object)).ravel())
    if any(isinstance(x, (bool, np.bool_)) for x in flat):
        raise MarkovmixError(
            f"vary[{name!r}] is {shorten(repr(given), 80)}: True and False are not "
            "values of a field; give numbers"
        )
    try:
        vals = np.array(flat, dtype=float)
    except (TypeError, ValueError):
        vals = np.array([np.nan])
    if vals.size == 0 or not np.all(np.isfinite(vals)) or not all(_real(x) for x in flat):
        raise MarkovmixError(
            f"vary[{name!r}] is {shorten(repr(given), 80)}; give a non-empty list of finite numbers"
        )
    return Vary(name, tuple(vals.tolist()))


def check_vary(vary: Any) -> list[Vary]:
    """The varied fields of a Python call: ``{field: values}``, where values are a list,
    tuple, range or array of numbers (a number alone is one value), or a ``(lo, hi)`` pair
    (with random points, a range to draw from; on a grid, its two ends); or a sequence of
    :class:`Vary`, as the command line builds them.

    Raises
    ------
    MarkovmixError
        Not such a mapping, a key that is not text, text for values, a bool, a value that
        is not a finite number, or no values.
    """
    if isinstance(vary, Mapping):
        return [_vary_of(name, given) for name, given in vary.items()]
    if isinstance(vary, (list, tuple)) and all(isinstance(v, Vary) for v in vary):
        return list(vary)
    raise MarkovmixError(
        f"vary is {shorten(repr(vary), 60)}; give {{field: values}}, e.g. "
        "{'dispersion': [0.1, 0.2]}"
    )


def check_fields(base: AnyScene, vary: Sequence[Vary]) -> None:
    """Every varied field is one ``base`` has, and no field is varied twice, under one
    name or two (``segregation_rates[0][2]`` and ``segregation_rates[fine][coarse]``):
    the second would silently override the first, under the first's label."""
    seen: dict[tuple[str, tuple[int, ...]], str] = {}
    for v in vary:
        key = resolve_field(base, v.name)
        if key in seen:
            first = seen[key]
            same = "is given twice" if first == v.name else f"and --vary {first} are one field"
            raise MarkovmixError(f"--vary {v.name} {same}; give each field once")
        seen[key] = v.name


def grid_points(vary: Sequence[Vary]) -> list[Point]:
    """Every combination of the values (the first field varies slowest)."""
    names = [v.name for v in vary]
    return [dict(zip(names, combo)) for combo in itertools.product(*[v.values for v in vary])]


def sample_points(vary: Sequence[Vary], samples: int, seed: Seed) -> list[Point]:
    """``samples`` random points: a field given as a range is uniform on it (whole numbers,
    uniform among them, for ``cells`` and ``steps``); a field given as values takes one of
    them with equal probability. The same ``seed`` gives the same points."""
    rng = check_seed(seed)
    cols: dict[str, np.ndarray] = {}
    for v in vary:
        if v.span is not None:
            lo, hi = min(v.span), max(v.span)
            if v.name.strip() in WHOLE_FIELDS:
                first, last = whole_range(v.name, lo, hi)
                cols[v.name] = rng.integers(first, last + 1, size=samples)
            else:
                cols[v.name] = rng.uniform(lo, hi, size=samples)
        else:
            cols[v.name] = np.asarray(v.values)[rng.integers(0, len(v.values), size=samples)]
    return [{k: float(c[i]) for k, c in cols.items()} for i in range(samples)]


def whole_range(name: str, lo: float, hi: float) -> tuple[int, int]:
    """The first and last whole number in ``[lo, hi]``: a range of a whole-number field
    (``cells``, ``steps``) is drawn among them, each with equal probability (rounding a
    uniform draw instead would give the two ends half the weight of the others).

    Raises
    ------
    MarkovmixError
        The range holds no whole number.
    """
    first, last = math.ceil(lo), math.floor(hi)
    if last < first:
        raise MarkovmixError(
            f"the range ({lo:g}, {hi:g}) of {name} holds no whole number; give a range "
            f"that does, e.g. ({first}, {first + 1})"
        )
    return first, last


def check_size(
    n: int, what: str = "the sweep has", fix: str = "give fewer values or --samples"
) -> None:
    """Refuse more than :data:`MAX_MEMBERS` members, before any is built."""
    if n > MAX_MEMBERS:
        raise MarkovmixError(f"{what} {n} members, more than {MAX_MEMBERS}; {fix}")


def points_for(vary: Sequence[Vary], samples: int | None, seed: Seed) -> list[Point]:
    """The grid of ``vary``, or ``samples`` random points in it.

    Raises
    ------
    MarkovmixError
        A field given twice by name, a bad ``samples`` or ``seed``, or too many members.
    """
    names = [v.name for v in vary]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MarkovmixError(f"--vary {dup[0]} is given twice; give each field once")
    if samples is not None:
        n = check_count(samples, "samples", low=1)
        check_size(n)
        return sample_points(vary, n, seed)
    check_size(math.prod(len(v.values) for v in vary))
    return grid_points(vary)
