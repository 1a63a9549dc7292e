"""Tracking: correlation-filter SOT, confidence-aware Kalman filter, life-cycle state machine."""
