"""Scenes: what users write, validated, loaded and compiled to plain arrays.

- :mod:`~markovmix.scene.spec`: the chain's :class:`Scene` (pydantic; validates only);
- :mod:`~markovmix.scene.physical`: :class:`PhysicalScene`, in physical units, and its
  discretisation;
- :mod:`~markovmix.scene.loaders`: built-in names, JSON files and dicts to scenes (the
  built-in files are in ``builtin/``);
- :mod:`~markovmix.scene.compile`: a scene as the arrays the engine takes;
- :mod:`~markovmix.scene.fields`: the numeric fields of a scene by name
  (``segregation_rates[0][2]``), and a scene with some of them set;
- :mod:`~markovmix.scene.batch`: many variants of one chain scene validated and compiled
  at once, as arrays.
"""
