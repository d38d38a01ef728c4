"""Headless video writing: RGB frames (e.g. from ``render()``) to an .mp4 or a .gif file.

Writing is atomic: frames go to a temporary file in the destination folder, which is moved
onto the destination with ``os.replace`` only after the last frame is written, so the
destination is never a half-written file and an existing one survives a failed write.

- .mp4 uses OpenCV's ``cv2.VideoWriter`` with the 'mp4v' codec (part of the core
  dependency opencv-python-headless). It picks its container from the file's suffix, so the
  temporary file keeps the real suffix (``.name.XXXX.tmp.mp4``). The codec stores even
  sizes only: an odd height or width comes back one pixel smaller.
- .gif uses imageio, which is not a core dependency: it is imported only when a .gif is asked
  for, and its absence raises ImportError with an install hint.
"""

from __future__ import annotations

import os
import pathlib
import secrets
import types
from collections.abc import Iterable, Iterator

import cv2
import numpy as np

__all__ = ["SUFFIXES", "write_video"]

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
        ImportError: a .gif was asked for and imageio is not installed.
        FileNotFoundError: the destination's folder does not exist.
        OSError: OpenCV could not open a video writer for the file.
    """
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"unsupported video suffix {path.suffix!r} in {str(path)!r}; "
                         f"allowed: {', '.join(SUFFIXES)}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    writer = _write_gif if suffix == ".gif" else _write_mp4
    if suffix == ".gif":
        _import_imageio()  # fail before touching the disk

    if not path.parent.is_dir():
        raise FileNotFoundError(f"folder {str(path.parent)!r} for {str(path)!r} does not exist")
    # A fresh random name rather than tempfile.mkstemp, whose 0600 mode would stick to the video.
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(8)}.tmp{suffix}")
    try:
        writer(_checked(frames), tmp, float(fps))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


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


def _write_mp4(frames: Iterator[np.ndarray], tmp: pathlib.Path, fps: float) -> None:
    """Stream frames through cv2.VideoWriter, opened once the first frame's size is known."""
    writer = None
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
    finally:
        if writer is not None:
            writer.release()
    if not tmp.is_file() or tmp.stat().st_size == 0:
        raise OSError(f"OpenCV wrote no video data to {tmp}")


def _write_gif(frames: Iterator[np.ndarray], tmp: pathlib.Path, fps: float) -> None:
    """Collect the frames and write them as a looping gif with imageio."""
    imageio = _import_imageio()
    stack = np.stack(list(frames))
    imageio.imwrite(tmp, stack, extension=".gif", duration=1000.0 / fps, loop=0)


def _import_imageio() -> types.ModuleType:
    """imageio.v3, or ImportError saying how to install it."""
    try:
        import imageio.v3 as iio
    except ImportError as error:
        raise ImportError("writing .gif videos needs imageio: pip install imageio "
                          "(or write an .mp4, which needs only OpenCV)") from error
    return iio
