"""Sweeps: many variants of one scene, each a row of optima and best values.

:func:`sweep` varies numeric fields of a scene (a Cartesian grid of given values, or random
points in given ranges), runs every variant ("member") through the engine and returns a
:class:`SweepResult`, one row per member in a fixed column order:

1. one column per varied field, named as given (``dispersion``, ``segregation_rates[0][2]``);
2. ``status``: ``"ok"``, or the member's own validation or validity message;
3. ``optimum_mixture`` and ``optimum_<component>``: the transition of the optimum on the
   chosen measure (:func:`markovmix.measures.observables.optimum_details`, ``global``);
4. ``min_mixture`` and ``min_<component>``: the measure's best value there (the minimum;
   the maximum for ``lacey``, where higher is better);
5. for scenes with a transition duration, ``optimum_time_mixture`` and
   ``optimum_time_<component>``;
6. ``compromise`` (the minimax transition of :func:`markovmix.measures.observables.compromise`),
   when a spec is given.

An invalid member (a value the scene refuses, a run that leaves the validity region) is a
row with its message; it never stops the sweep.

How members run: every valid member is compiled in the calling process, members are grouped
by shape (components, cells, substeps), sorted by their own number of steps and cut into
chunks; each chunk is one call of :func:`markovmix.engine.march.march` on a batch, run to the
largest horizon in the chunk, and each member's curves are cut at its own ``steps``. The
backend is resolved once, here, and passed to every chunk, so every chunk (in this
process, a process pool or a dask cluster) runs on the same one. On the numba backend each
scene of a batch is marched by its own loop, so a member's numbers do not depend on which
members share its chunk: the table is the same, bit for bit, whichever executor ran it.
"""

from __future__ import annotations

import csv
import gc
import io
import itertools
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend
from markovmix.engine.kernel import validity_bound
from markovmix.engine.march import Observe, load_compiled, march, resolve_backend, resolve_substeps
from markovmix.errors import MarkovmixError, ValidityError, format_validation_error, shorten
from markovmix.io.atomic import atomic_write
from markovmix.io.limits import check_run
from markovmix.measures.observables import (
    HIGHER_IS_BETTER,
    NOISE,
    SEQUENTIAL,
    measure_components,
    measure_mixture,
    sigma_mixture,
    spec_ratios,
)
from markovmix.measures.quality import check_measure, check_measure_options, check_spec
from markovmix.scene.compile import Compiled, compile_scene
from markovmix.scene.loaders import as_scene, load_any
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene
from markovmix.solvers.chain import rule_notes

__all__ = [
    "Member",
    "SweepResult",
    "Vary",
    "columns",
    "executor_for",
    "grid_points",
    "load_base",
    "parse_vary",
    "sample_points",
    "sweep",
    "vary_scene",
    "write_table",
]

#: Members per task: large enough that a task's overhead (pickling, scheduling) is small
#: against its run, small enough that a few tasks keep every worker busy.
DEFAULT_CHUNK = 256
#: Largest number of members one sweep may have.
MAX_MEMBERS = 10_000_000
#: Fields that take whole numbers: a drawn or computed value is made one.
WHOLE_FIELDS = frozenset({"cells", "steps"})

Base = Any  # a Scene or a PhysicalScene

_PATH = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\[\]]+\])*)(?:\.([A-Za-z_]+))?$")


# -- what may vary ---------------------------------------------------------------------


def load_base(source: Any) -> Base:
    """The scene a sweep varies: a physical scene stays physical (so that its physical
    fields can vary), everything else is read as :func:`markovmix.scene.loaders.as_scene` reads it.

    Raises
    ------
    SceneLoadError, pydantic.ValidationError, MarkovmixError
        As :func:`markovmix.scene.loaders.load_scene`.
    """
    if isinstance(source, (Scene, PhysicalScene)):
        return source
    if isinstance(source, (str, Path, dict)):
        return load_any(source)
    return as_scene(source)


def _is_physical(base: Base) -> bool:
    return isinstance(base, PhysicalScene)


def _numeric_fields(base: Base) -> list[str]:
    if _is_physical(base):
        return [
            "height",
            "cells",
            "dispersion_coefficient",
            "segregation_velocities[a][b]",
            "initial_layers[i] (a thickness)",
            "duration",
            "dt",
            "safety",
        ]
    return [
        "dispersion",
        "segregation_rates[a][b]",
        "steps",
        "transition_duration",
        "bed_height",
        "initial_state[a][j]",
    ]


def _index(token: str, size: int, names: Sequence[str] | None, name: str) -> int:
    if names is not None and token in names:
        return list(names).index(token)
    try:
        i = int(token)
    except ValueError:
        who = f" or a component name ({', '.join(names)})" if names is not None else ""
        raise MarkovmixError(f"--vary {name}: index [{token}] is not a whole number{who}") from None
    if not 0 <= i < size:
        raise MarkovmixError(f"--vary {name}: index [{i}] is out of range; give 0 to {size - 1}")
    return i


def resolve_field(base: Base, name: str) -> tuple[str, tuple[int, ...]]:
    """See :func:`_resolve_field`; cached per scene and name (a sweep asks once per member)."""
    key = (id(base), name)
    hit = _RESOLVED.get(key)
    if hit is not None and hit[0] is base:
        return hit[1]
    out = _resolve_field(base, name)
    if len(_RESOLVED) > 1024:
        _RESOLVED.clear()
    _RESOLVED[key] = (base, out)
    return out


_RESOLVED: dict[tuple[int, str], tuple[Any, tuple[str, tuple[int, ...]]]] = {}


def _resolve_field(base: Base, name: str) -> tuple[str, tuple[int, ...]]:
    """``(field, indices)`` of a varied field such as ``segregation_rates[0][2]``,
    ``segregation_rates[fine][coarse]`` or ``initial_layers[1]`` (a layer's thickness).

    Raises
    ------
    MarkovmixError
        The field is not a numeric field of this kind of scene, or an index is out of range
        (the message lists what may vary).
    """
    what = "physical scene" if _is_physical(base) else "scene"
    listed = ", ".join(_numeric_fields(base))
    m = _PATH.match(name.strip())
    if m is None:
        raise MarkovmixError(
            f"--vary {name!r} is not a field name such as dispersion or "
            f"segregation_rates[0][2]; a {what} may vary: {listed}"
        )
    head, brackets, attr = m.group(1), m.group(2), m.group(3)
    tokens = re.findall(r"\[([^\[\]]+)\]", brackets)
    names = list(base.component_names)
    matrices = {"segregation_rates", "segregation_velocities"}
    scalars = (
        {"height", "cells", "dispersion_coefficient", "duration", "dt", "safety"}
        if _is_physical(base)
        else {"dispersion", "steps", "transition_duration", "bed_height"}
    )
    if head in scalars and not tokens and attr is None:
        return head, ()
    if head in matrices and hasattr(base, head) and len(tokens) == 2 and attr is None:
        n = len(names)
        return head, (_index(tokens[0], n, names, name), _index(tokens[1], n, names, name))
    if head == "initial_state" and not _is_physical(base) and len(tokens) == 2 and attr is None:
        return head, (
            _index(tokens[0], len(names), names, name),
            _index(tokens[1], base.cells, None, name),
        )
    if (
        head == "initial_layers"
        and _is_physical(base)
        and len(tokens) == 1
        and attr in (None, "thickness")
    ):
        layers = base.initial_layers
        if layers is None:
            raise MarkovmixError(
                f"--vary {name}: the scene gives initial_state, not "
                "initial_layers; vary the layers of a scene that has them"
            )
        return head, (_index(tokens[0], len(layers), None, name),)
    raise MarkovmixError(
        f"--vary {name!r}: not a numeric field of a {what}; a {what} may vary: {listed}"
    )


def _whole(x: float) -> Any:
    return int(x) if float(x).is_integer() and abs(x) < 2**62 else x


def vary_scene(base: Base, values: Mapping[str, float]) -> Scene:
    """The chain scene of ``base`` with the fields in ``values`` set, validated.

    A physical scene is changed in physical units and then discretised. Changing one
    layer's thickness changes the bed height by as much (the other layers stay); changing
    ``height`` scales every layer to the new height (after any thickness change).

    Raises
    ------
    pydantic.ValidationError, MarkovmixError
        The varied scene is not valid.
    """
    data = base.model_dump(exclude_unset=True)
    data = {k: v for k, v in data.items()}
    integer = {"cells", "steps"}
    height_given = False
    for name, x in values.items():
        head, idx = resolve_field(base, name)
        x = float(x)
        if head in integer:
            x = _whole(x)
        if not idx:
            data[head] = x
            height_given = height_given or head == "height"
        elif head == "initial_layers":
            layers = [
                dict(layer)
                if isinstance(layer, dict)
                else {"component": layer.component, "thickness": layer.thickness}
                for layer in data["initial_layers"]
            ]
            old = float(layers[idx[0]]["thickness"])
            layers[idx[0]]["thickness"] = x
            data["initial_layers"] = layers
            if not height_given and math.isfinite(x):
                data["height"] = float(data["height"]) + (x - old)
        else:
            matrix = [list(map(float, row)) for row in data[head]]
            matrix[idx[0]][idx[1]] = x
            data[head] = matrix
    if height_given and data.get("initial_layers") and math.isfinite(data["height"]):
        layers = [
            dict(layer)
            if isinstance(layer, dict)
            else {"component": layer.component, "thickness": layer.thickness}
            for layer in data["initial_layers"]
        ]
        total = math.fsum(float(layer["thickness"]) for layer in layers)
        data["initial_layers"] = [
            {**layer, "thickness": float(layer["thickness"]) * data["height"] / total}
            for layer in layers
        ]
    varied = type(base).model_validate(data)
    return varied.to_scene() if _is_physical(varied) else varied


# -- the points ------------------------------------------------------------------------


def _number(text: str, name: str) -> float:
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


@dataclass(frozen=True)
class Vary:
    """A varied field: its name and either explicit ``values`` or a range
    ``start:stop:count`` (``count`` evenly spaced values, both ends included)."""

    name: str
    values: tuple[float, ...]
    span: tuple[float, float] | None = None  # (start, stop) when given as a range


def parse_vary(text: str) -> Vary:
    """``"FIELD=START:STOP:COUNT"`` or ``"FIELD=a,b,c"`` as a :class:`Vary`.

    Raises
    ------
    MarkovmixError
        Not of these forms, a value that is not a finite number, or a count below 1.
    """
    name, eq, rest = text.partition("=")
    name = name.strip()
    if not eq or not name or not rest.strip():
        raise MarkovmixError(
            f"--vary {text!r} is not FIELD=START:STOP:COUNT or FIELD=a,b,c; "
            "give e.g. --vary dispersion=0.1:0.3:5"
        )
    if ":" in rest:
        parts = rest.split(":")
        if len(parts) != 3:
            raise MarkovmixError(
                f"--vary {text!r}: a range is START:STOP:COUNT (three parts); "
                f"give e.g. {name}=0.1:0.3:5"
            )
        lo, hi = _number(parts[0], name), _number(parts[1], name)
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
        return Vary(name, tuple(float(x) for x in np.linspace(lo, hi, count)), (lo, hi))
    values = tuple(_number(x, name) for x in rest.split(","))
    return Vary(name, values)


def check_fields(base: Base, vary: Sequence[Vary]) -> None:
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


def _as_vary(vary: Mapping[str, Any] | Sequence[Vary]) -> list[Vary]:
    if vary is None or isinstance(vary, (str, bytes)):
        raise MarkovmixError(
            f"vary is {vary!r}; give {{field: values}}, e.g. {{'dispersion': [0.1, 0.2]}}"
        )
    if isinstance(vary, Mapping):
        out = []
        for name, v in vary.items():
            if isinstance(v, str):
                out.append(parse_vary(f"{name}={v}"))
            elif (
                isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)
            ):
                lo, hi = float(v[0]), float(v[1])
                out.append(Vary(name, (lo, hi), (lo, hi)))
            else:
                flat = list(np.atleast_1d(np.asarray(v, dtype=object)).ravel())
                if any(isinstance(x, (bool, np.bool_)) for x in flat):
                    raise MarkovmixError(
                        f"vary[{name!r}] is {shorten(repr(v), 80)}: True and False are not "
                        "values of a field; give numbers"
                    )
                try:
                    vals = np.array(flat, dtype=float)
                except (TypeError, ValueError):
                    vals = np.array([np.nan])
                if vals.size == 0 or not np.all(np.isfinite(vals)):
                    raise MarkovmixError(
                        f"vary[{name!r}] is {shorten(repr(v), 80)}; give a "
                        "non-empty list of finite numbers"
                    )
                out.append(Vary(name, tuple(float(x) for x in vals)))
        return out
    return list(vary)


def grid_points(vary: Sequence[Vary]) -> list[dict[str, float]]:
    """Every combination of the values (the first field varies slowest)."""
    return [
        dict(zip([v.name for v in vary], combo))
        for combo in itertools.product(*[v.values for v in vary])
    ]


def sample_points(vary: Sequence[Vary], samples: int, seed: int | None) -> list[dict[str, float]]:
    """``samples`` random points: a field given as a range is uniform on it (whole numbers,
    uniform among them, for ``cells`` and ``steps``); a field given as values takes one of
    them with equal probability. The same ``seed`` gives the same points."""
    rng = np.random.default_rng(seed)
    cols: dict[str, np.ndarray] = {}
    for v in vary:
        if v.span is not None:
            lo, hi = min(v.span), max(v.span)
            if v.name.strip() in WHOLE_FIELDS:
                cols[v.name] = rng.integers(math.ceil(lo), math.floor(hi) + 1, size=samples)
            else:
                cols[v.name] = rng.uniform(lo, hi, size=samples)
        else:
            cols[v.name] = np.asarray(v.values)[rng.integers(0, len(v.values), size=samples)]
    return [{k: float(c[i]) for k, c in cols.items()} for i in range(samples)]


# -- members and the table ---------------------------------------------------------------


@dataclass
class Member:
    """One variant: its varied ``values``, the compiled scene or the ``error`` it made."""

    index: int
    values: dict[str, Any]
    compiled: Compiled | None = None
    substeps: int = 1
    error: str | None = None


def columns(
    varied: Sequence[str], components: Sequence[str], *, timed: bool, spec: bool
) -> list[str]:
    """The table's columns, in their fixed order (module docstring)."""
    cols = list(varied) + ["status", "optimum_mixture"]
    cols += [f"optimum_{n}" for n in components]
    cols += ["min_mixture"] + [f"min_{n}" for n in components]
    if timed:
        cols += ["optimum_time_mixture"] + [f"optimum_time_{n}" for n in components]
    if spec:
        cols.append("compromise")
    return cols


def check_columns(varied: Sequence[str], components: Sequence[str]) -> None:
    """No two columns of the table share a name: a component named ``mixture`` (or
    ``time_x``, beside a component ``x``) would put its cells under the whole mixture's
    column (or another's time), and every row would be wrong without a word."""
    cols = columns(varied, components, timed=True, spec=True)
    dup = sorted({c for c in cols if cols.count(c) > 1})
    if dup:
        who = sorted(n for n in components if any(c.endswith(f"_{n}") or c == n for c in dup))
        raise MarkovmixError(
            f"component name(s) {who} make the table's column(s) {dup} twice "
            "(optimum_<component>, min_<component>, optimum_time_<component> beside "
            "optimum_mixture, ...); rename the component(s) in the scene"
        )


def _message(exc: BaseException, label: str) -> str:
    if isinstance(exc, ValidationError):
        text = format_validation_error(exc, label).replace(" (scene): ", " ")
    else:
        text = str(exc)
    return " ".join(text.split())


def _fast_arrays(
    base: Base, points: Sequence[Mapping[str, Any]]
) -> tuple[Compiled, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The members of a chain scene whose varied fields are only ``dispersion`` and
    ``segregation_rates[a][b]``, as arrays for all points at once instead of one Scene
    each: ``(c0, d, nu, ok, bound)``, the base compiled and per member the arrays
    :func:`compile_scene` makes of it once validated. ``ok`` is False for a member with a
    value the scene's own validators would refuse (the full validation then gives the
    message). None when the fields are others."""
    if _is_physical(base) or not points:
        return None
    keys = list(points[0])
    where = [resolve_field(base, k) for k in keys]
    # every point has these keys and no other: as many, and each found below
    if any(head not in ("dispersion", "segregation_rates") for head, _ in where) or any(
        len(p) != len(keys) for p in points
    ):
        return None
    c0 = compile_scene(base)
    P = len(points)
    d = np.full(P, c0.d)
    nu = np.repeat(c0.nu[None], P, axis=0)
    ok = np.ones(P, dtype=bool)
    for key, (head, idx) in zip(keys, where):
        try:
            raw = [p[key] for p in points]
        except KeyError:
            return None
        # plain floats and ints (the common case, checked by type at once), or else
        # any number but a bool
        if not {type(x) for x in raw} <= {float, int} and any(
            isinstance(x, bool) or not isinstance(x, (int, float)) for x in raw
        ):
            return None
        x = np.array(raw, dtype=float)
        if head == "dispersion":
            ok &= (x >= 0) & (x <= 0.5)
            d = x
        else:
            ok &= (x >= 0) & (x <= 1) & ((idx[0] < idx[1]) | (x == 0))
            nu[:, idx[0], idx[1]] = x
    return c0, d, nu, ok, np.asarray(validity_bound(nu, d), dtype=float)


def _fast_compiled(
    base: Scene, points: Sequence[Mapping[str, Any]]
) -> list[Compiled | None] | None:
    """:func:`_fast_arrays` as one :class:`Compiled` per member (None where not ``ok``)."""
    got = _fast_arrays(base, points)
    if got is None:
        return None
    c0, d, nu, ok, bound = got
    bounds = bound.tolist()
    dl = d.tolist()
    fields = dict(c0.__dict__)
    oks = ok.tolist()
    out: list[Compiled | None] = []
    for i in range(len(points)):
        if oks[i]:
            # c0 with three fields changed, as dataclasses.replace would give it for several
            # times the cost (it runs __init__ field by field), which counts at 10^5 members
            c = object.__new__(Compiled)
            c.__dict__.update(fields, d=dl[i], nu=nu[i], bound=bounds[i])
            out.append(c)
        else:
            out.append(None)
    return out


def make_members(
    base: Base,
    points: Sequence[Mapping[str, Any]],
    build: Callable[[Mapping[str, Any]], Scene] | None = None,
    substeps: int | str = 1,
) -> list[Member]:
    """Build and compile every member; a member that cannot be built keeps its error."""
    fast = _fast_compiled(base, points) if build is None else None
    build = build or (lambda p: vary_scene(base, p))
    out = []
    for i, p in enumerate(points):
        if fast is not None and (c := fast[i]) is not None:
            try:
                out.append(Member(i, dict(p), c, resolve_substeps(c.bound, substeps)))
                continue
            except MarkovmixError:
                pass
        try:
            c = compile_scene(build(p))
            n = resolve_substeps(c.bound, substeps)
            out.append(Member(i, dict(p), c, n))
        except (ValidationError, MarkovmixError, ValueError, OverflowError) as exc:
            out.append(Member(i, dict(p), error=_message(exc, "the varied scene")))
    return out


@dataclass(frozen=True)
class _Task:
    """What one chunk needs: plain arrays, so it pickles small and the same everywhere."""

    indices: tuple[int, ...]
    state: np.ndarray  # (B, N, m)
    nu: np.ndarray  # (B, N, N)
    d: np.ndarray  # (B,)
    steps: tuple[int, ...]
    substeps: int
    names: tuple[str, ...]
    durations: tuple[float | None, ...]
    backend: Backend
    measure: str
    spec: dict[str, float] | None
    particles: float | None
    at_time: float | None
    rule: str  # the exchange rule of every member of the chunk (no default: the scene's own)
    extras: bool = True  # what a design ranks by; a sweep's table has no use for them
    # per member, whether its run is checked (validity_bound of its step's rates > 1),
    # where the sweep has the bounds already; None: the engine finds out
    check: np.ndarray | None = None


@dataclass(frozen=True)
class _Group:
    """Rows of a chunk as lists of values under one tuple of ``keys`` (a row per member
    costs a dict; the table makes one per member once, from these). ``timeless``: rows
    whose member has no transition duration, and so no ``optimum_time_*`` cells, where
    ``keys`` has them."""

    keys: tuple[str, ...]
    indices: list[int]
    values: list[list[Any]]
    extras: list[dict[str, Any]] | None = None
    timeless: frozenset[int] = frozenset()
    at_end: int = 0  # members whose mixture is best at their last transition


def global_optima(curves: np.ndarray, higher_is_better: bool = False) -> np.ndarray:
    """The ``global`` optimum of :func:`markovmix.measures.observables.optimum_details` of every
    column of ``curves`` (K, ...) at once: the first step within the noise floor
    ``NOISE (max - min)`` of the best value (a sweep needs only this, for many curves)."""
    # the steps on a contiguous last axis: numpy's reductions along axis 0 of a wide
    # array are several times slower than the copy (min, max and the first match are
    # exact, so the result is the same)
    return _first_best(np.ascontiguousarray(np.moveaxis(curves, 0, -1)), higher_is_better)


def _first_best(curves: np.ndarray, higher_is_better: bool = False) -> np.ndarray:
    """:func:`global_optima` of ``curves`` (..., K), the steps on the last axis."""
    b = -curves if higher_is_better else curves
    lo = b.min(axis=-1)
    eps = NOISE * (b.max(axis=-1) - lo)
    return np.argmax(b <= (lo + eps)[..., None], axis=-1)


def _measure_curves(sig: np.ndarray, means: np.ndarray, t: _Task) -> tuple[np.ndarray, np.ndarray]:
    """The measure's curves of a group: per component (K, G, N) and of the mixture (K, G)."""
    values = measure_components(t.measure, sig, means, t.particles)
    if t.measure == "sigma":
        return values, sigma_mixture(sig)
    # the components present differ between members
    G = sig.shape[1]
    mixture = np.stack(
        [measure_mixture(t.measure, sig[:, g], means[g], t.particles) for g in range(G)], axis=1
    )
    return values, mixture


def _evaluate(
    sig: np.ndarray, means: np.ndarray, durations: Sequence[float | None], t: _Task
) -> tuple[tuple[str, ...], list[list[Any]], list[dict[str, Any]] | None, frozenset[int], int]:
    """The rows of a group of members with the same number of steps: ``sig`` (K, G, N),
    ``means`` (G, N). Every measure is elementwise in the members, so the group is
    evaluated at once; a row holds what :func:`markovmix.measures.quality.quality` gives that
    member alone (``tests/test_sweeps.py``). Returns the keys, each member's values
    under them, its extras (when the task asks for them), the positions of members
    without a transition duration and how many members are best at their last step."""
    names = t.names
    K, G, N = sig.shape
    hib = t.measure in HIGHER_IS_BETTER
    cm = load_compiled() if t.backend == "numba" and N < SEQUENTIAL else None
    values: np.ndarray | None = None
    mixture: np.ndarray | None = None
    if cm is not None:
        # one compiled pass over the curves, the same bits as the numpy below (its sums
        # over fewer than 8 components are sequential); the evaluation in numpy took a
        # quarter of a sweep of paper-size members
        g = np.empty((G, N + 1), dtype=np.int64)
        best = np.empty((G, N + 1))
        cm.measure_optima(
            np.ascontiguousarray(sig.transpose(1, 0, 2)),
            np.ascontiguousarray(means, dtype=float),
            cm.MEASURE_CODES[t.measure],
            0.0 if t.particles is None else float(t.particles),
            hib,
            NOISE,
            g,
            best,
        )
    else:
        values, mixture = _measure_curves(sig, means, t)
        # the curves with their steps on the last axis, as global_optima would copy them
        curves = np.empty((G, N + 1, K))
        curves[:, 0] = mixture.T
        curves[:, 1:] = values.transpose(1, 2, 0)
        g = _first_best(curves, hib)  # (G, N+1)
        best = np.take_along_axis(curves, g[:, :, None], axis=2)[:, :, 0]  # (G, N+1)
    comp = ratio = None
    if t.spec is not None:
        if values is None:
            values, mixture = _measure_curves(sig, means, t)
        idx = [names.index(x) for x in t.spec]
        r = spec_ratios(values[:, :, idx], np.array(list(t.spec.values())), higher_is_better=hib)
        worst = np.max(r, axis=-1)  # (K, G)
        c = np.argmin(worst, axis=0)  # the minimax step, first on ties, as compromise()
        comp, ratio = c.tolist(), worst[c, np.arange(G)].tolist()
    keys = ["status", "optimum_mixture", *(f"optimum_{x}" for x in names)]
    keys += ["min_mixture", *(f"min_{x}" for x in names)]
    # each row is one list of plain numbers: a sweep has one per member, so this is
    # most of its Python
    ok = np.full((G, 1), "ok", dtype=object)
    parts = [ok, g.astype(object), best.astype(object)]
    timeless = frozenset([j for j, dt in enumerate(durations) if dt is None])
    if len(timeless) < G:
        keys += ["optimum_time_mixture", *(f"optimum_time_{x}" for x in names)]
        if all(type(dt) is float for dt in durations):
            # numpy products where every duration is a float: the same rounding as
            # int * float, one operation for the group
            times = (g * np.array(durations)[:, None]).astype(object)
        else:
            gl = g.tolist()
            times = np.array(
                [
                    [None] * g.shape[1] if dt is None else [x * dt for x in gl[j]]
                    for j, dt in enumerate(durations)
                ],
                dtype=object,
            )
        parts.append(times)
    if comp is not None:
        keys.append("compromise")
        parts.append(np.array(comp, dtype=object)[:, None])
    # object arrays hold Python ints and floats, the very numbers tolist() gives
    rows = np.concatenate(parts, axis=1).tolist()
    extras = None
    if t.extras:
        last = K - 1 if K > 1 else -1  # at_end: the mixture's optimum on the last of 2+ steps
        extras = []
        g0 = g[:, 0].tolist()
        for j in range(G):
            extra: dict[str, Any] = {"at_end": g0[j] == last}
            if ratio is not None:
                extra["compromise_ratio"] = ratio[j]
            if t.at_time is not None:
                if mixture is None:
                    values, mixture = _measure_curves(sig, means, t)
                dt = durations[j]
                k = round(t.at_time / (1.0 if dt is None else dt))
                extra["at_time"] = float(mixture[k, j]) if 0 <= k < K else None
            extras.append(extra)
    # members whose mixture is best at the last of 2+ transitions: it may still improve
    at_end = int(np.count_nonzero(g[:, 0] == K - 1)) if K > 1 else 0
    return tuple(keys), rows, extras, timeless, at_end


def run_task(t: _Task) -> list[_Group]:
    """Run one chunk and evaluate each member; a member that leaves the validity region
    gets its message and the chunk runs again without it (the others' numbers do not
    change: see the module docstring)."""
    keep = list(range(len(t.indices)))
    out: list[_Group] = []
    while keep:
        k = max(t.steps) if len(keep) == len(t.indices) else max(t.steps[i] for i in keep)
        try:
            run = march(
                t.state[keep],
                t.nu[keep],
                t.d[keep],
                k,
                substeps=t.substeps,
                observe=Observe(sigma=True),
                check=None if t.check is None else t.check[keep],
                backend=t.backend,
                names=t.names,
                rule=t.rule,
            )
        except ValidityError as exc:
            b = 0 if exc.batch is None else int(exc.batch)
            msg = re.sub(r"^scene \d+ of the batch, ", "", str(exc))
            out.append(_Group(("status",), [t.indices[keep[b]]], [[" ".join(msg.split())]]))
            del keep[b]
            continue
        assert run.sigma is not None
        # each run of neighbours with one horizon is evaluated as a group, through slices
        # (views) of the run; _tasks sorts a chunk by steps, so there is one run per
        # horizon (and a horizon split over several runs gives the same rows)
        whole = len(keep) == len(t.indices)  # nobody dropped: positions are members
        st = np.asarray(t.steps if whole else [t.steps[i] for i in keep])
        # the runs of equal neighbours, found at once (a chunk has a member per row)
        cuts = [0, *(np.flatnonzero(st[1:] != st[:-1]) + 1).tolist(), len(keep)]
        for j0, j1 in zip(cuts[:-1], cuts[1:]):
            steps = int(st[j0])
            members = range(j0, j1) if whole else keep[j0:j1]
            keys, rows, extras, timeless, at_end = _evaluate(
                run.sigma[: steps + 1, j0:j1],
                (t.state[j0:j1] if whole else t.state[members]).mean(axis=2),
                t.durations[j0:j1] if whole else [t.durations[i] for i in members],
                t,
            )
            who = list(t.indices[j0:j1]) if whole else [t.indices[i] for i in members]
            out.append(_Group(keys, who, rows, extras, timeless, at_end))
        break
    return out


def _group_rows(group: _Group) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(member, row)`` of each row of ``group``, its extras under ``_extra``."""
    drop = [k for k in group.keys if k.startswith("optimum_time_")]
    for j, (i, vals) in enumerate(zip(group.indices, group.values)):
        row = dict(zip(group.keys, vals))
        if j in group.timeless:
            for k in drop:
                del row[k]
        if group.extras is not None:
            row["_extra"] = group.extras[j]
        yield i, row


def _tasks(members: Sequence[Member], chunk: int, backend: Backend, **kw: Any) -> list[_Task]:
    # each member with its compiled scene (not None: members that failed to compile are left out)
    # one chunk runs one batch: members of one shape, substeps and exchange rule
    groups: dict[tuple[int, int, int, str], list[tuple[Member, Compiled]]] = {}
    for mb in members:
        if mb.compiled is not None:
            n, m = mb.compiled.state.shape
            key = (n, m, mb.substeps, mb.compiled.rule)
            groups.setdefault(key, []).append((mb, mb.compiled))
    tasks = []
    for (_n, _m, nsub, rule), pairs in sorted(groups.items()):
        # similar horizons together: a chunk runs to its longest member
        pairs = sorted(pairs, key=lambda x: (x[1].steps, x[0].index))
        for s in range(0, len(pairs), chunk):
            part = pairs[s : s + chunk]
            cs = [c for _, c in part]
            tasks.append(
                _Task(
                    indices=tuple(x.index for x, _ in part),
                    state=np.stack([c.state for c in cs]),
                    nu=np.stack([c.nu for c in cs]),
                    d=np.array([c.d for c in cs]),
                    steps=tuple(c.steps for c in cs),
                    substeps=nsub,
                    names=cs[0].names,
                    durations=tuple(c.transition_duration for c in cs),
                    backend=backend,
                    rule=rule,
                    **kw,
                )
            )
    return tasks


def resolve_sweep_backend(
    backend: Backend, members: Sequence[Member]
) -> tuple[Backend, tuple[str, ...]]:
    """The one backend every chunk of the sweep uses (its choice made once, for the whole
    sweep's work)."""
    ok = [(mb.compiled, mb.substeps) for mb in members if mb.compiled is not None]
    if not ok:
        return resolve_backend(backend, 1, 1, 1, 0)
    n, m = ok[0][0].state.shape
    work = sum(c.steps * substeps for c, substeps in ok)
    return resolve_backend(backend, 1, n, m, work)


def run_members(
    members: Sequence[Member],
    *,
    measure: str = "sigma",
    spec: Mapping[str, float] | None = None,
    particles: float | None = None,
    at_time: float | None = None,
    what: str = "members",
    executor: Executor | None = None,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> tuple[list[dict[str, Any]], Backend, tuple[str, ...]]:
    """Evaluate the members (chunked, on ``executor`` or here); rows in member order, the
    backend that ran, and notes (which call the members ``what``)."""
    if chunk < 1:
        raise MarkovmixError(f"chunk is {chunk!r}; give a number of members per task >= 1")
    name, notes = resolve_sweep_backend(backend, members)
    notes += tuple(rule_notes(mb.compiled.rule for mb in members if mb.compiled is not None))
    tasks = _tasks(
        members,
        chunk,
        name,
        measure=measure,
        spec=None if spec is None else dict(spec),
        particles=particles,
        at_time=at_time,
    )
    rows: dict[int, dict[str, Any]] = {
        mb.index: {"status": mb.error} for mb in members if mb.error is not None
    }
    at_end = 0
    for group in _run_tasks(tasks, executor, progress, len(rows)):
        rows.update(_group_rows(group))
        at_end += group.at_end
    notes += _at_end_notes(at_end, len(members), what)
    return [rows[mb.index] for mb in members], name, notes


def _at_end_notes(at_end: int, members: int, what: str = "members") -> tuple[str, ...]:
    """The note that some members are best at their last transition (none: no note)."""
    if not at_end:
        return ()
    return (
        f"{at_end} of {members} {what} have the mixture's optimum at their last "
        "transition: it may still be improving there; run longer (a larger steps or "
        "duration) to find its optimum",
    )


def _run_tasks(
    tasks: Sequence[_Task],
    executor: Executor | None,
    progress: Callable[[int], None] | None,
    done: int,
) -> Iterator[_Group]:
    """The groups of every task (on ``executor`` or here), in the order they finish;
    ``progress`` is called with ``done`` (the members already settled) and then with the
    members done after each task."""
    if progress is not None:
        progress(done)
    if executor is None:
        for t in tasks:
            yield from run_task(t)
            done += len(t.indices)
            if progress is not None:
                progress(done)
        return
    pending: set[Future[Any]] = {executor.submit(run_task, t) for t in tasks}
    try:
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                got = f.result()
                yield from got
                done += sum(len(g.indices) for g in got)
            if progress is not None:
                progress(done)
    finally:
        for f in pending:
            f.cancel()


@dataclass(frozen=True)
class SweepResult:
    """The table of a sweep: one row per member, columns in :attr:`columns` order.

    Attributes
    ----------
    columns : column names (module docstring)
    rows : one dict per member (a missing key is an empty cell: an invalid member)
    varied : the varied fields, as named
    components : component names
    measure : the measure of the optima and best values
    backend : the engine's backend that ran every chunk
    notes : what a user should know about how the sweep was made
    """

    columns: list[str]
    rows: list[dict[str, Any]]
    varied: list[str]
    components: list[str]
    measure: str
    backend: Backend
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> list[bool]:
        """Per row: whether the member ran."""
        return [r["status"] == "ok" for r in self.rows]

    def column(self, name: str) -> np.ndarray:
        """A numeric column as floats (NaN for an invalid member)."""
        if name not in self.columns:
            raise MarkovmixError(f"no column {name!r}; the columns are {self.columns}")
        if name == "status":
            raise MarkovmixError(
                "status is a column of text, not numbers; read it from rows, or use .ok"
            )
        return np.array(
            [np.nan if r.get(name) is None else r[name] for r in self.rows], dtype=float
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``columns``, ``rows`` (lists of dicts in column order), ``measure``,
        ``backend``, ``notes``."""
        return {
            "columns": list(self.columns),
            "rows": [{c: r.get(c) for c in self.columns} for r in self.rows],
            "measure": self.measure,
            "backend": self.backend,
            "notes": list(self.notes),
        }

    def to_csv(self) -> str:
        """The table as CSV text (an invalid member's numbers are empty cells)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow(
                [
                    "" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                    for c in self.columns
                ]
            )
        return buf.getvalue()

    def to_dataframe(self) -> Any:
        """The same table as a pandas DataFrame; pandas is imported only here."""
        from markovmix.io.files import optional_module

        pd = optional_module("pandas")
        return pd.DataFrame(
            [{c: r.get(c) for c in self.columns} for r in self.rows], columns=self.columns
        )

    def __repr__(self) -> str:
        bad = len(self.rows) - sum(self.ok)
        return (
            f"<SweepResult: {len(self.rows)} members ({bad} invalid), varied "
            f"{self.varied}, measure {self.measure!r}>"
        )


def write_table(path: str | Path, result: SweepResult) -> None:
    """Write the table atomically: ``.csv`` or ``.json`` (the rows under ``rows``)."""
    import json

    p = Path(path)
    if p.suffix.lower() == ".json":
        text = json.dumps(result.to_dict(), allow_nan=False)
    else:
        text = result.to_csv()
    atomic_write(p, lambda f: f.write(text))


def _check_size(n: int) -> None:
    if n > MAX_MEMBERS:
        raise MarkovmixError(
            f"the sweep has {n} members, more than {MAX_MEMBERS}; give fewer values or --samples"
        )


def points_for(
    vary: Sequence[Vary], samples: int | None, seed: int | None
) -> list[dict[str, float]]:
    """The grid of ``vary``, or ``samples`` random points in it."""
    names = [v.name for v in vary]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MarkovmixError(f"--vary {dup[0]} is given twice; give each field once")
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise MarkovmixError(f"samples is {samples!r}; give a number of points >= 1")
        _check_size(int(samples))
        return sample_points(vary, int(samples), seed)
    _check_size(math.prod(len(v.values) for v in vary))
    return grid_points(vary)


def sweep(
    scene: Any,
    vary: Mapping[str, Any] | Sequence[Vary],
    *,
    measure: str = "sigma",
    executor: Executor | None = None,
    samples: int | None = None,
    seed: int | None = None,
    spec: Mapping[str, float] | None = None,
    particles: float | None = None,
    substeps: int | str = 1,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> SweepResult:
    """Run every variant of ``scene`` over ``vary`` and tabulate optima and best values.

    Parameters
    ----------
    scene : a Scene, a PhysicalScene (its physical fields may vary), a built-in name, a path
        or a dict
    vary : ``{field: values}``: a list of values, a ``"start:stop:count"`` or ``"a,b,c"``
        string, or with ``samples`` a ``(lo, hi)`` range; fields as in
        :func:`resolve_field`
    measure : "sigma", "rsd", "intensity" or "lacey"
    executor : a :class:`concurrent.futures.Executor` to run the chunks on (a process
        pool, or a dask ``Client.get_executor()``); None: in this process
    samples, seed : instead of the grid, this many random points (:func:`sample_points`)
    spec : thresholds by component: adds the ``compromise`` column
    particles : Lacey's particles per cell, as in :meth:`markovmix.results.chain.Result.measure`
    substeps : per member, an integer or ``"auto"`` (as many as its validity needs)
    chunk : members per task
    backend : the engine's backend, resolved once for the whole sweep
    progress : called with the number of members done

    Returns
    -------
    SweepResult

    Raises
    ------
    MarkovmixError
        A field that cannot vary, a bad value list, measure or spec; never for one member
        (its row says what went wrong).
    """
    base = load_base(scene)
    check_measure(measure)
    vs = _as_vary(vary)
    if not vs:
        raise MarkovmixError(
            "vary is empty; give at least one field to vary, e.g. {'dispersion': [0.1, 0.2]}"
        )
    check_fields(base, vs)
    if seed is not None and samples is None:
        raise MarkovmixError(
            f"seed is {seed!r} but samples is not given; the seed draws random points, "
            "so give samples too (or drop the seed for the grid)"
        )
    names = list(base.component_names)
    if spec is not None:
        spec = check_spec(spec, names, "spec")
    return sweep_points(
        base,
        [v.name for v in vs],
        points_for(vs, samples, seed),
        measure=measure,
        executor=executor,
        spec=spec,
        particles=particles,
        substeps=substeps,
        chunk=chunk,
        backend=backend,
        progress=progress,
    )


def sweep_points(
    base: Base,
    varied: Sequence[str],
    points: Sequence[Mapping[str, float]],
    *,
    measure: str = "sigma",
    executor: Executor | None = None,
    spec: Mapping[str, float] | None = None,
    particles: float | None = None,
    substeps: int | str = 1,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> SweepResult:
    """The table of :func:`sweep` for explicit ``points`` (``{field: value}`` each) of the
    fields ``varied``, already checked against ``base``."""
    names = list(base.component_names)
    check_measure_options(measure, particles)
    check_columns(varied, names)
    keys = {k for p in points for k in p}
    whole = {k for k in keys if resolve_field(base, k)[0] in WHOLE_FIELDS}
    if whole:  # make_members copies every point, so the others are taken as they are
        points = [{k: _whole(x) if k in whole else x for k, x in p.items()} for p in points]
    kw: dict[str, Any] = dict(
        measure=measure, spec=None if spec is None else dict(spec), particles=particles
    )
    with _collection_paused(executor is None):
        fast = _fast_sweep(base, points, substeps, chunk, backend, kw)
        if fast is not None:
            table, used, notes, timed = _run_fast(fast, points, executor, progress)
        else:
            members = make_members(base, points, substeps=substeps)
            _check_memory(members, chunk)
            rows, used, notes = run_members(
                members,
                measure=measure,
                spec=spec,
                particles=particles,
                executor=executor,
                chunk=chunk,
                backend=backend,
                progress=progress,
            )
            timed = any(
                mb.compiled is not None and mb.compiled.transition_duration is not None
                for mb in members
            )
            table = []
            for mb, r in zip(members, rows):
                row = {**mb.values, **r}
                row.pop("_extra", None)
                table.append(row)
        timed = timed or _is_physical(base) or base.transition_duration is not None
        cols = columns(list(varied), names, timed=timed, spec=spec is not None)
    return SweepResult(
        columns=cols,
        rows=table,
        varied=list(varied),
        components=names,
        measure=measure,
        backend=used,
        notes=notes,
    )


@dataclass(frozen=True)
class _FastSweep:
    """A sweep of :func:`_fast_arrays` members: the tasks of the members built as arrays,
    and the members the arrays refused, built one by one (with their errors)."""

    tasks: list[_Task]
    slow: list[Member]
    backend: Backend
    notes: tuple[str, ...]
    timed: bool


def _fast_sweep(
    base: Base,
    points: Sequence[Mapping[str, Any]],
    substeps: int | str,
    chunk: int,
    backend: Backend,
    kw: dict[str, Any],
) -> _FastSweep | None:
    """The tasks of a sweep whose members :func:`_fast_arrays` builds, without an object
    per member: the same members, substeps, checks and backend as :func:`make_members`,
    :func:`_check_memory` and :func:`run_members` give (None: not such a sweep)."""
    if chunk < 1:
        return None  # run_members says why
    got = _fast_arrays(base, points)
    if got is None:
        return None
    c0, d, nu, ok, bound = got
    if substeps == "auto":
        if not np.all(np.isfinite(bound[ok])):
            return None
        # resolve_substeps of every member: ceil of a double is exact in numpy as in math
        nsub = np.maximum(1, np.ceil(bound * (1 - 1e-15))).astype(np.int64)
    else:
        try:
            nsub = np.full(len(points), resolve_substeps(1.0, substeps), dtype=np.int64)
        except MarkovmixError:
            return None  # every member's row carries the message: make_members writes it
    refused = np.flatnonzero(~ok).tolist()
    slow = make_members(base, [points[i] for i in refused], substeps=substeps)
    for mb, i in zip(slow, refused):
        mb.index = i
    done = np.flatnonzero(ok)
    n, m = c0.state.shape
    ready = [(mb.compiled, mb.substeps) for mb in slow if mb.compiled is not None]
    count = done.size + len(ready)
    work = c0.steps * int(nsub[done].sum()) + sum(c.steps * k for c, k in ready)
    if count:  # as _check_memory, before the backend is chosen
        steps = max([c0.steps, *(c.steps for c, _ in ready)])
        check_run(steps, n, m, batch=min(chunk, count))
    name, notes = (
        resolve_backend(backend, 1, n, m, work) if count else resolve_backend(backend, 1, 1, 1, 0)
    )
    tasks = []
    for k in np.unique(nsub[done]).tolist():
        sel = done[nsub[done] == k]
        for s in range(0, sel.size, chunk):
            part = sel[s : s + chunk]
            B = part.size
            tasks.append(
                _Task(
                    indices=tuple(part.tolist()),
                    state=np.repeat(c0.state[None], B, axis=0),
                    nu=nu[part],
                    d=d[part],
                    steps=(c0.steps,) * B,
                    substeps=int(k),
                    names=c0.names,
                    durations=(c0.transition_duration,) * B,
                    backend=name,
                    at_time=None,
                    extras=False,
                    # the engine's own test, on the same rates (with one substep
                    # they are the members' own, whose bounds are known)
                    check=bound[part] > 1.0 if k == 1 else None,
                    rule=c0.rule,
                    **kw,
                )
            )
    tasks += _tasks(slow, chunk, name, at_time=None, extras=False, **kw)
    timed = (done.size > 0 and c0.transition_duration is not None) or any(
        c.transition_duration is not None for c, _ in ready
    )
    rules = ([c0.rule] if done.size else []) + [c.rule for c, _ in ready]
    return _FastSweep(tasks, slow, name, notes + tuple(rule_notes(rules)), timed)


def _run_fast(
    fast: _FastSweep,
    points: Sequence[Mapping[str, Any]],
    executor: Executor | None,
    progress: Callable[[int], None] | None,
) -> tuple[list[dict[str, Any]], Backend, tuple[str, ...], bool]:
    """Run the tasks of :func:`_fast_sweep`; the table's rows (one dict per member, made
    once), the backend, the notes and whether any member has a transition duration."""
    table: list[Any] = [None] * len(points)
    errors = [mb for mb in fast.slow if mb.error is not None]
    for mb in errors:
        table[mb.index] = {**points[mb.index], "status": mb.error}
    at_end = 0
    for group in _run_tasks(fast.tasks, executor, progress, len(errors)):
        at_end += group.at_end
        keys = group.keys
        for i, vals in zip(group.indices, group.values):
            row = dict(points[i])
            row.update(zip(keys, vals))
            table[i] = row
        drop = [k for k in keys if k.startswith("optimum_time_")]
        for j in group.timeless if drop else ():
            for k in drop:
                del table[group.indices[j]][k]
    return table, fast.backend, fast.notes + _at_end_notes(at_end, len(points)), fast.timed


@contextmanager
def _collection_paused(pause: bool = True) -> Iterator[None]:
    """Python's cyclic garbage collector off while a sweep builds its members and rows.

    A sweep keeps several objects per member alive until it returns (the member, its
    compiled scene, its row), and none of them form cycles; with the collector on, each
    full collection walks all of them again, which took about a sixth of a sweep of 10^5
    paper-size members. On exit the collector is as it was, and collects anything left.
    ``pause=False``: leave it alone (a sweep on an executor, whose client may run for
    long in this process and make garbage of its own).
    """
    was = gc.isenabled()
    if pause:
        gc.disable()
    try:
        yield
    finally:
        if pause and was:
            gc.enable()


def _check_memory(members: Sequence[Member], chunk: int) -> None:
    """The largest chunk's sigma history must fit (checked before any run)."""
    ok = [mb for mb in members if mb.compiled is not None]
    if not ok:
        return
    longest = max(ok, key=lambda mb: mb.compiled.steps)  # type: ignore[union-attr]
    n, m = longest.compiled.state.shape  # type: ignore[union-attr]
    check_run(longest.compiled.steps, n, m, batch=min(chunk, len(ok)))  # type: ignore[union-attr]


# -- executors -------------------------------------------------------------------------


@contextmanager
def executor_for(
    workers: int | None = None, scheduler: str | None = None
) -> Iterator[Executor | None]:
    """The executor of ``--workers N`` (a process pool) or ``--scheduler ADDRESS`` (a
    dask.distributed cluster, through ``Client.get_executor()``), shut down on exit;
    ``None`` (run in this process) when neither is given.

    Raises
    ------
    MarkovmixError
        Both given, a bad number, dask.distributed not installed, an address that is not
        one (refused before connecting), or no scheduler at the address.
    """
    if workers is not None and scheduler is not None:
        raise MarkovmixError(
            "--workers and --scheduler were both given; the process pool and "
            "the dask cluster are two ways to run the chunks, so give one"
        )
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise MarkovmixError(
                "--scheduler needs dask.distributed, which is not installed; "
                "pip install 'markovmix[dask]'"
            ) from None
        from distributed.comm import registry
        from distributed.comm.addressing import parse_address

        # a Client that fails on an address it cannot parse is left half built, and its
        # __del__ then waits 20 s to close it and prints a traceback: check the form first
        try:
            scheme, loc = parse_address(scheduler)
            backend = registry.get_backend(scheme)
            try:
                backend.get_address_host_port(loc)
            except NotImplementedError:  # a scheme without a port (inproc://): its own check
                backend.get_address_host(loc)
        except (ValueError, TypeError) as exc:
            raise MarkovmixError(
                f"--scheduler {shorten(scheduler, 200)}: not an address "
                f"({shorten(str(exc), 200)}); give the address of a running dask "
                "scheduler as tcp://HOST:PORT or HOST:PORT, e.g. tcp://127.0.0.1:8786"
            ) from None
        try:
            client = Client(scheduler, timeout=10, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise MarkovmixError(
                f"--scheduler {shorten(scheduler, 200)}: cannot connect "
                f"({type(exc).__name__}: {shorten(str(exc), 200)}); give the "
                "address of a running dask scheduler, e.g. "
                "tcp://127.0.0.1:8786"
            ) from None
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if workers is None:
        yield None
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise MarkovmixError(f"--workers is {workers!r}; give a number of processes >= 1")
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # a fresh interpreter per worker: forking a process that has numba's threads running
    # can deadlock the child
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        yield pool
    finally:
        pool.shutdown(cancel_futures=True)
