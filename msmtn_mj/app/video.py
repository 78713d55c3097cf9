"""Videos of a run: an offscreen renderer that works headless, and files from its frames.

:func:`offscreen_renderer` makes a ``mujoco.Renderer``; on Linux without a display and with ``MUJOCO_GL``
unset it renders through EGL, else OSMesa, and says what to set when neither works. :class:`VideoWriter` picks
the writer by suffix: ``.png`` / ``.apng`` are written here (lossless animated PNG, ``zlib`` and ``struct``
only; browsers play them); any other suffix (``.mp4``, ``.webm``, ...) pipes raw RGB frames into ``ffmpeg``
when it is on ``PATH`` and fails with a clear message when it is not.
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np

#: Suffixes written as animated PNG without external tools.
APNG_SUFFIXES = (".png", ".apng")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class RenderingUnavailable(RuntimeError):
    """No OpenGL backend can render offscreen here."""


def display_available() -> bool:
    """Whether a window can open: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set; elsewhere, assumed."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


class _APNG:
    """Streaming animated-PNG writer; the frame count in ``acTL`` is patched on close."""

    def __init__(self, path: Path, width: int, height: int, fps: float):
        self.file = open(path, "wb")
        self.width, self.height = width, height
        self.delay = (max(1, round(1000.0 / fps)), 1000)  # frame delay as a fraction of a second
        self.frames = 0
        self.sequence = 0
        self.file.write(_PNG_SIGNATURE)
        self.file.write(_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)))
        self.actl_at = self.file.tell()
        self.file.write(_chunk(b"acTL", struct.pack(">II", 1, 0)))  # placeholder, 1 frame, loop forever

    def write(self, frame: np.ndarray) -> None:
        rows = np.ascontiguousarray(frame, dtype=np.uint8).reshape(self.height, self.width * 3)
        raw = np.zeros((self.height, 1 + self.width * 3), dtype=np.uint8)  # filter byte 0 per row
        raw[:, 1:] = rows
        data = zlib.compress(raw.tobytes(), 6)
        fctl = struct.pack(">IIIIIHHBB", self.sequence, self.width, self.height, 0, 0, *self.delay, 0, 0)
        self.file.write(_chunk(b"fcTL", fctl))
        self.sequence += 1
        if self.frames == 0:
            self.file.write(_chunk(b"IDAT", data))  # the first frame is also the still image
        else:
            self.file.write(_chunk(b"fdAT", struct.pack(">I", self.sequence) + data))
            self.sequence += 1
        self.frames += 1

    def close(self) -> None:
        self.file.write(_chunk(b"IEND", b""))
        self.file.seek(self.actl_at)
        self.file.write(_chunk(b"acTL", struct.pack(">II", max(self.frames, 1), 0)))
        self.file.close()


class _FFmpeg:
    def __init__(self, path: Path, width: int, height: int, fps: float, ffmpeg: str):
        cmd = [
            ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
            "-r", f"{fps:g}", "-i", "-", "-pix_fmt", "yuv420p", str(path),
        ]  # fmt: skip
        self.process = subprocess.Popen(cmd, stdin=subprocess.PIPE)
        self.frames = 0

    def write(self, frame: np.ndarray) -> None:
        self.process.stdin.write(np.ascontiguousarray(frame, dtype=np.uint8).tobytes())
        self.frames += 1

    def close(self) -> None:
        self.process.stdin.close()
        if self.process.wait() != 0:
            raise RuntimeError(f"ffmpeg failed with exit status {self.process.returncode}")


class VideoWriter:
    """Write ``(height, width, 3) uint8`` frames to ``path`` at ``fps``; a context manager.

    Args:
        path: output file; ``.png`` / ``.apng`` is an animated PNG, other suffixes need ``ffmpeg``.
        width: frame width in pixels (even for most ffmpeg codecs).
        height: frame height in pixels.
        fps: frames per second.

    Raises:
        ValueError: an unsupported suffix without ``ffmpeg`` on ``PATH``.
    """

    def __init__(self, path, width: int, height: int, fps: float = 30.0):
        self.path = Path(path)
        if self.path.suffix.lower() in APNG_SUFFIXES:
            self._writer = _APNG(self.path, int(width), int(height), float(fps))
        else:
            ffmpeg = shutil.which("ffmpeg")
            if ffmpeg is None:
                raise ValueError(
                    f"video {str(self.path)!r}: writing {self.path.suffix or 'suffix-less'} files needs ffmpeg on "
                    f"PATH; use a .png (animated PNG) file instead"
                )
            self._writer = _FFmpeg(self.path, int(width), int(height), float(fps), ffmpeg)

    @property
    def frames(self) -> int:
        """Frames written so far."""
        return self._writer.frames

    def write(self, frame: np.ndarray) -> None:
        """Append one ``(height, width, 3) uint8`` frame."""
        self._writer.write(frame)

    def close(self) -> None:
        """Finish the file."""
        self._writer.close()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def apng_frame_count(path) -> int:
    """Number of frames an animated PNG declares (its ``acTL`` chunk); 1 for a still PNG."""
    data = Path(path).read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError(f"{str(path)!r} is not a PNG file")
    at = len(_PNG_SIGNATURE)
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind = data[at + 4 : at + 8]
        if kind == b"acTL":
            return struct.unpack(">I", data[at + 8 : at + 12])[0]
        if kind == b"IDAT":
            return 1
        at += 12 + length
    raise ValueError(f"{str(path)!r} has no image data")


def _gl_backends() -> list[str]:
    """Offscreen backends to try: MuJoCo's choice, or, headless on Linux with ``MUJOCO_GL`` unset, EGL then OSMesa."""
    if os.environ.get("MUJOCO_GL") or not sys.platform.startswith("linux") or display_available():
        return [""]
    return ["egl", "osmesa"]


def _use_backend(name: str) -> None:
    """Make ``mujoco.Renderer`` create its GL context with backend ``name`` (``""``: leave MuJoCo's choice).

    MuJoCo picks its backend from ``MUJOCO_GL`` when it is imported, before this package can set it; the
    renderer looks the context class up on its ``gl_context`` module each time, so it is swapped there.
    """
    if not name:
        return
    import importlib

    context = importlib.import_module(f"mujoco.{name}").GLContext
    for module in ("mujoco.rendering.classic.gl_context", "mujoco.gl_context"):
        try:
            importlib.import_module(module).GLContext = context
            return
        except ImportError:
            continue
    raise ImportError("no mujoco gl_context module to set the backend on")


def offscreen_renderer(model, width: int, height: int):
    """A ``mujoco.Renderer`` of ``width x height``; headless on Linux it tries EGL, then OSMesa.

    Raises:
        RenderingUnavailable: no backend can render here (the message says what to set).
    """
    import mujoco

    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    reasons = []
    for backend in _gl_backends():
        try:
            _use_backend(backend)
            return mujoco.Renderer(model, height, width)
        except Exception as exc:  # GLFW without a display, a missing EGL/OSMesa library, ...
            label = backend or os.environ.get("MUJOCO_GL") or "glfw"
            reasons.append(f"{label}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
    raise RenderingUnavailable(
        "cannot render offscreen (" + "; ".join(reasons) + "). Headless, set MUJOCO_GL=egl or MUJOCO_GL=osmesa "
        "with its library installed (`MUJOCO_GL=egl msmtn-mj run SCENE --video out.png`), or run without --video"
    )
