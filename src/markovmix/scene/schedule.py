"""Operating schedules: stages applied in order, with the vessel turned over between them.

A scene's ``schedule`` is a list of stages (docs/design.md, "Schedules"):

- ``{"steps": K, ...}`` runs ``K`` transitions with any of ``dispersion``,
  ``segregation_rates``, ``lateral_dispersion`` and the flow's ``throughput`` and ``feed``
  changed for that stage (the scene's own values otherwise);
- ``{"invert": true}`` turns the bed upside down: the level order of every column is
  reversed. It takes no transition.

A physical scene's stages give ``duration`` instead of ``steps`` and its own coefficients
(``dispersion_coefficient``, ``segregation_velocities``, ``axial_dispersion_coefficient``,
the flow's ``velocity`` and ``feed``), converted with the scene's ``dt``.

The scene's ``steps`` (``duration``) is the schedule's total; a scene may leave it out,
and a scene that gives both with another total is refused, naming both. Every stage is
checked as a scene is: its values by the same rules, its validity bound when it runs.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag, field_validator

from markovmix.scene.frozen import FrozenDict, FrozenModel, Matrix
from markovmix.scene.grid import lateral_problem, throughput_problem


def _stage_kind(v: Any) -> str:
    """Which stage a stage object is: an inversion when it says ``invert``."""
    if isinstance(v, dict):
        return "invert" if "invert" in v else "run"
    return "invert" if isinstance(v, InvertStage | PhysicalInvertStage) else "run"


class InvertStage(FrozenModel):
    """Turn the bed upside down: reverse the level order of every column (no transition).
    Every stage is frozen, as every part of a scene (:mod:`markovmix.scene.frozen`)."""

    invert: Literal[True] = Field(description="Turn the vessel over.")


class StageFlow(FrozenModel):
    """What a stage changes of a chain scene's flow."""

    throughput: float | None = Field(default=None, description="This stage's throughput f.")
    feed: FrozenDict[str, float] | None = Field(
        default=None, description="This stage's feed composition, summing to 1."
    )

    @field_validator("throughput")
    @classmethod
    def _throughput(cls, v: float | None) -> float | None:
        problem = None if v is None else throughput_problem(v, "throughput")
        if problem:
            raise ValueError(problem)
        return v


class RunStage(FrozenModel):
    """Run ``steps`` transitions, with the fields given here in place of the scene's."""

    steps: int = Field(ge=0, le=100_000_000, description="Transitions of this stage.")
    dispersion: float | None = Field(default=None, description="This stage's d.")
    segregation_rates: Matrix | None = Field(default=None, description="This stage's N x N rates.")
    lateral_dispersion: float | None = Field(default=None, description="This stage's d_h.")
    flow: StageFlow | None = Field(default=None, description="This stage's flow changes.")

    @field_validator("lateral_dispersion")
    @classmethod
    def _lateral(cls, v: float | None) -> float | None:
        problem = None if v is None else lateral_problem(v)
        if problem:
            raise ValueError(problem)
        return v

    def overrides(self) -> dict[str, Any]:
        """What the stage changes, as the scene's fields (``flow`` as the flow's)."""
        out = self.model_dump(exclude_none=True, exclude={"steps"})
        return out


class PhysicalInvertStage(InvertStage):
    """:class:`InvertStage` of a physical scene."""


class PhysicalStageFlow(FrozenModel):
    """What a stage changes of a physical scene's flow."""

    velocity: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    feed: FrozenDict[str, float] | None = None


class PhysicalRunStage(FrozenModel):
    """Run for ``duration``, with the coefficients given here in place of the scene's."""

    duration: float = Field(ge=0.0, allow_inf_nan=False, description="This stage's duration.")
    dispersion_coefficient: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    segregation_velocities: Matrix | None = None
    axial_dispersion_coefficient: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    flow: PhysicalStageFlow | None = None

    def overrides(self) -> dict[str, Any]:
        """What the stage changes, as the physical scene's fields."""
        return self.model_dump(exclude_none=True, exclude={"duration"})


#: A stage of a chain scene's schedule.
Stage = Annotated[
    Annotated[RunStage, Tag("run")] | Annotated[InvertStage, Tag("invert")],
    Discriminator(_stage_kind),
]
#: A stage of a physical scene's schedule.
PhysicalStage = Annotated[
    Annotated[PhysicalRunStage, Tag("run")] | Annotated[PhysicalInvertStage, Tag("invert")],
    Discriminator(_stage_kind),
]


def total_steps(schedule: Any) -> int | None:
    """The transitions of a schedule as given in a scene file (a list of dicts or stages):
    the sum of its stages' ``steps``; None where a stage's ``steps`` is not a whole number
    (the stage's own check then says so), or where ``schedule`` is not a list (the field's
    own check says so)."""
    if not isinstance(schedule, (list, tuple)):
        return None
    total = 0
    for st in schedule:
        steps = st.get("steps", 0) if isinstance(st, dict) else getattr(st, "steps", 0)
        if isinstance(steps, bool) or not isinstance(steps, int):
            return None
        total += steps
    return total


def total_duration(schedule: Any) -> float | None:
    """The duration of a physical schedule as given: the sum of its stages' durations; None
    where a duration is not a finite number or ``schedule`` is not a list (their own checks
    say so)."""
    if not isinstance(schedule, (list, tuple)):
        return None
    total = 0.0
    for st in schedule:
        t = st.get("duration", 0.0) if isinstance(st, dict) else getattr(st, "duration", 0.0)
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            return None
        total += t
    return total
