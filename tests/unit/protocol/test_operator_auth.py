"""Operator credentials (protocol.auth): what a request's signature covers, how replays are
refused within a process and across a restart, and the service's signed replies."""
from __future__ import annotations

import math

import msgspec
import pytest

from protocol.auth import RequestVerifier, make_request, reply_is_authentic, sign_reply
from protocol.messages import OperatorReply

SECRET = "a-test-secret-of-some-length"
NOW = 1_000_000.0


def verifier(**kw) -> RequestVerifier:
    return RequestVerifier(SECRET, max_skew_s=30.0, vehicle="alpha", started_wall=NOW - 100.0, **kw)


def test_a_request_is_for_one_vehicle_and_its_vehicle_is_signed():
    v = verifier()
    assert v.verify(make_request("land", SECRET, wall=NOW, vehicle="alpha"), NOW) is None
    other = make_request("land", SECRET, wall=NOW, vehicle="bravo")
    assert "for vehicle 'bravo'" in v.verify(other, NOW)
    assert v.verify(msgspec.structs.replace(other, vehicle="alpha"), NOW) == "bad credential"


@pytest.mark.parametrize("wall", [math.nan, math.inf, -math.inf, NOW - 31.0, NOW + 31.0])
def test_a_stamp_outside_the_window_or_not_a_number_is_refused(wall):
    assert "time off" in verifier().verify(make_request("arm", SECRET, wall=wall, vehicle="alpha"), NOW)


def test_a_replay_is_refused_while_its_stamp_is_in_the_window_however_many_requests_came_since():
    v = verifier(memory=8)
    first = make_request("takeoff", SECRET, wall=NOW, vehicle="alpha")
    assert v.verify(first, NOW) is None
    for i in range(7):   # the memory fills with requests inside the window ...
        assert v.verify(make_request("status", SECRET, wall=NOW + i, vehicle="alpha"), NOW + i) is None
    assert v.verify(first, NOW + 7) == "replayed request"           # ... and still holds the first
    assert "too many requests" in v.verify(make_request("status", SECRET, wall=NOW + 7, vehicle="alpha"), NOW + 7)
    # 31 s on, the first's stamp is out of the window: forgotten, and refused by the window instead
    assert v.verify(make_request("status", SECRET, wall=NOW + 31, vehicle="alpha"), NOW + 31) is None
    assert "time off" in v.verify(first, NOW + 31)


def test_a_request_signed_before_the_service_started_is_refused():
    req = make_request("takeoff", SECRET, wall=NOW - 10.0, vehicle="alpha")    # inside the 30 s window
    restarted = RequestVerifier(SECRET, max_skew_s=30.0, vehicle="alpha", started_wall=NOW - 5.0)
    assert "before this service started" in restarted.verify(req, NOW)
    assert restarted.verify(make_request("takeoff", SECRET, wall=NOW, vehicle="alpha"), NOW) is None


@pytest.mark.parametrize("auth", ["é" * 64, "zz" * 32, "AB" * 32, "00"])
def test_a_malformed_credential_is_refused_without_an_exception(auth):
    req = msgspec.structs.replace(make_request("arm", SECRET, wall=NOW, vehicle="alpha"), auth=auth)
    assert verifier().verify(req, NOW) == "malformed credential"


def test_replies_are_signed_over_the_request_they_answer():
    req = make_request("land", SECRET, vehicle="alpha")
    reply = sign_reply(OperatorReply(request_id=req.request_id, ok=True, message="landed",
                                     status={"phase": "idle"}), req.nonce, SECRET)
    assert reply_is_authentic(reply, req, SECRET)
    assert not reply_is_authentic(reply, req, "another-secret-entirely")
    assert not reply_is_authentic(msgspec.structs.replace(reply, ok=False), req, SECRET)
    assert not reply_is_authentic(msgspec.structs.replace(reply, status={"phase": "plan"}), req, SECRET)
    again = make_request("land", SECRET, vehicle="alpha")             # another request: not its answer
    assert not reply_is_authentic(reply, again, SECRET)
    forged = OperatorReply(request_id=req.request_id, ok=True, message="emergency stop: motors off")
    assert not reply_is_authentic(forged, req, SECRET)                 # unsigned
    assert sign_reply(forged, req.nonce, "").auth == ""                # no secret: nothing to sign with
