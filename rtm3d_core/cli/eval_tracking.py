"""``rtm3d-eval-tracking``: score KITTI tracking results against KITTI tracking ground truth (HOTA, CLEAR
MOT, IDF1 per class)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from rtm3d_core.cli.common import OneLineParser
from rtm3d_core.evaluation.tracking import (SIMILARITIES, TRACKING_CLASSES, KittiTrackingRules, TrackingEvalConfig,
                                            evaluate_tracking, format_table, make_similarity, result_to_dict)
from rtm3d_core.kitti.errors import KittiFormatError

_PROG = "rtm3d-eval-tracking"
_DESCRIPTION = """\
Evaluate multi-object tracking on the KITTI tracking layout, per class (Car,
Pedestrian, Cyclist): HOTA with DetA, AssA, LocA (averaged over alpha = 0.05 ..
0.95), CLEAR MOT (MOTA, MOTP, ID switches, ID switches per 100 ground-truth
tracks, fragmentations, MT/PT/ML, FP, FN) and IDF1 (IDP, IDR), in percent.

Files: --gt holds KITTI tracking labels, one SSSS.txt per sequence (17 columns:
frame id type truncated occluded alpha bbox(4) dims(3) location(3) rotation_y);
--pred one results file of the same name per sequence (the same columns plus
the score; an empty file: nothing tracked).

KITTI's conventions (as TrackEval's Kitti2DBox): Van is a distractor of Car,
Person (sitting) of Pedestrian -- predictions matched to them are neither right
nor wrong, and so are predictions matched to ground truth occluded more than
level 2 or truncated at all; unmatched predictions at most 25 px tall or more
than half inside a DontCare region are dropped. A CLEAR MOT / IDF1 match needs
similarity >= 0.5.

Similarities: iou2d (default) -- IoU of the image boxes, KITTI's 2D tracking
benchmark; ground -- max(0, 1 - d / (tau * max(z_gt, z0))) with d the distance
of the box centres on the ground plane (x, z): a tolerance that grows with the
depth, as a monocular detector's depth error does (tau 0.1, z0 10 m: a match
within 5 % of the depth, at least 0.5 m).
"""
_EPILOG = """\
exit status: 0 success, 1 bad input (a missing folder or file, a malformed
line: one line on stderr naming the file and line), 2 bad command line.

example:
  rtm3d-eval-tracking --gt kitti/training/label_02 --pred out/tracks \\
      --sequences 0000 0001 --similarity ground --max-depth 50 --json out/tracking.json
"""


def _sequence_name(text: str) -> str:
    return text.zfill(4) if text.isdigit() else text


def _class_name(text: str) -> str:
    for name in TRACKING_CLASSES:
        if name.lower() == text.lower():
            return name
    raise argparse.ArgumentTypeError(f"unknown class {text!r} (choose from {', '.join(TRACKING_CLASSES)})")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (separate so tests and docs can inspect it)."""
    parser = OneLineParser(prog=_PROG, description=_DESCRIPTION, epilog=_EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gt", required=True, type=Path, metavar="LABEL_DIR",
                        help="ground-truth folder of KITTI tracking labels (e.g. training/label_02)")
    parser.add_argument("--pred", required=True, type=Path, metavar="PRED_DIR",
                        help="results folder, one SSSS.txt per sequence")
    parser.add_argument("--sequences", nargs="+", type=_sequence_name, metavar="SSSS",
                        help="sequences to score (default: every *.txt of LABEL_DIR); 3 means 0003")
    parser.add_argument("--similarity", choices=SIMILARITIES, default="iou2d",
                        help="iou2d: image-box IoU (default); ground: depth-scaled ground-plane distance")
    parser.add_argument("--ground-tau", type=_positive, default=0.1, metavar="TAU",
                        help="ground similarity: 0 at a centre distance of TAU x depth (default 0.1)")
    parser.add_argument("--ground-z0", type=_positive, default=10.0, metavar="M",
                        help="ground similarity: depths below M metres are scaled as M (default 10)")
    parser.add_argument("--max-depth", type=_positive, metavar="M",
                        help="score within M metres: ground truth farther (location z) is ignored, and farther "
                             "predictions matched to nothing are not false positives")
    parser.add_argument("--classes", nargs="+", type=_class_name, default=list(TRACKING_CLASSES), metavar="CLASS",
                        help=f"classes to score (default: {' '.join(TRACKING_CLASSES)})")
    parser.add_argument("--json", type=Path, metavar="OUT",
                        help="also write every figure (per class, per sequence, HOTA per alpha) to OUT")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (drawn on stderr only when it is a terminal and there are "
                             "more than 4 sequences)")
    return parser


def _config(args: argparse.Namespace) -> TrackingEvalConfig:
    similarity = make_similarity(args.similarity, tau=args.ground_tau, z0=args.ground_z0)
    return TrackingEvalConfig(classes=tuple(dict.fromkeys(args.classes)), similarity=similarity,
                              rules=KittiTrackingRules(max_depth=args.max_depth))


def _fail(message: str) -> int:
    print(f"{_PROG}: error: {message}", file=sys.stderr)
    return 1


def main(argv: Optional[List[str]] = None) -> int:
    """Run the evaluation; returns the process status (0, or 1 for bad input). A bad command line exits
    with status 2 (argparse's one usage line), --help with 0, as every rtm3d command does."""
    args = build_parser().parse_args(argv)
    progress = (not args.no_progress and sys.stderr.isatty()
                and (args.sequences is None or len(args.sequences) > 4))
    try:
        result = evaluate_tracking(args.gt, args.pred, sequences=args.sequences, config=_config(args),
                                   progress=progress)
    except KittiFormatError as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"{err.filename if err.filename is not None else ''}: {err.strerror or err}")
    sys.stdout.write(format_table(result))
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(result_to_dict(result), indent=2) + "\n")
        except OSError as err:
            return _fail(f"{args.json}: cannot write: {err.strerror or err}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
