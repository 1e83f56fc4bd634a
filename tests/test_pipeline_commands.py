"""`facemocap process` and `facemocap landmarks` through the real CLI entry point (PLACEHOLDER model:
the format and plumbing are checked, not accuracy)."""

import json

import cv2
import numpy as np
import pytest

from facemocap.cli import main
from facemocap.server.commands import load_config
from facemocap.server.placeholder import write_placeholder_model


@pytest.fixture(scope="module")
def placeholder(tmp_path_factory):
    return str(write_placeholder_model(tmp_path_factory.mktemp("m") / "p.onnx"))


@pytest.fixture
def clip(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (96, 72))
    for i in range(5):
        w.write(np.full((72, 96, 3), 60 + 20 * i, np.uint8))
    w.release()
    return path


def test_process_writes_one_documented_line_per_frame(tmp_path, clip, placeholder, capsys):
    out = tmp_path / "out.jsonl"
    assert main(["process", str(clip), "--out", str(out), "--model", placeholder]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["frame"] for r in rows] == list(range(5))
    assert rows[1]["t"] == pytest.approx(1 / 25)
    for r in rows:
        assert {"frame", "face", "points", "pose", "features"} <= set(r)
        assert r["face"] is False and r["points"] is None and r["pose"] is None and r["features"] == {}
    err = capsys.readouterr().err
    assert "5/5 frames" in err and "face on 0" in err


def test_frame_record_of_a_face_frame_has_the_documented_shape():
    from facemocap.protocol.frame import Frame, Pose
    from facemocap.server.commands import frame_record
    pose = Pose(np.array([3.1, 0.0, 0.1]), (0.01, 0.99, 0.0, 0.05), (10.0, -5.0, 2.0), np.array([1.0, 2.0, 600.0]), 1.5)
    f = Frame(frame_id=7, t_capture_ns=2_000_000_000, face=True, landmarks=np.zeros((68, 2), np.float32) + 3,
              pose=pose, features={"leftEyeWid": 0.21, "jawOpen": 0.5}, events=["blink"], box=(1, 2, 3, 4),
              face_confidence=0.9)
    r = json.loads(json.dumps(frame_record(f)))
    assert r["frame"] == 7 and r["t"] == 2.0 and r["face"] is True
    assert len(r["points"]) == 68 and r["points"][0] == [3.0, 3.0]
    assert r["pose"]["quaternion"] == [0.01, 0.99, 0.0, 0.05] and r["pose"]["euler_deg"] == [10.0, -5.0, 2.0]
    assert r["pose"]["translation"] == [1.0, 2.0, 600.0]
    assert r["features"] == {"leftEyeWid": 0.21, "jawOpen": 0.5} and r["events"] == ["blink"]


def test_process_cascade_only_marks_faces_without_points(tmp_path, shared_data):
    cap = cv2.VideoCapture(str(shared_data / "videos" / "d18.mp4"))
    short = tmp_path / "d18_first8.avi"
    w = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (480, 480))
    for _ in range(8):
        w.write(cap.read()[1])
    w.release()
    cap.release()
    out = tmp_path / "d18.jsonl"
    assert main(["process", str(short), "--out", str(out), "--model", str(tmp_path / "absent.onnx"),
                 "--no-progress"]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 8
    assert all(r["face"] and r["points"] is None and len(r["box"]) == 4 for r in rows)


def test_process_missing_video_fails_clearly(tmp_path, capsys):
    assert main(["process", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o.jsonl")]) == 1
    assert "nope.mp4" in capsys.readouterr().err


def test_landmarks_many_images_one_line_each(tmp_path, placeholder, capsys):
    a = tmp_path / "a.png"
    cv2.imwrite(str(a), np.full((200, 200, 3), 180, np.uint8))
    missing = tmp_path / "missing.png"
    assert main(["landmarks", str(a), str(missing), "--box", "50,40,150,160", "--json", "--model", placeholder]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["image"] for r in lines] == [str(a), str(missing)]
    assert len(lines[0]["points"]) == 68 and lines[0]["box"] == [50, 40, 150, 160]
    assert lines[1]["points"] is None and "error" in lines[1]


def test_landmarks_bad_box_and_missing_model(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["landmarks", "x.png", "--box", "1,2,3"])
    assert main(["landmarks", "x.png", "--model", str(tmp_path / "none.onnx")]) == 1
    assert "no landmark model" in capsys.readouterr().err


def test_config_files_are_validated(tmp_path):
    good = tmp_path / "c.toml"
    good.write_text('source = "camera:0"\nport = 5000\nfilter = "kalman"\n')
    assert load_config(str(good)) == {"source": "camera:0", "port": 5000, "filter": "kalman"}
    bad = tmp_path / "c.json"
    bad.write_text('{"sauce": 1}')
    with pytest.raises(SystemExit, match="unknown keys"):
        load_config(str(bad))
    broken = tmp_path / "b.json"
    broken.write_text("{")
    with pytest.raises(SystemExit, match="not valid JSON"):
        load_config(str(broken))
