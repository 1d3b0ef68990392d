"""A Viser page without a browser: a WebSocket client that speaks the page's protocol to a
running studio, so tests drive its GUI and scene the way a browser does (the server's
own message handling runs, then the callbacks) and reach into no Viser internals.

It learns the GUI as the page does, from the server's messages (each control's label and
uuid), and sends what the page sends: ``GuiUpdateMessage`` for a typed value, a choice, a
ticked box or a pressed button; ``SceneNodeClickMessage`` for a click on a scene node.
"""

from __future__ import annotations

import threading
import time

import msgspec
import viser
import websockets.sync.client as ws_client
import zstandard
from viser import _messages
from websockets.exceptions import ConnectionClosed


class Page:
    def __init__(self, port: int, timeout_s: float = 30.0):
        self.ws = ws_client.connect(f"ws://127.0.0.1:{port}/", origin=f"http://127.0.0.1:{port}",
                                    subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                                    open_timeout=timeout_s)
        self.controls: dict[str, str] = {}  # label -> uuid (the latest with that label)
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True, name="viser-page")
        self._reader.start()
        self.wait_for("Open path", timeout_s)
        # Viser counts a page as connected (and runs its callbacks) once it reports its camera.
        self._send(_messages.ViewerCameraMessage((1.0, 0.0, 0.0, 0.0), (3.0, -3.0, 2.0), 1.0, 0.01, 100.0,
                                                 900, 1600, (0.0, 0.0, 0.5), (0.0, 0.0, 1.0)))

    def _read(self) -> None:
        """Decode the server's windows (zstd msgpack; the binary buffers after it are skipped)."""
        unzip = zstandard.ZstdDecompressor()
        while True:
            try:
                raw = self.ws.recv()
            except (ConnectionClosed, OSError):
                return
            size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            window = msgspec.msgpack.decode(unzip.decompress(raw[16:16 + packed], max_output_size=size))
            with self._lock:
                for m in window["messages"]:
                    label = (m.get("props") or {}).get("label") if isinstance(m.get("props"), dict) else None
                    if label and m["type"].startswith("Gui"):
                        self.controls[label] = m["uuid"]

    def wait_for(self, label: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if label in self.controls:
                    return self.controls[label]
            time.sleep(0.02)
        raise AssertionError(f"the page never showed a control labelled {label!r}")

    def _send(self, message) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def set(self, label: str, value) -> None:
        """Type, choose or tick, as the page reports it."""
        self._send(_messages.GuiUpdateMessage(self.wait_for(label), {"value": value}))

    def press(self, label: str) -> None:
        self._send(_messages.GuiUpdateMessage(self.wait_for(label), {"value": True}))

    def click(self, node: str, instance: int | None = None) -> None:
        """A click on a scene node (``instance``: which of a batched node's instances)."""
        self._send(_messages.SceneNodeClickMessage(node, instance, (0.0, 0.0, 3.0), (0.0, 0.0, -1.0),
                                                   (0.5, 0.5), None))

    def drag(self, gizmo: str, position, wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        """A gizmo (transform controls) dragged to ``position``."""
        self._send(_messages.TransformControlsUpdateMessage(gizmo, tuple(map(float, wxyz)),
                                                            tuple(map(float, position))))

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> Page:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def until(predicate, what: str, timeout_s: float = 30.0) -> None:
    """Wait for the server to have run the callback (they run in Viser's thread pool)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")
