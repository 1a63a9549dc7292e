"""`oavat bench coasting` end to end: a closed-loop flight that loses its target early
(complex_room, seed 3003: a walker turns behind a wall at step ~45)."""
from __future__ import annotations

import json

from bench.coasting import main


def test_tiny_run_scores_the_loss_and_prints_the_spec_json(tmp_path, capsys):
    rc = main(["--maps", "complex_room", "--episodes", "1", "--seed", "3003", "--max-steps", "80",
               "--jobs", "1", "--taus", "1,3,inf", "--out", str(tmp_path), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) == {"losses", "bins_s", "predictors"}
    assert res["losses"] >= 1
    assert res["bins_s"] == ["0-1", "1-2", "2-4", "4+"]
    assert set(res["predictors"]) == {"stay", "tau_1", "tau_3", "tau_inf", "pipeline", "slide_map"}
    first = res["predictors"]["tau_3"]["0-1"]
    assert first["n"] > 0 and 0.0 <= first["median_m"] < 2.0   # within a second the coasting is near
    assert (tmp_path / "coasting.png").stat().st_size > 0
    assert json.loads((tmp_path / "coasting.json").read_text())["result"] == res
