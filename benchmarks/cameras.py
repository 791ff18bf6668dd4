"""The shipped model on cameras that are not KITTI's, with and without focal-length normalisation.

    .venv/bin/python benchmarks/cameras.py models/rtm3d_demo.pt [--frames 100] [--out runs/cameras]

Renders ``--frames`` unseen synthetic frames (seed 6060) through each camera below (KITTI's height,
1.65 m), runs the checkpoint over them with ``camera_normalization`` focal (the default: the training
camera's focal length and rows), focal_full (every row kept) and off, and prints the
KITTI metric (moderate, R40; loose AP_BEV / AP3D per class, strict Car AP2D) with each camera's
difference to the KITTI-camera figure. Target (issue 13): with normalisation, Car moderate loose
AP_BEV on every other camera within 10 points of the KITTI camera's. The frames are kept under
``--out`` and reused on the next run.

The moderate difficulty is KITTI's: a 2D box at least 25 px tall *in the camera's own image*, so a
long-focal camera counts objects as moderate much farther away than KITTI's does (on 1920x1080 at
60 degrees an object is 2.3x taller in pixels than on KITTI's camera at the same distance). The
second Car column ("@KITTI f") therefore scores the same boxes with the difficulty judged at KITTI's
focal length: every 2D box (labels and predictions alike) scaled by 721.5 / f_camera before
evaluating, which leaves the 2D IoUs and everything 3D unchanged and puts the 25 px rule at the
same distances as on KITTI's camera.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import torch
from tqdm import tqdm

from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation import evaluate, moderate_ap
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.kitti import read_calib, read_label, write_label
from rtm3d_core.synth.camera import SyntheticCamera, kitti_like_calib
from rtm3d_core.synth.dataset import generate_dataset

#: (name, (width, height, horizontal field of view in degrees), ("kitti", cy): KITTI's rig with its
#: principal point on another row (issue 22: the focal length of training, the principal point not),
#: or None for KITTI's rig)
CAMERAS: List[Tuple[str, Optional[tuple]]] = [
    ("KITTI 1242x375", None),
    ("1920x1080 60deg", (1920, 1080, 60.0)),
    ("1280x720 90deg", (1280, 720, 90.0)),
    ("640x480 70deg", (640, 480, 70.0)),
    ("KITTI-cy300 1242x375", ("kitti", 300.0)),
    ("KITTI-cy50 1242x375", ("kitti", 50.0)),
]
SEED = 6060
CELLS = [("Car", "loose", "bev"), ("Car", "loose", "3d"), ("Car", "strict", "2d"),
         ("Pedestrian", "loose", "bev"), ("Cyclist", "loose", "bev")]


def make_frames(root: Path, spec: Optional[tuple], frames: int) -> Path:
    if (root / "DONE").is_file() and (root / "DONE").read_text().strip() == str(frames):
        return root
    if spec is None or spec[0] == "kitti":
        camera = SyntheticCamera.kitti(cy=None if spec is None else spec[1])
    else:
        camera = SyntheticCamera.from_hfov((spec[0], spec[1]), spec[2])
    generate_dataset(root, frames=frames, seed=SEED, val_fraction=0.0, camera=camera, progress=True)
    (root / "DONE").write_text(str(frames))
    return root


@torch.inference_mode()
def detect_all(detector: Detector, root: Path, out: Path, desc: str) -> Tuple[int, int]:
    """Predictions for every frame of ``root`` into ``out``; returns (frames, network input w x h)."""
    out.mkdir(parents=True, exist_ok=True)
    frames = sorted(p.stem for p in (root / "training" / "image_2").glob("*.png"))
    size = (0, 0)
    for frame in tqdm(frames, desc=desc, unit="frame", leave=False):
        image = cv2.imread(str(root / "training" / "image_2" / f"{frame}.png"), cv2.IMREAD_COLOR)
        P = read_calib(root / "training" / "calib" / f"{frame}.txt").P2
        size = detector.input_transform((image.shape[1], image.shape[0]), P).input_size
        dets, _ = detector.detect(image, P)
        write_label(out / f"{frame}.txt", detections_to_kitti(dets))
    return len(frames), size


def rescaled_boxes(src: Path, dst: Path, factor: float) -> Path:
    """A copy of the label or prediction folder ``src`` with every 2D box scaled by ``factor``."""
    dst.mkdir(parents=True, exist_ok=True)
    for path in src.glob("*.txt"):
        objects = read_label(path)
        write_label(dst / path.name, dataclasses.replace(objects, bbox=objects.bbox * factor))
    return dst


def scores(result: Dict, cls: str, setting: str, metric: str) -> float:
    return moderate_ap(result, setting, cls, metric, missing=float("nan"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path("runs/cameras"))
    parser.add_argument("--json", type=Path, default=None, help="also write the table here")
    parser.add_argument("--reuse", action="store_true", help="reuse the predictions of an earlier run in --out")
    parser.add_argument("--cameras", nargs="*", default=None,
                        help="only these cameras (the first word of the names above, e.g. 1920x1080)")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    detectors = {mode: Detector.from_checkpoint(args.checkpoint, camera_normalization=mode)
                 for mode in ("focal", "focal_full", "off")}
    rows = []
    for name, spec in CAMERAS:
        if args.cameras and name.split()[0] not in args.cameras and spec is not None:
            continue  # (the KITTI camera always runs: it is the reference)
        root = make_frames(args.out / name.split()[0].replace("x", "_"), spec, args.frames)
        for mode, detector in detectors.items():
            pred = args.out / "pred" / f"{name.split()[0]}_{mode}"
            if args.reuse and (pred / "DONE").is_file():
                n, *size = (int(v) for v in (pred / "DONE").read_text().split())
            else:
                n, size = detect_all(detector, root, pred, f"{name} {mode}")
                (pred / "DONE").write_text(f"{n} {size[0]} {size[1]}")
            result = evaluate(root / "training" / "label_2", pred)
            focal = read_calib(next((root / "training" / "calib").glob("*.txt"))).P2[0, 0]
            k = kitti_like_calib().P2[0, 0] / focal
            at_kitti = evaluate(rescaled_boxes(root / "training" / "label_2", args.out / "rescaled" / root.name, k),
                                rescaled_boxes(pred, args.out / "rescaled" / pred.name, k))
            rows.append({"camera": name, "normalization": mode, "frames": n, "input": f"{size[0]}x{size[1]}",
                         **{f"{c} {s} {m}": scores(result, c, s, m) for c, s, m in CELLS},
                         "Car loose bev @KITTI f": scores(at_kitti, "Car", "loose", "bev")})
    base = {r["normalization"]: r for r in rows if r["camera"] == CAMERAS[0][0]}
    print(f"\n{args.checkpoint} on {args.frames} unseen synthetic frames per camera (seed {SEED}), moderate, R40")
    header = f"{'camera':<17}{'norm.':<11}{'input':>9}" + "".join(f"{c[:3] + ' ' + s[:5] + ' ' + m:>16}"
                                                                  for c, s, m in CELLS)
    print(header + f"{'dCar bev':>10}{'Car bev @KITTI f':>18}{'d':>7}")
    ref = base["focal"]["Car loose bev"]
    for r in rows:
        print(f"{r['camera']:<17}{r['normalization']:<11}{r['input']:>9}"
              + "".join(f"{r[f'{c} {s} {m}']:>16.1f}" for c, s, m in CELLS)
              + f"{r['Car loose bev'] - ref:>+10.1f}{r['Car loose bev @KITTI f']:>18.1f}"
              + f"{r['Car loose bev @KITTI f'] - ref:>+7.1f}")
    focal_rows = [r for r in rows if r["normalization"] == "focal"]
    for key, label in (("Car loose bev", "each camera's own difficulty"),
                       ("Car loose bev @KITTI f", "difficulty at KITTI's focal length")):
        worst = min(r[key] - ref for r in focal_rows)
        print(f"target: with normalisation, Car loose AP_BEV within 10 of the KITTI camera's on every camera "
              f"({label}): {'met' if worst >= -10 else 'NOT met'} (worst {worst:+.1f})")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
