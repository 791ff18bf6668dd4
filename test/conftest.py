"""Shared fixtures: the real KITTI sample (skipped where absent) and a KITTI-like camera."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# Keep the suite polite on small machines: tests are many and tiny, threads would only contend.
os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
KITTI_SAMPLE = Path(os.environ.get("RTM3D_KITTI_SAMPLE", REPO.parent / "shared" / "kitti_sample"))

# P2 of KITTI's frame 000000 (note the non-zero fourth column).
KITTI_P2 = np.array(
    [
        [7.070493e02, 0.0, 6.040814e02, 4.575831e01],
        [0.0, 7.070493e02, 1.805066e02, -3.454157e-01],
        [0.0, 0.0, 1.0, 4.981016e-03],
    ]
)


@pytest.fixture
def kitti_sample() -> Path:
    if not (KITTI_SAMPLE / "training" / "label_2").is_dir():
        pytest.skip(f"KITTI sample not found at {KITTI_SAMPLE}")
    return KITTI_SAMPLE


@pytest.fixture
def P2() -> np.ndarray:
    return KITTI_P2.copy()


def read_sample_frame(root: Path, frame: str):
    """(P2, image size (w, h), list of (type, fields ndarray)) of one sample frame, parsed minimally
    so the geometry tests do not depend on the KITTI IO module."""
    import cv2

    calib = {}
    for line in (root / "training" / "calib" / f"{frame}.txt").read_text().splitlines():
        if ":" in line:
            key, values = line.split(":", 1)
            calib[key] = np.array(values.split(), dtype=float)
    image = cv2.imread(str(root / "training" / "image_2" / f"{frame}.png"))
    objects = []
    for line in (root / "training" / "label_2" / f"{frame}.txt").read_text().splitlines():
        parts = line.split()
        if parts:
            objects.append((parts[0], np.array(parts[1:], dtype=float)))
    return calib["P2"].reshape(3, 4), (image.shape[1], image.shape[0]), objects


def tree_digest(root: Path) -> str:
    """SHA-256 of every file below ``root`` (path and bytes, in sorted order), the dataset marker
    (rtm3d_core.core.data_domain, newer than the digests the synth tests pin) aside."""
    import hashlib

    from rtm3d_core.core.data_domain import MARKER

    h = hashlib.sha256()
    for f in sorted(Path(root).rglob("*")):
        if f.is_file() and f.name != MARKER:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def assert_one_line_usage_errors(main, argv_prefix, bad_argvs, capsys) -> None:
    """Each of ``bad_argvs`` after ``argv_prefix`` makes ``main`` exit 2 with one line on stderr naming the error."""
    for bad in bad_argvs:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exc:
            main(list(argv_prefix) + list(bad))
        assert exc.value.code == 2, bad
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "error" in err, (bad, err)


def make_tiny_checkpoint(path: Path, input_size=(320, 96), head_width: int = 16, seed: int = 0) -> Path:
    """An untrained checkpoint small enough for CPU tests (ResNet-18, narrow heads)."""
    import torch

    from rtm3d_core.deploy.checkpoint import save_checkpoint
    from rtm3d_core.core.config import RTM3DConfig
    from rtm3d_core.core.encoding import DimensionStats
    from rtm3d_core.model.build import build_model

    torch.manual_seed(seed)
    cfg = RTM3DConfig()
    cfg.model.head_width = head_width
    cfg.model.input_size = tuple(input_size)
    save_checkpoint(path, build_model(cfg.model), cfg, DimensionStats.defaults(cfg.model.class_names))
    return Path(path)


#: The DDS test modules. Each gets its own block of ROS domain ids and the pid picks one inside it, so
#: the modules of one session never share a domain and two sessions on one host rarely do (Fast DDS
#: takes ids 0..232; 0, the default, is left to whoever else runs ROS here).
DDS_MODULES = ("node", "lifecycle", "live_path", "pipeline_parity", "play", "play_loop", "km3d", "odom",
               "tracking_bag")
_DOMAIN_BLOCK = 232 // len(DDS_MODULES)


def dds_domain(module: str) -> int:
    """The ROS domain id of DDS test module ``module`` (one of DDS_MODULES) in this session."""
    return 1 + DDS_MODULES.index(module) * _DOMAIN_BLOCK + os.getpid() % _DOMAIN_BLOCK


def ros_env(domain_id: int) -> dict:
    """The environment of a ROS process under test: its own domain, discovery on this host only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", OMP_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
    return env


def private_ros_context(domain_id: int):
    """A generator for a module-scoped fixture: an rclpy Context of its own on ``domain_id``, discovery
    limited to localhost, shut down and the environment restored afterwards."""
    import rclpy
    from rclpy.context import Context

    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY")}
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def context(request):
    """The DDS test module's private rclpy Context, on the module's ``DOMAIN_ID``."""
    yield from private_ros_context(request.module.DOMAIN_ID)


@pytest.fixture(scope="module")
def tiny_checkpoint(request, tmp_path_factory) -> Path:
    """An untrained checkpoint of the module's ``TINY_INPUT_SIZE`` (default 320x96), shared by its tests."""
    size = getattr(request.module, "TINY_INPUT_SIZE", (320, 96))
    return make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", size)
