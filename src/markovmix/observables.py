"""Non-homogeneity of a state and the optimum mixing step."""

from __future__ import annotations

import numpy as np


def sigma(S: np.ndarray) -> np.ndarray:
    """Per-component standard deviation over cells around the component's mean.

    ``sigma_a = sqrt( (1/m) sum_j (S[a, j] - mean_j S[a, :])^2 )`` (population).

    Parameters
    ----------
    S : array (..., N, m)

    Returns
    -------
    array (..., N)
    """
    return np.std(S, axis=-1)


def sigma_mixture(sig: np.ndarray) -> np.ndarray:
    """Whole-mixture standard deviation from the per-component ones.

    The standard deviation of all ``N m`` entries around their ideals,
    ``sqrt(mean_a sigma_a^2)``.

    Parameters
    ----------
    sig : array (..., N), as returned by :func:`sigma`
    """
    return np.sqrt(np.mean(np.square(sig), axis=-1))


def optimum(curve: np.ndarray) -> np.ndarray:
    """Step of the minimum of a sigma curve (first one on ties); axis 0 is the step."""
    return np.argmin(curve, axis=0)
