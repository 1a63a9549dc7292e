"""bench.compare: the paired statistics against hand-computed cases, and clear errors on bad results."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from bench.compare import (EpisodeRow, compare, load_results, mcnemar_exact_p, pair, stratified_bootstrap,
                           trackers_in)

HEADER = ["tracker", "map", "episode", "seed", "AR", "EL", "success", "collisions", "seconds"]


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        for t, m, seed, ar, ok in rows:
            w.writerow([t, m, seed % 1000, seed, f"{ar:.3f}", 500, int(ok), 0, "1.00"])
    return path


def test_mcnemar_exact_matches_the_binomial_tail_by_hand():
    assert mcnemar_exact_p(0, 5) == pytest.approx(2 / 32)                 # 2 * (1/2)^5
    assert mcnemar_exact_p(1, 9) == pytest.approx(2 * (1 + 10) / 1024)    # 2 * P(X <= 1), n = 10
    assert mcnemar_exact_p(9, 1) == mcnemar_exact_p(1, 9)                 # two-sided: symmetric
    assert mcnemar_exact_p(3, 3) == 1.0 and mcnemar_exact_p(0, 0) == 1.0  # an even split / no discordant pair
    with pytest.raises(ValueError):
        mcnemar_exact_p(-1, 2)


def test_the_bootstrap_keeps_each_map_s_size():
    # map x: A always wins (diff 1), map y: never (diff 0): every stratified resample has mean 3 / 5
    diff = np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    strata = np.array(["x", "x", "x", "y", "y"])
    means = stratified_bootstrap(diff, strata, 200, np.random.default_rng(0))
    assert means.shape == (200,) and np.allclose(means, 0.6)
    with pytest.raises(ValueError, match="resamples"):
        stratified_bootstrap(diff, strata, 0, np.random.default_rng(0))


def test_pairs_are_matched_by_map_and_seed_and_the_rest_counted():
    rows = [EpisodeRow("a", "m", 1, 10.0, True), EpisodeRow("a", "m", 2, 20.0, True), EpisodeRow("a", "m", 3, 5.0, True),
            EpisodeRow("b", "m", 2, 8.0, False), EpisodeRow("b", "m", 1, 12.0, True), EpisodeRow("b", "n", 1, 1.0, False)]
    p = pair(rows, "a", "b")
    assert p.seeds.tolist() == [1, 2] and p.maps.tolist() == ["m", "m"]
    assert p.success_a.tolist() == [True, True] and p.success_b.tolist() == [True, False]
    assert p.reward_a.tolist() == [10.0, 20.0] and p.reward_b.tolist() == [12.0, 8.0]
    assert p.unpaired == 2                                   # a on m seed 3, b on n seed 1
    r = compare(p, resamples=500, seed=0)
    assert (r["pairs"], r["a_only"], r["b_only"], r["sr_a"], r["sr_b"], r["sr_diff"]) == (2, 1, 0, 1.0, 0.5, 0.5)
    assert r["ar_diff"] == pytest.approx(5.0) and r["mcnemar_p"] == 1.0
    assert r["sr_diff_ci95"][0] <= 0.5 <= r["sr_diff_ci95"][1]
    assert compare(p, resamples=500, seed=0) == r            # seeded: reproducible
    assert set(r["maps"]) == {"m"} and r["maps"]["m"]["pairs"] == 2
    with pytest.raises(ValueError, match="shares a map and a seed"):
        pair(rows, "a", "b", maps=["n"])                     # a never flew map n
    with pytest.raises(ValueError, match="no episodes of tracker 'c'"):
        pair(rows, "a", "c")
    with pytest.raises(ValueError, match="two different trackers"):
        pair(rows, "a", "a")


def test_results_are_read_from_files_and_folders_once_with_aliases(tmp_path):
    f = _write(tmp_path / "run1" / "results.csv", [("old", "m", 1000, 400.0, True), ("b", "m", 1000, 300.0, False)])
    _write(tmp_path / "run2" / "deep" / "results.csv", [("b", "m", 1001, 350.0, True)])
    rows = load_results([tmp_path, f], aliases={"old": "a"})     # run1's file twice: counted once
    assert len(rows) == 3 and trackers_in(rows) == ["a", "b"]
    assert {(r.tracker, r.seed, r.success) for r in rows} == {("a", 1000, True), ("b", 1000, False), ("b", 1001, True)}


def test_bad_results_get_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_results([tmp_path / "missing.csv"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no results.csv"):
        load_results([tmp_path / "empty"])
    other = tmp_path / "other.csv"
    other.write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        load_results([other])
    bad = _write(tmp_path / "bad.csv", [("a", "m", 1000, 1.0, True)])
    bad.write_text(bad.read_text().replace(",1,0,1.00", ",yes,0,1.00"))
    with pytest.raises(ValueError, match=r"bad.csv:2: unreadable"):
        load_results([bad])
    one = _write(tmp_path / "x" / "results.csv", [("a", "m", 1000, 1.0, True)])
    two = _write(tmp_path / "y" / "results.csv", [("a", "m", 1000, 1.0, False)])
    with pytest.raises(ValueError, match="appears twice with different outcomes"):
        load_results([one, two])
