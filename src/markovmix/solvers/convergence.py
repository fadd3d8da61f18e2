"""Convergence of the chain at fixed physics as the cells are refined.

A :class:`~markovmix.scene.physical.PhysicalScene` fixes ``H``, ``D``, ``V``, the initial
layers and the duration; level ``m`` discretises it with ``dx = H/m`` and a time step
``dt(m)`` (by default ``dt = dt_7 (m0/m)^2``, i.e. ``dt ~ dx^2`` so that ``d = D dt/dx^2``
is the same at every level and stays valid while ``nu = V dt/dx`` falls as ``dx``).
For the paper's experiment (:func:`~markovmix.scene.physical.paper_experiment`) the levels are
``m = 7, 14, 28, 56, ...`` with ``d = 0.2``.

Like with like. The whole-mixture sigma over cells depends on ``m`` itself: finer cells
resolve more of the variance (a sharp layer has a larger standard deviation over
0.125 cm cells than over 1 cm cells). So every level is observed on the same *coarse*
grid of ``coarse`` cells (default: the scene's own ``cells``, 7 layers of 1 cm, the
resolution of the experiment's sampling): the state is averaged over each coarse cell
(:func:`coarse_layers`; the chain's levels need ``m`` a multiple of ``coarse``, the
continuous model's take any ``m``) and

    sigma_c(t) = sqrt( mean_a std_j (coarse average of S[a])^2 )

is the whole-mixture non-homogeneity of the coarse layers. This is a fixed functional of
the continuum profile, so it converges as ``m`` grows. Reported per level:

- ``optimum_time``: the time of the minimum of ``sigma_c`` (the vertex of the parabola
  through the smallest sample and its two neighbours, so it is not tied to the ``dt``
  grid),
- ``sigma_min``: the minimum value (the same vertex),
- ``profiles``: the coarse averages ``(N, coarse)`` at fixed ``times``.

Observed order from three successive levels (no reference needed),
``p_k = log2(|q_k - q_{k+1}| / |q_{k+1} - q_{k+2}|)`` (max-norm for profiles), and a
Richardson-extrapolated reference from the two finest levels with the formal order 1,
``q_R = 2 q_finest - q_next``; the error of level ``k`` is ``|q_k - q_R|``.

``markovmix converge`` prints the tables of docs/continuum.md (:meth:`ConvergenceStudy.to_markdown`)
and writes the study as JSON (:meth:`ConvergenceStudy.to_dict`).
"""

from __future__ import annotations

import math
import operator
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.kernel import validity_bound
from markovmix.engine.march import Observe, layer_average, march
from markovmix.errors import MarkovmixError
from markovmix.io.limits import check_run
from markovmix.measures.observables import parabola_minimum, sigma_mixture
from markovmix.results.base import ResultBase, json_number
from markovmix.scene.compile import compile_scene
from markovmix.scene.physical import PhysicalScene, paper_experiment


@dataclass(frozen=True)
class Level:
    """One refinement level: its grid and what it gives."""

    cells: int
    dx: float
    dt: float
    steps: int
    optimum_time: float
    sigma_min: float
    profiles: np.ndarray  # (len(times), N, coarse)
    seconds: float  # wall time of the run
    model: str = "chain"  # or "continuous" (run_continuous_level)
    integrator: str = ""  # the ODE solver of the continuous model
    nfev: int = 0  # right-hand-side calls (continuous model only)
    scheme: str = "upwind"  # the continuous model's finite-volume scheme
    backend: str = ""  # the engine's backend that ran a chain level (numpy or numba)


#: How far an observed order at the finest levels may be from the order the Richardson
#: reference assumes, relative to it, before the study says it has not converged: with
#: an error ``C h^p'`` instead of ``C h^p``, the reference's own error is about
#: ``|1 - 2^(p' - p)|`` times the finest level's correction, which at half the order off
#: is as large as the correction itself (the reference is then no better than the level).
ORDER_SLACK = 0.5

#: The quantities a study compares across levels, with their names in a summary.
QUANTITIES = {"optimum_time": "optimum time", "sigma_min": "sigma_min", "profiles": "profiles"}


def _json_array(x: Any) -> Any:
    """``x`` as nested lists of JSON numbers (``None`` where not finite: an order of
    ``log2(0/0)`` when two levels agree exactly)."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        return json_number(float(a))
    return [_json_array(v) for v in a]


@dataclass(frozen=True, repr=False)
class ConvergenceStudy(ResultBase):
    """Levels and the convergence analysis of their scalar and profile quantities (the
    shape of every result: :mod:`markovmix.results.base`; a study has no time axis of its
    own, only its levels).

    ``orders[q]`` has ``len(levels) - 2`` entries (successive differences);
    ``richardson[q]`` is the extrapolated reference (assuming ``order``) and
    ``errors[q][k]`` the distance of level ``k`` to it (max-norm for ``"profiles"``).
    ``status`` is ``"not converged"`` when an observed order of the finest three levels
    is not within :data:`ORDER_SLACK` (relative) of ``order``: the levels are not yet in
    the asymptotic range, and the reference is no better than the finest level.
    """

    kind = "convergence study"

    scene_name: str
    levels: tuple[Level, ...]
    times: tuple[float, ...]
    coarse: int
    time_unit: str
    components: tuple[str, ...] = ()
    orders: dict[str, np.ndarray] = field(default_factory=dict)
    richardson: dict[str, np.ndarray] = field(default_factory=dict)
    errors: dict[str, np.ndarray] = field(default_factory=dict)
    order: float = 1.0
    notes: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    time = None  # the levels have their own time steps; the study has no time axis
    states = None
    final_state = None

    @property
    def model(self) -> str:
        """``"chain"`` or ``"continuous"``: the model of every level."""
        return self.levels[0].model

    def reference_orders(self, q: str) -> np.ndarray:
        """``log2(e_k / e_{k+1})`` with ``e`` the error against the Richardson reference,
        over the levels but the finest (whose error is the reference's own correction,
        ``|q_finest - q_next|``)."""
        e = np.asarray(self.errors[q])[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log2(e[:-1] / e[1:])

    # -- the result's shape (markovmix.results.base) -----------------------------------

    def _header(self) -> str:
        lv = self.levels[0]
        how = (
            "chain"
            if lv.model == "chain"
            else f"continuous model ({lv.integrator}, {lv.scheme} scheme)"
        )
        cells = "/".join(str(x.cells) for x in self.levels)
        return (
            f"scene {self.scene_name}: convergence of the {how} over m = {cells}, "
            f"observed on {self.coarse} layers"
        )

    def _lines(self) -> list[str]:
        u = self.time_unit
        ms = "/".join(str(x.cells) for x in self.levels[-3:])
        times = ", ".join(f"{t:g}" for t in self.times)
        out = []
        for q, name in QUANTITIES.items():
            ref = self.richardson[q]
            head = (
                f"{name}: Richardson reference {float(ref):.6g}"
                + (f" {u}" if q == "optimum_time" else "")
                if np.ndim(ref) == 0
                else f"profiles of the {self.coarse} layers at t = {times} {u}"
            )
            out.append(
                f"  {head}; error of the finest level (m = {self.levels[-1].cells}) "
                f"{self.errors[q][-1]:.3g}; observed order at m = {ms}: "
                f"{self.orders[q][-1]:.3f} (order {self.order:g} assumed)"
            )
        return out

    def _own_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "scheme": self.levels[0].scheme,
            "integrator": self.levels[0].integrator or None,
            "order": self.order,
            "coarse": self.coarse,
            "time_unit": self.time_unit,
            "times": list(self.times),
            "levels": [
                {
                    "cells": lv.cells,
                    "dx": lv.dx,
                    "dt": lv.dt if lv.model == "chain" else None,
                    "steps": lv.steps if lv.model == "chain" else None,
                    "nfev": lv.nfev if lv.model == "continuous" else None,
                    "optimum_time": json_number(lv.optimum_time),
                    "sigma_min": json_number(lv.sigma_min),
                    "profiles": _json_array(lv.profiles),
                    "seconds": lv.seconds,
                    "backend": lv.backend or None,
                }
                for lv in self.levels
            ],
            "orders": {q: _json_array(v) for q, v in self.orders.items()},
            "reference_orders": {q: _json_array(self.reference_orders(q)) for q in QUANTITIES},
            "richardson": {q: _json_array(v) for q, v in self.richardson.items()},
            "errors": {q: _json_array(v) for q, v in self.errors.items()},
        }

    # -- the tables of docs/continuum.md -------------------------------------------------

    def to_markdown(self) -> str:
        """The tables of docs/continuum.md: the levels with their errors against the
        Richardson reference, the observed orders of successive levels and against the
        reference, and the reference profiles."""
        return "\n".join(
            self._level_table()
            + self._order_tables()
            + ["", "Richardson reference profiles (coarse-cell averages, cells 1.. from the top):"]
            + [""]
            + self._profile_table()
        )

    def _level_table(self) -> list[str]:
        u = self.time_unit
        chain = self.model == "chain"
        head = f"| m | dt ({u}) | steps |" if chain else "| m | solver | rhs calls |"
        out = [
            f"{head} optimum time ({u}) | sigma_min | "
            f"err t_opt | err sigma_min | err profiles | run (s){', backend' if chain else ''} |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for k, lv in enumerate(self.levels):
            solver = lv.integrator if lv.scheme == "upwind" else f"{lv.integrator}, {lv.scheme}"
            grid = f"{lv.dt:.6g} | {lv.steps}" if chain else f"{solver} | {lv.nfev}"
            out.append(
                f"| {lv.cells} | {grid} | {lv.optimum_time:.5f} | "
                f"{lv.sigma_min:.6f} | {self.errors['optimum_time'][k]:.2e} | "
                f"{self.errors['sigma_min'][k]:.2e} | {self.errors['profiles'][k]:.2e} | "
                f"{lv.seconds:.2f}{f', {lv.backend}' if lv.backend else ''} |"
            )
        out.append(
            f"| Richardson | | | {float(self.richardson['optimum_time']):.5f} | "
            f"{float(self.richardson['sigma_min']):.6f} | | | | |"
        )
        return out

    def _order_tables(self) -> list[str]:
        """Observed orders of successive levels, then against the Richardson reference."""
        out = []
        tables = (
            ("Observed order log2(|q_k - q_k+1| / |q_k+1 - q_k+2|):", self.orders, 3),
            (
                "Observed order against the Richardson reference, log2(e_k / e_k+1):",
                {q: self.reference_orders(q) for q in QUANTITIES},
                2,
            ),
        )
        for title, orders, span in tables:
            out += [
                "",
                title,
                "",
                "| levels | optimum time | sigma_min | profiles |",
                "|---|---|---|---|",
            ]
            for k in range(len(self.levels) - 2):
                ms = "/".join(str(lv.cells) for lv in self.levels[k : k + span])
                out.append(
                    f"| {ms} | {orders['optimum_time'][k]:.3f} | "
                    f"{orders['sigma_min'][k]:.3f} | {orders['profiles'][k]:.3f} |"
                )
        return out

    def _profile_table(self) -> list[str]:
        out = [
            f"| t ({self.time_unit}) | component | "
            + " | ".join(str(j + 1) for j in range(self.coarse))
            + " |",
            "|---|---|" + "---|" * self.coarse,
        ]
        ref = np.asarray(self.richardson["profiles"])
        for i, t in enumerate(self.times):
            for a, name in enumerate(self.components):
                out.append(
                    f"| {t:g} | {name} | " + " | ".join(f"{x:.4f}" for x in ref[i, a]) + " |"
                )
        return out


def _vertex(y: np.ndarray, dt: float) -> tuple[float, float]:
    return parabola_minimum(np.arange(y.size) * dt, y)


def coarse_layers(states: np.ndarray, coarse: int) -> np.ndarray:
    """Averages of ``(..., N, m)`` states over ``coarse`` equal layers of the bed:
    ``(..., N, coarse)``.

    When ``m`` is a multiple of ``coarse`` this is the block average of the cells
    (:func:`markovmix.engine.march.layer_average`); otherwise a layer boundary cuts a cell and
    the average is :func:`markovmix.solvers.continuous.interval_average`, which integrates the
    cell's linear profile over its part: a cut cell's fraction times the part's width
    would be an error of order ``dx^2`` with the profile's gradient, larger than the
    second-order scheme's own. Either way the layers hold each component's volume
    exactly.
    """
    S = np.asarray(states, dtype=float)
    m = S.shape[-1]
    if m % coarse == 0:
        return layer_average(S, coarse)
    from markovmix.solvers.continuous import interval_average

    edges = np.linspace(0.0, 1.0, coarse + 1)  # in units of the bed height
    return interval_average(S, 1.0, edges[:-1], edges[1:])


def coarse_sigma(states: np.ndarray, coarse: int) -> np.ndarray:
    """Whole-mixture sigma of the coarse-cell averages: ``(..., N, m) -> (...)``,
    ``sqrt(mean_a var_j coarse_layers(S)[a, j])`` (the study's like-with-like measure;
    any ``m``)."""
    C = coarse_layers(states, coarse)
    return np.sqrt(np.mean(np.var(C, axis=-1), axis=-1))


def _not_a_multiple(m: int, coarse: int) -> str:
    return (
        f"level m = {m} is not a multiple of the {coarse} coarse layers, which the "
        "chain observes by whole cells; give a multiple, or use the continuous model, "
        "which takes any m"
    )


def run_level(
    scene: PhysicalScene,
    cells: int,
    *,
    dt: float | None = None,
    times: Sequence[float] = (),
    coarse: int | None = None,
    backend: Backend = "auto",
) -> Level:
    """March ``scene`` at ``m = cells`` cells (time step ``dt``: default the scene's rule at
    ``m``) and observe ``sigma_c`` on the coarse grid every transition (one run of the
    engine, :func:`markovmix.engine.march.march`, that keeps the coarse averages only).

    Long only by its checks of ``m`` and the times and by the fields of the :class:`Level`;
    the run is one call of the engine.
    """
    m = cells
    coarse = scene.cells if coarse is None else coarse
    if m % coarse:
        # the engine observes the coarse grid inside its loop, by whole cells
        raise MarkovmixError(_not_a_multiple(m, coarse))
    sc = scene.to_scene(m, dt=dt)
    assert sc.transition_duration is not None  # to_scene always sets it
    dt_ = float(sc.transition_duration)
    nu = np.array(sc.segregation_rates)[None]
    if float(validity_bound(nu[0], sc.dispersion)) > 1:
        raise MarkovmixError(
            f"level m = {m}: dt = {dt_:g} leaves the validity region; use a smaller dt"
        )
    want: dict[int, int] = {}  # transition -> row of the observed states
    for t in times:
        k = round(t / dt_)
        if abs(k * dt_ - t) > 1e-9 * max(t, 1.0) or k > sc.steps:
            raise MarkovmixError(
                f"time {t} is not a transition time of level m = {m} "
                f"(dt = {dt_:g}, duration {scene.duration:g})"
            )
        want[k] = len(want)
    c = compile_scene(sc)
    t0 = _time.perf_counter()
    run = march(
        c.state[None],
        c.nu[None],
        np.array([c.d]),
        c.steps,
        observe=Observe(states=list(want), layers=coarse),
        backend=backend,
        rule=c.rule,
    )
    seconds = _time.perf_counter() - t0
    assert run.sigma is not None
    curve = sigma_mixture(run.sigma[:, 0])
    n = c.state.shape[0]
    if want:
        assert run.states is not None  # observed: Observe(states=list(want))
        prof = run.states[np.searchsorted(run.state_steps, list(want)), 0]
    else:
        prof = np.empty((0, n, coarse))
    t_opt, s_min = _vertex(curve, dt_)
    return Level(
        cells=m,
        dx=scene.dx(m),
        dt=dt_,
        steps=sc.steps,
        optimum_time=t_opt,
        sigma_min=s_min,
        profiles=prof,
        seconds=seconds,
        backend=run.backend,
    )


def run_continuous_level(
    scene: PhysicalScene,
    cells: int,
    *,
    times: Sequence[float] = (),
    coarse: int | None = None,
    integrator: str = "BDF",
    rtol: float = 1e-6,
    atol: float = 1e-9,
    samples: int = 401,
    scheme: str = "upwind",
) -> Level:
    """The continuous-time limit (:mod:`markovmix.solvers.continuous`) at ``m = cells`` with the
    finite-volume ``scheme`` ("upwind" or "muscl") and the scene's rule, observed
    like :func:`run_level`: ``sigma_c`` on the coarse grid, its minimum located on
    ``samples`` equally spaced times and then refined by a bounded scalar minimisation of
    the solver's dense output, profiles at ``times``. ``m`` need not be a multiple of
    ``coarse``: the initial cells are the exact cell averages of the layers
    (:meth:`~markovmix.scene.physical.PhysicalScene.profile`) and the coarse layers are
    observed by :func:`coarse_layers`. ``dt`` and ``steps`` are 0, ``nfev`` counts the
    right-hand-side calls; ``seconds`` includes the observation.

    Long only by its checks and the fields of the :class:`Level`; the run is one call of
    :func:`~markovmix.solvers.continuous.integrate`.
    """
    from scipy.optimize import minimize_scalar

    from markovmix.solvers.continuous import integrate

    m = cells
    coarse = scene.cells if coarse is None else coarse
    S0 = scene.profile(m)
    nu_rate, d_rate = scene.rates(m)
    n = scene.n_components
    t0 = _time.perf_counter()
    grid = np.linspace(0.0, scene.duration, samples)
    t_all = np.union1d(grid, np.asarray(times, dtype=float))
    states, sol = integrate(
        S0,
        nu_rate,
        d_rate,
        t_all,
        integrator=integrator,
        rtol=rtol,
        atol=atol,
        dense_output=True,
        rule=scene.rule,
        scheme=scheme,
    )
    curve = coarse_sigma(states, coarse)
    k = int(np.argmin(curve))
    if 0 < k < t_all.size - 1:

        def f(t: float) -> float:
            return float(coarse_sigma(sol.sol(t).reshape(m, n).T, coarse))

        opt = minimize_scalar(
            f,
            bounds=(t_all[k - 1], t_all[k + 1]),
            method="bounded",
            options={"xatol": 1e-10 * scene.duration},
        )
        t_opt, s_min = float(opt.x), float(opt.fun)
    else:
        t_opt, s_min = float(t_all[k]), float(curve[k])
    idx = np.searchsorted(t_all, np.asarray(times, dtype=float))
    prof = coarse_layers(states[idx], coarse) if len(times) else np.empty((0, n, coarse))
    seconds = _time.perf_counter() - t0
    return Level(
        cells=m,
        dx=scene.dx(m),
        dt=0.0,
        steps=0,
        optimum_time=t_opt,
        sigma_min=s_min,
        profiles=prof,
        seconds=seconds,
        model="continuous",
        integrator=integrator,
        nfev=int(sol.nfev),
        scheme=scheme,
    )


def observed_orders(values: Sequence[np.ndarray]) -> np.ndarray:
    """``log2(|q_k - q_{k+1}| / |q_{k+1} - q_{k+2}|)`` (max-norm), for levels refined by 2."""
    diffs = np.array(
        [
            float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
            for a, b in zip(values[:-1], values[1:])
        ]
    )
    return np.log2(diffs[:-1] / diffs[1:])


def richardson(
    coarser: np.ndarray, finer: np.ndarray, order: float = 1.0, ratio: float = 2.0
) -> np.ndarray:
    """Richardson extrapolation ``(r^p q_fine - q_coarse) / (r^p - 1)``."""
    f = ratio**order
    return (f * np.asarray(finer) - np.asarray(coarser)) / (f - 1)


#: Default profile times as fractions of the duration (the paper's 1, 2, 5 and 10 min).
TIME_FRACTIONS = (0.1, 0.2, 0.5, 1.0)


def default_times(scene: PhysicalScene, first: int, model: str = "chain") -> tuple[float, ...]:
    """:data:`TIME_FRACTIONS` of the duration; for the chain, the transition times of the
    level of ``first`` cells nearest to them, which every finer level of a study has too
    (its ``dt`` divides the first level's by 4 per level)."""
    if model != "chain":
        return tuple(f * scene.duration for f in TIME_FRACTIONS)
    steps = scene.to_scene(first).steps
    return tuple(
        sorted({max(1, round(f * steps)) * scene.duration / steps for f in TIME_FRACTIONS})
    )


def _check_study(
    scene: PhysicalScene | None,
    levels: Sequence[int],
    times: Sequence[float] | None,
    coarse: int | None,
    order: float,
    model: str,
    scheme: str,
) -> tuple[PhysicalScene, list[int], tuple[float, ...], int]:
    """The arguments of :func:`convergence_study`, checked before any level runs; returns
    the scene, the levels as integers, the profile times and the coarse grid."""
    from markovmix.solvers.continuous import check_scheme

    check_scheme(scheme)
    if isinstance(order, bool) or not (
        isinstance(order, (int, float, np.integer, np.floating))
        and math.isfinite(order)
        and order > 0
    ):
        # order 0 divides by zero and a negative one extrapolates the wrong way
        raise MarkovmixError(f"order is {order!r}; give the scheme's order > 0, e.g. 1 or 2")
    if scene is not None and not isinstance(scene, PhysicalScene):
        raise MarkovmixError(
            f"scene is {str(scene)[:80]!r}; a convergence study refines a PhysicalScene "
            "(markovmix.load_physical, or paper_experiment())"
        )
    if coarse is not None and (
        isinstance(coarse, bool) or not isinstance(coarse, (int, np.integer)) or coarse < 1
    ):
        raise MarkovmixError(f"coarse is {coarse!r}; give the cells of the observation grid >= 1")
    if model not in ("chain", "continuous"):
        raise MarkovmixError(f"model is {model!r}; use 'chain' or 'continuous'")
    if scheme != "upwind" and model == "chain":
        raise MarkovmixError(
            f"scheme is {scheme!r} with model 'chain': the chain is its own "
            "scheme (upwind); give model 'continuous' for another scheme"
        )
    scene = paper_experiment(7) if scene is None else scene
    ms = _check_levels(levels)
    t = _check_times(scene, ms[0], times, model)
    coarse = scene.cells if coarse is None else int(coarse)
    if coarse > ms[0]:
        raise MarkovmixError(
            f"coarse is {coarse}, more layers than the {ms[0]} cells of the first level; "
            f"give at most {ms[0]} layers or a first level of at least {coarse} cells"
        )
    if model == "chain" and ms[0] % coarse:  # then every level is one (they double)
        raise MarkovmixError(_not_a_multiple(ms[0], coarse))
    return scene, ms, t, coarse


def _check_levels(levels: Sequence[int]) -> list[int]:
    """Whole numbers of cells >= 1, at least three, each twice the previous."""
    try:
        ms = [operator.index(m) for m in levels]
    except TypeError:
        raise MarkovmixError(
            f"levels are {list(levels)!r}; give whole numbers of cells, e.g. (7, 14, 28)"
        ) from None
    if len(ms) < 3 or ms[0] < 1 or any(b != 2 * a for a, b in zip(ms[:-1], ms[1:])):
        raise MarkovmixError(
            f"levels {ms}: give at least three cell counts >= 1, each twice the previous"
        )
    return ms


def _check_times(
    scene: PhysicalScene, first: int, times: Sequence[float] | None, model: str
) -> tuple[float, ...]:
    """The profile times (default :func:`default_times`): numbers > 0, each once, within
    the scene's duration."""
    if times is None:
        times = default_times(scene, first, model)
    try:
        t = np.asarray(times, dtype=float)
    except (TypeError, ValueError):
        raise MarkovmixError(f"times are {times!r}; give profile times as numbers") from None
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise MarkovmixError(f"times are {list(times)!r}; give profile times > 0")
    if np.unique(t).size != t.size:
        raise MarkovmixError(f"times are {list(times)!r}; give each profile time once")
    late = t[t > scene.duration * (1 + 1e-12)]
    if late.size:
        raise MarkovmixError(
            f"times are {list(times)!r}: {late[0]:g} is after the end of the scene "
            f"(duration {scene.duration:g} {scene.time_unit}); give times up to "
            f"{scene.duration:g}"
        )
    return tuple(float(x) for x in t)


def convergence_study(
    scene: PhysicalScene | None = None,
    levels: Sequence[int] = (7, 14, 28, 56),
    *,
    times: Sequence[float] | None = None,
    coarse: int | None = None,
    dt: Callable[[int], float] | None = None,
    order: float | None = None,
    model: Literal["chain", "continuous"] = "chain",
    integrator: str = "BDF",
    rtol: float = 1e-9,
    atol: float = 1e-11,
    backend: Backend = "auto",
    scheme: str = "upwind",
) -> ConvergenceStudy:
    """Refine ``scene`` (default: the paper's experiment) over ``levels`` (each twice
    the previous) and analyse the convergence (module docstring).

    Every argument is checked, and the memory of every chain level, before the first
    level runs; each level is one call of :func:`run_level` or
    :func:`run_continuous_level`.

    Parameters
    ----------
    scene : physical scene; default :func:`~markovmix.scene.physical.paper_experiment`
    levels : cells per level, successive ratios 2; multiples of ``coarse`` for the chain
        (any for the continuous model)
    times : profile times, within the scene's duration (transition times of every level
        for the chain); default :func:`default_times` (1, 2, 5 and 10 min for the paper's
        experiment)
    coarse : observation grid (default ``scene.cells``), at most ``levels[0]`` layers
    dt : ``m -> dt``; default ``dt(levels[0]) (levels[0]/m)^2`` with ``dt(levels[0])`` the
        scene's own step at ``levels[0]`` (``d`` constant across levels)
    order : the order assumed by the Richardson reference, > 0; default the scheme's
        formal order (1 for the chain and upwind, 2 for muscl)
    model : "chain" (default), or "continuous": then every level is the continuous-time
        limit at that many cells (:func:`run_continuous_level` with ``integrator``,
        ``rtol``, ``atol``; ``dt`` is not used)
    integrator : the ODE solver of the continuous model: "BDF" (default), "Radau" or
        "LSODA"
    backend : the engine's backend for the chain levels (:mod:`markovmix.engine.march`)
    scheme : the continuous levels' finite-volume scheme, "upwind" (default) or "muscl";
        the chain is upwind only
    """
    if order is None:
        order = 2.0 if scheme == "muscl" else 1.0
    scene, ms, times, coarse = _check_study(scene, levels, times, coarse, order, model, scheme)
    if model == "chain":  # the ODE levels have no time step
        if dt is None:
            dt0 = scene.transition_duration(ms[0])
            dt = lambda m: dt0 * (ms[0] / m) ** 2  # noqa: E731
        for m in ms:  # the sigma history of each level, before the first one runs
            sc = scene.to_scene(m, dt=dt(m))
            check_run(sc.steps, sc.n_components, m, transition_duration=sc.transition_duration)
        lv = tuple(
            run_level(scene, m, dt=dt(m), times=times, coarse=coarse, backend=backend) for m in ms
        )
    else:
        lv = tuple(
            run_continuous_level(
                scene,
                m,
                times=times,
                coarse=coarse,
                integrator=integrator,
                rtol=rtol,
                atol=atol,
                scheme=scheme,
            )
            for m in ms
        )
    orders, refs, errs = {}, {}, {}
    for q in QUANTITIES:
        vals = [np.asarray(getattr(x, q)) for x in lv]
        with np.errstate(divide="ignore", invalid="ignore"):  # two levels may agree exactly
            orders[q] = observed_orders(vals)
        refs[q] = richardson(vals[-2], vals[-1], order)
        errs[q] = np.array([float(np.max(np.abs(v - refs[q]))) for v in vals])
    status, message = _convergence_status(orders, float(order), ms)
    return ConvergenceStudy(
        scene_name=scene.name or "scene",
        levels=lv,
        times=times,
        coarse=coarse,
        time_unit=scene.time_unit,
        components=tuple(scene.component_names),
        orders=orders,
        richardson=refs,
        errors=errs,
        order=float(order),
        status=status,
        message=message,
    )


def _convergence_status(
    orders: dict[str, np.ndarray], order: float, levels: Sequence[int]
) -> tuple[str, str]:
    """``("ok", "")``, or ``("not converged", what to do)`` when an observed order of the
    finest three levels is not within :data:`ORDER_SLACK` of ``order`` (the class
    docstring of :class:`ConvergenceStudy`)."""
    for q, name in QUANTITIES.items():
        p = float(orders[q][-1])
        if not (math.isfinite(p) and abs(p - order) <= ORDER_SLACK * order):
            ms = "/".join(str(m) for m in levels[-3:])
            return "not converged", (
                f"the observed order of the {name} at m = {ms} is {p:.3g}, not near the "
                f"assumed {order:g}: the levels are not yet in the asymptotic range and the "
                f"Richardson reference is no better than the finest level; add a finer level "
                f"({2 * levels[-1]} cells)"
            )
    return "ok", ""
