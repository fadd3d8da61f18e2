"""Many variants of one chain scene, validated and compiled at once, as arrays.

A sweep over a scene's dispersion and segregation rates needs, for every variant, the
arrays :func:`~markovmix.scene.compile.compile_scene` makes of the validated variant: ``d``,
``nu`` and the validity bound. Building a :class:`~markovmix.scene.spec.Scene` per variant
costs tens of microseconds each; :func:`compile_variants` makes the arrays of all ``P``
variants at once instead:

- ``d (P,)`` and ``nu (P, N, N)``: the base's, with the varied entries set;
- ``ok (P,)``: whether each variant is a valid scene, by the scene's own rules on a batch
  axis (:func:`~markovmix.scene.spec.dispersion_ok`,
  :func:`~markovmix.scene.spec.segregation_checks`: the functions its field validators
  call, so the two cannot disagree);
- ``bound (P,)``: :func:`~markovmix.engine.kernel.validity_bound` of each variant;
- for each refused variant, the ``ValidationError`` that validating it alone
  (:func:`~markovmix.scene.fields.vary_scene`) raises, so its message is the one a user
  would get from that scene (computed for the refused variants only).

The variants share everything else: the initial state, the number of steps, the time and
geometry, the exchange rule (:attr:`Variants.base`). :meth:`Variants.member` is the one
variant as :func:`~markovmix.scene.compile.compile_scene` gives it, bit for bit
(``tests/test_sweeps.py`` holds the two equal for random values, invalid ones included).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from pydantic import ValidationError

from markovmix.engine.kernel import validity_bound
from markovmix.errors import MarkovmixError, format_validation_error, shorten
from markovmix.scene.compile import Compiled, compile_scene
from markovmix.scene.fields import FieldPath, resolve_field, vary_scene
from markovmix.scene.schedule import RunStage
from markovmix.scene.spec import MAX_RATE, Scene, dispersion_ok, segregation_checks

__all__ = ["BATCH_FIELDS", "Variants", "batchable", "compile_variants"]

#: The fields :func:`compile_variants` varies: ``dispersion`` and entries
#: ``segregation_rates[a][b]`` of a chain scene, and the same of a stage of its schedule
#: (``schedule[i].dispersion``, ``schedule[i].segregation_rates[a][b]``).
BATCH_FIELDS = frozenset(
    {"dispersion", "segregation_rates", "schedule.dispersion", "schedule.segregation_rates"}
)


@dataclass(frozen=True, eq=False)
class Variants:
    """``P`` variants of one chain scene as arrays (module docstring).

    Attributes
    ----------
    base : the base scene compiled: what every variant shares (names, initial state
        ``base.state`` (N, m), steps, transition duration, height, rule); its own ``d``,
        ``nu`` and ``bound`` are the base's, not a variant's
    fields : the varied fields, named as given
    d : array (P,), each variant's dispersion
    nu : array (P, N, N), each variant's segregation rates
    bound : array (P,), each variant's validity bound (NaN for a refused variant)
    ok : array (P,) of bool, whether the variant is a valid scene
    errors : the ``pydantic.ValidationError`` of each refused variant, by its index
    stages : with a schedule, ``(d, nu, bound)`` of each run stage by its index: arrays
        (P,), (P, N, N) and (P,), each stage's values where it gives its own, else the
        variant's (as :func:`~markovmix.scene.compile.compile_schedule` makes them)
    """

    base: Compiled
    fields: tuple[str, ...]
    d: np.ndarray
    nu: np.ndarray
    bound: np.ndarray
    ok: np.ndarray
    errors: Mapping[int, ValidationError]
    stages: Mapping[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = dataclasses.field(
        default_factory=dict
    )

    @property
    def size(self) -> int:
        """The number of variants ``P``."""
        return int(self.d.shape[0])

    def __len__(self) -> int:
        return self.size

    @property
    def names(self) -> tuple[str, ...]:
        """The component names every variant shares."""
        return self.base.names

    @property
    def state(self) -> np.ndarray:
        """The initial state (N, m) every variant starts from (normalised, as compiled)."""
        return self.base.state

    def member(self, i: int) -> Compiled:
        """Variant ``i`` as :func:`~markovmix.scene.compile.compile_scene` gives it.

        Raises
        ------
        pydantic.ValidationError
            Variant ``i`` is not a valid scene (its own error).
        """
        if not self.ok[i]:
            raise self.errors[i]
        schedule = self.base.schedule
        if schedule is not None:
            schedule = tuple(
                dataclasses.replace(
                    st,
                    nu=self.stages[k][1][i].copy(),
                    d=float(self.stages[k][0][i]),
                    bound=float(self.stages[k][2][i]),
                )
                if k in self.stages
                else st
                for k, st in enumerate(schedule)
            )
        return dataclasses.replace(
            self.base,
            nu=self.nu[i].copy(),
            d=float(self.d[i]),
            bound=float(self.bound[i]),
            schedule=schedule,
        )

    def message(self, i: int, label: str = "scene") -> str:
        """The error of refused variant ``i`` as
        :func:`~markovmix.errors.format_validation_error` shows it under ``label``."""
        return format_validation_error(self.errors[i], label)


def batchable(scene: object, names: list[str] | tuple[str, ...]) -> bool:
    """Whether :func:`compile_variants` takes these fields of ``scene``: a chain scene and
    only :data:`BATCH_FIELDS` (names already known to resolve)."""
    return isinstance(scene, Scene) and all(
        resolve_field(scene, n)[0] in BATCH_FIELDS for n in names
    )


def _columns(base: Scene, values: Mapping[str, ArrayLike]) -> tuple[list[FieldPath], int]:
    """Each varied field's path, and the number of variants; refuses what
    :func:`compile_variants` cannot take, with what to give instead."""
    paths: list[FieldPath] = []
    sizes = set()
    for name, column in values.items():
        path = resolve_field(base, name)
        if path[0] not in BATCH_FIELDS:
            raise MarkovmixError(
                f"field {name}: compile_variants varies dispersion and "
                "segregation_rates[a][b] (of the scene or of a stage, schedule[i].dispersion); "
                "build variants of other fields one by one (markovmix.scene.fields.vary_scene)"
            )
        if path in paths:
            raise MarkovmixError(f"field {name} is given twice (under two names); give it once")
        paths.append(path)
        x = np.asarray(column)
        if x.ndim != 1 or x.dtype.kind not in "iuf":
            raise MarkovmixError(
                f"values[{name!r}] is {shorten(repr(column), 60)}; give a 1-D array of "
                "numbers, one per variant"
            )
        sizes.add(x.shape[0])
    if len(sizes) > 1:
        raise MarkovmixError(
            f"the value arrays have lengths {sorted(sizes)}; give one value per variant "
            "in every array"
        )
    return paths, sizes.pop() if sizes else 1


def compile_variants(base: Scene, values: Mapping[str, ArrayLike]) -> Variants:
    """Validate and compile the variants of ``base`` whose fields in ``values`` take the
    given values, all at once (module docstring).

    Parameters
    ----------
    base : a valid chain scene
    values : ``{field: array (P,)}``, fields of :data:`BATCH_FIELDS` named as in
        :func:`~markovmix.scene.fields.resolve_field` (``dispersion``,
        ``segregation_rates[0][2]``, ``segregation_rates[fine][coarse]``); variant ``i``
        takes the ``i``-th value of each. Empty: one variant, the base itself.

    Returns
    -------
    Variants

    Raises
    ------
    MarkovmixError
        ``base`` is not a chain scene, a field is not one of :data:`BATCH_FIELDS` or is
        given twice, or the arrays are not 1-D arrays of numbers of one length. A value
        the scene refuses is not an error here: that variant is not ``ok``.
    """
    if not isinstance(base, Scene):
        raise MarkovmixError(
            f"compile_variants takes a chain Scene, not {type(base).__name__}; "
            "discretise a physical scene first (to_scene)"
        )
    paths, P = _columns(base, values)
    columns = [np.asarray(v, dtype=float) for v in values.values()]
    c0 = compile_scene(base)
    d = np.full(P, c0.d)
    nu = np.repeat(c0.nu[None], P, axis=0)
    for (head, idx), x in zip(paths, columns):
        if head == "dispersion":
            d = x.copy()
        elif head == "segregation_rates":
            nu[:, idx[0], idx[1]] = x
    stages = _stage_arrays(base, paths, columns, d, nu)
    ok = _valid(d, nu)
    for sd, snu in stages.values():
        ok &= _valid(sd, snu)
    with np.errstate(all="ignore"):  # a refused variant's values may overflow the bound
        bound = np.asarray(validity_bound(nu, d), dtype=float)
        bounds = {
            k: np.asarray(validity_bound(sn, sd), dtype=float) for k, (sd, sn) in stages.items()
        }
    bound[~ok] = np.nan
    errors: dict[int, ValidationError] = {}
    names = list(values)
    for i in np.flatnonzero(~ok).tolist():
        try:
            vary_scene(base, {k: float(x[i]) for k, x in zip(names, columns)})
        except ValidationError as exc:
            errors[i] = exc
        else:  # the rules above are the validators' own: they cannot disagree
            raise AssertionError(f"variant {i} was refused but validates on its own")
    return Variants(
        base=c0,
        fields=tuple(names),
        d=d,
        nu=nu,
        bound=bound,
        ok=ok,
        errors=errors,
        stages={k: (sd, sn, bounds[k]) for k, (sd, sn) in stages.items()},
    )


def _valid(d: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Whether each variant's ``d`` (P,) and ``nu`` (P, N, N) pass the scene's rules."""
    out, misplaced = segregation_checks(nu, MAX_RATE)
    return dispersion_ok(d) & ~(out | misplaced).any(axis=(-2, -1))


def _stage_arrays(
    base: Scene,
    paths: list[FieldPath],
    columns: list[np.ndarray],
    d: np.ndarray,
    nu: np.ndarray,
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``(d, nu)`` (P,) and (P, N, N) of every run stage of the base's schedule: the
    stage's own values where it gives them, else the variants' (varied) ones, with the
    varied entries of stage fields set; empty without a schedule."""
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for k, st in enumerate(base.schedule or ()):
        if not isinstance(st, RunStage):
            continue
        sd = d.copy() if st.dispersion is None else np.full(d.shape, float(st.dispersion))
        sn = (
            nu.copy()
            if st.segregation_rates is None
            else np.repeat(np.array(st.segregation_rates, dtype=float)[None], d.shape[0], axis=0)
        )
        out[k] = (sd, sn)
    for (head, idx), x in zip(paths, columns):
        if head == "schedule.dispersion":
            out[idx[0]][0][:] = x
        elif head == "schedule.segregation_rates":
            out[idx[0]][1][:, idx[1], idx[2]] = x
    return out
