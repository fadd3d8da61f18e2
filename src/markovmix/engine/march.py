"""The engine: the one loop that marches the chain or the grid, on a numpy or a numba backend.

Every run in markovmix goes through :func:`march`: :func:`~markovmix.simulate`, batches,
fitting's model evaluations, the convergence study, the steady-state warm-up, the
residence time and the benchmarks. It owns what a run needs besides the kernel:

- **the grid**: a state is a chain ``(B, N, m)`` or a grid ``(B, w, N, m)`` of ``w``
  columns; a transition is the column step in every column, then, for a grid, the lateral
  exchange and the transport of its :class:`Grid` (:mod:`markovmix.engine.kernel`);
- **substeps**: each column step is ``n`` kernel steps with ``d/n`` and ``nu/n``;
- **validity**: where :func:`~markovmix.engine.kernel.validity_bound` exceeds 1 every step is
  checked and the first violation raises :class:`~markovmix.errors.ValidityError`;
- **rebalance** after every step (:func:`~markovmix.engine.kernel.rebalance`), so rounding does
  not accumulate over long runs; with flow, to the totals that the feed and the discharge
  leave;
- **observation**, declared up front by an :class:`Observe`: the sigma curves every
  transition, the states at chosen transitions (or their averages over coarser layers),
  the outflow's composition. Only what is asked for is stored, so memory is
  O(observations), never O(steps x N x m) unless every state was asked for;
- **progress**, called between chunks of transitions.

Backends (``backend=``):

- ``"numpy"``: :func:`markovmix.engine.kernel.step` and the grid operators, vectorized over
  the batch axis. The readable oracle.
- ``"numba"``: the whole run compiled (:mod:`markovmix.engine.compiled`): step, rebalance,
  grid operators, observations and the validity check, no Python per transition, scenes
  in parallel when the batch is large. The machine code is cached on disk.
- ``"auto"`` (default): the rule of :mod:`markovmix.engine.backend`: numba as soon as
  loading (or compiling) it is repaid, in this run or by this process's runs so far.

Both backends give the same numbers to rounding (``tests/test_engine.py``: 1e-13).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine import backend as _backend
from markovmix.engine.kernel import (
    Violation,
    check_rule,
    displaceable,
    lateral_exchange,
    rebalance,
    rebalance_grid,
    step,
    transport,
    validity_bound,
)
from markovmix.errors import MarkovmixError, ValidityError

# numba: seconds per entry per step (one sweep), for chunking the run for progress
_NUMBA_ENTRY_SECONDS = 4e-9
_CHUNK_SECONDS = 0.1


@dataclass(frozen=True)
class Observe:
    """What a run keeps, declared before it starts.

    Parameters
    ----------
    sigma : record the per-component sigma after every transition (``Run.sigma``), over
        every cell of the grid
    states : ``None`` (only the final state), ``"all"`` (after every transition) or the
        transitions after which to store the state (any order, repeats ignored)
    layers : observe on ``layers`` equal blocks of cells of every column instead of the
        cells: sigma is then that of the block averages, and the stored states are the
        block averages. ``m`` must be a multiple of ``layers``. ``None``: the cells.
    outflow : with flow, record the composition of what the last column discharges in
        every transition (``Run.outflow``)
    """

    sigma: bool = True
    states: Sequence[int] | np.ndarray | Literal["all"] | None = None
    layers: int | None = None
    outflow: bool = False


@dataclass(frozen=True)
class Grid:
    """The operators of a grid after the column step (:mod:`markovmix.engine.kernel`),
    per scene of a batch.

    Parameters
    ----------
    lateral : array (B,), the lateral dispersion ``d_h``: the fraction a cell exchanges with
        each horizontal neighbour (``2 d_h <= 1``)
    throughput : array (B,) or None, the fraction ``f`` of every cell passed to the next
        column (``0 <= f <= 1``); None: a closed vessel, no flow
    feed : array (B, K, N) with flow: the feed's composition in transition ``k + 1`` is
        row ``min(k, K - 1)`` (``K = 1``: a constant feed); rows sum to 1
    profile : array (B, m) or None, with flow: the relative throughput of each level, so
        that level ``j`` passes ``f profile[j]`` (None: ``f`` at every level);
        ``f max(profile) <= 1``
    """

    lateral: np.ndarray
    throughput: np.ndarray | None = None
    feed: np.ndarray | None = None
    profile: np.ndarray | None = None


@dataclass(frozen=True)
class Run:
    """What :func:`march` observed.

    Attributes
    ----------
    sigma : array (steps+1, B, N) or None; row ``k`` is after ``k`` transitions
    final : array (B, N, m) (a grid: (B, w, N, m)), the state after the last transition
    states : array (K, B, N, L) (a grid: (K, B, w, N, L)) or None: the states (or layer
        averages) after the transitions ``state_steps``
    state_steps : array (K,) of int, sorted
    backend : "numpy" or "numba", the backend that ran
    substeps : kernel steps per transition
    notes : what a user should know about how the run was made
    outflow : array (steps, B, N) or None: row ``k`` is the outflow's composition in
        transition ``k + 1``
    means : array (steps+1, B, N) or None: with flow and sigma, each component's mean
        content over the grid after ``k`` transitions (without flow it never changes)
    """

    sigma: np.ndarray | None
    final: np.ndarray
    states: np.ndarray | None
    state_steps: np.ndarray
    backend: Backend
    substeps: int = 1
    notes: tuple[str, ...] = ()
    outflow: np.ndarray | None = None
    means: np.ndarray | None = None


def load_compiled() -> Any:
    """The compiled backend module (:mod:`markovmix.engine.compiled`), or None where numba
    cannot be imported; for callers that reduce what a compiled run observed."""
    return _backend.load_compiled()


def resolve_backend(
    backend: Backend, batch: int, n: int, m: int, kernel_steps: int, rule: str = "proportional"
) -> tuple[Backend, tuple[str, ...]]:
    """The backend that ``kernel_steps`` column steps of ``batch`` scenes of ``n`` x ``m``
    would take, for a caller that chooses once for many marches (a sweep's chunks): the rule
    of :func:`markovmix.engine.backend.resolve_backend`."""
    estimate = _backend.estimated_numpy_seconds(batch, n, m, kernel_steps)
    return _backend.resolve_backend(backend, estimate, _variant(rule, n, m))


def resolve_substeps(bound: float, substeps: int | str) -> int:
    """Number of substeps: an integer >= 1 as given, or for ``"auto"`` the smallest
    ``n`` with ``bound / n <= 1`` (each substep uses ``d/n`` and ``nu/n``)."""
    if substeps == "auto":
        return max(1, math.ceil(bound * (1 - 1e-15)))
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise MarkovmixError(f"substeps is {substeps!r}; give a positive integer or 'auto'")
    if substeps > MAX_SUBSTEPS:
        raise MarkovmixError(
            f"substeps is {substeps}, more than {MAX_SUBSTEPS}; a transition needs as many "
            "as its validity bound (substeps 'auto' takes that), and a scene's rates keep "
            "the bound at 3 or below"
        )
    return int(substeps)


#: Most substeps per transition: a chain scene's validity bound is at most 2 d + 2 max nu
#: <= 3, so more only multiply the work (10^9 of them made a run of 10 transitions hang).
MAX_SUBSTEPS = 10**6


def _state_steps(states: Sequence[int] | np.ndarray | str | None, steps: int) -> np.ndarray:
    if states is None:
        return np.empty(0, dtype=np.int64)
    if isinstance(states, str):
        if states != "all":
            raise MarkovmixError(f"Observe.states is {states!r}; give 'all', None or transitions")
        return np.arange(steps + 1, dtype=np.int64)
    ks = np.unique(np.asarray(list(states), dtype=np.int64))
    if ks.size and (ks[0] < 0 or ks[-1] > steps):
        bad = int(ks[0] if ks[0] < 0 else ks[-1])
        raise MarkovmixError(
            f"Observe.states asks for transition {bad}"
            f"; give transitions between 0 and steps = {steps}"
        )
    return ks


def _grid_arrays(
    grid: Grid | None, B: int, n: int, w: int, m: int, steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None:
    """``(dh, f, feed, profile)`` of a grid as the backends take them (``f = -1``: no flow;
    ``profile`` None: uniform), or None for a closed chain (one column, no flow)."""
    if grid is None:
        if w > 1:
            raise MarkovmixError(f"a state of {w} columns needs a Grid (its lateral dispersion)")
        return None
    dh = np.ascontiguousarray(np.broadcast_to(np.asarray(grid.lateral, float), (B,)))
    if grid.throughput is None:
        f = np.full(B, -1.0)
        feed = np.zeros((B, 1, n))
    else:
        f = np.ascontiguousarray(np.broadcast_to(np.asarray(grid.throughput, float), (B,)))
        if grid.feed is None:
            raise MarkovmixError("a Grid with a throughput needs a feed (B, K, N)")
        feed = np.asarray(grid.feed, dtype=float)
        if feed.ndim != 3 or feed.shape[0] != B or feed.shape[2] != n or feed.shape[1] < 1:
            raise MarkovmixError(f"Grid.feed must be (B, K, N) = ({B}, K, {n}); got {feed.shape}")
        feed = np.ascontiguousarray(feed[:, :steps] if feed.shape[1] > steps >= 1 else feed)
    profile = None
    if grid.profile is not None and grid.throughput is not None:
        profile = np.array(np.broadcast_to(np.asarray(grid.profile, float), (B, m)), order="C")
        if not np.all(profile >= 0):
            raise MarkovmixError("Grid.profile must be >= 0 at every level")
    if not (np.all((dh >= 0) & (2 * dh <= 1))):
        raise MarkovmixError("lateral dispersion must satisfy 0 <= 2 d_h <= 1 (lateral exchange)")
    peak = f if profile is None else f * profile.max(axis=1)
    if grid.throughput is not None and not np.all((f >= 0) & (peak <= 1)):
        raise MarkovmixError("throughput must satisfy 0 <= f p_j <= 1 at every level (transport)")
    return dh, f, feed, profile


def march(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    steps: int,
    *,
    grid: Grid | None = None,
    substeps: int = 1,
    observe: Observe = Observe(),
    check: bool | np.ndarray | None = None,
    progress: Callable[[int], None] | None = None,
    names: Sequence[str] | None = None,
    backend: Backend = "auto",
    rule: str = "proportional",
) -> Run:
    """March a batch of scenes for ``steps`` transitions and observe what ``observe`` asks.

    Each transition is, in every column, ``substeps`` steps of the kernel with ``d/n`` and
    ``nu/n``, each followed by the rebalance (which puts each component back to its total
    and each cell back to 1, a change at ulp level per step); then, for a grid, the
    lateral exchange and the transport, and the rebalance again.

    Long by its argument checks and the preparation of a run (validity, substeps, backend,
    what to observe); the loop over transitions is in the backends.

    Parameters
    ----------
    S0 : array (B, N, m) (a chain) or (B, w, N, m) (a grid of w columns, column 0 at the feed
        end), every cell full; nu : array (B, N, N); d : array (B,)
    steps : transitions to run
    grid : the lateral exchange and transport (:class:`Grid`); needed for a grid state, and
        for a chain with flow
    substeps : kernel steps per column step (an integer; see :func:`resolve_substeps`)
    observe : what to record (:class:`Observe`); the final state is always returned
    check : run-time validity checks: True or False for every scene, an array (B,) of
        flags per scene (a caller that has the bounds already, such as a sweep), or by
        default only where :func:`validity_bound` of the (sub)step's rates is > 1. The
        numba backend checks the scenes flagged, the numpy backend the whole batch when
        any is flagged (a scene inside the bound never fails a check).
    progress : called with the number of transitions done, between chunks of about
        0.1 s of work, and once at the end
    names : component names, used in the message of a :class:`ValidityError`
    backend : "auto", "numpy" or "numba" (module docstring)
    rule : the exchange rule, "proportional" (the paper's two-stage fill, default) or
        "pairwise" (:mod:`markovmix.engine.kernel`, eq. (4))

    Returns
    -------
    Run

    Raises
    ------
    ValidityError
        A probability left [0, 1] (only when checking).
    """
    S = np.array(S0, dtype=np.float64, order="C")
    if S.ndim not in (3, 4):
        raise MarkovmixError(f"S0 must be (B, N, m) or (B, w, N, m); got shape {S.shape}")
    chain = S.ndim == 3
    S4 = S[:, None] if chain else S
    B, w, n, m = S4.shape
    # copies, small beside the state: a caller's array may be read-only (a compiled scene's
    # are), and numba compiles a read-only array as another type, every sweep again
    nu = np.array(nu, dtype=np.float64, order="C")
    d = np.array(d, dtype=np.float64).reshape(-1)
    check_rule(rule)
    steps = int(steps)
    nsub = int(substeps)
    layers = m if observe.layers is None else int(observe.layers)
    if layers < 1 or m % layers:
        raise MarkovmixError(
            f"Observe.layers = {observe.layers}: m = {m} cells is not a "
            "multiple of it; give a divisor of m"
        )
    at = _state_steps(observe.states, steps)
    ops = _grid_arrays(grid, B, n, w, m, steps)
    flow = ops is not None and bool(ops[1][0] >= 0)
    if observe.outflow and not flow:
        raise MarkovmixError("Observe.outflow needs a flow (a Grid with a throughput)")
    # from the scene's own rates: nu/n may underflow to 0 for a denormal rate, and must
    # not change which components are displaceable
    E = displaceable(nu).astype(np.float64)
    # x / 1 is x: one substep needs no scaled copies
    nu_s, d_s = (nu, d) if nsub == 1 else (nu / nsub, d / nsub)
    if check is None:
        checks = np.asarray(validity_bound(nu_s, d_s, rule) > 1.0, dtype=np.bool_).reshape(B)
    elif isinstance(check, np.ndarray):
        checks = np.array(check, dtype=np.bool_).reshape(-1)
        if checks.size != B:
            raise MarkovmixError(f"check has {checks.size} flags for a batch of {B} scenes")
    else:
        checks = np.ones(B, dtype=np.bool_) if check else np.zeros(B, dtype=np.bool_)
    cm_variant = _variant(rule, n, m, w)
    parallel = _parallel(B, w * n * m)
    estimate = _backend.estimated_numpy_seconds(
        B * w, n, m, steps * nsub, steps if ops is not None else 0
    )
    name, notes = _backend.resolve_backend(backend, estimate, cm_variant, parallel)
    out = np.empty((steps if observe.outflow else 0, B, n))
    if name == "numba":
        # scene-major buffers (see markovmix.engine.compiled), returned as transposed views
        sig_b = np.empty((B, steps + 1 if observe.sigma else 0, n))
        states_b = np.empty((B, at.size, w * n, layers))
        out_b = np.empty((B, steps if flow else 0, n))
        mean_b = np.empty((B, steps + 1 if flow and observe.sigma else 0, n))
        final4 = _march_numba(
            S4, nu_s, d_s, E, steps, nsub, checks, sig_b, at, states_b, layers, progress,
            names, rule, ops, out_b, mean_b, cm_variant, parallel,
        )  # fmt: skip
        sig = sig_b.transpose(1, 0, 2) if observe.sigma else None
        means = mean_b.transpose(1, 0, 2) if mean_b.shape[1] else None
        states4 = states_b.reshape(B, at.size, w, n, layers).transpose(1, 0, 2, 3, 4)
        outflow = out_b.transpose(1, 0, 2) if observe.outflow else None
    else:
        sig = np.empty((steps + 1, B, n)) if observe.sigma else None
        means = np.empty((steps + 1, B, n)) if flow and observe.sigma else None
        states4 = np.empty((at.size, B, w, n, layers))
        t0 = time.perf_counter()
        final4 = _march_numpy(
            S4, nu_s, d_s, E, steps, nsub, bool(checks.any()), sig, means, at, states4, layers,
            progress, names, rule, ops, out,
        )  # fmt: skip
        _backend.record_numpy_seconds(time.perf_counter() - t0)
        outflow = out if observe.outflow else None
    if progress is not None:
        progress(steps)
    states = None
    if at.size:
        states = states4[:, :, 0] if chain else states4
    return Run(
        sigma=sig,
        final=final4[:, 0] if chain else final4,
        states=states,
        state_steps=at,
        backend=name,
        substeps=nsub,
        notes=notes,
        outflow=outflow,
        means=means,
    )


def _variant(rule: str, n: int, m: int, w: int = 1) -> str:
    """The compiled column sweep a run needs (``markovmix.engine.compiled.variant``, written
    here too so that choosing a backend never imports numba)."""
    if rule == "pairwise":
        return "pairwise"
    if w >= 8:  # markovmix.engine.compiled.COLUMNS
        return "columns"
    if m > 48:  # markovmix.engine.compiled.SMALL
        return "blocked"
    return {2: "cells2", 3: "cells3"}.get(n, "cells")


def _parallel(B: int, entries: int) -> bool:
    """Whether the compiled run takes the parallel loop over scenes: many scenes of some
    size (threads pay off for many scenes; one large scene is a serial sweep)."""
    return B > 1 and B * entries >= 4096 and B >= 2 * _threads()


def _threads() -> int:
    """Threads a parallel loop would use: numba's setting where numba is loaded, else the
    machine's processors (what numba takes by default), without importing numba."""
    import os
    import sys

    if "numba" in sys.modules:
        return numba_threads()
    env = os.environ.get("NUMBA_NUM_THREADS")
    return int(env) if env and env.isdigit() else (os.cpu_count() or 1)


def numba_threads() -> int:
    """Threads the numba backend uses for batches (numba's own setting)."""
    import numba

    return int(numba.get_num_threads())


#: ``steps="auto"`` stops once every fraction is within this of the steady state.
SETTLE_TOL = 1e-6
#: ... or after this many transitions, with a note, where it has not settled by then.
SETTLE_MAX = 10**6


def settle(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    target: np.ndarray | None,
    *,
    tol: float = SETTLE_TOL,
    substeps: int = 1,
    max_steps: int | None = None,
    backend: Backend = "auto",
    rule: str,
) -> tuple[int, bool]:
    """How many transitions the scenes of a batch need to settle.

    Marches in chunks of at least 64 transitions that grow by a quarter of the transitions
    done so far (so the count is at most about 25 % above the first transition that would
    do, or 64 when fewer would do) and stops at the
    first chunk end ``k`` where every scene has ``max |S_k - target| <= tol``. With
    ``target=None`` (no steady state known) the criterion is that the chunk changed no
    fraction by more than ``tol``.

    Parameters
    ----------
    S0, nu, d, rule : as for :func:`march` (the target must be the steady state of that
        rule; no default, so that a caller cannot march another rule than its target's)
    target : array (B, N, m), the steady states, or None
    tol : the settling tolerance in volume fraction
    max_steps : where to give up (default :data:`SETTLE_MAX`)

    Returns
    -------
    (k, settled) : transitions, and whether the criterion was met within ``max_steps``
    """
    S = np.array(S0, dtype=np.float64)
    max_steps = SETTLE_MAX if max_steps is None else int(max_steps)
    done = 0
    while done < max_steps:
        chunk = min(max(64, done // 4), max_steps - done)
        final = march(
            S,
            nu,
            d,
            chunk,
            substeps=substeps,
            observe=Observe(sigma=False),
            backend=backend,
            rule=rule,
        ).final
        done += chunk
        ref = S if target is None else target
        if float(np.abs(final - ref).max()) <= tol:
            return done, True
        S = final
    return done, False


def layer_average(S: np.ndarray, layers: int) -> np.ndarray:
    """Average ``(..., N, m)`` over ``layers`` equal blocks of cells: ``(..., N, layers)``."""
    m = S.shape[-1]
    if m % layers:
        raise MarkovmixError(f"m = {m} is not a multiple of the coarse grid's {layers} cells")
    return S.reshape(S.shape[:-1] + (layers, m // layers)).mean(axis=-1)


def _observe_numpy(
    S: np.ndarray,
    k: int,
    sig: np.ndarray | None,
    at: np.ndarray,
    states: np.ndarray,
    row: int,
    layers: int,
    means: np.ndarray | None = None,
) -> int:
    """Observe the grid state ``S`` (B, w, N, m) after ``k`` transitions: sigma over every
    cell of the grid (of the layer averages), and the state when ``k`` is asked for."""
    if sig is None and (row >= at.size or at[row] != k):
        return row
    L = S if layers == S.shape[-1] else layer_average(S, layers)
    if sig is not None:
        # over the cells of one column as np.std takes them; over the grid's cells for a grid
        sig[k] = np.std(L[:, 0], axis=-1) if L.shape[1] == 1 else np.std(L, axis=(1, 3))
        if means is not None:
            means[k] = L.mean(axis=(1, 3))
    if row < at.size and at[row] == k:
        states[row] = L
        row += 1
    return row


def _march_numpy(
    S: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    E: np.ndarray,
    steps: int,
    nsub: int,
    check: bool,
    sig: np.ndarray | None,
    means: np.ndarray | None,
    at: np.ndarray,
    states: np.ndarray,
    layers: int,
    progress: Callable[[int], None] | None,
    names: Sequence[str] | None,
    rule: str,
    ops: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None,
    outflow: np.ndarray,
) -> np.ndarray:
    """The numpy backend on grid states ``S`` (B, w, N, m). A closed chain (one column,
    no grid operators) runs the chain's own loop on (B, N, m), as it always has."""
    B, w, n, m = S.shape
    row = _observe_numpy(S, 0, sig, at, states, 0, layers, means)
    every = 256
    if ops is None:
        S3 = S[:, 0]
        d3 = d.reshape(-1, 1, 1)
        E3 = E[..., None]
        totals = S3.sum(axis=-1, keepdims=True)
        for k in range(1, steps + 1):
            for _ in range(nsub):
                S3, bad = step(S3, nu, d3, E3, check, rule)
                if bad is not None:
                    raise validity_error(bad, k, nsub, names)
                S3 = rebalance(S3, totals)
            row = _observe_numpy(S3[:, None], k, sig, at, states, row, layers)
            if progress is not None and k % every == 0:
                progress(k)
        return S3[:, None]
    dh, f, feed, profile = ops
    nu4, d4, E4 = nu[:, None], d.reshape(-1, 1, 1, 1), E[:, None, :, None]
    weights = np.ones((B, m)) if profile is None else profile
    dh4, f4 = dh.reshape(-1, 1, 1, 1), f.reshape(-1, 1, 1, 1)
    flow = bool(f[0] >= 0)
    totals = S.sum(axis=(1, 3))  # (B, N): each component over the whole grid
    for k in range(1, steps + 1):
        for _ in range(nsub):
            S, bad = step(S, nu4, d4, E4, check, rule)
            if bad is not None:
                b, col = divmod(bad.batch, w)
                bad = Violation(b, bad.cell, bad.component, bad.value, bad.what, col)
                raise validity_error(bad, k, nsub, names, columns=w)
            S = rebalance_grid(S, totals)
        L = lateral_exchange(S, dh4)
        if flow:
            fk = feed[:, min(k - 1, feed.shape[1] - 1)]  # (B, N)
            S, out = transport(L, f4, fk, profile)
            if outflow.shape[0]:
                outflow[k - 1] = out
            P = weights.sum(axis=-1)[:, None]  # (B, 1): m for a uniform profile
            discharged = (weights[:, None, :] * L[:, -1]).sum(axis=-1)
            totals = totals + f[:, None] * (P * fk - discharged)
        else:
            S = L
        S = rebalance_grid(S, totals)
        row = _observe_numpy(S, k, sig, at, states, row, layers, means)
        if progress is not None and k % every == 0:
            progress(k)
    return S


def _march_numba(
    S: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    E: np.ndarray,
    steps: int,
    nsub: int,
    checks: np.ndarray,
    sig: np.ndarray,
    at: np.ndarray,
    states: np.ndarray,
    layers: int,
    progress: Callable[[int], None] | None,
    names: Sequence[str] | None,
    rule: str,
    ops: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None,
    outflow: np.ndarray,
    means: np.ndarray,
    variant: str,
    parallel: bool,
) -> np.ndarray:
    """The compiled run on grid states ``S`` (B, w, N, m), in chunks of transitions for
    progress.

    Long by the arrays it prepares for the compiled run and reads back (the observation
    buffers, the violation record); the run is one call per chunk.
    """
    cm = _backend.load_compiled()
    B, w, n, m = S.shape
    # the volumes every rebalance restores: the initial ones (with flow they change)
    totals = S.sum(axis=(1, 3))
    viol = np.empty((B, cm.VIOLATION_FIELDS))
    viol.fill(-1.0)  # a sweep of -1: no violation (np.full costs microseconds more)
    checking = bool(checks.any())  # only a checked scene can record one
    if ops is None:
        dh, f, feed, prof = _closed(B, n, m)
    else:
        dh, f, feed, profile = ops
        prof = np.ones((B, m)) if profile is None else profile
    per_step = _NUMBA_ENTRY_SECONDS * B * w * n * m * nsub
    chunk = steps if progress is None else max(1, int(_CHUNK_SECONDS / max(per_step, 1e-12)))
    run = cm.run_parallel if parallel else cm.run_serial
    mark = cm.marker(variant)
    block = cm.block_of(variant)
    gmark = cm.grid_marker(ops is not None)
    _backend.prepare(variant, parallel)
    k0 = 0
    while True:
        k1 = min(steps, k0 + chunk)
        run(
            mark, gmark, S, nu, d, E, totals, k0, k1, nsub, checks, sig, at, states, layers,
            viol, dh, f, prof, feed, outflow, means, block,
        )  # fmt: skip
        _backend.mark_ready(variant, parallel)
        if checking:
            bad = viol[:, cm._V_SWEEP] >= 0
            if bad.any():
                raise _compiled_violation(cm, viol, bad, nsub, names, w)
        if k1 >= steps:
            return S
        if progress is not None:
            progress(k1)
        k0 = k1


@functools.lru_cache(maxsize=64)
def _closed(B: int, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid arrays of closed chains as the compiled run takes them (no lateral exchange,
    ``f = -1``: no flow), which it only reads: made once per shape, since a loop of small
    runs would otherwise spend more on them than on its transitions. (Left writable: numba
    compiles a read-only array as another type, a second compile of every sweep.)"""
    return np.zeros(B), np.full(B, -1.0), np.zeros((B, 1, n)), np.ones((B, m))


def _compiled_violation(
    cm: Any, viol: np.ndarray, bad: np.ndarray, nsub: int, names: Sequence[str] | None, w: int
) -> ValidityError:
    # report what the numpy backend reports: the earliest step at which any scene fails,
    # a stay probability before a fill shortage, and the most negative value among them
    first = viol[bad, cm._V_SWEEP].min()
    cand = np.flatnonzero(bad & (viol[:, cm._V_SWEEP] == first))
    diag = cand[viol[cand, cm._V_KIND] == cm.KIND_DIAGONAL]
    pool = diag if diag.size else cand
    b = int(pool[np.argmin(viol[pool, cm._V_RAW])])
    v = viol[b]
    comp = int(v[cm._V_COMP])
    what = "diagonal" if v[cm._V_KIND] == cm.KIND_DIAGONAL else "fill"
    k = int(first) // nsub + 1
    return validity_error(
        Violation(
            b,
            int(v[cm._V_CELL]),
            None if comp < 0 else comp,
            float(v[cm._V_VALUE]),
            what,
            int(v[cm._V_COL]),
        ),
        k,
        nsub,
        names,
        columns=w,
    )


def validity_error(
    bad: Violation,
    k: int,
    substeps: int,
    names: Sequence[str] | None = None,
    columns: int = 1,
) -> ValidityError:
    """The :class:`ValidityError` for violation ``bad`` at transition ``k`` (of a scene of
    ``columns`` columns)."""
    # messages number cells from 1 (top) and columns from 1 (the feed end), as the paper,
    # the tables and the files do; the error's ``cell`` attribute stays the array index
    c = bad.cell + 1
    where = f"transition {k}, cell {c} (1 = top)"
    if columns > 1:
        where = f"transition {k}, column {bad.column + 1} (1 = feed end), cell {c} (1 = top)"
    if bad.batch:
        where = f"scene {bad.batch} of the batch, " + where
    who = None
    if bad.component is not None:
        who = f"component {bad.component}"
        if names is not None and bad.component < len(names):
            who += f" ({names[bad.component]})"
    if bad.what == "diagonal":
        msg = (
            f"{where}, {who}: the stay probability of cell {c}, "
            f"1 - (up) - (down), is {bad.value:.3g} < 0"
        )
    elif who is not None:
        msg = (
            f"{where}, {who}: the upward fill into cell {c - 1} takes more displaceable "
            f"volume than cell {c} holds after stage 1 and would leave this component "
            f"a fraction of {bad.value:.3g} < 0"
        )
    else:
        msg = (
            f"{where}: cell {c} holds no displaceable component after stage 1, so the "
            f"void of {-bad.value:.3g} left in cell {c - 1} cannot be filled"
        )
    msg += (
        f" ({substeps} substep(s) per transition). Fix: a smaller transition duration "
        "(smaller dispersion and segregation_rates), or substeps='auto' (CLI: --substeps auto), "
        "which splits each transition into n substeps with d/n and nu/n."
    )
    return ValidityError(
        msg,
        transition=k,
        cell=bad.cell,
        component=bad.component,
        value=bad.value,
        batch=bad.batch,
        column=bad.column,
    )
