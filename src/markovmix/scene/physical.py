"""Physical scenes: a bed of height ``H`` in ``m`` cells, with physical transport coefficients.

A :class:`PhysicalScene` states the physics (dispersion coefficient ``D``, segregation
velocities ``V[a][b]``, bed height ``H``, initial layers with thicknesses, a duration)
and the discretisation separately (number of cells ``m``, transition duration ``dt`` or
the rule ``dt = "auto"``). :meth:`PhysicalScene.to_scene` turns it into the chain's
:class:`~markovmix.scene.spec.Scene` with the paper's conversion

    dx = H / m,     d = D dt / dx^2,     nu[a, b] = V[a, b] dt / dx,

and ``transition_duration = dt``, so results carry physical time. Refining the grid at
fixed physics is one argument: ``scene.to_scene(cells=28)``.

``dt = "auto"``: with ``d`` and ``nu`` both proportional to ``dt``, the sufficient
validity bound :func:`~markovmix.engine.kernel.validity_bound` is linear in ``dt``,

    validity_bound(nu, d) = dt * validity_bound(V / dx, D / dx^2)
                          = dt * max(2 D / dx^2 + (V terms) / dx)  <= 1,

so the largest valid time step is ``dt_max = 1 / validity_bound(V/dx, D/dx^2)``.
The rule uses ``dt = duration / n`` with the smallest whole ``n`` such that
``dt <= safety * dt_max``: the largest step within the safety margin that ends exactly
at ``duration``.

Initial state: either ``initial_layers``, a list of ``(component, thickness)`` from the
top, independent of ``m`` (a cell cut by a layer boundary holds the volume-weighted
mix), or an explicit ``initial_state`` (N x cells). Either way the state at another
resolution is the cell average of the piecewise-constant profile, so each
component's volume is kept exactly.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
    model_validator,
)

from markovmix.engine.kernel import validity_bound
from markovmix.errors import PhysicalSceneError, cap_problems, shorten
from markovmix.scene.frozen import FrozenModel
from markovmix.scene.grid import Flow, FlowBase, feed_problems, profile_problems, sd_problems
from markovmix.scene.schedule import PhysicalRunStage, PhysicalStage, total_duration
from markovmix.scene.spec import (
    CELL_SUM_TOL,
    MAX_STEPS,
    Component,
    Matrix,
    Scene,
    SceneBase,
    html_table,
    segregation_matrix_problems,
)

#: Layer thicknesses must add up to the bed height within this relative tolerance.
HEIGHT_TOL = 1e-9
#: An explicit ``dt`` must divide ``duration`` into whole transitions within this relative
#: tolerance.
STEP_TOL = 1e-9


class Layer(FrozenModel):
    """A layer of the initial bed: one component, a thickness (length unit of the scene).

    In JSON a layer is ``{"component": "fine", "thickness": 1.0}`` or the pair
    ``["fine", 1.0]``.
    """

    component: str = Field(min_length=1, description="Name of the component.", examples=["fine"])
    thickness: float = Field(
        gt=0.0, allow_inf_nan=False, description="Layer thickness.", examples=[1.0]
    )


def _per_column_form(v: Any) -> str:
    """Whether layers or a state are given for all columns ("all") or one by one ("each")."""
    try:
        first = v[0]
        if (
            isinstance(first, (list, tuple))
            and first
            and isinstance(first[0], (list, tuple, dict, Layer))
        ):
            return "each"
        return "all"
    except (TypeError, IndexError, KeyError):
        return "all"


def _state_form(v: Any) -> str:
    try:
        return "each" if isinstance(v[0][0], (list, tuple)) else "all"
    except (TypeError, IndexError, KeyError):
        return "all"


#: Layers for every column alike, or one list of layers per column (from the feed end).
LayersForm = Annotated[
    Annotated[tuple[Layer, ...], Tag("all")]
    | Annotated[tuple[tuple[Layer, ...], ...], Tag("each")],
    Discriminator(_per_column_form),
]
#: A state N x cells (every column alike) or N x cells x columns.
StateForm = Annotated[
    Annotated[Matrix, Tag("all")] | Annotated[tuple[Matrix, ...], Tag("each")],
    Discriminator(_state_form),
]


class PhysicalFlow(FlowBase):
    """The flow of a physical scene's columns: the conveying velocity ``u`` and the feed
    (``f = u dt / dx`` with ``dx = length / columns``)."""

    velocity: float = Field(
        ge=0.0,
        allow_inf_nan=False,
        description="Conveying velocity u (length/time) along the mixer; f = u dt / dx.",
        examples=[0.5],
    )


class PhysicalScene(SceneBase):
    """A mixing scene in physical units; :meth:`to_scene` discretises it.

    Components are in segregation order (index 0 sinks most).
    ``segregation_velocities[a][b]`` (``a < b`` only) is the velocity ``V`` at which
    ``a`` sinks into pure ``b``; ``dispersion_coefficient`` is ``D``.
    """

    height: float = Field(gt=0.0, allow_inf_nan=False, description="Bed height H.", examples=[7.0])
    cells: int = Field(
        ge=1, le=10_000_000, description="Number of cells m (dx = H/m).", examples=[7]
    )
    dispersion_coefficient: float = Field(
        ge=0.0,
        allow_inf_nan=False,
        description="Dispersion coefficient D (length^2/time); d = D dt / dx^2.",
        examples=[2.0],
    )
    segregation_velocities: Matrix = Field(
        description="N x N; [a][b] is the velocity V at which a sinks into pure b "
        "(length/time); nu = V dt / dx. Only a < b may be non-zero.",
        examples=[[[0, 2.1, 2.95], [0, 0, 1.1], [0, 0, 0]]],
    )
    dt: float | Literal["auto"] = Field(
        default="auto",
        description="Transition duration, or 'auto': the largest dt within safety * dt_max "
        "that divides the duration (dt_max keeps every probability valid).",
        examples=[0.1, "auto"],
    )
    safety: float | None = Field(
        default=None,
        gt=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="With dt 'auto': the fraction of dt_max to use (default 0.9).",
    )
    initial_layers: LayersForm | None = Field(
        default=None,
        description="Initial bed from the top as (component, thickness); thicknesses sum to "
        "H. For a grid, one such list per column (from the feed end) loads the columns "
        "differently.",
        examples=[[["fine", 1.0], ["middle", 2.0], ["coarse", 4.0]]],
    )
    initial_state: StateForm | None = Field(
        default=None,
        description="Alternative to initial_layers: N x cells volume fractions "
        "(cells from the top), or N x cells x columns.",
    )
    duration: float = Field(
        gt=0.0, allow_inf_nan=False, description="Horizon (time unit).", examples=[10.0]
    )
    time_unit: str = Field(default="s", min_length=1, max_length=20, examples=["min"])
    length_unit: str = Field(default="m", min_length=1, max_length=20, examples=["cm"])
    length: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="The mixer's axial length L (or a 2D vessel's width), divided into "
        "columns of width dx = L / columns (docs/continuous.md).",
        examples=[50.0],
    )
    columns: int = Field(default=1, ge=1, le=1_000_000, description="Columns side by side.")
    axial_dispersion_coefficient: float = Field(
        default=0.0,
        ge=0.0,
        allow_inf_nan=False,
        description="Axial dispersion coefficient D_ax (length^2/time) between the columns; "
        "lateral_dispersion d_h = D_ax dt / dx^2.",
    )
    flow: PhysicalFlow | None = Field(
        default=None,
        description="Conveying velocity and feed: the columns are a continuous mixer.",
    )
    numerical_dispersion: Literal["report", "subtract"] = Field(
        default="report",
        description="The upwind transport adds the dispersion u dx (1 - f) / 2: 'report' it "
        "(default), or 'subtract' it from D_ax (refused where D_ax is smaller).",
    )
    schedule: tuple[PhysicalStage, ...] | None = Field(
        default=None,
        min_length=1,
        description="Stages applied in order: {duration, and coefficients changed for the "
        "stage} or {invert: true} (docs/design.md, Schedules); duration is their total.",
        examples=[
            [{"duration": 2.0}, {"invert": True}, {"duration": 3.0, "dispersion_coefficient": 1.0}]
        ],
    )

    @model_validator(mode="before")
    @classmethod
    def _duration_of_schedule(cls, data: Any) -> Any:
        """A scheduled scene may leave out ``duration``: it is the schedule's total."""
        if isinstance(data, dict) and data.get("schedule") and "duration" not in data:
            total = total_duration(data["schedule"])
            if total is not None:
                data = {**data, "duration": total}
        return data

    @field_validator("initial_layers", mode="before")
    @classmethod
    def _pairs(cls, v: Any) -> Any:
        seq = (list, tuple)  # the lists of the file arrive as tuples (FrozenModel)

        def layer(x: Any) -> Any:
            if isinstance(x, seq) and len(x) == 2 and not isinstance(x[0], (*seq, dict)):
                return {"component": x[0], "thickness": x[1]}
            return x

        if isinstance(v, seq):
            if v and isinstance(v[0], seq) and v[0] and isinstance(v[0][0], (*seq, dict)):
                return tuple(tuple(layer(x) for x in col) for col in v)  # a list per column
            return tuple(layer(x) for x in v)
        return v

    @field_validator("segregation_velocities")
    @classmethod
    def _velocities(cls, V: Matrix, info: ValidationInfo) -> Matrix:
        problems = segregation_matrix_problems(
            V, info.data.get("components"), "velocity", upper=None
        )
        if problems:
            raise ValueError("; ".join(problems))
        return V

    @field_validator("initial_layers")
    @classmethod
    def _layers(cls, layers: Any, info: ValidationInfo) -> Any:
        if layers is None:
            return layers
        problems = []
        comps = info.data.get("components")
        per_column = bool(layers) and isinstance(layers[0], tuple)
        columns = layers if per_column else [layers]
        for k, col in enumerate(columns):
            at = f"[{k}]" if per_column else ""
            if not col:
                problems.append(f"{at} has no layers; give at least one")
                continue
            if comps is not None:
                names = {c.name for c in comps}
                for i, layer in enumerate(col):
                    if layer.component not in names:
                        problems.append(
                            f"{at}[{i}].component is {layer.component!r}, not one of the "
                            f"components {shorten(str([c.name for c in comps]), 300)}"
                        )
            height = info.data.get("height")
            total = math.fsum(layer.thickness for layer in col)
            if height is not None and abs(total - height) > HEIGHT_TOL * height:
                problems.append(
                    f"{at} thicknesses sum to {total!r} but height is {height!r}; make them "
                    "add up to the bed height".lstrip()
                )
        if problems:
            raise ValueError("; ".join(cap_problems(problems)))
        return layers

    @field_validator("initial_state")
    @classmethod
    def _state(cls, S: Any, info: ValidationInfo) -> Any:
        if S is None:
            return S
        comps, m = info.data.get("components"), info.data.get("cells")
        n = len(S) if comps is None else len(comps)
        grid = bool(S) and bool(S[0]) and isinstance(S[0][0], tuple)
        if (
            len(S) != n
            or (m is not None and any(len(row) != m for row in S))
            or len({len(row) for row in S}) > 1
            or (grid and len({len(cell) for row in S for cell in row}) > 1)
        ):
            raise ValueError(
                f"must be {n} x {m if m is not None else 'cells'} (components x cells), or "
                "components x cells x columns"
            )
        arr = np.array(S, dtype=float)
        if arr.size == 0 or not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
            raise ValueError("every fraction must be finite and in [0, 1]")
        bad = np.flatnonzero(
            np.abs(arr.sum(axis=0) - 1.0).reshape(arr.shape[1], -1).max(axis=1) > CELL_SUM_TOL
        )
        if bad.size:
            raise ValueError(
                f"cells {(bad[:10] + 1).tolist()} (1 = top) do not sum to 1 within {CELL_SUM_TOL:g}"
            )
        return S

    @model_validator(mode="after")
    def _physics(self) -> PhysicalScene:
        problems: list[str] = []
        if (self.initial_layers is None) == (self.initial_state is None):
            problems.append("give exactly one of initial_layers and initial_state")
        problems += self._grid_problems()
        problems += self._schedule_problems()
        if problems:  # the stages' coefficients are needed to discretise
            raise ValueError("; ".join(problems))
        if self.dt != "auto" and self.safety is not None:
            problems.append("safety is only used with dt 'auto'; remove it or set dt to 'auto'")
        elif self.dt != "auto" and not (math.isfinite(self.dt) and self.dt > 0):
            problems.append(f"dt is {self.dt!r}; give a positive time step or 'auto'")
        else:  # the conversion itself, so that an overflow is reported here, by field
            try:
                dt, _ = self._discretise(self.cells, None)
                if not problems:
                    self._grid_fields(dt)
            except PhysicalSceneError as exc:
                problems.append(str(exc))
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _grid_problems(self) -> list[str]:
        """What a grid or a flow needs: a length to divide into columns, a feed that names
        the components and sums to 1, and a state or layers for every column."""
        problems = []
        if (self.columns > 1 or self.flow is not None) and self.length is None:
            what = "flow" if self.flow is not None else f"columns = {self.columns}"
            problems.append(
                f"{what} needs length, the mixer's axial length divided into the columns "
                "(dx = length / columns); give length"
            )
        if self.length is not None and self.columns == 1 and self.flow is None:
            problems.append("length is only used with columns > 1 or a flow; remove it")
        if self.axial_dispersion_coefficient > 0 and self.columns == 1:
            problems.append(
                "axial_dispersion_coefficient acts between columns; give columns > 1 or remove it"
            )
        if self.flow is not None:
            names = self.component_names
            if self.flow.feed is not None:
                problems += feed_problems(self.flow.feed, names)
            if self.flow.feed_sd is not None:
                problems += sd_problems(self.flow.feed_sd, names)
            problems += profile_problems(self.flow, self.cells, None)
        per = self._per_column()
        if per is not None and per != self.columns:
            given = "initial_layers" if self.initial_layers is not None else "initial_state"
            problems.append(
                f"{given} gives {per} columns but columns is {self.columns}; give one for "
                "every column or one for all"
            )
        if self.numerical_dispersion == "subtract" and self.flow is None:
            problems.append("numerical_dispersion 'subtract' needs a flow (it is the transport's)")
        if self.numerical_dispersion == "subtract" and self.flow and self.flow.profile:
            problems.append(
                "numerical_dispersion 'subtract' is exact only where every level moves alike; "
                "with a flow profile use 'report'"
            )
        return problems

    def _schedule_problems(self) -> list[str]:
        """Each stage checked as the scene's fields are, and the total against ``duration``."""
        if self.schedule is None:
            return []
        problems = []
        total = sum(st.duration for st in self.schedule if isinstance(st, PhysicalRunStage))
        if abs(total - self.duration) > STEP_TOL * max(self.duration, total):
            problems.append(
                f"the schedule lasts {total!r} but duration is {self.duration!r}; give duration "
                "equal to the schedule's total, or leave duration out"
            )
        for i, st in enumerate(self.schedule):
            if not isinstance(st, PhysicalRunStage):
                continue
            at = f"schedule[{i}]"
            if st.segregation_velocities is not None:
                problems += [
                    f"{at}.segregation_velocities{p}"
                    for p in segregation_matrix_problems(
                        st.segregation_velocities, self.components, "velocity", upper=None
                    )
                ]
            if st.axial_dispersion_coefficient and self.columns == 1:
                problems.append(f"{at}.axial_dispersion_coefficient needs columns > 1")
            if st.flow is not None and self.flow is None:
                problems.append(f"{at}.flow changes a flow, but the scene has none")
            elif st.flow is not None and st.flow.feed is not None:
                problems += feed_problems(st.flow.feed, self.component_names, f"{at}.flow.feed")
        return problems

    def _stages(self) -> list[tuple[int, PhysicalScene]]:
        """The run stages of the schedule with a positive duration, each as this scene with
        the stage's coefficients and duration (and no schedule): ``(index, scene)``."""
        out = []
        for i, st in enumerate(self.schedule or ()):
            if not isinstance(st, PhysicalRunStage) or st.duration == 0:
                continue
            update: dict[str, Any] = {"schedule": None, "duration": st.duration}
            for name in (
                "dispersion_coefficient",
                "segregation_velocities",
                "axial_dispersion_coefficient",
            ):
                if getattr(st, name) is not None:
                    update[name] = getattr(st, name)
            if st.flow is not None and self.flow is not None:
                update["flow"] = self.flow.model_copy(update=st.flow.model_dump(exclude_none=True))
            out.append((i, self.model_copy(update=update)))
        return out

    def _per_column(self) -> int | None:
        """How many columns the initial layers or state give one by one (None: all alike)."""
        if (
            self.initial_layers is not None
            and self.initial_layers
            and isinstance(self.initial_layers[0], tuple)
        ):
            return len(self.initial_layers)
        S = self.initial_state
        if S is not None and S and S[0] and isinstance(S[0][0], tuple):
            return len(S[0][0])
        return None

    # -- discretisation ----------------------------------------------------

    def dx_axial(self) -> float | None:
        """The width of a column, ``length / columns`` (None without a length)."""
        return None if self.length is None else self.length / self.columns

    def grid_rates(self) -> tuple[float, float]:
        """The grid's rates per unit time: ``(D_ax / dx^2, u / dx)`` with ``dx`` the width of
        a column (0 where there is no length or no flow)."""
        dxa = self.dx_axial()
        if dxa is None:
            return 0.0, 0.0
        lateral = self.axial_dispersion_coefficient / dxa / dxa
        transport = 0.0
        if self.flow is not None:  # the fastest level's transport rate
            p = self.flow.levels(self.cells)
            transport = self.flow.velocity / dxa * (1.0 if p is None else max(p))
        return float(lateral), float(transport)

    @property
    def peclet(self) -> float | None:
        """The axial Peclet number ``u L / D_ax`` (None without flow; inf without axial
        dispersion)."""
        if self.flow is None or self.length is None:
            return None
        if self.axial_dispersion_coefficient == 0:
            return math.inf
        return self.flow.velocity * self.length / self.axial_dispersion_coefficient

    def dx(self, cells: int | None = None) -> float:
        """Cell height ``H / m`` at ``m = cells`` (default: the scene's ``cells``).

        Raises
        ------
        PhysicalSceneError
            ``m`` is not a whole number >= 1, or ``H / m`` underflows to 0.
        """
        m = self.cells if cells is None else _check_cells(cells)
        dx = self.height / m
        if not dx > 0:
            raise PhysicalSceneError(
                f"height = {self.height!r} over {m} cells gives a cell height dx that underflows "
                "to 0; give the height in a smaller length unit (a larger number)"
            )
        return dx

    def rates(self, cells: int | None = None) -> tuple[np.ndarray, float]:
        """Transition rates per unit time at ``cells`` cells: ``(V / dx, D / dx^2)``.

        Returns
        -------
        nu_rate : array (N, N), ``V[a, b] / dx`` (1/time)
        d_rate : float, ``D / dx^2`` (1/time)

        Raises
        ------
        PhysicalSceneError
            A rate overflows to infinity or a non-zero one underflows to 0 (the message
            names the field).
        """
        dx = self.dx(cells)
        cells = self.cells if cells is None else cells
        V = np.array(self.segregation_velocities, dtype=float)
        D = float(self.dispersion_coefficient)
        with np.errstate(over="ignore", under="ignore"):
            nu_rate = V / dx
            d_rate = float(np.float64(D) / dx / dx)  # dx**2 alone may underflow to 0
        where = f"at height {self.height!r} over {cells} cells (dx = {dx:.3g})"
        fix = (
            "give height, velocities and D in units that keep the numbers moderate "
            "(e.g. cm instead of km)"
        )
        for bad, what in (
            (~np.isfinite(nu_rate), "overflows to infinity"),
            ((V > 0) & (nu_rate == 0), "underflows to 0"),
        ):
            if bad.any():
                a, b = (int(i) for i in np.argwhere(bad)[0])
                raise PhysicalSceneError(
                    f"segregation_velocities[{a}][{b}] = {V[a, b]!r}: the rate V/dx {what} "
                    f"{where}; {fix}"
                )
        if not math.isfinite(d_rate) or (D > 0 and d_rate == 0):
            what = "underflows to 0" if math.isfinite(d_rate) else "overflows to infinity"
            raise PhysicalSceneError(
                f"dispersion_coefficient = {D!r}: the rate D/dx^2 {what} {where}; {fix}"
            )
        return nu_rate, d_rate

    def _rate_bound(self, m: int) -> float:
        """The bound per unit time of every operator: the column step's
        ``validity_bound(V/dx, D/dx^2)``, the lateral exchange's ``2 D_ax / dx_a^2`` and the
        transport's ``u / dx_a``; ``dt <= 1 / bound`` keeps all three within theirs. With a
        schedule, the largest over its stages."""
        stages = self._stages()
        if stages:
            return max(stage._rate_bound(m) for _, stage in stages)
        nu_rate, d_rate = self.rates(m)
        lateral, transport = self.grid_rates()
        with np.errstate(over="ignore"):
            b = max(float(validity_bound(nu_rate, d_rate)), 2 * lateral, transport)
        if not math.isfinite(b):
            raise PhysicalSceneError(
                f"segregation_velocities and dispersion_coefficient at {m} cells give a total "
                "rate that overflows to infinity, so no valid time step exists; give them in "
                "units that keep the numbers moderate"
            )
        return b

    def dt_max(self, cells: int | None = None) -> float:
        """Largest transition duration with ``validity_bound(nu, d) <= 1`` at ``cells`` cells
        (``inf`` when nothing moves).

        Raises
        ------
        PhysicalSceneError
            ``m`` is not a whole number >= 1, or the rates overflow or underflow.
        """
        b = self._rate_bound(self.cells if cells is None else _check_cells(cells))
        return math.inf if b == 0 else 1.0 / b

    def _steps_for(self, ratio: float, what: str) -> None:
        if not ratio <= MAX_STEPS:  # also catches inf and nan
            raise PhysicalSceneError(
                f"{what} gives duration / dt = {ratio:.3g} transitions, more than the "
                f"{MAX_STEPS} a run may have; give a shorter duration or a larger dt (fewer "
                "cells, or smaller D and V, allow a larger dt)"
            )

    def _discretise(self, m: int, dt: float | None) -> tuple[float, int]:
        """(dt, steps) at ``m`` cells; ``dt`` None: the scene's own dt or rule.

        Long because it has one case per way of giving ``dt`` (auto, explicit, none), each
        with its own message; kept together so that the rule reads in one place.
        """
        if self.schedule is not None:
            return self._discretise_schedule(m, dt)
        if dt is None and self.dt == "auto":
            ratio = self.duration / self._auto_limit(m, "")
            if not ratio <= MAX_STEPS:
                nu_rate, d_rate = self.rates(m)
                a, b = (int(i) for i in np.unravel_index(np.argmax(nu_rate), nu_rate.shape))
                by = (
                    "dispersion_coefficient"
                    if 2 * d_rate >= nu_rate[a, b]
                    else f"segregation_velocities[{a}][{b}]"
                )
                self._steps_for(
                    ratio,
                    f"duration = {self.duration!r} with dt 'auto' (dt_max = "
                    f"{self.dt_max(m):.3g} at {m} cells, set by {by})",
                )
            steps = max(1, math.ceil(ratio * (1 - 1e-12)))
            return self.duration / steps, steps
        dt = float(self.dt if dt is None else dt)
        if not (math.isfinite(dt) and dt > 0):
            raise PhysicalSceneError(f"dt is {dt!r}; give a positive time step")
        ratio = self.duration / dt
        self._steps_for(ratio, f"duration = {self.duration!r} with dt = {dt!r}")
        steps = round(ratio)
        if steps < 1 or abs(steps * dt - self.duration) > STEP_TOL * self.duration:
            raise PhysicalSceneError(
                f"dt = {dt!r} does not divide duration = {self.duration!r} into whole transitions; "
                f"use e.g. duration = {max(steps, 1) * dt!r} or dt 'auto'"
            )
        nu_rate, d_rate = self.rates(m)
        with np.errstate(under="ignore"):
            nu = nu_rate * dt
            d = d_rate * dt
        if d_rate > 0 and d == 0:
            raise PhysicalSceneError(
                f"dispersion_coefficient: d = D dt/dx^2 underflows to 0 at dt = {dt!r} and {m} "
                "cells; give a larger D or dt, or D = 0 for no dispersion"
            )
        lost = (nu_rate > 0) & (nu == 0)
        if lost.any():
            a, b = (int(i) for i in np.argwhere(lost)[0])
            raise PhysicalSceneError(
                f"segregation_velocities[{a}][{b}]: nu = V dt/dx underflows to 0 at dt = {dt!r} "
                f"and {m} cells; give a larger velocity or dt, or 0 for no segregation"
            )
        lateral, transport = self.grid_rates()
        if 2 * lateral * dt > 1.0 or transport * dt > 1.0:
            which = (
                f"the lateral exchange 2 d_h = {2 * lateral * dt:.4g} > 1 (from "
                "axial_dispersion_coefficient)"
                if 2 * lateral * dt > 1.0
                else f"the transport f = u dt/dx = {transport * dt:.4g} > 1 (from flow.velocity)"
            )
            raise PhysicalSceneError(
                f"dt = {dt!r} gives {which}; use dt <= {self.dt_max(m):.6g} (keeps every "
                "operator within its bound) or dt 'auto'"
            )
        nu_max = float(nu.max())
        if d > 0.5 or nu_max > 1.0:
            a, b = (int(i) for i in np.unravel_index(np.argmax(nu), nu.shape))
            raise PhysicalSceneError(
                f"dt = {dt!r} at {m} cells gives d = {d:.4g} and largest rate {nu_max:.4g} "
                f"(from dispersion_coefficient and segregation_velocities[{a}][{b}]), not "
                f"probabilities (d <= 0.5, rate <= 1); use dt <= {self.dt_max(m):.6g} (keeps every "
                "probability valid) or dt 'auto'"
            )
        return dt, steps

    def _auto_limit(self, m: int, where: str) -> float:
        """The largest automatic time step at ``m`` cells, ``safety * dt_max(m)`` (safety 0.9
        unless given); refused where nothing moves ``where``, as no largest step exists."""
        safety = 0.9 if self.safety is None else self.safety
        limit = safety * self.dt_max(m)
        if math.isinf(limit):
            raise PhysicalSceneError(
                f"dt is 'auto' but nothing moves{where} (D = 0 and every V = 0), so no largest "
                "time step exists; give dt explicitly"
            )
        return limit

    def _discretise_schedule(self, m: int, dt: float | None) -> tuple[float, int]:
        """(dt, steps) of a scheduled scene: one ``dt`` for every stage, dividing each
        stage's duration into whole transitions and keeping each stage valid.

        ``dt 'auto'``: the stage durations as fractions ``p_i / q_i`` of the total; ``n``
        transitions of ``duration / n`` divide every stage when ``n`` is a multiple of
        ``q = lcm(q_i)``, and the rule takes the smallest such ``n`` within
        ``safety * dt_max`` (the largest over the stages' bounds).
        """
        stages = self._stages()
        if dt is None and self.dt == "auto":
            ratio = self.duration / self._auto_limit(m, " in any stage")
            self._steps_for(ratio, f"duration = {self.duration!r} with dt 'auto'")
            q = math.lcm(
                *(Fraction(st.duration / self.duration).limit_denominator(10**6).denominator
                  for _, st in stages)
            )  # fmt: skip
            n = q * max(1, math.ceil(ratio * (1 - 1e-12) / q))
            if n > MAX_STEPS:
                raise PhysicalSceneError(
                    f"the schedule's stage durations {[st.duration for _, st in stages]} have "
                    f"no common time step within {MAX_STEPS} transitions (one needs a multiple "
                    f"of {q}); give durations that are whole multiples of one time step, or dt"
                )
            dt = self.duration / n
        dt = float(self.dt if dt is None else dt)
        if not (math.isfinite(dt) and dt > 0):
            raise PhysicalSceneError(f"dt is {dt!r}; give a positive time step")
        steps = 0
        for i, stage in stages:
            try:
                steps += stage._discretise(m, dt)[1]
            except PhysicalSceneError as exc:
                raise PhysicalSceneError(
                    f"schedule[{i}] (duration {stage.duration!r}): {exc}"
                ) from None
        return dt, steps

    def _chain_schedule(self, m: int, dt: float) -> list[dict[str, Any]]:
        """The chain scene's schedule at ``m`` cells and ``dt``: every stage's duration as
        transitions and its coefficients as the chain's probabilities."""
        assert self.schedule is not None
        stages = dict(self._stages())
        base = self._grid_fields(dt)
        out: list[dict[str, Any]] = []
        for i, st in enumerate(self.schedule):
            if not isinstance(st, PhysicalRunStage):
                out.append({"invert": True})
                continue
            stage = stages.get(i)
            if stage is None:  # a stage of no duration
                out.append({"steps": 0})
                continue
            entry: dict[str, Any] = {"steps": round(st.duration / dt)}
            nu_rate, d_rate = stage.rates(m)
            if st.dispersion_coefficient is not None:
                entry["dispersion"] = min(0.5, d_rate * dt)
            if st.segregation_velocities is not None:
                entry["segregation_rates"] = (nu_rate * dt).tolist()
            grid = stage._grid_fields(dt)
            if grid.get("lateral_dispersion", 0.0) != base.get("lateral_dispersion", 0.0):
                entry["lateral_dispersion"] = grid["lateral_dispersion"]
            if st.flow is not None and "flow" in grid:
                entry["flow"] = {"throughput": grid["flow"].throughput}
                if st.flow.feed is not None:
                    entry["flow"]["feed"] = dict(st.flow.feed)
            out.append(entry)
        return out

    def transition_duration(self, cells: int | None = None) -> float:
        """The ``dt`` that :meth:`to_scene` uses at ``cells`` cells."""
        return self._discretise(self.cells if cells is None else cells, None)[0]

    def profile(self, cells: int | None = None) -> np.ndarray:
        """Initial state ``(N, m)`` at ``m = cells``: cell averages of the initial
        piecewise-constant profile; ``(N, m, w)`` where the columns are loaded one by one.

        With layers, cell ``j`` covers depths ``[j dx, (j+1) dx]`` from the top and
        ``S[a, j]`` is the fraction of that interval covered by layers of ``a``. An
        explicit ``initial_state`` is the profile on its own ``cells`` and is averaged the
        same way (exactly the given state at ``m = cells``).
        """
        m = self.cells if cells is None else _check_cells(cells)
        if self._per_column() is None:
            return self._column_profile(self.initial_layers, self.initial_state, m)
        if self.initial_layers is not None:
            cols = [self._column_profile(layers, None, m) for layers in self.initial_layers]
        else:
            arr = np.array(self.initial_state, dtype=float)
            cols = [
                self._column_profile(None, arr[:, :, k].tolist(), m) for k in range(arr.shape[2])
            ]
        return np.stack(cols, axis=-1)

    def _column_profile(self, layers: Any, state: Any, m: int) -> np.ndarray:
        """One column's profile (N, m): from its layers, or from its state on ``cells``."""
        n = self.n_components
        names = self.component_names
        if layers is not None:
            tops = np.concatenate([[0.0], np.cumsum([x.thickness for x in layers])])
            tops *= self.height / tops[-1]  # exact height despite rounding of the sum
            index_of = {name: a for a, name in enumerate(names)}
            owner = [index_of[x.component] for x in layers]
        else:
            arr = np.array(state, dtype=float)
            arr /= arr.sum(axis=0)
            if m == self.cells:
                return arr
            tops = np.linspace(0.0, self.height, self.cells + 1)
            owner = None
        # cumulative volume of each component from the top at the breakpoints `tops`
        widths = np.diff(tops)
        if owner is not None:
            seg = np.zeros((n, len(widths)))
            seg[owner, np.arange(len(widths))] = 1.0
        else:
            seg = arr
        cum = np.concatenate([np.zeros((n, 1)), np.cumsum(seg * widths, axis=1)], axis=1)
        edges = np.linspace(0.0, self.height, m + 1)
        at = np.stack([np.interp(edges, tops, cum[a]) for a in range(n)])
        S = np.diff(at, axis=1) / (self.height / m)
        S = np.clip(S, 0.0, None)
        return S / S.sum(axis=0)

    def to_scene(self, cells: int | None = None, *, dt: float | None = None) -> Scene:
        """The chain's :class:`~markovmix.scene.spec.Scene` at ``cells`` cells (default: the
        scene's ``cells``).

        ``d = D dt/dx^2``, ``nu = V dt/dx``, ``steps = duration/dt``,
        ``transition_duration = dt``. ``dt`` overrides the scene's ``dt`` (or rule).

        Raises
        ------
        PhysicalSceneError
            ``dt`` does not divide the duration, or gives ``d > 0.5`` or a rate above 1
            at this resolution (the message gives the largest valid ``dt``).
        """
        m = self.cells if cells is None else _check_cells(cells)
        dt_, steps = self._discretise(m, dt)
        nu_rate, d_rate = self.rates(m)
        nu = nu_rate * dt_
        d = min(0.5, d_rate * dt_)
        grid = self._grid_fields(dt_)
        if self.schedule is not None:
            grid["schedule"] = self._chain_schedule(m, dt_)
        desc = (
            f"{self.name or 'physical scene'} at {m} cells: H = {self.height:g} "
            f"{self.length_unit}, dx = {self.dx(m):g} {self.length_unit}, "
            f"D = {self.dispersion_coefficient:g} {self.length_unit}^2/{self.time_unit}, "
            f"dt = {dt_:g} {self.time_unit}"
        )
        if self.description:
            desc = self.description + " -- " + desc
        return Scene(
            name=self.name,
            description=desc,
            references=self.references,
            components=self.components,
            segregation_rates=nu.tolist(),
            dispersion=float(d),
            initial_state=self.profile(m).tolist(),
            steps=steps,
            transition_duration=dt_,
            time_unit=self.time_unit,
            bed_height=self.height,
            length_unit=self.length_unit,
            rule=self.rule,
            **grid,
        )

    def _grid_fields(self, dt: float) -> dict[str, Any]:
        """The chain scene's grid and flow at transition duration ``dt``:
        ``lateral_dispersion = D_ax dt / dx^2`` (less the transport's numerical dispersion
        ``f (1 - f) / 2`` with ``numerical_dispersion="subtract"``) and
        ``throughput = u dt / dx``, ``dx = length / columns``."""
        if self.columns == 1 and self.flow is None:
            return {}
        lateral, transport = self.grid_rates()
        dh = min(0.5, lateral * dt)
        out: dict[str, Any] = {"columns": self.columns, "length": self.length}
        if self.flow is not None:
            p = self.flow.levels(self.cells)
            f = min(1.0, transport * dt / (1.0 if p is None else max(p)))
            if self.numerical_dispersion == "subtract":
                dh -= f * (1 - f) / 2
                if dh < 0:
                    raise PhysicalSceneError(
                        f"numerical_dispersion 'subtract': the transport's numerical "
                        f"dispersion f (1 - f) / 2 = {f * (1 - f) / 2:.4g} exceeds d_h = "
                        f"D_ax dt / dx^2 = {dh + f * (1 - f) / 2:.4g}, so it cannot be "
                        "subtracted; use more columns, a larger D_ax, or 'report'"
                    )
            flow = self.flow.model_dump(exclude={"velocity"}, exclude_none=True)
            out["flow"] = Flow.model_validate({**flow, "throughput": f})
        out["lateral_dispersion"] = dh
        return out

    def to_json(self, indent: int | None = 2) -> str:
        """The scene as JSON (unset optional fields omitted); loads back to an equal scene."""
        return self.model_dump_json(indent=indent, exclude_none=True)

    def _summary(self) -> str:
        return (
            f"height={self.height:g} {self.length_unit}, cells={self.cells}, "
            f"duration={self.duration:g} {self.time_unit}"
        )

    def _repr_html_(self) -> str:
        u, t = self.length_unit, self.time_unit
        rows = [
            ("components", ", ".join(self.component_names)),
            ("bed height", f"{self.height:g} {u}"),
            ("cells", str(self.cells)),
            ("dispersion coefficient D", f"{self.dispersion_coefficient:g} {u}^2/{t}"),
            ("dt", self.dt if isinstance(self.dt, str) else f"{self.dt:g} {t}"),
            ("duration", f"{self.duration:g} {t}"),
        ]
        return html_table(f"PhysicalScene {self.name or ''}".strip(), rows)


def _check_cells(m: Any) -> int:
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
        raise PhysicalSceneError(f"cells is {m!r}; give a whole number of cells >= 1")
    return int(m)


def paper_experiment(
    cells: int = 7, *, dt: float | Literal["auto"] | None = None, duration: float = 10.0
) -> PhysicalScene:
    """The glass-bead experiment of Mizonov et al. (2017) in physical units.

    ``V12 = 2.1``, ``V13 = 2.95``, ``V23 = 1.1`` cm/min, ``H = 7`` cm, layered start
    fine 1 cm on top of middle 2 cm on top of coarse 4 cm, ``D = 2`` cm^2/min (so that
    ``d = 0.2`` at ``dx = 1`` cm and ``dt = 0.1`` min). ``dt`` defaults to
    ``dt_0 = 0.1 (7/m)^2`` min, which keeps ``d = 0.2`` at every ``m`` (``nu`` then falls
    as ``dx``), where it divides ``duration`` into whole transitions (``m`` a multiple of
    7 for the 10 minutes); otherwise to the largest ``dt <= dt_0`` that does,
    ``duration / ceil(duration / dt_0)``, with ``d`` just below 0.2.
    """
    m = _check_cells(cells)
    if dt is None:
        dt = 0.1 * (7 / m) ** 2
        n = duration / dt
        if abs(n - round(n)) > STEP_TOL * n:
            dt = duration / math.ceil(n)
    return PhysicalScene(
        name="paper-experiment-physical",
        description="Glass beads of 2, 4 and 6 mm in a vibrated bed (Mizonov et al. 2017); "
        "D = 2 cm^2/min gives d = 0.2 at dx = 1 cm, dt = 0.1 min",
        references=(
            "V. Mizonov, I. Balagurov, H. Berthiaux, C. Gatumel, Particuology 31 (2017) 80-86",
        ),
        components=(Component(name="fine"), Component(name="middle"), Component(name="coarse")),
        height=7.0,
        cells=m,
        dispersion_coefficient=2.0,
        segregation_velocities=((0.0, 2.1, 2.95), (0.0, 0.0, 1.1), (0.0, 0.0, 0.0)),
        dt=dt,
        initial_layers=(
            Layer(component="fine", thickness=1.0),
            Layer(component="middle", thickness=2.0),
            Layer(component="coarse", thickness=4.0),
        ),
        duration=duration,
        time_unit="min",
        length_unit="cm",
    )
