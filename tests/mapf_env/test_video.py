"""Video writing: round trip through OpenCV, bad input, atomic replacement, no temp files."""

from __future__ import annotations

import pathlib
import sys
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from mapf_env.video import write_video

H, W = 48, 64


def frames(n: int = 5) -> list[np.ndarray]:
    """n RGB frames, brighter each time, with a red left half to check the channel order."""
    out = []
    for i in range(n):
        frame = np.full((H, W, 3), 40 * i, np.uint8)
        frame[:, : W // 2, 0] = 255
        out.append(frame)
    return out


def read_mp4(path: pathlib.Path) -> list[np.ndarray]:
    """Every frame of a video, RGB."""
    capture = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        out.append(frame[..., ::-1])
    capture.release()
    return out


def test_mp4_round_trip(tmp_path: pathlib.Path) -> None:
    path = write_video(frames(), tmp_path / "run.mp4", fps=5)
    assert path == tmp_path / "run.mp4" and isinstance(path, pathlib.Path)
    back = read_mp4(path)
    assert len(back) == 5
    assert all(frame.shape == (H, W, 3) for frame in back)
    brightness = [frame[:, W // 2 :].mean() for frame in back]
    assert brightness == sorted(brightness) and brightness[-1] > 100
    assert back[0][:, : W // 4, 0].mean() > 200 and back[0][:, : W // 4, 2].mean() < 50  # red
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]


def test_accepts_a_generator_and_a_str_path(tmp_path: pathlib.Path) -> None:
    write_video(iter(frames(3)), str(tmp_path / "gen.MP4"))
    assert len(read_mp4(tmp_path / "gen.MP4")) == 3


def test_gif(tmp_path: pathlib.Path) -> None:
    iio = pytest.importorskip("imageio.v3")
    path = write_video(frames(), tmp_path / "run.gif", fps=4)
    assert iio.imread(path).shape == (5, H, W, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]


def test_gif_without_imageio_says_how_to_install(tmp_path: pathlib.Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    with pytest.raises(ImportError, match="pip install imageio"):
        write_video(frames(), tmp_path / "run.gif")
    assert not any(tmp_path.iterdir())


def bad_sequences() -> dict[str, list[np.ndarray]]:
    good = frames(2)
    return {
        "empty": [],
        "shapes differ": [*good, np.zeros((H + 2, W, 3), np.uint8)],
        "float": [good[0].astype(np.float32)],
        "grey": [np.zeros((H, W), np.uint8)],
        "rgba": [np.zeros((H, W, 4), np.uint8)],
    }


@pytest.mark.parametrize("case", list(bad_sequences()))
@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_bad_frames_raise_and_leave_nothing(tmp_path: pathlib.Path, case: str,
                                            suffix: str) -> None:
    if suffix == ".gif":
        pytest.importorskip("imageio")
    with pytest.raises(ValueError, match="frame"):
        write_video(bad_sequences()[case], tmp_path / f"bad{suffix}")
    assert not any(tmp_path.iterdir())


def test_bad_suffix_and_fps(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match=r"allowed: \.mp4, \.gif"):
        write_video(frames(), tmp_path / "run.avi")
    with pytest.raises(ValueError, match="suffix"):
        write_video(frames(), tmp_path / "run")
    with pytest.raises(ValueError, match="fps"):
        write_video(frames(), tmp_path / "run.mp4", fps=0)
    assert not any(tmp_path.iterdir())


def test_missing_folder(tmp_path: pathlib.Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_video(frames(), tmp_path / "nope" / "run.mp4")


def test_existing_file_replaced_only_on_success(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "run.mp4"
    path.write_bytes(b"old video")

    def failing() -> Iterator[np.ndarray]:
        yield from frames(3)
        yield np.zeros((H, W, 3), np.float64)  # bad frame mid-sequence

    with pytest.raises(ValueError, match="frame 3"):
        write_video(failing(), path)
    assert path.read_bytes() == b"old video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]

    write_video(frames(), path)
    assert len(read_mp4(path)) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]
