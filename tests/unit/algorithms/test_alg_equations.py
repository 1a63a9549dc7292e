"""Each paper equation against a hand-computed case."""

import math

import numpy as np
import pytest

from algorithms.perception.ema import EMAConfig, PrototypeUpdater
from algorithms.perception.matching import cosine_similarity, match_prototype
from algorithms.perception.prototype import aggregate_prototype
from algorithms.tracking.kalman import ConfidenceKalman, KalmanConfig, sigma2


def test_sigma2_eq8_hand_values():
    assert sigma2(0.4) == pytest.approx(0.5)                       # c = gamma
    assert sigma2(0.5) == pytest.approx(1 / (1 + math.exp(1.5)))   # 15 * 0.1 = 1.5
    assert sigma2(0.0) == pytest.approx(1 / (1 + math.exp(-6.0)))  # 0.99753
    assert sigma2(1.0) == pytest.approx(1 / (1 + math.exp(9.0)))   # 1.234e-4
    assert sigma2(1e6) == pytest.approx(0.0) and sigma2(-1e6) == pytest.approx(1.0)  # no overflow
    assert sigma2(0.3, lam=13, gamma=0.3) == pytest.approx(0.5)


def test_eq3_aggregation_tiny_vectors():
    f_ref = np.array([1.0, 0.0])
    f_aug = np.array([[0.0, 1.0], [0.0, 3.0]])       # mean (0, 2)
    out = aggregate_prototype(f_ref, f_aug)           # (1, 2) / sqrt(5)
    np.testing.assert_allclose(out, np.array([1.0, 2.0]) / math.sqrt(5))
    np.testing.assert_allclose(aggregate_prototype(np.array([3.0, 4.0]), None), [0.6, 0.8])
    with pytest.raises(ValueError):
        aggregate_prototype(f_ref, np.ones((2, 3)))


def test_eq4_cosine_and_threshold():
    proto = np.array([1.0, 0.0, 0.0])
    feats = np.array([[1.0, 1.0, 0.0], [0.0, 2.0, 0.0], [3.0, 0.0, 4.0]])
    s = cosine_similarity(proto, feats)
    np.testing.assert_allclose(s, [1 / math.sqrt(2), 0.0, 0.6])
    r = match_prototype(proto, feats, eta_s=0.5)
    assert r.index == 0 and r.margin == pytest.approx(1 / math.sqrt(2) - 0.6)
    assert match_prototype(proto, feats, eta_s=0.75).index is None   # best 0.707 not above 0.75
    assert match_prototype(proto, np.zeros((0, 3))).index is None
    with pytest.raises(ValueError):
        cosine_similarity(proto, np.zeros((1, 3)))


def test_eq9_ema_step_and_update():
    p, f = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    np.testing.assert_allclose(PrototypeUpdater.ema_step(p, f, 0.8), [0.8, 0.2])
    up = PrototypeUpdater(p, EMAConfig(mode="ema", beta=0.8, gated=False))
    assert up.propose(f).applied
    np.testing.assert_allclose(up.vector, np.array([0.8, 0.2]) / math.hypot(0.8, 0.2), rtol=1e-6)


def test_a_reset_prototype_starts_the_running_average_again():
    # nine updates toward a look-alike, then reset to the anchor (the anchor switch): the next
    # update averages the anchor with the new view, not the look-alike's mean with it
    up = PrototypeUpdater(np.array([1.0, 0.0, 0.0]), EMAConfig(mode="average", gated=False))
    for _ in range(9):
        up.propose(np.array([0.0, 1.0, 0.0]))
    assert up.vector[1] > 0.9
    up.set_vector(up.anchor)
    up.propose(np.array([1.0, 0.0, 0.0]))
    assert np.allclose(up.vector, [1.0, 0.0, 0.0])          # (anchor + view) / 2, normalised
    up.propose(np.array([0.0, 0.0, 1.0]))
    assert np.allclose(up.vector, np.array([2.0, 0.0, 1.0]) / math.sqrt(5.0))   # mean of three


def test_average_and_none_modes():
    up = PrototypeUpdater(np.array([1.0, 0.0]), EMAConfig(mode="average", gated=False))
    up.propose(np.array([0.0, 1.0]))
    np.testing.assert_allclose(up.vector, np.array([0.5, 0.5]) / math.hypot(0.5, 0.5), rtol=1e-6)
    frozen = PrototypeUpdater(np.array([1.0, 0.0]), EMAConfig(mode="none"))
    d = frozen.propose(np.array([0.0, 1.0]))
    assert not d.applied and d.reason == "mode_none"
    np.testing.assert_allclose(frozen.vector, [1.0, 0.0])


def test_kalman_gain_shrinks_with_confidence():
    gains = []
    for c in (1.0, 0.7, 0.55):
        kf = ConfidenceKalman(KalmanConfig(eta_c=0.5))
        kf.reset(np.array([100.0, 80.0, 20.0, 50.0]))
        kf.predict(1 / 30)
        assert kf.update(np.array([104.0, 80.0, 20.0, 50.0]), c)
        gains.append(kf.last_gain[0, 0])
    assert gains[0] > gains[1] > gains[2] > 0
    # R is sigma^2(c) * s^2 + floor^2 with s = sqrt(w h) = sqrt(1000)
    kf = ConfidenceKalman(KalmanConfig(r_floor_px=0.5))
    kf.reset(np.array([0.0, 0.0, 20.0, 50.0]))
    assert kf.measurement_noise(0.4)[0, 0] == pytest.approx(0.5 * 1000 + 0.25)


def test_kalman_refuses_below_eta_c_and_coasts():
    kf = ConfidenceKalman(KalmanConfig(eta_c=0.5))
    kf.reset(np.array([10.0, 10.0, 10.0, 10.0]))
    for i in range(1, 11):  # move +3 px per 0.1 s = 30 px/s
        kf.predict(0.1)
        kf.update(np.array([10.0 + 3 * i, 10.0, 10.0, 10.0]), 0.95)
    v = kf.velocity[0]
    assert 20 < v < 40
    before = kf.box.copy()
    assert not kf.update(np.array([500.0, 500.0, 10.0, 10.0]), 0.3)   # refused
    np.testing.assert_allclose(kf.box, before)
    ahead = kf.extrapolate(0.5)
    np.testing.assert_allclose(kf.box, before)                         # not mutated
    assert ahead[0] == pytest.approx(before[0] + 0.5 * v)
    kf.predict(0.5)
    np.testing.assert_allclose(kf.box, ahead)


def test_kalman_linear_ignores_confidence_and_none_passes_through():
    g = []
    for c in (1.0, 0.55):
        kf = ConfidenceKalman(KalmanConfig(mode="linear"))
        kf.reset(np.array([100.0, 80.0, 20.0, 50.0]))
        kf.predict(1 / 30)
        kf.update(np.array([104.0, 80.0, 20.0, 50.0]), c)
        g.append(kf.last_gain[0, 0])
    assert g[0] == pytest.approx(g[1])
    kf = ConfidenceKalman(KalmanConfig(mode="none"))
    kf.reset(np.array([1.0, 2.0, 3.0, 4.0]))
    kf.update(np.array([5.0, 6.0, 7.0, 8.0]), 0.9)
    kf.predict(1.0)
    np.testing.assert_allclose(kf.extrapolate(2.0), [5, 6, 7, 8])


def test_kalman_dt_is_used():
    a, b = ConfidenceKalman(), ConfidenceKalman()
    for kf in (a, b):
        kf.reset(np.array([0.0, 0.0, 10.0, 10.0]))
    for kf, dt in ((a, 0.1), (b, 0.2)):
        for i in range(1, 8):
            kf.predict(dt)
            kf.update(np.array([10.0 * i, 0.0, 10.0, 10.0]), 1.0)  # 10 px per step
    assert a.velocity[0] == pytest.approx(2 * b.velocity[0], rel=0.1)  # px/s, not px/frame
