"""Scene specifications: what a user writes, validated and nothing more.

A *scene* declares the components of a mixture (in segregation order), the
segregation-rate matrix ``nu[a][b]``, the dispersion probability ``d``, the
initial state and the default horizon. Specs only validate; :mod:`markovmix.compile`
turns them into plain arrays for the kernel.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .errors import MarkovmixError, Problems, SceneLoadError, cap_problems, shorten

#: Each cell of the initial state must sum to 1 within this tolerance.
CELL_SUM_TOL = 1e-9
#: Largest scene file the loader reads (bytes); a larger file is refused.
MAX_SCENE_BYTES = 50_000_000
#: Largest number of transitions a scene may give as its default horizon.
MAX_STEPS = 100_000_000


def _finite(value: float, where: str) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{where} is {value!r}; give a finite number")


def check_unique_names(components: list[Any]) -> None:
    """Raise ValueError naming the duplicates if two components share a name.

    Counting by hashing keeps this linear in the number of components (a scene may
    have tens of thousands).
    """
    counts = Counter(c.name for c in components)
    dup = sorted(n for n, k in counts.items() if k > 1)
    if dup:
        shown = ", ".join(cap_problems([repr(n) for n in dup]))
        raise ValueError(f"duplicate component names [{shown}]; give each component its own name")


def plain_values(data: Any) -> Any:
    """``data`` with numpy arrays and scalars (top-level values and list entries of a
    dict) turned into Python lists and numbers, which the strict fields accept."""
    if not isinstance(data, dict):
        return data

    def plain(v: Any) -> Any:
        if isinstance(v, (np.ndarray, np.generic)):
            return v.tolist()
        if isinstance(v, (list, tuple)) and any(isinstance(x, (np.ndarray, np.generic)) for x in v):
            return [x.tolist() if isinstance(x, (np.ndarray, np.generic)) else x for x in v]
        return v

    return {k: plain(v) for k, v in data.items()}


def segregation_matrix_problems(M: list[list[float]], components: list[Any] | None,
                                what: str, upper: float | None) -> list[str]:
    """Problems of an N x N segregation matrix (rates or velocities), one string each.

    Entries must be finite, ``>= 0`` (and ``<= upper`` when given) and zero on and below
    the diagonal: a non-zero entry ``[a][b]`` with ``a >= b`` means the components are
    listed in the wrong order.
    """
    problems = Problems()  # the first few texts, all counted: a 1000 x 1000 bad matrix
    n = len(M)
    if components is not None and n != len(components):
        k = len(components)
        problems.add(f"has {n} rows but there are {k} components; the matrix must be {k} x {k}")
    names = [c.name for c in components] if components else None
    allowed = ">= 0" if upper is None else f"in [0, {upper:g}]"
    for a, row in enumerate(M):
        if len(row) != n:
            problems.add(f"row {a} has {len(row)} entries; the matrix must be {n} x {n}")
        for b, x in enumerate(row):
            if not math.isfinite(x) or x < 0 or (upper is not None and x > upper):
                problems.add(f"[{a}][{b}] is {x!r}; give a finite {what} {allowed}")
            elif x != 0 and a >= b:
                who = f" ({names[a]} into {names[b]})" if names and max(a, b) < len(names) else ""
                problems.add(
                    f"[{a}][{b}]{who} is {x!r} but only entries above the diagonal (a < b) "
                    "may be non-zero, so the component order is wrong: list the components "
                    "from the one that sinks most to the one that rises most, "
                    "or set this entry to 0"
                )
    return problems.capped() if problems else []


class Component(BaseModel):
    """One component of the mixture."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    name: str = Field(
        min_length=1,
        max_length=200,
        description="Unique name used in outputs and data files.",
        examples=["fine"],
    )
    description: str | None = Field(default=None, description="Free text.")

    @field_validator("name")
    @classmethod
    def _name_is_printable(cls, v: str) -> str:
        if v != v.strip() or not v.isprintable() or "," in v:
            raise ValueError(
                f"component name {v!r} has leading/trailing space, a comma or an "
                "unprintable character; use a plain name such as 'fine'"
            )
        return v


#: Largest transition duration whose times stay finite up to :data:`MAX_STEPS` transitions.
_MAX_DURATION = float(np.finfo(float).max) / MAX_STEPS


class Scene(BaseModel):
    """An N-component mixing scene of the Markov chain cell model.

    Components are ordered from the one that sinks most (index 0) to the one
    that rises most (index N-1). ``segregation_rates[a][b]`` is the probability
    per transition that component ``a`` sinks into *pure* ``b``; only entries
    with ``a < b`` may be non-zero. ``initial_state[a][j]`` is the volume
    fraction of component ``a`` in cell ``j`` (cells counted from the top).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    name: str | None = Field(default=None, max_length=200, examples=["paper-ternary"])
    description: str | None = None
    references: list[str] | None = None
    components: list[Component] = Field(
        min_length=1,
        description="Components from the one that sinks most to the one that rises most.",
    )
    segregation_rates: list[list[float]] = Field(
        description="N x N matrix; entry [a][b] is the rate of a sinking into pure b "
        "per transition. Only a < b may be non-zero.",
        examples=[[[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]]],
    )
    dispersion: float = Field(
        ge=0.0,
        le=0.5,
        allow_inf_nan=False,
        description="Probability d of a symmetric transition to each neighbouring cell.",
        examples=[0.2],
    )
    initial_state: list[list[float]] = Field(
        min_length=1,
        description="N rows (components) by m columns (cells from the top); "
        f"each cell sums to 1 within {CELL_SUM_TOL:g}.",
    )
    steps: int = Field(ge=0, le=MAX_STEPS, description="Default number of transitions.")
    transition_duration: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="Physical duration of one transition (optional); results then carry time.",
    )
    time_unit: str = Field(default="s", min_length=1, max_length=20, examples=["min"])
    bed_height: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="Height of the bed (optional; a physical scene sets it); results then "
        "carry the depth of each cell's centre.",
    )
    length_unit: str | None = Field(default=None, min_length=1, max_length=20,
                                    examples=["cm"],
                                    description="Unit of bed_height (default with a bed "
                                    "height: m).")
    rule: Literal["proportional", "pairwise"] = Field(
        default="proportional",
        description="Exchange rule: 'proportional' (the paper's two-stage fill, default) or "
        "'pairwise' (each volume of a sinking into b lifts the same volume of b; "
        "docs/model.md).",
        examples=["proportional"])

    # -- field checks; each reports at its own location so that all problems
    #    of a file are reported at once -----------------------------------

    @model_validator(mode="before")
    @classmethod
    def _numpy_to_plain(cls, data: Any) -> Any:
        return plain_values(data)

    @field_validator("components")
    @classmethod
    def _unique_names(cls, v: list[Component]) -> list[Component]:
        check_unique_names(v)
        return v

    @field_validator("transition_duration")
    @classmethod
    def _duration(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v * MAX_STEPS):
            raise ValueError(
                f"transition_duration is {v!r}: the time of transition {MAX_STEPS} would "
                f"overflow to infinity; give a duration below {_MAX_DURATION:.3g} (a larger "
                "time_unit makes the number smaller)")
        return v

    @field_validator("segregation_rates")
    @classmethod
    def _rates(cls, v: list[list[float]], info: ValidationInfo) -> list[list[float]]:
        problems = segregation_matrix_problems(v, info.data.get("components"), "rate", upper=1.0)
        if problems:
            raise ValueError("; ".join(problems))
        return v

    @field_validator("initial_state")
    @classmethod
    def _state(cls, v: list[list[float]], info: ValidationInfo) -> list[list[float]]:
        problems = []
        comps = info.data.get("components")
        if comps is not None and len(v) != len(comps):
            problems.append(
                f"has {len(v)} rows but there are {len(comps)} components; "
                "give one row per component"
            )
        m = len(v[0])
        if m == 0:
            raise ValueError("rows are empty; give at least one cell")
        for a, row in enumerate(v):
            if len(row) != m:
                problems.append(f"row {a} has {len(row)} cells but row 0 has {m}; "
                                "rows must be equally long")
        if problems:
            raise ValueError("; ".join(cap_problems(problems)))
        found = Problems()
        for a, row in enumerate(v):
            for j, x in enumerate(row):
                if not math.isfinite(x):
                    found.add(f"[{a}][{j}] is {x!r}; give a finite fraction in [0, 1]")
                elif x < 0 or x > 1 + CELL_SUM_TOL:  # 1 + 5e-10 is a full cell, normalised
                    found.add(f"[{a}][{j}] is {x!r}; a volume fraction lies in [0, 1]")
        if not found:
            for j in range(m):
                s = math.fsum(row[j] for row in v)
                if abs(s - 1.0) > CELL_SUM_TOL:
                    found.add(
                        f"cell {j + 1} (column [{j}]) sums to {s!r}; the fractions of each "
                        f"cell must sum to 1 within {CELL_SUM_TOL:g}"
                    )
        if found:
            raise ValueError("; ".join(found.capped()))
        return v

    @model_validator(mode="after")
    def _geometry(self) -> Scene:
        if self.bed_height is None and self.length_unit is not None:
            raise ValueError("length_unit is only used with bed_height; give the bed height "
                             "or remove length_unit")
        return self

    # -- conveniences ------------------------------------------------------

    @property
    def n_components(self) -> int:
        return len(self.components)

    @property
    def n_cells(self) -> int:
        return len(self.initial_state[0])

    @property
    def component_names(self) -> list[str]:
        return [c.name for c in self.components]

    def to_json(self, indent: int | None = 2) -> str:
        """The scene as JSON in canonical form (unset optional fields omitted)."""
        return self.model_dump_json(indent=indent, exclude_none=True, exclude_defaults=True)

    def replace(self, **changes: Any) -> Scene:
        """A copy with ``changes`` applied, validated like a new scene.

        ``scene.replace(dispersion=0.1)`` is the safe way to make a variant:
        pydantic's ``model_copy(update=...)`` skips validation, so a variant with,
        say, a negative dispersion would run to NaN instead of being refused.

        Raises
        ------
        pydantic.ValidationError
            The changed scene is not valid (or a change names no field); every problem
            is listed.
        """
        return replace_validated(self, changes)

    def __repr__(self) -> str:
        return short_repr(self, f"cells={self.n_cells}, dispersion={self.dispersion:g}, "
                                f"steps={self.steps}")

    def _repr_html_(self) -> str:
        rows = [("components", ", ".join(self.component_names)), ("cells", str(self.n_cells)),
                ("dispersion d", f"{self.dispersion:g}"),
                ("segregation rates", "; ".join(
                    f"{a} into {b}: {self.segregation_rates[i][j]:g}"
                    for i, a in enumerate(self.component_names)
                    for j, b in enumerate(self.component_names)
                    if self.segregation_rates[i][j] != 0) or "none"),
                ("steps", str(self.steps))]
        if self.transition_duration is not None:
            rows.append(("transition duration", f"{self.transition_duration:g} {self.time_unit}"))
        if self.bed_height is not None:
            rows.append(("bed height", f"{self.bed_height:g} {self.length_unit or 'm'}"))
        return html_table(f"Scene {self.name or ''}".strip(), rows)


def replace_validated(model: BaseModel, changes: dict[str, Any]) -> Any:
    """``model`` with ``changes``, through full validation (unknown fields are errors)."""
    return type(model).model_validate({**model.model_dump(exclude_unset=True), **changes})


def short_repr(model: Any, rest: str) -> str:
    """``Scene('name', components=[...], ...)``: a line, not the whole state."""
    return (f"{type(model).__name__}({model.name!r}, components={model.component_names}, "
            f"{rest})")


def html_table(title: str, rows: list[tuple[str, str]]) -> str:
    """A small two-column HTML table for a notebook, values escaped."""
    import html

    body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
                   f"<td style='text-align:left'>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<b>{html.escape(title)}</b><table>{body}</table>"


# -- loading ---------------------------------------------------------------

_BUILTIN = "scenes"


def builtin_scenes() -> list[str]:
    """Names of the built-in scenes (``paper-ternary``, ...)."""
    files = resources.files("markovmix").joinpath(_BUILTIN).iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".json"))


def read_regular_file(path: str | Path, limit: int, *, kind: str,
                      error: type[MarkovmixError] = SceneLoadError) -> bytes:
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
            raise error(f"{shown}: file is {st.st_size} bytes, larger than the {limit} bytes "
                        f"{kind} may be")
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


def _read_source(source: str | Path) -> tuple[str, str]:
    """Return (text, label) for a built-in name or a path."""
    s = str(source)
    if isinstance(source, str) and s in builtin_scenes():
        # one segment per joinpath: importlib.resources.abc.Traversable takes only one
        # before Python 3.11
        path = resources.files("markovmix").joinpath(_BUILTIN).joinpath(s + ".json")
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
        return raw.decode("utf-8"), s
    except UnicodeDecodeError as exc:
        raise SceneLoadError(f"{s}: not UTF-8 text ({exc.reason} at byte {exc.start}); "
                             "give a JSON file") from None


def parse_json(text: str, label: str) -> Any:
    """Parse JSON text strictly (no NaN/Infinity literals), with a clear error."""

    def _no_constants(c: str) -> Any:
        raise ValueError(f"{c} is not valid JSON; give finite numbers")

    def _int(digits: str) -> int:
        if len(digits) > 100:
            raise ValueError(f"an integer of {len(digits)} digits is too long; give a plain number")
        return int(digits)

    try:
        return json.loads(text, parse_constant=_no_constants, parse_int=_int)
    except json.JSONDecodeError as exc:
        raise SceneLoadError(
            f"{label}: not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise SceneLoadError(f"{label}: not valid JSON: {exc}") from None


def load_scene(source: str | Path | dict[str, Any]) -> Scene:
    """Load and validate a scene from a built-in name, a JSON file or a dict.

    Raises
    ------
    SceneLoadError
        The file is missing, unreadable or not JSON.
    pydantic.ValidationError
        The content is not a valid scene; every problem is listed.

    A physical scene (an object with a ``height``, see :mod:`markovmix.physical`) is
    validated as a :class:`~markovmix.physical.PhysicalScene` and discretised at its
    own ``cells`` and ``dt``.
    """
    if isinstance(source, dict):
        return _validate(source)
    text, label = _read_source(source)
    data = parse_json(text, label)
    if not isinstance(data, dict):
        raise SceneLoadError(f"{label}: a scene is a JSON object {{...}}, "
                             f"got {type(data).__name__}")
    return _validate(data)


def as_scene(obj: Any) -> Scene:
    """``obj`` as a :class:`Scene`: a scene as it is, a physical scene discretised at its
    own cells and ``dt``, or a built-in name, a path or a dict loaded by :func:`load_scene`.

    Raises
    ------
    MarkovmixError
        ``obj`` is none of these (the message says what was given).
    SceneLoadError, pydantic.ValidationError
        As :func:`load_scene`.
    """
    if isinstance(obj, Scene):
        return obj
    if isinstance(obj, (str, Path, dict)):
        return load_scene(obj)
    to_scene = getattr(obj, "to_scene", None)  # PhysicalScene, without importing it here
    if callable(to_scene):
        return to_scene()
    raise MarkovmixError(
        f"scene is {type(obj).__name__} {shorten(repr(obj), 60)}; give a Scene, a built-in "
        f"scene name ({', '.join(builtin_scenes())}), a path to a scene JSON file or a dict"
    )


def as_scenes(objs: Any) -> list[Scene]:
    """A list of scenes from a sequence of what :func:`as_scene` takes (one scene alone is
    refused: iterating a name would give its letters)."""
    if isinstance(objs, (str, Path, dict, Scene)) or not hasattr(objs, "__iter__"):
        raise MarkovmixError(
            f"scenes is {type(objs).__name__}, not a list of scenes; give a list such as "
            "[scene1, scene2] (simulate runs a single scene)")
    return [as_scene(x) for x in objs]


def _validate(data: dict[str, Any]) -> Scene:
    if "height" in data:  # a physical scene (markovmix.physical)
        from .physical import PhysicalScene

        return PhysicalScene.model_validate(data).to_scene()
    return Scene.model_validate(data)
