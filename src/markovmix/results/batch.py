"""What :func:`~markovmix.simulate_batch` produced: the batch's arrays, with a
:class:`~markovmix.results.chain.Result` for each member made only when it is asked for.

A batch of 10^4 scenes keeps its curves as a few arrays; making a result object per member
costs more than the march itself, so ``batch[i]`` makes member ``i``'s when it is asked
for, and the arrays serve whole-batch questions without any.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, overload

import numpy as np

from markovmix.engine.march import Run
from markovmix.results.base import ResultBase
from markovmix.results.chain import Result, result_of
from markovmix.scene.compile import Compiled


class Members(Protocol):
    """What a batch result needs of its members: how many, each one compiled, and the
    component names they share (``()`` where they differ)."""

    def __len__(self) -> int: ...

    def member(self, i: int) -> Compiled: ...

    @property
    def names(self) -> tuple[str, ...]: ...


@dataclass(frozen=True, repr=False)
class BatchResult(ResultBase, Sequence[Result]):
    """The members of a batch run, as arrays; ``batch[i]`` is member ``i``'s
    :class:`~markovmix.results.chain.Result`, equal to :func:`~markovmix.simulate` of it.

    Attributes
    ----------
    sigma : array (steps+1, B, N), every member's sigma curves
    final : array (B, N, m) (a grid: (B, w, N, m)), every member's final state
    states : array (steps+1, B, N, m) (a grid: (steps+1, B, w, N, m)) or None
    outflow : array (steps, B, N) or None (with flow)
    steps : transitions run; backend : the engine's backend that ran
    values : for a batch of one scene's variants, ``{field: array (B,)}``, each member's
        values of the varied fields; else empty
    """

    kind = "batch"

    batch: Members
    steps: int
    run: Run
    status: str = "ok"
    message: str = ""
    values: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.batch)

    @overload
    def __getitem__(self, i: int) -> Result: ...

    @overload
    def __getitem__(self, i: slice) -> list[Result]: ...

    def __getitem__(self, i: int | slice) -> Result | list[Result]:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"member {i} of a batch of {n}")
        k = i % n
        return result_of(self.batch.member(k), self.steps, self.run, k)

    def __iter__(self) -> Iterator[Result]:
        return (self[i] for i in range(len(self)))

    @property
    def scene_name(self) -> str:  # type: ignore[override]
        if self.values:
            return f"batch of {len(self)} variants of {self.batch.member(0).name}"
        return f"batch of {len(self)} scenes"

    @property
    def components(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.batch.names

    @property
    def notes(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.run.notes

    @property
    def backend(self) -> str:
        return self.run.backend

    @property
    def sigma(self) -> np.ndarray:
        assert self.run.sigma is not None
        return self.run.sigma

    @property
    def final(self) -> np.ndarray:
        return self.run.final

    @property
    def states(self) -> np.ndarray | None:
        return self.run.states

    @property
    def final_state(self) -> np.ndarray:
        return self.run.final

    @property
    def outflow(self) -> np.ndarray | None:
        return self.run.outflow

    @property
    def time(self) -> None:
        return None  # each member has its own transition duration

    @property
    def optimum_mixture(self) -> np.ndarray:
        """Array (B,): each member's whole-mixture optimum on sigma, in transitions (the
        first transition within the noise floor of the smallest sigma)."""
        return np.array([r.optimum_mixture for r in self], dtype=np.int64)

    def _header(self) -> str:
        return (
            f"{self.scene_name}: {len(self.components) or 'various'} components, "
            f"{self.steps} transitions, on {self.backend}"
        )

    def _lines(self) -> list[str]:
        shown = min(len(self), 5)
        lines = [
            f"  {self._label(i)}: optimum after {self[i].optimum_mixture} transitions"
            for i in range(shown)
        ]
        if len(self) > shown:
            lines.append(f"  ... and {len(self) - shown} more (batch[i] is member i's result)")
        return lines

    def _label(self, i: int) -> str:
        """Member ``i`` in a summary: its scene's name, or its values of the varied fields."""
        if self.values:
            return ", ".join(f"{k} = {float(v[i]):g}" for k, v in self.values.items())
        return self.batch.member(i).name

    def _own_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"steps": self.steps, "backend": self.backend}
        if self.values:
            out["values"] = {k: np.asarray(v).tolist() for k, v in self.values.items()}
        out["members"] = [r.to_dict() for r in self]
        return out
