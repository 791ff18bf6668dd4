"""rtm3d-solve-sample: the geometric solver alone on real KITTI frames.

For each labelled object the ground-truth box is projected to its 9 keypoints, pixel noise is added
and the priors are perturbed the way a network's would be; the solver then recovers the box. The
PNGs show the labelled boxes (white) and the recovered ones (class colour) on the image and in a
bird's-eye view, so the solver can be judged by eye before any network exists.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from rtm3d_core.core.geometry import Boxes3D, project_keypoints, wrap_angle
from rtm3d_core.kitti import KittiFormatError, read_calib, read_label
from rtm3d_core.solver.solve import solve
from rtm3d_core.inference.visualize import birds_eye_view, class_color, draw_boxes, side_by_side

DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "kitti_sample"
WHITE = (255, 255, 255)


def _parse_args(argv):
    p = argparse.ArgumentParser(prog="rtm3d-solve-sample", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA,
                   help="KITTI root with training/{image_2,calib,label_2} (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("out/solve_sample"), help="folder for the PNGs")
    p.add_argument("--noise", type=float, default=2.0, help="keypoint noise, pixels (default 2)")
    p.add_argument("--seed", type=int, default=0, help="random seed for noise and prior errors")
    return p.parse_args(argv)


def run(data: Path, out: Path, noise: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    label_dir = data / "training" / "label_2"
    frames = sorted(p.stem for p in label_dir.glob("*.txt"))
    if not frames:
        raise KittiFormatError(label_dir, "no label files")
    out.mkdir(parents=True, exist_ok=True)
    errors = []
    for frame in frames:
        labels = read_label(label_dir / f"{frame}.txt")
        labels = labels[labels.type != "DontCare"]
        P = read_calib(data / "training" / "calib" / f"{frame}.txt").P2
        image_path = data / "training" / "image_2" / f"{frame}.png"
        image = cv2.imread(str(image_path))
        if image is None:
            raise KittiFormatError(image_path, "cannot read image")
        h, w = image.shape[:2]
        n = len(labels)
        kp = project_keypoints(P, labels.location, labels.dimensions, labels.rotation_y)
        kp = kp + rng.normal(0.0, noise, kp.shape)
        dims_prior = labels.dimensions * rng.uniform(0.95, 1.05, (n, 3))
        yaw_prior = wrap_angle(labels.rotation_y + rng.normal(0.0, 0.1, n))
        depth_prior = labels.location[:, 2] * rng.uniform(0.9, 1.1, n)
        res = solve(kp, np.ones((n, 9)), P, dims_prior, yaw_prior, depth_prior, image_size=(w, h))
        truth = Boxes3D(labels.location, labels.dimensions, labels.rotation_y)
        found = Boxes3D(res.location, res.dimensions, res.rotation_y)
        colors = [class_color(t) for t in labels.type]
        for i in range(n):
            err = float(np.linalg.norm(res.location[i] - labels.location[i]))
            errors.append(err)
            print(f"{frame} {labels.type[i]:<10} z={labels.location[i, 2]:5.1f} m  location error {err:6.3f} m  "
                  f"yaw error {abs(float(wrap_angle(res.rotation_y[i] - labels.rotation_y[i]))):.3f} rad  "
                  f"iterations {res.iterations[i]:2d}  converged {bool(res.converged[i])}")
        picture = draw_boxes(image, P, truth, colors=[WHITE] * n, thickness=1)
        picture = draw_boxes(picture, P, found, labels=list(labels.type), colors=colors)
        bev = birds_eye_view([(truth, WHITE), (found, (0, 200, 255))])
        cv2.imwrite(str(out / f"{frame}.png"), side_by_side(picture, bev))
    summary = {"frames": len(frames), "objects": len(errors),
               "median_location_error_m": float(np.median(errors)) if errors else float("nan")}
    print(f"{summary['frames']} frames, {summary['objects']} objects, median location error "
          f"{summary['median_location_error_m']:.3f} m at {noise} px keypoint noise; PNGs in {out}")
    return summary


def main(argv=None) -> int:
    args = _parse_args(argv)
    try:
        run(args.data, args.out, args.noise, args.seed)
    except (KittiFormatError, OSError) as exc:
        print(f"rtm3d-solve-sample: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
