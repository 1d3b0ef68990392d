"""A Pelco-D pan head turning one antenna of an `EmulatedWorld`, on a pseudo-terminal.

It reads 7-byte Pelco-D messages (`antspin.devices.pelco.FrameReader`: messages whose
checksum is wrong are ignored) and obeys those for its ``head_address`` (the head's DIP
switches): pan left/right at the speed of the speed byte in its ``speed_table``
(continuous, until the next command),
stop (both pan bits clear), set pan position (0x4B, at the table's top speed, the short
way round) and, if ``supports_query``, answers the query pan position (0x51) with 0x59
and the true angle of the head in hundredths of a degree (0-35999). Every turn goes
through `Motion.turn`, so the world's latency and speed error apply. ``pan_offset_deg`` is
the head's own angle where the table was at `start` (its zero is elsewhere).
"""

from __future__ import annotations

import math
import threading

from ..devices.pelco import (
    DEFAULT_SPEED_TABLE,
    PAN_LEFT,
    PAN_POSITION_RESPONSE,
    PAN_RIGHT,
    QUERY_PAN_POSITION,
    SET_PAN_POSITION,
    TURBO,
    FrameReader,
    pan_position_frame,
)
from .base import PseudoTerminal, SerialEmulator
from .world import EmulatedWorld

_CONTINUOUS_RAD = 2 * math.pi * 1e4  # "until told to stop"


class PelcoEmulator(SerialEmulator):
    scheme = "pelco"

    def __init__(self, world: EmulatedWorld, antenna: str | None = None, head_address: int = 1,
                 speed_table: dict[int, float] | None = None, supports_query: bool = True,
                 left_is_ccw: bool = True, position_grows_right: bool = True, pan_offset_deg: float = 0.0):
        super().__init__()
        self.world = world
        self.antenna = antenna or world.scene.antennas[0].id
        self.motion = world.motions[self.antenna]
        self.head_address = int(head_address)
        self.speed_table = {int(k): float(v) for k, v in (speed_table or DEFAULT_SPEED_TABLE).items()}
        self.supports_query = supports_query
        self.left_is_ccw = left_is_ccw
        self.position_grows_right = position_grows_right
        self.pan_offset_deg = float(pan_offset_deg)
        self.messages: list[bytes] = []  # every valid message for this address, for tests
        self.received_s: list[float] = []  # the world's time at each of them
        self._reader = FrameReader()
        self._lock = threading.Lock()
        self._az0 = float(self.motion.azimuth_rad(world.now_s()))
        self._panning: tuple[int, int] | None = None  # (ccw direction, speed byte)

    @property
    def bad_messages(self) -> int:
        """Messages dropped for a wrong checksum."""
        return self._reader.bad

    # ------------------------------------------------------------------ Emulator
    def _stopped(self) -> None:
        with self._lock:
            if self._panning is not None:
                self.motion.halt(self.world.now_s())
                self._panning = None

    def unplug(self) -> None:
        """The RS-485 adapter pulled out: the port goes away and the head stops (its
        controller is gone)."""
        self.stop()

    # ------------------------------------------------------------------ the head
    def head_angle_deg(self, t_s: float | None = None) -> float:
        """The head's own pan angle in [0, 360) at world time ``t_s``."""
        t = self.world.now_s() if t_s is None else t_s
        ccw = math.degrees(float(self.motion.azimuth_rad(t)) - self._az0)
        sign = -1.0 if self.position_grows_right == self.left_is_ccw else 1.0
        return (self.pan_offset_deg + sign * ccw) % 360.0

    def _speed(self, byte: int) -> float:
        if byte in self.speed_table:
            return self.speed_table[byte]
        if byte == TURBO:
            return max(self.speed_table.values())
        near = min(self.speed_table, key=lambda b: abs(b - byte))
        return self.speed_table[near]

    def _serve(self) -> None:
        pty = self._pty
        while not self._quit.is_set() and pty is not None and not pty.closed:
            data = pty.read(0.01)
            if not data:
                continue
            for msg in self._reader.feed(data):
                if msg[1] == self.head_address:
                    self.messages.append(msg)
                    self.received_s.append(self.world.now_s())
                    with self._lock:
                        self._handle(msg, pty)

    def _handle(self, msg: bytes, pty: PseudoTerminal) -> None:
        cmd1, cmd2, data1, data2 = msg[2], msg[3], msg[4], msg[5]
        now = self.world.now_s()
        if cmd2 & 0x01:  # extended command
            if cmd2 == QUERY_PAN_POSITION and self.supports_query:
                hundredths = int(round(self.head_angle_deg(now) * 100)) % 36000
                pty.write(pan_position_frame(self.head_address, hundredths))
            elif cmd2 == SET_PAN_POSITION:
                self._goto(((data1 << 8) | data2) / 100.0, now)
            return
        del cmd1  # iris/focus/camera bits: nothing to do on a pan head
        pan = cmd2 & (PAN_LEFT | PAN_RIGHT)
        if pan in (0, PAN_LEFT | PAN_RIGHT):  # stop (both bits: undefined, treated as stop)
            if self._panning is not None:
                self.motion.halt(now)
                self._panning = None
            return
        left = pan == PAN_LEFT
        direction = 1 if left == self.left_is_ccw else -1
        if self._panning == (direction, data1):
            return  # the same command again: keeps panning
        self.motion.turn(now, _CONTINUOUS_RAD, math.radians(self._speed(data1)), direction)
        self._panning = (direction, data1)

    def _goto(self, target_deg: float, now: float) -> None:
        if not 0 <= target_deg < 360:
            return
        delta_head = (target_deg - self.head_angle_deg(now) + 180.0) % 360.0 - 180.0
        sign = -1.0 if self.position_grows_right == self.left_is_ccw else 1.0
        delta_ccw = sign * delta_head
        if abs(delta_ccw) < 1e-9:
            return
        self.motion.turn(now, math.radians(abs(delta_ccw)), math.radians(max(self.speed_table.values())),
                         1 if delta_ccw > 0 else -1)
        self._panning = None


__all__ = ["PAN_POSITION_RESPONSE", "PelcoEmulator"]
