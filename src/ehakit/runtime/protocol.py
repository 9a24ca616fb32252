"""The rig frame protocol: fixed little-endian frames with a CRC32 (docs/protocol.md).

Every datagram is one frame::

    header  20 B  magic "EHKT" | version u8 | type u8 | payload length u16 | seq u32 | t_us u64
    payload       COMMAND 12 B  (host -> rig) | MEASUREMENT 44 B (rig -> host)
    crc32    4 B  zlib/IEEE CRC32 of header + payload

:func:`parse` checks a datagram's framing (length, magic, version, type, payload length,
CRC) and never raises; :class:`Receiver` adds the stream rules (duplicates, reordered and
stale frames) and counts every rejection by reason. Nothing rejected is ever acted on.
"""

from __future__ import annotations

import struct
import zlib
from typing import NamedTuple

MAGIC = b"EHKT"
VERSION = 1
COMMAND, MEASUREMENT = 1, 2

HEADER = struct.Struct("<4sBBHIQ")
CRC = struct.Struct("<I")
# COMMAND: u [rad/s] f64, flags u32
COMMAND_PAYLOAD = struct.Struct("<dI")
# MEASUREMENT: echo u32 (seq of the command it answers), encoder sample counter u32,
# angle [rad] f64, p1 [Pa abs] f64, p2 [Pa abs] f64, held command [rad/s] f64, flags u32
MEASUREMENT_PAYLOAD = struct.Struct("<IIddddI")
PAYLOAD = {COMMAND: COMMAND_PAYLOAD, MEASUREMENT: MEASUREMENT_PAYLOAD}
FRAME_SIZE = {kind: HEADER.size + s.size + CRC.size for kind, s in PAYLOAD.items()}
MAX_FRAME = max(FRAME_SIZE.values())

# COMMAND flags
REPLY = 1  # answer this frame with a MEASUREMENT now (the tick's read)
# MEASUREMENT flags
PRESSURE_VALID = 1  # p1/p2 are measured
HOLD_EXPIRED = 2  # the rig stopped the pump: no valid command within its hold time
ENCODER_ERROR = 4  # the encoder interface reports an error
NO_ECHO = 0xFFFFFFFF
SEQ_MOD = 1 << 32

# Rejection reasons (Receiver.rejected keys)
REASONS = (
    "short",
    "magic",
    "version",
    "type",
    "length",
    "crc",
    "duplicate",
    "reordered",
    "stale",
)
SHORT, BAD_MAGIC, BAD_VERSION, BAD_TYPE, BAD_LENGTH, BAD_CRC = REASONS[:6]


class Frame(NamedTuple):
    """A frame that passed the framing checks; ``payload`` is the decoded tuple."""

    kind: int
    seq: int
    t_us: int
    payload: tuple


def encode(kind: int, seq: int, t_us: int, *payload) -> bytes:
    """One frame of ``kind`` with sequence number ``seq`` and sender time ``t_us`` [µs]."""
    body = PAYLOAD[kind].pack(*payload)
    head = HEADER.pack(MAGIC, VERSION, kind, len(body), seq % SEQ_MOD, t_us % (1 << 64))
    data = head + body
    return data + CRC.pack(zlib.crc32(data))


def encode_command(seq: int, t_us: int, u: float, flags: int = 0) -> bytes:
    """A COMMAND frame: pump speed ``u`` [rad/s]; ``flags`` |= REPLY asks for a reading."""
    return encode(COMMAND, seq, t_us, u, flags)


def encode_measurement(
    seq: int, t_us: int, echo: int, encoder_seq: int, angle: float, p1: float, p2: float,
    held: float, flags: int,
) -> bytes:  # fmt: skip
    """A MEASUREMENT frame answering command ``echo`` (NO_ECHO if unsolicited)."""
    return encode(
        MEASUREMENT, seq, t_us, echo % SEQ_MOD, encoder_seq % SEQ_MOD, angle, p1, p2, held, flags
    )


def parse(data: bytes) -> Frame | str:
    """Decode one datagram; return a :class:`Frame` or the rejection reason. Never raises."""
    n = len(data)
    if n < HEADER.size + CRC.size:
        return SHORT
    magic, version, kind, length, seq, t_us = HEADER.unpack_from(data)
    if magic != MAGIC:
        return BAD_MAGIC
    if version != VERSION:
        return BAD_VERSION
    body = PAYLOAD.get(kind)
    if body is None:
        return BAD_TYPE
    if length != body.size or n != HEADER.size + length + CRC.size:
        return BAD_LENGTH
    if CRC.unpack_from(data, n - 4)[0] != zlib.crc32(memoryview(data)[: n - 4]):
        return BAD_CRC
    return Frame(kind, seq, t_us, body.unpack_from(data, HEADER.size))


def seq_newer(a: int, b: int) -> bool:
    """Is sequence number ``a`` after ``b`` (u32, wrapping)?"""
    return a != b and ((a - b) % SEQ_MOD) < SEQ_MOD // 2


class Receiver:
    """Accepts one sender's frames of one ``kind`` in order; counts every rejection.

    A frame is accepted if it parses, its sequence number is newer than the last accepted
    one (else *duplicate* or *reordered*) and it is at most ``max_age`` seconds old.
    The age is the frame's extra transit time: (arrival - sender time) minus the smallest
    such difference seen so far, which absorbs the unknown offset between the two clocks;
    the smallest difference is let rise by ``drift`` s/s so clock drift is not read as age.
    A caller that knows a better age (the host knows when it sent the command a reading
    answers) passes it to :meth:`accept` instead.
    """

    def __init__(self, kind: int, max_age: float, drift: float = 1e-4):
        self.kind = kind
        self.max_age = max_age
        self.drift = drift
        self.accepted = 0
        self.rejected = dict.fromkeys(REASONS, 0)
        self.last_seq: int | None = None
        self._offset: float | None = None
        self._offset_at = 0.0

    def reset(self) -> None:
        """Forget the stream (a new sender): the next frame may have any sequence number."""
        self.last_seq = None
        self._offset = None

    def accept(self, data: bytes, now: float, age: float | None = None) -> Frame | None:
        """The frame in ``data`` received at ``now`` [s, receiver clock], or None if rejected."""
        frame = parse(data)
        if isinstance(frame, str):
            self.rejected[frame] += 1
            return None
        if frame.kind != self.kind:
            self.rejected[BAD_TYPE] += 1
            return None
        if self.last_seq is not None and not seq_newer(frame.seq, self.last_seq):
            self.rejected["duplicate" if frame.seq == self.last_seq else "reordered"] += 1
            return None
        if age is None:
            age = self._transit_age(frame.t_us * 1e-6, now)
        if not age <= self.max_age:
            self.rejected["stale"] += 1
            return None
        self.last_seq = frame.seq
        self.accepted += 1
        return frame

    def _transit_age(self, sent: float, now: float) -> float:
        diff = now - sent
        if self._offset is None:
            self._offset, self._offset_at = diff, now
            return 0.0
        offset = self._offset + self.drift * (now - self._offset_at)
        if diff < offset:
            offset = diff
        self._offset, self._offset_at = offset, now
        return diff - offset

    @property
    def rejected_total(self) -> int:
        """All frames rejected so far."""
        return sum(self.rejected.values())
