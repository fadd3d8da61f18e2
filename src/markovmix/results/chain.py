"""What a run of the chain produced: :class:`Result`.

A result holds the curves and states the engine observed, with the scene's names, units
and geometry; everything else (measures, optima, summaries, exports) is derived from
those on demand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Literal

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import Run
from markovmix.errors import MarkovmixError
from markovmix.measures.lacey import Particles
from markovmix.measures.observables import optimum_details, sigma_mixture
from markovmix.measures.quality import DEFAULT_TOLERANCE, Quality, quality
from markovmix.results.base import ResultBase, json_number, timed
from markovmix.results.export import to_dataframe, to_xarray
from markovmix.scene.compile import Compiled


@dataclass(frozen=True, repr=False)
class Result(ResultBase):
    """What a run of the chain produced (the shape of every result:
    :mod:`markovmix.results.base`).

    Attributes
    ----------
    scene_name, components : the scene's name and its component names
    steps : number of transitions run
    sigma : array (steps+1, N); row ``k`` is after ``k`` transitions (row 0: initial), over
        every cell (of every column of a grid)
    final_state : array (N, m), or (N, m, w) for a grid of ``w`` columns (level from the
        top, column from the feed end)
    states : array (steps+1, N, m) (a grid: (steps+1, N, m, w)) or None (only when asked
        for)
    substeps : substeps per transition (1: the scene's own time step)
    cell_sum_deviation : largest ``|cell sum - 1|`` of the initial state before it was
        normalised (0.0: it was exact)
    transition_duration, time_unit : physical time of one transition, if the scene gives it
    means : array (N,), each component's mean fraction over the cells (constant in time:
        the chain conserves every component's volume), or (steps+1, N) where a flow changes
        it; None: taken from ``final_state``
    depth : array (m,), the depth of each cell's centre below the top of the bed, when the
        scene gives its height (a physical scene); else None
    length_unit : the unit of ``depth``, or None
    backend : the engine's backend that ran ("numpy" or "numba")
    notes : what a user should know about how the run was made
    settled : with ``steps="auto"``, whether the state settled within the run
    status, message : ``"ok"``, or ``"not settled"`` (``steps="auto"`` gave up) and what to do
    columns : ``w``, the grid's columns (1: the chain)
    outflow : array (steps, N) or None: with flow, row ``k`` is the composition of what the
        last column discharged in transition ``k + 1`` (docs/continuous.md)
    position : array (w,) or None: the axial position of each column's centre from the feed
        end, when the scene gives its length (a physical scene), in ``length_unit``
    peclet : the axial Peclet number ``u L / D_ax`` of a physical scene with flow, or None
    stages : with a schedule, each stage as ``{kind: "run" | "invert", start, end}`` and the
        fields it changes (transitions ``start + 1 .. end``; an inversion has
        ``start == end``: it acts on the state after ``start`` transitions); else None
    """

    kind = "chain run"

    scene_name: str
    components: tuple[str, ...]
    steps: int
    sigma: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None = None
    substeps: int = 1
    cell_sum_deviation: float = 0.0
    transition_duration: float | None = None
    time_unit: str = "s"
    notes: tuple[str, ...] = field(default_factory=tuple)
    backend: Backend = "numpy"
    means: np.ndarray | None = None
    depth: np.ndarray | None = None
    length_unit: str | None = None
    settled: bool = False
    status: str = "ok"
    message: str = ""
    columns: int = 1
    outflow: np.ndarray | None = None
    position: np.ndarray | None = None
    peclet: float | None = None
    stages: tuple[dict[str, Any], ...] | None = None

    @cached_property
    def sigma_mixture(self) -> np.ndarray:
        """The whole mixture's sigma at every step, array (steps+1,): ``sqrt(mean_a sigma_a^2)``
        (:func:`~markovmix.measures.observables.sigma_mixture`), made when first read: a
        loop of small runs that reads only the final state need not pay for it."""
        return sigma_mixture(self.sigma)

    def with_settling(self, settled: bool, note: str) -> Result:
        """This result as the run of ``steps="auto"``: ``settled`` and how it was decided."""
        if settled:
            return replace(self, settled=True, notes=self.notes + (note,))
        return replace(
            self,
            settled=False,
            notes=self.notes + (note,),
            status="not settled",
            message=f"the state had not settled after {self.steps} transitions; the curves "
            "may still change after the run: give a number of steps",
        )

    @property
    def cells(self) -> int:
        """The levels ``m`` of every column (the cells of a chain)."""
        return int(self.final_state.shape[1])

    @property
    def mean_fractions(self) -> np.ndarray:
        """Each component's mean fraction ``p_a`` over every cell: array (N,), or
        (steps+1, N) where a flow changes it."""
        if self.means is not None:
            return np.asarray(self.means, dtype=float)
        S = np.asarray(self.final_state, dtype=float)
        return S.reshape(S.shape[0], -1).mean(axis=1)

    @property
    def outflow_time(self) -> np.ndarray | None:
        """The time (or, without a transition duration, the transition) of each row of
        :attr:`outflow`: transition ``k + 1`` for row ``k``."""
        if self.outflow is None:
            return None
        k = np.arange(1, self.steps + 1, dtype=float)
        return k if self.transition_duration is None else k * self.transition_duration

    def outflow_rsd(self, start: int | None = None, end: int | None = None) -> dict[str, float]:
        """The relative standard deviation of each component's outflow composition over the
        transitions ``start + 1 .. end`` (rows ``start .. end - 1`` of :attr:`outflow`):
        ``std_k x_a(k) / mean_k x_a(k)``, what an on-line probe at the outlet measures.

        ``start`` defaults to half the run (after the start-up), ``end`` to its end.

        Raises
        ------
        MarkovmixError
            The scene has no flow, or the window is empty.
        """
        if self.outflow is None:
            raise MarkovmixError(
                "this run has no outflow: give the scene a flow (docs/continuous.md)"
            )
        k0 = self.steps // 2 if start is None else int(start)
        k1 = self.steps if end is None else int(end)
        if not 0 <= k0 < k1 <= self.steps:
            raise MarkovmixError(
                f"the outflow window {k0}..{k1} is not inside the run's {self.steps} "
                "transitions; give 0 <= start < end <= steps"
            )
        x = np.asarray(self.outflow[k0:k1], dtype=float)
        mean = x.mean(axis=0)
        sd = x.std(axis=0)
        return {
            n: float(sd[a] / mean[a]) if mean[a] > 0 else 0.0 for a, n in enumerate(self.components)
        }

    def measure(
        self,
        name: str = "sigma",
        *,
        tolerance: float = DEFAULT_TOLERANCE,
        spec: Mapping[str, float] | None = None,
        weights: Mapping[str, float] | None = None,
        particles: Particles = None,
    ) -> Quality:
        """The run seen through a measure of mixing quality, with its optima.

        Parameters
        ----------
        name : ``"sigma"`` (the default, the paper's), ``"rsd"``, ``"intensity"``
            (Danckwerts) or ``"lacey"``; see
            :func:`markovmix.measures.observables.measure_components`
        tolerance : relative width of the window around each optimum (default 5 %)
        spec : thresholds by component name on this measure; the result then has the
            windows in which all specified components meet them and the minimax compromise
        weights : without ``spec``, weights by component name for a weighted compromise
            (components not named weigh 0)
        particles : with ``"lacey"``, what a sample (a cell) holds, for the random-mixture
            variance (:mod:`markovmix.measures.lacey`): a number of particles per cell of
            one size (> 1); ``{name: n}``, per component the particles of it alone that
            fill a cell; or a :class:`~markovmix.measures.lacey.Sample` (the cell's volume
            or mass and each component's particle diameter and density). None: random
            variance 0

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
            transition_duration=self.transition_duration,
            time_unit=self.time_unit,
            settled=self.settled,
        )

    @property
    def optimum_mixture(self) -> int:
        """Transitions after which the whole mixture is most homogeneous (min sigma; the
        first one on ties, see :func:`markovmix.measures.observables.optimum_details`)."""
        return int(optimum_details(self.sigma_mixture)["global"])

    @property
    def optimum_components(self) -> dict[str, int]:
        """Per component: transitions after which its own sigma is smallest."""
        return {
            n: int(optimum_details(self.sigma[:, a])["global"])
            for a, n in enumerate(self.components)
        }

    @property
    def optimum(self) -> dict[str, Any]:
        """The optima on sigma in transitions, ``{"mixture": k, "components": {name: k}}``."""
        return {"mixture": self.optimum_mixture, "components": self.optimum_components}

    @property
    def optimum_time(self) -> dict[str, Any] | None:
        """:attr:`optimum` in time units (``None`` without a transition duration)."""
        return timed(self.optimum, self.transition_duration)

    #: How :attr:`optimum_time` is found (:data:`markovmix.results.base.OPTIMUM_METHODS`).
    optimum_method = "transition"

    @property
    def time(self) -> np.ndarray | None:
        """Physical time of rows 0..steps, or None when the scene has no transition duration."""
        if self.transition_duration is None:
            return None
        return np.arange(self.steps + 1) * self.transition_duration

    def step_at(self, t: float) -> int:
        """The transition nearest to time ``t`` (in ``time_unit``; a transition number when
        the scene has no transition duration).

        Raises
        ------
        MarkovmixError
            ``t`` is not a finite number in ``[0, steps]`` transitions.
        """
        dt = 1.0 if self.transition_duration is None else self.transition_duration
        k = round(t / dt) if math.isfinite(t) else -1
        if not 0 <= k <= self.steps:
            unit = "transitions" if self.transition_duration is None else self.time_unit
            raise MarkovmixError(
                f"time {t!r} is outside the run (0 to {self.steps * dt:g} "
                f"{unit}); give a time inside it or run longer"
            )
        return int(k)

    def to_dict(self, quality: Quality | None = None) -> dict[str, Any]:
        """JSON-ready dict with the keys of ``markovmix run --output`` (the shared keys of
        :class:`~markovmix.results.base.ResultBase`, then the run's); ``quality``
        (default: ``self.measure()``, sigma) adds ``measure``, ``measure_values``,
        ``measure_mixture``, ``optimum_details`` and, with a spec or weights, the windows
        and the compromise; ``optimum`` is on that measure."""
        return self._compose(self._own_dict(quality))

    def _own_dict(self, quality: Quality | None = None) -> dict[str, Any]:
        q = self.measure() if quality is None else quality
        out: dict[str, Any] = {
            "steps": self.steps,
            "sigma": self.sigma.tolist(),
            "sigma_mixture": self.sigma_mixture.tolist(),
            "final_state": self.final_state.tolist(),
            "backend": self.backend,
        }
        out.update(q.to_dict())
        if self.states is not None:
            out["states"] = self.states.tolist()
        if self.substeps != 1:
            out["substeps"] = self.substeps
        if self.cell_sum_deviation:
            out["cell_sum_deviation"] = self.cell_sum_deviation
        if self.transition_duration is not None:
            out["transition_duration"] = self.transition_duration
            out["time_unit"] = self.time_unit
        if self.depth is not None:
            out["depth"] = self.depth.tolist()
            out["length_unit"] = self.length_unit
        if self.columns > 1 or self.outflow is not None:
            out["columns"] = self.columns
        if self.position is not None:
            out["position"] = self.position.tolist()
            out["length_unit"] = self.length_unit
        if self.outflow is not None:
            out["outflow"] = self.outflow.tolist()
            out["outflow_rsd"] = self.outflow_rsd()
            if self.peclet is not None:
                out["peclet"] = json_number(self.peclet)  # infinite without dispersion
        if self.stages is not None:
            out["stages"] = [dict(st) for st in self.stages]
        if self.notes or q.notes:
            out["notes"] = list(self.notes + q.notes)
        return out

    def to_dataframe(self, what: Literal["sigma", "states"] = "sigma") -> Any:
        """pandas DataFrame of the sigma curves or (``what="states"``) the tidy state
        table; pandas is imported only here (see :func:`markovmix.results.export.to_dataframe`)."""
        return to_dataframe(self, what)

    def to_xarray(self) -> Any:
        """xarray Dataset of the result; xarray is imported only here
        (see :func:`markovmix.results.export.to_xarray`)."""
        return to_xarray(self)

    def _header(self) -> str:
        grid = (
            f"{self.cells} levels x {self.columns} columns"
            if self.columns > 1
            else (f"{self.cells} cells")
        )
        flow = ", with flow" if self.outflow is not None else ""
        return (
            f"scene {self.scene_name}: {len(self.components)} components, "
            f"{grid}{flow}, {self.steps} transitions"
        )

    def summary(self, quality: Quality | None = None) -> str:
        """A few lines for a human: on ``quality``'s measure (default: sigma), the optimum
        of the whole mixture and of each component, the first local optimum where it
        differs, the window within the tolerance, a spec and its compromise, and notes."""
        q = self.measure() if quality is None else quality
        return self._summarize(self._stage_lines() + q.lines() + self._flow_lines())

    def _lines(self) -> list[str]:
        return self._stage_lines() + self.measure().lines() + self._flow_lines()

    def _stage_lines(self) -> list[str]:
        """The schedule, one stage per phrase, when the scene has one."""
        if self.stages is None:
            return []
        phrases = []
        for st in self.stages:
            if st["kind"] == "invert":
                phrases.append(f"invert after {st['start']}")
                continue
            what = stage_changes(st)
            phrases.append(f"{st['start'] + 1}-{st['end']}" + (f" with {what}" if what else ""))
        return ["  schedule: " + "; ".join(phrases)]

    def _flow_lines(self) -> list[str]:
        """The outflow's composition and RSD after the start-up, with flow."""
        if self.outflow is None:
            return []
        k0 = self.steps // 2
        rsd = self.outflow_rsd()
        last = self.outflow[-1] if self.steps else np.zeros(len(self.components))
        comp = ", ".join(f"{n} {x:.4g}" for n, x in zip(self.components, last))
        spread = ", ".join(f"{n} {x:.3g}" for n, x in rsd.items())
        lines = [
            f"  outflow at the end: {comp}",
            f"  outflow RSD over transitions {k0 + 1}-{self.steps}: {spread}",
        ]
        if self.peclet is not None:
            lines.append(
                f"  axial Peclet number of the cell model, w f / (d_h + f (1 - f)/2): "
                f"{self.peclet:.4g}"
            )
        return lines

    def __repr__(self) -> str:
        return (
            f"<Result {self.scene_name!r}: {len(self.components)} components, "
            f"{self.cells} cells, {self.steps} transitions, "
            f"optimum {self.optimum_mixture}>"
        )

    def _repr_html_(self) -> str:
        import html

        notes = "".join(f"<br>note: {html.escape(n)}" for n in self.notes)
        return f"<p><b>{html.escape(self._header())}</b>{notes}</p>" + self.measure()._repr_html_()


def rule_notes(rules: Any) -> list[str]:
    """The note of each exchange rule other than the paper's (whose results say nothing new)."""
    return [
        f"{r} exchange rule, not the paper's proportional fill (docs/model.md)"
        for r in sorted(set(rules))
        if r != "proportional"
    ]


def stage_changes(stage: dict[str, Any]) -> str:
    """What a stage of ``Result.stages`` changes, for a human: ``"dispersion 0.1, flow feed
    fine 0.5 coarse 0.5"`` (a rate matrix as ``segregation_rates changed``)."""

    def text(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (int, str)):
            return str(v)
        if isinstance(v, dict):
            return " ".join(f"{k} {text(x)}" for k, x in v.items())
        return "changed"

    return ", ".join(
        f"{k} {text(v)}" for k, v in stage.items() if k not in ("kind", "start", "end")
    )


def result_of(c: Compiled, steps: int, run: Run, i: int) -> Result:
    """The :class:`Result` of member ``i`` of a march of compiled scenes, ``c`` its scene.

    Long by the fields of a result, each taken from the scene or the run, and the notes.
    """
    notes = []
    # a decimal file such as 0.1 + 0.2 + 0.7 misses 1 by an ulp or two: rescaled, recorded in
    # Result.cell_sum_deviation, but not worth a note
    if c.cell_sum_deviation > _ULPS:
        notes.append(
            f"initial state normalised: cells summed to 1 within {c.cell_sum_deviation:.3g} "
            "and were rescaled"
        )
    n = run.substeps
    if n != 1:
        notes.append(f"{n} substeps per transition with d/{n} and rates/{n}")
    if c.rule != "proportional":
        notes.extend(rule_notes([c.rule]))
    notes.extend(run.notes)
    assert run.sigma is not None
    sig = run.sigma[:, i]
    m = c.cells
    grid = c.state.ndim == 3
    final = run.final[i]
    states = None if run.states is None else run.states[:, i]
    if grid:  # the engine's (w, N, m) to the user's (N, m, w)
        final = final.transpose(1, 2, 0)
        states = None if states is None else states.transpose(0, 2, 3, 1)
    flow = c.flow
    if run.means is not None:
        means = run.means[:, i]
    else:  # without flow each component keeps its volume: the initial means are the means
        means = c.means.copy()
    return Result(
        scene_name=c.name,
        components=c.names,
        steps=steps,
        sigma=sig,
        final_state=final,
        states=states,
        substeps=n,
        cell_sum_deviation=c.cell_sum_deviation,
        transition_duration=c.transition_duration,
        time_unit=c.time_unit,
        notes=tuple(notes),
        backend=run.backend,
        means=means,
        depth=None if c.height is None else (np.arange(m) + 0.5) * (c.height / m),
        length_unit=c.length_unit,
        columns=c.columns,
        outflow=None if run.outflow is None else run.outflow[:, i],
        position=None
        if c.length is None
        else (np.arange(c.columns) + 0.5) * (c.length / c.columns),
        peclet=None if flow is None else _peclet(c.columns, flow.throughput, c.lateral),
        stages=None if c.schedule is None else tuple(st.describe() for st in c.schedule),
    )


#: A few ulps of 1: a cell sum that far from 1 is rounding, not worth a note.
_ULPS = 8 * float(np.finfo(float).eps)


def _peclet(w: int, f: float, dh: float) -> float:
    """The axial Peclet number of the cell model, ``w f / (d_h + f (1 - f) / 2)``: the lateral
    exchange's dispersion plus the upwind transport's numerical one (docs/continuous.md)."""
    D = dh + f * (1 - f) / 2
    return math.inf if D == 0 else w * f / D
