"""The command line, ``markovmix``: run, plot, validate, schema, steady, converge, fit, sweep,
design.

Its modules are internal; :func:`main` is the entry point (``markovmix ARGS`` and
``python -m markovmix ARGS`` call it).
"""

from markovmix.cli.app import main

__all__ = ["main"]
