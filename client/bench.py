"""``facemocap bench``: end-to-end latency of the daemon with N subscribers, and peers side by side.

The bench starts the daemon (``facemocap serve``) in its own process, so that its CPU and memory are
its own, attaches subscribers from worker processes, and for each configuration measures over the
same window: capture → decoded-in-subscriber latency (``e2e``, HDR histogram corrected for
coordinated omission, see ``latency.py``), published → decoded (``transport``), per-stage pipeline
times, achieved versus source fps, drops per subscriber, and the daemon's CPU% and RSS. One host,
one monotonic clock: the daemon stamps frames with ``time.monotonic_ns`` and so do subscribers.

Scenarios: ``steady`` (N subscribers), ``stalled`` (N subscribers plus one that subscribes and never
reads: the others must not notice), ``churn`` (N subscribers while another joins and leaves in a
loop), ``queue`` (N subscribers on the lossless queue policy instead of latest-wins).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import math
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from facemocap import __version__
from facemocap.client import bench_peers
from facemocap.client.latency import SubscriberRecorder, merged, require_hdrh, summary_ms

log = logging.getLogger("facemocap.bench")

SCENARIOS = ("steady", "stalled", "churn", "queue")
SUBSCRIBERS_PER_PROCESS = 32     # threads per worker; more processes than cores only adds contention
MAX_WORKER_PROCESSES = 4
READY_TIMEOUT_S = 60.0           # the daemon may still be loading its model
SCHEMA = "facemocap.bench/1"


@dataclass
class BenchOptions:
    source: str = "synthetic"
    fps: float | None = 60.0                # source rate asked of the daemon (the goals are at 60 fps)
    no_pace: bool = False
    subscribers: list[int] = field(default_factory=lambda: [1, 16, 64])
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    scenario_subscribers: int = 16        # N for the stalled / churn / queue scenarios
    duration_s: float = 5.0
    warmup_s: float = 1.0
    settle_s: float = 180.0                  # wait up to this long for the daemon to reach its source rate
    connect: tuple[str, int] | None = None   # an already running daemon instead of starting one
    daemon_pid: int | None = None            # its pid, for CPU% / RSS in --connect mode
    serve_args: list[str] = field(default_factory=list)
    peers: bool = False
    peers_only: bool = False                 # skip the daemon and subscribers
    peers_video: str | None = None
    peers_frames: int | None = None
    peers_python: str | None = None
    peers_model: str | None = None           # our landmark model for --peers (default: packaged)
    peers_rounds: int = 3


# --- subscribers (worker processes) -----------------------------------------------------------

def _subscriber_thread(host: str, port: int, policy: str, window: dict, rec: SubscriberRecorder,
                       clients: list, ready: threading.Barrier, errors: list) -> None:
    from facemocap.client import Client
    got_first = False
    try:
        client = Client(host, port)
        clients.append(client)
        for frame in client.subscribe(policy=policy):
            now = time.monotonic_ns()             # decoded in the subscriber: the end of e2e
            if not got_first:
                got_first = True
                ready.wait(READY_TIMEOUT_S)
            start, end = window.get("start"), window.get("end")
            if start is None or now < start:
                continue
            if now >= end:
                break
            rec.record(frame.frame_id, frame.t_capture_ns, frame.t_published_ns, now, frame.timings_ms)
    except threading.BrokenBarrierError:
        errors.append("subscribers were not all ready in time")
    except Exception as e:  # a failed subscriber is reported with the result, not a traceback
        errors.append(f"{type(e).__name__}: {e}")
    finally:
        if not got_first:
            ready.abort()


def subscriber_worker(host: str, port: int, count: int, policy: str, record_stages: bool, conn) -> None:
    """Runs in a worker process: ``count`` subscribers, one thread each; talks to the bench over ``conn``.

    Protocol: sends ``"ready"`` once every subscriber has its first frame; receives
    ``(start_ns, end_ns)``; sends back the list of ``SubscriberRecorder.to_dict()`` and errors.
    """
    sys.setswitchinterval(0.0005)   # a woken subscriber should not wait 5 ms for the GIL
    window: dict = {}
    clients: list = []
    errors: list = []
    recs = [SubscriberRecorder(record_stages=record_stages and i == 0) for i in range(count)]
    ready = threading.Barrier(count + 1)
    threads = [threading.Thread(target=_subscriber_thread, daemon=True,
                                args=(host, port, policy, window, r, clients, ready, errors)) for r in recs]
    for t in threads:
        t.start()
    try:
        ready.wait(READY_TIMEOUT_S)
        conn.send("ready")
    except threading.BrokenBarrierError:
        conn.send(sorted(set(errors)) or ["no frame in time"])
        return
    start, end = conn.recv()
    window["start"], window["end"] = start, end
    deadline = time.monotonic() + max(0.0, (end - time.monotonic_ns()) / 1e9) + 5.0
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
    for c in clients:       # unblocks any subscriber still waiting for a frame
        try:
            c.close()
        except Exception:
            pass
    conn.send({"recorders": [r.to_dict() for r in recs], "errors": errors})
    conn.close()


class Subscribers:
    """N subscribers spread over worker processes, measured over one common window."""

    def __init__(self, host: str, port: int, count: int, policy: str):
        ctx = mp.get_context("spawn")     # portable, and no inherited sockets or threads
        n_procs = min(MAX_WORKER_PROCESSES, math.ceil(count / SUBSCRIBERS_PER_PROCESS))
        shares = [count // n_procs + (i < count % n_procs) for i in range(n_procs)]
        self.conns, self.procs = [], []
        for i, share in enumerate(shares):
            here, there = ctx.Pipe()
            p = ctx.Process(target=subscriber_worker, args=(host, port, share, policy, i == 0, there),
                            daemon=True)
            p.start()
            self.conns.append(here)
            self.procs.append(p)

    def wait_ready(self) -> None:
        for c in self.conns:
            answer = c.recv() if c.poll(READY_TIMEOUT_S + 5) else ["no answer"]
            if answer != "ready":
                raise RuntimeError(f"subscribers could not connect or got no frame within "
                                   f"{READY_TIMEOUT_S:.0f} s ({'; '.join(answer)}): is the daemon serving?")

    def measure(self, start_ns: int, end_ns: int) -> tuple[list[dict], list[str]]:
        for c in self.conns:
            c.send((start_ns, end_ns))
        recs, errors = [], []
        for c in self.conns:
            if not c.poll((end_ns - time.monotonic_ns()) / 1e9 + 15):
                errors.append("a subscriber process did not report")
                continue
            out = c.recv()
            recs += out["recorders"]
            errors += out["errors"]
        return recs, errors

    def close(self) -> None:
        for p in self.procs:
            p.join(5)
            if p.is_alive():
                p.terminate()


# --- scenario extras (threads in the bench process) ---------------------------------------------

class StalledSubscriber:
    """Subscribes, takes one frame, then never reads again: its socket buffer fills up."""

    def __init__(self, host: str, port: int):
        from facemocap.client import Client
        self.client = Client(host, port)
        self.frames = self.client.subscribe(policy="latest")
        next(iter(self.frames))

    def close(self) -> None:
        self.client.close()


class Churn:
    """One subscriber that joins, reads a few frames and leaves, over and over."""

    def __init__(self, host: str, port: int, frames_per_visit: int = 3):
        self.host, self.port, self.frames_per_visit = host, port, frames_per_visit
        self.visits = 0
        self.errors: list[str] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from facemocap.client import Client
        while not self.stop.is_set():
            try:
                client = Client(self.host, self.port)
                try:
                    for i, _ in enumerate(client.subscribe(policy="latest")):
                        if i + 1 >= self.frames_per_visit or self.stop.is_set():
                            break
                finally:
                    client.close()
                self.visits += 1
            except Exception as e:
                self.errors.append(f"{type(e).__name__}: {e}")
                time.sleep(0.1)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)


# --- the daemon -----------------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Daemon:
    """``facemocap serve`` in its own process (so CPU% and RSS are the daemon's alone)."""

    def __init__(self, source: str, fps: float | None, no_pace: bool, extra: list[str]):
        self.port = free_port()
        self.log = tempfile.NamedTemporaryFile("w+", prefix="facemocap-bench-", suffix=".log", delete=False)
        cmd = [sys.executable, "-m", "facemocap", "serve", "--source", source, "--port", str(self.port),
               *(["--fps", f"{fps:g}"] if fps else []), *(["--no-pace"] if no_pace else []), *extra]
        log.info("starting the daemon: %s", " ".join(cmd))
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT)
        self.pid = self.proc.pid

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            self.log.seek(0)
            tail = self.log.read()[-2000:]
            raise RuntimeError(f"the daemon exited with code {self.proc.returncode}:\n{tail}")

    def wait_listening(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.check_alive()
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError(f"the daemon did not listen on port {self.port} within {timeout_s:.0f} s")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()       # SIGTERM: clean shutdown with GOAWAY
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()
        os.unlink(self.log.name)


class ProcessMonitor:
    """CPU% (of one core) over a window and peak RSS of a process, through psutil when installed."""

    def __init__(self, pid: int | None):
        self.proc = None
        if pid is not None:
            try:
                import psutil
            except ImportError:
                log.warning("psutil is not installed: no CPU%% / RSS figures (pip install 'facemocap[bench]')")
                return
            try:
                self.proc = psutil.Process(pid)
            except psutil.Error as e:
                log.warning("cannot watch process %d: %s", pid, e)

    def cpu_seconds(self) -> float | None:
        try:
            t = self.proc.cpu_times()
        except Exception:    # no psutil, or the process is gone: no figure rather than a wrong one
            return None
        return t.user + t.system

    def rss_mb(self) -> float | None:
        try:
            return self.proc.memory_info().rss / 2**20
        except Exception:
            return None


def daemon_info(host: str, port: int) -> dict | None:
    """The daemon's ``info`` (fps, stage times, drops), or None if it cannot be had."""
    from facemocap.client import Client
    try:
        client = Client(host, port)
        try:
            return client.info()
        finally:
            client.close()
    except Exception as e:
        log.debug("info failed: %s", e)
        return None


def wait_for_source_rate(host: str, port: int, timeout_s: float, daemon: "Daemon | None") -> dict:
    """Wait until the daemon sustains its source's rate (a synthetic source renders its loop once
    before it can, a model may still be warming up): ``fps >= 0.95 x source fps`` twice in a row."""
    t0, streak, info = time.monotonic(), 0, None
    while time.monotonic() - t0 < timeout_s:
        if daemon:
            daemon.check_alive()
        info = daemon_info(host, port)
        fps, source = (info or {}).get("fps"), _source_fps(info)
        if not isinstance(fps, (int, float)) or not source:
            return {"reached": None, "waited_s": round(time.monotonic() - t0, 1),
                    "reason": "the daemon reports no fps / source fps"}
        streak = streak + 1 if fps >= 0.95 * source else 0
        if streak >= 2:
            return {"reached": True, "waited_s": round(time.monotonic() - t0, 1), "fps": fps}
        time.sleep(1.0)
    fps = (info or {}).get("fps")
    log.warning("the daemon did not reach its source rate in %.0f s (%s fps): measuring anyway", timeout_s, fps)
    return {"reached": False, "waited_s": round(time.monotonic() - t0, 1), "fps": fps}


def _source_fps(info: dict | None) -> float | None:
    if not info:
        return None
    for keys in (("source", "fps"), ("source_fps",)):
        v = info
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        if isinstance(v, (int, float)):
            return float(v)
    return None


# --- one configuration ----------------------------------------------------------------------------

def run_configuration(host: str, port: int, scenario: str, n: int, opts: BenchOptions,
                      monitor: ProcessMonitor) -> dict:
    policy = "queue" if scenario == "queue" else "latest"
    subs = Subscribers(host, port, n, policy)
    extra = None
    try:
        subs.wait_ready()
        if scenario == "stalled":
            extra = StalledSubscriber(host, port)
        elif scenario == "churn":
            extra = Churn(host, port)
        start = time.monotonic_ns() + int(opts.warmup_s * 1e9)
        end = start + int(opts.duration_s * 1e9)
        result: dict = {}
        measuring = threading.Thread(
            target=lambda: result.update(zip(("recs", "errors"), subs.measure(start, end))))
        measuring.start()
        time.sleep(max(0.0, (start - time.monotonic_ns()) / 1e9))
        workers = [ProcessMonitor(p.pid) for p in subs.procs]   # the bench's own share of the CPU
        cpu0, t0, rss = monitor.cpu_seconds(), time.monotonic(), [monitor.rss_mb()]
        wcpu0 = [w.cpu_seconds() for w in workers]
        load = [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None
        while time.monotonic_ns() < end:
            time.sleep(min(0.5, max(0.0, (end - time.monotonic_ns()) / 1e9)))
            rss.append(monitor.rss_mb())
        cpu1, t1 = monitor.cpu_seconds(), time.monotonic()
        wcpu1 = [w.cpu_seconds() for w in workers]
        measuring.join()
    finally:
        if extra is not None:
            extra.close()
        subs.close()
    recs, errors = result.get("recs", []), result.get("errors", [])
    if extra is not None and isinstance(extra, Churn):
        errors += extra.errors
    info = daemon_info(host, port)
    fps_each = [r["fps"] for r in recs if r["fps"]]
    stages = recs[0]["stages"] if recs else {}
    config = {
        "scenario": scenario, "subscribers": n, "policy": policy,
        "e2e_ms": summary_ms(merged([r["e2e"] for r in recs])),
        "transport_ms": summary_ms(merged([r["transport"] for r in recs])),
        "fps": (sum(fps_each) / len(fps_each)) if fps_each else None,
        "source_fps": _source_fps(info),
        "daemon_fps": info.get("fps") if info else None,     # the daemon's own count, for comparison
        # the transport's own timings (its last ~1000 frames): capture thread -> loop, and fan-out
        "daemon_transport_us": {k: ((info or {}).get("transport") or {}).get(k) for k in ("handoff_us", "fanout_us")},
        "drops": {"total": sum(r["missed"] for r in recs),
                  "per_subscriber": [r["missed"] for r in recs]},
        "received": sum(r["received"] for r in recs),
        "stages_ms": {k: {q: v for q, v in summary_ms(merged([h])).items() if q in ("p50", "p99")}
                      for k, h in stages.items()},
        "daemon": {"cpu_percent": None if cpu0 is None else 100.0 * (cpu1 - cpu0) / (t1 - t0),
                   "rss_mb": None if rss[0] is None else max(rss),     # peak; start/end show growth
                   "rss_start_mb": rss[0], "rss_end_mb": rss[-1]},
        "subscribers_cpu_percent": None if None in wcpu0 + wcpu1 else
        100.0 * sum(b - a for a, b in zip(wcpu0, wcpu1)) / (t1 - t0),
        "duration_s": opts.duration_s,
        "load_average": load,          # the machine's, at the window's start: context for the figures
        "errors": sorted(set(errors)),
        "histograms": {"e2e_us": merged([r["e2e"] for r in recs]).encode().decode(),
                       "transport_us": merged([r["transport"] for r in recs]).encode().decode()},
    }
    if scenario == "churn" and extra is not None:
        config["churn_visits"] = extra.visits
    return config


def plan(opts: BenchOptions) -> list[tuple[str, int]]:
    """(scenario, subscribers) in run order: steady for every N; each other scenario right after its
    own steady baseline at the same N, so that the pair sees the same machine (load drifts)."""
    out = [("steady", n) for n in opts.subscribers] if "steady" in opts.scenarios else []
    n = opts.scenario_subscribers
    for s in opts.scenarios:
        if s != "steady":
            out += [("steady", n), (s, n)] if "steady" in opts.scenarios else [(s, n)]
    return out


def add_comparisons(configs: list[dict]) -> None:
    """Each non-steady scenario's e2e p99 relative to the steady run just before it at the same N
    (e.g. the effect of a stalled subscriber on the others)."""
    for prev, c in zip(configs, configs[1:]):
        if (c["scenario"] != "steady" and prev["scenario"] == "steady" and prev["subscribers"] == c["subscribers"]
                and prev["e2e_ms"]["p99"] and c["e2e_ms"]["p99"]):
            c["e2e_p99_vs_steady"] = c["e2e_ms"]["p99"] / prev["e2e_ms"]["p99"] - 1.0


# --- peers ----------------------------------------------------------------------------------------

def default_peers_python() -> Path:
    repo = Path(__file__).resolve().parents[1]
    venv = Path(os.environ.get("FACEMOCAP_PEERS_VENV", repo / ".venv-peers"))
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def default_peers_video() -> str | None:
    clip = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos" / "d3.mp4"
    return str(clip) if clip.is_file() else None


def run_peers(video: str, frames: int | None, peers_python: str | None, model: str | None = None,
              rounds: int = 3) -> dict:
    """Our pipeline and each peer on the same clip, each pinned to one core, in ``rounds`` interleaved
    rounds (ours, peer, peer, ours, ...): a fast pipeline's pass lasts seconds, a slow one's a minute,
    and the machine's load drifts in between; pooling the rounds gives each the same mix of moments."""
    py_peers = Path(peers_python) if peers_python else default_peers_python()
    results: dict[str, dict] = {}
    times: dict[str, list[float]] = {}
    for _ in range(max(1, rounds)):
        for name in ["facemocap", *bench_peers.PEERS]:
            if name in results and not results[name].get("available"):
                continue
            python = sys.executable if name == "facemocap" else str(py_peers)
            if name != "facemocap" and not Path(python).exists():
                results[name] = {"available": False, "reason": f"no peers environment at {python} "
                                 "(make bench-peers sets it up)"}
                continue
            cmd = [python, bench_peers.__file__, "--pipeline", name, "--video", video,
                   *(["--frames", str(frames)] if frames else []),
                   *(["--model", model] if model and name == "facemocap" else [])]
            log.info("timing %s on %s", name, video)
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
            try:
                r = json.loads(out.stdout.strip().splitlines()[-1])
            except (IndexError, json.JSONDecodeError):
                r = {"available": False, "reason": f"exit {out.returncode}: {out.stderr[-500:]}"}
            if not r.get("available"):
                results[name] = r
                continue
            times.setdefault(name, []).extend(r.pop("times_ms"))
            faces = results.get(name, {}).get("face_frames", 0) + r["face_frames"]
            rounds_ms = results.get(name, {}).get("rounds_p50_ms", []) + [r["ms"]["p50"]]
            results[name] = {**r, **bench_peers.summarize(times[name]), "face_frames": faces,
                             "rounds_p50_ms": rounds_ms}
    ours = results["facemocap"].get("ms", {}).get("p50")
    for name, r in results.items():
        if name != "facemocap" and ours and r.get("available"):
            r["ratio_vs_facemocap"] = r["ms"]["p50"] / ours   # > 1: facemocap is that many times faster
    return {"video": video, "size": list(bench_peers.SIZE), "rounds": rounds, "results": results}


# --- goals (issue 7), judged from the report itself -------------------------------------------------

def _config(report: dict, scenario: str, n: int) -> dict | None:
    return next((c for c in report["configurations"] if c["scenario"] == scenario and c["subscribers"] == n), None)


def evaluate_goals(report: dict) -> list[dict]:
    """Each published goal with the measured figure and met / not met / not measured (``met: None``)."""
    out = []

    def goal(name: str, measured, met) -> None:
        out.append({"goal": name, "measured": measured, "met": None if measured is None else bool(met)})

    peers = ((report.get("peers") or {}).get("results")) or {}
    ours = peers.get("facemocap", {})
    ours_ok = ours.get("available") and not ours.get("degraded") and not (ours.get("model") or {}).get("placeholder")
    p50 = ours["ms"]["p50"] if ours_ok else None
    goal("tracked-frame processing <= 2.5 ms median (640x480, one core)", p50, p50 is not None and p50 <= 2.5)
    ratio = {p: peers.get(p, {}).get("ratio_vs_facemocap") if ours_ok else None for p in bench_peers.PEERS}
    r_mp, r_seed = ratio["mediapipe-facemesh"], ratio["dlib-seed"]
    goal("faster than MediaPipe face mesh (ratio of medians > 1)", r_mp, r_mp is not None and r_mp > 1)
    goal(">= 8x the seed's dlib pipeline (ratio of medians)", r_seed, r_seed is not None and r_seed >= 8)
    s16 = _config(report, "steady", 16)
    e = s16["e2e_ms"] if s16 else {}
    goal("capture -> subscriber p50 <= 6 ms, 16 subscribers", e.get("p50"), (e.get("p50") or 1e9) <= 6)
    goal("capture -> subscriber p99 <= 12 ms, 16 subscribers", e.get("p99"), (e.get("p99") or 1e9) <= 12)
    t = s16["transport_ms"] if s16 else {}
    goal("transport p99 <= 1 ms, 16 subscribers", t.get("p99"), (t.get("p99") or 1e9) <= 1)
    s128 = _config(report, "steady", 128)
    ratio = (s128["fps"] / s128["source_fps"]) if s128 and s128["fps"] and s128["source_fps"] else None
    goal("128 subscribers without capture-rate loss (fps / source fps >= 0.99)", ratio,
         ratio is not None and ratio >= 0.99)
    stalled = next((c for c in report["configurations"] if c["scenario"] == "stalled"), None)
    change = stalled.get("e2e_p99_vs_steady") if stalled else None
    goal("a stalled subscriber moves the others' p99 by < 10% (either way)", change,
         change is not None and abs(change) < 0.10)
    rss = [c["daemon"]["rss_mb"] for c in report["configurations"] if c["daemon"]["rss_mb"] is not None]
    goal("daemon RSS <= 250 MB", max(rss) if rss else None, rss and max(rss) <= 250)
    soak = [c for c in report["configurations"] if c["duration_s"] >= 600 and c["daemon"]["rss_start_mb"]]
    growth = (soak[0]["daemon"]["rss_end_mb"] - soak[0]["daemon"]["rss_start_mb"]) if soak else None
    goal("RSS flat over a 10-minute soak (growth <= 5 MB)", growth, growth is not None and growth <= 5)
    return out


# --- the report -----------------------------------------------------------------------------------

def machine_description() -> dict:
    desc = {"platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:   # Linux only: the model name is worth having when there
            desc["cpu_model"] = next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        import psutil
        desc["memory_gb"] = round(psutil.virtual_memory().total / 2**30, 1)
    except ImportError:
        pass
    if hasattr(os, "getloadavg"):
        desc["load_average"] = [round(x, 2) for x in os.getloadavg()]
    return desc


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def run_bench(opts: BenchOptions) -> dict:
    require_hdrh()
    report = {"schema": SCHEMA, "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              "facemocap": __version__, "commit": git_commit(), "machine": machine_description(),
              "source": opts.source, "requested_fps": opts.fps, "paced": not opts.no_pace,
              "configurations": [], "peers": None}
    if opts.peers or opts.peers_only:   # first, while the daemon is not running and competing for the cores
        video = opts.peers_video or default_peers_video()
        if video is None:
            report["peers"] = {"error": "no video given (--peers-video) and no ../shared clip found"}
        else:
            report["peers"] = run_peers(video, opts.peers_frames, opts.peers_python, opts.peers_model,
                                        opts.peers_rounds)
    if opts.peers_only:
        report["goals"] = evaluate_goals(report)
        return report
    daemon = None
    try:
        if opts.connect:
            host, port = opts.connect
            pid = opts.daemon_pid
        else:
            daemon = Daemon(opts.source, opts.fps, opts.no_pace, opts.serve_args)
            daemon.wait_listening()
            host, port, pid = "127.0.0.1", daemon.port, daemon.pid
        monitor = ProcessMonitor(pid)
        if opts.settle_s > 0:
            log.info("waiting up to %.0f s for the daemon to reach its source rate", opts.settle_s)
            report["settle"] = wait_for_source_rate(host, port, opts.settle_s, daemon)
        for scenario, n in plan(opts):
            log.info("measuring %s with %d subscriber(s) for %.1f s", scenario, n, opts.duration_s)
            if daemon:
                daemon.check_alive()
            report["configurations"].append(run_configuration(host, port, scenario, n, opts, monitor))
        report["daemon_info"] = daemon_info(host, port)
    finally:
        if daemon:
            daemon.close()
    add_comparisons(report["configurations"])
    report["goals"] = evaluate_goals(report)
    return report


def _f(v, fmt="{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def format_table(report: dict) -> str:
    lines = [f"facemocap {report['facemocap']} ({report.get('commit') or '?'}), {report['date']}, "
             f"source {report['source']}{'' if report['paced'] else ' (not paced)'}, "
             f"{report['machine'].get('cpu_count')} cores",
             f"{'scenario':<8} {'subs':>4} {'policy':<6} | {'e2e ms p50':>10} {'p90':>6} {'p99':>6} "
             f"{'max':>7} | {'transport p50':>13} {'p99':>6} | {'fps':>5} {'src':>5} | {'drops':>6} "
             f"{'max/sub':>7} | {'cpu%':>5} {'rss MB':>6} | {'bench cpu%':>10} | vs steady"]
    if not report["configurations"]:
        lines.pop()                      # --peers-only: no latency table
    for c in report["configurations"]:
        e, t, d = c["e2e_ms"], c["transport_ms"], c["drops"]
        lines.append(
            f"{c['scenario']:<8} {c['subscribers']:>4} {c['policy']:<6} | {_f(e['p50']):>10} {_f(e['p90']):>6} "
            f"{_f(e['p99']):>6} {_f(e['max']):>7} | {_f(t['p50'], '{:.3f}'):>13} {_f(t['p99'], '{:.3f}'):>6} | "
            f"{_f(c['fps'], '{:.1f}'):>5} {_f(c['source_fps'], '{:.1f}'):>5} | {d['total']:>6} "
            f"{max(d['per_subscriber'], default=0):>7} | {_f(c['daemon']['cpu_percent'], '{:.0f}'):>5} "
            f"{_f(c['daemon']['rss_mb'], '{:.0f}'):>6} | {_f(c.get('subscribers_cpu_percent'), '{:.0f}'):>10} | "
            f"{_f(c.get('e2e_p99_vs_steady'), '{:+.0%}')}")
        for err in c.get("errors", []):
            lines.append(f"    ! {err}")
    settle = report.get("settle") or {}
    if settle.get("reached") is False:
        lines.append(f"! the daemon had not reached its source rate after {settle['waited_s']:.0f} s "
                     f"({_f(settle.get('fps'), '{:.1f}')} fps): figures are below its steady state")
    info = report.get("daemon_info") or {}
    if info.get("degraded"):
        lines.append(f"! the daemon was DEGRADED: {info['degraded']}")
    elif (info.get("model") or {}).get("placeholder"):
        lines.append("! the daemon ran a PLACEHOLDER landmark model")
    if c := next((c for c in report["configurations"] if c["stages_ms"]), None):
        lines.append("per-stage ms (p50/p99): " + ", ".join(
            f"{k} {_f(v['p50'])}/{_f(v['p99'])}" for k, v in c["stages_ms"].items()))
    peers = report.get("peers")
    if peers:
        lines.append("")
        if "error" in peers:
            lines.append(f"peers: {peers['error']}")
        else:
            lines.append(f"processing only, one core, {peers['video']} letterboxed to "
                         f"{peers['size'][0]}x{peers['size'][1]}:")
            for name, r in peers["results"].items():
                if r.get("available"):
                    ratio = r.get("ratio_vs_facemocap")
                    lines.append(f"  {name:<20} p50 {r['ms']['p50']:7.2f} ms  p99 {r['ms']['p99']:7.2f} ms  "
                                 f"face {r['face_frames']}/{r['frames']}  ({r['version']}, {r['pinned']})"
                                 + (f"  facemocap is {ratio:.1f}x faster" if ratio else ""))
                    if r.get("degraded"):
                        lines.append(f"  {'':<20} ! DEGRADED, not comparable: {r['degraded']}")
                    elif (r.get("model") or {}).get("placeholder"):
                        lines.append(f"  {'':<20} ! PLACEHOLDER model, not comparable")
                    if r.get("stages_ms_p50"):
                        lines.append(f"  {'':<20} stages p50: " + ", ".join(
                            f"{k} {v:.2f}" for k, v in r["stages_ms_p50"].items()))
                else:
                    lines.append(f"  {name:<20} not measured: {r['reason']}")
    if report.get("goals"):
        lines.append("")
        lines.append("goals (issue 7):")
        for g in report["goals"]:
            verdict = {True: "met", False: "NOT met", None: "not measured"}[g["met"]]
            lines.append(f"  {verdict:<12} {g['goal']}: {_f(g['measured'], '{:.3g}')}")
    return "\n".join(lines)


def format_markdown(report: dict) -> str:
    """The report's figures as Markdown tables (what docs/benchmarks.md publishes)."""
    m = report["machine"]
    out = [f"Run {report['date']}, facemocap {report['facemocap']} commit {report.get('commit') or '?'}, "
           f"{m.get('cpu_count')} cores ({m.get('cpu_model', m.get('processor'))}), load average at start "
           f"{m.get('load_average')}" + (f", source {report['source']} at {_f(report.get('requested_fps'), '{:g}')} fps"
                                          f"{'' if report['paced'] else ' (not paced)'}"
                                          if report["configurations"] else "") + "."]
    info = report.get("daemon_info") or {}
    model = info.get("model") or {}
    if info:
        out.append(f"Daemon model: {model.get('path')} (version {model.get('version')}"
                   f"{', PLACEHOLDER' if model.get('placeholder') else ''})"
                   f"{'; DEGRADED: ' + info['degraded'] if info.get('degraded') else ''}.")
    settle = report.get("settle")
    if settle:
        out.append(f"Settle: reached {settle.get('reached')} after {settle.get('waited_s')} s ({_f(settle.get('fps'), '{:.1f}')} fps).")
    peers = report.get("peers")
    if peers and "results" in peers:
        out += ["", f"Processing only, one pinned core, `{Path(peers['video']).name}` letterboxed to "
                f"{peers['size'][0]}×{peers['size'][1]}:", "",
                "| pipeline | p50 ms | p90 ms | p99 ms | faces | facemocap is |", "|---|---|---|---|---|---|"]
        for name, r in peers["results"].items():
            if r.get("available"):
                ratio = r.get("ratio_vs_facemocap")
                out.append(f"| {name} ({r['version']}) | {r['ms']['p50']:.2f} | {r['ms']['p90']:.2f} | "
                           f"{r['ms']['p99']:.2f} | {r['face_frames']}/{r['frames']} | "
                           f"{f'{ratio:.2f}× faster' if ratio else '—'} |")
            else:
                out.append(f"| {name} | not measured: {r['reason']} | | | | |")
        stages = peers["results"].get("facemocap", {}).get("stages_ms_p50")
        if stages:
            out += ["", "facemocap stage medians (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())]
        model = peers["results"].get("facemocap", {}).get("model") or {}
        if model:
            out.append(f"facemocap model: {model.get('path')} (version {model.get('version')}"
                       f"{', PLACEHOLDER' if model.get('placeholder') else ''}).")
    if report["configurations"]:
        out += ["", "| scenario | subs | policy | e2e p50 | p90 | p99 | max | transport p50 | p99 | fps / source | "
                "drops (max/sub) | daemon CPU% | RSS MB | bench CPU% | load | p99 vs steady |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in report["configurations"]:
        e, t, d = c["e2e_ms"], c["transport_ms"], c["drops"]
        out.append(f"| {c['scenario']} | {c['subscribers']} | {c['policy']} | {_f(e['p50'])} | {_f(e['p90'])} | "
                   f"{_f(e['p99'])} | {_f(e['max'])} | {_f(t['p50'])} | {_f(t['p99'])} | "
                   f"{_f(c['fps'], '{:.1f}')} / {_f(c['source_fps'], '{:g}')} | {d['total']} "
                   f"({max(d['per_subscriber'], default=0)}) | {_f(c['daemon']['cpu_percent'], '{:.0f}')} | "
                   f"{_f(c['daemon']['rss_mb'], '{:.0f}')} | {_f(c.get('subscribers_cpu_percent'), '{:.0f}')} | "
                   f"{(c.get('load_average') or ['-'])[0]} | {_f(c.get('e2e_p99_vs_steady'), '{:+.0%}')} |")
    if report.get("goals"):
        out += ["", "| goal | measured | verdict |", "|---|---|---|"]
        for g in report["goals"]:
            verdict = {True: "met", False: "**not met**", None: "not measured"}[g["met"]]
            out.append(f"| {g['goal']} | {_f(g['measured'], '{:.3g}')} | {verdict} |")
    return "\n".join(out) + "\n"


# --- CLI ------------------------------------------------------------------------------------------

def _int_list(s: str) -> list[int]:
    try:
        out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}")
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError("subscriber counts must be ≥ 1")
    return out


def _scenario_list(s: str) -> list[str]:
    out = [x.strip() for x in s.split(",") if x.strip()]
    bad = [x for x in out if x not in SCENARIOS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"unknown scenario(s) {bad}; choose from {', '.join(SCENARIOS)}")
    return out


def _host_port(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {s!r}")
    return host, int(port)


def options_from_args(a: argparse.Namespace) -> BenchOptions:
    fps = a.fps if a.fps is not None else (60.0 if a.source == "synthetic" else None)
    return BenchOptions(source=a.source, fps=fps or None, no_pace=a.no_pace, subscribers=a.subscribers, scenarios=a.scenarios,
                        scenario_subscribers=a.scenario_subscribers, duration_s=a.duration,
                        warmup_s=a.warmup, settle_s=a.settle, connect=a.connect, daemon_pid=a.daemon_pid,
                        serve_args=a.serve_arg, peers=a.peers, peers_only=a.peers_only, peers_video=a.peers_video,
                        peers_frames=a.peers_frames, peers_python=a.peers_python, peers_model=a.peers_model,
                        peers_rounds=a.peers_rounds)


def _cmd_bench(a: argparse.Namespace) -> int:
    try:
        report = run_bench(options_from_args(a))
    except RuntimeError as e:
        print(f"facemocap bench: {e}", file=sys.stderr)
        return 1
    print(format_table(report))
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
        print(f"wrote {a.json}")
    if a.markdown:
        Path(a.markdown).write_text(format_markdown(report))
        print(f"wrote {a.markdown}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="latency benchmark: daemon + N subscribers (+ peers side by side)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", default="synthetic", help="daemon source (default: synthetic)")
    p.add_argument("--fps", type=float, help="source rate for the daemon (default: 60 for synthetic, "
                   "else the source's own; 0: the source's own)")
    p.add_argument("--no-pace", action="store_true", help="video source as fast as possible")
    p.add_argument("--subscribers", type=_int_list, default=[1, 16, 64], help="e.g. 1,16,64,128")
    p.add_argument("--scenarios", type=_scenario_list, default=list(SCENARIOS),
                   help=f"comma-separated from {','.join(SCENARIOS)} (default: all)")
    p.add_argument("--scenario-subscribers", type=int, default=16, metavar="N",
                   help="subscribers in the stalled/churn/queue scenarios (default 16)")
    p.add_argument("--duration", type=float, default=5.0, help="seconds measured per configuration")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds discarded before each measurement")
    p.add_argument("--settle", type=float, default=180.0, metavar="S",
                   help="first wait up to S seconds for the daemon to sustain its source rate (0: don't)")
    p.add_argument("--connect", type=_host_port, metavar="HOST:PORT", help="bench a running daemon")
    p.add_argument("--daemon-pid", type=int, help="with --connect: its pid, for CPU%% and RSS")
    p.add_argument("--serve-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for 'facemocap serve' (repeatable)")
    p.add_argument("--peers", action="store_true",
                   help="also time our pipeline and the peers (dlib seed, MediaPipe face mesh) on a clip")
    p.add_argument("--peers-only", action="store_true", help="only --peers: no daemon, no subscribers")
    p.add_argument("--peers-video", help="clip for --peers (default: ../shared/data/videos/d3.mp4)")
    p.add_argument("--peers-frames", type=int, help="at most this many frames of the clip")
    p.add_argument("--peers-python", help="python of the peers' venv (default: .venv-peers)")
    p.add_argument("--peers-rounds", type=int, default=3, help="interleaved rounds per pipeline (default 3)")
    p.add_argument("--peers-model", help="our landmark model for --peers (default: the packaged one)")
    p.add_argument("--json", metavar="FILE", help="write every figure and the machine's description")
    p.add_argument("--markdown", metavar="FILE", help="write the figures as Markdown tables")
    p.set_defaults(func=_cmd_bench)
