"""facemocap export: formats from a file, a cut file (warning), a file that is not a recording (error)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from facemocap.cli import main
from facemocap.client.export import livelinkface_timecode
from facemocap.protocol.frame import Frame, Pose
from facemocap.protocol.recording import RecordingHeader, RecordingWriter

NAMES = ["jawOpen", "eyeBlinkLeft"]


def write_take(path, n: int, close: bool = True) -> None:
    w = RecordingWriter(path, RecordingHeader(NAMES, []))
    for i in range(n):
        w.write(Frame(frame_id=100 + i, t_capture_ns=10**9 + i * 33_333_333, face=True, image_size=(640, 480),
                      landmarks=np.zeros((68, 2), np.float32),
                      pose=Pose(np.zeros(3), (1.0, 0.0, 0.0, 0.0), (float(i), 0.0, 0.0), np.zeros(3), 0.0),
                      features={"jawOpen": i / 10, "eyeBlinkLeft": 0.0}))
    if close:
        w.close()


def test_export_csv_beside_the_recording(tmp_path, capsys):
    take = tmp_path / "take.fmcap"
    write_take(take, 5)
    assert main(["export", str(take), "--format", "csv"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "take.csv")))
    assert [int(r["frame_id"]) for r in rows] == [100, 101, 102, 103, 104]
    assert [float(r["jawOpen"]) for r in rows] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert float(rows[3]["t_capture_s"]) == pytest.approx(0.1, abs=1e-6)
    assert "exported 5 frames as csv" in capsys.readouterr().err


def test_export_jsonl_to_stdout(tmp_path, capsys):
    take = tmp_path / "take.fmcap"
    write_take(take, 3)
    assert main(["export", str(take), "--format", "jsonl", "--out", "-"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [json.loads(l)["frame_id"] for l in lines] == [100, 101, 102]


def test_export_livelinkface_file_name(tmp_path):
    take = tmp_path / "take.fmcap"
    write_take(take, 3)
    assert main(["export", str(take), "--format", "livelinkface"]) == 0
    text = (tmp_path / "take.livelinkface.csv").read_text()
    assert text.startswith("Timecode,BlendShapeCount,EyeBlinkLeft,") and len(text.splitlines()) == 4


def test_a_cut_recording_exports_up_to_the_cut_with_a_warning(tmp_path, capsys):
    take = tmp_path / "cut.fmcap"
    write_take(take, 6, close=False)
    data = take.read_bytes()
    take.write_bytes(data[:-7])            # the kill landed inside the last frame
    assert main(["export", str(take), "--format", "csv", "--out", str(tmp_path / "cut.csv")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "read 5 complete frames up to the cut" in err
    assert len(list(csv.DictReader(open(tmp_path / "cut.csv")))) == 5


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path, capsys):
    bogus = tmp_path / "notes.fmcap"
    bogus.write_text("Timecode,BlendShapeCount\n")
    assert main(["export", str(bogus)]) == 1
    err = capsys.readouterr().err
    assert "not a facemocap recording" in err and "Traceback" not in err
    assert not (tmp_path / "notes.csv").exists()          # nothing half-written
    assert main(["export", str(tmp_path / "missing.fmcap")]) == 1
    assert "No such file" in capsys.readouterr().err


def test_livelinkface_timecode_format():
    assert livelinkface_timecode(3600 * 7 + 60 * 44 + 57 + 2.944 / 60, 60) == "07:44:57:02.944"
    assert livelinkface_timecode(0.5, 30) == "00:00:00:15.000"


def test_export_never_overwrites_the_recording(tmp_path, capsys):
    take = tmp_path / "take.csv"           # a recording with an unlucky name
    write_take(take, 2)
    before = take.read_bytes()
    assert main(["export", str(take), "--format", "csv"]) == 1
    assert "is the recording itself" in capsys.readouterr().err and take.read_bytes() == before
    assert main(["export", str(take), "--out", str(tmp_path / "no" / "dir.csv")]) == 1
    assert "cannot write" in capsys.readouterr().err
