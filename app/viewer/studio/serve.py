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
    """Run the studio until Ctrl-C (or SIGTERM, handled alike). A capture or scene named on the
    command line adds its folder to the data folders (the user chose it)."""
    import time

    from ..sinks import interrupt_on_sigterm

    restore_signals = interrupt_on_sigterm()  # SIGTERM: KeyboardInterrupt, so studio.stop() runs

    data = list(data or default_data())
    data += [Path(given).resolve().parent for given in (capture, scene) if given]
    studio = None
    try:
        studio = Studio(host, port, method=method, data=data, work=work, token=token)
        print(f"ANTspin studio: {studio.url()}  (Ctrl-C to stop)", flush=True)
        print(f"  opens and saves only in: {studio.folders.describe()}", flush=True)
        if not is_loopback(host):
            print(f"  listening on {host}: reachable from other machines; requests need the token above",
                  flush=True)
        if capture:
            studio.load_capture(capture)
        else:
            default = Path(scene) if scene else next(
                (p for p in studio.folders.scenes() if p.stem == "paper-2d"), None)
            if default:
                studio.load_scene(default)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        if studio is not None:
            studio.stop()
        restore_signals()
    return 0
