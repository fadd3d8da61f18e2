"""The README as a new user runs it after its install (``pip install -e ".[test]"``, which
brings pandas and xarray): every ``markovmix`` command of its shell blocks exits 0 (in a
scratch directory holding the files they name), every line of its Python blocks runs as
written, and where a comment states a value (``result.optimum  # {'mixture': 20, ...}``)
the value is what the line gives."""

from __future__ import annotations

import ast
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

import markovmix as mm
from markovmix.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def _commands() -> list[str]:
    lines = [ln.split("  #")[0].strip() for b in _blocks("bash") for ln in b.splitlines()]
    return [ln for ln in lines if ln.startswith("markovmix ")]


@pytest.fixture
def user_files(tmp_path, monkeypatch):
    """The files the README's commands name, made as a user would have them."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my-scene.json").write_text(mm.load_scene("paper-ternary").to_json())
    chain = mm.load_scene("paper-experiment")
    mm.synthesize(chain, [10, 20, 40], sd=0.02, seed=np.random.default_rng(1)).write_csv(
        tmp_path / "data.csv", chain.transition_duration
    )
    bed = mm.paper_experiment(7)
    (tmp_path / "bed.json").write_text(bed.to_json())
    photos = mm.synthesize_physical(bed, [1.0, 2.0, 5.0], sd=0.02, seed=np.random.default_rng(2))
    photos.write_csv(tmp_path / "photos.csv")
    return tmp_path


def test_the_readme_names_the_commands_it_shows():
    cmds = _commands()
    assert len(cmds) >= 12
    assert {c.split()[1] for c in cmds} >= {
        "run",
        "plot",
        "validate",
        "schema",
        "steady",
        "converge",
        "fit",
        "sweep",
        "design",
    }


@pytest.mark.parametrize("command", _commands())
def test_every_readme_command_runs(user_files, command, capsys):
    rc = main(shlex.split(command)[1:])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    for out in re.findall(r"--(?:output|figure|output-dir|o)\s+(\S+)|-o\s+(\S+)", command):
        written = Path(next(p for p in out if p))
        assert written.exists() and (written.is_dir() or written.stat().st_size > 0), written
    if command.split()[1] == "schema":
        assert json.loads(captured.out)["title"] == "Scene"


def _literal(comment: str) -> object | None:
    """The Python literal a comment starts with (``[[14, 17]]: every ...`` -> [[14, 17]])."""
    for end in range(len(comment), 0, -1):
        try:
            return ast.literal_eval(comment[:end].strip())
        except (ValueError, SyntaxError):
            continue
    return None


def test_every_readme_python_line_runs_and_gives_its_stated_value(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    checked = 0
    for block in _blocks("python"):
        for line in block.splitlines():
            code, _, comment = line.partition("  #")
            code = code.strip()
            if not code:
                continue
            value = _literal(comment.strip()) if comment.strip()[:1] in "[{(0123456789" else None
            if value is not None and not code.startswith(("import", "from")) and "=" not in code:
                assert eval(code, namespace) == value, line
                checked += 1
            else:
                exec(code, namespace)
    assert checked >= 3  # the optimum, the spec windows and the compromise
