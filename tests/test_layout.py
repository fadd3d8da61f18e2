"""The package's layers: no module imports another that (directly or not) imports it back,
every import points down the layers, and the top level is the user API and nothing else.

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

# bottom to top; a module may import from its own layer and the layers below it
LAYERS: list[tuple[str, set[str]]] = [
    ("ground", {"_errors", "_progress", "_observables", "_compiled", "_reference"}),
    ("files and resources", {"_files", "_export", "_limits"}),
    ("the transition", {"_kernel"}),
    ("scenes", {"_spec", "_physical", "_loaders", "_compile"}),
    ("the engine", {"_engine"}),
    ("measures and results", {"_quality", "_result"}),
    ("continuous model and steady state", {"_continuous", "_steady", "_convergence"}),
    ("running scenes", {"_simulate"}),
    (
        "fits and studies",
        {
            "_data",
            "_thin_layer",
            "_fit_parameters",
            "_fit_model",
            "_synthetic",
            "_fitting",
            "_physfit",
            "_sweeps",
            "_designs",
            "_uncertainty",
        },
    ),
    (
        "leaves: figures, the command line, the namespace",
        {
            "plot",
            "plot._figures",
            "plot._fit",
            "plot._design",
            "cli",
            "cli._main",
            "cli._args",
            "cli._fit",
            "cli._sweep",
            "__init__",
            "__main__",
        },
    ),
]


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
    placed = [m for _, mods in LAYERS for m in mods]
    assert len(placed) == len(set(placed)), "a module in two layers"
    assert set(placed) == set(import_graph()), "a module without a layer, or a layer entry gone"


def test_the_layers_point_one_way():
    level = {m: i for i, (_, mods) in enumerate(LAYERS) for m in mods}
    up = [
        f"{m} ({LAYERS[level[m]][0]}) imports {d} ({LAYERS[level[d]][0]})"
        for m, deps in import_graph().items()
        for d in sorted(deps)
        if level[d] > level[m] and not (m.startswith("cli") and d == "__init__")
    ]
    assert not up, "\n".join(up)


def test_only_the_leaves_are_public_and_only_the_cli_reaches_the_figures():
    names = {p.stem for p in PACKAGE.glob("*.py")} | {
        p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()
    }
    assert {n for n in names if not n.startswith("_")} == {"cli", "plot"}
    for sub in ("cli", "plot"):
        inner = {p.stem for p in (PACKAGE / sub).glob("*.py")} - {"__init__"}
        assert all(n.startswith("_") for n in inner), (sub, inner)
    g = import_graph()
    for m, deps in g.items():
        if not (m.startswith(("plot", "cli")) or m in ("__init__", "__main__")):
            assert not {d for d in deps if d.startswith(("plot", "cli"))}, m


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


def test_help_shows_the_api_and_no_public_internals():
    text = pydoc.render_doc(markovmix, renderer=pydoc.plaintext)
    contents = text.split("PACKAGE CONTENTS")[1].split("\n\n")[0].split()
    public = [c for c in contents if not c.startswith("_") and c != "(package)"]
    assert public == ["cli", "plot"], public  # the rest is underscored: internal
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
