"""`oavat bench planner-latency` (bench.planner.latency): a tiny run, the JSON's shape, clear errors."""
from __future__ import annotations

import json

import pytest

from bench.planner.latency import main


def test_tiny_run_prints_a_row_per_step_count_with_both_variants(capsys):
    rc = main(["--steps", "1,2", "--repeats", "2", "--samples", "2", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["threads"] == 1 and res["samples"] == 2 and res["critic"] is True
    assert [r["ddim_steps"] for r in res["rows"]] == [1, 2]
    for r in res["rows"]:
        assert set(r) == {"ddim_steps", "torch_ms", "torch_p95_ms", "fast_ms", "fast_p95_ms", "speedup", "max_path_diff_m"}
        assert r["torch_ms"] > 0 and r["fast_ms"] > 0 and r["speedup"] > 0
        assert r["max_path_diff_m"] < 1e-4  # both variants plan the same paths


def test_bad_arguments_and_a_missing_checkpoint_are_one_clear_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--steps", "two"])
    assert "--steps must be comma-separated integers" in capsys.readouterr().err
    rc = main(["--steps", "1", "--repeats", "1", "--checkpoint", str(tmp_path / "none.pt")])
    assert rc == 1 and "does not exist" in capsys.readouterr().err
