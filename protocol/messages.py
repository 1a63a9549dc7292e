"""Message types that cross a process or a network.

Every message is a frozen, keyword-only msgspec Struct, tagged with its `kind`, carrying:
- `v`: schema version (see `protocol.version`);
- `seq`: the publisher's own message counter;
- `stamp`: publisher's `time.monotonic()` seconds when the message was made. Monotonic clocks
  are per host: compare a stamp only with the same host's clock. Results are joined with frames
  through `frame_seq`, and the service measures ages against its own arrival stamp of that frame;
- `frame_seq`: the video frame the content refers to (-1 where none).

Boxes are `[cx, cy, w, h]` in pixels of the frame described by `frame_width` x `frame_height`
(see docs/CONVENTIONS.md). Velocities are m/s and rad/s, signs as Tello `rc`.
"""
from __future__ import annotations

from typing import Optional

import msgspec

from protocol.version import SCHEMA_VERSION

Box = tuple[float, float, float, float]


class _Base(msgspec.Struct, frozen=True, kw_only=True, tag_field="kind"):
    v: int = SCHEMA_VERSION
    seq: int = 0
    stamp: float = 0.0
    frame_seq: int = -1


class FrameHeader(_Base, tag="frame"):
    """Header of a raw frame; the pixel buffer follows it on the wire (see `codec.encode_frame`).

    `stamp` is the service's monotonic time when the frame's last byte arrived; `wall` the wall
    clock then (for logs). `scale` is width / source width (workers may get a downscaled copy).
    """

    vehicle: str
    wall: float
    width: int
    height: int
    pixel_format: str = "rgb24"
    scale: float = 1.0


class CategoryLabels(_Base, tag="labels"):
    """Simulator category sensor: uint8 label image (0 background, 1..K anonymous instances).

    Never identifies the target; instances are ordered by position only.
    """

    width: int
    height: int
    data: bytes


class CandidateMsg(msgspec.Struct, frozen=True, kw_only=True):
    box: Box
    score: float = 1.0
    similarity: float = 0.0


class Detections(_Base, tag="detections"):
    """Candidates of the target's category in one frame and their prototype similarities."""

    frame_width: int
    frame_height: int
    candidates: list[CandidateMsg] = []
    best: Optional[int] = None  # index into candidates of the match above eta_s, else None
    prototype_version: int = 0
    latency_ms: float = 0.0
    # descriptor features of the candidates: (len(candidates), feature_dims) float32 little-endian,
    # so the tracking worker runs the same matching on them as the lock-step pipeline
    features: bytes = b""
    feature_dims: int = 0


class PrototypeUpdate(_Base, tag="prototype"):
    """A prototype vector (float32 little-endian bytes, L2-normalised) and where it came from."""

    version: int
    dims: int
    vector: bytes
    source: str = "offline"  # "offline" (new target) | "ema" | "average" (updates) | "current" (periodic)
    descriptor: str = ""

    def __post_init__(self) -> None:
        # refused at decoding (MessageDecoder counts it "invalid"), not deep in a worker's step
        if self.dims < 1 or len(self.vector) != 4 * self.dims:
            raise ValueError(f"prototype of {self.dims} dims must carry {4 * max(self.dims, 0)} bytes, "
                             f"got {len(self.vector)}")


class TrackState(_Base, tag="track"):
    """Tracking worker output for one frame.

    `phase` is one of "detect", "track", "predict", "plan". `box` is the filtered box (None when
    no estimate exists); `kalman` the 8-D state [x, y, w, h, dx, dy, dw, dh] (px, px/s) used by
    the service to extrapolate the box to the present; `events` the phase transitions this step.
    `plan_box` (predict / plan with world-frame coasting): the box the planner is conditioned on,
    between the last sighting and the prediction `box` (None: plan on `box`). `lateral` (track /
    predict): the sideways speed the pipeline adds to the box controller's command, m/s, + =
    right (the peek's slide away from the side a partly hidden target walked behind,
    `algorithms/control/peek.py`; 0 when off); the merge adds it.
    """

    phase: str
    frame_width: int
    frame_height: int
    box: Optional[Box] = None
    plan_box: Optional[Box] = None
    confidence: float = 0.0
    kalman: Optional[tuple[float, ...]] = None
    lost_frames: int = 0
    events: list[str] = []
    latency_ms: float = 0.0
    lateral: float = 0.0


class PlannedPath(_Base, tag="plan"):
    """A recovery path from the planner: waypoints (x forward, y left; metres) in the body frame
    of the drone at the moment of `frame_seq`. `status`: "active", "direct" (no path: the line to
    the target is predicted clear, pursue the predicted box; sent only by a planner worker run
    with `--direct`), "abandoned", "gave_up".
    `look_at`: where the predicted box puts the hidden target (same frame, metres): the follower
    keeps the camera on it (None: yaw along the path)."""

    plan_id: int
    waypoints: list[tuple[float, float]] = []
    look_at: Optional[tuple[float, float]] = None
    status: str = "active"
    reason: str = ""
    latency_ms: float = 0.0


class VelocityCommand(_Base, tag="cmd"):
    """Command actually sent to the vehicle. `source`: "track", "plan", "hover", "land", "idle".

    `flown`: the motion the vehicle itself reported when this command was sent (its velocity
    telemetry, same order, units and signs as the command), or None when it reports none. The
    tracking worker dead-reckons on it when present (an obstacle that stops the drone makes the
    command wrong), else on the command. Optional: older senders omit it."""

    v_forward: float
    v_lateral: float
    v_vertical: float
    yaw_rate: float
    source: str
    rc: tuple[int, int, int, int] = (0, 0, 0, 0)
    reason: str = ""
    flown: Optional[tuple[float, float, float, float]] = None


class Health(_Base, tag="health"):
    """Periodic worker health: step rate (Hz), step latency percentiles (ms), error counters."""

    worker: str
    pid: int
    state: str = "running"
    steps: int = 0
    rate_hz: float = 0.0
    p50_ms: float = 0.0
    p99_ms: float = 0.0
    errors: int = 0
    dropped: int = 0


class Telemetry(_Base, tag="telemetry"):
    """Service telemetry (>= 10 Hz)."""

    vehicle: str
    lifecycle: str
    phase: str
    armed: bool
    flying: bool
    box: Optional[Box] = None
    confidence: float = 0.0
    command: Optional[VelocityCommand] = None
    frame_rate_hz: float = 0.0
    command_rate_hz: float = 0.0
    latency_p50_ms: float = 0.0
    latency_p99_ms: float = 0.0
    battery: int = -1
    workers: dict[str, str] = {}
    dropped: dict[str, int] = {}
    events: list[str] = []  # tracking phase transitions since the previous telemetry message


class OperatorRequest(_Base, tag="op_request"):
    """An operator request for `vehicle`. `auth` is HMAC-SHA256 (hex) over `signing_bytes()`, keyed
    with the service's shared secret. `wall` (s since the epoch) and `nonce` bound replay (the
    service refuses old, reused, or another vehicle's)."""

    op: str
    request_id: str
    wall: float
    nonce: str
    vehicle: str = ""
    payload: bytes = b""
    auth: str = ""

    def signing_bytes(self) -> bytes:
        """Canonical bytes covered by the HMAC: every field except `auth`."""
        return msgspec.msgpack.encode(
            ["op_request", self.v, self.vehicle, self.op, self.request_id, self.wall, self.nonce, self.payload]
        )


class OperatorReply(_Base, tag="op_reply"):
    """The service's answer to one request (`request_id`). `auth` is HMAC-SHA256 (hex) over
    `signing_bytes(request_nonce)` with the same secret, so a client knows the answer is the
    service's and to its own request ("" when the service has no secret to sign with)."""

    request_id: str
    ok: bool
    message: str = ""
    status: dict[str, str] = {}
    auth: str = ""

    def signing_bytes(self, request_nonce: str) -> bytes:
        """Canonical bytes covered by the HMAC: every field except `auth`, and the request's nonce."""
        return msgspec.msgpack.encode(
            ["op_reply", self.v, self.request_id, request_nonce, self.ok, self.message,
             sorted(self.status.items())]
        )


MESSAGE_TYPES: tuple[type, ...] = (
    FrameHeader, CategoryLabels, Detections, PrototypeUpdate, TrackState, PlannedPath,
    VelocityCommand, Health, Telemetry, OperatorRequest, OperatorReply,
)
