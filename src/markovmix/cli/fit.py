"""The ``markovmix fit`` subcommand (registered by :mod:`markovmix.cli`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from markovmix.cli.options import (
    add_backend_option,
    count_arg,
    load_cli_scene,
    output_file,
    path_arg,
)
from markovmix.errors import MarkovmixError
from markovmix.fitting.data import load_measurements
from markovmix.io.atomic import atomic_write_many
from markovmix.io.files import builtin_scenes, parse_json, read_source
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

if TYPE_CHECKING:  # pragma: no cover
    from markovmix.fitting.result import FitResult, PhysicalFitResult


def _bound(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, rest = text.partition("=")
    parts = rest.split(",")
    try:
        if not sep or len(parts) != 2:
            raise ValueError
        return name.strip(), (float(parts[0]), float(parts[1]))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not NAME=LO,HI (e.g. dispersion=0,0.3)"
        ) from None


def _cells(text: str) -> int | str:
    """``--cells``: ``auto`` or a number of cells 1..10000."""
    if text == "auto":
        return "auto"
    return count_arg("a number of cells 1..10000 or 'auto'", 1, 10_000)(text)


def register(sub: Any) -> None:
    """Add ``fit`` to the subparsers ``sub`` of the markovmix parser.

    Long by being declarative: one ``add_argument`` per option of the command, in the order
    of its help.
    """
    scenes = ", ".join(builtin_scenes())
    f = sub.add_parser(
        "fit",
        help="fit a scene's parameters to measured profiles (least squares)",
        description="Fit the free parameters of SCENE to the measured profiles in DATA.csv "
        "(columns step or time, component, cell, fraction, optional sd; see "
        "docs/fitting.md) and print the values with standard errors. "
        f"SCENE is a JSON file or a built-in name ({scenes}). A physical scene "
        "with physical free parameters (dispersion_coefficient, "
        "segregation_velocities[a][b]) is fitted in physical units, to data at "
        "any times, over depth intervals (depth_top,depth_bottom), with "
        "profile-likelihood intervals and the optimum time; several SCENE "
        'DATA.csv pairs (or one manifest JSON {"experiments": [{"scene": ..., '
        '"data": ...}]}) are fitted together, sharing the free parameters.',
    )
    f.add_argument(
        "inputs",
        nargs="+",
        metavar="SCENE DATA.csv",
        help="a scene and its measurements; repeat the pair for a global fit of "
        "physical scenes, or give one manifest JSON",
    )
    f.add_argument(
        "--free",
        action="append",
        default=[],
        metavar="NAME",
        help="a free parameter (repeatable): dispersion, segregation_rates (all "
        "non-zero rates) or one entry such as segregation_rates[0][2] or "
        "segregation_rates[fine][coarse]; for a physical scene also "
        "dispersion_coefficient, segregation_velocities or "
        "segregation_velocities[0][2] (a physical fit); none: evaluate the "
        "scene as it is",
    )
    f.add_argument(
        "--bound",
        action="append",
        default=[],
        type=_bound,
        metavar="NAME=LO,HI",
        help="bounds of a free parameter or group (repeatable, once per parameter; "
        "names as in --free, e.g. segregation_rates[fine][coarse]=0,0.5; an entry's "
        "bound overrides its group's); default dispersion 0,0.5 and rates 0,1, lowered "
        "where needed to keep the run valid; physical parameters 0 to 4 x the scene's value",
    )
    f.add_argument(
        "--cells",
        type=_cells,
        default=None,
        metavar="M|auto",
        help="physical fit: the model's number of cells (default: each scene's "
        "cells; the measured layers are averaged over the model's cells), or auto: "
        "fits at each scene's cells x1, x2, x4 (x8 where needed), extrapolated, with "
        "the discretization error in every interval",
    )
    f.add_argument(
        "--model",
        choices=("chain", "continuous"),
        default="chain",
        help="physical fit: the chain at the fit's resolution (default, the "
        "paper's way) or its continuous-time limit (converged in time, not in the "
        "cells: see --cells auto)",
    )
    f.add_argument(
        "--scheme",
        choices=("upwind", "muscl"),
        default=None,
        help="physical fit: the finite-volume scheme of --model continuous, upwind "
        "(default, the chain's limit) or muscl (second order in the cells); with the "
        "chain, only upwind",
    )
    f.add_argument(
        "--optimum-samples",
        type=count_arg("a number of parameter sets 0..100000", 0, 100_000),
        default=None,
        metavar="N",
        help="physical fit: parameter sets drawn for the optimum time's interval "
        "(default 512 for the chain, 64 for the continuous model; 0 or 1: no interval, "
        "and a much shorter fit)",
    )
    f.add_argument(
        "--output",
        type=path_arg,
        metavar="OUT.json",
        default=None,
        help="write parameters, standard_errors, residual_norm, scene (the fitted "
        "scene) and more as JSON; a physical fit adds intervals, units and "
        "optimum_time",
    )
    f.add_argument(
        "--scene-output",
        type=path_arg,
        metavar="FITTED.json",
        default=None,
        help="write the fitted scene (for a physical fit: the first experiment's "
        "physical scene with the fitted values) as JSON",
    )
    f.add_argument(
        "--plot",
        type=path_arg,
        metavar="FIG.png",
        default=None,
        help="draw model against data at the measured steps or times (.png, "
        ".svg, .pdf; needs the plot extra; a physical fit: its first experiment)",
    )
    add_backend_option(f)
    f.set_defaults(func=cmd_fit)


def _pairs(inputs: list[str]) -> tuple[list[tuple[str, str]], list[str]]:
    """(scene, data) pairs from the positional arguments, and every input path."""
    if len(inputs) == 1:
        return _manifest(inputs[0])
    if len(inputs) % 2:
        raise MarkovmixError(
            f"{len(inputs)} inputs: give SCENE DATA.csv pairs (an even number), or one "
            "manifest JSON file listing the experiments"
        )
    pairs = list(zip(inputs[0::2], inputs[1::2]))
    return pairs, list(inputs)


def _manifest(path: str) -> tuple[list[tuple[str, str]], list[str]]:
    text, label = read_source(path)
    data = parse_json(text, label)
    exps = data.get("experiments") if isinstance(data, dict) else None
    if (
        not isinstance(exps, list)
        or not exps
        or set(data) != {"experiments"}
        or not all(
            isinstance(e, dict)
            and set(e) == {"scene", "data"}
            and all(isinstance(v, str) and v for v in e.values())
            for e in exps
        )
    ):
        raise MarkovmixError(
            f"{label}: one input is read as a manifest, a JSON object "
            '{"experiments": [{"scene": "A.json", "data": "A.csv"}, ...]} (paths relative to '
            "the manifest); otherwise give SCENE DATA.csv"
        )
    base = Path(path).parent
    pairs = [
        (
            str(base / e["scene"]) if e["scene"] not in builtin_scenes() else e["scene"],
            str(base / e["data"]),
        )
        for e in exps
    ]
    return pairs, [path] + [x for pr in pairs for x in pr]


def _load_any(source: str) -> Scene | PhysicalScene:
    """A scene file as it is (a physical scene stays physical); a built-in scene is fitted
    as the chain it names."""
    return load_cli_scene(source, keep_physical=source not in builtin_scenes())


def _is_physical_fit(free: list[str]) -> bool:
    return any(
        n.strip().startswith(("dispersion_coefficient", "segregation_velocities")) for n in free
    )


def cmd_fit(args: argparse.Namespace) -> int:
    """Run ``markovmix fit``; every check of the options and every output path comes
    before the fit, and the fit before the first write."""
    pairs, inputs = _pairs(list(args.inputs))
    physical = _is_physical_fit(args.free)
    if not physical:
        _check_chain_options(args, pairs)
    elif args.scheme == "muscl" and args.model != "continuous":
        raise MarkovmixError(
            "--scheme muscl is a scheme of the continuous model; the chain is upwind by its "
            "construction: add --model continuous, or drop --scheme"
        )
    out, scene_out, fig = _outputs(args, inputs)
    result = _fit_physical(args, pairs) if physical else _fit_chain(args, pairs)
    _write(result, out, scene_out, fig)
    print(result.summary())
    for path in (fig, out, scene_out):
        if path is not None:
            print(f"wrote {path}")
    return 0


def _check_chain_options(args: argparse.Namespace, pairs: list[tuple[str, str]]) -> None:
    """A chain fit takes one experiment and none of the physical fit's options."""
    if len(pairs) > 1:
        raise MarkovmixError(
            f"{len(pairs)} experiments: a global fit shares physical parameters; give "
            "physical scenes and --free dispersion_coefficient / segregation_velocities[a][b]"
        )
    for opt, bad in (
        ("--cells", args.cells is not None),
        ("--model", args.model != "chain"),
        ("--scheme", args.scheme is not None),
        ("--optimum-samples", args.optimum_samples is not None),
    ):
        if bad:
            raise MarkovmixError(
                f"{opt} applies to physical fits: give a physical scene and "
                "--free dispersion_coefficient (or a velocity)"
            )


def _outputs(
    args: argparse.Namespace, inputs: list[str]
) -> tuple[Path | None, Path | None, Path | None]:
    """The checked paths of ``--output``, ``--scene-output`` and ``--plot`` (None where not
    given); the figure also needs matplotlib, checked here."""
    # the format follows the extension: the fit is written as JSON only
    out = output_file(args.output, (".json",), inputs=inputs, stem="fit") if args.output else None
    scene_out = (
        output_file(
            args.scene_output, (".json",), inputs=inputs, option="--scene-output", stem="scene"
        )
        if args.scene_output
        else None
    )
    if out is not None and scene_out is not None and out.resolve() == scene_out.resolve():
        raise MarkovmixError(
            f"--output and --scene-output are both {args.output}; give two different files"
        )
    fig = None
    if args.plot:
        from markovmix.plot.fit import PLOT_FORMATS
        from markovmix.plot.run import require_matplotlib

        fig = output_file(args.plot, PLOT_FORMATS, inputs=inputs, option="--plot", stem="fit")
        require_matplotlib()
    return out, scene_out, fig


def _fit_physical(args: argparse.Namespace, pairs: list[tuple[str, str]]) -> PhysicalFitResult:
    """The physical fit of every (scene, data) pair, the scenes physical."""
    from markovmix.fitting.data import load_depth_measurements
    from markovmix.fitting.physical import fit_physical  # scipy.optimize only when fitting

    exps = []
    for scene_path, data_path in pairs:
        sc = _load_any(scene_path)
        if not isinstance(sc, PhysicalScene):
            raise MarkovmixError(
                f"{scene_path}: a chain scene, but the free parameters are physical; give "
                "a physical scene (with height, cells, dispersion_coefficient) or free "
                "dispersion / segregation_rates"
            )
        exps.append((sc, load_depth_measurements(data_path, sc)))
    return fit_physical(
        exps,
        args.free,
        bounds=args.bound,
        cells=args.cells,
        model=args.model,
        scheme=args.scheme or "upwind",
        n_samples=args.optimum_samples,
        backend=args.backend,
    )


def _fit_chain(args: argparse.Namespace, pairs: list[tuple[str, str]]) -> FitResult:
    """The chain fit of the one pair (a physical scene fitted as the chain it names)."""
    from markovmix.fitting.chain import fit  # scipy.optimize only when fitting

    sc = _load_any(pairs[0][0])
    scene = sc.to_scene() if isinstance(sc, PhysicalScene) else sc
    data = load_measurements(pairs[0][1], scene)
    return fit(scene, data, args.free, bounds=args.bound, backend=args.backend)


def _write(result: Any, out: Path | None, scene_out: Path | None, fig: Path | None) -> None:
    """The figure, then the JSON files all or nothing (atomically)."""
    items: list[tuple[Path, Any, bool]] = []
    if out is not None:
        text = json.dumps(result.to_dict(), allow_nan=False)
        items.append((out, lambda fo, text=text: fo.write(text), False))
    if scene_out is not None:
        scene_text = result.scene.to_json()
        items.append((scene_out, lambda fo, t=scene_text: fo.write(t), False))
    try:
        if fig is not None:
            from markovmix.plot.fit import save_fit_plot

            save_fit_plot(fig, result)
        if items:
            atomic_write_many(items)
    except OSError as exc:
        raise MarkovmixError(
            f"{exc.filename or 'output'}: cannot write ({exc.strerror or exc}); "
            "nothing was written there"
        ) from None
