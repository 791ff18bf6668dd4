"""KITTI object evaluation: overlaps, devkit matching rules, AP figures, the rtm3d-eval CLI.

The vectorised evaluator is checked three ways: hand-made scenes with answers
derived from the devkit's rules, a literal per-frame / per-threshold port of the
devkit's ``cleanData`` + ``computeStatistics`` + ``eval_class`` loop on random
crowded scenes, and geometric identities for the overlaps.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pytest

from rtm3d_core.cli import eval as eval_cli
from rtm3d_core.evaluation import (average_precision_r11, average_precision_r40, bev_corners, bev_iou,
                                   convex_quad_intersection_area, evaluate, evaluate_objects, get_thresholds,
                                   image_box_iou, image_box_overlap_pairs, iou_3d, stack_frames)
from rtm3d_core.evaluation import devkit_rules as rules
from rtm3d_core.evaluation.kitti_eval import class_pr_counts
from rtm3d_core.evaluation.pr_curve import interpolate_right
from rtm3d_core.kitti import KittiFileNotFoundError, KittiObjects, read_label, write_label

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "kitti_sample" / "training"


# ---------------------------------------------------------------------------------------------
# scene helpers
# ---------------------------------------------------------------------------------------------
def obj(type_: str = "Car", bbox=(100.0, 100.0, 200.0, 180.0), loc=(0.0, 1.6, 20.0), dims=(1.5, 1.6, 3.9),
        ry: float = 0.0, alpha: Optional[float] = None, trunc: float = 0.0, occ: int = 0) -> dict:
    return dict(type=type_, bbox=bbox, loc=loc, dims=dims, ry=ry, alpha=ry if alpha is None else alpha,
                trunc=trunc, occ=occ)


def objects(items: Sequence[dict], scores: Optional[Sequence[float]] = None) -> KittiObjects:
    if not items:
        return KittiObjects.empty(with_score=scores is not None)
    return KittiObjects(
        type=[o["type"] for o in items], truncated=[o["trunc"] for o in items], occluded=[o["occ"] for o in items],
        alpha=[o["alpha"] for o in items], bbox=[o["bbox"] for o in items], dimensions=[o["dims"] for o in items],
        location=[o["loc"] for o in items], rotation_y=[o["ry"] for o in items],
        score=None if scores is None else list(scores),
    )


def one_car_frames(n: int, type_: str = "Car") -> List[KittiObjects]:
    """``n`` frames with one easy, well-separated object each."""
    return [objects([obj(type_, loc=(0.0, 1.6, 10.0 + i * 0.01))]) for i in range(n)]


def counts(gt: List[KittiObjects], det: List[KittiObjects], cls: str = "Car", difficulty: int = 0,
           setting: str = "strict", metric: str = "2d", with_aos: bool = False):
    stack = stack_frames(gt, det)
    ig_gt, ig_det = rules.ignore_states(stack.gt_type, stack.gt_truncated, stack.gt_occluded, stack.gt_height,
                                        stack.det_type, stack.det_height, cls, difficulty)
    return class_pr_counts(stack, cls, setting, metric, ig_gt, ig_det, with_aos)


# ---------------------------------------------------------------------------------------------
# overlaps
# ---------------------------------------------------------------------------------------------
def _clip_area(subject: np.ndarray, clip: np.ndarray) -> float:
    """Reference: Sutherland-Hodgman, one pair at a time, plain Python."""
    out = [tuple(p) for p in subject]
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        if not out:
            break

        def inside(p):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0

        def cut(p, q):
            d = (p[0] - q[0]) * (a[1] - b[1]) - (p[1] - q[1]) * (a[0] - b[0])
            t = ((p[0] - a[0]) * (a[1] - b[1]) - (p[1] - a[1]) * (a[0] - b[0])) / d
            return (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))

        src, out = out, []
        prev = src[-1]
        for cur in src:
            if inside(cur):
                if not inside(prev):
                    out.append(cut(prev, cur))
                out.append(cur)
            elif inside(prev):
                out.append(cut(prev, cur))
            prev = cur
    if len(out) < 3:
        return 0.0
    return 0.5 * abs(sum(out[i][0] * out[(i + 1) % len(out)][1] - out[(i + 1) % len(out)][0] * out[i][1]
                         for i in range(len(out))))


def test_bev_iou_of_unit_squares_rotated_45_degrees_is_analytic():
    # The overlap of a unit square and the same square turned 45 deg is a regular octagon of area 2(sqrt2 - 1).
    inter = 2 * (math.sqrt(2) - 1)
    iou = bev_iou([[0, 0, 1, 1, 0]], [[0, 0, 1, 1, math.pi / 4]])[0, 0]
    assert iou == pytest.approx(inter / (2 - inter), abs=1e-12)


def test_bev_iou_identity_disjoint_shift_and_symmetry():
    a = np.array([[3.0, 20.0, 4.0, 1.7, 0.3]])
    assert bev_iou(a, a)[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert bev_iou(a, a + [10, 0, 0, 0, 0])[0, 0] == 0.0
    # unit squares shifted by half a side: 0.5 / 1.5
    assert bev_iou([[0, 0, 1, 1, 0]], [[0.5, 0, 1, 1, 0]])[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # a box turned by pi is the same box; by pi/2 a square is the same square
    assert bev_iou(a, a + [0, 0, 0, 0, math.pi])[0, 0] == pytest.approx(1.0, abs=1e-9)
    sq = np.array([[1.0, 2.0, 2.0, 2.0, 0.1]])
    assert bev_iou(sq, sq + [0, 0, 0, 0, math.pi / 2])[0, 0] == pytest.approx(1.0, abs=1e-9)
    b = np.array([[3.5, 20.5, 3.0, 1.5, 1.0]])
    assert bev_iou(a, b)[0, 0] == pytest.approx(bev_iou(b, a)[0, 0], abs=1e-12)


def test_quad_intersection_matches_polygon_clipping_on_random_boxes():
    rng = np.random.default_rng(1)
    n = 400
    a = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(0.3, 4, (n, 2)), rng.uniform(-4, 4, n)]
    b = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(0.3, 4, (n, 2)), rng.uniform(-4, 4, n)]
    b[:50] = a[:50]  # identical
    b[50:100, :2] = a[50:100, :2]  # same centre, other size/angle
    b[100:150, 4] = a[100:150, 4]  # parallel edges
    ca, cb = bev_corners(a), bev_corners(b)
    got = convex_quad_intersection_area(ca, cb)
    want = np.array([_clip_area(cb[i], ca[i]) for i in range(n)])
    assert np.abs(got - want).max() < 1e-9
    assert (want > 0).mean() > 0.5  # the sample really exercises overlaps


def test_3d_iou_half_vertical_overlap_and_y_down_convention():
    # same footprint, h = 2, bottoms at y = 0 and y = 1 (y down): boxes span [-2, 0] and [-1, 1].
    a = [[0.0, 0.0, 10.0, 2.0, 1.0, 1.0, 0.0]]
    b = [[0.0, 1.0, 10.0, 2.0, 1.0, 1.0, 0.0]]
    assert iou_3d(a, b)[0, 0] == pytest.approx(1 / 3, abs=1e-12)  # 1 / (2 + 2 - 1)
    assert iou_3d(a, a)[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert iou_3d(a, [[0.0, 2.5, 10.0, 2.0, 1.0, 1.0, 0.0]])[0, 0] == 0.0  # stacked, no overlap
    # 3D IoU <= BEV IoU, equal when the vertical extents coincide
    c = [[0.3, 0.0, 10.2, 2.0, 1.0, 1.5, 0.4]]
    bev = bev_iou([[0, 10, 1.0, 1.0, 0]], [[0.3, 10.2, 1.5, 1.0, 0.4]])[0, 0]
    assert iou_3d(a, c)[0, 0] == pytest.approx(bev, abs=1e-12)


def test_image_box_overlap_criteria():
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 0.0, 25.0, 10.0]])
    assert image_box_iou(a, b)[0, 0] == pytest.approx(50 / 250)
    assert image_box_overlap_pairs(a, b, criterion=0)[0] == pytest.approx(0.5)  # over area of a
    assert image_box_overlap_pairs(a, b, criterion=1)[0] == pytest.approx(0.25)
    assert image_box_iou(a, a + 10)[0, 0] == 0.0  # touching corners only


# ---------------------------------------------------------------------------------------------
# thresholds and AP
# ---------------------------------------------------------------------------------------------
def test_get_thresholds_samples_recall_like_the_devkit():
    # 40 TPs out of 80 gt: taken at ranks 0, 1, 3, 5, ..., 39 (recall nearest k/40), i.e. 21 thresholds.
    scores = np.linspace(1.0, 0.5, 40)
    t = get_thresholds(scores, 80)
    assert len(t) == 21
    assert np.allclose(t, scores[[0, 1] + list(range(3, 40, 2))])
    # a single gt gives a single threshold (so that gt's recall-1 point sits at recall 0)
    assert len(get_thresholds(np.array([0.9]), 1)) == 1
    assert len(get_thresholds(np.linspace(1, 0, 500), 500)) == 41
    assert len(get_thresholds(np.zeros(0), 0)) == 0


def test_r11_and_r40_on_a_known_pr_curve():
    # 80 frames with one car; 40 of them detected (no FP): precision 1 at 21 of the 41 samples.
    gt = one_car_frames(80)
    scores = np.linspace(1.0, 0.5, 40)
    det = [g.with_score(scores[i]) if i < 40 else KittiObjects.empty(with_score=True) for i, g in enumerate(gt)]
    r = evaluate_objects(gt, det)["strict"]["Car"]["2d"]
    assert r["R11"] == pytest.approx([600 / 11] * 3)  # samples 0, 4, ..., 20
    assert r["R40"] == pytest.approx([50.0] * 3)  # samples 1 ... 20
    # now a higher-scored FP right before every TP: precision 1/2 at every sample
    det2 = []
    for i, g in enumerate(gt):
        if i < 40:
            fp = objects([obj(bbox=(600, 100, 700, 180), loc=(8.0, 1.6, 30.0))])
            det2.append(KittiObjects.cat([fp.with_score(scores[i] + 1e-3), g.with_score(scores[i])]))
        else:
            det2.append(KittiObjects.empty(with_score=True))
    r2 = evaluate_objects(gt, det2)["strict"]["Car"]["2d"]
    assert r2["R11"] == pytest.approx([300 / 11] * 3)
    assert r2["R40"] == pytest.approx([25.0] * 3)


def test_interpolation_takes_the_max_to_the_right():
    curve = interpolate_right(np.array([0.5, 0.4, 0.9, 0.1]))
    assert curve[:4].tolist() == [0.9, 0.9, 0.9, 0.1] and not curve[4:].any()
    assert average_precision_r11(np.ones(41)) == pytest.approx(100.0)
    assert average_precision_r40(np.r_[1.0, np.zeros(40)]) == 0.0  # recall 0 is not an R40 sample


# ---------------------------------------------------------------------------------------------
# matching rules on hand-made scenes
# ---------------------------------------------------------------------------------------------
def test_ground_truth_against_itself_scores_100_everywhere():
    rng = np.random.default_rng(3)
    gt, det = [], []
    for i in range(60):
        items = [
            obj("Car", bbox=(100, 100, 220, 180), loc=(-6.0, 1.6, 15.0), ry=rng.uniform(-3, 3)),
            obj("Pedestrian", bbox=(400, 100, 440, 190), loc=(0.0, 1.6, 12.0), dims=(1.7, 0.6, 0.8)),
            obj("Cyclist", bbox=(700, 100, 760, 190), loc=(5.0, 1.6, 14.0), dims=(1.7, 0.6, 1.8), ry=1.0),
            obj("DontCare", bbox=(900, 100, 950, 120), loc=(-1000, -1000, -1000), dims=(-1, -1, -1), ry=-10,
                alpha=-10, trunc=-1, occ=-1),
            obj("Van", bbox=(1000, 100, 1100, 180), loc=(9.0, 1.6, 25.0)),
        ]
        g = objects(items)
        gt.append(g)
        det.append(g[np.char.lower(g.type) != "dontcare"].with_score(1.0))
    result = evaluate_objects(gt, det)
    for setting, metrics in rules.SETTING_METRICS.items():
        for cls in rules.CLASSES:
            for m in metrics:
                for key in ("R11", "R40"):
                    assert result[setting][cls][m][key] == pytest.approx([100.0] * 3), (setting, cls, m, key)


def test_false_positive_and_miss_counts():
    gt = [objects([obj(), obj(bbox=(300, 100, 400, 180), loc=(5.0, 1.6, 20.0))])]
    det = [objects([obj(), obj(bbox=(700, 100, 800, 180), loc=(-8.0, 1.6, 30.0))], scores=[0.9, 0.8])]
    c = counts(gt, det)
    assert c.n_gt == 2 and c.tp.tolist() == [1] and c.fn.tolist() == [1] and c.fp.tolist() == [0]
    # the FP scores below the only threshold (0.9); give it the higher score and it counts
    det = [objects([obj(), obj(bbox=(700, 100, 800, 180), loc=(-8.0, 1.6, 30.0))], scores=[0.5, 0.8])]
    c = counts(gt, det)
    assert c.tp.tolist() == [1] and c.fp.tolist() == [1] and c.fn.tolist() == [1]


def test_van_detected_as_car_is_neither_tp_nor_fp():
    van = [objects([obj("Van")])]
    det = [objects([obj("Car")], scores=[0.9])]
    c = counts(van + one_car_frames(1), det + [objects([obj()], scores=[0.5])])
    assert c.fp.tolist() == [0] and c.tp.tolist() == [1] and c.n_gt == 1
    truck = [objects([obj("Truck")])]  # not a neighbour of Car: the same detection is a FP
    c = counts(truck + one_car_frames(1), det + [objects([obj()], scores=[0.5])])
    assert c.fp.tolist() == [1]
    # Person_sitting is the Pedestrian neighbour; it is ignored for Pedestrian, invisible for Cyclist
    ps = [objects([obj("Person_sitting", dims=(1.2, 0.6, 0.8))])]
    ped_det = [objects([obj("Pedestrian", dims=(1.2, 0.6, 0.8))], scores=[0.9])]
    assert counts(ps, ped_det, cls="Pedestrian").fp.sum() == 0


def test_detection_inside_dontcare_is_not_a_false_positive_in_2d():
    dc = obj("DontCare", bbox=(600, 90, 820, 200), loc=(-1000, -1000, -1000), dims=(-1, -1, -1), ry=-10, alpha=-10,
             trunc=-1, occ=-1)
    gt = [objects([obj(), dc])]
    det = [objects([obj(), obj(bbox=(650, 100, 750, 180), loc=(-8.0, 1.6, 30.0))], scores=[0.5, 0.8])]
    assert counts(gt, det).fp.tolist() == [0]
    # without the DontCare area it is a FP; in BEV the DontCare test never fires (as in the devkit)
    assert counts([objects([obj()])], det).fp.tolist() == [1]
    assert counts(gt, det, metric="bev").fp.tolist() == [1]
    # overlap with DontCare must exceed the class threshold relative to the detection's area
    half = [objects([obj(), obj(bbox=(760, 100, 860, 180), loc=(-8.0, 1.6, 30.0))], scores=[0.5, 0.8])]
    assert counts(gt, half).fp.tolist() == [1]  # 60 % of its area inside < 0.7


def test_difficulty_filtering_of_ground_truth_and_detections():
    occluded = [objects([obj(occ=1)])]
    det = [objects([obj()], scores=[0.9])]
    easy, moderate = counts(occluded, det, difficulty=0), counts(occluded, det, difficulty=1)
    assert easy.n_gt == 0 and easy.fp.sum() == 0  # matched to an ignored gt: absorbed
    assert moderate.n_gt == 1 and moderate.tp.tolist() == [1]
    truncated = [objects([obj(trunc=0.4)])]
    assert [counts(truncated, det, difficulty=k).n_gt for k in range(3)] == [0, 0, 1]
    # 30 px tall: too small for easy (40), fine for moderate (25); as a lone detection it is ignored for easy
    small = obj(bbox=(100, 100, 160, 130))
    assert [counts([objects([small])], [objects([small], scores=[0.9])], difficulty=k).n_gt
            for k in range(3)] == [0, 1, 1]
    fp_small = [objects([obj(bbox=(500, 100, 560, 130), loc=(5.0, 1.6, 40.0))], scores=[0.95])]
    assert counts(one_car_frames(1), [KittiObjects.cat([fp_small[0], det[0]])], difficulty=0).fp.tolist() == [0]
    assert counts(one_car_frames(1), [KittiObjects.cat([fp_small[0], det[0]])], difficulty=1).fp.tolist() == [1]


def test_aos_with_flipped_heading():
    gt = one_car_frames(100)
    flipped = [objects([obj(loc=(0.0, 1.6, 10.0 + i * 0.01), alpha=math.pi)], scores=[1.0]) for i in range(100)]
    r = evaluate_objects(gt, flipped)["strict"]["Car"]
    assert r["2d"]["R40"] == pytest.approx([100.0] * 3)
    assert r["aos"]["R40"] == pytest.approx([0.0] * 3, abs=1e-9)
    half = [f if i % 2 else g.with_score(1.0) for i, (f, g) in enumerate(zip(flipped, gt))]
    r = evaluate_objects(gt, half)["strict"]["Car"]
    assert r["aos"]["R11"] == pytest.approx([50.0] * 3, abs=1e-9)
    # an unknown orientation (alpha = -10) disables AOS, as in the devkit
    unknown = [g.with_score(1.0) for g in gt]
    unknown[0] = objects([obj(alpha=-10)], scores=[1.0])
    r = evaluate_objects(gt, unknown)["strict"]["Car"]
    assert r["aos"]["R11"] == [None] * 3 and r["2d"]["R11"] == pytest.approx([100.0] * 3)


def test_bev_and_3d_thresholds_strict_versus_loose():
    # detection shifted 1 m along the car's length (l = 4): BEV IoU = 3/5, 3D IoU the same
    gt = one_car_frames(100)
    det = [objects([obj(loc=(1.0, 1.6, 10.0 + i * 0.01), dims=(1.5, 1.6, 4.0))], scores=[1.0]) for i in range(100)]
    gt = [objects([obj(loc=(0.0, 1.6, 10.0 + i * 0.01), dims=(1.5, 1.6, 4.0))]) for i in range(100)]
    r = evaluate_objects(gt, det)
    assert r["strict"]["Car"]["bev"]["R40"] == pytest.approx([0.0] * 3)  # 0.6 < 0.7
    assert r["loose"]["Car"]["bev"]["R40"] == pytest.approx([100.0] * 3)  # 0.6 > 0.5
    assert r["loose"]["Car"]["3d"]["R40"] == pytest.approx([100.0] * 3)
    assert r["strict"]["Car"]["2d"]["R40"] == pytest.approx([100.0] * 3)


def test_sample_frames_against_themselves():
    if not SAMPLE.is_dir():
        pytest.skip(f"KITTI sample not found at {SAMPLE}")
    gts = [read_label(SAMPLE / "label_2" / f"{i:06d}.txt") for i in range(3)]
    dets = [g[g.type != "DontCare"].with_score(1.0) for g in gts]
    r = evaluate_objects(gts, dets)["strict"]
    # One counted pedestrian: its only TP gives one threshold, i.e. precision 1 at the recall-0 sample only.
    assert r["Pedestrian"]["2d"]["R11"] == pytest.approx([100 / 11] * 3)
    assert r["Pedestrian"]["2d"]["R40"] == pytest.approx([0.0] * 3)
    # The frame-2 car is 33 px tall (moderate/hard only); the frame-1 car (22 px) and cyclist (occluded 3) never count.
    assert r["Car"]["3d"]["R11"] == pytest.approx([0.0, 100 / 11, 100 / 11])
    assert r["Cyclist"]["2d"]["R11"] == pytest.approx([0.0] * 3)


# ---------------------------------------------------------------------------------------------
# literal devkit port on random crowded scenes
# ---------------------------------------------------------------------------------------------
def _ref_eval_class(gt: List[KittiObjects], det: List[KittiObjects], cls: str, difficulty: int, metric: str,
                    mo: float, compute_aos: bool):
    """eval_class of evaluate_object.cpp, frame by frame and threshold by threshold."""
    name = cls.lower()

    def clean(g: KittiObjects, d: KittiObjects):
        ig, idt, dc, n = [], [], [], 0
        for i in range(len(g)):
            t = g.type[i].lower()
            valid = 1 if t == name else (0 if (name, t) in (("pedestrian", "person_sitting"), ("car", "van")) else -1)
            height = g.bbox[i, 3] - g.bbox[i, 1]
            ignore = (g.occluded[i] > rules.MAX_OCCLUSION[difficulty]
                      or g.truncated[i] > rules.MAX_TRUNCATION[difficulty]
                      or height <= rules.MIN_HEIGHT[difficulty])
            if valid == 1 and not ignore:
                ig.append(0)
                n += 1
            elif valid == 0 or (ignore and valid == 1):
                ig.append(1)
            else:
                ig.append(-1)
            if t == "dontcare":
                dc.append(i)
        for j in range(len(d)):
            valid = 1 if d.type[j].lower() == name else -1
            height = int(abs(d.bbox[j, 1] - d.bbox[j, 3]))
            idt.append(1 if height < rules.MIN_HEIGHT[difficulty] else (0 if valid == 1 else -1))
        return ig, idt, dc, n

    def overlap(g: KittiObjects, d: KittiObjects) -> np.ndarray:  # [det, gt]
        if metric == "2d":
            return image_box_iou(d.bbox, g.bbox)
        gb = np.c_[g.location, g.dimensions, g.rotation_y]
        db = np.c_[d.location, d.dimensions, d.rotation_y]
        if metric == "bev":
            return bev_iou(db[:, [0, 2, 5, 4, 6]], gb[:, [0, 2, 5, 4, 6]])
        return iou_3d(db, gb)

    def stats(g, d, ov, ig, idt, dc, compute_fp, thresh):
        n_det = len(d)
        assigned = [False] * n_det
        below = [compute_fp and d.score[j] < thresh for j in range(n_det)]
        tp = fp = fn = 0
        v, delta = [], []
        for i in range(len(g)):
            if ig[i] == -1:
                continue
            det_idx, valid, max_ov, ign = -1, -10000000.0, 0.0, False
            for j in range(n_det):
                if idt[j] == -1 or assigned[j] or below[j]:
                    continue
                o = ov[j, i]
                if not compute_fp and o > mo and d.score[j] > valid:
                    det_idx, valid = j, d.score[j]
                elif compute_fp and o > mo and (o > max_ov or ign) and idt[j] == 0:
                    max_ov, det_idx, valid, ign = o, j, 1, False
                elif compute_fp and o > mo and valid == -10000000.0 and idt[j] == 1:
                    det_idx, valid, ign = j, 1, True
            if valid == -10000000.0 and ig[i] == 0:
                fn += 1
            elif valid != -10000000.0 and (ig[i] == 1 or idt[det_idx] == 1):
                assigned[det_idx] = True
            elif valid != -10000000.0:
                tp += 1
                v.append(d.score[det_idx])
                delta.append(g.alpha[i] - d.alpha[det_idx])
                assigned[det_idx] = True
        sim = 0.0
        if compute_fp:
            fp = sum(1 for j in range(n_det) if not (assigned[j] or idt[j] in (-1, 1) or below[j]))
            nstuff = 0
            if metric == "2d":
                for c in dc:
                    for j in range(n_det):
                        if assigned[j] or idt[j] in (-1, 1) or below[j]:
                            continue
                        if image_box_overlap_pairs(d.bbox[j:j + 1], g.bbox[c:c + 1], 0)[0] > mo:
                            assigned[j] = True
                            nstuff += 1
            fp -= nstuff
            sim = sum((1 + math.cos(x)) / 2 for x in delta)
        return tp, fp, fn, sim, v

    frames = [clean(g, d) for g, d in zip(gt, det)]
    ovs = [overlap(g, d) for g, d in zip(gt, det)]
    n_gt = sum(f[3] for f in frames)
    v: List[float] = []
    for (g, d), (ig, idt, dc, _), ov in zip(zip(gt, det), frames, ovs):
        v += stats(g, d, ov, ig, idt, dc, False, 0.0)[4]
    thresholds = get_thresholds(np.array(v), n_gt)
    pr = np.zeros((len(thresholds), 4))
    for (g, d), (ig, idt, dc, _), ov in zip(zip(gt, det), frames, ovs):
        for k, t in enumerate(thresholds):
            tp, fp, fn, sim, _ = stats(g, d, ov, ig, idt, dc, True, t)
            pr[k] += (tp, fp, fn, sim)
    return thresholds, pr


def _crowded_scene(rng: np.random.Generator) -> Tuple[KittiObjects, KittiObjects]:
    types = ["Car", "Car", "Car", "Van", "Pedestrian", "Pedestrian", "Person_sitting", "Cyclist", "Truck",
             "DontCare"]
    n = int(rng.integers(0, 8))
    items = []
    for _ in range(n):
        t = types[rng.integers(len(types))]
        x1, y1 = rng.uniform(0, 300), rng.uniform(0, 100)
        items.append(obj(t, bbox=(x1, y1, x1 + rng.uniform(10, 120), y1 + rng.uniform(15, 90)),
                         loc=(rng.uniform(-3, 3), rng.uniform(1.4, 1.8), rng.uniform(10, 16)),
                         dims=tuple(rng.uniform([1.2, 0.5, 0.6], [2.0, 2.0, 4.5])), ry=rng.uniform(-3.2, 3.2),
                         alpha=rng.uniform(-3.2, 3.2), trunc=float(rng.choice([0.0, 0.2, 0.4, 0.8])),
                         occ=int(rng.integers(0, 4))))
    g = objects(items)
    dets, scores = [], []
    for it in items:  # jittered copies, sometimes duplicated
        for _ in range(int(rng.choice([0, 1, 1, 2]))):
            jit = dict(it)
            jit["type"] = str(rng.choice(["Car", "Pedestrian", "Cyclist"])) if rng.uniform() < 0.2 else \
                ("Car" if it["type"] in ("Van", "Truck", "DontCare") else it["type"])
            jit["bbox"] = tuple(np.asarray(it["bbox"]) + rng.normal(0, 6, 4))
            jit["loc"] = tuple(np.asarray(it["loc"]) + rng.normal(0, 0.3, 3))
            jit["ry"] = it["ry"] + rng.normal(0, 0.3)
            jit["alpha"] = it["alpha"] + rng.normal(0, 0.5)
            dets.append(jit)
            scores.append(round(float(rng.uniform()), 1))  # coarse scores: ties happen
    for _ in range(int(rng.integers(0, 3))):  # false positives, some small
        x1, y1 = rng.uniform(0, 300), rng.uniform(0, 100)
        dets.append(obj(str(rng.choice(["Car", "Pedestrian", "Cyclist", "Truck"])),
                        bbox=(x1, y1, x1 + rng.uniform(10, 100), y1 + rng.uniform(10, 80)),
                        loc=(rng.uniform(-3, 3), 1.6, rng.uniform(10, 16)), ry=rng.uniform(-3, 3)))
        scores.append(round(float(rng.uniform()), 1))
    return g, objects(dets, scores=scores)


@pytest.mark.parametrize("seed", [0, 1])
def test_vectorised_statistics_equal_a_literal_devkit_port(seed):
    rng = np.random.default_rng(seed)
    scenes = [_crowded_scene(rng) for _ in range(120)]
    gt, det = [s[0] for s in scenes], [s[1] for s in scenes]
    stack = stack_frames(gt, det)
    n_checked_complex = 0
    for cls in rules.CLASSES:
        for k in range(3):
            ig_gt, ig_det = rules.ignore_states(stack.gt_type, stack.gt_truncated, stack.gt_occluded,
                                                stack.gt_height, stack.det_type, stack.det_height, cls, k)
            for setting, metric in (("strict", "2d"), ("strict", "bev"), ("strict", "3d"), ("loose", "bev"),
                                    ("loose", "3d")):
                mo = rules.min_overlap(setting, metric, cls)
                got = class_pr_counts(stack, cls, setting, metric, ig_gt, ig_det, with_aos=True)
                thresholds, pr = _ref_eval_class(gt, det, cls, k, metric, mo, True)
                assert np.array_equal(got.thresholds, thresholds), (cls, k, setting, metric)
                assert got.tp.tolist() == pr[:, 0].astype(int).tolist(), (cls, k, setting, metric)
                assert got.fp.tolist() == pr[:, 1].astype(int).tolist(), (cls, k, setting, metric)
                assert got.fn.tolist() == pr[:, 2].astype(int).tolist(), (cls, k, setting, metric)
                assert np.allclose(got.similarity, pr[:, 3], atol=1e-9), (cls, k, setting, metric)
                n_checked_complex += len(thresholds)
    assert n_checked_complex > 100  # the scenes produce real PR curves
    e = stack.edges["2d"]
    strong = e.overlap > 0.5
    # crowded: some gt has several candidates and some detection several gts (the non-trivial components)
    assert np.bincount(e.gt[strong]).max() > 1 and np.bincount(e.det[strong]).max() > 1


# ---------------------------------------------------------------------------------------------
# files and CLI
# ---------------------------------------------------------------------------------------------
def _write_set(root: Path, n: int = 100) -> Tuple[Path, Path]:
    gt_dir, pred_dir = root / "gt", root / "pred"
    gt_dir.mkdir()
    pred_dir.mkdir()
    for i, g in enumerate(one_car_frames(n)):
        write_label(gt_dir / f"{i:06d}.txt", g)
        if i % 5:  # every 5th frame has no prediction file: no detections there
            write_label(pred_dir / f"{i:06d}.txt", g.with_score(0.5 + i / 1000))
    return gt_dir, pred_dir


def test_evaluate_folders_split_and_missing_predictions(tmp_path):
    gt_dir, pred_dir = _write_set(tmp_path)
    full = evaluate(gt_dir, pred_dir, missing_as_empty=True)
    assert 0 < full["strict"]["Car"]["2d"]["R40"][0] < 100  # 20 of 100 frames missed
    split = tmp_path / "val.txt"
    split.write_text("".join(f"{i:06d}\n" for i in range(100) if i % 5))
    only_predicted = evaluate(gt_dir, pred_dir, split=split)
    assert only_predicted["strict"]["Car"]["2d"]["R11"] == pytest.approx([100.0] * 3)


def test_missing_prediction_files_are_an_error_unless_missing_as_empty(tmp_path, capsys):
    # As the devkit: a lost result file must not quietly count as a frame where every car was missed.
    gt_dir, pred_dir = _write_set(tmp_path)
    with pytest.raises(KittiFileNotFoundError) as err:
        evaluate(gt_dir, pred_dir)
    assert str(err.value).startswith(f"{pred_dir / '000000.txt'}: ") and "20 of 100 frames" in str(err.value)
    args = ["--gt", str(gt_dir), "--pred", str(pred_dir), "--no-progress"]
    assert eval_cli.main(args) == 1
    out, err_text = capsys.readouterr()
    lines = err_text.strip().splitlines()
    assert out == "" and len(lines) == 1 and lines[0].startswith("rtm3d-eval: error:"), err_text
    assert "000000.txt" in lines[0] and "20 of 100" in lines[0] and "--missing-as-empty" in lines[0]
    assert eval_cli.main(args + ["--missing-as-empty"]) == 0
    assert "AP3D" in capsys.readouterr().out
    for p in pred_dir.iterdir():
        p.unlink()
    assert eval_cli.main(args) == 1
    assert "100 of 100" in capsys.readouterr().err


@pytest.mark.parametrize("field,value", [(15, "inf"), (8, "-inf"), (13, "Infinity"), (9, "nan")])
def test_non_finite_prediction_or_ground_truth_is_a_one_line_error(tmp_path, capsys, field, value):
    gt_dir, pred_dir = _write_set(tmp_path, n=5)
    for i in range(5):  # every frame predicted, so only the bad value can fail
        write_label(pred_dir / f"{i:06d}.txt", read_label(gt_dir / f"{i:06d}.txt").with_score(0.5))
    for path in [pred_dir / "000003.txt"] + ([gt_dir / "000002.txt"] if field < 15 else []):  # gt: no score
        good = path.read_text()
        parts = good.split()
        parts[field] = value
        path.write_text(" ".join(parts) + "\n")
        assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--no-progress"]) == 1
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and f"{path}:1: field {field + 1} " in lines[0] and "not finite" in lines[0], lines
        path.write_text(good)
    assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--no-progress"]) == 0


def test_cli_json_shape_and_exit_codes(tmp_path, capsys):
    gt_dir, pred_dir = _write_set(tmp_path)
    out = tmp_path / "res.json"
    assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--json", str(out), "--no-progress",
                          "--missing-as-empty"]) == 0
    assert "AP3D" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert set(data) == {"strict", "loose"}
    for setting, metrics in (("strict", {"2d", "aos", "bev", "3d"}), ("loose", {"bev", "3d"})):
        assert set(data[setting]) == {"Car", "Pedestrian", "Cyclist"}
        for cls in data[setting].values():
            assert set(cls) == metrics
            for m in cls.values():
                assert set(m) == {"R11", "R40"} and all(len(v) == 3 for v in m.values())
    assert data["strict"]["Car"]["2d"] == evaluate(gt_dir, pred_dir, missing_as_empty=True)["strict"]["Car"]["2d"]

    bad = pred_dir / "000001.txt"
    bad.write_text("Car 0 0 0 1 2 3\n")
    assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--no-progress", "--missing-as-empty"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}:1:" in err[0] and "fields" in err[0]
    bad.write_text("Car 0.00 0 0.00 100 100 200 180 1.5 1.6 3.9 0 1.6 10 0\n")  # no score
    assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--no-progress", "--missing-as-empty"]) == 1
    assert "score" in capsys.readouterr().err
    assert eval_cli.main(["--gt", str(tmp_path / "nope"), "--pred", str(pred_dir), "--no-progress"]) == 1
    assert "nope" in capsys.readouterr().err
    missing_split = tmp_path / "missing.txt"
    assert eval_cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--split", str(missing_split)]) == 1
    assert str(missing_split) in capsys.readouterr().err


def test_console_script_help_and_usage_errors():
    exe = Path(sys.executable).with_name("rtm3d-eval")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rtm3d_core.cli.eval"]
    done = subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--split" in done.stdout and "DontCare" in done.stdout
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--gt" in done.stderr
