"""The ``markovmix converge`` subcommand (registered by :mod:`markovmix.cli`): the
convergence study of a physical scene at fixed physics
(:func:`markovmix.solvers.convergence.convergence_study`, docs/continuum.md)."""

from __future__ import annotations

import argparse
from typing import Any

from markovmix.cli.options import (
    add_backend_option,
    cells_list_arg,
    count_arg,
    load_cli_scene,
    output_file,
    path_arg,
    positive_float_arg,
    rtol_arg,
    scene_label,
    times_arg,
)
from markovmix.errors import MarkovmixError
from markovmix.io.atomic import atomic_write, write_json
from markovmix.scene.physical import PhysicalScene, paper_experiment
from markovmix.solvers.convergence import ConvergenceStudy, convergence_study

#: The built-in scene that is a physical scene at heart: its chain file is
#: :func:`~markovmix.scene.physical.paper_experiment` discretised at 7 cells.
PAPER = "paper-experiment"

#: Default levels: the scene's own cells times these (the paper's 7, 14, ..., 112).
LEVEL_FACTORS = (1, 2, 4, 8, 16)

#: The options of the continuous model alone, and of the chain alone.
CONTINUOUS_ONLY = ("integrator", "rtol", "atol")
CHAIN_ONLY = ("backend",)


def register(sub: Any) -> None:
    """Add ``converge`` to the subparsers ``sub`` of the markovmix parser.

    Declarative: one ``add_argument`` per option of the command, in the order of its help.
    """
    c = sub.add_parser(
        "converge",
        help="refine a physical scene at fixed physics and measure the convergence "
        "(docs/continuum.md)",
        description="Run SCENE at each of --levels cells with the same physics (dt ~ dx^2 for "
        "the chain), observe every level on the same coarse layers, and print the tables: "
        "the optimum time, the minimum sigma and the profiles per level, their observed "
        "orders and the Richardson-extrapolated reference. SCENE is a physical scene file "
        f"(markovmix schema --physical) or {PAPER} (the default: the paper's experiment in "
        "physical units).",
    )
    c.add_argument("scene", metavar="SCENE", nargs="?", default=PAPER)
    c.add_argument(
        "--levels",
        type=cells_list_arg,
        default=None,
        metavar="M1,M2,...",
        help="cells per level, at least three, each twice the previous (default: the "
        "scene's cells times 1, 2, 4, 8, 16; 7,14,28,56,112 for the paper's experiment); "
        "multiples of --coarse for the chain",
    )
    c.add_argument(
        "--times",
        type=times_arg,
        default=None,
        metavar="T1,T2,...",
        help="profile times in the scene's time unit, > 0 and within its duration (default: "
        "the transitions of the first level nearest to 0.1, 0.2, 0.5 and 1 times the "
        "duration; 1,2,5,10 min for the paper's experiment)",
    )
    c.add_argument(
        "--coarse",
        type=count_arg("a number of observation layers >= 1"),
        default=None,
        metavar="K",
        help="observe every level on K equal layers (default: the scene's cells, 7 layers "
        "of 1 cm for the paper's experiment); at most the first level's cells",
    )
    c.add_argument(
        "--output",
        type=path_arg,
        metavar="OUT.json|OUT.md",
        default=None,
        help="also write the study: .json (every level, order and error; the keys of "
        "ConvergenceStudy.to_dict) or .md (the tables printed)",
    )
    _add_model_options(c)
    c.set_defaults(func=cmd_converge)


def _add_model_options(c: argparse.ArgumentParser) -> None:
    """The model refined and how it is solved: the ODE's options and the chain's backend."""
    g = c.add_argument_group("the model and its solver (docs/continuum.md)")
    g.add_argument(
        "--model",
        choices=("chain", "continuous"),
        default="chain",
        help="refine the chain (default) or the continuous-time limit",
    )
    g.add_argument(
        "--integrator",
        choices=("BDF", "Radau", "LSODA"),
        default=None,
        help="the ODE solver of --model continuous (default BDF)",
    )
    g.add_argument(
        "--scheme",
        choices=("upwind", "muscl"),
        default="upwind",
        help="finite-volume scheme of --model continuous: upwind (default, the chain's "
        "limit) or muscl (second order, so its Richardson reference assumes order 2)",
    )
    g.add_argument(
        "--rtol",
        type=rtol_arg,
        default=None,
        metavar="R",
        help="relative tolerance of --model continuous (default 1e-9)",
    )
    g.add_argument(
        "--atol",
        type=positive_float_arg,
        default=None,
        metavar="A",
        help="absolute tolerance of --model continuous (default 1e-11)",
    )
    add_backend_option(g)
    g.set_defaults(backend=None)  # to tell "not given" from auto, which the ODE cannot use


def converge_scene(source: str) -> PhysicalScene:
    """The physical scene of ``markovmix converge``: ``paper-experiment`` is the paper's
    experiment in physical units; a chain scene has no physics to hold fixed."""
    if source == PAPER:
        return paper_experiment(7)
    scene = load_cli_scene(source, keep_physical=True)
    if not isinstance(scene, PhysicalScene):
        raise MarkovmixError(
            f"{scene_label(source)} is a chain scene (no height): a convergence study refines "
            "a physical scene at fixed physics; give a physical scene file (markovmix schema "
            f"--physical) or {PAPER}"
        )
    return scene


def _check_options(args: argparse.Namespace) -> None:
    """Options that would do nothing with the chosen model are refused, not ignored."""
    unused = CONTINUOUS_ONLY if args.model == "chain" else CHAIN_ONLY
    other = "continuous" if args.model == "chain" else "chain"
    for name in unused:
        if getattr(args, name) is not None:
            raise MarkovmixError(
                f"--{name} is used only with --model {other} (the model is {args.model}); "
                f"drop it or give --model {other}"
            )


def cmd_converge(args: argparse.Namespace) -> int:
    _check_options(args)
    inputs = [] if args.scene == PAPER else [args.scene]
    out = (
        output_file(args.output, (".json", ".md"), inputs=inputs, stem="convergence")
        if args.output
        else None
    )
    scene = converge_scene(args.scene)
    levels = args.levels or [f * scene.cells for f in LEVEL_FACTORS]
    study = convergence_study(
        scene,
        levels,
        times=args.times,
        coarse=args.coarse,
        model=args.model,
        integrator=args.integrator or "BDF",
        rtol=1e-9 if args.rtol is None else args.rtol,
        atol=1e-11 if args.atol is None else args.atol,
        backend=args.backend or "auto",
        scheme=args.scheme,
    )
    text = study.to_markdown()
    if out is not None:
        _write(out, study, text)
    print(text)
    if study.status != "ok":
        print(f"\nstatus: {study.status}: {study.message}")
    if out is not None:
        print(f"wrote {out}")
    return 0


def _write(out: Any, study: ConvergenceStudy, text: str) -> None:
    try:
        if out.suffix.lower() == ".json":
            write_json(out, study.to_dict())
        else:
            atomic_write(out, lambda f: f.write(text + "\n"))
    except OSError as exc:
        raise MarkovmixError(
            f"--output {out}: cannot write ({exc.strerror or exc}); nothing was written"
        ) from None
