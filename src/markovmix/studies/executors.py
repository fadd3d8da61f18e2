"""Where a study's chunks run: in this process, on a process pool, or on a dask cluster.

:func:`executor_for` gives the ``concurrent.futures.Executor`` of the command line's
``--workers N`` (a pool of fresh processes) or ``--scheduler ADDRESS`` (a dask.distributed
cluster, through ``Client.get_executor()``), shut down on exit. From Python, any
``Executor`` may be passed to a study (:func:`markovmix.arguments.check_executor`).

Both end cleanly on every signal the writer handles (SIGTERM, SIGHUP, SIGINT:
:func:`markovmix.io.atomic.interruptible`): the pool's workers are ended (not left to
finish their chunks as orphans) and the dask client is closed, then the signal takes its
usual effect. A scheduler address is checked before a client is made: a bounded connect,
dask's handshake and the peer's identity (:func:`check_scheduler`), so that a port that
says nothing, or speaks another protocol, fails in seconds with one line.
"""

from __future__ import annotations

import asyncio
import gc
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

from markovmix.errors import MarkovmixError, shorten
from markovmix.io.atomic import interruptible

__all__ = ["SCHEDULER_TIMEOUT", "check_scheduler", "concurrency", "executor_for"]

#: Seconds for each step of reaching a scheduler: the connect, dask's handshake and the
#: answer to "who are you" (a refused port fails at once).
SCHEDULER_TIMEOUT = 10.0

_FIX = "give the address of a running dask scheduler, e.g. tcp://127.0.0.1:8786"


@contextmanager
def executor_for(
    workers: int | None = None, scheduler: str | None = None
) -> Iterator[Executor | None]:
    """The executor of ``--workers N`` (a process pool) or ``--scheduler ADDRESS`` (a
    dask.distributed cluster, through ``Client.get_executor()``), shut down on exit;
    ``None`` (run in this process) when neither is given. SIGTERM, SIGHUP and SIGINT
    inside the block end the pool's workers (or close the client) before they take
    their usual effect.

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

    with interruptible("the study was stopped and its workers ended"):
        # a fresh interpreter per worker: forking a process that has numba's threads
        # running can deadlock the child
        pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_start
        )
        try:
            yield pool
        except BaseException:  # a signal, an error, KeyboardInterrupt: no chunk is awaited
            end_workers(pool)
            raise
        pool.shutdown(cancel_futures=True)


def _worker_start() -> None:
    """Run in each worker as it starts: Ctrl-C in a terminal reaches the whole process
    group, and the main process ends the workers; each of them would otherwise print its
    own KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def end_workers(pool: ProcessPoolExecutor) -> None:
    """End the worker processes of ``pool`` now (SIGTERM, then SIGKILL for one that does
    not end within 5 s) and shut it down, without waiting for their chunks: waiting
    would leave them running after this process ended by a signal.

    The order matters. The pool first drops the chunks no worker has started (a future
    the caller cancelled among them): once its workers are ended it marks every chunk
    still listed as failed, and on Python < 3.12 a cancelled one there kills its manager
    thread, which then never releases the pool's semaphores (the resource tracker's
    "leaked semaphore objects"). Then, once the workers are ended, the manager thread is
    awaited: it closes the pool's queues, and their semaphores leak too if this process
    exits first.
    """
    # the pool's own record of its processes (Python 3.14 adds terminate_workers() for this)
    procs = list((getattr(pool, "_processes", None) or {}).values())
    # the first shutdown forgets the manager thread, so the second cannot join it
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    _await_dropped(pool, manager, 10.0)
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError, AttributeError):  # already ended, or closed
            pass
    pool.shutdown(wait=True)
    for p in procs:
        try:
            p.join(5)
            if p.is_alive():
                p.kill()
                p.join(5)
        except (OSError, ValueError, AttributeError, AssertionError):
            pass
    if manager is not None:
        manager.join(10)
    # the pool's queues release their semaphores when collected, not at a signal's exit
    gc.collect()


def _await_dropped(pool: ProcessPoolExecutor, manager: Any, seconds: float) -> None:
    """Wait (at most ``seconds``) until ``manager``, the manager thread of a shut-down
    ``pool``, has dropped the cancelled chunks from its list: only running ones are left.

    The pool asks for the drop by setting its ``_cancel_pending_futures``, and the thread
    clears it once done. The thread then holds a new list; the pool keeps the old one, so
    the list to watch is the thread's.
    """
    if manager is None:
        return
    deadline = time.monotonic() + seconds
    while manager.is_alive() and time.monotonic() < deadline:
        items = getattr(manager, "pending_work_items", None)
        if not isinstance(items, dict):
            return
        if not getattr(pool, "_cancel_pending_futures", False):
            try:
                if not any(w.future.cancelled() for w in list(items.values())):
                    return
            except RuntimeError:  # changed while read: look again
                pass
        time.sleep(0.01)


def concurrency(executor: Executor | None) -> int:
    """How many chunks ``executor`` runs at once in this machine's memory: a process or
    thread pool's workers; 1 for this process, and for a dask cluster (its workers have
    their own memory, and their own limits)."""
    if isinstance(executor, (ProcessPoolExecutor, ThreadPoolExecutor)):
        n = getattr(executor, "_max_workers", 1)
        return n if isinstance(n, int) and n >= 1 else 1
    return 1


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


async def _ask(address: str, timeout: float) -> tuple[str, Any]:
    """What the peer at ``address`` says: ``("connect", error)``, ``("handshake", error)``,
    ``("identity", error)`` for the step that failed, or ``("ok", identity)``. Each step
    is bounded by ``timeout``: distributed's own connect waits for the handshake without
    a limit, and reads a frame length from whatever bytes arrive (an HTTP reply makes it
    allocate exabytes)."""
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address
    from distributed.security import Security

    scheme, loc = parse_address(address)
    connector = registry.get_backend(scheme).get_connector()
    args = Security().get_connection_args("client")
    try:
        comm = await asyncio.wait_for(connector.connect(loc, deserialize=False, **args), timeout)
    except Exception as exc:  # noqa: BLE001 - any failure to connect is the answer
        return "connect", exc
    step = "handshake"
    try:
        await asyncio.wait_for(comm.write(comm.handshake_info()), timeout)
        info = await asyncio.wait_for(comm.read(), timeout)
        if not (isinstance(info, dict) and "pickle-protocol" in info):
            return step, ValueError(f"the peer sent {shorten(repr(info), 80)}")
        step = "identity"
        await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout)
        ident = await asyncio.wait_for(comm.read(), timeout)
        return "ok", ident
    except Exception as exc:  # noqa: BLE001 - another protocol's bytes fail in any way
        return step, exc
    finally:
        comm.abort()


def check_scheduler(address: str, timeout: float | None = None) -> None:
    """Refuse ``address`` unless a dask scheduler answers there, within ``timeout``
    seconds per step (default :data:`SCHEDULER_TIMEOUT`).

    The talk runs on its own event loop in its own thread, joined with a deadline, so
    that nothing the peer does (or does not do) can hold the caller longer.

    Raises
    ------
    MarkovmixError
        Nothing listens at the address, or what listens is not a dask scheduler (silent,
        another protocol, or a dask worker): one line saying which.
    """
    limit = SCHEDULER_TIMEOUT if timeout is None else float(timeout)
    shown = shorten(address, 200)
    found: list[tuple[str, Any]] = []

    def talk() -> None:
        try:
            found.append(asyncio.run(_ask(address, limit)))
        except Exception as exc:  # noqa: BLE001 - reported below, by step
            found.append(("connect", exc))

    thread = threading.Thread(target=talk, name="markovmix-scheduler-check", daemon=True)
    thread.start()
    thread.join(3 * limit + 1)
    step, answer = found[0] if found else ("handshake", TimeoutError())
    if isinstance(answer, (TimeoutError, asyncio.TimeoutError)):
        why = f"no answer within {limit:g} s"
    elif step == "connect":
        why = shorten(f"{type(answer).__name__}: {answer}", 200)
    elif isinstance(answer, (OSError, EOFError)):  # distributed's CommClosedError is one
        why = "it closed the connection"
    else:  # a frame length read from an HTTP reply or an SSH banner, undecodable bytes
        why = "it sent bytes that are not dask's protocol"
    if step == "connect":
        raise MarkovmixError(f"--scheduler {shown}: cannot connect ({why}); {_FIX}")
    if step != "ok":
        raise MarkovmixError(
            f"--scheduler {shown}: does not answer as a dask scheduler ({why}, at the "
            f"{step}); {_FIX} (not its dashboard's HTTP port, 8787 by default)"
        )
    kind = answer.get("type") if isinstance(answer, dict) else None
    if kind != "Scheduler":
        raise MarkovmixError(
            f"--scheduler {shown}: does not answer as a dask scheduler (it says it is "
            f"{shorten(repr(kind), 40)}); {_FIX} (a worker's address is not it)"
        )


@contextmanager
def _dask_executor(scheduler: str) -> Iterator[Executor]:
    """The executor of a dask.distributed client of the scheduler at ``scheduler``,
    closed on exit (also on SIGTERM, SIGHUP and SIGINT)."""
    try:
        from distributed import Client
    except ImportError:
        raise MarkovmixError(
            "--scheduler needs dask.distributed, which is not installed; "
            "pip install 'markovmix[dask]'"
        ) from None
    _check_address(scheduler)
    check_scheduler(scheduler)
    with interruptible("the study was stopped and its client closed"):
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise MarkovmixError(
                f"--scheduler {shorten(scheduler, 200)}: cannot connect "
                f"({type(exc).__name__}: {shorten(str(exc), 200)}); {_FIX}"
            ) from None
        try:
            yield client.get_executor()
        finally:
            client.close()
