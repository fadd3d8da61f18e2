"""The free parameters of a physical fit: their names, values, units and box.

The free parameters are physical: ``dispersion_coefficient`` ``D`` (length^2/time) and
velocities ``segregation_velocities[a][b]`` ``V`` (length/time), by index or component
name, shared by every experiment of a fit. A parameter vector ``x`` sets the free
entries of a scene's ``(D, V)`` and leaves the others at the scene's values
(:func:`rates_at`). The default box of a parameter is ``[0, DEFAULT_SPAN x start]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from markovmix.errors import FitError
from markovmix.fitting.parameters import Bounds, named_bounds, resolve_entries
from markovmix.scene.physical import PhysicalScene

#: Default box of a free parameter: ``[0, DEFAULT_SPAN * start]``.
DEFAULT_SPAN = 4.0


@dataclass(frozen=True)
class PhysParameter:
    """A free physical parameter: ``dispersion_coefficient`` or one velocity ``[a][b]``."""

    name: str
    a: int = -1
    b: int = -1

    @property
    def is_velocity(self) -> bool:
        return self.a >= 0

    def value(self, scene: PhysicalScene) -> float:
        return float(
            scene.segregation_velocities[self.a][self.b]
            if self.is_velocity
            else scene.dispersion_coefficient
        )

    def unit(self, scene: PhysicalScene) -> str:
        L, T = scene.length_unit, scene.time_unit
        return f"{L}/{T}" if self.is_velocity else f"{L}^2/{T}"


def resolve_physical_free(scene: PhysicalScene, free: Sequence[str]) -> list[PhysParameter]:
    """The free parameters named by ``free``, in order, without repeats.

    Accepted: ``dispersion_coefficient``; ``segregation_velocities`` (every non-zero
    entry ``a < b``); ``segregation_velocities[a][b]`` by index or component name.
    """

    def unknown(raw: str) -> str:
        name = raw.strip()
        chain = name == "dispersion" or name.startswith("segregation_rates")
        return (
            f"unknown free parameter {raw!r} for a physical scene; use "
            "'dispersion_coefficient', 'segregation_velocities' (all non-zero) or one "
            "entry such as 'segregation_velocities[0][2]'"
            + (" (the chain's dispersion and rates follow from these)" if chain else "")
        )

    return resolve_entries(
        free,
        scalar="dispersion_coefficient",
        matrix="segregation_velocities",
        values=scene.segregation_velocities,
        names=scene.component_names,
        make=lambda name, a, b: PhysParameter(name, a, b),
        what=("velocity", "velocities"),
        unknown=unknown,
    )


def physical_bounds(
    params: Sequence[PhysParameter],
    scene: PhysicalScene,
    bounds: Bounds | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(lo, hi)`` of the free parameters: ``bounds`` by parameter or by the
    group ``segregation_velocities`` (:func:`~markovmix.fitting.parameters.named_bounds`),
    else ``[0, DEFAULT_SPAN x start]``; every box must have ``0 <= lo < hi``, finite.

    Raises
    ------
    FitError
        A bound that is not a pair of numbers or not ``0 <= lo < hi``, or no bound for a
        parameter that starts at 0 (no default box exists).
    """
    groups = {"segregation_velocities"} if any(p.is_velocity for p in params) else set()
    bounds = named_bounds(
        bounds,
        [p.name for p in params],
        groups,
        lambda name: [p.name for p in resolve_physical_free(scene, [name])],
    )
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for i, p in enumerate(params):
        pair = bounds.get(p.name, bounds.get("segregation_velocities") if p.is_velocity else None)
        if pair is None:
            v = p.value(scene)
            if not v > 0:
                raise FitError(
                    f"{p.name} starts at {v:g}, so no default range [0, "
                    f"{DEFAULT_SPAN:g} x start] exists; give --bound "
                    f"{p.name}=LO,HI or a positive start value in the scene"
                )
            pair = (0.0, DEFAULT_SPAN * v)
        try:
            a, b = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise FitError(
                f"bounds of {p.name}: {pair!r} is not a pair of numbers (lo, hi)"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise FitError(
                f"bounds of {p.name}: ({a:g}, {b:g}) must satisfy 0 <= lo < hi, "
                f"finite ({p.unit(scene)})"
            )
        lo[i], hi[i] = a, b
    return lo, hi


def rates_at(
    sc: PhysicalScene, params: Sequence[PhysParameter], x: np.ndarray
) -> tuple[float, np.ndarray]:
    """``(D, V)`` of ``sc`` with the free parameters set to ``x``: ``D = x_i`` for the
    dispersion coefficient, ``V[a, b] = x_i`` for a velocity, the scene's values elsewhere."""
    V = np.array(sc.segregation_velocities, dtype=float)
    D = float(sc.dispersion_coefficient)
    for i, p in enumerate(params):
        if p.is_velocity:
            V[p.a, p.b] = x[i]
        else:
            D = float(x[i])
    return D, V
