"""Video writing: round trip through OpenCV, bad input, atomic replacement, no temp files."""

from __future__ import annotations

import os
import pathlib
import stat
import sys
import warnings
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from mapf_env.video import write_video

H, W = 48, 64


def frames(n: int = 5) -> list[np.ndarray]:
    """Make n RGB frames, brighter each time, with a red left half to check the channel order."""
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


class _DroppingWriter:
    """cv2.VideoWriter that stops storing frames after `keep` of them, as a full disk does.

    OpenCV reports nothing: the file is valid but short.
    """

    keep = 2

    def __init__(self, *args: object) -> None:
        self._writer = _REAL_WRITER(*args)
        self._count = 0

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self._writer.isOpened()

    def write(self, frame: np.ndarray) -> None:
        self._count += 1
        if self._count <= self.keep:
            self._writer.write(frame)

    def release(self) -> None:
        self._writer.release()


class _GarbageWriter(_DroppingWriter):
    """cv2.VideoWriter whose file ends up unreadable (truncated to its first bytes)."""

    def __init__(self, filename: str, *args: object) -> None:
        super().__init__(filename, *args)
        self._filename = filename

    def write(self, frame: np.ndarray) -> None:
        self._writer.write(frame)

    def release(self) -> None:
        self._writer.release()
        with open(self._filename, "r+b") as handle:
            handle.truncate(64)


_REAL_WRITER = cv2.VideoWriter


@pytest.mark.parametrize("writer", [_DroppingWriter, _GarbageWriter])
def test_failed_encoder_write_raises_and_keeps_the_old_video(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, writer: type) -> None:
    """The 'mp4v' path (OpenCV's writer); the H.264 path has its own test below."""
    path = tmp_path / "run.mp4"
    write_video(frames(4), path, codec="mp4v")
    before = path.read_bytes()
    monkeypatch.setattr(cv2, "VideoWriter", writer)
    with pytest.raises(OSError, match=r"writing video .*run\.mp4 failed: 5 frames were "
                                      r"encoded but the file reads back [02].*unchanged"):
        write_video(frames(5), path, codec="mp4v")
    assert path.read_bytes() == before and len(read_mp4(path)) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]


def test_failed_gif_write_raises_and_keeps_the_old_video(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    iio = pytest.importorskip("imageio.v3")
    path = tmp_path / "run.gif"
    write_video(frames(3), path)
    before = path.read_bytes()
    real = iio.imwrite

    def truncating(uri, image, **kwargs):  # the gif is encoded in memory, then written
        return real(uri, image, **kwargs)[:20]

    monkeypatch.setattr(iio, "imwrite", truncating)
    with pytest.raises(OSError, match=r"run\.gif failed: 5 frames were encoded but the file "
                                      r"reads back 0"):
        write_video(frames(5), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]


def test_a_fifo_or_a_symlinked_device_is_refused_before_encoding(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_replace = os.replace

    def guarded(source: str, destination: str) -> None:  # a broken check must not hit /dev
        assert pathlib.Path(os.path.realpath(destination)).is_relative_to(tmp_path.resolve())
        real_replace(source, destination)

    monkeypatch.setattr(os, "replace", guarded)
    fifo = tmp_path / "fifo.mp4"
    os.mkfifo(fifo)
    consumed = []

    def watched() -> Iterator[np.ndarray]:
        for frame in frames(2):
            consumed.append(frame)
            yield frame

    with pytest.raises(ValueError, match=r"refusing to replace .*fifo\.mp4: it is a FIFO"):
        write_video(watched(), fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and not consumed
    if os.path.exists("/dev/null"):
        link = tmp_path / "null.mp4"
        link.symlink_to("/dev/null")
        with pytest.raises(ValueError, match="character device"):
            write_video(frames(2), link)
        assert link.is_symlink() and stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_symlinked_video_is_written_through(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "videos" / "real.mp4"
    target.parent.mkdir()
    link = tmp_path / "latest.mp4"
    link.symlink_to(target)
    write_video(frames(3), link)
    assert link.is_symlink() and len(read_mp4(target)) == 3


_FULL_DISK = """
import resource, signal, sys
import numpy as np
from mapf_env.video import write_video
frames = [np.random.default_rng(i).integers(0, 255, (64, 64, 3), dtype=np.uint8)
          for i in range(20)]
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
try:
    write_video(frames, sys.argv[1])
except OSError as error:
    print("OSError", error.errno)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_a_full_disk_is_one_error_without_a_second_traceback(tmp_path: pathlib.Path,
                                                             suffix: str) -> None:
    """The gif writer (imageio) printed its __del__ traceback after the error (item 11)."""
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[2]
    path = tmp_path / f"video{suffix}"
    result = subprocess.run([sys.executable, "-c", _FULL_DISK, str(path)], capture_output=True,
                            text=True, timeout=120, cwd=root,
                            env={**os.environ, "PYTHONPATH": str(root)})
    assert result.returncode == 0 and result.stdout.startswith("OSError"), result
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, \
        result.stderr
    assert not path.exists() and list(tmp_path.iterdir()) == []


MP4V_TAGS = ("mp4v", "FMP4")
"""How OpenCV reads the codec tag of an MPEG-4 Part 2 file back."""


def _fourcc(path: pathlib.Path) -> str:
    """The codec tag OpenCV reads from a video file."""
    capture = cv2.VideoCapture(str(path))
    try:
        return int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    finally:
        capture.release()


def test_mp4_is_h264_with_the_video_extra(tmp_path: pathlib.Path) -> None:
    """With imageio-ffmpeg an .mp4 is H.264 in yuv420p, which browsers play; it reads back."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    path = write_video(frames(), tmp_path / "run.mp4", fps=5)
    reader = ffmpeg.read_frames(str(path))
    meta = next(reader)
    decoded = list(reader)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["size"] == (W, H) and len(decoded) == 5
    assert _fourcc(path) in ("h264", "avc1")
    back = read_mp4(path)  # OpenCV decodes it too: frames, order and colours survive
    assert len(back) == 5 and back[0][:, : W // 4, 0].mean() > 200
    assert back[0][:, : W // 4, 2].mean() < 50
    brightness = [frame[:, W // 2 :].mean() for frame in back]
    assert brightness == sorted(brightness)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]


def test_h264_drops_an_odd_row_and_column_as_mp4v_does(tmp_path: pathlib.Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    odd = [np.zeros((H + 1, W + 1, 3), np.uint8)] * 3
    back = read_mp4(write_video(odd, tmp_path / "odd.mp4"))
    assert len(back) == 3 and back[0].shape == (H, W, 3)


def test_mp4_without_imageio_ffmpeg_falls_back_to_mp4v_and_says_so_once(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mapf_env import video

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    monkeypatch.setattr(video, "_warned_fallback", False)
    with pytest.warns(video.VideoCodecWarning, match=r"'mp4v' codec, which browsers .* do not "
                                                     r"play; for H\.264: pip install "
                                                     r'"mapf-env\[video\]"') as caught:
        write_video(frames(), tmp_path / "run.mp4")
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    assert _fourcc(tmp_path / "run.mp4") in MP4V_TAGS and len(read_mp4(tmp_path / "run.mp4")) == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per process
        write_video(frames(2), tmp_path / "again.mp4")
        write_video(frames(2), tmp_path / "asked.mp4", codec="mp4v")  # asked for: no note
    assert _fourcc(tmp_path / "asked.mp4") in MP4V_TAGS


def test_h264_asked_for_without_the_extra_names_it(tmp_path: pathlib.Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ModuleNotFoundError, match=r'H\.264 videos need imageio-ffmpeg: pip '
                                                  r'install "mapf-env\[video\]"'):
        write_video(frames(), tmp_path / "run.mp4", codec="h264")
    with pytest.raises(ValueError, match=r"codec must be one of h264, mp4v or None, got 'avi'"):
        write_video(frames(), tmp_path / "run.mp4", codec="avi")
    assert not any(tmp_path.iterdir())


def test_failed_h264_write_raises_and_keeps_the_old_video(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ffmpeg storing fewer frames than it was given (a full disk) is an error, old file kept."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    path = tmp_path / "run.mp4"
    write_video(frames(4), path)
    before = path.read_bytes()
    real = ffmpeg.write_frames

    def dropping(*args, **kwargs):  # passes on only the first two frames
        writer = real(*args, **kwargs)
        writer.send(None)
        sent = 0
        try:
            while True:
                data = yield
                sent += 1
                if sent <= 2:
                    writer.send(data)
        finally:
            writer.close()

    monkeypatch.setattr(ffmpeg, "write_frames", dropping)
    with pytest.raises(OSError, match=r"run\.mp4 failed: 5 frames were encoded but the file "
                                      r"reads back 2 .*unchanged"):
        write_video(frames(5), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]
