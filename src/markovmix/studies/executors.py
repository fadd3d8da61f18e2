"""Where a study's chunks run: in this process, on a process pool, or on a dask cluster.

:func:`executor_for` gives the ``concurrent.futures.Executor`` of the command line's
``--workers N`` (a pool of fresh processes) or ``--scheduler ADDRESS`` (a dask.distributed
cluster, through ``Client.get_executor()``), shut down on exit. From Python, any
``Executor`` may be passed to a study (:func:`markovmix.arguments.check_executor`).
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager

from markovmix.errors import MarkovmixError, shorten

__all__ = ["executor_for"]


@contextmanager
def executor_for(
    workers: int | None = None, scheduler: str | None = None
) -> Iterator[Executor | None]:
    """The executor of ``--workers N`` (a process pool) or ``--scheduler ADDRESS`` (a
    dask.distributed cluster, through ``Client.get_executor()``), shut down on exit;
    ``None`` (run in this process) when neither is given.

    Raises
    ------
    MarkovmixError
        Both given, a bad number, dask.distributed not installed, an address that is not
        one (refused before connecting), or no scheduler at the address.
    """
    if workers is not None and scheduler is not None:
        raise MarkovmixError(
            "--workers and --scheduler were both given; the process pool and "
            "the dask cluster are two ways to run the chunks, so give one"
        )
    if scheduler is not None:
        with _dask_executor(scheduler) as ex:
            yield ex
        return
    if workers is None:
        yield None
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise MarkovmixError(f"--workers is {workers!r}; give a number of processes >= 1")
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # a fresh interpreter per worker: forking a process that has numba's threads running
    # can deadlock the child
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        yield pool
    finally:
        pool.shutdown(cancel_futures=True)


def _check_address(scheduler: str) -> None:
    """Refuse a scheduler address that is not one, before a Client is made: a Client
    that fails on an address it cannot parse is left half built, and its ``__del__`` then
    waits 20 s to close it and prints a traceback."""
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address

    try:
        scheme, loc = parse_address(scheduler)
        backend = registry.get_backend(scheme)
        try:
            backend.get_address_host_port(loc)
        except NotImplementedError:  # a scheme without a port (inproc://): its own check
            backend.get_address_host(loc)
    except (ValueError, TypeError) as exc:
        raise MarkovmixError(
            f"--scheduler {shorten(scheduler, 200)}: not an address "
            f"({shorten(str(exc), 200)}); give the address of a running dask "
            "scheduler as tcp://HOST:PORT or HOST:PORT, e.g. tcp://127.0.0.1:8786"
        ) from None


@contextmanager
def _dask_executor(scheduler: str) -> Iterator[Executor]:
    """The executor of a dask.distributed client of the scheduler at ``scheduler``,
    closed on exit."""
    try:
        from distributed import Client
    except ImportError:
        raise MarkovmixError(
            "--scheduler needs dask.distributed, which is not installed; "
            "pip install 'markovmix[dask]'"
        ) from None
    _check_address(scheduler)
    try:
        client = Client(scheduler, timeout=10, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise MarkovmixError(
            f"--scheduler {shorten(scheduler, 200)}: cannot connect "
            f"({type(exc).__name__}: {shorten(str(exc), 200)}); give the "
            "address of a running dask scheduler, e.g. tcp://127.0.0.1:8786"
        ) from None
    try:
        yield client.get_executor()
    finally:
        client.close()
