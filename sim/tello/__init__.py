"""Tello SDK emulator (UDP) for end-to-end tests with djitellopy; see `sim.tello.emulator`."""
