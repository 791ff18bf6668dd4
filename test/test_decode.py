"""targets -> (perfect network output) -> decode -> solve gives the labelled boxes back."""
import numpy as np
import pytest
import torch

from conftest import read_sample_frame
from rtm3d_core.core.config import DecodeConfig, TargetConfig
from rtm3d_core.inference.decode import decode_image
from rtm3d_core.core.encoding import DimensionStats, input_to_output_coords
from rtm3d_core.core.geometry import wrap_angle
from rtm3d_core.training.oracle import oracle_outputs
from rtm3d_core.core.preprocess import InputTransform
from rtm3d_core.training.targets import ObjectLabels, build_targets

CLASSES = ("Car", "Pedestrian", "Cyclist")
INPUT = (1280, 384)


def _labels(objects):
    rows = [(CLASSES.index(k), v) for k, v in objects if k in CLASSES]
    return ObjectLabels(
        class_index=np.array([c for c, _ in rows]), dimensions=np.array([v[7:10] for _, v in rows]),
        location=np.array([v[10:13] for _, v in rows]), rotation_y=np.array([v[13] for _, v in rows]),
        box2d=np.array([v[3:7] for _, v in rows]),
    )


def _decode_truth(labels, P, size, stats, cfg=None, transform=None):
    transform = transform or InputTransform(1.0, size, INPUT)
    targets = build_targets(labels, transform.projection_to_input(P), INPUT, stats, TargetConfig(), len(CLASSES))
    return decode_image(oracle_outputs(targets), P, transform, CLASSES, stats, cfg)


def _match(dets, labels):
    """Pairs (detection, label index), nearest first."""
    assert len(dets) == len(labels)
    used = set()
    for i in range(len(labels)):
        j = min((j for j in range(len(dets)) if j not in used),
                key=lambda j: np.linalg.norm(dets[j].location - labels.location[i]))
        used.add(j)
        yield dets[j], i


@pytest.mark.parametrize("frame", ["000000", "000001", "000002"])
def test_perfect_outputs_recover_kitti_labels(kitti_sample, frame):
    P, size, objects = read_sample_frame(kitti_sample, frame)
    labels = _labels(objects)
    stats = DimensionStats.defaults(CLASSES)
    dets = _decode_truth(labels, P, size, stats)
    for det, i in _match(dets, labels):
        assert det.class_name == CLASSES[labels.class_index[i]]
        assert det.center_score > 0.99
        # the score is the centre's times the depth confidence exp(-sigma_z / 2 m)
        assert 0 < det.score <= det.center_score
        # Exact: one vertex-offset map per keypoint and mutual-nearest snapping.
        assert np.linalg.norm(det.location - labels.location[i]) < 1e-3
        assert np.abs(det.dimensions - labels.dimensions[i]).max() < 1e-3
        assert abs(wrap_angle(det.rotation_y - labels.rotation_y[i])) < 1e-3
        assert det.converged and np.isfinite(det.box2d).all()
        assert np.all(det.box2d >= 0) and det.box2d[2] <= size[0] - 1 and det.box2d[3] <= size[1] - 1
        # Exact keypoints: nothing left to reproject; a positive-definite (x, y, z, yaw) covariance.
        assert det.reprojection_rms < 1e-2
        assert det.covariance is not None and det.covariance.shape == (4, 4)
        assert (np.linalg.eigvalsh(det.covariance) > 0).all()


def test_perfect_outputs_recover_many_objects_and_resized_input(P2):
    rng = np.random.default_rng(0)
    n = 12
    z = rng.uniform(8, 45, n)
    loc = np.stack([np.linspace(-12, 12, n) * z / 45, np.full(n, 1.65), z], 1)
    dims = np.tile([1.53, 1.62, 3.89], (n, 1)) * rng.uniform(0.9, 1.1, (n, 3))
    labels = ObjectLabels(np.zeros(n, int), dims, loc, rng.uniform(-np.pi, np.pi, n))
    stats = DimensionStats.defaults(CLASSES)
    # A larger camera image (2484x750) is resized by 0.5 into the network input.
    big_P = np.diag([2.0, 2.0, 1.0]) @ P2
    big_P[:2, 2] += 0.5
    transform = InputTransform(0.5, (2484, 750), INPUT)
    dets = _decode_truth(labels, big_P, (2484, 750), stats, transform=transform)
    assert len(dets) >= n - 1  # two centres may share a cell in a crowded row
    errors = np.array([min(np.linalg.norm(d.location - loc[i]) for d in dets) for i in range(n)])
    # Exact but where two centres share a cell (one object's regressions overwrite the other's).
    assert np.median(errors) < 1e-3 and (errors < 0.01).mean() >= 0.9
    # 2D boxes come back in the big image's pixels, not the network input's
    boxes = np.array([d.box2d for d in dets])
    assert boxes[:, [2, 3]].max(0).tolist() <= [2483, 749] and boxes[:, 2].max() > 1280


def test_thresholds_and_empty_output():
    stats = DimensionStats.defaults(CLASSES)
    empty = {k: torch.full((1, c, 96, 320), -9.0) for k, c in
             [("main_center", 3), ("vertex_heatmap", 9), ("vertex_coords", 18), ("vertex_offset", 2),
              ("dimensions", 3), ("orientation", 8), ("depth", 1)]}
    P = np.array([[700.0, 0, 640, 0], [0, 700, 190, 0], [0, 0, 1, 0]])
    assert decode_image(empty, P, InputTransform(1.0, (1280, 384), INPUT), CLASSES, stats) == []
    # one peak at 0.5 passes the paper's 0.4 main-centre threshold, not a 0.6 one
    empty["main_center"][0, 0, 48, 160] = 0.0
    empty["depth"][0, 0] = np.log(20.0)
    one = decode_image(empty, P, InputTransform(1.0, (1280, 384), INPUT), CLASSES, stats)
    assert len(one) == 1 and abs(one[0].center_score - 0.5) < 1e-6 and 0 < one[0].score <= 0.5
    assert decode_image(empty, P, InputTransform(1.0, (1280, 384), INPUT), CLASSES, stats,
                        DecodeConfig(center_threshold=0.6)) == []




def test_perfect_outputs_recover_synthetic_scenes():
    from rtm3d_core.training.data import labels_to_objects
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    stats = DimensionStats.defaults(CLASSES)
    errors, found, total = [], 0, 0
    for k in range(6):
        _, _, objects, calib = render_frame(frame_rng(77, k))
        labels = labels_to_objects(objects, CLASSES)
        if len(labels) == 0:
            continue
        dets = _decode_truth(labels, calib.P2, (1242, 375), stats)
        total += len(labels)
        found += len(dets)
        for i in range(len(labels)):
            errors.append(min((np.linalg.norm(d.location - labels.location[i]) for d in dets), default=np.inf))
    errors = np.array(errors)
    assert total > 10 and found >= 0.9 * total
    # exact but for objects whose centres share an output cell
    assert np.median(errors) < 1e-3 and (errors < 0.01).mean() > 0.9


def _unique_center_errors(size, snap, per_keypoint=True, frames=40, seed=4242):
    """Location errors of synthetic objects decoded from perfect outputs at network input ``size``.

    Objects whose main centre shares an output cell with another object's are left out (returned
    as a count): one cell holds one object's regressions, a limit of the CenterNet representation
    at that resolution, not of keypoint grouping."""
    from rtm3d_core.training.data import labels_to_objects, _transform_boxes
    from rtm3d_core.core.preprocess import fit_transform
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    stats = DimensionStats.defaults(CLASSES)
    errors, collided = [], 0
    for k in range(frames):
        _, _, objects, calib = render_frame(frame_rng(seed, k))
        labels = labels_to_objects(objects, CLASSES)
        if len(labels) == 0:
            continue
        t = fit_transform((1242, 375), size)
        lab = ObjectLabels(labels.class_index, labels.dimensions, labels.location, labels.rotation_y,
                           _transform_boxes(labels.box2d, t.matrix(), size))
        targets = build_targets(lab, t.projection_to_input(calib.P2), size, stats, TargetConfig(), len(CLASSES))
        cells = targets["indices"][targets["mask"] > 0]
        b = lab.box2d
        center = input_to_output_coords(np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], 1))
        label_cells = (np.floor(center + 0.5) @ [1, size[0] // 4]).astype(np.int64)
        values, counts = np.unique(cells, return_counts=True)
        shared = set(values[counts > 1].tolist())
        dets = decode_image(oracle_outputs(targets, per_keypoint), calib.P2, t, CLASSES, stats, DecodeConfig(snap=snap))
        for i, cell in enumerate(label_cells):
            if cell not in set(cells.tolist()):
                continue  # no target (centre outside the map, too close): nothing to decode
            if cell in shared:
                collided += 1
                continue
            errors.append(min((np.linalg.norm(d.location - labels.location[i]) for d in dets), default=np.inf))
    return np.array(errors), collided


@pytest.mark.parametrize("size", [(640, 192), (1280, 384)])
@pytest.mark.parametrize("snap", [False, True], ids=["no-snap", "snap"])
def test_perfect_outputs_group_keypoints_exactly(size, snap):
    errors, collided = _unique_center_errors(size, snap)
    assert len(errors) > 150 and collided < 0.05 * len(errors)
    assert (errors < 0.01).mean() >= 0.99, np.sort(errors)[-5:]
    assert errors.max() < 0.10, np.sort(errors)[-5:]


def test_shared_vertex_offset_is_what_breaks_snapping():
    """The paper's single 2-channel offset map: keypoints sharing a cell read each other's offset."""
    errors, _ = _unique_center_errors((640, 192), snap=True, per_keypoint=False, frames=15)
    assert (errors > 0.01).mean() > 0.2


@pytest.mark.parametrize("kernel", [1, 3, 5])
def test_window_max_is_max_pool(kernel):
    """Peak finding runs in OpenCV for speed; it must be exactly torch's max-pool NMS."""
    import torch.nn.functional as F

    from rtm3d_core.inference.decode import _window_max

    heat = np.random.default_rng(kernel).random((9, 13, 21)).astype(np.float32)
    heat[0, 4:7, 4:7] = 0.5  # a plateau: every cell of it is a maximum, as with max_pool2d
    ref = F.max_pool2d(torch.from_numpy(heat)[None], kernel, stride=1, padding=kernel // 2)[0].numpy()
    np.testing.assert_array_equal(_window_max(heat, kernel), ref)


@pytest.mark.parametrize("kernel", [3, 5])
@pytest.mark.parametrize("threshold", [0.0, 0.1, 0.4, 0.9, 0.99995])
def test_peaks_above_match_max_pool_nms_then_topk_then_threshold(threshold, kernel):
    """What decoding did in torch (sigmoid, clamp, 3x3 max-pool NMS, top-K, threshold), found in logit
    space on the few peaks only: the same cells and scores."""
    import torch.nn.functional as F

    from rtm3d_core.inference.decode import _HEATMAP_EPS, _peaks_above

    logits = np.random.default_rng(7).normal(0.0, 3.0, (3, 24, 40)).astype(np.float32)
    logits[1, 5:8, 5:8] = 12.0  # saturated: clamps to a plateau of peaks, as the probabilities did
    heat = torch.sigmoid(torch.from_numpy(logits)).clamp(_HEATMAP_EPS, 1 - _HEATMAP_EPS)
    peaks = heat * (F.max_pool2d(heat[None], kernel, 1, kernel // 2)[0] == heat)
    top, flat = torch.topk(peaks.reshape(-1), 100)
    keep = top >= threshold
    ref = {(int(f) // (24 * 40), int(f) % (24 * 40) // 40, int(f) % 40): float(v)
           for f, v in zip(flat[keep], top[keep]) if v > 0}
    c, y, x, score = _peaks_above(logits, kernel, threshold)
    got = {(int(a), int(b), int(d)): float(v) for a, b, d, v in zip(c[:100], y[:100], x[:100], score[:100])}
    assert np.all(np.diff(score) <= 0)  # best first
    if threshold > 0:
        assert got.keys() == ref.keys()
        for key, value in ref.items():
            assert got[key] == pytest.approx(value, rel=1e-5)
    else:  # top-K cuts among equal scores may differ; the best 50 must agree
        assert sorted(ref.values(), reverse=True)[:50] == pytest.approx(sorted(got.values(), reverse=True)[:50],
                                                                         rel=1e-5)
