"""KITTI IO: label / prediction lines, calib, splits; round trips, the sample frames, error messages."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.kitti import (KittiCalib, KittiFileNotFoundError, KittiFormatError, KittiObjects, format_label_line,
                              parse_label_line, read_calib, read_label, read_split, write_calib, write_label,
                              write_split)

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "kitti_sample" / "training"

CAR = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"


def need_sample() -> Path:
    if not SAMPLE.is_dir():
        pytest.skip(f"KITTI sample not found at {SAMPLE}")
    return SAMPLE


def some_objects(with_score: bool) -> KittiObjects:
    lines = [
        CAR,
        "Van 0.27 1 2.09 0.00 191.25 210.74 318.47 2.09 1.89 4.85 -10.16 1.84 12.57 1.42",
        "Person_sitting 0.00 2 -0.43 712.40 143.00 810.73 307.92 1.20 0.48 0.80 1.84 1.47 8.41 -0.22",
        "Tram 0.50 3 1.00 1.00 2.00 3.00 4.00 3.50 2.50 15.00 1.00 2.00 30.00 3.14",
        "Misc 0.00 0 -0.01 100.00 100.00 140.00 150.00 1.00 1.00 1.00 0.00 1.00 20.00 0.00",
        "Truck 0.00 0 1.20 300.00 150.00 400.00 250.00 3.20 2.60 10.10 -5.00 1.70 40.00 1.10",
        "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10",
    ]
    objs = KittiObjects.from_records([parse_label_line(line) for line in lines])
    return objs.with_score(np.array([0.9876543210123, 0.5, 1e-7, 0.25, 0.75, 1.0, 0.1])) if with_score else objs


# -- labels ------------------------------------------------------------------------------------
def test_parse_line_fields():
    rec = parse_label_line(CAR + " 0.875")
    assert rec.type == "Car" and rec.occluded == 0 and rec.truncated == 0.0
    assert rec.bbox == (587.01, 173.33, 614.12, 200.12)
    assert rec.dimensions == (1.65, 1.67, 3.64) and rec.location == (-0.65, 1.71, 46.70)
    assert rec.alpha == -1.58 and rec.rotation_y == -1.59 and rec.score == 0.875
    assert parse_label_line(CAR).score is None


@pytest.mark.parametrize("with_score", [False, True])
def test_label_round_trip_is_identical(tmp_path, with_score):
    objs = some_objects(with_score)
    path = tmp_path / "000007.txt"
    write_label(path, objs)
    back = read_label(path, require_score=with_score)
    assert back.equals(objs)
    assert back.type.tolist() == objs.type.tolist()
    if with_score:
        assert back.score.tolist() == objs.score.tolist()  # exact, not %.2f
    # writing what was read gives the same bytes again
    write_label(tmp_path / "again.txt", back)
    assert (tmp_path / "again.txt").read_text() == path.read_text()


def test_written_lines_use_kitti_formatting():
    line = format_label_line("Car", 0.0, 1, -1.5, [1, 2, 3, 4], [1.5, 1.6, 3.9], [0.123, 1.6, 20], 0.5, 0.3333)
    assert line == "Car 0.00 1 -1.50 1.00 2.00 3.00 4.00 1.50 1.60 3.90 0.12 1.60 20.00 0.50 0.3333"


def test_container_mask_index_concat_and_empty(tmp_path):
    objs = some_objects(True)
    cars = objs[objs.type == "Car"]
    assert len(cars) == 1 and cars.bbox.shape == (1, 4) and cars.score.shape == (1,)
    assert objs[[1, 2]].type.tolist() == ["Van", "Person_sitting"]
    assert objs[-1].type.tolist() == ["DontCare"] and objs[0].type.tolist() == ["Car"]
    both = KittiObjects.cat([objs, objs[:2]])
    assert len(both) == len(objs) + 2 and both.dimensions.shape == (len(objs) + 2, 3)
    assert KittiObjects.cat([objs, some_objects(False)]).score is None  # mixed: scores dropped
    empty_file = tmp_path / "empty.txt"
    empty_file.write_text("")
    none = read_label(empty_file)
    assert len(none) == 0 and none.bbox.shape == (0, 4) and none.location.shape == (0, 3)
    assert read_label(empty_file, require_score=True).score.shape == (0,)
    with pytest.raises(ValueError):
        KittiObjects(type=["Car"], truncated=[0], occluded=[0], alpha=[0], bbox=[[1, 2, 3]],
                     dimensions=[[1, 1, 1]], location=[[0, 0, 0]], rotation_y=[0])


def test_sample_frames_parse():
    root = need_sample()
    objs = [read_label(root / "label_2" / f"{i:06d}.txt") for i in range(3)]
    assert [len(o) for o in objs] == [1, 7, 2]
    assert objs[0].type.tolist() == ["Pedestrian"]
    assert objs[1].type.tolist() == ["Truck", "Car", "Cyclist"] + ["DontCare"] * 4
    assert objs[2].type.tolist() == ["Misc", "Car"]
    assert all(o.score is None for o in objs)
    dc = objs[1][objs[1].type == "DontCare"]
    assert np.all(dc.location == -1000) and np.all(dc.alpha == -10)
    ped = objs[0]
    assert ped.bbox[0].tolist() == [712.40, 143.00, 810.73, 307.92]
    assert ped.dimensions[0].tolist() == [1.89, 0.48, 1.20]


def test_label_errors_name_file_and_line(tmp_path):
    path = tmp_path / "label_2" / "000007.txt"
    path.parent.mkdir()
    path.write_text(CAR + "\n\n" + "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65\n")
    with pytest.raises(KittiFormatError) as err:
        read_label(path)
    assert str(err.value) == f"{path}:3: expected 15 or 16 fields, got 9"
    assert err.value.lineno == 3 and err.value.path == str(path)
    path.write_text(CAR.replace("587.01", "abc") + "\n")
    with pytest.raises(KittiFormatError, match=r"000007\.txt:1: field 5 \(bbox x1\) is not a number: 'abc'"):
        read_label(path)
    path.write_text(CAR + " 0.5\n" + CAR + "\n")
    with pytest.raises(KittiFormatError, match=r":2: 15 fields but earlier lines have 16"):
        read_label(path)
    path.write_text(CAR + "\n")
    with pytest.raises(KittiFormatError, match=r":1: expected 16 fields \(a prediction needs a score\)"):
        read_label(path, require_score=True)
    path.write_text(CAR.replace(" 0 -1.58", " 1.5 -1.58") + "\n")
    with pytest.raises(KittiFormatError, match="occluded"):
        read_label(path)


@pytest.mark.parametrize("text,column", [("inf", 9), ("-inf", 16), ("Infinity", 15), ("nan", 5), ("-NaN", 12)])
def test_non_finite_fields_are_rejected_naming_file_and_line(tmp_path, text, column):
    # float() parses these; an inf score ranks first and an inf size matches nothing, silently.
    parts = (CAR + " 0.5").split()
    parts[column - 1] = text
    path = tmp_path / "000003.txt"
    path.write_text(CAR + " 0.9\n" + " ".join(parts) + "\n")
    with pytest.raises(KittiFormatError) as err:
        read_label(path, require_score=True)
    assert str(err.value).startswith(f"{path}:2: field {column} (") and "\n" not in str(err.value)
    assert f"is not finite: {text!r}" in str(err.value) and err.value.lineno == 2


def test_missing_files_raise_with_the_path(tmp_path):
    missing = tmp_path / "label_2" / "000123.txt"
    for reader in (read_label, read_calib, read_split):
        with pytest.raises(KittiFileNotFoundError) as err:
            reader(missing)
        assert str(missing) in str(err.value)
        assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, KittiFormatError)


# -- calib -------------------------------------------------------------------------------------
def test_sample_calib_reads_and_round_trips(tmp_path):
    root = need_sample()
    calib = read_calib(root / "calib" / "000000.txt")
    assert calib.P2.shape == (3, 4) and calib.R0_rect.shape == (3, 3)
    assert calib.Tr_velo_to_cam.shape == (3, 4) and calib.Tr_imu_to_velo.shape == (3, 4)
    assert calib.P2[0, 0] == pytest.approx(707.0493) and calib.P2[0, 3] == pytest.approx(45.75831)
    assert np.allclose(calib.R0_rect @ calib.R0_rect.T, np.eye(3), atol=1e-4)  # a rotation
    write_calib(tmp_path / "c.txt", calib)
    back = read_calib(tmp_path / "c.txt")
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        assert np.array_equal(getattr(back, key), getattr(calib, key)), key


def test_calib_aliases_extras_and_errors(tmp_path):
    vals12 = " ".join(str(float(v)) for v in range(12))
    vals9 = " ".join(str(float(v)) for v in np.eye(3).ravel())
    text = "\n".join([f"P0: {vals12}", f"P1: {vals12}", f"P2: {vals12}", f"P3: {vals12}", f"R_rect: {vals9}",
                      f"Tr_velo_cam: {vals12}", "S_02: 1.0 2.0", ""])
    path = tmp_path / "raw.txt"
    path.write_text(text)
    calib = read_calib(path)
    assert np.array_equal(calib.R0_rect, np.eye(3)) and calib.Tr_velo_to_cam[2, 3] == 11.0
    assert calib.Tr_imu_to_velo is None and calib.extra["S_02"].tolist() == [1.0, 2.0]
    path.write_text(text.replace(f"P2: {vals12}", "P2: 1 2 3"))
    with pytest.raises(KittiFormatError, match=r"raw\.txt:3: P2: expected 12 values, got 3"):
        read_calib(path)
    path.write_text(text.replace(f"P2: {vals12}\n", ""))
    with pytest.raises(KittiFormatError, match="missing key.*P2"):
        read_calib(path)
    for bad in ("nan", "inf", "-Infinity"):  # would fail far downstream, about a 'shape'
        path.write_text(text.replace(f"P2: {vals12}", "P2: 7.0 0.0 " + bad + " " + " ".join(["1.0"] * 9)))
        with pytest.raises(KittiFormatError) as err:
            read_calib(path)
        assert str(err.value) == f"{path}:3: P2: value 3 of 12 is not finite ({float(bad)})"
    assert isinstance(KittiCalib(P0=np.zeros((3, 4)), P1=np.zeros((3, 4)), P2=np.zeros((3, 4)),
                                 P3=np.zeros((3, 4)), R0_rect=np.eye(3), Tr_velo_to_cam=np.zeros((3, 4))), KittiCalib)


# -- splits ------------------------------------------------------------------------------------
def test_split_round_trip_and_errors(tmp_path):
    path = tmp_path / "val.txt"
    write_split(path, ["000001", "7", "003768"])
    assert path.read_text() == "000001\n000007\n003768\n"
    assert read_split(path) == ["000001", "000007", "003768"]
    path.write_text("000001\n\n000x02\n")
    with pytest.raises(KittiFormatError, match=r"val\.txt:3: expected a numeric frame id, got '000x02'"):
        read_split(path)
