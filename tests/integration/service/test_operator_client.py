"""`oavat operator`'s client against real Zenoh sessions on loopback: it believes only a reply that
the service signed for its own request; bad command lines exit 2 with one line."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import protocol as p
from protocol.auth import sign_reply
from protocol.bus import BusConfig, open_session
from service.operator_client import UNVERIFIED, request

SECRET = "operator-client-test-secret"


def _answering(endpoint: str, answer):
    """A router session whose queryable on oavat/alpha/operator/land answers with answer(request)."""
    session = open_session(BusConfig(mode="router", listen=(endpoint,)))
    dec = p.MessageDecoder(p.OperatorRequest)

    def on_query(q):
        req = dec.decode(q.payload.to_bytes())
        q.reply(q.key_expr, p.encode(answer(req)))

    session.declare_queryable(p.Keys("alpha").operator("land"), on_query)
    return session


def test_a_forged_ok_is_not_believed(loopback_endpoint):
    rogue = _answering(loopback_endpoint, lambda req: p.OperatorReply(
        request_id=req.request_id, ok=True, message="emergency stop: motors off"))   # unsigned
    try:
        reply = request(BusConfig(mode="client", connect=(loopback_endpoint,)), "alpha", "land", SECRET,
                        timeout_s=10.0)
    finally:
        rogue.close()
    assert reply is not None and reply.ok is False and reply.message.startswith(UNVERIFIED)


def test_a_reply_signed_for_another_request_is_not_believed_and_a_signed_one_is(loopback_endpoint):
    other = p.OperatorRequest(op="land", request_id="earlier", wall=0.0, nonce="00")
    replayed = sign_reply(p.OperatorReply(request_id="earlier", ok=True, message="landed"), other.nonce, SECRET)
    rogue = _answering(loopback_endpoint, lambda req: replayed)
    try:
        reply = request(BusConfig(mode="client", connect=(loopback_endpoint,)), "alpha", "land", SECRET,
                        timeout_s=10.0)
    finally:
        rogue.close()
    assert reply is not None and not reply.ok

    genuine = _answering(loopback_endpoint, lambda req: sign_reply(
        p.OperatorReply(request_id=req.request_id, ok=True, message="landed"), req.nonce, SECRET))
    try:
        reply = request(BusConfig(mode="client", connect=(loopback_endpoint,)), "alpha", "land", SECRET,
                        timeout_s=10.0)
    finally:
        genuine.close()
    assert reply is not None and reply.ok and reply.message == "landed"


def test_bad_command_lines_exit_2_with_one_line():
    exe = str(Path(sys.executable).parent / "oavat")
    for args in (["--vehicle", "Bad/Name", "status"], ["--connect", "127.0.0.1:7447", "status"],
                 ["--cfg", "no-colon", "status"]):
        out = subprocess.run([exe, "operator", *args], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (args, out.stderr)
        assert "Traceback" not in out.stderr and out.stderr.startswith("oavat operator: "), out.stderr


def test_telemetry_bad_command_lines_exit_2_with_one_line(tmp_path):
    exe = str(Path(sys.executable).parent / "oavat")
    for args in (["--vehicle", "Bad/Name"], ["--record", str(tmp_path / "no-such-folder" / "t.jsonl")]):
        out = subprocess.run([exe, "telemetry", "--count", "1", *args], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (args, out.stderr)
        assert "Traceback" not in out.stderr and out.stderr.startswith("oavat telemetry: "), out.stderr
