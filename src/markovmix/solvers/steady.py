"""The asymptotic (steady) state of a scene, solved for directly instead of marched to.

Equations. A state is a fixed point ``S = step(S)`` of the chain exactly when the net
transfer across every interface vanishes: ``step`` adds ``G[a, j-1] - G[a, j]`` to cell
``j`` with no flux through the ends, so ``step(S) = S`` means ``G`` is constant in ``j``
and hence zero. With

    G[a, j] = d (S[a, j] - S[a, j+1]) + v[a, j] S[a, j] - F[j] E[a] w[a, j+1] / W[j+1]

(:mod:`markovmix.engine.kernel`: ``v = nu S[:, j+1]``, ``F = sum_a v S[:, j]``, ``w`` the
stage-1 content), the steady state solves

    G[a, j](S) = 0                      a in P \\ {e},  j = 0..m-2
    sum_j S[a, j] = sum_j S0[a, j]      a in P \\ {e}           (total volumes)
    S[e, j] = 1 - sum_{a != e} S[a, j]  (cells full; eliminates component e)

over the present components ``P`` (positive volume; absent ones stay 0) with ``e`` the
one of largest volume. The equations for ``e`` follow: ``sum_a G[a, j] = 0`` for full
cells. This replaces the redundant equations of ``S = step(S)`` (each component's
residuals sum to 0 by conservation) with the volume constraints, giving a square system
of ``(|P| - 1) m`` unknowns. ``G[:, j]`` involves cells ``j..j+2`` only (``w`` at
``j+1`` involves ``j+2``), so the Jacobian is sparse: it is computed exactly by
complex-step differentiation over ``3 (|P| - 1)`` column groups and factorised with a
sparse LU. Newton's method with a backtracking line search starts from a moderate
march (``warmup`` transitions) and, if it fails, marches further and retries.

``model="continuous"``: the steady state of the continuous-time limit
(:mod:`markovmix.solvers.continuous`), the same equations with ``w = S``; with
``scheme="muscl"`` the segregation terms are evaluated between reconstructed face
values, so ``G[:, j]`` involves cells ``j-1..j+2`` and the Jacobian takes four column
groups instead of three.

``rule="pairwise"`` (the scene's ``rule``): the same equations with the pairwise flux
(:mod:`markovmix.engine.kernel`, eq. (4)), for the chain and the continuous model alike. It
depends on the rates per unit time only through ``D/V`` ratios, while the chain's steady
state depends (weakly, at ``O(dt)``) on the transition duration too.

``d = 0``. Without dispersion the asymptote is a layered, non-smooth state and marching
approaches it only algebraically. When every pair ``a < b`` of present components has
``nu[a, b] > 0``, it is the sorted layering: components from the bottom in reverse
segregation order (index 0 lowest), layer volumes kept, a cell on a layer boundary
holding the volume-weighted mix. That state is a fixed point and is returned
exactly. With ``d = 0`` and a zero rate between two present components, the asymptote
depends on the whole path (the pair does not separate): :class:`SteadyStateError` is
raised; march instead.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from markovmix.arguments import Backend
from markovmix.engine.kernel import (
    apply_flux,
    check_rule,
    displaceable,
    interface_flux,
    step,
    validity_bound,
)
from markovmix.engine.march import Observe, march, resolve_substeps
from markovmix.errors import MarkovmixError, SteadyStateError
from markovmix.measures.observables import sigma, sigma_mixture
from markovmix.results.base import ResultBase
from markovmix.scene.loaders import SceneLike, as_scene
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene
from markovmix.solvers.continuous import check_scheme, interface_rate

Model = Literal["chain", "continuous"]


#: Below this move size (``max(d, max nu)``) the fluxes, down to ``tol`` times it, would be
#: subnormal numbers with few significant digits, so Newton's residual cannot certify a root.
MIN_CERTIFIABLE_RATE = 1e-250


@dataclass(frozen=True, repr=False)
class SteadyResult(ResultBase):
    """A steady state and how it was found (the shape of every result:
    :mod:`markovmix.results.base`; a steady state has no time axis and no history).

    Attributes
    ----------
    state : array (N, m), also ``final_state``
    residual : ``max |step(S) - S|`` (chain) or ``max |dS/dt| / rate scale`` (continuous)
    iterations : Newton iterations (0: closed form or trivial)
    warmup : transitions marched for the initial guess
    method : how it was found: "newton", "sorted layering (d = 0)" or "trivial"
    model : "chain" or "continuous"
    scene_name, components, rule, scheme, substeps : the scene and how it was solved
    """

    kind = "steady state"

    state: np.ndarray
    residual: float
    iterations: int
    warmup: int
    method: str
    model: str
    scene_name: str = "scene"
    components: tuple[str, ...] = ()
    rule: str = "proportional"
    scheme: str = "upwind"
    substeps: int = 1
    notes: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    time = None  # a steady state has no time axis
    states = None  # and no history

    @property
    def final_state(self) -> np.ndarray:
        return self.state

    @property
    def sigma(self) -> np.ndarray:
        """Array (N,): each component's sigma over the cells at the steady state."""
        return sigma(self.state)

    def _own_dict(self) -> dict[str, Any]:
        sig = self.sigma
        return {
            "model": self.model,
            "rule": self.rule,
            "scheme": self.scheme,
            "substeps": self.substeps,
            "state": self.state.tolist(),
            "sigma": sig.tolist(),
            "sigma_mixture": float(sigma_mixture(sig)),
            "residual": self.residual,
            "method": self.method,
            "iterations": self.iterations,
            "warmup": self.warmup,
        }

    def _header(self) -> str:
        n, m = self.state.shape
        return (
            f"scene {self.scene_name}: steady state of the {self.model} model "
            + (f"({self.scheme} scheme) " if self.model == "continuous" else "")
            + f"({n} components, {m} cells"
            + (", pairwise rule" if self.rule == "pairwise" else "")
            + (f", {self.substeps} substeps" if self.substeps != 1 else "")
            + ")"
        )

    def _lines(self) -> list[str]:
        sig = self.sigma
        lines = [
            f"  {self.method}: {self.iterations} iterations after {self.warmup} warm-up "
            f"transitions, residual {self.residual:.3g}",
            f"  whole mixture: sigma {float(sigma_mixture(sig)):.6g}",
        ]
        names = self.components or tuple(str(a) for a in range(self.state.shape[0]))
        for a, name in enumerate(names):
            lines.append(
                f"  {name}: sigma {sig[a]:.6g}, top {self.state[a, 0]:.6g}, "
                f"bottom {self.state[a, -1]:.6g}"
            )
        return lines


def sorted_layering(totals: np.ndarray, m: int) -> np.ndarray:
    """Component 0 at the bottom, then 1, ... up to N-1 on top; ``totals[a]`` cells' worth
    of each (they sum to ``m``); boundary cells hold the volume-weighted mix. (N, m)."""
    totals = np.asarray(totals, dtype=float)
    n = totals.size
    # depth from the bottom: component a occupies [c[a], c[a+1]] with c cumulative volume
    c = np.concatenate([[0.0], np.cumsum(totals)])
    c *= m / c[-1]
    edges = np.arange(m + 1, dtype=float)  # from the bottom
    S = np.empty((n, m))
    for a in range(n):
        cover = np.clip(np.minimum(edges[1:], c[a + 1]) - np.maximum(edges[:-1], c[a]), 0, None)
        S[a] = cover[::-1]  # cells from the top
    return S / S.sum(axis=0)


def _problem(
    scene: Scene | PhysicalScene, model: Model, substeps: int
) -> tuple[np.ndarray, np.ndarray, float]:
    # a physical scene's rule goes to the chain's Scene in to_scene, so it is read there
    if isinstance(scene, PhysicalScene):
        if model == "continuous":
            nu_rate, d_rate = scene.rates()
            return scene.profile(), nu_rate, d_rate
        scene = scene.to_scene()
    S0 = np.array(scene.initial_state, dtype=float)
    S0 /= S0.sum(axis=0)
    n = int(substeps)
    return S0, np.array(scene.segregation_rates, dtype=float) / n, float(scene.dispersion) / n


def solve_steady(
    scene: SceneLike,
    *,
    model: Model = "chain",
    substeps: int | str = 1,
    tol: float = 1e-13,
    max_iter: int = 60,
    warmup: int = 200,
    backend: Backend = "auto",
    scheme: str = "upwind",
) -> SteadyResult:
    """The asymptotic state of ``scene`` (see the module docstring), as a :class:`SteadyResult`:
    ``.state`` ``(N, m)`` and the solver's diagnostics.

    Parameters
    ----------
    scene : a chain :class:`Scene` or a :class:`PhysicalScene` (discretised at its cells), or
        what :func:`~markovmix.scene.loaders.as_scene` takes (a built-in name, a path, a dict)
    model : "chain" (fixed point of the transition, default) or "continuous"
        (zero of the continuous-time right-hand side)
    substeps : the chain with ``nu/n``, ``d/n`` per step (as ``simulate(substeps=n)``;
        ``"auto"``: as many as the validity bound needs); only 1 with ``model="continuous"``
    tol : Newton stops when the largest equation residual is below ``tol``, relative
        to the size ``max(d, max nu)`` of a transition's moves (per unit time for the
        continuous model), so that it means the same for slow and fast scenes
    max_iter : Newton iterations per attempt
    warmup : transitions marched for the first initial guess (quadrupled per retry)
    backend : the engine's backend for the warm-up march (:func:`markovmix.engine.march.march`)
    scheme : the continuous model's finite-volume scheme, "upwind" (default) or "muscl"
        (:mod:`markovmix.solvers.continuous`); only with ``model="continuous"``. The exchange rule
        is the scene's ``rule``.

    Raises
    ------
    SteadyStateError
        Newton did not converge, ``d = 0`` with a zero rate between present components,
        or ``d`` and the rates are too small (below :data:`MIN_CERTIFIABLE_RATE`) for a
        residual to certify the answer.
    """
    if model not in ("chain", "continuous"):
        raise MarkovmixError(f"model is {model!r}; use 'chain' or 'continuous'")
    auto = isinstance(substeps, str) and substeps == "auto"
    if not auto and (
        isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1
    ):
        raise MarkovmixError(f"substeps is {substeps!r}; give a positive integer or 'auto'")
    if (auto or substeps != 1) and model == "continuous":
        # the continuous model has no transition to split: the option would be ignored,
        # "auto" as much as a number
        raise MarkovmixError(
            f"substeps is {substeps!r} with model 'continuous', which has no transitions to "
            "split; drop --substeps, or use --model chain"
        )
    _check_scheme(scheme, model)
    if not isinstance(scene, PhysicalScene):  # a physical scene keeps its rates per unit time
        scene = as_scene(scene)
    n = 1 if auto else int(substeps)
    if auto:  # as many as the chain's validity bound needs, as in simulate
        chain = scene.to_scene() if isinstance(scene, PhysicalScene) else scene
        rates = np.array(chain.segregation_rates, dtype=float)
        n = resolve_substeps(float(validity_bound(rates, chain.dispersion)), "auto")
    S0, nu, d = _problem(scene, model, n)
    found = solve_steady_arrays(
        S0,
        nu,
        d,
        model=model,
        tol=tol,
        max_iter=max_iter,
        warmup=warmup,
        backend=backend,
        rule=scene.rule,
        scheme=scheme,
    )
    return replace(
        found,
        scene_name=scene.name or "scene",
        components=tuple(scene.component_names),
        rule=scene.rule,
        scheme=scheme,
        substeps=n,
    )


def _check_scheme(scheme: str, model: str) -> None:
    check_scheme(scheme)
    if scheme != "upwind" and model != "continuous":
        raise MarkovmixError(
            f"scheme is {scheme!r} with model {model!r}: the chain is its own "
            "scheme (upwind); use model 'continuous' for another scheme"
        )


def _residual_of(
    S: np.ndarray,
    nu: np.ndarray,
    d: float,
    E: np.ndarray,
    model: str,
    rule: str = "proportional",
    scheme: str = "upwind",
) -> float:
    if S.shape[1] < 2:
        return 0.0
    if model == "chain":
        S1, _ = step(S[None], nu[None], np.full((1, 1, 1), d), E[None], rule=rule)
        return float(np.abs(S1[0] - S).max())
    dS = apply_flux(np.zeros_like(S), _flux_of(S, nu, d, E, model, rule, scheme))
    scale = max(d, float(nu.max()), 1e-300)
    return float(np.abs(dS).max() / scale)


def _flux_of(
    S: np.ndarray, nu: np.ndarray, d: float, E: np.ndarray, model: str, rule: str, scheme: str
) -> np.ndarray:
    """``G`` whose zero is the steady state: the chain's transfer or the continuous rate."""
    if model == "chain":
        return interface_flux(S, nu, d, E, True, rule)
    return interface_rate(S, nu, d, E, rule, scheme)


def solve_steady_arrays(
    S0: np.ndarray,
    nu: np.ndarray,
    d: float,
    *,
    model: Model = "chain",
    tol: float = 1e-13,
    max_iter: int = 60,
    warmup: int = 200,
    backend: Backend = "auto",
    rule: str = "proportional",
    scheme: str = "upwind",
) -> SteadyResult:
    """Array-level steady state from the initial state ``S0`` (N, m), rates ``nu``, ``d``
    (probabilities per transition; per unit time for ``model="continuous"``), exchange
    ``rule`` and (continuous model) ``scheme``.

    Newton's method on :class:`_Reduced` from a warm-up march; where it fails or its root
    leaves ``[0, 1]``, the march goes on (four times longer) and Newton starts again."""
    check_rule(rule)
    _check_scheme(scheme, model)
    S0 = np.asarray(S0, dtype=float)
    nu = np.asarray(nu, dtype=float)
    E = displaceable(nu).astype(float)[:, None]
    known = _without_newton(S0, nu, d, E, model, rule, scheme)
    if known is not None:
        return known
    p = _Reduced(S0.sum(axis=1), nu, d, E, model, rule, scheme, S0.shape[1])
    S, marched, budget = S0.copy(), 0, warmup
    # warm-up march: the chain itself, or for the continuous model the chain with the
    # largest valid transition duration (a first-order method for the same ODE)
    tau = 1.0 if model == "chain" else 0.9 / float(validity_bound(nu, d, rule))
    nu_w, d_w = nu[None] * tau, np.array([d * tau])
    for _attempt in range(4):
        S = march(
            S[None], nu_w, d_w, budget, observe=Observe(sigma=False), backend=backend, rule=rule
        ).final[0]
        marched += budget
        x, rn, it = _newton(p, S[p.free].reshape(-1).copy(), tol, max_iter)
        if rn <= tol:
            Sx = p.full(x)
            if Sx.min() >= -1e-12:
                Sx = np.clip(Sx, 0.0, None)
                Sx /= Sx.sum(axis=0)
                residual = _residual_of(Sx, nu, d, E, model, rule, scheme)
                return SteadyResult(Sx, residual, it, marched, "newton", model)
        budget = max(4 * budget, 200)  # a root outside [0, 1] or no convergence: march on
    raise SteadyStateError(
        f"Newton did not converge to a steady state (residual {rn:.3g} > tol {tol:g} after "
        f"{marched} warm-up transitions); try a larger warmup, a looser tol, or march the scene"
    )


def _without_newton(
    S0: np.ndarray, nu: np.ndarray, d: float, E: np.ndarray, model: str, rule: str, scheme: str
) -> SteadyResult | None:
    """The steady states known without solving: one cell or one present component (the
    state itself), and ``d = 0`` (the components sorted into layers, when every present
    pair separates); None otherwise."""
    n, m = S0.shape
    totals = S0.sum(axis=1)
    present = np.flatnonzero(totals > 0)
    if m == 1 or present.size <= 1:
        return SteadyResult(
            S0.copy(), _residual_of(S0, nu, d, E, model, rule, scheme), 0, 0, "trivial", model
        )
    if d != 0:
        return None
    sub = nu[np.ix_(present, present)]
    missing = [
        (int(present[a]), int(present[b]))
        for a in range(present.size)
        for b in range(a + 1, present.size)
        if sub[a, b] <= 0
    ]
    if missing:
        a, b = missing[0]
        raise SteadyStateError(
            f"d = 0 and the rate nu[{a}][{b}] between present components {a} and {b} is 0: "
            "without dispersion this pair never separates, so the asymptote depends on the "
            "whole path and not on the volumes alone; march instead (simulate with many "
            "steps)"
        )
    S = sorted_layering(totals, m)
    residual = _residual_of(S, nu, d, E, model, rule, scheme)
    return SteadyResult(S, residual, 0, 0, "sorted layering (d = 0)", model)


class _Reduced:
    """The steady state as a square system in the fractions of the *free* components
    (every present one but the most abundant, ``e``, which fills each cell):
    ``G[a, j] / scale = 0`` at every interface and ``sum_j S[a, j] = T_a`` for each free
    ``a``. The residual is relative to ``scale = max(d, max nu)``, the largest move of a
    transition: the fluxes scale with d and nu, so an absolute tolerance would accept any
    state once they are small (d = nu = 1e-14 passed at the initial state, 0.9 from the
    answer).
    """

    def __init__(
        self,
        totals: np.ndarray,
        nu: np.ndarray,
        d: float,
        E: np.ndarray,
        model: str,
        rule: str,
        scheme: str,
        m: int,
    ) -> None:
        present = np.flatnonzero(totals > 0)
        self.e = int(present[np.argmax(totals[present])])
        self.free = np.array([a for a in present if a != self.e])
        self.totals, self.nu, self.d, self.E = totals, nu, d, E
        self.model, self.rule, self.scheme = model, rule, scheme
        self.n, self.m, self.k = totals.size, m, self.free.size
        self.scale = max(d, float(nu.max()))
        if self.scale < MIN_CERTIFIABLE_RATE:
            raise SteadyStateError(
                f"d and the largest segregation rate are at most {self.scale:.3g}, below "
                f"{MIN_CERTIFIABLE_RATE:g}: the fluxes are then too close to underflow for a "
                "steady state to be certified; use rates per a longer transition (or per unit "
                "time with model='continuous' and a larger time unit), or march the scene"
            )
        self._pattern()

    def full(self, x: np.ndarray) -> np.ndarray:
        """The whole state (N, m) of the unknowns ``x`` (k m,), or of a stack of them."""
        S = np.zeros((self.n, self.m), dtype=x.dtype)
        S[self.free] = x.reshape(self.k, self.m)
        S[self.e] = 1.0 - S[self.free].sum(axis=0)
        return S

    def _flux(self, S: np.ndarray) -> np.ndarray:
        return _flux_of(S, self.nu, self.d, self.E, self.model, self.rule, self.scheme)

    def residual(self, x: np.ndarray) -> np.ndarray:
        G = self._flux(self.full(x))[self.free] / self.scale
        volumes = x.reshape(self.k, self.m).sum(axis=1) - self.totals[self.free]
        return np.concatenate([G.reshape(-1), volumes])

    def _pattern(self) -> None:
        # Jacobian rows: (free a, interface j) -> a * (m-1) + j, then k volume rows.
        # Column (a, c) -> a * m + c touches interfaces c-2..c only (c-2..c+1 with muscl,
        # whose face below cell c+1 uses the slope of cell c+2 down to c-1's), so columns
        # ``groups`` apart can share one complex-step evaluation.
        k, m = self.k, self.m
        self.groups = 4 if self.scheme == "muscl" and self.model != "chain" else 3
        below = self.groups - 3
        rows: list[int] = []
        cols: list[int] = []
        for a_col in range(k):
            for c in range(m):
                for j in range(max(0, c - 2), min(m - 1, c + 1 + below)):
                    for a_row in range(k):
                        rows.append(a_row * (m - 1) + j)
                        cols.append(a_col * m + c)
        self.rows, self.cols = np.array(rows), np.array(cols)
        self.vol_rows = k * (m - 1) + np.repeat(np.arange(k), m)

    def jacobian(self, x: np.ndarray, h: float = 1e-30) -> sparse.csc_matrix:
        """The exact Jacobian of :meth:`residual`, by complex steps of size ``h`` over
        ``groups k`` column groups."""
        k, m, g = self.k, self.m, self.groups
        X = np.repeat(x[None].astype(complex), g * k, axis=0)
        for a in range(k):
            for r in range(g):
                X[g * a + r, a * m + r : (a + 1) * m : g] += 1j * h
        S = np.stack([self.full(xx) for xx in X])
        dG = self._flux(S)[:, self.free].imag / h / self.scale  # (g k, k, m-1)
        a_col, c = self.cols // m, self.cols % m
        vals = dG[g * a_col + c % g, self.rows // (m - 1), self.rows % (m - 1)]
        return sparse.csc_matrix(
            (
                np.concatenate([vals, np.ones(k * m)]),
                (
                    np.concatenate([self.rows, self.vol_rows]),
                    np.concatenate([self.cols, np.arange(k * m)]),
                ),
            ),
            shape=(k * m, k * m),
        )


def _newton(p: _Reduced, x: np.ndarray, tol: float, max_iter: int) -> tuple[np.ndarray, float, int]:
    """Newton's method with a backtracking line search (Armijo, halving the step down to
    1e-4) from ``x``: the last iterate, its largest residual and the iterations made."""
    r = p.residual(x)
    rn = float(np.abs(r).max())
    it = 0
    while rn > tol and it < max_iter:
        it += 1
        try:
            dx = splu(p.jacobian(x)).solve(-r)
        except RuntimeError:  # singular factor
            break
        lam = 1.0
        while lam > 1e-4:
            xn = x + lam * dx
            rn_new = float(np.abs(p.residual(xn)).max())
            if np.isfinite(rn_new) and rn_new < rn * (1 - 1e-4 * lam) or rn_new <= tol:
                break
            lam *= 0.5
        else:
            break
        x, rn = xn, rn_new
        r = p.residual(x)
    return x, rn, it
