"""The documentation cannot drift from the code: docs/usage.md lists every option of every
command, every dotted name ``markovmix.X.Y`` the prose names exists, the speed figures of
the README are those of benchmarks/results.json, and a long function says why it is long."""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import re
import sys
from pathlib import Path

import markovmix
from markovmix.cli.app import build_parser

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = Path(markovmix.__file__).parent
DOCS = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", ROOT / "CHANGELOG.md"] + sorted(
    (ROOT / "docs").glob("*.md")
)


# -- docs/usage.md and the parser --------------------------------------------------------


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def _sections(text: str) -> list[tuple[str, str]]:
    """``(heading, body)`` of every heading of ``text``; the body runs to the next heading of
    the same or a higher level."""
    heads = list(re.finditer(r"^(#+) (.*)$", text, re.M))
    out = []
    for i, h in enumerate(heads):
        level = len(h.group(1))
        end = next((g.start() for g in heads[i + 1 :] if len(g.group(1)) <= level), len(text))
        out.append((h.group(2), text[h.end() : end]))
    return out


def _named(option: str, text: str) -> bool:
    """Whether ``text`` names ``option`` itself (``--output`` is not named by
    ``--output-dir``, nor ``-o`` by ``--output``)."""
    return re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", text) is not None


def test_usage_lists_every_option_of_every_command():
    """Each command has a section ``markovmix CMD`` in docs/usage.md naming every one of its
    options; the options every command has (``--help``, ``--debug``) are named once, in the
    part of the command-line chapter before the first command."""
    text = (ROOT / "docs" / "usage.md").read_text(encoding="utf-8")
    sections = _sections(text)
    cli = next(body for head, body in sections if head == "The command line")
    preamble = cli.split("\n### ", 1)[0]
    commands = _commands()
    common = set.intersection(*(_options(p) for p in commands.values()))
    missing = [("every command", o) for o in sorted(common) if not _named(o, preamble)]
    for name, parser in sorted(commands.items()):
        own = [body for head, body in sections if f"`markovmix {name}`" in head]
        if not own:
            missing.append((name, "(no section `markovmix " + name + "` in docs/usage.md)"))
            continue
        body = "\n".join(own)
        missing += [(name, o) for o in sorted(_options(parser) - common) if not _named(o, body)]
    assert not missing, "options docs/usage.md does not name (command, option): " + ", ".join(
        f"({c}, {o})" for c, o in missing
    )


def test_the_option_finder_tells_options_apart():
    assert _named("--output", "`--output OUT`") and not _named("--output", "`--output-dir DIR`")
    assert _named("-o", "`--output-dir DIR`, `-o DIR`") and not _named("-o", "`--output`")
    sections = dict(_sections("# a\nx\n## b\ny\n### c\nz\n## d\nw\n"))
    assert sections["b"] == "\ny\n### c\nz\n" and sections["d"] == "\nw\n"


# -- dotted names in the prose -----------------------------------------------------------


def resolves(name: str) -> bool:
    """Whether ``markovmix.X.Y...`` is an importable module or an attribute of one."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for p in parts[i:]:
            if not hasattr(obj, p):
                return False
            obj = getattr(obj, p)
        return True
    return False


def _removed_sections(text: str) -> str:
    """``text`` without its ``### Removed`` sections, which name what no longer exists."""
    return re.sub(r"^### Removed\n.*?(?=^#)", "", text, flags=re.M | re.S)


def dotted_names(path: Path) -> list[tuple[int, str]]:
    """``(line, name)`` of every ``markovmix.X...`` written in ``path`` (a changelog's
    Removed sections left out)."""
    text = path.read_text(encoding="utf-8")
    if path.name == "CHANGELOG.md":
        text = _removed_sections(text)
    return [
        (text[: m.start()].count("\n") + 1, m.group(0))
        for m in re.finditer(r"(?<![\w./])markovmix(?:\.\w+)+", text)
    ]


def test_every_dotted_name_in_the_docs_resolves():
    """A module or function named in the prose exists: a rename updates the text too."""
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {name}"
        for path in DOCS
        for line, name in dotted_names(path)
        if not resolves(name)
    ]
    assert not bad, "names that resolve to nothing:\n" + "\n".join(bad)


def test_the_name_check_finds_what_does_not_exist(tmp_path):
    assert resolves("markovmix.engine.march") and resolves("markovmix.engine.march.march")
    assert resolves("markovmix.simulate") and resolves("markovmix.solvers.convergence")
    assert not resolves("markovmix.kernel.interface_flux") and not resolves("markovmix.cliargs")
    assert not resolves("markovmix.engine.march.no_such_function")
    log = tmp_path / "CHANGELOG.md"
    log.write_text(
        "## [1]\n### Changed\n- `markovmix.cliargs` moved\n### Removed\n- `markovmix.gone`\n"
        "## [0]\n### Added\n- markovmix.simulate.\n"
    )
    assert [n for _, n in dotted_names(log)] == ["markovmix.cliargs", "markovmix.simulate"]


# -- the long-function rule ----------------------------------------------------------------

#: Functions over the limit in the packages other work is rewriting right now (the engine,
#: the studies and their command); each is either split or given its "Long ..." sentence
#: there, and then leaves this list. It may only shrink (a test below says when an entry
#: is stale).
LONG_EXCLUDED = {}

#: Body lines (the docstring not counted) above which a function must say why it is long.
LONG_LINES = 60


def long_functions() -> list[tuple[str, str, int, bool]]:
    """``(module path, function, body lines, says why)`` of every function or method of
    the package whose body, without its docstring, is longer than :data:`LONG_LINES`; it
    says why when a sentence of its docstring starts with "Long"."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            doc = ast.get_docstring(node)
            body = node.body[1:] if doc is not None else node.body
            if not body:
                continue
            lines = body[-1].end_lineno - body[0].lineno + 1  # type: ignore[operator]
            if lines > LONG_LINES:
                sentences = re.split(r"(?<=[.!?:;])\s+|\n\s*\n", (doc or "").strip())
                says = any(s.startswith("Long") for s in sentences)
                out.append((path.relative_to(PACKAGE).as_posix(), node.name, lines, says))
    return out


def test_every_long_function_says_why_it_is_long():
    found = long_functions()
    silent = [
        f"{path}: {name} ({n} lines)"
        for path, name, n, says in found
        if not says and name not in LONG_EXCLUDED.get(path, ())
    ]
    assert not silent, (
        f"over {LONG_LINES} lines without a docstring sentence starting 'Long' that says "
        "why (or split them):\n" + "\n".join(silent)
    )
    # the list only shrinks: a function split or explained leaves it
    stale = sorted(
        f"{path}: {name}"
        for path, names in LONG_EXCLUDED.items()
        for name in names
        if (path, name) not in {(p, f) for p, f, _, says in found if not says}
    )
    assert not stale, "no longer long or now explained; remove from LONG_EXCLUDED: " + ", ".join(
        stale
    )


# -- figures that come from the benchmark results ------------------------------------------


def _report():
    """benchmarks/report.py, which writes the README's speed figures (not a package)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import report
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return report


def test_the_readme_speed_figures_are_those_of_the_benchmark_results():
    """The README quotes speed only from benchmarks/results.json, through the block that
    benchmarks/report.py writes (with the path each figure measured and its date): a
    re-run of the benchmarks updates it, and a hand edit or a stale block fails here
    (``python benchmarks/report.py`` rewrites it from the results)."""
    report = _report()
    results = json.loads((ROOT / "benchmarks" / "results.json").read_text(encoding="utf-8"))
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start, end = text.index(report.README_START), text.index(report.README_END)
    block = text[start + len(report.README_START) : end].strip()
    assert block == report.readme_speed(results)
    words = " ".join(block.split())
    for path in ("`simulate`", "`simulate_batch`", "`markovmix run paper-ternary`"):
        assert path in words  # every figure says which public path it measured
    assert "`march`" not in words  # the README quotes the public API only


# -- links between the documents -------------------------------------------------------------


def _slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _unfenced(text: str) -> str:
    """``text`` without its fenced code blocks (where ``#`` is a comment, not a heading)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)


def _prose(text: str) -> str:
    """``text`` without code blocks and inline code, where brackets are not links."""
    return re.sub(r"`[^`\n]*`", "", _unfenced(text))


def test_every_link_between_the_documents_has_its_target():
    bad = []
    for path in DOCS + [ROOT / "benchmarks" / "README.md"]:
        for target in re.findall(r"\]\(([^)\s]+)\)", _prose(path.read_text(encoding="utf-8"))):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            if not target.startswith("#") and "." not in target:
                continue  # not a file: maths such as G[a, j](S) in an indented block
            file, _, anchor = target.partition("#")
            dest = (path.parent / file) if file else path
            if not dest.exists():
                bad.append(f"{path.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md":
                heads = re.findall(r"^#+ (.*)$", _unfenced(dest.read_text(encoding="utf-8")), re.M)
                if anchor not in {_slug(h) for h in heads}:
                    bad.append(f"{path.relative_to(ROOT)}: {target} (no such heading)")
    assert not bad, "\n".join(bad)


def test_the_slug_is_githubs():
    assert _slug("3. The steady state, directly") == "3-the-steady-state-directly"
    assert _slug("`markovmix run`") == "markovmix-run"


# -- names of the layout before the folders, and paths of files --------------------------------

#: Old names in documents that other work owns right now; the lead fixes them at merge and
#: empties this (it may only shrink).
OLD_NAMES_EXCLUDED = {"docs/design.md": {"_compiled.measure_optima"}}


def test_no_document_names_a_module_of_the_old_layout():
    """Before the layers had folders the modules were ``_kernel``, ``_compiled``, ...; a name
    such as ``_kernel.step`` no longer exists (write ``markovmix.engine.kernel.step``, which
    the dotted-name test above then checks)."""
    bad = []
    for path in DOCS:
        rel = path.relative_to(ROOT).as_posix()
        text = _removed_sections(path.read_text(encoding="utf-8"))
        for name in re.findall(r"`(_[a-z]\w*\.\w+)", text):
            if name not in OLD_NAMES_EXCLUDED.get(rel, ()) and not resolves(f"markovmix.{name}"):
                bad.append(f"{rel}: {name}")
    assert not bad, "names of the old layout:\n" + "\n".join(bad)


def test_every_file_the_documents_name_exists():
    """``tests/test_engine.py``, ``src/markovmix/engine/compiled.py``, ``examples/...``: a
    file moved or renamed is renamed in the text too (the changelog keeps its history)."""
    top = r"(?:src|tests|examples|benchmarks|docs|\.ci)/"
    pattern = re.compile(rf"(?<![\w./-])({top}[\w./-]*\w\.(?:py|json|md|png|txt|toml))\b")
    bad = [
        f"{path.relative_to(ROOT)}: {name}"
        for path in DOCS + [ROOT / "benchmarks" / "README.md"]
        if path.name != "CHANGELOG.md"
        for name in pattern.findall(path.read_text(encoding="utf-8"))
        if not (ROOT / name).exists()
    ]
    assert not bad, "files that do not exist:\n" + "\n".join(bad)
