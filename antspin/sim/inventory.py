"""The reader's inventory: frequency hopping, Gen2 read rate, read probabilities, quantisation.

Read rate. Gen2 singulates tags in slotted-ALOHA rounds (Q algorithm). With ``n`` tags
powered and a frame of ``L = max(n, 1)`` slots, a slot is a success with probability
``(1 - 1/L)^(n-1)`` (``n/L`` times that), empty with ``(1 - 1/L)^n`` and a collision
otherwise; the slot durations follow from the air-interface timing (EPCglobal Gen2,
ISO 18000-63) of the configured mode. The aggregate rate is successes per second,

    R(n) = P_s / (P_s T_s + P_e T_e + P_c T_c + (T_Query - T_QueryRep) / L)

which, for Miller 4 at 250 kHz, is ~230 reads/s for one tag and tends to ~185 reads/s for
many (1/e slot efficiency). It is shared equally among the tags powered at that moment and
among the antennas spinning at the same time (the reader multiplexes its ports).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import SimParams


@dataclass(frozen=True)
class Gen2Timing:
    """Slot durations (s) of one Gen2 mode, from Tari, BLF and Miller factor."""

    success_s: float
    empty_s: float
    collision_s: float
    query_extra_s: float

    @classmethod
    def from_params(cls, p: SimParams) -> Gen2Timing:
        tari = p.gen2_tari_s
        data1 = 1.75 * tari                       # data-1 is 1.5..2.0 Tari
        bit_r = (tari + data1) / 2                # reader bit, 0s and 1s equally likely
        rtcal = tari + data1
        trcal = (64 / 3) / p.gen2_blf_hz          # DR = 64/3
        frame_sync = 12.5e-6 + tari + rtcal       # delimiter + data-0 + RTcal
        preamble = frame_sync + trcal
        query = preamble + 22 * bit_r
        query_rep = frame_sync + 4 * bit_r
        ack = frame_sync + 18 * bit_r
        tpri = 1 / p.gen2_blf_hz
        t1 = max(rtcal, 10 * tpri)
        t2 = 10 * tpri                            # 3..20 Tpri
        bit_t = p.gen2_miller * tpri
        tag_pre = 22 * bit_t                      # Miller preamble with pilot (TRext = 1)
        rn16 = tag_pre + 17 * bit_t               # RN16 + end-of-signalling bit
        epc = tag_pre + (p.gen2_epc_reply_bits + 1) * bit_t
        success = query_rep + t1 + rn16 + t2 + ack + t1 + epc + t2
        empty = query_rep + t1 + tag_pre
        collision = query_rep + t1 + rn16 + t2
        return cls(success, empty, collision, query - query_rep)

    def aggregate_rate_hz(self, n_tags: np.ndarray | float) -> np.ndarray:
        """Successful reads per second with ``n_tags`` (expected number) powered tags."""
        n = np.maximum(np.asarray(n_tags, dtype=float), 1.0)
        frame = n
        p_succ = (1 - 1 / frame) ** (n - 1)
        p_empty = (1 - 1 / frame) ** n
        p_coll = np.clip(1 - p_succ - p_empty, 0.0, 1.0)
        slot = (p_succ * self.success_s + p_empty * self.empty_s + p_coll * self.collision_s
                + self.query_extra_s / frame)
        return p_succ / slot


def logistic_probability(margin_db: np.ndarray, ramp_db: float) -> np.ndarray:
    """0..1 as ``margin_db`` crosses 0; ``ramp_db`` is the 10 %..90 % width."""
    if ramp_db <= 0:
        return (np.asarray(margin_db) >= 0).astype(float)
    s = ramp_db / (2 * math.log(9.0))
    return 0.5 * (1 + np.tanh(np.asarray(margin_db, dtype=float) / (2 * s)))


@dataclass(frozen=True)
class HopPlan:
    """Channel in use at each time of the capture clock (dwell slots anchored at t = 0)."""

    channels_hz: np.ndarray       # the plan
    order: np.ndarray             # indices into channels_hz, cycled
    dwell_s: float
    gap_s: float

    @classmethod
    def from_params(cls, p: SimParams, rng: np.random.Generator) -> HopPlan:
        ch = np.asarray(p.channel_plan_hz, dtype=float)
        if ch.size == 0:
            raise ValueError("simulation: the hop plan has no channels")
        if p.hop_order == "random":
            order = rng.permutation(ch.size)
        elif p.hop_order == "sequential":
            order = np.arange(ch.size)
        else:
            raise ValueError(f"simulation: hop_order must be 'random' or 'sequential', "
                             f"got {p.hop_order!r}")
        if not 0 < p.hop_dwell_s:
            raise ValueError("simulation: hop_dwell_s must be positive")
        return cls(ch, order, p.hop_dwell_s, min(max(p.hop_gap_s, 0.0), p.hop_dwell_s))

    def slot(self, t_s: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(t_s, dtype=float) / self.dwell_s + 1e-9).astype(np.int64)

    def channel_index(self, t_s: np.ndarray) -> np.ndarray:
        """Index into ``channels_hz`` of the channel in use at ``t_s``."""
        return self.order[np.mod(self.slot(t_s), self.order.size)]

    def frequency_hz(self, t_s: np.ndarray) -> np.ndarray:
        return self.channels_hz[self.channel_index(t_s)]


def quantise_rssi(rssi_dbm: np.ndarray, step_db: float) -> np.ndarray:
    if step_db <= 0:
        return np.asarray(rssi_dbm, dtype=float)
    return np.round(np.asarray(rssi_dbm) / step_db) * step_db


def quantise_phase(phase_rad: np.ndarray, bits: int) -> np.ndarray:
    """To ``2**bits`` steps over 2 pi (Impinj: 0..4095), returned in radians in [0, 2 pi)."""
    n = 2 ** bits
    code = np.mod(np.round(np.mod(phase_rad, 2 * np.pi) / (2 * np.pi) * n), n)
    return code * (2 * np.pi / n)
