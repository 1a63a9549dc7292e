"""Bad inputs get clear errors naming the field."""

import numpy as np
import pytest

from algorithms.control.pid import PIDConfig
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.ema import EMAConfig
from algorithms.tracking.kalman import ConfidenceKalman, KalmanConfig
from algorithms.types import Candidate, box_from_mask, iou, validate_box, xywh_to_xyxy, xyxy_to_xywh


def test_box_validation():
    with pytest.raises(ValueError, match="finite"):
        validate_box([1, np.nan, 3, 4])
    with pytest.raises(ValueError, match="width and height"):
        validate_box([1, 2, 0, 4])
    with pytest.raises(ValueError, match="shape"):
        validate_box([1, 2, 3])
    with pytest.raises(ValueError, match="Candidate.box"):
        Candidate(np.array([np.inf, 0, 1, 1]))


def test_box_helpers():
    b = np.array([10.0, 20.0, 4.0, 6.0])
    np.testing.assert_allclose(xywh_to_xyxy(b), [8, 17, 12, 23])
    np.testing.assert_allclose(xyxy_to_xywh(xywh_to_xyxy(b)), b)
    assert iou(b, b) == pytest.approx(1.0)
    assert iou(b, np.array([12.0, 20.0, 4.0, 6.0])) == pytest.approx(12 / 36)
    m = np.zeros((10, 10), bool)
    m[2:5, 3:9] = True
    np.testing.assert_allclose(box_from_mask(m), [6.0, 3.5, 6.0, 3.0])
    with pytest.raises(ValueError, match="zero area"):
        box_from_mask(np.zeros((4, 4), bool))


def test_descriptor_empty_crop_and_zero_mask():
    img = np.zeros((40, 40, 3), np.uint8)
    d = HSVStripeDescriptor()
    with pytest.raises(ValueError, match="empty crop"):
        d.describe(img, [Candidate(np.array([100.0, 100.0, 5.0, 5.0]))])
    mask = np.zeros((40, 40), bool)
    mask[0, 0] = True  # outside the box below
    with pytest.raises(ValueError, match="zero-area mask"):
        d.describe(img, [Candidate(np.array([20.0, 20.0, 6.0, 6.0]), mask=mask)])
    with pytest.raises(ValueError, match="uint8"):
        d.describe(img.astype(np.float32), [])


def test_config_validation_names_field():
    with pytest.raises(ValueError, match="KalmanConfig.mode"):
        KalmanConfig(mode="fancy")
    with pytest.raises(ValueError, match="EMAConfig.beta"):
        EMAConfig(beta=1.5)
    with pytest.raises(ValueError, match="PIDConfig.kp"):
        PIDConfig(kp=-1)
    kf = ConfidenceKalman()
    with pytest.raises(RuntimeError):
        kf.update(np.array([1.0, 1.0, 1.0, 1.0]), 0.9)
    kf.reset(np.array([1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="confidence"):
        kf.update(np.array([1.0, 1.0, 1.0, 1.0]), float("nan"))
    with pytest.raises(ValueError, match="dt"):
        kf.predict(-0.1)
