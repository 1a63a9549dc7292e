"""An access unit whose size is an exact multiple of the MTU must not be cut in two.

Regression: the first packetizer split the last full datagram into 1459 + 1 bytes, so the
receiver took the 1459-byte one as the end of the frame and flagged the picture corrupt.
"""
import time

from service.video.decoder import H264Decoder
from service.video.encoder import TELLO_MTU, packetize
from service.video.testing import encode_clip


def test_exact_multiple_of_mtu_decodes_cleanly():
    clip = encode_clip(320, 240, n=30, gop=15)
    aus = list(clip.aus)
    # pad one P-frame AU with trailing zero bytes (valid H.264) to an exact multiple of the MTU
    k = 5
    aus[k] = aus[k] + b"\x00" * (-len(aus[k]) % TELLO_MTU)
    assert len(aus[k]) % TELLO_MTU == 0
    got = []
    dec = H264Decoder(got.append, mtu=TELLO_MTU).start()
    try:
        for au in aus:
            for dgram in packetize(au):
                dec.feed(dgram, time.monotonic())
        deadline = time.monotonic() + 5
        while len(got) < len(aus) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        dec.stop()
    assert dec.stats.errors == 0, dec.stats
    assert len(got) == len(aus)
