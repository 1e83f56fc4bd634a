"""Subcommands of this part (see facemocap.cli.COMMAND_MODULES): ``facemocap eval``, ``facemocap eval-video``."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _eval(args) -> int:
    from facemocap.server.landmarks import ModelUnavailable, eye_model_choice
    from facemocap.tools.evaluate import evaluate_set, format_score, plot_ced

    try:
        score, details = evaluate_set(Path(args.set_dir), args.box_mode, args.model, eye_model_choice(args.eye_model), args.box_scale,
                                      args.half)
    except (FileNotFoundError, ValueError, ModelUnavailable) as e:
        print(f"facemocap eval: {e}", file=sys.stderr)
        return 2
    scale = f" x {args.box_scale:g}" if args.box_scale != 1 else ""
    part = f", {args.half} half" if args.half else ""
    label = f"{Path(args.set_dir).name}{part} ({args.box_mode} boxes{scale})"
    if args.plot:
        plot_ced({f"{label}: mean {score.nme_mean * 100:.2f}%": score.per_face}, Path(args.plot))
    if args.json:
        print(json.dumps({"set": str(args.set_dir), "box_mode": args.box_mode, "box_scale": args.box_scale,
                          "half": args.half, **score.as_dict(),
                          "faces_detail": details if args.per_face else None}, indent=1))
    else:
        print(format_score(score, label))
        if args.plot:
            print(f"  cumulative error plot: {args.plot}")
    return 0


def _eval_video(args) -> int:
    from facemocap.server.landmarks import ModelUnavailable, eye_model_choice
    from facemocap.tools.evaluate import compare_video

    try:
        result = compare_video(Path(args.video), Path(args.reference), args.model, args.max_frames, eye_model_choice(args.eye_model))
    except (FileNotFoundError, ValueError, ModelUnavailable) as e:
        print(f"facemocap eval-video: {e}", file=sys.stderr)
        return 2
    if not args.series:
        result.pop("series")
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{Path(args.video).name}: {result['frames']} frames, face found in {result['found']}, "
          f"peer in {result['peer_found']}, compared {result['compared']}")
    for k, m in result["measures"].items():
        print(f"  {k:12s} correlation {m['correlation']:+.3f}   median ours {m['ours_median']:.3f} / peer "
              f"{m['peer_median']:.3f}   5th pct ours {m['ours_p5']:.3f} / peer {m['peer_p5']:.3f}"
              + (f"   peer-closed frames {m['peer_closed_frames']}, separated AUC {m['closed_vs_open_auc']:.3f}"
                 if "closed_vs_open_auc" in m else ""))
    if "nme_vs_peer_median" in result:
        print(f"  landmark distance to the peer: median {result['nme_vs_peer_median'] * 100:.2f}% of eye-corner distance")
    return 0


def _eval_synth(args) -> int:
    from facemocap.server.landmarks import ModelUnavailable
    from facemocap.tools.evaluate import evaluate_synthetic

    try:
        result = evaluate_synthetic(Path(args.val_dir), args.model)
    except (FileNotFoundError, ValueError, ModelUnavailable) as e:
        print(f"facemocap eval-synth: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    return 0


def register(sub) -> None:
    p = sub.add_parser("eval", help="score the product's landmarks on a labelled image set (NME, AUC, per region)",
                       description="Run the product's image -> landmarks path over SET_DIR/annotations.jsonl "
                                   "and report NME (by outer-eye-corner distance) mean/median, failure rate "
                                   "(NME > 8%), AUC@0.08, faces not found (scored 0.5), gross misses (NME > 25%) and "
                                   "the mean without them, per-region errors, and how open the open eyes are read (the share "
                                   "read under 0.6x their labelled opening).")
    p.add_argument("set_dir", metavar="SET_DIR", help="folder with annotations.jsonl (e.g. ../shared/data/faces-afw)")
    p.add_argument("--box-mode", choices=("detect", "gt"), default="detect",
                   help="detect: the product finds the face; gt: crop from the annotated box")
    p.add_argument("--box-scale", type=float, default=1.0, metavar="S",
                   help="gt mode: grow each annotated box S times about its centre (a crop too large, e.g. 1.6)")
    p.add_argument("--half", choices=("val", "test"), default=None,
                   help="only one fixed half of the set (faces in sha256(id) order, alternately): choose on val, report test")
    p.add_argument("--model", type=Path, default=None, help="landmark model (default: the packaged one)")
    p.add_argument("--eye-model", default=None, help="eye model (default: the packaged one if present; none: off)")
    p.add_argument("--plot", metavar="OUT.png", default=None, help="write the cumulative error curve here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--per-face", action="store_true", help="with --json: include each face's NME")
    p.set_defaults(func=_eval)

    v = sub.add_parser("eval-video", help="correlate our eye/mouth measures on a clip with a peer's landmarks",
                       description="Run the product's still-image path on every frame of VIDEO and compare the "
                                   "OpenVHead eye/mouth measures with a peer's per-frame landmarks (JSONL rows "
                                   "{frame, points}); the peer is a reference, not ground truth.")
    v.add_argument("video")
    v.add_argument("--reference", required=True, help="peer landmarks, e.g. ../shared/data/videos/dlib-reference/d3.jsonl")
    v.add_argument("--model", type=Path, default=None, help="landmark model (default: the packaged one)")
    v.add_argument("--eye-model", default=None, help="eye model (default: the packaged one if present; none: off)")
    v.add_argument("--max-frames", type=int, default=10_000, help="stop after this many frames")
    v.add_argument("--json", action="store_true", help="print the result as JSON")
    v.add_argument("--series", action="store_true", help="with --json: include the per-frame series")
    v.set_defaults(func=_eval_video)

    y = sub.add_parser("eval-synth", help="score the model on held-out rendered crops (render_dataset val split)")
    y.add_argument("val_dir", help="e.g. data/synth-v1/val")
    y.add_argument("--model", type=Path, default=None, help="landmark model (default: the packaged one)")
    y.set_defaults(func=_eval_synth)
