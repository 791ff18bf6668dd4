"""The model under common image corruptions (the KITTI-C idea) on unseen synthetic frames.

    python benchmarks/corruptions.py models/rtm3d_demo.pt [--frames 80] [--seed 4747] [--far-field-zoom 0]

Renders ``--frames`` unseen synthetic frames in memory (KITTI's camera), corrupts each with every
corruption below at the severity given (issue 22's list), runs the Detector (one network pass by default,
as issue 22 measured) with the image-quality monitor's verdict applied as the node applies it
(``--no-monitor`` to run the network on every frame), and scores Car moderate loose AP_BEV and strict
AP2D (R40) against the labels in memory; prints each corruption's figure, its share of the clean figure
and issue 22's target (loose AP_BEV at least 85 % of clean for every corruption).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Callable, Dict, List, Tuple

import cv2
import numpy as np
from tqdm import tqdm

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation import evaluate_objects, moderate_ap
from rtm3d_core.inference.far_field import FarFieldConfig
from rtm3d_core.inference.image_quality import assess
from rtm3d_core.kitti import KittiObjects
from rtm3d_core.synth.dataset import frame_rng, render_frame

TARGET = 0.85


def _gaussian_noise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(img + rng.normal(0, 0.08 * 255, img.shape), 0, 255).astype(np.uint8)


def _motion_blur(img: np.ndarray, rng: np.random.Generator, length: int = 9) -> np.ndarray:
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2] = 1.0 / length
    return cv2.filter2D(img, -1, kernel)


def _defocus(img: np.ndarray, rng: np.random.Generator, radius: int = 3) -> np.ndarray:
    disk = np.zeros((2 * radius + 1,) * 2, np.float32)
    cv2.circle(disk, (radius, radius), radius, 1.0, -1)
    return cv2.filter2D(img, -1, disk / disk.sum())


def _jpeg(img: np.ndarray, rng: np.random.Generator, quality: int = 20) -> np.ndarray:
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


def _brightness(k: float) -> Callable:
    return lambda img, rng: np.clip(img.astype(np.float32) * k, 0, 255).astype(np.uint8)


def _contrast(img: np.ndarray, rng: np.random.Generator, k: float = 0.5) -> np.ndarray:
    mean = img.reshape(-1, 3).mean(0)
    return np.clip((img - mean) * k + mean, 0, 255).astype(np.uint8)


def _fog(img: np.ndarray, rng: np.random.Generator, strength: float = 0.5) -> np.ndarray:
    # Stronger towards the horizon (the far field), as fog thickens with distance.
    h = img.shape[0]
    rows = np.linspace(1.0, 0.4, h, dtype=np.float32)[:, None, None]
    a = strength * rows
    return np.clip(img * (1 - a) + 200 * a, 0, 255).astype(np.uint8)


CORRUPTIONS: List[Tuple[str, Callable]] = [
    ("Gaussian noise (sigma 8 %)", _gaussian_noise),
    ("motion blur (9 px)", _motion_blur),
    ("defocus (radius 3 px)", _defocus),
    ("JPEG quality 20", _jpeg),
    ("brightness x 1.5", _brightness(1.5)),
    ("contrast x 0.5", _contrast),
    ("fog", _fog),
    ("brightness x 0.5", _brightness(0.5)),
]


def _score(gts: List[KittiObjects], preds: List[KittiObjects]) -> Tuple[float, float]:
    r = evaluate_objects(gts, preds)

    def ap(setting: str, metric: str) -> float:
        return moderate_ap(r, setting, "Car", metric)

    return ap("loose", "bev"), ap("strict", "2d")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--frames", type=int, default=80)
    p.add_argument("--seed", type=int, default=4747)
    p.add_argument("--far-field-zoom", type=float, default=0.0)
    p.add_argument("--no-monitor", action="store_true", help="run the network on frames the monitor flags too")
    args = p.parse_args(argv)
    detector = Detector.from_file(args.checkpoint, far_field=FarFieldConfig(zoom=args.far_field_zoom))
    names = ["clean"] + [n for n, _ in CORRUPTIONS]
    preds: Dict[str, List[KittiObjects]] = {n: [] for n in names}
    flagged: Dict[str, int] = {n: 0 for n in names}
    gts: List[KittiObjects] = []
    for i in tqdm(range(args.frames), desc="frames", unit="frame"):
        frame = render_frame(frame_rng(args.seed, i))
        gts.append(frame.objects)
        rng = np.random.default_rng([args.seed, i])
        for name in names:
            corrupt = dict(CORRUPTIONS).get(name)
            image = frame.image_left if corrupt is None else corrupt(frame.image_left, rng)
            bad = not assess(image).ok
            flagged[name] += bad
            dets = [] if bad and not args.no_monitor else detector(image, frame.calib.P2)
            preds[name].append(detections_to_kitti(dets))
    clean_bev, clean_2d = _score(gts, preds["clean"])
    print(f"\n{args.checkpoint} on {args.frames} unseen synthetic frames (seed {args.seed}), "
          f"{detector.backend_description}, far-field zoom {args.far_field_zoom:g}; Car moderate R40")
    print(f"{'corruption':<28}{'loose BEV':>10}{'of clean':>10}{'strict 2D':>11}{'flagged':>9}")
    worst = 1.0
    for name in names:
        bev, ap2d = _score(gts, preds[name])
        share = bev / clean_bev if clean_bev > 0 else float("nan")
        worst = min(worst, share)
        print(f"{name:<28}{bev:>10.1f}{100 * share:>9.0f}%{ap2d:>11.1f}{flagged[name]:>9}")
    print(f"target: every corruption keeps Car loose AP_BEV >= {100 * TARGET:.0f} % of clean: "
          f"{'met' if worst >= TARGET else 'NOT met'} (worst {100 * worst:.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
