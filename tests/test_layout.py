"""The package's layers: no module imports another that (directly or not) imports it back.

Every import between markovmix's modules counts, at module level or inside a function (a
lazy import still ties the two modules together), except those under ``if
TYPE_CHECKING:``, which only annotations see.
"""

from __future__ import annotations

import ast
from pathlib import Path

import markovmix

PACKAGE = Path(markovmix.__file__).parent


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:``."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            out.update(id(n) for n in ast.walk(node))
    return out


def import_graph() -> dict[str, set[str]]:
    modules = {p.stem for p in PACKAGE.glob("*.py")}
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_only(tree)
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip or not isinstance(node, ast.ImportFrom) or node.level != 1:
                continue
            if node.module:
                deps.add(node.module.split(".")[0])
            else:  # from . import x
                deps.update(a.name for a in node.names)
        graph[path.stem] = (deps & modules) - {path.stem, "__init__"}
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
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle or [])


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_layers_point_one_way():
    g = import_graph()
    # the core never reaches up to the facade, the CLI or the optional layers
    core = ("kernel", "engine", "_compiled", "spec", "compile", "observables", "files")
    upper = {
        "simulate",
        "cli",
        "cliargs",
        "fitcli",
        "sweepcli",
        "plotting",
        "fitplot",
        "export",
        "sweeps",
        "designs",
        "fitting",
        "physfit",
    }
    for name in core:
        assert not g[name] & upper, (name, g[name] & upper)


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
