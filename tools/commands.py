"""Subcommands of this part (see facemocap.cli.COMMAND_MODULES): ``facemocap eval``."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _eval(args) -> int:
    from facemocap.server.landmarks import ModelUnavailable
    from facemocap.tools.evaluate import evaluate_set, format_score, plot_ced

    try:
        score, details = evaluate_set(Path(args.set_dir), args.box_mode, args.model)
    except (FileNotFoundError, ValueError, ModelUnavailable) as e:
        print(f"facemocap eval: {e}", file=sys.stderr)
        return 2
    label = f"{Path(args.set_dir).name} ({args.box_mode} boxes)"
    if args.plot:
        plot_ced({f"{label}: mean {score.nme_mean * 100:.2f}%": score.per_face}, Path(args.plot))
    if args.json:
        print(json.dumps({"set": str(args.set_dir), "box_mode": args.box_mode, **score.as_dict(),
                          "faces_detail": details if args.per_face else None}, indent=1))
    else:
        print(format_score(score, label))
        if args.plot:
            print(f"  cumulative error plot: {args.plot}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("eval", help="score the product's landmarks on a labelled image set (NME, AUC, per region)",
                       description="Run the product's image -> landmarks path over SET_DIR/annotations.jsonl "
                                   "and report NME (by outer-eye-corner distance) mean/median, failure rate "
                                   "(NME > 8%%), AUC@0.08, faces not found (scored 0.5), per-region errors.")
    p.add_argument("set_dir", metavar="SET_DIR", help="folder with annotations.jsonl (e.g. ../shared/data/faces-afw)")
    p.add_argument("--box-mode", choices=("detect", "gt"), default="detect",
                   help="detect: the product finds the face; gt: crop from the annotated box")
    p.add_argument("--model", type=Path, default=None, help="landmark model (default: the packaged one)")
    p.add_argument("--plot", metavar="OUT.png", default=None, help="write the cumulative error curve here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--per-face", action="store_true", help="with --json: include each face's NME")
    p.set_defaults(func=_eval)
