"""Command line: ``markovmix run | plot | validate | schema | steady | converge | fit | sweep |
design``.

One error boundary, :func:`main`, serves every command: bad input of any kind (a
scene, a path, a number too large, a run too large for memory, a failed write)
exits with status 2 and a short message naming the field, the value and the fix;
no traceback, and no output file is written. An unexpected internal error exits
with status 1 and one line; ``--debug`` shows its traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np
from pydantic import ValidationError

from markovmix.arguments import Backend
from markovmix.cli.options import (
    add_backend_option,
    add_figure_options,
    figure_dpi,
    load_cli_scene,
    nonneg_arg,
    output_file,
    parse_assignments,
    particles_arg,
    path_arg,
    positive_float_arg,
    rtol_arg,
    scene_label,
    substeps_arg,
    times_arg,
)
from markovmix.engine.march import resolve_substeps
from markovmix.errors import (
    MAX_LINE_CHARS,
    MAX_PROBLEMS,
    MarkovmixError,
    format_validation_error,
    shorten,
)
from markovmix.io.atomic import refuse_inputs
from markovmix.io.files import builtin_scenes
from markovmix.io.limits import check_run
from markovmix.io.progress import progress_bar
from markovmix.measures.lacey import Particles, Sample, particle_counts
from markovmix.measures.observables import MEASURES
from markovmix.measures.quality import (
    DEFAULT_TOLERANCE,
    Quality,
    check_spec,
    check_weights,
)
from markovmix.results.chain import Result
from markovmix.results.export import (
    check_csv_names,
    check_csv_size,
    needs_states,
    write_result,
)
from markovmix.scene.compile import compile_scene
from markovmix.scene.spec import Scene
from markovmix.solvers.chain import settling_steps, simulate

#: The continuous model's integrators and schemes (those of
#: :mod:`markovmix.solvers.continuous`, named here so that a chain run does not load scipy's
#: integrators).
INTEGRATORS = ("BDF", "Radau", "LSODA")
SCHEMES = ("upwind", "muscl")

EXIT_BAD_INPUT = 2
#: Exit status of an unexpected internal error (a bug, not bad input).
EXIT_INTERNAL = 1


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        """Exit with status 2 and the one line of the problem, and a pointer to ``--help``.

        argparse's own would print the whole usage block first: nine lines that bury the one
        line saying what is wrong.
        """
        if message.endswith("expected one argument"):
            # argparse reads a value that begins with "-" (a component named "-a", say) as
            # the next option, unless it is joined to its option
            message += "; a value that begins with '-' is given joined: --option=VALUE"
        self.exit(
            EXIT_BAD_INPUT,
            f"{self.prog}: error: {message}\n({self.prog} --help shows the options)\n",
        )


def _steps(text: str) -> int | str:
    if text == "auto":
        return "auto"
    try:
        return nonneg_arg(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc}, or 'auto' (run until settled)") from None


def _resolve_steps(args: argparse.Namespace, scene: Scene) -> tuple[int, tuple[bool, str] | None]:
    """The transitions to run: ``--steps``, the scene's, or with ``--steps auto`` as many as
    the scene needs to settle (and how that was decided)."""
    if args.steps == "auto":
        k, ok, note = settling_steps(scene, substeps=args.substeps, backend=args.backend)
        return k, (ok, note)
    return (scene.steps if args.steps is None else args.steps), None


def _tolerance(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a number; give a fraction in [0, 1), such as 0.05 for 5 %"
        ) from None
    if not 0 <= x < 1:
        raise argparse.ArgumentTypeError(
            f"{text} is outside [0, 1); give a fraction such as 0.05 for 5 %"
        )
    return x


def _assignments(option: str) -> Any:
    def parse(text: str) -> dict[str, float]:
        try:
            return parse_assignments(text, option)
        except MarkovmixError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def _add_measure_options(p: argparse.ArgumentParser) -> None:
    """The measure options of ``run`` and ``plot``.

    Long but declarative: one ``add_argument`` per option, Lacey's sample among them.
    """
    g = p.add_argument_group("mixing quality (docs/model.md, Measures of mixing quality)")
    g.add_argument(
        "--measure",
        choices=MEASURES,
        default="sigma",
        help="the measure of the optima, the spec and the sigma figure: sigma (the "
        "paper's, default), rsd (sigma/mean), intensity (Danckwerts), lacey "
        "(Lacey's index; higher is better)",
    )
    g.add_argument(
        "--tolerance",
        type=_tolerance,
        default=DEFAULT_TOLERANCE,
        metavar="T",
        help="report the window in which each curve holds all but T of its gain from "
        "the initial value to the optimum (default 0.05: 95 %%)",
    )
    g.add_argument(
        "--spec",
        type=_assignments("--spec"),
        default=None,
        metavar="NAME=X,...",
        help="a threshold per component on the measure (a minimum for lacey, else "
        "a maximum): report when all of them are met, and the compromise "
        "that minimises the worst ratio of measure to threshold",
    )
    g.add_argument(
        "--weights",
        type=_assignments("--weights"),
        default=None,
        metavar="NAME=W,...",
        help="without --spec: the compromise minimising the weighted mean of the "
        "measure (components not named weigh 0)",
    )
    g.add_argument(
        "--particles",
        type=_particles,
        default=None,
        metavar="N|NAME=N,...",
        help="with --measure lacey: particles per cell, for the random-mixture "
        "variance p(1-p)/N (default: 0); or per component, NAME=N,..., the particles of "
        "that component alone that fill a cell (Stange's variance, docs/model.md)",
    )
    g.add_argument(
        "--sample-volume",
        type=positive_float_arg,
        default=None,
        metavar="V",
        help="with --measure lacey and --particle-diameter: the solid volume of a cell, "
        "in the diameter's unit cubed",
    )
    g.add_argument(
        "--sample-mass",
        type=positive_float_arg,
        default=None,
        metavar="M",
        help="instead of --sample-volume: the mass of a cell, with --particle-density",
    )
    g.add_argument(
        "--particle-diameter",
        type=_assignments("--particle-diameter"),
        default=None,
        metavar="NAME=D,...",
        help="with --measure lacey: each component's particle diameter (spheres), for "
        "the random-mixture variance of a cell of --sample-volume or --sample-mass",
    )
    g.add_argument(
        "--particle-density",
        type=_assignments("--particle-density"),
        default=None,
        metavar="NAME=RHO,...",
        help="with --sample-mass: each component's particle density",
    )


def _particles(text: str) -> float | dict[str, float]:
    """``--particles N`` or ``--particles NAME=N,...`` (each checked to be > 1 later, with
    the scene's names)."""
    if "=" in text:
        try:
            return parse_assignments(text, "--particles")
        except MarkovmixError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return particles_arg(text)


def _lacey_particles(args: argparse.Namespace, scene: Any) -> Particles:
    """The particles of ``--particles`` or of the sample options, checked against the
    scene's components (before the run)."""
    sample = {
        "--sample-volume": args.sample_volume,
        "--sample-mass": args.sample_mass,
        "--particle-diameter": args.particle_diameter,
        "--particle-density": args.particle_density,
    }
    given = [k for k, v in sample.items() if v is not None]
    if given and args.measure != "lacey":
        raise MarkovmixError(
            f"{given[0]} is used only with --measure lacey (the measure is {args.measure}); "
            "drop it or add --measure lacey"
        )
    if not given:
        p: Particles = args.particles
    else:
        if args.particles is not None:
            raise MarkovmixError(
                "--particles and the sample options were both given; give the particles per "
                f"cell or describe the sample ({', '.join(given)}), not both"
            )
        if args.particle_diameter is None:
            raise MarkovmixError(
                f"{given[0]} describes the sample without the particles in it; add "
                "--particle-diameter NAME=D,... (and --sample-volume V or --sample-mass M)"
            )
        if args.particle_density is not None and args.sample_mass is None:
            raise MarkovmixError(
                "--particle-density turns a --sample-mass into a volume; with "
                "--sample-volume drop it, or give --sample-mass instead"
            )
        p = Sample(
            diameter=args.particle_diameter,
            volume=args.sample_volume,
            mass=args.sample_mass,
            density=args.particle_density,
        )
    if p is not None:
        particle_counts(p, scene.component_names, _initial_means(scene))
    return p


def _initial_means(scene: Any) -> np.ndarray:
    """Each component's mean fraction in the initial state of a chain or physical scene."""
    if hasattr(scene, "profile"):  # a physical scene: its layers' cell averages
        S = np.asarray(scene.profile(), dtype=float)
    else:
        S = np.asarray(scene.initial_state, dtype=float)
    S = S.reshape(S.shape[0], -1)
    return S.mean(axis=1) / S.mean(axis=1).sum()


def _check_measure_args(args: argparse.Namespace, scene: Any) -> None:
    """The measure options against the scene, before the run."""
    names = scene.component_names
    if args.spec is not None and args.weights is not None:
        raise MarkovmixError(
            "--spec and --weights were both given; the compromise is on the "
            "spec when there is one, so give only one of them"
        )
    if args.particles is not None and args.measure != "lacey":
        shown = (
            f"{args.particles:g}"
            if isinstance(args.particles, float)
            else ",".join(f"{k}={v:g}" for k, v in args.particles.items())
        )
        raise MarkovmixError(
            f"--particles {shown} is used only with --measure "
            f"lacey (the measure is {args.measure}); drop it or add "
            "--measure lacey"
        )
    if args.spec is not None:
        check_spec(args.spec, names, "--spec")
    if args.weights is not None:
        check_weights(args.weights, names, "--weights")
    args.lacey_particles = _lacey_particles(args, scene)


def _quality(args: argparse.Namespace, result: Any) -> Quality:
    return result.measure(
        args.measure,
        tolerance=args.tolerance,
        spec=args.spec,
        weights=args.weights,
        particles=args.lacey_particles,
    )


class _Version(argparse.Action):
    """``--version``: the version is read from the package metadata only when asked for
    (finding the installed distribution takes a few milliseconds of every start)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("help", "show program's version number and exit")
        super().__init__(
            option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, **kwargs
        )

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> NoReturn:
        from markovmix import __version__

        print(f"markovmix {__version__}")  # on stdout, as argparse's own version action
        parser.exit()


# The commands kept in other modules of this package: each registration imports its module
# only when called, so that a command loads only its own layers (``markovmix run`` neither
# fitting nor the studies; docs/performance.md, start-up).
def _register_converge(sub: Any) -> None:
    from markovmix.cli.converge import register

    register(sub)


def _register_fit(sub: Any) -> None:
    from markovmix.cli.fit import register

    register(sub)


def _register_sweeps(sub: Any) -> None:
    from markovmix.cli.studies import register

    register(sub)


def _register_rtd(sub: Any) -> None:
    from markovmix.cli.rtd import register

    register(sub)


def _register_compile(sub: Any) -> None:
    from markovmix.cli.engine import register

    register(sub)


def command_of(argv: Sequence[str]) -> str | None:
    """The command that ``argv`` runs, where the parser needs no other one to say so: the
    first word, after any ``--debug``; None otherwise (no command, an unknown one, or
    ``--help`` or ``--version`` before it, which show every command)."""
    for word in argv:
        if word == "--debug":
            continue
        return word if word in COMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``markovmix``: one subcommand per registration function (run, plot,
    validate, schema and steady here; converge in :mod:`markovmix.cli.converge`; fit in
    :mod:`markovmix.cli.fit`; sweep and design in :mod:`markovmix.cli.studies`; rtd and
    compile in :mod:`markovmix.cli.rtd` and :mod:`markovmix.cli.engine`).

    With ``command`` (:func:`command_of`), only that command: its arguments parse as in the
    whole parser, and the other commands' modules are not imported.
    """
    p = _Parser(prog="markovmix", description="Markov chain cell model of mixing and segregation.")
    p.add_argument("--version", action=_Version)
    p.add_argument(
        "--debug", action="store_true", help="on an unexpected internal error, show the traceback"
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    done = set()
    for name, register in COMMANDS.items():
        if (command is None or name == command) and register not in done:
            register(sub)
            done.add(register)
    for cmd in sub.choices.values():  # also after the command: markovmix run x --debug
        cmd.add_argument(
            "--debug",
            action="store_true",
            default=argparse.SUPPRESS,
            help="on an unexpected internal error, show the traceback",
        )
    return p


#: The options of ``--model continuous`` alone, and their defaults.
CONTINUOUS_DEFAULTS: dict[str, Any] = {
    "integrator": "BDF",
    "scheme": "upwind",
    "rtol": 1e-6,
    "atol": 1e-9,
}


def _add_model_options(p: argparse.ArgumentParser) -> None:
    """``--model`` and the continuous model's solver options (``run`` and ``plot``), as
    ``markovmix converge`` takes them."""
    g = p.add_argument_group("the model (docs/continuum.md)")
    g.add_argument(
        "--model",
        choices=("chain", "continuous"),
        default="chain",
        help="march the chain (default) or integrate its continuous-time limit (a scene "
        "with a transition duration, or a physical scene)",
    )
    g.add_argument(
        "--integrator",
        choices=INTEGRATORS,
        default=None,
        help="the ODE solver of --model continuous (default BDF)",
    )
    g.add_argument(
        "--scheme",
        choices=SCHEMES,
        default=None,
        help="finite-volume scheme of --model continuous: upwind (default, the chain's "
        "limit) or muscl (second order in the cell size)",
    )
    g.add_argument(
        "--rtol",
        type=rtol_arg,
        default=None,
        metavar="R",
        help="relative tolerance of --model continuous (default 1e-6)",
    )
    g.add_argument(
        "--atol",
        type=positive_float_arg,
        default=None,
        metavar="A",
        help="absolute tolerance of --model continuous (default 1e-9)",
    )


def _check_model_args(args: argparse.Namespace) -> None:
    """Options that would do nothing with the chosen model are refused, not ignored."""
    if args.model == "chain":
        for name in CONTINUOUS_DEFAULTS:
            if getattr(args, name) is not None:
                raise MarkovmixError(
                    f"--{name} is used only with --model continuous; drop it or add "
                    "--model continuous"
                )
        return
    chain_only = {
        "--substeps": args.substeps != 1,
        "--steps auto": args.steps == "auto",
        "--backend": args.backend != "auto",
        "--states": bool(getattr(args, "states", False)),
    }
    for option, given in chain_only.items():
        if given:
            raise MarkovmixError(
                f"{option} is used only with --model chain (the continuous model has no "
                "transitions to split or march, and its .csv and .npz outputs hold its "
                "states); drop it"
            )


def _add_run_options(p: argparse.ArgumentParser, steps_help: str) -> None:
    """The options of every command that marches one scene (``run`` and ``plot``):
    ``--steps`` (with the command's own help), ``--substeps`` and ``--quiet``."""
    p.add_argument("--steps", type=_steps, default=None, help=steps_help)
    p.add_argument(
        "--substeps",
        type=substeps_arg,
        default=1,
        help="split each transition into n substeps with d/n, nu/n ('auto': as needed)",
    )
    p.add_argument(
        "--quiet",
        "-q",
        action="store_true",
        help="print nothing but errors (no summary, no progress bar)",
    )


def _register_run(sub: Any) -> None:
    """``markovmix run``: run a scene and print or write its summary."""
    scenes = ", ".join(builtin_scenes())
    r = sub.add_parser(
        "run",
        help="run a scene and print a summary",
        description=f"Run a scene. SCENE is a JSON file or a built-in name ({scenes}).",
    )
    r.add_argument("scene", metavar="SCENE")
    _add_run_options(
        r,
        "transitions (default: the scene's steps); 'auto': until the state has "
        "settled (every fraction within 1e-6 of the steady state)",
    )
    r.add_argument(
        "--output",
        type=path_arg,
        metavar="OUT",
        default=None,
        help="write the result here; the extension picks the format: .json (summary, "
        "sigma, the measure and its optima, final state), .csv (tidy state table "
        "step,component,cell,fraction, "
        "and OUT.sigma.csv with the sigma curves), .npz (numpy arrays)",
    )
    r.add_argument("--states", action="store_true", help="also store the full state history")
    _add_measure_options(r)
    _add_model_options(r)
    add_backend_option(r)
    r.set_defaults(func=_cmd_run)


def _register_plot(sub: Any) -> None:
    """``markovmix plot``: the paper's figures of a run."""
    scenes = ", ".join(builtin_scenes())
    pl = sub.add_parser(
        "plot",
        help="run a scene and draw its figures (needs the plot extra)",
        description="Run a scene and write three figures into DIR: profiles (content of each "
        "component per cell against transitions), snapshots (the state at four moments "
        "as stacked bars per cell) and sigma (non-homogeneity against transitions, "
        'optima marked). Needs matplotlib: pip install "markovmix[plot]". '
        f"SCENE is a JSON file or a built-in name ({scenes}).",
    )
    pl.add_argument("scene", metavar="SCENE")
    _add_run_options(
        pl,
        "transitions (default: the scene's steps); the last one is drawn as the "
        "asymptote, so give enough for the run to settle",
    )
    pl.add_argument(
        "--output-dir",
        "-o",
        type=path_arg,
        metavar="DIR",
        required=True,
        help="directory for the figures (created if missing; files there of the same "
        "names are replaced)",
    )
    pl.add_argument(
        "--xmax",
        type=positive_float_arg,
        default=None,
        metavar="X",
        help="end the x axis of the profiles and sigma figures at X transitions "
        "(time units when the scene has a transition duration); default: the "
        "whole run. The snapshots still show the last step",
    )
    pl.add_argument(
        "--format",
        choices=("png", "svg", "pdf"),
        default="png",
        help="file format (default: png; svg and pdf are vector)",
    )
    add_figure_options(pl)
    pl.add_argument(
        "--times",
        type=times_arg,
        default=None,
        metavar="T1,T2,...",
        help="also draw depth.<fmt>: the content of each component against depth "
        "at these times (time units when the scene has a transition "
        "duration, else transitions), one panel per component",
    )
    _add_measure_options(pl)
    _add_model_options(pl)
    add_backend_option(pl)
    pl.set_defaults(func=_cmd_plot)


def _register_validate(sub: Any) -> None:
    """``markovmix validate``: check a scene file."""
    v = sub.add_parser("validate", help="check a scene file")
    v.add_argument("scene", metavar="SCENE")
    v.set_defaults(func=_cmd_validate)


def _register_schema(sub: Any) -> None:
    """``markovmix schema``: the JSON Schema of a scene file."""
    s = sub.add_parser("schema", help="print the JSON Schema of a scene file")
    s.add_argument(
        "--physical",
        action="store_true",
        help="the schema of a physical scene (H, m, D, V, layers; docs/continuum.md)",
    )
    s.set_defaults(func=_cmd_schema)


def _register_steady(sub: Any) -> None:
    """``markovmix steady``: the asymptotic state, solved for directly."""
    scenes = ", ".join(builtin_scenes())
    st = sub.add_parser(
        "steady",
        help="solve for the asymptotic state directly (docs/continuum.md)",
        description="Solve for the steady state of SCENE without marching "
        "(Newton on the fixed point). SCENE is a JSON file or a built-in name "
        f"({scenes}).",
    )
    st.add_argument("scene", metavar="SCENE")
    st.add_argument(
        "--output",
        type=path_arg,
        metavar="OUT.json",
        default=None,
        help="write the state (key 'state', N x m) and solver diagnostics as JSON",
    )
    st.add_argument(
        "--model",
        choices=("chain", "continuous"),
        default="chain",
        help="fixed point of the chain (default) or zero of the continuous-time limit",
    )
    st.add_argument(
        "--scheme",
        choices=("upwind", "muscl"),
        default="upwind",
        help="finite-volume scheme of --model continuous: upwind (default, the "
        "chain's limit) or muscl (second order in the cell size)",
    )
    st.add_argument(
        "--substeps",
        type=substeps_arg,
        default=1,
        help="the chain with d/n, nu/n per step ('auto': as many as validity needs)",
    )
    add_backend_option(st)
    st.set_defaults(func=_cmd_steady)


#: Each command and the function that registers it, in the order of ``markovmix --help``.
COMMANDS: dict[str, Any] = {
    "run": _register_run,
    "plot": _register_plot,
    "validate": _register_validate,
    "schema": _register_schema,
    "steady": _register_steady,
    "converge": _register_converge,  # docs/continuum.md
    "fit": _register_fit,  # docs/fitting.md
    "sweep": _register_sweeps,  # sweep and design, docs/design.md
    "design": _register_sweeps,
    "rtd": _register_rtd,  # residence time of a continuous mixer, docs/continuous.md
    "compile": _register_compile,  # the compiled engine's cache, docs/usage.md
}


def _run_and_measure(
    args: argparse.Namespace,
    scene: Scene,
    steps: int,
    settled: tuple[bool, str] | None,
    store: bool,
) -> tuple[Result, Quality]:
    """The run of ``run`` and ``plot`` (with its progress bar) and its chosen measure."""
    with progress_bar(steps, quiet=args.quiet) as bar:
        result = simulate(
            scene,
            steps=steps,
            store_states=store,
            substeps=args.substeps,
            progress=bar,
            backend=args.backend,
        )
    if settled is not None:
        result = result.with_settling(*settled)
    return result, _quality(args, result)


def _continuous_run(args: argparse.Namespace, *, plot: bool) -> tuple[Any, Quality]:
    """The run of ``run`` and ``plot`` with ``--model continuous``: the scene (a physical
    one kept as it is), every check, then :func:`markovmix.solvers.continuous.solve_continuous`
    and the chosen measure."""
    from markovmix.scene.physical import PhysicalScene
    from markovmix.solvers.continuous import continuous_problem, solve_continuous

    _check_model_args(args)
    scene = load_cli_scene(args.scene, keep_physical=True)
    if isinstance(scene, PhysicalScene):
        if args.steps is not None:
            raise MarkovmixError(
                "--steps: a physical scene runs for its duration with --model continuous; "
                "change the scene's duration instead"
            )
        rows = 201  # solve_continuous's output times of a physical scene
    else:
        if args.steps is not None:
            scene = scene.replace(steps=args.steps)
        rows = scene.steps + 1  # the transition times
    # a chain scene without a transition duration is refused here
    t_end, unit = continuous_problem(scene)[3:]
    _check_measure_args(args, scene)
    late = [t for t in (args.times or []) if t > t_end] if plot else []
    if late:
        raise MarkovmixError(
            f"--times: {late[0]:g} is after the end of the run ({t_end:g} {unit}); give "
            f"times up to {t_end:g}"
        )
    n, m = scene.n_components, scene.cells
    if plot:
        from markovmix.plot.run import check_plot_size

        check_plot_size(rows - 1, n, m)
    elif args.output is not None and needs_states(args.output):
        check_csv_size(rows - 1, n, m)
    result = solve_continuous(
        scene,
        integrator=args.integrator or CONTINUOUS_DEFAULTS["integrator"],
        scheme=args.scheme or CONTINUOUS_DEFAULTS["scheme"],
        rtol=float(CONTINUOUS_DEFAULTS["rtol"] if args.rtol is None else args.rtol),
        atol=float(CONTINUOUS_DEFAULTS["atol"] if args.atol is None else args.atol),
    )
    return result, _quality(args, result)


def _cmd_run(args: argparse.Namespace) -> int:
    if args.model == "continuous":
        from markovmix.solvers.continuous_io import write_continuous

        cout = output_file(args.output, inputs=[args.scene]) if args.output else None
        result, q = _continuous_run(args, plot=False)
        try:
            written = write_continuous(cout, result, q) if cout is not None else []
        except OSError as exc:
            raise MarkovmixError(
                f"--output {cout}: cannot write ({exc.strerror or exc}); nothing was written"
            ) from None
        return _report(args, result, q, written)
    _check_model_args(args)
    out = output_file(args.output, inputs=[args.scene]) if args.output else None
    scene = load_cli_scene(args.scene)
    _check_measure_args(args, scene)
    steps, settled = _resolve_steps(args, scene)
    store = args.states
    if out is not None and needs_states(out):  # the CSV table is the state history
        check_csv_size(steps, scene.n_components, scene.cells * scene.columns)
        check_csv_names(
            scene.component_names, None if scene.transition_duration is None else "time"
        )
        store = True
    check_run(
        steps,
        scene.n_components,
        scene.cells * scene.columns,
        store_states=store,
        transition_duration=scene.transition_duration,
        output=None if out is None else out.suffix.lower(),
    )
    result, q = _run_and_measure(args, scene, steps, settled, store)
    try:
        written = write_result(out, result, q) if out is not None else []
    except OSError as exc:
        raise MarkovmixError(
            f"--output {out}: cannot write ({exc.strerror or exc}); nothing was written"
        ) from None
    return _report(args, result, q, written)


def _report(args: argparse.Namespace, result: Any, q: Quality, written: list[Any]) -> int:
    """The summary of ``run`` and ``plot`` and the files they wrote (none with --quiet)."""
    if not args.quiet:
        print(result.summary(q))
        for path in written:
            print(f"wrote {path}")
    return 0


def _check_output_dir(out: Path) -> None:
    """``--output-dir``: a directory or nothing yet (it is created after the run)."""
    try:
        if not stat.S_ISDIR(os.stat(out).st_mode):
            raise MarkovmixError(
                f"--output-dir {out}: exists and is not a directory; give a directory"
            )
    except FileNotFoundError:
        pass  # created after the run
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise MarkovmixError(
            f"--output-dir {shorten(str(out), 200)}: cannot use it "
            f"({getattr(exc, 'strerror', None) or exc})"
        ) from None


def _check_plot_times(times: list[float] | None, scene: Scene, steps: int) -> None:
    """``--times`` of ``plot``: none after the end of the run (each is drawn at the nearest
    transition)."""
    if times is None:
        return
    dt = scene.transition_duration
    end = steps * (1.0 if dt is None else dt)
    late = [t for t in times if round(t / (1.0 if dt is None else dt)) > steps]
    if late:
        unit = "transitions" if dt is None else scene.time_unit
        raise MarkovmixError(
            f"--times: {late[0]:g} is after the end of the run ({end:g} "
            f"{unit}); give times up to {end:g} or more --steps"
        )


def _cmd_plot(args: argparse.Namespace) -> int:
    """Every check (the output directory, the times, the figure sizes) comes before the run
    and the run before any write."""
    from markovmix.plot.run import (
        FIGURES,
        check_plot_size,
        figures,
        require_matplotlib,
        save_figures,
    )

    require_matplotlib()  # before any work: says how to install it
    out = Path(args.output_dir)
    _check_output_dir(out)
    refuse_inputs([out / f"{name}.{args.format}" for name in FIGURES], [args.scene], "--output-dir")
    if args.model == "continuous":
        result, q = _continuous_run(args, plot=True)
    else:
        _check_model_args(args)
        scene = load_cli_scene(args.scene)
        _check_measure_args(args, scene)
        steps, settled = _resolve_steps(args, scene)
        _check_plot_times(args.times, scene, steps)
        check_plot_size(steps, scene.n_components, scene.cells * scene.columns)
        check_run(
            steps,
            scene.n_components,
            scene.cells * scene.columns,
            store_states=True,
            transition_duration=scene.transition_duration,
        )
        result, q = _run_and_measure(args, scene, steps, settled, True)
    try:
        written = save_figures(
            figures(result, xmax=args.xmax, quality=q, times=args.times, style=args.style),
            out,
            args.format,
            dpi=figure_dpi(args),
        )
    except OSError as exc:
        raise MarkovmixError(
            f"--output-dir {out}: cannot write the figures ({exc.strerror or exc})"
        ) from None
    return _report(args, result, q, written)


def _cmd_validate(args: argparse.Namespace) -> int:
    scene = load_cli_scene(args.scene)
    n, m = scene.n_components, scene.cells
    grid = f" in each of {scene.columns} columns" if scene.columns > 1 else ""
    flow = ", with a flow" if scene.flow is not None else ""
    print(
        f"{scene_label(args.scene)}: valid scene {scene.name or ''!s} with {n} "
        f"component{'' if n == 1 else 's'} and {m} cell{'' if m == 1 else 's'}{grid}{flow}".replace(
            "  ", " "
        )
    )
    c = compile_scene(scene)
    if c.schedule is not None:
        turns = sum(st.kind == "invert" for st in c.schedule)
        runs = len(c.schedule) - turns
        print(
            f"  schedule: {runs} run stage{'' if runs == 1 else 's'} and {turns} inversion"
            f"{'' if turns == 1 else 's'}, {scene.steps} transitions in all"
        )
    bound = max([c.bound] + [st.bound for st in c.schedule or () if st.kind == "run"])
    if bound > 1:
        # a valid file, but its runs are checked and may stop: say so before a run does
        print(
            f"  note: the validity bound 2d + max rates is {bound:.3g} > 1, so a probability "
            "may leave [0, 1] and a run may stop with a validity error; --substeps auto "
            f"splits each transition into {resolve_substeps(bound, 'auto')}"
        )
    return 0


def _steady_report(
    scene: Scene,
    *,
    model: Literal["chain", "continuous"] = "chain",
    substeps: int | str = 1,
    backend: Backend = "auto",
    scheme: str = "upwind",
) -> tuple[dict, str]:
    """What ``markovmix steady`` writes and prints: ``(json_dict, summary_text)``.

    ``substeps`` may be ``"auto"`` (as many as the validity bound needs, as in
    :func:`markovmix.solvers.chain.simulate`). The dict has the key ``state`` (N x m).
    """
    from markovmix.solvers.steady import (
        solve_steady,  # scipy's sparse solvers only for this command
    )

    r = solve_steady(scene, model=model, substeps=substeps, backend=backend, scheme=scheme)
    return r.to_dict(), r.summary()


def _cmd_steady(args: argparse.Namespace) -> int:
    from markovmix.io.atomic import write_json

    out = (
        output_file(args.output, (".json",), inputs=[args.scene], stem="steady")
        if args.output
        else None
    )
    scene = load_cli_scene(args.scene)
    data, text = _steady_report(
        scene, model=args.model, substeps=args.substeps, backend=args.backend, scheme=args.scheme
    )
    if out is not None:
        try:
            write_json(out, data)
        except OSError as exc:
            raise MarkovmixError(
                f"--output {out}: cannot write ({exc.strerror or exc}); nothing was written"
            ) from None
    print(text)
    if out is not None:
        print(f"wrote {out}")
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    if args.physical:
        from markovmix.scene.physical import PhysicalScene

        print(json.dumps(PhysicalScene.model_json_schema(), indent=2))
        return 0
    print(json.dumps(Scene.model_json_schema(), indent=2))
    return 0


def _emit(message: str) -> None:
    """Print an error message to stderr, bounded in lines and line length: a message
    built from a huge input must not be huge itself."""
    lines = message.splitlines() or [""]
    keep = MAX_PROBLEMS + 5
    if len(lines) > keep:
        lines = lines[:keep] + [f"  ... and {len(lines) - keep} more lines"]
    print("\n".join(shorten(line, MAX_LINE_CHARS) for line in lines), file=sys.stderr)


def _os_error_message(exc: OSError) -> str:
    what = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:  # e.g. stdout on a full disk
        return f"input or output failed ({what})"
    return f"{shorten(str(exc.filename), 200)}: cannot read or write ({what}); nothing was written"


def _failure(exc: BaseException) -> tuple[int, str]:
    """Exit status and message for an exception that ended a command."""
    if isinstance(exc, MarkovmixError):
        return EXIT_BAD_INPUT, str(exc)
    if isinstance(exc, ValidationError):
        return EXIT_BAD_INPUT, format_validation_error(exc, exc.title)
    if isinstance(exc, OSError):  # any path: too long, not permitted, disk full, ...
        return EXIT_BAD_INPUT, _os_error_message(exc)
    if isinstance(exc, MemoryError):  # e.g. --steps 10**11: the sigma history alone would not fit
        return EXIT_BAD_INPUT, (
            "not enough memory for this run; use fewer --steps or cells, and no --states"
        )
    if isinstance(exc, (OverflowError, ZeroDivisionError, FloatingPointError)):
        return EXIT_BAD_INPUT, (
            f"a number is out of range ({exc or type(exc).__name__}): a value "
            "of the scene is too large or too small for floating point; give "
            "it in units that keep the numbers moderate"
        )
    one_line = shorten(" ".join(str(exc).split()), 300)
    return EXIT_INTERNAL, (
        f"internal error: {type(exc).__name__}: {one_line} (this is a bug in "
        "markovmix, not in the input; rerun with --debug for the traceback)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``markovmix`` command; returns the exit status.

    Every command runs inside this one boundary (see the module docstring).
    """
    words = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(command_of(words)).parse_args(words)
    debug = bool(getattr(args, "debug", False))
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("markovmix: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``markovmix schema | head``): stop quietly, as a filter should;
        # point stdout at devnull so the interpreter's final flush cannot raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except Exception as exc:  # noqa: BLE001 - the boundary: every failure becomes a message
        status, message = _failure(exc)
        if debug:
            import traceback  # only for --debug: a run that succeeds never loads it

            traceback.print_exc(file=sys.stderr)
        _emit(f"markovmix: error: {message}")
        return status


if __name__ == "__main__":
    sys.exit(main())
