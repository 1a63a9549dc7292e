"""`oavat bench compare` on the results.csv a real tiny `oavat bench track` run writes."""
from __future__ import annotations

import json

from bench.compare import main as compare_main
from bench.track import main as track_main


def test_compare_pairs_a_real_run_and_prints_the_json(tmp_path, capsys):
    # a hovering drone loses the walker in the open room within 120 steps, the oracle keeps it
    out = tmp_path / "run"
    assert track_main(["--tracker", "oracle,idle", "--maps", "simple_room", "--episodes", "2", "--max-steps", "120",
                       "--jobs", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    plot = tmp_path / "cmp.png"
    assert compare_main([str(out), "--a", "oracle", "--b", "idle", "--resamples", "200", "--plot", str(plot),
                         "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (res["a"], res["b"], res["pairs"], res["unpaired"]) == ("oracle", "idle", 2, 0)
    assert (res["sr_a"], res["sr_b"], res["a_only"], res["b_only"]) == (1.0, 0.0, 2, 0)
    assert res["sr_diff_ci95"] == [1.0, 1.0] and res["mcnemar_p"] == 0.5    # 2 of 2 discordant: 2 * 1/4
    assert res["ar_diff"] > 0 and set(res["maps"]) == {"simple_room"}
    assert plot.stat().st_size > 0


def test_compare_refuses_an_absent_tracker_with_the_known_ones(tmp_path, capsys):
    out = tmp_path / "run"
    assert track_main(["--tracker", "idle", "--maps", "simple_room", "--episodes", "1", "--max-steps", "20",
                       "--jobs", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    assert compare_main([str(out), "--a", "idle", "--b", "oracle"]) == 2
    err = capsys.readouterr().err
    assert "no episodes of tracker 'oracle'" in err and "idle" in err
    assert compare_main([str(tmp_path / "nowhere")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
