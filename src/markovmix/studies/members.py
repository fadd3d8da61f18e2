"""The members of a study: every variant validated and compiled in the calling process,
as arrays ready to be cut into chunks.

A study gives its points in :class:`PointGroup` s: a scene and the values of the varied
fields of each of its members (a sweep has one group; a design one per loading of the bed).
:func:`build_members` makes of them

- :class:`Block` s, the members that can run: members of one shape (components, cells) and
  one exchange rule, as arrays with a row per member (state, rates, dispersion, validity
  bound, steps, substeps, transition duration);
- the message of every member that cannot (a value its scene refuses, a discretisation
  that fails), which becomes its row.

A chain scene whose varied fields are only ``dispersion`` and ``segregation_rates[a][b]``
(of the scene or of a stage of its schedule) is built by
:func:`markovmix.scene.batch.compile_variants`, all members at once, by the scene's own
rules; any other is built member by member (:func:`markovmix.scene.fields.vary_scene`).
Both give the same arrays and messages, bit for bit (``tests/test_sweeps.py``).

Members of a scene with a schedule keep their stages (a block holds members of one
schedule structure: the same stages, of the same lengths), and run through
:func:`markovmix.solvers.chain.march_schedule`. A study runs closed chains: a scene with
columns or a flow is refused as a whole (:func:`check_closed`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend
from markovmix.engine.march import resolve_backend, resolve_substeps
from markovmix.errors import MarkovmixError, format_validation_error
from markovmix.io.limits import check_memory, check_run, run_bytes
from markovmix.scene.batch import batchable, compile_variants
from markovmix.scene.compile import Compiled, CompiledStage, compile_scene
from markovmix.scene.fields import AnyScene, vary_scene
from markovmix.scene.loaders import as_scene, load_any
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

__all__ = [
    "Block",
    "Members",
    "PointGroup",
    "build_members",
    "check_closed",
    "load_base",
    "member_message",
]

#: The label of a member's validation message.
LABEL = "the varied scene"


def load_base(source: Any) -> AnyScene:
    """The scene a study varies: a physical scene stays physical (so that its physical
    fields can vary), everything else is read as :func:`markovmix.scene.loaders.as_scene`
    reads it.

    Raises
    ------
    SceneLoadError, pydantic.ValidationError, MarkovmixError
        As :func:`markovmix.scene.loaders.load_scene`.
    """
    if isinstance(source, (Scene, PhysicalScene)):
        return source
    if isinstance(source, (str, os.PathLike, dict)):
        return load_any(source)
    return as_scene(source)


def check_closed(base: Any) -> None:
    """Refuse a scene of several columns or with a flow: a study's members are closed
    chains (their curves are read with the initial mean contents, which a flow changes).

    Raises
    ------
    MarkovmixError
        The scene has columns or a flow.
    """
    columns = getattr(base, "columns", 1)
    if columns > 1 or getattr(base, "flow", None) is not None:
        what = "a flow" if getattr(base, "flow", None) is not None else f"{columns} columns"
        raise MarkovmixError(
            f"the scene has {what}; sweeps and designs run closed vessels of one column. "
            "Run the variants of a grid or a continuous mixer with simulate_batch (or "
            "markovmix run, one scene at a time)"
        )


def member_message(exc: BaseException) -> str:
    """A member's error on one line (its row's status)."""
    if isinstance(exc, ValidationError):
        text = format_validation_error(exc, LABEL).replace(" (scene): ", " ")
    else:
        text = str(exc)
    return " ".join(text.split())


@dataclass(frozen=True)
class PointGroup:
    """Members that vary one scene: ``scene`` (None where it could not be built: every
    member then has ``error``), and the values of each member's varied fields; the
    members are numbered from ``start``."""

    scene: AnyScene | None
    start: int
    points: Sequence[Mapping[str, float]]
    error: str | None = None


@dataclass(frozen=True)
class Block:
    """Members of one shape (N, m) and one exchange rule, as arrays: row ``k`` is member
    ``index[k]``.

    Attributes
    ----------
    index : array (B,) of the members' numbers in the study
    state : array (B, N, m), the initial states (a read-only broadcast view where the
        members share one)
    nu : array (B, N, N); d, bound : arrays (B,): rates, dispersion and validity bound
    steps, substeps : arrays (B,) of whole numbers: each member's horizon and substeps
    durations : each member's transition duration (None: no time)
    names, rule : the component names and the exchange rule
    schedules : with a schedule, each member's compiled stages (all of one
        :attr:`structure`); None without
    stage_substeps : with a schedule, each member's substeps of every stage (what
        ``substeps`` resolves to by the stage's bound), and ``substeps`` the largest of them
    spec : the study's substeps as given (an integer or ``"auto"``)
    """

    index: np.ndarray
    state: np.ndarray
    nu: np.ndarray
    d: np.ndarray
    bound: np.ndarray
    steps: np.ndarray
    substeps: np.ndarray
    durations: tuple[float | None, ...]
    names: tuple[str, ...]
    rule: str
    schedules: tuple[tuple[CompiledStage, ...], ...] | None = None
    stage_substeps: tuple[tuple[int, ...], ...] | None = None
    spec: int | str = 1

    @property
    def size(self) -> int:
        return int(self.index.shape[0])

    @property
    def structure(self) -> tuple[tuple[str, int], ...] | None:
        """The kinds and lengths of the members' stages (None without a schedule)."""
        return None if not self.schedules else structure(self.schedules[0])

    @property
    def shape(self) -> tuple[int, int]:
        """``(N, m)`` of every member."""
        return int(self.state.shape[1]), int(self.state.shape[2])


@dataclass(frozen=True)
class Members:
    """Every member of a study: the :class:`Block` s of those that run, and the one-line
    message of each that cannot, by member number."""

    size: int
    blocks: list[Block]
    errors: dict[int, str]

    @property
    def timed(self) -> bool:
        """Whether any member that runs has a transition duration."""
        return any(dt is not None for b in self.blocks for dt in b.durations)

    @property
    def rules(self) -> list[str]:
        return [b.rule for b in self.blocks]

    def check_memory(self, chunk: int, at_once: int = 1) -> None:
        """The sigma histories of the chunks that run at once must fit (checked before any
        run): ``at_once`` chunks (a pool's workers, each holding its own) of the longest
        member's horizon and shape, as full as the members allow."""
        if not self.blocks:
            return
        count = sum(b.size for b in self.blocks)
        # the longest member, the first in member order among equals
        best: tuple[int, int, Block] | None = None
        for b in self.blocks:
            k = int(b.steps.max())
            first = int(b.index[b.steps == k].min())
            if best is None or (k, -first) > (best[0], -best[1]):
                best = (k, first, b)
        assert best is not None
        if at_once <= 1 or count <= chunk:
            check_run(best[0], *best[2].shape, batch=min(chunk, count))
            return
        steps, (n, m) = best[0], best[2].shape
        batch = min(count, chunk * at_once)
        check_memory(
            run_bytes(steps, n, m, batch=batch),
            f"{-(-batch // chunk)} chunks at once (one per worker) of up to {chunk} members "
            f"of {steps} transitions of {n} components x {m} cells",
            "use a smaller --chunk or fewer --workers (or fewer steps)",
        )

    def backend(self, backend: Backend) -> tuple[Backend, tuple[str, ...]]:
        """The one backend every chunk uses, chosen once for the whole study's work (at the
        shape of the first member that runs), and the note of the choice."""
        running = [b for b in self.blocks if b.size]
        if not running:
            return resolve_backend(backend, 1, 1, 1, 0)
        first = min(running, key=lambda b: int(b.index.min()))
        work = sum(int(np.dot(b.steps, b.substeps)) for b in running)
        return resolve_backend(backend, 1, *first.shape, work)


def structure(stages: tuple[CompiledStage, ...] | None) -> tuple[tuple[str, int], ...] | None:
    """A schedule's kinds and lengths of stages: what members marched together share."""
    return None if stages is None else tuple((st.kind, st.steps) for st in stages)


def _stage_substeps(stages: tuple[CompiledStage, ...], substeps: int | str) -> tuple[int, ...]:
    """The substeps of every run stage, as :func:`markovmix.solvers.chain.march_schedule`
    resolves them from the stage's bound."""
    return tuple(resolve_substeps(st.bound, substeps) for st in stages if st.kind == "run")


def _scheduled(block: Block, cs: list[Compiled], substeps: int | str) -> Block:
    """``block`` with its members' schedules (``cs``: the members compiled), where they have
    one."""
    if not cs or cs[0].schedule is None:
        return block
    schedules = tuple(c.schedule for c in cs if c.schedule is not None)
    per_stage = tuple(_stage_substeps(st, substeps) for st in schedules)
    return dataclasses.replace(
        block,
        schedules=schedules,
        stage_substeps=per_stage,
        substeps=np.array([max(k, default=1) for k in per_stage], dtype=np.int64),
        spec=substeps,
    )


def _substeps(bound: np.ndarray, substeps: int | str) -> np.ndarray:
    """Each member's substeps, by :func:`markovmix.engine.march.resolve_substeps`."""
    if substeps != "auto":
        return np.full(bound.shape, resolve_substeps(1.0, substeps), dtype=np.int64)
    return np.array([resolve_substeps(b, "auto") for b in bound.tolist()], dtype=np.int64)


def _batched(scene: Scene, group: PointGroup, substeps: int | str) -> tuple[Block, dict[int, str]]:
    """The members of a group of one chain scene and batch fields, built at once by
    :func:`~markovmix.scene.batch.compile_variants`."""
    fields = list(group.points[0]) if group.points else []
    columns = {k: np.array([p[k] for p in group.points], dtype=float) for k in fields}
    v = compile_variants(scene, columns)
    errors = {group.start + i: member_message(exc) for i, exc in v.errors.items()}
    ok = np.flatnonzero(v.ok)
    B = ok.size
    n, m = v.state.shape
    bound = v.bound[ok]
    block = Block(
        index=group.start + ok,
        state=np.broadcast_to(v.state, (B, n, m)),
        nu=v.nu[ok],
        d=v.d[ok],
        bound=bound,
        steps=np.full(B, v.base.steps, dtype=np.int64),
        substeps=_substeps(bound, substeps),
        durations=(v.base.transition_duration,) * B,
        names=v.base.names,
        rule=v.base.rule,
    )
    if v.base.schedule is not None:
        block = _scheduled(block, [v.member(int(i)) for i in ok], substeps)
    return block, errors


def _one_by_one(
    group: PointGroup, substeps: int | str
) -> tuple[list[tuple[int, Compiled, int]], dict[int, str]]:
    """The members of a group built one by one: ``(member, compiled, substeps)`` of each
    that runs, and the message of each that cannot."""
    built: list[tuple[int, Compiled, int]] = []
    errors: dict[int, str] = {}
    for j, p in enumerate(group.points):
        i = group.start + j
        if group.scene is None:
            errors[i] = group.error or "the scene could not be built"
            continue
        try:
            c = compile_scene(vary_scene(group.scene, p))
            built.append((i, c, resolve_substeps(c.bound, substeps)))
        except (ValidationError, MarkovmixError, ValueError, OverflowError) as exc:
            errors[i] = member_message(exc)
    return built, errors


def _stacked(built: Iterable[tuple[int, Compiled, int]], substeps: int | str) -> list[Block]:
    """Blocks of members built one by one: one per shape, exchange rule and schedule
    structure."""
    groups: dict[Any, list[tuple[int, Compiled, int]]] = {}
    for item in built:
        c = item[1]
        groups.setdefault((*c.state.shape, c.rule, structure(c.schedule)), []).append(item)
    blocks = []
    for (_n, _m, rule, _st), items in sorted(groups.items(), key=lambda kv: repr(kv[0])):
        cs = [c for _, c, _ in items]
        block = Block(
            index=np.array([i for i, _, _ in items], dtype=np.int64),
            state=np.stack([c.state for c in cs]),
            nu=np.stack([c.nu for c in cs]),
            d=np.array([c.d for c in cs]),
            bound=np.array([c.bound for c in cs]),
            steps=np.array([c.steps for c in cs], dtype=np.int64),
            substeps=np.array([k for _, _, k in items], dtype=np.int64),
            durations=tuple(c.transition_duration for c in cs),
            names=cs[0].names,
            rule=rule,
        )
        blocks.append(_scheduled(block, cs, substeps))
    return blocks


def build_members(groups: Sequence[PointGroup], substeps: int | str = 1) -> Members:
    """Build and compile every member of ``groups`` (module docstring); ``substeps`` (an
    integer, already checked, or ``"auto"``) is resolved per member.

    Every group of a chain scene whose points vary only the fields
    :func:`~markovmix.scene.batch.compile_variants` takes (or nothing, for a single member)
    is built by it; the others one by one. A member that cannot be built keeps its message.
    """
    blocks: list[Block] = []
    errors: dict[int, str] = {}
    built: list[tuple[int, Compiled, int]] = []
    for g in groups:
        scene = g.scene
        check_closed(scene)
        fields = list(g.points[0]) if g.points else []
        if isinstance(scene, PhysicalScene) and not fields and len(g.points) == 1:
            try:  # the loading alone: its chain scene is the one member
                scene = scene.to_scene()
            except (ValidationError, MarkovmixError, ValueError) as exc:
                errors[g.start] = member_message(exc)
                continue
        if isinstance(scene, Scene) and batchable(scene, fields) and (fields or len(g.points) == 1):
            block, refused = _batched(scene, g, substeps)
            blocks.append(block)
            errors.update(refused)
        else:
            got, refused = _one_by_one(g, substeps)
            built += got
            errors.update(refused)
    blocks += _stacked(built, substeps)
    size = sum(len(g.points) for g in groups)
    return Members(size=size, blocks=_merged(b for b in blocks if b.size), errors=errors)


def _merged(blocks: Iterable[Block]) -> list[Block]:
    """One block per shape, exchange rule and schedule structure (a design's loadings, each
    a block of its own, are then chunked together), in the order each first appears."""
    by_key: dict[Any, list[Block]] = {}
    for b in blocks:
        by_key.setdefault((*b.shape, b.rule, b.structure), []).append(b)
    out = []
    for parts in by_key.values():
        if len(parts) == 1:
            out.append(parts[0])
            continue
        out.append(
            Block(
                index=np.concatenate([b.index for b in parts]),
                state=np.concatenate([b.state for b in parts]),
                nu=np.concatenate([b.nu for b in parts]),
                d=np.concatenate([b.d for b in parts]),
                bound=np.concatenate([b.bound for b in parts]),
                steps=np.concatenate([b.steps for b in parts]),
                substeps=np.concatenate([b.substeps for b in parts]),
                durations=tuple(dt for b in parts for dt in b.durations),
                names=parts[0].names,
                rule=parts[0].rule,
                schedules=None
                if parts[0].schedules is None
                else tuple(st for b in parts for st in b.schedules or ()),
                stage_substeps=None
                if parts[0].stage_substeps is None
                else tuple(k for b in parts for k in b.stage_substeps or ()),
                spec=parts[0].spec,
            )
        )
    return out
