"""Mixing quality of a run on a chosen measure: optima, their robustness, a specification
and the compromise time.

:meth:`markovmix.results.chain.Result.measure` builds a :class:`Quality` from a result; the
equations are the pure functions of :mod:`markovmix.measures.observables`. Nothing here marches
the chain: every measure follows from the sigma curve and the components' mean
contents, which the chain keeps constant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from markovmix.errors import MarkovmixError
from markovmix.measures.lacey import Particles, Sample, check_particle_form, particle_counts
from markovmix.measures.observables import (
    HIGHER_IS_BETTER,
    MEASURES,
    check_tolerance,
    compromise,
    format_time,
    format_value,
    measure_components,
    measure_mixture,
    optimum_details,
    spec_ratios,
    spec_windows,
    weighted_compromise,
)

#: Default relative tolerance of the window around an optimum (5 %).
DEFAULT_TOLERANCE = 0.05
#: The note of a curve whose optimum is its last step.
AT_END_NOTE = "still improving at the end of the run: run longer"
#: The same case in a run that went on until the state settled (``steps="auto"``).
SETTLED_NOTE = "best at the end: it improves until the state settles (no earlier optimum)"


def check_measure(name: str) -> str:
    """``name`` if it is one of :data:`~markovmix.measures.observables.MEASURES`, else a
    :class:`MarkovmixError` that lists them."""
    if name not in MEASURES:
        raise MarkovmixError(f"measure is {name!r}; use one of {', '.join(MEASURES)}")
    return name


def _check_names(values: Mapping[str, float], components: Sequence[str], option: str) -> None:
    unknown = [n for n in values if n not in components]
    if unknown:
        raise MarkovmixError(
            f"{option}: unknown component(s) {unknown}; the components are {list(components)}"
        )


#: Smallest threshold of a spec: a measure of order 1 over it stays finite.
MIN_THRESHOLD = 1e-300


def check_spec(
    spec: Mapping[str, float], components: Sequence[str], option: str = "spec"
) -> dict[str, float]:
    """Thresholds by component name: known names, finite and ``> 0``."""
    _check_names(spec, components, option)
    if not spec:
        raise MarkovmixError(f"{option} is empty; give a threshold for at least one component")
    for name, x in spec.items():
        if (
            isinstance(x, bool)
            or not isinstance(x, (int, float, np.number))
            or not (math.isfinite(x) and x > 0)
        ):
            raise MarkovmixError(
                f"{option}: the threshold of {name} is {x!r}; give a finite "
                f"number > 0, e.g. {name}=0.05"
            )
        if x < MIN_THRESHOLD:
            # a measure over a threshold this small overflows to inf at every step, and
            # the compromise would be the first step whatever the curves
            raise MarkovmixError(
                f"{option}: the threshold of {name} is {x!r}, below {MIN_THRESHOLD:g}, where "
                f"the ratios of the measure to it overflow; give e.g. {name}=0.05"
            )
    return {n: float(spec[n]) for n in components if n in spec}


def check_weights(
    weights: Mapping[str, float], components: Sequence[str], option: str = "weights"
) -> dict[str, float]:
    """Weights by component name: known names, finite, ``>= 0``, not all 0."""
    _check_names(weights, components, option)
    for name, x in weights.items():
        if (
            isinstance(x, bool)
            or not isinstance(x, (int, float, np.number))
            or not (math.isfinite(x) and x >= 0)
        ):
            raise MarkovmixError(
                f"{option}: the weight of {name} is {x!r}; give a finite number >= 0, e.g. {name}=1"
            )
    if not any(x > 0 for x in weights.values()):
        raise MarkovmixError(f"{option}: every weight is 0; give at least one positive weight")
    return {n: float(weights[n]) for n in components if n in weights}


@dataclass(frozen=True)
class Quality:
    """A run seen through one measure of mixing quality.

    Attributes
    ----------
    measure : the measure's name (:data:`~markovmix.measures.observables.MEASURES`)
    components : component names
    values : array (steps+1, N), the measure of each component
    mixture : array (steps+1,), the whole-mixture measure
    higher_is_better : True for ``lacey``
    tolerance : the windows' tolerance, a fraction of each curve's initial-to-optimum change
    details : ``{"mixture": D, "components": {name: D}}``, ``D`` as returned by
        :func:`~markovmix.measures.observables.optimum_details`
    spec : thresholds by component (only the specified components), or None
    weights : weights by component, or None
    spec_windows : with a spec, the inclusive runs of transitions in which every specified
        component meets its threshold
    compromise : with a spec, the minimax transition; with weights, the weighted one
    transition_duration, time_unit : as in the result
    time : array (steps+1,) or None: the time of each row where the rows are output times
        of a solver rather than transitions (the continuous model); ``when`` and the times
        of ``to_dict`` then read it
    particles : Lacey's particles per cell as given: a number, ``{name: n}`` or a
        :class:`~markovmix.measures.lacey.Sample`; or None
    counts : with ``particles``, what the measure used: the number, or the array of each
        component's particles per cell
    """

    measure: str
    components: tuple[str, ...]
    values: np.ndarray
    mixture: np.ndarray
    higher_is_better: bool
    tolerance: float
    details: dict[str, Any]
    spec: dict[str, float] | None = None
    weights: dict[str, float] | None = None
    spec_windows: list[list[int]] | None = None
    compromise: int | None = None
    transition_duration: float | None = None
    time_unit: str = "s"
    particles: Particles = None
    counts: Any = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    settled: bool = False
    time: np.ndarray | None = None

    @property
    def optimum(self) -> dict[str, Any]:
        """The global optima, ``{"mixture": k, "components": {name: k}}``."""
        return {
            "mixture": self.details["mixture"]["global"],
            "components": {n: d["global"] for n, d in self.details["components"].items()},
        }

    @property
    def steps(self) -> int:
        return int(self.mixture.shape[0] - 1)

    def when(self, k: int) -> str:
        """``"12 transitions"``, with the time when the run has a transition duration;
        the time alone where the rows are output times (:attr:`time`)."""
        if self.time is not None:
            return format_time(self.time[k], self.time_unit)
        if self.transition_duration is None:
            return f"{k} transitions"
        return f"{k} transitions ({format_time(k * self.transition_duration, self.time_unit)})"

    def _span(self, w: Sequence[int]) -> str:
        k0, k1 = w
        if self.time is not None:
            t0, t1 = self.time[k0], self.time[k1]
            return f"{format_time(t0, None)}-{format_time(t1, self.time_unit)}"
        if self.transition_duration is None:
            return f"{k0}-{k1}"
        dt = self.transition_duration
        return f"{k0}-{k1} ({format_time(k0 * dt, None)}-{format_time(k1 * dt, self.time_unit)})"

    @property
    def spec_ratios(self) -> np.ndarray | None:
        """With a spec: array (steps+1, n) of measure/threshold of the specified components
        (threshold/measure for ``lacey``); ``<= 1`` meets the specification."""
        if self.spec is None:
            return None
        idx = [self.components.index(n) for n in self.spec]
        return spec_ratios(
            self.values[:, idx],
            np.array(list(self.spec.values())),
            higher_is_better=self.higher_is_better,
        )

    def lines(self) -> list[str]:
        """The summary lines of this measure (see :meth:`Result.summary`)."""
        name = self.measure
        # the window keeps all but the tolerance of the gain from the initial value to the
        # optimum (optimum_details)
        keep = f"{100 * (1 - self.tolerance):g} %"
        best = "max" if self.higher_is_better else "min"

        def describe(d: dict[str, Any], value: float) -> str:
            s = f"optimum after {self.when(d['global'])}"
            if d["first_local"] != d["global"]:
                s += f" (first local optimum after {self.when(d['first_local'])})"
            s += f", {name} {best} {format_value(value)}"
            return s

        def tail(d: dict[str, Any]) -> str:
            s = f"; holds {keep} of its gain during {self._span(d['window'])}"
            if d["at_end"]:
                s += f"; {SETTLED_NOTE if self.settled else AT_END_NOTE}"
            return s

        dm = self.details["mixture"]
        out = [
            f"  whole mixture: {describe(dm, float(self.mixture[dm['global']]))} "
            f"(initial {format_value(self.mixture[0])}, final {format_value(self.mixture[-1])})"
            f"{tail(dm)}"
        ]
        for a, n in enumerate(self.components):
            d = self.details["components"][n]
            out.append(f"  {n}: {describe(d, float(self.values[d['global'], a]))}{tail(d)}")
        if self.spec is not None:
            op = ">=" if self.higher_is_better else "<="
            spec = ", ".join(f"{n} {op} {x:g}" for n, x in self.spec.items())
            if self.spec_windows:
                met = "met during " + ", ".join(self._span(w) for w in self.spec_windows)
            else:
                met = "never met in this run"
            out.append(f"  spec on {name} ({spec}): {met}")
            r = self.spec_ratios
            assert r is not None and self.compromise is not None
            worst = int(np.argmax(r[self.compromise]))
            out.append(
                f"  compromise: after {self.when(self.compromise)}, worst ratio to spec "
                f"{r[self.compromise, worst]:.3g} ({list(self.spec)[worst]})"
            )
        elif self.weights is not None:
            w = ", ".join(f"{n} {x:g}" for n, x in self.weights.items())
            out.append(f"  weighted compromise ({w}): after {self.when(self.compromise or 0)}")
        out.extend(f"  note: {n}" for n in self.notes)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The keys this measure adds to ``markovmix run --output OUT.json``."""
        out: dict[str, Any] = {
            "measure": self.measure,
            "measure_values": self.values.tolist(),
            "measure_mixture": self.mixture.tolist(),
            "optimum": self.optimum,
            "optimum_details": self.details,
            "tolerance": self.tolerance,
        }
        if isinstance(self.particles, float):
            out["particles"] = self.particles
        elif self.particles is not None:
            c = np.asarray(self.counts, dtype=float)
            if c.ndim == 1:  # each component's particles per cell
                out["particles"] = dict(zip(self.components, c.tolist()))
            if isinstance(self.particles, Sample):
                out["sample"] = self.particles.to_dict()
        if self.spec is not None:
            out["spec"] = dict(self.spec)
            out["spec_windows"] = [list(w) for w in self.spec_windows or []]
            if self.time is not None:
                t = self.time
                out["spec_windows_time"] = [
                    [float(t[k0]), float(t[k1])] for k0, k1 in out["spec_windows"]
                ]
            elif self.transition_duration is not None:
                dt = self.transition_duration
                out["spec_windows_time"] = [[k0 * dt, k1 * dt] for k0, k1 in out["spec_windows"]]
        if self.weights is not None:
            out["weights"] = dict(self.weights)
        if self.compromise is not None:
            out["compromise"] = self.compromise
            if self.time is not None:
                out["compromise_time"] = float(self.time[self.compromise])
            elif self.transition_duration is not None:
                out["compromise_time"] = self.compromise * self.transition_duration
        return out

    def _repr_html_(self) -> str:
        return _html_table(self)

    def __repr__(self) -> str:
        return (
            f"Quality(measure={self.measure!r}, optimum={self.optimum}, "
            f"tolerance={self.tolerance:g}"
            + (f", compromise={self.compromise}" if self.compromise is not None else "")
            + ")"
        )


def check_measure_options(measure: str, particles: Any) -> Particles:
    """The measure and Lacey's particles checked together (``particles`` only with
    ``lacey``, in a form of :mod:`markovmix.measures.lacey`); the checked particles."""
    check_measure(measure)
    n = check_particle_form(particles)
    if n is not None and measure != "lacey":
        raise MarkovmixError(
            f"particles is {particles!r} but the measure is {measure!r}; "
            "particles is used only by the measure 'lacey'"
        )
    return n


def quality(
    sigma: np.ndarray,
    means: np.ndarray,
    components: Sequence[str],
    measure: str = "sigma",
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    spec: Mapping[str, float] | None = None,
    weights: Mapping[str, float] | None = None,
    particles: Particles = None,
    transition_duration: float | None = None,
    time_unit: str = "s",
    settled: bool = False,
    time: np.ndarray | None = None,
) -> Quality:
    """Build a :class:`Quality` from a sigma curve ``(steps+1, N)`` and the mean contents ``(N,)``.

    Long by its argument checks, each with its own message, and the fields of the
    :class:`Quality`; the measures come from :mod:`markovmix.measures.observables`.

    Raises
    ------
    MarkovmixError
        Unknown measure, tolerance outside [0, 1), bad ``particles``, an unknown component
        or a bad value in ``spec`` or ``weights``, or both ``spec`` and ``weights``.
    """
    n = check_measure_options(measure, particles)
    try:
        tol = check_tolerance(tolerance)
    except ValueError as exc:
        raise MarkovmixError(str(exc)) from None
    if spec is not None and weights is not None:
        raise MarkovmixError(
            "spec and weights were both given; the compromise is on the spec "
            "when there is one, so give only one of them"
        )
    names = tuple(components)
    hib = measure in HIGHER_IS_BETTER
    counts = particle_counts(n, names, np.asarray(means, dtype=float))
    values = measure_components(measure, sigma, means, counts)
    mixture = measure_mixture(measure, sigma, means, counts)
    details = {
        "mixture": optimum_details(mixture, tol, higher_is_better=hib),
        "components": {
            nm: optimum_details(values[:, a], tol, higher_is_better=hib)
            for a, nm in enumerate(names)
        },
    }
    notes = _trivial_notes(measure, means, names, hib)
    sp = wt = windows = comp = None
    if spec is not None:
        sp = check_spec(spec, names)
        idx = [names.index(nm) for nm in sp]
        r = spec_ratios(values[:, idx], np.array(list(sp.values())), higher_is_better=hib)
        windows = spec_windows(r)
        comp = compromise(r)
    elif weights is not None:
        wt = check_weights(weights, names)
        w = np.array([wt.get(nm, 0.0) for nm in names])
        comp = weighted_compromise(values, w, higher_is_better=hib)
    return Quality(
        measure=measure,
        components=names,
        values=values,
        mixture=mixture,
        higher_is_better=hib,
        tolerance=tol,
        details=details,
        spec=sp,
        weights=wt,
        spec_windows=windows,
        compromise=comp,
        transition_duration=transition_duration,
        time_unit=time_unit,
        particles=n,
        counts=counts,
        notes=tuple(notes),
        settled=settled,
        time=None if time is None else np.asarray(time, dtype=float),
    )


def _trivial_notes(
    measure: str, means: np.ndarray, names: tuple[str, ...], higher_is_better: bool
) -> list[str]:
    """A note for each component that is absent or alone: a normalised measure then reads
    as a perfect mixture at every step, which is true but says nothing."""
    if measure == "sigma" or len(names) < 2:
        return []
    p = np.asarray(means, dtype=float)
    if p.ndim > 1:  # means that change (flow): a component absent or alone throughout
        p = np.where(np.all(p <= 0, axis=0), 0.0, np.where(np.all(p >= 1, axis=0), 1.0, 0.5))
    notes = []
    for a, nm in enumerate(names):
        if not 0 < p[a] < 1:
            what = "absent (mean fraction 0)" if p[a] <= 0 else "alone (mean fraction 1)"
            notes.append(
                f"{nm} is {what}: its {measure} is that of a perfect mixture "
                f"({1 if higher_is_better else 0}) at every step"
            )
    return notes


def _html_table(q: Quality) -> str:
    """An HTML table of the optima of ``q`` (one row per curve)."""
    import html  # for notebooks only (its entity tables cost a start-up some ms)

    e = html.escape
    best = "max" if q.higher_is_better else "min"
    rows = [
        f"<tr><th>curve</th><th>optimum</th><th>first local</th><th>{e(q.measure)} {best}"
        f"</th><th>holds {100 * (1 - q.tolerance):g} % of its gain</th><th></th></tr>"
    ]
    curves = [("whole mixture", q.details["mixture"], q.mixture)]
    curves += [(n, q.details["components"][n], q.values[:, a]) for a, n in enumerate(q.components)]
    for name, d, c in curves:
        rows.append(
            f"<tr><td>{e(name)}</td><td>{e(q.when(d['global']))}</td>"
            f"<td>{e(q.when(d['first_local']))}</td><td>{format_value(c[d['global']])}</td>"
            f"<td>{e(q._span(d['window']))}</td>"
            f"<td>{e(SETTLED_NOTE if q.settled else AT_END_NOTE) if d['at_end'] else ''}"
            "</td></tr>"
        )
    table = "<table>" + "".join(rows) + "</table>"
    extra = [line.strip() for line in q.lines()[1 + len(q.components) :]]
    if extra:
        table += "<p>" + "<br>".join(e(x) for x in extra) + "</p>"
    return table
