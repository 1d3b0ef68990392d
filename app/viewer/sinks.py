"""Where Rerun data goes: a file, a native viewer, the web viewer, or a running viewer.

Both ``rr.spawn`` and ``rr.serve_grpc``/``rr.serve_web_viewer`` listen on every interface
(0.0.0.0) and take no host argument. The ``rerun`` binary takes ``--bind``, so for a
native viewer and for ``--serve`` we start the binary ourselves with ``--bind 127.0.0.1``
and connect the SDK to it over gRPC on loopback. Nothing here listens beyond this machine.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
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


@dataclass
class RerunProcess:
    """A ``rerun`` binary we started (viewer or server), bound to loopback."""

    proc: subprocess.Popen
    grpc_port: int
    web_port: int | None = None
    log: Path | None = None
    extra: dict = field(default_factory=dict)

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

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)

    def __enter__(self) -> RerunProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_rerun(args: list[str], grpc_port: int, web_port: int | None = None, env: dict | None = None,
                log: Path | None = None, wait: bool = True, detach: bool = False) -> RerunProcess:
    """Start the rerun binary with ``--bind 127.0.0.1`` and wait until its gRPC port listens.
    ``detach``: in its own session, so it outlives us and a Ctrl-C in our terminal."""
    cmd = [rerun_binary(), "--bind", LOOPBACK, "--port", str(grpc_port), *args]
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                            env={**os.environ, **(env or {})}, start_new_session=detach)
    rp = RerunProcess(proc, grpc_port, web_port, log)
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
