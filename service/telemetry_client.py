"""`oavat telemetry`: subscribe to a vehicle's telemetry and print (or record) JSON lines.

    oavat telemetry [--connect tcp/HOST:7447] [--vehicle tello] [--record FILE] [--count N] [--seconds S]

Exit code: 0 (messages received, or none asked for), 1 (--count / --seconds ran out with none),
2 (a bad command line, or no router to connect to).
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Optional

import msgspec

from protocol import Keys, MessageDecoder, Telemetry
from protocol.bus import BusUnavailable, add_bus_args, bus_from_args, open_session


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="oavat telemetry", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--vehicle", default="tello")
    parser.add_argument("--record", default=None, help="append JSON lines to this file instead of stdout")
    parser.add_argument("--count", type=int, default=0, help="stop after N messages (0: never)")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: never)")
    add_bus_args(parser)
    args = parser.parse_args(argv)
    if not args.connect and not args.listen:
        args.connect = ["tcp/127.0.0.1:7447"]
    try:   # everything that can be wrong with the command line, before a session is opened
        keys = Keys(args.vehicle)
        bus = bus_from_args(args)
        out = open(args.record, "a", encoding="utf-8") if args.record else sys.stdout
    except (ValueError, OSError) as exc:
        print(f"oavat telemetry: {exc}", file=sys.stderr)
        return 2
    try:
        session = open_session(bus, retry_s=args.connect_timeout)
    except BusUnavailable as exc:
        print(f"oavat telemetry: {exc}", file=sys.stderr)
        if out is not sys.stdout:
            out.close()
        return 2
    dec = MessageDecoder(Telemetry)
    received = 0
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample) -> None:
        nonlocal received
        msg = dec.decode(sample.payload.to_bytes())
        if msg is None:
            return
        with lock:
            if done.is_set():
                return
            out.write(json.dumps(msgspec.to_builtins(msg)) + "\n")
            out.flush()
            received += 1
            if args.count and received >= args.count:
                done.set()

    sub = session.declare_subscriber(keys.telemetry, on_sample)
    deadline = time.monotonic() + args.seconds if args.seconds else None
    try:
        while not done.wait(0.2):
            if deadline is not None and time.monotonic() > deadline:
                break
    except KeyboardInterrupt:
        pass
    finally:
        with lock:   # undeclare() does not wait for a callback already running: it must not write after
            done.set()
        sub.undeclare()
        session.close()
        if out is not sys.stdout:
            out.close()
    return 0 if received or not (args.count or args.seconds) else 1
