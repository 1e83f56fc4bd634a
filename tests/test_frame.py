import numpy as np

from facemocap.protocol.frame import Frame, FrameCodec, Pose


def test_frame_round_trip_keeps_every_field():
    codec = FrameCodec(["leftEyeWid", "jawOpen"], ["detect", "landmarks"])
    pts = np.random.default_rng(0).random((68, 2), dtype=np.float32) * 640
    f = Frame(frame_id=7, t_capture_ns=10, t_processed_ns=20, t_published_ns=30, face=True,
              image_size=(640, 480), box=(1.0, 2.0, 3.0, 4.0), face_confidence=0.9, landmarks=pts,
              confidence=np.ones(68, np.float32),
              pose=Pose(np.array([3.1, 0, 0]), (0.0, 1.0, 0.0, 0.0), (1.0, 2.0, 3.0), np.array([0, 0, 2000.0]), 1.5),
              features={"leftEyeWid": 0.2, "jawOpen": 0.5}, events=["blink"],
              timings_ms={"detect": 0.0, "landmarks": 0.8})
    g = codec.decode(codec.encode(f))
    assert g.frame_id == 7 and g.face and g.image_size == (640, 480)
    np.testing.assert_array_equal(g.landmarks, pts)
    assert g.pose.quaternion == (0.0, 1.0, 0.0, 0.0)
    assert g.features == {"leftEyeWid": 0.2, "jawOpen": 0.5}
    assert g.timings_ms["landmarks"] == 0.8 and g.events == ["blink"]


def test_no_face_frame_is_small_and_explicit():
    codec = FrameCodec([], [])
    b = codec.encode(Frame(frame_id=1, t_capture_ns=5))
    g = codec.decode(b)
    assert g.face is False and g.landmarks is None and g.pose is None
    assert len(b) < 40
