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

A KITTI *tracking* folder (``rtm3d-synth OUT --sequences S``: training/image_02/SSSS/NNNNNN.png,
calib/SSSS.txt, poses/SSSS.txt) gives the bag of one drive: its frames in order at the drive's own
fps (rtm3d-synth's marker records it), so consecutive stamps are 1/fps apart as the drive was
rendered, plus ``nav_msgs/Odometry`` on ``/odom`` from its poses (rtm3d_ros.drive_odometry: the
image's optical frame in ``odom``, twist in the child frame), written between the CameraInfo and the
Image of each frame. Its custom_data adds the sequence name and each image's frame number in it
(``rtm3d.kitti_sequence``, ``rtm3d.kitti_sequence_frames``) for rtm3d-replay's tracking result files;
``rtm3d.kitti_frame_ids`` are then the object ids of rtm3d-synth's OUT/object/ (its frame_map.txt),
so --kitti-out files score against that object root. An object root's bag is unchanged by all this.

Images may be any format OpenCV reads (:data:`IMAGE_EXTENSIONS`: KITTI's .png, exports' .jpg, ...).
Every frame's image and calib are checked before the bag is created, and a run that fails or is
stopped (SIGINT, SIGTERM, SIGHUP) removes its partial bag, so a bag that exists is complete.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from std_msgs.msg import Header

from msg_adapters import bgr_to_image_msg, pose_to_odometry, projection_to_camera_info
from rtm3d_core.core.data_domain import MARKER
from rtm3d_core.kitti import KittiFormatError, read_calib, read_split, read_tracking_calib
from rtm3d_core.cli.signals import exit_status, interrupt_name, terminate_as_interrupt

from .bags import (DEFAULT_QOS, KITTI_IDS_KEY, KITTI_SEQUENCE_FRAMES_KEY, KITTI_SEQUENCE_KEY, STORAGES, BagError,
                   BagWriter, ns_to_stamp, remove_bag)
from .drive_odometry import ODOM_FRAME_ID, body_twists, optical_frame_poses, read_poses

__all__ = ["DEFAULT_ODOM_TOPIC", "DEFAULT_START_NS", "IMAGE_EXTENSIONS", "KITTI_IDS_KEY", "MakeBagSummary",
           "build_parser", "main", "make_bag"]

#: First stamp: a fixed, obviously synthetic epoch (2001-09-09) so bags made twice are identical
#: and no one mistakes the stamps for wall-clock time.
DEFAULT_START_NS = 1_000_000_000 * 1_000_000_000
DEFAULT_FRAME_ID = "camera_optical_frame"
#: Where a drive's ego poses go (nav_msgs/Odometry), the name robots publish odometry under.
DEFAULT_ODOM_TOPIC = "/odom"
#: KITTI's camera rate: a drive's when rtm3d-synth's marker does not say, and an object root's.
DEFAULT_DRIVE_FPS = 10.0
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
    sequence: str = ""  # the drive written (SSSS) of a tracking root; "" for an object root
    rate: float = DEFAULT_DRIVE_FPS  # Hz the stamps are spaced by
    odometry_topic: str = ""  # "" when the bag has no odometry

    def format(self, max_listed: int = 10) -> str:
        what = f"frames of sequence {self.sequence} ({self.rate:g} Hz)" if self.sequence else "frames"
        odometry = f", {self.odometry_topic} [nav_msgs/msg/Odometry]" if self.odometry_topic else ""
        text = (f"rtm3d-make-bag: wrote {self.frames} {what} to {self.path} ({self.storage}): "
                f"{self.image_topic} [sensor_msgs/msg/Image], {self.camera_info_topic} "
                f"[sensor_msgs/msg/CameraInfo]{odometry} in {self.seconds:.1f} s")
        if self.sequence and not self.odometry_topic:
            text += f"\n  no poses file for sequence {self.sequence}: no odometry in the bag"
        if self.ignored:
            more = f" and {len(self.ignored) - max_listed} more" if len(self.ignored) > max_listed else ""
            where = f"image_02/{self.sequence}" if self.sequence else "image_2"
            text += (f"\n  ignored {len(self.ignored)} files of {where} that are not images: "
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
             storage: str = "sqlite3", rate: Optional[float] = None, frame_id: str = DEFAULT_FRAME_ID,
             topic_prefix: str = "/camera", start_ns: int = DEFAULT_START_NS, overwrite: bool = False,
             progress: bool = False, sequence: Optional[str] = None,
             odom_topic: str = DEFAULT_ODOM_TOPIC) -> MakeBagSummary:
    """Write the bag; raises KittiFormatError (bad dataset, naming the file) or BagError (bad output).

    ``root``: a KITTI object root (training/image_2), or a tracking root (training/image_02/SSSS, as
    ``rtm3d-synth --sequences`` writes): then ``sequence`` (SSSS; may be left out when there is one)
    is the drive to write, at its fps unless ``rate`` is given, with its poses on ``odom_topic``.
    ``rate`` None: the drive's fps, 10 Hz (KITTI's camera rate) for an object root.
    """
    if rate is not None and not rate > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    root, out = Path(root), Path(out)
    plan = (_sequence_plan(root, sequence, split, rate) if _is_tracking_root(root, sequence)
            else _object_plan(root, split, 10.0 if rate is None else rate))
    image_topic, info_topic = _topic(topic_prefix, "image_raw"), _topic(topic_prefix, "camera_info")
    odom = odom_topic if plan.poses is not None else ""
    t0 = time.perf_counter()
    writer = BagWriter(out, storage, overwrite=overwrite)
    try:
        _write_frames(writer, plan, image_topic, info_topic, odom, frame_id, start_ns, progress)
    except BaseException:
        remove_bag(out)  # a failed or interrupted run's bag would look complete to the next tool
        raise
    return MakeBagSummary(out, storage, len(plan.frames), plan.frame_ids, image_topic, info_topic,
                          time.perf_counter() - t0, ignored=plan.ignored, sequence=plan.sequence, rate=plan.rate,
                          odometry_topic=odom)


@dataclass(frozen=True)
class _Plan:
    """What goes in the bag, checked before it is created: (name, image, P2) per frame in order."""

    frames: List[Tuple[str, Path, np.ndarray]]
    frame_ids: List[str]  # the KITTI object ids of the frames (KITTI_IDS_KEY)
    rate: float
    ignored: List[str] = field(default_factory=list)
    sequence: str = ""  # tracking layout: the drive's name (SSSS), its frames' names being NNNNNN
    poses: Optional[np.ndarray] = None  # [N, 4, 4] odometry of the image's optical frame (drive_odometry)


def _object_plan(root: Path, split: Optional[str], rate: float) -> _Plan:
    training = _training_dir(root)
    image_dir = training / "image_2"
    images, others = _image_index(image_dir)
    frames = read_split(_split_file(root, split)) if split is not None else sorted(images)
    if not frames:
        raise KittiFormatError(image_dir, f"no frames (images: {', '.join(IMAGE_EXTENSIONS)}) to put in the bag")
    # Fail before creating anything rather than leave half a bag behind: every image is there and
    # every calib parses (a calib file is a few hundred bytes; even all of KITTI's read in a second).
    plan: List[Tuple[str, Path, np.ndarray]] = []
    for frame in frames:
        image_path = _frame_image(images, image_dir, frame)
        calib_path = training / "calib" / f"{frame}.txt"
        if not calib_path.is_file():
            raise KittiFormatError(calib_path, f"frame {frame}: no such file")
        plan.append((frame, image_path, read_calib(calib_path).P2))
    return _Plan(plan, list(frames), rate, ignored=others if split is None else [])


def _tracking_dir(root: Path) -> Optional[Path]:
    """``ROOT/training`` -- or ROOT itself -- when it holds tracking's image_02/SSSS folders, else None."""
    for candidate in (root / "training", root):
        if (candidate / "image_02").is_dir():
            return candidate
    return None


def _is_tracking_root(root: Path, sequence: Optional[str]) -> bool:
    """A sequence asked for, or no object layout but a tracking one (rtm3d-synth --sequences' OUT)."""
    if sequence is not None:
        return True
    has_object = any((c / "image_2").is_dir() for c in (root / "training", root))
    return not has_object and _tracking_dir(root) is not None


def _sequence_name(training: Path, sequence: Optional[str]) -> str:
    """SSSS: the one asked for (``3`` is ``0003``), or the only sequence; else KittiFormatError listing them."""
    found = sorted(p.name for p in (training / "image_02").iterdir() if p.is_dir() and not p.name.startswith("."))
    if sequence is None:
        if len(found) != 1:
            raise KittiFormatError(training / "image_02", f"{len(found)} sequences ({', '.join(found) or 'none'}); "
                                                          f"choose one with --sequence")
        return found[0]
    name = f"{int(sequence):04d}" if sequence.strip().isdigit() else sequence.strip()
    if name not in found:
        raise KittiFormatError(training / "image_02" / name,
                               f"no such sequence (sequences: {', '.join(found) or 'none'})")
    return name


def _drive_fps(root: Path) -> float:
    """The drive's frame rate as rtm3d-synth recorded it (its marker's ``fps``), else KITTI's 10 Hz."""
    for folder in (root, root.parent):
        try:
            fps = float(json.loads((folder / MARKER).read_text()).get("fps", DEFAULT_DRIVE_FPS))
        except (OSError, ValueError, TypeError, AttributeError):
            continue
        if fps > 0:
            return fps
    return DEFAULT_DRIVE_FPS


def _object_ids(root: Path, sequence: str, frames: Sequence[str]) -> List[str]:
    """The KITTI object ids of a drive's frames from rtm3d-synth's object/frame_map.txt (so replay's
    --kitti-out files score against OUT/object/), else the frames' own names."""
    mapping: Dict[Tuple[str, str], str] = {}
    for folder in (root, root.parent):
        path = folder / "object" / "frame_map.txt"
        if path.is_file():
            for line in path.read_text().splitlines():
                parts = line.split()
                if len(parts) == 3:
                    mapping[(parts[1], parts[2])] = parts[0]
            break
    ids = [mapping.get((sequence, frame)) for frame in frames]
    return [str(i) for i in ids] if all(ids) else list(frames)


def _sequence_plan(root: Path, sequence: Optional[str], split: Optional[str], rate: Optional[float]) -> _Plan:
    """One drive of a tracking root: its images, its calib's P2 and, when it has a poses file, its odometry."""
    from msg_adapters import optical_frame_offset

    training = _tracking_dir(root)
    if training is None:
        raise KittiFormatError(root, "not a KITTI tracking folder: no training/image_02 (nor image_02) in it")
    if split is not None:
        raise KittiFormatError(root, "--split picks object frames; a tracking folder's drive is chosen with "
                                     "--sequence")
    name = _sequence_name(training, sequence)
    image_dir = training / "image_02" / name
    images, others = _image_index(image_dir)
    frames = sorted(images)
    if not frames:
        raise KittiFormatError(image_dir, f"no frames (images: {', '.join(IMAGE_EXTENSIONS)}) to put in the bag")
    calib_path = training / "calib" / f"{name}.txt"
    if not calib_path.is_file():
        raise KittiFormatError(calib_path, f"sequence {name}: no such file")
    P2 = read_tracking_calib(calib_path).P2
    plan = [(frame, _frame_image(images, image_dir, frame), P2) for frame in frames]
    poses = None
    poses_path = training / "poses" / f"{name}.txt"
    if poses_path.is_file():  # KITTI's own tracking data has oxts instead: no odometry then
        all_poses = read_poses(poses_path)
        index = [int(frame) if frame.isdigit() else -1 for frame in frames]
        if min(index) < 0 or max(index) >= len(all_poses):
            raise KittiFormatError(poses_path, f"{len(all_poses)} poses for frames {frames[0]}..{frames[-1]}")
        poses = optical_frame_poses(all_poses[index], optical_frame_offset(P2))
    return _Plan(plan, _object_ids(root, name, frames), _drive_fps(root) if rate is None else rate, others,
                 sequence=name, poses=poses)


def _write_frames(writer: BagWriter, plan: _Plan, image_topic: str, info_topic: str, odom_topic: str,
                  frame_id: str, start_ns: int, progress: bool) -> None:
    """CameraInfo, then Odometry (a drive with poses), then Image per frame, all at the frame's stamp."""
    from tqdm import tqdm

    period_ns = 1e9 / plan.rate
    stamps = [start_ns + int(round(index * period_ns)) for index in range(len(plan.frames))]
    twists = body_twists(plan.poses, np.array(stamps) * 1e-9) if odom_topic else None
    with writer:
        writer.add_topic(info_topic, "sensor_msgs/msg/CameraInfo", qos=(DEFAULT_QOS,))
        if odom_topic:
            writer.add_topic(odom_topic, "nav_msgs/msg/Odometry", qos=(DEFAULT_QOS,))
        writer.add_topic(image_topic, "sensor_msgs/msg/Image", qos=(DEFAULT_QOS,))
        writer.set_custom_data(KITTI_IDS_KEY, " ".join(plan.frame_ids))
        if plan.sequence:
            writer.set_custom_data(KITTI_SEQUENCE_KEY, plan.sequence)
            writer.set_custom_data(KITTI_SEQUENCE_FRAMES_KEY, " ".join(frame for frame, _, _ in plan.frames))
        for index, (frame, image_path, P2) in enumerate(tqdm(plan.frames, desc="rtm3d-make-bag", unit="frame",
                                                             file=sys.stderr, disable=not progress)):
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            if image is None:
                raise KittiFormatError(image_path, "missing or not a readable image")
            stamp_ns = stamps[index]
            image_msg = bgr_to_image_msg(image)
            image_msg.header.stamp = ns_to_stamp(stamp_ns)
            image_msg.header.frame_id = frame_id
            info = projection_to_camera_info(P2, image.shape[1], image.shape[0], image_msg.header)
            writer.write(info_topic, stamp_ns, info)
            if twists is not None:
                header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=ODOM_FRAME_ID)
                writer.write(odom_topic, stamp_ns, pose_to_odometry(plan.poses[index], twists[0][index],
                                                                    twists[1][index], header, frame_id))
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

A KITTI tracking folder (rtm3d-synth OUT --sequences S: ROOT/training/image_02/SSSS/*.png,
calib/SSSS.txt, poses/SSSS.txt) gives the bag of one drive (--sequence SSSS; optional when there
is one), stamped at the drive's fps (rtm3d-synth's marker; 10 Hz otherwise) unless --rate says,
plus its ego poses when it has a poses file:

  /odom                 nav_msgs/msg/Odometry: frame_id odom (the image's optical frame at the
                        first frame), child_frame_id the images' frame id; pose = the optical
                        frame's, twist in the child frame from finite differences of the poses
"""

_EPILOG = """\
exit status: 0 success, 1 unreadable dataset or unwritable output (one line on stderr naming
the file), 2 bad command line, 128 + the signal number when stopped by SIGINT (130), SIGTERM
(143) or SIGHUP (129); a failed or stopped run removes its partial bag.

example:
  rtm3d-synth data/synth --frames 20 --seed 0
  rtm3d-make-bag data/synth --out bags/synth_val --split val --storage mcap
  rtm3d-synth data/drives --sequences 4 --sequence-frames 100 --seed 1
  rtm3d-make-bag data/drives --sequence 0003 --out bags/drive_0003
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
    parser.add_argument("--sequence", metavar="SSSS",
                        help="drive of a KITTI tracking folder to write (default: its only one)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="frame rate the stamps are spaced by (default: a drive's fps, else 10, "
                             "KITTI's camera rate)")
    parser.add_argument("--frame-id", default=DEFAULT_FRAME_ID, metavar="ID",
                        help=f"header frame_id of images and camera infos (default: {DEFAULT_FRAME_ID})")
    parser.add_argument("--topic-prefix", default="/camera", metavar="NS",
                        help="namespace of the two topics (default: /camera)")
    parser.add_argument("--odom-topic", default=DEFAULT_ODOM_TOPIC, metavar="TOPIC",
                        help=f"topic of a drive's odometry (default: {DEFAULT_ODOM_TOPIC})")
    parser.add_argument("--start-time", type=float, default=DEFAULT_START_NS / 1e9, metavar="SEC",
                        help="stamp of the first frame in seconds since the epoch (default: 1000000000)")
    parser.add_argument("--overwrite", action="store_true", help="replace BAG if it exists (a bag folder only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (drawn only on a terminal)")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.rate is not None and not args.rate > 0:
        print(f"rtm3d-make-bag: error: --rate must be > 0, got {args.rate}", file=sys.stderr)
        return 2
    try:
        with terminate_as_interrupt():
            summary = make_bag(args.root, args.out, split=args.split, storage=args.storage, rate=args.rate,
                               frame_id=args.frame_id, topic_prefix=args.topic_prefix,
                               start_ns=int(round(args.start_time * 1e9)), overwrite=args.overwrite,
                               progress=not args.no_progress and sys.stderr.isatty(), sequence=args.sequence,
                               odom_topic=args.odom_topic)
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
