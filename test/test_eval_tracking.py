"""The tracking evaluator (rtm3d_core.evaluation.tracking, rtm3d-eval-tracking): HOTA, CLEAR MOT and IDF1
on hand-made sequences whose figures follow from the definitions, KITTI's filtering rules, the
ground-plane similarity and its depth limit, TrackEval's figures on a stored case, the command line,
and the KITTI tracking results writer."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.cli import eval_tracking as cli
from rtm3d_core.core.detection import Detection
from rtm3d_core.evaluation.tracking import (ALPHAS, GroundCentreSimilarity, KittiTrackingRules, SequencePair,
                                            TrackingEvalConfig, evaluate_pairs, evaluate_tracking, format_table,
                                            ground_centre_similarity)
from rtm3d_core.kitti.labels import KittiObjects
from rtm3d_core.kitti.tracking import (KittiTracks, read_tracking_results, write_tracking_label,
                                       write_tracking_results)
from rtm3d_core.tracking import Track

CASE = Path(__file__).parent / "data" / "tracking_eval"
CAR = (1.5, 1.6, 3.9)


def tracks(rows, score=None):
    """KittiTracks from (frame, id, type, bbox, z[, truncated, occluded[, x]]) rows; location (x, 1.6, z)."""
    if not rows:
        return KittiTracks(np.zeros(0), np.zeros(0), KittiObjects.empty(with_score=score is not None))
    full = [tuple(r) + (0, 0, 0.0)[len(r) - 5:] for r in rows]
    n = len(full)
    objects = KittiObjects(type=[r[2] for r in full], truncated=[r[5] for r in full], occluded=[r[6] for r in full],
                           alpha=np.zeros(n), bbox=[r[3] for r in full], dimensions=np.tile(CAR, (n, 1)),
                           location=[(r[7], 1.6, r[4]) for r in full], rotation_y=np.zeros(n),
                           score=None if score is None else np.full(n, score))
    return KittiTracks([r[0] for r in full], [r[1] for r in full], objects)


def box(x, y=100.0, w=60.0, h=40.0):
    return (x, y, x + w, y + h)


def car_track(track_id, x0, frames, z=20.0, cls="Car"):
    """A box moving 5 px per frame over ``frames``."""
    return [(t, track_id, cls, box(x0 + 5 * t), z) for t in frames]


def score(gt_rows, pred_rows, **config):
    pair = SequencePair("0000", tracks(gt_rows), tracks(pred_rows, score=0.9))
    return evaluate_pairs([pair], TrackingEvalConfig(**config))


def test_alphas_are_0_05_to_0_95():
    assert len(ALPHAS) == 19 and ALPHAS[0] == pytest.approx(0.05) and ALPHAS[-1] == pytest.approx(0.95)


def test_perfect_tracks_score_100():
    gt = car_track(1, 100, range(10)) + car_track(2, 400, range(3, 10))
    f = score(gt, gt).figures("Car")
    for key in ("HOTA", "DetA", "AssA", "LocA", "MOTA", "MOTP", "IDF1", "IDP", "IDR"):
        assert f[key] == pytest.approx(1.0), key
    assert (f["IDSW"], f["FP"], f["FN"], f["Frag"], f["MT"], f["ML"], f["GT_tracks"]) == (0, 0, 0, 0, 2, 0, 2)


def test_one_id_switch_costs_one_match_of_mota_and_half_the_association():
    gt = car_track(1, 100, range(10))
    pred = car_track(7, 100, range(5)) + car_track(8, 100, range(5, 10))
    f = score(gt, pred).figures("Car")
    assert f["IDSW"] == 1 and f["IDSW_per_100_gt_tracks"] == pytest.approx(100.0)
    assert f["MOTA"] == pytest.approx(1.0 - 1 / 10)  # one switch over 10 ground-truth boxes
    assert (f["FP"], f["FN"], f["Frag"]) == (0, 0, 0)
    # Either predicted track covers 5 of the 10 frames: IDTP 5; each TP's association is 5 / 10.
    assert (f["IDTP"], f["IDFN"], f["IDFP"]) == (5, 5, 5) and f["IDF1"] == pytest.approx(0.5)
    assert f["DetA"] == pytest.approx(1.0) and f["AssA"] == pytest.approx(0.5)
    assert f["HOTA"] == pytest.approx(np.sqrt(0.5))


def test_false_positives_and_misses_are_counted():
    gt = car_track(1, 100, range(5)) + car_track(2, 400, range(5))
    pred = car_track(1, 100, range(5)) + car_track(2, 400, [0, 2, 4]) + car_track(9, 800, [1, 2, 3])
    f = score(gt, pred).figures("Car")
    assert (f["TP"], f["FP"], f["FN"], f["IDSW"]) == (8, 3, 2, 0)
    assert f["MOTA"] == pytest.approx((8 - 3) / 10)
    assert f["DetA"] == pytest.approx(8 / 13)  # IoU 1: the same at every alpha
    # Track 2 is matched in frames 0, 2, 4 (3 of 5 frames: partly tracked, two fragmentations).
    assert (f["MT"], f["PT"], f["ML"], f["Frag"]) == (1, 1, 0, 2)


def test_hota_sweeps_the_localisation_threshold():
    gt = car_track(1, 100, range(4))
    pred = [(t, 1, "Car", box(100 + 5 * t + 16), 20.0) for t in range(4)]
    iou = 44 * 40 / (2 * 60 * 40 - 44 * 40)  # 0.579: a TP up to alpha 0.55
    result = score(gt, pred)
    curves = result.combined("Car").hota.per_alpha()
    expected = (ALPHAS <= iou).astype(float)
    np.testing.assert_allclose(curves["DetA"], expected)
    assert result.figures("Car")["HOTA"] == pytest.approx(expected.mean())
    f = result.figures("Car")
    assert f["MOTP"] == pytest.approx(iou) and f["LocA(0)"] == pytest.approx(iou)
    # LocA is undefined where there is no TP and reads 1 there (TrackEval's convention), in the mean too.
    assert f["LocA"] == pytest.approx((iou * expected.sum() + (1 - expected).sum()) / len(ALPHAS))


def test_kitti_rules_distractors_dontcare_small_occluded_and_truncated_are_not_scored():
    gt = (car_track(1, 100, range(4)) + car_track(2, 300, range(4), cls="Van")
          + [(t, 3, "Car", box(600), 20.0, 0, 3) for t in range(4)]  # occlusion unknown
          + [(t, 4, "Car", box(800), 20.0, 1, 0) for t in range(4)]  # truncated
          + [(t, -1, "DontCare", (1000, 50, 1200, 300), -1000.0) for t in range(4)])
    pred = (car_track(1, 100, range(4)) + car_track(2, 300, range(4))  # a Car on the Van
            + [(t, 3, "Car", box(600), 20.0) for t in range(4)] + [(t, 4, "Car", box(800), 20.0) for t in range(4)]
            + [(t, 5, "Car", box(1050, 100, 100, 100), 20.0) for t in range(4)]  # inside DontCare
            + [(t, 6, "Car", box(40, 10, 30, 25), 20.0) for t in range(4)])  # 25 px tall
    f = score(gt, pred).figures("Car")
    assert (f["TP"], f["FP"], f["FN"], f["GT_tracks"], f["Pred_IDs"]) == (4, 0, 0, 1, 1)
    assert f["MOTA"] == pytest.approx(1.0) and f["HOTA"] == pytest.approx(1.0)
    # The same boxes typed Pedestrian are not Car's business at all.
    assert score([], [(0, 1, "Pedestrian", box(100), 20.0)]).figures("Car")["FP"] == 0


def test_clear_mot_keeps_the_continuing_match_over_a_better_box():
    gt = car_track(1, 100, range(3))
    loose = [(t, 1, "Car", box(100 + 5 * t + 8), 20.0) for t in range(3)]  # IoU 0.76
    exact = car_track(2, 100, [1, 2])  # IoU 1 from frame 1 on
    f = score(gt, loose + exact).figures("Car")
    assert (f["IDSW"], f["TP"], f["FP"]) == (0, 3, 2)
    assert f["MOTP"] == pytest.approx(52 * 40 / (2 * 2400 - 52 * 40))


def test_a_frame_without_any_prediction_breaks_no_stretch_as_in_trackeval():
    gt = car_track(1, 100, range(6)) + car_track(2, 500, range(6))
    nothing_at_3 = [r for r in gt if r[0] != 3]
    only_track_2_at_3 = [r for r in gt if not (r[0] == 3 and r[1] == 1)]
    assert score(gt, nothing_at_3).figures("Car")["Frag"] == 0  # TrackEval keeps the previous match
    assert score(gt, only_track_2_at_3).figures("Car")["Frag"] == 1


def test_ground_similarity_scales_with_the_ground_truth_depth():
    gt = np.array([[0.0, 1.6, 40.0], [0.0, 1.6, 5.0], [0.0, 1.6, 20.0]])
    pred = np.array([[0.0, 1.6, 41.0], [0.5, 1.6, 5.0], [2.0, 0.0, 20.0]])
    sim = ground_centre_similarity(gt, pred, tau=0.1, z0=10.0)
    np.testing.assert_allclose(np.diag(sim), [1 - 1 / 4.0, 1 - 0.5 / 1.0, 0.0])  # height (y) is left out
    # The prediction's own depth does not widen the tolerance: gt at 5 m vs pred at 45 m is no match.
    assert ground_centre_similarity(gt[1:2], [[0.0, 1.6, 45.0]])[0, 0] == 0.0
    # End to end: 1.5 m of depth error is a match at 45 m and none at 8 m.
    far, near = car_track(1, 100, range(3), z=45.0), car_track(2, 400, range(3), z=8.0)
    pred = [(t, i, c, b, z + 1.5) for t, i, c, b, z in far + near]
    ground = score(far + near, pred, similarity=GroundCentreSimilarity()).figures("Car")
    assert (ground["TP"], ground["FN"], ground["FP"]) == (3, 3, 3)
    assert ground["MOTP"] == pytest.approx(1 - 1.5 / 4.5)
    assert score(far + near, pred).figures("Car")["TP"] == 6  # the same boxes in the image: IoU 1


def test_max_depth_ignores_far_ground_truth_and_far_unmatched_predictions():
    gt = car_track(1, 100, range(3), z=60.0) + car_track(2, 400, range(3), z=49.0)
    pred = (car_track(7, 700, range(3), z=70.0)  # far, matched to nothing
            + [(t, 2, "Car", box(400 + 5 * t), 51.0) for t in range(3)]  # beyond 50 m but on gt 2 (49 m)
            + car_track(8, 900, range(3), z=30.0))  # near and false
    ground = GroundCentreSimilarity()
    everything = score(gt, pred, similarity=ground).figures("Car")
    assert (everything["TP"], everything["FN"], everything["FP"]) == (3, 3, 6)
    within = score(gt, pred, similarity=ground, rules=KittiTrackingRules(max_depth=50.0)).figures("Car")
    assert (within["TP"], within["FN"], within["FP"], within["GT_tracks"]) == (3, 0, 3, 1)


def _ours(result, cls, seq):
    counts = result.combined(cls) if seq == "COMBINED_SEQ" else result.per_sequence[seq][cls]
    return counts, counts.figures(), counts.hota.per_alpha()


def test_figures_agree_with_trackeval_on_the_stored_case():
    expected = json.loads((CASE / "expected_trackeval.json").read_text())
    result = evaluate_tracking(CASE / "label_02", CASE / "pred")
    names = {"CLR_TP": "TP", "CLR_FP": "FP", "CLR_FN": "FN"}
    compared = skipped = 0
    for cls, by_seq in expected["classes"].items():
        for seq, theirs in by_seq.items():
            counts, figures, curves = _ours(result, cls.capitalize(), seq)
            for key, value in theirs.items():
                if key == "MOTA" and counts.gt_dets == 0:
                    # Documented (README here): TrackEval leaves a sequence's CLEAR ratios uncomputed (0)
                    # when the class has no ground truth in it; ours is the formula, -FP.
                    assert value == 0.0 and figures["MOTA"] == -figures["FP"] < 0
                    skipped += 1
                    continue
                ours = curves[key[:-len("_per_alpha")]] if key.endswith("_per_alpha") else figures[names.get(key, key)]
                np.testing.assert_allclose(ours, value, rtol=0, atol=1e-9, err_msg=f"{cls} {seq} {key}")
                compared += 1
    assert compared == 9 * 28 - 1 and skipped == 1  # 3 classes x (2 sequences + combined) x 28 figures
    car = result.figures("Car")
    assert car["IDSW"] > 0 and car["FP"] > 0 and car["FN"] > 0 and car["Frag"] > 0  # the case exercises them


def _write_case(root: Path, gt_rows, pred_rows):
    (root / "gt").mkdir()
    (root / "pred").mkdir()
    write_tracking_label(root / "gt" / "0000.txt", tracks(gt_rows))
    write_tracking_label(root / "pred" / "0000.txt", tracks(pred_rows, score=0.8))
    return root / "gt", root / "pred"


def test_cli_prints_a_table_and_writes_every_figure_as_json(tmp_path, capsys):
    rows = car_track(1, 100, range(5)) + [(t, 2, "Pedestrian", box(300, w=20, h=50), 15.0) for t in range(5)]
    gt_dir, pred_dir = _write_case(tmp_path, rows, rows)
    out = tmp_path / "out.json"
    assert cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "HOTA" in table and "Cyclist" in table and "100.00" in table
    # No Cyclist in the ground truth: the figures that divide by it read n/a, not 0 or -100 x FP.
    cyclist = next(line for line in table.splitlines() if line.startswith("Cyclist")).split()
    assert cyclist[1] == "n/a" and "n/a" not in next(line for line in table.splitlines() if line.startswith("Car"))
    data = json.loads(out.read_text())
    assert data["sequences"] == ["0000"] and data["similarity"]["name"] == "iou2d"
    car = data["classes"]["Car"]
    assert car["HOTA"] == pytest.approx(100.0) and car["MOTA"] == pytest.approx(100.0) and car["IDSW"] == 0
    assert len(car["per_alpha"]["HOTA"]) == 19 and car["sequences"]["0000"]["IDF1"] == pytest.approx(100.0)
    assert data["classes"]["Cyclist"]["GT_IDs"] == 0
    assert cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir), "--sequences", "0", "--similarity", "ground",
                     "--max-depth", "10", "--classes", "pedestrian", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert list(data["classes"]) == ["Pedestrian"] and data["rules"]["max_depth"] == 10.0
    assert data["classes"]["Pedestrian"]["GT_IDs"] == 0  # the pedestrian at 15 m is beyond the limit


@pytest.mark.parametrize("problem", ["missing gt folder", "missing pred file", "malformed line", "repeated id"])
def test_cli_bad_input_is_one_line_and_exit_1(tmp_path, capsys, problem):
    rows = car_track(1, 100, range(3))
    gt_dir, pred_dir = _write_case(tmp_path, rows, rows)
    expect = str(gt_dir / "nope")
    if problem == "missing gt folder":
        gt_dir = gt_dir / "nope"
    elif problem == "missing pred file":
        (pred_dir / "0000.txt").unlink()
        expect = str(pred_dir / "0000.txt")
    elif problem == "malformed line":
        lines = (pred_dir / "0000.txt").read_text().splitlines()
        lines[1] = lines[1].replace("Car", "Car 12", 1)
        (pred_dir / "0000.txt").write_text("\n".join(lines) + "\n")
        expect = f"{pred_dir / '0000.txt'}:2: expected 17 or 18 fields, got 19"
    else:
        with (gt_dir / "0000.txt").open("a") as f:
            f.write(tracks(rows[:1]).to_lines()[0] + "\n")
        expect = f"{gt_dir / '0000.txt'}:4: frame 0: track id 1 (Car) appears twice"
    assert cli.main(["--gt", str(gt_dir), "--pred", str(pred_dir)]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and expect in err, err


def test_cli_bad_options_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--gt", str(tmp_path), "--pred", str(tmp_path), "--max-depth", "-5"])
    assert stop.value.code == 2
    assert "--max-depth" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        cli.main(["--gt", str(tmp_path), "--pred", str(tmp_path), "--classes", "Tram"])
    assert stop.value.code == 2


def _detection(x, cls="Car", score=0.7, box2d=(10.0, 20.0, 50.0, 60.0)):
    return Detection(class_name=cls, score=score, box2d=np.array(box2d), location=np.array([x, 1.6, 20.0]),
                     dimensions=np.array(CAR), rotation_y=0.25, alpha=-0.5)


def test_write_tracking_results_round_trips_tracks_and_id_detection_pairs(tmp_path):
    coasting = Track(id=4, class_name="Car", box=_detection(3.0, box2d=(np.nan,) * 4), velocity=np.zeros(3),
                     velocity_covariance=np.eye(2), velocity_world=None, yaw_rate=0.0, age=5, hits=4, misses=1,
                     score=0.6, coasting=True)
    frames = [(0, [(7, _detection(1.0)), (9, _detection(2.0, "Pedestrian", 0.25))]), (1, []), (2, [coasting])]
    path = tmp_path / "res" / "0003.txt"
    assert write_tracking_results(path, frames) == 3
    back = read_tracking_results(path)
    assert back.frame.tolist() == [0, 0, 2] and back.track_id.tolist() == [7, 9, 4]
    assert back.objects.type.tolist() == ["Car", "Pedestrian", "Car"]
    np.testing.assert_allclose(back.objects.score, [0.7, 0.25, 0.7])
    assert back.objects.truncated.tolist() == [-1, -1, -1] and back.objects.occluded.tolist() == [-1, -1, -1]
    np.testing.assert_allclose(back.objects.bbox[0], [10, 20, 50, 60])
    np.testing.assert_allclose(back.objects.bbox[2], 0.0)  # a coasting track has no 2D box
    np.testing.assert_allclose(back.objects.location[1], [2.0, 1.6, 20.0])
    assert back.objects.rotation_y[0] == pytest.approx(0.25) and back.objects.alpha[0] == pytest.approx(-0.5)
    with pytest.raises(ValueError, match="negative"):
        write_tracking_results(path, [(0, [(-1, _detection(0.0))])])


def test_read_tracking_results_needs_the_score(tmp_path):
    path = tmp_path / "0000.txt"
    write_tracking_label(path, tracks(car_track(1, 100, range(2))))
    with pytest.raises(ValueError, match="score"):
        read_tracking_results(path)
    path.write_text("")
    assert len(read_tracking_results(path)) == 0


def test_format_table_names_the_setting():
    result = score(car_track(1, 100, range(3)), [], similarity=GroundCentreSimilarity(),
                   rules=KittiTrackingRules(max_depth=50.0))
    table = format_table(result)
    assert "similarity ground" in table and "depth limit 50 m" in table
    assert result.figures("Car")["FN"] == 3 and result.figures("Car")["ML"] == 1
