"""Resource estimates made before work starts: memory for a run and for its output.

A run that cannot fit is refused up front with the numbers and the fix, instead of
marching for an hour and then failing in the export (or being killed by the system).
The estimates are deliberately a little high; measured peaks are in docs/numerics.md.
"""

from __future__ import annotations

import math
import sys

from markovmix.errors import ResourceError

#: Peak memory of a JSON export per float value (``tolist`` boxes each value, then
#: ``json.dumps`` builds the text); measured at about 11, rounded up.
JSON_BYTES_PER_VALUE = 16 * 8
#: Peak of the sigma table of a CSV export per float value (it is built as one string);
#: measured at about 5.5 (the state table is written step by step).
CSV_SIGMA_BYTES_PER_VALUE = 6 * 8
#: Extra memory of an ``.npz`` export per float value (written in chunks).
NPZ_BYTES_PER_VALUE = 8
#: Needs below this are not compared with the available memory: reading it costs about
#: 50 us (three files), which is most of what a small run costs on the compiled backend,
#: and no machine that runs Python lacks 64 MB.
SMALL_BYTES = 64 * 2**20


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as f:
            text = f.read(64).strip()
    except (OSError, UnicodeDecodeError):
        return None
    return int(text) if text.isdigit() else None


def available_memory() -> int | None:
    """Bytes this process may still allocate: the least of the system's available memory,
    the container's (cgroup) limit less its use, and the address-space limit; ``None``
    when none of them is known."""
    limits = []
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    limits.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    cg_max = _read_int("/sys/fs/cgroup/memory.max")
    cg_use = _read_int("/sys/fs/cgroup/memory.current")
    if cg_max is not None and cg_use is not None:
        limits.append(max(cg_max - cg_use, 0))
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            limits.append(int(soft))
    except (ImportError, OSError, ValueError):  # pragma: no cover - not POSIX
        pass
    return min(limits) if limits else None


def run_bytes(
    steps: int, n_components: int, cells: int, *, batch: int = 1, store_states: bool = False
) -> int:
    """Memory a march of ``steps`` transitions keeps: the sigma history (per component and
    for the mixture) and, with ``store_states``, the state history."""
    rows = steps + 1
    values = rows * batch * (n_components + 1) + 4 * batch * n_components * cells
    if store_states:
        values += rows * batch * n_components * cells
    return 8 * values


def output_bytes(
    fmt: str, steps: int, n_components: int, cells: int, *, store_states: bool = False
) -> int:
    """Extra memory needed to write a result of ``steps`` transitions as ``fmt``
    (``.json``, ``.csv`` or ``.npz``) on top of the result itself."""
    rows = steps + 1
    sig = rows * (n_components + 1)
    states = rows * n_components * cells if store_states else 0
    if fmt == ".json":
        return JSON_BYTES_PER_VALUE * (sig + states + n_components * cells)
    if fmt == ".csv":
        return CSV_SIGMA_BYTES_PER_VALUE * sig
    return NPZ_BYTES_PER_VALUE * (sig + states) // 8


def _gb(x: float) -> str:
    return f"{x / 1e9:.3g} GB"


def check_memory(needed: int, what: str, fix: str) -> None:
    """Raise :class:`ResourceError` when ``needed`` bytes exceed what may be allocated.

    ``what`` says what needs the memory, ``fix`` how to need less. Sizes beyond what an
    array can index are refused even when the available memory is unknown.
    """
    if needed > sys.maxsize:
        raise ResourceError(
            f"not enough memory: {what} would need {needed:.3g} bytes, more than "
            f"any array can hold; {fix}"
        )
    if needed < SMALL_BYTES:
        return
    avail = available_memory()
    if avail is not None and needed > avail:
        raise ResourceError(
            f"not enough memory: {what} would need about {_gb(needed)}, but "
            f"only {_gb(avail)} are available; {fix}"
        )


def check_run(
    steps: int,
    n_components: int,
    cells: int,
    *,
    batch: int = 1,
    store_states: bool = False,
    transition_duration: float | None = None,
    output: str | None = None,
) -> None:
    """Everything a run of ``steps`` transitions needs, checked before it starts.

    Memory for the march and (``output``: an extension) for writing the result, and, with
    a ``transition_duration``, that the time of the last transition is a finite number.

    Raises
    ------
    ResourceError
        The run or its output would not fit, or its times would overflow.
    """
    if transition_duration is not None and not math.isfinite(steps * transition_duration):
        raise ResourceError(
            f"{steps} transitions of {transition_duration!r} would end at a time that "
            "overflows to infinity; use fewer steps or a larger time unit"
        )
    need = run_bytes(steps, n_components, cells, batch=batch, store_states=store_states)
    if output is None and need < SMALL_BYTES:  # the common case, without its message
        return
    what = f"{steps} transitions of {n_components} components x {cells} cells"
    fix = "use fewer steps or cells" + (", and no state history" if store_states else "")
    if output is not None:
        need += output_bytes(output, steps, n_components, cells, store_states=store_states)
        what += f" written as {output}"
        fix += ", or write .npz (the most compact)" if output != ".npz" else ""
    if store_states:
        what += " with the state history"
    check_memory(need, what, fix)
