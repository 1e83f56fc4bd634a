import time

import cv2
import numpy as np
import pytest

from facemocap.protocol.frame import Frame
from facemocap.protocol.recording import RecordingHeader, RecordingWriter
from facemocap.server.sources import (
    CameraSource, ImagesSource, RecordingSource, SourceError, SourceOptions, SyntheticSource, VideoSource,
    parse_source,
)


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for i in range(6):
        w.write(np.full((48, 64, 3), i * 40, np.uint8))
    w.release()
    return path


def test_parse_source_specs(tmp_path, video):
    assert isinstance(parse_source(None), SyntheticSource)
    assert isinstance(parse_source("synthetic"), SyntheticSource)
    assert isinstance(parse_source("camera:2"), CameraSource) and parse_source("camera:2").index == 2
    assert isinstance(parse_source(f"video:{video}"), VideoSource)
    assert isinstance(parse_source(str(video)), VideoSource)
    assert isinstance(parse_source("rtsp://example.invalid/x"), VideoSource)
    assert parse_source("rtsp://example.invalid/x").retry is True
    assert isinstance(parse_source(f"images:{tmp_path}"), ImagesSource)
    assert isinstance(parse_source("recording:x.fmcap"), RecordingSource)
    for bad in ("camera:front", "nonsense:thing", str(tmp_path / "missing.mp4")):
        with pytest.raises(ValueError):
            parse_source(bad)


def test_video_plays_every_frame_then_ends(video):
    src = VideoSource(str(video), SourceOptions(pace=False))
    with src:
        got = []
        while (c := src.read()) is not None:
            got.append(c)
    assert len(got) == 6 and [c.index for c in got] == list(range(6))
    assert got[0].image.shape == (48, 64, 3) and src.fps == pytest.approx(20.0)
    assert all(b.t_capture_ns >= a.t_capture_ns for a, b in zip(got, got[1:]))


def test_video_is_paced_at_its_frame_rate_unless_told_not_to(video):
    src = VideoSource(str(video), SourceOptions(pace=True))
    with src:
        t = time.monotonic()
        while src.read() is not None:
            pass
        assert time.monotonic() - t >= 5 / 20.0 * 0.95      # 6 frames at 20 fps span 5 periods
    src = VideoSource(str(video), SourceOptions(pace=False))
    with src:
        assert src._pacer.period == 0.0                      # --no-pace: never sleeps


def test_a_source_that_was_slow_does_not_burst_when_it_speeds_up(monkeypatch):
    """The synthetic face renders its first loop at ~11 fps, then plays from memory: the pacer must go
    on at 30 fps from there, not race through the second it fell behind (latest-wins viewers dropped
    that burst). A fake clock: frames 0-15 take 90 ms each to make (0.9 s behind by then), the rest nothing."""
    import facemocap.server.sources as sources
    clock = [0.0]
    monkeypatch.setattr(sources.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(sources.time, "sleep", lambda s: clock.__setitem__(0, clock[0] + s))
    pacer, delivered = sources._Pacer(30.0, True), []
    for i in range(60):
        clock[0] += 0.09 if i < 16 else 0.0
        pacer.wait()
        delivered.append(clock[0])
    gaps = np.diff(delivered[15:])
    assert np.sum(gaps < 1 / 30 - 1e-9) <= 1             # at most the one frame that was due (no burst)
    assert np.allclose(gaps[1:], 1 / 30)                 # then 30 fps, without drift


def test_video_loops(video):
    src = VideoSource(str(video), SourceOptions(pace=False, loop=True))
    with src:
        frames = [src.read() for _ in range(15)]
    assert all(f is not None for f in frames)
    assert [f.index for f in frames][:8] == [0, 1, 2, 3, 4, 5, 0, 1]


def test_unreadable_video_is_a_source_error(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="cannot open"):
        VideoSource(str(bad), SourceOptions()).open()
    with pytest.raises(SourceError, match="no such file"):
        VideoSource(str(tmp_path / "gone.mp4"), SourceOptions()).open()


def test_missing_camera_is_a_source_error_and_retried():
    src = CameraSource(97, SourceOptions())
    assert src.retry
    with pytest.raises(SourceError, match="camera 97"):
        src.open()


def test_images_in_name_order_skipping_unreadable(tmp_path):
    for name, v in (("b.png", 20), ("a.png", 10), ("c.jpg", 30)):
        cv2.imwrite(str(tmp_path / name), np.full((8, 8), v, np.uint8))
    (tmp_path / "broken.png").write_bytes(b"nope")
    (tmp_path / "notes.txt").write_text("ignored")
    src = ImagesSource(str(tmp_path), SourceOptions(pace=False))
    with src:
        got = []
        while (c := src.read()) is not None:
            got.append(c)
    assert [c.ground_truth["file"] for c in got] == ["a.png", "b.png", "c.jpg"]
    assert got[0].image.shape == (8, 8, 3)                 # gray promoted to BGR
    assert src.skipped == 1


def test_empty_image_folder_is_a_source_error(tmp_path):
    with pytest.raises(SourceError, match="no image files"):
        ImagesSource(str(tmp_path), SourceOptions()).open()


def test_recording_replays_its_frames(tmp_path):
    path = tmp_path / "take.fmcap"
    with RecordingWriter(path, RecordingHeader(["jawOpen"], ["total"])) as w:
        for i in range(4):
            w.write(Frame(frame_id=i, t_capture_ns=1_000_000_000 + i * 10_000_000, face=i % 2 == 0,
                          features={"jawOpen": 0.1 * i}))
    src = RecordingSource(str(path), SourceOptions(pace=True))
    with src:
        t = time.monotonic()
        got = []
        while (c := src.read()) is not None:
            got.append(c)
    assert [c.frame.frame_id for c in got] == [0, 1, 2, 3] and got[0].image is None
    assert got[3].frame.features["jawOpen"] == pytest.approx(0.3)
    assert time.monotonic() - t >= 0.027                   # paced at the recorded 10 ms spacing
    assert src.feature_names == ["jawOpen"]


def test_not_a_recording_is_a_source_error(tmp_path):
    bad = tmp_path / "x.fmcap"
    bad.write_bytes(b"hello")
    with pytest.raises(SourceError, match="recording"):
        RecordingSource(str(bad), SourceOptions()).open()


def test_synthetic_source_loops_with_ground_truth():
    src = SyntheticSource(SourceOptions(fps=10, pace=False), width=128, height=96, loop_seconds=0.5)
    with src:
        frames = [src.read() for _ in range(7)]
    assert frames[0].image.shape == (96, 128, 3)
    gt = frames[0].ground_truth
    assert len(gt["landmarks"]) == 68 and isinstance(gt["landmarks"][0][0], float)   # plain, msgpack-able
    assert {"yaw", "pitch", "roll", "eye_open_left", "blink"} <= set(gt)
    np.testing.assert_array_equal(frames[5].image, frames[0].image)                # a 5-frame loop
    assert [f.index for f in frames] == list(range(7))
