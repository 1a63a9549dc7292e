"""bench.failures: the class of a failed episode read from its trace (pure logic on hand-made rows)."""
import numpy as np
import pytest

from bench.failures import FAILURE_KINDS, classify, lost_step, montage, topdown
from bench.track import TRACE_COLUMNS


def _rows(n_seen: int, n_lost: int, *, iou: float = 0.8, rho: float = 2.5, theta: float = 0.0,
          phase_lost: str = "predict", rho_lost: float | None = None, theta_lost: float | None = None):
    """``n_seen`` visible steps tracked with ``iou``, then ``n_lost`` invisible ones."""
    rows = []
    for k in range(n_seen + n_lost):
        seen = k < n_seen
        r = rho if seen or rho_lost is None else rho_lost
        t = theta if seen or theta_lost is None else theta_lost
        row = dict(step=k, phase="track" if seen else phase_lost, iou=iou if seen else 0.0, visible=int(seen),
                   visible_fraction=1.0 if seen else 0.05, rho_m=r, theta_deg=t, similarity=0.9,
                   confidence=0.9, v_forward=0.0, v_lateral=0.0, v_vertical=0.0, yaw_rate=0.0)
        rows.append(tuple(row[c] for c in TRACE_COLUMNS))
    return rows


def test_the_loss_is_the_last_visible_step_before_the_final_streak():
    rows = _rows(30, 50)
    assert lost_step(rows) == 29
    assert lost_step(_rows(0, 10)) == -1


@pytest.mark.parametrize("kwargs, kind", [
    (dict(iou=0.0), "identity"),                                     # following someone else
    (dict(phase_lost="track"), "wrong_lock"),                        # TRACK while the target is gone
    (dict(rho_lost=0.4), "overshoot"),                               # flew past / into it
    (dict(theta_lost=40.0), "out_of_view"),                          # walked out of the image
    (dict(rho_lost=9.0), "out_of_view"),                             # ... or beyond the range limit
    (dict(), "hidden"),                                              # behind something, in view
])
def test_each_failure_class_from_a_scripted_trace(kwargs, kind):
    report = classify(_rows(30, 50, **kwargs))
    assert report.kind == kind and kind in FAILURE_KINDS
    assert report.lost_step == 29 and report.phase_after == (kwargs.get("phase_lost", "predict"))
    assert set(report.as_dict()) >= {"kind", "lost_step", "rho_m", "theta_deg", "visible_fraction", "min_rho_m"}


def test_bad_traces_and_tiles_are_refused_clearly():
    with pytest.raises(ValueError, match="empty"):
        classify([])
    with pytest.raises(ValueError, match="values"):
        classify([(0, "track", 0.5)])
    with pytest.raises(ValueError, match="no tiles"):
        montage([])
    with pytest.raises(ValueError, match="differ"):
        montage([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)])
    m = montage([np.full((4, 6, 3), k, np.uint8) for k in range(5)], columns=4)
    assert m.shape == (8, 24, 3) and m[4:, 6:].max() == 0              # padded with black


def test_a_policy_without_boxes_is_not_called_an_identity_failure():
    rows = _rows(30, 50, iou=-1.0)                                   # oracle / idle: no pipeline box
    rows = [tuple(-1.0 if c == "iou" else v for c, v in zip(TRACE_COLUMNS, r)) for r in rows]
    assert classify(rows).kind == "hidden"
    assert classify(_rows(0, 50)).kind == "identity"                  # never seen at all


def test_the_top_down_view_draws_paths_with_or_without_a_prediction():
    from types import SimpleNamespace
    wall = SimpleNamespace(cx=0.0, cy=0.0, hx=4.0, hy=0.15)
    t = np.linspace(0, 1, 40)[:, None]
    drone = np.hstack([-2 + 2 * t, 1.5 + 0 * t])
    target = np.hstack([-4.5 + 3 * t, -1 + 0 * t])
    predicted = target + 0.3
    predicted[:10] = np.nan                                          # no filter yet
    image = topdown([wall], drone, target, predicted, lost=20, title="x")
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3 and image.std() > 10
    with pytest.raises(ValueError, match="same number"):
        topdown([wall], drone, target[:5], predicted, lost=20)


def test_a_target_lost_on_the_last_step_is_classified_from_the_closing_row():
    # bench.track closes each trace with the state the last action led to: an episode that ran its
    # length but ended with the target out of view is read from that row, not from a visible one
    rows = _rows(499, 1, theta_lost=40.0)
    report = classify(rows)
    assert report.lost_step == 498 and report.kind == "out_of_view" and report.theta_deg == 40.0
