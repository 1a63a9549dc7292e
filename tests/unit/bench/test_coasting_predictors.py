"""`bench.coasting`: the loss bookkeeping and the predictors against hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.coasting import COLUMNS, coast, loss_errors, summarize

NAN = math.nan


def _row(t, visible, truth, state=(NAN, NAN, NAN, NAN)):
    return (t, float(visible), *truth, *state)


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
