"""The ``markovmix compile`` subcommand: compile the engine ahead of time (registered by
:mod:`markovmix.cli.app`, inside its error boundary)."""

from __future__ import annotations

import argparse
from typing import Any

from markovmix.engine.backend import cache_dir, cache_is_warm, warm_cache


def register(sub: Any) -> None:
    """``markovmix compile``: fill the compiled engine's disk cache."""
    c = sub.add_parser(
        "compile",
        help="compile the engine's numba backend now, for every later process",
        description="Compile every column sweep of the numba backend (and the parallel loop "
        "over scenes) into numba's disk cache, so that later runs load it instead of "
        "compiling: for container images, CI and cluster workers. The cache is "
        "NUMBA_CACHE_DIR when set (give workers one they share), else __pycache__ beside "
        "the package (docs/usage.md, backends).",
    )
    c.add_argument(
        "--serial-only",
        action="store_true",
        help="skip the parallel loop over scenes (batches and sweeps use it)",
    )
    c.add_argument(
        "--check",
        action="store_true",
        help="compile nothing: say which sweeps the cache holds",
    )
    c.set_defaults(func=_cmd_compile)


def _cmd_compile(args: argparse.Namespace) -> int:
    from markovmix.engine.compiled import VARIANTS  # numba: only for this command

    parallel = not args.serial_only
    if args.check:
        keys = [(v, p) for v in VARIANTS for p in ((False, True) if parallel else (False,))]
        cold = [f"{v}{'+parallel' if p else ''}" for v, p in keys if not cache_is_warm(v, p)]
        where = cache_dir()
        print(
            f"cache {where}: "
            + (f"not compiled: {', '.join(cold)}" if cold else "every sweep is compiled")
        )
        return 0
    done = warm_cache(parallel=parallel)
    print(f"compiled into {cache_dir()}: {', '.join(done)}")
    return 0
