"""``rtm3d-make-bag``: a KITTI-layout folder (synthetic or real) -> a rosbag2 camera bag.

Each frame becomes one ``sensor_msgs/Image`` (bgr8, the image file's pixels) on ``<prefix>/image_raw``
and one ``sensor_msgs/CameraInfo`` (from the frame's P2, via msg_adapters.projection_to_camera_info)
on ``<prefix>/camera_info``, with the same header stamp, written at bag log time = stamp. The
CameraInfo is written first, so a consumer that pairs each image with the latest CameraInfo never
sees an image before its camera. KITTI's frames are rectified, so P2 is the right matrix (no
distortion) and every frame carries its own CameraInfo: frames of different sizes (KITTI's images
vary by a few pixels) are fine.

The frame ids go into metadata.yaml's ``custom_data`` (``rtm3d.kitti_frame_ids``) so that
``rtm3d-replay --kitti-out`` can name its prediction files by KITTI id, and ``rtm3d-eval --split``
lines them up with the ground truth even for a split's subset of frames.

Images may be any format OpenCV reads (:data:`IMAGE_EXTENSIONS`: KITTI's .png, exports' .jpg, ...).
Every frame's image and calib are checked before the bag is created, and a run that fails or is
stopped (SIGINT, SIGTERM, SIGHUP) removes its partial bag, so a bag that exists is complete.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.kitti import KittiFormatError, read_calib, read_split
from rtm3d_core.cli.signals import exit_status, interrupt_name, terminate_as_interrupt

from .bags import DEFAULT_QOS, KITTI_IDS_KEY, STORAGES, BagError, BagWriter, ns_to_stamp, remove_bag

__all__ = ["DEFAULT_START_NS", "IMAGE_EXTENSIONS", "KITTI_IDS_KEY", "MakeBagSummary", "build_parser",
           "main", "make_bag"]

#: First stamp: a fixed, obviously synthetic epoch (2001-09-09) so bags made twice are identical
#: and no one mistakes the stamps for wall-clock time.
DEFAULT_START_NS = 1_000_000_000 * 1_000_000_000
DEFAULT_FRAME_ID = "camera_optical_frame"
#: Image files taken from image_2 (any case): the formats a stock OpenCV build's imread decodes.
IMAGE_EXTENSIONS: Tuple[str, ...] = (".png", ".jpg", ".jpeg", ".jpe", ".bmp", ".dib", ".tif", ".tiff", ".webp",
                                     ".jp2", ".pbm", ".pgm", ".ppm", ".pnm", ".sr", ".ras")


@dataclass
class MakeBagSummary:
    path: Path
    storage: str
    frames: int
    frame_ids: List[str]
    image_topic: str
    camera_info_topic: str
    seconds: float
    #: files of image_2 that are not images OpenCV reads (so not frames), named for the user
    ignored: List[str] = field(default_factory=list)

    def format(self, max_listed: int = 10) -> str:
        text = (f"rtm3d-make-bag: wrote {self.frames} frames to {self.path} ({self.storage}): "
                f"{self.image_topic} [sensor_msgs/msg/Image], {self.camera_info_topic} "
                f"[sensor_msgs/msg/CameraInfo] in {self.seconds:.1f} s")
        if self.ignored:
            more = f" and {len(self.ignored) - max_listed} more" if len(self.ignored) > max_listed else ""
            text += (f"\n  ignored {len(self.ignored)} files of image_2 that are not images: "
                     f"{', '.join(self.ignored[:max_listed])}{more}")
        return text


def _training_dir(root: Path) -> Path:
    """``ROOT/training`` -- or ROOT itself when it already is the training folder."""
    for candidate in (root / "training", root):
        if (candidate / "image_2").is_dir():
            return candidate
    raise KittiFormatError(root, "not a KITTI-layout folder: no training/image_2 (nor image_2) in it")


def _split_file(root: Path, split: str) -> Path:
    path = Path(split)
    if path.is_file():
        return path
    named = root / "ImageSets" / (split if split.endswith(".txt") else f"{split}.txt")
    if named.is_file():
        return named
    raise KittiFormatError(path, f"no such split file (nor {named})")


def _image_index(image_dir: Path) -> Tuple[Dict[str, List[Path]], List[str]]:
    """(frame id -> its image files, names of the other files); hidden files are neither."""
    images: Dict[str, List[Path]] = {}
    others: List[str] = []
    for path in sorted(image_dir.iterdir()):
        if path.name.startswith("."):
            continue
        if path.is_file() and path.suffix.lower() in IMAGE_EXTENSIONS:
            images.setdefault(path.stem, []).append(path)
        else:
            others.append(path.name)
    return images, others


def _frame_image(images: Dict[str, List[Path]], image_dir: Path, frame: str) -> Path:
    found = images.get(frame, [])
    if not found:
        raise KittiFormatError(image_dir / f"{frame}.png",
                               f"frame {frame}: no such file (nor {frame} with another image extension)")
    if len(found) > 1:  # choosing one silently could put the wrong picture in the bag
        raise KittiFormatError(image_dir, f"frame {frame}: several images ({', '.join(p.name for p in found)}); "
                                          f"keep one")
    return found[0]


def _topic(prefix: str, name: str) -> str:
    prefix = "/" + prefix.strip("/") if prefix.strip("/") else ""
    return f"{prefix}/{name}"


def make_bag(root: Union[str, Path], out: Union[str, Path], split: Optional[str] = None,
             storage: str = "sqlite3", rate: float = 10.0, frame_id: str = DEFAULT_FRAME_ID,
             topic_prefix: str = "/camera", start_ns: int = DEFAULT_START_NS, overwrite: bool = False,
             progress: bool = False) -> MakeBagSummary:
    """Write the bag; raises KittiFormatError (bad dataset, naming the file) or BagError (bad output)."""
    if not rate > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    root, out = Path(root), Path(out)
    training = _training_dir(root)
    image_dir = training / "image_2"
    images, others = _image_index(image_dir)
    frames = read_split(_split_file(root, split)) if split is not None else sorted(images)
    if not frames:
        raise KittiFormatError(image_dir, f"no frames (images: {', '.join(IMAGE_EXTENSIONS)}) to put in the bag")
    image_topic, info_topic = _topic(topic_prefix, "image_raw"), _topic(topic_prefix, "camera_info")
    # Fail before creating anything rather than leave half a bag behind: every image is there and
    # every calib parses (a calib file is a few hundred bytes; even all of KITTI's read in a second).
    plan: List[Tuple[str, Path, np.ndarray]] = []
    for frame in frames:
        image_path = _frame_image(images, image_dir, frame)
        calib_path = training / "calib" / f"{frame}.txt"
        if not calib_path.is_file():
            raise KittiFormatError(calib_path, f"frame {frame}: no such file")
        plan.append((frame, image_path, read_calib(calib_path).P2))
    t0 = time.perf_counter()
    writer = BagWriter(out, storage, overwrite=overwrite)
    try:
        _write_frames(writer, plan, image_topic, info_topic, frame_id, start_ns, 1e9 / rate, progress)
    except BaseException:
        remove_bag(out)  # a failed or interrupted run's bag would look complete to the next tool
        raise
    return MakeBagSummary(out, storage, len(frames), frames, image_topic, info_topic, time.perf_counter() - t0,
                          ignored=others if split is None else [])


def _write_frames(writer: BagWriter, plan: Sequence[Tuple[str, Path, np.ndarray]], image_topic: str,
                  info_topic: str, frame_id: str, start_ns: int, period_ns: float, progress: bool) -> None:
    from tqdm import tqdm

    with writer:
        writer.add_topic(info_topic, "sensor_msgs/msg/CameraInfo", qos=(DEFAULT_QOS,))
        writer.add_topic(image_topic, "sensor_msgs/msg/Image", qos=(DEFAULT_QOS,))
        writer.set_custom_data(KITTI_IDS_KEY, " ".join(frame for frame, _, _ in plan))
        for index, (frame, image_path, P2) in enumerate(tqdm(plan, desc="rtm3d-make-bag", unit="frame",
                                                             file=sys.stderr, disable=not progress)):
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            if image is None:
                raise KittiFormatError(image_path, "missing or not a readable image")
            stamp_ns = start_ns + int(round(index * period_ns))
            image_msg = bgr_to_image_msg(image)
            image_msg.header.stamp = ns_to_stamp(stamp_ns)
            image_msg.header.frame_id = frame_id
            info = projection_to_camera_info(P2, image.shape[1], image.shape[0], image_msg.header)
            writer.write(info_topic, stamp_ns, info)
            writer.write(image_topic, stamp_ns, image_msg)


_DESCRIPTION = """\
Turn a KITTI-layout folder (real KITTI or rtm3d-synth output: ROOT/training/image_2/*.png and
ROOT/training/calib/*.txt) into a rosbag2 bag that rtm3d-replay, rtm3d-play, ros2 bag play and
the rtm3d node consume (images may also be .jpg, .bmp, ... -- what OpenCV reads):

  <prefix>/image_raw    sensor_msgs/msg/Image (bgr8)
  <prefix>/camera_info  sensor_msgs/msg/CameraInfo (P and K from the frame's P2, no distortion)

Frames are stamped start + i / rate (same stamp on image and camera info; bag log time = stamp).
Without --split, all frames of training/image_2 in name order; files there that are not images
are listed in the summary.
"""

_EPILOG = """\
exit status: 0 success, 1 unreadable dataset or unwritable output (one line on stderr naming
the file), 2 bad command line, 128 + the signal number when stopped by SIGINT (130), SIGTERM
(143) or SIGHUP (129); a failed or stopped run removes its partial bag.

example:
  rtm3d-synth data/synth --frames 20 --seed 0
  rtm3d-make-bag data/synth --out bags/synth_val --split val --storage mcap
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtm3d-make-bag", description=_DESCRIPTION, epilog=_EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, metavar="KITTI_ROOT", help="dataset folder holding training/")
    parser.add_argument("--out", required=True, type=Path, metavar="BAG", help="bag folder to create")
    parser.add_argument("--split", metavar="FILE_OR_NAME",
                        help="frames to include: a file of ids, or NAME for ROOT/ImageSets/NAME.txt (e.g. val)")
    parser.add_argument("--storage", choices=STORAGES, default="sqlite3",
                        help="rosbag2 storage plugin, as ros2 bag record -s (default: sqlite3)")
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ",
                        help="frame rate the stamps are spaced by (default: 10, KITTI's camera rate)")
    parser.add_argument("--frame-id", default=DEFAULT_FRAME_ID, metavar="ID",
                        help=f"header frame_id of images and camera infos (default: {DEFAULT_FRAME_ID})")
    parser.add_argument("--topic-prefix", default="/camera", metavar="NS",
                        help="namespace of the two topics (default: /camera)")
    parser.add_argument("--start-time", type=float, default=DEFAULT_START_NS / 1e9, metavar="SEC",
                        help="stamp of the first frame in seconds since the epoch (default: 1000000000)")
    parser.add_argument("--overwrite", action="store_true", help="replace BAG if it exists (a bag folder only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (drawn only on a terminal)")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.rate > 0:
        print(f"rtm3d-make-bag: error: --rate must be > 0, got {args.rate}", file=sys.stderr)
        return 2
    try:
        with terminate_as_interrupt():
            summary = make_bag(args.root, args.out, split=args.split, storage=args.storage, rate=args.rate,
                               frame_id=args.frame_id, topic_prefix=args.topic_prefix,
                               start_ns=int(round(args.start_time * 1e9)), overwrite=args.overwrite,
                               progress=not args.no_progress and sys.stderr.isatty())
    except KeyboardInterrupt as exc:
        print(f"rtm3d-make-bag: interrupted by {interrupt_name(exc)}; no bag written at {args.out}", file=sys.stderr)
        return exit_status(exc)
    except (KittiFormatError, BagError) as err:
        print(f"rtm3d-make-bag: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"rtm3d-make-bag: error: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 1
    print(summary.format())
    return 0


if __name__ == "__main__":
    sys.exit(main())
