"""The data-ferrying protocol's frames (Table 4.2) and its six message types (Table 4.3).

A frame on the wire::

    +-----------+-----------+------+-----------------+----------+
    | start (2) | length (2)| type | data (length-1) | checksum |
    +-----------+-----------+------+-----------------+----------+

- start delimiter: the two bytes :data:`START` (``0x55 0xAA``; neither needs XBee API escaping);
- length: big-endian count of the bytes of type + data (as XBee counts its frame data);
- type: one of :class:`MessageType`;
- checksum: XBee's, ``0xFF`` minus the low byte of the sum of type and data bytes, so that the sum of
  type, data and checksum ends in ``0xFF``.

The sum checksum detects every change of a single byte; a change of the length (or a byte inserted
or removed) is caught because a frame must fill its packet exactly (:func:`decode_frame`), or, on a
byte stream, by the checksum over the span the length names. Errors of several bytes can cancel in a
sum: the radio's own 16-bit CRC drops those before they reach us, and the CRC32 of the whole file in
:class:`StartTransfer` verifies every completed file end to end.

All multi-byte fields are big-endian. Message data (``>`` = big-endian, ``H`` u16, ``I`` u32):

========================  ====  ==============================================================
message                   type  data
========================  ====  ==============================================================
:class:`StartTransfer`    0x01  transfer_id H, size I, chunk_bytes H, crc32 I
:class:`SendData`         0x02  transfer_id H, seq H, seq_len H, chunk (the rest)
:class:`EndTransfer`      0x04  transfer_id H, status B
:class:`PingPayloads`     0x05  ping_id H
:class:`SendAcks`         0x06  transfer_id H, base H, bitmap (the rest; bit i of byte i // 8,
                                least significant first, acknowledges seq base + i)
:class:`AckPing`          0x07  ping_id H, sensor_id H, pending_bytes I
========================  ====  ==============================================================

``seq_len`` (the sequence length) is the number of chunks of the file, ``ceil(size / chunk_bytes)``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

START = b"\x55\xaa"
"""The two-byte start delimiter of every frame."""
HEADER_BYTES = 5
"""Start delimiter, length and type."""
OVERHEAD_BYTES = HEADER_BYTES + 1
"""Bytes a frame adds around its message data (header and checksum)."""
MAX_FRAME_DATA = 0xFFFF
"""Largest type + data a length field can count."""

CHUNK_BYTES_900HP = 256
"""Chunk size of the field test (XBee-PRO 900HP)."""
CHUNK_BYTES_SMALL = 73
"""A chunk that fits the smallest payloads of other XBee firmwares (about 73–100 bytes)."""

_SEND_DATA_HEAD = struct.Struct(">HHH")
SEND_DATA_OVERHEAD = OVERHEAD_BYTES + _SEND_DATA_HEAD.size
"""Bytes of a :class:`SendData` frame that are not chunk (12)."""


def chunk_bytes_for_payload(max_rf_payload: int) -> int:
    """The largest chunk whose Send_Data frame fits one radio packet of ``max_rf_payload`` bytes (the
    firmware's ``NP``): a 256-byte payload carries 244-byte chunks, a 256-byte chunk needs 268 bytes."""
    if max_rf_payload <= SEND_DATA_OVERHEAD:
        raise ValueError(f"a {max_rf_payload}-byte payload cannot carry a Send_Data frame ({SEND_DATA_OVERHEAD} bytes of header)")
    return max_rf_payload - SEND_DATA_OVERHEAD


class FrameError(ValueError):
    """A frame did not decode: truncated, bad delimiter, length or checksum, unknown type or bad data."""


class MessageType(IntEnum):
    """Table 4.3's message types."""

    START_TRANSFER = 0x01
    SEND_DATA = 0x02
    END_TRANSFER = 0x04
    PING_PAYLOADS = 0x05
    SEND_ACKS = 0x06
    ACK_PING = 0x07


class EndStatus(IntEnum):
    """Why a transfer ended."""

    COMPLETE = 0
    """The receiver holds every chunk and the file's CRC32 matched."""
    CRC_MISMATCH = 1
    """Every chunk arrived but the file's CRC32 did not match: the receiver discarded it."""


def as_bytes(buf) -> bytes:
    """``buf`` as bytes if it is bytes-like (bytes, bytearray, memoryview), else FrameError."""
    if isinstance(buf, bytes):
        return buf
    if isinstance(buf, bytearray | memoryview):
        return bytes(buf)
    raise FrameError(f"expected bytes, got {type(buf).__name__}")


def _u16(name: str, v: int) -> None:
    if not 0 <= v <= 0xFFFF:
        raise FrameError(f"{name} {v} does not fit 16 bits")


def _u32(name: str, v: int) -> None:
    if not 0 <= v <= 0xFFFFFFFF:
        raise FrameError(f"{name} {v} does not fit 32 bits")


@dataclass(frozen=True)
class StartTransfer:
    """Sensor → UAV: announce (or resume) a file: its id, size, chunk size and CRC32."""

    transfer_id: int
    size: int
    chunk_bytes: int
    crc32: int

    TYPE = MessageType.START_TRANSFER
    _S = struct.Struct(">HIHI")

    @property
    def seq_len(self) -> int:
        """The file's number of chunks."""
        return -(-self.size // self.chunk_bytes)

    def pack(self) -> bytes:
        _u16("transfer_id", self.transfer_id)
        _u32("size", self.size)
        _u32("crc32", self.crc32)
        if not 1 <= self.chunk_bytes <= 0xFFFF:
            raise FrameError(f"chunk_bytes {self.chunk_bytes} not in 1..65535")
        if self.seq_len > 0xFFFF:
            raise FrameError(f"{self.seq_len} chunks do not fit a 16-bit sequence number")
        return self._S.pack(self.transfer_id, self.size, self.chunk_bytes, self.crc32)

    @classmethod
    def unpack(cls, data: bytes) -> StartTransfer:
        data = as_bytes(data)
        if len(data) != cls._S.size:
            raise FrameError(f"Start_Transfer data is {len(data)} bytes, expected {cls._S.size}")
        tid, size, chunk, crc = cls._S.unpack(data)
        if chunk == 0:
            raise FrameError("Start_Transfer with chunk_bytes 0")
        msg = cls(tid, size, chunk, crc)
        if msg.seq_len > 0xFFFF:
            raise FrameError(f"Start_Transfer of {msg.seq_len} chunks")
        return msg


@dataclass(frozen=True)
class SendData:
    """Sensor → UAV: chunk ``seq`` (0-based) of ``seq_len`` chunks of a transfer."""

    transfer_id: int
    seq: int
    seq_len: int
    chunk: bytes

    TYPE = MessageType.SEND_DATA

    def pack(self) -> bytes:
        _u16("transfer_id", self.transfer_id)
        _u16("seq_len", self.seq_len)
        if not 0 <= self.seq < self.seq_len:
            raise FrameError(f"seq {self.seq} not in 0..{self.seq_len - 1}")
        return _SEND_DATA_HEAD.pack(self.transfer_id, self.seq, self.seq_len) + bytes(self.chunk)

    @classmethod
    def unpack(cls, data: bytes) -> SendData:
        data = as_bytes(data)
        if len(data) <= _SEND_DATA_HEAD.size:
            raise FrameError(f"Send_Data data is {len(data)} bytes: no chunk")
        tid, seq, seq_len = _SEND_DATA_HEAD.unpack_from(data)
        if seq >= seq_len:
            raise FrameError(f"Send_Data seq {seq} not below its sequence length {seq_len}")
        return cls(tid, seq, seq_len, bytes(data[_SEND_DATA_HEAD.size:]))


@dataclass(frozen=True)
class EndTransfer:
    """UAV → sensor: the transfer is over (:class:`EndStatus`)."""

    transfer_id: int
    status: EndStatus = EndStatus.COMPLETE

    TYPE = MessageType.END_TRANSFER
    _S = struct.Struct(">HB")

    def pack(self) -> bytes:
        _u16("transfer_id", self.transfer_id)
        return self._S.pack(self.transfer_id, int(self.status))

    @classmethod
    def unpack(cls, data: bytes) -> EndTransfer:
        data = as_bytes(data)
        if len(data) != cls._S.size:
            raise FrameError(f"End_Transfer data is {len(data)} bytes, expected {cls._S.size}")
        tid, status = cls._S.unpack(data)
        try:
            return cls(tid, EndStatus(status))
        except ValueError:
            raise FrameError(f"End_Transfer with unknown status {status}") from None


@dataclass(frozen=True)
class PingPayloads:
    """UAV → any sensor in range: who has data?"""

    ping_id: int

    TYPE = MessageType.PING_PAYLOADS
    _S = struct.Struct(">H")

    def pack(self) -> bytes:
        _u16("ping_id", self.ping_id)
        return self._S.pack(self.ping_id)

    @classmethod
    def unpack(cls, data: bytes) -> PingPayloads:
        data = as_bytes(data)
        if len(data) != cls._S.size:
            raise FrameError(f"Ping_Payloads data is {len(data)} bytes, expected {cls._S.size}")
        return cls(*cls._S.unpack(data))


@dataclass(frozen=True)
class SendAcks:
    """UAV → sensor: every seq below ``base`` arrived, and seq ``base + i`` if bit i of ``bitmap`` is set."""

    transfer_id: int
    base: int
    bitmap: bytes = b""

    TYPE = MessageType.SEND_ACKS
    _S = struct.Struct(">HH")

    def pack(self) -> bytes:
        _u16("transfer_id", self.transfer_id)
        _u16("base", self.base)
        return self._S.pack(self.transfer_id, self.base) + bytes(self.bitmap)

    @classmethod
    def unpack(cls, data: bytes) -> SendAcks:
        data = as_bytes(data)
        if len(data) < cls._S.size:
            raise FrameError(f"Send_Acks data is {len(data)} bytes, expected at least {cls._S.size}")
        tid, base = cls._S.unpack_from(data)
        return cls(tid, base, bytes(data[cls._S.size:]))

    def acked(self) -> list[int]:
        """Every seq this message acknowledges beyond ``base`` (those below it are implied)."""
        return [self.base + 8 * i + b for i, byte in enumerate(self.bitmap) for b in range(8) if byte >> b & 1]

    @classmethod
    def from_received(cls, transfer_id: int, received: bytearray | list[bool], max_bitmap_bytes: int) -> SendAcks:
        """The acks of a transfer whose chunk ``i`` arrived iff ``received[i]``."""
        n = len(received)
        if isinstance(received, bytearray):  # the receiver's own table: found in C, not chunk by chunk
            base = received.find(0)
            base = n if base < 0 else base
            last = received.rfind(1, base)
            last = base - 1 if last < 0 else last
        else:
            base = next((i for i in range(n) if not received[i]), n)
            last = max((i for i in range(base, n) if received[i]), default=base - 1)
        nbytes = min(max_bitmap_bytes, max(0, -(-(last - base + 1) // 8)))
        bm = bytearray(nbytes)
        for i in range(base, min(n, base + 8 * nbytes)):
            if received[i]:
                bm[(i - base) // 8] |= 1 << ((i - base) % 8)
        return cls(transfer_id, base, bytes(bm))


@dataclass(frozen=True)
class AckPing:
    """Sensor → UAV: answer to a ping, with the bytes the sensor still has to deliver."""

    ping_id: int
    sensor_id: int
    pending_bytes: int

    TYPE = MessageType.ACK_PING
    _S = struct.Struct(">HHI")

    def pack(self) -> bytes:
        _u16("ping_id", self.ping_id)
        _u16("sensor_id", self.sensor_id)
        _u32("pending_bytes", self.pending_bytes)
        return self._S.pack(self.ping_id, self.sensor_id, self.pending_bytes)

    @classmethod
    def unpack(cls, data: bytes) -> AckPing:
        data = as_bytes(data)
        if len(data) != cls._S.size:
            raise FrameError(f"Ack_Ping data is {len(data)} bytes, expected {cls._S.size}")
        return cls(*cls._S.unpack(data))


Message = StartTransfer | SendData | EndTransfer | PingPayloads | SendAcks | AckPing
MESSAGES: dict[MessageType, type[Message]] = {
    m.TYPE: m for m in (StartTransfer, SendData, EndTransfer, PingPayloads, SendAcks, AckPing)
}


def checksum(body: bytes) -> int:
    """XBee's checksum of ``body`` (type and data): 0xFF minus the low byte of the byte sum."""
    return 0xFF - (sum(body) & 0xFF)


def encode_frame(msg: Message) -> bytes:
    """The wire bytes of one message (Table 4.2). Raises FrameError if a field does not fit."""
    body = bytes([int(msg.TYPE)]) + msg.pack()
    if len(body) > MAX_FRAME_DATA:
        raise FrameError(f"frame data of {len(body)} bytes exceeds the 16-bit length")
    return START + struct.pack(">H", len(body)) + body + bytes([checksum(body)])


def _decode_body(body: bytes) -> Message:
    try:
        mtype = MessageType(body[0])
    except ValueError:
        raise FrameError(f"unknown message type 0x{body[0]:02X}") from None
    return MESSAGES[mtype].unpack(body[1:])


def decode_frame(buf: bytes) -> Message:
    """The message of exactly one frame (``buf`` is the whole packet, nothing before or after).

    Raises :class:`FrameError`: truncated, bad start delimiter, length not matching the packet, bad
    checksum, unknown type, or data that does not fit its type.
    """
    buf = as_bytes(buf)
    if len(buf) < OVERHEAD_BYTES:
        raise FrameError(f"truncated frame: {len(buf)} bytes, a frame has at least {OVERHEAD_BYTES}")
    if buf[:2] != START:
        raise FrameError(f"bad start delimiter {buf[:2].hex()}, expected {START.hex()}")
    (length,) = struct.unpack_from(">H", buf, 2)
    if length == 0:
        raise FrameError("frame length 0: no message type")
    if len(buf) != 4 + length + 1:
        kind = "truncated frame" if len(buf) < 4 + length + 1 else "trailing bytes after frame"
        raise FrameError(f"{kind}: length field says {length} bytes of type + data, packet holds {len(buf) - 5}")
    body = buf[4:4 + length]
    if checksum(body) != buf[-1]:
        raise FrameError(f"bad checksum 0x{buf[-1]:02X}, expected 0x{checksum(body):02X}")
    return _decode_body(body)


class FrameDecoder:
    """Frames out of a byte stream that may hold garbage, partial and corrupted frames.

    ``feed(data)`` returns the messages completed so far. After a bad checksum, unknown type or bad
    data it resynchronises on the next start delimiter after the failed one's first byte, so a frame
    hidden behind a corrupted length is still found. ``rejected`` counts the frames refused (with the
    last reason in ``last_error``), ``skipped`` the garbage bytes dropped.
    """

    def __init__(self, max_length: int = MAX_FRAME_DATA):
        self.max_length = max_length
        self._buf = bytearray()
        self.rejected = 0
        self.skipped = 0
        self.last_error: FrameError | None = None

    def feed(self, data: bytes) -> list[Message]:
        self._buf += as_bytes(data)
        out: list[Message] = []
        buf = self._buf
        while True:
            i = buf.find(START)
            if i < 0:
                keep = 1 if buf[-1:] == START[:1] else 0
                self.skipped += len(buf) - keep
                del buf[:len(buf) - keep]
                return out
            if i:
                self.skipped += i
                del buf[:i]
            if len(buf) < 4:
                return out
            (length,) = struct.unpack_from(">H", buf, 2)
            if length == 0 or length > self.max_length:
                self._reject(FrameError(f"frame length {length} out of 1..{self.max_length}"))
                continue
            if len(buf) < 4 + length + 1:
                return out
            body = bytes(buf[4:4 + length])
            if checksum(body) != buf[4 + length]:
                self._reject(FrameError(f"bad checksum 0x{buf[4 + length]:02X}, expected 0x{checksum(body):02X}"))
                continue
            try:
                msg = _decode_body(body)
            except FrameError as e:
                self._reject(e)
                continue
            del buf[:4 + length + 1]
            out.append(msg)

    def _reject(self, err: FrameError) -> None:
        self.rejected += 1
        self.last_error = err
        self.skipped += 1
        del self._buf[:1]
