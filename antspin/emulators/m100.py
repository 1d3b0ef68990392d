"""An M100 / QM100-class UHF reader module on a pseudo-terminal, fed by the shared world.

It answers the frames `antspin.devices.m100` documents (the protocol facts and their
sources are there): module information, region, working channel and hopping, channel
list, transmit power, Query parameters, single and multiple polling. Multiple polling runs
in rounds of ``round_s``: each round sends one notification per read of
``world.reads(t_prev, t_now, [1])`` (RSSI rounded to whole dBm, a PC for the EPC's length,
a valid CRC-16), or a "no tag" error frame (0x15) when the round found nothing, and the
round count of the 0x27 command runs down as on the module.

Channels. The module tells the host nothing about the carrier of a read; the world's hop
plan (``world.params.channel_plan_hz``) is fixed. The emulator emits the world's reads on
the carriers the module would be using (the fixed channel's frequency, the inserted
channel list, or the region's plan while hopping) when the world's plan has at least one
of them, so a fixed channel sees only that carrier's reads (and, sharing the world's
dwell plan, fewer of them than a module parked on one channel would make). When the
world's plan has none of them, every read is emitted regardless of its carrier and
``carrier_mismatch`` is set: the reads are then "relabelled", with the RSSI of the
world's carriers.

Simplifications, not checked against a module: the set power is stored and reported but
does not change the world's reads (the world transmits at its own ``tx_power_dbm``); a
bad parameter (region, channel, power outside ``min_power_dbm..max_power_dbm``, unknown
command) is answered with error 0x17; commands are answered while multiple polling runs;
a read reaches the host up to one ``round_s`` after the world's read time.

Faults: `unplug` (the pty closes), `hang` (the module goes silent, the line stays up),
`inject_garbage` (bytes written between frames), `error_next` (the next command, or the
next one of a given code, is answered with an error code), `error_in_round` (the next
polling round reports an error instead of its reads), `corrupt_next` (the next
notifications carry a flipped EPC bit, so their CRC fails).
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from ..devices.m100 import (
    CMD_ERROR,
    CMD_GET_CHANNEL,
    CMD_GET_POWER,
    CMD_GET_QUERY,
    CMD_GET_REGION,
    CMD_INFO,
    CMD_INSERT_CHANNELS,
    CMD_MULTI_POLL,
    CMD_SET_CHANNEL,
    CMD_SET_HOPPING,
    CMD_SET_POWER,
    CMD_SET_QUERY,
    CMD_SET_REGION,
    CMD_SINGLE_POLL,
    CMD_STOP,
    ERR_INVENTORY,
    TYPE_COMMAND,
    TYPE_NOTIFICATION,
    TYPE_RESPONSE,
    FrameDecoder,
    build_frame,
    region_for,
    tag_params,
)
from .base import SerialEmulator
from .world import EmulatedWorld

ERR_COMMAND = 0x17
CMD_SET_BAUD = 0x11


class M100Emulator(SerialEmulator):
    scheme = "m100"

    def __init__(self, world: EmulatedWorld, turn_on_start: bool = False, round_s: float = 0.025,
                 region: str | int = "us", hardware: str = "M100 26dBm V1.0", software: str = "V2.3.5",
                 manufacturer: str = "MagicRF", tx_power_dbm: float = 26.0, min_power_dbm: float = 0.0,
                 max_power_dbm: float = 26.0):
        super().__init__()
        self.world = world
        self.turn_on_start = turn_on_start
        self.round_s = float(round_s)
        self.info_strings = (hardware, software, manufacturer)
        self.min_power_dbm, self.max_power_dbm = min_power_dbm, max_power_dbm
        # module state
        self.region = region_for(region)
        self.channel = 0
        self.hopping = True
        self.channel_list: tuple[int, ...] | None = None
        self.tx_power_cdbm = int(round(tx_power_dbm * 100))
        self.query = bytes([0x10, 0x20])  # [M] §2.13's example: DR 8, M 1, TRext, S0, A, Q 4
        self.baud = 115200
        self.polling = False
        self.rounds_left = 0
        # what happened, for tests
        self.commands: list[int] = []
        self.sent: deque[tuple[float, str, int, float]] = deque(maxlen=200_000)  # world t, EPC, dBm, MHz
        self.rounds = 0
        self.empty_rounds = 0  # "no tag" frames sent
        self.corrupted_sent = 0
        self.carrier_mismatch = False
        # faults
        self._error_next: list[tuple[int, int | None]] = []
        self._error_rounds: list[int] = []
        self._corrupt = 0
        self._hung = threading.Event()
        # machinery
        self.path  # noqa: B018 (the terminal exists from the start: its path can be printed)
        self._decoder = FrameDecoder()
        self._write_lock = threading.Lock()
        self._lock = threading.Lock()
        self._spun = False
        self._t_prev = 0.0
        self._next_round = 0.0
        self._antenna = world.antenna_for_port(1)
        self._plan_mhz = np.round(np.asarray(world.params.channel_plan_hz, dtype=float) / 1e6, 6)

    def unplug(self) -> None:
        """The USB cable pulled: the pty closes under the driver."""
        self.stop()

    # -------------------------------------------------------------- faults
    def hang(self) -> None:
        """The module stops answering (a brown-out, a crashed firmware); the line stays up."""
        self._hung.set()

    def inject_garbage(self, data: bytes) -> None:
        """Write ``data`` into the stream, between two frames."""
        self._write(bytes(data))

    def error_next(self, code: int, command: int | None = None) -> None:
        """Answer the next command (or the next one with code ``command``) with error ``code``."""
        with self._lock:
            self._error_next.append((code, command))

    def error_in_round(self, code: int) -> None:
        """The next polling round reports error ``code`` instead of its reads."""
        with self._lock:
            self._error_rounds.append(code)

    def corrupt_next(self, n: int = 1) -> None:
        """Flip one EPC bit in each of the next ``n`` notifications (the frame's checksum stays
        valid, the tag's CRC-16 does not)."""
        with self._lock:
            self._corrupt += n

    # -------------------------------------------------------------- the module
    def _write(self, data: bytes) -> None:
        if data:
            with self._write_lock:
                self._pty.write(data)

    def _respond(self, command: int, params: bytes = b"\x00") -> None:
        self._write(build_frame(TYPE_RESPONSE, command, params))

    def _error(self, code: int) -> None:
        self._write(build_frame(TYPE_RESPONSE, CMD_ERROR, bytes([code])))

    def _serve(self) -> None:
        while self.serving:
            now = time.monotonic()
            wait = min(0.05, max(0.0, self._next_round - now)) if self.polling else 0.05
            data = self._pty.read(wait)
            if self._hung.is_set():
                continue
            for frame, _ in self._decoder.feed(data):
                if frame.type == TYPE_COMMAND:
                    self._handle(frame.command, frame.params)
            if self.polling and time.monotonic() >= self._next_round:
                self._round()
                self._next_round = max(self._next_round + self.round_s, time.monotonic())

    def _injected_error(self, command: int) -> int | None:
        with self._lock:
            for k, (code, only) in enumerate(self._error_next):
                if only is None or only == command:
                    del self._error_next[k]
                    return code
        return None

    def _handle(self, cmd: int, p: bytes) -> None:
        self.commands.append(cmd)
        code = self._injected_error(cmd)
        if code is not None:
            self._error(code)
            return
        if cmd == CMD_INFO:
            if len(p) != 1 or p[0] > 2:
                return self._error(ERR_COMMAND)
            return self._respond(cmd, bytes([p[0]]) + self.info_strings[p[0]].encode("ascii"))
        if cmd == CMD_SINGLE_POLL:
            return self._single_poll()
        if cmd == CMD_MULTI_POLL:
            if len(p) != 3:
                return self._error(ERR_COMMAND)
            return self._start_polling((p[1] << 8) | p[2])
        if cmd == CMD_STOP:
            self.polling = False
            return self._respond(cmd)
        if cmd == CMD_SET_REGION:
            try:
                if len(p) != 1:
                    raise ValueError("one byte")
                self.region = region_for(p[0])
            except ValueError:
                return self._error(ERR_COMMAND)
            if self.channel >= self.region.channels:
                self.channel = 0
            self.channel_list = None
            return self._respond(cmd)
        if cmd == CMD_GET_REGION:
            return self._respond(cmd, bytes([self.region.code]))
        if cmd == CMD_SET_CHANNEL:
            if len(p) != 1 or p[0] >= self.region.channels:
                return self._error(ERR_COMMAND)
            self.channel = p[0]
            return self._respond(cmd)
        if cmd == CMD_GET_CHANNEL:
            return self._respond(cmd, bytes([self.channel]))
        if cmd == CMD_SET_HOPPING:
            if len(p) != 1 or p[0] not in (0x00, 0xFF):
                return self._error(ERR_COMMAND)
            self.hopping = p[0] == 0xFF
            return self._respond(cmd)
        if cmd == CMD_INSERT_CHANNELS:
            if not p or p[0] == 0 or len(p) != 1 + p[0] or max(p[1:]) >= self.region.channels:
                return self._error(ERR_COMMAND)
            self.channel_list = tuple(p[1:])
            return self._respond(cmd)
        if cmd == CMD_SET_POWER:
            if len(p) != 2:
                return self._error(ERR_COMMAND)
            value = (p[0] << 8) | p[1]
            if not self.min_power_dbm * 100 <= value <= self.max_power_dbm * 100:
                return self._error(ERR_COMMAND)
            self.tx_power_cdbm = value
            return self._respond(cmd)
        if cmd == CMD_GET_POWER:
            return self._respond(cmd, self.tx_power_cdbm.to_bytes(2, "big"))
        if cmd == CMD_SET_QUERY:
            if len(p) != 2:
                return self._error(ERR_COMMAND)
            self.query = bytes(p)
            return self._respond(cmd)
        if cmd == CMD_GET_QUERY:
            return self._respond(cmd, self.query)
        if cmd == CMD_SET_BAUD:  # [M] §2.12: no answer; the line stays at its rate here
            if len(p) == 2:
                self.baud = ((p[0] << 8) | p[1]) * 100
            return None
        return self._error(ERR_COMMAND)

    # -------------------------------------------------------------- inventory
    def carriers_mhz(self) -> np.ndarray:
        """The carriers the module would be using now."""
        r = self.region
        if not self.hopping:
            chans: tuple[int, ...] = (self.channel,)
        elif self.channel_list:
            chans = self.channel_list
        else:
            chans = tuple(range(r.channels))
        return np.array([r.channel_mhz(c) for c in chans])

    def _start_polling(self, count: int) -> None:
        now = self.world.now_s()
        if not self.polling:
            self._t_prev = now
            self._next_round = time.monotonic() + self.round_s
        self.polling = count > 0
        self.rounds_left = count
        if self.turn_on_start and not self._spun and self._antenna is not None:
            motion = self.world.motions[self._antenna]
            if not motion.turning(now):
                sweep, rate, direction = self.world.spin_motion(self._antenna)
                motion.turn(now, sweep, rate, direction)
            self._spun = True

    def _reads(self, t0: float, t1: float):
        reads = self.world.reads(t0, t1, [1])
        carriers = self.carriers_mhz()
        on_plan = np.isin(np.round(carriers, 3), np.round(self._plan_mhz, 3))
        if not on_plan.any():
            self.carrier_mismatch = True
            return reads
        keep = np.isin(np.round(reads.channel_mhz, 3), np.round(carriers[on_plan], 3))
        return reads.take(keep)

    def _notifications(self, reads, command: int = CMD_SINGLE_POLL, unique: bool = False) -> bytes:
        out = bytearray()
        seen: set[int] = set()
        for k in range(len(reads)):
            code = int(reads.epc[k])
            if unique and code in seen:
                continue
            seen.add(code)
            epc_hex = reads.epcs[code]
            epc = bytes.fromhex(epc_hex + "0" * (-len(epc_hex) % 4))
            rssi = int(np.clip(np.round(reads.rssi_dbm[k]), -128, 127))
            params = bytearray(tag_params(epc, rssi))
            with self._lock:
                corrupt = self._corrupt > 0
                if corrupt:
                    self._corrupt -= 1
            if corrupt:
                params[3] ^= 0x01
                self.corrupted_sent += 1
            else:
                self.sent.append((float(reads.t_s[k]), epc_hex.upper(), rssi, float(reads.channel_mhz[k])))
            out += build_frame(TYPE_NOTIFICATION, command, bytes(params))
        return bytes(out)

    def _round(self) -> None:
        t_now = self.world.now_s()
        reads = self._reads(self._t_prev, t_now)
        self._t_prev = t_now
        self.rounds += 1
        self.rounds_left -= 1
        if self.rounds_left <= 0:
            self.polling = False
        with self._lock:
            code = self._error_rounds.pop(0) if self._error_rounds else None
        if code is not None:
            return self._error(code)
        # multiple polling's notifications carry 0x22 as single polling's do (see the driver)
        data = self._notifications(reads)
        if not data:
            self.empty_rounds += 1
        self._write(data if data else build_frame(TYPE_RESPONSE, CMD_ERROR, bytes([ERR_INVENTORY])))

    def _single_poll(self) -> None:
        t_now = self.world.now_s()
        data = self._notifications(self._reads(max(0.0, t_now - self.round_s), t_now), unique=True)
        self._write(data if data else build_frame(TYPE_RESPONSE, CMD_ERROR, bytes([ERR_INVENTORY])))


__all__ = ["M100Emulator"]
