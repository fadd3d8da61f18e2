"""Hostile peers and signals around a study's processes: a scheduler address where no dask
scheduler answers, and SIGTERM, SIGHUP or SIGINT to a study that runs on a pool.

Every test here bounds its own wait (a peer that never answers must fail the test, not hang
the suite) and ends what it started: the fake servers close their sockets, the child study
runs in a session of its own and is killed with its whole process group at the end.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator

import pytest
from cli_run import run_cli as _cli

import markovmix as mm
from markovmix.studies import executors
from markovmix.studies.executors import check_scheduler, executor_for

# -- peers that are not a dask scheduler ----------------------------------------------


def _silent(conn: socket.socket) -> None:
    """Accept and say nothing (a port forwarded to nowhere, a stopped process)."""
    conn.recv(65536)
    time.sleep(30)


def _http(conn: socket.socket) -> None:
    """What an HTTP server answers to bytes it cannot parse (dask's dashboard port)."""
    conn.recv(65536)
    conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
    time.sleep(30)


def _ssh(conn: socket.socket) -> None:
    """An SSH server: it speaks first, with its banner."""
    conn.sendall(b"SSH-2.0-OpenSSH_9.6p1 Ubuntu-3ubuntu13\r\n")
    conn.recv(65536)
    time.sleep(30)


PEERS = {"silent": _silent, "http": _http, "ssh": _ssh}


@contextlib.contextmanager
def _server(behave: Callable[[socket.socket], None]) -> Iterator[str]:
    """A loopback TCP server whose every connection is handled by ``behave`` (in a
    daemon thread); yields its ``tcp://`` address; closes every socket on exit."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    conns: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:  # closed: the test is over
                return
            conns.append(conn)
            threading.Thread(target=_quietly, args=(behave, conn), daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    finally:
        listener.close()
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()


def _quietly(behave: Callable[[socket.socket], None], conn: socket.socket) -> None:
    with contextlib.suppress(OSError):
        behave(conn)


@pytest.mark.parametrize("peer", sorted(PEERS))
def test_a_peer_that_is_not_a_scheduler_is_refused_within_the_timeout(peer):
    pytest.importorskip("distributed")
    with _server(PEERS[peer]) as address:
        start = time.monotonic()
        with pytest.raises(mm.MarkovmixError) as exc:
            check_scheduler(address, timeout=1.0)
        took = time.monotonic() - start
    # three bounded steps of 1 s each at most, and a second for the thread to end
    assert took < 4.5, took
    text = str(exc.value)
    assert text.startswith(f"--scheduler {address}: does not answer as a dask scheduler"), text
    assert "\n" not in text and "tcp://127.0.0.1:8786" in text
    if peer == "silent":
        assert "no answer within 1 s" in text
    else:  # an answer in another protocol, not a frame length read from it
        assert "memory" not in text


def test_the_command_line_refuses_a_silent_scheduler_with_one_line(monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(executors, "SCHEDULER_TIMEOUT", 1.0)
    argv = ["sweep", "binary", "--vary", "dispersion=0.1", "--scheduler"]
    for behave in (_silent, _http):
        with _server(behave) as address:
            start = time.monotonic()
            rc, out, err = _cli([*argv, address])
            assert time.monotonic() - start < 5
        assert rc == 2 and out == "", err
        assert err.startswith(f"markovmix: error: --scheduler {address}: does not answer as")
        assert len(err.splitlines()) == 1, err
    with _server(_silent) as address:
        rc, _, err = _cli(["design", "binary", "--repeats", "1", "-q", "--scheduler", address])
    assert rc == 2 and "does not answer as a dask scheduler" in err


def test_an_ssh_banner_ends_the_process_with_one_line_and_nothing_ignored():
    # as a real process: the garbage frame length once became "not enough memory", and a
    # half-built Client printed "Exception ignored in Client.__del__" as the process ended
    pytest.importorskip("distributed")
    with _server(_ssh) as address:
        proc = subprocess.run(
            [sys.executable, "-m", "markovmix", "sweep", "binary", "--vary", "dispersion=0.1"]
            + ["--scheduler", address],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith(f"markovmix: error: --scheduler {address}: does not answer")
    assert len(proc.stderr.splitlines()) == 1, proc.stderr


def test_a_refused_port_still_says_cannot_connect():
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(mm.MarkovmixError, match="cannot connect"):
        check_scheduler(f"tcp://127.0.0.1:{port}", timeout=1.0)


def test_a_real_scheduler_passes_the_check_and_a_worker_does_not():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=None,
    )
    try:
        check_scheduler(cluster.scheduler_address, timeout=5.0)
        worker = next(iter(cluster.workers.values())).address
        with pytest.raises(mm.MarkovmixError, match="a worker's address is not it"):
            check_scheduler(worker, timeout=5.0)
    finally:
        cluster.close()


# -- signals to a study on a pool ------------------------------------------------------

# the child starts with SIGINT as a foreground process has it: a shell that runs the suite
# as a background job hands its children SIGINT ignored, and an ignored signal stays ignored
STUDY = textwrap.dedent("""
    import signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from markovmix.cli import main
    sys.exit(main(sys.argv[1:]))
""")

# enough members, one per chunk, that the pool is still busy when the signal comes (some
# seconds of work: the workers' busy time must come from the members, not from importing
# markovmix, which now costs a worker little)
LONG_STUDIES = {
    "sweep": ["sweep", "paper-experiment", "--vary", "dispersion=0.1:0.3:4000", "--chunk", "1"],
    "design": ["design", "paper-experiment", "--repeats", "1..300", "--chunk", "1"],
}


def _descendants(psutil, pid: int) -> list:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.parametrize(
    "command, sig",
    [("sweep", "SIGTERM"), ("sweep", "SIGHUP"), ("sweep", "SIGINT"), ("design", "SIGTERM")],
)
def test_a_signal_to_a_study_ends_its_workers(tmp_path, command, sig):
    psutil = pytest.importorskip("psutil")
    signum = getattr(signal, sig, None)
    if signum is None:
        pytest.skip(f"no {sig} here")
    argv = [*LONG_STUDIES[command], "--workers", "2", "-q", "--output", tmp_path / "out.json"]
    if command == "sweep":
        argv[-1] = tmp_path / "out.csv"
    proc = subprocess.Popen(
        [sys.executable, "-c", STUDY, *map(str, argv)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the cleanup below reaches all of it
    )
    children: list = []
    try:
        deadline = time.monotonic() + 60
        # the pool is up when both workers (and the resource tracker) are there and busy
        while True:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the pool never started"
            children = _descendants(psutil, proc.pid)
            busy = [c for c in children if _cpu_seconds(psutil, c) > 0.5]
            if len(children) >= 3 and len(busy) >= 2:
                break
            time.sleep(0.1)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
        # the workers end with the study: none is left, re-parented, to finish its chunks
        gone, alive = psutil.wait_procs(children, timeout=15)
        assert not alive, f"left running after {sig}: {alive}"
    finally:
        for c in children:
            with contextlib.suppress(psutil.NoSuchProcess, ProcessLookupError):
                c.kill()
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    if sig == "SIGINT":  # Ctrl-C: the command line's KeyboardInterrupt, exit 130
        assert proc.returncode == 130 and err == "markovmix: interrupted\n", err
    else:  # the signal keeps its usual effect: the study ends by it
        assert proc.returncode == -signum, err
    assert "leaked semaphore" not in err and "Traceback" not in err, err
    assert not list(tmp_path.iterdir()), "a stopped study writes nothing"


def _cpu_seconds(psutil, p) -> float:
    try:
        t = p.cpu_times()
    except psutil.NoSuchProcess:
        return 0.0
    return t.user + t.system


def test_a_pool_ends_its_workers_when_its_block_fails():
    # an error inside the block (not a signal) ends the workers too, without waiting for
    # the chunks they are running
    psutil = pytest.importorskip("psutil")
    with pytest.raises(RuntimeError, match="stop"):
        with executor_for(workers=2) as pool:
            pool.submit(time.sleep, 0.01).result(timeout=60)  # the workers are up
            procs = [psutil.Process(p.pid) for p in pool._processes.values()]
            pool.submit(time.sleep, 30)
            raise RuntimeError("stop")
    _, alive = psutil.wait_procs(procs, timeout=10)
    assert not alive
