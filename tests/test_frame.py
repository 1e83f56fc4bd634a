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
    assert g.features == {"leftEyeWid": float(np.float32(0.2)), "jawOpen": 0.5}   # float32 on the wire
    np.testing.assert_array_equal(g.pose.rvec, [3.1, 0, 0])                        # float64: exact
    assert g.pose.translation[2] == 2000.0 and g.pose.reprojection_error == 1.5 and g.box == (1.0, 2.0, 3.0, 4.0)
    assert g.timings_ms["landmarks"] == float(np.float32(0.8)) and g.events == ["blink"]


def test_no_face_frame_is_small_and_explicit():
    codec = FrameCodec([], [])
    b = codec.encode(Frame(frame_id=1, t_capture_ns=5))
    g = codec.decode(b)
    assert g.face is False and g.landmarks is None and g.pose is None
    assert len(b) < 40


def _wire(codec, **changes):
    f = Frame(frame_id=1, t_capture_ns=5, face=True, landmarks=np.zeros((68, 2), np.float32),
              features={"a": 1.0}, timings_ms={"s": 2.0})
    w = codec.to_wire(f)
    for pos, value in changes.items():
        w[int(pos[1:])] = value
    return w


def test_every_field_is_checked_on_arrival():
    import msgpack
    import pytest
    codec = FrameCodec(["a"], ["s"])
    assert codec.from_wire(_wire(codec)).features == {"a": 1.0}
    bad = {"p1": "7", "p2": 1.5, "p5": 1, "p6": [640], "p7": [0, 0, "x", 1], "p8": "high",
           "p9": b"\0" * 543, "p10": b"\0" * 10, "p11": [0.0] * 14, "p12": b"\0" * 8, "p13": "blink",
           "p14": b"\0" * 3, "p16": "jpeg"}
    for pos, value in bad.items():
        with pytest.raises(ValueError):
            codec.from_wire(_wire(codec, **{pos: value}))
        with pytest.raises(ValueError):                       # the bytes path says the same
            codec.decode(msgpack.packb(_wire(codec, **{pos: value}), use_bin_type=True))
    with pytest.raises(ValueError, match="schema"):
        codec.from_wire(_wire(codec, p0=2))
    with pytest.raises(ValueError):
        codec.decode(b"\xc1")                                 # not msgpack at all


def test_newer_and_older_schemas_decode():
    codec = FrameCodec(["a"], ["s"])
    newer = codec.from_wire(_wire(codec) + ["a field from the future", 42])
    assert newer.features == {"a": 1.0}
    older = codec.from_wire(_wire(codec)[:6])              # only the always-sent header fields
    assert older.face and older.landmarks is None and older.features == {} and older.events == []


def test_decoded_fields_can_be_replaced():
    codec = FrameCodec(["a"], ["s"])
    g = codec.decode(codec.encode(Frame(frame_id=1, t_capture_ns=5, face=True, features={"a": 1.0})))
    g.features = {"a": 2.0}
    g.landmarks = np.ones((68, 2), np.float32)
    assert g.features == {"a": 2.0} and g.landmarks[0, 0] == 1.0
    assert codec.decode(codec.encode(g)).features == {"a": 2.0}


def test_decoded_frames_copy_pickle_and_replace_as_plain_frames():
    import copy
    import dataclasses
    import pickle
    codec = FrameCodec(["a"], ["s"])
    f = Frame(frame_id=3, t_capture_ns=5, face=True, image_size=(64, 48), landmarks=np.ones((68, 2), np.float32),
              features={"a": 1.0}, events=["blink"], timings_ms={"s": 2.0})
    g = codec.decode(codec.encode(f))
    g.frame_id, g.events = 4, ["wink_left"]                  # scalars are writable too
    for h in (copy.copy(g), copy.deepcopy(g), pickle.loads(pickle.dumps(g)), dataclasses.replace(g, face=False)):
        assert type(h) is Frame
        assert (h.frame_id, h.image_size, h.events, h.features) == (4, (64, 48), ["wink_left"], {"a": 1.0})
        np.testing.assert_array_equal(h.landmarks, f.landmarks)
    assert dataclasses.replace(g, face=False).face is False and g.face is True
    assert codec.decode(codec.encode(g)).frame_id == 4


def test_a_bad_field_is_named_in_the_error():
    import pytest
    codec = FrameCodec(["a", "b"], ["s"])
    with pytest.raises(ValueError, match="features"):
        codec.from_wire(_wire(codec, p12=b"\0" * 4))
    with pytest.raises(ValueError, match="landmarks"):
        codec.from_wire(_wire(codec, p9=b"\0" * 8))
