"""`oavat operator`: the remote operator client.

    oavat operator [--connect tcp/HOST:7447] [--secret S | $OAVAT_SECRET] status
    oavat operator set-target IMAGE      (PNG/JPEG of the person or object to follow)
    oavat operator arm | disarm | takeoff | land | estop
    oavat operator watch                 (live one-line telemetry until Ctrl-C)

Requests are signed with HMAC-SHA256 over the request (protocol.auth), and so are the service's
replies: a reply that is not signed with the same secret, or answers another request, is never
taken as accepted (with a wrong secret the refusal itself cannot be verified: it is shown as an
unverified refusal). Exit code 0 when the service accepted the request, 1 when it refused it (or
no reply could be verified), 2 when nobody answered or the command line / the bus is unusable.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional

from protocol import Keys, MessageDecoder, OperatorReply, Telemetry, encode
from protocol.auth import make_request, reply_is_authentic
from protocol.bus import BusConfig, BusUnavailable, add_bus_args, bus_from_args, open_session

OPS = {"status": "status", "set-target": "set_target", "arm": "arm", "disarm": "disarm",
       "takeoff": "takeoff", "land": "land", "estop": "estop"}


UNVERIFIED = "unverified reply (not signed with this secret; wrong secret?): "


def request(bus: BusConfig, vehicle: str, op: str, secret: str, payload: bytes = b"",
            timeout_s: float = 40.0, connect_timeout: float = 10.0) -> Optional[OperatorReply]:
    """Send one signed request and wait for the reply (blocks up to about `timeout_s`); None if
    nobody answered. Only a reply signed with `secret` that answers this request may be ok; the
    others come back as refusals whose message starts with `UNVERIFIED`."""
    keys = Keys(vehicle)
    session = open_session(bus, retry_s=connect_timeout)
    try:
        dec = MessageDecoder(OperatorReply)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:  # the route to the service may take a moment
            req = make_request(op, secret, payload, vehicle=vehicle)   # signed afresh: each try is in time
            unverified: Optional[OperatorReply] = None
            for reply in session.get(keys.operator(op), payload=encode(req), timeout=left):
                if reply.ok is None:   # an error reply: carries no signature
                    text = reply.err.payload.to_bytes().decode(errors="replace")
                    unverified = unverified or OperatorReply(request_id=req.request_id, ok=False,
                                                             message=UNVERIFIED + text)
                    continue
                answer = dec.decode(reply.ok.payload.to_bytes())
                if answer is None:
                    continue
                if reply_is_authentic(answer, req, secret):
                    return answer
                unverified = unverified or OperatorReply(request_id=req.request_id, ok=False,
                                                         message=UNVERIFIED + answer.message)
            if unverified is not None:
                return unverified
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
        return None
    finally:
        session.close()


def _watch(bus: BusConfig, vehicle: str, connect_timeout: float) -> int:
    session = open_session(bus, retry_s=connect_timeout)
    dec = MessageDecoder(Telemetry)

    def show(sample) -> None:
        t = dec.decode(sample.payload.to_bytes())
        if t is None:
            return
        cmd = t.command
        print(f"\r{t.lifecycle:8} phase={t.phase:8} conf={t.confidence:4.2f} "
              f"fps={t.frame_rate_hz:5.1f} cmd={cmd.source if cmd else '-':6} "
              f"p99={t.latency_p99_ms:5.1f}ms bat={t.battery:3d} workers={t.workers}", end="", flush=True)

    session.declare_subscriber(Keys(vehicle).telemetry, show)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print()
        return 0
    finally:
        session.close()


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="oavat operator", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--vehicle", default="tello")
    parser.add_argument("--secret", default=os.environ.get("OAVAT_SECRET", ""))
    parser.add_argument("--timeout", type=float, default=40.0)
    add_bus_args(parser)
    parser.add_argument("op", choices=sorted(OPS) + ["watch"])
    parser.add_argument("image", nargs="?", help="reference image for set-target")
    args = parser.parse_args(argv)
    if not args.connect and not args.listen:
        args.connect = ["tcp/127.0.0.1:7447"]
    try:   # a bad vehicle name or endpoint: one line and exit 2, never a traceback read as "refused"
        Keys(args.vehicle)
        bus = bus_from_args(args)
        if args.op == "watch":
            return _watch(bus, args.vehicle, args.connect_timeout)
    except (ValueError, BusUnavailable) as exc:
        print(f"oavat operator: {exc}", file=sys.stderr)
        return 2
    payload = b""
    if args.op == "set-target":
        if not args.image:
            parser.error("set-target needs an IMAGE")
        path = Path(args.image)
        if not path.is_file():
            print(f"oavat operator: no such image: {path}", file=sys.stderr)
            return 2
        payload = path.read_bytes()
    if not args.secret:
        print("oavat operator: no secret (use --secret or OAVAT_SECRET); the service will refuse", file=sys.stderr)
    try:
        reply = request(bus, args.vehicle, OPS[args.op], args.secret, payload, args.timeout, args.connect_timeout)
    except (ValueError, BusUnavailable) as exc:
        print(f"oavat operator: {exc}", file=sys.stderr)
        return 2
    if reply is None:
        print(f"oavat operator: no reply from vehicle {args.vehicle!r} within {args.timeout:.0f} s", file=sys.stderr)
        return 2
    print(json.dumps({"ok": reply.ok, "message": reply.message, "status": reply.status}))
    return 0 if reply.ok else 1
