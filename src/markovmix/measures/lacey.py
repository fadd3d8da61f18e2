"""The random-mixture variance of Lacey's index from what a sample holds.

Lacey's index ``M_a = (s0_a^2 - sigma_a^2) / (s0_a^2 - sr_a^2)`` compares the variance over
samples (cells) with two limits: ``s0_a^2 = p_a (1 - p_a)``, every sample pure, and
``sr_a^2``, the variance that a random mixture still has because a sample holds a finite
number of particles. A sample (a cell) of solid volume ``V`` holding particles of volume
``v_b`` of each component ``b``, in volume fractions ``p_b``, has (Stange 1954, for any
number of components; Poole, Taylor & Wall 1964 for two)

    sr_a^2 = p_a [ (1 - p_a)^2 v_a + p_a sum_{b != a} p_b v_b ] / V
           = p_a [ (1 - p_a)^2 / n_a + p_a sum_{b != a} p_b / n_b ]

with ``n_b = V / v_b`` the number of particles of component ``b`` alone that fill a sample.
For two components it is Poole's ``sr^2 = p q (p v_q + q v_p) / V``; for particles of one
size (every ``n_b = n``) it is the textbook ``p_a (1 - p_a) / n``. The fractions are by
volume, as the chain's are; Stange's and Poole's fractions by mass give the same formula
with masses for volumes, and the particle volumes here are those of spheres,
``v_b = pi d_b^3 / 6`` (a mean particle volume of a size distribution adds its
``1 + c_b^2``, ``c_b`` the coefficient of variation of the particle volume; give the
counts directly for that).

A sample is described in one of three ways (``particles`` of
:meth:`markovmix.results.chain.Result.measure`):

- a number ``n``: particles per sample, all of one size;
- ``{name: n_b}``: per component, how many of its particles fill a sample alone;
- a :class:`Sample`: the sample's volume (or mass, with the components' densities) and each
  component's particle diameter, in consistent units (cm^3, cm and g/cm^3, say).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from markovmix.errors import MarkovmixError

__all__ = ["Particles", "Sample", "check_particle_form", "particle_counts", "random_variance"]


def _positive(x: Any, what: str, fix: str) -> float:
    if (
        isinstance(x, bool)
        or not isinstance(x, (int, float, np.integer, np.floating))
        or not (math.isfinite(x) and x > 0)
    ):
        raise MarkovmixError(f"{what} is {x!r}; give a finite number > 0, e.g. {fix}")
    return float(x)


@dataclass(frozen=True)
class Sample:
    """What one sample (a cell) holds, for Lacey's random-mixture variance (module
    docstring).

    Attributes
    ----------
    diameter : particle diameter by component name (spheres: ``v = pi d^3 / 6``)
    volume : the sample's solid volume, in the cube of the diameter's unit
    mass : instead of ``volume``, the sample's mass; needs ``density``
    density : particle density by component name (with ``mass``): the sample's solid
        volume is ``mass / sum_b p_b rho_b`` (volume fractions ``p_b``)
    """

    diameter: Mapping[str, float]
    volume: float | None = None
    mass: float | None = None
    density: Mapping[str, float] | None = None

    def __post_init__(self) -> None:
        if (self.volume is None) == (self.mass is None):
            raise MarkovmixError(
                "a Sample needs its volume or its mass (one of them); e.g. "
                "Sample(diameter={'fine': 0.05, 'coarse': 0.2}, volume=1.0)"
            )
        if not isinstance(self.diameter, Mapping) or not self.diameter:
            raise MarkovmixError(
                f"Sample diameter is {self.diameter!r}; give the particle diameter by "
                "component name, e.g. {'fine': 0.05, 'coarse': 0.2}"
            )
        for n, d in self.diameter.items():
            _positive(d, f"the particle diameter of {n}", f"{n}=0.05")
        if self.volume is not None:
            _positive(self.volume, "the sample volume", "1.0")
        if self.mass is not None:
            _positive(self.mass, "the sample mass", "1.5")
            if not isinstance(self.density, Mapping) or not self.density:
                raise MarkovmixError(
                    "a Sample given by its mass needs the particle density by component "
                    "name, e.g. density={'fine': 2.5, 'coarse': 2.5}; or give its volume"
                )
            for n, r in self.density.items():
                _positive(r, f"the particle density of {n}", f"{n}=2.5")
        elif self.density is not None:
            raise MarkovmixError(
                "a Sample given by its volume needs no density (it turns a mass into a "
                "volume); drop density, or give mass instead of volume"
            )

    def counts(self, names: Sequence[str], means: np.ndarray) -> np.ndarray:
        """``n_b = V / (pi d_b^3 / 6)`` of each component, array (..., N) (means of shape
        (..., N): the sample volume of a mass depends on the fractions).

        Raises
        ------
        MarkovmixError
            A component without a diameter (or density, with a mass), or an unknown name.
        """
        _known(self.diameter, names, "Sample diameter", need_all=True)
        v = np.array([math.pi * float(self.diameter[n]) ** 3 / 6 for n in names])
        if self.volume is not None:
            return float(self.volume) / v
        assert self.density is not None and self.mass is not None
        _known(self.density, names, "Sample density", need_all=True)
        rho = np.array([float(self.density[n]) for n in names])
        V = float(self.mass) / (np.asarray(means, dtype=float) @ rho)
        return np.asarray(V)[..., None] / v

    def to_dict(self) -> dict[str, Any]:
        """The description as given (JSON-ready)."""
        out: dict[str, Any] = {"diameter": dict(self.diameter)}
        if self.volume is not None:
            out["volume"] = self.volume
        else:
            out["mass"] = self.mass
            out["density"] = dict(self.density or {})
        return out


#: What ``particles`` may be (module docstring).
Particles = float | Mapping[str, float] | Sample | None


def _known(values: Mapping[str, float], names: Sequence[str], what: str, need_all: bool) -> None:
    unknown = [n for n in values if n not in names]
    if unknown:
        raise MarkovmixError(
            f"{what}: unknown component(s) {unknown}; the components are {list(names)}"
        )
    missing = [n for n in names if n not in values]
    if need_all and missing:
        raise MarkovmixError(
            f"{what}: no value for {missing}; every component has particles in a sample, "
            f"so give one for each of {list(names)}"
        )


def check_particle_form(particles: Any) -> Particles:
    """``particles`` if it is one of the forms of the module docstring, checked as far as
    it goes without the scene: a number > 1, a mapping of numbers > 1, or a
    :class:`Sample`.

    Raises
    ------
    MarkovmixError
        Any other value, or a count that is not a finite number > 1.
    """
    if particles is None or isinstance(particles, Sample):
        return particles
    if isinstance(particles, Mapping):
        if not particles:
            raise MarkovmixError(
                "particles is empty; give the particles of each component that fill a cell, "
                "e.g. {'fine': 5000, 'coarse': 80}"
            )
        for n, x in particles.items():
            _count(x, f"particles of {n}")
        return {str(n): float(x) for n, x in particles.items()}
    return _count(particles, "particles")


def _count(x: Any, what: str) -> float:
    if (
        isinstance(x, bool)
        or not isinstance(x, (int, float, np.integer, np.floating))
        or not math.isfinite(x)
        or x <= 1
    ):
        raise MarkovmixError(
            f"{what} is {x!r}; give the number of particles per cell, a finite number > 1 "
            "(or None for a random-mixture variance of 0)"
        )
    return float(x)


def particle_counts(
    particles: Particles, names: Sequence[str], means: np.ndarray
) -> np.ndarray | float | None:
    """``particles`` as what the measures take: None, a number (one size) or the array
    ``n_b`` (..., N) of each component's particles that fill a sample.

    Raises
    ------
    MarkovmixError
        A form :func:`check_particle_form` refuses, an unknown or missing component, or a
        :class:`Sample` whose counts are not all > 1 (a sample smaller than a particle).
    """
    p = check_particle_form(particles)
    if p is None or isinstance(p, float):
        return p
    if isinstance(p, Sample):
        n = p.counts(names, means)
        if np.any(~(n > 1)):
            a = int(np.argwhere(~(n > 1))[0][-1])
            raise MarkovmixError(
                f"the sample holds {float(np.min(n[..., a])):.3g} particles of {names[a]}; a "
                "sample (a cell) must hold more than one of each: check the units of its "
                "volume or mass against the diameters"
            )
        return n
    assert isinstance(p, Mapping)
    _known(p, names, "particles", need_all=True)
    return np.array([p[n] for n in names])


def random_variance(means: np.ndarray, counts: np.ndarray | float) -> np.ndarray:
    """Stange's random-mixture variance of each component (module docstring),
    ``sr_a^2 = p_a [(1 - p_a)^2 / n_a + p_a sum_{b != a} p_b / n_b]``, array (..., N).

    Parameters
    ----------
    means : array (..., N), the volume fractions ``p``
    counts : the particles ``n`` per sample (one size) or array (..., N) of ``n_b``
    """
    p = np.asarray(means, dtype=float)
    inv = 1.0 / np.broadcast_to(np.asarray(counts, dtype=float), p.shape)
    others = (p * inv).sum(axis=-1, keepdims=True) - p * inv
    return p * ((1.0 - p) ** 2 * inv + p * others)
