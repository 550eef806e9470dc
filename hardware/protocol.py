"""The rig's wire protocol: frames, CRC and messages (specified in ``docs/hardware-protocol.md``).

A frame is ``0xAA 0x55 | type | seq | len | payload | crc``: ``type``, ``seq`` and ``len`` are one byte
each, ``payload`` is ``len`` bytes (at most ``MAX_PAYLOAD``), and ``crc`` is the CRC-16/CCITT-FALSE
(polynomial 0x1021, initial value 0xFFFF, no reflection, no final xor) of ``type | seq | len | payload``,
sent little-endian like every multi-byte field. Requests have types 0x01-0x06; a reply has the top bit
set and echoes the sequence number of the request it answers.
"""

from __future__ import annotations

import binascii
import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

from hardware.errors import RigProtocolError

PROTOCOL_VERSION = 1
SYNC = b"\xaa\x55"
HEADER_SIZE = 5  # sync (2), type, seq, len
CRC_SIZE = 2
MAX_PAYLOAD = 64
MAX_FIRMWARE_ID = 32  # bytes of UTF-8
TIMESTAMP_MODULUS = 2**32  # the device's microsecond clock wraps every 71.6 minutes


class MessageType(enum.IntEnum):
    HELLO = 0x01
    COMMAND = 0x02
    RESET = 0x03
    ESTOP = 0x04
    CLEAR = 0x05
    PING = 0x06
    HELLO_ACK = 0x81
    STATE = 0x82
    NACK = 0xFF


REPLY_BIT = 0x80


class StateFlag(enum.IntFlag):
    """Bits of a STATE's ``flags``; bits 5-7 are reserved and sent as 0."""

    NONE = 0
    WATCHDOG_TRIPPED = 0x01  # the watchdog zeroed the current; sticky until CLEAR, RESET or HELLO
    CLAMPED = 0x02  # the COMMAND this STATE answers asked for more than the maximum current
    ESTOP_LATCHED = 0x04  # no motion until CLEAR
    FAULT = 0x08  # a device fault (driver, sensor, temperature); latched until CLEAR
    RESETTING = 0x10  # a RESET is in progress; COMMANDs are refused with NACK BUSY


class Capability(enum.IntFlag):
    """Bits of HELLO_ACK's ``capabilities``."""

    NONE = 0
    RESET = 0x01  # the device implements RESET (else it answers NACK UNKNOWN_TYPE)
    LOCKSTEP = 0x02  # physics advances one control step per COMMAND (an emulator, never a real rig)


class NackCode(enum.IntEnum):
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VALUE = 3  # a non-finite current; the device sets the current to 0
    BUSY = 4  # a RESET is in progress


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``: ``crc16(b"123456789") == 0x29B1``.

    ``binascii.crc_hqx`` is that CRC (poly 0x1021, MSB first) with the initial value passed in.
    """
    return binascii.crc_hqx(data, 0xFFFF)


class Frame(NamedTuple):
    """A frame whose CRC checked out; ``payload`` is not yet decoded."""

    type: int
    seq: int
    payload: bytes


def encode_frame(message_type: int, seq: int, payload: bytes = b"") -> bytes:
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"seq must be in [0, 255], got {seq}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the maximum of {MAX_PAYLOAD}")
    body = bytes((message_type, seq, len(payload))) + payload
    return SYNC + body + crc16(body).to_bytes(CRC_SIZE, "little")


def is_reply(message_type: int) -> bool:
    return bool(message_type & REPLY_BIT)


def type_name(message_type: int) -> str:
    try:
        return MessageType(message_type).name
    except ValueError:
        return f"0x{message_type:02X}"


def _unpack(fmt: str, frame_type: int, payload: bytes) -> tuple:
    try:
        return struct.unpack(fmt, payload)
    except struct.error as error:
        size = struct.calcsize(fmt)
        raise RigProtocolError(
            f"{type_name(frame_type)} payload must be {size} bytes, got {len(payload)}"
        ) from error


@dataclass(frozen=True)
class Hello:
    """host -> device: open a session; the device answers HELLO_ACK whatever the version."""

    TYPE: ClassVar[MessageType] = MessageType.HELLO
    version: int = PROTOCOL_VERSION

    def pack(self) -> bytes:
        return struct.pack("<H", self.version)

    @classmethod
    def unpack(cls, payload: bytes) -> Hello:
        return cls(*_unpack("<H", cls.TYPE, payload))


@dataclass(frozen=True)
class HelloAck:
    """device -> host: what the device is and what it allows."""

    TYPE: ClassVar[MessageType] = MessageType.HELLO_ACK
    FIXED: ClassVar[str] = "<HBHdd"
    version: int
    capabilities: Capability
    watchdog_ms: int
    max_current: float  # A: the device clamps every COMMAND to +-max_current
    control_rate_hz: float  # the device's control (sampling) rate
    firmware_id: str

    def pack(self) -> bytes:
        firmware_id = self.firmware_id.encode("utf-8")
        if len(firmware_id) > MAX_FIRMWARE_ID:
            raise ValueError(
                f"firmware id must be at most {MAX_FIRMWARE_ID} bytes of UTF-8, got {firmware_id!r}"
            )
        fixed = struct.pack(
            self.FIXED,
            self.version,
            int(self.capabilities),
            self.watchdog_ms,
            self.max_current,
            self.control_rate_hz,
        )
        return fixed + firmware_id

    @classmethod
    def unpack(cls, payload: bytes) -> HelloAck:
        size = struct.calcsize(cls.FIXED)
        if not size <= len(payload) <= size + MAX_FIRMWARE_ID:
            raise RigProtocolError(
                f"HELLO_ACK payload must be {size} to {size + MAX_FIRMWARE_ID} bytes, got {len(payload)}"
            )
        version, capabilities, watchdog_ms, max_current, rate = struct.unpack(cls.FIXED, payload[:size])
        if not (math.isfinite(max_current) and max_current > 0 and math.isfinite(rate) and rate > 0):
            raise RigProtocolError(
                f"HELLO_ACK has max current {max_current} A and control rate {rate} Hz; both must be > 0"
            )
        firmware_id = payload[size:].decode("utf-8", errors="replace")
        return cls(version, Capability(capabilities), watchdog_ms, max_current, rate, firmware_id)


@dataclass(frozen=True)
class Command:
    """host -> device: the motor current to apply from now on, A."""

    TYPE: ClassVar[MessageType] = MessageType.COMMAND
    current: float

    def pack(self) -> bytes:
        return struct.pack("<d", self.current)

    @classmethod
    def unpack(cls, payload: bytes) -> Command:
        return cls(*_unpack("<d", cls.TYPE, payload))


@dataclass(frozen=True)
class State:
    """device -> host: the answer to COMMAND, RESET, ESTOP, CLEAR and PING."""

    TYPE: ClassVar[MessageType] = MessageType.STATE
    angle: float  # rad, unwrapped, from the horizontal (1.5*pi hangs down)
    velocity: float  # rad/s
    current: float  # measured motor current, A
    timestamp_us: int  # device clock at the measurement, microseconds modulo 2**32
    flags: StateFlag

    def pack(self) -> bytes:
        return struct.pack(
            "<dddIB", self.angle, self.velocity, self.current, self.timestamp_us, int(self.flags)
        )

    @classmethod
    def unpack(cls, payload: bytes) -> State:
        angle, velocity, current, timestamp_us, flags = _unpack("<dddIB", cls.TYPE, payload)
        return cls(angle, velocity, current, timestamp_us, StateFlag(flags & 0x1F))


@dataclass(frozen=True)
class Nack:
    """device -> host: the request (its type echoed) was refused."""

    TYPE: ClassVar[MessageType] = MessageType.NACK
    code: int
    request_type: int

    def pack(self) -> bytes:
        return struct.pack("<BB", self.code, self.request_type)

    @classmethod
    def unpack(cls, payload: bytes) -> Nack:
        return cls(*_unpack("<BB", cls.TYPE, payload))

    def describe(self) -> str:
        try:
            reason = NackCode(self.code).name
        except ValueError:
            reason = f"code {self.code}"
        return f"the device refused {type_name(self.request_type)}: {reason}"


@dataclass(frozen=True)
class _Empty:
    """A request without payload."""

    TYPE: ClassVar[MessageType]

    def pack(self) -> bytes:
        return b""

    @classmethod
    def unpack(cls, payload: bytes) -> _Empty:
        if payload:
            raise RigProtocolError(f"{cls.TYPE.name} has no payload, got {len(payload)} bytes")
        return cls()


@dataclass(frozen=True)
class Reset(_Empty):
    """host -> device: bring the pendulum back to hanging at rest."""

    TYPE: ClassVar[MessageType] = MessageType.RESET


@dataclass(frozen=True)
class EStop(_Empty):
    """host -> device: zero the current and latch the e-stop."""

    TYPE: ClassVar[MessageType] = MessageType.ESTOP


@dataclass(frozen=True)
class Clear(_Empty):
    """host -> device: release the e-stop and clear the latched flags."""

    TYPE: ClassVar[MessageType] = MessageType.CLEAR


@dataclass(frozen=True)
class Ping(_Empty):
    """host -> device: report the state; changes nothing and does not feed the watchdog."""

    TYPE: ClassVar[MessageType] = MessageType.PING


Message = Hello | HelloAck | Command | State | Nack | Reset | EStop | Clear | Ping
MESSAGE_CLASSES: dict[int, type] = {
    cls.TYPE: cls for cls in (Hello, HelloAck, Command, State, Nack, Reset, EStop, Clear, Ping)
}


def encode(message: Message, seq: int) -> bytes:
    return encode_frame(message.TYPE, seq, message.pack())


def decode(frame: Frame) -> Message:
    """The message in ``frame``; ``RigProtocolError`` for an unknown type or a malformed payload."""
    cls = MESSAGE_CLASSES.get(frame.type)
    if cls is None:
        raise RigProtocolError(f"unknown message type 0x{frame.type:02X}")
    return cls.unpack(frame.payload)
