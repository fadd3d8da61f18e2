"""The ``markovmix fit`` subcommand (registered by :mod:`markovmix.cli`)."""

from __future__ import annotations

import argparse
from typing import Any

from pydantic import ValidationError

from .cliargs import add_backend_option
from .data import load_measurements
from .errors import MarkovmixError, format_validation_error
from .export import check_output_path, write_json
from .spec import builtin_scenes, load_scene


def _bound(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, rest = text.partition("=")
    parts = rest.split(",")
    try:
        if not sep or len(parts) != 2:
            raise ValueError
        return name.strip(), (float(parts[0]), float(parts[1]))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not NAME=LO,HI (e.g. dispersion=0,0.3)") from None


def register(sub: Any) -> None:
    """Add ``fit`` to the subparsers ``sub`` of the markovmix parser."""
    scenes = ", ".join(builtin_scenes())
    f = sub.add_parser(
        "fit", help="fit a scene's parameters to measured profiles (least squares)",
        description="Fit the free parameters of SCENE to the measured profiles in DATA.csv "
                    "(columns step or time, component, cell, fraction, optional sd; see "
                    "docs/fitting.md) and print the values with standard errors. "
                    f"SCENE is a JSON file or a built-in name ({scenes}).")
    f.add_argument("scene", metavar="SCENE")
    f.add_argument("data", metavar="DATA.csv")
    f.add_argument("--free", action="append", default=[], metavar="NAME",
                   help="a free parameter (repeatable): dispersion, segregation_rates (all "
                        "non-zero rates) or one entry such as segregation_rates[0][2] or "
                        "segregation_rates[fine][coarse]; none: evaluate the scene as it is")
    f.add_argument("--bound", action="append", default=[], type=_bound, metavar="NAME=LO,HI",
                   help="bounds of a free parameter or group (repeatable); default dispersion "
                        "0,0.5 and rates 0,1, lowered where needed to keep the run valid")
    f.add_argument("--output", metavar="OUT.json", default=None,
                   help="write parameters, standard_errors, residual_norm, scene (the fitted "
                        "scene) and more as JSON")
    f.add_argument("--plot", metavar="FIG.png", default=None,
                   help="draw model against data at the measured steps (.png, .svg, .pdf; "
                        "needs the plot extra)")
    add_backend_option(f)
    f.set_defaults(func=cmd_fit)


def cmd_fit(args: argparse.Namespace) -> int:
    """Run ``markovmix fit``; every check happens before anything is written."""
    from .fit import fit  # scipy.optimize only when fitting

    inputs = [args.scene, args.data]
    # the format follows the extension: the fit is written as JSON only
    out = check_output_path(args.output, (".json",), inputs=inputs) if args.output else None
    fig = None
    if args.plot:
        from .fitplot import check_plot_path, require_matplotlib

        fig = check_plot_path(args.plot, inputs=inputs)
        require_matplotlib()
    try:
        scene = load_scene(args.scene)
    except ValidationError as exc:
        label = f"built-in scene {args.scene!r}" if args.scene in builtin_scenes() else args.scene
        raise MarkovmixError(format_validation_error(exc, label)) from None
    data = load_measurements(args.data, scene)
    result = fit(scene, data, args.free, bounds=dict(args.bound), backend=args.backend)
    try:
        if fig is not None:
            from .fitplot import save_fit_plot

            save_fit_plot(fig, result)
        if out is not None:
            write_json(out, result.to_dict())
    except OSError as exc:
        raise MarkovmixError(f"{exc.filename or 'output'}: cannot write ({exc.strerror or exc}); "
                             "nothing was written there") from None
    print(result.summary())
    for path in (fig, out):
        if path is not None:
            print(f"wrote {path}")
    return 0
