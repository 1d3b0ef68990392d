"""Where Rerun data goes: a file, a native viewer, the web viewer, or a running viewer.

Both ``rr.spawn`` and ``rr.serve_grpc``/``rr.serve_web_viewer`` listen on every interface
(0.0.0.0) and take no host argument. The ``rerun`` binary takes ``--bind``, so for a
native viewer and for ``--serve`` we start the binary ourselves with ``--bind 127.0.0.1``
and connect the SDK to it over gRPC on loopback. Nothing here listens beyond this machine.

A server we start dies with us, however we end (POSIX): it runs in a process group of its
own, so a Ctrl-C in the terminal reaches only us and we stop it in order (the recording
flushed and disconnected first, so Rerun has nothing to complain about: `close`); and a
watchdog in that group, holding a pipe from us, stops the group when the pipe closes,
i.e. when we die, even by SIGKILL. `interrupt_on_signals` makes SIGTERM and SIGHUP raise
`KeyboardInterrupt` like Ctrl-C, so the ``finally`` blocks that stop servers run.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

LOOPBACK = "127.0.0.1"


def rerun_binary() -> str:
    """The real ``rerun`` executable of the installed rerun-sdk (not the Python wrapper that
    forwards to it, so the process we start is the one we stop)."""
    if "RERUN_CLI_PATH" in os.environ:
        return os.environ["RERUN_CLI_PATH"]
    import rerun_cli

    here = Path(rerun_cli.__file__).parent
    bundled = here / "Rerun.app" / "Contents" / "MacOS" / "Rerun"
    exe = bundled if sys.platform == "darwin" and bundled.exists() else here / "rerun"
    if sys.platform.startswith("win"):
        exe = exe.with_suffix(".exe")
    if not exe.exists():
        raise FileNotFoundError(f"rerun binary not found at {exe} (pip install rerun-sdk)")
    return str(exe)


def free_port(preferred: int = 0) -> int:
    """``preferred`` when it is free on loopback (a stable address to bookmark), else any."""
    for port in ([preferred] if preferred else []) + [0]:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a TIME_WAIT port is free
            try:
                s.bind((LOOPBACK, port))
            except OSError:
                continue
            return int(s.getsockname()[1])
    raise OSError("no free port on loopback")


def wait_for_port(port: int, timeout_s: float = 20.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"rerun exited with status {proc.returncode} before listening on {port}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((LOOPBACK, port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {LOOPBACK}:{port} after {timeout_s:.0f} s")


def has_display() -> bool:
    """Can a native window open here?"""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def grpc_url(port: int, host: str = LOOPBACK) -> str:
    return f"rerun+http://{host}:{port}/proxy"


# The watchdog: blocks on a pipe from the process that started the server; when the pipe
# closes (that process stopped the server, ended, or was killed), it stops its own process
# group: SIGTERM, then SIGKILL, which ends the watchdog too. It ignores the signals the
# group gets from `RerunProcess.stop` and from a terminal; ``-I -S``: no site, nothing else.
_WATCHDOG = """
import os, signal, sys, time
for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    signal.signal(s, signal.SIG_IGN)
try:
    while os.read(0, 65536):
        pass
except OSError:
    pass
os.killpg(0, signal.SIGTERM)
time.sleep(float(sys.argv[1]))
os.killpg(0, signal.SIGKILL)
"""


def _start_watchdog(grace_s: float) -> subprocess.Popen | None:
    """A watchdog leading a new process group (in our session, so others can join it)."""
    if os.name != "posix" or not sys.executable:
        return None
    return subprocess.Popen([sys.executable, "-I", "-S", "-c", _WATCHDOG, str(grace_s)],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            process_group=0)


@dataclass
class RerunProcess:
    """A ``rerun`` binary we started (viewer or server), bound to loopback."""

    proc: subprocess.Popen
    grpc_port: int
    web_port: int | None = None
    log: Path | None = None
    extra: dict = field(default_factory=dict)
    pgid: int | None = None  # its process group (POSIX): stopped as a whole
    watchdog: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return grpc_url(self.grpc_port)

    @property
    def web_url(self) -> str | None:
        if self.web_port is None:
            return None
        from urllib.parse import quote

        return f"http://{LOOPBACK}:{self.web_port}/?url={quote(self.url, safe='')}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _signal(self, sig: int) -> None:
        """``sig`` to its process group while that group is surely still ours (its watchdog, or
        rerun leading it, not yet reaped: a group id is not reused while a member lives)."""
        try:
            if self.watchdog is not None and self.watchdog.poll() is None:
                os.killpg(self.pgid, sig)
            elif self.proc.poll() is None:
                if self.pgid is not None:
                    os.killpg(self.pgid, sig)
                else:
                    self.proc.send_signal(sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout_s: float = 5.0) -> None:
        """Terminate it (its whole process group), kill it after ``timeout_s``, and reap it."""
        try:
            if self.proc.poll() is None:
                self._signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    self._signal(signal.SIGKILL)
                    self.proc.wait(timeout_s)
        finally:
            if self.watchdog is not None:
                # Whatever is left of the group (the watchdog, anything rerun started) goes too.
                self._signal(signal.SIGKILL)
                with contextlib.suppress(OSError):
                    self.watchdog.stdin.close()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.watchdog.wait(timeout_s)

    def __enter__(self) -> RerunProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_rerun(args: list[str], grpc_port: int, web_port: int | None = None, env: dict | None = None,
                log: Path | None = None, wait: bool = True, detach: bool = False,
                grace_s: float = 3.0) -> RerunProcess:
    """Start the rerun binary with ``--bind 127.0.0.1`` and wait until its gRPC port listens.

    ``detach``: in its own session, so it outlives us and a Ctrl-C in our terminal (a native
    viewer's window stays open). Otherwise it is ours: in a process group of its own with a
    watchdog that stops the group (SIGTERM, SIGKILL after ``grace_s``) once we are gone."""
    cmd = [rerun_binary(), "--bind", LOOPBACK, "--port", str(grpc_port), *args]
    watchdog = None if detach else _start_watchdog(grace_s)
    group = {} if os.name != "posix" else (
        {"start_new_session": True} if watchdog is None else {"process_group": watchdog.pid})
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, **(env or {})}, **group)
    except BaseException:
        if watchdog is not None:
            watchdog.kill()
            watchdog.wait()
        raise
    finally:
        if log is not None:
            out.close()  # the child has its own copy
    pgid = None if os.name != "posix" else (proc.pid if watchdog is None else watchdog.pid)
    rp = RerunProcess(proc, grpc_port, web_port, log, pgid=pgid, watchdog=watchdog)
    if wait:
        try:
            wait_for_port(grpc_port, proc=proc)
            if web_port is not None:
                wait_for_port(web_port, proc=proc)
        except BaseException:
            rp.stop()
            raise
    return rp


def spawn_native(memory_limit: str = "75%") -> RerunProcess:
    """A native viewer window, listening for the SDK on loopback only; it stays open after we exit."""
    port = free_port()
    return start_rerun(["--expect-data-soon", "--memory-limit", memory_limit], port, detach=True)


def serve_web(grpc_port: int | None = None, web_port: int | None = None) -> RerunProcess:
    """The web viewer over HTTP plus its gRPC proxy, both on loopback only; Rerun's own
    default ports (9090 web, 9876 gRPC) when they are free."""
    g = grpc_port or free_port(9876)
    w = web_port or free_port(9090)
    return start_rerun(["--serve-web", "--web-viewer-port", str(w)], g, w)


def headless_viewer(width: int = 1600, height: int = 900, log: Path | None = None) -> RerunProcess:
    """An offscreen native viewer (needs Vulkan, e.g. mesa-vulkan-drivers) for screenshots."""
    port = free_port()
    env = {"WGPU_BACKEND": os.environ.get("WGPU_BACKEND", "vulkan")}
    return start_rerun(["--headless", "--hide-welcome-screen", "--window-size", f"{width}x{height}"],
                       port, env=env, log=log)


def connect(rec, url: str, blueprint=None) -> None:
    rec.connect_grpc(url, default_blueprint=blueprint)


def close(rec, server: RerunProcess | None = None, timeout_s: float = 30.0) -> None:
    """Flush ``rec`` and disconnect it from its sink, then stop ``server``. In that order:
    a recording flushed (also by Rerun's own exit hook) to a server already gone prints
    "Failed to flush sink ... gRPC connection severed"."""
    try:
        rec.flush(timeout_sec=timeout_s)
        rec.disconnect()
    finally:
        if server is not None:
            server.stop()


_GRACEFUL = (signal.SIGTERM, signal.SIGHUP) if hasattr(signal, "SIGHUP") else (signal.SIGTERM,)


def interrupt_on_sigterm(signalled: threading.Event | None = None) -> Callable[[], None]:
    """From now on SIGTERM and SIGHUP raise `KeyboardInterrupt` in the main thread, as Ctrl-C
    does, so ``finally`` blocks run and the servers we started are stopped (by default
    Python dies of them at once). Only the first raises; later ones are ignored while we
    shut down. ``signalled`` is set first: code that catches BaseException (``import
    trimesh`` does) can swallow the interrupt, and the caller can still see it came. Signals
    someone set to be ignored (``nohup``) stay ignored. Returns a function that restores the
    previous handlers. Does nothing outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous: dict[int, object] = {}
    fired = False

    def handler(signum, _frame):
        nonlocal fired
        if fired:
            return
        fired = True
        if signalled is not None:
            signalled.set()
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    for sig in _GRACEFUL:
        if signal.getsignal(sig) is signal.SIG_DFL:
            previous[sig] = signal.signal(sig, handler)

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """For the ``with`` block, Ctrl-C, SIGTERM and SIGHUP set the event it yields instead of
    raising: a server waiting for one of them, and the cleanup after it, are not cut short
    by a second signal, or by the group's Ctrl-C arriving after the child it also stopped
    (`KeyboardInterrupt` mid-cleanup ended the process with status 130). Signals someone
    set to be ignored stay ignored. Outside the main thread, an event nothing sets."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {}
    for sig in (signal.SIGINT, *_GRACEFUL):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def interrupt_on_signals() -> Iterator[threading.Event]:
    """`interrupt_on_sigterm` for the duration of a ``with`` block; yields the event a signal
    sets, so a wait after it ends even if the interrupt itself was swallowed."""
    signalled = threading.Event()
    restore = interrupt_on_sigterm(signalled)
    try:
        yield signalled
    finally:
        restore()


def listening(port: int) -> list[str]:
    """Addresses listening on TCP ``port`` on this machine (Linux: /proc/net/tcp, tcp6), so
    tests can check what is actually reachable. Empty elsewhere or when nothing listens."""
    import ipaddress

    out = []
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) < 4 or fields[3] != "0A":  # 0A: LISTEN
                continue
            addr_hex, port_hex = fields[1].split(":")
            if int(port_hex, 16) != port:
                continue
            raw = bytes.fromhex(addr_hex)
            if width == 8:
                addr = str(ipaddress.IPv4Address(raw[::-1]))
            else:  # four little-endian 32-bit words
                addr = str(ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))))
            out.append(addr)
    return out
