"""`bench.coasting`: the loss bookkeeping and the predictors against hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.coasting import COLUMNS, coast, loss_errors, summarize

NAN = math.nan


def _row(t, visible, truth, state=(NAN, NAN, NAN, NAN), frame=(0.0, 0.0, 0.0)):
    return (t, float(visible), *truth, *state, *frame)


def _episode():
    """Seen at 0.0-0.1 s (the filter at the origin, 1 m/s along x), unseen 0.2-0.4 s, seen again,
    then lost once more with no filter running (not a loss)."""
    return np.array([
        _row(0.0, 1, (0.0, 0.0), (-0.1, 0.0, 1.0, 0.0)),
        _row(0.1, 1, (0.0, 0.0), (0.0, 0.0, 1.0, 0.0)),
        _row(0.2, 0, (0.1, 0.0), (0.1, 0.0, 1.0, 0.0)),
        _row(0.3, 0, (0.2, 0.0)),                           # the filter went out (NaN): no pipeline error
        _row(0.4, 0, (0.3, 1.0), (0.3, 0.5, 1.0, 0.0)),
        _row(0.5, 1, (0.3, 1.0)),
        _row(0.6, 0, (0.3, 1.0)),
    ])


def test_every_predictor_is_scored_on_the_streak_from_the_state_at_the_loss():
    losses, err = loss_errors(_episode(), taus_s=(1.0, math.inf))
    assert losses == 1
    assert set(err) == {"stay", "tau_1", "tau_inf", "pipeline"}
    t = [p[0] for p in err["stay"]]
    assert t == pytest.approx([0.1, 0.2, 0.3])
    assert [p[1] for p in err["stay"]] == pytest.approx([0.1, 0.2, math.hypot(0.3, 1.0)])
    assert [p[1] for p in err["tau_inf"]] == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)
    reach = 1.0 - math.exp(-0.1)                         # tau 1 s: 1 m/s x tau (1 - e^(-t / tau))
    assert err["tau_1"][0][1] == pytest.approx(0.1 - reach)
    assert np.asarray(err["pipeline"]) == pytest.approx(np.array([[0.1, 0.0], [0.3, 0.5]]))


def _placed(rows: np.ndarray, yaw: float, offset: tuple[float, float]) -> np.ndarray:
    """The same episode with its odometry frame placed at ``yaw``, ``offset`` in the world: the
    odometry-frame columns unchanged, the frame columns saying where they lie."""
    out = rows.copy()
    out[:, 8], out[:, 9], out[:, 10] = yaw, offset[0], offset[1]
    return out


def _walk_to_the_wall() -> np.ndarray:
    """The filter at the origin, 1 m/s along odometry x, lost at 0.1 s; unseen to 1.0 s while the
    truth turns left along a wall 0.4 m ahead."""
    rows = [_row(0.0, 1, (0.0, 0.0), (0.0, 0.0, 1.0, 0.0)), _row(0.1, 1, (0.1, 0.0), (0.1, 0.0, 1.0, 0.0))]
    for k in range(2, 11):
        t = 0.1 * k
        rows.append(_row(t, 0, (min(t, 0.3), max(0.0, t - 0.3))))
    return np.array(rows)


def test_slide_map_turns_along_the_world_wall_wherever_the_odometry_frame_lies():
    def wall_ahead(x, y):          # the wall 0.4 m ahead along odometry x, in the world frame
        return x < 0.4
    losses, err = loss_errors(_walk_to_the_wall(), taus_s=(3.0,), is_free=wall_ahead)
    assert losses == 1 and set(err) == {"stay", "tau_3", "pipeline", "slide_map"}
    slid, straight = np.asarray(err["slide_map"]), np.asarray(err["tau_3"])
    assert slid[-1, 1] < 0.5 * straight[-1, 1]                 # along the wall, near the walker
    # the same flight with its odometry frame turned 90 deg and shifted: the wall moves with it
    yaw, off = math.pi / 2, (5.0, -2.0)

    def wall_placed(x, y):
        return (y - off[1]) < 0.4          # odometry x lies along world +y from (5, -2)
    _, err2 = loss_errors(_placed(_walk_to_the_wall(), yaw, off), taus_s=(3.0,), is_free=wall_placed)
    np.testing.assert_allclose(np.asarray(err2["slide_map"]), slid, atol=1e-9)
    # open space: the slide is the shipped coasting (stepped at 0.05 s instead of integrated)
    _, err3 = loss_errors(_walk_to_the_wall(), taus_s=(3.0,), is_free=lambda x, y: True)
    np.testing.assert_allclose(np.asarray(err3["slide_map"]), straight, atol=0.01)


def test_coast_decays_toward_tau_times_the_speed():
    assert coast(np.zeros(2), np.array([2.0, 0.0]), 100.0, 3.0) == pytest.approx([6.0, 0.0])
    assert coast(np.ones(2), np.array([0.0, -1.0]), 2.0, math.inf) == pytest.approx([1.0, -1.0])


def test_summary_bins_by_time_since_the_loss_and_leaves_empty_bins_null():
    losses, err = loss_errors(_episode(), taus_s=(3.0,))
    res = summarize(losses, err, edges_s=(0.0, 0.15, 1.0, math.inf))
    assert res["bins_s"] == ["0-0.15", "0.15-1", "1+"]
    stay = res["predictors"]["stay"]
    assert stay["0-0.15"] == {"n": 1, "median_m": 0.1, "mean_m": 0.1}
    assert stay["0.15-1"]["n"] == 2 and stay["0.15-1"]["median_m"] == pytest.approx((0.2 + math.hypot(0.3, 1)) / 2, abs=1e-3)
    assert stay["1+"] == {"n": 0, "median_m": None, "mean_m": None}


def test_bad_rows_and_taus_are_named():
    with pytest.raises(ValueError, match=str(len(COLUMNS))):
        loss_errors(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="tau"):
        loss_errors(_episode(), taus_s=(0.0,))
