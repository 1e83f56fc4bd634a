"""Latency recording for ``facemocap bench``: HDR histograms, corrected for coordinated omission.

A subscriber measures only the frames it receives. Under the latest-wins policy the frames it
missed while it was busy are never measured, so a naive histogram hides exactly the moments that
were slow (Gil Tene's "coordinated omission"). We count every *captured* frame instead: a missed
frame k is seen, at the earliest, when a newer frame m arrives, so its latency is
``t_received(m) - t_capture(k)``. Capture times of missed frames are interpolated between the
neighbouring received frames (exact for a steadily paced source).

Values are recorded in microseconds in an HdrHistogram (3 significant figures, up to 60 s), the
standard structure for this: bounded memory for any run length, exact merging across subscribers,
and a portable encoded form that HdrHistogram tools in other languages can read.
"""

from __future__ import annotations

from dataclasses import dataclass, field

try:
    from hdrh.histogram import HdrHistogram
except ImportError:  # optional benchmark extra, never a runtime dependency
    HdrHistogram = None

HIGHEST_US = 60_000_000    # 60 s: anything slower is clamped (and still counted)
SIGNIFICANT_FIGURES = 3
PERCENTILES = {"p50": 50.0, "p90": 90.0, "p99": 99.0}


def require_hdrh() -> None:
    if HdrHistogram is None:
        raise RuntimeError("the latency bench needs the 'hdrhistogram' package: "
                           "pip install 'facemocap[bench]'")


def new_histogram() -> "HdrHistogram":
    require_hdrh()
    return HdrHistogram(1, HIGHEST_US, SIGNIFICANT_FIGURES)


def record_us(hist: "HdrHistogram", value_us: float, count: int = 1) -> None:
    """Record a latency; values outside the trackable range are clamped, never silently lost."""
    hist.record_value(min(max(int(round(value_us)), 1), HIGHEST_US), count)


def summary_ms(hist: "HdrHistogram") -> dict[str, float | None]:
    """``{"p50", "p90", "p99", "max"}`` in milliseconds (``None`` when nothing was recorded)."""
    if hist.get_total_count() == 0:
        return {**{k: None for k in PERCENTILES}, "max": None}
    out = {k: hist.get_value_at_percentile(p) / 1000.0 for k, p in PERCENTILES.items()}
    out["max"] = hist.get_max_value() / 1000.0
    return out


def merged(encoded: list[str]) -> "HdrHistogram":
    """One histogram from several encoded ones (e.g. every subscriber of a configuration)."""
    hist = new_histogram()
    for e in encoded:
        hist.decode_and_add(e)
    return hist


@dataclass
class SubscriberRecorder:
    """What one subscriber measured: end-to-end and transport latency, drops, per-stage times.

    ``e2e``: capture → decoded in the subscriber, corrected for coordinated omission.
    ``transport``: published → decoded, for the frames actually delivered (a missed frame was
    never put on this subscriber's wire, so it has no transport time; it is counted in ``missed``).
    """

    e2e: "HdrHistogram" = field(default_factory=new_histogram)
    transport: "HdrHistogram" = field(default_factory=new_histogram)
    stages: dict[str, "HdrHistogram"] = field(default_factory=dict)
    record_stages: bool = False
    received: int = 0
    missed: int = 0            # frame ids skipped between received frames (drops seen here)
    out_of_order: int = 0
    first_id: int | None = None
    last_id: int | None = None
    first_capture_ns: int | None = None
    last_capture_ns: int | None = None

    def record(self, frame_id: int, t_capture_ns: int, t_published_ns: int, t_received_ns: int,
               timings_ms: dict[str, float] | None = None) -> None:
        e2e_us = (t_received_ns - t_capture_ns) / 1000.0
        if self.last_id is not None and frame_id <= self.last_id:
            self.out_of_order += 1     # never happens on one TCP stream; counted, not hidden
            return
        if self.last_id is not None and frame_id > self.last_id + 1:
            gap = frame_id - self.last_id
            step_us = (t_capture_ns - self.last_capture_ns) / 1000.0 / gap
            for j in range(1, gap):    # frame (frame_id - j) was captured j steps earlier
                record_us(self.e2e, e2e_us + j * step_us)
            self.missed += gap - 1
        record_us(self.e2e, e2e_us)
        record_us(self.transport, (t_received_ns - t_published_ns) / 1000.0)
        if self.record_stages and timings_ms:
            for name, ms in timings_ms.items():
                if name not in self.stages:
                    self.stages[name] = new_histogram()
                record_us(self.stages[name], ms * 1000.0)
        self.received += 1
        if self.first_id is None:
            self.first_id, self.first_capture_ns = frame_id, t_capture_ns
        self.last_id, self.last_capture_ns = frame_id, t_capture_ns

    def source_rate_fps(self) -> float | None:
        """Frames the daemon produced per second over this subscriber's window (from frame ids)."""
        if self.first_id is None or self.last_capture_ns == self.first_capture_ns:
            return None
        return (self.last_id - self.first_id) * 1e9 / (self.last_capture_ns - self.first_capture_ns)

    def to_dict(self) -> dict:
        """Plain data (encoded histograms) to send from a subscriber process to the bench."""
        return {"e2e": self.e2e.encode().decode(), "transport": self.transport.encode().decode(),
                "stages": {k: h.encode().decode() for k, h in self.stages.items()},
                "received": self.received, "missed": self.missed, "out_of_order": self.out_of_order,
                "fps": self.source_rate_fps()}
