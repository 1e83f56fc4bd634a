"""The terminal dashboard: what it shows, in place on a terminal, plain lines elsewhere, and run()."""

from __future__ import annotations

import io
import re

import numpy as np
from rich.console import Console

from facemocap.client.terminal_view import StreamStats, TerminalView, bar, plain_line, render_dashboard, run
from facemocap.protocol.frame import Frame, Pose
from facemocap.protocol.status import RpcError, StatusCode

FEATURES = {"eyeBlinkLeft": 0.9, "eyeBlinkRight": 0.1, "jawOpen": 0.5, "mouthSmileLeft": 0.25,
            "browInnerUp": 0.75, "leftEyeWid": 0.21}


def frame(i: int, t_ns: int | None = None, events=(), face=True) -> Frame:
    pose = Pose(np.array([3.1, 0.0, 0.0]), (0.0, 1.0, 0.0, 0.0), (12.3, -4.0, 1.5), np.zeros(3), 0.4)
    return Frame(frame_id=i, t_capture_ns=i * 16_666_667 if t_ns is None else t_ns, face=face,
                 face_confidence=0.97 if face else None, pose=pose if face else None,
                 features=dict(FEATURES) if face else {}, events=list(events))


def screen(renderable, width=140) -> str:
    c = Console(file=io.StringIO(), width=width, force_terminal=True, color_system=None)
    c.print(renderable)
    return c.file.getvalue()


def test_bar_fills_by_value_and_clips():
    assert bar(0.5, 10) == "█████░░░░░" and bar(2.0, 4) == "████" and bar(-1, 4) == "░░░░"
    assert bar(float("nan"), 3) == "   "


def test_stats_count_fps_drops_and_latency():
    s = StreamStats()
    for k, i in enumerate([0, 1, 2, 5, 6]):          # 3 and 4 were dropped
        s.update(frame(i, t_ns=i * 16_666_667), now_ns=k * 20_000_000 + i * 16_666_667 + 4_000_000)
    assert s.frames == 5 and s.drops == 2
    assert abs(s.capture_fps - 60.0) < 0.5
    assert abs(s.latency_ms - 84.0) < 1e-6
    assert s.fps > 0


def test_latency_uses_the_clock_offset_and_the_receive_stamp():
    s = StreamStats()
    f = frame(1, t_ns=5_000_000_000)
    f.t_received_ns = 1_000_000_000 + 2_500_000      # our clock; the daemon's runs 4 s ahead
    s.update(f, clock_offset_ns=4_000_000_000)
    assert abs(s.latency_ms - 2.5) < 1e-9


def test_latency_from_another_clock_is_not_shown():
    s = StreamStats()
    s.update(frame(1, t_ns=10**18), now_ns=5)   # capture "after" receipt: a different clock
    assert s.latency_ms is None and "latency=n/a" in plain_line(s)


def test_dashboard_shows_pose_features_and_lit_events():
    s = StreamStats(state="connected")
    s.update(frame(7, events=["blink"]), now_ns=10**9)
    text = screen(render_dashboard(s, now_s=1.1))
    assert "connected" in text and "frame #7" in text
    assert "face  YES" in text and "yaw  +12.3°" in text and "pitch   -4.0°" in text
    for heading in ("Eyes", "Mouth", "Brows"):
        assert heading in text
    assert re.search(r"eyeBlinkLeft\s+█{18}░{2}\s+0\.90", text)
    assert re.search(r"browInnerUp\s+█{15}░{5}\s+0\.75", text)
    assert "BLINK" in text and "WINK LEFT" in text
    # lit events are drawn highlighted, others dim: compare the styles in a colour render
    c = Console(file=io.StringIO(), width=140, force_terminal=True, color_system="standard")
    c.print(render_dashboard(s, now_s=1.1))
    coloured = c.file.getvalue()
    assert re.search(r"\x1b\[[0-9;]*43m BLINK ", coloured)            # yellow background
    assert not re.search(r"\x1b\[[0-9;]*43m WINK LEFT ", coloured)
    later = screen(render_dashboard(s, now_s=5.0))
    assert "BLINK" in later   # still listed, no longer lit


def test_no_face_is_explicit_and_the_bars_stay_empty():
    s = StreamStats(state="connected")
    s.update(frame(2))
    s.update(frame(3, face=False))
    text = screen(render_dashboard(s))
    assert "face  NO" in text and "yaw" not in text
    assert re.search(r"jawOpen\s+–", text) and "0.50" not in text


def test_on_a_terminal_the_view_redraws_in_place():
    out = io.StringIO()
    view = TerminalView(Console(file=out, width=140, force_terminal=True, color_system=None))
    assert not view.plain
    with view:
        view.consume(frame(i, events=["blink"] if i == 3 else []) for i in range(5))
    text = out.getvalue()
    assert "\x1b[2K" in text and "\x1b[1A" in text   # erase line + cursor up: drawn over itself
    assert text.count("frame #4") >= 1


def test_not_a_terminal_gives_plain_lines():
    out = io.StringIO()
    view = TerminalView(out, plain_interval_s=0.0)
    assert view.plain
    with view:
        view.consume(frame(i) for i in range(3))
    lines = [l for l in out.getvalue().splitlines() if "frame=" in l]
    assert len(lines) == 3 and "\x1b" not in out.getvalue()
    assert "frame=2 face=yes yaw=+12.3 pitch=-4.0 roll=+1.5" in lines[-1]
    assert "eyeBlinkLeft=0.90" in lines[-1] and "jawOpen=0.50" in lines[-1]


class FakeClient:
    def __init__(self, batches):
        self.batches = batches

    def __call__(self, host, port, **kw):
        self.kw = kw
        if not self.batches:
            raise RpcError(StatusCode.UNAVAILABLE, f"cannot connect to {host}:{port}: refused")
        self.current = self.batches.pop(0)
        return self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def subscribe(self, **kw):
        self.sub_kw = kw
        for item in self.current:
            if isinstance(item, Exception):
                raise item
            yield item


def test_run_reports_a_daemon_that_is_not_there(capsys):
    out = io.StringIO()
    assert run("127.0.0.1", 1, out=out, connect=FakeClient([])) == 1
    err = capsys.readouterr().err
    assert "cannot connect to 127.0.0.1:1" in err and "facemocap serve" in err


def test_run_explains_a_missing_token(capsys):
    class Refusing(FakeClient):
        def __call__(self, host, port, **kw):
            raise RpcError(StatusCode.UNAUTHENTICATED, "bad token")
    assert run("127.0.0.1", 2, out=io.StringIO(), connect=Refusing([])) == 1
    assert "--token" in capsys.readouterr().err


def test_run_reconnects_after_a_lost_connection_and_ends_with_the_stream():
    out = io.StringIO()
    fake = FakeClient([[frame(0), frame(1), RpcError(StatusCode.UNAVAILABLE, "reset by peer")], [frame(2), frame(3)]])
    assert run("127.0.0.1", 7000, token="secret", out=out, plain=True, connect=fake) == 0
    text = out.getvalue()
    assert "disconnected (reset by peer)" in text and "stream ended" in text
    assert fake.kw["token"] == "secret" and fake.sub_kw["policy"] == "latest"


def test_bars_fit_the_terminal_width_without_cutting_values():
    names = ["eyeBlinkLeft", "eyeBlinkRight", "leftEyeWid", "browInnerUp", "browOuterUpRight", "jawOpen",
             "mouthSmileLeft", "mouthWid", "earLeft", "earRight"]
    s = StreamStats(state="connected")
    f = frame(1)
    f.features = {n: 0.5 for n in names}
    s.update(f)
    for width in (60, 90, 140, 200):
        text = screen(render_dashboard(s), width=width)
        assert "…" not in text
        assert text.count("0.50") == len(names), f"a value is missing at width {width}"
        assert max(len(line) for line in text.splitlines()[2:]) <= width
    wide, narrow = screen(render_dashboard(s), width=200), screen(render_dashboard(s), width=60)
    assert re.search(r"Eyes\s+Brows\s+Mouth\s+Other", wide)            # side by side
    assert not re.search(r"Eyes\s+Brows", narrow)                      # wrapped below


def test_a_face_without_landmarks_says_so():
    s = StreamStats(state="connected")
    s.update(Frame(frame_id=1, t_capture_ns=0, face=True, box=(0.0, 0.0, 10.0, 10.0)))
    assert "box only: no landmarks" in screen(render_dashboard(s))
