"""Sweeps: many variants of one scene, each a row of optima and best values.

:func:`sweep` varies numeric fields of a scene (a Cartesian grid of given values, or random
points in given ranges: :mod:`markovmix.studies.points`), builds every variant ("member")
(:mod:`markovmix.studies.members`), runs them in chunks through the engine
(:mod:`markovmix.studies.runner`) and returns the table, a
:class:`~markovmix.studies.table.SweepResult` with one row per member
(:mod:`markovmix.studies.table` gives its columns). :func:`sweep_points` is the same for
points already drawn, as the command line and :func:`markovmix.studies.uncertainty.predict`
give them.

An invalid member (a value the scene refuses, a run that leaves the validity region) is a
row with its message; it never stops the sweep.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from typing import Any

from markovmix.arguments import (
    Backend,
    Seed,
    check_backend,
    check_count,
    check_executor,
    check_progress,
)
from markovmix.engine.march import resolve_substeps
from markovmix.errors import MarkovmixError, shorten
from markovmix.measures.quality import check_measure_options, check_spec
from markovmix.scene.fields import WHOLE_FIELDS, AnyScene, is_physical, resolve_field, whole
from markovmix.scene.spec import Scene
from markovmix.studies.members import PointGroup, build_members, load_base
from markovmix.studies.points import Vary, check_fields, check_vary, points_for
from markovmix.studies.runner import DEFAULT_CHUNK, Outcome, run_members
from markovmix.studies.table import SweepResult, check_columns, columns

__all__ = ["check_study_options", "sweep", "sweep_points"]


def check_study_options(
    measure: str,
    particles: float | None,
    executor: Any,
    chunk: Any,
    backend: Any,
    progress: Any,
    substeps: Any,
) -> None:
    """The options every study shares (sweep, design, predict), checked before any
    member is built, each by the one check of its kind.

    Raises
    ------
    MarkovmixError
        A bad measure (or particles without lacey), executor, chunk, backend, progress
        callback or substeps.
    """
    if check_measure_options(measure, particles) is not None and not isinstance(
        particles, float | int
    ):
        # the compiled optima of a study take one number per cell; the per-component forms
        # are for one run (Result.measure, markovmix run --particles NAME=N,...)
        raise MarkovmixError(
            f"particles is {shorten(repr(particles), 80)}; a study takes the particles per "
            "cell as one number (per-component counts and a Sample are for a single run: "
            "Result.measure or markovmix run)"
        )
    check_executor(executor)
    check_count(chunk, "chunk", low=1)
    check_backend(backend)
    check_progress(progress)
    resolve_substeps(1.0, substeps)  # "auto" is resolved per member, later


def sweep(
    scene: Any,
    vary: Mapping[str, Any] | Sequence[Vary],
    *,
    measure: str = "sigma",
    executor: Executor | None = None,
    samples: int | None = None,
    seed: Seed = None,
    spec: Mapping[str, float] | None = None,
    particles: float | None = None,
    substeps: int | str = 1,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
) -> SweepResult:
    """Run every variant of ``scene`` over ``vary`` and tabulate optima and best values.

    Long by the documentation of its options; the body checks them and calls
    :func:`sweep_points`.

    Parameters
    ----------
    scene : a Scene, a PhysicalScene (its physical fields may vary), a built-in name, a path
        or a dict
    vary : ``{field: values}``: a list, tuple, range or array of values, or with
        ``samples`` a ``(lo, hi)`` range (:func:`markovmix.studies.points.check_vary`);
        fields as in :func:`markovmix.scene.fields.resolve_field`
    measure : "sigma", "rsd", "intensity" or "lacey"
    executor : a :class:`concurrent.futures.Executor` to run the chunks on (a process
        pool, or a dask ``Client.get_executor()``); None: in this process
    samples, seed : instead of the grid, this many random points
        (:func:`markovmix.studies.points.sample_points`; the seed a whole number >= 0, a
        ``numpy.random.Generator``, or None for fresh entropy)
    spec : thresholds by component: adds the ``compromise`` column
    particles : Lacey's particles per cell, as in :meth:`markovmix.results.chain.Result.measure`
    substeps : per member, an integer or ``"auto"`` (as many as its validity needs)
    chunk : members per task
    backend : the engine's backend, resolved once for the whole sweep
    progress : called with the number of members done

    Returns
    -------
    SweepResult

    Raises
    ------
    MarkovmixError
        A field that cannot vary, a bad value list, measure, spec or option; never for one
        member (its row says what went wrong).
    """
    base = load_base(scene)
    vs = check_vary(vary)
    if not vs:
        raise MarkovmixError(
            "vary is empty; give at least one field to vary, e.g. {'dispersion': [0.1, 0.2]}"
        )
    check_fields(base, vs)
    if seed is not None and samples is None:
        raise MarkovmixError(
            f"seed is {shorten(repr(seed), 60)} but samples is not given; the seed draws "
            "random points, so give samples too (or drop the seed for the grid)"
        )
    check_study_options(measure, particles, executor, chunk, backend, progress, substeps)
    return sweep_points(
        base,
        [v.name for v in vs],
        points_for(vs, samples, seed),
        measure=measure,
        executor=executor,
        spec=spec,
        particles=particles,
        substeps=substeps,
        chunk=chunk,
        backend=backend,
        progress=progress,
    )


def _checked_points(
    base: AnyScene, varied: Sequence[str], points: Sequence[Mapping[str, float]]
) -> Sequence[Mapping[str, Any]]:
    """Each point with exactly the fields ``varied``; a whole-number field's value as an
    int (the table shows ``steps`` 20, not 20.0)."""
    keys = set(varied)
    # as many fields as varied, and each of them, in every point (at C speed: a sweep may
    # have millions of points)
    exact = sum(map(len, points)) == len(points) * len(keys) and all(
        all(map(operator.contains, points, itertools.repeat(k))) for k in keys
    )
    if not exact:
        bad = next(p for p in points if set(p) != keys)
        raise MarkovmixError(
            f"a point has the fields {sorted(bad)}; every point gives a value to each "
            f"varied field {sorted(keys)}, and to nothing else"
        )
    whole_keys = {k for k in keys if resolve_field(base, k)[0] in WHOLE_FIELDS}
    if whole_keys:
        return [{k: whole(x) if k in whole_keys else x for k, x in p.items()} for p in points]
    return points


def sweep_points(
    base: AnyScene,
    varied: Sequence[str],
    points: Sequence[Mapping[str, float]],
    *,
    measure: str = "sigma",
    executor: Executor | None = None,
    spec: Mapping[str, float] | None = None,
    particles: float | None = None,
    substeps: int | str = 1,
    chunk: int = DEFAULT_CHUNK,
    backend: Backend = "auto",
    progress: Callable[[int], None] | None = None,
    what: str = "members",
) -> SweepResult:
    """The table of :func:`sweep` for explicit ``points`` (``{field: value}`` each, a value
    for every field of ``varied``) of a scene as :func:`~markovmix.studies.members.load_base`
    gives it; ``what`` names the members in the notes.

    Raises
    ------
    MarkovmixError
        As :func:`sweep`, or a point that does not give exactly the fields ``varied``.
    """
    names = list(base.component_names)
    check_study_options(measure, particles, executor, chunk, backend, progress, substeps)
    check_columns(varied, names)
    for name in varied:
        resolve_field(base, name)
    if spec is not None:
        spec = check_spec(spec, names, "spec")
    pts = _checked_points(base, varied, points)
    members = build_members([PointGroup(base, 0, pts)], substeps=substeps)
    out = run_members(
        members,
        measure=measure,
        spec=spec,
        particles=particles,
        executor=executor,
        chunk=chunk,
        backend=backend,
        progress=progress,
        prefix=pts,
        what=what,
    )
    return _table(base, varied, spec is not None, members.timed, out, measure)


def _table(
    base: AnyScene,
    varied: Sequence[str],
    spec: bool,
    timed: bool,
    out: Outcome,
    measure: str,
) -> SweepResult:
    """The :class:`~markovmix.studies.table.SweepResult` of the rows ``out``; ``timed``:
    whether a member that ran has a transition duration (the scene's own counts too)."""
    names = list(base.component_names)
    timed = (
        timed
        or is_physical(base)
        or (isinstance(base, Scene) and base.transition_duration is not None)
    )
    ran = any(r["status"] == "ok" for r in out.rows)
    first = next((r["status"] for r in out.rows if r["status"] != "ok"), "")
    return SweepResult(
        columns=columns(list(varied), names, timed=timed, spec=spec),
        rows=out.rows,
        varied=list(varied),
        components=tuple(names),
        measure=measure,
        backend=out.backend,
        notes=out.notes,
        scene_name=base.name or "scene",
        status="ok" if ran or not out.rows else "failed",
        message="" if ran or not out.rows else f"no member ran; the first says: {first}",
        time_unit=base.time_unit if timed else None,
    )
