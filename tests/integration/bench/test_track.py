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


def test_trace_writes_one_csv_per_episode_with_the_pipeline_state(tmp_path, capsys):
    import csv
    from bench.track import TRACE_COLUMNS
    rc = main(["--tracker", "oavat-pid,oracle", "--maps", "simple_room", "--episodes", "1", "--max-steps", "30",
               "--jobs", "1", "--out", str(tmp_path), "--trace"])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "traces" / "oavat-pid-simple_room-1000.csv").open()))
    assert tuple(rows[0]) == TRACE_COLUMNS and len(rows) == 31     # 30 steps and the state they led to
    assert [int(r["step"]) for r in rows] == list(range(31))
    assert rows[-2]["phase"] == "track" and float(rows[-2]["iou"]) > 0.3    # on the target in the open room
    assert all(r["v_forward"] == "nan" for r in rows[-1:]) and rows[-1]["visible"] == "1"   # no action after the last
    oracle = list(csv.DictReader((tmp_path / "traces" / "oracle-simple_room-1000.csv").open()))
    assert oracle[0]["phase"] == "-" and float(oracle[0]["iou"]) == -1.0    # no pipeline: state left blank


def test_failures_are_classified_and_drawn_around_the_loss(tmp_path, capsys):
    # a hovering drone loses the walker in the open room within 120 steps; the pipeline keeps it
    import cv2
    rc = main(["--tracker", "idle,oavat-pid", "--maps", "simple_room", "--episodes", "1", "--max-steps", "120",
               "--jobs", "1", "--out", str(tmp_path), "--failures", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) >= {"results", "steps_per_s"}                       # the JSON is unchanged by --failures
    assert res["results"]["idle"]["overall"]["SR"] == 0.0 and res["results"]["oavat-pid"]["overall"]["SR"] == 1.0
    table = (tmp_path / "failures.md").read_text().splitlines()
    rows = [line for line in table if line.startswith("| idle | simple_room | 1000 |")]
    assert len(rows) == 1 and not any(line.startswith("| oavat-pid | simple_room") for line in table)
    kind = rows[0].split("|")[5].strip()
    assert kind == "out_of_view"                                        # it walked out of the image (idle has no box)
    strip = cv2.imread(str(tmp_path / "failures" / "idle-simple_room-1000.png"))
    assert strip is not None and strip.shape[1] == 4 * 160 and strip.shape[0] % 120 == 0
    view = cv2.imread(str(tmp_path / "failures" / "idle-simple_room-1000-topdown.png"))
    assert view is not None and view.shape[0] > 200 and view.std() > 10    # drawn, not blank


def test_oracle_trail_flies_sideways_onto_the_target_path_where_the_oracle_does_not():
    from bench.track import TRACE_COLUMNS, run_episode

    col = TRACE_COLUMNS.index("v_lateral")
    lateral = {t: [float(row[col]) for row in run_episode(t, "complex_room", 0, 3000, 120, trace=True).trace[:-1]]
               for t in ("oracle", "oracle-trail")}
    assert all(v == 0.0 for v in lateral["oracle"])
    assert max(abs(v) for v in lateral["oracle-trail"]) > 0.1   # the walker turned: the trail leads sideways
    assert max(abs(v) for v in lateral["oracle-trail"]) <= 1.0 + 1e-9   # TrailConfig.max_lateral_mps


def test_oracle_peek_slides_away_only_while_the_target_is_partly_hidden():
    from bench.track import TRACE_COLUMNS, run_episode

    lat, vis = TRACE_COLUMNS.index("v_lateral"), TRACE_COLUMNS.index("visible_fraction")
    trace = run_episode("oracle-peek", "complex_room", 0, 3000, 200, trace=True).trace[:-1]
    # each row: the frame's visibility and the action taken on it; the slide is the peek's speed
    assert all(float(r[lat]) == 0.0 for r in trace if float(r[vis]) >= 0.8)
    slid = [abs(float(r[lat])) for r in trace if float(r[lat]) != 0.0]
    assert slid and all(v == 1.0 for v in slid)   # PeekConfig.speed_mps; the walker went behind something


def test_true_trail_diagnosis_steers_sideways_in_track_only_from_the_ground_truth():
    from bench.track import TRACE_COLUMNS, run_episode

    lat, ph = TRACE_COLUMNS.index("v_lateral"), TRACE_COLUMNS.index("phase")
    trace = run_episode("oavat-true-trail", "complex_room", 0, 3000, 120, trace=True).trace
    steered = [float(row[lat]) for row in trace if row[ph] in ("track", "predict")]
    assert max(abs(v) for v in steered) > 0.1            # the walker turned: the true trail leads sideways
    assert max(abs(v) for v in steered) <= 1.0 + 1e-9    # TrailConfig.max_lateral_mps
