"""From a validated :class:`~markovmix.scene.spec.Scene` to the plain arrays the kernel uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from markovmix.engine.kernel import validity_bound
from markovmix.scene.spec import Scene


@dataclass(frozen=True)
class Compiled:
    """A scene as arrays. ``state`` is normalised so that every cell sums to 1.

    ``cell_sum_deviation`` is the largest ``|sum_a S[a, j] - 1|`` of the scene's
    initial state before normalising (0.0 when it was exact to rounding).
    """

    name: str
    names: tuple[str, ...]
    nu: np.ndarray  # (N, N)
    d: float
    state: np.ndarray  # (N, m)
    steps: int
    bound: float  # validity_bound(nu, d); <= 1 means no run-time check is needed
    cell_sum_deviation: float
    transition_duration: float | None
    time_unit: str
    height: float | None = None  # bed height, when the scene gives it (physical scenes)
    length_unit: str | None = None
    rule: str = "proportional"  # the exchange rule (markovmix.engine.kernel.RULES)


def compile_scene(scene: Scene) -> Compiled:
    """Arrays for ``scene``; the initial state's cells are rescaled to sum to exactly 1."""
    nu = np.array(scene.segregation_rates, dtype=float)
    S = np.array(scene.initial_state, dtype=float)
    sums = S.sum(axis=0)
    dev = float(np.max(np.abs(sums - 1.0)))
    if dev > 0:
        S = S / sums
    return Compiled(
        name=scene.name or "scene",
        names=tuple(scene.component_names),
        nu=nu,
        d=float(scene.dispersion),
        state=S,
        steps=scene.steps,
        bound=float(validity_bound(nu, scene.dispersion)),
        cell_sum_deviation=dev,
        transition_duration=scene.transition_duration,
        time_unit=scene.time_unit,
        height=scene.bed_height,
        length_unit=(scene.length_unit or "m") if scene.bed_height is not None else None,
        rule=scene.rule,
    )
