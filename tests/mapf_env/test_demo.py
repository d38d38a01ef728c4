"""The demo command: its video checked before the episodes and after the write."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mapf_env import video
from mapf_env.demo import main

ARGS = ["--agents", "2", "--episodes", "1"]


def test_demo_writes_its_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "out" / "demo.mp4"
    assert main([*ARGS, "--video", str(path)]) == 0
    out = capsys.readouterr().out
    frames = int(out.split(f"wrote {path} (")[1].split()[0])
    capture = cv2.VideoCapture(str(path))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == frames > 0
    capture.release()


@pytest.mark.parametrize("codec", ["h264", "mp4v"])
def test_failed_video_write_exits_2_and_keeps_the_old_video(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], codec: str) -> None:
    """A full disk under either encoder: imageio-ffmpeg's (H.264) or OpenCV's fallback."""
    path = tmp_path / "demo.mp4"
    path.write_bytes(b"a good old video")

    class FullDisk:
        """A VideoWriter on a full disk: opens, takes every frame, stores none of them."""

        def __init__(self, filename: str, *args: object) -> None:
            Path(filename).write_bytes(b"\0" * 48)

        def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
            return True

        def write(self, frame: np.ndarray) -> None:
            pass

        def release(self) -> None:
            pass

    if codec == "h264":
        ffmpeg = pytest.importorskip("imageio_ffmpeg")

        def full_disk(filename: str, *args: object, **kwargs: object):
            """imageio-ffmpeg's frame writer on a full disk: takes every frame, stores none."""
            Path(filename).write_bytes(b"\0" * 48)
            while True:
                yield

        monkeypatch.setattr(ffmpeg, "write_frames", full_disk)
    else:
        monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the fallback codec
        monkeypatch.setattr(video, "_warned_fallback", True)  # its one-time note already shown
        monkeypatch.setattr(cv2, "VideoWriter", FullDisk)
    assert main([*ARGS, "--video", str(path)]) == 2
    captured = capsys.readouterr()
    assert "wrote" not in captured.out
    assert captured.err.count("\n") == 1
    assert captured.err.startswith(f"mapf-env-demo: error: writing video {path} failed: ")
    assert "reads back 0" in captured.err and "unchanged" in captured.err
    assert path.read_bytes() == b"a good old video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.mp4"]


def test_unusable_video_path_is_refused_before_any_episode(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "demo.mp4"
    os.mkfifo(fifo)
    assert main([*ARGS, "--video", str(fifo)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # no episode ran
    assert captured.err == (f"mapf-env-demo: error: refusing to replace {fifo}: it is a FIFO "
                            "(named pipe), not a regular file\n")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert main([*ARGS, "--video", str(tmp_path / "demo.avi")]) == 2
    assert "allowed: .mp4, .gif" in capsys.readouterr().err


def test_demo_without_opencv_is_one_line(tmp_path: Path) -> None:
    """A broken OpenCV install used to end the demo with an import traceback (item 11)."""
    from tests.commands import run_command

    video = tmp_path / "demo.mp4"
    result = run_command("mapf_env.demo:main", [*ARGS, "--video", str(video)],
                         missing=("cv2",))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith("mapf-env-demo: error: OpenCV cannot be imported") and \
        "pip install --force-reinstall opencv-python-headless" in result.stderr
    assert result.stdout == "" and not video.exists()  # refused before any episode
