"""Synthetic measurements with known truth, for testing fits and measuring the coverage of
their intervals: a chain scene's profiles plus Gaussian noise (:func:`synthesize`), and a
physical scene's layer averages plus Gaussian noise (:func:`synthesize_physical`),

    f = S_k[a, j] + e    or    f = sum_j W_j S(t)[a, j] + e,    e ~ N(0, sd^2),

independently for every point and repeat, not clipped, so that the noise model is the
fits' likelihood exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real

import numpy as np

from markovmix.arguments import check_seed
from markovmix.errors import FitError, MarkovmixError
from markovmix.fitting.data import (
    DepthMeasurements,
    Measurements,
    make_depth_measurements,
    make_measurements,
)
from markovmix.fitting.experiments import Experiment
from markovmix.fitting.model import check_unscheduled, profiles
from markovmix.scene.compile import compile_scene
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene


def noise_sd(sd: object, with_sd: bool) -> float:
    """``sd`` as the noise's standard deviation, checked: a finite number ``>= 0``; 0 gives
    exact data, which an ``sd`` column cannot carry (the fit weighs by ``1 / sd``).

    Raises
    ------
    MarkovmixError
        ``sd`` negative, not finite or not a number; ``sd = 0`` with ``with_sd``.
    """
    s = float(sd) if isinstance(sd, Real) and not isinstance(sd, bool) else math.nan
    if not (math.isfinite(s) and s >= 0):
        raise MarkovmixError(
            f"sd is {sd!r}; give the noise's standard deviation, a finite number >= 0 "
            "(0 for exact data)"
        )
    if s == 0 and with_sd:
        raise MarkovmixError(
            "sd is 0 (exact data) but with_sd is True, and an sd column must be > 0 (the "
            "fit weighs each point by 1 / sd); pass with_sd=False, or a positive sd"
        )
    return s


def synthesize(
    scene: Scene,
    steps: Sequence[int],
    *,
    sd: float,
    seed: int | np.random.Generator | None,
    repeats: int = 1,
    with_sd: bool = True,
) -> Measurements:
    """Synthetic measurements: the scene's profiles at ``steps`` plus Gaussian noise.

    ``f = S_k[a, j] + e`` with ``e ~ N(0, sd^2)`` independently for every
    component, cell, step and repeat (no clipping, so the noise model is exact).

    Parameters
    ----------
    scene : the "true" scene
    steps : measured transitions (distinct, >= 0)
    sd : noise standard deviation (>= 0; 0 gives exact data and needs ``with_sd=False``)
    seed : the noise's seed, or a ``numpy.random.Generator`` (explicit: no hidden seed)
    repeats : rows per (step, component, cell)
    with_sd : write the ``sd`` column (else the fit must estimate the scatter)
    """
    if not isinstance(scene, Scene):
        raise MarkovmixError(
            f"scene is {type(scene).__name__}, not a chain Scene; "
            + (
                "a physical scene: use synthesize_physical(scene, times, ...), or "
                "synthesize(scene.to_scene(), ...) for the chain it discretises to"
                if isinstance(scene, PhysicalScene)
                else "give the Scene whose profiles are the truth (load_scene)"
            )
        )
    noise_sd(sd, with_sd)
    check_unscheduled(scene, "synthesize")
    ks = np.unique(np.asarray(steps, dtype=np.int64))
    c = compile_scene(scene)
    P = profiles(c.state, c.nu[None], np.array([c.d]), ks, rule=c.rule)[0]  # (K, N, m)
    K, N, m = P.shape
    kk, aa, jj = (
        g.ravel() for g in np.meshgrid(np.arange(K), np.arange(N), np.arange(m), indexing="ij")
    )
    kk, aa, jj = (np.tile(g, repeats) for g in (kk, aa, jj))
    f = P[kk, aa, jj] + check_seed(seed).normal(0.0, sd, size=kk.size)
    return make_measurements(
        scene,
        ks[kk],
        aa,
        jj + 1,
        f,
        sd if with_sd else None,
        source=f"synthetic ({scene.name or 'scene'}, sd {sd:g})",
    )


def synthesize_physical(
    scene: PhysicalScene,
    times: Sequence[float],
    layers: Sequence[tuple[float, float]] | None = None,
    *,
    sd: float,
    seed: int | np.random.Generator | None,
    model: str = "chain",
    cells: int | None = None,
    scheme: str = "upwind",
    repeats: int = 1,
    with_sd: bool = True,
    source: str | None = None,
) -> DepthMeasurements:
    """Synthetic measurements of a physical scene: layer averages plus Gaussian noise.

    ``f = sum_j W_j S(t)[a, j] + e``, ``e ~ N(0, sd^2)`` independently for every time,
    component, layer and repeat (no clipping). The model is that of a fit with the same
    ``model`` and ``cells`` whose box is the scene's own values (so a chain scene with an
    explicit ``dt`` is marched with that ``dt``). With ``dt = "auto"`` that is the ``dt``
    of the truth's own corner, which a fit chooses for its box instead: to fit synthetic
    chain data back without a ``dt`` mismatch, give the scene an explicit ``dt``.

    Parameters
    ----------
    scene : the truth
    times : measurement times (0..duration)
    layers : measured layers ``(top, bottom)``; default the scene's cells
    sd, seed, repeats, with_sd : the noise (sd >= 0; 0 gives exact data and needs
        ``with_sd=False``), the generator, rows per point, write an sd column
    model, cells : the model that generates the data and its cells (default the scene's)
    scheme : the continuous model's scheme ("upwind" or "muscl"; the chain is upwind): a
        fine continuum with ``"muscl"`` stands for a real powder, whose measured
        profiles no coarse model reproduces exactly (docs/fitting.md)
    """
    if not isinstance(scene, PhysicalScene):
        raise FitError(
            f"scene is {type(scene).__name__}, not a PhysicalScene; "
            + (
                "a chain scene: use synthesize(scene, steps, ...)"
                if isinstance(scene, Scene)
                else "give the physical scene that is the truth (load_physical)"
            )
        )
    noise_sd(sd, with_sd)
    check_unscheduled(scene, "synthesize_physical")
    if model == "chain" and scheme != "upwind":
        raise FitError(
            f"scheme {scheme!r} is a scheme of the continuous model; the chain is upwind: "
            "give model='continuous' with it"
        )
    tt, aa, top, bottom = _points(scene, times, layers, repeats)
    label = source or f"synthetic ({scene.name or 'scene'}, sd {sd:g})"
    probe = make_depth_measurements(scene, tt, aa, top, bottom, np.zeros(tt.size), source=label)
    V = np.array(scene.segregation_velocities, dtype=float)
    e = Experiment(
        scene,
        probe,
        [],
        m=cells or scene.cells,
        model=model,
        corner=(float(scene.dispersion_coefficient), V),
        backend="auto",
        scheme=scheme,
    )
    f = e.predict(np.empty((1, 0)))[0] + check_seed(seed).normal(0.0, sd, size=tt.size)
    return make_depth_measurements(
        scene, tt, aa, top, bottom, f, sd if with_sd else None, source=label
    )


def _points(
    scene: PhysicalScene,
    times: Sequence[float],
    layers: Sequence[tuple[float, float]] | None,
    repeats: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Time, component, top and bottom of every point: each time x component x layer
    (default the scene's cells), ``repeats`` times."""
    if layers is None:
        dx = scene.dx()
        layers = [(j * dx, (j + 1) * dx) for j in range(scene.cells)]
    t = np.asarray(times, dtype=float)
    lay = np.asarray(layers, dtype=float).reshape(-1, 2)
    N = scene.n_components
    tt, aa, ll = (
        g.ravel() for g in np.meshgrid(t, np.arange(N), np.arange(len(lay)), indexing="ij")
    )
    tt, aa, ll = (np.tile(g, repeats) for g in (tt, aa, ll))
    return tt, aa, lay[ll, 0], lay[ll, 1]
