"""The emulated Tello's kinematics: `rc` sticks -> first-order velocity -> pose (pure).

World frame as in docs/CONVENTIONS.md: x east, y north, z up (m), yaw CCW from
+x (rad). `rc a b c d` (each -100..100): a lateral (+ right), b forward,
c vertical (+ up), d yaw rate (+ clockwise seen from above).
Tello state fields are relative to the take-off heading and in Tello units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace


@dataclass(frozen=True, slots=True)
class DroneLimits:
    """Stick 100 -> these rates; `tau_s` is the velocity time constant."""

    max_speed: float = 1.0  # m/s, forward/lateral
    max_climb: float = 1.0  # m/s
    max_yaw_rate: float = math.radians(100.0)  # rad/s
    tau_s: float = 0.15
    takeoff_height: float = 0.8  # m
    max_height: float = 10.0
    battery_drain_per_s: float = 100.0 / (13 * 60)  # % per flying second


@dataclass(frozen=True, slots=True)
class DroneState:
    """Snapshot of the emulated drone (what a camera function receives)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0  # height above ground, m
    yaw: float = 0.0  # rad, CCW from +x
    vx: float = 0.0  # world m/s
    vy: float = 0.0
    vz: float = 0.0
    yaw_rate: float = 0.0  # rad/s, CCW positive
    flying: bool = False
    battery: float = 87.0  # %
    flight_time: float = 0.0  # s with motors on
    yaw0: float = 0.0  # heading at take-off (Tello yaw is relative to it)
    rc: tuple[int, int, int, int] = (0, 0, 0, 0)
    t: float = 0.0  # simulated seconds since start

    # -- Tello telemetry ----------------------------------------------------------------
    def tello_yaw_deg(self) -> int:
        """Tello yaw: degrees, + clockwise, relative to the take-off heading, -180..180."""
        d = -math.degrees(self.yaw - self.yaw0)
        return int(round((d + 180.0) % 360.0 - 180.0))

    def body_velocity(self) -> tuple[float, float]:
        """(forward, right) velocity in m/s."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.vx * c + self.vy * s, self.vx * s - self.vy * c

    def tello_state_line(self) -> str:
        """One state datagram in the Tello SDK 2.0 format (speeds in dm/s, accel in mg)."""
        fwd, right = self.body_velocity()
        h_cm = int(round(self.z * 100))
        return (
            "mid:-1;x:-100;y:-100;z:-100;mpry:-1,-1,-1;"  # mission pads off, as a Tello sends
            f"pitch:0;roll:0;yaw:{self.tello_yaw_deg()};"
            f"vgx:{int(round(fwd * 10))};vgy:{int(round(right * 10))};vgz:{int(round(-self.vz * 10))};"
            f"templ:60;temph:62;tof:{h_cm + 10 if self.flying else 10};h:{h_cm};"
            f"bat:{int(self.battery)};baro:{self.z + 100.0:.2f};time:{int(self.flight_time)};"
            f"agx:0.00;agy:0.00;agz:-1000.00;\r\n"
        )


@dataclass(slots=True)
class Drone:
    """Mutable emulated drone; not thread-safe (the emulator holds a lock around it)."""

    limits: DroneLimits = field(default_factory=DroneLimits)
    state: DroneState = field(default_factory=DroneState)

    def rc(self, a: int, b: int, c: int, d: int) -> None:
        """Set the sticks (clamped to -100..100); they hold until the next rc."""
        clamp = lambda v: max(-100, min(100, int(v)))  # noqa: E731
        self.state = replace(self.state, rc=(clamp(a), clamp(b), clamp(c), clamp(d)))

    def takeoff(self) -> None:
        s = self.state
        if not s.flying:
            self.state = replace(s, flying=True, z=self.limits.takeoff_height, yaw0=s.yaw, rc=(0, 0, 0, 0))

    def land(self) -> None:
        self.state = replace(self.state, flying=False, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0, rc=(0, 0, 0, 0))

    def move_body(self, forward: float, right: float, up: float) -> None:
        """Instant relative move (SDK `forward 50` etc.), metres."""
        s = self.state
        c, si = math.cos(s.yaw), math.sin(s.yaw)
        z = min(self.limits.max_height, max(0.1, s.z + up))
        self.state = replace(s, x=s.x + forward * c + right * si, y=s.y + forward * si - right * c, z=z)

    def rotate(self, cw_deg: float) -> None:
        """Instant rotation (SDK `cw 90` / `ccw 90`)."""
        self.state = replace(self.state, yaw=self.state.yaw - math.radians(cw_deg))

    def step(self, dt: float) -> DroneState:
        """Advance `dt` seconds; returns the new state."""
        s, lim = self.state, self.limits
        if dt <= 0:
            return s
        if not s.flying:
            self.state = replace(s, t=s.t + dt)
            return self.state
        a, b, c, d = s.rc
        co, si = math.cos(s.yaw), math.sin(s.yaw)
        fwd, right = b / 100 * lim.max_speed, a / 100 * lim.max_speed
        tvx, tvy = fwd * co + right * si, fwd * si - right * co
        tvz = c / 100 * lim.max_climb
        tyr = -d / 100 * lim.max_yaw_rate  # + clockwise stick -> negative CCW rate
        k = 1.0 - math.exp(-dt / lim.tau_s)
        vx, vy = s.vx + (tvx - s.vx) * k, s.vy + (tvy - s.vy) * k
        vz, yr = s.vz + (tvz - s.vz) * k, s.yaw_rate + (tyr - s.yaw_rate) * k
        z = min(lim.max_height, max(0.1, s.z + vz * dt))
        yaw = (s.yaw + yr * dt + math.pi) % (2 * math.pi) - math.pi
        self.state = replace(
            s,
            x=s.x + vx * dt,
            y=s.y + vy * dt,
            z=z,
            yaw=yaw,
            vx=vx,
            vy=vy,
            vz=vz,
            yaw_rate=yr,
            battery=max(0.0, s.battery - lim.battery_drain_per_s * dt),
            flight_time=s.flight_time + dt,
            t=s.t + dt,
        )
        return self.state
