import msgspec
import numpy as np
import pytest

import protocol as p
from protocol.messages import MESSAGE_TYPES


def _example(t):
    samples = {
        p.FrameHeader: dict(vehicle="tello", wall=1.0, width=4, height=2),
        p.CategoryLabels: dict(width=2, height=1, data=b"\x00\x01"),
        p.Detections: dict(frame_width=160, frame_height=120,
                           candidates=[p.CandidateMsg(box=(1, 2, 3, 4), similarity=0.7)], best=0),
        p.PrototypeUpdate: dict(version=2, dims=2, vector=np.ones(2, np.float32).tobytes()),
        p.TrackState: dict(phase="track", frame_width=160, frame_height=120, box=(80, 60, 10, 30),
                           confidence=0.9, kalman=tuple(range(8)), events=["detect->track"]),
        p.PlannedPath: dict(plan_id=1, waypoints=[(0.5, 0.1), (1.0, 0.3)]),
        p.VelocityCommand: dict(v_forward=0.1, v_lateral=0, v_vertical=0, yaw_rate=0.2,
                                source="track", rc=(0, 10, 0, 20), flown=(0.1, 0.0, 0.0, 0.15)),
        p.Health: dict(worker="tracking", pid=1),
        p.Telemetry: dict(vehicle="tello", lifecycle="running", phase="track", armed=True, flying=False,
                          workers={"tracking": "alive"}),
        p.OperatorRequest: dict(op="status", request_id="r1", wall=1.0, nonce="n"),
        p.OperatorReply: dict(request_id="r1", ok=True),
    }
    return t(seq=5, stamp=1.5, frame_seq=7, **samples[t])


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_round_trip_every_message(msg_type):
    msg = _example(msg_type)
    dec = p.MessageDecoder(msg_type)
    out = dec.decode(p.encode(msg))
    assert out == msg
    assert out.v == p.SCHEMA_VERSION and out.frame_seq == 7
    assert dec.total == 0


def test_a_command_from_an_older_sender_has_no_flown_motion():
    raw = msgspec.msgpack.decode(p.encode(_example(p.VelocityCommand)))
    del raw["flown"]
    out = p.MessageDecoder(p.VelocityCommand).decode(msgspec.msgpack.encode(raw))
    assert out is not None and out.flown is None and out.yaw_rate == 0.2


def test_malformed_bytes_are_dropped_and_counted(caplog):
    dec = p.MessageDecoder(p.TrackState)
    for junk in (b"", b"\xff\xfe", b"not msgpack at all", msgspec.msgpack.encode([1, 2, 3])):
        assert dec.decode(junk) is None
    assert dec.dropped["malformed"] == 4
    # logged once per reason, not per message
    assert sum("malformed" in r.getMessage() for r in caplog.records) == 1


def test_wrong_kind_and_wrong_version_are_dropped():
    dec = p.MessageDecoder(p.TrackState)
    assert dec.decode(p.encode(_example(p.Health))) is None
    assert dec.dropped["wrong_kind"] == 1
    future = msgspec.structs.replace(_example(p.TrackState), v=p.SCHEMA_VERSION + 1)
    assert dec.decode(p.encode(future)) is None
    assert dec.dropped["wrong_version"] == 1


def test_invalid_field_types_are_dropped():
    raw = msgspec.msgpack.decode(p.encode(_example(p.TrackState)))
    raw["confidence"] = "high"
    dec = p.MessageDecoder(p.TrackState)
    assert dec.decode(msgspec.msgpack.encode(raw)) is None
    assert dec.dropped["invalid"] == 1


def test_messages_are_frozen():
    msg = _example(p.TrackState)
    with pytest.raises(AttributeError):
        msg.phase = "plan"  # type: ignore[misc]


def test_frame_round_trip_and_validation():
    pixels = np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3)
    buf = p.encode_frame(_example(p.FrameHeader), pixels)
    dec = p.FrameDecoder()
    header, out = dec.decode(buf)
    assert header.width == 4 and np.array_equal(out, pixels)
    # truncated pixel buffer, truncated header, garbage
    assert dec.decode(buf[:-1]) is None
    assert dec.decode(buf[:6]) is None
    assert dec.decode(b"\x01") is None
    assert dec.dropped["invalid"] == 1 and dec.dropped["malformed"] == 2
    with pytest.raises(ValueError, match="pixels must be uint8"):
        p.encode_frame(_example(p.FrameHeader), pixels.astype(np.float32))


def test_operator_signing_bytes_cover_every_field_but_auth():
    req = _example(p.OperatorRequest)
    assert req.signing_bytes() == msgspec.structs.replace(req, auth="x").signing_bytes()
    for change in (dict(op="land"), dict(nonce="m"), dict(wall=2.0), dict(payload=b"1"), dict(request_id="r2")):
        assert msgspec.structs.replace(req, **change).signing_bytes() != req.signing_bytes()

def test_a_prototype_whose_bytes_do_not_match_its_dims_is_refused_at_decoding():
    import msgspec

    import protocol as p
    good = p.PrototypeUpdate(version=1, dims=3, vector=b"\0" * 12, seq=1)
    dec = p.MessageDecoder(p.PrototypeUpdate)
    assert dec.decode(p.encode(good)) == good
    raw = msgspec.msgpack.decode(p.encode(good))
    raw["vector"] = b"\0" * 10
    assert dec.decode(msgspec.msgpack.encode(raw)) is None and dec.dropped["invalid"] == 1
    with pytest.raises(ValueError, match="must carry 12 bytes"):
        p.PrototypeUpdate(version=1, dims=3, vector=b"\0" * 10)
    with pytest.raises(ValueError):
        p.PrototypeUpdate(version=1, dims=0, vector=b"")
