"""Who may talk to a server of ours: the checks every HTTP request and WebSocket handshake
of the studio (before Viser sees it) and of the IoT emulator passes.

A server bound to 127.0.0.1 is still reachable from every web page open in the user's
browser: a page can open ``ws://127.0.0.1:8080`` (WebSockets ignore the same-origin
policy) or rename its own host to 127.0.0.1 (DNS rebinding). So, like Jupyter
(``check_origin``, ``check_host``, its per-launch token) and the ``origins=`` check of
the ``websockets`` library:

- **Host** must name the address we serve (``127.0.0.1:PORT``, ``localhost:PORT``,
  ``[::1]:PORT``, or the host the user asked for). A rebinding page sends its own name.
- **Origin**, when a browser sends one, must be this server's own page. Every browser
  sends it on a WebSocket handshake; programs that are not web pages may leave it out.
- **Token**: a per-launch secret, required when the server listens beyond loopback
  (anyone on the network could otherwise drive it) or when asked for. It comes in the
  printed URL's ``?token=``; the page then gets it as a ``SameSite=Strict`` cookie, which
  a browser never attaches to a request that another site starts.

Every refusal is a 403 with one line saying why, and nothing else.
"""

from __future__ import annotations

import hmac
import http
import http.cookies
import ipaddress
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _host_port(value: str) -> tuple[str, int | None]:
    """``name:port`` / ``[v6]:port`` / ``name`` -> (lower-case name, port or None)."""
    value = value.strip().lower()
    if value.startswith("["):
        name, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port = value.rpartition(":") if value.count(":") == 1 else (value, "", "")
    return name, int(port) if port.isdigit() else None


def _all(headers, name: str) -> list[str]:
    """Every value of a header: ``websockets``' Headers, ``http.server``'s Message, or a dict."""
    if hasattr(headers, "get_all"):
        return list(headers.get_all(name) or [])
    value = headers.get(name)
    return [] if value is None else [value]


@dataclass
class Guard:
    """The access rules of one server. ``port`` is set once the server is bound."""

    bind_host: str = "127.0.0.1"
    port: int | None = None
    token: str | None = None
    extra_hosts: tuple[str, ...] = ()  # more names the server may be reached by (--host)
    refused: list[str] = field(default_factory=list)  # the last refusals, for the log and tests
    cookie_name: str = "antspin-token"

    @classmethod
    def for_bind(cls, host: str, token: bool | str | None = None) -> Guard:
        """Rules for a server bound to ``host``: a token is generated when it is not loopback
        (or when ``token`` is True); a string is used as the token itself."""
        if isinstance(token, str) and token:
            value = token
        elif token or not is_loopback(host):
            value = secrets.token_urlsafe(24)
        else:
            value = None
        extra = () if is_loopback(host) or host in ("0.0.0.0", "::") else (host,)
        return cls(bind_host=host, token=value, extra_hosts=extra)

    @property
    def names(self) -> set[str]:
        return {*LOOPBACK_NAMES, *(h.lower().strip("[]") for h in self.extra_hosts)}

    def url_query(self) -> str:
        return f"?token={self.token}" if self.token else ""

    # -------------------------------------------------------------- the checks

    def host_ok(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        name, port = _host_port(host_header)
        if port is not None and self.port is not None and port != self.port:
            return False
        if self.bind_host in ("0.0.0.0", "::") and self.token:
            # Reachable by any of the machine's names; the token is what keeps strangers out.
            return True
        return name.strip("[]") in self.names

    def origin_ok(self, origin: str | None, host_header: str) -> bool:
        if origin is None:
            return True  # not a web page (browsers always send Origin on a WebSocket)
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and parts.netloc.lower() == host_header.strip().lower()

    def token_ok(self, path: str, cookie_header: str | None, authorization: str | None) -> bool:
        if self.token is None:
            return True
        offered = parse_qs(urlsplit(path).query).get("token", [])
        if cookie_header:
            jar = http.cookies.SimpleCookie()
            try:
                jar.load(cookie_header)
            except http.cookies.CookieError:
                pass
            if self.cookie_name in jar:
                offered.append(jar[self.cookie_name].value)
        if authorization and authorization.lower().startswith("token "):
            offered.append(authorization[6:].strip())
        return any(hmac.compare_digest(o.encode(), self.token.encode()) for o in offered)

    def check(self, path: str, headers) -> str | None:
        """Why this request is refused (None: it may pass). ``headers`` is a mapping with
        ``get`` or ``get_all`` (``websockets``' Headers, ``http.server``'s message, a dict)."""
        hosts = _all(headers, "Host")
        if len(hosts) != 1:
            return "refused: a request must name exactly one Host"
        host = hosts[0]
        if not self.host_ok(host):
            return f"refused: Host {host!r} is not this server (open the address antspin printed)"
        origins = _all(headers, "Origin")
        if len(origins) > 1 or not self.origin_ok(origins[0] if origins else None, host):
            return f"refused: a page from {', '.join(map(str, origins))} may not use this server"
        if not self.token_ok(path, headers.get("Cookie"), headers.get("Authorization")):
            return "refused: missing or wrong token (open the address antspin printed, with its ?token=)"
        return None

    # -------------------------------------------------------------- websockets glue

    def process_request(self, inner: Callable | None = None) -> Callable:
        """A ``process_request`` for ``websockets`` servers: our checks, then ``inner``."""

        def process(connection, request):
            reason = self.check(request.path, request.headers)
            if reason is not None:
                self.refused.append(reason)
                del self.refused[:-20]
                return connection.respond(http.HTTPStatus.FORBIDDEN, reason + "\n")
            response = inner(connection, request) if inner is not None else None
            if response is not None and self.token and "token=" in request.path:
                # The page came with ?token=: hand it over as a cookie for its WebSocket.
                response.headers["Set-Cookie"] = (f"{self.cookie_name}={self.token}; Path=/; HttpOnly; "
                                                  "SameSite=Strict")
            return response

        return process
