"""Synthetic measurements with known truth: a chain scene's profiles plus Gaussian noise,
for testing fits and measuring the coverage of their intervals."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from markovmix._compile import compile_scene
from markovmix._data import Measurements, make_measurements
from markovmix._fit_model import profiles
from markovmix._spec import Scene


def synthesize(
    scene: Scene,
    steps: Sequence[int],
    *,
    sd: float,
    rng: np.random.Generator,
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
    sd : noise standard deviation (>= 0)
    rng : the random generator (explicit: no hidden seed)
    repeats : rows per (step, component, cell)
    with_sd : write the ``sd`` column (else the fit must estimate the scatter)
    """
    ks = np.unique(np.asarray(steps, dtype=np.int64))
    c = compile_scene(scene)
    P = profiles(c.state, c.nu[None], np.array([c.d]), ks, rule=c.rule)[0]  # (K, N, m)
    K, N, m = P.shape
    kk, aa, jj = (
        g.ravel() for g in np.meshgrid(np.arange(K), np.arange(N), np.arange(m), indexing="ij")
    )
    kk, aa, jj = (np.tile(g, repeats) for g in (kk, aa, jj))
    f = P[kk, aa, jj] + rng.normal(0.0, sd, size=kk.size)
    return make_measurements(
        scene,
        ks[kk],
        aa,
        jj + 1,
        f,
        sd if with_sd else None,
        source=f"synthetic ({scene.name or 'scene'}, sd {sd:g})",
    )
