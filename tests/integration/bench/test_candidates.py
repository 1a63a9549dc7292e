"""`oavat bench candidates` (bench.candidates): a short lock-step replay, its records and its CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bench.candidates import _cut_edges, main, replay


def test_the_replay_lists_the_target_among_the_candidates_of_each_step():
    rows = replay("oavat", "parking_lot", 1000, 2, 5)
    assert [r["step"] for r in rows] == [2, 3, 4, 5]
    for r in rows:
        assert r["phase"] in ("detect", "track", "predict", "plan")
        assert 0.1 <= r["aspect"] <= 3.0 and 0.0 <= r["visible_fraction"] <= 1.0
        on = [c for c in r["candidates"] if c["iou_gt"] is not None and c["iou_gt"] > 0.5]
        assert len(on) == 1, "exactly one candidate is the target (the episode starts on it, in full view)"
        assert on[0]["similarity"] > 0.9 and on[0]["reachable"] and not on[0]["known_distractor"]
        for c in r["candidates"]:
            assert len(c["box"]) == 4 and set(c["cut"]) <= set("TBLR")
            assert c["similarity_amodal"] >= c["similarity"] - 1e-9   # the extension is kept only if better


def test_cut_edges_names_the_image_borders_a_box_touches():
    assert _cut_edges(np.array([80.0, 60.0, 20.0, 40.0]), 160, 120) == ""
    assert _cut_edges(np.array([80.0, 100.0, 20.0, 40.0]), 160, 120) == "B"
    assert _cut_edges(np.array([5.0, 60.0, 10.0, 120.0]), 160, 120) == "TBL"


def test_the_cli_prints_json_last_and_refuses_bad_arguments(capsys):
    assert main(["--map", "parking_lot", "--seed", "1000", "--from", "0", "--to", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["map"] == "parking_lot" and [s["step"] for s in res["steps"]] == [0, 1]
    for bad in (["--map", "nowhere", "--seed", "1", "--from", "0", "--to", "1"],
                ["--map", "parking_lot", "--seed", "1", "--from", "5", "--to", "1"],
                ["--tracker", "fan", "--map", "parking_lot", "--seed", "1", "--from", "0", "--to", "1"]):
        with pytest.raises(SystemExit) as exc:
            main(bad)
        assert exc.value.code == 2
