"""Uncertainty of a prediction: from uncertain parameters to the optimum mixing time and
the best measure, by sampling.

:func:`predict` draws parameter sets (uniform in given ranges, or normal with a given mean
and covariance, for instance a fit's), runs each as a member of a sweep
(:func:`markovmix.studies.sweep.sweep_points`) and reports the median and the central interval
(95 % by default: the 2.5 and 97.5 percentiles) of

- the optimum mixing time of the whole mixture (in the scene's time unit, or transitions);
- the best whole-mixture measure reached there.

A drawn parameter set that is not a valid scene (a normal draw of ``d`` below 0, say) or
whose run leaves the validity region is counted and left out of the percentiles; the
result says how many.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np

from markovmix.arguments import Backend, Seed, check_count, check_seed
from markovmix.errors import MarkovmixError, shorten
from markovmix.results.base import ResultBase
from markovmix.scene.fields import WHOLE_FIELDS, AnyScene, resolve_field, varied
from markovmix.studies.members import load_base
from markovmix.studies.points import check_size, whole_range
from markovmix.studies.runner import DEFAULT_CHUNK
from markovmix.studies.sweep import check_study_options, sweep_points
from markovmix.studies.table import SweepResult

__all__ = ["Interval", "Prediction", "predict"]

#: Fewest valid samples for an interval.
MIN_VALID = 2


@dataclass(frozen=True)
class Interval:
    """A median and a central interval ``[low, high]`` holding ``level`` of the samples."""

    median: float
    low: float
    high: float
    level: float

    def __str__(self) -> str:
        return (
            f"{self.median:.4g} ({100 * self.level:g} % interval {self.low:.4g} to {self.high:.4g})"
        )


@dataclass(frozen=True, repr=False)
class Prediction(ResultBase):
    """What :func:`predict` found (the shape of every result: :mod:`markovmix.results.base`;
    a prediction has no time axis of its own and no states).

    Attributes
    ----------
    parameters : the sampled fields
    samples, valid : draws made, and how many gave a valid run
    optimum_time : :class:`Interval` of the whole mixture's optimum (in ``unit``)
    minimum : :class:`Interval` of the best whole-mixture measure
    unit : time unit of ``optimum_time`` ("transitions" when the scene has no time)
    measure : the measure
    table : the sweep of every draw (its rows say why a draw was invalid)
    scene_name, components : the scene whose parameters were drawn, and its components
    notes : what a user should know about the runs (the table's notes)
    status, message : ``"ok"`` (fewer than two valid draws is an error, not a result)
    """

    kind = "prediction"

    parameters: list[str]
    samples: int
    valid: int
    optimum_time: Interval
    minimum: Interval
    unit: str
    measure: str
    table: SweepResult
    scene_name: str = "scene"
    components: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    time = None  # a study has no time axis of its own
    states = None
    final_state = None

    def _own_dict(self) -> dict[str, Any]:
        """The summary without the table: ``parameters``, ``samples``, ``valid``,
        ``optimum_time`` and ``minimum`` (``median``, ``low``, ``high``, ``level``),
        ``unit``, ``measure``."""

        def iv(x: Interval) -> dict[str, float]:
            return {"median": x.median, "low": x.low, "high": x.high, "level": x.level}

        return {
            "parameters": self.parameters,
            "samples": self.samples,
            "valid": self.valid,
            "optimum_time": iv(self.optimum_time),
            "minimum": iv(self.minimum),
            "unit": self.unit,
            "measure": self.measure,
        }

    def _header(self) -> str:
        return f"scene {self.scene_name}: prediction under uncertain {', '.join(self.parameters)}"

    def _lines(self) -> list[str]:
        return [
            f"  optimum mixing time: {self.optimum_time} {self.unit}",
            f"  best whole-mixture {self.measure}: {self.minimum}",
            f"  ({self.valid} of {self.samples} draws of {', '.join(self.parameters)} valid)",
        ]


def _interval(x: np.ndarray, level: float) -> Interval:
    lo, med, hi = np.quantile(x, [(1 - level) / 2, 0.5, (1 + level) / 2])
    return Interval(float(med), float(lo), float(hi), level)


def normal_draws(x: np.ndarray, cov: np.ndarray, n: int, seed: Seed) -> np.ndarray:
    """``n`` parameter sets (n, p) spread as ``N(x, cov)``: ``x + L z`` with ``L L^T = cov``
    (``L = V sqrt(w)`` from the eigen-decomposition, valid for a singular ``cov`` too) and
    ``z`` a scrambled Sobol sequence mapped through the normal quantile function.

    Independent draws put a sampling error of about 5 % (400 draws) into the width of a
    95 % percentile interval, and with a fixed seed that error is the same in every use,
    so it does not average out: the intervals come out systematically too narrow or too
    wide. The quasi-random points fill each direction's quantiles evenly (width within
    about 1 % at 512 points).
    """
    from scipy import stats  # scipy.stats on first use: `import markovmix` stays quick

    w, U = np.linalg.eigh(0.5 * (cov + cov.T))
    root = U * np.sqrt(np.clip(w, 0.0, None))
    z = stats.norm.ppf(np.clip(_sobol(x.size, n, seed), 1e-12, 1 - 1e-12))
    return x + z @ root.T


def _sobol(p: int, n: int, seed: Seed) -> np.ndarray:
    """The first ``n`` points (n, p) of a scrambled Sobol sequence in ``[0, 1)^p``; the
    ``seed`` (:data:`markovmix.arguments.Seed`) picks the scrambling."""
    from scipy.stats import qmc

    m = max(1, math.ceil(math.log2(max(n, 2))))
    return qmc.Sobol(max(p, 1), scramble=True, seed=seed).random_base2(m)[:n, :p]


def _uniform_draws(
    base: AnyScene, ranges: Mapping[str, tuple[float, float]], samples: int, seed: Seed
) -> tuple[list[str], np.ndarray]:
    """``samples`` draws (samples, p), each field uniform on its ``(lo, hi)``
    (quasi-random, as :func:`normal_draws`); a whole-number field (``cells``, ``steps``)
    uniform among the whole numbers of its range, as a sweep draws it
    (:func:`~markovmix.studies.points.whole_range`): ``first + floor(u (last - first + 1))``
    for the point ``u`` in ``[0, 1)``."""
    if not isinstance(ranges, Mapping):
        raise MarkovmixError(
            f"ranges is {shorten(repr(ranges), 60)}; give {{field: (lo, hi)}}, e.g. "
            "{'dispersion': (0.15, 0.25)}"
        )
    names = list(ranges)
    bounds = []
    for name in names:
        pair = ranges[name]
        ok = isinstance(pair, (tuple, list)) and len(pair) == 2
        ok = ok and all(isinstance(x, (int, float, np.number)) for x in pair)
        lo, hi = (float(pair[0]), float(pair[1])) if ok else (math.nan, math.nan)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise MarkovmixError(
                f"ranges[{name!r}] is {ranges[name]!r}; give (lo, hi) with finite lo <= hi"
            )
        bounds.append((lo, hi))
    if not names:
        return names, np.empty((samples, 0))
    u = _sobol(len(names), samples, seed)
    draws = np.empty_like(u)
    for j, (name, (lo, hi)) in enumerate(zip(names, bounds)):
        if resolve_field(base, name)[0] in WHOLE_FIELDS:
            first, last = whole_range(name, lo, hi)
            count = last - first + 1
            draws[:, j] = first + np.minimum(np.floor(u[:, j] * count), count - 1)
        else:
            draws[:, j] = lo + (hi - lo) * u[:, j]
    return names, draws


def _normal_draws(
    mean: Mapping[str, float], covariance: Any, samples: int, seed: Seed
) -> tuple[list[str], np.ndarray]:
    """``samples`` draws (samples, p) of ``N(mean, covariance)`` (:func:`normal_draws`),
    after the checks that the covariance is one."""
    names = list(mean)
    mu = np.array([float(mean[n]) for n in names])
    cov = np.asarray(covariance, dtype=float)
    p = len(names)
    if cov.shape != (p, p):
        raise MarkovmixError(
            f"covariance has shape {cov.shape}; give a {p} x {p} matrix in "
            f"the order of the parameters {names}"
        )
    if not np.all(np.isfinite(cov)) or not np.all(np.isfinite(mu)):
        raise MarkovmixError(
            "covariance or mean is not finite (a parameter that is not "
            "identifiable has an infinite standard error); fix or drop it"
        )
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=0):
        raise MarkovmixError("covariance is not symmetric; give a symmetric matrix")
    w = np.linalg.eigvalsh(cov)
    if w.size and w.min() < -1e-12 * max(1.0, float(w.max())):
        raise MarkovmixError(
            f"covariance is not positive semi-definite (eigenvalue "
            f"{w.min():.3g}); give a valid covariance"
        )
    if not names:
        return names, np.empty((samples, 0))
    return names, normal_draws(mu, cov, samples, seed)


def _source(
    scene: Any, ranges: Any, mean: Any, covariance: Any, fit: Any
) -> tuple[Any, Any, Any, Any]:
    """The scene, ranges, mean and covariance of the one source of uncertainty given
    (a fit gives its parameters, covariance and, by default, its scene)."""
    given = [x is not None for x in (ranges, mean if mean is not None else covariance, fit)]
    if sum(given) != 1:
        raise MarkovmixError("give exactly one of ranges, mean with covariance, or fit")
    if fit is not None:
        mean = dict(fit.parameters)
        covariance = fit.covariance
        if scene is None:
            scene = fit.scene
        else:
            _check_fit_of(scene, fit)
    elif ranges is None and (mean is None or covariance is None):
        raise MarkovmixError("mean and covariance go together; give both")
    if mean is not None and not isinstance(mean, Mapping):
        raise MarkovmixError(
            f"mean is {shorten(repr(mean), 60)}; give {{field: value}}, e.g. {{'dispersion': 0.2}}"
        )
    if scene is None:
        raise MarkovmixError("no scene given; give the scene whose parameters are uncertain")
    return scene, ranges, mean, covariance


#: Fields that name or describe a scene: a fit of it with another name is still its fit.
_LABELS = frozenset({"name", "description", "references"})


def _check_fit_of(scene: Any, fit: Any) -> None:
    """Refuse to apply ``fit`` to ``scene`` unless it is a fit of that scene: ``scene``
    with the fitted values set must be ``fit.scene`` (but for its name and notes).

    Raises
    ------
    MarkovmixError
        The fit is of another scene; the message names the fields that differ.
    """
    own = getattr(fit, "scene", None)
    if own is None:
        return
    base, theirs = load_base(scene), load_base(own)
    if type(base) is not type(theirs) or base.component_names != theirs.component_names:
        raise MarkovmixError(
            f"fit is a fit of a scene of components {list(theirs.component_names)}, not of "
            f"this one ({list(base.component_names)}); give the scene that was fitted, or "
            "leave scene out to use fit.scene"
        )
    try:
        expect = varied(base, fit.parameters)
    except (MarkovmixError, ValueError) as exc:
        raise MarkovmixError(
            f"fit's parameters do not apply to this scene ({shorten(str(exc), 120)}); give "
            "the scene that was fitted, or leave scene out to use fit.scene"
        ) from None
    a, b = expect.model_dump(), theirs.model_dump()
    differ = sorted(k for k in a.keys() | b.keys() if k not in _LABELS and a.get(k) != b.get(k))
    if differ:
        raise MarkovmixError(
            f"fit is a fit of another scene: with the fitted values set, this scene still "
            f"differs from fit.scene in {', '.join(differ)}; give the scene that was "
            "fitted, or leave scene out to use fit.scene"
        )


def _points(base: AnyScene, names: list[str], draws: np.ndarray) -> list[dict[str, float]]:
    """The draws as sweep points; a normal draw of a whole-number field (``steps``,
    ``cells``) to the nearest whole number (a uniform one already is one)."""
    draws = np.array(draws, dtype=float)
    for j, name in enumerate(names):
        if resolve_field(base, name)[0] in WHOLE_FIELDS:
            draws[:, j] = np.rint(draws[:, j])
    return [dict(zip(names, map(float, row))) for row in draws]


def predict(
    scene: Any = None,
    *,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    mean: Mapping[str, float] | None = None,
    covariance: Any = None,
    fit: Any = None,
    samples: int = 1000,
    seed: Seed = 0,
    measure: str = "sigma",
    level: float = 0.95,
    substeps: int | str = 1,
    executor: Executor | None = None,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> Prediction:
    """Propagate parameter uncertainty to the optimum mixing time and the best measure.

    Give exactly one of

    - ``ranges``: ``{field: (lo, hi)}``, each field uniform and independent;
    - ``mean`` and ``covariance``: ``{field: value}`` and a ``(p, p)`` covariance in that
      order, drawn from the multivariate normal;
    - ``fit``: a :class:`markovmix.fitting.chain.FitResult`: its parameters and covariance, and by
      default its fitted scene.

    Long by the documentation and checks of its options; the draws are
    :func:`_uniform_draws` or :func:`_normal_draws`, the runs one sweep
    (:func:`~markovmix.studies.sweep.sweep_points`), the intervals :func:`_prediction`.

    Parameters
    ----------
    scene : the scene (default with ``fit``: ``fit.scene``); fields as in
        :func:`markovmix.scene.fields.resolve_field`. A whole-number field (``steps``,
        ``cells``) takes whole numbers: uniform among those of its range, as in a sweep,
        or a normal draw rounded to the nearest.
    samples, seed : number of draws (at most
        :data:`~markovmix.studies.points.MAX_MEMBERS`, as the members of a sweep; the
        memory of their runs is checked before any) and the seed of the scrambling (a
        whole number >= 0, a ``numpy.random.Generator``, or None for fresh entropy; the
        same seed gives the same draws)
    measure : the measure of the optimum and the minimum
    level : probability of the central interval (default 0.95)
    substeps, executor, chunk, backend, progress : as in :func:`markovmix.studies.sweep.sweep`

    Raises
    ------
    MarkovmixError
        Not exactly one source of uncertainty, a covariance that is not symmetric positive
        semi-definite or not finite, a bad range or option, or fewer than two valid draws.
    """
    check_study_options(measure, None, executor, chunk, backend, progress, substeps)
    if isinstance(level, bool) or not (isinstance(level, (int, float)) and 0 < level < 1):
        raise MarkovmixError(f"level is {level!r}; give a probability in (0, 1), e.g. 0.95")
    n = check_count(samples, "samples", low=MIN_VALID)
    check_seed(seed)  # checked here, and passed on as given: Sobol scrambles by it
    # bounded as a sweep is, before a draw is made: 10^9 draws once ran to 17 GB and on
    check_size(n, "samples would make", "give fewer samples")
    scene, ranges, mean, covariance = _source(scene, ranges, mean, covariance, fit)
    base = load_base(scene)
    if ranges is not None:
        names, draws = _uniform_draws(base, ranges, n, seed)
    else:
        names, draws = _normal_draws(mean, covariance, n, seed)
    if not names:
        raise MarkovmixError("no parameters to sample; give at least one")
    table = sweep_points(
        base,
        names,
        _points(base, names, draws),
        measure=measure,
        substeps=substeps,
        executor=executor,
        chunk=chunk,
        backend=backend,
        progress=progress,
        what="draws",
    )
    return _prediction(base, names, table, level, measure)


def _prediction(
    base: AnyScene, names: list[str], table: SweepResult, level: float, measure: str
) -> Prediction:
    """The intervals of the valid draws of ``table``, as a :class:`Prediction`.

    Raises
    ------
    MarkovmixError
        Fewer than :data:`MIN_VALID` valid draws (the message gives the first failure).
    """
    ok = np.array(table.ok)
    n = len(table.rows)
    if ok.sum() < MIN_VALID:
        first = next((r["status"] for r in table.rows if r["status"] != "ok"), "")
        raise MarkovmixError(
            f"only {int(ok.sum())} of {n} draws gave a valid run (the "
            f"first failure: {first}); narrow the ranges or the covariance"
        )
    timed = "optimum_time_mixture" in table.columns
    t = table.column("optimum_time_mixture" if timed else "optimum_mixture")[ok]
    return Prediction(
        parameters=names,
        samples=n,
        valid=int(ok.sum()),
        optimum_time=_interval(t, level),
        minimum=_interval(table.column("min_mixture")[ok], level),
        unit=base.time_unit if timed else "transitions",
        measure=measure,
        table=table,
        scene_name=table.scene_name,
        components=table.components,
        notes=table.notes,
    )
