"""Calibration: the sigmas measured on labelled frames are the errors the network really makes."""
import numpy as np
import pytest
import torch

from rtm3d_core.training.calibrate import Calibration, calibrate_checkpoint, match_objects, measure
from rtm3d_core.deploy.checkpoint import load_checkpoint
from rtm3d_core.core.config import RTM3DConfig
from rtm3d_core.training.data import KittiDataset
from rtm3d_core.training.oracle import oracle_outputs
from rtm3d_core.synth.dataset import generate_dataset
from conftest import make_tiny_checkpoint


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, frames=40, seed=31, val_fraction=0.0, image_size=(640, 192))
    return root


class NoisyOracle(torch.nn.Module):
    """A 'network' answering each frame with its perfect outputs plus noise of known size."""

    def __init__(self, targets, rng, keypoint_cells, log_depth):
        super().__init__()
        self.queue = []
        for t in targets:
            out = oracle_outputs(t)
            out["vertex_coords"] = out["vertex_coords"] + torch.from_numpy(
                rng.normal(0, keypoint_cells, out["vertex_coords"].shape).astype(np.float32))
            out["depth"] = out["depth"] + torch.from_numpy(
                rng.normal(0, log_depth, out["depth"].shape).astype(np.float32))
            self.queue.append(out)

    def forward(self, x):
        return self.queue.pop(0)


def test_measured_sigmas_match_the_injected_noise(synth):
    config = RTM3DConfig()
    config.model.input_size = (640, 192)
    config.decode.snap = False  # the noise is on the regressed keypoints; peaks would undo it
    dataset = KittiDataset(synth, None, config, train=False)
    targets = [dataset[i][1] for i in range(len(dataset))]
    model = NoisyOracle(targets, np.random.default_rng(0), keypoint_cells=0.5, log_depth=0.1)
    cal = measure(model, dataset, config, dataset.dim_stats, torch.device("cpu"), min_objects=20)
    car = config.model.class_names.index("Car")
    total_cars = sum(int((t["class_index"][t["mask"] > 0] == car).sum()) for t in targets)
    assert cal.counts[car] >= 0.9 * total_cars
    # 0.5 output cells = 2 network-input pixels per coordinate; log-depth noise 0.1
    assert cal.keypoint[car] == pytest.approx(2.0, rel=0.15)
    assert cal.log_depth[car] == pytest.approx(0.1, rel=0.2)
    # the vertices' noise does not depend on their confidence: every populated bin sees ~2 px
    assert np.median(cal.keypoint_by_confidence) == pytest.approx(2.0, rel=0.2)
    # the oracle's dimensions and yaw are exact: the sigmas sit on their floors
    assert cal.dimensions[car].max() < 0.02 and cal.yaw[car] < 0.02
    # Independent Gaussian noise of the measured size is what the energy assumes: its covariance
    # needs (almost) no scaling, unlike a real network's (1.7 for the demo model).
    assert 0.75 < cal.covariance_scale[car] < 1.35
    # rtm3d-synth moves its camera 4 cm from frame to frame and the ground under objects by 2 cm: the
    # per-image ground estimate gets both spreads and each class's weight, and is switched on
    assert 0.02 < cal.ground_image_sigma < 0.07 and 0.012 < cal.ground_object_sigma < 0.03
    assert cal.ground_free is not None and (cal.ground_free >= 0.01).all()
    solver = cal.apply(config.solver)
    assert solver.ground_from_image and len(solver.ground_free_sigma) == len(config.model.class_names)


def test_match_objects_is_one_to_one_by_class_and_radius():
    centers = np.array([[10.0, 10.0], [12.0, 10.0], [100.0, 100.0]])
    pairs = match_objects(centers, np.array([0, 0, 1]), np.array([0.9, 0.8, 0.7]),
                          np.array([[11.0, 10.0], [100.0, 101.0], [300.0, 300.0]]), np.array([0, 0, 1]),
                          radius=np.array([5.0, 5.0, 5.0]))
    # the best-scoring decoded object takes label 0; the second finds nothing else of its class
    # nearby; the third has the wrong class for label 1 and is too far from label 2
    assert pairs == [(0, 0)]


def test_calibrate_checkpoint_writes_sigmas_into_the_file(synth, tmp_path):
    ckpt = make_tiny_checkpoint(tmp_path / "tiny.pt", input_size=(640, 192))
    out = tmp_path / "calibrated.pt"
    cal = calibrate_checkpoint(ckpt, synth, split=None, out=out, frames=5, progress=False)
    assert isinstance(cal, Calibration)
    _, config, _, _ = load_checkpoint(out)
    assert "5 frames of" in config.solver.calibration
    assert len(config.solver.keypoint_sigma) == len(config.model.class_names)
    assert len(config.solver.dimension_sigma) == 3 * len(config.model.class_names)
    assert len(config.solver.covariance_scale) == len(config.model.class_names)
    # the source file is untouched
    assert load_checkpoint(ckpt)[1].solver.calibration == ""


def test_the_ground_term_is_dropped_for_a_class_it_makes_worse(synth, tmp_path):
    """Pedestrians relabelled 0.8 m above the road (and a 'network' that sees them there): the ground
    term pulls them down and misplaces them, so calibration lists them in ground_skip_classes; cars,
    which stand on the road, keep it (it helps them: the depth head is noisy)."""
    import shutil
    from dataclasses import replace
    from rtm3d_core.kitti import read_label, write_label

    root = tmp_path / "floating"
    shutil.copytree(synth, root)
    for path in (root / "training" / "label_2").glob("*.txt"):
        objects = read_label(path)
        location = objects.location.copy()
        location[objects.type == "Pedestrian", 1] -= 0.8
        write_label(path, replace(objects, location=location))
    config = RTM3DConfig()
    config.model.input_size = (640, 192)
    config.decode.snap = False
    dataset = KittiDataset(root, None, config, train=False)
    targets = [dataset[i][1] for i in range(len(dataset))]
    model = NoisyOracle(targets, np.random.default_rng(1), keypoint_cells=0.3, log_depth=0.15)
    cal = measure(model, dataset, config, dataset.dim_stats, torch.device("cpu"), min_objects=20)
    car, ped = (config.model.class_names.index(n) for n in ("Car", "Pedestrian"))
    assert cal.counts[ped] >= 20 and abs(cal.ground_height - 1.65) < 0.05
    assert ped in cal.ground_skip and car not in cal.ground_skip, cal.ground_hits
    assert cal.ground_hits[car, 0] > cal.ground_hits[car, 1]
    assert cal.apply(config.solver).ground_skip_classes == tuple(cal.ground_skip)
