"""Build the stored tracking-evaluation case: ground truth from a synthetic drive, predictions made by
perturbing it (dropped boxes, a gap, an identity swap, a new id, jitter, class confusions, false tracks,
boxes too small or inside DontCare regions, a frame with nothing, an exact duplicate of a track over six
frames). Deterministic for a given input.

    .venv/bin/rtm3d-synth /tmp/synth_trk --sequences 2 --sequence-frames 40 --seed 3
    .venv/bin/python test/data/tracking_eval/make_case.py /tmp/synth_trk/training/label_02 test/data/tracking_eval

writes OUT/label_02/SSSS.txt (the ground truth, with one Car track relabelled Van, one Pedestrian track
Person and a few boxes' occlusion set to 3 (unknown), so that every KITTI rule is exercised) and
OUT/pred/SSSS.txt (18-column results).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO))

from rtm3d_core.kitti.labels import KittiObjects
from rtm3d_core.kitti.tracking import KittiTracks, read_tracking_label, write_tracking_label


def _with_type(tracks: KittiTracks, rows: np.ndarray, new_type: str) -> KittiTracks:
    types = tracks.objects.type.astype("<U16").copy()
    types[rows] = new_type
    o = tracks.objects
    return KittiTracks(tracks.frame, tracks.track_id, KittiObjects(types, o.truncated, o.occluded, o.alpha, o.bbox,
                                                                   o.dimensions, o.location, o.rotation_y, o.score))


def _ground_truth(gt: KittiTracks, rng: np.random.Generator) -> KittiTracks:
    """Relabel one Car track Van and one Pedestrian track Person; occlusion 3 on ~3 % of the boxes."""
    for cls, new in (("Car", "Van"), ("Pedestrian", "Person")):
        ids = np.unique(gt.track_id[gt.objects.type == cls])
        if len(ids) > 1:
            gt = _with_type(gt, np.flatnonzero(gt.track_id == rng.choice(ids)), new)
    occluded = gt.objects.occluded.copy()
    real = np.flatnonzero(gt.track_id >= 0)
    occluded[rng.choice(real, size=max(1, len(real) // 30), replace=False)] = 3
    o = gt.objects
    return KittiTracks(gt.frame, gt.track_id, KittiObjects(o.type, o.truncated, occluded, o.alpha, o.bbox,
                                                           o.dimensions, o.location, o.rotation_y))


def _identity_errors(frame: np.ndarray, ids: np.ndarray, types: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Swap two Car tracks' ids from mid-sequence on and give another track a new id part way."""
    ids = ids.copy()
    cars = [i for i in np.unique(ids[types == "Car"]) if (ids == i).sum() > 10]
    if len(cars) >= 2:
        a, b = rng.choice(cars, size=2, replace=False)
        later = frame >= int(np.median(frame))
        sa, sb = later & (ids == a), later & (ids == b)
        ids[sa], ids[sb] = b, a
    tracks = np.unique(ids)
    victim = rng.choice(tracks)
    rows = np.flatnonzero(ids == victim)
    ids[rows[len(rows) // 2:]] = 1000 + int(victim)
    return ids


def _jitter(bbox: np.ndarray, location: np.ndarray, rng: np.random.Generator):
    size = np.concatenate([bbox[:, 2:] - bbox[:, :2]] * 2, axis=1)
    # Most boxes close, some loose enough that IoUs straddle the 0.5 of CLEAR MOT and IDF1.
    spread = rng.choice([0.03, 0.12], size=(len(bbox), 1), p=[0.7, 0.3])
    bbox = bbox + rng.normal(0.0, 1.0, bbox.shape) * spread * size
    location = location.copy()
    noise = rng.normal(0.0, 0.03, (len(location), 2)) * np.maximum(location[:, 2:3], 5.0)
    location[:, [0, 2]] += noise
    return bbox, location


def _duplicates(real: KittiTracks, types: np.ndarray, rng: np.random.Generator) -> list:
    """Rows of a second, exact box (another id) over six frames of one Car track: CLEAR MOT must keep the
    jittered box that continues the track (no ID switch), HOTA must prefer the long-lived id."""
    cars = [i for i in np.unique(real.track_id[types == "Car"]) if (real.track_id == i).sum() >= 20]
    if not cars:
        return []
    victim = rng.choice(cars)
    rows = np.flatnonzero(real.track_id == victim)[8:14]
    return [(int(real.frame[r]), 6000 + int(victim), "Car", real.objects.bbox[r], real.objects.location[r])
            for r in rows]


def _false_tracks(num_frames: int, dontcare: KittiTracks, rng: np.random.Generator) -> list:
    """Rows (frame, id, type, bbox, location) of short false tracks, some small, some in DontCare areas."""
    rows = []
    for k in range(int(num_frames * 0.4)):
        start, length = int(rng.integers(0, num_frames)), int(rng.integers(1, 6))
        cls = str(rng.choice(["Car", "Pedestrian", "Cyclist"]))
        kind = rng.random()
        if kind < 0.25 and len(dontcare):  # inside a DontCare region of its first frame, if any
            dc = dontcare.at_frame(start)
            box = dc.objects.bbox[0] if len(dc) else np.array([100.0, 150.0, 160.0, 200.0])
        elif kind < 0.45:  # at most 25 px tall
            x, y = rng.uniform(50, 1150), rng.uniform(120, 300)
            box = np.array([x, y, x + rng.uniform(5, 30), y + rng.uniform(8, 24)])
        else:
            x, y = rng.uniform(0, 1100), rng.uniform(100, 250)
            box = np.array([x, y, x + rng.uniform(30, 150), y + rng.uniform(30, 120)])
        location = np.array([rng.uniform(-15, 15), 1.6, rng.uniform(5, 70)])
        for t in range(start, min(num_frames, start + length)):
            rows.append((t, 5000 + k, cls, box + (t - start) * 2.0, location))
    return rows


def _predictions(gt: KittiTracks, num_frames: int, rng: np.random.Generator) -> KittiTracks:
    real = gt[gt.track_id >= 0]
    types = np.array([{"Van": "Car", "Person": "Pedestrian"}.get(t, t) for t in real.objects.type])
    keep = rng.random(len(real)) > 0.1
    gap_track = rng.choice(np.unique(real.track_id))
    keep &= ~((real.track_id == gap_track) & (real.frame >= 10) & (real.frame < 15))
    keep &= real.frame != num_frames * 3 // 4  # a frame with no prediction at all
    keep &= ~((types == "Pedestrian") & (real.frame == num_frames // 4))  # a frame with no pedestrian
    confused = rng.random(len(real)) < 0.03
    types[confused] = rng.choice(["Car", "Pedestrian", "Cyclist"], size=int(confused.sum()))
    ids = _identity_errors(real.frame, real.track_id, types, rng)
    bbox, location = _jitter(real.objects.bbox, real.objects.location, rng)
    frames, out_ids, out_types = list(real.frame[keep]), list(ids[keep]), list(types[keep])
    boxes, locations = list(bbox[keep]), list(location[keep])
    extra = _duplicates(real, types, rng) + _false_tracks(num_frames, gt[gt.track_id < 0], rng)
    for t, i, cls, box, loc in extra:
        frames.append(t)
        out_ids.append(i)
        out_types.append(cls)
        boxes.append(box)
        locations.append(loc)
    order = np.argsort(np.array(frames), kind="stable")
    n = len(order)
    objects = KittiObjects(np.array(out_types)[order], np.full(n, -1.0), np.full(n, -1), np.zeros(n),
                           np.array(boxes)[order], np.tile([1.5, 1.6, 3.9], (n, 1)), np.array(locations)[order],
                           np.zeros(n), np.round(rng.uniform(0.3, 1.0, n), 3))
    return KittiTracks(np.array(frames)[order], np.array(out_ids)[order], objects)


def main(synth_label_dir: str, out_dir: str) -> None:
    out = Path(out_dir)
    (out / "label_02").mkdir(parents=True, exist_ok=True)
    (out / "pred").mkdir(parents=True, exist_ok=True)
    for k, path in enumerate(sorted(Path(synth_label_dir).glob("*.txt"))):
        rng = np.random.default_rng(100 + k)
        gt = _ground_truth(read_tracking_label(path), rng)
        num_frames = int(gt.frame.max()) + 1
        write_tracking_label(out / "label_02" / path.name, gt)
        write_tracking_label(out / "pred" / path.name, _predictions(gt, num_frames, rng))


if __name__ == "__main__":
    main(*sys.argv[1:3])
