"""Stopping `antspin view --serve` and `antspin studio` the ways a user or a service manager
does (SIGTERM, Ctrl-C, SIGKILL): every child process ends, every port is free, and nothing
alarming is printed. What listens is read from the OS socket table (/proc/net/tcp, tcp6).

Timeouts are generous (a slow 2-core machine running 4 workers); nothing is timed."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rerun")
if not sys.platform.startswith("linux"):
    pytest.skip("reads /proc for the socket table and the process tree", allow_module_level=True)

from app.viewer import sinks  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CAPTURE = ROOT / "captures" / "paper-2d-world-sample"  # the smallest sample capture
# As a terminal starts it: SIGINT raises KeyboardInterrupt and SIGTERM kills, whatever this
# test's own process (an xdist worker) inherited.
ENTRY = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "signal.signal(signal.SIGTERM, signal.SIG_DFL); "
         "from app.cli import main; sys.exit(main(sys.argv[1:]))")
ALARMING = ("Failed to flush", "bug", "Traceback", "ERROR", "severed")


def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of a process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), fields[0], int(fields[19])


def _descendants(pid: int) -> dict[int, int]:
    """Every process below ``pid``: pid -> start time (so a reused pid is not mistaken for it)."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (st := _stat(int(entry.name))) is not None:
            parents.setdefault(st[0], []).append(int(entry.name))
    out, todo = {}, [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            if (st := _stat(child)) is not None:
                out[child] = st[2]
                todo.append(child)
    return out


def _alive(procs: dict[int, int]) -> list[str]:
    """Those of ``procs`` still running (a zombie is dead; a reused pid is someone else)."""
    left = []
    for pid, started in procs.items():
        st = _stat(pid)
        if st is not None and st[2] == started and st[1] != "Z":
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            left.append(f"{pid}: {cmd}")
    return left


def _start(args: list[str], until: str, new_session: bool = False):
    """Start ``antspin ARGS``; wait for a line of stdout containing ``until``."""
    proc = subprocess.Popen([sys.executable, "-c", ENTRY, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=new_session)
    lines: queue.Queue = queue.Queue()
    seen: list[str] = []

    def pump():
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        if until in line:
            return proc, seen
    proc.kill()
    out, err = proc.communicate(timeout=60)
    pytest.fail(f"no {until!r} from antspin {' '.join(args)}:\n{''.join(seen)}{err}")


def _reap(proc) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(30)


def _signal_and_wait(proc, send) -> str:
    """Send the signal, wait for the process to end by itself; its stderr."""
    try:
        send()
        return proc.communicate(timeout=120)[1]
    finally:
        _reap(proc)


def _wait_listening(port: int) -> None:
    deadline = time.monotonic() + 60
    while not sinks.listening(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert sinks.listening(port) == ["127.0.0.1"]


@pytest.mark.parametrize("sig, to_group", [(signal.SIGTERM, False), (signal.SIGINT, True)],
                         ids=["SIGTERM", "Ctrl-C to the process group"])
def test_view_serve_stops_its_server_on_a_signal(sig, to_group):
    """SIGTERM (``kill``, a service manager) and Ctrl-C (SIGINT to the terminal's whole
    process group) stop `view --serve` cleanly: the rerun server is stopped and reaped, its
    ports are free, and Rerun prints no "Failed to flush sink"."""
    web, grpc = sinks.free_port(), sinks.free_port()
    proc, out = _start(["view", str(CAPTURE), "--serve", "--web-port", str(web), "--grpc-port", str(grpc)],
                       "serving at", new_session=to_group)
    try:
        assert f"http://127.0.0.1:{web}/" in "".join(out)
        _wait_listening(web)
        _wait_listening(grpc)
        children = _descendants(proc.pid)
        assert any("rerun" in c for c in _alive(children)), children  # the server is ours
    except BaseException:
        _reap(proc)
        raise
    err = _signal_and_wait(proc, lambda: os.killpg(proc.pid, sig) if to_group else proc.send_signal(sig))
    assert proc.returncode == 0, err
    assert not sinks.listening(web) and not sinks.listening(grpc)
    assert _alive(children) == []
    assert not any(word in err for word in ALARMING), err


def test_a_killed_view_leaves_no_server_behind():
    """SIGKILL runs no handler at all: the watchdog in the server's process group sees our
    end of its pipe close and stops the group."""
    web, grpc = sinks.free_port(), sinks.free_port()
    proc, _ = _start(["view", str(CAPTURE), "--serve", "--web-port", str(web), "--grpc-port", str(grpc)],
                     "serving at")
    try:
        _wait_listening(grpc)
        children = _descendants(proc.pid)
        assert any("rerun" in c for c in _alive(children)), children
    finally:
        proc.kill()
        proc.communicate(timeout=60)
    deadline = time.monotonic() + 60  # the server's SIGTERM grace is 3 s
    while (_alive(children) or sinks.listening(web) or sinks.listening(grpc)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _alive(children) == []
    assert not sinks.listening(web) and not sinks.listening(grpc)


def test_a_server_started_in_a_thread_outlives_the_thread():
    """The safety net is tied to the process, not to the thread that started the server
    (prctl's PDEATHSIG would fire when that thread ends)."""
    started: list = []
    t = threading.Thread(target=lambda: started.append(sinks.serve_web(sinks.free_port(), sinks.free_port())))
    t.start()
    t.join(120)
    assert started
    with started[0] as srv:
        time.sleep(0.5)
        assert srv.alive() and sinks.listening(srv.grpc_port) == ["127.0.0.1"]
    assert not srv.alive() and not sinks.listening(srv.grpc_port) and not sinks.listening(srv.web_port)
    assert srv.watchdog is not None and srv.watchdog.poll() is not None  # reaped too


@pytest.mark.parametrize("settle", [True, False], ids=["idle", "while it opens its first scene"])
def test_studio_stops_on_sigterm(tmp_path, settle):
    """Idle, or at once after it prints its address, while it still opens its first scene: a
    signal raised as KeyboardInterrupt there was swallowed by ``import trimesh`` (it catches
    BaseException) when it landed in it, and the studio ran on (CI hung on it)."""
    pytest.importorskip("viser")
    port = sinks.free_port()
    proc, _ = _start(["studio", "--port", str(port), "--work", str(tmp_path / "work")], "ANTspin studio:")
    try:
        if settle:
            _wait_listening(port)
    except BaseException:
        _reap(proc)
        raise
    err = _signal_and_wait(proc, lambda: proc.send_signal(signal.SIGTERM))
    assert proc.returncode == 0, err
    assert not sinks.listening(port)
    assert "Traceback" not in err, err
