"""The engine: the one loop that marches the chain, on a numpy or a numba backend.

Every run in markovmix goes through :func:`march`: :func:`~markovmix.simulate`, batches,
fitting's model evaluations, the convergence study, the steady-state warm-up and the
benchmarks. It owns what a run needs besides the kernel:

- **substeps**: each transition is ``n`` kernel steps with ``d/n`` and ``nu/n``;
- **validity**: where :func:`~markovmix.engine.kernel.validity_bound` exceeds 1 every step is
  checked and the first violation raises :class:`~markovmix.errors.ValidityError`;
- **rebalance** after every step (:func:`~markovmix.engine.kernel.rebalance`), so rounding does
  not accumulate over long runs;
- **observation**, declared up front by an :class:`Observe`: the sigma curves every
  transition, the states at chosen transitions, or both on a coarser grid of layers.
  Only what is asked for is stored, so memory is O(observations), never
  O(steps x N x m) unless every state was asked for;
- **progress**, called between chunks of transitions.

Backends (``backend=``):

- ``"numpy"``: :func:`markovmix.engine.kernel.step` and :func:`~markovmix.engine.kernel.rebalance`,
  vectorized over the batch axis. The readable oracle.
- ``"numba"``: the whole run compiled (:mod:`markovmix.engine.compiled`): step, rebalance,
  observations and the validity check in one sweep of the state per step, no Python
  per transition, scenes in parallel when the batch is large. The machine code is
  cached on disk, so a new process loads it instead of compiling again.
- ``"auto"`` (default): numba when it is importable and either already loaded in this
  process or the run is long enough to repay loading it (:data:`AUTO_SECONDS` of
  estimated numpy time); numpy otherwise. Where numba cannot be imported, ``"auto"``
  runs on numpy and says so in one note.

Both backends give the same numbers to rounding (``tests/test_engine.py``: 1e-13).
"""

from __future__ import annotations

import importlib.util
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from markovmix.arguments import Backend, check_backend
from markovmix.engine.kernel import (
    Violation,
    check_rule,
    displaceable,
    rebalance,
    step,
    validity_bound,
)
from markovmix.errors import MarkovmixError, ValidityError

#: ``"auto"`` loads numba for a run whose estimated numpy time is at least this many
#: seconds: what importing numba and loading the cached machine code cost in a new process
#: (0.4 to 0.5 s measured, docs/performance.md), so that the first run pays for the load.
AUTO_SECONDS = 0.5

# numpy backend cost model, fitted to docs/performance.md: a fixed cost per step
# (numpy call overhead) plus a cost per entry of the state
_NUMPY_STEP_SECONDS = 4e-5
_NUMPY_ENTRY_SECONDS = 3e-8
# numba: seconds per entry per step (one sweep), for chunking the run for progress
_NUMBA_ENTRY_SECONDS = 4e-9
_CHUNK_SECONDS = 0.1


@dataclass(frozen=True)
class Observe:
    """What a run keeps, declared before it starts.

    Parameters
    ----------
    sigma : record the per-component sigma after every transition (``Run.sigma``)
    states : ``None`` (only the final state), ``"all"`` (after every transition) or the
        transitions after which to store the state (any order, repeats ignored)
    layers : observe on ``layers`` equal blocks of cells instead of the cells: sigma is
        then that of the block averages, and the stored states are the block averages
        ``(N, layers)``. ``m`` must be a multiple of ``layers``. ``None``: the cells.
    """

    sigma: bool = True
    states: Sequence[int] | np.ndarray | Literal["all"] | None = None
    layers: int | None = None


@dataclass(frozen=True)
class Run:
    """What :func:`march` observed.

    Attributes
    ----------
    sigma : array (steps+1, B, N) or None; row ``k`` is after ``k`` transitions
    final : array (B, N, m), the state after the last transition
    states : array (K, B, N, L) or None: the states (or layer averages) after the
        transitions ``state_steps``
    state_steps : array (K,) of int, sorted
    backend : "numpy" or "numba", the backend that ran
    substeps : kernel steps per transition
    notes : what a user should know about how the run was made
    """

    sigma: np.ndarray | None
    final: np.ndarray
    states: np.ndarray | None
    state_steps: np.ndarray
    backend: Backend
    substeps: int = 1
    notes: tuple[str, ...] = ()


_NUMBA_NOTE: str | None = None  # why numba could not be loaded, once known


def numba_available() -> bool:
    """Whether numba can be used, without importing it unless it was tried before."""
    if _NUMBA_NOTE is not None:
        return False
    if "markovmix.engine.compiled" in sys.modules:
        return True
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # a blocked or half-installed package
        return False


_COMPILED: Any = None  # the compiled backend module, once imported


def _load_compiled() -> Any:
    """The compiled backend module, or None (and the reason kept) if numba fails to import."""
    global _NUMBA_NOTE, _COMPILED
    if _COMPILED is not None:  # an import statement costs microseconds, a run of m = 7 about 60
        return _COMPILED
    if _NUMBA_NOTE is not None:
        return None
    try:
        from markovmix.engine import compiled
    except Exception as exc:  # ImportError, or a broken numba / llvmlite install
        _NUMBA_NOTE = f"numba could not be imported ({type(exc).__name__}: {exc}); ran on numpy"
        return None
    _COMPILED = compiled
    return compiled


def load_compiled() -> Any:
    """The compiled backend module (:mod:`markovmix.engine.compiled`), or None where numba
    cannot be imported; for callers that reduce what a compiled run observed."""
    return _load_compiled()


def estimated_numpy_seconds(batch: int, n: int, m: int, kernel_steps: int) -> float:
    """A rough estimate of the numpy backend's time for a run (the ``auto`` rule's input)."""
    return kernel_steps * (_NUMPY_STEP_SECONDS + _NUMPY_ENTRY_SECONDS * batch * n * m)


def resolve_backend(
    backend: Backend, batch: int, n: int, m: int, kernel_steps: int
) -> tuple[Backend, tuple[str, ...]]:
    """The backend a run of this size uses, and any note about the choice.

    Raises
    ------
    MarkovmixError
        An unknown backend, or ``"numba"`` asked for where numba cannot be imported.
    """
    check_backend(backend)
    if backend == "numpy":
        return "numpy", ()
    if backend == "numba":
        if _load_compiled() is None:
            raise MarkovmixError(
                f"backend 'numba': {_NUMBA_NOTE}; install numba "
                "(pip install numba) or use backend 'auto' or 'numpy'"
            )
        return "numba", ()
    if not numba_available():
        return "numpy", (
            (_NUMBA_NOTE,) if _NUMBA_NOTE else ("numba is not installed; ran on numpy",)
        )
    loaded = "markovmix.engine.compiled" in sys.modules
    if loaded or estimated_numpy_seconds(batch, n, m, kernel_steps) >= AUTO_SECONDS:
        if _load_compiled() is None:
            return "numpy", (str(_NUMBA_NOTE),)
        return "numba", ()
    return "numpy", ()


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


def march(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    steps: int,
    *,
    substeps: int = 1,
    observe: Observe = Observe(),
    check: bool | np.ndarray | None = None,
    progress: Callable[[int], None] | None = None,
    names: Sequence[str] | None = None,
    backend: Backend = "auto",
    rule: str = "proportional",
) -> Run:
    """March a batch of scenes for ``steps`` transitions and observe what ``observe`` asks.

    Each transition is ``substeps`` steps of the kernel with ``d/n`` and ``nu/n``, each
    followed by the rebalance, which puts each component back to its initial total and
    each cell back to 1 (a change at ulp level per step).

    Long by its argument checks and the preparation of a run (validity, substeps, backend,
    what to observe); the loop over transitions is in the backends.

    Parameters
    ----------
    S0 : array (B, N, m), every cell full; nu : array (B, N, N); d : array (B,)
    steps : transitions to run
    substeps : kernel steps per transition (an integer; see :func:`resolve_substeps`)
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
    if S.ndim != 3:
        raise MarkovmixError(f"S0 must be (B, N, m); got shape {S.shape}")
    B, n, m = S.shape
    nu = np.asarray(nu, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64).reshape(-1)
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
    name, notes = resolve_backend(backend, B, n, m, steps * nsub)
    if name == "numba":
        # scene-major buffers (see markovmix.engine.compiled), returned as transposed views
        sig_b = np.empty((B, steps + 1 if observe.sigma else 0, n))
        states_b = np.empty((B, at.size, n, layers))
        final = _march_numba(
            S,
            nu_s,
            d_s,
            E,
            steps,
            nsub,
            checks,
            sig_b,
            at,
            states_b,
            layers,
            progress,
            names,
            rule,
        )
        sig = sig_b.transpose(1, 0, 2) if observe.sigma else None
        states = states_b.transpose(1, 0, 2, 3) if at.size else None
    else:
        sig = np.empty((steps + 1, B, n)) if observe.sigma else None
        states = np.empty((at.size, B, n, layers)) if at.size else None
        final = _march_numpy(
            S,
            nu_s,
            d_s,
            E,
            steps,
            nsub,
            bool(checks.any()),
            sig,
            at,
            states,
            layers,
            progress,
            names,
            rule,
        )
    if progress is not None:
        progress(steps)
    return Run(
        sigma=sig,
        final=final,
        states=states,
        state_steps=at,
        backend=name,
        substeps=nsub,
        notes=notes,
    )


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
    states: np.ndarray | None,
    row: int,
    layers: int,
) -> int:
    if sig is None and (row >= at.size or at[row] != k):
        return row
    L = S if layers == S.shape[-1] else layer_average(S, layers)
    if sig is not None:
        sig[k] = np.std(L, axis=-1)
    if row < at.size and at[row] == k:
        assert states is not None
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
    at: np.ndarray,
    states: np.ndarray | None,
    layers: int,
    progress: Callable[[int], None] | None,
    names: Sequence[str] | None,
    rule: str = "proportional",
) -> np.ndarray:
    d3 = d.reshape(-1, 1, 1)
    E3 = E[..., None]
    totals = S.sum(axis=-1, keepdims=True)
    row = _observe_numpy(S, 0, sig, at, states, 0, layers)
    every = 256
    for k in range(1, steps + 1):
        for _ in range(nsub):
            S, bad = step(S, nu, d3, E3, check, rule)
            if bad is not None:
                raise validity_error(bad, k, nsub, names)
            S = rebalance(S, totals)
        row = _observe_numpy(S, k, sig, at, states, row, layers)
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
    rule: str = "proportional",
) -> np.ndarray:
    """Long by the arrays it prepares for the compiled run and reads back (the observation
    buffers, the violation record); the run is one call.
    """
    cm = _load_compiled()
    B, n, m = S.shape
    nu = np.ascontiguousarray(nu)
    # the volumes every rebalance restores: the initial ones, summed as the numpy backend does
    totals = S.sum(axis=-1)
    viol = np.empty((B, cm.VIOLATION_FIELDS))
    viol.fill(-1.0)  # a sweep of -1: no violation (np.full costs microseconds more)
    checking = bool(checks.any())  # only a checked scene can record one
    per_step = _NUMBA_ENTRY_SECONDS * B * n * m * nsub
    chunk = steps if progress is None else max(1, int(_CHUNK_SECONDS / max(per_step, 1e-12)))
    # threads pay off for many scenes; one large scene is a serial sweep
    run = cm.run_serial
    if B > 1 and B * n * m >= 4096:
        threads = numba_threads()
        if threads > 1 and B >= 2 * threads:
            run = cm.run_parallel
    k0 = 0
    while True:
        k1 = min(steps, k0 + chunk)
        run(
            S,
            nu,
            d,
            E,
            totals,
            k0,
            k1,
            nsub,
            checks,
            sig,
            at,
            states,
            layers,
            viol,
            cm.RULE_CODES[rule],
        )
        if checking:
            bad = viol[:, cm._V_SWEEP] >= 0
            if bad.any():
                raise _compiled_violation(cm, viol, bad, nsub, names)
        if k1 >= steps:
            return S
        if progress is not None:
            progress(k1)
        k0 = k1


def numba_threads() -> int:
    """Threads the numba backend uses for batches (numba's own setting)."""
    import numba

    return int(numba.get_num_threads())


def _compiled_violation(
    cm: Any, viol: np.ndarray, bad: np.ndarray, nsub: int, names: Sequence[str] | None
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
        Violation(b, int(v[cm._V_CELL]), None if comp < 0 else comp, float(v[cm._V_VALUE]), what),
        k,
        nsub,
        names,
    )


def validity_error(
    bad: Violation, k: int, substeps: int, names: Sequence[str] | None = None
) -> ValidityError:
    """The :class:`ValidityError` for violation ``bad`` at transition ``k``."""
    # messages number cells from 1 (top), as the paper, the tables and the files do;
    # the error's ``cell`` attribute stays the array index
    c = bad.cell + 1
    where = f"transition {k}, cell {c} (1 = top)"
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
        msg, transition=k, cell=bad.cell, component=bad.component, value=bad.value, batch=bad.batch
    )
