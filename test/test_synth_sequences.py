"""rtm3d-synth --sequences: coherent drives in KITTI's tracking layout (and the same frames as an object
root), the 17-column tracking labels, the poses, and the --frames mode left as it was."""
from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import pytest

from rtm3d_core.cli.synth import main as synth_main
from rtm3d_core.core.data_domain import MARKER
from rtm3d_core.kitti import (KittiFormatError, KittiObjects, KittiTracks, read_calib, read_label, read_split,
                              read_tracking_calib, read_tracking_label, truncation_level, write_tracking_calib,
                              write_tracking_label)
from rtm3d_core.synth import SyntheticCamera
from rtm3d_core.synth.drive import EGO_SPEED
from rtm3d_core.synth.sequences import drive_world, generate_sequences
from conftest import assert_one_line_usage_errors, tree_digest

SIZE = (414, 125)
SEED, SEQUENCES, FRAMES, FPS = 2, 2, 8, 10.0  # seed 2 shows lane and parked cars, walkers, cyclists and a crosser
ARGS = ["--sequences", str(SEQUENCES), "--sequence-frames", str(FRAMES), "--seed", str(SEED), "--width",
        str(SIZE[0]), "--height", str(SIZE[1]), "--val-fraction", "0.5", "--quiet"]
# sha256 over (relative path, bytes) of the files (marker aside) that `rtm3d-synth OUT --frames 3 --seed 5
# --width 414 --height 125 --pitch 1.5 --camera-height 1.5` wrote at commit 8bef6bb, before --sequences
# existed (computed with that commit's code, then hard-coded here): the --frames mode must keep writing them.
FRAMES_MODE_DIGEST = "0dfa7374283cf86b54dc6dbeb4363c898597f123d967ed5fb3c93e41f0afccb4"




@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("drives") / "out"
    assert synth_main([str(out)] + ARGS) == 0
    return out


def _poses(root: Path, sequence: int) -> np.ndarray:
    rows = np.loadtxt(root / "training" / "poses" / f"{sequence:04d}.txt", ndmin=2)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def _world_tracks(root: Path, sequence: int) -> Dict[int, List[Tuple[int, str, np.ndarray]]]:
    """Per track id: (frame, type, bottom centre in the world frame via the poses file)."""
    tracks = read_tracking_label(root / "training" / "label_02" / f"{sequence:04d}.txt")
    poses = _poses(root, sequence)
    out: Dict[int, List[Tuple[int, str, np.ndarray]]] = defaultdict(list)
    for frame, track, type_, loc in zip(tracks.frame, tracks.track_id, tracks.objects.type, tracks.objects.location):
        if track >= 0:
            out[int(track)].append((int(frame), str(type_), (poses[frame] @ np.append(loc, 1.0))[:3]))
    return out


def test_layout(drives: Path) -> None:
    training = drives / "training"
    for q in range(SEQUENCES):
        name = f"{q:04d}"
        for folder in ("image_02", "image_03"):
            names = sorted(p.name for p in (training / folder / name).iterdir())
            assert names == [f"{k:06d}.png" for k in range(FRAMES)]
        for folder in ("label_02", "calib", "poses"):
            assert (training / folder / f"{name}.txt").is_file()
    obj = drives / "object"
    ids = [f"{i:06d}" for i in range(SEQUENCES * FRAMES)]
    for folder, ext in (("image_2", "png"), ("image_3", "png"), ("calib", "txt"), ("label_2", "txt")):
        assert sorted(p.stem for p in (obj / "training" / folder).glob(f"*.{ext}")) == ids
    mapping = [line.split() for line in (obj / "frame_map.txt").read_text().splitlines()]
    assert mapping == [[f"{q * FRAMES + k:06d}", f"{q:04d}", f"{k:06d}"]
                       for q in range(SEQUENCES) for k in range(FRAMES)]
    train, val = read_split(obj / "ImageSets" / "train.txt"), read_split(obj / "ImageSets" / "val.txt")
    assert sorted(train + val) == read_split(obj / "ImageSets" / "trainval.txt") == ids
    assert {len(train), len(val)} == {FRAMES}  # one whole sequence each
    for object_id, sequence, frame in mapping:  # the object images are the tracking images, stored once
        a, b = obj / "training" / "image_2" / f"{object_id}.png", training / "image_02" / sequence / f"{frame}.png"
        assert a.read_bytes() == b.read_bytes()
        assert a.stat().st_ino == b.stat().st_ino
    assert (drives / MARKER).is_file() and (obj / MARKER).is_file()


def test_tracking_labels_parse_and_round_trip(drives: Path, tmp_path: Path) -> None:
    camera = SyntheticCamera.kitti(SIZE)
    for q in range(SEQUENCES):
        path = drives / "training" / "label_02" / f"{q:04d}.txt"
        assert all(len(line.split()) == 17 for line in path.read_text().splitlines())
        tracks = read_tracking_label(path)
        assert len(tracks) > 0 and sorted(set(tracks.frame.tolist())) == list(range(FRAMES))
        care = tracks.track_id >= 0
        assert set(tracks.objects.truncated[care].tolist()) <= {0, 1, 2}
        assert set(tracks.objects.occluded[care].tolist()) <= {0, 1, 2}
        assert (tracks.objects.type[~care] == "DontCare").all()
        write_tracking_label(tmp_path / "again.txt", tracks)
        assert (tmp_path / "again.txt").read_bytes() == path.read_bytes()
        calib_path = drives / "training" / "calib" / f"{q:04d}.txt"
        assert [line.split()[0] for line in calib_path.read_text().splitlines()] == [
            "P0:", "P1:", "P2:", "P3:", "R_rect", "Tr_velo_cam", "Tr_imu_velo"]
        calib = read_tracking_calib(calib_path)
        np.testing.assert_allclose(calib.P2, camera.calib().P2, rtol=1e-11)
        write_tracking_calib(tmp_path / "calib.txt", calib)
        assert (tmp_path / "calib.txt").read_bytes() == calib_path.read_bytes()


def test_tracking_label_format_by_hand(tmp_path: Path) -> None:
    objects = KittiObjects(type=["Car", "DontCare"], truncated=[1, -1], occluded=[2, -1], alpha=[0.25, -10.0],
                           bbox=[[1.5, 2.0, 30.25, 40.0], [5.0, 6.0, 7.0, 8.0]],
                           dimensions=[[1.5, 1.6, 3.9], [-1.0, -1.0, -1.0]],
                           location=[[1.0, 1.65, 20.0], [-1000.0, -1000.0, -1000.0]], rotation_y=[-1.5, -10.0],
                           score=[0.75, 0.125])
    tracks = KittiTracks([4, 4], [7, -1], objects)
    write_tracking_label(tmp_path / "t.txt", tracks)
    lines = (tmp_path / "t.txt").read_text().splitlines()
    assert lines[0] == ("4 7 Car 1 2 0.250000 1.500000 2.000000 30.250000 40.000000 1.500000 1.600000 3.900000 "
                        "1.000000 1.650000 20.000000 -1.500000 0.75")
    back = read_tracking_label(tmp_path / "t.txt")
    assert back.equals(tracks) and len(back.at_frame(4)) == 2 and len(back.at_frame(5)) == 0
    assert truncation_level(np.array([0.0, 0.049, 0.05, 0.49, 0.5, 1.0])).tolist() == [0, 0, 1, 1, 2, 2]
    for bad, what in (("0 1 Car 0 0 0 1 2 3 4 1 1 1 1 1 1", "expected 17 or 18 fields"),
                      ("0 1 Car 0.5 0 0 1 2 3 4 1 1 1 1 1 1 0", "field 4 (truncated)"),
                      ("0 -2 Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0", "field 2 (track_id)"),
                      ("0 1 Car 0 4 0 1 2 3 4 1 1 1 1 1 1 0", "field 5 (occluded)")):
        (tmp_path / "bad.txt").write_text(lines[1] + "\n" + bad + "\n")
        with pytest.raises(KittiFormatError, match=re.escape(f"bad.txt:2: {what}")):
            read_tracking_label(tmp_path / "bad.txt")


def test_same_seed_same_bytes(drives: Path, tmp_path: Path) -> None:
    generate_sequences(tmp_path / "again", SEQUENCES, FRAMES, SEED, FPS, 0.5, SyntheticCamera.kitti(SIZE))
    assert tree_digest(tmp_path / "again") == tree_digest(drives)
    generate_sequences(tmp_path / "other", 1, 2, SEED + 1, FPS, 0.5, SyntheticCamera.kitti(SIZE))
    assert (tmp_path / "other" / "training" / "label_02" / "0000.txt").read_bytes() != (
        drives / "training" / "label_02" / "0000.txt").read_bytes()


def test_a_short_drive_is_the_start_of_a_longer_one(drives: Path, tmp_path: Path) -> None:
    generate_sequences(tmp_path / "short", 1, 3, SEED, FPS, 0.5, SyntheticCamera.kitti(SIZE))
    for k in range(3):
        for folder in ("image_02", "image_03"):
            name = Path("training") / folder / "0000" / f"{k:06d}.png"
            assert (tmp_path / "short" / name).read_bytes() == (drives / name).read_bytes(), name
    short = (tmp_path / "short" / "training" / "label_02" / "0000.txt").read_text().splitlines()
    long = (drives / "training" / "label_02" / "0000.txt").read_text().splitlines()
    assert short == [line for line in long if int(line.split()[0]) < 3]
    assert (tmp_path / "short" / "training" / "poses" / "0000.txt").read_text().splitlines() == (
        drives / "training" / "poses" / "0000.txt").read_text().splitlines()[:3]


def test_ego_pose_advances_like_a_car(drives: Path) -> None:
    for q in range(SEQUENCES):
        poses = _poses(drives, q)
        assert len(poses) == FRAMES
        np.testing.assert_array_equal(poses[0], np.eye(4))
        for pose in poses:
            np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-8)
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert ((steps >= 0.5) & (steps <= 1.5)).all(), steps  # 5-15 m/s at 10 fps
        assert (np.diff(poses[:, 2, 3]) > 0).all()  # forward
        assert np.abs(poses[:, 1, 3]).max() < 0.1  # height: a few centimetres of suspension


def test_tracks_persist_and_move_at_their_class_speed(drives: Path) -> None:
    limits = {"Car": 20.0, "Pedestrian": 2.5, "Cyclist": 8.0}
    seen = defaultdict(list)
    parked_checked = 0
    for q in range(SEQUENCES):
        world = drive_world(SEED, q, FRAMES, FPS, SyntheticCamera.kitti(SIZE))
        parked = {a.track_id for a in world.agents if a.mode == "parked"}
        for track, rows in _world_tracks(drives, q).items():
            assert len({type_ for _, type_, _ in rows}) == 1  # one class per track id
            frames = [f for f, _, _ in rows]
            assert frames == sorted(set(frames))  # at most one row per frame
            for (f0, type_, p0), (f1, _, p1) in zip(rows, rows[1:]):
                speed = float(np.linalg.norm(p1 - p0)) * FPS / (f1 - f0)
                assert speed < limits[type_], (q, track, type_, speed)
                seen[type_].append(speed)
            if track in parked and len(rows) > 1:
                spread = np.ptp(np.array([p for _, _, p in rows]), axis=0)
                assert spread.max() < 0.05, (q, track, spread)  # labels rounded to 1 cm
                parked_checked += 1
    assert max(len(rows) for q in range(SEQUENCES) for rows in _world_tracks(drives, q).values()) == FRAMES
    assert parked_checked >= 1 and max(seen["Car"]) > 5.0, dict(seen)
    assert 0.5 < max(seen["Pedestrian"]) < 2.5 and 3.0 < max(seen["Cyclist"]) < 8.0, dict(seen)


def test_object_layout_holds_the_tracking_rows(drives: Path) -> None:
    obj = drives / "object"
    tracks = {q: read_tracking_label(drives / "training" / "label_02" / f"{q:04d}.txt") for q in range(SEQUENCES)}
    for line in (obj / "frame_map.txt").read_text().splitlines():
        object_id, sequence, frame = line.split()
        rows = tracks[int(sequence)].at_frame(int(frame)).objects
        labels = read_label(obj / "training" / "label_2" / f"{object_id}.txt")
        assert len(labels) == len(rows)
        assert (labels.type == rows.type).all() and (labels.occluded == rows.occluded).all()
        np.testing.assert_allclose(labels.bbox, rows.bbox, atol=0.0051)
        np.testing.assert_allclose(labels.alpha, rows.alpha, atol=0.0051)
        for name in ("dimensions", "location", "rotation_y"):  # rendered at 1 cm / 0.01 rad: both exact
            np.testing.assert_allclose(getattr(labels, name), getattr(rows, name), atol=1e-9)
        care = labels.type != "DontCare"
        share = labels.truncated[care]  # written to 2 decimals; the level came from the unrounded share
        assert (truncation_level(share - 0.005) <= rows.truncated[care]).all()
        assert (rows.truncated[care] <= truncation_level(share + 0.005)).all()
        calib = read_calib(obj / "training" / "calib" / f"{object_id}.txt")
        tracking = read_tracking_calib(drives / "training" / "calib" / f"{sequence}.txt")
        np.testing.assert_array_equal(calib.P2, tracking.P2)


def test_detect_and_eval_run_on_the_object_root(drives: Path, tmp_path: Path) -> None:
    from conftest import make_tiny_checkpoint
    from rtm3d_core.cli.detect import main as detect_main
    from rtm3d_core.cli.eval import main as eval_main

    checkpoint = make_tiny_checkpoint(tmp_path / "m.pt")
    obj, pred = drives / "object", tmp_path / "pred"
    assert detect_main(["--checkpoint", str(checkpoint), "--data", str(obj), "--split", "val", "--out", str(pred),
                        "--score-threshold", "0.0", "--quiet"]) == 0
    assert sorted(p.stem for p in pred.glob("*.txt")) == read_split(obj / "ImageSets" / "val.txt")
    assert eval_main(["--gt", str(obj / "training" / "label_2"), "--pred", str(pred), "--split",
                      str(obj / "ImageSets" / "val.txt"), "--json", str(tmp_path / "r.json")]) == 0


def test_nobody_drives_into_the_camera_and_the_ego_keeps_its_speed() -> None:
    camera = SyntheticCamera.kitti(SIZE)
    for q in range(3):
        world = drive_world(11, q, 150, FPS, camera)
        for _ in range(150):
            world.step(1.0 / FPS)
            assert EGO_SPEED[0] <= world.ego.speed <= EGO_SPEED[1]
            assert abs(world.ego.lateral - world.ego.lane_centre) < 0.8
            for agent in world.agents:  # not within 1 m of the ego's car (4.5 m long, camera 1.2 m ahead of its centre)
                along, across = agent.s - (world.ego.s - 1.2), agent.lateral - world.ego.lateral
                half_l, half_w = 0.5 * max(agent.dims[1:]), 0.5 * min(agent.dims[1:])
                assert abs(along) > 2.25 + half_l + 1.0 or abs(across) > 0.9 + half_w, (q, agent)
        assert world.next_id > len(world.agents)  # some road users left, new ones came


def test_frames_mode_writes_what_it_wrote_before(tmp_path: Path) -> None:
    out = tmp_path / "frames"
    assert synth_main([str(out), "--frames", "3", "--seed", "5", "--width", "414", "--height", "125", "--pitch",
                       "1.5", "--camera-height", "1.5", "--quiet"]) == 0
    assert tree_digest(out) == FRAMES_MODE_DIGEST


def test_cli_options_and_overwrite(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    common = ["--width", "320", "--height", "96", "--quiet"]
    assert synth_main([str(out), "--sequences", "1", "--sequence-frames", "2", "--fps", "5", "--hfov", "70"]
                      + common) == 0
    assert "1 sequences of 2 frames at 5 fps" in capsys.readouterr().out
    steps = np.linalg.norm(np.diff(_poses(out, 0)[:, :3, 3], axis=0), axis=1)
    assert ((steps >= 1.0) & (steps <= 3.0)).all()  # 5-15 m/s at 5 fps
    with pytest.raises(SystemExit) as exc:  # refuses to write over an existing dataset, of either mode
        synth_main([str(out), "--frames", "2"] + common)
    assert exc.value.code == 2
    assert synth_main([str(out), "--sequences", "1", "--sequence-frames", "3", "--overwrite"] + common) == 0
    assert len(list((out / "object" / "training" / "label_2").iterdir())) == 3
    assert_one_line_usage_errors(synth_main, [str(tmp_path / "bad")],
                                 (["--frames", "2", "--fps", "5"], ["--frames", "2", "--sequences", "1"],
                                  ["--sequences", "1", "--fps", "0"], ["--sequences", "0"]), capsys)
