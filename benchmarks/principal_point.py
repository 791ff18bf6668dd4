"""A KITTI-focal camera whose principal point is on another row (issue 22, defect 4), compared with the
training camera on the same scenes' depth range.

    .venv/bin/python benchmarks/principal_point.py models/rtm3d_demo.pt [--frames 100] [--cy 300]

Renders ``--frames`` unseen synthetic frames (seed 6060, as benchmarks/cameras.py, whose folders under
``--out`` it shares) through KITTI's rig and through the same rig with the principal point on row
``--cy``, runs the checkpoint with the default focal normalisation (or ``--camera-normalization``) on
both, and prints Car moderate loose AP_BEV (R40): as each camera's own scene, and on the depth range both
cameras see.

Why the second figure: with cy = 300 on a 375-row image the horizon is 75 rows above the bottom edge,
so the road is in view only beyond z_min = fy * camera height / (375 - cy) (16 m for KITTI's 1.65 m):
every car of that scene is far, many are cut by the bottom edge, and a far car is harder for any
camera. Scoring both cameras on objects beyond z_min (closer labels become DontCare, closer boxes are
dropped) compares the cameras, not the scenes. Target: within 3 points of the training camera.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
import torch

from cameras import detect_all, make_frames
from rtm3d_core.core.camera_normalization import CameraNormalization
from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation import evaluate, moderate_ap
from rtm3d_core.kitti import read_calib, read_label, write_label


def beyond(src: Path, dst: Path, z_min: float, labels: bool) -> Path:
    """A copy of a label (or prediction) folder with what is closer than ``z_min`` made DontCare
    (labels) or dropped (predictions)."""
    dst.mkdir(parents=True, exist_ok=True)
    for path in src.glob("*.txt"):
        objects = read_label(path)
        near = objects.location[:, 2] < z_min
        if labels:
            kind = np.where(near, "DontCare", objects.type)
            objects = dataclasses.replace(objects, type=kind)
        else:
            objects = objects[~near] if len(objects) else objects
        write_label(dst / path.name, objects)
    return dst


def shifted_copy(kitti: Path, other: Path, dst: Path) -> Path:
    """KITTI's renders moved down to the principal-point row of ``other`` (the same scenes: the first rows
    repeat the top row), with ``other``'s calibration and labels: the network input's top rows are then the
    training camera's, byte for byte, and only what lies below them differs (``--shifted``)."""
    import shutil

    import cv2

    rows = int(round(read_calib(next((other / "training" / "calib").glob("*.txt"))).P2[1, 2]
                     - read_calib(next((kitti / "training" / "calib").glob("*.txt"))).P2[1, 2]))
    for folder in ("calib", "label_2"):
        shutil.copytree(other / "training" / folder, dst / "training" / folder, dirs_exist_ok=True)
    (dst / "training" / "image_2").mkdir(parents=True, exist_ok=True)
    for path in sorted((kitti / "training" / "image_2").glob("*.png")):
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        moved = np.empty_like(image)
        moved[rows:], moved[:rows] = image[:image.shape[0] - rows], image[:1]
        cv2.imwrite(str(dst / "training" / "image_2" / path.name), moved)
    return dst


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--cy", type=float, default=300.0, help="the principal point's row (KITTI: 172.9)")
    p.add_argument("--camera-normalization", choices=CameraNormalization.names(), default="focal",
                   help="the Detector's mode for both cameras (default focal, the node's default)")
    p.add_argument("--shifted", action="store_true",
                   help="also score KITTI's own renders moved down to row --cy (the same scenes): what is left "
                        "of the gap when the network sees the training camera's rows above and padding below")
    p.add_argument("--out", type=Path, default=Path("runs/cameras"))
    args = p.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    detector = Detector.from_checkpoint(args.checkpoint, camera_normalization=args.camera_normalization)
    roots = {"KITTI": make_frames(args.out / "KITTI", None, args.frames),
             f"cy={args.cy:g}": make_frames(args.out / f"KITTI-cy{args.cy:g}", ("kitti", args.cy), args.frames)}
    if args.shifted:
        roots["shifted"] = shifted_copy(roots["KITTI"], roots[f"cy={args.cy:g}"],
                                        args.out / f"KITTI-shifted-cy{args.cy:g}")
    calib = read_calib(next((roots[f"cy={args.cy:g}"] / "training" / "calib").glob("*.txt")))
    height = 375
    z_min = calib.P2[1, 1] * 1.65 / (height - args.cy)
    print(f"\n{args.checkpoint}, {args.frames} unseen frames (seed 6060) per camera, camera_normalization "
          f"{args.camera_normalization}; "
          f"Car moderate loose AP_BEV (R40). The cy={args.cy:g} camera sees the road beyond {z_min:.1f} m.")
    rows = {}
    for name, root in roots.items():
        pred = args.out / "pred" / f"pp_{name}_{args.camera_normalization}"
        detect_all(detector, root, pred, name)
        labels = root / "training" / "label_2"
        own = moderate_ap(evaluate(labels, pred), "loose", "Car", "bev")
        far = moderate_ap(evaluate(beyond(labels, args.out / "beyond" / f"{name}_gt", z_min, True),
                                   beyond(pred, args.out / "beyond" / f"{name}_pred", z_min, False)),
                          "loose", "Car", "bev")
        rows[name] = (own, far)
        print(f"{name:<10} own scene {own:6.1f}   beyond {z_min:4.1f} m {far:6.1f}")
    (ref_own, ref_far), (own, far) = rows["KITTI"], rows[f"cy={args.cy:g}"]
    if args.shifted:
        print(f"KITTI's renders moved to row {args.cy:g}: same depth range {rows['shifted'][1] - ref_far:+.1f} "
              "to the training camera")
    print(f"difference to the training camera: own scenes {own - ref_own:+.1f}, same depth range {far - ref_far:+.1f}"
          f" -> target (within 3 on the same range): {'met' if far - ref_far >= -3 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
