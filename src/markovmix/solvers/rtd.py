"""The residence time distribution of a continuous mixer, exactly, and its variance
reduction ratio.

**The tracer.** Label the part of component ``c``'s feed that enters in one transition
(the pulse). Every operator of a transition moves ``c`` out of a cell in proportion to
``c``'s amount there: the column step's dispersion and segregation (``P_c S_c``), the
fill (in proportion to the stage-1 content), the lateral exchange and the transport. So
the labelled part moves exactly as ``c`` does, and it is exactly a component of its own:
split every component ``c`` into an unlabelled ``c`` and a labelled ``c*`` placed next to
it in the segregation order, with the same rates to and from every other component and
no rate between the two. The split scene is the original one, exactly, for ``c + c*``
(two identical neighbours lump into one: docs/model.md, "Lumping"), and the engine
marches it as any scene. This is exact for a segregating mixture, not a linearisation,
and different components have different residence times where they segregate.

**E.** With the pulse fed in transition ``p``, ``E_c[r]`` is the fraction of it
discharged ``r`` transitions later: the labelled volume the last column discharges in
transition ``p + r`` over the labelled volume fed. The discharge of a transition comes
before its feed, so ``E_c[0] = 0``; for ``w`` tanks in series (one level, no lateral
exchange, no segregation) ``E[r] = C(r-1, w-1) f^w (1-f)^(r-w)``, of mean ``w / f``.

**Moments.** ``mean = sum r E / sum E`` and ``variance = sum (r - mean)^2 E / sum E``, in
transitions (times ``dt`` and ``dt^2`` in time units); ``recovered = sum E`` is the part of
the pulse discharged within the run (1 when the run is long enough).

**The variance reduction ratio** (Gao et al. 2011). A linear mixer convolves the feed
with ``E``, so independent feed fluctuations of variance ``s^2`` per transition leave the
outlet with variance ``s^2 sum E^2``: ``VRR = 1 / sum E^2``. A segregating mixer is not
linear; its VRR is measured from a run with a fluctuating feed: the variance of the
feed's composition over the variance of the outflow's, over a window after the start-up.
"""

from __future__ import annotations

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import Grid, Observe, march
from markovmix.errors import MarkovmixError


def split_components(nu: np.ndarray) -> np.ndarray:
    """The rates of the scene whose every component ``c`` is split into ``(c, c*)``
    (index ``2c`` and ``2c + 1``): ``nu2[2a + i, 2b + j] = nu[a, b]`` for ``a != b``, and no
    rate between ``c`` and ``c*``.

    Parameters
    ----------
    nu : array (..., N, N)

    Returns
    -------
    array (..., 2N, 2N)
    """
    nu = np.asarray(nu, dtype=float)
    return np.repeat(np.repeat(nu, 2, axis=-2), 2, axis=-1)


def pulse_response(
    S0: np.ndarray,
    nu: np.ndarray,
    d: float,
    lateral: float,
    throughput: float,
    feed: np.ndarray,
    steps: int,
    *,
    pulse: int = 1,
    substeps: int = 1,
    backend: Backend = "auto",
    rule: str,
) -> tuple[np.ndarray, np.ndarray, str]:
    """``E_c[r]`` of every component, for a pulse fed in transition ``pulse`` (module
    docstring), from one march of the split scene.

    Parameters
    ----------
    S0 : array (w, N, m), the initial state; nu : array (N, N); d, lateral, throughput :
        the scene's ``d``, ``d_h`` and ``f``
    feed : array (K, N), the feed of transition ``k + 1`` in row ``min(k, K - 1)``
    steps : transitions to march (``E`` has ``steps - pulse + 1`` entries, ``r = 0 ..``)
    rule : the exchange rule

    Returns
    -------
    E : array (steps - pulse + 1, N); a component with no feed in the pulse has NaN
    fed : array (N,), each component's fraction in the pulse's feed
    backend : the engine's backend that ran
    """
    S0 = np.asarray(S0, dtype=float)
    w, n, m = S0.shape
    if not 1 <= pulse <= steps:
        raise MarkovmixError(
            f"the pulse at transition {pulse} is outside the run of {steps} transitions; "
            "give 1 <= pulse <= steps"
        )
    S2 = np.zeros((w, 2 * n, m))
    S2[:, 0::2] = S0
    feed = np.asarray(feed, dtype=float)
    rows = np.broadcast_to(feed[np.minimum(np.arange(steps), feed.shape[0] - 1)], (steps, n))
    feed2 = np.zeros((steps, 2 * n))
    feed2[:, 0::2] = rows
    feed2[pulse - 1, 0::2] = 0.0
    feed2[pulse - 1, 1::2] = rows[pulse - 1]
    run = march(
        S2[None],
        split_components(nu)[None],
        np.array([d]),
        steps,
        grid=Grid(np.array([lateral]), np.array([throughput]), feed2[None]),
        substeps=substeps,
        observe=Observe(sigma=False, outflow=True),
        backend=backend,
        rule=rule,
    )
    assert run.outflow is not None
    fed = rows[pulse - 1].copy()
    # the labelled volume discharged in transition k is f m outflow[k - 1]; fed: f m fed
    labelled = run.outflow[pulse - 1 :, 0, 1::2]
    with np.errstate(invalid="ignore", divide="ignore"):
        E = np.where(fed > 0, labelled / np.where(fed > 0, fed, 1.0), np.nan)
    return E, fed, run.backend


def moments(E: np.ndarray) -> tuple[float, float, float]:
    """``(mean, variance, recovered)`` of a residence time distribution ``E[r]``, r = 0..
    (module docstring); NaN where nothing was recovered."""
    E = np.asarray(E, dtype=float)
    total = float(E.sum())
    if not total > 0:
        return float("nan"), float("nan"), total
    r = np.arange(E.size)
    mean = float((r * E).sum() / total)
    return mean, float(((r - mean) ** 2 * E).sum() / total), total


def vrr_white(E: np.ndarray) -> float:
    """``1 / sum E^2``: the variance reduction ratio of a linear mixer for independent
    feed fluctuations (Gao et al. 2011); inf for an empty ``E``."""
    s = float(np.square(np.asarray(E, dtype=float)).sum())
    return 1.0 / s if s > 0 else float("inf")


def measured_vrr(feed: np.ndarray, outflow: np.ndarray, start: int) -> np.ndarray:
    """The variance reduction ratio measured from a run: per component, the variance of
    the feed's composition over the variance of the outflow's, over transitions
    ``start + 1 ..`` (rows ``start ..`` of both, the feed of each transition beside what it
    discharged).

    Parameters
    ----------
    feed, outflow : arrays (steps, N)
    start : the first row of the window (after the start-up)
    """
    f = np.asarray(feed, dtype=float)[start:]
    o = np.asarray(outflow, dtype=float)[start:]
    if f.shape[0] < 2:
        raise MarkovmixError("the window for the measured VRR holds fewer than 2 transitions")
    vo = o.var(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(vo > 0, f.var(axis=0) / np.where(vo > 0, vo, 1.0), np.inf)
