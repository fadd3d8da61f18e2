"""What the command's start-up loads: ``import markovmix`` and ``markovmix run`` load only
the layers they use, so that the start-up cannot slowly regress as layers grow.

These are tests of which modules load, not timed tests: the time itself is a goal of
``benchmarks/engine_bench.py`` (the start-up). Each check runs in a new process, since this
one has imported everything already.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import markovmix
from markovmix.cli.app import COMMANDS, build_parser, command_of, main

PACKAGE = Path(markovmix.__file__).parent

#: Layers and packages a plain chain run on numpy never needs: fitting, the studies, the
#: figures, physical scenes, the continuous model, the steady state, the convergence study,
#: the residence time, the other commands' modules, the compiled engine and the optional
#: packages.
NOT_FOR_A_RUN = (
    "markovmix.fitting",
    "markovmix.scene.physical",
    "markovmix.studies",
    "markovmix.plot",
    "markovmix.solvers.continuous",
    "markovmix.solvers.steady",
    "markovmix.solvers.convergence",
    "markovmix.solvers.rtd",
    "markovmix.cli.fit",
    "markovmix.cli.studies",
    "markovmix.cli.converge",
    "markovmix.cli.rtd",
    "markovmix.cli.engine",
    "markovmix.cli.parsing",
    "markovmix.engine.compiled",
    "numba",
    "matplotlib",
    "scipy",
)


def _loaded(code: str) -> set[str]:
    """The modules loaded after ``code`` in a new process."""
    script = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def _under(modules: set[str], prefixes: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in prefixes))


def test_importing_markovmix_loads_no_layer():
    """Every name of the namespace loads on first use: ``import markovmix`` alone loads no
    layer, nor numpy, pydantic or scipy."""
    loaded = _loaded("import markovmix")
    assert _under(loaded, ("markovmix",)) == ["markovmix"]
    assert not _under(loaded, ("numpy", "pydantic", "scipy", "numba", "matplotlib"))


def test_a_run_loads_only_the_layers_it_uses():
    """``markovmix run paper-ternary`` (the default backend, which takes numpy for so short
    a run without importing numba) loads none of :data:`NOT_FOR_A_RUN`."""
    loaded = _loaded(
        "from markovmix.cli import main\nassert main(['run', 'paper-ternary', '--quiet']) == 0"
    )
    assert not _under(loaded, NOT_FOR_A_RUN)
    assert "markovmix.solvers.chain" in loaded  # the run did run
    # modules numpy or pydantic may load themselves (numpy.random, in numpy 1.x) are
    # checked only where they do not
    base = _loaded("import numpy, pydantic")
    for name in ("numpy.random", "concurrent.futures", "html"):
        if name not in base:
            assert name not in loaded, name


def test_a_run_on_numpy_loads_no_numba():
    loaded = _loaded(
        "from markovmix.cli import main\n"
        "assert main(['run', 'paper-ternary', '--quiet', '--backend', 'numpy']) == 0"
    )
    assert not _under(loaded, ("numba", "markovmix.engine.compiled", "llvmlite"))


def test_every_lazy_name_is_declared_for_the_type_checker():
    """The names of ``markovmix`` that load on first use (``_LAZY``) and those its
    ``TYPE_CHECKING`` block imports are the same, each from the same module."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text(encoding="utf-8"))
    block = next(
        n
        for n in tree.body
        if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING"
    )
    declared = {
        alias.name: node.module.removeprefix("markovmix.")
        for node in ast.walk(block)
        if isinstance(node, ast.ImportFrom) and node.module
        for alias in node.names
    }
    assert declared == markovmix._LAZY
    assert set(markovmix.__all__) <= set(declared)
    assert set(markovmix.__all__) | set(declared) <= set(dir(markovmix))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        markovmix.not_a_name  # noqa: B018 - the attribute access is the test


def test_one_commands_parser_is_that_command_of_the_whole_parser():
    """The parser built for one command (as ``main`` builds it) parses that command exactly
    as the whole parser does: the same options, defaults and help."""

    def commands(parser):
        return next(a for a in parser._actions if a.dest == "command").choices

    whole = commands(build_parser())
    assert list(whole) == list(COMMANDS)
    for name in COMMANDS:
        alone = commands(build_parser(name))
        assert list(alone) == [name] or set(alone) == {"sweep", "design"}, name
        assert alone[name].format_help() == whole[name].format_help(), name


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["run", "paper-ternary"], "run"),
        (["--debug", "fit", "x"], "fit"),
        (["design", "--help"], "design"),
        (["--help", "run"], None),  # the whole help, with every command
        (["--version"], None),
        ([], None),
        (["rn"], None),  # an unknown command: the whole parser says which exist
    ],
)
def test_the_command_of_the_arguments(argv, command):
    assert command_of(argv) == command


def test_the_version_is_printed_on_stdout(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out, err = capsys.readouterr()
    assert out == f"markovmix {markovmix.__version__}\n" and err == ""


def test_an_unknown_command_still_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["rn", "paper-ternary"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'rn'" in err and all(name in err for name in COMMANDS)


def test_bad_input_to_a_command_loaded_on_use_exits_2_with_one_line(capsys):
    status = main(["converge", "no-such-scene.json"])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "no-such-scene.json" in err


def test_a_deferred_model_validates_from_many_threads_at_first_use():
    """The scene models build their validators on first use (``defer_build``); a first use
    from many threads at once still validates every scene (pydantic locks the build)."""
    code = """
from concurrent.futures import ThreadPoolExecutor
from markovmix.io.files import parse_json, read_source
from markovmix.scene.spec import Scene
data = parse_json(*read_source("paper-ternary"))
with ThreadPoolExecutor(8) as pool:
    scenes = list(pool.map(lambda _: Scene.model_validate(data), range(32)))
assert all(s == scenes[0] for s in scenes)
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"


def test_seed_is_still_importable_from_the_arguments():
    import numpy as np

    from markovmix.arguments import Seed

    assert Seed == (int | np.random.Generator | None)
    with pytest.raises(ImportError, match="NotAnArgument"):
        from markovmix.arguments import NotAnArgument  # noqa: F401
