"""The authors' released networks (KM3D / RTM3D++): their files load through every path, their
heads decode to what their code gives, and their network runs our decode and solver end to end.

The "official layout" model here is test/km3d_reference.py, written from their source independently
of rtm3d's model code; random weights stand in for the released files, which these machines cannot
download.
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from km3d_reference import OfficialRes18, faster_decode, official_file, randomised
from rtm3d_core.deploy import km3d
from rtm3d_core.deploy.checkpoint import CheckpointError, load_checkpoint, read_checkpoint
from rtm3d_core.core.config import DecodeConfig
from rtm3d_core.inference.decode import decode_objects
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.preprocess import centered_transform

BIN = Path(sys.executable).parent
OUT_KEYS = km3d.OFFICIAL_HEADS


@pytest.fixture(scope="module")
def reference() -> OfficialRes18:
    return randomised(OfficialRes18(), seed=3)


@pytest.fixture(scope="module")
def official(tmp_path_factory, reference) -> Path:
    return official_file(tmp_path_factory.mktemp("km3d") / "model_last.pth", reference, data_parallel=True,
                         optimizer=True)


def _their_outputs(model, x):
    with torch.no_grad():
        return model(x)[-1]


def test_every_head_equals_the_official_layout(official, reference):
    model, config, _, extra = load_checkpoint(official)
    assert (config.model.neck, config.model.head_layout, config.model.input_convention) == ("deconv", "km3d", "km3d")
    assert config.model.class_names == ("Car", "Pedestrian", "Cyclist") and config.model.head_width == 64
    assert not config.model.depth and "depth" not in model.head_names
    assert extra["data_domain"] == "kitti" and extra["imported_from"]["arch"] == "res_18"
    assert extra["imported_from"]["epoch"] == 70
    x = torch.randn(1, 3, 96, 320, generator=torch.Generator().manual_seed(0))
    theirs = _their_outputs(reference, x)
    with torch.no_grad():
        ours = model(x)
    assert set(ours) == set(OUT_KEYS.values())
    for name, mine in OUT_KEYS.items():
        assert ours[mine].shape == theirs[name].shape
        assert float((ours[mine] - theirs[name]).abs().max()) <= 1e-5, name


def test_without_module_prefix_and_bare_state_dict(tmp_path, reference):
    plain = official_file(tmp_path / "plain.pth", reference, data_parallel=False)
    bare = tmp_path / "bare.pth"
    torch.save(reference.state_dict(), bare)
    x = torch.randn(1, 3, 64, 64)
    theirs = _their_outputs(reference, x)["hps"]
    for path in (plain, bare):
        model = load_checkpoint(path)[0]
        with torch.no_grad():
            assert float((model(x)["vertex_coords"] - theirs).abs().max()) <= 1e-5


def test_round_trip_to_their_keys(reference):
    ours = km3d.convert_state_dict(reference.state_dict(), "res_18",
                                   load_state_shapes(km3d.km3d_config("res_18")), "mem")
    back = km3d.to_official_state_dict(ours, "res_18")
    assert set(back) == set(reference.state_dict())


def load_state_shapes(config):
    from rtm3d_core.model import build_model

    return build_model(config.model).state_dict()


def _one_line(path, *fragments):
    with pytest.raises(CheckpointError) as err:
        read_checkpoint(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_bad_official_files_are_one_line(tmp_path, reference):
    state = reference.state_dict()
    wrong = dict(state)
    wrong["hm.2.weight"] = torch.zeros(3, 32, 1, 1)
    torch.save({"epoch": 1, "state_dict": wrong}, tmp_path / "shape.pth")
    _one_line(tmp_path / "shape.pth", "hm.2.weight", "(3, 32, 1, 1)", "(3, 64, 1, 1)")
    extra = dict(state, **{"foo.weight": torch.zeros(1)})
    torch.save({"epoch": 1, "state_dict": extra}, tmp_path / "extra.pth")
    _one_line(tmp_path / "extra.pth", "foo.weight")
    missing = {k: v for k, v in state.items() if not k.startswith("rot.")}
    torch.save({"epoch": 1, "state_dict": missing}, tmp_path / "missing.pth")
    _one_line(tmp_path / "missing.pth", "rot.0.weight", "missing")
    nusc = dict(state)
    nusc["hm.2.weight"], nusc["hm.2.bias"] = torch.zeros(10, 64, 1, 1), torch.zeros(10)
    torch.save({"epoch": 1, "state_dict": nusc}, tmp_path / "ten.pth")
    _one_line(tmp_path / "ten.pth", "10 classes", "--classes")
    nan = dict(state)
    nan["layer2.0.conv1.weight"] = torch.full_like(state["layer2.0.conv1.weight"], float("nan"))
    torch.save({"epoch": 1, "state_dict": nan}, tmp_path / "nan.pth")
    with pytest.raises(CheckpointError, match="layer2.0.conv1.weight"):
        load_checkpoint(tmp_path / "nan.pth")
    deeper = dict(state, **{"layer1.2.conv1.weight": torch.zeros(64, 64, 3, 3)})
    torch.save({"epoch": 1, "state_dict": deeper}, tmp_path / "res34.pth")
    _one_line(tmp_path / "res34.pth", "deeper ResNet")


def _hand_made_maps(h=24, w=80):
    """Maps of the authors' layout with one object at cell (x=20, y=10), class Pedestrian."""
    out = {name: torch.zeros(1, ch, h, w) for name, ch in
           {"main_center": 3, "vertex_heatmap": 9, "vertex_coords": 18, "center_offset": 2, "vertex_offset": 2,
            "dimensions": 3, "orientation": 8, "box_size": 2, "box_score": 1}.items()}
    out["main_center"][:] = -10.0
    out["vertex_heatmap"][:] = -10.0
    out["main_center"][0, 1, 10, 20] = math.log(4.0)  # sigmoid = 0.8
    hps = torch.tensor([[-2.0, 3.0], [2.5, 3.0], [3.0, 2.0], [-1.5, 2.0],
                        [-2.0, -4.0], [2.5, -4.0], [3.0, -5.0], [-1.5, -5.0], [0.5, -0.5]])
    out["vertex_coords"][0, :, 10, 20] = hps.reshape(-1)
    out["center_offset"][0, :, 10, 20] = torch.tensor([0.3, 0.4])  # the 2D centre only: keypoints ignore it
    out["dimensions"][0, :, 10, 20] = torch.tensor([1.7, 0.6, 0.8])
    out["box_score"][0, 0, 10, 20] = math.log(3.0)  # sigmoid = 0.75
    return out, hps


def test_decode_semantics_on_hand_made_maps():
    fx, cx = 721.5377, 160.0
    P = np.array([[fx, 0, cx, 44.85728], [0, fx, 48.0, 0.2163791], [0, 0, 1, 0.002745884]])
    # A 320x96 image fills a 320x96 input exactly: the centred fit is the identity (s = 1, offset 0).
    t = centered_transform((320, 96), (320, 96))
    assert t.scale == 1.0 and np.allclose(t.offset, 0.0)
    cfg = DecodeConfig(snap=False, depth_score_scale=0.0)
    out, hps = _hand_made_maps()
    # bin 1 (rot[1] = 2 > rot[5] = 1): alpha = atan(0.5 / 0.8660) - pi/2 = pi/6 - pi/2 = -pi/3.
    out["orientation"][0, :, 10, 20] = torch.tensor([0.0, 2.0, 0.5, math.sqrt(3) / 2, 0.0, 1.0, 0.0, 1.0])
    objs = decode_objects(out, P, t, km3d.DimensionStats.defaults(km3d.KITTI_CLASSES), cfg, km3d.KITTI_CLASSES, "km3d")
    assert len(objs) == 1 and objs.class_index[0] == 1
    assert objs.score[0] == pytest.approx(0.8)
    # keypoints: their u_in = 4 (cell + hps), the identity fit: e.g. keypoint 0 at 4 * (20 - 2) = 72,
    # 4 * (10 + 3) = 52; keypoint 8 at 4 * 20.5 = 82, 4 * 9.5 = 38.
    expected = 4.0 * (np.array([20.0, 10.0]) + hps.numpy())
    np.testing.assert_allclose(objs.keypoints[0], expected, atol=1e-9)
    assert tuple(objs.keypoints[0, 8]) == pytest.approx((82.0, 38.0))
    np.testing.assert_allclose(objs.dimensions[0], [1.7, 0.6, 0.8], atol=1e-6)  # (h, w, l) metres, raw
    assert objs.depth is None
    # rotation_y = alpha + atan2(u_8 - cx, fx) = -pi/3 + atan2(82 - 160, 721.5377) = -1.047198 - 0.107684
    assert objs.yaw[0] == pytest.approx(-1.154882, abs=1e-6)
    assert objs.quality[0] == pytest.approx(0.75)
    # bin 1 with a negative cosine: their atan(sin / cos) gives -pi/6 (atan2 would give 5pi/6), so
    # alpha = -pi/6 - pi/2 = -2pi/3, not pi/3.
    out["orientation"][0, :, 10, 20] = torch.tensor([0.0, 2.0, 0.5, -math.sqrt(3) / 2, 0.0, 1.0, 0.0, 1.0])
    objs = decode_objects(out, P, t, km3d.DimensionStats.defaults(km3d.KITTI_CLASSES), cfg, km3d.KITTI_CLASSES, "km3d")
    assert objs.yaw[0] == pytest.approx(-2 * math.pi / 3 - 0.107684, abs=1e-6)
    # bin 2 (rot[1] = 0 < rot[5] = 1): alpha = atan(-0.5 / 0.8660) + pi/2 = -pi/6 + pi/2 = pi/3, so
    # ry = 1.047198 - 0.107684 = 0.939513.
    out["orientation"][0, :, 10, 20] = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 1.0, -0.5, math.sqrt(3) / 2])
    objs = decode_objects(out, P, t, km3d.DimensionStats.defaults(km3d.KITTI_CLASSES), cfg, km3d.KITTI_CLASSES, "km3d")
    assert objs.yaw[0] == pytest.approx(0.939513, abs=1e-6)
    # the score of a detection is the heatmap's times sigmoid(prob) (their faster output's score)
    from rtm3d_core.inference.decode import solve_objects

    dets = solve_objects(objs, P, t, km3d.KITTI_CLASSES, cfg)
    assert len(dets) == 1
    assert dets[0].score == pytest.approx(0.8 * 0.75) and dets[0].center_score == pytest.approx(0.8)


def _their_inverse(image_size, out_size):
    """Their trans_output_inv: output (u, v) -> image, centre of the map on the image centre,
    scale max(w, h) / out_w (get_affine_transform(c, s, 0, out_size, inv=1))."""
    w, h = image_size
    s = max(w, h) / out_size[0]
    return np.array([[s, 0, w / 2 - s * out_size[0] / 2], [0, s, h / 2 - s * out_size[1] / 2]])


def _priors_only_matches_official(detector, image, P):
    x, transform = detector.preprocess(image, P)
    with torch.no_grad():
        outputs = detector.runner(x)
    theirs_out = {k: outputs[v] for k, v in OUT_KEYS.items()}
    ref = faster_decode(theirs_out, 100, _their_inverse((image.shape[1], image.shape[0]), (320, 96)), P)
    cfg = DecodeConfig(center_threshold=0.4, snap=False, top_k=100, max_detections=100, depth_score_scale=0.0)
    objs = decode_objects(outputs, P, transform, detector.dim_stats, cfg, detector.class_names, "km3d")
    keep = ref["score"] >= 0.4
    assert objs is not None and len(objs) == int(keep.sum()) > 0
    kp = ref["keypoints"][keep]
    # equal scores (identical cells) may come in either order: pair rows of equal class and score
    pair = []
    for i in range(len(objs)):
        cand = np.nonzero((ref["class"][keep] == objs.class_index[i])
                          & (np.abs(ref["score"][keep] - objs.score[i]) < 1e-6))[0]
        assert len(cand), i
        pair.append(cand[np.argmin(np.abs(kp[cand] - objs.keypoints[i]).max((1, 2)))])
    take = np.flatnonzero(keep)[pair]
    np.testing.assert_array_equal(ref["class"][take], objs.class_index)
    np.testing.assert_allclose(ref["score"][take], objs.score, atol=1e-6)
    np.testing.assert_allclose(ref["keypoints"][take], objs.keypoints, atol=2e-3)
    np.testing.assert_allclose(np.maximum(ref["dimensions"][take], 0.05), objs.dimensions, atol=1e-5)
    dyaw = (ref["rotation_y"][take] - objs.yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dyaw).max() < 1e-5
    np.testing.assert_allclose(ref["quality"][take], objs.quality, atol=1e-6)
    # The same through the Detector as rtm3d-detect --priors-only --snap off runs it: every detection's
    # class, centre score and keypoints are one of their decode's rows.
    from dataclasses import replace

    from rtm3d_core.cli.detect import apply_ablation
    from rtm3d_core.inference.far_field import FarFieldConfig

    apply_ablation(detector.config, priors_only=True, snap=False)
    detector.far_field = FarFieldConfig(zoom=0)
    dets = detector.detect(image, P, replace(detector.config.decode, top_k=100, max_detections=100))[0]
    assert dets
    for d in dets:
        row = np.nonzero((np.abs(ref["score"] - d.center_score) < 1e-6)
                         & (np.array(detector.class_names)[ref["class"]] == d.class_name))[0]
        assert np.abs(ref["keypoints"][row] - d.keypoints).max((1, 2)).min() < 2e-3
    return len(objs)


def test_priors_only_equals_their_faster_decode_at_the_input_size(official):
    """An image of the input's own size: their centred fit is the identity, no border, no ties."""
    detector = Detector.from_file(official, backend="torch", precision="fp32", camera_normalization="off")
    rng = np.random.default_rng(1)
    image = rng.integers(0, 255, (384, 1280, 3), dtype=np.uint8)
    P = np.array([[743.6, 0, 628.0, 0], [0, 743.6, 177.0, 0], [0, 0, 1, 0]])
    assert _priors_only_matches_official(detector, image, P) > 0


def test_priors_only_equals_their_faster_decode_on_kitti(official, kitti_sample):
    """A real KITTI frame through their pre-processing (the warp, the black border, BGR)."""
    import cv2

    from rtm3d_core.kitti import read_calib

    detector = Detector.from_file(official, backend="torch", precision="fp32", camera_normalization="off")
    image = cv2.imread(str(kitti_sample / "training" / "image_2" / "000001.png"))
    P = read_calib(kitti_sample / "training" / "calib" / "000001.txt").P2
    assert _priors_only_matches_official(detector, image, P) > 0


def test_their_preprocessing(official):
    """BGR channels with the RGB-ordered constants, the centred warp, a black border."""
    import cv2

    detector = Detector.from_file(official, backend="torch", precision="fp32", camera_normalization="off")
    rng = np.random.default_rng(2)
    image = rng.integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    x, t = detector.preprocess(image, None)
    s = 1280 / 1242
    M = np.array([[s, 0, 640 - s * 621], [0, s, 192 - s * 187.5]])
    warped = cv2.warpAffine(image, M, (1280, 384), flags=cv2.INTER_LINEAR) / 255.0
    expected = (warped - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    np.testing.assert_allclose(x[0].permute(1, 2, 0).numpy(), expected, atol=2e-5)
    assert t.input_size == (1280, 384) and not t.whole_pixel


def test_import_cli_and_detect(official, tmp_path, kitti_sample):
    out = tmp_path / "km3d_res18.pt"
    run = subprocess.run([str(BIN / "rtm3d-import"), str(official), str(out), "--arch", "res_18"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "res_18" in run.stdout and out.is_file()
    data = read_checkpoint(out)
    assert data["extra"]["data_domain"] == "kitti" and "training_camera" in data["extra"]
    assert "optimizer" not in data["extra"]
    wrong = subprocess.run([str(BIN / "rtm3d-import"), str(official), str(tmp_path / "x.pt"), "--arch", "dla_34"],
                           capture_output=True, text=True)
    assert wrong.returncode != 0 and wrong.stderr.count("\n") == 1 and "res_18" in wrong.stderr
    detect = subprocess.run([str(BIN / "rtm3d-detect"), "--checkpoint", str(official), "--data", str(kitti_sample),
                             "--out", str(tmp_path / "pred"), "--precision", "fp32", "--far-field-zoom", "0"],
                            capture_output=True, text=True)
    assert detect.returncode == 0, detect.stderr
    assert len(list((tmp_path / "pred").rglob("*.txt"))) >= 3


@pytest.fixture(scope="module")
def synth_kitti(tmp_path_factory):
    from rtm3d_core.synth.dataset import generate_dataset

    root = tmp_path_factory.mktemp("synth_km3d")
    generate_dataset(root, frames=3, seed=5, val_fraction=0.0, image_size=(1242, 375))
    return root


def test_evaluation_data_is_prepared_as_the_detector_does(official, synth_kitti):
    """Calibration and the benchmarks read frames through KittiDataset: for their network it must
    make the input the Detector makes (their warp and channel order), and it refuses to train one."""
    import cv2

    from rtm3d_core.training.data import KittiDataset

    _, config, dim_stats, _ = load_checkpoint(official)
    x, _, meta = KittiDataset(synth_kitti, None, config, dim_stats, train=False)[0]
    detector = Detector.from_file(official, backend="torch", precision="fp32", camera_normalization="off")
    image = cv2.imread(str(synth_kitti / "training" / "image_2" / f"{meta.frame_id}.png"))
    expected, _ = detector.preprocess(image, None)
    assert float((x - expected[0].contiguous()).abs().max()) < 1e-5
    with pytest.raises(ValueError, match="not supported"):
        KittiDataset(synth_kitti, None, config, dim_stats, train=True)


def test_calibrate_their_file(official, synth_kitti, tmp_path):
    from rtm3d_core.training.calibrate import calibrate_checkpoint

    out = tmp_path / "calibrated.pt"
    calibrate_checkpoint(official, synth_kitti, split=None, out=out, frames=2, progress=False)
    data = read_checkpoint(out)
    assert "2 frames of" in data["config"]["solver"]["calibration"]
    assert data["extra"]["data_domain"] == "kitti" and data["config"]["model"]["head_layout"] == "km3d"
    assert load_checkpoint(out)[1].solver.ground_height > 0


def test_export_and_onnxruntime_from_their_file(official, tmp_path, reference):
    pytest.importorskip("onnxruntime")
    onnx_path = tmp_path / "km3d.onnx"
    run = subprocess.run([str(BIN / "rtm3d-export"), str(official), str(onnx_path)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    detector = Detector.from_file(onnx_path, camera_normalization="off")
    assert detector.backend == "onnxruntime" and "KM3D release (res_18" in detector.origin
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (384, 1280, 3), dtype=np.uint8)
    x, _ = detector.preprocess(image, None)
    outputs = detector.runner(x)
    theirs = _their_outputs(reference, x.contiguous())
    for name, mine in OUT_KEYS.items():
        assert float((torch.as_tensor(outputs[mine]) - theirs[name]).abs().max()) <= 1e-4, name


def test_bf16_within_its_usual_tolerance(official, reference):
    detector = Detector.from_file(official, precision="bf16", camera_normalization="off")
    x = torch.randn(1, 3, 96, 320, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        outputs = detector.runner(detector.precision.prepare_input(x))
    theirs = _their_outputs(reference, x)
    for name, mine in OUT_KEYS.items():
        scale = float(theirs[name].abs().max())
        assert float((outputs[mine].float() - theirs[name]).abs().max()) <= 0.05 * scale + 0.05, name


def test_replay_runs_their_file(official, synth_kitti, tmp_path):
    pytest.importorskip("rosbags")
    bag = tmp_path / "drive_bag"
    made = subprocess.run([str(BIN / "rtm3d-make-bag"), str(synth_kitti), "--out", str(bag)], capture_output=True,
                          text=True)
    assert made.returncode == 0, made.stderr
    pred = tmp_path / "pred"
    run = subprocess.run([str(BIN / "rtm3d-replay"), str(bag), "--out", str(tmp_path / "det_bag"), "--checkpoint",
                          str(official), "--precision", "fp32", "--kitti-out", str(pred), "--no-progress"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert len(list(pred.glob("*.txt"))) == 3
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "det_bag"]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    detection_topics = [t for t, m in types.items() if m == "vision_msgs/msg/Detection3DArray"]
    assert detection_topics and counts[detection_topics[0]] == 3


KEYS = Path(__file__).with_name("data") / "km3d_keys.json"


@pytest.mark.parametrize("arch", ["res_18", "dla_34"])
def test_their_exact_key_lists_load(arch, tmp_path):
    """The state_dict keys and shapes of their own networks (recorded by running their code, see the
    file's "source") load into ours key for key, with and without DataParallel's prefix."""
    import json

    spec = json.loads(KEYS.read_text())[arch]
    gen = torch.Generator().manual_seed(0)
    state = {("module." + k): (torch.zeros(shape, dtype=torch.long) if k.endswith("num_batches_tracked")
                               else torch.randn(shape, generator=gen) * 0.01) for k, shape in spec}
    path = tmp_path / f"{arch}.pth"
    torch.save({"epoch": 1, "state_dict": state}, path)
    model, config, _, extra = load_checkpoint(path)
    assert extra["imported_from"]["arch"] == arch
    assert config.model.head_width == (64 if arch == "res_18" else 256)
    back = km3d.to_official_state_dict(model.state_dict(), arch)
    theirs = {k for k, _ in spec if not k.startswith("base.fc.")}
    assert set(back) == theirs
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        out = model(x)
    assert out["main_center"].shape == (1, 3, 16, 24) and out["vertex_coords"].shape == (1, 18, 16, 24)
