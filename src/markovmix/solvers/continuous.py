"""The continuous-time limit of the chain: ``dt -> 0`` at fixed cells, an ODE system.

Derivation. In one transition of duration ``dt`` the chain moves, per component ``a``,
the net volume (see :mod:`markovmix.engine.kernel`)

    G[a, j] = d (S[a, j] - S[a, j+1]) + v[a, j] S[a, j] - F[j] E[a] w[a, j+1] / W[j+1]

down across interface ``j`` (between cells ``j`` and ``j+1``), with
``v[a, j] = sum_{b>a} nu[a, b] S[b, j+1]``, ``F[j] = sum_a v[a, j] S[a, j]``,
``w = S1`` the stage-1 content and ``W[j+1] = sum_{b in E} w[b, j+1]``; then
``S[a, j] += G[a, j-1] - G[a, j]``. Write ``d = k dt`` and ``nu = A dt`` with the rates
per unit time

    k = D / dx^2,     A[a, b] = V[a, b] / dx

(for a chain scene with transition duration ``tau``: ``k = d / tau``, ``A = nu / tau``).
Then ``G = O(dt)`` and the stage-1 content is ``w = S + O(dt)``; since ``w`` enters
``G`` only multiplied by ``F = O(dt)``, replacing ``w`` by ``S`` changes ``G`` by
``O(dt^2)``. Dividing by ``dt`` and letting ``dt -> 0`` gives the interface rates

    g[a, j] = k (S[a, j] - S[a, j+1]) + a_[a, j] S[a, j] - f[j] E[a] S[a, j+1] / Sigma_E[j+1]

    a_[a, j] = sum_{b>a} A[a, b] S[b, j+1],   f[j] = sum_a a_[a, j] S[a, j],
    Sigma_E[j+1] = sum_{b in E} S[b, j+1]      (the fill term is 0 where Sigma_E = 0)

and the ODE system, for cells ``j = 0..m-1`` with no flux through the top and bottom,

    dS[a, j]/dt = g[a, j-1] - g[a, j],      g[a, -1] = g[a, m-1] = 0.

The chain is a one-step method for this ODE with local error ``O(dt^2)``, so at fixed
cells it converges to it at first order in ``dt`` (tests/test_continuous.py measures it).
Every cell stays full (``sum_a g[a, j] = 0``) and each component's volume is conserved.

Named theory. For two components (``S`` the fraction of the sinking one, ``z`` depth)
this is the finite-volume form of the segregation-diffusion equation
``dS/dt + dq/dz = 0``, ``q = -D dS/dz + V S (1 - S)`` (Dolgunin & Ukolov 1995; Gray &
Thornton 2005; with diffusive remixing Gray & Chugunov 2006), with the segregation flux
upwinded: the fraction above an interface times the free space below it. For ``N``
components the proportional fill is the paper's closure; ``rule="pairwise"`` gives
``q_c = -D dS_c/dz + S_c sum_{b>c} V[c, b] S_b - S_c sum_{a<c} V[a, c] S_a``, the pairwise
(Gray & Ancey 2011 type) flux. docs/continuum.md.

Schemes. ``scheme="upwind"`` (default) is the chain's limit above: first order in
``dx``, with a numerical diffusion of about ``V dx / 2``. ``scheme="muscl"`` evaluates
the same segregation flux between the face values of a piecewise-linear reconstruction
with van Leer's limiter (:func:`muscl_faces`), keeping the central dispersion term:
second order where the profile is smooth, conservative, and the faces lie between
neighbouring cell values, so no new extrema. Either rule's flux sums to zero over the
components for any face values, so the cells stay exactly full.

Observation. :func:`interval_average` averages a cell profile over depth intervals
that need not fall on cell faces (measured layers, a coarse grid), second order and
conserving each component's volume, so the model runs on any number of cells: a
physical scene's initial cells are the exact cell averages of its layers
(:meth:`~markovmix.scene.physical.PhysicalScene.profile`) wherever their boundaries fall.

The Jacobian couples cell ``j`` only to cells ``j-1``, ``j`` and ``j+1`` (``j-2 .. j+2``
with ``muscl``): with the state laid out cell-major (``y[j N + a] = S[a, j]``) it is
banded with half-bandwidth ``2N - 1`` (``3N - 1``). It is formed by grouped finite
differences from that sparsity pattern (``jac_sparsity`` for BDF/Radau, ``lband``/``uband``
for LSODA), with the right-hand side vectorized so a Jacobian costs one call.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse
from scipy.integrate import solve_ivp

from markovmix.engine.kernel import apply_flux, check_rule, displaceable, interface_flux
from markovmix.errors import ContinuousSolveError, MarkovmixError
from markovmix.io.limits import check_memory
from markovmix.measures.lacey import Particles
from markovmix.measures.observables import format_time, parabola_minimum, sigma, sigma_mixture
from markovmix.measures.quality import Quality, quality
from markovmix.results.base import ResultBase
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

INTEGRATORS = ("BDF", "Radau", "LSODA")

#: Finite-volume schemes of the continuous model (module docstring).
SCHEMES: tuple[str, ...] = ("upwind", "muscl")


def check_scheme(scheme: str) -> str:
    """``scheme`` itself if it is one of :data:`SCHEMES`; otherwise a clear error."""
    if scheme not in SCHEMES:
        raise MarkovmixError(
            f"scheme is {scheme!r}; use one of {', '.join(SCHEMES)} "
            "(upwind is the chain's limit, muscl second order)"
        )
    return scheme


def muscl_faces(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face values of the van Leer-limited linear reconstruction, ``(..., N, m-1)`` each.

    Slope of cell ``j``: ``s_j = 2 p / (D- + D+)`` where ``p = D- D+ > 0`` and 0 otherwise,
    with ``D- = S_j - S_{j-1}``, ``D+ = S_{j+1} - S_j`` (the harmonic mean of the two
    differences; 0 in the end cells). Above interface ``j`` the face value is
    ``S_j + s_j / 2``, below it ``S_{j+1} - s_{j+1} / 2``. ``|s_j| <= 2 min(|D-|, |D+|)``,
    so every face value lies between the cell's value and its neighbour's. The branch is
    taken on the real part, so complex-step derivatives pass through.
    """
    dm = S[..., 1:-1] - S[..., :-2]
    dp = S[..., 2:] - S[..., 1:-1]
    p = dm * dp
    pos = p.real > 0
    slope = np.zeros_like(S)
    # a Newton trial state may be far outside [0, 1] (overflowing differences): its
    # residual is then not finite and the line search rejects it, so no warning is due
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        slope[..., 1:-1] = np.where(pos, 2 * p / np.where(pos, dm + dp, 1.0), 0.0)
        return S[..., :-1] + 0.5 * slope[..., :-1], S[..., 1:] - 0.5 * slope[..., 1:]


def interface_rate(
    S: np.ndarray,
    nu_rate: np.ndarray,
    d_rate: Any,
    E: np.ndarray,
    rule: str = "proportional",
    scheme: str = "upwind",
) -> np.ndarray:
    """Interface rates ``g[..., a, j]`` of the continuous model (module docstring).

    ``g = k (S_j - S_{j+1}) + seg(U_j, L_j)`` with the segregation flux ``seg`` of
    ``rule`` (:func:`markovmix.engine.kernel.interface_flux`, ``stage1=False``) evaluated between
    ``U = S_j``, ``L = S_{j+1}`` (``upwind``) or the faces of :func:`muscl_faces`
    (``muscl``). The right-hand side and the steady state both use it.

    Returns
    -------
    array (..., N, m-1)
    """
    faces = muscl_faces(S) if check_scheme(scheme) == "muscl" and S.shape[-1] > 2 else None
    return interface_flux(S, nu_rate, d_rate, E, stage1=False, rule=rule, faces=faces)


def continuous_rhs(
    S: np.ndarray,
    nu_rate: np.ndarray,
    d_rate: float | np.ndarray,
    E: np.ndarray | None = None,
    *,
    rule: str = "proportional",
    scheme: str = "upwind",
) -> np.ndarray:
    """``dS/dt`` of the continuous-time chain (module docstring), on arrays:
    ``dS[a, j]/dt = g[a, j-1] - g[a, j]`` with ``g`` of :func:`interface_rate`.

    Parameters
    ----------
    S : array (..., N, m)
    nu_rate : array (..., N, N), ``A = V/dx`` (1/time), strictly upper
    d_rate : float or array broadcastable to (..., 1, 1), ``k = D/dx^2`` (1/time)
    E : array (..., N, 1) of 0/1, the displaceable components; default from ``nu_rate``
    rule : "proportional" (the paper's) or "pairwise"
    scheme : "upwind" (the chain's limit) or "muscl" (second order)

    Returns
    -------
    array (..., N, m)
    """
    S = np.asarray(S, dtype=float)
    nu_rate = np.asarray(nu_rate, dtype=float)
    if E is None:
        E = displaceable(nu_rate).astype(float)[..., None]
    if S.shape[-1] < 2:
        return np.zeros_like(S)
    return apply_flux(np.zeros_like(S), interface_rate(S, nu_rate, d_rate, E, rule, scheme))


def jacobian_sparsity(n: int, m: int, reach: int = 1) -> sparse.csr_matrix:
    """Sparsity of the ODE Jacobian, state cell-major (``y[j n + a] = S[a, j]``): cell
    ``j`` couples to cells ``j - reach .. j + reach`` (1: upwind, block-tridiagonal with
    ``n x n`` blocks, half-bandwidth ``2n - 1``; 2: muscl, ``3n - 1``)."""
    i = np.arange(n * m)
    cell = i // n
    rs: list[np.ndarray] = []
    cs: list[np.ndarray] = []
    for off in range(-reach, reach + 1):
        ok = (cell + off >= 0) & (cell + off < m)
        rr = np.repeat(i[ok], n)
        cc = np.repeat((cell[ok] + off) * n, n) + np.tile(np.arange(n), ok.sum())
        rs.append(rr)
        cs.append(cc)
    r, c = np.concatenate(rs), np.concatenate(cs)
    return sparse.csr_matrix((np.ones(r.size), (r, c)), shape=(n * m, n * m))


def _pack(S: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(S.T).reshape(-1)  # cell-major


def output_times(t_eval: Any) -> np.ndarray:
    """``t_eval`` as floats: a non-empty, strictly increasing sequence of finite times >= 0
    (what the solver needs; it would otherwise fail with a message about its own internals).
    """
    try:
        t = np.asarray(t_eval, dtype=float)
    except (TypeError, ValueError):
        raise MarkovmixError(
            f"t_eval is {str(t_eval)[:80]!r}; give the output times as numbers"
        ) from None
    if (
        t.ndim != 1
        or t.size == 0
        or not np.all(np.isfinite(t))
        or t[0] < 0
        or np.any(np.diff(t) <= 0)
    ):
        raise MarkovmixError(
            "t_eval must be a non-empty, strictly increasing sequence of finite times >= 0"
        )
    return t


def integrate(
    S0: np.ndarray,
    nu_rate: np.ndarray,
    d_rate: float,
    t_eval: np.ndarray,
    *,
    integrator: str = "BDF",
    rtol: float = 1e-6,
    atol: float = 1e-9,
    first_step: float | None = None,
    max_step: float = np.inf,
    dense_output: bool = False,
    rule: str,
    scheme: str = "upwind",
) -> tuple[np.ndarray, Any]:
    """Integrate the ODE from ``S0`` (N, m) over ``[0, t_eval[-1]]``; array level
    (``rule`` and ``scheme`` as in :func:`continuous_rhs`). ``rule`` has no default: a
    caller that forgot the scene's rule ran the paper's fill without a word.

    Long only by its argument checks and the solver's set-up (the banded Jacobian's
    pattern); the work is one call of ``solve_ivp``.

    Returns
    -------
    states : array (len(t_eval), N, m)
    sol : scipy's ``OdeResult`` (status, message, nfev, njev, nlu; with ``dense_output``
        ``sol.sol(t)`` is the interpolated state, cell-major: ``reshape(m, N).T``); None
        when ``t_eval[-1] == 0``
    """
    if integrator not in INTEGRATORS:
        raise MarkovmixError(
            f"integrator is {integrator!r}; use one of {', '.join(INTEGRATORS)} "
            "(stiff solvers with a banded Jacobian)"
        )
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if (
            isinstance(tol, bool)
            or not isinstance(tol, (int, float, np.integer, np.floating))
            or not (np.isfinite(tol) and tol > 0)
        ):
            raise MarkovmixError(f"{name} is {tol!r}; give a finite tolerance > 0, e.g. 1e-6")
    if isinstance(max_step, bool) or not (
        isinstance(max_step, (int, float, np.integer, np.floating)) and max_step > 0
    ):
        raise MarkovmixError(f"max_step is {max_step!r}; give a step > 0 (or inf: no limit)")
    check_rule(rule)
    reach = 2 if check_scheme(scheme) == "muscl" else 1
    S0 = np.asarray(S0, dtype=float)
    n, m = S0.shape
    t_eval = output_times(t_eval)
    # the output, the solver's history and the Jacobian's pattern, checked before they
    # are allocated (a generous estimate: BDF keeps a few states per order, the sparse
    # Jacobian some entries per unknown and neighbour)
    check_memory(
        8 * n * m * (t_eval.size + 40 + 12 * (reach + 1) * n),
        f"the continuous model at {m} cells x {n} components with {t_eval.size} output times",
        "use fewer cells or output times",
    )
    nu_rate = np.asarray(nu_rate, dtype=float)
    E = displaceable(nu_rate).astype(float)[:, None]

    def fun(t: float, y: np.ndarray) -> np.ndarray:
        Y = y.reshape(m, n, -1)  # vectorized: y is (n m, k)
        dS = continuous_rhs(Y.transpose(2, 1, 0), nu_rate, d_rate, E, rule=rule, scheme=scheme)
        return dS.transpose(2, 1, 0).reshape(y.shape)

    kw: dict[str, Any] = {}
    if integrator == "LSODA":
        kw.update(lband=(reach + 1) * n - 1, uband=(reach + 1) * n - 1)
    else:
        kw.update(jac_sparsity=jacobian_sparsity(n, m, reach))
    if first_step is not None:
        kw["first_step"] = first_step
    t_end = float(t_eval[-1])
    if t_end == 0.0:
        states = np.repeat(S0[None], t_eval.size, axis=0)
        return states, None
    sol = solve_ivp(
        fun,
        (0.0, t_end),
        _pack(S0),
        method=integrator,
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
        vectorized=True,
        max_step=max_step,
        dense_output=dense_output,
        **kw,
    )
    if sol.status != 0:
        raise ContinuousSolveError(
            f"{integrator} failed: {sol.message} (status {sol.status}); try another integrator, "
            "looser tolerances or check the scene"
        )
    states = sol.y.T.reshape(-1, m, n).transpose(0, 2, 1)
    return states, sol


@dataclass(frozen=True, repr=False)
class ContinuousResult(ResultBase):
    """What a continuous-time run produced (the shape of every result:
    :mod:`markovmix.results.base`).

    Attributes
    ----------
    scene_name : str, the scene's name
    components : tuple of str, the component names
    time : array (T,), the output times (time unit of the scene)
    states : array (T, N, m)
    sigma : array (T, N); sigma_mixture : array (T,)
    final_state : array (N, m), the state at ``time[-1]``
    integrator, rtol, atol : the ODE solver and its tolerances
    nfev, njev, nlu : right-hand-side calls, Jacobians, LU decompositions
    scheme, rule : the finite-volume scheme and the exchange rule
    depth : array (m,), the depth of each cell's centre below the top of the bed, when the
        scene gives its height (every physical scene); else None
    length_unit : the unit of ``depth``, or None

    Every measure of :meth:`markovmix.results.chain.Result.measure` applies
    (:meth:`measure`); the rows are output times, not transitions, so the optima,
    windows and compromises are indices into :attr:`time`, and :meth:`optimum_time_of`
    refines each optimum between the output times.
    """

    kind = "continuous run"
    #: How :attr:`optimum_time` is found (:data:`markovmix.results.base.OPTIMUM_METHODS`).
    optimum_method = "parabola"

    scene_name: str
    components: tuple[str, ...]
    time: np.ndarray
    states: np.ndarray
    sigma: np.ndarray
    sigma_mixture: np.ndarray
    integrator: str
    rtol: float
    atol: float
    nfev: int = 0
    njev: int = 0
    nlu: int = 0
    time_unit: str = "s"
    scheme: str = "upwind"
    rule: str = "proportional"
    notes: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    depth: np.ndarray | None = None
    length_unit: str | None = None

    @property
    def final_state(self) -> np.ndarray:
        return self.states[-1]

    @property
    def cells(self) -> int:
        return int(self.states.shape[2])

    @property
    def steps(self) -> int:
        """The output times after the initial one (the rows of the curves less one)."""
        return int(self.time.size - 1)

    @property
    def mean_fractions(self) -> np.ndarray:
        """Each component's mean fraction over the cells, array (N,) (constant: the model
        conserves every component's volume)."""
        return np.asarray(self.states[0], dtype=float).mean(axis=1)

    def measure(
        self,
        name: str = "sigma",
        *,
        tolerance: float = 0.05,
        spec: Mapping[str, float] | None = None,
        weights: Mapping[str, float] | None = None,
        particles: Particles = None,
    ) -> Quality:
        """The run seen through a measure of mixing quality, as
        :meth:`markovmix.results.chain.Result.measure` (the same arguments and the same
        :class:`~markovmix.measures.quality.Quality`), with its rows at the output times:
        its optima, windows and compromise are indices into :attr:`time`, and it prints
        them as times.

        Raises
        ------
        MarkovmixError
            An unknown measure or component, or a value out of range.
        """
        return quality(
            self.sigma,
            self.mean_fractions,
            self.components,
            name,
            tolerance=tolerance,
            spec=spec,
            weights=weights,
            particles=particles,
            time_unit=self.time_unit,
            time=self.time,
        )

    def optimum_time_of(self, q: Quality) -> dict[str, Any]:
        """The optima of ``q`` in time units, ``{"mixture": t, "components": {name: t}}``:
        each the vertex of the parabola through the best output time and its two neighbours
        (:func:`markovmix.measures.observables.parabola_minimum`, on ``-M`` for Lacey's
        index), so not tied to the output times."""
        sign = -1.0 if q.higher_is_better else 1.0
        return {
            "mixture": parabola_minimum(self.time, sign * q.mixture)[0],
            "components": {
                n: parabola_minimum(self.time, sign * q.values[:, a])[0]
                for a, n in enumerate(self.components)
            },
        }

    @property
    def optimum_time(self) -> dict[str, Any]:
        """When the whole mixture and each component are most homogeneous (smallest sigma),
        in time units: ``{"mixture": t, "components": {name: t}}``, each the vertex of the
        parabola through the smallest sample and its neighbours
        (:func:`markovmix.measures.observables.parabola_minimum`), so not tied to the
        output times."""
        return self.optimum_time_of(self.measure())

    def to_dict(self, quality: Quality | None = None) -> dict[str, Any]:
        """JSON-ready dict (the shared keys of :class:`~markovmix.results.base.ResultBase`,
        then the run's); ``quality`` (default: ``self.measure()``, sigma) adds ``measure``,
        ``measure_values``, ``measure_mixture``, ``optimum_details`` (indices into
        ``time``), ``tolerance`` and with a spec or weights the windows and the compromise,
        each with its time; ``optimum_time`` is on that measure."""
        return self._compose(self._own_dict(quality))

    def _own_dict(self, quality: Quality | None = None) -> dict[str, Any]:
        q = self.measure() if quality is None else quality
        out: dict[str, Any] = {
            "time": self.time.tolist(),
            "time_unit": self.time_unit,
            "sigma": self.sigma.tolist(),
            "sigma_mixture": self.sigma_mixture.tolist(),
        }
        own = q.to_dict()
        # the optima of the rows are indices into time here, not transitions: the times
        # are what is comparable with the chain
        own.pop("optimum")
        out.update(own)
        out["optimum_time"] = self.optimum_time_of(q)
        out["optimum_method"] = self.optimum_method
        out["final_state"] = self.final_state.tolist()
        if self.depth is not None:
            out["depth"] = self.depth.tolist()
            out["length_unit"] = self.length_unit
        out["solver"] = {
            "integrator": self.integrator,
            "rtol": self.rtol,
            "atol": self.atol,
            "nfev": self.nfev,
            "njev": self.njev,
            "nlu": self.nlu,
            "scheme": self.scheme,
        }
        out["rule"] = self.rule
        if self.notes or q.notes:
            out["notes"] = list(self.notes + q.notes)
        return out

    def to_dataframe(self, what: str = "sigma", quality: Quality | None = None) -> Any:
        """pandas DataFrame (pandas is imported only here): ``what="sigma"``, one row per
        output time with ``time``, each component's sigma and ``mixture``; ``"measure"``,
        the same for the measure of ``quality``; ``"states"``, the tidy table ``time,
        component, cell[, depth], fraction``. ``attrs`` holds ``time_unit`` (and
        ``length_unit``)."""
        from markovmix.solvers.continuous_io import to_dataframe

        return to_dataframe(self, what, quality)

    def to_xarray(self, quality: Quality | None = None) -> Any:
        """xarray Dataset (xarray is imported only here): ``sigma`` (time, component),
        ``sigma_mixture`` (time), ``states`` (time, component, cell), ``final_state`` and,
        with ``quality``, ``measure`` and ``measure_mixture``; coordinates ``time``,
        ``component``, ``cell`` and ``depth``, with their units."""
        from markovmix.solvers.continuous_io import to_xarray

        return to_xarray(self, quality)

    def _header(self) -> str:
        return (
            f"scene {self.scene_name} (continuous time, {self.scheme} scheme, {self.rule} rule, "
            f"{self.integrator}, rtol {self.rtol:g}): "
            f"{len(self.components)} components, {self.states.shape[2]} cells, "
            f"t = 0..{self.time[-1]:g} {self.time_unit}"
        )

    def summary(self, quality: Quality | None = None) -> str:
        """A few lines for a human, on ``quality``'s measure (default: sigma), as
        :meth:`markovmix.results.chain.Result.summary`: the optima at the output times,
        their windows, a spec and its compromise, then the optima refined between the
        output times and the solver's work."""
        q = self.measure() if quality is None else quality
        return self._summarize(self._measure_lines(q))

    def _lines(self) -> list[str]:
        return self._measure_lines(self.measure())

    def _measure_lines(self, q: Quality) -> list[str]:
        t = self.optimum_time_of(q)
        refined = ", ".join(
            [f"whole mixture {format_time(t['mixture'], self.time_unit)}"]
            + [f"{n} {format_time(x, self.time_unit)}" for n, x in t["components"].items()]
        )
        return q.lines() + [
            f"  optima between the output times (parabola): {refined}",
            f"  solver: {self.nfev} rhs calls, {self.njev} Jacobians, {self.nlu} LU",
        ]


def continuous_problem(
    scene: PhysicalScene | Scene, cells: int | None = None
) -> tuple[np.ndarray, np.ndarray, float, float, str]:
    """``(S0, nu_rate, d_rate, t_end, time_unit)`` of a scene.

    A :class:`PhysicalScene` gives ``A = V/dx``, ``k = D/dx^2`` at ``cells`` cells (default
    its ``cells``) and ``t_end = duration``. A chain :class:`Scene` needs a
    ``transition_duration`` ``tau``: ``A = nu/tau``, ``k = d/tau``, ``t_end = steps tau``
    (``cells`` must then be None).
    """
    if isinstance(scene, PhysicalScene):
        nu_rate, d_rate = scene.rates(cells)
        return scene.profile(cells), nu_rate, d_rate, float(scene.duration), scene.time_unit
    if not isinstance(scene, Scene):
        raise MarkovmixError(
            f"scene is {str(scene)[:80]!r}; give a Scene or PhysicalScene (load a file or a "
            "built-in name with markovmix.load_scene or load_physical)"
        )
    if cells is not None:
        raise MarkovmixError(
            "cells can only be changed for a PhysicalScene; a chain Scene has its own cells"
        )
    tau = scene.transition_duration
    if tau is None:
        raise MarkovmixError(
            f"scene {scene.name or ''!s} has no transition_duration, so its rates per unit time "
            "are unknown; set transition_duration (or use a physical scene)"
        )
    S0 = np.array(scene.initial_state, dtype=float)
    S0 = S0 / S0.sum(axis=0)
    return (
        S0,
        np.array(scene.segregation_rates, dtype=float) / tau,
        float(scene.dispersion) / tau,
        scene.steps * tau,
        scene.time_unit,
    )


def solve_continuous(
    scene: PhysicalScene | Scene,
    *,
    cells: int | None = None,
    t_eval: np.ndarray | None = None,
    integrator: str = "BDF",
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_step: float = np.inf,
    scheme: str = "upwind",
) -> ContinuousResult:
    """Integrate the continuous-time chain (module docstring) with a stiff solver.

    Parameters
    ----------
    scene : a :class:`PhysicalScene`, or a chain :class:`Scene` with a transition_duration
    cells : the number of cells (physical scenes only; default the scene's ``cells``)
    t_eval : output times; default: 201 equally spaced times over the duration for a
        physical scene, the transition times ``k tau`` (``k = 0..steps``) for a chain scene
    integrator : the ODE solver, "BDF" (default), "Radau" or "LSODA"
    rtol, atol : the solver's relative and absolute tolerances
    max_step : largest solver step
    scheme : "upwind" (default, the chain's limit) or "muscl" (second order in ``dx``);
        the exchange rule is the scene's ``rule``

    Raises
    ------
    ContinuousSolveError
        The solver did not reach the end.
    """
    check_scheme(scheme)
    S0, nu_rate, d_rate, t_end, unit = continuous_problem(scene, cells)
    if t_eval is None:
        if isinstance(scene, PhysicalScene):
            t_eval = np.linspace(0.0, t_end, 201)
        else:
            assert scene.transition_duration is not None  # continuous_problem checked it
            t_eval = np.arange(scene.steps + 1) * scene.transition_duration
    t_eval = output_times(t_eval)
    states, sol = integrate(
        S0,
        nu_rate,
        d_rate,
        t_eval,
        integrator=integrator,
        rtol=rtol,
        atol=atol,
        max_step=max_step,
        rule=scene.rule,
        scheme=scheme,
    )
    sig = sigma(states)
    m = states.shape[2]
    height: float | None
    if isinstance(scene, PhysicalScene):
        height, length_unit = float(scene.height), scene.length_unit
    else:
        height, length_unit = scene.bed_height, scene.length_unit or "m"
    return ContinuousResult(
        scene_name=scene.name or "scene",
        components=tuple(scene.component_names),
        time=np.asarray(t_eval, dtype=float),
        states=states,
        sigma=sig,
        sigma_mixture=sigma_mixture(sig),
        integrator=integrator,
        rtol=float(rtol),
        atol=float(atol),
        nfev=int(sol.nfev) if sol is not None else 0,
        njev=int(sol.njev) if sol is not None else 0,
        nlu=int(sol.nlu) if sol is not None else 0,
        time_unit=unit,
        scheme=scheme,
        rule=scene.rule,
        depth=None if height is None else (np.arange(m) + 0.5) * (height / m),
        length_unit=length_unit if height is not None else None,
    )


def interval_average(S: np.ndarray, height: float, top: Any, bottom: Any) -> np.ndarray:
    """Averages of a cell profile over depth intervals that need not fall on cell faces.

    Cell ``j`` of ``m`` (from the top) covers depths ``[j dx, (j+1) dx]``, ``dx = H / m``,
    centre ``c_j``, and carries the linear profile ``S_j + s_j (z - c_j) / dx`` with

        s_j = theta_j (S_{j+1} - S_{j-1}) / 2      (S_1 - S_0 and S_{m-1} - S_{m-2} in
                                                     the end cells)

    where ``theta_j`` in ``[0, 1]`` is the largest factor, common to the cell's
    components, that keeps every component's profile in ``[0, 1]`` across the cell.
    Interval ``i``, ``[top_i, bottom_i]``, gets

        avg_i = sum_j |I_ij| (S_j + s_j (z_ij - c_j) / dx) / (bottom_i - top_i)

    with ``I_ij`` its part in cell ``j`` and ``z_ij`` the centre of that part.

    Why a slope: the volume of a cell's part, taken as ``S_j |I_ij|``, misses the
    profile's gradient, an error of order ``dx^2`` in the interval's average with a
    larger constant than the second-order scheme's own error; the linear profile leaves
    ``dx^3`` (the curvature). Each cell's profile integrates to ``S_j dx``, so
    intervals that partition the bed hold each component's volume exactly; the slopes
    of a cell sum to 0 over the components, so the averages of an interval sum to 1;
    ``theta`` keeps them in ``[0, 1]``. Where the interval ends are cell faces only
    whole cells take part: the block average.

    Parameters
    ----------
    S : array (..., N, m), volume fractions, cells from the top
    height : bed height ``H``
    top, bottom : arrays (k,), the intervals' depths from the top,
        ``0 <= top < bottom <= H``

    Returns
    -------
    array (..., N, k)
    """
    S = np.asarray(S, dtype=float)
    top = np.atleast_1d(np.asarray(top, dtype=float))
    bottom = np.atleast_1d(np.asarray(bottom, dtype=float))
    if (
        top.ndim != 1
        or top.shape != bottom.shape
        or not (np.all(top >= 0) and np.all(bottom <= height) and np.all(top < bottom))
    ):
        raise MarkovmixError(
            f"depth intervals top={top.tolist()!r}, bottom={bottom.tolist()!r}: give two "
            f"sequences of the same length with 0 <= top < bottom <= height ({height:g})"
        )
    m = S.shape[-1]
    dx = height / m
    slope = np.zeros_like(S)
    if m > 1:
        slope[..., 1:-1] = 0.5 * (S[..., 2:] - S[..., :-2])
        slope[..., 0] = S[..., 1] - S[..., 0]
        slope[..., -1] = S[..., -1] - S[..., -2]
    half = 0.5 * np.abs(slope)
    room = np.clip(np.minimum(S, 1.0 - S), 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(half > room, room / half, 1.0)
    # one factor per cell for all components: their slopes keep summing to 0
    slope *= theta.min(axis=-2, keepdims=True)
    edges = np.linspace(0.0, height, m + 1)
    lo = np.maximum(top[:, None], edges[None, :-1])
    hi = np.minimum(bottom[:, None], edges[None, 1:])
    part = np.clip(hi - lo, 0.0, None)
    offset = np.where(part > 0, 0.5 * (lo + hi) - 0.5 * (edges[:-1] + edges[1:]), 0.0) / dx
    W = part / (bottom - top)[:, None]  # (k, m)
    return S @ W.T + slope @ (W * offset).T
