"""HMAC-SHA256 credentials for operator requests (shared secret; no unpickling anywhere)."""
from __future__ import annotations

import hashlib
import hmac
import secrets
import time
import uuid
from collections import OrderedDict
from typing import Optional

import msgspec

from protocol.messages import OperatorRequest


def make_request(op: str, secret: str, payload: bytes = b"", wall: Optional[float] = None) -> OperatorRequest:
    """A signed request for `op` (see protocol.keys.OPERATOR_OPS)."""
    req = OperatorRequest(op=op, request_id=uuid.uuid4().hex, wall=time.time() if wall is None else wall,
                          nonce=secrets.token_hex(8), payload=payload)
    return msgspec.structs.replace(req, auth=signature(req, secret))


def signature(req: OperatorRequest, secret: str) -> str:
    return hmac.new(secret.encode(), req.signing_bytes(), hashlib.sha256).hexdigest()


class RequestVerifier:
    """Checks the HMAC, the clock skew of `wall`, and refuses a nonce seen before (replay)."""

    def __init__(self, secret: str, max_skew_s: float = 30.0, memory: int = 4096) -> None:
        self.secret = secret
        self.max_skew_s = max_skew_s
        self._seen: OrderedDict[str, None] = OrderedDict()
        self._memory = memory

    def verify(self, req: OperatorRequest, now_wall: Optional[float] = None) -> Optional[str]:
        """None if the request is authentic and fresh, else the reason it is refused."""
        if not self.secret:
            return "service has no operator secret configured; every request is refused"
        if not req.auth:
            return "missing credential"
        if not hmac.compare_digest(req.auth, signature(req, self.secret)):
            return "bad credential"
        now_wall = time.time() if now_wall is None else now_wall
        if abs(now_wall - req.wall) > self.max_skew_s:
            return f"request time off by {now_wall - req.wall:.0f} s (max {self.max_skew_s:.0f})"
        if req.nonce in self._seen:
            return "replayed request"
        self._seen[req.nonce] = None
        if len(self._seen) > self._memory:
            self._seen.popitem(last=False)
        return None
