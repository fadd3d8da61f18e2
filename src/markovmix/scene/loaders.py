"""Loading scenes: from a built-in name, a JSON file or a dict, chain or physical.

The one place that knows both kinds of scene file: a file with a ``height`` is a
:class:`~markovmix.scene.physical.PhysicalScene` and is discretised at its own cells and ``dt``;
any other is a chain :class:`~markovmix.scene.spec.Scene`.
"""

from __future__ import annotations

import functools
import os
from typing import TYPE_CHECKING, Any, ForwardRef, TypeAlias, Union

from markovmix.errors import MarkovmixError, SceneLoadError, shorten
from markovmix.io.files import builtin_scenes, parse_json, read_source
from markovmix.scene.frozen import PerObject
from markovmix.scene.spec import Scene

# The physical scene's module loads only where a physical scene is met: a chain run never
# builds its models (the functions below import it where they need it)
if TYPE_CHECKING:
    from markovmix.scene.physical import PhysicalScene

    #: What the entry points take as a scene: a :class:`Scene` or :class:`PhysicalScene`,
    #: the name of a built-in scene, the path of a scene JSON file, or its object as a dict.
    SceneLike: TypeAlias = Scene | PhysicalScene | str | os.PathLike[str] | dict[str, Any]
else:
    # the same at run time, the physical scene named by its module (typing resolves the
    # name once that module is loaded, as the API reference does)
    SceneLike = Union[  # noqa: UP007 - a ForwardRef takes no |
        Scene,
        ForwardRef("PhysicalScene", module="markovmix.scene.physical"),
        str,
        os.PathLike[str],
        dict[str, Any],
    ]


def _object(source: str | os.PathLike[str] | dict[str, Any]) -> dict[str, Any]:
    """The JSON object of a scene: a dict as it is, else a built-in name or a file, read."""
    if isinstance(source, dict):
        return source
    text, label = read_source(source)
    data = parse_json(text, label)
    if not isinstance(data, dict):
        raise SceneLoadError(
            f"{label}: a scene is a JSON object {{...}}, got {type(data).__name__}"
        )
    return data


def load_scene(source: str | os.PathLike[str] | dict[str, Any]) -> Scene:
    """Load and validate a scene from a built-in name, a JSON file or a dict.

    A physical scene (an object with a ``height``, see :mod:`markovmix.scene.physical`) is
    validated as a :class:`~markovmix.scene.physical.PhysicalScene` and discretised at its
    own ``cells`` and ``dt``; :func:`load_physical` keeps it physical.

    Raises
    ------
    SceneLoadError
        The file is missing, unreadable or not JSON.
    pydantic.ValidationError
        The content is not a valid scene; every problem is listed.
    """
    if isinstance(source, str) and source in builtin_scenes():
        return _builtin(source)
    scene = load_any(source)
    return scene if isinstance(scene, Scene) else scene.to_scene()


@functools.cache
def _builtin(name: str) -> Scene:
    """A built-in scene, read and validated once: the package's files do not change while
    it runs, and the scene is immutable, so ``simulate("paper-ternary")`` in a loop need not
    read and validate it at every call."""
    scene = load_any(name)
    return scene if isinstance(scene, Scene) else scene.to_scene()


def load_physical(source: str | os.PathLike[str] | dict[str, Any]) -> PhysicalScene:
    """Load and validate a :class:`~markovmix.scene.physical.PhysicalScene` (heights, layers,
    transport coefficients in physical units) from a JSON file, a built-in name or a dict.

    Raises
    ------
    SceneLoadError
        The file is missing, unreadable or not JSON.
    pydantic.ValidationError
        The content is not a valid physical scene; every problem is listed.
    """
    from markovmix.scene.physical import PhysicalScene

    return PhysicalScene.model_validate(_object(source))


def load_any(source: str | os.PathLike[str] | dict[str, Any]) -> Scene | PhysicalScene:
    """A scene as its file declares it: a :class:`PhysicalScene` where the object has a
    ``height`` (so that its physical fields can be varied or fitted), else a chain
    :class:`Scene`. Raises as :func:`load_scene`."""
    data = _object(source)
    if "height" in data:
        from markovmix.scene.physical import PhysicalScene

        return PhysicalScene.model_validate(data)
    return Scene.model_validate(data)


def as_scene(obj: Any) -> Scene:
    """``obj`` as a :class:`Scene`: a scene as it is, a physical scene discretised at its
    own cells and ``dt``, or a built-in name, a path or a dict loaded by :func:`load_scene`.

    Raises
    ------
    MarkovmixError
        ``obj`` is none of these (the message says what was given).
    SceneLoadError, pydantic.ValidationError
        As :func:`load_scene`.
    """
    if isinstance(obj, Scene):
        return obj
    if isinstance(obj, (str, os.PathLike, dict)):
        return load_scene(obj)
    from markovmix.scene.physical import PhysicalScene  # a chain scene returned above

    if isinstance(obj, PhysicalScene):
        return _CHAINS(obj)
    raise MarkovmixError(
        f"scene is {type(obj).__name__} {shorten(repr(obj), 60)}; give a Scene, a built-in "
        f"scene name ({', '.join(builtin_scenes())}), a path to a scene JSON file or a dict"
    )


def _chain(scene: PhysicalScene) -> Scene:
    return scene.to_scene()


#: Every live physical scene's chain at its own cells and dt (physical scenes are
#: immutable too, and discretising one costs more than a small run).
_CHAINS: PerObject[PhysicalScene, Scene] = PerObject(_chain)


def as_scenes(objs: Any) -> list[Scene]:
    """A list of scenes from a sequence of what :func:`as_scene` takes (one scene alone is
    refused: iterating a name would give its letters)."""
    from markovmix.scene.physical import PhysicalScene

    if isinstance(objs, (str, os.PathLike, dict, Scene, PhysicalScene)) or not hasattr(
        objs, "__iter__"
    ):
        raise MarkovmixError(
            f"scenes is {type(objs).__name__}, not a list of scenes; give a list such as "
            "[scene1, scene2] (simulate runs a single scene)"
        )
    return [as_scene(x) for x in objs]
