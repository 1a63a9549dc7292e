"""H264Decoder on real libx264 streams: round trip, latency, damage and recovery.

Streams are encoded by the real encoder and cut into Tello-style datagrams;
damage is applied to those datagrams (truncation, byte corruption, loss).
"""

from __future__ import annotations

import logging
import random
import time

import numpy as np
import pytest

from service.video.decoder import DecodedFrame, H264Decoder
from service.video.encoder import TELLO_MTU, H264Encoder, packetize
from service.video.testing import Clip, encode_clip, psnr, test_pattern

GOP = 10
N = 40
MIN_PSNR = 30.0  # dB; this clip at 1.5 Mbit/s gives ~38-45 dB


@pytest.fixture(scope="module")
def clip() -> Clip:
    return encode_clip(320, 240, n=N, gop=GOP)


def run(datagrams: list[list[bytes]], **kw) -> tuple[list[DecodedFrame], H264Decoder]:
    """Feed the datagrams of each AU (no pacing), then stop (drains the queue and joins)."""
    frames: list[DecodedFrame] = []
    kw.setdefault("mtu", TELLO_MTU)
    dec = H264Decoder(frames.append, **kw).start()
    for au in datagrams:
        for d in au:
            assert dec.feed(d)
    dec.stop()
    assert not dec.running
    return frames, dec


def index_of(f: DecodedFrame, clip: Clip, window: int = 8) -> int:
    """Which clip frame this is: seq counts the AUs the decoder saw (1-based); each AU
    lost entirely shifts it by one, so pick the best match near it."""
    cands = [i for i in range(f.seq - 1, f.seq + window) if 0 <= i < len(clip.frames)]
    return max(cands, key=lambda i: psnr(f.rgb, clip.frames[i]))


def check_recovery(frames, clip, damaged: int, recovered: int) -> None:
    """Every frame before `damaged` and from `recovered` on is delivered, good; none between."""
    got = {index_of(f, clip): f for f in frames}
    assert sorted(got) == [*range(damaged), *range(recovered, len(clip.frames))]
    for i, f in got.items():
        assert psnr(f.rgb, clip.frames[i]) > MIN_PSNR, i


def next_key(i: int) -> int:
    return (i // GOP + 1) * GOP


def test_round_trip_psnr_and_latency(clip):
    frames, dec = run([packetize(a) for a in clip.aus])
    assert dec.stats.frames == N and dec.stats.errors == 0
    assert [f.seq for f in frames] == list(range(1, N + 1))
    assert frames[0].key and frames[GOP].key and not frames[1].key
    q = [psnr(f.rgb, clip.frames[i]) for i, f in enumerate(frames)]
    assert min(q) > MIN_PSNR
    assert frames[0].rgb.shape == (240, 320, 3) and frames[0].rgb.dtype == np.uint8
    lat = np.array([f.latency for f in frames]) * 1e3
    print(f"\n320x240 decode+RGB after last datagram (queue unpaced): median {np.median(lat):.2f} ms, "
          f"p95 {np.percentile(lat, 95):.2f} ms; PSNR min {min(q):.1f} dB")
    assert np.median(lat) < 500  # sanity only


def test_latency_960x720_paced():
    """Real-time feed at 30 FPS, Tello size: latency from the AU's last datagram to RGB."""
    w, h, n = 960, 720, 20
    enc = H264Encoder(w, h, 30, bitrate=2_000_000, gop=10)
    aus = [enc.encode(test_pattern(w, h, k))[0] for k in range(n)]
    frames: list[DecodedFrame] = []
    dec = H264Decoder(frames.append, mtu=TELLO_MTU).start()
    for au in aus:
        for d in packetize(au):
            dec.feed(d)
        time.sleep(1 / 30)
    dec.stop()
    assert len(frames) == n
    lat = np.array([f.latency for f in frames]) * 1e3
    print(f"\n960x720 paced 30 FPS: decode+RGB latency median {np.median(lat):.2f} ms, "
          f"p95 {np.percentile(lat, 95):.2f} ms, max {lat.max():.2f} ms")
    assert np.median(lat) < 500


def test_the_decode_latency_bench_measures_every_framing(capsys):
    """`oavat bench decode-latency` (the figures live there): every row decodes every frame."""
    from bench import decode_latency
    assert decode_latency.main(["--frames", "6", "--fps", "60", "--json"]) == 0
    import json
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res["rows"]) == {"mtu", "idle_flush_5ms", "next_header", "ffmpeg_parser"}
    assert res["rows"]["mtu"]["frames"] == 6                    # ours ends every AU on its short datagram
    assert all(r["frames"] >= 5 and r["median_ms"] > 0 for r in res["rows"].values())   # held ones: the last


def _frames_after_feeding(clip: Clip, k: int, **kw) -> int:
    """Feed AUs 0..k-1, wait until the thread has taken every chunk and (up to 0.5 s) for
    k frames, count frames out. A held frame cannot come out however long we wait."""
    frames: list[DecodedFrame] = []
    dec = H264Decoder(frames.append, **kw).start()
    n = 0
    for au in clip.aus[:k]:
        for d in packetize(au):
            dec.feed(d)
            n += 1
    deadline = time.monotonic() + 5
    while dec.stats.chunks < n and time.monotonic() < deadline:
        time.sleep(0.005)
    deadline = time.monotonic() + 0.5  # decoding one frame takes ~1 ms
    while len(frames) < k and time.monotonic() < deadline:
        time.sleep(0.01)
    out = len(frames)
    dec.stop()
    return out


def test_parser_holds_a_frame_ours_does_not(clip):
    assert _frames_after_feeding(clip, 5, mtu=TELLO_MTU) == 5
    assert _frames_after_feeding(clip, 5, framing="parser") == 4  # frame 5 waits for frame 6
    assert _frames_after_feeding(clip, 5, mtu=None) == 4  # needs the next AU's header too


def test_one_slice_per_datagram_multi_slice_frames():
    """A sender that ends every slice with a short datagram: AUs close early, the decoder
    (FLAG2_CHUNKS) still outputs each frame once, whole."""
    c = encode_clip(320, 240, n=12, gop=6, slices=4)
    from service.video.h264 import AnnexBFramer

    per_au = []
    for au in c.aus:
        nals = [n.data for a in AnnexBFramer().push(au, 0.0, end=True) for n in a.nals]
        per_au.append([d for nal in nals for d in packetize(nal)])
    frames, dec = run(per_au)
    assert dec.stats.errors == 0 and len(frames) == 12
    assert min(psnr(f.rgb, c.frames[i]) for i, f in enumerate(frames)) > MIN_PSNR


def test_output_size_and_queue_mode(clip):
    dec = H264Decoder(mtu=TELLO_MTU, output_size=(160, 120), out_queue_size=2).start()
    try:
        for au in clip.aus[:5]:
            for d in packetize(au):
                dec.feed(d)
        f = dec.get(timeout=5)
        assert f is not None and f.rgb.shape == (120, 160, 3)
        deadline = time.monotonic() + 5
        while dec.stats.frames < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert dec.stats.frames_dropped >= 1  # latest wins
    finally:
        dec.stop()


# -- damage -------------------------------------------------------------------------------

def test_truncated_au(clip, caplog):
    k = 13  # a P frame
    dgs = [packetize(a) for a in clip.aus]
    dgs[k] = packetize(clip.aus[k][: len(clip.aus[k]) // 2])
    with caplog.at_level(logging.WARNING, logger="service.video.decoder"):
        frames, dec = run(dgs)
    assert dec.stats.errors >= 1 and dec.stats.dropped >= next_key(k) - k
    assert any("stream error" in r.message for r in caplog.records)
    check_recovery(frames, clip, k, next_key(k))


def test_truncated_key_frame(clip):
    k = 20  # IDR
    dgs = [packetize(a) for a in clip.aus]
    dgs[k] = packetize(clip.aus[k][: len(clip.aus[k]) * 2 // 3])
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    check_recovery(frames, clip, k, next_key(k))


@pytest.mark.parametrize("k", [4, 10, 27])
def test_lost_middle_datagram(clip, k):
    dgs = [packetize(a) for a in clip.aus]
    if len(dgs[k]) < 3:  # make sure there is a middle one to lose
        pytest.skip("AU too small")
    del dgs[k][len(dgs[k]) // 2]
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    check_recovery(frames, clip, k, next_key(k))


def test_lost_first_datagram(clip):
    k = 10  # IDR: the lost datagram holds SPS/PPS/slice header; the rest are orphans
    dgs = [packetize(a) for a in clip.aus]
    del dgs[k][0]
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    check_recovery(frames, clip, k, next_key(k))


def test_lost_last_datagram(clip):
    k = 23
    dgs = [packetize(a) for a in clip.aus]
    del dgs[k][-1]  # the short end-of-frame datagram: the AU ends only at the next header
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    check_recovery(frames, clip, k, next_key(k))


def test_lost_whole_frame_detected_by_frame_num(clip):
    k = 15
    dgs = [packetize(a) for a in clip.aus]
    dgs[k] = []
    frames, dec = run(dgs)
    assert dec.stats.errors == 1
    check_recovery(frames, clip, k, next_key(k))


def test_random_byte_corruption(clip):
    """Corrupt 24 bytes in the middle of one datagram of a P frame (fixed seed)."""
    k = 33
    rng = random.Random(7)
    dgs = [packetize(a) for a in clip.aus]
    j = len(dgs[k]) // 2
    b = bytearray(dgs[k][j])
    for _ in range(24):
        b[rng.randrange(8, len(b))] = rng.randrange(256)
    dgs[k][j] = bytes(b)
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    check_recovery(frames, clip, k, next_key(k))


def test_fuzz_never_raises_and_recovers(clip):
    """Random damage everywhere in the first 3 GOPs, clean last GOP: the thread survives,
    errors are counted, the clean GOP decodes; nothing delivered is smeared."""
    rng = random.Random(1)
    dgs = [packetize(a) for a in clip.aus]
    for au in dgs[: 3 * GOP]:
        for j in range(len(au)):
            r = rng.random()
            if r < 0.05:
                au[j] = b""
            elif r < 0.10:
                b = bytearray(au[j])
                for _ in range(8):
                    b[rng.randrange(len(b))] ^= 0xFF
                au[j] = bytes(b)
            elif r < 0.13:
                au[j] = au[j][: rng.randrange(1, len(au[j]) + 1)]
    dgs = [[d for d in au if d] for au in dgs]
    frames, dec = run(dgs)
    assert dec.stats.errors >= 1
    assert dec.stats.frames == len(frames)
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs)
    tail = [f for f in frames if index_of(f, clip) >= 3 * GOP]
    assert len(tail) == GOP
    for f in frames:  # delivered frames may be fewer, never smeared (loose bound: detection is heuristic)
        assert psnr(f.rgb, clip.frames[index_of(f, clip)]) > 25.0


def test_input_overflow_counts_and_recovers(clip):
    frames: list[DecodedFrame] = []
    dec = H264Decoder(frames.append, mtu=TELLO_MTU, queue_size=3).start()
    refused = 0
    for au in clip.aus[: 3 * GOP]:  # burst: the queue overflows
        for d in packetize(au):
            refused += not dec.feed(d)
    for au in clip.aus[3 * GOP :]:  # then at a pace it can follow: never into a full queue (a
        for d in packetize(au):       # refused chunk is a lost one and restarts the wait for a key frame)
            deadline = time.monotonic() + 5.0
            while dec.backlog and time.monotonic() < deadline:
                time.sleep(0.001)
            assert dec.feed(d)
    dec.stop()
    assert refused > 0 and dec.stats.chunks_dropped >= refused and dec.stats.errors >= 1
    assert sum(index_of(f, clip, window=N) >= 3 * GOP for f in frames) >= GOP - 1


def test_stop_is_idempotent_and_thread_named():
    dec = H264Decoder(name="h264-test").start()
    assert dec._thread.name == "h264-test" and dec.running
    dec.stop()
    dec.stop()
    assert not dec.running
    with pytest.raises(ValueError, match="framing"):
        H264Decoder(framing="nope")  # type: ignore[arg-type]


def test_b_frame_stream_switches_to_reorder_mode():
    """Not a Tello stream, but must not black out: after the first B slice the decoder
    reopens without LOW_DELAY and delivers from the next key frame on."""
    from fractions import Fraction

    import av

    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = 320, 240, "yuv420p"
    ctx.time_base, ctx.framerate, ctx.gop_size, ctx.max_b_frames = Fraction(1, 30), Fraction(30), GOP, 2
    ctx.options = {"preset": "veryfast", "profile": "main", "x264-params": "bframes=2:repeat-headers=1"}
    ctx.open()
    frames = [test_pattern(320, 240, k) for k in range(3 * GOP)]
    aus = []
    for k, f in enumerate(frames):
        vf = av.VideoFrame.from_ndarray(f, format="rgb24")
        vf.pts = k
        aus += [bytes(p) for p in ctx.encode(vf)]
    aus += [bytes(p) for p in ctx.encode(None)]
    out, dec = run([packetize(a) for a in aus])
    assert dec._reorder and len(out) >= GOP
    for f in out:
        assert max(psnr(f.rgb, g) for g in frames) > MIN_PSNR
