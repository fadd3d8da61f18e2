"""The ``markovmix sweep`` and ``markovmix design`` subcommands (registered by
:mod:`markovmix.cli`, inside its error boundary)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import secrets
import sys
from typing import Any

from markovmix.cli.options import (
    add_backend_option,
    add_figure_options,
    count_arg,
    figure_dpi,
    load_cli_scene,
    output_file,
    parse_assignments,
    particles_arg,
    path_arg,
    substeps_arg,
)
from markovmix.cli.parsing import (
    check_vary_forms,
    parse_orders,
    parse_repeats,
    parse_vary,
)
from markovmix.errors import MarkovmixError
from markovmix.io.atomic import atomic_write_many, same_file
from markovmix.io.files import builtin_scenes
from markovmix.io.progress import ProgressBar
from markovmix.measures.observables import MEASURES
from markovmix.measures.quality import check_spec
from markovmix.studies.executors import executor_for
from markovmix.studies.inversions import MAX_INVERSIONS
from markovmix.studies.points import Vary, check_fields
from markovmix.studies.runner import DEFAULT_CHUNK

TABLE_FORMATS = (".csv", ".json")
FIGURE_FORMATS = (".png", ".svg", ".pdf")


def _type(parse: Any) -> Any:
    def f(text: str) -> Any:
        try:
            return parse(text)
        except MarkovmixError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return f


def _seed(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a whole number; give a seed such as 1"
        ) from None
    if not 0 <= n < 2**63:
        raise argparse.ArgumentTypeError(f"{n} is not a seed in 0 to 2^63 - 1")
    return n


def _time(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; give a time >= 0") from None
    if not (0 <= x < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} is not a finite time >= 0")
    return x


def _common(p: argparse.ArgumentParser, vary_required: bool) -> None:
    """Long but declarative: one ``add_argument`` per option that sweep and design share,
    in the order of their help.
    """
    p.add_argument("scene", metavar="SCENE")
    p.add_argument(
        "--vary",
        action="append",
        type=_type(parse_vary),
        default=[],
        required=vary_required,
        metavar="FIELD=START:STOP:COUNT|FIELD=a,b,c|FIELD=START:STOP",
        # initial_state[a][j] may vary too, but is left out here: one entry alone breaks
        # its cell's sum of 1, so no member of such a sweep is valid
        help="a numeric field and its values (repeatable; several span a grid): "
        "START:STOP:COUNT gives COUNT values from START to STOP, a,b,c the values; with "
        "--samples, START:STOP is a range drawn uniformly and a,b,c values drawn alike. "
        "Fields: "
        "dispersion, segregation_rates[0][2] (or [fine][coarse]), steps, "
        "transition_duration, bed_height; for a physical scene height, cells, "
        "dispersion_coefficient, segregation_velocities[a][b], "
        "initial_layers[i] (a layer's thickness), duration, dt, safety; a run stage of "
        "the scene's schedule: schedule[i].dispersion, schedule[i].segregation_rates[a][b], "
        "schedule[i].steps (physical: schedule[i].dispersion_coefficient, ...)",
    )
    p.add_argument(
        "--measure",
        choices=MEASURES,
        default="sigma",
        help="the measure of the optima and best values (default sigma)",
    )
    p.add_argument(
        "--spec",
        type=_type(lambda t: parse_assignments(t, "--spec")),
        default=None,
        metavar="NAME=X,...",
        help="thresholds per component on the measure; adds the compromise",
    )
    p.add_argument(
        "--particles",
        type=particles_arg,
        default=None,
        metavar="N",
        help="with --measure lacey: particles per cell",
    )
    p.add_argument(
        "--substeps",
        type=substeps_arg,
        default=1,
        help="substeps per transition for every member ('auto': as many as each "
        "member's validity needs)",
    )
    g = p.add_argument_group("where the members run")
    g.add_argument(
        "--workers",
        type=count_arg("a number of processes >= 1"),
        default=None,
        metavar="N",
        help="run the chunks on a pool of N processes",
    )
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the chunks on the dask.distributed cluster at ADDRESS (e.g. "
        "tcp://10.0.0.5:8786; needs pip install 'markovmix[dask]')",
    )
    g.add_argument(
        "--chunk",
        type=count_arg("members per task >= 1"),
        default=DEFAULT_CHUNK,
        metavar="M",
        help=f"members per task (default {DEFAULT_CHUNK})",
    )
    p.add_argument(
        "--quiet",
        "-q",
        action="store_true",
        help="no summary and no progress bar; a result that has no file to go to is "
        "still printed (the table of sweep, the ranking of design)",
    )
    add_backend_option(p)


def register(sub: Any) -> None:
    """Add ``sweep`` and ``design`` to the subparsers ``sub`` of the markovmix parser.

    Long but declarative: one ``add_argument`` per option of the two commands, in the order
    of their help.
    """
    scenes = ", ".join(builtin_scenes())
    s = sub.add_parser(
        "sweep",
        help="run a scene over a grid or random sample of field values",
        description="Run every variant of SCENE over the --vary values (a Cartesian grid, or "
        "--samples random points in the ranges) and write one row per variant: "
        "the varied values, status, optimum and best value of the whole mixture "
        "and each component (docs/design.md). An invalid variant is a row with "
        f"its message. SCENE is a JSON file or a built-in name ({scenes}).",
    )
    _common(s, vary_required=True)
    s.add_argument(
        "--samples",
        type=count_arg("a number of points >= 1"),
        default=None,
        metavar="N",
        help="N random points instead of the grid: uniform in each --vary FIELD=START:STOP, "
        "one of the values of each FIELD=a,b,c (COUNT is for the grid and is refused here)",
    )
    s.add_argument(
        "--seed",
        type=_seed,
        default=None,
        metavar="S",
        help="seed of --samples (the same seed gives the same points); without it a "
        "seed is drawn and shown in the summary",
    )
    s.add_argument(
        "--output",
        "-o",
        type=path_arg,
        metavar="TABLE",
        default=None,
        help="write the table: .csv, or .json (rows under the key 'rows')",
    )
    s.set_defaults(func=cmd_sweep)

    d = sub.add_parser(
        "design",
        help="search loading orders, layer repeats and field values for the best mix",
        description="Search how to load the bed of SCENE (its component volumes): the order "
        "of the layers, k alternating thinner layer sets, and any --vary values; "
        "rank the designs by --objective and give the Pareto front of best measure "
        f"against mixing time (docs/design.md). SCENE: a file or {scenes}.",
    )
    _common(d, vary_required=False)
    d.add_argument(
        "--orders",
        type=_type(parse_orders),
        default="all",
        metavar="all|heuristic|a,b,c;c,b,a",
        help="layer orders from the top: all (every permutation up to 6 "
        "components, the heuristic set beyond), heuristic, or orders of "
        "component names separated by ';'",
    )
    d.add_argument(
        "--repeats",
        type=_type(parse_repeats),
        default=[1],
        metavar="K|A..B|a,b",
        help="numbers of repeated layer sets: K means 1..K (default 1)",
    )
    d.add_argument(
        "--objective",
        choices=("best", "time", "spec"),
        default="best",
        help="best: the best whole-mixture measure; time: the measure at --time; "
        "spec: the compromise of --spec (worst ratio to the thresholds)",
    )
    d.add_argument(
        "--time",
        type=_time,
        default=None,
        metavar="T",
        help="with --objective time: the time (scene time unit, else transitions)",
    )
    d.add_argument(
        "--inversions",
        type=count_arg(f"a number of inversions from 0 to {MAX_INVERSIONS}", 0, MAX_INVERSIONS),
        default=None,
        metavar="K",
        help="also search when to turn the bed over: every design's best schedule of at "
        "most K inversions (exact for K = 1, every transition tried; one more at a time "
        "beyond, never worse than fewer); needs a closed scene without a schedule "
        "(docs/design.md, Schedules)",
    )
    d.add_argument(
        "--output",
        "-o",
        type=path_arg,
        metavar="D.json",
        default=None,
        help="write designs (best first), best_scene and pareto as JSON",
    )
    d.add_argument(
        "--scene-output",
        type=path_arg,
        metavar="BEST.json",
        default=None,
        help="write the best design as a scene file",
    )
    d.add_argument(
        "--figure",
        type=path_arg,
        metavar="FIG.png",
        default=None,
        help="draw the designs, the Pareto front and the best curves (.png, .svg, "
        ".pdf; needs the plot extra)",
    )
    add_figure_options(d)
    d.add_argument(
        "--top",
        type=count_arg("a number of designs >= 1"),
        default=5,
        metavar="N",
        help="designs to print (default 5)",
    )
    d.set_defaults(func=cmd_design)


def _check(args: argparse.Namespace, base: Any) -> None:
    names = base.component_names
    check_fields(base, args.vary)
    if args.spec is not None:
        check_spec(args.spec, names, "--spec")
    if args.particles is not None and args.measure != "lacey":
        raise MarkovmixError(
            f"--particles {args.particles:g} is used only with --measure lacey; "
            "drop it or add --measure lacey"
        )


def _bar(total: int, quiet: bool) -> ProgressBar:
    return ProgressBar(total, enabled=False if quiet else None, unit="members")


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run ``markovmix sweep``; every check happens before any member runs."""
    from markovmix.studies.points import points_for
    from markovmix.studies.sweep import sweep_points
    from markovmix.studies.table import write_table

    out = (
        output_file(args.output, TABLE_FORMATS, inputs=[args.scene], stem="table")
        if args.output
        else None
    )
    base = load_cli_scene(args.scene, keep_physical=True)
    _check(args, base)
    if args.seed is not None and args.samples is None:
        raise MarkovmixError("--seed is used only with --samples; drop it or add --samples N")
    check_vary_forms(args.vary, args.samples is not None)
    vs: list[Vary] = args.vary
    seed = args.seed
    if args.samples is not None and seed is None:
        # drawn here, not left to numpy, so that it can be shown and the points repeated
        seed = secrets.randbelow(2**32)
    points = points_for(vs, args.samples, seed)
    with executor_for(args.workers, args.scheduler) as ex, _bar(len(points), args.quiet) as bar:
        result = sweep_points(
            base,
            [v.name for v in vs],
            points,
            measure=args.measure,
            executor=ex,
            spec=args.spec,
            particles=args.particles,
            substeps=args.substeps,
            chunk=args.chunk,
            backend=args.backend,
            progress=bar,
        )
    notes = result.notes  # what the summary says; the files also record the seed
    if args.samples is not None:
        result = dataclasses.replace(
            result, notes=(*result.notes, f"{args.samples} random points drawn with seed {seed}")
        )
    if out is not None:
        try:
            write_table(out, result)
        except OSError as exc:
            raise MarkovmixError(
                f"--output {out}: cannot write ({exc.strerror or exc}); nothing was written"
            ) from None
    # without --output stdout is the table alone, so that `sweep ... > t.csv` is a CSV file;
    # the summary then goes to stderr, and --quiet never drops the table
    summary = sys.stdout if out is not None else sys.stderr
    if not args.quiet:
        print(_sweep_summary(result, seed if args.seed is None else None), file=summary)
        for n in notes:
            print(f"  note: {n}", file=summary)
    if out is None:
        print(result.to_csv(), end="")
    elif not args.quiet:
        print(f"wrote {out}")
    return 0


def _sweep_summary(result: Any, drawn_seed: int | None) -> str:
    """The one-line summary of a sweep, with the seed of its points when it was drawn (a
    user who did not give ``--seed`` has no other way to repeat them)."""
    n = len(result.rows)
    bad = n - sum(result.ok)
    line = (
        f"{n} member{'' if n == 1 else 's'} ({bad} invalid), measure {result.measure}, "
        f"backend {result.backend}"
    )
    if drawn_seed is not None:
        line += f"; seed {drawn_seed} (give --seed {drawn_seed} to repeat)"
    return line


def cmd_design(args: argparse.Namespace) -> int:
    """Run ``markovmix design``; every check happens before any design runs, and the outputs
    are written together or not at all.

    Long because every output path is checked before the first design runs and all
    outputs are written together, which keeps the steps in one function.
    """
    from pathlib import Path

    from markovmix.plot import design_figure
    from markovmix.studies.design import design

    inputs = [args.scene]
    out = (
        output_file(args.output, (".json",), inputs=inputs, stem="designs") if args.output else None
    )
    scene_out = (
        output_file(
            args.scene_output, (".json",), inputs=inputs, option="--scene-output", stem="best"
        )
        if args.scene_output
        else None
    )
    fig = (
        output_file(args.figure, FIGURE_FORMATS, inputs=inputs, option="--figure", stem="designs")
        if args.figure
        else None
    )
    named = [
        (o, p)
        for o, p in (("--output", out), ("--scene-output", scene_out), ("--figure", fig))
        if p is not None
    ]
    for i, (oa, a) in enumerate(named):
        for ob, b in named[i + 1 :]:
            if same_file(a, b):
                raise MarkovmixError(f"{oa} and {ob} both name {a}; give each output its own file")
    paths = [p for _, p in named]
    if fig is not None:
        from markovmix.plot.run import require_matplotlib

        require_matplotlib()
    base = load_cli_scene(args.scene, keep_physical=True)
    _check(args, base)
    check_vary_forms(args.vary, samples=False)  # a design searches a grid
    vary = list(args.vary)  # as given: a field given twice is refused, not overridden
    from markovmix.studies.design import check_orders

    n_orders = len(check_orders(args.orders, base.component_names))
    import math

    total = n_orders * len(args.repeats) * math.prod(len(v.values) for v in vary)
    with executor_for(args.workers, args.scheduler) as ex, _bar(total, args.quiet) as bar:
        result = design(
            base,
            orders=args.orders,
            repeats=args.repeats,
            vary=vary,
            objective=args.objective,
            time=args.time,
            spec=args.spec,
            measure=args.measure,
            particles=args.particles,
            substeps=args.substeps,
            executor=ex,
            chunk=args.chunk,
            backend=args.backend,
            progress=bar,
            inversions=args.inversions,
        )
    items = []
    if out is not None:
        text = json.dumps(result.to_dict(), allow_nan=False)
        items.append((Path(out), lambda f, t=text: f.write(t), False))
    if scene_out is not None:
        if result.best_scene is None:
            raise MarkovmixError(
                "no design gave a valid run, so there is no best scene to "
                "write; nothing was written (see the designs' status)"
            )
        text = result.best_scene.to_json()
        items.append((Path(scene_out), lambda f, t=text: f.write(t), False))
    if fig is not None:
        data = design_figure(result, fig.suffix.lower()[1:], style=args.style, dpi=figure_dpi(args))
        items.append((Path(fig), lambda f, b=data: f.write(b), True))
    try:
        atomic_write_many(items)
    except OSError as exc:
        raise MarkovmixError(
            f"{exc.filename or 'output'}: cannot write ({exc.strerror or exc}); nothing was written"
        ) from None
    # with no file to write, the ranking is the result, and --quiet must not drop it
    if not args.quiet or not paths:
        print(result.summary(args.top))
    if not args.quiet:
        for p in paths:
            print(f"wrote {p}")
    return 0
