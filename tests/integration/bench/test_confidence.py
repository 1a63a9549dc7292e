"""`oavat bench confidence` (bench.confidence): a tiny closed-loop run end to end, and the AUC."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bench.confidence import auc, main, on_target, suggest_range, summarize


def test_tiny_run_prints_the_spec_json_and_writes_the_plot(tmp_path, capsys):
    rc = main(["--maps", "parking_lot", "--episodes", "1", "--max-steps", "40", "--jobs", "1",
               "--seed", "5000", "--out", str(tmp_path), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) == {"steps", "off_target_fraction", "auc", "similarity_quantiles", "confident_fraction",
                        "suggested"}
    assert res["steps"] > 20                          # the pipeline tracks from the first frames
    assert set(res["auc"]) == {"confidence", "psr", "similarity"}
    assert all(v is None or 0.0 <= v <= 1.0 for v in res["auc"].values())   # null: no off-target step
    assert 0.0 <= res["off_target_fraction"] <= 1.0 and 0.0 <= res["confident_fraction"] <= 1.0
    assert res["similarity_quantiles"]["on"]["0.5"] > 0.9     # on the target, the prototype matches
    assert res["suggested"]["sim_low"] < res["suggested"]["sim_high"]
    assert (tmp_path / "confidence.png").stat().st_size > 0
    assert json.loads((tmp_path / "confidence.json").read_text())["result"] == res


def test_auc_counts_ties_half_and_flags_low_scores():
    assert auc([0.1, 0.2, 0.9, 0.8], [1, 1, 0, 0]) == 1.0      # positives (off target) score lowest
    assert auc([0.9, 0.8, 0.1, 0.2], [1, 1, 0, 0]) == 0.0
    assert auc([0.5, 0.5, 0.5, 0.5], [1, 0, 1, 0]) == 0.5
    assert np.isnan(auc([0.1, 0.2], [0, 0]))
    rng = np.random.default_rng(0)
    s, y = np.round(rng.random(300), 1), rng.random(300) < 0.3
    brute = (s[y][:, None] < s[~y][None]).mean() + 0.5 * (s[y][:, None] == s[~y][None]).mean()
    assert auc(s, y) == pytest.approx(brute)


def test_on_target_and_the_suggested_range():
    gt = np.array([50.0, 50.0, 20.0, 40.0])
    assert on_target(np.array([55.0, 65.0, 10.0, 10.0]), gt, True)
    assert not on_target(np.array([61.0, 50.0, 10.0, 10.0]), gt, True)
    assert not on_target(np.array([50.0, 50.0, 10.0, 10.0]), gt, False)      # hidden: nothing to be on
    assert not on_target(np.array([50.0, 50.0, 10.0, 10.0]), None, True)
    r = suggest_range(np.linspace(0.9, 1.0, 101), eta_s=0.7, eta_c=0.5)
    assert r["sim_high"] == pytest.approx(0.91)
    assert ((0.7 - r["sim_low"]) / (r["sim_high"] - r["sim_low"])) ** 0.5 == pytest.approx(0.5, abs=2e-3)
    with pytest.raises(ValueError, match="no TRACK steps"):
        summarize(np.zeros((0, 4)), 0.7, 0.5)
