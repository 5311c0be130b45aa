"""The frame plan: COB-IDs, object indices, PDO layouts, scaling and bus load (CiA 301 / CiA 402).

This module is the one place that says what goes over the bus. The simulated drive, the host
streamer and the DBC generator all read it, so a change of layout is a change here.

Plain CiA 301/402 on purpose: after the SDO setup a real drive takes the same stream.
One node per axis (X = 1, Y = 2, Z = 3); positions travel in increments (16 microsteps: 80 per mm on
a GT2 20T belt, 400 per mm on a T8 screw).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import can

# ----------------------------------------------------------------------------------------------
# Nodes and COB-IDs (CiA 301 predefined connection set)

AXIS_NODES = (1, 2, 3)  # X, Y, Z

NMT_COB_ID = 0x000
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080  # + node
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
RPDO2_BASE = 0x300
SDO_TX_BASE = 0x580  # server (drive) -> client (host)
SDO_RX_BASE = 0x600  # client (host) -> server (drive)
HEARTBEAT_BASE = 0x700

COB_ID_INVALID = 0x80000000  # bit 31 of a PDO COB-ID: PDO does not exist / is not valid


def cob_id(base: int, node: int) -> int:
    return base + node


def node_of(can_id: int) -> int:
    return can_id & 0x7F


# NMT command specifiers and states (the heartbeat byte)
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82

NMT_STATE_BOOTUP = 0x00
NMT_STATE_STOPPED = 0x04
NMT_STATE_OPERATIONAL = 0x05
NMT_STATE_PRE_OPERATIONAL = 0x7F
NMT_STATE_NAMES = {
    NMT_STATE_BOOTUP: "INITIALISING",
    NMT_STATE_STOPPED: "STOPPED",
    NMT_STATE_OPERATIONAL: "OPERATIONAL",
    NMT_STATE_PRE_OPERATIONAL: "PRE-OPERATIONAL",
}

# ----------------------------------------------------------------------------------------------
# Object indices

OD_DEVICE_TYPE = 0x1000
OD_ERROR_REGISTER = 0x1001
OD_COB_ID_SYNC = 0x1005
OD_CYCLE_PERIOD = 0x1006  # communication cycle period, us
OD_DEVICE_NAME = 0x1008
OD_COB_ID_EMCY = 0x1014
OD_HEARTBEAT_TIME = 0x1017  # producer heartbeat time, ms
OD_IDENTITY = 0x1018
OD_RPDO_COMM = 0x1400  # + PDO number - 1
OD_RPDO_MAP = 0x1600
OD_TPDO_COMM = 0x1800
OD_TPDO_MAP = 0x1A00

OD_ABORT_CONNECTION = 0x6007  # abort connection option code: what a communication error does
OD_ERROR_CODE = 0x603F
OD_CONTROLWORD = 0x6040
OD_STATUSWORD = 0x6041
OD_QUICK_STOP_OPTION = 0x605A
OD_MODES_OF_OPERATION = 0x6060
OD_MODES_DISPLAY = 0x6061
OD_POSITION_DEMAND = 0x6062
OD_POSITION_ACTUAL = 0x6064
OD_FOLLOWING_ERROR_WINDOW = 0x6065  # increments
OD_FOLLOWING_ERROR_TIMEOUT = 0x6066  # ms
OD_VELOCITY_ACTUAL = 0x606C  # increments/s
OD_MOTOR_RATED_TORQUE = 0x6076  # mN m
OD_TORQUE_ACTUAL = 0x6077  # per mille of rated torque
OD_TARGET_POSITION = 0x607A
OD_QUICK_STOP_DECELERATION = 0x6085  # increments/s^2
OD_INTERPOLATION_PERIOD = 0x60C2  # sub1 value, sub2 index: period = value * 10^index s
OD_FOLLOWING_ERROR_ACTUAL = 0x60F4
OD_SUPPORTED_DRIVE_MODES = 0x6502

DEVICE_TYPE_CIA402 = 402  # low 16 bits of 0x1000
MODE_CSP = 8
SUPPORTED_MODE_CSP_BIT = 1 << 7  # 0x6502 bit 7

# ----------------------------------------------------------------------------------------------
# CiA 402 state machine

CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080  # acts on the rising edge of bit 7

SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 1 = quick stop NOT active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWING_TARGET = 1 << 12  # CSP: the drive follows the target
SW_FOLLOWING_ERROR = 1 << 13  # CSP: following error

# State name -> (statusword mask, value) as in design.md section 6 (and CiA 402 table 30).
STATE_MASKS = {
    "NOT READY TO SWITCH ON": (0x4F, 0x00),
    "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21),
    "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27),
    "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT REACTION ACTIVE": (0x4F, 0x0F),
    "FAULT": (0x4F, 0x08),
}


def state_of(statusword: int) -> str:
    for name, (mask, value) in STATE_MASKS.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


# ----------------------------------------------------------------------------------------------
# Emergency error codes (CiA 301 / CiA 402)

EMCY_ERROR_RESET = 0x0000
EMCY_GENERIC = 0x1000
EMCY_COMMUNICATION = 0x8100  # CiA 301: communication, generic (CANopenNode reports SYNC timeout so)
EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error
EMCY_PDO_LENGTH_EXCEEDED = 0x8220
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_FOLLOWING_ERROR = 0x8611  # CiA 402: positioning controller, following error
EMCY_STEP_LOSS = 0x7305  # CiA 402: incremental sensor / position sensor fault (lost steps)

ERR_REG_GENERIC = 0x01
ERR_REG_COMMUNICATION = 0x10
ERR_REG_PROFILE = 0x20

# ----------------------------------------------------------------------------------------------
# SDO abort codes (CiA 301 table 22)

SDO_ABORT_TOGGLE = 0x05030000
SDO_ABORT_TIMEOUT = 0x05040000
SDO_ABORT_COMMAND = 0x05040001  # client/server command specifier not valid or unknown
SDO_ABORT_UNSUPPORTED = 0x06010000
SDO_ABORT_WRITE_ONLY = 0x06010001  # attempt to read a write-only object
SDO_ABORT_READ_ONLY = 0x06010002  # attempt to write a read-only object
SDO_ABORT_NO_OBJECT = 0x06020000  # object does not exist in the object dictionary
SDO_ABORT_NOT_MAPPABLE = 0x06040041
SDO_ABORT_PDO_LENGTH = 0x06040042
SDO_ABORT_LENGTH = 0x06070010  # data type does not match, length of service parameter does not match
SDO_ABORT_LENGTH_HIGH = 0x06070012
SDO_ABORT_LENGTH_LOW = 0x06070013
SDO_ABORT_NO_SUBINDEX = 0x06090011
SDO_ABORT_VALUE_RANGE = 0x06090030
SDO_ABORT_GENERAL = 0x08000000
SDO_ABORT_DEVICE_STATE = 0x08000022  # cannot be stored because of the present device state

# ----------------------------------------------------------------------------------------------
# PDO layouts


@dataclass(frozen=True)
class MappedObject:
    index: int
    subindex: int
    bits: int
    signed: bool
    name: str  # signal name in the DBC

    @property
    def mapping(self) -> int:
        """The 32-bit mapping entry written to 0x16xx / 0x1Axx (index << 16 | sub << 8 | bits)."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


CONTROLWORD = MappedObject(OD_CONTROLWORD, 0, 16, False, "controlword")
STATUSWORD = MappedObject(OD_STATUSWORD, 0, 16, False, "statusword")
TARGET_POSITION = MappedObject(OD_TARGET_POSITION, 0, 32, True, "target_position")
POSITION_ACTUAL = MappedObject(OD_POSITION_ACTUAL, 0, 32, True, "position_actual")
VELOCITY_ACTUAL = MappedObject(OD_VELOCITY_ACTUAL, 0, 32, True, "velocity_actual")
TORQUE_ACTUAL = MappedObject(OD_TORQUE_ACTUAL, 0, 16, True, "torque_actual")


@dataclass(frozen=True)
class PdoLayout:
    name: str  # RPDO1, TPDO1, ...
    direction: str  # "rx" (host -> drive) or "tx" (drive -> host)
    number: int  # 1..4
    base: int  # COB-ID base
    transmission_type: int  # 1..240: every n-th SYNC
    objects: tuple[MappedObject, ...]

    @property
    def comm_index(self) -> int:
        return (OD_RPDO_COMM if self.direction == "rx" else OD_TPDO_COMM) + self.number - 1

    @property
    def map_index(self) -> int:
        return (OD_RPDO_MAP if self.direction == "rx" else OD_TPDO_MAP) + self.number - 1

    @property
    def dlc(self) -> int:
        return sum(o.bits for o in self.objects) // 8

    @property
    def struct_format(self) -> str:
        codes = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                 (32, False): "I", (32, True): "i"}
        return "<" + "".join(codes[(o.bits, o.signed)] for o in self.objects)

    def cob_id(self, node: int) -> int:
        return self.base + node


# The CSP layout of design.md section 6. TPDO2 goes every 10th SYNC (velocity, torque: for plots,
# not for the loop), which keeps the 2 ms cycle at 33-40 percent of a 1 Mbit/s bus.
RPDO1 = PdoLayout("RPDO1", "rx", 1, RPDO1_BASE, 1, (CONTROLWORD, TARGET_POSITION))
TPDO1 = PdoLayout("TPDO1", "tx", 1, TPDO1_BASE, 1, (STATUSWORD, POSITION_ACTUAL))
TPDO2 = PdoLayout("TPDO2", "tx", 2, TPDO2_BASE, 10, (VELOCITY_ACTUAL, TORQUE_ACTUAL))
CSP_PDOS = (RPDO1, TPDO1, TPDO2)

RPDO1_STRUCT = struct.Struct(RPDO1.struct_format)
TPDO1_STRUCT = struct.Struct(TPDO1.struct_format)
TPDO2_STRUCT = struct.Struct(TPDO2.struct_format)


def pack_rpdo1(controlword: int, target_position: int) -> bytes:
    return RPDO1_STRUCT.pack(controlword & 0xFFFF, target_position)


def unpack_rpdo1(data: bytes) -> tuple[int, int]:
    return RPDO1_STRUCT.unpack(data)


def pack_tpdo1(statusword: int, position_actual: int) -> bytes:
    return TPDO1_STRUCT.pack(statusword & 0xFFFF, position_actual)


def unpack_tpdo1(data: bytes) -> tuple[int, int]:
    return TPDO1_STRUCT.unpack(data)


def pack_tpdo2(velocity_actual: int, torque_actual: int) -> bytes:
    return TPDO2_STRUCT.pack(velocity_actual, torque_actual)


def unpack_tpdo2(data: bytes) -> tuple[int, int]:
    return TPDO2_STRUCT.unpack(data)


def pack_emcy(error_code: int, error_register: int, manufacturer: bytes = b"") -> bytes:
    return struct.pack("<HB", error_code, error_register) + manufacturer[:5].ljust(5, b"\0")


def unpack_emcy(data: bytes) -> tuple[int, int]:
    """(error code, error register) of an EMCY frame (a short frame reads as a generic error)."""
    if len(data) < 3:
        return EMCY_GENERIC, ERR_REG_GENERIC
    code, reg = struct.unpack_from("<HB", data)
    return code, reg


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (value u8, index i8) with value * 10^index = period_s: the coarsest exact unit
    (2 ms -> (2, -3), 0.5 ms -> (5, -4))."""
    for index in range(0, -7, -1):
        value = period_s / 10.0 ** index
        if value <= 255 and abs(value - round(value)) < 1e-6 * max(1.0, value):
            return int(round(value)), index
    for index in range(-6, 1):  # not exact: the nearest that fits in a byte
        value = round(period_s / 10.0 ** index)
        if 1 <= value <= 255:
            return int(value), index
    raise ValueError(f"interpolation period {period_s} s does not fit 0x60C2")


# ----------------------------------------------------------------------------------------------
# Scaling: mm <-> increments per axis


@dataclass(frozen=True)
class AxisScale:
    name: str
    node: int
    increments_per_mm: float

    def to_increments(self, mm: float) -> int:
        return int(round(mm * self.increments_per_mm))

    def to_mm(self, increments: float) -> float:
        return increments / self.increments_per_mm


def axis_scales(machine, nodes: tuple[int, ...] = AXIS_NODES) -> tuple[AxisScale, ...]:
    """One scale per axis, node i+1 for machine axis i (X, Y, Z)."""
    return tuple(AxisScale(a.name, n, float(a.increments_per_mm)) for a, n in zip(machine.axes, nodes))


# ----------------------------------------------------------------------------------------------
# Bus load (classical CAN, 11-bit identifiers)


def frame_bits(n_data: int, stuffed: bool = False) -> int:
    """Bits on the wire for one frame with n data bytes, interframe space included.

    Unstuffed: 47 + 8n (SOF, ID, RTR, IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, IFS).
    Worst-case stuffing: 34 + 8n + 13 + floor((33 + 8n) / 4): one stuff bit per 4 bits over the
    stuffed span (SOF to CRC: 34 + 8n bits, of which 33 + 8n can trigger stuffing).
    """
    if not 0 <= n_data <= 8:
        raise ValueError("classical CAN carries 0..8 data bytes")
    if stuffed:
        return 34 + 8 * n_data + 13 + (33 + 8 * n_data) // 4
    return 47 + 8 * n_data


@dataclass(frozen=True)
class BusLoad:
    bits_per_s_min: float
    bits_per_s_max: float
    frames_per_s: float
    bitrate: int

    @property
    def min(self) -> float:
        """Fraction of the bus without stuff bits."""
        return self.bits_per_s_min / self.bitrate

    @property
    def max(self) -> float:
        """Fraction of the bus with worst-case stuffing."""
        return self.bits_per_s_max / self.bitrate

    def as_dict(self) -> dict:
        return {"min": self.min, "max": self.max, "frames_per_s": self.frames_per_s,
                "bitrate": self.bitrate}


def bus_load(frames: list[tuple[int, float]], bitrate: int = 1_000_000) -> BusLoad:
    """Load of a traffic mix given as (data bytes, frames per second) pairs."""
    lo = sum(frame_bits(n) * rate for n, rate in frames)
    hi = sum(frame_bits(n, stuffed=True) * rate for n, rate in frames)
    return BusLoad(lo, hi, sum(rate for _, rate in frames), bitrate)


def csp_traffic(n_axes: int, period_s: float, pdos: tuple[PdoLayout, ...] = CSP_PDOS,
                heartbeat_ms: int = 0, sync_dlc: int = 0) -> list[tuple[int, float]]:
    """The cyclic traffic of the CSP layout: one SYNC per cycle, each PDO at its SYNC rate."""
    rate = 1.0 / period_s
    frames = [(sync_dlc, rate)]
    for p in pdos:
        frames.append((p.dlc, n_axes * rate / max(1, p.transmission_type)))
    if heartbeat_ms > 0:
        frames.append((1, n_axes * 1000.0 / heartbeat_ms))
    return frames


def csp_bus_load(n_axes: int = 3, period_s: float = 0.002, pdos: tuple[PdoLayout, ...] = CSP_PDOS,
                 heartbeat_ms: int = 0, bitrate: int = 1_000_000) -> BusLoad:
    return bus_load(csp_traffic(n_axes, period_s, pdos, heartbeat_ms), bitrate)


BUS_LOAD_LIMIT = 0.80  # a common ceiling for purely cyclic traffic

# ----------------------------------------------------------------------------------------------
# Frames


_new_object = object.__new__


class Frame(can.Message):
    """A classical data frame that is cheap to make and to copy. python-can's ``virtual`` bus
    deep-copies every frame for every receiver, and ``can.Message.__init__`` (keyword handling,
    checks) plus the generic ``deepcopy`` were the largest costs of a cycle in fast mode. A frame
    holds no nested objects, so a copy of its slots is a deep copy.

    The payload is immutable ``bytes`` (``can.Message`` makes a ``bytearray``): the struct-packed
    payload goes in as it is and every receiver's copy shares it, a copy and two allocations fewer
    per frame and receiver. ``bytes`` reads, compares, slices and logs as a ``bytearray`` does."""

    __slots__ = ()

    @classmethod
    def data_frame(cls, can_id: int, data: bytes = b"", timestamp: float = 0.0, channel=None,
                   is_rx: bool = True) -> "Frame":
        """An 11-bit data frame, its slots set directly (what ``can.Message(...)`` would set)."""
        f = _new_object(cls)
        f.timestamp = timestamp
        f.arbitration_id = can_id
        f.is_extended_id = False
        f.is_remote_frame = False
        f.is_error_frame = False
        f.channel = channel
        f.data = payload = bytes(data)
        f.dlc = len(payload)
        f.is_fd = False
        f.is_rx = is_rx
        f.bitrate_switch = False
        f.error_state_indicator = False
        return f

    def __deepcopy__(self, memo):
        f = _new_object(Frame)
        f.timestamp = self.timestamp
        f.arbitration_id = self.arbitration_id
        f.is_extended_id = self.is_extended_id
        f.is_remote_frame = self.is_remote_frame
        f.is_error_frame = self.is_error_frame
        f.channel = self.channel
        data = self.data  # bytes is immutable: shared (a bytearray put there by hand is copied)
        f.data = data if data.__class__ is bytes else bytearray(data)
        f.dlc = self.dlc
        f.is_fd = self.is_fd
        f.is_rx = self.is_rx
        f.bitrate_switch = self.bitrate_switch
        f.error_state_indicator = self.error_state_indicator
        return f


def frame(can_id: int, data: bytes = b"", **kw) -> can.Message:
    """A classical 11-bit data frame."""
    return Frame.data_frame(can_id, data, **kw)


# ----------------------------------------------------------------------------------------------
# The EDS shipped with the package


def eds_path() -> Path:
    """Path of the simulated drive's EDS (pcbgantry/can/pcbgantry_drive.eds)."""
    return Path(str(resources.files("pcbgantry.can").joinpath("pcbgantry_drive.eds")))
