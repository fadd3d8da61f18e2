"""What a scene adds to be a grid of columns or a continuous mixer: the flow, and the
checks of a grid's state and of a feed (docs/continuous.md).

A chain scene is one column of ``m`` cells. With ``columns = w > 1`` it is ``w`` columns
side by side (column 1 at the feed end), each a chain, exchanging the fraction
``lateral_dispersion`` (``d_h``) of every cell with each horizontal neighbour at its level
every transition. With a :class:`Flow` the columns are a continuous mixer: every cell
passes the fraction ``throughput`` (``f``) of its content to the next column, the last
column discharges it and the first receives the feed (:mod:`markovmix.engine.kernel`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import Field, field_validator, model_validator

from markovmix.scene.frozen import FrozenDict, FrozenModel

#: A feed's fractions must sum to 1 within this tolerance.
FEED_SUM_TOL = 1e-9
#: The largest lateral dispersion: each cell exchanges ``d_h`` with each of two
#: neighbours, which leaves ``1 - 2 d_h >= 0`` in place.
MAX_LATERAL = 0.5


def lateral_problem(dh: float, field: str = "lateral_dispersion") -> str | None:
    """The message for a lateral dispersion outside ``0 <= 2 d_h <= 1``, or None."""
    if isinstance(dh, bool) or not isinstance(dh, (int, float)) or not math.isfinite(dh):
        return f"{field} is {dh!r}; give a finite number 0 <= d_h <= {MAX_LATERAL:g}"
    if not 0 <= dh <= MAX_LATERAL:
        return (
            f"{field} is {dh!r}: the lateral exchange keeps every fraction in [0, 1] only "
            f"for 2 d_h <= 1; give 0 <= d_h <= {MAX_LATERAL:g} (a smaller dt lowers "
            "d_h = D_ax dt/dx^2)"
        )
    return None


def throughput_problem(f: float, field: str = "flow.throughput") -> str | None:
    """The message for a throughput outside ``0 <= f <= 1``, or None."""
    if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f):
        return f"{field} is {f!r}; give a finite fraction 0 <= f <= 1"
    if not 0 <= f <= 1:
        return (
            f"{field} is {f!r}: the transport passes the fraction f of every cell to the next "
            "column, which keeps every fraction in [0, 1] only for 0 <= f <= 1; give "
            "0 <= f <= 1 (a smaller dt lowers f = u dt/dx)"
        )
    return None


def feed_problems(
    feed: Mapping[str, float], names: Sequence[str], field: str = "flow.feed"
) -> list[str]:
    """Problems of a feed composition ``{component: fraction}``: known names, fractions in
    [0, 1] that sum to 1."""
    problems = []
    unknown = [n for n in feed if n not in names]
    if unknown:
        problems.append(
            f"{field} names {unknown}, not components of the scene; the components are "
            f"{list(names)}"
        )
    for n, x in feed.items():
        if not (math.isfinite(x) and 0 <= x <= 1):
            problems.append(f"{field}[{n!r}] is {x!r}; give a fraction in [0, 1]")
    if not problems:
        total = math.fsum(feed.values())
        if abs(total - 1.0) > FEED_SUM_TOL:
            problems.append(
                f"{field} sums to {total:.12g}; give fractions that sum to 1 (components left "
                "out are not fed)"
            )
    return problems


def sd_problems(
    sd: Mapping[str, float], names: Sequence[str], field: str = "flow.feed_sd"
) -> list[str]:
    """Problems of feed fluctuations ``{component: sd}``: known names other than the last
    component (which takes the rest), finite and ``>= 0``."""
    problems = []
    for n, x in sd.items():
        if n not in names:
            problems.append(
                f"{field} names {n!r}, not a component; the components are {list(names)}"
            )
        elif names and n == names[-1]:
            problems.append(
                f"{field} gives {n!r}, the last component, which takes the rest of every "
                "feed (1 minus the others); give the sd of the other components"
            )
        elif not (math.isfinite(x) and x >= 0):
            problems.append(f"{field}[{n!r}] is {x!r}; give a standard deviation >= 0")
    return problems


class FlowBase(FrozenModel):
    """The feed of a continuous mixer: a composition, its fluctuations, or a file
    (frozen, as every part of a scene: :mod:`markovmix.scene.frozen`)."""

    feed: FrozenDict[str, float] | None = Field(
        default=None,
        description="The feed's composition {component: fraction}, summing to 1 (components "
        "left out are not fed).",
        examples=[{"fine": 0.2, "middle": 0.3, "coarse": 0.5}],
    )
    feed_sd: FrozenDict[str, float] | None = Field(
        default=None,
        description="Independent normal fluctuations of each transition's feed, {component: "
        "sd}, for every component but the last, which takes the rest; a draw below 0 is 0, "
        "and drawn fractions that add up to more than 1 are scaled to 1 (docs/continuous.md).",
        examples=[{"fine": 0.02}],
    )
    seed: int = Field(
        default=0, ge=0, description="Seed of the feed's fluctuations (the same run every time)."
    )
    profile: tuple[float, ...] | None = Field(
        default=None,
        description="The relative throughput of each level, from the top (default: the same "
        "at every level); scaled to mean 1, so that level j passes f p_j / mean(p) where f is "
        "the mean throughput. A profile lets components that segregate to faster levels "
        "leave sooner (docs/continuous.md).",
        examples=[[2.0, 1.5, 1.0, 0.5]],
    )
    feed_file: str | None = Field(
        default=None,
        description="Instead of feed: a CSV whose first column is the transition (or, in a "
        "physical scene, the time) from which each row's composition is fed, then one column "
        "per component.",
    )

    @field_validator("profile")
    @classmethod
    def _profile_values(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is None:
            return v
        if not v or not all(math.isfinite(x) and x >= 0 for x in v) or not any(x > 0 for x in v):
            raise ValueError(
                "profile gives each level's relative throughput: give one finite number >= 0 "
                "per level, not all 0"
            )
        return v

    def levels(self, cells: int) -> list[float] | None:
        """The profile scaled to mean 1 (None: uniform)."""
        if self.profile is None:
            return None
        try:
            mean = math.fsum(self.profile) / len(self.profile)
        except OverflowError:  # levels near the largest float: the same ratios, scaled
            top = max(self.profile)
            rel = [x / top for x in self.profile]
            mean_rel = math.fsum(rel) / len(rel)
            return [r / mean_rel for r in rel]
        return [x / mean for x in self.profile]

    @field_validator("feed")
    @classmethod
    def _feed_values(cls, v: FrozenDict[str, float] | None) -> FrozenDict[str, float] | None:
        if v is not None and not v:
            raise ValueError("feed is empty; give at least one component's fraction")
        return v

    @model_validator(mode="after")
    def _one_feed(self) -> FlowBase:
        if (self.feed is None) == (self.feed_file is None):
            raise ValueError("give exactly one of feed and feed_file")
        if self.feed_sd is not None and self.feed is None:
            raise ValueError("feed_sd fluctuates a feed composition: give feed with it")
        return self


class Flow(FlowBase):
    """The flow of a chain scene's columns (a continuous mixer)."""

    throughput: float = Field(
        description="The fraction f of every cell passed to the next column per transition "
        "(0 <= f <= 1); the last column discharges it, the first receives the feed.",
        examples=[0.2],
    )

    @field_validator("throughput")
    @classmethod
    def _throughput(cls, v: float) -> float:
        problem = throughput_problem(v, "throughput")
        if problem:
            raise ValueError(problem)
        return v


def state_shape(state: Sequence[Any]) -> tuple[int, int, int] | None:
    """``(N, m, w)`` of an initial state given as N x m (``w = 0``: every column alike) or
    N x m x w (level from the top, column from the feed end); None when the nesting is not
    one of these (the field's own checks say what)."""
    if not state or not isinstance(state[0], (list, tuple)) or not state[0]:
        return None
    first = state[0][0]
    if isinstance(first, (list, tuple)):
        return len(state), len(state[0]), len(first)
    return len(state), len(state[0]), 0


def profile_problems(flow: FlowBase, cells: int, throughput: float | None) -> list[str]:
    """Problems of a flow's level profile: one entry per level, and (with a throughput) the
    transport's bound at the fastest level, ``f max(p) / mean(p) <= 1``."""
    if flow.profile is None:
        return []
    if len(flow.profile) != cells:
        return [
            f"flow.profile has {len(flow.profile)} levels but the scene has {cells} cells; "
            "give one relative throughput per level, from the top"
        ]
    scaled = flow.levels(cells)
    assert scaled is not None
    if throughput is not None and throughput * max(scaled) > 1:
        return [
            f"flow.profile: the fastest level passes f p_j / mean(p) = "
            f"{throughput * max(scaled):.4g} > 1 of its content per transition, beyond the "
            "transport's bound; give a smaller throughput or a flatter profile"
        ]
    return []
