"""The studio's guard on Viser's server: `antspin.guard.Guard`'s checks run before Viser
sees a request (Viser 1.1 has no hook of its own for that)."""

from __future__ import annotations

import threading
from contextlib import contextmanager

from antspin.guard import Guard, is_loopback

__all__ = ["Guard", "guarding_viser", "is_loopback"]

_PATCH_LOCK = threading.Lock()


@contextmanager
def guarding_viser(guard: Guard):
    """While the block constructs a ``viser.ViserServer``, its WebSocket server gets ``guard``
    in front of Viser's own request handler.

    Viser 1.1 has no hook for checking a request before its handshake: its server thread
    calls ``websockets.asyncio.server.serve(..., process_request=viser_http_server)``, and
    ``ViserServer()`` returns only once that server is bound. So for exactly that time
    ``serve`` is wrapped, under a lock; every request ever served passes the guard, from the
    first. tests/test_studio_guard.py fails if a Viser upgrade moves the call.
    """
    import websockets.asyncio.server as ws_server

    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(handler, host=None, port=None, *, process_request=None, **kw):
            guard.port = port
            return original(handler, host, port, process_request=guard.process_request(process_request), **kw)

        ws_server.serve = serve
        try:
            yield guard
        finally:
            ws_server.serve = original
