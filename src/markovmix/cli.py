"""Command line: ``markovmix run | validate | schema``.

Bad input exits with status 2 and a message naming the field, the value and
the fix; no traceback, and no output file is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from pydantic import ValidationError

from . import __version__
from .errors import MarkovmixError, format_validation_error
from .export import check_output_path, write_json
from .simulate import simulate
from .spec import Scene, builtin_scenes, load_scene

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own: status 2, usage, no traceback
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _substeps(text: str) -> int | str:
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer or 'auto'") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} is not a positive integer; give n >= 1 or 'auto'")
    return n


def _nonneg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a non-negative integer") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{n} is negative; give a number of transitions >= 0")
    return n


def build_parser() -> argparse.ArgumentParser:
    scenes = ", ".join(builtin_scenes())
    p = _Parser(prog="markovmix", description="Markov chain cell model of mixing and segregation.")
    p.add_argument("--version", action="version", version=f"markovmix {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run a scene and print a summary",
                       description=f"Run a scene. SCENE is a JSON file or a built-in name ({scenes}).")
    r.add_argument("scene", metavar="SCENE")
    r.add_argument("--steps", type=_nonneg, default=None, help="transitions (default: the scene's steps)")
    r.add_argument("--output", metavar="OUT.json", default=None, help="write the result here")
    r.add_argument("--states", action="store_true", help="also store the full state history")
    r.add_argument("--substeps", type=_substeps, default=1,
                   help="split each transition into n substeps with d/n, nu/n ('auto': as needed)")
    r.set_defaults(func=_cmd_run)

    v = sub.add_parser("validate", help="check a scene file")
    v.add_argument("scene", metavar="SCENE")
    v.set_defaults(func=_cmd_validate)

    s = sub.add_parser("schema", help="print the JSON Schema of a scene file")
    s.set_defaults(func=_cmd_schema)
    return p


def _label(source: str) -> str:
    return f"built-in scene {source!r}" if source in builtin_scenes() else source


def _load(source: str) -> Scene:
    try:
        return load_scene(source)
    except ValidationError as exc:
        raise MarkovmixError(format_validation_error(exc, _label(source))) from None


def _cmd_run(args: argparse.Namespace) -> int:
    out = check_output_path(args.output) if args.output else None
    scene = _load(args.scene)
    result = simulate(scene, steps=args.steps, store_states=args.states, substeps=args.substeps)
    if out is not None:
        write_json(out, result.to_dict())
    print(result.summary())
    if out is not None:
        print(f"wrote {out}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    scene = _load(args.scene)
    print(f"{_label(args.scene)}: valid scene {scene.name or ''!s} with {scene.n_components} "
          f"components and {scene.n_cells} cells".replace("  ", " "))
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    print(json.dumps(Scene.model_json_schema(), indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``markovmix`` command; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MarkovmixError as exc:
        print(f"markovmix: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("markovmix: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
