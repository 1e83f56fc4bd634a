"""``facemocap view``: a live terminal dashboard of the stream (one ordinary subscriber).

Connection state, fps, latency from capture, drops, face, yaw/pitch/roll, blink/wink lights and a
bar per feature, grouped as eyes / mouth / brows. Redraws in place (rich's Live) on a terminal;
prints one plain line per interval when stdout is a file or a pipe.

``run(host, port, token=None) -> int`` is the entry point ``facemocap demo`` calls.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.text import Text

from facemocap.client.overlay import group_features
from facemocap.protocol.frame import Frame

EVENT_HOLD_S = 0.5            # a one-frame event stays lit this long, so eyes can catch it
REDRAW_HZ = 15                # the terminal needs no more; frames arrive faster
BAR_WIDTH = 20
STANDARD_EVENTS = ("blink", "wink_left", "wink_right")


@dataclass
class StreamStats:
    """What the dashboard shows about the stream, updated per received frame."""

    state: str = "connecting"
    frames: int = 0
    drops: int = 0                   # frame ids skipped (latest-wins drops, or lost frames)
    fps: float = 0.0                 # frames received per second, last second
    capture_fps: float = 0.0         # frames captured per second by the daemon (from t_capture_ns)
    latency_ms: float | None = None  # receive time - capture time, in the daemon's clock
    last: Frame | None = None
    event_seen: dict[str, float] = field(default_factory=dict)   # event -> receive time (s)
    feature_names: list[str] = field(default_factory=list)       # last seen: bars stay when the face goes
    _arrivals: deque = field(default_factory=lambda: deque(maxlen=240))

    def update(self, frame: Frame, now_ns: int | None = None, clock_offset_ns: int = 0) -> None:
        """``now_ns``: when it was received (default: the client's stamp, else now), our monotonic
        clock; ``clock_offset_ns``: the daemon's monotonic clock minus ours (0 on the same machine)."""
        if now_ns is None:
            now_ns = getattr(frame, "t_received_ns", None) or time.monotonic_ns()
        prev = self.last
        if prev is not None and frame.frame_id > prev.frame_id:
            self.drops += frame.frame_id - prev.frame_id - 1
            dt = frame.t_capture_ns - prev.t_capture_ns
            if dt > 0:
                rate = (frame.frame_id - prev.frame_id) * 1e9 / dt
                self.capture_fps = rate if not self.capture_fps else 0.9 * self.capture_fps + 0.1 * rate
        self.frames += 1
        self.last = frame
        self._arrivals.append(now_ns)
        while self._arrivals and now_ns - self._arrivals[0] > 1_000_000_000:
            self._arrivals.popleft()
        span = (self._arrivals[-1] - self._arrivals[0]) / 1e9
        self.fps = (len(self._arrivals) - 1) / span if span > 0 else 0.0
        latency = (now_ns + clock_offset_ns - frame.t_capture_ns) / 1e6
        # Nonsense (negative, huge) when the clocks are unrelated: say n/a rather than lie.
        self.latency_ms = latency if 0 <= latency < 60_000 else None
        for event in frame.events:
            self.event_seen[event] = now_ns / 1e9
        if frame.features:
            self.feature_names = list(frame.features)

    def lit_events(self, now_s: float | None = None) -> list[str]:
        now_s = time.monotonic() if now_s is None else now_s
        return [e for e, t in self.event_seen.items() if now_s - t <= EVENT_HOLD_S]


def bar(value: float, width: int = BAR_WIDTH) -> str:
    """A text bar; 0..1 fills it (values outside are clipped, NaN is blank)."""
    if value != value:  # NaN
        return " " * width
    filled = round(width * min(1.0, max(0.0, value)))
    return "█" * filled + "░" * (width - filled)


def _fmt_latency(stats: StreamStats) -> str:
    return "n/a" if stats.latency_ms is None else f"{stats.latency_ms:.1f} ms"


def render_dashboard(stats: StreamStats, title: str = "facemocap", now_s: float | None = None) -> Group:
    """The dashboard as a rich renderable (pure: the same stats give the same picture)."""
    f = stats.last
    connected = stats.state == "connected"
    head = Text()
    head.append(f"{title}  ", style="bold")
    head.append("● " + stats.state, style="green" if connected else "yellow")
    head.append(f"   fps {stats.fps:5.1f}")
    if stats.capture_fps:
        head.append(f" (capture {stats.capture_fps:4.1f})", style="dim")
    head.append(f"   latency {_fmt_latency(stats)}   drops {stats.drops}")
    if f is not None:
        head.append(f"   frame #{f.frame_id}", style="dim")

    pose = Text()
    if f is None:
        pose.append("waiting for the first frame…", style="dim")
    elif not f.face:
        pose.append("face  NO", style="bold red")
    else:
        pose.append("face  YES", style="bold green")
        if f.face_confidence is not None:
            pose.append(f" ({f.face_confidence:.2f})", style="dim")
        if f.pose is not None:
            yaw, pitch, roll = f.pose.euler_deg
            pose.append(f"   yaw {yaw:+6.1f}°  pitch {pitch:+6.1f}°  roll {roll:+6.1f}°")
        elif f.landmarks is None:
            pose.append("   box only: no landmarks (is the landmark model missing?)", style="yellow")
    pose.append("    ")
    lit = set(stats.lit_events(now_s))
    shown = list(STANDARD_EVENTS) + sorted(set(stats.event_seen) - set(STANDARD_EVENTS))
    for event in shown:
        label = event.replace("_", " ").upper()
        pose.append(f" {label} ", style="bold black on yellow" if event in lit else "dim")
        pose.append(" ")

    parts: list = [head, pose]
    if f is not None and stats.feature_names:
        parts.append(FeatureBars({n: f.features.get(n, float("nan")) for n in stats.feature_names}))
    return Group(*parts)


class FeatureBars:
    """Feature bars grouped under headings, as many groups side by side as the terminal's width
    allows (the rest wrap below), bars as wide as fit (up to BAR_WIDTH)."""

    GAP = 2

    def __init__(self, values: dict[str, float]):
        self.values = values
        self.groups = group_features(values)

    def __rich_console__(self, console, options):
        name_w = max(len(n) for n in self.values)
        min_cell = name_w + 1 + 8 + 6            # name, an 8-cell bar, " 0.00"
        per_row = max(1, min(len(self.groups), (options.max_width + self.GAP) // (min_cell + self.GAP)))
        cell = (options.max_width + self.GAP) // per_row - self.GAP
        bar_w = max(4, min(BAR_WIDTH, cell - name_w - 7))
        headings = list(self.groups)
        width = name_w + 1 + bar_w + 6           # every cell the same width: plain padding, no Table
        pad = " " * self.GAP
        for k in range(0, len(headings), per_row):
            chunk = headings[k:k + per_row]
            title = Text(pad.join(h.capitalize().ljust(width) for h in chunk).rstrip(), style="bold")
            yield title
            columns = [self.groups[h] for h in chunk]
            for r in range(max(len(c) for c in columns)):
                line = Text()
                for j, col in enumerate(columns):
                    if j:
                        line.append(pad)
                    line.append_text(self._cell(col[r], name_w, bar_w) if r < len(col) else Text(" " * width))
                line.rstrip()
                yield line

    def _cell(self, name: str, name_w: int, bar_w: int) -> Text:
        v = self.values[name]
        drawn = bar(v, bar_w)
        filled = drawn.count("█")
        cell = Text(f"{name:<{name_w}} ")
        cell.append(drawn[:filled], style="green")
        cell.append(drawn[filled:], style="grey35")
        cell.append(f" {v:5.2f}" if v == v else "     –")
        return cell


def plain_line(stats: StreamStats) -> str:
    """One line for logs and pipes: the same facts, no redraw."""
    f = stats.last
    parts = [f"state={stats.state}", f"fps={stats.fps:.1f}", f"latency={_fmt_latency(stats)}",
             f"drops={stats.drops}"]
    if f is not None:
        parts.append(f"frame={f.frame_id}")
        parts.append(f"face={'yes' if f.face else 'no'}")
        if f.face and f.pose is not None:
            yaw, pitch, roll = f.pose.euler_deg
            parts.append(f"yaw={yaw:+.1f} pitch={pitch:+.1f} roll={roll:+.1f}")
        for name in sum(group_features(f.features).values(), []):
            parts.append(f"{name}={f.features[name]:.2f}")
    lit = stats.lit_events()
    if lit:
        parts.append("events=" + ",".join(lit))
    return " ".join(parts)


class TerminalView:
    """Consumes frames and draws them: in place on a terminal, plain lines elsewhere."""

    def __init__(self, out: TextIO | Console | None = None, *, title: str = "facemocap",
                 plain: bool | None = None, plain_interval_s: float = 1.0):
        self.console = out if isinstance(out, Console) else Console(file=out or sys.stdout, highlight=False)
        self.plain = (not self.console.is_terminal) if plain is None else plain
        self.stats = StreamStats()
        self.title = title
        self.plain_interval_s = plain_interval_s
        self._live: Live | None = None
        self._last_draw = 0.0

    def __enter__(self) -> "TerminalView":
        if not self.plain:
            self._live = Live(self._renderable(), console=self.console, auto_refresh=False,
                              redirect_stdout=False, redirect_stderr=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.update(self._renderable(), refresh=True)
            self._live.__exit__(None, None, None)
            self._live = None

    def _renderable(self):
        return render_dashboard(self.stats, self.title)

    def set_state(self, state: str) -> None:
        if state == self.stats.state:
            return
        self.stats.state = state
        self.draw(force=True)

    def show(self, frame: Frame, clock_offset_ns: int = 0) -> None:
        self.stats.update(frame, clock_offset_ns=clock_offset_ns)
        self.draw(force=bool(frame.events))

    def draw(self, force: bool = False) -> None:
        now = time.monotonic()
        interval = self.plain_interval_s if self.plain else 1.0 / REDRAW_HZ
        if not force and now - self._last_draw < interval:
            return
        self._last_draw = now
        if self.plain:
            self.console.print(plain_line(self.stats), soft_wrap=True, markup=False)
        elif self._live is not None:
            self._live.update(self._renderable(), refresh=True)

    def consume(self, frames: Iterable[Frame]) -> None:
        """Show every frame of an iterator (frames from the same machine's daemon)."""
        self.set_state("connected")
        for frame in frames:
            self.show(frame)


def follow_stream(host: str, port: int, token: str | None,
                  on_frame: Callable[[Frame, int], None], on_state: Callable[[str], None], *,
                  preview: bool = False, retry: bool = True, program: str = "facemocap view",
                  connect: Callable[..., object] | None = None) -> int:
    """Subscribe (latest-wins) and hand each frame to ``on_frame(frame, clock_offset_ns)`` until
    Ctrl-C or the end of the stream (0), or until the daemon cannot be reached or refuses us (1,
    with the reason on stderr). After a first successful connection, a lost connection is
    reported through ``on_state`` and retried with backoff. Shared by the terminal and web views.
    """
    from facemocap.protocol.status import RETRYABLE, RpcError, StatusCode

    if connect is None:
        from facemocap.client import Client  # late: the drawing code needs no connection
        connect = Client
    ever_connected, backoff = False, 0.5
    while True:
        try:
            on_state("connecting")
            with connect(host, port, token=token, timeout=5) as client:
                ever_connected, backoff = True, 0.5
                on_state("connected")
                for frame in client.subscribe(policy="latest", preview=preview):
                    on_frame(frame, getattr(client, "clock_offset_ns", 0))
            on_state("stream ended")
            return 0
        except KeyboardInterrupt:
            return 0
        except (RpcError, OSError) as e:
            reason = e.message if isinstance(e, RpcError) else (str(e) or type(e).__name__)
            lost = isinstance(e, OSError) or e.code in RETRYABLE
            if not (lost and ever_connected and retry):
                on_state("cannot connect" if lost else "refused")
                hint = ("Is the daemon running?  Start it with `facemocap serve` (or `facemocap demo`)."
                        if lost else "")
                if isinstance(e, RpcError) and e.code == StatusCode.UNAUTHENTICATED:
                    hint = "The daemon wants a token: pass --token (the one it was started with)."
                print(f"{program}: {host}:{port}: {e}\n{hint}".rstrip(), file=sys.stderr)
                return 1
            on_state(f"disconnected ({reason}); retrying in {backoff:.1f} s")
            try:
                time.sleep(backoff)
            except KeyboardInterrupt:
                return 0
            backoff = min(backoff * 2, 5.0)


def run(host: str, port: int, token: str | None = None, *, out: TextIO | Console | None = None,
        plain: bool | None = None, retry: bool = True, connect: Callable[..., object] | None = None) -> int:
    """The terminal dashboard of the daemon at host:port until Ctrl-C (0), or 1 when it cannot be
    reached (the reason on stderr). This is what ``facemocap demo`` and ``facemocap view`` call."""
    view = TerminalView(out, title=f"facemocap {host}:{port}", plain=plain)
    with view:
        return follow_stream(host, port, token, view.show, view.set_state, retry=retry, connect=connect)
