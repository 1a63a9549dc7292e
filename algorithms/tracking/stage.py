"""The tracking stage of the OA-VAT loop: the single-object tracker T (the CPU correlation
filter, or ORTrack from a user's checkout) and the confidence-aware Kalman filter (Eqs. 6-9)
over [x, y, w, h, dx, dy, dw, dh]. Blocking: one tracker update per call (a few ms on a CPU).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from algorithms.tracking.kalman import ConfidenceKalman, KalmanConfig
from algorithms.tracking.ortrack import ORTrackConfig, ORTrackTracker
from algorithms.tracking.sot import DCFConfig, DCFTracker

__all__ = ["TrackOutput", "TrackingStage"]


@dataclass(frozen=True)
class TrackOutput:
    box: np.ndarray | None           # tracker measurement z_t (None when not run)
    confidence: float
    filtered_box: np.ndarray | None  # Kalman estimate after this step


class TrackingStage:
    """Tracker T (`DCFTracker`, or `ORTrackTracker` for an `ORTrackConfig`) + confidence-aware
    Kalman filter. No knowledge of the prototype except
    through the ``appearance`` callback given to the tracker."""

    def __init__(self, tracker: DCFConfig | ORTrackConfig | None = None, kalman: KalmanConfig | None = None) -> None:
        if isinstance(tracker, ORTrackConfig):  # loads the user's checkout and weights here
            self.tracker: DCFTracker | ORTrackTracker = ORTrackTracker(tracker)
        else:
            self.tracker = DCFTracker(tracker)
        self.kalman = ConfidenceKalman(kalman)

    def acquire(self, image: np.ndarray, box: np.ndarray) -> None:
        """(Re-)initialise tracker and Kalman on ``box`` (reset on re-acquisition)."""
        self.tracker.init(image, box)
        self.kalman.reset(box)

    def track(self, image: np.ndarray, dt: float) -> TrackOutput:
        """Kalman predict(dt), tracker update; Kalman update if c_t >= eta_c."""
        self.kalman.predict(dt)
        z, c = self.tracker.update(image)
        self.kalman.update(z, c)  # refuses itself below eta_c
        return TrackOutput(z, c, self.kalman.box)

    def measure(self, image: np.ndarray, dt: float) -> tuple[np.ndarray, float]:
        """Kalman predict(dt) and tracker update, *without* the Kalman correction."""
        self.kalman.predict(dt)
        return self.tracker.update(image)

    def correct(self, z: np.ndarray, c: float) -> bool:
        """Kalman update with measurement ``z`` (refused below eta_c)."""
        return self.kalman.update(z, c)

    def snap(self, image: np.ndarray, box: np.ndarray) -> None:
        """Re-initialise only the tracker on ``box`` (drift correction; Kalman keeps its velocity)."""
        self.tracker.init(image, box)

    def coast(self, dt: float) -> np.ndarray | None:
        """Prediction only (target not observed)."""
        return self.kalman.predict(dt)

