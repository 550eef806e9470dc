"""An incremental frame parser that resynchronises after corrupt or missing bytes.

Bytes arrive in arbitrary chunks; ``FrameParser.feed`` returns every complete frame whose CRC checks out
and keeps the tail of a frame that is still arriving. After a bad CRC or an impossible length it skips
one byte and searches for the next sync pair, so a good frame that began inside a bad one is still
found. It never raises and its buffer never holds more than one frame's worth of bytes.
"""

from __future__ import annotations

from hardware.protocol import CRC_SIZE, HEADER_SIZE, MAX_PAYLOAD, SYNC, Frame, crc16


class FrameParser:
    """Turns a byte stream into ``Frame``s; counts what it had to throw away."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.discarded_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Append ``data`` and return the frames it completed, in order."""
        buffer = self._buffer
        buffer.extend(data)
        frames: list[Frame] = []
        while True:
            start = buffer.find(SYNC)
            if start < 0:
                # Keep a trailing first sync byte: its partner may be in the next chunk.
                keep = 1 if buffer.endswith(SYNC[:1]) else 0
                self._discard(len(buffer) - keep)
                return frames
            self._discard(start)
            if len(buffer) < HEADER_SIZE:
                return frames
            length = buffer[4]
            if length > MAX_PAYLOAD:
                self._discard(1)
                continue
            end = HEADER_SIZE + length + CRC_SIZE
            if len(buffer) < end:
                return frames
            body = bytes(buffer[2 : end - CRC_SIZE])
            if crc16(body) != int.from_bytes(buffer[end - CRC_SIZE : end], "little"):
                self.crc_errors += 1
                self._discard(1)
                continue
            frames.append(Frame(body[0], body[1], body[3:]))
            self.frames += 1
            del buffer[:end]

    def _discard(self, count: int) -> None:
        if count:
            del self._buffer[:count]
            self.discarded_bytes += count
