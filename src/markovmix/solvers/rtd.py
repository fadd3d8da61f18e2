"""The residence time distribution of a continuous mixer, exactly, and its variance
reduction ratio.

**The tracer.** Label the part of component ``c``'s feed that enters in one transition
(the pulse). Every operator of a transition moves ``c`` out of a cell in proportion to
``c``'s amount there: the column step's dispersion and segregation (``P_c S_c``), the
fill (in proportion to the stage-1 content), the lateral exchange and the transport. So
the labelled part moves exactly as ``c`` does, and it is exactly a component of its own:
split every component ``c`` into an unlabelled ``c`` and a labelled ``c*`` placed next to
it in the segregation order, with the same rates to and from every other component and
no rate between the two. The split scene is the original one, exactly, for ``c + c*``
(two identical neighbours lump into one: docs/model.md, "Lumping"), and the engine
marches it as any scene. This is exact for a segregating mixture, not a linearisation,
and different components have different residence times where they segregate.

**E.** With the pulse fed in transition ``p``, ``E_c[r]`` is the fraction of it
discharged ``r`` transitions later: the labelled volume the last column discharges in
transition ``p + r`` over the labelled volume fed. The discharge of a transition comes
before its feed, so ``E_c[0] = 0``; for ``w`` tanks in series (one level, no lateral
exchange, no segregation) ``E[r] = C(r-1, w-1) f^w (1-f)^(r-w)``, of mean ``w / f``.

**Moments.** ``mean = sum r E / sum E`` and ``variance = sum (r - mean)^2 E / sum E``, in
transitions (times ``dt`` and ``dt^2`` in time units); ``recovered = sum E`` is the part of
the pulse discharged within the run (1 when the run is long enough).

**The variance reduction ratio** (Gao et al. 2011). A linear mixer convolves the feed
with ``E``, so independent feed fluctuations of variance ``s^2`` per transition leave the
outlet with variance ``s^2 sum E^2``: ``VRR = 1 / sum E^2``. A segregating mixer is not
linear; its VRR is measured from a run with a fluctuating feed: the variance of the
feed's composition over the variance of the outflow's, over a window after the start-up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from markovmix.arguments import Backend, check_count
from markovmix.engine.march import Grid, Observe, march, resolve_substeps
from markovmix.errors import MarkovmixError
from markovmix.io.limits import check_memory
from markovmix.results.base import ResultBase, json_number
from markovmix.scene.compile import Compiled, CompiledFlow, compile_scene
from markovmix.scene.grid import sd_problems
from markovmix.scene.loaders import as_scene
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import MAX_STEPS


def split_components(nu: np.ndarray) -> np.ndarray:
    """The rates of the scene whose every component ``c`` is split into ``(c, c*)``
    (index ``2c`` and ``2c + 1``): ``nu2[2a + i, 2b + j] = nu[a, b]`` for ``a != b``, and no
    rate between ``c`` and ``c*``.

    Parameters
    ----------
    nu : array (..., N, N)

    Returns
    -------
    array (..., 2N, 2N)
    """
    nu = np.asarray(nu, dtype=float)
    return np.repeat(np.repeat(nu, 2, axis=-2), 2, axis=-1)


def pulse_response(
    S0: np.ndarray,
    nu: np.ndarray,
    d: float,
    lateral: float,
    throughput: float,
    feed: np.ndarray,
    steps: int,
    *,
    pulse: int = 1,
    profile: np.ndarray | None = None,
    substeps: int = 1,
    backend: Backend = "auto",
    rule: str,
) -> tuple[np.ndarray, np.ndarray, str]:
    """``E_c[r]`` of every component, for a pulse fed in transition ``pulse`` (module
    docstring), from one march of the split scene.

    Parameters
    ----------
    S0 : array (w, N, m), the initial state; nu : array (N, N); d, lateral, throughput :
        the scene's ``d``, ``d_h`` and ``f``
    feed : array (K, N), the feed of transition ``k + 1`` in row ``min(k, K - 1)``
    profile : array (m,) or None, the levels' relative throughput
    steps : transitions to march (``E`` has ``steps - pulse + 1`` entries, ``r = 0 ..``)
    rule : the exchange rule

    Returns
    -------
    E : array (steps - pulse + 1, N); a component with no feed in the pulse has NaN
    fed : array (N,), each component's fraction in the pulse's feed
    backend : the engine's backend that ran
    """
    S0 = np.asarray(S0, dtype=float)
    w, n, m = S0.shape
    if not 1 <= pulse <= steps:
        raise MarkovmixError(
            f"the pulse at transition {pulse} is outside the run of {steps} transitions; "
            "give 1 <= pulse <= steps"
        )
    S2 = np.zeros((w, 2 * n, m))
    S2[:, 0::2] = S0
    feed = np.asarray(feed, dtype=float)
    rows = np.broadcast_to(feed[np.minimum(np.arange(steps), feed.shape[0] - 1)], (steps, n))
    feed2 = np.zeros((steps, 2 * n))
    feed2[:, 0::2] = rows
    feed2[pulse - 1, 0::2] = 0.0
    feed2[pulse - 1, 1::2] = rows[pulse - 1]
    run = march(
        S2[None],
        split_components(nu)[None],
        np.array([d]),
        steps,
        grid=Grid(
            np.array([lateral]),
            np.array([throughput]),
            feed2[None],
            None if profile is None else np.asarray(profile)[None],
        ),
        substeps=substeps,
        observe=Observe(sigma=False, outflow=True),
        backend=backend,
        rule=rule,
    )
    assert run.outflow is not None
    fed = rows[pulse - 1].copy()
    # the labelled volume discharged in transition k is f P outflow[k - 1]; fed: f P fed
    labelled = run.outflow[pulse - 1 :, 0, 1::2]
    with np.errstate(invalid="ignore", divide="ignore"):
        E = np.where(fed > 0, labelled / np.where(fed > 0, fed, 1.0), np.nan)
    return E, fed, run.backend


def moments(E: np.ndarray) -> tuple[float, float, float]:
    """``(mean, variance, recovered)`` of a residence time distribution ``E[r]``, r = 0..
    (module docstring); NaN where nothing was recovered."""
    E = np.asarray(E, dtype=float)
    total = float(E.sum())
    if not total > 0:
        return float("nan"), float("nan"), total
    r = np.arange(E.size)
    mean = float((r * E).sum() / total)
    return mean, float(((r - mean) ** 2 * E).sum() / total), total


def vrr_white(E: np.ndarray) -> float:
    """``1 / sum E^2``: the variance reduction ratio of a linear mixer for independent
    feed fluctuations (Gao et al. 2011); inf for an empty ``E``."""
    s = float(np.square(np.asarray(E, dtype=float)).sum())
    return 1.0 / s if s > 0 else float("inf")


def measured_vrr(feed: np.ndarray, outflow: np.ndarray, start: int) -> np.ndarray:
    """The variance reduction ratio measured from a run: per component, the variance of
    the feed's composition over the variance of the outflow's, over transitions
    ``start + 1 ..`` (rows ``start ..`` of both, the feed of each transition beside what it
    discharged).

    Parameters
    ----------
    feed, outflow : arrays (steps, N)
    start : the first row of the window (after the start-up)

    Returns
    -------
    array (N,): NaN for a component whose feed does not fluctuate
    """
    f = np.asarray(feed, dtype=float)[start:]
    o = np.asarray(outflow, dtype=float)[start:]
    if f.shape[0] < 2:
        raise MarkovmixError("the window for the measured VRR holds fewer than 2 transitions")
    vf, vo = f.var(axis=0), o.var(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(vo > 0, vf / np.where(vo > 0, vo, 1.0), np.inf)
    # a component whose feed does not fluctuate has no VRR (its outflow varies only
    # through the others')
    return np.where(np.ptp(f, axis=0) > 0, ratio, np.nan)


# -- the public entry point ------------------------------------------------------------


@dataclass(frozen=True, repr=False)
class ResidenceTime(ResultBase):
    """The residence time distribution of each component of a continuous mixer (the shape
    of every result: :mod:`markovmix.results.base`; module docstring for the equations).

    Attributes
    ----------
    E : array (K + 1, N): ``E[r, c]``, the fraction of component ``c``'s pulse discharged
        ``r`` transitions after it was fed (NaN for a component not in the feed)
    mean, variance, recovered, vrr_white : per component, in transitions
    pulse : the transition whose feed was labelled
    transition_duration, time_unit : a transition's duration, when the scene has one
    peclet : the axial Peclet number ``u L / D_ax`` of a physical scene
    vrr_measured : per component, the VRR measured from a run with the fluctuating feed
        (with ``feed_sd``), over transitions ``vrr_window``
    """

    kind = "residence time"

    scene_name: str
    components: tuple[str, ...]
    E: np.ndarray
    pulse: int
    mean: dict[str, float]
    variance: dict[str, float]
    recovered: dict[str, float]
    vrr_white: dict[str, float]
    transition_duration: float | None = None
    time_unit: str = "s"
    peclet: float | None = None
    vrr_measured: dict[str, float] | None = None
    vrr_window: tuple[int, int] | None = None
    backend: str = "numpy"
    notes: tuple[str, ...] = ()
    status: str = "ok"
    message: str = ""
    states = None  # a residence time keeps no states
    final_state = None

    @property
    def time(self) -> np.ndarray | None:
        """The residence time of each row of :attr:`E`, ``r dt`` (None without a
        transition duration: rows are transitions)."""
        if self.transition_duration is None:
            return None
        return np.arange(self.E.shape[0]) * self.transition_duration

    def _in_time(self, x: float, power: int = 1) -> float | None:
        dt = self.transition_duration
        return None if dt is None else x * dt**power

    def _own_dict(self) -> dict[str, Any]:
        comps: dict[str, Any] = {}
        for a, n in enumerate(self.components):
            e = self.E[:, a]
            entry: dict[str, Any] = {
                "E": [json_number(x) for x in e],
                "mean": json_number(self.mean[n]),
                "variance": json_number(self.variance[n]),
                "recovered": json_number(self.recovered[n]),
                "vrr_white": json_number(self.vrr_white[n]),
            }
            if self.transition_duration is not None:
                entry["mean_time"] = json_number(self.mean[n] * self.transition_duration)
                entry["variance_time"] = json_number(self.variance[n] * self.transition_duration**2)
            if self.vrr_measured is not None:
                entry["vrr_measured"] = json_number(self.vrr_measured[n])
            comps[n] = entry
        out: dict[str, Any] = {"pulse": self.pulse, "transitions": int(self.E.shape[0] - 1)}
        if self.transition_duration is not None:
            out["transition_duration"] = self.transition_duration
            out["time_unit"] = self.time_unit
        if self.peclet is not None:
            out["peclet"] = json_number(self.peclet)
        if self.vrr_window is not None:
            out["vrr_window"] = list(self.vrr_window)
        out["components"] = comps
        out["backend"] = self.backend
        return out

    def _header(self) -> str:
        return (
            f"scene {self.scene_name}: residence time of a pulse fed in transition "
            f"{self.pulse}, over {self.E.shape[0] - 1} transitions"
        )

    def _lines(self) -> list[str]:
        unit = "transitions" if self.transition_duration is None else self.time_unit
        lines = []
        for n in self.components:
            m = self.mean[n]
            if not np.isfinite(m):
                lines.append(f"  {n}: not in the feed of the pulse")
                continue
            t = m if self.transition_duration is None else m * self.transition_duration
            v = self.variance[n]
            v = v if self.transition_duration is None else v * self.transition_duration**2
            s = (
                f"  {n}: mean residence {t:.6g} {unit}, variance {v:.6g} {unit}^2, "
                f"VRR (white feed noise) {self.vrr_white[n]:.4g}"
            )
            if self.vrr_measured is not None and np.isfinite(self.vrr_measured[n]):
                s += f", measured {self.vrr_measured[n]:.4g}"
            lines.append(s)
        if self.peclet is not None:
            lines.append(f"  axial Peclet number u L / D_ax = {self.peclet:.4g}")
        return lines


#: Bytes per transition and component of a pulse's run (the feed's rows, the split
#: scene's feed and outflow at twice the components, E): eight float arrays, rounded up.
_BYTES_PER_VALUE = 8 * 8


def _transitions(x: float, what: str, option: str) -> int:
    """``ceil(x)`` transitions of a default length ``what`` (``20 w / f``), refused
    where a throughput near 0 makes it beyond any run."""
    if not x <= MAX_STEPS:  # also inf
        raise MarkovmixError(
            f"flow.throughput: {what} = {x:.3g} transitions to pass the mixer, more than "
            f"the {MAX_STEPS} a run may have; give a larger throughput (or {option})"
        )
    return math.ceil(x)


def rtd(
    scene: Any,
    *,
    steps: int | None = None,
    pulse: int = 1,
    feed_sd: Mapping[str, float] | None = None,
    vrr_steps: int = 10_000,
    substeps: int | str = 1,
    backend: Backend = "auto",
) -> ResidenceTime:
    """The residence time distribution of every component of a continuous mixer, and its
    variance reduction ratio (module docstring).

    Long by the result's fields, one dictionary per component, and the checks of the run's
    length; the pulse is one march (:func:`pulse_response`).

    Parameters
    ----------
    scene : a scene with a flow (chain or physical), or what
        :func:`~markovmix.scene.loaders.as_scene` takes
    steps : transitions after the pulse to follow it (default: 20 mean residence times of
        the columns, ``20 w / f``, enough to recover all but ``e^-20`` of a tank's pulse)
    pulse : the transition whose feed is labelled (1: the first; from the initial state)
    feed_sd : ``{component: sd}`` fluctuations of the feed (default: the scene's own
        ``flow.feed_sd``); with them the VRR is also measured from a run of ``vrr_steps``
        transitions after the start-up (5 mean residence times)
    substeps, backend : as for :func:`~markovmix.simulate`

    Raises
    ------
    MarkovmixError
        The scene has no flow, or an argument is out of range.
    """
    peclet = scene.peclet if isinstance(scene, PhysicalScene) else None
    chain = as_scene(scene)
    c = compile_scene(chain)
    if c.flow is None:
        raise MarkovmixError(
            f"scene {c.name}: a residence time needs a flow (docs/continuous.md); give the "
            "scene a flow with its throughput and feed"
        )
    f, w = c.flow.throughput, c.columns
    if f <= 0:
        raise MarkovmixError("flow.throughput is 0: nothing passes through, so no residence time")
    pulse = check_count(pulse, "pulse", low=1)
    tail = _transitions(20 * w / f, "20 w / f", "steps") if steps is None else None
    tail = check_count(steps, "steps", low=1) if tail is None else tail
    total = pulse - 1 + tail
    # the feed's rows, the split scene's feed and outflow, and E: a few (total, N) arrays
    check_memory(
        _BYTES_PER_VALUE * total * len(c.names),
        f"following the pulse of transition {pulse} for {tail} transitions",
        "give fewer steps (or an earlier pulse)",
    )
    n = resolve_substeps(c.bound, substeps)
    rows = c.flow.rows(total)
    E, fed, ran = pulse_response(
        c.grid_state, c.nu, c.d, c.lateral, f, rows, total, pulse=pulse,
        profile=c.flow.profile, substeps=n, backend=backend, rule=c.rule,
    )  # fmt: skip
    names = c.names
    stats = {nm: moments(E[:, a]) if fed[a] > 0 else (math.nan,) * 3 for a, nm in enumerate(names)}
    recovered = {nm: stats[nm][2] for nm in names}
    notes: list[str] = [
        f"{nm} is not in the feed of transition {pulse}: it has no residence time"
        for a, nm in enumerate(names)
        if not fed[a] > 0
    ]
    low = [nm for nm in names if np.isfinite(recovered[nm]) and recovered[nm] < 1 - 1e-3]
    status, message = "ok", ""
    if low:
        status = "not converged"
        message = (
            f"only {min(recovered[nm] for nm in low):.3g} of the pulse left within "
            f"{tail} transitions ({', '.join(low)}): follow it for more steps"
        )
    sd = None if feed_sd is None else dict(feed_sd)
    flow = c.flow if sd is None else _with_sd(c, sd)
    measured = window = None
    if flow.sd is not None and np.any(flow.sd > 0):
        measured, window = _measured_vrr(c, flow, vrr_steps, n, backend)
    return ResidenceTime(
        scene_name=c.name,
        components=names,
        E=E,
        pulse=pulse,
        mean={nm: stats[nm][0] for nm in names},
        variance={nm: stats[nm][1] for nm in names},
        recovered=recovered,
        vrr_white={
            nm: vrr_white(E[:, a]) if fed[a] > 0 else math.nan for a, nm in enumerate(names)
        },
        transition_duration=c.transition_duration,
        time_unit=c.time_unit,
        peclet=peclet,
        vrr_measured=measured,
        vrr_window=window,
        backend=ran,
        notes=tuple(notes),
        status=status,
        message=message,
    )


def _with_sd(c: Compiled, sd: Mapping[str, float]) -> CompiledFlow:
    """The scene's flow with the feed fluctuations ``sd`` instead of its own."""
    assert c.flow is not None
    if c.flow.feed is None:
        raise MarkovmixError("feed_sd fluctuates a feed composition; this scene's feed is a file")
    problems = sd_problems(sd, list(c.names), "feed_sd")
    if problems:
        raise MarkovmixError("; ".join(problems))
    arr = np.array([float(sd.get(nm, 0.0)) for nm in c.names])
    return replace(c.flow, sd=arr)


def _measured_vrr(
    c: Compiled, flow: CompiledFlow, vrr_steps: int, substeps: int, backend: Backend
) -> tuple[dict[str, float], tuple[int, int]]:
    """The VRR measured from a run of the scene with the fluctuating ``flow``: the run's
    transitions after the start-up (five mean residence times ``5 w / f``)."""
    start = _transitions(5 * c.columns / flow.throughput, "5 w / f", "vrr_steps")
    total = start + check_count(vrr_steps, "vrr_steps", low=2)
    check_memory(
        _BYTES_PER_VALUE * total * len(c.names),
        f"measuring the VRR over {total} transitions",
        "give fewer vrr_steps",
    )
    rows = flow.rows(total)
    run = march(
        c.grid_state[None],
        c.nu[None],
        np.array([c.d]),
        total,
        grid=Grid(
            np.array([c.lateral]),
            np.array([flow.throughput]),
            rows[None],
            None if flow.profile is None else flow.profile[None],
        ),
        substeps=substeps,
        observe=Observe(sigma=False, outflow=True),
        backend=backend,
        rule=c.rule,
    )
    assert run.outflow is not None
    vrr = measured_vrr(rows, run.outflow[:, 0], start)
    return {nm: float(vrr[a]) for a, nm in enumerate(c.names)}, (start + 1, total)
