"""Tracked against per-frame boxes of a model on unseen synthetic drives (issue 24).

    .venv/bin/python benchmarks/tracking.py models/rtm3d_demo.pt [--sequences 4] [--frames 100] [--seed 9100]

Renders ``--sequences`` coherent drives (rtm3d-synth --sequences, in memory, KITTI's camera, 10 fps) of a
seed no training or tuning used, runs the Detector on every frame and rtm3d_core.tracking on its boxes,
with the ego poses and without them, and prints, per-frame boxes against tracked ones:

* the median ground-plane centre error (x, z) of the cars beyond 20 m that both find (match: one-to-one,
  the optimal assignment of centres within max(2 m, 10 % of the depth)); target: tracked >= 20 % lower;
* Car, Pedestrian and Cyclist moderate loose AP_BEV (R40) of the per-frame boxes and of the tracks
  (confirmed, updated this frame, scored by the track's score); target: tracked not lower for any class;
* Car velocity RMSE (m/s, on the ground plane) of cars within 40 m whose track is >= 10 frames old: with
  poses the absolute velocity against the labels' world motion, without them the velocity relative to
  the ego against the labels' motion in the camera frame (central differences); target <= 1.0 with poses;
* the tracking metrics of the tracks (rtm3d-eval-tracking's evaluator): Car and Pedestrian HOTA, MOTA, IDF1 and
  ID switches per 100 ground-truth tracks within 50 m, with the ground-plane similarity (centre within 5 % of
  the depth); targets: Car IDF1 >= 80, MOTA >= 70 (with poses);
* how well the tracks' reported covariances fit their errors (median NEES, 2 dof: 1.39 when they fit; the share
  of errors inside the 86 % and 95 % ellipses) for the cars' positions and velocities within 40 m;
* the tracker's time per frame (median), including the flow of the cars' boxes between frames (the
  images go to the tracker: TrackerConfig.flow_classes; ``--no-flow``: the boxes alone).

``--any-birth`` lets any detection start a track (TrackerConfig.birth_min_score {}: the tracker before the
Car birth threshold); ``--depth-bias 0.7`` turns on the filter's depth-bias state (depth_bias_share).

``--set NAME=VALUE`` (repeatable) sets any other TrackerConfig field, e.g. ``--set maneuver_threshold=6``
(the value a Python literal). ``--cache DIR`` keeps each drive's rendered left images, labels and detections
there (keyed by the checkpoint's contents, the seed, the drive and its length) and reads them back on the
next run: the network then costs nothing and a tracker variant runs in about a minute.

``--oracle-noise S`` replaces the Detector by the labelled cars with white depth noise of S m at 30 m
(scaled with the depth) and the matching covariance: the tracking chain (tracker, poses, this script's
ground truth) alone, which should give velocities near exact.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np
import torch
from tqdm import tqdm

from rtm3d_core.core.detection import Detection, detections_to_kitti
from rtm3d_core.evaluation import evaluate, moderate_ap
from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation.tracking import KittiTrackingRules, TrackingEvalConfig, evaluate_tracking, make_similarity
from rtm3d_core.kitti import write_label
from rtm3d_core.kitti.tracking import KittiTracks, write_tracking_label, write_tracking_results
from rtm3d_core.synth.sequences import DriveFrame, render_drive
from rtm3d_core.tracking import Tracker, TrackerConfig
from rtm3d_core.tracking.config import MotionNoise

CLASSES = ("Car", "Pedestrian", "Cyclist")
FPS = 10.0


def _centre(loc: np.ndarray) -> np.ndarray:
    return np.asarray(loc, np.float64)[[0, 2]]


def _assign(cars: Dict[int, np.ndarray], boxes: List[Detection]) -> Dict[int, int]:
    """{track id of a labelled car: index of its box}: the optimal one-to-one assignment of ground-plane
    centres, pairs farther apart than max(2 m, 10 % of the depth) left out (so a car whose own box is
    missing is not scored against its neighbour's)."""
    from scipy.optimize import linear_sum_assignment

    ids = list(cars)
    idx = [i for i, b in enumerate(boxes) if b.class_name == "Car"]
    if not ids or not idx:
        return {}
    truth = np.stack([_centre(cars[t]) for t in ids])
    found = np.stack([_centre(boxes[i].location) for i in idx])
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    gate = np.maximum(2.0, 0.1 * truth[:, 1])[:, None]
    rows, cols = linear_sum_assignment(np.where(d < gate, d, 1e6))
    return {ids[r]: idx[c] for r, c in zip(rows, cols) if d[r, c] < gate[r, 0]}


def _gt_velocities(frames) -> Tuple[Dict[Tuple[int, int], np.ndarray], Dict[Tuple[int, int], np.ndarray]]:
    """{(frame, track id): (vx, vz)} of the labels: in the world of the poses, and in the camera frame."""
    world, camera = {}, {}
    for k in range(1, len(frames) - 1):
        before, now, after = frames[k - 1], frames[k], frames[k + 1]
        for tid, loc in now[0].items():
            if tid in before[0] and tid in after[0]:
                w0 = before[1][:, :3] @ before[0][tid] + before[1][:, 3]
                w1 = after[1][:, :3] @ after[0][tid] + after[1][:, 3]
                world[(k, tid)] = _centre((w1 - w0) * FPS / 2)
                camera[(k, tid)] = _centre((after[0][tid] - before[0][tid]) * FPS / 2)
    return world, camera


def oracle_boxes(objects, noise: float, rng: np.random.Generator) -> List[Detection]:
    """The labelled cars as detections, their depth perturbed by ``noise`` m at 30 m (white, scaled with depth)."""
    out = []
    for i in np.flatnonzero(objects.type == "Car"):
        loc = np.asarray(objects.location[i], np.float64)
        sigma = max(noise, 0.05) * loc[2] / 30.0
        out.append(Detection("Car", 0.9, np.asarray(objects.bbox[i], np.float64), loc + [0.0, 0.0, noise * loc[2] / 30.0
                                                                                         * rng.normal()],
                             np.asarray(objects.dimensions[i], np.float64), float(objects.rotation_y[i]), 0.0,
                             covariance=np.diag([0.1, 0.05, sigma, 0.05]) ** 2))
    return out


def parse_overrides(items: List[str]) -> Dict[str, object]:
    """{field path: value} of ``--set`` items NAME=VALUE, the value a Python literal; a path into a class's
    motion noise is motion.CLASS.FIELD (e.g. motion.Car.velocity_walk=0.15). ValueError names a bad one."""
    fields = {f.name for f in dataclasses.fields(TrackerConfig)}
    motion = {f.name for f in dataclasses.fields(MotionNoise)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        parts = name.split(".")
        if not (parts[0] in fields and (len(parts) == 1 or (len(parts) == 3 and parts[0] == "motion"
                                                             and parts[2] in motion))):
            raise ValueError(f"--set {item}: TrackerConfig has no field {name!r}")
        try:
            out[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise ValueError(f"--set {item}: {value!r} is not a Python literal") from None
    return out


def apply_overrides(config: TrackerConfig, overrides: Dict[str, object]) -> TrackerConfig:
    """``config`` with parse_overrides' values set (TrackerConfig validates them)."""
    for name, value in overrides.items():
        parts = name.split(".")
        if len(parts) == 1:
            config = dataclasses.replace(config, **{name: value})
        else:
            motion = dict(config.motion)
            motion[parts[1]] = dataclasses.replace(config.motion_of(parts[1]), **{parts[2]: value})
            config = dataclasses.replace(config, motion=motion)
    return config


def checkpoint_digest(path: Path) -> str:
    """A short hash of the checkpoint's bytes (the cache's key: a retrained model's boxes are not reused)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def detected_frames(detector: Optional[Detector], seed: int, sequence: int, frames: int, oracle_noise: Optional[float],
                    cache: Optional[Path]) -> Iterator[Tuple[DriveFrame, List[Detection]]]:
    """(frame, its detections) of one drive (the frames without their right image), read from ``cache``
    (a file there) when it is given and present, else rendered, detected and, with ``cache``, saved."""
    if cache is not None and cache.exists():
        with open(cache, "rb") as f:
            for png, rest, dets in pickle.load(f):
                yield DriveFrame(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), None, *rest), dets
        return
    saved = []
    for k, frame in enumerate(tqdm(render_drive(seed, sequence, frames, FPS), total=frames, leave=False,
                                   desc=f"drive {sequence}")):
        if oracle_noise is None:
            dets, _ = detector.detect(frame.image_left, frame.calib.P2)
        else:
            dets = oracle_boxes(frame.objects, oracle_noise, np.random.default_rng([seed, sequence, k]))
        if cache is not None:
            saved.append((cv2.imencode(".png", frame.image_left)[1].tobytes(), tuple(frame[2:]), dets))
        yield frame, dets
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        with open(cache.with_suffix(".tmp"), "wb") as f:
            pickle.dump(saved, f)
        cache.with_suffix(".tmp").replace(cache)


def run_sequence(detector: Optional[Detector], seed: int, sequence: int, frames: int, gt_dir: Path,
                 pred_dirs: Dict[str, Path], stats: Dict[str, list], oracle_noise: Optional[float] = None,
                 flow: bool = True, config: Optional[TrackerConfig] = None, cache: Optional[Path] = None) -> None:
    """Detect and track one drive; predictions per frame into ``pred_dirs``, errors into ``stats``, the
    drive's tracking labels and tracking results into ``gt_dir.parent / 'tracking'``. With ``flow``
    the trackers get the images too (TrackerConfig.flow_classes); ``cache``: detected_frames'."""
    config = config or TrackerConfig()
    trackers = {"tracked": Tracker(config), "tracked_no_pose": Tracker(config)}
    rows, results = [], {kind: [] for kind in trackers}  # KITTI tracking labels; (frame, tracks) per kind
    labelled = []  # per frame: ({track id: bottom-centre location}, pose 3x4) of the labelled Cars
    outputs = []  # per frame: {kind: boxes}, {kind: tracks}
    for k, (frame, dets) in enumerate(detected_frames(detector, seed, sequence, frames, oracle_noise, cache)):
        name = f"{sequence:02d}{k:04d}"
        write_label(gt_dir / f"{name}.txt", frame.objects)
        pose = np.vstack([frame.pose, [0.0, 0.0, 0.0, 1.0]])
        image = frame.image_left if flow else None
        t0 = time.perf_counter()
        tracks = {"tracked": trackers["tracked"].update(dets, k / FPS, ego_pose=pose, image=image,
                                                         camera_matrix=frame.calib.P2)}
        stats["tracker_ms"].append((time.perf_counter() - t0) * 1e3)
        stats["flow_updates"].append(trackers["tracked"].stats.flow_updates)
        tracks["tracked_no_pose"] = trackers["tracked_no_pose"].update(dets, k / FPS, image=image,
                                                                       camera_matrix=frame.calib.P2)
        boxes = {"per-frame": dets, **{kind: [t.box for t in ts] for kind, ts in tracks.items()}}
        for kind, bs in boxes.items():  # a track's box carries the track's score
            write_label(pred_dirs[kind] / f"{name}.txt", detections_to_kitti(bs))
        cars = {int(t): loc for t, loc, ty in zip(frame.tracks.track_id, frame.tracks.objects.location,
                                                  frame.tracks.objects.type) if ty == "Car"}
        labelled.append((cars, frame.pose))
        outputs.append((boxes, tracks))
        rows.append(frame.tracks)
        for kind, ts in tracks.items():
            results[kind].append((k, ts))
    _score_sequence(labelled, outputs, stats)
    root = gt_dir.parent / "tracking"
    write_tracking_label(_mkdir(root / "gt") / f"{sequence:04d}.txt", KittiTracks.cat(rows))
    for kind, per_frame in results.items():
        write_tracking_results(_mkdir(root / kind) / f"{sequence:04d}.txt", per_frame)


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def tracking_metrics(root: Path, max_depth: float = 50.0) -> Dict[str, Dict[str, Dict[str, float]]]:
    """{kind: {class: figures}} of the tracking results under ``root`` (run_sequence's), ground-plane
    similarity, objects within ``max_depth`` m."""
    config = TrackingEvalConfig(classes=("Car", "Pedestrian", "Cyclist"), similarity=make_similarity("ground"),
                                rules=KittiTrackingRules(max_depth=max_depth))
    out = {}
    for kind in ("tracked", "tracked_no_pose"):
        result = evaluate_tracking(root / "gt", root / kind, config=config)
        out[kind] = {cls: result.figures(cls) for cls in config.classes}
    return out


def print_tracking_metrics(metrics: Dict[str, Dict[str, Dict[str, float]]]) -> None:
    for kind, by_class in metrics.items():
        for cls, f in by_class.items():
            per100 = f["IDSW_per_100_gt_tracks"]
            print(f"{kind:<16} {cls:<10} within 50 m, ground similarity: HOTA {100 * f['HOTA']:5.1f}  "
                  f"MOTA {100 * f['MOTA']:6.1f}  IDF1 {100 * f['IDF1']:5.1f}  ID switches {f['IDSW']} "
                  f"({per100:.1f} per 100 of {f['GT_IDs']} tracks)"
                  + ("; targets IDF1 >= 80, MOTA >= 70" if kind == "tracked" and cls == "Car" else ""))


def _score_sequence(labelled, outputs, stats: Dict[str, list]) -> None:
    """Centre errors of far cars (both per-frame and tracked find them) and velocity errors."""
    world_v, camera_v = _gt_velocities(labelled)
    for k, ((cars, pose), (boxes, tracks)) in enumerate(zip(labelled, outputs)):
        pairs = {kind: _assign(cars, boxes[kind]) for kind in boxes}
        for tid, loc in cars.items():
            target = _centre(loc)
            i, j = pairs["per-frame"].get(tid), pairs["tracked"].get(tid)
            if loc[2] > 20.0 and i is not None and j is not None:
                stats["err_frame"].append(float(np.linalg.norm(_centre(boxes["per-frame"][i].location) - target)))
                stats["err_track"].append(float(np.linalg.norm(_centre(boxes["tracked"][j].location) - target)))
            if loc[2] > 40.0:
                continue
            if j is not None and tracks["tracked"][j].age >= 10:
                box = tracks["tracked"][j].box
                xz_covariance = box.covariance[np.ix_([0, 2], [0, 2])]
                stats["nees_position"].append(_nees(_centre(box.location) - target, xz_covariance))
            if (k, tid) not in world_v:
                continue
            for kind, truth, key in (("tracked", world_v, "v_world"), ("tracked_no_pose", camera_v, "v_rel")):
                m = pairs[kind].get(tid)
                if m is not None and tracks[kind][m].age >= 10:
                    track = tracks[kind][m]
                    v = track.velocity_world if kind == "tracked" else track.velocity
                    error = _centre(v) - truth[(k, tid)]
                    stats[key].append(float(np.sum(error ** 2)))
                    if kind == "tracked":  # world axes -> the camera's, those of velocity_covariance
                        error = _centre(pose[:, :3].T @ np.array([error[0], 0.0, error[1]]))
                    stats["nees_" + key].append(_nees(error, track.velocity_covariance))


def _nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """The squared Mahalanobis length of a 2D error under its reported covariance (chi-square, 2 degrees of
    freedom, when the covariance is right)."""
    return float(error @ np.linalg.solve(covariance, error))


def print_consistency(stats: Dict[str, list]) -> None:
    """How well the tracks' reported covariances (TrackerConfig.reported_*_variance_scale) fit their errors."""
    quantiles = (0.8647, 0.95)  # the 2-sigma and 95 % ellipses of 2 dof
    limits = [-2.0 * np.log(1.0 - q) for q in quantiles]  # chi-square 2 dof quantiles
    for key, label in (("nees_position", "position (x, z), with poses"), ("nees_v_world", "velocity with poses"),
                       ("nees_v_rel", "velocity without poses")):
        r = np.asarray(stats[key])
        if not len(r):
            continue
        inside = " / ".join(f"{100 * np.mean(r <= lim):.0f} %" for lim in limits)
        print(f"Car {label}: median NEES {np.median(r):.2f} (1.39 when the covariance fits), inside the "
              f"86 % / 95 % ellipses {inside} ({len(r)} samples, within 40 m, tracks >= 10 frames old)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--sequences", type=int, default=4)
    p.add_argument("--frames", type=int, default=100, help="frames per drive (10 fps)")
    p.add_argument("--seed", type=int, default=9100, help="drives' seed (default 9100: used by nothing else)")
    p.add_argument("--oracle-noise", type=float, default=None, metavar="S",
                   help="track the labelled cars (depth noise S m at 30 m) instead of the model's boxes")
    p.add_argument("--no-flow", action="store_true",
                   help="track the boxes alone (no images for the flow of the cars' boxes between frames)")
    p.add_argument("--depth-bias", type=float, default=None, metavar="SHARE",
                   help="the filter's depth-bias state with this share (TrackerConfig.depth_bias_share; default off)")
    p.add_argument("--any-birth", action="store_true",
                   help="tracks start from any detection (TrackerConfig.birth_min_score {})")
    p.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"),
                   help="the network's precision (default auto: bf16 where the CPU has it natively)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set a TrackerConfig field (a Python literal), e.g. --set maneuver_threshold=6; repeatable")
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="keep the drives' images, labels and detections here and reuse them on the next run")
    args = p.parse_args()
    try:
        overrides = parse_overrides(args.set)
    except ValueError as exc:
        p.error(str(exc))
    config = apply_overrides(TrackerConfig(**({"depth_bias_share": args.depth_bias} if args.depth_bias is not None
                                              else {}), **({"birth_min_score": {}} if args.any_birth else {})),
                             overrides)
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    detector = Detector.from_checkpoint(args.checkpoint, precision=args.precision)
    # The cache's key: the checkpoint's bytes and the backend (bf16 and fp32 boxes differ).
    backend = hashlib.sha256(detector.backend_description.encode()).hexdigest()[:8]
    kind = (f"oracle{args.oracle_noise:g}" if args.oracle_noise is not None
            else f"{checkpoint_digest(args.checkpoint)}-{backend}")
    stats: Dict[str, list] = {k: [] for k in ("err_frame", "err_track", "v_world", "v_rel", "tracker_ms",
                                              "flow_updates", "nees_position", "nees_v_world", "nees_v_rel")}
    with tempfile.TemporaryDirectory() as tmp:
        gt = Path(tmp) / "gt"
        preds = {k: Path(tmp) / k for k in ("per-frame", "tracked", "tracked_no_pose")}
        for d in [gt, *preds.values()]:
            d.mkdir()
        for s in range(args.sequences):
            cache = (args.cache / f"{kind}-seed{args.seed}-drive{s}-{args.frames}.pkl"
                     if args.cache is not None else None)
            run_sequence(detector, args.seed, s, args.frames, gt, preds, stats, args.oracle_noise,
                         not args.no_flow, config, cache)
        ap = {k: evaluate(gt, d) for k, d in preds.items()}
        metrics = tracking_metrics(Path(tmp) / "tracking")
    print(f"\n{args.checkpoint}: {args.sequences} drives x {args.frames} frames (seed {args.seed}, 10 fps), "
          + (f"oracle boxes, depth noise {args.oracle_noise:g} m at 30 m" if args.oracle_noise is not None
             else detector.backend_description)
          + ("; boxes alone" if args.no_flow else "; with the flow of the cars' boxes (images)")
          + (f"; depth-bias state, share {args.depth_bias:g}" if args.depth_bias is not None else "")
          + ("; births from any box" if args.any_birth else "")
          + "".join(f"; {k} = {v!r}" for k, v in overrides.items()))
    e_f, e_t = np.median(stats["err_frame"]), np.median(stats["err_track"])
    print(f"cars beyond 20 m found by both ({len(stats['err_frame'])}): median ground-plane centre error "
          f"per-frame {e_f:.2f} m, tracked {e_t:.2f} m ({100 * (1 - e_t / e_f):+.1f} % lower; target >= 20 %)")
    for cls in CLASSES:
        row = "  ".join(f"{k} {moderate_ap(r, 'loose', cls, 'bev'):5.1f}" for k, r in ap.items())
        print(f"{cls:<10} moderate loose AP_BEV (R40): {row}")
    for key, label in (("v_world", "with ego poses (absolute)"), ("v_rel", "without poses (relative)")):
        v = stats[key]
        rmse = float(np.sqrt(np.mean(v))) if v else float("nan")
        norm = np.sqrt(v) if v else np.full(1, np.nan)
        print(f"Car velocity RMSE {label}, within 40 m, tracks >= 10 frames old: {rmse:.2f} m/s ({len(v)} samples; "
              f"median {np.median(norm):.2f}, 90th percentile {np.percentile(norm, 90):.2f})"
              + ("; target <= 1.0" if key == "v_world" else ""))
    print_consistency(stats)
    print_tracking_metrics(metrics)
    print(f"tracker: median {statistics.median(stats['tracker_ms']):.2f} ms a frame"
          + ("" if args.no_flow else
             f" with the box flow (median {statistics.median(stats['flow_updates']):.0f} cars a frame "
             "updated by it; benchmarks/tracker.py times the tracker alone)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
