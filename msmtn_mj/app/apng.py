"""Animated PNG written frame by frame: :class:`APNGWriter`, and :func:`frame_count` to read one back.

An APNG is a PNG whose ``acTL`` chunk gives the number of frames; each frame is an ``fcTL`` chunk (size, offset,
delay) followed by its compressed rows (``IDAT`` for the first frame, ``fdAT`` with a sequence number after).
The writer appends every frame to the file as it comes and ends the file with ``IEND`` each time, then, before
the next frame, overwrites that ``IEND`` and the frame count in ``acTL``. So it holds one frame in memory, and a
run that is killed leaves a playable file of every frame written before the one in progress (only a kill in the
middle of writing a frame leaves a truncated last chunk, which decoders stop at).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

__all__ = ["APNGWriter", "frame_count"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
#: zlib level: 6 (zlib's default) compresses a rendered frame about as well as 9 in a third of the time.
_LEVEL = 6
#: PNG filter type 1 ("Sub"): each byte minus the same channel of the pixel to its left.
_FILTER_SUB = 1


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def _write_chunk(file, kind: bytes, *parts: bytes) -> None:
    """One chunk of ``parts`` written piece by piece (no joined copy of a frame's data)."""
    crc = zlib.crc32(kind)
    for part in parts:
        crc = zlib.crc32(part, crc)
    file.write(struct.pack(">I", sum(len(part) for part in parts)) + kind)
    for part in parts:
        file.write(part)
    file.write(struct.pack(">I", crc & 0xFFFFFFFF))


def _rows(frame: np.ndarray) -> bytes:
    """The zlib stream of ``frame (h, w, 3) uint8``, every row Sub-filtered."""
    h, w, _ = frame.shape
    flat = frame.reshape(h, 3 * w)
    out = np.zeros((h, 3 * w + 1), dtype=np.uint8)
    out[:, 0] = _FILTER_SUB
    out[:, 1:4] = flat[:, :3]
    np.subtract(flat[:, 3:], flat[:, :-3], out=out[:, 4:])  # uint8 wraps modulo 256, as the filter is defined
    return zlib.compress(memoryview(out).cast("B"), _LEVEL)


class APNGWriter:
    """Write ``(height, width, 3) uint8`` frames to an animated PNG at ``path``, streamed (module docstring).

    Args:
        path: the file (created or truncated).
        width: frame width in pixels.
        height: frame height in pixels.
        fps: frames per second (each frame's delay is ``round(1000 / fps)`` ms).
    """

    def __init__(self, path, width: int, height: int, *, fps: float = 30.0):
        self.path, self.size = Path(path), (int(width), int(height))
        self.delay = max(1, round(1000.0 / float(fps)))
        self.frames = 0
        self._sequence = 0
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        header = struct.pack(">IIBBBBB", *self.size, 8, 2, 0, 0, 0)  # 8-bit RGB, no interlace
        self._file.write(_SIGNATURE + _chunk(b"IHDR", header))
        self._actl_at = self._file.tell()
        self._file.write(_chunk(b"acTL", struct.pack(">II", 1, 0)) + _IEND)  # frame count patched per frame

    def write(self, frame: np.ndarray) -> None:
        """Append one ``(height, width, 3) uint8`` frame and flush it to the file."""
        data = _rows(frame)
        control = struct.pack(">IIIIIHHBB", self._sequence, *self.size, 0, 0, self.delay, 1000, 0, 0)
        f = self._file
        f.seek(-len(_IEND), 2)  # over the IEND that ended the file
        _write_chunk(f, b"fcTL", control)
        self._sequence += 1
        if self.frames == 0:
            _write_chunk(f, b"IDAT", data)
        else:
            _write_chunk(f, b"fdAT", struct.pack(">I", self._sequence), data)
            self._sequence += 1
        f.write(_IEND)
        self.frames += 1
        f.seek(self._actl_at)
        f.write(_chunk(b"acTL", struct.pack(">II", self.frames, 0)))  # 0: loop forever
        f.seek(0, 2)
        f.flush()

    def close(self) -> None:
        """Close the file (it is complete after every frame already); without frames it is removed."""
        if self._file.closed:
            return
        self._file.close()
        if self.frames == 0:
            self.path.unlink(missing_ok=True)  # a PNG without image data is no PNG


def frame_count(path) -> int:
    """The frame count an animated PNG's ``acTL`` chunk states (1 for a still PNG).

    Raises:
        ValueError: ``path`` is not a PNG file.
    """
    data = Path(path).read_bytes()
    if data[:8] != _SIGNATURE:
        raise ValueError(f"{str(path)!r} is not a PNG file")
    at = 8
    while at + 8 <= len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind = data[at + 4 : at + 8]
        if kind == b"acTL":
            return int(struct.unpack(">I", data[at + 8 : at + 12])[0])
        if kind in (b"IDAT", b"IEND"):
            break
        at += 12 + length
    return 1
