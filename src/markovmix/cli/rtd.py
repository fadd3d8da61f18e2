"""The ``markovmix rtd`` subcommand (registered by :mod:`markovmix.cli.app`): the residence
time distribution of a continuous mixer and its variance reduction ratio
(:func:`markovmix.solvers.rtd.rtd`, docs/continuous.md)."""

from __future__ import annotations

import argparse
from typing import Any

from markovmix.cli.options import (
    add_backend_option,
    add_figure_options,
    count_arg,
    figure_dpi,
    load_cli_scene,
    output_file,
    parse_assignments,
    path_arg,
    substeps_arg,
)
from markovmix.errors import MarkovmixError
from markovmix.io.atomic import write_json
from markovmix.solvers.rtd import rtd

FIGURE_FORMATS = (".png", ".svg", ".pdf")


def _sd(text: str) -> dict[str, float]:
    try:
        return parse_assignments(text, "--feed-sd")
    except MarkovmixError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: Any) -> None:
    """Add ``rtd`` to the subparsers ``sub`` of the markovmix parser.

    Long by being declarative: one ``add_argument`` per option of the command, in the
    order of its help.
    """
    r = sub.add_parser(
        "rtd",
        help="the residence time distribution of a continuous mixer (docs/continuous.md)",
        description="Label the feed of one transition and follow it through SCENE (a scene "
        "with a flow, chain or physical): E[r] of every component, its mean and variance, "
        "and the variance reduction ratio 1 / sum E^2 for white feed noise; with --feed-sd "
        "(or the scene's own flow.feed_sd) also the VRR measured from a run with that noise.",
    )
    r.add_argument("scene", metavar="SCENE")
    r.add_argument(
        "--steps",
        type=count_arg("a number of transitions >= 1"),
        default=None,
        metavar="K",
        help="follow the pulse for K transitions (default: 20 mean residence times, 20 w / f)",
    )
    r.add_argument(
        "--pulse",
        type=count_arg("a transition >= 1"),
        default=1,
        metavar="P",
        help="label the feed of transition P (default 1: from the initial state)",
    )
    r.add_argument(
        "--feed-sd",
        type=_sd,
        default=None,
        metavar="NAME=SD,...",
        help="fluctuations of the feed for the measured VRR (every component but the last; "
        "default: the scene's flow.feed_sd)",
    )
    r.add_argument(
        "--vrr-steps",
        type=count_arg("a number of transitions >= 2", low=2),
        default=10_000,
        metavar="N",
        help="transitions of the run that measures the VRR, after the start-up (default 10000)",
    )
    r.add_argument(
        "--output",
        type=path_arg,
        default=None,
        metavar="OUT.json",
        help="write E, the moments and the VRR per component as JSON",
    )
    r.add_argument(
        "--figure",
        type=path_arg,
        default=None,
        metavar="OUT.png",
        help="draw E against the residence time, each mean marked (.png, .svg or .pdf)",
    )
    add_figure_options(r)
    r.add_argument(
        "--substeps",
        type=substeps_arg,
        default=1,
        help="split each column step into n substeps with d/n, nu/n ('auto': as needed)",
    )
    r.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    add_backend_option(r)
    r.set_defaults(func=_cmd_rtd)


def _cmd_rtd(args: argparse.Namespace) -> int:
    out = (
        output_file(args.output, (".json",), inputs=[args.scene], stem="rtd")
        if args.output
        else None
    )
    fig_path = None
    if args.figure:
        from markovmix.plot.run import require_matplotlib

        require_matplotlib()
        fig_path = output_file(
            args.figure, FIGURE_FORMATS, inputs=[args.scene], option="--figure", stem="rtd"
        )
    scene = load_cli_scene(args.scene, keep_physical=True)
    result = rtd(
        scene, steps=args.steps, pulse=args.pulse, feed_sd=args.feed_sd,
        vrr_steps=args.vrr_steps, substeps=args.substeps, backend=args.backend,
    )  # fmt: skip
    written = []
    if out is not None:
        write_json(out, result.to_dict())
        written.append(out)
    if fig_path is not None:
        from markovmix.plot.base import styled, write_figure
        from markovmix.plot.grid import plot_rtd

        with styled(args.style):
            figure = plot_rtd(result)
        write_figure(figure, fig_path, dpi=figure_dpi(args))
        written.append(fig_path)
    if not args.quiet:
        print(result.summary())
        for path in written:
            print(f"wrote {path}")
    return 0
