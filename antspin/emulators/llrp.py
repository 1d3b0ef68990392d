"""An LLRP reader on a TCP port of 127.0.0.1: an Impinj Speedway as a client sees it,
inventorying the tags of an `EmulatedWorld`.

The wire format is written here from the LLRP standard (EPCglobal LLRP 1.0.1, 2007; the
section numbers below are that document's, LLRP 1.1 keeps the type numbers) and Impinj's
Octane LLRP extensions (vendor ID 25882, Impinj's IANA enterprise number). It shares no
code with the driver (`antspin.devices.llrp`, which uses sllurp), so each side checks the
other.

The session, as a client drives it:

* on connect, READER_EVENT_NOTIFICATION with a ConnectionAttemptEvent: Success, or, while
  another client is connected, "Failed (a Client initiated connection already exists)"
  to the newcomer, whose socket is then closed (an LLRP reader serves one client);
* GET_READER_CAPABILITIES: GeneralDeviceCapabilities, LLRPCapabilities,
  RegulatoryCapabilities (the transmit power table, a FrequencyHopTable of the world's
  channels in the world's hop order, or a FixedFrequencyTable, and the C1G2 RF mode table)
  and C1G2LLRPCapabilities; with Impinj extensions enabled also ImpinjDetailedVersion,
  which carries the model string;
* GET_READER_CONFIG, SET_READER_CONFIG (KeepaliveSpec, default ROReportSpec, events,
  per-antenna transmit power), IMPINJ_ENABLE_EXTENSIONS, ADD / ENABLE / START / STOP /
  DISABLE / DELETE_ROSPEC, GET_ROSPECS, DELETE_ACCESSSPEC, GET_REPORT, KEEPALIVE(_ACK),
  CLOSE_CONNECTION. Anything else gets ERROR_MESSAGE (M_UnsupportedMessage), a malformed
  request its response with an error LLRPStatus; the session goes on;
* while a ROSpec is active, every ``report_every_s`` the reads of
  ``world.reads(t_prev, t_now, ports)`` go out as RO_ACCESS_REPORTs, one TagReportData per
  read with what the ROSpec's TagReportContentSelector and ImpinjTagReportContentSelector
  ask for, N TagReportData per message when its ROReportSpec sets N.

Simplifications, each a place where a real reader may differ: a report every
``report_every_s`` stands in for "end of AISpec" (sllurp's AISpec never ends); the
transmit power, RF mode, session and Impinj search mode a ROSpec chooses are validated and
recorded (``tx_power_dbm``, ``rospecs``) but the physics is the world's own (its
``tx_power_dbm``, read rates); the reader hops over the world's plan whatever
RFTransmitter's ChannelIndex says; ROSpecs start Immediately or on START_ROSPEC (periodic
and GPI triggers are refused); access specs are refused; a new connection finds a freshly
booted reader (no ROSpecs, factory configuration).

Times: the reader stamps reads with its UTC clock, which reads UTC + ``reader_clock_offset_s``
(the default, -1.7e9 s, puts it in 1971: a reader whose clock was never set), derived from
world time by ``world.to_monotonic``; a driver has to map it onto ``time.monotonic()``.

Fault injection: `LlrpEmulator.unplug` resets the client's connection (TCP RST, as a pulled
cable or a reboot looks to the host; the emulator keeps listening), `LlrpEmulator.freeze`
keeps the socket open but sends nothing more, neither keepalives, reports nor responses (a
hung reader), until `LlrpEmulator.thaw`.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from . import llrp_wire as wire
from .base import Emulator

# re-exported: the names tests and tools take from this module
from .llrp_wire import (
    IMPINJ,
    IMPINJ_MODES,
    R420_POWER_TABLE_DBM,
    LlrpError,
    Param,
    RFMode,
    decode_params,
    encode_message,
    gen2_crc16,
)
from .world import EmulatedWorld


# ---------------------------------------------------------------- reader state
@dataclass
class ReportSpec:
    """What a ROSpec's ROReportSpec asks for (§16.2.7.1)."""

    trigger: int = 1      # 0 none (GET_REPORT only), 1 N tags or end of AISpec, 2 ... of ROSpec
    n: int = 1
    selector: int = (wire.SEL_ANTENNA_ID | wire.SEL_PEAK_RSSI | wire.SEL_FIRST_SEEN | wire.SEL_TAG_SEEN_COUNT
                     | wire.SEL_CHANNEL_INDEX)
    crc: bool = False
    pc: bool = False
    impinj_phase: bool = False
    impinj_peak_rssi: bool = False
    impinj_doppler: bool = False
    raw: bytes = b""


@dataclass
class ROSpec:
    """An added ROSpec and what the emulator made of it."""

    rospec_id: int
    priority: int
    start_trigger: int          # 0 null, 1 immediate
    stop_trigger: int           # 0 null, 1 duration
    duration_ms: int
    ports: list[int]            # antenna ports of its AISpecs (0 resolved to all)
    report: ReportSpec
    tx_power_index: dict[int, int] = field(default_factory=dict)
    mode_id: int | None = None
    session: int | None = None
    tag_population: int | None = None
    search_mode: int | None = None
    raw: bytes = b""
    state: str = "disabled"     # disabled, inactive, active
    t_prev: float = 0.0
    t_started: float = 0.0
    pending: list = field(default_factory=list)  # reads held for GET_REPORT (trigger 0)


@dataclass
class _Session:
    sock: socket.socket
    peer: str
    buffer: bytearray = field(default_factory=bytearray)
    extensions: bool = False
    keepalive_s: float = 0.0
    next_keepalive: float = math.inf
    report: ReportSpec = field(default_factory=ReportSpec)
    events: dict[int, bool] = field(default_factory=dict)
    tx_power_index: dict[int, int] = field(default_factory=dict)
    hold_events: bool = False
    config_state: int = 1
    rospecs: dict[int, ROSpec] = field(default_factory=dict)
    next_report: float = 0.0


class LlrpEmulator(Emulator):
    """An Impinj-like LLRP reader serving ``world`` on ``host``:``port`` (0: a free port)."""

    def __init__(self, world: EmulatedWorld, host: str = "127.0.0.1", port: int = 0, *,
                 reader_clock_offset_s: float = -1.7e9,
                 model: str = "Impinj Speedway R420 (emulated)",
                 firmware: str = "5.14.0.240 (antspin emulator)",
                 serial: str = "37020000ANTSPIN",
                 model_number: int = 0,
                 antennas: int = 4,
                 power_table_dbm: tuple[float, ...] = wire.R420_POWER_TABLE_DBM,
                 modes: tuple[wire.RFMode, ...] = wire.IMPINJ_MODES,
                 hopping: bool | None = None,
                 report_every_s: float = 0.05,
                 turn_on_start: bool = False,
                 record: bool = False):
        if report_every_s <= 0:
            raise ValueError("report_every_s must be positive")
        if not power_table_dbm:
            raise ValueError("power_table_dbm must list at least one power")
        self.world = world
        self.host = host
        self.port = int(port)
        self.reader_clock_offset_s = float(reader_clock_offset_s)
        self.model = model
        self.firmware = firmware
        self.serial = serial
        self.model_number = int(model_number)
        self.antennas = int(antennas)
        self.power_table_dbm = tuple(float(p) for p in power_table_dbm)
        self.modes = tuple(modes)
        self.report_every_s = float(report_every_s)
        self.turn_on_start = bool(turn_on_start)
        self.record = bool(record)

        plan = [float(f) for f in world.params.channel_plan_hz]
        hop = getattr(getattr(world.channel, "engine", None), "hop", None)
        order = [int(k) for k in getattr(hop, "order", range(len(plan)))]
        self.hopping = len(plan) > 1 if hopping is None else bool(hopping)
        # Hopping regions: the FrequencyHopTable lists the carriers in the order the reader
        # hops through them (§16.2.3.4.1.2.1); the world's reader hops in its plan's order.
        table_hz = [plan[k] for k in order] if self.hopping else plan
        self.frequencies_khz = [int(round(f / 1e3)) for f in table_hz]
        self._channel_of_khz = {f: i + 1 for i, f in enumerate(self.frequencies_khz)}
        # The reader's UTC clock: world time on time.monotonic(), then UTC + offset.
        self._clock_base_s = time.time() - time.monotonic() + self.reader_clock_offset_s
        if self._clock_base_s + time.monotonic() < 0:
            raise ValueError("reader_clock_offset_s puts the reader's clock before 1970")

        #: Every read sent (world time, port, EPC, RSSI, phase, Doppler, MHz), if ``record``.
        self.sent: list[tuple[float, int, str, float, float, float, float]] = []
        #: The transmit power (dBm) each port was last given by a started ROSpec.
        self.tx_power_dbm: dict[int, float] = {}
        #: Types of the last 1,000 messages received, in order (for tests and debugging).
        self.received: deque[int] = deque(maxlen=1000)
        self.connections = 0
        self.rejected = 0
        self.rospecs: dict[int, ROSpec] = {}

        self._lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._stopping = False
        self._frozen = False
        self._unplug = threading.Event()
        self._unplugged = threading.Event()
        self._session: _Session | None = None
        self._next_id = 0
        self._closed = False

    # ------------------------------------------------------------ Emulator
    @property
    def address(self) -> str:
        return f"llrp://{self.host}:{self.port}"

    def start(self) -> None:
        if self._thread is not None:
            return
        if self._closed:
            raise RuntimeError("a stopped LlrpEmulator cannot be restarted; make a new one")
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.port))
        listener.listen(4)
        self.port = listener.getsockname()[1]
        self._listener = listener
        self._thread = threading.Thread(target=self._serve, name=f"llrp-emulator-{self.port}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stopping = True
        self._wake()
        if self._thread is not None:
            self._thread.join(5.0)
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass

    def unplug(self) -> None:
        """Reset the client's connection now (the emulator keeps listening)."""
        if self._thread is None or self._closed:
            return
        self._unplugged.clear()
        self._unplug.set()
        self._wake()
        self._unplugged.wait(5.0)

    def freeze(self) -> None:
        """Send nothing more (keepalives, reports, responses) but keep the socket open."""
        self._frozen = True

    def thaw(self) -> None:
        """Undo `freeze`; the reads of the frozen time are lost, as a hung reader loses them."""
        with self._lock:
            now_w, now = self.world.now_s(), time.monotonic()
            s = self._session
            if s is not None:
                for r in s.rospecs.values():
                    r.t_prev = now_w
                s.next_keepalive = now + s.keepalive_s if s.keepalive_s else math.inf
            self._frozen = False
        self._wake()

    @property
    def connected(self) -> bool:
        return self._session is not None

    @property
    def keepalive_s(self) -> float | None:
        """The keepalive period the connected client asked for (0: none; None: no client)."""
        s = self._session
        return None if s is None else s.keepalive_s

    # ------------------------------------------------------------ clock
    def reader_time_us(self, world_t_s: float) -> int:
        """The reader's UTC clock (microseconds) at world time ``world_t_s``."""
        return int(round((self.world.to_monotonic(world_t_s) + self._clock_base_s) * 1e6))

    def _now_us(self) -> int:
        return int(round((time.monotonic() + self._clock_base_s) * 1e6))

    # ------------------------------------------------------------ server loop
    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _msg_id(self) -> int:
        self._next_id = (self._next_id % 0xFFFFFFFF) + 1
        return self._next_id

    def _serve(self) -> None:
        try:
            while not self._stopping:
                s = self._session
                rlist = [self._listener, self._wake_r] + ([s.sock] if s else [])
                try:
                    ready, _, _ = select.select(rlist, [], [], self._timeout())
                except (OSError, ValueError):
                    ready = []
                if self._wake_r in ready:
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                if self._unplug.is_set():
                    self._unplug.clear()
                    self._drop(abort=True)
                    self._unplugged.set()
                # The session first: a client that closed and reconnected at once must find
                # its old connection gone, not be refused as a second client.
                s = self._session
                if s is not None and s.sock in ready:
                    self._receive(s)
                if self._listener in ready:
                    self._accept()
                self._tick()
        finally:
            s = self._session
            if s is not None:
                if not self._frozen:
                    self._send(s, wire.encode_message(wire.READER_EVENT_NOTIFICATION, self._msg_id(),
                                                      self._event(wire.tlv(wire.P_CONNECTION_CLOSE_EVENT))))
                self._drop()

    def _timeout(self) -> float:
        s = self._session
        if s is None:
            return 0.5
        now = time.monotonic()
        deadline = s.next_keepalive
        if any(r.state == "active" for r in s.rospecs.values()):
            deadline = min(deadline, s.next_report)
        return max(0.0, min(0.25, deadline - now))

    def _accept(self) -> None:
        try:
            conn, addr = self._listener.accept()
        except OSError:
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(2.0)
        if self._session is not None and self._closed_by_peer(self._session):
            self._drop()
        if self._session is not None:
            # LLRP 1.0.1 §18.1: one client at a time; the newcomer is told why and closed,
            # the connected client is told another connection was attempted.
            self.rejected += 1
            try:
                conn.sendall(wire.encode_message(wire.READER_EVENT_NOTIFICATION, self._msg_id(), self._event(
                    wire.tlv(wire.P_CONNECTION_ATTEMPT_EVENT, struct.pack(">H",
                                                                          wire.CONNECTION_FAILED_CLIENT_EXISTS)))))
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()
            if not self._frozen:
                notice = wire.tlv(wire.P_CONNECTION_ATTEMPT_EVENT, struct.pack(">H",
                                                                               wire.ANOTHER_CONNECTION_ATTEMPTED))
                self._send(self._session, wire.encode_message(wire.READER_EVENT_NOTIFICATION, self._msg_id(),
                                                              self._event(notice)))
            return
        self.connections += 1
        with self._lock:
            self._session = _Session(conn, f"{addr[0]}:{addr[1]}")
            self.rospecs = self._session.rospecs
        self._send(self._session, wire.encode_message(wire.READER_EVENT_NOTIFICATION, self._msg_id(),
                                                      self._event(
            wire.tlv(wire.P_CONNECTION_ATTEMPT_EVENT, struct.pack(">H", wire.CONNECTION_SUCCESS)))))

    @staticmethod
    def _closed_by_peer(s: _Session) -> bool:
        """True when the client has closed its end (EOF waiting), without consuming data."""
        try:
            readable, _, _ = select.select([s.sock], [], [], 0)
            return bool(readable) and s.sock.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            return True

    def _event(self, *events: bytes) -> bytes:
        """ReaderEventNotificationData (§16.2.7.6): a UTCTimestamp, then the events."""
        return wire.tlv(wire.P_READER_EVENT_NOTIFICATION_DATA,
                        wire.tlv(wire.P_UTC_TIMESTAMP, struct.pack(">Q", self._now_us())) + b"".join(events))

    def _drop(self, abort: bool = False) -> None:
        with self._lock:
            s, self._session = self._session, None
        if s is None:
            return
        for r in s.rospecs.values():
            r.state = "disabled" if r.state == "disabled" else "inactive"
        try:
            if abort:  # SO_LINGER 0: close sends RST, as a connection lost mid-stream ends
                s.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            else:
                s.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            s.sock.close()
        except OSError:
            pass

    def _send(self, s: _Session | None, data: bytes) -> bool:
        if s is None or self._frozen or s is not self._session:
            return False
        try:
            s.sock.sendall(data)
            return True
        except OSError:  # the client went away or stopped reading for 2 s
            self._drop(abort=True)
            return False

    def _receive(self, s: _Session) -> None:
        try:
            data = s.sock.recv(65536)
        except OSError:
            data = b""
        if not data:
            self._drop()
            return
        s.buffer += data
        while len(s.buffer) >= wire.HEADER.size and self._session is s:
            word, length, msg_id = wire.HEADER.unpack_from(s.buffer)
            if length < wire.HEADER.size or length > 1 << 22:
                # The framing is lost: nothing after this can be trusted.
                self._send(s, wire.encode_message(wire.ERROR_MESSAGE, msg_id, wire.llrp_status(
                    wire.M_PARAMETER_ERROR, f"message length {length} is impossible; closing")))
                self._drop()
                return
            if len(s.buffer) < length:
                return
            body = bytes(s.buffer[wire.HEADER.size:length])
            del s.buffer[:length]
            version, mtype = (word >> 10) & 0x7, word & 0x3FF
            self.received.append(mtype)
            reply = self._dispatch(s, version, mtype, msg_id, body)
            if reply:
                self._send(s, reply)
            if mtype == wire.CLOSE_CONNECTION and self._session is s:
                self._drop()
                return

    # ------------------------------------------------------------ requests
    def _dispatch(self, s: _Session, version: int, mtype: int, msg_id: int, body: bytes) -> bytes | None:
        if version != wire.LLRP_VERSION:
            return wire.encode_message(wire.ERROR_MESSAGE, msg_id, wire.llrp_status(
                wire.M_UNSUPPORTED_VERSION, f"LLRP version {version} is not supported; this reader speaks 1 "
                "(LLRP 1.0.1)"))
        if mtype in (wire.KEEPALIVE_ACK, wire.ENABLE_EVENTS_AND_REPORTS):
            return None
        if mtype == wire.GET_REPORT:
            self._report(s, flush=True)
            return None
        if mtype == wire.CUSTOM_MESSAGE:
            return self._custom_message(s, msg_id, body)
        handler = {
            wire.GET_READER_CAPABILITIES: self._get_capabilities, wire.GET_READER_CONFIG: self._get_config,
            wire.SET_READER_CONFIG: self._set_config, wire.CLOSE_CONNECTION: self._close_connection,
            wire.ADD_ROSPEC: self._add_rospec, wire.DELETE_ROSPEC: self._delete_rospec,
            wire.START_ROSPEC: self._start_rospec, wire.STOP_ROSPEC: self._stop_rospec,
            wire.ENABLE_ROSPEC: self._enable_rospec, wire.DISABLE_ROSPEC: self._disable_rospec,
            wire.GET_ROSPECS: self._get_rospecs, wire.ADD_ACCESSSPEC: self._refuse_access,
            wire.DELETE_ACCESSSPEC: self._delete_accessspec, wire.ENABLE_ACCESSSPEC: self._missing_accessspec,
            wire.DISABLE_ACCESSSPEC: self._missing_accessspec, wire.GET_ACCESSSPECS: self._get_accessspecs,
        }.get(mtype)
        if handler is None:
            return wire.encode_message(wire.ERROR_MESSAGE, msg_id, wire.llrp_status(
                wire.M_UNSUPPORTED_MESSAGE, f"message type {mtype} is not supported"))
        try:
            extra = handler(s, body)
            status = wire.llrp_status()
        except wire.LlrpError as e:
            extra, status = b"", wire.llrp_status(e.status, e.text)
        except (struct.error, ValueError, IndexError) as e:
            extra, status = b"", wire.llrp_status(wire.M_PARAMETER_ERROR, f"malformed message: {e}")
        return wire.encode_message(wire.RESPONSE_OF[mtype], msg_id, status + (extra or b""))

    def _custom_message(self, s: _Session, msg_id: int, body: bytes) -> bytes:
        if len(body) < 5:
            return wire.encode_message(wire.ERROR_MESSAGE, msg_id, wire.llrp_status(
                wire.M_FIELD_ERROR, "CUSTOM_MESSAGE too short"))
        vendor, subtype = struct.unpack_from(">IB", body)
        if vendor == wire.IMPINJ and subtype == wire.IMPINJ_ENABLE_EXTENSIONS:
            s.extensions = True
            return wire.encode_custom_message(msg_id, wire.IMPINJ_ENABLE_EXTENSIONS_RESPONSE,
                                              wire.llrp_status())
        return wire.encode_message(wire.ERROR_MESSAGE, msg_id, wire.llrp_status(
            wire.M_UNSUPPORTED_MESSAGE, f"custom message {subtype} of vendor {vendor} is not supported"))

    def _close_connection(self, s: _Session, body: bytes) -> bytes:
        return b""  # the response goes out, then `_receive` closes the connection

    # ---- capabilities (§16.1.2, §16.2.3)
    def _get_capabilities(self, s: _Session, body: bytes) -> bytes:
        (requested,), rest = wire.unpack(">B", body, "GET_READER_CAPABILITIES")
        params = wire.decode_params(rest)
        wire.check_custom(params, s.extensions, "GET_READER_CAPABILITIES", (wire.IMPINJ_REQUESTED_DATA,))
        if requested > 4:
            raise wire.LlrpError(wire.M_FIELD_ERROR, f"RequestedData {requested} is not 0-4")
        out = []
        if requested in (0, 1):
            out.append(self._general_capabilities())
        if requested in (0, 2):
            out.append(wire.tlv(wire.P_LLRP_CAPABILITIES, struct.pack(">BBHIIIII", 0, 1, 0, 1, 32, 1, 0, 0)))
        if requested in (0, 3):
            out.append(self._regulatory_capabilities())
        if requested in (0, 4):
            out.append(wire.tlv(wire.P_C1G2_LLRP_CAPABILITIES, struct.pack(">BH", 0, 2)))
        if s.extensions and requested == 0:
            versions = (self.model, self.serial, self.firmware, self.firmware, "1.0", "1.0")
            out.append(wire.custom(wire.IMPINJ_DETAILED_VERSION, b"".join(wire.utf8v(v) for v in versions)))
        return b"".join(out)

    def _general_capabilities(self) -> bytes:
        flags = 1 << 14  # HasUTCClockCapability; CanSetAntennaProperties is 0
        body = struct.pack(">HHII", self.antennas, flags, wire.IMPINJ,
                           self.model_number) + wire.utf8v(self.firmware)
        body += wire.tlv(wire.P_RECEIVE_SENSITIVITY_ENTRY, struct.pack(">Hh", 1, 0))
        body += wire.tlv(wire.P_GPIO_CAPABILITIES, struct.pack(">HH", 4, 4))
        for a in range(1, self.antennas + 1):
            body += wire.tlv(wire.P_PER_ANTENNA_AIR_PROTOCOL, struct.pack(">HHB", a, 1, 1))
        return wire.tlv(wire.P_GENERAL_DEVICE_CAPABILITIES, body)

    def _regulatory_capabilities(self) -> bytes:
        band = b"".join(wire.tlv(wire.P_TRANSMIT_POWER_ENTRY, struct.pack(">Hh", i + 1, int(round(p * 100))))
                        for i, p in enumerate(self.power_table_dbm))
        freqs = struct.pack(f">{len(self.frequencies_khz)}I", *self.frequencies_khz)
        if self.hopping:
            table = wire.tlv(wire.P_FREQUENCY_HOP_TABLE, struct.pack(">BBH", 1, 0,
                                                                     len(self.frequencies_khz)) + freqs)
        else:
            table = wire.tlv(wire.P_FIXED_FREQUENCY_TABLE, struct.pack(">H",
                                                                       len(self.frequencies_khz)) + freqs)
        band += wire.tlv(wire.P_FREQUENCY_INFORMATION, struct.pack(">B", 0x80 if self.hopping else 0) + table)
        entries = b"".join(wire.tlv(wire.P_C1G2_UHF_RF_MODE_ENTRY, struct.pack(
            ">IBBBBIIIII", m.mode_id, (0x80 if m.dr_64_3 else 0), m.m, m.modulation, m.spectral_mask,
            m.bdr_bps, m.pie_x1000, *m.tari_ns)) for m in self.modes)
        band += wire.tlv(wire.P_C1G2_UHF_RF_MODE_TABLE, entries)
        # Country 840 (USA), communications standard 1 (US FCC part 15) when hopping; else
        # 0/2: an ETSI EN 302 208 reader, which reports fixed channels.
        country, standard = (840, 1) if self.hopping else (0, 2)
        return wire.tlv(wire.P_REGULATORY_CAPABILITIES, struct.pack(">HH", country, standard)
                        + wire.tlv(wire.P_UHF_BAND_CAPABILITIES, band))

    # ---- configuration (§16.1.36-16.1.39, §16.2.6)
    def _get_config(self, s: _Session, body: bytes) -> bytes:
        (antenna, requested, gpi, gpo), rest = wire.unpack(">HBHH", body, "GET_READER_CONFIG")
        wire.check_custom(wire.decode_params(rest), s.extensions, "GET_READER_CONFIG",
                           (wire.IMPINJ_REQUESTED_DATA,))
        if requested > 11:
            raise wire.LlrpError(wire.M_FIELD_ERROR, f"RequestedData {requested} is not 0-11")
        if antenna > self.antennas:
            raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                 f"antenna {antenna} does not exist (ports 1-{self.antennas})")
        ants = [antenna] if antenna else list(range(1, self.antennas + 1))

        def want(k: int) -> bool:
            return requested in (0, k)

        out = []
        if want(1):
            out.append(wire.tlv(wire.P_IDENTIFICATION, struct.pack(">BH", 0,
                                                                   8) + bytes.fromhex("0016250000a4a4f0")))
        if want(2):
            out += [wire.tlv(wire.P_ANTENNA_PROPERTIES, struct.pack(">BHh", 0x80, a, 0)) for a in ants]
        if want(3):
            for a in ants:
                power = s.tx_power_index.get(a, len(self.power_table_dbm))
                cmd = wire.tlv(wire.P_C1G2_INVENTORY_COMMAND, struct.pack(">B", 0)
                               + wire.tlv(wire.P_C1G2_RF_CONTROL, struct.pack(">HH", self.modes[0].mode_id,
                                                                              0))
                               + wire.tlv(wire.P_C1G2_SINGULATION_CONTROL, struct.pack(">BHI", 2 << 6, 32,
                                                                                       0)))
                out.append(wire.tlv(wire.P_ANTENNA_CONFIGURATION, struct.pack(">H", a)
                                    + wire.tlv(wire.P_RF_RECEIVER, struct.pack(">H", 1))
                                    + wire.tlv(wire.P_RF_TRANSMITTER, struct.pack(">HHH", 1, 1,
                                                                                  power)) + cmd))
        if want(5):
            states = b"".join(wire.tlv(wire.P_EVENT_NOTIFICATION_STATE,
                                       struct.pack(">HB", k,
                                                   0x80 if s.events.get(k) else 0)) for k in range(9))
            out.append(wire.tlv(wire.P_READER_EVENT_NOTIFICATION_SPEC, states))
        if want(4):
            out.append(self._encode_report_spec(s.report))
        if want(6):
            out.append(wire.tlv(wire.P_ACCESS_REPORT_SPEC, struct.pack(">B", 0)))
        if want(7):
            out.append(wire.tlv(wire.P_LLRP_CONFIGURATION_STATE, struct.pack(">I", s.config_state)))
        if want(8):
            period = int(round(s.keepalive_s * 1000))
            out.append(wire.tlv(wire.P_KEEPALIVE_SPEC, struct.pack(">BI", 1 if period else 0, period)))
        if want(9):
            ports = [gpi] if gpi else [1, 2, 3, 4]
            out += [wire.tlv(wire.P_GPI_PORT_CURRENT_STATE, struct.pack(">HBB", p, 0x80, 0)) for p in ports]
        if want(10):
            ports = [gpo] if gpo else [1, 2, 3, 4]
            out += [wire.tlv(wire.P_GPO_WRITE_DATA, struct.pack(">HB", p, 0)) for p in ports]
        if want(11):
            out.append(wire.tlv(wire.P_EVENTS_AND_REPORTS, struct.pack(">B", 0x80 if s.hold_events else 0)))
        return b"".join(out)

    @staticmethod
    def _encode_report_spec(r: ReportSpec) -> bytes:
        bits = (0x80 if r.crc else 0) | (0x40 if r.pc else 0)
        memory = wire.tlv(wire.P_C1G2_EPC_MEMORY_SELECTOR, struct.pack(">B", bits))
        return wire.tlv(wire.P_RO_REPORT_SPEC, struct.pack(">BH", r.trigger, r.n)
                        + wire.tlv(wire.P_TAG_REPORT_CONTENT_SELECTOR, struct.pack(">H",
                                                                                   r.selector) + memory))

    def _set_config(self, s: _Session, body: bytes) -> bytes:
        (flags,), rest = wire.unpack(">B", body, "SET_READER_CONFIG")
        params = wire.decode_params(rest)
        wire.check_custom(params, s.extensions, "SET_READER_CONFIG")
        # Validate everything first: a refused SET_READER_CONFIG changes nothing.
        keepalive = wire.find_param(params, wire.P_KEEPALIVE_SPEC, "SET_READER_CONFIG", required=False)
        period_s = None
        if keepalive is not None:
            (kind, period_ms), _ = wire.unpack(">BI", keepalive.body, "KeepaliveSpec")
            if kind not in (0, 1):
                raise wire.LlrpError(wire.M_FIELD_ERROR, f"KeepaliveTriggerType {kind} is not 0 or 1")
            period_s = period_ms / 1000.0 if kind == 1 else 0.0
        report = wire.find_param(params, wire.P_RO_REPORT_SPEC, "SET_READER_CONFIG", required=False)
        report_spec = self._parse_report_spec(report, s.extensions) if report is not None else None
        events = {}
        spec = wire.find_param(params, wire.P_READER_EVENT_NOTIFICATION_SPEC, "SET_READER_CONFIG",
                               required=False)
        if spec is not None:
            for p in wire.decode_params(spec.body):
                if p.type == wire.P_EVENT_NOTIFICATION_STATE:
                    (kind, state), _ = wire.unpack(">HB", p.body, "EventNotificationState")
                    events[kind] = bool(state & 0x80)
        powers = {}
        for p in params:
            if p.type == wire.P_ANTENNA_CONFIGURATION:
                conf = self._parse_antenna_configuration(p, s.extensions)
                for a in conf["ports"]:
                    if conf["tx_power_index"] is not None:
                        powers[a] = conf["tx_power_index"]
            elif p.type == wire.P_ANTENNA_PROPERTIES:
                raise wire.LlrpError(wire.M_UNSUPPORTED_PARAMETER,
                                     "this reader cannot set antenna properties "
                                     "(CanSetAntennaProperties is 0)")
        hold = wire.find_param(params, wire.P_EVENTS_AND_REPORTS, "SET_READER_CONFIG", required=False)
        if flags & 0x80:  # ResetToFactoryDefault, then apply the rest
            s.report, s.events, s.tx_power_index = ReportSpec(), {}, {}
            s.keepalive_s, s.next_keepalive, s.hold_events = 0.0, math.inf, False
        if period_s is not None:
            s.keepalive_s = period_s
            s.next_keepalive = time.monotonic() + period_s if period_s > 0 else math.inf
        if report_spec is not None:
            s.report = report_spec
        s.events.update(events)
        s.tx_power_index.update(powers)
        if hold is not None:
            s.hold_events = bool(hold.body[:1] and hold.body[0] & 0x80)
        s.config_state += 1
        return b""

    # ---- ROSpecs (§16.1.3-16.1.14, §16.2.4)
    def _parse_report_spec(self, p: wire.Param, extensions: bool) -> ReportSpec:
        (trigger, n), rest = wire.unpack(">BH", p.body, "ROReportSpec")
        if trigger > 2:
            raise wire.LlrpError(wire.M_FIELD_ERROR, f"ROReportTrigger {trigger} is not 0-2 (LLRP 1.0.1)")
        params = wire.decode_params(rest)
        wire.check_custom(params, extensions, "ROReportSpec", (wire.IMPINJ_TAG_REPORT_CONTENT_SELECTOR,))
        sel = wire.find_param(params, wire.P_TAG_REPORT_CONTENT_SELECTOR, "ROReportSpec")
        (flags,), sel_rest = wire.unpack(">H", sel.body, "TagReportContentSelector")
        spec = ReportSpec(trigger, n, flags, raw=p.raw)
        for q in wire.decode_params(sel_rest):
            if q.type == wire.P_C1G2_EPC_MEMORY_SELECTOR:
                (bits,), _ = wire.unpack(">B", q.body, "C1G2EPCMemorySelector")
                spec.crc, spec.pc = bool(bits & 0x80), bool(bits & 0x40)
        for q in params:
            if q.impinj and q.subtype == wire.IMPINJ_TAG_REPORT_CONTENT_SELECTOR:
                for e in wire.decode_params(q.body):
                    if not e.impinj:
                        raise wire.LlrpError(wire.M_UNEXPECTED_PARAMETER,
                                             "ImpinjTagReportContentSelector holds "
                                             f"parameter type {e.type}")
                    (mode,), _ = wire.unpack(">H", e.body, f"Impinj parameter {e.subtype}")
                    if e.subtype == wire.IMPINJ_ENABLE_RF_PHASE_ANGLE:
                        spec.impinj_phase = mode == 1
                    elif e.subtype == wire.IMPINJ_ENABLE_PEAK_RSSI:
                        spec.impinj_peak_rssi = mode == 1
                    elif e.subtype == wire.IMPINJ_ENABLE_RF_DOPPLER_FREQUENCY:
                        spec.impinj_doppler = mode == 1
        return spec

    def _parse_antenna_configuration(self, p: wire.Param, extensions: bool) -> dict:
        (antenna,), rest = wire.unpack(">H", p.body, "AntennaConfiguration")
        if antenna > self.antennas:
            raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                 f"antenna {antenna} does not exist (ports 1-{self.antennas})")
        out = {"ports": [antenna] if antenna else list(range(1, self.antennas + 1)),
               "tx_power_index": None, "mode_id": None, "session": None, "tag_population": None,
               "search_mode": None}
        for q in wire.decode_params(rest):
            if q.type == wire.P_RF_RECEIVER:
                (index,), _ = wire.unpack(">H", q.body, "RFReceiver")
                if index != 1:
                    raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                         f"receive sensitivity index {index}: the table has "
                                         "one entry")
            elif q.type == wire.P_RF_TRANSMITTER:
                (hop_table, channel, power), _ = wire.unpack(">HHH", q.body, "RFTransmitter")
                if not 1 <= power <= len(self.power_table_dbm):
                    raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                         f"transmit power index {power} is not in the power table "
                                         f"(1-{len(self.power_table_dbm)})")
                if self.hopping and hop_table != 1:
                    raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                         f"hop table {hop_table} does not exist (table 1 does)")
                if not self.hopping and not 1 <= channel <= len(self.frequencies_khz):
                    raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                         f"channel index {channel} is not in the fixed frequency "
                                         f"table (1-{len(self.frequencies_khz)})")
                out["tx_power_index"] = power
            elif q.type == wire.P_C1G2_INVENTORY_COMMAND:
                _, cmd_rest = wire.unpack(">B", q.body, "C1G2InventoryCommand")
                cmd = wire.decode_params(cmd_rest)
                wire.check_custom(cmd, extensions, "C1G2InventoryCommand",
                                   (wire.IMPINJ_INVENTORY_SEARCH_MODE,))
                for c in cmd:
                    if c.type == wire.P_C1G2_RF_CONTROL:
                        (mode, _tari), _ = wire.unpack(">HH", c.body, "C1G2RFControl")
                        # Octane takes the mode identifier as ModeIndex (as sllurp sends it).
                        if mode not in [m.mode_id for m in self.modes]:
                            raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                                 f"RF mode {mode} is not in the mode table "
                                                 f"({', '.join(str(m.mode_id) for m in self.modes)})")
                        out["mode_id"] = mode
                    elif c.type == wire.P_C1G2_SINGULATION_CONTROL:
                        (bits, population, _transit), _ = wire.unpack(">BHI", c.body,
                                                                      "C1G2SingulationControl")
                        out["session"], out["tag_population"] = bits >> 6, population
                    elif c.impinj and c.subtype == wire.IMPINJ_INVENTORY_SEARCH_MODE:
                        (mode,), _ = wire.unpack(">H", c.body, "ImpinjInventorySearchMode")
                        if mode not in wire.IMPINJ_SEARCH_MODES:
                            raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                                 f"Impinj search mode {mode} is not one of "
                                                 f"{sorted(wire.IMPINJ_SEARCH_MODES)}")
                        out["search_mode"] = mode
            elif q.type == wire.P_CUSTOM:
                wire.check_custom([q], extensions, "AntennaConfiguration")
        return out

    def _parse_rospec(self, s: _Session, p: wire.Param) -> ROSpec:
        (rospec_id, priority, state), rest = wire.unpack(">IBB", p.body, "ROSpec")
        if rospec_id == 0:
            raise wire.LlrpError(wire.A_INVALID, "ROSpecID 0 is reserved")
        if priority > 7:
            raise wire.LlrpError(wire.A_OUT_OF_RANGE, f"ROSpec priority {priority} is not 0-7")
        if state != 0:
            raise wire.LlrpError(wire.A_INVALID, "a ROSpec must be added Disabled (CurrentState 0)")
        params = wire.decode_params(rest)
        wire.check_custom(params, s.extensions, "ROSpec")
        boundary = wire.decode_params(wire.find_param(params, wire.P_RO_BOUNDARY_SPEC, "ROSpec").body)
        start = wire.find_param(boundary, wire.P_ROSPEC_START_TRIGGER, "ROBoundarySpec")
        (start_kind,), _ = wire.unpack(">B", start.body, "ROSpecStartTrigger")
        if start_kind not in (0, 1):
            raise wire.LlrpError(wire.A_INVALID,
                                 f"ROSpecStartTrigger {start_kind} (periodic or GPI) is not emulated")
        stop = wire.find_param(boundary, wire.P_ROSPEC_STOP_TRIGGER, "ROBoundarySpec")
        (stop_kind, duration), _ = wire.unpack(">BI", stop.body, "ROSpecStopTrigger")
        if stop_kind not in (0, 1):
            raise wire.LlrpError(wire.A_INVALID, f"ROSpecStopTrigger {stop_kind} (GPI) is not emulated")
        if any(q.type == wire.P_RF_SURVEY_SPEC for q in params):
            raise wire.LlrpError(wire.M_UNSUPPORTED_PARAMETER,
                                 "RF survey is not emulated (CanDoRFSurvey is 0)")
        ai_specs = [q for q in params if q.type == wire.P_AISPEC]
        if not ai_specs:
            raise wire.LlrpError(wire.M_MISSING_PARAMETER, "the ROSpec has no AISpec")
        ports: list[int] = []
        spec = ROSpec(rospec_id, priority, start_kind, stop_kind, duration, ports, s.report, raw=p.raw)
        for ai in ai_specs:
            (count,), ai_rest = wire.unpack(">H", ai.body, "AISpec")
            ids, ai_rest = wire.unpack(f">{count}H", ai_rest, "AISpec AntennaIDs")
            if not ids:
                raise wire.LlrpError(wire.A_INVALID, "an AISpec must name at least one antenna (0: all)")
            for a in ids:
                if a > self.antennas:
                    raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                         f"antenna {a} does not exist (ports 1-{self.antennas})")
                for port in ([a] if a else range(1, self.antennas + 1)):
                    if port not in ports:
                        ports.append(port)
            inner = wire.decode_params(ai_rest)
            wire.check_custom(inner, s.extensions, "AISpec")
            stop_ai = wire.find_param(inner, wire.P_AISPEC_STOP_TRIGGER, "AISpec")
            (ai_kind, _), _ = wire.unpack(">BI", stop_ai.body, "AISpecStopTrigger")
            if ai_kind > 3:
                raise wire.LlrpError(wire.M_FIELD_ERROR, f"AISpecStopTrigger {ai_kind} is not 0-3")
            inventory = [q for q in inner if q.type == wire.P_INVENTORY_PARAMETER_SPEC]
            if not inventory:
                raise wire.LlrpError(wire.M_MISSING_PARAMETER, "the AISpec has no InventoryParameterSpec")
            for ips in inventory:
                (_ips_id, protocol), ips_rest = wire.unpack(">HB", ips.body, "InventoryParameterSpec")
                if protocol != 1:
                    raise wire.LlrpError(wire.A_INVALID,
                                         f"air protocol {protocol}: only EPC Class 1 Gen 2 (1)")
                for conf_p in wire.decode_params(ips_rest):
                    if conf_p.type == wire.P_ANTENNA_CONFIGURATION:
                        conf = self._parse_antenna_configuration(conf_p, s.extensions)
                        for a in conf["ports"]:
                            if conf["tx_power_index"] is not None:
                                spec.tx_power_index[a] = conf["tx_power_index"]
                        for key in ("mode_id", "session", "tag_population", "search_mode"):
                            if conf[key] is not None:
                                setattr(spec, key, conf[key])
                    elif conf_p.type == wire.P_CUSTOM:
                        wire.check_custom([conf_p], s.extensions, "InventoryParameterSpec")
        report = wire.find_param(params, wire.P_RO_REPORT_SPEC, "ROSpec", required=False)
        if report is not None:
            spec.report = self._parse_report_spec(report, s.extensions)
        return spec

    def _add_rospec(self, s: _Session, body: bytes) -> bytes:
        params = wire.decode_params(body)
        rospec = wire.find_param(params, wire.P_ROSPEC, "ADD_ROSPEC")
        spec = self._parse_rospec(s, rospec)
        if spec.rospec_id in s.rospecs:
            raise wire.LlrpError(wire.A_INVALID, f"ROSpec {spec.rospec_id} already exists")
        if s.rospecs:
            raise wire.LlrpError(wire.A_OUT_OF_RANGE,
                                 "this reader holds one ROSpec (MaxNumROSpecs 1); delete it first")
        s.rospecs[spec.rospec_id] = spec
        s.config_state += 1
        return b""

    def _targets(self, s: _Session, body: bytes, what: str) -> list[ROSpec]:
        """The ROSpecs a request names: its ROSpecID, or all of them for 0."""
        (rospec_id,), _ = wire.unpack(">I", body, what)
        return list(s.rospecs.values()) if rospec_id == 0 else [self._rospec(s, rospec_id)]

    @staticmethod
    def _rospec(s: _Session, rospec_id: int) -> ROSpec:
        if rospec_id not in s.rospecs:
            raise wire.LlrpError(wire.A_INVALID, f"ROSpec {rospec_id} does not exist")
        return s.rospecs[rospec_id]

    def _delete_rospec(self, s: _Session, body: bytes) -> bytes:
        for r in self._targets(s, body, "DELETE_ROSPEC"):
            if r.state == "active":
                self._end(s, r)
            del s.rospecs[r.rospec_id]
            s.config_state += 1
        return b""

    def _enable_rospec(self, s: _Session, body: bytes) -> bytes:
        for r in self._targets(s, body, "ENABLE_ROSPEC"):
            if r.state == "disabled":
                r.state = "inactive"
                if r.start_trigger == 1:  # Immediate: enabled is started
                    self._begin(s, r)
        return b""

    def _start_rospec(self, s: _Session, body: bytes) -> bytes:
        (rospec_id,), _ = wire.unpack(">I", body, "START_ROSPEC")
        r = self._rospec(s, rospec_id)
        if r.state == "disabled":
            raise wire.LlrpError(wire.A_INVALID, f"ROSpec {rospec_id} is disabled; ENABLE_ROSPEC first")
        if r.state == "inactive":
            self._begin(s, r)
        return b""

    def _stop_rospec(self, s: _Session, body: bytes) -> bytes:
        (rospec_id,), _ = wire.unpack(">I", body, "STOP_ROSPEC")
        r = self._rospec(s, rospec_id)
        if r.state != "active":
            raise wire.LlrpError(wire.A_INVALID, f"ROSpec {rospec_id} is not active")
        self._end(s, r)
        return b""

    def _disable_rospec(self, s: _Session, body: bytes) -> bytes:
        for r in self._targets(s, body, "DISABLE_ROSPEC"):
            if r.state == "active":
                self._end(s, r)
            r.state = "disabled"
        return b""

    def _get_rospecs(self, s: _Session, body: bytes) -> bytes:
        out = []
        for r in s.rospecs.values():  # the ROSpec as added, its CurrentState byte brought up to date
            raw = bytearray(r.raw)
            raw[9] = {"disabled": 0, "inactive": 1, "active": 2}[r.state]
            out.append(bytes(raw))
        return b"".join(out)

    def _refuse_access(self, s: _Session, body: bytes) -> bytes:
        raise wire.LlrpError(wire.A_INVALID, "access operations (AccessSpecs) are not emulated")

    def _delete_accessspec(self, s: _Session, body: bytes) -> bytes:
        (spec_id,), _ = wire.unpack(">I", body, "DELETE_ACCESSSPEC")
        if spec_id != 0:
            raise wire.LlrpError(wire.A_INVALID, f"AccessSpec {spec_id} does not exist")
        return b""

    def _missing_accessspec(self, s: _Session, body: bytes) -> bytes:
        (spec_id,), _ = wire.unpack(">I", body, "AccessSpec")
        raise wire.LlrpError(wire.A_INVALID, f"AccessSpec {spec_id} does not exist")

    def _get_accessspecs(self, s: _Session, body: bytes) -> bytes:
        return b""

    # ------------------------------------------------------------ inventory
    def _begin(self, s: _Session, r: ROSpec) -> None:
        now = self.world.now_s()
        r.state, r.t_prev, r.t_started = "active", now, now
        s.next_report = min(s.next_report or math.inf, time.monotonic() + self.report_every_s)
        for port in r.ports:
            index = r.tx_power_index.get(port, s.tx_power_index.get(port, len(self.power_table_dbm)))
            self.tx_power_dbm[port] = self.power_table_dbm[index - 1]
        self._rospec_event(s, r, 0)
        if self.turn_on_start:
            for port in r.ports:
                antenna = self.world.antenna_for_port(port)
                if antenna is not None:
                    sweep, rate, direction = self.world.spin_motion(antenna)
                    self.world.motions[antenna].turn(now, sweep, rate, direction)

    def _end(self, s: _Session, r: ROSpec) -> None:
        self._report(s, only=r, flush=True)
        r.state = "inactive"
        self._rospec_event(s, r, 1)

    def _rospec_event(self, s: _Session, r: ROSpec, kind: int) -> None:
        if s.events.get(2):  # ROSpec events enabled (NotificationEventType 2)
            self._send(s, wire.encode_message(wire.READER_EVENT_NOTIFICATION, self._msg_id(), self._event(
                wire.tlv(wire.P_ROSPEC_EVENT, struct.pack(">BII", kind, r.rospec_id, 0)))))

    def _tick(self) -> None:
        s = self._session
        if s is None:
            return
        now = time.monotonic()
        if now >= s.next_keepalive:
            s.next_keepalive = max(s.next_keepalive + s.keepalive_s, now)
            self._send(s, wire.encode_message(wire.KEEPALIVE, self._msg_id()))
        if self._session is s and now >= s.next_report:
            s.next_report = now + self.report_every_s
            for r in list(s.rospecs.values()):
                if r.state == "active" and r.stop_trigger == 1 and r.duration_ms and\
                        self.world.now_s() - r.t_started >= r.duration_ms / 1000.0:
                    self._end(s, r)
            self._report(s)

    def _report(self, s: _Session, only: ROSpec | None = None, flush: bool = False) -> None:
        """Reads since each active ROSpec's last report, as RO_ACCESS_REPORTs."""
        now = self.world.now_s()
        for r in ([only] if only else list(s.rospecs.values())):
            if r.state != "active":
                continue
            reads = self.world.reads(r.t_prev, now, r.ports) if now > r.t_prev else None
            r.t_prev = now
            if self._frozen:
                continue  # a hung reader loses them
            rows = self._encode_reads(r, reads) if reads is not None and len(reads) else []
            if r.report.trigger == 0 and not flush:
                r.pending.extend(rows)
                del r.pending[:-100_000]
                continue
            rows, r.pending = r.pending + rows, []
            size = r.report.n if r.report.n > 0 else 500
            for k in range(0, len(rows), size):
                message = wire.encode_message(wire.RO_ACCESS_REPORT, self._msg_id(),
                                              b"".join(rows[k:k + size]))
                if not self._send(s, message):
                    return

    def _encode_reads(self, r: ROSpec, reads) -> list[bytes]:
        spec, sel = r.report, r.report.selector
        out = []
        epc_cache: dict[int, tuple[bytes, int, int]] = {}
        for k in range(len(reads)):
            code = int(reads.epc[k])
            if code not in epc_cache:
                epc_hex = reads.epcs[code]
                raw = bytes.fromhex(epc_hex if len(epc_hex) % 2 == 0 else epc_hex + "0")
                if len(raw) == 12:
                    param = wire.tv(wire.P_EPC_96, "12s", raw)
                else:  # EPCData: bit count (u16) and the bits, padded to a byte
                    param = wire.tlv(wire.P_EPC_DATA, struct.pack(">H", 4 * len(epc_hex)) + raw)
                pc = ((len(raw) + 1) // 2) << 11  # EPC length in words, no UMI/XI
                epc_cache[code] = (param, pc, wire.gen2_crc16(struct.pack(">H", pc) + raw))
            param, pc, crc = epc_cache[code]
            t_s = float(reads.t_s[k])
            port = self.world.port_of(reads.antenna_ids[int(reads.antenna[k])])
            rssi, phase = float(reads.rssi_dbm[k]), float(reads.phase_rad[k])
            doppler, mhz = float(reads.doppler_hz[k]), float(reads.channel_mhz[k])
            channel = self._channel_of_khz.get(int(round(mhz * 1000))) if math.isfinite(mhz) else None
            seen = self.reader_time_us(t_s)
            parts = [param]
            if sel & wire.SEL_ROSPEC_ID:
                parts.append(wire.tv(wire.P_ROSPEC_ID, "I", r.rospec_id))
            if sel & wire.SEL_SPEC_INDEX:
                parts.append(wire.tv(wire.P_SPEC_INDEX, "H", 1))
            if sel & wire.SEL_INVENTORY_PARAMETER_SPEC_ID:
                parts.append(wire.tv(wire.P_INVENTORY_PARAMETER_SPEC_ID, "H", 1))
            if sel & wire.SEL_ANTENNA_ID:
                parts.append(wire.tv(wire.P_ANTENNA_ID, "H", port))
            if sel & wire.SEL_PEAK_RSSI and math.isfinite(rssi):
                parts.append(wire.tv(wire.P_PEAK_RSSI, "b", max(-128, min(127, int(round(rssi))))))
            if sel & wire.SEL_CHANNEL_INDEX and channel is not None:
                parts.append(wire.tv(wire.P_CHANNEL_INDEX, "H", channel))
            if sel & wire.SEL_FIRST_SEEN:
                parts.append(wire.tv(wire.P_FIRST_SEEN_UTC, "Q", seen))
            if sel & wire.SEL_LAST_SEEN:
                parts.append(wire.tv(wire.P_LAST_SEEN_UTC, "Q", seen))
            if sel & wire.SEL_TAG_SEEN_COUNT:
                parts.append(wire.tv(wire.P_TAG_SEEN_COUNT, "H", 1))
            if spec.pc:
                parts.append(wire.tv(wire.P_C1G2_PC, "H", pc))
            if spec.crc:
                parts.append(wire.tv(wire.P_C1G2_CRC, "H", crc))
            if sel & wire.SEL_ACCESS_SPEC_ID:
                parts.append(wire.tv(wire.P_ACCESS_SPEC_ID, "I", 0))
            if spec.impinj_phase and math.isfinite(phase):
                # ImpinjRFPhaseAngle: 0-4095 over one turn (Impinj low level user data note).
                code12 = int(round(phase % (2 * math.pi) / (2 * math.pi) * 4096)) % 4096
                parts.append(wire.custom(wire.IMPINJ_RF_PHASE_ANGLE, struct.pack(">H", code12)))
            if spec.impinj_peak_rssi and math.isfinite(rssi):
                # ImpinjPeakRSSI: dBm x 100, signed 16 bits.
                centi = max(-32768, min(32767, int(round(rssi * 100))))
                parts.append(wire.custom(wire.IMPINJ_PEAK_RSSI, struct.pack(">h", centi)))
            if spec.impinj_doppler and math.isfinite(doppler):
                # ImpinjRFDopplerFrequency: signed 16 bits in 1/16 Hz, as the simulator quantises
                # it (DOPPLER_STEP_HZ); the scale is unconfirmed by Impinj (docs/devices/llrp.md).
                parts.append(wire.custom(wire.IMPINJ_RF_DOPPLER_FREQUENCY,
                                         struct.pack(">h", max(-32768, min(32767,
                                                                           int(round(doppler * 16)))))))
            out.append(wire.tlv(wire.P_TAG_REPORT_DATA, b"".join(parts)))
            if self.record:
                self.sent.append((t_s, port, reads.epcs[code].upper(), rssi, phase, doppler, mhz))
        return out


__all__ = ["IMPINJ", "IMPINJ_MODES", "LlrpEmulator", "LlrpError", "Param", "R420_POWER_TABLE_DBM",
           "RFMode", "decode_params", "encode_message", "gen2_crc16"]
