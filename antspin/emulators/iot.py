"""An Impinj R700 speaking its IoT device interface, on 127.0.0.1: the REST API and the
HTTP stream of newline-delimited JSON events, with the tag reads of an `EmulatedWorld`.

Endpoints (under ``/api/v1``, HTTP basic auth, 401 otherwise), with the JSON shapes of the
Impinj Reader Configuration REST API (the sources are listed in `antspin.devices.iot`):

    GET  /status                          ReaderStatus: status idle|running, time, serialNumber,
                                          activePreset
    GET  /system, /system/image           SystemInfo (productModel ...), SystemImage (primaryFirmware)
    GET  /system/rfid/interface  (PUT)    {"rfidInterface": "rest"|"llrp"}
    GET  /http-stream            (PUT)    StreamConfiguration (keepAliveIntervalSeconds ...)
    GET  /profiles                        ["inventory"]
    GET  /profiles/inventory/presets      the preset ids ("default" is there from the start)
    GET|PUT|DELETE /profiles/inventory/presets/{presetId}
    POST /profiles/inventory/presets/{presetId}/start
    POST /profiles/stop
    GET  /data/stream                     chunked; one ReaderEvent JSON object per line, flushed
                                          every ``report_every_s``; a bare CR-LF as keep-alive

Presets are validated (400 with an ErrorResponse: message, invalidPropertyId, detail).
While a preset runs, each ``report_every_s`` the world's reads of the interval on the
preset's antenna ports become ``tagInventoryEvent`` objects in the real units: peakRssiCdbm
(cdBm, integer), phaseAngle (degrees, two decimals), frequency (kHz, integer),
transmitPowerCdbm, lastSeenTime and the event's timestamp (ISO 8601 in the reader's clock),
each only if the preset's ``eventConfig.tagInventory`` enables it (the defaults of the 1.7
spec: epcHex, lastSeenTime and phaseAngle off). Events produced while no client holds the
stream are kept (``eventBufferSize``) and replayed to the next one, as the reader does.

The reader's clock: UTC shifted by ``clock_offset_s``, or with ``clock_unset`` a clock that
started at 1970-01-01 when the reader booted; ``zone_h`` writes the times with that UTC
offset (``+02:00``) instead of ``Z``. ``turn_on_start``: starting a preset also starts the
scene's first spin of each antenna of the preset, as a table switched on with the reader.

Faults: `unplug` drops every connection mid-stream (no terminating chunk) and stops
listening; `freeze` stops writing to the stream (not even keep-alives) while keeping it open.

This emulator's own choices, not known from Impinj's documents: the status codes other than
401/400/404 (403 for starting while running or for RFID calls while set to LLRP), the error
texts, the 401 body, the range of transmit power (1000..3300 cdBm) and of antenna ports
(1..4), which rfMode numbers exist (any non-negative integer passes), and the stream
configuration's defaults.
"""

from __future__ import annotations

import base64
import binascii
import hmac
import json
import math
import re
import socket
import threading
import time
from collections import deque
from datetime import datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from ..guard import Guard, is_loopback
from .base import Emulator
from .world import EmulatedWorld

API = "/api/v1"
SEARCH_MODES = ("single-target", "dual-target", "single-target-with-tagfocus", "single-target-b-to-a",
                "dual-target-with-b-to-a-select")
#: TagInventoryEventConfiguration fields and their defaults (spec 1.7.0).
TAG_FIELDS = {"epc": "enabled", "epcHex": "disabled", "tid": "enabled", "tidHex": "disabled",
              "xpcHex": "disabled", "antennaPort": "enabled", "transmitPowerCdbm": "enabled",
              "peakRssiCdbm": "enabled", "frequency": "enabled", "pc": "disabled",
              "lastSeenTime": "disabled", "phaseAngle": "disabled"}
REQUIRED = ("antennaPort", "transmitPowerCdbm", "rfMode", "inventorySession", "inventorySearchMode",
            "estimatedTagPopulation")
POWER_CDBM = (1000, 3300)
PORTS = (1, 2, 3, 4)
UNSET_BOOT_S = 1000.0  # an unset clock read 1970-01-01T00:00:00 this long before the world began

DEFAULT_PRESET = {
    "eventConfig": {"common": {"hostname": "enabled"},
                    "tagInventory": {"tagReporting": {"reportingIntervalSeconds": 0, "tagCacheSize": 2048,
                                                      "antennaIdentifier": "antennaPort",
                                                      "tagIdentifier": "epc"},
                                     "epc": "enabled", "epcHex": "enabled", "antennaPort": "enabled",
                                     "peakRssiCdbm": "enabled"}},
    "antennaConfigs": [{"antennaPort": 1, "transmitPowerCdbm": 3000, "rfMode": 4, "inventorySession": 1,
                        "inventorySearchMode": "single-target", "estimatedTagPopulation": 16}],
}


class _BadPreset(ValueError):
    def __init__(self, message: str, pointer: str = "", detail: str = ""):
        super().__init__(message)
        self.body = {"message": message, "invalidPropertyId": pointer, "detail": detail}


def _int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def validate_preset(preset) -> None:
    """Raises `_BadPreset` (with the ErrorResponse body) for a preset the reader refuses."""
    if not isinstance(preset, dict):
        raise _BadPreset("The preset must be a JSON object", "")
    configs = preset.get("antennaConfigs")
    if not isinstance(configs, list) or not configs:
        raise _BadPreset("antennaConfigs is required and must list at least one antenna", "/antennaConfigs")
    seen = set()
    for i, ac in enumerate(configs):
        where = f"/antennaConfigs/{i}"
        if not isinstance(ac, dict):
            raise _BadPreset("An antenna configuration must be a JSON object", where)
        for key in REQUIRED:
            if key not in ac:
                raise _BadPreset(f"{key} is required", f"{where}/{key}")
        port = ac["antennaPort"]
        if not _int(port) or port not in PORTS:
            raise _BadPreset(f"Invalid antennaPort {port!r}", f"{where}/antennaPort",
                             f"must be one of {list(PORTS)}")
        if port in seen:
            raise _BadPreset(f"antennaPort {port} is configured twice", f"{where}/antennaPort")
        seen.add(port)
        power = ac["transmitPowerCdbm"]
        if not _int(power) or not POWER_CDBM[0] <= power <= POWER_CDBM[1]:
            raise _BadPreset(f"Invalid transmitPowerCdbm {power!r}", f"{where}/transmitPowerCdbm",
                             f"must be an integer from {POWER_CDBM[0]} to {POWER_CDBM[1]} (cdBm)")
        if not _int(ac["rfMode"]) or ac["rfMode"] < 0:
            raise _BadPreset(f"Invalid rfMode {ac['rfMode']!r}", f"{where}/rfMode")
        if not _int(ac["inventorySession"]) or ac["inventorySession"] not in (0, 1, 2, 3):
            raise _BadPreset(f"Invalid inventorySession {ac['inventorySession']!r}",
                             f"{where}/inventorySession", "must be 0, 1, 2 or 3")
        if ac["inventorySearchMode"] not in SEARCH_MODES:
            raise _BadPreset(f"Invalid inventorySearchMode {ac['inventorySearchMode']!r}",
                             f"{where}/inventorySearchMode", f"must be one of {list(SEARCH_MODES)}")
        n = ac["estimatedTagPopulation"]
        if not _int(n) or not 1 <= n <= 32768:
            raise _BadPreset(f"Invalid estimatedTagPopulation {n!r}", f"{where}/estimatedTagPopulation",
                             "must be from 1 to 32768")
        rs = ac.get("receiveSensitivityDbm")
        if rs is not None and not _int(rs):
            raise _BadPreset(f"Invalid receiveSensitivityDbm {rs!r}", f"{where}/receiveSensitivityDbm")
    events = preset.get("eventConfig", {})
    if not isinstance(events, dict):
        raise _BadPreset("eventConfig must be a JSON object", "/eventConfig")
    tag = events.get("tagInventory", {})
    if not isinstance(tag, dict):
        raise _BadPreset("tagInventory must be a JSON object", "/eventConfig/tagInventory")
    for key in TAG_FIELDS:
        if key in tag and tag[key] not in ("enabled", "disabled"):
            raise _BadPreset(f"Invalid value {tag[key]!r} for {key}", f"/eventConfig/tagInventory/{key}",
                             'must be "enabled" or "disabled"')
    reporting = tag.get("tagReporting", {})
    if not isinstance(reporting, dict):
        raise _BadPreset("tagReporting must be a JSON object", "/eventConfig/tagInventory/tagReporting")
    interval = reporting.get("reportingIntervalSeconds", 0)
    if not _int(interval) or interval < 0:
        raise _BadPreset(f"Invalid reportingIntervalSeconds {interval!r}",
                         "/eventConfig/tagInventory/tagReporting/reportingIntervalSeconds")


class _Subscriber:
    def __init__(self) -> None:
        self.lines: deque[bytes] = deque()


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False
    allow_reuse_address = True

    def __init__(self, address, handler, emulator: IotEmulator):
        self.emulator = emulator
        super().__init__(address, handler)

    def process_request(self, request, client_address):
        with self.emulator._lock:
            self.emulator._sockets.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request):
        with self.emulator._lock:
            self.emulator._sockets.discard(request)
        super().shutdown_request(request)

    def handle_error(self, request, client_address):
        pass  # a client that went away is not news


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "antspin-iot-emulator"
    disable_nagle_algorithm = True  # headers and body go out as two writes; no 40 ms delayed-ACK stall
    emulator: IotEmulator

    def log_message(self, format, *args):  # noqa: A002 (BaseHTTPRequestHandler's signature)
        pass

    def _reply(self, code: int, body=None) -> None:
        data = b"" if body is None else json.dumps(body).encode()
        self.send_response(code)
        if code == 401:
            self.send_header("WWW-Authenticate", 'Basic realm="Impinj Reader"')
        if code != 204:
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if data and code != 204:
            self.wfile.write(data)

    def _body(self):
        n = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(n) if n > 0 else b""
        if not raw:
            return None
        return json.loads(raw)

    def _dispatch(self, method: str) -> None:
        emu = self.emulator
        refused = emu.guard.check(self.path, self.headers)
        if refused is not None:  # a web page in the user's browser, or a rebinding name
            self._reply(403, {"message": refused})
            return
        try:
            body = self._body() if method in ("PUT", "POST") else None
        except (ValueError, UnicodeDecodeError):
            self._reply(400, {"message": "The request body is not valid JSON"})
            return
        if not emu._authorised(self.headers.get("Authorization")):
            self._reply(401, {"message": "Unauthorized"})
            return
        path = self.path.split("?", 1)[0].rstrip("/")
        if path == f"{API}/data/stream" and method == "GET":
            if emu.rfid_interface != "rest":
                self._reply(403, emu._llrp_error())
                return
            self._stream()
            return
        code, reply = emu._route(method, path, body)
        self._reply(code, reply)

    def do_GET(self):  # noqa: N802 (BaseHTTPRequestHandler's naming)
        self._dispatch("GET")

    def do_PUT(self):  # noqa: N802
        self._dispatch("PUT")

    def do_POST(self):  # noqa: N802
        self._dispatch("POST")

    def do_DELETE(self):  # noqa: N802
        self._dispatch("DELETE")

    def _chunk(self, data: bytes) -> None:
        self.wfile.write(b"%X\r\n%s\r\n" % (len(data), data))
        self.wfile.flush()

    def _stream(self) -> None:
        emu = self.emulator
        self.close_connection = True
        sub = emu._subscribe()  # before the reply: a client that saw it may start a preset at once
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Transfer-Encoding", "chunked")
            self.end_headers()
            self.wfile.flush()
            last = time.monotonic()
            while not emu._closing.is_set() and not emu._ending.is_set():
                if not emu._frozen.is_set():
                    lines = []
                    while sub.lines:
                        lines.append(sub.lines.popleft())
                    now = time.monotonic()
                    if lines:
                        self._chunk(b"".join(lines))
                        last = now
                    elif now - last >= emu.stream_config["keepAliveIntervalSeconds"]:
                        self._chunk(b"\r\n")
                        last = now
                emu._closing.wait(emu.report_every_s)
            if not emu._unplugged.is_set():
                self.wfile.write(b"0\r\n\r\n")  # the response's end: a graceful close
                self.wfile.flush()
        except OSError:
            pass
        finally:
            emu._unsubscribe(sub)


class IotEmulator(Emulator):
    """An R700 on ``127.0.0.1:port`` (0: a free port), its reads from ``world``."""

    def __init__(self, world: EmulatedWorld, port: int = 0, user: str = "root", password: str = "impinj",
                 turn_on_start: bool = False, clock_offset_s: float = 0.0, clock_unset: bool = False,
                 zone_h: float = 0.0, report_every_s: float = 0.05, rfid_interface: str = "rest",
                 hostname: str = "impinj-emulator", serial: str = "370000000001",
                 firmware: str = "8.4.1.240 (antspin emulator)", host: str = "127.0.0.1"):
        self.world = world
        self.host, self.port = host, int(port)
        self.user, self.password = user, password
        self.turn_on_start = turn_on_start
        self.clock_offset_s, self.clock_unset, self.zone_h = float(clock_offset_s), clock_unset, float(zone_h)
        self.report_every_s = float(report_every_s)
        self.rfid_interface = rfid_interface
        self.hostname, self.serial, self.firmware = hostname, serial, firmware
        self.presets: dict[str, dict] = {"default": json.loads(json.dumps(DEFAULT_PRESET))}
        self.running: str | None = None
        self.stream_config = {"eventBufferSize": 1000, "eventPerSecondLimit": 0, "eventAgeLimitMinutes": 60,
                              "keepAliveIntervalSeconds": 30}
        #: every tag event sent or buffered: (world time, port, epc, rssi_dbm, phase_rad, channel_mhz)
        self.log: list[tuple[float, int, str, float, float, float]] = []
        self.starts = 0
        self._lock = threading.Lock()
        self._history: deque[bytes] = deque(maxlen=self.stream_config["eventBufferSize"])
        self._subscribers: list[_Subscriber] = []
        self._sockets: set[socket.socket] = set()
        self._last_report: dict[tuple, float] = {}
        self._run_t0 = 0.0
        self._closing = threading.Event()
        self._ending = threading.Event()
        self._frozen = threading.Event()
        self._unplugged = threading.Event()
        self._server: _Server | None = None
        self._threads: list[threading.Thread] = []
        wall = time.time() - world.now_s()
        self._clock_base = (UNSET_BOOT_S if clock_unset else wall) + self.clock_offset_s

    # -- Emulator ------------------------------------------------------------------------------

    @property
    def address(self) -> str:
        return f"iot://{self.host}:{self.port}"

    def start(self) -> None:
        if self._server is not None:
            return
        handler = type("IotHandler", (_Handler,), {"emulator": self})
        self._server = _Server((self.host, self.port), handler, self)
        self.port = self._server.server_address[1]
        self.guard = Guard(bind_host=self.host, port=self.port,
                           extra_hosts=() if is_loopback(self.host) else (self.host,))
        self._closing.clear()
        self._ending.clear()
        self._unplugged.clear()
        self._threads = [threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                          name=f"iot-emulator-{self.port}", daemon=True),
                         threading.Thread(target=self._generate, name=f"iot-emulator-reads-{self.port}",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._shutdown(abrupt=False)

    def unplug(self) -> None:
        """Drop every connection at once, mid-stream, and stop listening."""
        self._shutdown(abrupt=True)

    def freeze(self) -> None:
        """Stop writing to the event stream (no events, no keep-alives), connection kept."""
        self._frozen.set()

    def thaw(self) -> None:
        self._frozen.clear()

    def _shutdown(self, abrupt: bool) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        with self._lock:
            self.running = None
        if abrupt:
            self._unplugged.set()
            self._closing.set()
            self._drop_sockets()
        else:
            self._ending.set()  # the stream writers end their responses properly
            time.sleep(2 * self.report_every_s)
            self._closing.set()
        server.shutdown()
        server.server_close()
        self._drop_sockets()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []

    def _drop_sockets(self) -> None:
        with self._lock:
            sockets = list(self._sockets)
            self._sockets.clear()
        for s in sockets:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # -- the reader's clock ---------------------------------------------------------------------

    def reader_time(self, world_t_s: float) -> float:
        """The reader clock's reading (seconds since 1970) at world time ``world_t_s``."""
        return self._clock_base + world_t_s

    def iso(self, world_t_s: float, digits: int = 6) -> str:
        ns = round(self.reader_time(world_t_s) * 1e9)
        shift = round(self.zone_h * 3600)
        sec, rem = divmod(ns + shift * 10**9, 10**9)
        text = (datetime(1970, 1, 1) + timedelta(seconds=sec)).strftime("%Y-%m-%dT%H:%M:%S")
        if digits:
            text += "." + f"{rem:09d}"[:digits]
        if shift == 0:
            return text + "Z"
        sign = "+" if shift > 0 else "-"
        return text + f"{sign}{abs(shift) // 3600:02d}:{abs(shift) % 3600 // 60:02d}"

    # -- REST --------------------------------------------------------------------------------

    def _authorised(self, header: str | None) -> bool:
        if not header or not header.startswith("Basic "):
            return False
        try:
            given = base64.b64decode(header[6:].strip(), validate=True)
        except (binascii.Error, ValueError):
            return False
        return hmac.compare_digest(given, f"{self.user}:{self.password}".encode())

    def _llrp_error(self) -> dict:
        return {"message": "The RFID interface is set to LLRP; the IoT device interface is disabled"}

    def _route(self, method: str, path: str, body) -> tuple[int, object]:
        if not path.startswith(API):
            return 404, {"message": f"No such resource: {path}"}
        rest = path[len(API):]
        if rest == "/system/rfid/interface":
            if method == "GET":
                return 200, {"rfidInterface": self.rfid_interface}
            if method == "PUT":
                value = body.get("rfidInterface") if isinstance(body, dict) else None
                if value not in ("llrp", "rest"):
                    return 400, {"message": f"Invalid rfidInterface {value!r}",
                                 "invalidPropertyId": "/rfidInterface"}
                self.rfid_interface = value
                return 204, None
        if rest == "/system" and method == "GET":
            return 200, {"productModel": "R700", "manufacturer": "Impinj",
                         "productDescription": "Impinj R700 (antspin emulator)", "productSku": "IPJ-R700-EMU",
                         "productHla": "", "pcba": "", "serialNumber": self.serial}
        if rest == "/system/image" and method == "GET":
            return 200, {"primaryFirmware": self.firmware}
        if rest.startswith("/system"):
            return 404, {"message": f"No such resource: {path}"}
        if self.rfid_interface != "rest":
            return 403, self._llrp_error()
        with self._lock:
            return self._route_rfid(method, rest, body)

    def _route_rfid(self, method: str, rest: str, body) -> tuple[int, object]:
        if rest == "/status" and method == "GET":
            status = {"status": "running" if self.running else "idle", "time": self.iso(self.world.now_s()),
                      "serialNumber": self.serial}
            if self.running:
                status["activePreset"] = {"id": self.running, "profile": "inventory"}
            return 200, status
        if rest == "/http-stream":
            if method == "GET":
                return 200, dict(self.stream_config)
            if method == "PUT":
                return self._put_stream_config(body)
        if rest == "/profiles" and method == "GET":
            return 200, ["inventory"]
        if rest == "/profiles/inventory/presets" and method == "GET":
            return 200, sorted(self.presets)
        if rest == "/profiles/stop" and method == "POST":
            self._stop_preset()
            return 204, None
        m = re.fullmatch(r"/profiles/inventory/presets/([^/]+)(/start)?", rest)
        if m is None:
            return 404, {"message": f"No such resource: {API}{rest}"}
        preset_id, start = m.group(1), m.group(2)
        if start:
            if method != "POST":
                return 405, {"message": "Method not allowed"}
            if preset_id not in self.presets:
                return 404, {"message": f"Preset {preset_id!r} not found"}
            if self.running:
                return 403, {"message": f"Preset {self.running!r} is running; stop it first "
                                         "(POST /profiles/stop)"}
            self._start_preset(preset_id)
            return 204, None
        if method == "GET":
            if preset_id not in self.presets:
                return 404, {"message": f"Preset {preset_id!r} not found"}
            return 200, self.presets[preset_id]
        if method == "PUT":
            if self.running == preset_id:
                return 403, {"message": f"Preset {preset_id!r} is running; stop it before changing it"}
            try:
                validate_preset(body)
            except _BadPreset as bad:
                return 400, bad.body
            self.presets[preset_id] = body
            return 204, None
        if method == "DELETE":
            if preset_id not in self.presets:
                return 404, {"message": f"Preset {preset_id!r} not found"}
            if self.running == preset_id:
                return 403, {"message": f"Preset {preset_id!r} is running"}
            del self.presets[preset_id]
            return 204, None
        return 405, {"message": "Method not allowed"}

    def _put_stream_config(self, body) -> tuple[int, object]:
        limits = {"eventBufferSize": (0, 300000), "eventPerSecondLimit": (0, 100000),
                  "eventAgeLimitMinutes": (1, 1440), "keepAliveIntervalSeconds": (1, 300)}
        if not isinstance(body, dict):
            return 400, {"message": "The stream configuration must be a JSON object"}
        for key, value in body.items():
            if key not in limits:
                continue
            lo, hi = limits[key]
            if not _int(value) or not lo <= value <= hi:
                return 400, {"message": f"Invalid {key} {value!r}", "invalidPropertyId": f"/{key}",
                             "detail": f"must be an integer from {lo} to {hi}"}
        self.stream_config.update({k: v for k, v in body.items() if k in limits})
        self._history = deque(self._history, maxlen=self.stream_config["eventBufferSize"])
        return 204, None

    # -- inventory -------------------------------------------------------------------------------

    def _ports(self, preset: dict) -> list[int]:
        return [ac["antennaPort"] for ac in preset["antennaConfigs"]]

    def _status_event(self, status: str) -> bytes:
        event = {"timestamp": self.iso(self.world.now_s(), 9), "eventType": "inventoryStatus",
                 "inventoryStatusEvent": {"status": status}}
        return json.dumps(event, separators=(",", ":")).encode() + b"\n"

    def _start_preset(self, preset_id: str) -> None:
        """(lock held)"""
        w = self.world
        self.running = preset_id
        self.starts += 1
        self._run_t0 = w.now_s()
        self._last_report.clear()
        self._dispatch([self._status_event("running")])
        if self.turn_on_start:
            for port in self._ports(self.presets[preset_id]):
                antenna = w.antenna_for_port(port)
                if antenna is not None:
                    sweep, rate, direction = w.spin_motion(antenna)
                    w.motions[antenna].turn(w.now_s(), sweep, rate, direction)

    def _stop_preset(self) -> None:
        """(lock held)"""
        if self.running:
            self.running = None
            self._dispatch([self._status_event("idle")])

    def _dispatch(self, lines: list[bytes]) -> None:
        """(lock held) To every open stream, else into the history buffer."""
        if not lines:
            return
        if self._subscribers:
            for s in self._subscribers:
                s.lines.extend(lines)
        else:
            self._history.extend(lines)

    def _subscribe(self) -> _Subscriber:
        sub = _Subscriber()
        with self._lock:
            sub.lines.extend(self._history)
            self._history.clear()
            self._subscribers.append(sub)
        return sub

    def _unsubscribe(self, sub: _Subscriber) -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def _generate(self) -> None:
        w = self.world
        t_prev = w.now_s()
        while not self._closing.wait(self.report_every_s):
            t_now = w.now_s()
            with self._lock:
                preset = self.presets.get(self.running) if self.running else None
                t0 = max(t_prev, self._run_t0)
            if preset is not None and t_now > t0:
                reads = w.reads(t0, t_now, self._ports(preset))
                with self._lock:
                    if self.running is not None and self.presets.get(self.running) is preset:
                        self._dispatch(self._tag_events(preset, reads, t_now))
            t_prev = t_now

    def _tag_events(self, preset: dict, reads, t_now: float) -> list[bytes]:
        """(lock held) The tagInventory events of ``reads`` as the preset configures them."""
        if not len(reads):
            return []
        events = preset.get("eventConfig", {})
        given = events.get("tagInventory", {})
        tag_cfg = {**TAG_FIELDS, **{k: v for k, v in given.items() if k in TAG_FIELDS}}
        on = {k for k, v in tag_cfg.items() if v == "enabled"}
        hostname = events.get("common", {}).get("hostname", "enabled") == "enabled"
        reporting = events.get("tagInventory", {}).get("tagReporting", {})
        interval = reporting.get("reportingIntervalSeconds", 0)
        configs = {ac["antennaPort"]: ac for ac in preset["antennaConfigs"]}
        port_of = np.array([self.world.port_of(a) for a in reads.antenna_ids], dtype=int)
        stamp = self.iso(t_now, 9)
        lines = []
        for k in range(len(reads)):
            rssi = float(reads.rssi_dbm[k])
            if not math.isfinite(rssi):
                continue
            port = int(port_of[reads.antenna[k]])
            ac = configs.get(port)
            if ac is None:
                continue
            if ac.get("receiveSensitivityDbm") is not None and rssi < ac["receiveSensitivityDbm"]:
                continue
            epc = reads.epcs[reads.epc[k]].upper()
            t = float(reads.t_s[k])
            if interval > 0:
                key = (epc, port)
                if t - self._last_report.get(key, -math.inf) < interval:
                    continue
                self._last_report[key] = t
            phase, mhz = float(reads.phase_rad[k]), float(reads.channel_mhz[k])
            te: dict = {}
            if "epc" in on:
                te["epc"] = base64.b64encode(bytes.fromhex(epc)).decode()
            if "epcHex" in on:
                te["epcHex"] = epc
            if "pc" in on:
                te["pc"] = base64.b64encode(((len(epc) // 4) << 11).to_bytes(2, "big")).decode()
            if "antennaPort" in on:
                te["antennaPort"] = port
            if ac.get("antennaName"):
                te["antennaName"] = ac["antennaName"]
            if "transmitPowerCdbm" in on:
                te["transmitPowerCdbm"] = ac["transmitPowerCdbm"]
            if "peakRssiCdbm" in on:
                te["peakRssiCdbm"] = int(round(rssi * 100))
            if "frequency" in on and math.isfinite(mhz):
                te["frequency"] = int(round(mhz * 1000))
            if "lastSeenTime" in on:
                te["lastSeenTime"] = self.iso(t, 6)
            if "phaseAngle" in on and math.isfinite(phase):
                te["phaseAngle"] = round(math.degrees(phase) % 360.0, 2) % 360.0
            event: dict = {"timestamp": stamp}
            if hostname:
                event["hostname"] = self.hostname
            event["eventType"] = "tagInventory"
            event["tagInventoryEvent"] = te
            lines.append(json.dumps(event, separators=(",", ":")).encode() + b"\n")
            self.log.append((t, port, epc, rssi, phase, mhz))
        return lines


__all__ = ["IotEmulator", "validate_preset"]
