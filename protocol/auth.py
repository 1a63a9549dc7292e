"""HMAC-SHA256 credentials for operator requests and their replies (shared secret; no unpickling).

What they cover: an operator request (its vehicle, op, payload, wall-clock stamp and nonce) and the
service's reply to it. They do not cover the rest of the bus (frames, track states, plans, telemetry):
a Zenoh network that leaves the machine must be trusted, or protected with Zenoh's own TLS and
access control.
"""
from __future__ import annotations

import hashlib
import hmac
import math
import re
import secrets
import time
import uuid
from collections import OrderedDict
from typing import Optional

import msgspec

from protocol.messages import OperatorReply, OperatorRequest

_HEX_DIGEST = re.compile(r"[0-9a-f]{64}")


def make_request(op: str, secret: str, payload: bytes = b"", wall: Optional[float] = None,
                 vehicle: str = "") -> OperatorRequest:
    """A signed request for `op` (see protocol.keys.OPERATOR_OPS) to `vehicle`."""
    req = OperatorRequest(op=op, request_id=uuid.uuid4().hex, wall=time.time() if wall is None else wall,
                          nonce=secrets.token_hex(8), vehicle=vehicle, payload=payload)
    return msgspec.structs.replace(req, auth=signature(req, secret))


def signature(req: OperatorRequest, secret: str) -> str:
    return hmac.new(secret.encode(), req.signing_bytes(), hashlib.sha256).hexdigest()


def sign_reply(reply: OperatorReply, request_nonce: str, secret: str) -> OperatorReply:
    """`reply` with its `auth` set (unchanged, unsigned, without a secret)."""
    if not secret:
        return reply
    mac = hmac.new(secret.encode(), reply.signing_bytes(request_nonce), hashlib.sha256).hexdigest()
    return msgspec.structs.replace(reply, auth=mac)


def reply_is_authentic(reply: OperatorReply, req: OperatorRequest, secret: str) -> bool:
    """True iff `reply` answers `req` and is signed with `secret`."""
    if not secret or reply.request_id != req.request_id or not _HEX_DIGEST.fullmatch(reply.auth):
        return False
    mac = hmac.new(secret.encode(), reply.signing_bytes(req.nonce), hashlib.sha256).hexdigest()
    return hmac.compare_digest(reply.auth, mac)


class RequestVerifier:
    """Checks the HMAC, the vehicle, the clock skew of `wall`, and refuses a nonce seen before.

    Replays: a nonce is remembered as long as its request could pass the time window
    (``max_skew_s`` either side of now), so no request is accepted twice in one process; requests
    stamped more than ``restart_margin_s`` before the verifier was made (the service started) are
    refused, so none from before a restart is accepted either. Memory: at most ``memory`` nonces
    in the window; past that, requests are refused (a flood), never an old nonce forgotten.
    """

    def __init__(self, secret: str, max_skew_s: float = 30.0, memory: int = 4096, vehicle: str = "",
                 restart_margin_s: float = 1.0, started_wall: Optional[float] = None) -> None:
        self.secret = secret
        self.max_skew_s = max_skew_s
        self.vehicle = vehicle   # "": any (a verifier outside a service)
        self.restart_margin_s = restart_margin_s
        self.started_wall = time.time() if started_wall is None else started_wall
        self._seen: OrderedDict[str, float] = OrderedDict()   # nonce -> its request's wall, by arrival
        self._memory = memory

    def verify(self, req: OperatorRequest, now_wall: Optional[float] = None) -> Optional[str]:
        """None if the request is authentic and fresh, else the reason it is refused."""
        if not self.secret:
            return "service has no operator secret configured; every request is refused"
        if not req.auth:
            return "missing credential"
        if not _HEX_DIGEST.fullmatch(req.auth):
            return "malformed credential"
        if not hmac.compare_digest(req.auth, signature(req, self.secret)):
            return "bad credential"
        if self.vehicle and req.vehicle != self.vehicle:
            return f"request for vehicle {req.vehicle!r}, this is {self.vehicle!r}"
        now_wall = time.time() if now_wall is None else now_wall
        if not math.isfinite(req.wall) or abs(now_wall - req.wall) > self.max_skew_s:
            return f"request time off by {now_wall - req.wall:.0f} s (max {self.max_skew_s:.0f})"
        if req.wall < self.started_wall - self.restart_margin_s:
            return "request signed before this service started (re-send it)"
        self._forget_before(now_wall - self.max_skew_s)
        if req.nonce in self._seen:
            return "replayed request"
        if len(self._seen) >= self._memory:
            return f"too many requests ({self._memory} within {self.max_skew_s:.0f} s)"
        self._seen[req.nonce] = req.wall
        return None

    def _forget_before(self, oldest_wall: float) -> None:
        """Drop the nonces whose requests the time window refuses by now."""
        stale = [n for n, wall in self._seen.items() if wall < oldest_wall]
        for n in stale:
            del self._seen[n]
