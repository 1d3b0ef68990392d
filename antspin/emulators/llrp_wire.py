"""LLRP on the wire, as the emulator speaks it: message and parameter types, status codes,
Impinj's extensions and reader modes, and the binary encoding and decoding of messages,
TLV/TV parameters and LLRPStatus (EPCglobal LLRP 1.0.1 §15-16; sources in
docs/devices/llrp.md). `antspin.emulators.llrp` is the reader built on it: its session
state, the requests it answers and the reports it sends."""

from __future__ import annotations

import struct
from dataclasses import dataclass

IMPINJ = 25882        # Impinj's IANA Private Enterprise Number: its LLRP vendor identifier
LLRP_VERSION = 1      # LLRP 1.0.1 (what Octane speaks); version 2 is LLRP 1.1
LLRP_PORT = 5084      # IANA port of LLRP (LLRP 1.0.1 §18.2)

# ---------------------------------------------------------------- message types (§16.1)
GET_READER_CAPABILITIES, GET_READER_CONFIG, SET_READER_CONFIG = 1, 2, 3
CLOSE_CONNECTION_RESPONSE = 4
GET_READER_CAPABILITIES_RESPONSE, GET_READER_CONFIG_RESPONSE, SET_READER_CONFIG_RESPONSE = 11, 12, 13
CLOSE_CONNECTION = 14
ADD_ROSPEC, DELETE_ROSPEC, START_ROSPEC, STOP_ROSPEC, ENABLE_ROSPEC, DISABLE_ROSPEC, GET_ROSPECS = (
    20, 21, 22, 23, 24, 25, 26)
ADD_ACCESSSPEC, DELETE_ACCESSSPEC, ENABLE_ACCESSSPEC, DISABLE_ACCESSSPEC, GET_ACCESSSPECS = (
    40, 41, 42, 43, 44)
GET_REPORT, RO_ACCESS_REPORT, KEEPALIVE, READER_EVENT_NOTIFICATION = 60, 61, 62, 63
ENABLE_EVENTS_AND_REPORTS, KEEPALIVE_ACK, ERROR_MESSAGE, CUSTOM_MESSAGE = 64, 72, 100, 1023
RESPONSE_OF = {GET_READER_CAPABILITIES: 11, GET_READER_CONFIG: 12, SET_READER_CONFIG: 13,
               CLOSE_CONNECTION: 4, ADD_ROSPEC: 30, DELETE_ROSPEC: 31, START_ROSPEC: 32,
               STOP_ROSPEC: 33, ENABLE_ROSPEC: 34, DISABLE_ROSPEC: 35, GET_ROSPECS: 36,
               ADD_ACCESSSPEC: 50, DELETE_ACCESSSPEC: 51, ENABLE_ACCESSSPEC: 52,
               DISABLE_ACCESSSPEC: 53, GET_ACCESSSPECS: 54}
# Impinj custom messages (Octane LLRP): IMPINJ_ENABLE_EXTENSIONS and its response.
IMPINJ_ENABLE_EXTENSIONS, IMPINJ_ENABLE_EXTENSIONS_RESPONSE = 21, 22

# ---------------------------------------------------------------- parameter types (§16.2, §16.3)
P_ANTENNA_ID, P_FIRST_SEEN_UTC, P_FIRST_SEEN_UPTIME, P_LAST_SEEN_UTC, P_LAST_SEEN_UPTIME = 1, 2, 3, 4, 5
P_PEAK_RSSI, P_CHANNEL_INDEX, P_TAG_SEEN_COUNT, P_ROSPEC_ID, P_INVENTORY_PARAMETER_SPEC_ID = 6, 7, 8, 9, 10
P_C1G2_CRC, P_C1G2_PC, P_EPC_96, P_SPEC_INDEX, P_ACCESS_SPEC_ID = 11, 12, 13, 14, 16
P_UTC_TIMESTAMP, P_GENERAL_DEVICE_CAPABILITIES = 128, 137
P_RECEIVE_SENSITIVITY_ENTRY, P_PER_ANTENNA_AIR_PROTOCOL, P_GPIO_CAPABILITIES = 139, 140, 141
P_LLRP_CAPABILITIES, P_REGULATORY_CAPABILITIES, P_UHF_BAND_CAPABILITIES = 142, 143, 144
P_TRANSMIT_POWER_ENTRY, P_FREQUENCY_INFORMATION, P_FREQUENCY_HOP_TABLE = 145, 146, 147
P_FIXED_FREQUENCY_TABLE = 148
P_ROSPEC, P_RO_BOUNDARY_SPEC, P_ROSPEC_START_TRIGGER, P_PERIODIC_TRIGGER_VALUE = 177, 178, 179, 180
P_GPI_TRIGGER_VALUE, P_ROSPEC_STOP_TRIGGER, P_AISPEC, P_AISPEC_STOP_TRIGGER = 181, 182, 183, 184
P_TAG_OBSERVATION_TRIGGER, P_INVENTORY_PARAMETER_SPEC, P_RF_SURVEY_SPEC = 185, 186, 187
P_LLRP_CONFIGURATION_STATE, P_IDENTIFICATION, P_GPO_WRITE_DATA, P_KEEPALIVE_SPEC = 217, 218, 219, 220
P_ANTENNA_PROPERTIES, P_ANTENNA_CONFIGURATION, P_RF_RECEIVER, P_RF_TRANSMITTER = 221, 222, 223, 224
P_GPI_PORT_CURRENT_STATE, P_EVENTS_AND_REPORTS = 225, 226
P_RO_REPORT_SPEC, P_TAG_REPORT_CONTENT_SELECTOR, P_ACCESS_REPORT_SPEC = 237, 238, 239
P_TAG_REPORT_DATA, P_EPC_DATA = 240, 241
P_READER_EVENT_NOTIFICATION_SPEC, P_EVENT_NOTIFICATION_STATE = 244, 245
P_READER_EVENT_NOTIFICATION_DATA, P_ROSPEC_EVENT = 246, 249
P_CONNECTION_ATTEMPT_EVENT, P_CONNECTION_CLOSE_EVENT = 256, 257
P_LLRP_STATUS = 287
P_C1G2_LLRP_CAPABILITIES, P_C1G2_UHF_RF_MODE_TABLE, P_C1G2_UHF_RF_MODE_ENTRY = 327, 328, 329
P_C1G2_INVENTORY_COMMAND, P_C1G2_FILTER, P_C1G2_RF_CONTROL, P_C1G2_SINGULATION_CONTROL = 330, 331, 335, 336
P_C1G2_EPC_MEMORY_SELECTOR = 348
P_CUSTOM = 1023
# Impinj custom parameter subtypes (Octane LLRP).
IMPINJ_REQUESTED_DATA, IMPINJ_INVENTORY_SEARCH_MODE, IMPINJ_DETAILED_VERSION = 21, 23, 29
IMPINJ_TAG_REPORT_CONTENT_SELECTOR = 50
IMPINJ_ENABLE_SERIALIZED_TID, IMPINJ_ENABLE_RF_PHASE_ANGLE, IMPINJ_ENABLE_PEAK_RSSI = 51, 52, 53
IMPINJ_RF_PHASE_ANGLE, IMPINJ_PEAK_RSSI = 56, 57
IMPINJ_ENABLE_RF_DOPPLER_FREQUENCY, IMPINJ_RF_DOPPLER_FREQUENCY = 67, 68

# Body sizes of the TV-encoded parameters (§16.2.7.3: types 1-127, the type in the low 7 bits
# of the first byte, whose top bit is set; no length field).
TV_SIZES = {1: 2, 2: 8, 3: 8, 4: 8, 5: 8, 6: 1, 7: 2, 8: 2, 9: 4, 10: 2, 11: 2, 12: 2, 13: 12,
            14: 2, 15: 2, 16: 4, 17: 2, 18: 4, 19: 2, 20: 2}

# ---------------------------------------------------------------- LLRPStatus codes (§16.2.8.1)
SUCCESS = 0
M_PARAMETER_ERROR, M_FIELD_ERROR, M_UNEXPECTED_PARAMETER, M_MISSING_PARAMETER = 100, 101, 102, 103
M_UNKNOWN_PARAMETER, M_UNSUPPORTED_MESSAGE, M_UNSUPPORTED_VERSION = 107, 109, 110
M_UNSUPPORTED_PARAMETER = 111
A_INVALID, A_OUT_OF_RANGE, R_DEVICE_ERROR = 300, 301, 401

# ConnectionAttemptEvent status (§16.2.7.6.10)
CONNECTION_SUCCESS, CONNECTION_FAILED_CLIENT_EXISTS, ANOTHER_CONNECTION_ATTEMPTED = 0, 2, 4

# TagReportContentSelector flag bits (§16.2.7.1), most significant first.
SEL_ROSPEC_ID, SEL_SPEC_INDEX, SEL_INVENTORY_PARAMETER_SPEC_ID = 1 << 15, 1 << 14, 1 << 13
SEL_ANTENNA_ID, SEL_CHANNEL_INDEX, SEL_PEAK_RSSI = 1 << 12, 1 << 11, 1 << 10
SEL_FIRST_SEEN, SEL_LAST_SEEN, SEL_TAG_SEEN_COUNT, SEL_ACCESS_SPEC_ID = 1 << 9, 1 << 8, 1 << 7, 1 << 6

# ImpinjInventorySearchMode values (Octane LLRP): reader selected, single target, dual
# target, single target with suppression, single target reset, dual target with B-to-A select.
IMPINJ_SEARCH_MODES = (0, 1, 2, 3, 5, 6)

# The Speedway R420's transmit power range: 10.00 to 32.50 dBm in 0.25 dB steps (Impinj
# Speedway Revolution datasheet; LLRP carries dBm x 100, §16.2.3.4.1.1).
R420_POWER_TABLE_DBM = tuple(10.0 + 0.25 * k for k in range(91))


@dataclass(frozen=True)
class RFMode:
    """One entry of the C1G2 UHF RF mode table (§16.3.1.1.3)."""

    mode_id: int
    dr_64_3: bool       # divide ratio 64/3 (else 8)
    m: int              # 0 FM0, 1 Miller-2, 2 Miller-4, 3 Miller-8
    modulation: int     # 0 PR-ASK, 1 SSB-ASK, 2 DSB-ASK
    spectral_mask: int  # 0 unknown, 1 single, 2 multi, 3 dense interrogator
    bdr_bps: int
    pie_x1000: int
    tari_ns: tuple[int, int, int]  # min, max, step


# Indicative values of the Impinj mode numbering (0 max throughput, 1 hybrid, 2 and 3 dense
# reader M4 / M8, 4 max Miller, 1000+ the Autoset modes); their link parameters are round
# numbers, not read off a real R420 (the physics does not use them).
IMPINJ_MODES = (
    RFMode(0, True, 0, 2, 1, 640_000, 1500, (6250, 6250, 0)),
    RFMode(1, True, 1, 2, 1, 160_000, 1500, (6250, 6250, 0)),
    RFMode(2, True, 2, 0, 3, 62_500, 2000, (20000, 20000, 0)),
    RFMode(3, True, 3, 0, 3, 31_250, 2000, (20000, 20000, 0)),
    RFMode(4, True, 2, 0, 2, 75_000, 1500, (12500, 12500, 0)),
    RFMode(1000, True, 2, 0, 3, 62_500, 2000, (6250, 25000, 6250)),
    RFMode(1002, True, 2, 0, 3, 62_500, 2000, (6250, 25000, 6250)),
)


class LlrpError(Exception):
    """A request the emulated reader refuses: ``status`` and the ErrorDescription."""

    def __init__(self, status: int, text: str):
        super().__init__(text)
        self.status = status
        self.text = text


# ---------------------------------------------------------------- encoding (§15, §16)
HEADER = struct.Struct(">HII")  # 3 reserved bits, 3-bit version, 10-bit type; length; ID


def encode_message(mtype: int, msg_id: int, body: bytes = b"", version: int = LLRP_VERSION) -> bytes:
    """One LLRP message: the 10-byte header (length counts the header) and its body."""
    return HEADER.pack(((version & 0x7) << 10) | (mtype & 0x3FF), HEADER.size + len(body),
                        msg_id & 0xFFFFFFFF) + body


def encode_custom_message(msg_id: int, subtype: int, body: bytes = b"", vendor: int = IMPINJ) -> bytes:
    """CUSTOM_MESSAGE (§16.1.42): vendor identifier (u32), message subtype (u8), payload."""
    return encode_message(CUSTOM_MESSAGE, msg_id, struct.pack(">IB", vendor, subtype) + body)


def tlv(ptype: int, body: bytes = b"") -> bytes:
    """A TLV parameter: 6 reserved bits and a 10-bit type, u16 length (counts the header)."""
    return struct.pack(">HH", ptype & 0x3FF, 4 + len(body)) + body


def custom(subtype: int, body: bytes = b"", vendor: int = IMPINJ) -> bytes:
    """A Custom parameter (§16.2.9.1): TLV type 1023, vendor (u32), subtype (u32), data."""
    return tlv(P_CUSTOM, struct.pack(">II", vendor, subtype) + body)


def tv(ptype: int, fmt: str, value) -> bytes:
    """A TV parameter: one byte, top bit set and the 7-bit type, then the fixed-size value."""
    return struct.pack(">B" + fmt, 0x80 | ptype, value)


def utf8v(text: str) -> bytes:
    """An LLRP utf8v field: u16 byte count and the UTF-8 bytes."""
    data = text.encode("utf-8")
    return struct.pack(">H", len(data)) + data


def llrp_status(code: int = SUCCESS, text: str = "") -> bytes:
    return tlv(P_LLRP_STATUS, struct.pack(">H", code) + utf8v(text))


# ---------------------------------------------------------------- decoding
@dataclass
class Param:
    """A decoded parameter: TV or TLV type, its body (after vendor/subtype for Custom)."""

    type: int
    body: bytes
    vendor: int = 0
    subtype: int = 0
    raw: bytes = b""

    @property
    def impinj(self) -> bool:
        return self.type == P_CUSTOM and self.vendor == IMPINJ


def decode_params(data: bytes) -> list[Param]:
    """The parameters that fill ``data`` back to back; raises `LlrpError` if one is cut short."""
    out: list[Param] = []
    i = 0
    while i < len(data):
        first = data[i]
        if first & 0x80:
            ptype = first & 0x7F
            size = TV_SIZES.get(ptype)
            if size is None:
                raise LlrpError(M_UNKNOWN_PARAMETER, f"unknown TV parameter type {ptype}")
            if i + 1 + size > len(data):
                raise LlrpError(M_PARAMETER_ERROR, f"TV parameter {ptype} cut short")
            out.append(Param(ptype, data[i + 1:i + 1 + size], raw=data[i:i + 1 + size]))
            i += 1 + size
            continue
        if i + 4 > len(data):
            raise LlrpError(M_PARAMETER_ERROR, f"{len(data) - i} stray bytes after the last parameter")
        ptype, length = struct.unpack_from(">HH", data, i)
        ptype &= 0x3FF
        if length < 4 or i + length > len(data):
            raise LlrpError(M_PARAMETER_ERROR, f"parameter type {ptype} claims {length} bytes, "
                            f"{len(data) - i} are left")
        body = data[i + 4:i + length]
        if ptype == P_CUSTOM:
            if len(body) < 8:
                raise LlrpError(M_PARAMETER_ERROR, "Custom parameter without vendor and subtype")
            vendor, subtype = struct.unpack_from(">II", body)
            out.append(Param(ptype, body[8:], vendor, subtype, data[i:i + length]))
        else:
            out.append(Param(ptype, body, raw=data[i:i + length]))
        i += length
    return out


def unpack(fmt: str, body: bytes, what: str) -> tuple[tuple, bytes]:
    """Fixed fields at the start of ``body`` and what follows them."""
    size = struct.calcsize(fmt)
    if len(body) < size:
        raise LlrpError(M_FIELD_ERROR, f"{what}: {len(body)} bytes where {size} were expected")
    return struct.unpack_from(fmt, body), body[size:]


def find_param(params: list[Param], ptype: int, what: str, required: bool = True) -> Param | None:
    found = [p for p in params if p.type == ptype]
    if len(found) > 1:
        raise LlrpError(M_PARAMETER_ERROR, f"{what}: more than one parameter of type {ptype}")
    if not found and required:
        raise LlrpError(M_MISSING_PARAMETER, f"{what}: missing parameter of type {ptype}")
    return found[0] if found else None


def check_custom(params: list[Param], extensions: bool, what: str, known: tuple[int, ...] = ()) -> None:
    for p in params:
        if p.type != P_CUSTOM:
            continue
        if p.vendor != IMPINJ:
            raise LlrpError(M_UNSUPPORTED_PARAMETER, f"{what}: custom parameter of unknown vendor {p.vendor}")
        if not extensions:
            raise LlrpError(M_UNSUPPORTED_PARAMETER, f"{what}: Impinj custom parameter {p.subtype} "
                            f"before IMPINJ_ENABLE_EXTENSIONS")
        if known and p.subtype not in known:
            raise LlrpError(M_UNSUPPORTED_PARAMETER, f"{what}: Impinj parameter {p.subtype} is not emulated")


def gen2_crc16(data: bytes) -> int:
    """The EPC Gen2 CRC-16 (ISO/IEC 13239: polynomial 0x1021, preset 0xFFFF, complemented)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc ^ 0xFFFF
