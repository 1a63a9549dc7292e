"""AnnexBFramer and the encoder's stream format, on real libx264 output."""

from __future__ import annotations

import random

import pytest

from service.video.encoder import TELLO_MTU, H264Encoder, packetize
from service.video.h264 import NAL_IDR, NAL_PPS, NAL_SPS, AnnexBFramer, parse_sps
from service.video.testing import encode_clip, test_pattern


@pytest.fixture(scope="module")
def clip():
    return encode_clip(320, 240, n=32, gop=10)


@pytest.fixture(scope="module")
def clip4():
    return encode_clip(320, 240, n=12, gop=6, slices=4)


def _nal_types(au: bytes) -> list[int]:
    f = AnnexBFramer()
    aus = f.push(au, 0.0, end=True)
    return [n.type for a in aus for n in a.nals]


def test_encoder_stream_format(clip):
    for i, au in enumerate(clip.aus):
        types = _nal_types(au)
        if i % clip.gop == 0:  # IDR with SPS/PPS repeated at every key frame
            assert types[:2] == [NAL_SPS, NAL_PPS] and NAL_IDR in types
        else:
            assert types == [1]
    f = AnnexBFramer()
    aus = f.push(b"".join(clip.aus), 0.0, end=True)
    sps_nal = aus[0].nals[0]
    assert sps_nal.data[sps_nal.data.find(b"\x00\x00\x01") + 4] == 66  # profile_idc: baseline
    # no B slices (slice_type % 5 == 1) anywhere
    assert all(n.slice.slice_type % 5 in (0, 2) for a in aus for n in a.slices)
    sps = parse_sps(sps_nal.data[sps_nal.data.find(b"\x00\x00\x01") + 4 :])
    assert 4 <= sps.log2_max_frame_num <= 16
    assert [a.slices[0].slice.frame_num for a in aus[:12]] == [0, *range(1, 10), 0, 1]


def test_encoder_rejects_bad_input():
    with pytest.raises(ValueError, match="width"):
        H264Encoder(321, 240, 30)
    enc = H264Encoder(64, 48, 30)
    with pytest.raises(ValueError, match="rgb"):
        enc.encode(test_pattern(48, 64, 0))


def test_packetize_tello_style():
    for n in (1, 1459, 1460, 1461, 2920, 5000):
        au = bytes(range(256)) * (n // 256 + 1)
        au = au[:n]
        parts = packetize(au)
        sizes = [len(p) for p in parts]
        if n % TELLO_MTU:
            assert b"".join(parts) == au
            assert sizes == [TELLO_MTU] * (n // TELLO_MTU) + [n % TELLO_MTU]
        else:  # exact multiple: one trailing zero byte in its own datagram ends the AU
            assert b"".join(parts) == au + b"\x00"
            assert sizes == [TELLO_MTU] * (n // TELLO_MTU) + [1]
        assert sizes[-1] < TELLO_MTU  # the short datagram marks the end of the frame
    with pytest.raises(ValueError, match="mtu"):
        packetize(b"xx", mtu=1)


@pytest.mark.parametrize("slices", [0, 4])
def test_random_splits_reassemble_every_au(clip, clip4, slices):
    c = clip if slices == 0 else clip4
    stream = b"".join(c.aus)
    rng = random.Random(slices)
    f = AnnexBFramer()
    got, pos = [], 0
    while pos < len(stream):
        n = rng.randint(1, 3000)
        got += f.push(stream[pos : pos + n], float(pos))
        pos += n
    got += f.end(float(pos))
    assert f.take_errors() == []
    # byte-identical up to the 4-byte start codes' extra zero (which may move)
    assert [a.data.lstrip(b"\x00") for a in got] == [a.lstrip(b"\x00") for a in c.aus]
    assert [a.is_key for a in got] == [i % c.gop == 0 for i in range(len(c.aus))]


def test_au_closes_as_soon_as_next_header_is_seen(clip):
    """Without end marks an AU is complete when the next AU's first NAL header arrives."""
    f = AnnexBFramer()
    assert f.push(clip.aus[0], 1.0) == []
    out = f.push(clip.aus[1][:6], 2.0)  # just the start code + slice header of the next frame
    assert len(out) == 1 and out[0].is_key and out[0].t_arrival == 1.0


def test_end_marks_close_au_and_detect_lost_start(clip):
    f = AnnexBFramer()
    out = []
    for au in clip.aus[:3]:
        for p in packetize(au):
            out += f.push(p, 0.0, end=len(p) < TELLO_MTU)
    assert len(out) == 3 and all(a.closed_by_end_mark for a in out)
    parts = packetize(clip.aus[0])  # IDR: several datagrams; lose the first one
    assert len(parts) > 2
    for p in parts[1:]:
        out += f.push(p, 0.0, end=len(p) < TELLO_MTU)
    errs = f.take_errors()
    assert len(errs) == 1 and "without a start code" in errs[0]
    assert len(out) == 3  # nothing assembled from the orphan bytes
