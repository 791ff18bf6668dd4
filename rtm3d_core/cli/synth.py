"""rtm3d-synth: write a synthetic KITTI-format dataset (stereo road scenes with labelled boxes):
independent frames in KITTI's object layout, or coherent drives in KITTI's tracking layout (plus the
same frames as an object root, see rtm3d_core.synth.sequences).

Examples::

    rtm3d-synth /tmp/synth --frames 200 --seed 0 --val-fraction 0.2
    rtm3d-synth /tmp/drives --sequences 4 --sequence-frames 100 --fps 10
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import List, Optional

from .common import OneLineParser
from rtm3d_core.synth import KITTI_CAMERA_HEIGHT, KITTI_IMAGE_SIZE, CameraError, SyntheticCamera, generate_dataset
from rtm3d_core.synth.sequences import DEFAULT_FPS, generate_sequences

# What either mode writes: --overwrite removes all of it, so that no mix of the two is left behind.
_OWNED_DIRS = ("training/image_2", "training/image_3", "training/calib", "training/label_2",
               "training/image_02", "training/image_03", "training/label_02", "training/poses", "object")


def _number(text: str, kind: type, what: str):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def _positive(text: str) -> int:
    value = _number(text, int, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = _number(text, int, "an integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _fraction(text: str) -> float:
    value = _number(text, float, "a number")
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


def _fps(text: str) -> float:
    value = _number(text, float, "a number")
    if not 0.0 < value <= 100.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 100] frames per second, got {value}")
    return value


def _image_side(text: str) -> int:
    value = _number(text, int, "an integer")
    if not 32 <= value <= 8192:
        raise argparse.ArgumentTypeError(f"must be in [32, 8192] pixels, got {value}")
    return value


def _finite(text: str) -> float:
    value = _number(text, float, "a number")
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


_EPILOG = """\
labels (label_2, for image_2 / P2):
  2D box      projection of the 3D box, cut at the near plane and clipped to the image
  truncated   share of the unclipped projected 2D box lying outside the image
  occluded    visible share of the object's own pixels: > 0.8 -> 0, > 0.4 -> 1, else 2
              (3 "unknown" is never written)
  dropped     objects with under 12 visible pixels or a centre behind the camera;
              small boxes keep their class (no DontCare lines)
image_3 is the right camera (P3, ~0.53 m baseline) of the same scene; it has no labels.

sequences (--sequences S --sequence-frames N [--fps F]): S drives of N frames, 1/F s apart,
  in KITTI's tracking layout: training/image_02/SSSS/NNNNNN.png (and image_03),
  training/label_02/SSSS.txt (17 columns: frame, track id, then the label_2 fields with
  truncated as a level 0/1/2; visible objects beyond 80 m are DontCare, track id -1),
  training/calib/SSSS.txt, training/poses/SSSS.txt (per frame the 3x4 world_from_camera,
  world = the camera at frame 0). object/ holds the same frames as a KITTI object root
  (hard-linked images, object/frame_map.txt: object frame -> sequence frame, splits by
  whole sequence), for rtm3d-detect --data OUT/object and rtm3d-eval.

camera: without --focal/--hfov, KITTI's camera scaled to --width/--height (focal length and
  cx with the width, cy with the height); with them, square pixels and the principal point at
  the image centre unless --cx/--cy say otherwise. --pitch tilts the camera down; the road is
  tilted in the camera frame and boxes stay upright in it (KITTI labels rotate about camera y
  only), so keep it to a few degrees.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="rtm3d-synth",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
        description=(
            "Render synthetic road scenes (Cars, Pedestrians, Cyclists as solid boxes with a\n"
            "marked front) into KITTI's layout: training/{image_2,image_3,calib,label_2} and\n"
            "ImageSets/{train,val,trainval}.txt. Frame k depends only on (seed, k), so the\n"
            "same seed gives byte-identical files. With --sequences, coherent drives (moving\n"
            "ego, traffic and pedestrians) in KITTI's tracking layout instead; sequence q\n"
            "depends only on (seed, q) and the options."
        ),
    )
    parser.add_argument("out", type=Path, metavar="OUT", help="output folder (created if missing)")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--frames", type=_positive, help="number of independent frames to render")
    mode.add_argument("--sequences", type=_positive, metavar="S", help="number of drives to render instead")
    parser.add_argument("--sequence-frames", type=_positive, default=None, metavar="N",
                        help="frames per drive (with --sequences; default 100)")
    parser.add_argument("--fps", type=_fps, default=None,
                        help=f"frames per second of a drive (with --sequences; default {DEFAULT_FPS:g})")
    parser.add_argument("--seed", type=_non_negative, default=0, help="random seed (default 0)")
    parser.add_argument("--val-fraction", type=_fraction, default=0.2,
                        help="share of frames (of whole drives, with --sequences) listed in ImageSets/val.txt "
                             "(default 0.2)")
    parser.add_argument("--width", type=_image_side, default=KITTI_IMAGE_SIZE[0],
                        help=f"image width in pixels (default {KITTI_IMAGE_SIZE[0]})")
    parser.add_argument("--height", type=_image_side, default=KITTI_IMAGE_SIZE[1],
                        help=f"image height in pixels (default {KITTI_IMAGE_SIZE[1]})")
    focal = parser.add_mutually_exclusive_group()
    focal.add_argument("--focal", type=_finite, default=None, metavar="PX",
                       help="focal length fx = fy in pixels (default: KITTI's 721.5 px scaled with the width)")
    focal.add_argument("--hfov", type=_finite, default=None, metavar="DEG",
                       help="horizontal field of view in degrees instead of --focal")
    parser.add_argument("--cx", type=_finite, default=None, metavar="PX", help="principal point column in pixels")
    parser.add_argument("--cy", type=_finite, default=None, metavar="PX", help="principal point row in pixels")
    parser.add_argument("--camera-height", type=_finite, default=KITTI_CAMERA_HEIGHT, metavar="M",
                        help=f"camera height above the road in metres (default KITTI's {KITTI_CAMERA_HEIGHT})")
    parser.add_argument("--pitch", type=_finite, default=0.0, metavar="DEG",
                        help="camera pitch in degrees, > 0 looking down (default 0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="if OUT already holds a dataset, delete what rtm3d-synth writes there first")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def camera_from_args(args: argparse.Namespace) -> SyntheticCamera:
    """The SyntheticCamera the options describe (CameraError with a one-line reason)."""
    size = (args.width, args.height)
    common = dict(cx=args.cx, cy=args.cy, height_above_ground=args.camera_height, pitch_deg=args.pitch)
    if args.focal is not None:
        return SyntheticCamera.from_focal(size, args.focal, **common)
    if args.hfov is not None:
        return SyntheticCamera.from_hfov(size, args.hfov, **common)
    return SyntheticCamera.kitti(size, **common)


def _existing_dataset(out: Path) -> bool:
    return any((out / d).is_dir() and any((out / d).iterdir()) for d in _OWNED_DIRS)


def _generate(args: argparse.Namespace, camera: SyntheticCamera) -> str:
    """Write the dataset the options ask for; the summary line to print."""
    out: Path = args.out
    if args.sequences is None:
        summary = generate_dataset(out, args.frames, args.seed, args.val_fraction, progress=not args.quiet,
                                   camera=camera)
        counts = ", ".join(f"{n} {name}" for name, n in summary.objects_per_class.items()) or "no objects"
        return (f"wrote {summary.frames} frames ({len(summary.train_ids)} train, {len(summary.val_ids)} val; "
                f"{counts}) to {out} at {summary.frames_per_second:.1f} frames/s; camera {camera.describe()}")
    frames = 100 if args.sequence_frames is None else args.sequence_frames
    fps = DEFAULT_FPS if args.fps is None else args.fps
    drives = generate_sequences(out, args.sequences, frames, args.seed, fps, args.val_fraction, camera,
                                progress=not args.quiet)
    counts = ", ".join(f"{n} {name}" for name, n in drives.objects_per_class.items()) or "no objects"
    return (f"wrote {drives.sequences} sequences of {frames} frames at {fps:g} fps "
            f"({len(drives.train_sequences)} train, {len(drives.val_sequences)} val; {drives.tracks} tracks, "
            f"{counts} labels) to {out} at {drives.frames_per_second:.1f} frames/s; camera {camera.describe()}")


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    out: Path = args.out
    if args.sequences is None and (args.sequence_frames is not None or args.fps is not None):
        parser.error("--sequence-frames and --fps need --sequences")
    try:
        camera = camera_from_args(args)
    except CameraError as exc:
        parser.error(str(exc))
    if out.exists() and not out.is_dir():
        parser.error(f"OUT {out} exists and is not a folder")
    if _existing_dataset(out):
        if not args.overwrite:
            # Writing over a larger earlier run would leave its extra frames behind, unlisted.
            parser.error(f"{out} already holds a dataset; pass --overwrite to replace it")
        for d in _OWNED_DIRS:
            shutil.rmtree(out / d, ignore_errors=True)
    try:
        print(_generate(args, camera))
    except OSError as exc:
        print(f"rtm3d-synth: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
