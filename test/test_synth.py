"""Synthetic KITTI-format generator: determinism, layout, label consistency, occlusion, looks."""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Dict

import cv2
import numpy as np
import pytest

from rtm3d_core.core.geometry import (FRONT_FACE, box_keypoints, project_points, projected_box2d, rotation_y_to_alpha,
                                 wrap_angle)
from rtm3d_core.kitti import read_calib, read_label, read_split
from rtm3d_core.synth import (DIMENSION_STATS, KITTI_IMAGE_SIZE, frame_rng, generate_dataset, kitti_like_calib,
                              make_object, render_frame, sample_scene)
from rtm3d_core.synth.scene import bev_corners, footprints_overlap
from rtm3d_core.cli.synth import main as synth_main
from conftest import assert_one_line_usage_errors

SMALL = (621, 188)  # half KITTI size keeps the suite quick


def _digests(root: Path) -> Dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "ds"
    generate_dataset(root, frames=10, seed=7, val_fraction=0.3)
    return root


def test_layout_and_splits(dataset: Path) -> None:
    names = [f"{i:06d}" for i in range(10)]
    for sub, ext in (("image_2", "png"), ("image_3", "png"), ("calib", "txt"), ("label_2", "txt")):
        assert sorted(p.stem for p in (dataset / "training" / sub).glob(f"*.{ext}")) == names
    train, val = read_split(dataset / "ImageSets" / "train.txt"), read_split(dataset / "ImageSets" / "val.txt")
    assert len(val) == 3 and sorted(train + val) == names and not set(train) & set(val)
    image = cv2.imread(str(dataset / "training" / "image_2" / "000000.png"))
    assert image.shape == (KITTI_IMAGE_SIZE[1], KITTI_IMAGE_SIZE[0], 3)
    right = cv2.imread(str(dataset / "training" / "image_3" / "000000.png"))
    assert right.shape == image.shape and not np.array_equal(right, image)


def test_calib_is_kitti_like(dataset: Path) -> None:
    calib = read_calib(dataset / "training" / "calib" / "000000.txt")
    P2, P3 = calib.P2, calib.P3
    assert P2[0, 0] == pytest.approx(721.5377) and P2[0, 2] == pytest.approx(609.5593)
    assert P2[:, 3] == pytest.approx([44.85728, 0.2163791, 0.002745884])
    baseline = (P2[0, 3] - P3[0, 3]) / P2[0, 0]
    assert 0.50 < baseline < 0.58
    assert np.allclose(calib.R0_rect, np.eye(3), atol=0.02)


def test_same_seed_same_bytes_other_seed_differs(dataset: Path, tmp_path: Path) -> None:
    generate_dataset(tmp_path / "again", frames=10, seed=7, val_fraction=0.3)
    assert _digests(tmp_path / "again") == _digests(dataset)
    generate_dataset(tmp_path / "other", frames=3, seed=8)
    a, b = _digests(dataset), _digests(tmp_path / "other")
    assert a["training/image_2/000000.png"] != b["training/image_2/000000.png"]
    assert a["training/label_2/000001.txt"] != b["training/label_2/000001.txt"]


def test_frames_do_not_depend_on_frame_count(dataset: Path, tmp_path: Path) -> None:
    generate_dataset(tmp_path / "short", frames=4, seed=7)
    a, b = _digests(dataset), _digests(tmp_path / "short")
    for name in ("training/image_2/000003.png", "training/image_3/000003.png", "training/label_2/000003.txt"):
        assert a[name] == b[name]


def test_labels_describe_their_3d_boxes(dataset: Path) -> None:
    w, h = KITTI_IMAGE_SIZE
    total = 0
    for path in sorted((dataset / "training" / "label_2").glob("*.txt")):
        objs = read_label(path)
        calib = read_calib(dataset / "training" / "calib" / path.name)
        total += len(objs)
        if not len(objs):
            continue
        assert set(objs.type) <= {"Car", "Pedestrian", "Cyclist"}
        box = projected_box2d(calib.P2, objs.location, objs.dimensions, objs.rotation_y, (w, h))
        np.testing.assert_allclose(objs.bbox, box, atol=0.5)
        alpha = rotation_y_to_alpha(objs.rotation_y, objs.location)
        assert np.abs(wrap_angle(objs.alpha - alpha)).max() < 0.011
        assert ((objs.truncated >= 0) & (objs.truncated <= 1)).all()
        border = ((objs.bbox[:, 0] <= 0.0) | (objs.bbox[:, 1] <= 0.0)
                  | (objs.bbox[:, 2] >= w - 1.0) | (objs.bbox[:, 3] >= h - 1.0))
        assert not (objs.truncated > 0)[~border].any()
        assert set(objs.occluded.tolist()) <= {0, 1, 2}
        assert ((objs.location[:, 2] >= 4.0) & (objs.location[:, 2] <= 60.0)).all()
        assert ((objs.location[:, 1] > 1.45) & (objs.location[:, 1] < 1.85)).all()
    assert total > 10


def test_sampled_scenes_are_plausible() -> None:
    calib = kitti_like_calib()
    dims: Dict[str, list] = {k: [] for k in DIMENSION_STATS}
    counts = []
    for i in range(150):
        scene = sample_scene(frame_rng(99, i), calib.P2, KITTI_IMAGE_SIZE)
        counts.append(len(scene.objects))
        feet = [bev_corners(o.location, o.dimensions, o.rotation_y) for o in scene.objects]
        for a in range(len(feet)):
            for b in range(a + 1, len(feet)):
                assert not footprints_overlap(feet[a], feet[b])
        for o in scene.objects:
            dims[o.type].append(o.dimensions)
    assert min(counts) >= 0 and max(counts) <= 12 and np.mean(counts) > 3
    for type_, (mean, std) in DIMENSION_STATS.items():
        got = np.array(dims[type_])
        assert len(got) > 20, type_
        assert (np.abs(got.mean(axis=0) - mean) < 0.5 * np.array(std)).all(), (type_, got.mean(axis=0))


def test_occluded_object_gets_higher_occlusion_level() -> None:
    front = make_object("Car", (0.0, 1.65, 10.0), rotation_y=0.0)
    back = make_object("Car", (0.4, 1.65, 17.0), rotation_y=0.0)
    frame = render_frame(np.random.default_rng(0), SMALL, objects=[back, front])
    objs = frame.objects
    assert len(objs) == 2
    by_z = {round(float(z)): int(o) for z, o in zip(objs.location[:, 2], objs.occluded)}
    assert by_z[10] == 0 and by_z[17] >= 1


def test_invisible_objects_are_not_labelled() -> None:
    seen = make_object("Pedestrian", (5.0, 1.65, 12.0))
    outside = make_object("Car", (60.0, 1.65, 10.0))  # far outside the field of view
    behind = make_object("Car", (0.0, 1.65, -8.0))
    hidden = make_object("Pedestrian", (0.1, 1.65, 20.0))  # right behind a crossing car
    wall = make_object("Car", (0.0, 1.65, 7.0), dimensions=(2.4, 1.8, 5.0), rotation_y=0.0)  # a van
    frame = render_frame(np.random.default_rng(1), SMALL, objects=[seen, outside, behind, hidden, wall])
    assert sorted(frame.objects.location[:, 2].tolist()) == [7.0, 12.0]


def _face_mean(image: np.ndarray, P: np.ndarray, obj, face) -> np.ndarray:
    corners = box_keypoints(np.array(obj.location), np.array(obj.dimensions), obj.rotation_y)[0]
    uv, _ = project_points(P, corners[list(face)])
    mask = np.zeros(image.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8))  # stay off the anti-aliased border
    return image[mask > 0].reshape(-1, 3).mean(axis=0)


@pytest.mark.parametrize("type_", ["Car", "Pedestrian", "Cyclist"])
def test_front_face_looks_different_from_back(type_: str) -> None:
    calib = kitti_like_calib(SMALL)
    means = []
    for ry, face in ((np.pi / 2, FRONT_FACE), (-np.pi / 2, (3, 2, 6, 7))):  # facing the camera, then away
        obj = make_object(type_, (0.0, 1.65, 8.0), rotation_y=ry, rng=np.random.default_rng(5))
        frame = render_frame(np.random.default_rng(2), SMALL, objects=[obj])
        means.append(_face_mean(frame.image_left, calib.P2, obj, face))
    assert np.linalg.norm(means[0] - means[1]) > 25.0, means


def test_cli(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    assert synth_main([str(out), "--frames", "3", "--seed", "1", "--width", "320", "--height", "96", "--quiet"]) == 0
    assert cv2.imread(str(out / "training" / "image_2" / "000002.png")).shape == (96, 320, 3)
    assert len(read_split(out / "ImageSets" / "val.txt")) == 1
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # refuses to write over an existing dataset
        synth_main([str(out), "--frames", "2"])
    assert exc.value.code != 0
    assert synth_main([str(out), "--frames", "2", "--overwrite", "--quiet"]) == 0
    assert len(list((out / "training" / "label_2").iterdir())) == 2
    assert_one_line_usage_errors(synth_main, [str(tmp_path / "bad")],
                                 (["--frames", "0"], ["--frames", "2", "--val-fraction", "1.5"], ["--frames", "x"], []),
                                 capsys)
