"""`oavat bench track` (bench.track): a tiny closed-loop run end to end, the JSON the issues name."""
from __future__ import annotations

import json

from bench.track import main


def test_tiny_run_prints_the_spec_json_and_writes_tables_and_plots(tmp_path, capsys):
    rc = main(["--tracker", "oracle,oavat-pid", "--maps", "simple_room", "--episodes", "1", "--max-steps", "40",
               "--jobs", "1", "--out", str(tmp_path), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res["results"]) == {"oracle", "oavat-pid"}
    for tracker in res["results"].values():
        assert set(tracker) == {"simple_room", "overall"}
        for row in tracker.values():
            assert {"AR", "EL", "SR"} <= set(row) and row["EL"] == 40.0 and 0.0 <= row["SR"] <= 1.0
    assert res["results"]["oracle"]["overall"]["SR"] == 1.0           # 40 steps in the open room
    assert res["steps_per_s"] > 0 and res["max_steps"] == 40
    for name in ("results.md", "results.csv", "trajectories.png", "episode_rewards.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_unknown_tracker_is_refused_with_the_known_ones(tmp_path, capsys):
    import pytest
    with pytest.raises(SystemExit) as exc:
        main(["--tracker", "nope", "--maps", "simple_room", "--episodes", "1", "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown tracker 'nope'" in err and "oavat-pid" in err
