"""Measure a face model + eye stage pair the way the model card's ship rules read it (docs/model.md).

    python -m facemocap.tools.judge --model candidates/FK.onnx --eye-model candidates/eyes-EK4.onnx \\
        --renders data/synth-eval-s32 --out runs/judge-FK-EK4

Each measurement is the product's own command, run once per pair and kept as OUT/<name>.json, so a killed
run resumes where it stopped (delete a file to measure it again):

* ``events``: ``python -m facemocap.server.measure events --moves --synthetic-seeds N`` (the labelled clips'
  blink/wink events over ten takes each, and N synthetic faces);
* ``events-closure``: ``... events --synthetic-only --synthetic-seeds N --closure-lead 0.2`` (the N faces, each with a
  long closure whose one eye shuts 0.2 s first, as in d3's closure at 210);
* ``video-<clip>``: ``facemocap eval-video`` on d3, d18 and WDA against dlib's points (the eye correlations);
* ``afw-val-gt``, ``afw-val-detect``, ``afw-gt``, ``afw-detect``: ``facemocap eval`` on AFW's validation half
  (which rules may decide on) and on the whole set (which only reports);
* ``renders-gt``: ``facemocap eval --box-mode gt`` on held-out renders (``tools/synth_set.py``), if given.

``--feature NAME=VALUE`` passes FeatureOptions values to both event measurements (an event rule judged before it
ships); they are kept in OUT/pair.json, and a run into an OUT made with other ones is refused.

Then OUT/summary.json and a table of the figures the rules use. It decides nothing: a rule is written in the
model card before its pair is measured, and read against this table after. Until session 35 the same
measurements were a shell script outside the repo, lost twice with the machine it was on.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from facemocap.server.landmarks import eye_model_choice

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AFW = SHARED / "faces-afw"
VIDEOS = SHARED / "videos"
VIDEO_CLIPS = ("d3", "d18", "WDA_AlexandriaOcasioCortez_000")
EVENT_CLIPS = ("d3", "d18", "WDA_AlexandriaOcasioCortez_000")    # the rules' row (a); d13 is read on its own
EYE_MEASURES = ("leftEyeWid", "rightEyeWid")
CLOSURE_LEAD = 0.2                # s: d3's closure at 210 reads one eye shut 0.2 s before the other


def _feature(text: str) -> str:
    """``--feature NAME=VALUE`` as given, once measure's own parser accepts it (a typo fails here, not minutes into a
    run, in the events' subprocess)."""
    from facemocap.server.measure import _feature_option
    _feature_option(text)
    return text


def _events(model: str | None, eye_model: str | None, seeds: int, features: tuple[str, ...] = (),
            closure: bool = False) -> list[dict]:
    cmd = [sys.executable, "-m", "facemocap.server.measure"]
    cmd += ["--model", model] if model else []
    cmd += ["--eye-model", eye_model] if eye_model else []
    cmd += ["events", "--synthetic-seeds", str(seeds)]
    cmd += ["--synthetic-only", "--closure-lead", str(CLOSURE_LEAD)] if closure else ["--moves"]
    cmd += [a for f in features for a in ("--feature", f)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{run.stderr[-2000:]}")
    return [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]


def _video(model: str | None, eye_model: str | None, clip: str) -> dict:
    from facemocap.tools.evaluate import compare_video
    result = compare_video(VIDEOS / f"{clip}.mp4", VIDEOS / "dlib-reference" / f"{clip}.jsonl",
                           Path(model) if model else None, eyes=eye_model_choice(eye_model))
    result.pop("series")
    return result


def _set(model: str | None, eye_model: str | None, set_dir: str, box_mode: str, half: str | None) -> dict:
    from facemocap.tools.evaluate import evaluate_set
    score, _ = evaluate_set(Path(set_dir), box_mode, Path(model) if model else None, eyes=eye_model_choice(eye_model), half=half)
    return score.as_dict()


def measurements(model: str | None, eye_model: str | None, renders: Path | None, seeds: int,
                 features: tuple[str, ...] = ()) -> dict[str, tuple]:
    """name -> (function, arguments), the longest first (so that two workers finish together)."""
    jobs = {"events": (_events, (model, eye_model, seeds, features)),
            "events-closure": (_events, (model, eye_model, seeds, features, True))}
    jobs.update({f"video-{clip}": (_video, (model, eye_model, clip)) for clip in VIDEO_CLIPS})
    for half in ("val", None):
        for mode in ("gt", "detect"):
            jobs[f"afw-{half + '-' if half else ''}{mode}"] = (_set, (model, eye_model, str(AFW), mode, half))
    if renders is not None:
        jobs["renders-gt"] = (_set, (model, eye_model, str(renders), "gt", None))
    return jobs


def _run(job: tuple) -> None:
    path, function, args = job
    result = function(*args)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)                                  # a killed job leaves no half file


def _faces_tally(reports: list[dict]) -> str:
    """Synthetic faces' event reports summed: "matched / false of episodes (N faces)"."""
    return (f"{sum(r['matched'] for r in reports)} / {sum(r['false_events'] for r in reports)} "
            f"of {sum(r['true_eye_episodes'] for r in reports)} ({len(reports)} faces)")


def summary(results: dict[str, object]) -> dict:
    """The figures the ship rules read, from the measurements' files."""
    out: dict = {}
    events = results.get("events")
    if events:
        retest = {r["clip"]: r["retest"] for r in events if "retest" in r}
        unmoved = {r["clip"]: r for r in events if r.get("move") == [0, 0, 1.0]}
        synthetic = [r for r in events if r["clip"] == "synthetic" and "events" in r]
        out["events"] = {
            "clips_matched_a_run": round(sum(retest[c]["matched_mean"] for c in EVENT_CLIPS), 2),
            "clips_false_a_run": round(sum(retest[c]["false_mean"] for c in EVENT_CLIPS), 2),
            "clips_episodes": sum(unmoved[c]["episodes"] for c in EVENT_CLIPS),
            "d13_false_a_run": retest["d13"]["false_mean"],
            "episodes_not_always_found": {f"{c}:{e}": share for c in (*EVENT_CLIPS, "d13")
                                          for e, share in retest[c]["episodes_found"].items() if share < 1},
            "unmoved": {c: f"{r['matched']} / {r['false_events']} of {r['episodes']}" for c, r in unmoved.items()},
            "synthetic_seed0": f"{synthetic[0]['matched']} / {synthetic[0]['false_events']} of {synthetic[0]['true_eye_episodes']}",
            "synthetic_seeds": _faces_tally(synthetic),
        }
    closure = [r for r in results.get("events-closure") or [] if "events" in r]
    if closure:
        out["events_closure"] = _faces_tally(closure)
    videos = {c: results[f"video-{c}"] for c in VIDEO_CLIPS if results.get(f"video-{c}")}
    if len(videos) == len(VIDEO_CLIPS):
        corr = {f"{c}:{k}": v["measures"][k]["correlation"] for c, v in videos.items() for k in EYE_MEASURES}
        out["eye_correlations"] = {k: round(v, 3) for k, v in {"mean": sum(corr.values()) / len(corr), **corr}.items()}
    for name in ("afw-val-gt", "afw-val-detect", "afw-gt", "afw-detect", "renders-gt"):
        s = results.get(name)
        if s:
            out[name] = {"nme_mean": round(s["nme_mean"] * 100, 3), "eyes_region": round(s["regions"]["eyes"] * 100, 3),
                         "gross": s["gross"], "mean_without_gross": round(s["nme_mean_not_gross"] * 100, 3),
                         "eyes_read_narrow": round(s["eyes_read_narrow"] * 100, 1), "not_found": s["not_found"]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m facemocap.tools.judge", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", help="face model (default: the packaged one)")
    ap.add_argument("--eye-model", help="eye stage (default: the packaged one; none: off)")
    ap.add_argument("--renders", type=Path, help="held-out renders (tools/synth_set.py), read with labelled boxes")
    ap.add_argument("--synthetic-seeds", type=int, default=10, help="synthetic faces for the events (default 10)")
    ap.add_argument("--feature", action="append", default=[], metavar="NAME=VALUE", type=_feature,
                    help="a FeatureOptions value for the event measurements (measure events --feature); repeatable")
    ap.add_argument("--only", help="comma-separated measurement names (default: all)")
    ap.add_argument("--jobs", type=int, default=2, help="measurements run side by side (default 2)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not AFW.is_dir() or not VIDEOS.is_dir():
        raise SystemExit(f"judge needs ../shared/data (AFW and the clips) beside the repo; not found at {SHARED}")
    for path in (args.model, args.eye_model if args.eye_model != "none" else None, args.renders):
        if path is not None and not Path(path).exists():
            raise SystemExit(f"not found: {path}")
    every = measurements(args.model, args.eye_model, args.renders, args.synthetic_seeds, tuple(args.feature))
    jobs = every
    if args.only:
        unknown = set(args.only.split(",")) - set(every)
        if unknown:
            raise SystemExit(f"unknown measurement(s) {', '.join(sorted(unknown))}; there are {', '.join(every)}")
        jobs = {k: v for k, v in every.items() if k in args.only.split(",")}
    args.out.mkdir(parents=True, exist_ok=True)
    pair = {"model": args.model, "eye_model": args.eye_model, "renders": str(args.renders) if args.renders else None,
            "feature": args.feature}
    kept = json.loads((args.out / "pair.json").read_text()) if (args.out / "pair.json").exists() else None
    if kept is not None and {"feature": [], **kept} != pair:
        raise SystemExit(f"{args.out} holds measurements of {kept}, not of {pair}: give another --out")
    (args.out / "pair.json").write_text(json.dumps(pair))
    todo = [(args.out / f"{name}.json", f, a) for name, (f, a) in jobs.items() if not (args.out / f"{name}.json").exists()]
    print(f"judge: {len(todo)} of {len(jobs)} measurements to run -> {args.out}", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for (path, *_), done in zip(todo, pool.map(_run, todo)):
            print(f"  {path.stem} done", file=sys.stderr, flush=True)
    results = {name: json.loads((args.out / f"{name}.json").read_text()) for name in every    # all on disk, not just --only's
               if (args.out / f"{name}.json").exists()}
    table = summary(results)
    (args.out / "summary.json").write_text(json.dumps(table, indent=1))
    print(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
