"""Arguments of the public entry points, checked in one place per kind.

Each check takes what a user passed and returns it in the form the code uses, or raises
:class:`~markovmix.errors.MarkovmixError` naming the argument, the value and what to give.
Every entry point that takes a seed, a backend, a progress callback, an executor, a
count or a flag calls these, so the same mistake gets the same message
everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, TypeAlias, get_args

import numpy as np

from markovmix.errors import MarkovmixError, shorten

if TYPE_CHECKING:
    from concurrent.futures import Executor

#: The engine's backends: ``auto`` picks one per run (``markovmix.engine.march``).
Backend = Literal["auto", "numpy", "numba"]
BACKENDS: tuple[str, ...] = get_args(Backend)

if TYPE_CHECKING:
    #: A seed: a whole number >= 0, a ``numpy.random.Generator``, or None (fresh entropy).
    Seed: TypeAlias = int | np.random.Generator | None


def __getattr__(name: str) -> Any:
    # Seed is made on first use: naming np.random imports numpy's random machinery (some
    # 20 ms), which a run without a seed never needs; the studies that take seeds import it
    if name == "Seed":
        return int | np.random.Generator | None
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _shown(value: Any) -> str:
    return shorten(repr(value), 60)


def check_backend(backend: Any) -> str:
    """``backend`` if it is one of :data:`BACKENDS`."""
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise MarkovmixError(f"backend is {_shown(backend)}; use one of {', '.join(BACKENDS)}")
    return backend


def check_seed(seed: Any, name: str = "seed") -> np.random.Generator:
    """The generator of ``seed``: a whole number >= 0, a generator (used as it is), or
    None (fresh entropy from the operating system)."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MarkovmixError(
            f"{name} is {_shown(seed)}; give a whole number >= 0 (or None for a fresh one)"
        )
    return np.random.default_rng(int(seed))


def check_seed_value(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as a whole number >= 0 or None (for a result that records the seed it
    used); a generator is refused, since it cannot be written down."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MarkovmixError(
            f"{name} is {_shown(seed)}; give a whole number >= 0 (or None for a fresh one)"
        )
    return int(seed)


def check_progress(progress: Any) -> Callable[[int], None] | None:
    """``progress``: None or a callable taking the count done."""
    if progress is not None and not callable(progress):
        raise MarkovmixError(
            f"progress is {_shown(progress)}; give a function of the number done "
            "(such as markovmix.ProgressBar(total)) or None"
        )
    return progress


def check_count(value: Any, name: str, low: int = 0, high: int | None = None) -> int:
    """``value`` as a whole number in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MarkovmixError(f"{name} is {_shown(value)}; give a whole number >= {low}")
    if value < low or (high is not None and value > high):
        within = f">= {low}" if high is None else f"between {low} and {high}"
        raise MarkovmixError(f"{name} is {int(value)}; give a whole number {within}")
    return int(value)


def check_executor(executor: Any) -> Executor | None:
    """``executor``: None (run in this process) or a :class:`concurrent.futures.Executor`
    (a process pool, or a dask ``Client.get_executor()``)."""
    from concurrent.futures import Executor  # with its logging, only where executors are used

    if executor is not None and not isinstance(executor, Executor):
        raise MarkovmixError(
            f"executor is {_shown(executor)}; give a concurrent.futures.Executor (such as "
            "ProcessPoolExecutor(2), or a dask client's get_executor()) or None to run here"
        )
    return executor


def check_flag(value: Any, name: str) -> bool:
    """``value`` if it is ``True`` or ``False``: a flag given as text (``"no"``) or a
    number would be taken as true by its truth value."""
    if not isinstance(value, (bool, np.bool_)):
        raise MarkovmixError(f"{name} is {_shown(value)}; give True or False")
    return bool(value)
