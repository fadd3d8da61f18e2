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

Run ``python -m markovmix.solvers.convergence`` to print the table of docs/continuum.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.kernel import validity_bound
from markovmix.engine.march import Observe, layer_average, march
from markovmix.errors import MarkovmixError
from markovmix.measures.observables import parabola_minimum, sigma_mixture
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


@dataclass(frozen=True)
class ConvergenceStudy:
    """Levels and the convergence analysis of their scalar and profile quantities.

    ``orders[q]`` has ``len(levels) - 2`` entries (successive differences);
    ``richardson[q]`` is the extrapolated reference and ``errors[q][k]`` the distance of
    level ``k`` to it (max-norm for ``"profiles"``).
    """

    scene_name: str
    levels: tuple[Level, ...]
    times: tuple[float, ...]
    coarse: int
    time_unit: str
    components: tuple[str, ...] = ()
    orders: dict[str, np.ndarray] = field(default_factory=dict)
    richardson: dict[str, np.ndarray] = field(default_factory=dict)
    errors: dict[str, np.ndarray] = field(default_factory=dict)

    def reference_orders(self, q: str) -> np.ndarray:
        """``log2(e_k / e_{k+1})`` with ``e`` the error against the Richardson reference,
        over the levels but the finest (whose error is the reference's own correction,
        ``|q_finest - q_next|``)."""
        e = np.asarray(self.errors[q])[:-1]
        return np.log2(e[:-1] / e[1:])

    def to_markdown(self) -> str:
        """The tables of docs/continuum.md.

        One table row after another, in the order of the page; splitting it would only
        scatter the table's columns.
        """
        u = self.time_unit
        chain = self.levels[0].model == "chain"
        head = f"| m | dt ({u}) | steps |" if chain else "| m | solver | rhs calls |"
        out = [
            f"{head} optimum time ({u}) | sigma_min | "
            f"err t_opt | err sigma_min | err profiles | run (s) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for k, lv in enumerate(self.levels):
            solver = lv.integrator if lv.scheme == "upwind" else f"{lv.integrator}, {lv.scheme}"
            grid = f"{lv.dt:.6g} | {lv.steps}" if chain else f"{solver} | {lv.nfev}"
            out.append(
                f"| {lv.cells} | {grid} | {lv.optimum_time:.5f} | "
                f"{lv.sigma_min:.6f} | {self.errors['optimum_time'][k]:.2e} | "
                f"{self.errors['sigma_min'][k]:.2e} | {self.errors['profiles'][k]:.2e} | "
                f"{lv.seconds:.2f} |"
            )
        out.append(
            f"| Richardson | | | {float(self.richardson['optimum_time']):.5f} | "
            f"{float(self.richardson['sigma_min']):.6f} | | | | |"
        )
        out += [
            "",
            "Observed order log2(|q_k - q_k+1| / |q_k+1 - q_k+2|):",
            "",
            "| levels | optimum time | sigma_min | profiles |",
            "|---|---|---|---|",
        ]
        for k in range(len(self.levels) - 2):
            ms = "/".join(str(lv.cells) for lv in self.levels[k : k + 3])
            out.append(
                f"| {ms} | {self.orders['optimum_time'][k]:.3f} | "
                f"{self.orders['sigma_min'][k]:.3f} | {self.orders['profiles'][k]:.3f} |"
            )
        out += [
            "",
            "Observed order against the Richardson reference, log2(e_k / e_k+1):",
            "",
            "| levels | optimum time | sigma_min | profiles |",
            "|---|---|---|---|",
        ]
        ref_orders = {
            q: self.reference_orders(q) for q in ("optimum_time", "sigma_min", "profiles")
        }
        for k in range(len(self.levels) - 2):
            ms = "/".join(str(lv.cells) for lv in self.levels[k : k + 2])
            out.append(
                f"| {ms} | {ref_orders['optimum_time'][k]:.3f} | "
                f"{ref_orders['sigma_min'][k]:.3f} | {ref_orders['profiles'][k]:.3f} |"
            )
        out += [
            "",
            "Richardson reference profiles (coarse-cell averages, cells 1.. from the top):",
            "",
        ]
        names = self.components
        out += [
            "| t ("
            + u
            + ") | component | "
            + " | ".join(str(j + 1) for j in range(self.coarse))
            + " |",
            "|---|---|" + "---|" * self.coarse,
        ]
        ref = np.asarray(self.richardson["profiles"])
        for i, t in enumerate(self.times):
            for a, name in enumerate(names):
                out.append(
                    f"| {t:g} | {name} | " + " | ".join(f"{x:.4f}" for x in ref[i, a]) + " |"
                )
        return "\n".join(out)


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
        raise MarkovmixError(
            f"level m = {m} is not a multiple of the {coarse} coarse layers, which the "
            "chain observes by whole cells; give a multiple, or use the continuous model "
            "(run_continuous_level), which takes any m"
        )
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


def convergence_study(
    scene: PhysicalScene | None = None,
    levels: Sequence[int] = (7, 14, 28, 56),
    *,
    times: Sequence[float] = (1.0, 2.0, 5.0, 10.0),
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

    Long only by its argument checks and the study's fields; each level is one call of
    :func:`run_level` or :func:`run_continuous_level`.

    Parameters
    ----------
    scene : physical scene; default :func:`~markovmix.scene.physical.paper_experiment`
    levels : cells per level, successive ratios 2; multiples of ``coarse`` for the chain
        (any for the continuous model)
    times : profile times (transition times of every level)
    coarse : observation grid (default ``scene.cells``)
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
    from markovmix.solvers.continuous import check_scheme

    check_scheme(scheme)
    if order is None:
        order = 2.0 if scheme == "muscl" else 1.0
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
        isinstance(coarse, bool) or not isinstance(coarse, int) or coarse < 1
    ):
        raise MarkovmixError(f"coarse is {coarse!r}; give the cells of the observation grid >= 1")
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise MarkovmixError(f"times are {list(times)!r}; give profile times > 0")
    if np.unique(t).size != t.size:
        raise MarkovmixError(f"times are {list(times)!r}; give each profile time once")
    if model not in ("chain", "continuous"):
        raise MarkovmixError(f"model is {model!r}; use 'chain' or 'continuous'")
    if scheme != "upwind" and model == "chain":
        raise MarkovmixError(
            f"scheme is {scheme!r} with model 'chain': the chain is its own "
            "scheme (upwind); give model 'continuous' for another scheme"
        )
    scene = paper_experiment(7) if scene is None else scene
    levels = [int(m) for m in levels]
    if len(levels) < 3 or any(b != 2 * a for a, b in zip(levels[:-1], levels[1:])):
        raise MarkovmixError(f"levels {levels}: give at least three, each twice the previous")
    if model == "chain":  # the ODE levels have no time step
        if dt is None:
            dt0 = scene.transition_duration(levels[0])
            dt = lambda m: dt0 * (levels[0] / m) ** 2  # noqa: E731
        lv = tuple(
            run_level(scene, m, dt=dt(m), times=times, coarse=coarse, backend=backend)
            for m in levels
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
            for m in levels
        )
    study = ConvergenceStudy(
        scene_name=scene.name or "scene",
        levels=lv,
        times=tuple(times),
        coarse=scene.cells if coarse is None else coarse,
        time_unit=scene.time_unit,
        components=tuple(scene.component_names),
    )
    for q in ("optimum_time", "sigma_min", "profiles"):
        vals = [np.asarray(getattr(x, q)) for x in lv]
        study.orders[q] = observed_orders(vals)
        ref = richardson(vals[-2], vals[-1], order)
        study.richardson[q] = ref
        study.errors[q] = np.array([float(np.max(np.abs(v - ref))) for v in vals])
    return study


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m markovmix.solvers.convergence [--levels 7 14 28 56 112]
    [--model continuous]``: print the tables."""
    p = argparse.ArgumentParser(
        prog="python -m markovmix.solvers.convergence",
        description="Convergence study of the paper's experiment.",
    )
    p.add_argument("--levels", type=int, nargs="+", default=[7, 14, 28, 56, 112])
    p.add_argument("--times", type=float, nargs="+", default=[1.0, 2.0, 5.0, 10.0])
    p.add_argument(
        "--model",
        default="chain",
        choices=("chain", "continuous"),
        help="the chain (default) or the continuous-time limit",
    )
    p.add_argument(
        "--integrator",
        default="BDF",
        choices=("BDF", "Radau", "LSODA"),
        help="the ODE solver of --model continuous (default BDF)",
    )
    p.add_argument("--rtol", type=float, default=1e-9, help="ODE relative tolerance")
    p.add_argument("--atol", type=float, default=1e-11, help="ODE absolute tolerance")
    p.add_argument(
        "--scheme",
        default="upwind",
        choices=("upwind", "muscl"),
        help="finite-volume scheme of --model continuous; muscl is second order, so "
        "its Richardson reference assumes order 2",
    )
    args = p.parse_args(argv)
    try:
        study = convergence_study(
            levels=args.levels,
            times=args.times,
            model=args.model,
            integrator=args.integrator,
            rtol=args.rtol,
            atol=args.atol,
            scheme=args.scheme,
        )
    except MarkovmixError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(study.to_markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
