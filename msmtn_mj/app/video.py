"""Videos of a run: an offscreen renderer that works headless, and files from its frames.

:func:`offscreen_renderer` makes a ``mujoco.Renderer``; on Linux without a display and with ``MUJOCO_GL``
unset it renders through EGL, else OSMesa, and says what to set when neither works. :class:`VideoWriter` picks
the writer by suffix (:func:`check_video_path` refuses others before a run starts): ``.png`` / ``.apng`` are
lossless animated PNGs written here, frame by frame (:class:`msmtn_mj.app.apng.APNGWriter`: memory bounded by one
frame, and a killed run keeps a playable file of every frame written before), :data:`FFMPEG_SUFFIXES`
(``.mp4``: H.264) go through imageio-ffmpeg from the ``video`` extra (``pip install "msmtn_mj[video]"``), which
ships its own ffmpeg binary, so nothing has to be on ``PATH``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from msmtn_mj.app.apng import APNGWriter
from msmtn_mj.app.outputs import check_output
from msmtn_mj.runtime.simulation import display_available  # the viewer's check, in the layer that opens it

#: Suffixes written as animated PNG (:class:`~msmtn_mj.app.apng.APNGWriter`, no extra package).
APNG_SUFFIXES = (".png", ".apng")
#: Suffixes written as H.264 through imageio-ffmpeg (others, e.g. ``.webm`` or ``.gif``, need another codec:
#: ffmpeg writes an empty file for them).
FFMPEG_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv", ".avi")
#: Every suffix :class:`VideoWriter` writes.
VIDEO_SUFFIXES = APNG_SUFFIXES + FFMPEG_SUFFIXES
#: How to get the writers.
_EXTRA = 'pip install "msmtn_mj[video]"'


class RenderingUnavailable(RuntimeError):
    """No OpenGL backend can render offscreen here."""


def _require(module: str, package: str, path: Path):
    """Import ``module`` or raise an ImportError naming the file, the package and the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(
            f"video {str(path)!r}: writing {path.suffix or 'suffix-less'} files needs {package} ({_EXTRA})"
        ) from None


class _FFmpeg:
    """H.264 (:data:`FFMPEG_SUFFIXES`) through imageio-ffmpeg's frame generator (streamed, not held)."""

    def __init__(self, path: Path, width: int, height: int, fps: float):
        imageio_ffmpeg = _require("imageio_ffmpeg", "imageio-ffmpeg", path)
        # macro_block_size=2: keep the frame size (yuv420p only needs it even) instead of resizing to 16s
        self.writer = imageio_ffmpeg.write_frames(
            str(path), (width, height), fps=fps, macro_block_size=2, ffmpeg_log_level="error"
        )
        self.writer.send(None)  # start ffmpeg
        self.path, self.frames = path, 0

    def write(self, frame: np.ndarray) -> None:
        self.writer.send(frame)
        self.frames += 1

    def close(self) -> None:
        self.writer.close()
        if self.frames and not (self.path.is_file() and self.path.stat().st_size > 0):
            raise RuntimeError(f"video {str(self.path)!r}: ffmpeg wrote no file; use .png or .mp4")


def check_video_path(path, *, force: bool = False) -> Path:
    """``path`` once a video can be written there (:func:`~msmtn_mj.app.outputs.check_output`), before a run.

    Raises:
        OutputError: a suffix not in :data:`VIDEO_SUFFIXES`, a missing parent folder, a folder, or an existing
            file without ``force``.
    """
    return check_output(path, what="--video", suffixes=VIDEO_SUFFIXES, force=force)


class VideoWriter:
    """Write ``(height, width, 3) uint8`` frames to ``path`` at ``fps``; a context manager.

    Args:
        path: output file; ``.png`` / ``.apng`` is an animated PNG streamed to disk, :data:`FFMPEG_SUFFIXES`
            go through imageio-ffmpeg (``.mp4``: H.264).
        width: frame width in pixels (even for ffmpeg's usual pixel format).
        height: frame height in pixels (even for ffmpeg).
        fps: frames per second.

    Raises:
        ImportError: the package that writes this suffix is not installed (the message names the extra).
        ValueError: a suffix not in :data:`VIDEO_SUFFIXES`, or a frame of another shape than ``(height, width, 3)``.
    """

    def __init__(self, path, width: int, height: int, fps: float = 30.0):
        self.path = Path(path)
        self.shape = (int(height), int(width), 3)
        suffix = self.path.suffix.lower()
        if suffix not in VIDEO_SUFFIXES:
            known = ", ".join(VIDEO_SUFFIXES)
            raise ValueError(f"video {str(self.path)!r}: unknown suffix {suffix!r}, use one of {known}")
        if suffix in APNG_SUFFIXES:
            self._writer = APNGWriter(self.path, int(width), int(height), fps=float(fps))
        else:
            self._writer = _FFmpeg(self.path, int(width), int(height), float(fps))

    @property
    def frames(self) -> int:
        """Frames written so far."""
        return self._writer.frames

    def write(self, frame: np.ndarray) -> None:
        """Append one ``(height, width, 3) uint8`` frame."""
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if frame.shape != self.shape:
            raise ValueError(f"frame: expected shape {self.shape}, got {frame.shape}")
        self._writer.write(frame)

    def close(self) -> None:
        """Finish the file."""
        self._writer.close()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def apng_frame_count(path) -> int:
    """Number of frames an animated PNG states (1 for a still PNG); :func:`msmtn_mj.app.apng.frame_count`.

    Raises:
        ValueError: ``path`` is not a PNG file.
    """
    from msmtn_mj.app.apng import frame_count

    return frame_count(path)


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
