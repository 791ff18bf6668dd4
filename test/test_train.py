"""Training end to end on a tiny synthetic set: the loss drops, checkpoints load, resume and DDP work."""
import csv
import re
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.deploy.checkpoint import load_checkpoint
from rtm3d_core.cli.train import main as train_main
from rtm3d_core.training.train import weights_digest
from rtm3d_core.inference.detector import Detector
from rtm3d_core.synth.dataset import generate_dataset
from rtm3d_core.core.training_camera import training_camera

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, frames=12, seed=5, val_fraction=0.25, image_size=(320, 96))
    return root


def _args(data, out, *extra):
    return ["--data", str(data), "--out", str(out), "--input-size", "320", "96", "--head-width", "16",
            "--batch-size", "4", "--workers", "0", "--quiet", "--lr", "1e-3", *extra]


@pytest.mark.slow
def test_short_training_lowers_loss_and_writes_loadable_checkpoint(tiny_synth, tmp_path, P2):
    out = tmp_path / "run"
    assert train_main(_args(tiny_synth, out, "--epochs", "6", "--val-every", "3")) == 0
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert len(rows) == 6
    first, last = float(rows[0]["loss/total"]), float(rows[-1]["loss/total"])
    assert last < 0.7 * first, (first, last)
    assert "val/loose_Car_bev_R40_mod" in rows[2] and (out / "curves.png").stat().st_size > 1000
    det = Detector.from_checkpoint(out / "last.pt")
    assert det.input_size == (320, 96)
    assert isinstance(det(np.zeros((96, 320, 3), np.uint8), P2), list)
    # resume continues at the next epoch with the optimiser state; a schedule given with it
    # (here a x0.1 step at epoch 6) replaces the saved one
    assert train_main(_args(tiny_synth, out, "--epochs", "7", "--lr-steps", "6", "--resume", str(out / "last.pt"))) == 0
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 8))
    assert float(rows[5]["lr"]) == pytest.approx(1e-3) and float(rows[6]["lr"]) == pytest.approx(1e-4)
    _, _, _, extra = load_checkpoint(out / "last.pt")
    assert extra["epoch"] == 6 and "optimizer" in extra
    # Both checkpoints record the training camera: KITTI's rig scaled to 320 px wide, input 320x96.
    for name in ("last.pt", "best.pt"):
        camera = training_camera(load_checkpoint(out / name)[3], (320, 96))
        assert not camera.assumed and camera.frames == 9
        assert camera.fx == pytest.approx(721.5377 * 320 / 1242, rel=1e-6)
        assert camera.camera_height == pytest.approx(1.65, abs=0.05)


def test_bad_data_root_is_one_line(tmp_path, capsys):
    assert train_main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ddp_two_cpu_processes_agree_on_weights(tiny_synth, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port()))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
           env["MASTER_PORT"], "-m", "rtm3d_core.cli.train",
           *_args(tiny_synth, out, "--epochs", "1", "--val-split", "none", "--max-steps", "2")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # Training compares the ranks' weights at the end (all_gather of a sha256) and logs the digest;
    # rank 0's checkpoint must be those very weights.
    found = re.search(r"the 2 ranks' weights agree \(sha256 ([0-9a-f]{64})\)", proc.stderr)
    assert found, proc.stderr[-3000:]
    assert weights_digest(load_checkpoint(out / "last.pt")[0]) == found.group(1)


def test_sigterm_mid_training_exits_in_one_line_and_last_pt_resumes(tiny_synth, tmp_path):
    # timeout / a scheduler / docker stop send SIGTERM: the run must end like Ctrl-C, with one
    # line and a last.pt (written atomically after each epoch) that --resume continues from.
    import signal
    import time

    out = tmp_path / "run"
    exe = Path(sys.executable).with_name("rtm3d-train")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rtm3d_core.cli.train"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd + _args(tiny_synth, out, "--epochs", "1000", "--val-split", "none"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    deadline = time.monotonic() + 240
    while not (out / "last.pt").is_file():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.3)  # into the next epoch
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    last_line = stderr.strip().splitlines()[-1]
    assert last_line.startswith("rtm3d-train: interrupted by SIGTERM; ") and \
        f"continue with --resume {out / 'last.pt'}" in last_line, last_line
    assert not list(out.glob(".rtm3d-ckpt-*")), list(out.iterdir())  # no temporary left behind
    _, _, _, extra = load_checkpoint(out / "last.pt")
    epochs = extra["epoch"] + 1
    assert f"holds {epochs} completed epoch(s)" in last_line and "optimizer" in extra
    assert train_main(_args(tiny_synth, out, "--epochs", str(epochs + 1), "--val-split", "none",
                            "--resume", str(out / "last.pt"))) == 0
    assert load_checkpoint(out / "last.pt")[3]["epoch"] == epochs


def test_checkpoints_record_the_data_domain_and_train_leaves_its_arguments_alone(tiny_synth, tmp_path):
    """rtm3d-synth marks its folders; every checkpoint says which data trained it (the node warns about
    a synthetic-only model); train() does not write into the caller's config or options."""
    import copy
    import shutil

    from rtm3d_core.core.config import RTM3DConfig
    from rtm3d_core.core.data_domain import MARKER
    from rtm3d_core.training.train import TrainOptions, train

    assert (tiny_synth / MARKER).is_file()
    out = tmp_path / "synthetic"
    assert train_main(_args(tiny_synth, out, "--epochs", "1", "--val-split", "none", "--max-steps", "1")) == 0
    assert load_checkpoint(out / "last.pt")[3]["data_domain"] == "synthetic"
    assert Detector.from_checkpoint(out / "last.pt").data_domain == "synthetic"

    unmarked = tmp_path / "unmarked"
    shutil.copytree(tiny_synth, unmarked)
    (unmarked / MARKER).unlink()
    config = RTM3DConfig()
    config.model.input_size, config.model.head_width = (320, 96), 16
    config.train.batch_size, config.train.num_workers, config.train.epochs = 4, 0, 1
    options = TrainOptions(data=unmarked, out=tmp_path / "custom", val_split=None, max_steps=1, progress=False)
    before_config, before_options = copy.deepcopy(config), copy.deepcopy(options)
    train(config, options)
    assert config == before_config and options == before_options
    assert load_checkpoint(tmp_path / "custom" / "last.pt")[3]["data_domain"] == "custom"
    kitti = tmp_path / "kitti"
    assert train_main(_args(unmarked, kitti, "--epochs", "1", "--val-split", "none", "--max-steps", "1",
                            "--data-domain", "kitti")) == 0
    assert load_checkpoint(kitti / "last.pt")[3]["data_domain"] == "kitti"
