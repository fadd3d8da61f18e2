"""What a fit found: one shape for both fits, :class:`FitResultBase`, and the two kinds.

Every fit minimises ``S(x) = sum_i r_i^2``, ``r_i = (model_i(x) - f_i) / s_i`` (``s_i``
the data's ``sd``, or 1), and reports what :class:`FitResultBase` holds: the values, the
linearised uncertainties from the Jacobian ``J`` of the residuals at the solution
(``cov = s^2 (J^T J)^-1``, ``s^2 = 1`` with ``sd``, ``s^2 = S / (n - p)`` without;
standard errors ``sqrt(diag cov)``, correlations ``cov_ij / sqrt(cov_ii cov_jj)``), the
residual norm ``sqrt(S)``, the box and how the search ended. The chain fit
(:class:`FitResult`) adds its fitted chain scene and the model's predictions; the physical
fit (:class:`PhysicalFitResult`) adds units, interval estimates, the optimum mixing time
and one fitted scene per experiment.

Every fit reports ``S`` and ``S / dof`` (``chi2`` and ``chi2_per_dof``; with ``sd`` the
chi2 of the data's noise, without it the plain sum of squares and the estimated scatter
``s^2``) and, with ``sd``, the tail probability ``P(chi2_dof >= S)``.

The status (:mod:`markovmix.results.base`):

- ``"not converged"``: the optimiser stopped before its convergence test held (out of
  evaluations);
- ``"poor fit"``: with ``sd``, the residuals are larger than the ``sd`` allow: ``P(chi2_{n-p}
  >= S) < POOR_FIT_P`` (:func:`fit_status`), which is the same as ``S / dof`` above
  :func:`poor_fit_limit` (about 3 at 10 dof, 1.3 at 250: one rule, stated both ways). The
  message names the likely causes, those of the fit's kind first
  (:meth:`FitResultBase._poor_fit_causes`). Without ``sd`` the scatter is estimated from
  the residuals, so no such test exists;
- ``"ok"`` otherwise, with the optimiser's own message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from markovmix.fitting.data import DepthMeasurements, Measurements
from markovmix.fitting.parameters import RATE_NAME
from markovmix.results.base import ResultBase, json_number
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

#: A weighted fit whose chi2 is less likely than this under the data's ``sd`` is a poor fit.
POOR_FIT_P = 1e-3


def chi2_probability(ss: float, dof: int) -> float:
    """``P(chi2_dof >= ss)``, the tail probability of a weighted fit's sum of squares."""
    from scipy import stats  # the statistics only when a fit is judged

    return float(stats.chi2.sf(ss, dof))


def poor_fit_limit(dof: int) -> float:
    """The largest ``S / dof`` of a fit that is not poor: ``chi2_dof^-1(1 - POOR_FIT_P) /
    dof`` (10.8 at 1 dof, 2.96 at 10, 1.33 at 214, 1.10 at 2000)."""
    from scipy import stats

    return float(stats.chi2.isf(POOR_FIT_P, dof) / dof)


#: The causes every poor fit may have, after those of its kind.
GENERIC_CAUSES = (
    "the sd understate the scatter (check the sd column; without one the scatter is "
    "estimated from the residuals)",
)


def fit_status(
    success: bool,
    solver_message: str,
    nfev: int,
    weighted: bool,
    ss: float,
    dof: int,
    causes: Sequence[str] = (),
) -> tuple[str, str]:
    """The status of a fit and its message (module docstring).

    ``"not converged"`` when the optimiser did not succeed; ``"poor fit"`` when the data
    give ``sd`` and the sum of squares ``ss`` is in the upper tail of ``chi2_dof`` with
    probability below :data:`POOR_FIT_P`, i.e. ``ss / dof > poor_fit_limit(dof)``, with
    the likely ``causes`` (then :data:`GENERIC_CAUSES`); else ``"ok"`` with the
    optimiser's message.
    """
    if not success:
        return "not converged", (
            f"the search stopped before it converged ({solver_message}, {nfev} "
            "evaluations); allow more evaluations (max_nfev) or start nearer the optimum"
        )
    if weighted and dof > 0 and math.isfinite(ss):
        p = chi2_probability(ss, dof)
        if p < POOR_FIT_P:
            listed = "; ".join(f"({k}) {c}" for k, c in enumerate((*causes, *GENERIC_CAUSES), 1))
            return "poor fit", (
                f"chi2 {ss:.6g} on {dof} dof, {ss / dof:.4g} per dof, above the "
                f"{poor_fit_limit(dof):.3g} per dof the data's sd allow (probability {p:.2g} "
                f"< {POOR_FIT_P:g}): the model misses the data by more than their noise, and "
                f"the standard errors, which assume the sd, are too small. Likely causes: "
                f"{listed}"
            )
    return "ok", solver_message


@dataclass(frozen=True, repr=False, kw_only=True)
class FitResultBase(ResultBase):
    """What every fit reports: the values, their linearised uncertainties, the residuals,
    the box and how the search ended (the shape of every result:
    :mod:`markovmix.results.base`).

    Attributes
    ----------
    parameters : {name: fitted value}
    standard_errors : {name: standard error} (``inf`` when not identifiable)
    covariance, correlation : arrays (p, p) in the order of ``parameters``
    residual_norm : ``sqrt(sum r_i^2)`` of the (weighted) residuals at the solution
    residuals : array (n,) of ``r_i``
    residual_variance : ``s^2`` used in the covariance (1.0 when weighted)
    weighted : True when the data gave ``sd`` (cov = (J^T J)^-1), else cov = s^2 (J^T J)^-1
    n_points, dof : number of points and ``n - p``
    bounds : {name: (lo, hi)} the (last) box the optimiser used
    bounds_lowered : names whose upper bound in that box was lowered to keep the model valid
    at_bound : names that ended on a bound (their standard errors assume an interior optimum)
    fixed : free names the fit holds at exactly 0 (a rate whose best value is 0 under the
        proportional rule, :mod:`markovmix.fitting.zero_rates`): in ``parameters`` with 0,
        standard error 0 and zero rows in ``covariance`` (NaN correlations), not counted
        in ``dof``
    scheme : the model's finite-volume scheme ("upwind": the chain's, and its continuum's;
        "muscl")
    discretization : None, or the grid refinement of ``cells="auto"``
        (:mod:`markovmix.fitting.refine`): ``cells``, per-level ``estimates`` and
        ``standard_errors``, the ``extrapolated`` values, their ``error``, the ``order``
        and the ``rule`` that combined them with the statistical intervals
    success, solver_message, nfev : from the optimiser (``nfev``: evaluations)
    data : the measurements (of the first experiment, for a physical fit)
    profiles : array (T, N, m), the fitted model's states at the measured times (also
        ``states``; ``time`` their times, ``final_state`` the last)
    notes : what a user should know about how the fit was made
    status, message : ``"ok"``, ``"not converged"`` or ``"poor fit"`` and what to do
        (:func:`~markovmix.fitting.result.fit_status`; with ``"ok"`` the optimiser's message)
    """

    parameters: dict[str, float]
    standard_errors: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    residual_norm: float
    residuals: np.ndarray
    residual_variance: float
    weighted: bool
    n_points: int
    dof: int
    bounds: dict[str, tuple[float, float]]
    bounds_lowered: tuple[str, ...]
    at_bound: tuple[str, ...]
    success: bool
    solver_message: str
    nfev: int
    data: Measurements | DepthMeasurements
    profiles: np.ndarray
    notes: tuple[str, ...] = field(default_factory=tuple)
    fixed: tuple[str, ...] = ()
    scheme: str = "upwind"
    discretization: dict[str, Any] | None = None

    # -- the shape of every result -------------------------------------------------------

    @property
    def status(self) -> str:  # type: ignore[override]
        return self._status()[0]

    @property
    def message(self) -> str:  # type: ignore[override]
        return self._status()[1]

    def _status(self) -> tuple[str, str]:
        ss = self.residual_norm**2
        return fit_status(
            self.success,
            self.solver_message,
            self.nfev,
            self.weighted,
            ss,
            self.dof,
            self._poor_fit_causes(),
        )

    def _poor_fit_causes(self) -> list[str]:
        """What may make this fit poor, most likely first (each kind adds its own)."""
        return []

    def _rule_causes(self, rule: str, rates: Sequence[str]) -> list[str]:
        """The causes a rule gives: a rate whose truth is 0 (proportional) and the rule."""
        out = []
        if rule == "proportional":
            tried = (
                f" ({', '.join(self.fixed)} held at 0 after the comparison in the notes)"
                if self.fixed
                else ""
            )
            out.append(
                "a rate whose truth is zero: under the proportional rule the model jumps "
                "where a rate into a component leaves 0 (docs/numerics.md, section 5); a "
                "free rate that ends at 0 is refitted held at 0" + tried + ", but a rate "
                f"fixed in the scene, or one of {', '.join(rates) or 'the rates'} ended "
                "above 0 by the jump, may need to be 0"
            )
        other = "pairwise" if rule == "proportional" else "proportional"
        out.append(f"the wrong exchange rule: the scene's is {rule!r}; try {other!r}")
        return out

    @property
    def chi2_per_dof(self) -> float:
        """``S / dof`` (with ``sd`` chi2 per degree of freedom, 1 for a model within the
        noise; without, the estimated scatter ``s^2``); NaN without dof."""
        return self.residual_norm**2 / self.dof if self.dof > 0 else math.nan

    @property
    def states(self) -> np.ndarray:
        """The fitted model's states at the measured times, ``(T, N, m)`` (``profiles``)."""
        return self.profiles

    @property
    def final_state(self) -> np.ndarray | None:
        """The fitted model's state at the last measured time, ``(N, m)``."""
        return self.profiles[-1] if len(self.profiles) else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the shared keys of :class:`~markovmix.results.base.ResultBase`
        (but ``scene`` is the fitted scene itself, a fit's answer), then ``parameters``,
        ``standard_errors``, ``residual_norm``, ``correlation`` and the rest of the fit;
        non-finite numbers (a standard error of a non-identifiable parameter) are
        ``null``."""
        out = self._compose(self._own_dict())
        out.setdefault("notes", [])  # a fit's JSON lists its notes, even when there are none
        return out

    # -- the parts both kinds share --------------------------------------------------------

    def _fit_dict(self) -> dict[str, Any]:
        """The keys of :meth:`to_dict` every fit has."""
        names = list(self.parameters)
        ss = float(self.residual_norm**2)
        judged = self.weighted and self.dof > 0 and math.isfinite(ss)
        return {
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "standard_errors": {k: json_number(v) for k, v in self.standard_errors.items()},
            "residual_norm": float(self.residual_norm),
            "chi2": ss,
            "chi2_per_dof": json_number(self.chi2_per_dof),
            "chi2_probability": chi2_probability(ss, self.dof) if judged else None,
            "poor_fit_limit": poor_fit_limit(self.dof) if judged else None,
            "fixed": list(self.fixed),
            "scheme": self.scheme,
            "discretization": self.discretization,
            "correlation": {
                "names": names,
                "matrix": [[json_number(x) for x in row] for row in self.correlation],
            },
            "weighted": self.weighted,
            "residual_variance": float(self.residual_variance),
            "n_points": self.n_points,
            "dof": self.dof,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "bounds_lowered": list(self.bounds_lowered),
            "at_bound": list(self.at_bound),
            "success": self.success,
            "solver_message": self.solver_message,
            "nfev": self.nfev,
            "notes": list(self.notes),
        }

    def _free_count(self) -> str:
        held = f" ({len(self.fixed)} held at 0)" if self.fixed else ""
        return f"{len(self.parameters)} free parameter(s){held}"

    def _weighting(self) -> str:
        return "weighted by the data's sd" if self.weighted else "unweighted (no sd column)"

    def _residual_lines(self) -> list[str]:
        """The residual norm, the estimated scatter (without ``sd``) and the correlations."""
        chi = "chi2" if self.weighted else "sum of squares"
        ss = self.residual_norm**2
        lines = [
            f"  residual norm {self.residual_norm:.6g} ({chi} {ss:.6g}, "
            f"{self.dof} dof, per dof {ss / max(self.dof, 1):.4g})"
        ]
        if self.weighted and self.dof > 0 and math.isfinite(ss):
            lines.append(
                f"  against the sd: P(chi2_{self.dof} >= {ss:.6g}) = "
                f"{chi2_probability(ss, self.dof):.2g} (a poor fit below {POOR_FIT_P:g}, "
                f"i.e. above {poor_fit_limit(self.dof):.3g} per dof)"
            )
        if not self.weighted and self.dof > 0:
            lines.append(
                f"  estimated scatter of a point s = {math.sqrt(self.residual_variance):.4g} "
                "(used for the standard errors)"
            )
        pn = list(self.parameters)
        free = [i for i, n in enumerate(pn) if n not in self.fixed]
        if len(free) > 1:
            lines.append("  correlations:")
            lines.extend(
                f"    {pn[i]} / {pn[j]}: {self.correlation[i, j]:+.2f}"
                for k, i in enumerate(free)
                for j in free[k + 1 :]
            )
        return lines

    def _fixed_line(self, name: str, label: str, unit: str = "") -> str:
        return f"  {label} = 0{' ' + unit if unit else ''}  [held at 0: see the notes]"

    def _converged_line(self) -> str:
        return (
            f"  {'converged' if self.success else 'NOT converged'}: {self.solver_message} "
            f"({self.nfev} evaluations)"
        )


@dataclass(frozen=True, repr=False, kw_only=True)
class FitResult(FitResultBase):
    """What :func:`~markovmix.fitting.chain.fit` found (the fields every fit has:
    :class:`~markovmix.fitting.result.FitResultBase`).

    Attributes
    ----------
    predicted : array (n,) model fractions at the measured points
    scene : the fitted :class:`Scene` (valid; ``scene.to_json()`` writes it)
    initial : the scene fitted from
    data : the measurements
    profile_steps : the measured steps, at which ``profiles`` (``states``) are the model's
        states (K, N, m) at the fitted values; ``time`` is ``profile_steps`` times the
        scene's transition duration (None without one)
    """

    kind = "fit"

    predicted: np.ndarray
    scene: Scene
    initial: Scene
    data: Measurements
    profile_steps: np.ndarray

    @property
    def scene_name(self) -> str:  # type: ignore[override]
        return self.scene.name or "scene"

    @property
    def components(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(self.scene.component_names)

    @property
    def time(self) -> np.ndarray | None:
        """The measured steps in time units, or None without a transition duration."""
        dt = self.scene.transition_duration
        return None if dt is None else self.profile_steps * dt

    def _own_dict(self) -> dict[str, Any]:
        out = self._fit_dict()
        out["scene"] = self.scene.model_dump(mode="json", exclude_none=True, exclude_defaults=True)
        out["data"] = self.data.source
        return out

    def _header(self) -> str:
        ks = self.profile_steps
        dt = self.scene.transition_duration
        span = (
            f", t = {ks[0] * dt:g}..{ks[-1] * dt:g} {self.scene.time_unit}"
            if dt is not None
            else f", steps {ks[0]}..{ks[-1]}"
        )
        return (
            f"fit of {self.scene_name} to {self.data.source}: {self.n_points} points at "
            f"{len(ks)} measured step(s){span}, {self._free_count()}, "
            f"{self._weighting()}"
        )

    def _lines(self) -> list[str]:
        names = self.scene.component_names
        lines = []
        for name, v in self.parameters.items():
            label = name
            mt = RATE_NAME.match(name)
            if mt:
                label += f" ({names[int(mt.group(1))]} into {names[int(mt.group(2))]})"
            if name in self.fixed:
                lines.append(self._fixed_line(name, label))
                continue
            flag = "  [at bound]" if name in self.at_bound else ""
            lines.append(f"  {label} = {v:.6g} +- {self.standard_errors[name]:#.2g}{flag}")
        if not self.parameters:
            lines.append("  nothing free: the scene is evaluated as it is")
        lines += self._residual_lines()
        if self.parameters:
            lines.append(self._converged_line())
        return lines

    def _poor_fit_causes(self) -> list[str]:
        rates = [n for n in self.parameters if RATE_NAME.match(n) and n not in self.fixed]
        return self._rule_causes(self.scene.rule, rates) + [
            "the chain's own resolution: its cells and transition duration are part of "
            "the model (a physical scene fitted with cells 'auto' takes them out)"
        ]


@dataclass(frozen=True, repr=False, kw_only=True)
class PhysicalFitResult(FitResultBase):
    """What :func:`~markovmix.fitting.physical.fit_physical` found, in the scene's physical
    units (the fields every fit has: :class:`~markovmix.fitting.result.FitResultBase`).

    Attributes
    ----------
    intervals : {name: (low, high)} profile-likelihood 95 % intervals (a bound of the box
        where the profile does not rise far enough inside it, see ``open_intervals``)
    linear_intervals : {name: (x - z se, x + z se)}, z = 1.96 (with sd) or Student t
    open_intervals : names whose profile interval reaches the box
    units : {name: unit}
    optimum_time : ``{"mixture": t, "interval": [t0, t1], "method": how}``, the optimum
        mixing time of the first experiment's scene and its 95 % interval
        (:mod:`markovmix.fitting.optimum`; ``optimum_method`` is ``"smoothed"``)
    model, cells : the model ("chain" or "continuous") and its cells (None: each scene's)
    scenes : the fitted physical scenes, one per experiment (``scenes[0]`` is ``scene``)
    experiments : per experiment: scene name, data source, points, residual norm,
        dt and time handling
    data : the first experiment's measurements
    profile_times : its measured times, at which ``profiles`` (``states``) are the fitted
        model's states (T, N, m)
    nfev : parameter sets evaluated per experiment (the fit, its Jacobians, the profiles)
    """

    kind = "physical fit"
    #: How :attr:`optimum_time` is found (:data:`markovmix.results.base.OPTIMUM_METHODS`).
    optimum_method = "smoothed"

    intervals: dict[str, tuple[float, float]]
    linear_intervals: dict[str, tuple[float, float]]
    open_intervals: tuple[str, ...]
    units: dict[str, str]
    optimum_time: dict[str, Any]
    model: str
    cells: int
    scenes: tuple[PhysicalScene, ...]
    experiments: tuple[dict[str, Any], ...]
    data: DepthMeasurements
    profile_times: np.ndarray

    @property
    def scene(self) -> PhysicalScene:
        """The first experiment's fitted scene."""
        return self.scenes[0]

    @property
    def scene_name(self) -> str:  # type: ignore[override]
        return self.scene.name or "scene"

    @property
    def components(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(self.scene.component_names)

    @property
    def time(self) -> np.ndarray:
        """The first experiment's measured times (``profile_times``)."""
        return self.profile_times

    def _own_dict(self) -> dict[str, Any]:
        def pair(v: tuple[float, float]) -> list[float | None]:
            return [json_number(v[0]), json_number(v[1])]

        out = self._fit_dict()
        out.update(
            intervals={k: pair(v) for k, v in self.intervals.items()},
            interval_method="profile likelihood",
            linear_intervals={k: pair(v) for k, v in self.linear_intervals.items()},
            open_intervals=list(self.open_intervals),
            units=dict(self.units),
            optimum_time={
                k: json_number(v)
                if isinstance(v, float)
                else [json_number(x) for x in v]
                if isinstance(v, list)
                else v
                for k, v in self.optimum_time.items()
            },
            optimum_method=self.optimum_method,
            scene=self.scene.model_dump(mode="json", exclude_none=True),
            scenes=[s.model_dump(mode="json", exclude_none=True) for s in self.scenes],
            model=self.model,
            cells=self.cells,
            experiments=[dict(e) for e in self.experiments],
            data=[e["data"] for e in self.experiments],
        )
        return out

    def _header(self) -> str:
        scheme = f", {self.scheme} scheme" if self.model == "continuous" else ""
        dz = self.discretization
        cells = (
            f"cells auto: {', '.join(str(m) for m in dz['cells'])}" if dz else f"{self.cells} cells"
        )
        return (
            f"physical fit ({self.model} model{scheme}, {cells}) of "
            f"{len(self.experiments)} experiment(s), {self.n_points} points, "
            f"{self._free_count()}, {self._weighting()}"
        )

    def _discretization_lines(self) -> list[str]:
        """Per parameter, its estimates at the levels of ``cells="auto"`` and what they
        extrapolate to."""
        dz = self.discretization
        if not dz:
            return []
        order = dz["order"]
        lines = [
            f"  discretization: cells {', '.join(str(m) for m in dz['cells'])}, the "
            f"values above extrapolated (Richardson, formal order {order['formal']}):"
        ]
        for k, est in dz["estimates"].items():
            seq = ", ".join(f"{v:.5g}" for v in est)
            obs = order["observed"].get(k)
            seen = "not observed" if obs is None else f"{obs:.2f}"
            lines.append(
                f"    {k}: {seq} -> {dz['extrapolated'][k]:.5g}, discretization error "
                f"{dz['error'][k]:.2g} (observed order {seen})"
            )
        return lines

    def _poor_fit_causes(self) -> list[str]:
        rates = [n for n in self.parameters if "[" in n and n not in self.fixed]
        out = self._rule_causes(self.scene.rule, rates)
        if self.discretization:
            out.insert(
                1,
                "the discretization: the residuals are those of the finest level, "
                f"{self.cells} cells; if the estimates still change (discretization above) "
                "refine further (more cells in the scene)",
            )
        else:
            out.insert(
                1,
                f"the discretization: the model at {self.cells} cells is not converged in "
                "space (its numerical diffusion is part of the fitted D); fit with cells "
                "'auto'",
            )
        return out

    def _lines(self) -> list[str]:
        """The experiments, the values with both intervals, the residuals, the optimum time
        and how the search ended, one statement per line."""
        lines = [self._experiment_line(e) for e in self.experiments]
        for k, v in self.parameters.items():
            lo, hi = self.intervals[k]
            la, lb = self.linear_intervals[k]
            if k in self.fixed:
                lines.append(self._fixed_line(k, k, self.units[k]))
                lines.append(f"    95 % profile-likelihood [{lo:.5g}, {hi:.5g}]")
                continue
            flag = "  [at bound]" if k in self.at_bound else ""
            opn = " (open: reaches the box)" if k in self.open_intervals else ""
            lines.append(f"  {k} = {v:.6g} +- {self.standard_errors[k]:#.2g} {self.units[k]}{flag}")
            lines.append(
                f"    95 % profile-likelihood [{lo:.5g}, {hi:.5g}]{opn}; linearised "
                f"[{la:.5g}, {lb:.5g}]"
            )
        lines += self._discretization_lines()
        lines += self._residual_lines()
        lines += self._optimum_lines()
        lines.append(self._converged_line())
        return lines

    def _experiment_line(self, e: dict[str, Any]) -> str:
        how = (
            f"dt {e['dt']:.4g} {self.scene.time_unit}, times {e['times']}"
            if e["dt"] is not None
            else "times exact"
        )
        return (
            f"  {e['scene']} / {e['data']}: {e['n_points']} points, residual norm "
            f"{e['residual_norm']:.4g} ({how})"
        )

    def _optimum_lines(self) -> list[str]:
        ot = self.optimum_time
        if ot.get("mixture") is None:
            return []
        iv = ot.get("interval")
        ivs = (
            f", 95 % [{iv[0]:.4g}, {iv[1]:.4g}]"
            if iv and None not in iv and all(math.isfinite(x) for x in iv)
            else ""
        )
        return [
            f"  optimum mixing time of {self.scene.name or 'the first scene'}: "
            f"{ot['mixture']:.4g} {self.scene.time_unit}{ivs} ({ot.get('method', '')})"
        ]
