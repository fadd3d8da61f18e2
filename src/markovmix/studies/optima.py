"""The optima of many members' curves at once: what a study's row holds.

For members that share a horizon, the sigma curves ``sig`` (K, G, N) (K transitions, G
members, N components) and the mean contents ``means`` (G, N) give every measure
elementwise in the members, so a group is evaluated in a few array operations, not a
:class:`~markovmix.measures.quality.Quality` per member:

- the ``global`` optimum of :func:`markovmix.measures.observables.optimum_details` of every
  curve (:func:`global_optima`: the first step within the noise floor of the best value),
  and the best value there;
- with a spec, the minimax compromise of :func:`markovmix.measures.observables.compromise`;
- what a design ranks by (:func:`extras`): whether the optimum is the last step, the
  compromise's worst ratio, the whole-mixture measure at a given time.

On the numba backend the optima are one compiled pass over the curves
(:func:`markovmix.engine.compiled.measure_optima`), with the numpy formulas' operations in
their order, so they are the same bits (``tests/test_sweeps.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from markovmix.engine.march import load_compiled
from markovmix.measures.observables import (
    HIGHER_IS_BETTER,
    NOISE,
    SEQUENTIAL,
    measure_components,
    measure_mixture,
    sigma_mixture,
    spec_ratios,
    windows,
)

__all__ = ["compromises", "extras", "global_optima", "group_optima", "measure_curves"]


def global_optima(curves: np.ndarray, higher_is_better: bool = False) -> np.ndarray:
    """The ``global`` optimum of :func:`markovmix.measures.observables.optimum_details` of
    every column of ``curves`` (K, ...) at once: the first step within the noise floor
    ``NOISE (max - min)`` of the best value (a study needs only this, for many curves)."""
    # the steps on a contiguous last axis: numpy's reductions along axis 0 of a wide
    # array are several times slower than the copy (min, max and the first match are
    # exact, so the result is the same)
    return first_best(np.ascontiguousarray(np.moveaxis(curves, 0, -1)), higher_is_better)


def first_best(curves: np.ndarray, higher_is_better: bool = False) -> np.ndarray:
    """:func:`global_optima` of ``curves`` (..., K), the steps on the last axis."""
    b = -curves if higher_is_better else curves
    lo = b.min(axis=-1)
    eps = NOISE * (b.max(axis=-1) - lo)
    return np.argmax(b <= (lo + eps)[..., None], axis=-1)


def measure_curves(
    sig: np.ndarray, means: np.ndarray, measure: str, particles: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """The measure's curves of a group: per component (K, G, N) and of the mixture (K, G)."""
    values = measure_components(measure, sig, means, particles)
    if measure == "sigma":
        return values, sigma_mixture(sig)
    # the components present differ between members
    G = sig.shape[1]
    mixture = np.stack(
        [measure_mixture(measure, sig[:, g], means[g], particles) for g in range(G)], axis=1
    )
    return values, mixture


def group_optima(
    sig: np.ndarray, means: np.ndarray, measure: str, particles: float | None, compiled: bool
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Per member, the optimum step and the best value of the mixture and of each
    component: ``g`` and ``best`` (G, N + 1), the mixture first; and the measure's curves
    where they were computed (``(values, mixture)``, None after the compiled pass).

    ``compiled``: use the compiled pass (numba loaded, fewer than
    :data:`~markovmix.measures.observables.SEQUENTIAL` components, whose sums are then
    sequential in numpy too).
    """
    K, G, N = sig.shape
    hib = measure in HIGHER_IS_BETTER
    cm = load_compiled() if compiled and N < SEQUENTIAL else None
    if cm is not None:
        # one compiled pass over the curves, the same bits as the numpy below; the
        # evaluation in numpy took a quarter of a sweep of paper-size members
        g = np.empty((G, N + 1), dtype=np.int64)
        best = np.empty((G, N + 1))
        cm.measure_optima(
            np.ascontiguousarray(sig.transpose(1, 0, 2)),
            np.ascontiguousarray(means, dtype=float),
            cm.MEASURE_CODES[measure],
            0.0 if particles is None else float(particles),
            hib,
            NOISE,
            g,
            best,
        )
        return g, best, None
    values, mixture = measure_curves(sig, means, measure, particles)
    # the curves with their steps on the last axis, as global_optima would copy them
    curves = np.empty((G, N + 1, K))
    curves[:, 0] = mixture.T
    curves[:, 1:] = values.transpose(1, 2, 0)
    g = first_best(curves, hib)
    best = np.take_along_axis(curves, g[:, :, None], axis=2)[:, :, 0]
    return g, best, (values, mixture)


def compromises(
    values: np.ndarray, names: Sequence[str], spec: Mapping[str, float], higher_is_better: bool
) -> tuple[list[int], list[float], list[list[list[int]]]]:
    """Per member, the minimax transition of the spec (the first on ties, as
    :func:`markovmix.measures.observables.compromise`), the worst ratio there and the
    windows in which every specified component meets it (as
    :func:`markovmix.measures.observables.spec_windows`); ``values`` (K, G, N) are the
    components' curves."""
    idx = [list(names).index(x) for x in spec]
    r = spec_ratios(
        values[:, :, idx], np.array(list(spec.values())), higher_is_better=higher_is_better
    )
    worst = np.max(r, axis=-1)  # (K, G)
    c = np.argmin(worst, axis=0)
    met = worst <= 1.0
    spans = [windows(met[:, j]) for j in range(met.shape[1])]
    return c.tolist(), worst[c, np.arange(worst.shape[1])].tolist(), spans


def extras(
    g: np.ndarray,
    K: int,
    ratios: list[float] | None,
    mixture: np.ndarray | None,
    durations: Sequence[float | None],
    at_time: float | None,
) -> list[dict[str, Any]]:
    """What a design ranks by, per member: ``at_end`` (the mixture's optimum on the last of
    2+ steps), ``compromise_ratio`` (with a spec) and ``at_time`` (the whole-mixture
    measure at that time, None after the run; ``mixture`` (K, G) is then needed)."""
    last = K - 1 if K > 1 else -1
    out = []
    for j, k0 in enumerate(g[:, 0].tolist()):
        extra: dict[str, Any] = {"at_end": k0 == last}
        if ratios is not None:
            extra["compromise_ratio"] = ratios[j]
        if at_time is not None:
            assert mixture is not None
            dt = durations[j]
            k = round(at_time / (1.0 if dt is None else dt))
            extra["at_time"] = float(mixture[k, j]) if 0 <= k < K else None
        out.append(extra)
    return out
