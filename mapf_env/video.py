"""Headless video writing: RGB frames (e.g. from ``render()``) to an .mp4 or a .gif file.

Writing is atomic and checked (`mapf_common.files.replace_atomically`): frames go to a temporary
file beside the destination, which is read back and must hold every frame; only then is it
moved onto the destination with ``os.replace``. So the destination is never a half-written
file, an existing video survives a failed write, and a write the encoder got wrong (a full
disk, a codec that silently drops frames) is an error rather than a "wrote 83 frames" over an
unreadable file. A symlink destination is written through; a device, FIFO or folder there is
refused before any frame is encoded.

- .mp4 uses OpenCV's ``cv2.VideoWriter`` with the 'mp4v' codec (part of the core
  dependency opencv-python-headless). It picks its container from the file's suffix, so the
  temporary file keeps the real suffix (``.name.XXXX.tmp.mp4``). The codec stores even
  sizes only: an odd height or width comes back one pixel smaller. Read back with
  ``cv2.VideoCapture``.
- .gif uses imageio, which is not a core dependency (the ``video`` extra): it is imported only
  when a .gif is asked for, and its absence raises ModuleNotFoundError with an install hint.
  Read back with imageio.
"""

from __future__ import annotations

import os
import pathlib
import types
from collections.abc import Iterable, Iterator

import numpy as np

from mapf_common.command_line import Extra
from mapf_common.files import check_writable_target, replace_atomically, write_target
from mapf_env.opencv import import_cv2

VIDEO = Extra("video", ("imageio",))
"""The ``video`` extra (pyproject.toml): what writing a video needs."""

__all__ = ["SUFFIXES", "check_video_path", "write_video"]

SUFFIXES = (".mp4", ".gif")


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike,
                fps: float = 10.0) -> pathlib.Path:
    """Write RGB uint8 frames to .mp4 (cv2.VideoWriter, 'mp4v') or .gif (imageio).

    Args:
        frames: (H, W, 3) uint8 RGB frames, all of one shape; any iterable (consumed once).
        path: destination; its suffix (.mp4 or .gif, any case) picks the format. An existing
            file there is replaced, but only once the new video is complete.
        fps: frames per second, > 0.

    Returns:
        The destination path.

    Raises:
        ValueError: an unsupported suffix, fps <= 0, no frames, a frame that is not an
            (H, W, 3) uint8 array, or frames of differing shapes. Nothing is left behind.
        mapf_common.files.UnsafeTargetError: `path` is a device, FIFO, socket or folder (a
            ValueError, raised before any frame is encoded).
        ModuleNotFoundError: a .gif was asked for and imageio is not installed.
        FileNotFoundError: the destination's folder does not exist.
        OSError: the encoder could not open the file, or the file it wrote does not read back
            with every frame (a full disk, for one). Any existing video is left as it was.
    """
    path = pathlib.Path(path)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    suffix = check_video_path(path)  # before touching the disk or encoding anything
    writer, reader = (_write_gif, _count_gif) if suffix == ".gif" else (_write_mp4, _count_mp4)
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
                                  "(or write an .mp4, which needs only OpenCV)",
                                  name="imageio") from error
    return iio
