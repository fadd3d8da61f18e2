"""The package's layers: no module imports another that (directly or not) imports it back,
every import points down the layers, the folders are the layers, and the top level is the
user API.

Every import between markovmix's modules counts, at module level or inside a function (a
lazy import still ties the two modules together), except those under ``if
TYPE_CHECKING:``, which only annotations see.
"""

from __future__ import annotations

import ast
import pydoc
import re
from pathlib import Path

import markovmix

PACKAGE = Path(markovmix.__file__).parent

#: The layers, bottom to top: a module may import from its own package and from the
#: packages of the layers below; CONTRIBUTING.md says what each holds.
LAYERS: list[str] = [
    "errors",  # every error a user can meet, and how it is shown
    "arguments",  # the public entry points' arguments, checked in one place per kind
    "io",  # reading files, the one atomic writer, resource limits, progress
    "measures",  # pure measures of mixing quality and their optima
    "engine",  # the transition (numpy oracle, compiled backend) and the one loop, march
    "scene",  # specs users write, loaded, compiled to arrays
    "results",  # the common result shape, the chain's result, its file formats
    "solvers",  # simulate, the continuous-time model, the steady state, convergence
    "studies",  # sweeps, designs, the uncertainty of a prediction
    "fitting",  # measurements, chain and physical fits
    "plot",  # figures (the plot extra)
    "cli",  # the command line
    "__init__",  # the namespace: the user API
]


def layer_of(module: str) -> str:
    """The layer of a module: its package (``engine`` for ``engine.march``), or itself."""
    head = module.split(".")[0]
    return "__init__" if head == "__main__" else head


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:``."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            out.update(id(n) for n in ast.walk(node))
    return out


def _name(path: Path) -> str:
    """``_engine``, ``cli._main``, ``plot`` (a package's ``__init__``), ``__init__``."""
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    paths = [p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts]
    modules = {_name(p) for p in paths}
    graph: dict[str, set[str]] = {}
    for path in paths:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_only(tree)
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path.name}: relative import (the code uses absolute)"
                mod = node.module or ""
                if mod == "markovmix":
                    deps.update(a.name for a in node.names)
                elif mod.startswith("markovmix."):
                    sub = mod.removeprefix("markovmix.")
                    deps.add(sub)
                    deps.update(f"{sub}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(
                    a.name.removeprefix("markovmix.")
                    for a in node.names
                    if a.name.startswith("markovmix.")
                )
        me = _name(path)
        graph[me] = (deps & modules) - {me}
        if "__version__" in deps:  # the version lives in the package's namespace
            graph[me].add("__init__")
        graph[me].discard(me)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m) :] + [m]
            if m not in state and (c := visit(m)):
                return c
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_no_import_cycles():
    g = import_graph()
    # the CLI reads the version from the namespace, which never imports the CLI back
    g = {k: v - {"__init__"} for k, v in g.items()}
    cycle = find_cycle(g)
    assert cycle is None, " -> ".join(cycle or [])


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_every_module_has_a_layer():
    unplaced = sorted(m for m in import_graph() if layer_of(m) not in LAYERS)
    assert not unplaced, f"modules outside every layer: {unplaced}"


def test_the_layers_point_one_way():
    level = {name: i for i, name in enumerate(LAYERS)}
    up = [
        f"{m} ({layer_of(m)}) imports {d} ({layer_of(d)})"
        for m, deps in import_graph().items()
        for d in sorted(deps)
        if level[layer_of(d)] > level[layer_of(m)]
        and not (layer_of(m) == "cli" and d == "__init__")  # the version, for --version
    ]
    assert not up, "\n".join(up)


def test_the_package_reads_as_its_layers():
    """``src/markovmix/`` holds the layers and nothing else, and CONTRIBUTING.md describes
    each one, so that the folders and the text that explains them cannot drift apart."""
    entries = {p.stem for p in PACKAGE.glob("*.py")} | {
        p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()
    }
    assert entries == set(LAYERS) | {"__main__"}
    for name in LAYERS[:-1]:
        if (PACKAGE / name).is_dir():
            doc = ast.get_docstring(ast.parse((PACKAGE / name / "__init__.py").read_text()))
            assert doc, f"{name}/__init__.py says what the layer holds"
    guide = (PACKAGE.parents[1] / "CONTRIBUTING.md").read_text(encoding="utf-8")
    for name in LAYERS[:-1]:
        shown = f"`{name}/`" if (PACKAGE / name).is_dir() else f"`{name}`"
        assert shown in guide, f"CONTRIBUTING.md does not describe the layer {shown}"
    g = import_graph()
    for m, deps in g.items():  # the figures are reached only from the command line
        if layer_of(m) not in ("plot", "cli") and m != "__main__":
            assert not {d for d in deps if layer_of(d) in ("plot", "cli")}, m


def test_the_top_level_is_the_user_api():
    import markovmix as mm

    for name in mm.__all__:
        assert getattr(mm, name) is not None, name
    # the heavy layers load on first use, and a function is not shadowed by its module
    assert callable(mm.fit) and callable(mm.solve_steady) and callable(mm.solve_continuous)
    assert {"simulate", "Scene", "PhysicalScene", "march", "sweep", "fit_physical"} <= set(
        mm.__all__
    )
    assert "transition_matrices" not in mm.__all__  # kernel internals stay out of it


def test_help_shows_the_api_and_the_layers():
    text = pydoc.render_doc(markovmix, renderer=pydoc.plaintext)
    contents = text.split("PACKAGE CONTENTS")[1].split("\n\n")[0].split()
    shown = sorted(c for c in contents if c != "(package)")
    assert shown == sorted(set(LAYERS[:-1]) | {"__main__"}), shown
    for name in markovmix.__all__:  # each documented as an entry of its own
        assert re.search(rf"^    (class )?{name}\b", text, re.M), name


def test_the_api_reference_lists_every_public_name():
    import markovmix.plot

    rst = (PACKAGE.parents[1] / "docs" / "api" / "index.rst").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\.\. auto(?:function|class|exception):: (\w+)$", rst, re.M))
    missing = (set(markovmix.__all__) | set(markovmix.plot.__all__) | {"main"}) - listed
    assert not missing, f"add to docs/api/index.rst: {sorted(missing)}"


def test_importing_markovmix_loads_no_scipy_solver_or_statistics():
    """`markovmix run` starts in a fraction of a second: the ODE, optimisation and
    statistics layers of scipy load only when a feature needs them."""
    import subprocess
    import sys

    code = (
        "import sys, markovmix; "
        "print(sorted(m for m in ('scipy.stats', 'scipy.optimize', 'scipy.integrate') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_error_a_user_can_meet_is_importable_from_the_top_level():
    """Errors live in one module, and each one is a name of the API (and so of the API
    reference, by the test above)."""
    import inspect

    import markovmix.errors as errors

    defined = {
        n
        for n, obj in vars(errors).items()
        if inspect.isclass(obj) and issubclass(obj, errors.MarkovmixError)
    }
    assert defined <= set(markovmix.__all__), sorted(defined - set(markovmix.__all__))
    for path in PACKAGE.rglob("*.py"):  # and no error class is defined anywhere else
        if path.name == "errors.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                bases = {getattr(b, "id", getattr(b, "attr", "")) for b in node.bases}
                assert not bases & (defined | {"Exception"}), f"{path.name}: {node.name}"
