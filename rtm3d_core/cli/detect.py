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

from rtm3d_core.deploy.checkpoint import CheckpointError
from rtm3d_core.training.data import resolve_split
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.kitti import KittiFormatError, read_calib, write_label
from rtm3d_core.inference.settings import (SETTINGS, ParamsFileError, PipelineSettings, add_setting_options,
                                           settings_from_args)
from rtm3d_core.inference.visualize import render_detections, truth_boxes

#: The node's parameters that change the boxes (its topics and drawing are not rtm3d-detect's).
DETECT_SETTINGS = tuple(s.name for s in SETTINGS if not s.node_only)

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rtm3d-detect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="KITTI root with training/{image_2,calib}")
    p.add_argument("--split", default=None,
                   help="split name (ImageSets/NAME.txt) or file; default every labelled frame")
    p.add_argument("--out", type=Path, required=True, help="folder for the prediction files")
    p.add_argument("--render", type=Path, default=None, help="also write PNGs with the boxes drawn here")
    add_setting_options(p.add_argument_group(
        "the node's parameters", "as the ROS node takes them (rtm3d_core.inference.settings): --params-file, then "
        "these; "
        "a checkpoint is needed, from either"), DETECT_SETTINGS)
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
    s.add_argument("--fixed-ground", action="store_true", help="the same as --no-ground-per-image")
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


def _settings(args: argparse.Namespace) -> PipelineSettings:
    if args.fixed_ground:
        args.ground_per_image = False
    settings = settings_from_args(args, DETECT_SETTINGS)
    if not settings.checkpoint:
        raise ParamsFileError("no checkpoint: pass --checkpoint FILE (or a --params-file that names one)")
    return settings


def _load(args: argparse.Namespace, settings: PipelineSettings):
    # torch only once the command line is valid
    from rtm3d_core.inference.pipeline import build_detector, synthetic_only_warning

    detector = build_detector(settings)
    warning = synthetic_only_warning(settings.checkpoint, detector.data_domain)
    if warning:
        print(f"rtm3d-detect: warning: {warning}", file=sys.stderr)
    apply_ablation(detector.config, args.priors_only, args.energy, False if args.no_depth_term else None,
                   None if args.snap is None else args.snap == "on")
    if args.paper_score:
        detector.config.decode = replace(detector.config.decode, depth_score_scale=0.0)
    return detector


def _detect_frames(args: argparse.Namespace, settings: PipelineSettings, detector, frames) -> int:
    """Every frame through the detector as the node runs it (its decoding, its image-quality gate);
    returns the number of detections."""
    from rtm3d_core.inference.image_quality import assess
    from rtm3d_core.inference.pipeline import frame_decode

    decode = frame_decode(detector.config.decode, settings.score_threshold, settings.keypoint_threshold,
                          settings.max_detections, settings.classes)
    total = 0
    for frame in tqdm(frames, desc="detect", disable=args.quiet, unit="frame"):
        image_path = args.data / "training" / "image_2" / f"{frame}.png"
        image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise KittiFormatError(image_path, "missing or unreadable image")
        P = read_calib(args.data / "training" / "calib" / f"{frame}.txt").P2
        bad = settings.suppress_bad_images and not assess(image).ok
        dets = [] if bad else detector.detect(image, P, decode)[0]
        total += len(dets)
        write_label(args.out / f"{frame}.txt", detections_to_kitti(dets))
        if args.render:
            truth = truth_boxes(args.data / "training" / "label_2" / f"{frame}.txt")
            cv2.imwrite(str(args.render / f"{frame}.png"), render_detections(image, P, dets, truth))
    return total


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from rtm3d_core.deploy.export import ExportError

    try:
        settings = _settings(args)
        detector = _load(args, settings)
        frames = _frames(args.data, args.split)
        args.out.mkdir(parents=True, exist_ok=True)
        if args.render:
            args.render.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        total = _detect_frames(args, settings, detector, frames)
        seconds = time.perf_counter() - t0
    except (CheckpointError, ExportError, KittiFormatError, OSError, ValueError) as exc:  # ConfigError is a ValueError
        print(f"rtm3d-detect: {exc}", file=sys.stderr)
        return 1
    print(f"rtm3d-detect: {len(frames)} frames, {total} detections, {len(frames) / max(seconds, 1e-9):.1f} "
          f"frames/s ({detector.backend_description}); predictions in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
