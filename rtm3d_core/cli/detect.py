"""rtm3d-detect: run a checkpoint over a KITTI-layout folder and write KITTI prediction files.

    rtm3d-detect --checkpoint CKPT --data ROOT [--split val] --out PRED_DIR [--render DIR]

One file per frame (000123.txt, 16 fields with the score; an empty file when nothing is found),
ready for rtm3d-eval --gt ROOT/training/label_2 --pred PRED_DIR. With --render, a PNG per frame:
the boxes drawn on the image (front face crossed) next to a bird's-eye view, ground truth in white
when labels exist.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
import time
from pathlib import Path

import cv2
from tqdm import tqdm

from ..camera_normalization import MODES_HELP, CameraNormalization
from ..checkpoint import CheckpointError
from ..config import RUNTIME_BACKENDS
from ..data import resolve_split
from ..detection import detections_to_kitti
from ..kitti import KittiFormatError, read_calib, write_label
from ..visualize import render_detections, truth_boxes

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rtm3d-detect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, required=True,
                   help="model file: a .pt checkpoint (rtm3d-train output), an .onnx export (rtm3d-export) or a "
                        "file of the authors' KM3D release (.pth, README 'Real weights')")
    p.add_argument("--data", type=Path, required=True, help="KITTI root with training/{image_2,calib}")
    p.add_argument("--split", default=None, help="split name (ImageSets/NAME.txt) or file; default every labelled frame")
    p.add_argument("--out", type=Path, required=True, help="folder for the prediction files")
    p.add_argument("--render", type=Path, default=None, help="also write PNGs with the boxes drawn here")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="main-centre threshold (default: the checkpoint's, 0.4 as in the paper)")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "fp16"],
                   help="network precision (default auto: bf16 on a CPU with AMX/AVX512-BF16, else fp32)")
    p.add_argument("--camera-normalization", choices=list(CameraNormalization.names()), default="focal",
                   help=MODES_HELP)
    p.add_argument("--max-input-size", type=int, nargs=2, default=[1280, 384], metavar=("W", "H"),
                   help="largest network input focal normalisation may make (default 1280 384)")
    p.add_argument("--backend", default="auto", choices=list(RUNTIME_BACKENDS),
                   help="network runtime (default auto: onnxruntime for an .onnx file, else torch; onnxruntime "
                        "with a .pt exports it in memory first)")
    p.add_argument("--far-field-zoom", type=float, default=2.0, metavar="Z",
                   help="second network pass on the view's centre at Z times the resolution for far "
                        "objects (rtm3d_core.far_field; default 2, 0 = off: one pass, half the network time)")
    p.add_argument("--far-field-depth", type=float, default=25.0, metavar="M",
                   help="objects beyond this camera depth (m) are the far-field pass's (default 25)")
    s = p.add_argument_group("solver (ablations; defaults are the checkpoint's)")
    s.add_argument("--priors-only", action="store_true",
                   help="no solver: boxes from the network's own dimension, orientation and depth")
    s.add_argument("--energy", choices=["calibrated", "paper"], default=None,
                   help="solver energy: calibrated (sigmas measured on validation data) or the paper's")
    s.add_argument("--no-depth-term", action="store_true", help="calibrated energy without the log-depth prior")
    s.add_argument("--snap", choices=["on", "off"], default=None, help="snap keypoints to vertex-heatmap peaks")
    s.add_argument("--paper-score", action="store_true",
                   help="score each box by its main-centre heatmap value alone (the paper), not times its "
                        "depth confidence")
    s.add_argument("--camera-height", type=float, default=0.0,
                   help="camera height above the road (m) for the ground-plane prior: 0 = the checkpoint's, "
                        "< 0 = no ground prior")
    s.add_argument("--fixed-ground", action="store_true",
                   help="the ground prior at the fixed plane for every image, not estimated per image from "
                        "its objects")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def apply_ablation(config, priors_only: bool = False, energy=None, depth_term=None, snap=None) -> None:
    """Apply the solver/decoder ablation switches to a loaded config, in place."""
    from dataclasses import replace

    solver = config.solver
    if priors_only:
        solver = replace(solver, max_iterations=0)
    if energy is not None:
        solver = replace(solver, energy=energy)
    if depth_term is not None:
        solver = replace(solver, depth_term=depth_term)
    config.solver = solver
    if snap is not None:
        config.decode = replace(config.decode, snap=snap)


def _frames(root: Path, split):
    if split is not None:
        return resolve_split(root, split)
    image_dir = root / "training" / "image_2"
    frames = sorted(p.stem for p in image_dir.glob("*.png"))
    if not frames:
        raise KittiFormatError(image_dir, "no PNG images")
    return frames


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from ..detector import Detector  # torch import only once the command line is valid
    from ..export import ExportError
    from ..far_field import FarFieldConfig

    try:
        detector = Detector.from_file(args.checkpoint, backend=args.backend, device=args.device,
                                      precision=args.precision, camera_normalization=args.camera_normalization,
                                      max_input_size=tuple(args.max_input_size),
                                      far_field=FarFieldConfig(zoom=args.far_field_zoom,
                                                               min_depth=args.far_field_depth))
        if args.score_threshold is not None:
            detector.config.decode = replace(detector.config.decode, center_threshold=args.score_threshold)
        apply_ablation(detector.config, args.priors_only, args.energy, False if args.no_depth_term else None,
                       None if args.snap is None else args.snap == "on")
        detector.set_camera_height(args.camera_height, per_image=not args.fixed_ground)
        if args.paper_score:
            detector.config.decode = replace(detector.config.decode, depth_score_scale=0.0)
        frames = _frames(args.data, args.split)
        args.out.mkdir(parents=True, exist_ok=True)
        if args.render:
            args.render.mkdir(parents=True, exist_ok=True)
        total, t0 = 0, time.perf_counter()
        for frame in tqdm(frames, desc="detect", disable=args.quiet, unit="frame"):
            image_path = args.data / "training" / "image_2" / f"{frame}.png"
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            if image is None:
                raise KittiFormatError(image_path, "missing or unreadable image")
            P = read_calib(args.data / "training" / "calib" / f"{frame}.txt").P2
            dets = detector(image, P)
            total += len(dets)
            write_label(args.out / f"{frame}.txt", detections_to_kitti(dets))
            if args.render:
                truth = truth_boxes(args.data / "training" / "label_2" / f"{frame}.txt")
                cv2.imwrite(str(args.render / f"{frame}.png"), render_detections(image, P, dets, truth))
        seconds = time.perf_counter() - t0
    except (CheckpointError, ExportError, KittiFormatError, OSError, ValueError) as exc:  # ConfigError is a ValueError
        print(f"rtm3d-detect: {exc}", file=sys.stderr)
        return 1
    print(f"rtm3d-detect: {len(frames)} frames, {total} detections, {len(frames) / max(seconds, 1e-9):.1f} "
          f"frames/s ({detector.backend_description}); predictions in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
