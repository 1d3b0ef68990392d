"""Nobody but the studio's own page can drive it, and it opens and saves only in its data
folders: real HTTP requests and WebSocket handshakes against a running studio, with a
foreign Origin, a rebinding Host, no token or a wrong one; paths outside the folders,
through ``..`` and through a symlink; an existing file that is not overwritten unasked."""

from __future__ import annotations

import http.client
import os

import pytest

pytest.importorskip("viser")

import viser  # noqa: E402
import websockets.sync.client as ws_client  # noqa: E402
from websockets.exceptions import InvalidStatus  # noqa: E402

from app.viewer import sinks  # noqa: E402
from app.viewer.folders import AccessError, DataFolders  # noqa: E402
from app.viewer.guard import Guard  # noqa: E402
from app.viewer.studio import Studio  # noqa: E402

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    root = tmp_path_factory.mktemp("studio")
    st = Studio(port=sinks.free_port(), data=[root / "data"], work=root / "work")
    yield st
    st.stop()


@pytest.fixture(scope="module")
def locked(tmp_path_factory):
    root = tmp_path_factory.mktemp("locked")
    st = Studio(port=sinks.free_port(), data=[root / "data"], work=root / "work", token=True)
    yield st
    st.stop()


def _get(port: int, host: str, path: str = "/", **headers) -> tuple[int, str, http.client.HTTPResponse]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path, headers={"Host": host, **headers})
    r = conn.getresponse()
    return r.status, r.read().decode(errors="replace"), r


def _ws(port: int, path: str = "/", **kw):
    """A WebSocket handshake as Viser's page makes it; returns True when accepted."""
    try:
        ws = ws_client.connect(f"ws://127.0.0.1:{port}{path}", subprotocols=[SUBPROTOCOL], open_timeout=10,
                               **kw)
    except InvalidStatus as e:
        assert e.response.status_code == 403
        return False
    ws.close()
    return True


def _handshake(port: int, host: str, origin: str | None, path: str = "/") -> int:
    """A WebSocket opening handshake written by hand, with any Host: the status code."""
    import base64
    import socket

    key = base64.b64encode(os.urandom(16)).decode()
    lines = [f"GET {path} HTTP/1.1", f"Host: {host}", "Upgrade: websocket", "Connection: Upgrade",
             f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13",
             f"Sec-WebSocket-Protocol: {SUBPROTOCOL}"]
    if origin:
        lines.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        return int(s.recv(4096).split(b" ", 2)[1])


def test_its_own_page_is_served_and_connects(studio):
    status, body, _ = _get(studio.port, f"127.0.0.1:{studio.port}")
    assert status == 200 and "<html" in body
    assert _ws(studio.port, origin=f"http://127.0.0.1:{studio.port}")
    assert _handshake(studio.port, f"localhost:{studio.port}", f"http://localhost:{studio.port}") == 101


def test_a_foreign_page_cannot_open_the_websocket(studio):
    assert not _ws(studio.port, origin="http://evil.example")
    assert not _ws(studio.port, origin="null")  # a sandboxed frame or a file:// page
    assert not _ws(studio.port, origin=f"http://127.0.0.1:{studio.port + 1}")  # another local server's page
    assert any("evil.example" in r for r in studio.guard.refused)


def test_a_rebinding_host_is_refused(studio):
    # DNS rebinding: the page's own name now resolves to 127.0.0.1, so Origin and Host agree
    evil = f"evil.example:{studio.port}"
    status, body, _ = _get(studio.port, evil)
    assert status == 403 and "not this server" in body and "<html" not in body
    assert _handshake(studio.port, evil, f"http://{evil}") == 403
    status, _, _ = _get(studio.port, f"127.0.0.1:{studio.port + 1}")
    assert status == 403
    assert _handshake(studio.port, f"127.0.0.1:{studio.port}", None) == 101  # a program, not a page


def test_a_token_is_needed_when_asked_for(locked):
    host = f"127.0.0.1:{locked.port}"
    token = locked.guard.token
    assert token and len(token) >= 24 and locked.url().endswith(f"/?token={token}")
    assert _get(locked.port, host)[0] == 403
    assert _get(locked.port, host, "/?token=wrong" + token[5:])[0] == 403
    status, _, resp = _get(locked.port, host, f"/?token={token}")
    assert status == 200
    cookie = resp.getheader("Set-Cookie")
    assert cookie.startswith(f"antspin-token={token};")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    origin = f"http://{host}"
    assert not _ws(locked.port, origin=origin)
    assert _ws(locked.port, origin=origin, additional_headers={"Cookie": f"antspin-token={token}"})
    assert _ws(locked.port, f"/?token={token}", origin=origin)
    # the token does not make a foreign page welcome
    assert not _ws(locked.port, origin="http://evil.example",
                   additional_headers={"Cookie": f"antspin-token={token}"})


def test_beyond_loopback_a_token_is_always_made():
    assert Guard.for_bind("127.0.0.1").token is None
    assert Guard.for_bind("::1").token is None
    for host in ("0.0.0.0", "192.168.1.20", "lab-pc.local"):
        g = Guard.for_bind(host)
        assert g.token, host
    g = Guard.for_bind("192.168.1.20")
    g.port = 8080
    assert g.host_ok("192.168.1.20:8080") and not g.host_ok("evil.example:8080")
    assert g.check("/", {"Host": "192.168.1.20:8080"}) is not None  # no token
    assert g.check(f"/?token={g.token}", {"Host": "192.168.1.20:8080"}) is None


# ---------------------------------------------------------------------- files


@pytest.fixture()
def folders(tmp_path):
    data = tmp_path / "data"
    (data / "cap").mkdir(parents=True)
    (data / "cap" / "capture.json").write_text("{}")
    (data / "scene.json").write_text('{"antennas": []}')
    (tmp_path / "secret").mkdir()
    (tmp_path / "secret" / "key.json").write_text('{"antennas": []}')
    os.symlink(tmp_path / "secret", data / "link")
    return DataFolders([data], tmp_path / "work")


def test_paths_resolve_inside_the_data_folders_only(folders, tmp_path):
    assert folders.find("data/cap") == (tmp_path / "data" / "cap").resolve()
    assert folders.find("scene.json").name == "scene.json"
    assert folders.find(str(tmp_path / "data" / "cap" / "capture.json")).name == "capture.json"
    messages = set()
    for text in ("/etc", "/etc/passwd", "/nonexistent/x", "data/../secret/key.json", "data/link/key.json",
                 "link/key.json", str(tmp_path / "secret" / "key.json"), "../secret"):
        with pytest.raises(AccessError) as e:
            folders.find(text)
        messages.add(str(e.value).replace(repr(text), "PATH"))
    # the same answer for what exists outside and for what does not exist at all
    assert len(messages) == 1, messages
    assert [p.name for p in folders.scenes()] == ["scene.json"]
    assert [p.name for p in folders.captures()] == ["cap"]


def test_saves_go_to_the_folders_only(folders, tmp_path):
    assert folders.target("est.json") == (tmp_path / "work" / "est.json").resolve()
    assert folders.target("data/out/est.csv") == (tmp_path / "data" / "out" / "est.csv").resolve()
    for text in ("/tmp/evil/est.json", "../est.json", "data/link/est.json", "data/../../est.json"):
        with pytest.raises(AccessError):
            folders.target(text)
    assert not (tmp_path / "secret" / "est.json").exists()
    with pytest.raises(AccessError, match="type a file name"):
        folders.target("  ")


def test_the_studio_refuses_what_is_outside_and_does_not_overwrite(tmp_path):
    import synthetic

    from antspin.capture import write_capture

    data = tmp_path / "data"
    write_capture(data / "synthetic", synthetic.capture(synthetic.scene_2d()))
    with Studio(port=sinks.free_port(), data=[data], work=tmp_path / "work") as st:
        with pytest.raises(AccessError):
            st.open("/etc/passwd")
        with pytest.raises(AccessError):
            st.open(str(tmp_path))
        st.open("data/synthetic/capture.json")  # its capture.json opens the recording, not a scene
        assert st.source == "capture" and st.recorded is not None
        assert st.g_open_list.value == "data/synthetic"
        first = st.export("est.json")
        before = first.read_bytes()
        st.method = "wang"
        st.relocate()
        with pytest.raises(FileExistsError):
            st.export("est.json")
        st.g_export_path.value = "est.json"
        with pytest.raises(FileExistsError):  # the GUI path without a browser to ask
            st._save_from_gui(None, "json")
        assert first.read_bytes() == before
        st.export("est.json", overwrite=True)
        assert b'"wang"' in first.read_bytes()
        with pytest.raises(AccessError, match="type a file name"):
            st.export(" ")
        with pytest.raises(AccessError):
            st.export(str(tmp_path / "elsewhere.json"))
        assert not (tmp_path / "elsewhere.json").exists()


def test_the_rerun_server_shares_its_recording_with_loopback_pages_only():
    # `antspin view --serve` runs Rerun's own server (bound to 127.0.0.1). Its gRPC-web
    # proxy answers a CORS preflight for the viewer's page and not for a foreign page, so
    # a page elsewhere cannot read the recording. (A DNS-rebinding page is not stopped by
    # Rerun: see the README's "What is protected".)
    with sinks.serve_web(sinks.free_port(), sinks.free_port()) as srv:
        port = int(srv.url.rsplit(":", 1)[1].split("/")[0])
        assert sinks.listening(port) == ["127.0.0.1"]

        def allowed(origin: str) -> str | None:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
            conn.request("OPTIONS", "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages",
                         headers={"Origin": origin, "Access-Control-Request-Method": "POST",
                                  "Access-Control-Request-Headers": "content-type,x-grpc-web"})
            r = conn.getresponse()
            r.read()
            return r.getheader("access-control-allow-origin")

        assert allowed("http://127.0.0.1:9090") == "http://127.0.0.1:9090"
        assert allowed("http://evil.example") is None
        assert allowed("http://evil.example:9090") is None
