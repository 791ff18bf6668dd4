"""``rtm3d-eval``: score KITTI-format predictions against KITTI ground truth (official devkit rules)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from rtm3d_core.evaluation import format_table
from rtm3d_core.evaluation.kitti_eval import evaluate
from rtm3d_core.kitti.errors import KittiFormatError

_DESCRIPTION = """\
Evaluate 3D object detections with the semantics of the KITTI object benchmark's
devkit (evaluate_object.cpp): classes Car, Pedestrian, Cyclist; difficulties
easy / moderate / hard (min 2D box height 40/25/25 px, max occlusion 0/1/2,
max truncation 0.15/0.30/0.50); Van and Person_sitting are neighbours of Car and
Pedestrian (neither TP nor FP); detections inside DontCare boxes are not FP.

Metrics: AP2D and AOS (image boxes), AP_BEV (rotated ground-plane boxes) and AP3D.
Overlap thresholds: "strict" 0.7/0.5/0.5 (Car/Pedestrian/Cyclist) for 2D, BEV
and 3D; "loose" 0.5/0.25/0.25 for BEV and 3D. Each as R11 (11 recall points,
0 included) and R40 (40 recall points 1/40..1), in percent.

Files: one KITTI label_2 text file per frame (000123.txt). Predictions have the
16th field, the score. Frames are those of --split, else every *.txt of --gt.
Every frame needs a prediction file (an empty file: no detections), as in the
devkit; a missing one is an error unless --missing-as-empty. A value that is
not a finite number (nan, inf) in any numeric field is an error naming the
file and line. AOS is n/a when some detection's alpha is -10 (unknown), as in
the devkit.
"""

_EPILOG = """\
exit status: 0 success, 1 unreadable, malformed or missing input (one line on
stderr naming the file and line; for missing predictions, how many and the
first), 2 bad command line.

example:
  rtm3d-eval --gt kitti/training/label_2 --pred out/val/data \\
             --split kitti/ImageSets/val.txt --json out/val/kitti_eval.json
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (separate so tests and docs can inspect it)."""
    parser = argparse.ArgumentParser(
        prog="rtm3d-eval", description=_DESCRIPTION, epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gt", required=True, type=Path, metavar="LABEL_DIR",
                        help="ground-truth folder of KITTI label files (e.g. training/label_2)")
    parser.add_argument("--pred", required=True, type=Path, metavar="PRED_DIR",
                        help="prediction folder, one KITTI label file with scores per frame")
    parser.add_argument("--split", type=Path, metavar="FILE",
                        help="file of frame ids to evaluate, one per line (default: all files in LABEL_DIR)")
    parser.add_argument("--json", type=Path, metavar="OUT",
                        help='also write the figures to OUT as {"strict": {CLASS: {"2d"|"aos"|"bev"|"3d": '
                             '{"R11": [easy, moderate, hard], "R40": [...]}}}, "loose": {CLASS: {"bev"|"3d": ...}}}')
    parser.add_argument("--missing-as-empty", action="store_true",
                        help="score a frame without a prediction file as a frame without detections "
                             "(default: a missing prediction file is an error, as in the devkit)")
    parser.add_argument("--no-progress", action="store_true",
                        help="do not draw progress bars (they are drawn on stderr only when it is a terminal)")
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run the evaluation; returns (and exits with) the process status."""
    args = build_parser().parse_args(argv)
    try:
        progress = not args.no_progress and sys.stderr.isatty()
        result = evaluate(args.gt, args.pred, split=args.split, progress=progress,
                          missing_as_empty=args.missing_as_empty)
    except KittiFormatError as err:
        print(f"rtm3d-eval: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        name = err.filename if err.filename is not None else ""
        print(f"rtm3d-eval: error: {name}: {err.strerror or err}", file=sys.stderr)
        return 1
    sys.stdout.write(format_table(result))
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        except OSError as err:
            print(f"rtm3d-eval: error: {args.json}: cannot write: {err.strerror or err}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
