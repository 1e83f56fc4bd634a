"""facemocap render: an annotated video and a contact sheet from a video file."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facemocap.cli import main
from facemocap.client.overlay import LANDMARK_COLOR
from facemocap.client.viewers import render_video
from facemocap.protocol.frame import Frame

W, H, N = 320, 240, 20
POINTS = np.stack([np.linspace(60, 260, 68), np.full(68, 120.0)], 1).astype(np.float32)


def make_video(path, n=N) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (W, H))
    for i in range(n):
        w.write(np.full((H, W, 3), 60 + 5 * i, np.uint8))
    w.release()


def fake_process(calls):
    def process(image, t_ns):
        calls.append(t_ns)
        return Frame(frame_id=len(calls) - 1, t_capture_ns=t_ns, face=True, image_size=(W, H), landmarks=POINTS,
                     features={"jawOpen": 0.5})
    return process


def test_render_draws_every_frame_and_writes_a_contact_sheet(tmp_path):
    make_video(tmp_path / "in.mp4")
    calls: list[int] = []
    summary = render_video(tmp_path / "in.mp4", tmp_path / "out.mp4", sheet=tmp_path / "sheet.png",
                           sheet_frames=6, process=fake_process(calls), progress=False)
    assert summary.frames == N == len(calls) and summary.faces == N
    assert calls[1] - calls[0] == pytest.approx(1e9 / 30, abs=1)   # timestamps follow the video's fps
    assert summary.sheet_frames == [0, 4, 8, 11, 15, 19]
    cap = cv2.VideoCapture(str(tmp_path / "out.mp4"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    assert len(frames) == N and frames[0].shape == (H, W, 3)
    # the landmarks are in the video (mp4 blurs colours a little)
    img = frames[N // 2].astype(int)
    hits = sum(np.abs(img[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2] - LANDMARK_COLOR).max(axis=2).min() < 70
               for x, y in POINTS[::4])
    assert hits >= len(POINTS[::4]) - 1
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape[:2] == (2 * (240 + 4) + 4, 4 * (320 + 4) + 4)


def test_render_cli_reports_a_missing_video(tmp_path, capsys):
    assert main(["render", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o.mp4")]) == 1
    assert "cannot open video" in capsys.readouterr().err


@pytest.mark.shared
def test_render_a_real_clip_with_the_product_pipeline(shared_data, tmp_path):
    """The default processor is the capture pipeline: a real frontal face is found in the frames."""
    cap = cv2.VideoCapture(str(shared_data / "videos" / "d18.mp4"))
    clip = cv2.VideoWriter(str(tmp_path / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (480, 480))
    for _ in range(20):
        ok, img = cap.read()
        assert ok
        clip.write(img)
    clip.release()
    summary = render_video(tmp_path / "clip.mp4", tmp_path / "out.mp4", progress=False)
    assert summary.frames == 20 and summary.faces >= 18
