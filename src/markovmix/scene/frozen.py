"""Immutable containers for the fields of a scene, all the way down.

A scene is frozen (``scene.dispersion = 0.9`` is refused), and so is everything inside it:
a matrix or a state is a tuple of tuples, a feed composition a :class:`FrozenDict`, so
that ``scene.initial_state[0][0] = nan`` or ``scene.flow.feed["fine"] = 2`` cannot slip
unvalidated data past the checks into a run. A changed scene is made with
``scene.replace(...)``, which validates it like a new one.

Users still write lists (and numpy arrays): :func:`frozen` turns them into tuples before
validation, and :func:`thawed` turns a dump (``model_dump()``) back into plain lists and
dicts, to edit and validate again. JSON is unchanged either way.

Since every field is immutable and hashable, so is a scene: ``hash(scene)`` and
``scene == other`` compare contents, and a scene can key a cache (a weak reference to it
works too).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Generic, NoReturn, TypeVar, get_args

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    GetCoreSchemaHandler,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)
from pydantic_core import core_schema

__all__ = ["FrozenDict", "FrozenModel", "Matrix", "PerObject", "frozen", "thawed"]

#: A matrix of numbers (rates, velocities): a tuple of rows.
Matrix = tuple[tuple[float, ...], ...]

K = TypeVar("K")
V = TypeVar("V")
T = TypeVar("T")


class FrozenDict(dict[K, V]):
    """A dict that cannot be changed after it is made, and so can be hashed.

    It is a ``dict`` (``json.dumps``, ``isinstance(x, dict)`` and every read work as on
    one); the methods that would change it raise ``TypeError``. ``dict(d)`` or ``d.copy()``
    give a plain, changeable copy.
    """

    __slots__ = ()

    def _refuse(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError(
            "a scene's fields cannot be changed in place; make a changed copy with "
            "scene.replace(...), which validates it"
        )

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(frozenset(self.items()))

    def __reduce__(self) -> tuple[Any, ...]:
        # the default for a dict subclass refills it item by item, which is refused
        return (type(self), (dict(self),))

    def __repr__(self) -> str:
        return f"FrozenDict({dict.__repr__(self)})"

    def copy(self) -> dict[K, V]:
        return dict(self)

    @classmethod
    def __get_pydantic_core_schema__(
        cls, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        # validated (and described in the JSON schema) as the dict it is, then frozen
        args = get_args(source)
        inner = handler.generate_schema(dict[args[0], args[1]] if args else dict)  # type: ignore[valid-type]
        return core_schema.no_info_after_validator_function(cls, inner)


def _freeze_all(items: Iterable[Any]) -> tuple[Any, ...]:
    return tuple(frozen(x) if isinstance(x, _NESTED) else x for x in items)


_NESTED = (list, tuple, dict, np.ndarray, np.generic)


def frozen(value: Any) -> Any:
    """``value`` with every list (and numpy array) turned into a tuple and every numpy
    scalar into a Python number, at every depth, and the values of a dict likewise (the
    dict itself stays a dict: the model it is validated as decides what it becomes).

    Only containers are changed: a string, a number or a model is left as it is, so the
    strict validation after this still refuses what it refused before (a bool array is
    still a list of bools, not of numbers)."""
    if isinstance(value, (np.ndarray, np.generic)):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return _freeze_all(value)
    if isinstance(value, dict):
        return {k: frozen(v) if isinstance(v, _NESTED) else v for k, v in value.items()}
    return value


def thawed(value: Any) -> Any:
    """``value`` with every tuple turned into a list and every mapping into a plain dict,
    at every depth: a dump a user may edit."""
    if isinstance(value, (list, tuple)):
        return [thawed(x) if isinstance(x, (list, tuple, Mapping)) else x for x in value]
    if isinstance(value, Mapping):
        return {
            k: thawed(v) if isinstance(v, (list, tuple, Mapping)) else v for k, v in value.items()
        }
    return value


class FrozenModel(BaseModel):
    """The base of every model of a scene file: strict (no coercion), no unknown fields,
    frozen, with its lists frozen on the way in (:func:`frozen`) and thawed in a dump
    (:func:`thawed`; ``model_dump_json`` and the JSON schema are those of the lists)."""

    # defer_build: a model's validator is built on its first use, not as its class is made,
    # so that importing the scene layer does not build the physical scenes, flows and
    # schedules a chain run never validates. A chain scene's first validation then builds
    # its own tree at once (some 60 ms; about 25 ms less in all than building each model
    # eagerly, measured on the paper's ternary scene)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, defer_build=True)

    @model_validator(mode="before")
    @classmethod
    def _frozen(cls, data: Any) -> Any:
        return frozen(data) if isinstance(data, dict) else data

    @model_serializer(mode="wrap")
    def _thawed(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        out = handler(self)
        return thawed(out) if info.mode == "python" else out


class PerObject(Generic[T, V]):
    """What ``make(obj)`` gives, made once per live object: for immutable objects such as
    scenes, whose derived values (a scene's arrays, a physical scene's chain) a loop of
    small runs would otherwise remake on every call.

    Keyed by identity, not by content (hashing a large scene costs more than using it),
    with a weak reference that drops the entry when the object goes; so an object made
    equal but new is made afresh, and nothing outlives its object.
    """

    def __init__(self, make: Callable[[T], V]) -> None:
        self._make = make
        self._values: dict[int, tuple[weakref.ref[T], V]] = {}

    def __call__(self, obj: T, keep: bool = True) -> V:
        """``make(obj)``, from the record when ``obj`` was seen; ``keep=False`` makes it
        afresh without recording it (for an object whose value depends on more than its
        fields, such as a file it names)."""
        key = id(obj)
        hit = self._values.get(key)
        if hit is not None and hit[0]() is obj:
            return hit[1]
        value = self._make(obj)
        if keep:
            self._values[key] = (weakref.ref(obj, lambda ref: self._forget(key, ref)), value)
        return value

    def _forget(self, key: int, ref: weakref.ref[T]) -> None:
        # only the gone object's own entry: its id may already key a newer object's
        hit = self._values.get(key)
        if hit is not None and hit[0] is ref:
            del self._values[key]

    def __len__(self) -> int:
        return len(self._values)
