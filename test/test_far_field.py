"""The far-field pass: its view, the merge of the two passes, and what it does for the demo model."""
from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.core.config import ConfigError, SolverConfig
from rtm3d_core.core.detection import Detection
from rtm3d_core.inference.far_field import (FarFieldConfig, far_field_solver, far_field_transform, merge_far_field,
                                  needs_far_field, view_box)
from rtm3d_core.solver.ground import GroundEstimate
from rtm3d_core.core.preprocess import fit_transform, normalized_transform

P = np.array([[721.5, 0.0, 609.6, 44.9], [0.0, 721.5, 172.9, 0.2], [0.0, 0.0, 1.0, 0.003]])
DEMO = Path(__file__).resolve().parents[1] / "models" / "rtm3d_demo.pt"


@pytest.mark.parametrize("base", [fit_transform((1242, 375), (640, 192)),
                                  normalized_transform((1920, 1080), 1100.0, (950.0, 530.0), 369.4, (640, 192),
                                                       (1280, 384), training_principal_row=88.6)],
                         ids=["kitti", "other camera"])
def test_the_zoomed_view_keeps_the_principal_point_and_doubles_the_focal_length(base):
    zoomed = far_field_transform(base, P[:2, 2] if base.original_size[0] == 1242 else (950.0, 530.0), 2.0)
    assert zoomed.input_size == base.input_size and zoomed.scale == pytest.approx(2 * base.scale)
    pp = np.array([609.6, 172.9]) if base.original_size[0] == 1242 else np.array([950.0, 530.0])
    # the principal point lands on the same input pixel (to the rounding of the crop)
    a = base.matrix() @ np.r_[pp, 1.0]
    b = zoomed.matrix() @ np.r_[pp, 1.0]
    assert np.abs(a[:2] - b[:2]).max() <= 0.5
    # the view is the central half of the first pass's, in both directions
    v1, v2 = view_box(base), view_box(zoomed)
    assert (v2[2] - v2[0]) == pytest.approx((v1[2] - v1[0]) / 2, rel=1e-6)
    assert (v2[3] - v2[1]) == pytest.approx((v1[3] - v1[1]) / 2, rel=1e-6)
    assert v1[0] < v2[0] < pp[0] < v2[2] < v1[2] and v1[1] < v2[1] < pp[1] < v2[3] < v1[3]


def _det(cls, box, z, score=0.8):
    return Detection(class_name=cls, score=score, box2d=np.array(box, float), location=np.array([0.0, 1.65, z]),
                     dimensions=np.array([1.7, 0.6, 0.8]), rotation_y=0.0, alpha=0.0)


VIEW = np.array([300.0, 90.0, 920.0, 280.0])


def test_merge_replaces_far_objects_seen_twice_and_adds_only_far_new_ones():
    cfg = FarFieldConfig(min_depth=25.0)
    near = [_det("Pedestrian", [400, 150, 410, 180], 31.0),  # far, in view: replaced
            _det("Pedestrian", [500, 150, 510, 180], 33.0),  # far, in view, the zoomed pass missed it: kept
            _det("Car", [600, 150, 640, 180], 12.0),         # near: the first pass's
            _det("Cyclist", [100, 150, 120, 180], 40.0)]     # far but outside the view: kept
    far = [_det("Pedestrian", [401, 150, 411, 181], 30.2),   # the zoomed twin of near[0]
           _det("Car", [601, 150, 641, 180], 12.5),          # a near object seen again: not used
           _det("Cyclist", [700, 150, 712, 175], 45.0),      # new and far: added
           _det("Cyclist", [800, 150, 812, 175], 20.0),      # new but near: not added
           _det("Pedestrian", [302, 150, 312, 180], 35.0)]   # touches the view's edge: not used
    out = merge_far_field(near, far, VIEW, cfg)
    assert [d.location[2] for d in out] == [30.2, 33.0, 12.0, 40.0, 45.0]
    # another class never matches: both are kept
    twin = merge_far_field([_det("Cyclist", [400, 150, 410, 180], 31.0)], far[:1], VIEW, cfg)
    assert [(d.class_name, d.location[2]) for d in twin] == [("Cyclist", 31.0), ("Pedestrian", 30.2)]


def test_merge_never_duplicates_a_kept_first_pass_detection():
    cfg = FarFieldConfig(min_depth=25.0)
    near = [_det("Pedestrian", [400, 150, 410, 180], 24.0)]  # just short of min_depth: kept
    far = [_det("Pedestrian", [400, 150, 410, 180], 26.0)]   # the same object just beyond: not added
    assert [d.location[2] for d in merge_far_field(near, far, VIEW, cfg)] == [24.0]


def test_the_second_pass_runs_only_for_a_far_candidate_in_view():
    cfg = FarFieldConfig(min_depth=25.0, classes=("Pedestrian",))
    assert needs_far_field([_det("Pedestrian", [400, 150, 410, 180], 21.0)], VIEW, cfg)  # 0.8 x 25 m
    assert not needs_far_field([_det("Pedestrian", [400, 150, 410, 180], 15.0)], VIEW, cfg)
    assert not needs_far_field([_det("Car", [400, 150, 440, 180], 40.0)], VIEW, cfg)
    assert not needs_far_field([_det("Pedestrian", [10, 150, 20, 180], 40.0)], VIEW, cfg)
    assert not needs_far_field([_det("Pedestrian", [400, 150, 410, 180], 40.0)], VIEW, FarFieldConfig(zoom=0))


def test_config_and_solver_settings():
    with pytest.raises(ConfigError, match="zoom"):
        FarFieldConfig(zoom=9.0)
    with pytest.raises(ConfigError, match="min_depth"):
        FarFieldConfig(min_depth=-1.0)
    assert not FarFieldConfig(zoom=1.0).enabled and "off" in FarFieldConfig(zoom=0).describe()
    s = SolverConfig(ground_height=1.65, ground_sigma=0.044, ground_image_sigma=0.04, ground_object_sigma=0.02,
                     ground_free_sigma=(0.05,) * 3)
    g = GroundEstimate(1.70, 0.015, 6)
    f = far_field_solver(s, g)
    assert not f.ground_from_image and f.ground_height == 1.70 and f.ground_sigma == pytest.approx(0.025)
    assert far_field_solver(s, None) is s


@pytest.mark.skipif(not DEMO.is_file(), reason="models/rtm3d_demo.pt is not in this checkout")
def test_the_far_field_pass_places_far_objects_better_with_the_demo_model():
    """20 unseen synthetic frames: the objects beyond 25 m are closer to their labels with the pass."""
    from rtm3d_core.inference.detector import Detector
    from rtm3d_core.evaluation.rotated_iou import image_box_iou
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    detector = Detector.from_checkpoint(DEMO, precision="fp32")
    errors = {True: [], False: []}
    ran = 0
    for k in range(20):
        frame = render_frame(frame_rng(9393, k))
        labels = frame.objects[np.isin(frame.objects.type, ["Car", "Pedestrian", "Cyclist"])]
        for on in (True, False):
            detector.far_field = FarFieldConfig() if on else FarFieldConfig(zoom=0)
            dets, timing = detector.detect(frame.image_left, frame.calib.P2)
            ran += on and timing["far_field"] > 0
            if not dets or not len(labels):
                continue
            iou = image_box_iou(labels.bbox, np.array([d.box2d for d in dets]))
            for j in np.flatnonzero(labels.location[:, 2] > 25):
                i = int(np.argmax(iou[j]))
                if iou[j, i] > 0.5 and dets[i].class_name == labels.type[j]:
                    errors[on].append(np.linalg.norm(dets[i].location[[0, 2]] - labels.location[j, [0, 2]]))
    assert ran >= 10 and len(errors[True]) >= 20
    assert np.median(errors[True]) < np.median(errors[False]), (np.median(errors[True]), np.median(errors[False]))
