"""`oavat eval-video` on real footage (OpenCV's vtest.avi) in every supported layout, the metric
definitions on hand-computed cases, and the error paths."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.eval_video import (car_frame, forward_frame, horizontal_action, main, quadrant_action_frame, quadrant_id,
                              vertical_frame)
from bench.evalvideo.data import SequenceError, parse_gt_file, parse_gt_line

from bench.evalvideo.synth import VTEST, have_vtest, make_sequence, write_gt, write_images, write_video

needs_vtest = pytest.mark.skipif(not have_vtest(), reason=f"{VTEST} missing: apt-get install -y opencv-doc")

N = 24
SIZE = (640, 480)


def A(forward=0.0, lateral=0.0, vertical=0.0, yaw=0.0) -> np.ndarray:
    return np.array([forward, lateral, vertical, yaw])


# ----------------------------------------------------------------------------- metrics, by hand

def test_car_left_right_centre_and_dead_zone():
    right = np.array([480.0, 240, 20, 40])     # ex = (480 - 320) / 320 = 0.5
    left = np.array([100.0, 240, 20, 40])      # ex = -0.6875
    assert car_frame(right, A(yaw=0.8), SIZE) is True
    assert car_frame(right, A(yaw=-0.8), SIZE) is False
    assert car_frame(left, A(yaw=-0.3), SIZE) is True
    assert car_frame(left, A(yaw=0.3), SIZE) is False
    assert car_frame(left, A(), SIZE) is False                       # hover = "none": counted, wrong
    assert car_frame(left, A(yaw=5e-4), SIZE) is False               # below eps: none
    assert car_frame(left, A(lateral=-0.5), SIZE) is True            # no yaw: lateral decides
    # dead zone: |ex| <= 0.1 -> 320 +- 32 px not counted, whatever the action
    assert car_frame(np.array([350.0, 240, 20, 40]), A(yaw=-1.0), SIZE) is None   # ex = 0.094
    assert car_frame(np.array([353.0, 240, 20, 40]), A(yaw=-1.0), SIZE) is False  # ex = 0.103
    assert car_frame(np.array([350.0, 240, 20, 40]), A(yaw=-1.0), SIZE, dead_zone=0.05) is False
    assert horizontal_action(A(yaw=0.2, lateral=-1.0)) == 1          # yaw wins over lateral


def test_vertical_forward_quadrant_by_hand():
    # vertical reference row 0.62 * 480 = 297.6; ey = (297.6 - cy) / 240
    up = np.array([320.0, 100, 20, 40])        # ey = 0.82: above -> climb
    down = np.array([320.0, 420, 20, 40])      # ey = -0.51: below -> descend
    assert vertical_frame(up, A(vertical=0.3), SIZE, 0.62) is True
    assert vertical_frame(up, A(vertical=-0.3), SIZE, 0.62) is False
    assert vertical_frame(down, A(vertical=-0.3), SIZE, 0.62) is True
    assert vertical_frame(np.array([320.0, 290, 20, 40]), A(), SIZE, 0.62) is None  # ey = 0.03
    # forward: d_h = 0.65 -> 312 px; es = (0.65 - h/480) / 0.65
    small = np.array([320.0, 240, 20, 48])     # es = 0.846 -> forward
    large = np.array([320.0, 240, 200, 470])   # es = -0.506 -> backward
    assert forward_frame(small, A(forward=1.0), SIZE, 0.65) is True
    assert forward_frame(small, A(forward=-1.0), SIZE, 0.65) is False
    assert forward_frame(large, A(forward=-0.5), SIZE, 0.65) is True
    assert forward_frame(np.array([320.0, 240, 20, 300]), A(), SIZE, 0.65) is None  # es = 0.038
    # authors' quadrant ids: 0 TL, 1 TR, 2 BL, 3 BR
    assert [quadrant_id(np.array(b), SIZE) for b in ([10, 10, 1, 1], [600, 10, 1, 1], [10, 470, 1, 1],
                                                      [600, 470, 1, 1])] == [0, 1, 2, 3]
    # quadrant_action: yaw toward the side AND vertical toward the half (about the image centre)
    tr = np.array([500.0, 100, 20, 40])
    assert quadrant_action_frame(tr, A(yaw=1.0, vertical=0.2), SIZE) is True
    assert quadrant_action_frame(tr, A(yaw=1.0, vertical=-0.2), SIZE) is False
    assert quadrant_action_frame(tr, A(yaw=-1.0, vertical=0.2), SIZE) is False
    assert quadrant_action_frame(np.array([500.0, 250, 20, 40]), A(yaw=1.0), SIZE) is None  # |ey| = 0.04


def test_gt_parsing_polygons_separators_and_invalid_frames(tmp_path):
    b = parse_gt_line("10,20,30,40")
    np.testing.assert_allclose(b, [25, 40, 30, 40])
    np.testing.assert_allclose(parse_gt_line("10\t20  30 40"), [25, 40, 30, 40])
    # rotated VOT polygon -> axis-aligned bounding box of the 4 vertices
    np.testing.assert_allclose(parse_gt_line("50,10,90,50,50,90,10,50"), [50, 50, 80, 80])
    for bad in ("0,0,0,0", "nan,nan,nan,nan", "1,2,0,5", "NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN", ""):
        assert parse_gt_line(bad) is None, bad
    with pytest.raises(SequenceError, match="mask"):
        parse_gt_line("m10,10,0,5,3")
    with pytest.raises(SequenceError, match="got 5"):
        parse_gt_line("1,2,3,4,5")
    p = tmp_path / "gt.txt"
    p.write_text("1,2,3,4\n0,0,0,0\n5 6 7 8\nnan,nan,nan,nan\n\n9,9,9,9\n\n")
    absent = []
    boxes, valid = parse_gt_file(p, absent)
    assert boxes.shape == (6, 4) and valid.tolist() == [True, False, True, False, False, True]
    assert np.isnan(boxes[1]).all()
    assert absent == [False, False, False, True, True, False]   # NaN and empty lines; not the zero box
    p.write_bytes(b"\xef\xbb\xbf370.00,10,20,30\r\n")       # a UTF-8 byte-order mark (Windows)
    np.testing.assert_allclose(parse_gt_file(p)[0][0], [380.0, 25.0, 20.0, 30.0])


# ----------------------------------------------------------------------------- real footage, every layout

@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    if not Path("/usr/share/doc/opencv-doc/examples/data/vtest.avi").is_file():
        pytest.skip("vtest.avi missing: apt-get install -y opencv-doc")
    root = tmp_path_factory.mktemp("evalvideo")
    frames, gt = make_sequence(N)
    # DTB70: img/ + groundtruth_rect.txt, whitespace-separated x y w h
    write_images(root / "dtb" / "Walker1" / "img", frames, "{:05d}.jpg")
    write_gt(root / "dtb" / "Walker1" / "groundtruth_rect.txt", gt, sep="\t")
    # VOT: frames next to groundtruth.txt, 8-number polygons; frames 5 (NaN) and 6 (zeros) occluded
    vot = root / "vot" / "walker"
    write_images(vot, frames, "{:08d}.jpg")
    write_gt(vot / "groundtruth.txt", gt, polygon=True)
    lines = (vot / "groundtruth.txt").read_text().splitlines()
    lines[5], lines[6] = ",".join(["nan"] * 8), ",".join(["0"] * 8)
    (vot / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    # UAVDT (UAV-benchmark-S): SEQ/img000001.jpg, gt in anno/SEQ_gt.txt next to the sequence folder
    write_images(root / "uavdt" / "S9901", frames, "img{:06d}.jpg")
    (root / "uavdt" / "anno").mkdir()
    write_gt(root / "uavdt" / "anno" / "S9901_gt.txt", gt)
    # plain video + --gt
    write_video(root / "walker.avi", frames)
    write_gt(root / "walker_gt.txt", gt)
    return root, frames, gt


def _run(args, capsys):
    rc = main([*args, "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return json.loads(cap.out.strip().splitlines()[-1]), cap


@needs_vtest
def test_ssd_pipeline_on_three_folder_layouts(datasets, capsys, tmp_path):
    root, _, gt = datasets
    out = tmp_path / "out"
    res, cap = _run([str(root / "dtb" / "Walker1"), str(root / "vot" / "walker"), str(root / "uavdt" / "S9901"),
                     "--out", str(out)], capsys)
    seqs = res["sequences"]
    assert set(seqs) == {"Walker1", "walker", "S9901"}
    assert [seqs[k]["layout"] for k in ("Walker1", "walker", "S9901")] == ["dtb70", "vot", "uavdt"]
    for name, s in seqs.items():
        assert s["frames"] == N
        assert sum(s["phases"].values()) == N
        assert s["reference"] == "GT crop of frame 0"
        for key in ("car", "quadrant", "iou", "success", "auc"):
            assert 0.0 <= s[key] <= 1.0, (name, key, s[key])
        assert s["car_n"] <= N - 4       # the path starts at the centre: frames 1-3 are in the dead zone
        assert (out / f"{name}_frames.csv").is_file() and (out / f"{name}_actions.png").stat().st_size > 10_000
    # CAR counts exactly the frames (after the reference frame 0) with |ex| > 0.1, ex = (cx - W/2) / (W/2)
    ex = (gt[:, 0] + gt[:, 2] / 2 - 384.0) / 384.0
    assert seqs["Walker1"]["car_n"] == int((np.abs(ex[1:]) > 0.1).sum())
    assert seqs["walker"]["car_n"] == int((np.abs(np.delete(ex, [0, 5, 6])) > 0.1).sum())
    # reference frame excluded; VOT's NaN and zero frames excluded too
    assert seqs["Walker1"]["valid_frames"] == N - 1 and seqs["walker"]["valid_frames"] == N - 3
    # identical frames + identical boxes in another file format -> identical numbers
    for key in ("car", "iou", "quadrant", "phases"):
        assert seqs["Walker1"][key] == seqs["S9901"][key], key
    # real detector on real pixels: the target moves right of centre and is followed (first 24 frames)
    s = seqs["Walker1"]
    assert s["car"] >= 0.8 and s["iou"] >= 0.4 and s["phases"]["track"] >= N // 2, s
    assert abs(res["average"]["car"] - np.mean([v["car"] for v in seqs.values()])) < 1e-3
    assert res["config"]["segmenter"] == "ssd" and res["config"]["diagnostic"] is False
    assert "DIAGNOSTIC" not in cap.out + cap.err
    assert "[1/3] Walker1" in cap.err and "[3/3] S9901" in cap.err
    saved = json.loads((out / "results.json").read_text())
    assert saved["sequences"]["Walker1"]["car"] == s["car"]
    # the per-frame CSV agrees with the summary
    import csv
    rows = list(csv.DictReader(open(out / "Walker1_frames.csv")))
    flags = [int(r["car"]) for r in rows if r["car"] != ""]
    assert len(flags) == s["car_n"] and abs(np.mean(flags) - s["car"]) < 1e-3
    # the authors' NaN policy: VOT's NaN frame 5 is counted (right iff not tracking), the zero one skipped
    v = seqs["walker"]
    assert v["quadrant_nan_policy_n"] == v["quadrant_n"] + 1
    rows = {int(r["frame"]): r for r in csv.DictReader(open(out / "walker_frames.csv"))}
    assert rows[5]["quadrant_nan_policy"] == str(int(rows[5]["phase"] != "track"))
    assert rows[6]["quadrant_nan_policy"] == "" and rows[0]["scored"] == "0"   # zero box; the reference frame
    assert seqs["Walker1"]["quadrant_nan_policy"] == seqs["Walker1"]["quadrant"]   # nothing absent


@needs_vtest
def test_video_file_with_gt_and_reference_image(datasets, capsys, tmp_path):
    root, frames, gt = datasets
    x, y, w, h = (int(v) for v in gt[0])
    ref = tmp_path / "ref.png"
    cv2.imwrite(str(ref), frames[0][max(0, y - 8):y + h + 8, max(0, x - 8):x + w + 8])
    res, _ = _run([str(root / "walker.avi"), "--gt", str(root / "walker_gt.txt"), "--reference", str(ref)], capsys)
    s = res["sequences"]["walker"]
    assert s["layout"] == "video" and s["frames"] == N
    assert s["valid_frames"] == N          # with --reference every frame counts
    assert s["reference"].startswith(str(ref))
    assert 0.0 <= s["car"] <= 1.0 and s["size"] == [640, 480]
    # a prototype from `oavat prototype build` instead: every frame counts, the descriptor is checked
    from service.prototype_cli import main as build
    assert build([str(ref), "--box", f"{x + w / 2 - max(0, x - 8)},{y + h / 2 - max(0, y - 8)},{w},{h}",
                  "-o", str(tmp_path / "target.npz")]) == 0
    capsys.readouterr()
    res, _ = _run([str(root / "walker.avi"), "--gt", str(root / "walker_gt.txt"), "--prototype",
                   str(tmp_path / "target.npz")], capsys)
    s = res["sequences"]["walker"]
    assert s["valid_frames"] == N and s["reference"] == f"prototype {tmp_path / 'target.npz'}"
    assert res["config"]["descriptor"] == "hsv_stripes_v2" and 0.0 <= s["car"] <= 1.0
    import numpy as _np
    from algorithms.perception.prototype import Prototype
    Prototype(_np.ones(8, _np.float32) / _np.sqrt(8), "dinov3_vitl16").save(tmp_path / "other.npz")
    assert main([str(root / "walker.avi"), "--gt", str(root / "walker_gt.txt"), "--prototype",
                 str(tmp_path / "other.npz")]) == 2
    assert "built with the 'dinov3_vitl16' descriptor" in capsys.readouterr().err
    assert main([str(root / "walker.avi"), "--gt", str(root / "walker_gt.txt"), "--prototype",
                 str(tmp_path / "target.npz"), "--reference", str(ref)]) == 2
    assert "give one" in capsys.readouterr().err
    assert main([str(root / "walker.avi"), "--gt", str(root / "walker_gt.txt"), "--descriptor", "dinov3"]) == 2
    assert "descriptor 'dinov3' unavailable" in capsys.readouterr().err
    # a reference with several equally likely people (vtest's first frame: two) is refused once, up front
    crowd = tmp_path / "crowd.png"
    cap = cv2.VideoCapture(str(VTEST))
    ok, first = cap.read()
    cap.release()
    assert ok
    cv2.imwrite(str(crowd), first)
    assert main([str(root / "dtb" / "Walker1"), str(root / "uavdt" / "S9901"), "--reference", str(crowd)]) == 2
    err = capsys.readouterr().err
    assert err.count("none dominates") == 1 and "eval-video takes no box" in err and "[1/2]" not in err


@needs_vtest
def test_gt_noisy_is_labelled_diagnostic_and_follows_gt(datasets, capsys):
    root, _, _ = datasets
    # a folder of sequences is expanded (here: dtb/ holds Walker1)
    res, cap = _run([str(root / "dtb"), "--segmenter", "gt-noisy", "--distractors", "2"], capsys)
    assert list(res["sequences"]) == ["Walker1"]
    assert res["config"]["diagnostic"] is True and res["config"]["distractors"] == 2
    assert "DIAGNOSTIC" in cap.out and "DIAGNOSTIC" in cap.err
    s = res["sequences"]["Walker1"]
    assert s["car"] >= 0.9 and s["iou"] >= 0.5 and s["phases"]["track"] >= N - 2, s


@needs_vtest
def test_gt_noisy_gives_a_sequence_the_same_noise_whatever_ran_before_it():
    from bench.eval_video import GTNoisySegmenter

    seg, img, gt = GTNoisySegmenter(noise=0.05, distractors=2, seed=3), np.zeros((120, 160, 3), np.uint8), \
        np.array([50.0, 50.0, 20.0, 40.0])
    first = [c.box for c in seg.segment(img, gt)]
    for _ in range(5):   # another sequence
        seg.segment(img, gt)
    seg.reset()
    np.testing.assert_array_equal([c.box for c in seg.segment(img, gt)], first)


def test_ortrack_from_a_checkout_tracks_the_real_footage(datasets, capsys, tmp_path):
    """`--ortrack DIR`: the paper's tracker T from a user's checkout (here one the test writes,
    ORTrack-shaped, tests/ortrack_checkout.py) replaces the correlation filter."""
    from ortrack_checkout import forgetting_checkouts, write_checkout

    root, _, _ = datasets
    for _ in forgetting_checkouts():
        checkout = write_checkout(tmp_path / "ORTrack")
        res, _ = _run([str(root / "dtb" / "Walker1"), "--segmenter", "gt-noisy", "--ortrack", str(checkout),
                       "--ortrack-model", "tiny"], capsys)
        assert res["config"]["tracker"] == "ortrack:tiny"
        s = res["sequences"]["Walker1"]
        assert s["iou"] >= 0.5 and s["phases"]["track"] >= N - 2, s
        assert main([str(root / "dtb" / "Walker1"), "--ortrack", str(checkout), "--ortrack-model", "vit_base"]) == 2
        assert "experiment file" in capsys.readouterr().err


# ----------------------------------------------------------------------------- errors

def test_missing_folder_and_missing_video_gt(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2
    assert "input not found" in capsys.readouterr().err
    vid = tmp_path / "clip.avi"
    vid.write_bytes(b"")
    assert main([str(vid)]) == 2
    assert "--gt" in capsys.readouterr().err
    empty = tmp_path / "seq"
    empty.mkdir()
    assert main([str(empty)]) == 2
    assert "cannot recognise" in capsys.readouterr().err


def _tiny_dtb(root: Path, n_frames: int, n_lines: int, bad_frame: int | None = None) -> Path:
    seq = root / "Tiny"
    (seq / "img").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n_frames):
        p = seq / "img" / f"{i + 1:05d}.jpg"
        if i == bad_frame:
            p.write_bytes(b"not a jpeg")
        else:
            cv2.imwrite(str(p), rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    (seq / "groundtruth_rect.txt").write_text("\n".join(["10,10,20,30"] * n_lines) + "\n")
    return seq


def test_line_count_mismatch_names_both_numbers(tmp_path, capsys):
    seq = _tiny_dtb(tmp_path, 5, 7)
    assert main([str(seq), "--segmenter", "gt-noisy"]) == 2
    err = capsys.readouterr().err
    assert "5 frames but 7 ground-truth lines" in err


def test_unreadable_frame_and_all_invalid_gt(tmp_path, capsys):
    seq = _tiny_dtb(tmp_path / "a", 4, 4, bad_frame=2)
    assert main([str(seq), "--segmenter", "gt-noisy"]) == 2
    err = capsys.readouterr().err
    assert "unreadable frame 2" in err and "00003.jpg" in err
    seq = _tiny_dtb(tmp_path / "b", 3, 3)
    (seq / "groundtruth_rect.txt").write_text("0,0,0,0\nnan,nan,nan,nan\n0 0 0 0\n")
    assert main([str(seq), "--segmenter", "gt-noisy"]) == 2
    assert "no valid ground-truth box" in capsys.readouterr().err


def test_a_bad_sequence_loses_only_itself(tmp_path, capsys):
    good = _tiny_dtb(tmp_path / "good", 4, 4)
    bad = _tiny_dtb(tmp_path / "bad", 4, 4, bad_frame=2).rename(tmp_path / "bad" / "Broken")
    outside = _tiny_dtb(tmp_path / "out", 3, 3).rename(tmp_path / "out" / "Outside")
    (outside / "groundtruth_rect.txt").write_text("500,500,20,40\n10,10,20,30\n10,10,20,30\n")  # off the frame
    unparsed = _tiny_dtb(tmp_path / "unp", 3, 3).rename(tmp_path / "unp" / "Unparsed")
    (unparsed / "groundtruth_rect.txt").write_text("10,10,20,30\nm1,2,3\n10,10,20,30\n")   # fails on loading
    res_dir = tmp_path / "res"
    rc = main([str(good), str(bad), str(outside), str(unparsed), "--segmenter", "gt-noisy", "--out", str(res_dir),
               "--json"])
    cap = capsys.readouterr()
    assert rc == 2
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert list(res["sequences"]) == ["Tiny"] and set(res["errors"]) == {"Broken", "Outside", "Unparsed"}
    assert "mask annotations" in res["errors"]["Unparsed"]
    assert "unreadable frame 2" in res["errors"]["Broken"]
    assert "cannot build the prototype on frame 0" in res["errors"]["Outside"]
    assert json.loads((res_dir / "results.json").read_text())["sequences"]["Tiny"]["frames"] == 4
    assert main([str(good), "--segmenter", "gt-noisy", "--out", "/proc/no/such"]) == 2
    assert "cannot create --out" in capsys.readouterr().err


def test_yoloe_without_weights_is_a_clear_error(tmp_path, capsys):
    seq = _tiny_dtb(tmp_path, 3, 3)
    assert main([str(seq), "--segmenter", "yoloe"]) == 2
    assert "--yoloe-weights" in capsys.readouterr().err
