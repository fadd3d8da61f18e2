"""Sphinx configuration of the API reference, generated from the docstrings.

Build (CI does, with warnings as errors)::

    python -m sphinx -W --keep-going -b html docs/api build/api
"""

import re
from importlib import metadata

project = "markovmix"
author = "the markovmix developers"
release = metadata.version("markovmix")
version = release

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon"]
# the docstrings are NumPy style
napoleon_google_docstring = False
napoleon_numpy_docstring = True
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"exclude-members": "model_config, model_fields, model_computed_fields"}
html_theme = "alabaster"
exclude_patterns: list[str] = []

# The docstrings write "name : what it is" with the type in prose ("array (T, N), sigma of
# each component"); napoleon would typeset that prose as a type. Move it to the description.
_SECTIONS = ("Parameters", "Attributes", "Other Parameters", "Keyword Arguments")
_ENTRY = re.compile(r"^(?P<name>[A-Za-z_*][\w*, ]*?) : (?P<what>.+)$")


def _prose_types(app, what, name, obj, options, lines):  # noqa: ANN001 - Sphinx's hook
    section = None
    for i, line in enumerate(list(lines)):
        stripped = line.strip()
        if i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}:
            section = stripped
            continue
        if section not in _SECTIONS or line != line.lstrip():
            continue
        m = _ENTRY.match(line)
        if m:
            lines[i] = m["name"] + "\n    " + m["what"]
    lines[:] = "\n".join(lines).split("\n")


def setup(app):  # noqa: ANN001, ANN201 - Sphinx's hook
    app.connect("autodoc-process-docstring", _prose_types, priority=100)  # before napoleon
