"""`antspin studio`: run the studio until Ctrl-C or SIGTERM."""

from __future__ import annotations

from pathlib import Path

from antspin.methods import DEFAULT_METHOD

from ..folders import default_data
from ..guard import is_loopback
from .core import Studio


def serve(host: str = "127.0.0.1", port: int = 8080, capture: str | None = None, scene: str | None = None,
          method: str = DEFAULT_METHOD, data: list[Path] | None = None, work: Path | None = None,
          token: bool | str | None = None) -> int:
    """Run the studio until Ctrl-C (or SIGTERM or SIGHUP, handled alike). A capture or scene
    named on the command line adds its folder to the data folders (the user chose it).

    A signal only sets an event the main loop waits on. Raised as `KeyboardInterrupt`, it
    could land anywhere while the first scene opens, e.g. in ``import trimesh``, which
    catches BaseException around its optional parts: swallowed, and the studio ran on."""
    from ..sinks import stop_on_signals

    data = list(data or default_data())
    data += [Path(given).resolve().parent for given in (capture, scene) if given]
    studio = None
    with stop_on_signals() as stop:
        try:
            studio = Studio(host, port, method=method, data=data, work=work, token=token)
            print(f"ANTspin studio: {studio.url()}  (Ctrl-C to stop)", flush=True)
            print(f"  opens and saves only in: {studio.folders.describe()}", flush=True)
            if not is_loopback(host):
                print(f"  listening on {host}: reachable from other machines; requests need the token above",
                      flush=True)
            if stop.is_set():
                pass  # stopped while starting: open nothing
            elif capture:
                studio.load_capture(capture)
            else:
                default = Path(scene) if scene else next(
                    (p for p in studio.folders.scenes() if p.stem == "paper-2d"), None)
                if default:
                    studio.load_scene(default)
            while not stop.wait(1.0):
                pass
        finally:
            if studio is not None:
                studio.stop()
    return 0
