"""XBee API frames, the envelope the protocol's frames travel in between a host and its XBee radio.

An API frame is ``0x7E``, a big-endian 16-bit length of the frame data, the frame data (API frame type
first) and a checksum: ``0xFF`` minus the low byte of the sum of the frame data. In API mode 2
(``AP=2``) every byte after the delimiter (length and checksum included) that is ``0x7E``, ``0x7D``,
``0x11`` or ``0x13`` is sent as ``0x7D`` followed by the byte XOR ``0x20``; the length counts the
unescaped frame data.

Implemented frame types: AT Command (0x08), Transmit Request (0x10), Transmit Status (0x8B) and
Receive Packet (0x90). A protocol frame (:mod:`workers.ferry.frames`) is the RF data of one Transmit
Request at the sensor and arrives as the RF data of one Receive Packet at the UAV.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from workers.ferry.frames import FrameError, as_bytes

DELIMITER = 0x7E
ESCAPE = 0x7D
XON = 0x11
XOFF = 0x13
ESCAPED_BYTES = frozenset({DELIMITER, ESCAPE, XON, XOFF})
BROADCAST_64 = 0x000000000000FFFF
UNKNOWN_16 = 0xFFFE

AT_COMMAND = 0x08
TRANSMIT_REQUEST = 0x10
TRANSMIT_STATUS = 0x8B
RECEIVE_PACKET = 0x90


class XBeeError(FrameError):
    """An XBee API frame did not decode (truncated, bad delimiter, length, checksum or escape)."""


def checksum(frame_data: bytes) -> int:
    """0xFF minus the low byte of the sum of the frame data."""
    return 0xFF - (sum(frame_data) & 0xFF)


def escape(data: bytes) -> bytes:
    """API mode 2 escaping of ``data`` (everything of a frame but its leading delimiter)."""
    out = bytearray()
    for b in data:
        if b in ESCAPED_BYTES:
            out += bytes((ESCAPE, b ^ 0x20))
        else:
            out.append(b)
    return bytes(out)


def unescape(data: bytes) -> bytes:
    """Inverse of :func:`escape`. Raises XBeeError on an escape byte at the end."""
    out = bytearray()
    it = iter(as_bytes(data))
    for b in it:
        if b == ESCAPE:
            nxt = next(it, None)
            if nxt is None:
                raise XBeeError("escape byte 0x7D at the end of the data")
            out.append(nxt ^ 0x20)
        else:
            out.append(b)
    return bytes(out)


def _unescape_prefix(data) -> tuple[bytes, list[int], bool]:
    """Unescape as much of ``data`` as is complete: the bytes, the raw offset just after each of them,
    and whether ``data`` ends in an escape byte whose partner has not come yet."""
    out = bytearray()
    ends: list[int] = []
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == ESCAPE:
            if i + 1 >= n:
                return bytes(out), ends, True
            out.append(data[i + 1] ^ 0x20)
            i += 2
        else:
            out.append(b)
            i += 1
        ends.append(i)
    return bytes(out), ends, False


def encode_api_frame(frame_data: bytes, *, escaped: bool = False) -> bytes:
    """The bytes of one API frame carrying ``frame_data`` (API mode 2 escaping if ``escaped``)."""
    frame_data = bytes(frame_data)
    if not 1 <= len(frame_data) <= 0xFFFF:
        raise XBeeError(f"frame data of {len(frame_data)} bytes: must be 1..65535")
    rest = struct.pack(">H", len(frame_data)) + frame_data + bytes([checksum(frame_data)])
    return bytes([DELIMITER]) + (escape(rest) if escaped else rest)


def decode_api_frame(raw: bytes, *, escaped: bool = False) -> bytes:
    """The frame data of exactly one API frame. Raises XBeeError (truncated, delimiter, length, checksum)."""
    raw = as_bytes(raw)
    if not raw or raw[0] != DELIMITER:
        raise XBeeError(f"API frame must start with 0x7E, got {raw[:1].hex() or 'nothing'}")
    rest = unescape(raw[1:]) if escaped else raw[1:]
    if len(rest) < 3:
        raise XBeeError(f"truncated API frame: {len(raw)} bytes")
    (length,) = struct.unpack_from(">H", rest)
    if length == 0:
        raise XBeeError("API frame length 0")
    if len(rest) != 2 + length + 1:
        kind = "truncated API frame" if len(rest) < 2 + length + 1 else "trailing bytes after API frame"
        raise XBeeError(f"{kind}: length says {length} bytes of frame data, frame holds {len(rest) - 3}")
    fd = rest[2:2 + length]
    if checksum(fd) != rest[-1]:
        raise XBeeError(f"bad API frame checksum 0x{rest[-1]:02X}, expected 0x{checksum(fd):02X}")
    return fd


@dataclass(frozen=True)
class ATCommand:
    """0x08: run AT command ``command`` (two ASCII letters) with an optional parameter."""

    frame_id: int
    command: str
    parameter: bytes = b""

    def frame_data(self) -> bytes:
        cmd = self.command.encode("latin-1", errors="replace")
        if len(cmd) != 2:
            raise XBeeError(f"AT command must be two characters, got {self.command!r}")
        return bytes([AT_COMMAND, self.frame_id]) + cmd + bytes(self.parameter)

    @classmethod
    def from_frame_data(cls, fd: bytes) -> ATCommand:
        fd = as_bytes(fd)
        if len(fd) < 4 or fd[0] != AT_COMMAND:
            raise XBeeError("not an AT Command frame (0x08, frame id, two command bytes)")
        return cls(fd[1], fd[2:4].decode("latin-1"), bytes(fd[4:]))


@dataclass(frozen=True)
class TransmitRequest:
    """0x10: send ``data`` to the radio with 64-bit address ``dest64`` (16-bit ``dest16``)."""

    frame_id: int
    dest64: int
    data: bytes
    dest16: int = UNKNOWN_16
    broadcast_radius: int = 0
    options: int = 0

    _S = struct.Struct(">BBQHBB")

    def frame_data(self) -> bytes:
        return self._S.pack(TRANSMIT_REQUEST, self.frame_id, self.dest64, self.dest16,
                            self.broadcast_radius, self.options) + bytes(self.data)

    @classmethod
    def from_frame_data(cls, fd: bytes) -> TransmitRequest:
        fd = as_bytes(fd)
        if len(fd) < cls._S.size or fd[0] != TRANSMIT_REQUEST:
            raise XBeeError(f"not a Transmit Request frame (0x10 and {cls._S.size - 1} header bytes)")
        _, fid, d64, d16, radius, opts = cls._S.unpack_from(fd)
        return cls(fid, d64, bytes(fd[cls._S.size:]), d16, radius, opts)


@dataclass(frozen=True)
class TransmitStatus:
    """0x8B: the radio's report on a Transmit Request (delivery status 0 = success)."""

    frame_id: int
    dest16: int
    retries: int
    delivery_status: int
    discovery_status: int

    _S = struct.Struct(">BBHBBB")

    def frame_data(self) -> bytes:
        return self._S.pack(TRANSMIT_STATUS, self.frame_id, self.dest16, self.retries,
                            self.delivery_status, self.discovery_status)

    @classmethod
    def from_frame_data(cls, fd: bytes) -> TransmitStatus:
        fd = as_bytes(fd)
        if len(fd) != cls._S.size or fd[0] != TRANSMIT_STATUS:
            raise XBeeError(f"not a Transmit Status frame (0x8B, {cls._S.size} bytes)")
        return cls(*cls._S.unpack(fd)[1:])


@dataclass(frozen=True)
class ReceivePacket:
    """0x90: ``data`` arrived from the radio with 64-bit address ``src64``."""

    src64: int
    data: bytes
    src16: int = UNKNOWN_16
    options: int = 0x01

    _S = struct.Struct(">BQHB")

    def frame_data(self) -> bytes:
        return self._S.pack(RECEIVE_PACKET, self.src64, self.src16, self.options) + bytes(self.data)

    @classmethod
    def from_frame_data(cls, fd: bytes) -> ReceivePacket:
        fd = as_bytes(fd)
        if len(fd) < cls._S.size or fd[0] != RECEIVE_PACKET:
            raise XBeeError(f"not a Receive Packet frame (0x90 and {cls._S.size - 1} header bytes)")
        _, s64, s16, opts = cls._S.unpack_from(fd)
        return cls(s64, bytes(fd[cls._S.size:]), s16, opts)


ApiFrame = ATCommand | TransmitRequest | TransmitStatus | ReceivePacket
_PARSERS: dict[int, type[ApiFrame]] = {AT_COMMAND: ATCommand, TRANSMIT_REQUEST: TransmitRequest, TRANSMIT_STATUS: TransmitStatus,
            RECEIVE_PACKET: ReceivePacket}


def parse_frame_data(fd: bytes) -> ApiFrame:
    """The typed frame of some frame data. Raises XBeeError for other API frame types."""
    fd = as_bytes(fd)
    if not fd:
        raise XBeeError("empty frame data")
    cls = _PARSERS.get(fd[0])
    if cls is None:
        raise XBeeError(f"unsupported API frame type 0x{fd[0]:02X}")
    return cls.from_frame_data(fd)


def encode(frame: ApiFrame, *, escaped: bool = False) -> bytes:
    """The API frame bytes of a typed frame."""
    return encode_api_frame(frame.frame_data(), escaped=escaped)


def decode(raw: bytes, *, escaped: bool = False) -> ApiFrame:
    """The typed frame of exactly one API frame's bytes."""
    return parse_frame_data(decode_api_frame(raw, escaped=escaped))


class ApiFrameDecoder:
    """API frames out of a serial byte stream with garbage, partial and corrupted frames.

    ``feed(data)`` returns the frame data of each frame completed so far; after a bad checksum it
    resynchronises on the next 0x7E after the failed frame's delimiter. ``rejected`` counts bad frames.
    A frame that arrives a few bytes per read costs time linear in its size: the bytes of the frame
    being read are unescaped once, as they come, not again at every read.
    """

    def __init__(self, *, escaped: bool = False, max_length: int = 0xFFFF):
        self.escaped = escaped
        self.max_length = max_length
        self._raw = bytearray()
        self.rejected = 0
        self.skipped = 0
        self.last_error: XBeeError | None = None
        # the frame at the start of _raw unescaped so far: (its bytes, the offset in _raw[1:] after each
        # byte, the offset in _raw[1:] up to which it is unescaped); None after _raw lost its first bytes
        self._scan: tuple[bytearray, list[int], int] | None = None

    def _drop(self, n: int) -> None:
        del self._raw[:n]
        self._scan = None

    def _unescaped(self, stop: int) -> tuple[bytearray, list[int]]:
        """``_raw[1:stop]`` unescaped as far as it is complete, and the offset in ``_raw[1:]`` just after
        each of its bytes, continuing from where the last call for the same frame stopped."""
        raw = self._raw
        if self._scan is None:
            self._scan = (bytearray(), [], 0)
        out, ends, i = self._scan
        n = stop - 1
        while i < n:
            b = raw[1 + i]
            if b == ESCAPE:
                if i + 1 >= n:  # its partner has not come yet (or the frame ends here)
                    break
                out.append(raw[2 + i] ^ 0x20)
                i += 2
            else:
                out.append(b)
                i += 1
            ends.append(i)
        self._scan = (out, ends, i)
        return out, ends

    def feed(self, data: bytes) -> list[bytes]:
        self._raw += as_bytes(data)
        out: list[bytes] = []
        raw = self._raw
        while True:
            i = raw.find(DELIMITER)
            if i < 0:
                self.skipped += len(raw)
                self._drop(len(raw))
                return out
            if i:
                self.skipped += i
                self._drop(i)
            if self.escaped:
                # with escaping, a 0x7E only ever starts a frame: stop at the next one
                nxt = raw.find(DELIMITER, 1)
                end_known = nxt >= 0
                # an escape byte right before the next delimiter leaves this frame short: rejected below
                rest, ends = self._unescaped(nxt if end_known else len(raw))
                at = 0
            else:  # the frame's bytes are those of _raw after the delimiter: read in place
                end_known, rest, ends, at = False, raw, None, 1
            if len(rest) - at < 2:
                if end_known:
                    self._reject(XBeeError("truncated API frame"))
                    continue
                return out
            (length,) = struct.unpack_from(">H", rest, at)
            if length == 0 or length > self.max_length:
                self._reject(XBeeError(f"API frame length {length} out of 1..{self.max_length}"))
                continue
            if len(rest) - at < 2 + length + 1:
                if end_known:
                    self._reject(XBeeError("truncated API frame"))
                    continue
                return out
            fd = bytes(rest[at + 2:at + 2 + length])
            check = rest[at + 2 + length]
            if checksum(fd) != check:
                self._reject(XBeeError(f"bad API frame checksum 0x{check:02X}"))
                continue
            used = ends[2 + length] if ends is not None else 2 + length + 1  # ends: escaped frames only
            self._drop(1 + used)
            out.append(fd)

    def _reject(self, err: XBeeError) -> None:
        self.rejected += 1
        self.last_error = err
        self.skipped += 1
        self._drop(1)
