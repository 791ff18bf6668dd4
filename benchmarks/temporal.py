"""The ground plane filtered over frames and the far-field pass scheduled across them (issue 24 items 4
and 5), measured on unseen coherent drives.

    .venv/bin/python benchmarks/temporal.py models/rtm3d_demo.pt [--sequences 2] [--frames 60] [--seed 9100]
                                            [--cache DIR] [--tables ground far_field combined] [--tune]

Renders the drives (rtm3d-synth --sequences, in memory, KITTI's camera, 10 fps; the camera's true height
and pitch per frame from the same drive's World), runs the network once per distinct input (both passes
of every frame, before any row: each pass's milliseconds are measured once, in the same conditions for
every row) and then, per row, the Detector on every frame with that row's per-call context
(rtm3d_core.inference.frame_context.FrameContext: a GroundFilter's prior, a FarFieldScheduler's
decision) and rtm3d_core.tracking on its boxes (with the ego poses). Printed per row:

* the ground height the solver used against the camera's true height (RMS, cm) and against the true
  road plane at the estimate's objects' depth (the camera is pitched by its suspension: that is the
  height a level plane through those objects has), and the filter's pitch against the true pitch;
* Car, Pedestrian and Cyclist moderate loose AP_BEV (R40) of the per-frame boxes and of the tracks;
* the median ground-plane centre error of the cars beyond 20 m (per-frame and tracked; one-to-one
  matches as benchmarks/tracking.py), over the cars every row of the table found;
* the network's milliseconds per frame (mean and median; the sum of the passes the row ran, as measured
  in the first phase) and the share of frames with the far-field pass.

Tables: ``ground`` (the fixed plane, the per-image estimate, filtered without and with the ego poses, and
with poses that drift as odometry does), ``far_field`` (one pass, every, every_k, tracks) and
``combined`` (the ground filtered with the poses and each schedule: a node with tracking and odometry).

``--tune`` prints a grid of GroundFilterConfig values instead (choose them on a seed the table is not
measured on). ``--cache DIR`` keeps the network's outputs (and their milliseconds) between runs.
"""
from __future__ import annotations

import argparse
import hashlib
import math
import os
import statistics
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch
from tqdm import tqdm

from benchmarks.tracking import CLASSES, FPS, _assign, _centre
from rtm3d_core.core.detection import Detection, detections_to_kitti
from rtm3d_core.evaluation import evaluate_objects, moderate_ap
from rtm3d_core.inference.detector import Detector
from rtm3d_core.inference.far_field import FarFieldDecision
from rtm3d_core.inference.far_field_schedule import FarFieldSchedule, FarFieldScheduler, predict_boxes
from rtm3d_core.inference.frame_context import FrameContext
from rtm3d_core.kitti import KittiObjects
from rtm3d_core.solver.ground import GroundEstimate, GroundPrior
from rtm3d_core.solver.ground_filter import GroundFilter, GroundFilterConfig
from rtm3d_core.synth.camera import SyntheticCamera
from rtm3d_core.synth.sequences import _relative, drive_world, render_drive
from rtm3d_core.tracking import Tracker, TrackerConfig

FAR = 20.0  # metres: the far cars of the centre error


class CachedRunner:
    """The detector's network, each distinct input (by its bytes) run once: every row decodes the same
    outputs, and each pass's measured milliseconds make the cost of a row. ``used_ms``: the measured
    time of the passes served since it was last set to 0."""

    def __init__(self, runner, cache_dir: Optional[Path] = None) -> None:
        self.runner, self.cache_dir = runner, cache_dir
        self.memory: Dict[str, Tuple[Dict[str, torch.Tensor], float]] = {}
        self.used_ms = 0.0
        if cache_dir is not None:
            cache_dir.mkdir(parents=True, exist_ok=True)

    def __getattr__(self, name):  # backend, describe, device, precision, model: the real runner's
        return getattr(self.__dict__["runner"], name)

    def __call__(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        key = hashlib.sha1(x.contiguous().cpu().numpy().tobytes()).hexdigest()
        if key not in self.memory:
            path = None if self.cache_dir is None else self.cache_dir / f"{key}.pt"
            if path is not None and path.is_file():
                saved = torch.load(path, weights_only=True)
                self.memory[key] = (saved["outputs"], float(saved["ms"]))
            else:
                start = time.perf_counter()
                outputs = self.runner(x)
                ms = (time.perf_counter() - start) * 1e3
                self.memory[key] = ({k: v.clone() for k, v in outputs.items()}, ms)
                if path is not None:
                    torch.save({"outputs": self.memory[key][0], "ms": ms}, path)
        outputs, ms = self.memory[key]
        self.used_ms += ms
        return {k: v.clone() for k, v in outputs.items()}


@dataclass
class Frame:
    """One rendered frame with what the rows need of it."""

    sequence: int
    index: int
    image: np.ndarray
    P: np.ndarray
    pose: np.ndarray  # 4x4 world_from_camera
    objects: KittiObjects
    cars: Dict[int, np.ndarray]  # track id -> bottom-centre location of the labelled cars
    height: float  # the camera's true height above the road (m)
    pitch: float  # its true pitch against the road (rad, > 0 down)


def camera_truth(seed: int, sequence: int, frames: int) -> List[Tuple[float, float, np.ndarray]]:
    """(height, pitch in rad, world_from_camera 3x4) of each frame of the drive, from its World."""
    world = drive_world(seed, sequence, frames, FPS, SyntheticCamera.kitti())
    out, start = [], None
    for k in range(frames):
        if k:
            world.step(1.0 / FPS)
        pose = world.pose()
        g = pose.ground_from_camera()
        start = g if start is None else start
        out.append((pose.height, math.radians(pose.pitch_deg), _relative(start, g)))
    return out


def load_drives(seed: int, sequences: int, frames: int) -> List[List[Frame]]:
    """The drives' frames; the World's poses must be the rendered ones (else the truth is not theirs)."""
    drives = []
    for s in range(sequences):
        truth = camera_truth(seed, s, frames)
        drive = []
        for k, f in enumerate(tqdm(render_drive(seed, s, frames, FPS), total=frames, leave=False, desc=f"drive {s}")):
            height, pitch, pose = truth[k]
            if not np.allclose(pose, f.pose, atol=1e-6):
                raise RuntimeError(f"drive {s} frame {k}: the World's pose is not the rendered one")
            cars = {int(t): loc for t, loc, ty in zip(f.tracks.track_id, f.tracks.objects.location,
                                                      f.tracks.objects.type) if ty == "Car"}
            drive.append(Frame(s, k, f.image_left, f.calib.P2, np.vstack([f.pose, [0.0, 0.0, 0.0, 1.0]]), f.objects,
                               cars, height, pitch))
        drives.append(drive)
    return drives


@dataclass(frozen=True)
class Variant:
    """One row: how the ground is set (raw: per image; filter / filter_pose: a GroundFilter without /
    with the ego poses; fixed: the fixed plane) and the far-field schedule (None: one pass)."""

    name: str
    ground: str = "raw"
    schedule: Optional[FarFieldSchedule] = FarFieldSchedule()
    filter_config: GroundFilterConfig = GroundFilterConfig()
    # The filter's poses with a random walk of (pitch degrees, height metres) per frame, as odometry
    # drifts (the tracker keeps the true ones).
    pose_noise: Tuple[float, float] = (0.0, 0.0)


@dataclass
class FrameOutput:
    boxes: List[Detection]
    tracked: List[Detection]
    network_ms: float
    far_ran: bool
    ground: Optional[GroundEstimate]
    prior: Optional[GroundPrior]
    filter_pitch: float


def run_stream(detector: Detector, runner: CachedRunner, frames: Sequence[Frame], v: Variant) -> List[FrameOutput]:
    """One drive through the Detector and the tracker with the row's ground and far-field state."""
    gf = GroundFilter(detector.ground_prior(), v.filter_config) if v.ground.startswith("filter") else None
    scheduler = FarFieldScheduler(v.schedule, detector.far_field) if v.schedule is not None else None
    tracker, tracks, previous, out = Tracker(TrackerConfig()), [], None, []
    poses = noisy_poses([f.pose for f in frames], v.pose_noise, np.random.default_rng([7, frames[0].sequence]))
    for f, pose in zip(frames, poses):
        stamp = f.index / FPS
        prior = gf.predict(stamp, pose if v.ground == "filter_pose" else None) if gf is not None else None
        decision = FarFieldDecision.SKIP
        if scheduler is not None:
            view = detector.far_field_view((f.image.shape[1], f.image.shape[0]), f.P)
            motion = None if previous is None else np.linalg.solve(f.pose, previous)
            decision = scheduler.decide(f.index, predict_boxes(tracks, 1.0 / FPS, f.P, motion), view)
        runner.used_ms = 0.0
        dets, timing = detector.detect(f.image, f.P, context=FrameContext(prior, decision))
        if gf is not None:
            gf.update(detector.last_ground)
        tracks = tracker.update(dets, stamp, ego_pose=f.pose, image=f.image, camera_matrix=f.P)  # as the node does
        previous = f.pose
        out.append(FrameOutput(dets, [t.box for t in tracks], runner.used_ms, timing["far_field"] > 0,
                               detector.last_ground, prior, gf.pitch if gf is not None else float("nan")))
    return out


def noisy_poses(poses: Sequence[np.ndarray], noise: Tuple[float, float], rng: np.random.Generator) -> List[np.ndarray]:
    """``poses`` (4x4 world_from_camera) whose frame-to-frame motion gets a white pitch error of
    noise[0] degrees and a vertical one of noise[1] metres (a random walk in the poses)."""
    if not any(noise):
        return list(poses)
    out = [poses[0]]
    for before, now in zip(poses, poses[1:]):
        step = np.linalg.solve(before, now)
        a = math.radians(rng.normal(0.0, noise[0]))
        error = np.eye(4)
        error[1:3, 1:3] = [[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]]
        error[1, 3] = rng.normal(0.0, noise[1])
        out.append(out[-1] @ step @ error)
    return out


def run_variant(detector: Detector, runner: CachedRunner, drives: List[List[Frame]], v: Variant) -> List[FrameOutput]:
    solver = detector.config.solver
    if v.ground == "fixed":
        detector.config.solver = replace(solver, ground_per_image=False)
    try:
        return [o for frames in drives for o in run_stream(detector, runner, frames, v)]
    finally:
        detector.config.solver = solver


@dataclass
class Scores:
    ap: Dict[str, Dict[str, float]]  # kind -> class -> AP
    car_errors: Dict[str, Dict[Tuple[int, int, int], float]]  # kind -> (sequence, frame, car) -> metres
    ground: Dict[str, float] = field(default_factory=dict)
    network_ms: List[float] = field(default_factory=list)
    far_share: float = 0.0


def _ground_errors(frames: Sequence[Frame], outs: Sequence[FrameOutput], default_height: float) -> Dict[str, float]:
    """RMS (cm) of the height the solver used against the camera's and the plane at the objects' depth."""
    cam, plane, pitch = [], [], []
    for f, o in zip(frames, outs):
        used = o.ground.height if o.ground is not None else (o.prior.height if o.prior is not None else default_height)
        depth = o.ground.depth if o.ground is not None and math.isfinite(o.ground.depth) else FAR
        cam.append(used - f.height)
        plane.append(used - (f.height - math.sin(f.pitch) * depth) / math.cos(f.pitch))
        pitch.append(o.filter_pitch - f.pitch)
    return {"camera": _rms_cm(cam), "plane": _rms_cm(plane), "bias": 100.0 * float(np.mean(plane)),
            "pitch_deg": math.degrees(_rms_cm(pitch) / 100.0)}


def _rms_cm(errors: Sequence[float]) -> float:
    e = np.asarray(errors, dtype=np.float64)
    return 100.0 * float(np.sqrt(np.nanmean(np.square(e)))) if np.isfinite(e).any() else float("nan")


def score(frames: Sequence[Frame], outs: Sequence[FrameOutput], default_height: float) -> Scores:
    gts = [f.objects for f in frames]
    ap, errors = {}, {}
    for kind, get in (("per-frame", lambda o: o.boxes), ("tracked", lambda o: o.tracked)):
        r = evaluate_objects(gts, [detections_to_kitti(get(o)) for o in outs])
        ap[kind] = {c: moderate_ap(r, "loose", c, "bev") for c in CLASSES}
        errors[kind] = {}
        for f, o in zip(frames, outs):
            boxes = get(o)
            for tid, i in _assign(f.cars, boxes).items():
                if f.cars[tid][2] > FAR:
                    errors[kind][(f.sequence, f.index, tid)] = float(
                        np.linalg.norm(_centre(boxes[i].location) - _centre(f.cars[tid])))
    return Scores(ap, errors, _ground_errors(frames, outs, default_height), [o.network_ms for o in outs],
                  float(np.mean([o.far_ran for o in outs])))


def far_field_rows(k_values: Sequence[int] = (2, 3, 5)) -> List[Variant]:
    rows = [Variant("one pass", schedule=None), Variant("every (today)")]
    rows += [Variant(f"every_k k={k}", schedule=FarFieldSchedule("every_k", k)) for k in k_values]
    rows += [Variant("tracks k=5", schedule=FarFieldSchedule("tracks", 5)),
             Variant("tracks k=5, no near-pass trigger", schedule=FarFieldSchedule("tracks", 5, near_pass=False))]
    return rows


def ground_rows(config: GroundFilterConfig) -> List[Variant]:
    return [Variant("fixed plane", ground="fixed"), Variant("per image (today)"),
            Variant("filtered", ground="filter", filter_config=config),
            Variant("filtered + ego pose", ground="filter_pose", filter_config=config),
            Variant("filtered + drifting pose 0.02deg 1cm", ground="filter_pose", filter_config=config,
                    pose_noise=(0.02, 0.01)),
            Variant("filtered + drifting pose 0.05deg 2cm", ground="filter_pose", filter_config=config,
                    pose_noise=(0.05, 0.02))]


def combined_rows(config: GroundFilterConfig) -> List[Variant]:
    """The two together: what a node with tracking and odometry would run."""
    return [Variant(f"filtered + ego pose, {name}", ground="filter_pose", schedule=schedule, filter_config=config)
            for name, schedule in (("every", FarFieldSchedule()), ("every_k k=2", FarFieldSchedule("every_k", 2)),
                                   ("every_k k=3", FarFieldSchedule("every_k", 3)),
                                   ("tracks k=5", FarFieldSchedule("tracks", 5)))]


def print_table(title: str, rows: Sequence[Tuple[str, Scores]]) -> None:
    kinds = ("per-frame", "tracked")
    common = {kind: set.intersection(*[set(s.car_errors[kind]) for _, s in rows]) for kind in kinds}
    base = statistics.mean(rows[0][1].network_ms) if rows else 1.0
    print(f"\n{title}")
    print(f"{'':<34} ground RMS cm (camera / plane, plane bias), pitch deg | "
          f"loose AP_BEV Car Ped Cyc per-frame | tracked | far-car error m per-frame / tracked "
          f"(n {len(common['per-frame'])} / {len(common['tracked'])}) | "
          f"network ms mean / median (x first row), far pass %")
    for name, s in rows:
        g = s.ground
        ap = "  ".join(" ".join(f"{s.ap[k][c]:5.1f}" for c in CLASSES) for k in kinds)
        err = " / ".join(f"{np.median([s.car_errors[k][key] for key in common[k]]):.2f}" if common[k] else "nan"
                         for k in kinds)
        ms, median = statistics.mean(s.network_ms), statistics.median(s.network_ms)
        print(f"{name:<34} {g['camera']:5.2f} / {g['plane']:5.2f} ({g['bias']:+5.2f}), {g['pitch_deg']:5.3f} | "
              f"{ap} | {err} | {ms:7.0f} / {median:7.0f} ({ms / base:4.2f}x), {100 * s.far_share:3.0f} %")


def tune_rows() -> List[Variant]:
    """The grid of ``--tune``: process noise and measurement scale, without and with the ego poses."""
    rows = [Variant("per image")]
    for h in (0.03, 0.1):
        for pd in (0.015, 0.03):
            c = GroundFilterConfig(height_drift=h, pitch_drift=pd)
            rows.append(Variant(f"filter h{h:g} p{pd:g} x{c.measurement_scale:g}", "filter", filter_config=c))
    for h in (0.01, 0.03):
        for pd, sigma in ((0.0, 0.002), (0.0005, 0.004), (0.001, 0.006)):
            for scale in (3.0, 10.0):
                c = GroundFilterConfig(posed_height_drift=h, posed_pitch_drift=pd, pitch_sigma=sigma,
                                       measurement_scale=scale)
                rows.append(Variant(f"filter_pose h{h:g} p{pd:g} s{sigma:g} x{scale:g}", "filter_pose",
                                    filter_config=c))
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--sequences", type=int, default=2)
    p.add_argument("--frames", type=int, default=60, help="frames per drive (10 fps)")
    p.add_argument("--seed", type=int, default=9100, help="drives' seed (default 9100: used by nothing else)")
    p.add_argument("--cache", type=Path, default=None, help="keep the network's outputs here between runs")
    p.add_argument("--tune", action="store_true", help="a grid of ground-filter settings instead of the tables")
    p.add_argument("--tables", nargs="+", choices=("ground", "far_field", "combined"),
                   default=("ground", "far_field", "combined"))
    args = p.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    detector = Detector.from_checkpoint(args.checkpoint, precision="fp32")
    runner = CachedRunner(detector.runner, args.cache)
    detector.runner = runner
    drives = load_drives(args.seed, args.sequences, args.frames)
    frames = [f for d in drives for f in d]
    for f in tqdm(frames, desc="network (both passes)", leave=False):  # every pass measured once, here
        detector.detect(f.image, f.P, context=FrameContext(far_field=FarFieldDecision.RUN))
    default_height = detector.config.solver.ground_height
    heights, pitches = np.array([f.height for f in frames]), np.degrees([f.pitch for f in frames])
    print(f"truth: camera height {heights.mean():.3f} m (std {100 * heights.std():.2f} cm), pitch RMS "
          f"{np.sqrt(np.mean(pitches ** 2)):.3f} deg (what a filter's pitch of 0 would be off by)")
    print(f"\n{args.checkpoint}: {args.sequences} drives x {args.frames} frames (seed {args.seed}, 10 fps), "
          f"{detector.backend_description}, {torch.get_num_threads()} threads")

    def evaluate_rows(rows: Sequence[Variant]) -> List[Tuple[str, Scores]]:
        return [(v.name, score(frames, run_variant(detector, runner, drives, v), default_height))
                for v in tqdm(rows, desc="rows", leave=False)]

    if args.tune:
        rows = tune_rows()
        print_table("ground-filter grid (far field: every)", evaluate_rows(rows))
        return 0
    if "ground" in args.tables:
        print_table("ground plane (far field: every)", evaluate_rows(ground_rows(GroundFilterConfig())))
    if "far_field" in args.tables:
        print_table("far-field schedule (ground: per image)", evaluate_rows(far_field_rows()))
    if "combined" in args.tables:
        print_table("both (ground filtered with the ego poses)", evaluate_rows(combined_rows(GroundFilterConfig())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
