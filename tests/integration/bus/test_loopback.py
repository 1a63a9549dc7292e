"""Two real Zenoh peer sessions on an explicit loopback endpoint, multicast scouting off."""
import threading

import protocol as p
from protocol.bus import BusConfig, open_session


def test_pubsub_liveliness_and_queryable(loopback_endpoint):
    keys = p.Keys("test")
    a = open_session(BusConfig(listen=(loopback_endpoint,)))
    b = open_session(BusConfig(connect=(loopback_endpoint,)))
    try:
        got, got_event = [], threading.Event()
        dec = p.MessageDecoder(p.TrackState)

        def on_sample(sample):
            got.append(dec.decode(sample.payload.to_bytes()))
            got_event.set()

        b.declare_subscriber(keys.track_state, on_sample)
        alive_event = threading.Event()
        a.liveliness().declare_subscriber(keys.alive_all, lambda s: alive_event.set(), history=True)
        token = b.liveliness().declare_token(keys.alive("tracking"))
        a.declare_queryable(keys.operator("status"),
                            lambda q: q.reply(q.key_expr, b"ok:" + q.payload.to_bytes()))
        assert alive_event.wait(5)
        msg = p.TrackState(phase="track", frame_width=1, frame_height=1, seq=1)
        # the subscriber may need a moment to propagate; publish until it arrives
        for _ in range(50):
            a.put(keys.track_state, p.encode(msg))
            if got_event.wait(0.1):
                break
        assert got and got[0] == msg
        replies = list(b.get(keys.operator("status"), payload=b"x", timeout=5.0))
        assert replies and replies[0].ok.payload.to_bytes() == b"ok:x"
        token.undeclare()
    finally:
        b.close()
        a.close()
