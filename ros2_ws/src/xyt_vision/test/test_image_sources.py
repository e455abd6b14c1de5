"""Folder and video frame sources."""

import cv2
import numpy as np
import pytest
from xyt_vision.image_sources import (
    FolderSource,
    ImageSourceError,
    VideoSource,
    _Pacer,
    open_source,
)


def _grey(value, shape=(24, 32), dtype=np.uint8):
    return np.full(shape, value, dtype)


@pytest.fixture
def folder(tmp_path):
    cv2.imwrite(str(tmp_path / "b_002.png"), _grey(20))
    cv2.imwrite(str(tmp_path / "a_001.png"), _grey(10))
    cv2.imwrite(str(tmp_path / "c_003.tif"), _grey(3000, dtype=np.uint16))
    colour = np.zeros((24, 32, 3), np.uint8)
    colour[:, :, 2] = 200
    cv2.imwrite(str(tmp_path / "d_004.png"), colour)
    (tmp_path / "notes.txt").write_text("not an image")
    return tmp_path


def test_folder_in_name_order_with_encodings(folder):
    src = FolderSource(folder)
    assert len(src) == 4
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert [f.source.rsplit("/", 1)[-1] for f in frames] == [
        "a_001.png",
        "b_002.png",
        "c_003.tif",
        "d_004.png",
    ]
    assert [f.encoding for f in frames] == ["mono8", "mono8", "mono16", "bgr8"]
    assert frames[0].image[0, 0] == 10 and frames[2].image[0, 0] == 3000
    assert frames[2].image.dtype == np.uint16
    assert frames[3].image[0, 0, 2] == 200


def test_folder_loops(folder):
    it = iter(FolderSource(folder, loop=True))
    values = [next(it).source[-9:] for _ in range(9)]
    assert values[0] == values[4] == values[8] == "a_001.png"


def test_empty_and_missing_folders(tmp_path):
    (tmp_path / "readme.md").write_text("x")
    with pytest.raises(ImageSourceError, match="holds no images"):
        FolderSource(tmp_path)
    with pytest.raises(ImageSourceError, match="does not exist"):
        FolderSource(tmp_path / "nope")


def test_unreadable_image_names_the_file(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), _grey(1))
    (tmp_path / "b.png").write_bytes(b"this is not a png")
    frames = iter(FolderSource(tmp_path))
    assert next(frames).image[0, 0] == 1
    with pytest.raises(ImageSourceError, match=r"cannot read image .*b\.png"):
        next(frames)


def test_pacer_keeps_the_rate_without_bursts():
    now = [0.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    pacer = _Pacer(4.0, clock=lambda: now[0], sleep=sleep)
    pacer.wait()  # first frame at once
    now[0] += 0.1  # work took 0.1 s
    pacer.wait()
    assert slept == [pytest.approx(0.15)]
    now[0] += 1.0  # far behind: no catching up with a burst
    pacer.wait()
    pacer.wait()
    assert slept[-1] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="rate_hz"):
        _Pacer(0.0)


def test_folder_paces_on_the_given_clock(folder):
    now = [0.0]
    stamps = []

    def sleep(dt):
        now[0] += dt

    for _ in FolderSource(folder, rate_hz=2.0, clock=lambda: now[0], sleep=sleep):
        stamps.append(now[0])
    assert stamps == pytest.approx([0.0, 0.5, 1.0, 1.5])


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 7.5, (64, 48))
    assert writer.isOpened()
    for k in range(5):
        frame = np.full((48, 64, 3), 40 * k, np.uint8)
        writer.write(frame)
    writer.release()
    return path


def test_video_frames_in_order_as_grey(video):
    src = VideoSource(video)
    assert src.file_rate_hz == pytest.approx(7.5)
    frames = list(src)
    assert len(frames) == 5
    assert all(f.encoding == "mono8" and f.image.shape == (48, 64) for f in frames)
    means = [float(f.image.mean()) for f in frames]
    assert means == pytest.approx([0, 40, 80, 120, 160], abs=3)
    assert frames[2].source.endswith("clip.avi#2")


def test_video_colour_and_loop(video):
    frames = iter(VideoSource(video, grey=False, loop=True))
    got = [next(frames) for _ in range(7)]
    assert got[0].encoding == "bgr8" and got[0].image.shape == (48, 64, 3)
    assert got[5].index == 0 and got[6].index == 1


def test_bad_videos(tmp_path):
    with pytest.raises(ImageSourceError, match="does not exist"):
        VideoSource(tmp_path / "missing.avi")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00" * 1000)
    with pytest.raises(ImageSourceError, match=r"junk\.avi"):
        VideoSource(junk)


def test_open_source_picks_by_path(folder, video):
    assert isinstance(open_source(folder), FolderSource)
    assert isinstance(open_source(video), VideoSource)
    with pytest.raises(ImageSourceError, match="does not exist"):
        open_source(folder / "missing")
