"""Scene specifications: what a user writes, validated and nothing more.

A *scene* declares the components of a mixture (in segregation order), the
segregation-rate matrix ``nu[a][b]``, the dispersion probability ``d``, the
initial state and the default horizon. Specs only validate; :mod:`markovmix.scene.compile`
turns them into plain arrays for the kernel.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Discriminator, Field, Tag, ValidationInfo, field_validator, model_validator

from markovmix.errors import Problems, cap_problems
from markovmix.scene.frozen import FrozenModel, Matrix
from markovmix.scene.grid import (
    MAX_LATERAL,
    Flow,
    feed_problems,
    lateral_problem,
    profile_problems,
    sd_problems,
)
from markovmix.scene.schedule import RunStage, Stage, total_steps

if TYPE_CHECKING:  # typing.Self is Python 3.11+
    from typing_extensions import Self

#: Each cell of the initial state must sum to 1 within this tolerance.
CELL_SUM_TOL = 1e-9
#: Largest number of transitions a scene may give as its default horizon.
MAX_STEPS = 100_000_000


def check_unique_names(components: Sequence[Any]) -> None:
    """Raise ValueError naming the duplicates if two components share a name.

    Counting by hashing keeps this linear in the number of components (a scene may
    have tens of thousands).
    """
    counts = Counter(c.name for c in components)
    dup = sorted(n for n, k in counts.items() if k > 1)
    if dup:
        shown = ", ".join(cap_problems([repr(n) for n in dup]))
        raise ValueError(f"duplicate component names [{shown}]; give each component its own name")


#: The largest dispersion probability: a move to each neighbour with probability ``d``
#: leaves ``1 - 2 d >= 0`` to stay.
MAX_DISPERSION = 0.5
#: The largest segregation rate of a chain scene: a probability per transition.
MAX_RATE = 1.0


# -- the rules, on arrays ---------------------------------------------------------------
#
# Each rule of a field is one function of arrays with any batch shape in front, called by
# the field's validator below (on one scene) and by markovmix.scene.batch.compile_variants
# (on many variants at once), so that the two can never disagree.


def dispersion_ok(d: ArrayLike) -> np.ndarray:
    """Whether each ``d`` (any shape) is a dispersion probability: finite and
    ``0 <= d <= MAX_DISPERSION``."""
    x = np.asarray(d, dtype=float)
    return np.isfinite(x) & (x >= 0.0) & (x <= MAX_DISPERSION)


def segregation_entry_checks(
    x: ArrayLike, a: ArrayLike, b: ArrayLike, upper: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """The two rules of an entry ``x = M[a][b]`` of a segregation matrix (``x``, ``a`` and
    ``b`` broadcast together; a batch of matrices is ``x`` of shape ``(..., N, N)`` with
    ``a`` a column and ``b`` a row of indices).

    Returns
    -------
    (out_of_range, misplaced) : boolean arrays of the broadcast shape: entries that are
        not finite, below 0 or above ``upper`` (when given); and entries in range that are
        non-zero on or below the diagonal (``a >= b``), which means the components are
        listed in the wrong order.
    """
    v = np.asarray(x, dtype=float)
    out = ~np.isfinite(v) | (v < 0.0)
    if upper is not None:
        out |= v > upper
    misplaced = ~out & (v != 0.0) & (np.asarray(a) >= np.asarray(b))
    return out, misplaced


def segregation_checks(M: ArrayLike, upper: float | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`segregation_entry_checks` of every entry of square matrices ``M`` (..., N, N)."""
    v = np.asarray(M, dtype=float)
    n = v.shape[-1]
    return segregation_entry_checks(v, np.arange(n)[:, None], np.arange(n)[None, :], upper)


def segregation_matrix_problems(
    M: Sequence[Sequence[float]], components: Sequence[Any] | None, what: str, upper: float | None
) -> list[str]:
    """Problems of an N x N segregation matrix (rates or velocities), one string each.

    Entries must be finite, ``>= 0`` (and ``<= upper`` when given) and zero on and below
    the diagonal (:func:`segregation_entry_checks`): a non-zero entry ``[a][b]`` with
    ``a >= b`` means the components are listed in the wrong order.
    """
    problems = Problems()  # the first few texts, all counted: a 1000 x 1000 bad matrix
    n = len(M)
    if components is not None and n != len(components):
        k = len(components)
        problems.add(f"has {n} rows but there are {k} components; the matrix must be {k} x {k}")
    names = [c.name for c in components] if components else None
    allowed = ">= 0" if upper is None else f"in [0, {upper:g}]"
    square = all(len(row) == n for row in M)
    # one call on the whole matrix when it is square (the common case), else row by row
    masks = segregation_checks(M, upper) if square and n else None
    for a, row in enumerate(M):
        if len(row) != n:
            problems.add(f"row {a} has {len(row)} entries; the matrix must be {n} x {n}")
        out, misplaced = (
            (masks[0][a], masks[1][a])
            if masks is not None
            else segregation_entry_checks(row, a, np.arange(len(row)), upper)
        )
        for b in np.flatnonzero(out | misplaced).tolist():
            x = row[b]
            if out[b]:
                problems.add(f"[{a}][{b}] is {x!r}; give a finite {what} {allowed}")
            else:
                who = f" ({names[a]} into {names[b]})" if names and max(a, b) < len(names) else ""
                problems.add(
                    f"[{a}][{b}]{who} is {x!r} but only entries above the diagonal (a < b) "
                    "may be non-zero, so the component order is wrong: list the components "
                    "from the one that sinks most to the one that rises most, "
                    "or set this entry to 0"
                )
    return problems.capped() if problems else []


def dispersion_problem(d: float) -> str:
    """The message of a dispersion that :func:`dispersion_ok` refuses."""
    return (
        f"dispersion is {d!r}; d is the probability of a move to each neighbouring cell: "
        f"give a finite number with 0 <= d <= {MAX_DISPERSION:g} (in physical units, a "
        "smaller dt lowers d = D dt/dx^2)"
    )


#: Characters a component name may not hold: the command line's options separate names
#: and values by them (``--orders a,b;b,a``, ``--vary segregation_rates[a][b]=0.1,0.2``,
#: ``--spec a=0.1,b=0.2``, ``--free``, ``--bound``, ``--feed-sd``), so a name holding one
#: could not be given there.
NAME_SEPARATORS = ",;=[]"


def name_problem(v: str) -> str | None:
    """Why ``v`` cannot name a component, or None.

    A name is printable, has no leading or trailing space, holds none of
    :data:`NAME_SEPARATORS` and is not a whole number (``segregation_rates[1][2]`` reads a
    whole number as an index, so a component named ``"2"`` would be ambiguous there).
    """
    bad = sorted({c for c in v if c in NAME_SEPARATORS})
    if bad:
        return (
            f"component name {v!r} holds {' '.join(repr(c) for c in bad)}: the command "
            "line's options separate names by , ; = [ ] (--orders a,b;b,a, --vary "
            "segregation_rates[a][b]=..., --spec a=0.1), so it could not be given there; "
            "use a name without them, such as 'fine' or 'fine-sand'"
        )
    if v != v.strip() or not v.isprintable():
        return (
            f"component name {v!r} has leading/trailing space or an unprintable character; "
            "use a plain name such as 'fine'"
        )
    try:
        int(v)
    except ValueError:
        return None
    return (
        f"component name {v!r} is a whole number, which segregation_rates[a][b] and the "
        f"other indexed fields read as an index; give a name such as '{v}mm' or 'c{v}'"
    )


class Component(FrozenModel):
    """One component of the mixture."""

    name: str = Field(
        min_length=1,
        max_length=200,
        description="Unique name used in outputs, data files and command-line options: "
        "printable, no leading or trailing space, none of , ; = [ ] and not a whole number.",
        examples=["fine"],
        json_schema_extra={"pattern": r"^[^,;=\[\]\s]([^,;=\[\]]*[^,;=\[\]\s])?$"},
    )
    description: str | None = Field(default=None, description="Free text.")

    @field_validator("name")
    @classmethod
    def _name_is_usable(cls, v: str) -> str:
        problem = name_problem(v)
        if problem:
            raise ValueError(problem)
        return v


def _state_kind(v: Any) -> str:
    """Which form an initial state takes: N x m ("levels") or N x m x w ("grid")."""
    try:
        return "grid" if isinstance(v[0][0], (list, tuple)) else "levels"
    except (TypeError, IndexError, KeyError):
        return "levels"


#: An initial state: N rows (components) of m cells from the top, every column alike, or
#: N x m x w: the levels of every column, column 1 at the feed end.
InitialState = Annotated[
    Annotated[tuple[tuple[float, ...], ...], Tag("levels")]
    | Annotated[tuple[tuple[tuple[float, ...], ...], ...], Tag("grid")],
    Discriminator(_state_kind),
]


def _columns_of(v: Sequence[Any]) -> list[Any]:
    """The columns of a state in either form, each N x m (one column for N x m)."""
    if _state_kind(v) == "levels":
        return [v]
    w = len(v[0][0])
    return [
        [[cell[k] if k < len(cell) else math.nan for cell in row] for row in v] for k in range(w)
    ]


#: Largest transition duration whose times stay finite up to :data:`MAX_STEPS` transitions.
_MAX_DURATION = float(np.finfo(float).max) / MAX_STEPS


class SceneBase(FrozenModel):
    """What every scene has, chain (:class:`Scene`) or physical
    (:class:`~markovmix.scene.physical.PhysicalScene`): a name and notes, the components in
    segregation order (index 0 sinks most) and the exchange rule; validated strictly
    (no unknown fields, no coercion), frozen all the way down (lists are tuples:
    :mod:`markovmix.scene.frozen`), and changed only through :meth:`replace`."""

    name: str | None = Field(default=None, max_length=200, examples=["paper-ternary"])
    description: str | None = None
    references: tuple[str, ...] | None = None
    components: tuple[Component, ...] = Field(
        min_length=1,
        description="Components from the one that sinks most to the one that rises most.",
    )
    rule: Literal["proportional", "pairwise"] = Field(
        default="proportional",
        description="Exchange rule of the chain and of its continuum limit: 'proportional' "
        "(the paper's two-stage fill, default) or 'pairwise' (each volume of a sinking into "
        "b lifts the same volume of b; docs/model.md).",
        examples=["proportional"],
    )

    @field_validator("components")
    @classmethod
    def _unique_names(cls, v: tuple[Component, ...]) -> tuple[Component, ...]:
        check_unique_names(v)
        return v

    @property
    def n_components(self) -> int:
        return len(self.components)

    @property
    def component_names(self) -> list[str]:
        return [c.name for c in self.components]

    def replace(self, **changes: Any) -> Self:
        """A copy with ``changes`` applied, validated like a new scene.

        ``scene.replace(dispersion=0.1)`` (or, for a physical scene, ``cells=28``) is the
        safe way to make a variant: pydantic's ``model_copy(update=...)`` skips validation,
        so a variant with, say, a negative dispersion would run to NaN instead of being
        refused.

        Raises
        ------
        pydantic.ValidationError
            The changed scene is not valid (or a change names no field); every problem
            is listed.
        """
        return type(self).model_validate({**self.model_dump(exclude_unset=True), **changes})

    def _summary(self) -> str:
        """The fields that ``repr`` shows after the name and components."""
        raise NotImplementedError

    def __repr__(self) -> str:
        # a line, not the whole state
        return (
            f"{type(self).__name__}({self.name!r}, components={self.component_names}, "
            f"{self._summary()})"
        )


class Scene(SceneBase):
    """An N-component mixing scene of the Markov chain cell model.

    Components are ordered from the one that sinks most (index 0) to the one
    that rises most (index N-1). ``segregation_rates[a][b]`` is the probability
    per transition that component ``a`` sinks into *pure* ``b``; only entries
    with ``a < b`` may be non-zero. ``initial_state[a][j]`` is the volume
    fraction of component ``a`` in cell ``j`` (cells counted from the top).
    """

    segregation_rates: Matrix = Field(
        description="N x N matrix; entry [a][b] is the rate of a sinking into pure b "
        "per transition. Only a < b may be non-zero.",
        examples=[[[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]]],
    )
    dispersion: float = Field(
        description="Probability d of a symmetric transition to each neighbouring cell.",
        examples=[0.2],
        # the range is checked by dispersion_ok (the one rule for one scene and a batch)
        json_schema_extra={"minimum": 0.0, "maximum": MAX_DISPERSION},
    )
    initial_state: InitialState = Field(
        description="N rows (components) by m cells from the top, the same in every column; "
        "or N x m x w for a grid of w columns (column 1 at the feed end); "
        f"each cell sums to 1 within {CELL_SUM_TOL:g}.",
    )
    steps: int = Field(
        ge=0,
        le=MAX_STEPS,
        description="Default number of transitions (with a schedule: its total, which may "
        "be left out).",
    )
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
    length_unit: str | None = Field(
        default=None,
        min_length=1,
        max_length=20,
        examples=["cm"],
        description="Unit of bed_height (default with a bed height: m).",
    )
    columns: int = Field(
        default=1,
        ge=1,
        le=1_000_000,
        description="Columns side by side, each a chain of the scene's cells (1: the chain; "
        "docs/continuous.md).",
    )
    length: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="Axial length of the columns together (optional; a physical scene sets "
        "it): results then carry the position of each column's centre.",
    )
    lateral_dispersion: float = Field(
        default=0.0,
        description="The fraction d_h of every cell exchanged with each horizontal neighbour "
        f"per transition (0 <= d_h <= {MAX_LATERAL:g}).",
        json_schema_extra={"minimum": 0.0, "maximum": MAX_LATERAL},
    )
    flow: Flow | None = Field(
        default=None,
        description="Feed and discharge: the columns are a continuous mixer (docs/continuous.md).",
    )
    schedule: tuple[Stage, ...] | None = Field(
        default=None,
        min_length=1,
        description="Stages applied in order: {steps, and fields changed for the stage} or "
        "{invert: true}, which turns the bed upside down (docs/design.md, Schedules).",
        examples=[[{"steps": 20}, {"invert": True}, {"steps": 30, "dispersion": 0.1}]],
    )

    @model_validator(mode="before")
    @classmethod
    def _steps_of_schedule(cls, data: Any) -> Any:
        """A scheduled scene may leave out ``steps``: it is the schedule's total."""
        if isinstance(data, dict) and data.get("schedule") and "steps" not in data:
            total = total_steps(data["schedule"])
            if total is not None:
                data = {**data, "steps": total}
        return data

    # -- field checks; each reports at its own location so that all problems
    #    of a file are reported at once -----------------------------------

    @field_validator("transition_duration")
    @classmethod
    def _duration(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v * MAX_STEPS):
            raise ValueError(
                f"transition_duration is {v!r}: the time of transition {MAX_STEPS} would "
                f"overflow to infinity; give a duration below {_MAX_DURATION:.3g} (a larger "
                "time_unit makes the number smaller)"
            )
        return v

    @field_validator("dispersion")
    @classmethod
    def _dispersion(cls, v: float) -> float:
        if not dispersion_ok(v):
            raise ValueError(dispersion_problem(v))
        return v

    @field_validator("segregation_rates")
    @classmethod
    def _rates(cls, v: Matrix, info: ValidationInfo) -> Matrix:
        problems = segregation_matrix_problems(
            v, info.data.get("components"), "rate", upper=MAX_RATE
        )
        if problems:
            raise ValueError("; ".join(problems))
        return v

    @field_validator("lateral_dispersion")
    @classmethod
    def _lateral(cls, v: float) -> float:
        problem = lateral_problem(v)
        if problem:
            raise ValueError(problem)
        return v

    @field_validator("initial_state")
    @classmethod
    def _state(cls, v: tuple[Any, ...], info: ValidationInfo) -> tuple[Any, ...]:
        """The shape (N rows; every row as long; every cell, in the grid form, as many
        columns) and the values (fractions in [0, 1], every cell summing to 1).

        Long by one problem message per way a state can be wrong, each with its place.
        """
        problems = []
        comps = info.data.get("components")
        if not v:
            raise ValueError("is empty; give one row per component")
        if comps is not None and len(v) != len(comps):
            problems.append(
                f"has {len(v)} rows but there are {len(comps)} components; "
                "give one row per component"
            )
        grid = _state_kind(v) == "grid"
        m = len(v[0])
        if m == 0:
            raise ValueError("rows are empty; give at least one cell")
        w = len(v[0][0]) if grid else 1
        if grid and w == 0:
            raise ValueError("[0][0] has no columns; give a fraction per column of each cell")
        for a, row in enumerate(v):
            if len(row) != m:
                problems.append(
                    f"row {a} has {len(row)} cells but row 0 has {m}; rows must be equally long"
                )
            elif grid:
                for j, cell in enumerate(row):
                    if len(cell) != w:
                        problems.append(
                            f"[{a}][{j}] has {len(cell)} columns but [0][0] has {w}; every "
                            "cell of the grid form gives one fraction per column"
                        )
        if problems:
            raise ValueError("; ".join(cap_problems(problems)))
        found = Problems()
        where = (lambda a, j, k: f"[{a}][{j}][{k}]") if grid else (lambda a, j, k: f"[{a}][{j}]")
        for k, col in enumerate(_columns_of(v)):
            for a, row in enumerate(col):
                for j, x in enumerate(row):
                    if not math.isfinite(x):
                        found.add(f"{where(a, j, k)} is {x!r}; give a finite fraction in [0, 1]")
                    elif x < 0 or x > 1 + CELL_SUM_TOL:  # 1 + 5e-10 is a full cell
                        found.add(f"{where(a, j, k)} is {x!r}; a volume fraction lies in [0, 1]")
        if not found:
            for k, col in enumerate(_columns_of(v)):
                for j in range(m):
                    s = math.fsum(row[j] for row in col)
                    if abs(s - 1.0) > CELL_SUM_TOL:
                        place = f"cell {j + 1} (column [{j}])"
                        if grid:
                            place = f"cell {j + 1} of column {k + 1} ([{j}][{k}])"
                        found.add(
                            f"{place} sums to {s!r}; the fractions of each "
                            f"cell must sum to 1 within {CELL_SUM_TOL:g}"
                        )
        if found:
            raise ValueError("; ".join(found.capped()))
        return v

    @model_validator(mode="after")
    def _geometry(self) -> Scene:
        if self.bed_height is None and self.length is None and self.length_unit is not None:
            raise ValueError(
                "length_unit is only used with bed_height or length; give the bed height "
                "or remove length_unit"
            )
        problems = []
        given = len(_columns_of(self.initial_state))
        if _state_kind(self.initial_state) == "grid" and given != self.columns:
            problems.append(
                f"initial_state gives {given} columns per cell but "
                f"columns is {self.columns}; give N x m (every column alike) or "
                f"N x m x {self.columns}"
            )
        if self.flow is not None:
            names = self.component_names
            if self.flow.feed is not None:
                problems += feed_problems(self.flow.feed, names)
            if self.flow.feed_sd is not None:
                problems += sd_problems(self.flow.feed_sd, names)
            problems += profile_problems(self.flow, self.cells, self.flow.throughput)
        if self.schedule is not None:
            problems += self._schedule_problems()
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _schedule_problems(self) -> list[str]:
        """Each stage checked as a scene's fields are, and the total against ``steps``."""
        assert self.schedule is not None
        problems: list[str] = []
        total = sum(st.steps for st in self.schedule if isinstance(st, RunStage))
        if total != self.steps:
            problems.append(
                f"the schedule runs {total} transitions but steps is {self.steps}; give "
                "steps equal to the schedule's total, or leave steps out"
            )
        names = self.component_names
        for i, st in enumerate(self.schedule):
            if not isinstance(st, RunStage):
                continue
            at = f"schedule[{i}]"
            if st.dispersion is not None and not dispersion_ok(st.dispersion):
                problems.append(f"{at}.{dispersion_problem(st.dispersion)}")
            if st.segregation_rates is not None:
                problems += [
                    f"{at}.segregation_rates{p}"
                    for p in segregation_matrix_problems(
                        st.segregation_rates, self.components, "rate", upper=MAX_RATE
                    )
                ]
            if st.lateral_dispersion and self.columns == 1:
                problems.append(f"{at}.lateral_dispersion needs columns > 1")
            if st.flow is not None:
                if self.flow is None:
                    problems.append(f"{at}.flow changes a flow, but the scene has none")
                elif st.flow.feed is not None:
                    problems += feed_problems(st.flow.feed, names, f"{at}.flow.feed")
                if self.flow is not None and st.flow.throughput is not None:
                    problems += profile_problems(self.flow, self.cells, st.flow.throughput)
        return problems

    # -- conveniences ------------------------------------------------------

    @property
    def cells(self) -> int:
        """The number of cells ``m`` (the length of the initial state's rows)."""
        return len(self.initial_state[0])

    def to_json(self, indent: int | None = 2) -> str:
        """The scene as JSON in canonical form (unset optional fields omitted)."""
        return self.model_dump_json(indent=indent, exclude_none=True, exclude_defaults=True)

    def _summary(self) -> str:
        return f"cells={self.cells}, dispersion={self.dispersion:g}, steps={self.steps}"

    def _repr_html_(self) -> str:
        rows = [
            ("components", ", ".join(self.component_names)),
            ("cells", str(self.cells)),
            ("dispersion d", f"{self.dispersion:g}"),
            (
                "segregation rates",
                "; ".join(
                    f"{a} into {b}: {self.segregation_rates[i][j]:g}"
                    for i, a in enumerate(self.component_names)
                    for j, b in enumerate(self.component_names)
                    if self.segregation_rates[i][j] != 0
                )
                or "none",
            ),
            ("steps", str(self.steps)),
        ]
        if self.transition_duration is not None:
            rows.append(("transition duration", f"{self.transition_duration:g} {self.time_unit}"))
        if self.bed_height is not None:
            rows.append(("bed height", f"{self.bed_height:g} {self.length_unit or 'm'}"))
        return html_table(f"Scene {self.name or ''}".strip(), rows)


def html_table(title: str, rows: list[tuple[str, str]]) -> str:
    """A small two-column HTML table for a notebook, values escaped."""
    import html

    body = "".join(
        f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
        f"<td style='text-align:left'>{html.escape(v)}</td></tr>"
        for k, v in rows
    )
    return f"<b>{html.escape(title)}</b><table>{body}</table>"
