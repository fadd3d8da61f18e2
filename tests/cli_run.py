"""Run the command line in this process, as a user would in a shell."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from typing import Any

from markovmix import cli


def run_cli(argv: Sequence[Any]) -> tuple[int, str, str]:
    """``markovmix ARGV``: its exit status (argparse's own errors included), stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse's own errors
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()
