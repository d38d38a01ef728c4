"""Headless video writing: RGB frames (e.g. from ``render()``) to an .mp4 or a .gif file.

Writing is atomic and checked (`mapf_common.files.replace_atomically`): frames go to a temporary
file beside the destination, which is read back and must hold every frame; only then is it
moved onto the destination with ``os.replace``. So the destination is never a half-written
file, an existing video survives a failed write, and a write the encoder got wrong (a full
disk, a codec that silently drops frames) is an error rather than a "wrote 83 frames" over an
unreadable file. A symlink destination is written through; a device, FIFO or folder there is
refused before any frame is encoded.

- .mp4 is H.264 (``codec="h264"``: yuv420p, ``+faststart``), the codec browsers and GitHub
  play, when imageio-ffmpeg (the ``video`` extra, which ships its own ffmpeg binary) is
  installed; read back with that ffmpeg. Without it, .mp4 falls back to OpenCV's
  ``cv2.VideoWriter`` with the 'mp4v' codec (MPEG-4 Part 2, part of the core dependency
  opencv-python-headless), which desktop players play but browsers do not, and says so once
  per process in a `VideoCodecWarning` naming the extra; ``codec="mp4v"`` asks for it without
  the warning. Read back with ``cv2.VideoCapture``. The writer picks its container from the
  file's suffix, so the temporary file keeps the real suffix (``.name.XXXX.tmp.mp4``). Both
  codecs store even sizes only: an odd height or width comes back one pixel smaller.
- .gif uses imageio, which is not a core dependency (the ``video`` extra): it is imported only
  when a .gif is asked for, and its absence raises ModuleNotFoundError with an install hint.
  Read back with imageio.
"""

from __future__ import annotations

import os
import pathlib
import types
import warnings
from collections.abc import Iterable, Iterator

import numpy as np

from mapf_common.command_line import Extra
from mapf_common.files import check_writable_target, replace_atomically, write_target
from mapf_env.opencv import import_cv2

VIDEO = Extra("video", ("imageio",))
"""The ``video`` extra (pyproject.toml): what writing a video needs."""

__all__ = ["CODECS", "SUFFIXES", "VideoCodecWarning", "check_video_path", "mp4_codec",
           "write_video"]

SUFFIXES = (".mp4", ".gif")
CODECS = ("h264", "mp4v")
"""The .mp4 codecs: H.264 through imageio-ffmpeg, MPEG-4 Part 2 through OpenCV."""
VIDEO_EXTRA_HINT = 'pip install "mapf-env[video]" (imageio-ffmpeg)'


class VideoCodecWarning(UserWarning):
    """An .mp4 was written with the 'mp4v' fallback, which browsers do not play."""


_warned_fallback = False


def mp4_codec(codec: str | None = None) -> str:
    """The codec an .mp4 gets: `codec`, or None for the best one installed.

    Raises ValueError for a codec not in `CODECS` and ModuleNotFoundError naming the extra for
    "h264" without imageio-ffmpeg. None without imageio-ffmpeg is "mp4v", with a
    `VideoCodecWarning` (once per process).
    """
    global _warned_fallback
    if codec is not None and codec not in CODECS:
        raise ValueError(f"codec must be one of {', '.join(CODECS)} or None, got {codec!r}")
    if codec == "mp4v":
        return codec
    if _import_imageio_ffmpeg(required=codec == "h264") is not None:
        return "h264"
    if not _warned_fallback:
        _warned_fallback = True
        warnings.warn("writing .mp4 with the 'mp4v' codec, which browsers and GitHub do not "
                      f"play; for H.264: {VIDEO_EXTRA_HINT}", VideoCodecWarning, stacklevel=3)
    return "mp4v"


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike,
                fps: float = 10.0, codec: str | None = None) -> pathlib.Path:
    """Write RGB uint8 frames to .mp4 (H.264, or the 'mp4v' fallback) or .gif (imageio).

    Args:
        frames: (H, W, 3) uint8 RGB frames, all of one shape; any iterable (consumed once).
        path: destination; its suffix (.mp4 or .gif, any case) picks the format. An existing
            file there is replaced, but only once the new video is complete.
        fps: frames per second, > 0.
        codec: .mp4 only: "h264" (needs the ``video`` extra), "mp4v", or None for H.264 when
            installed and else "mp4v" with a `VideoCodecWarning` (module docstring).

    Returns:
        The destination path.

    Raises:
        ValueError: an unsupported suffix, fps <= 0, no frames, a frame that is not an
            (H, W, 3) uint8 array, or frames of differing shapes. Nothing is left behind.
        mapf_common.files.UnsafeTargetError: `path` is a device, FIFO, socket or folder (a
            ValueError, raised before any frame is encoded).
        ModuleNotFoundError: a .gif was asked for and imageio is not installed, or
            ``codec="h264"`` and imageio-ffmpeg is not.
        FileNotFoundError: the destination's folder does not exist.
        OSError: the encoder could not open the file, or the file it wrote does not read back
            with every frame (a full disk, for one). Any existing video is left as it was.
    """
    path = pathlib.Path(path)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    suffix = check_video_path(path)  # before touching the disk or encoding anything
    if suffix == ".gif":
        writer, reader = _write_gif, _count_gif
    elif mp4_codec(codec) == "h264":
        writer, reader = _write_h264, _count_h264
    else:
        writer, reader = _write_mp4, _count_mp4
    target = write_target(path)
    if not target.parent.is_dir():
        raise FileNotFoundError(f"folder {str(path.parent)!r} for {str(path)!r} does not exist")
    with replace_atomically(path, suffix=suffix) as tmp:
        written = writer(_checked(frames), tmp, float(fps))
        readable = reader(tmp)
        if readable != written:
            kept = "the existing file is unchanged" if target.exists() else "nothing was written"
            raise OSError(f"writing video {path} failed: {written} frames were encoded but the "
                          f"file reads back {readable} (is the disk full?); {kept}")
    return path


def check_video_path(path: str | os.PathLike) -> str:
    """Check, writing nothing, that a video can be written to `path`; its lower-case suffix.

    For commands to call before the episodes whose video they will write. Raises ValueError
    for a suffix other than .mp4/.gif, `mapf_common.files.UnsafeTargetError` for a device, FIFO,
    socket or folder at `path`, PermissionError for a folder that cannot be written,
    ModuleNotFoundError for a .gif without imageio and `mapf_env.opencv.OpenCVUnavailableError`
    for an .mp4 when OpenCV cannot be imported.
    """
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"unsupported video suffix {path.suffix!r} in {str(path)!r}; "
                         f"allowed: {', '.join(SUFFIXES)}")
    if suffix == ".gif":
        _import_imageio()
    else:
        import_cv2()
    check_writable_target(path)
    return suffix


def _checked(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """The frames, each checked to be (H, W, 3) uint8 of the first frame's shape."""
    shape = None
    for i, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"frame {i} must be an (H, W, 3) uint8 array, got shape "
                             f"{frame.shape} and dtype {frame.dtype}")
        if shape is None:
            shape = frame.shape
        elif frame.shape != shape:
            raise ValueError(f"frame {i} has shape {frame.shape}, frame 0 had {shape}")
        yield frame
    if shape is None:
        raise ValueError("no frames to write")


def _write_mp4(frames: Iterator[np.ndarray], tmp: pathlib.Path, fps: float) -> int:
    """Stream frames through cv2.VideoWriter; return the number of frames given to it.

    The writer is opened once the first frame's size is known.
    """
    cv2 = import_cv2()
    writer, count = None, 0
    try:
        for frame in frames:
            if writer is None:
                height, width = frame.shape[:2]
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (width, height))
                if not writer.isOpened():
                    raise OSError(f"OpenCV could not open an 'mp4v' video writer for {tmp} "
                                  f"({width}x{height} at {fps} fps)")
            writer.write(np.ascontiguousarray(frame[..., ::-1]))  # OpenCV wants BGR
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return count


def _write_h264(frames: Iterator[np.ndarray], tmp: pathlib.Path, fps: float) -> int:
    """Stream frames through imageio-ffmpeg's ffmpeg (libx264, yuv420p); their number.

    yuv420p needs even sizes, so an odd last row or column is dropped, as 'mp4v' does.
    """
    ffmpeg = _import_imageio_ffmpeg(required=True)
    writer, count = None, 0
    try:
        for frame in frames:
            height, width = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2
            if writer is None:
                writer = ffmpeg.write_frames(
                    str(tmp), (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24",
                    pix_fmt_out="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
                    output_params=["-movflags", "+faststart"])
                writer.send(None)  # starts ffmpeg
            writer.send(np.ascontiguousarray(frame[:height, :width]).tobytes())
            count += 1
    except (OSError, RuntimeError) as error:  # ffmpeg died (a full disk, a bad path)
        raise OSError(f"ffmpeg could not write the H.264 video {tmp}: {error}") from error
    finally:
        if writer is not None:
            try:
                writer.close()
            except (OSError, RuntimeError):
                count = -1  # the read-back comparison reports it
    return count


def _count_h264(tmp: pathlib.Path) -> int:
    """Frames that decode from the file with imageio-ffmpeg's ffmpeg (0 when unreadable)."""
    ffmpeg = _import_imageio_ffmpeg(required=True)
    try:
        return ffmpeg.count_frames_and_secs(str(tmp))[0]
    except (OSError, RuntimeError):
        return 0


def _import_imageio_ffmpeg(required: bool) -> types.ModuleType | None:
    """imageio_ffmpeg; None when missing and not `required`, else ModuleNotFoundError."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()  # raises when the package has no usable binary
    except (ImportError, RuntimeError) as error:
        if not required:
            return None
        raise ModuleNotFoundError(f"H.264 videos need imageio-ffmpeg: {VIDEO_EXTRA_HINT} "
                                  "(or codec='mp4v', which needs only OpenCV)",
                                  name="imageio_ffmpeg") from error
    return imageio_ffmpeg


def _count_mp4(tmp: pathlib.Path) -> int:
    """Frames that decode from the video file (0 when OpenCV cannot open it)."""
    capture = import_cv2().VideoCapture(str(tmp))
    count = 0
    try:
        while capture.isOpened() and capture.grab():
            count += 1
    finally:
        capture.release()
    return count


def _write_gif(frames: Iterator[np.ndarray], tmp: pathlib.Path, fps: float) -> int:
    """Collect the frames and write them as a looping gif with imageio; their number."""
    imageio = _import_imageio()
    stack = np.stack(list(frames))
    # encoded in memory, then written by us: an imageio writer failing on a full disk would
    # print a second traceback from its __del__ after the error
    data = imageio.imwrite("<bytes>", stack, extension=".gif", duration=1000.0 / fps, loop=0)
    with open(tmp, "wb") as handle:
        handle.write(data)
    return len(stack)


def _count_gif(tmp: pathlib.Path) -> int:
    """Frames that decode from the gif file (0 when imageio cannot read it)."""
    imageio = _import_imageio()
    try:
        return sum(1 for _ in imageio.imiter(tmp, extension=".gif"))
    except Exception:  # imageio raises many types for a broken file; any means unreadable
        return 0


def _import_imageio() -> types.ModuleType:
    """imageio.v3, or ModuleNotFoundError saying how to install it."""
    try:
        import imageio.v3 as iio
    except ImportError as error:
        raise ModuleNotFoundError("writing .gif videos needs imageio: pip install imageio "
                                  f"or {VIDEO_EXTRA_HINT} (or write an .mp4, which needs "
                                  "only OpenCV)",
                                  name="imageio") from error
    return iio
