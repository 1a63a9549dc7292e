"""H.264 Annex-B byte-stream framing: NAL units, minimal header parsing, access units.

Pure code (no threads, no PyAV). `AnnexBFramer` turns byte chunks cut anywhere
(UDP datagrams, file reads) into complete access units (AUs) *without waiting
for the next frame when it can help it*:

* a NAL unit is complete when the next start code arrives, or when the caller
  says the chunk ends one (`end=True`: a Tello datagram shorter than its MTU,
  an idle gap, a file AU);
* an AU is complete when the first NAL of the next AU arrives (AUD, SEI,
  SPS, PPS, or a slice with first_mb_in_slice == 0 after a slice;
  H.264 7.4.1.2.3) or at such an end mark if it holds a slice.

It also parses just enough of SPS/PPS/slice headers to check `frame_num`
continuity, which is how a whole lost frame is noticed (FFmpeg silently
conceals it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

NAL_SLICE = 1
NAL_IDR = 5
NAL_SEI = 6
NAL_SPS = 7
NAL_PPS = 8
NAL_AUD = 9
#: NAL types that, after a slice, start a new access unit (H.264 7.4.1.2.3).
AU_START_TYPES = frozenset({NAL_SEI, NAL_SPS, NAL_PPS, NAL_AUD, 14, 15, 16, 17, 18})
#: slice_type values (mod 5) of intra-only slices: I and SI.
_INTRA_SLICE_TYPES = frozenset({2, 4})


class BitstreamError(ValueError):
    """A header could not be parsed (truncated or corrupt NAL)."""


class _Bits:
    """MSB-first bit reader over an RBSP (emulation prevention bytes removed)."""

    def __init__(self, data: bytes) -> None:
        self._v = int.from_bytes(data, "big")
        self._n = len(data) * 8
        self._pos = 0

    def u(self, n: int) -> int:
        if self._pos + n > self._n:
            raise BitstreamError("header runs past the end of the NAL unit")
        self._pos += n
        return (self._v >> (self._n - self._pos)) & ((1 << n) - 1)

    def ue(self) -> int:
        zeros = 0
        while self.u(1) == 0:
            zeros += 1
            if zeros > 31:
                raise BitstreamError("exp-Golomb code longer than 32 bits")
        return (1 << zeros) - 1 + self.u(zeros)

    def se(self) -> int:
        k = self.ue()
        return (k + 1) // 2 if k & 1 else -(k // 2)


def rbsp(payload: bytes, limit: int = 64) -> bytes:
    """First `limit` bytes of a NAL payload with emulation-prevention bytes removed."""
    out = bytearray()
    zeros = 0
    for b in payload[: limit + limit // 2]:
        if zeros >= 2 and b == 3:
            zeros = 0
            continue
        out.append(b)
        zeros = zeros + 1 if b == 0 else 0
        if len(out) >= limit:
            break
    return bytes(out)


@dataclass(frozen=True, slots=True)
class Sps:
    """The SPS fields needed for slice headers and frame_num checks."""

    sps_id: int
    log2_max_frame_num: int
    separate_colour_plane: bool
    gaps_allowed: bool


def parse_sps(payload: bytes) -> Sps:
    """Parse an SPS NAL payload (the bytes after the 1-byte NAL header)."""
    r = _Bits(rbsp(payload, 256))
    profile = r.u(8)
    r.u(16)  # constraint flags, level_idc
    sps_id = r.ue()
    separate = False
    if profile in (100, 110, 122, 244, 44, 83, 86, 118, 128, 138, 139, 134, 135):
        chroma = r.ue()
        if chroma == 3:
            separate = bool(r.u(1))
        r.ue()  # bit_depth_luma_minus8
        r.ue()  # bit_depth_chroma_minus8
        r.u(1)  # qpprime_y_zero_transform_bypass_flag
        if r.u(1):  # seq_scaling_matrix_present_flag
            for i in range(8 if chroma != 3 else 12):
                if r.u(1):
                    last, nxt = 8, 8
                    for _ in range(16 if i < 6 else 64):
                        if nxt:
                            nxt = (last + r.se() + 256) % 256
                        last = nxt or last
    log2_max_frame_num = r.ue() + 4
    poc_type = r.ue()
    if poc_type == 0:
        r.ue()
    elif poc_type == 1:
        r.u(1)
        r.se()
        r.se()
        for _ in range(r.ue()):
            r.se()
    r.ue()  # max_num_ref_frames
    gaps = bool(r.u(1))
    if log2_max_frame_num > 16:
        raise BitstreamError(f"log2_max_frame_num {log2_max_frame_num} > 16")
    return Sps(sps_id, log2_max_frame_num, separate, gaps)


def parse_pps_ids(payload: bytes) -> tuple[int, int]:
    """(pps_id, sps_id) of a PPS NAL payload."""
    r = _Bits(rbsp(payload, 8))
    return r.ue(), r.ue()


@dataclass(frozen=True, slots=True)
class SliceHeader:
    first_mb: int
    slice_type: int  # 0..9 as coded; % 5 gives P, B, I, SP, SI
    pps_id: int
    frame_num: int | None  # None when the SPS/PPS is not known yet


def parse_slice_header(payload: bytes, pps: dict[int, int], sps: dict[int, Sps]) -> SliceHeader:
    """Parse the start of a slice header; `pps` maps pps_id -> sps_id."""
    r = _Bits(rbsp(payload, 24))
    first_mb = r.ue()
    slice_type = r.ue()
    pps_id = r.ue()
    if slice_type > 9 or pps_id > 255:
        raise BitstreamError(f"bad slice header: slice_type={slice_type} pps_id={pps_id}")
    s = sps.get(pps.get(pps_id, -1))
    frame_num = None
    if s is not None:
        if s.separate_colour_plane:
            r.u(2)
        frame_num = r.u(s.log2_max_frame_num)
    return SliceHeader(first_mb, slice_type, pps_id, frame_num)


@dataclass(slots=True)
class Nal:
    """One complete NAL unit, with its start code, and the arrival time of its last byte."""

    data: bytes
    type: int
    ref_idc: int
    t_arrival: float
    slice: SliceHeader | None = None
    error: str | None = None  # header parse error, if any


@dataclass(slots=True)
class AccessUnit:
    """NAL units of one picture (possibly only part of it, see `AnnexBFramer`)."""

    nals: list[Nal] = field(default_factory=list)
    closed_by_end_mark: bool = False

    @property
    def data(self) -> bytes:
        return b"".join(n.data for n in self.nals)

    @property
    def slices(self) -> list[Nal]:
        return [n for n in self.nals if 1 <= n.type <= 5]

    @property
    def t_arrival(self) -> float:
        return max(n.t_arrival for n in self.nals)

    @property
    def is_idr(self) -> bool:
        return any(n.type == NAL_IDR for n in self.nals)

    @property
    def is_key(self) -> bool:
        """IDR, or (a Tello habit) SPS followed by intra-only slices starting at MB 0."""
        if self.is_idr:
            return True
        sl = self.slices
        return (
            any(n.type == NAL_SPS for n in self.nals)
            and bool(sl)
            and all(n.slice is not None and n.slice.slice_type % 5 in _INTRA_SLICE_TYPES for n in sl)
            and sl[0].slice is not None
            and sl[0].slice.first_mb == 0
        )


class AnnexBFramer:
    """Incremental Annex-B splitter and access-unit grouper (pure, single-threaded).

    `push(chunk, t, end)` returns the access units completed by this chunk.
    `errors` lists what went wrong since the last call to `take_errors()`:
    bytes that do not follow a start code (the start of a NAL was lost) and
    unparseable headers. Memory is bounded by `max_nal_bytes`.
    """

    def __init__(self, max_nal_bytes: int = 4 << 20) -> None:
        self.max_nal_bytes = max_nal_bytes
        self._buf = bytearray()  # the NAL in progress, starting with its start code (or orphan bytes)
        self._t_last = 0.0
        self._au = AccessUnit()
        self._errors: list[str] = []
        self.sps: dict[int, Sps] = {}
        self.pps: dict[int, int] = {}

    # -- public -------------------------------------------------------------------------
    def push(self, chunk: bytes, t: float, end: bool = False) -> list[AccessUnit]:
        """Add a chunk that arrived at monotonic time `t` (s); returns the AUs it completes.

        Args:
            end: the chunk ends a NAL unit and, if a slice has been seen, an AU.
        """
        out: list[AccessUnit] = []
        buf = self._buf
        prev_len = len(buf)
        buf += chunk
        chunk_start = max(0, prev_len - self._drop_orphans())
        # Every start code after the one at 0 ends the NAL unit before it.
        while True:
            lead = buf.find(b"\x00\x00\x01") + 3  # just after this NAL's own start code
            if lead < 3:
                break
            nxt = buf.find(b"\x00\x00\x01", max(lead, chunk_start - 2))
            if nxt < 0:
                break
            cut = nxt
            while cut > lead and buf[cut - 1] == 0:  # zero_byte of a 4-byte start code
                cut -= 1
            t_nal = t if cut - 1 >= chunk_start else self._t_last
            nal_bytes = bytes(buf[:cut])
            del buf[:cut]
            chunk_start = max(0, chunk_start - cut)
            self._add_nal(nal_bytes, t_nal, out)
        self._t_last = t
        self._peek_au_start(out)
        if len(buf) > self.max_nal_bytes:
            self._errors.append(f"NAL unit longer than {self.max_nal_bytes} bytes, dropped")
            buf.clear()
        if end:
            self.end(t, out)
        return out

    def end(self, t: float, out: list[AccessUnit] | None = None) -> list[AccessUnit]:
        """Close the pending NAL unit and, if the AU holds a slice, the access unit.

        Bytes arriving next must start with a start code; if they do not, the
        start of a NAL was lost and an error is recorded.
        """
        out = [] if out is None else out
        data = bytes(self._buf).rstrip(b"\x00")
        self._buf.clear()
        if data:
            self._add_nal(data, t, out)
        if self._au.slices:
            self._au.closed_by_end_mark = True
            out.append(self._au)
            self._au = AccessUnit()
        self._expect_start_code = True
        return out

    def reset(self) -> None:
        """Forget buffered bytes and the partial access unit (keeps SPS/PPS).

        Bytes that arrive next without a start code are dropped silently."""
        self._buf.clear()
        self._au = AccessUnit()
        self._expect_start_code = False

    def take_errors(self) -> list[str]:
        """Errors seen since the last call (and forget them)."""
        errs, self._errors = self._errors, []
        return errs

    @property
    def pending(self) -> bool:
        """Bytes or slices are waiting for an end (an idle flush would complete something)."""
        return bool(self._buf) or bool(self._au.slices)

    # -- internals ----------------------------------------------------------------------
    _expect_start_code = False

    def _drop_orphans(self) -> int:
        """Drop bytes before the first start code of the buffer; returns how many."""
        buf = self._buf
        if buf.startswith(b"\x00\x00\x01") or buf.startswith(b"\x00\x00\x00\x01"):
            self._expect_start_code = False
            return 0
        sc = buf.find(b"\x00\x00\x01")
        if sc < 0:  # keep up to 3 trailing zeros: maybe a start code split over chunks
            zeros = len(buf) - len(buf.rstrip(b"\x00"))
            n = len(buf) - min(zeros, 3)
        else:
            n = max(0, sc - 1) if sc >= 1 and buf[sc - 1] == 0 else sc
        if n:
            if self._expect_start_code:
                self._errors.append(f"{n} bytes without a start code dropped (lost packet?)")
                self._expect_start_code = False  # one loss, one error
            del buf[:n]
        if sc >= 0:
            self._expect_start_code = False
        return n

    def _peek_au_start(self, out: list[AccessUnit]) -> None:
        """Close the AU as soon as the *header* of the next AU's first NAL is seen.

        Without this the AU would wait until that NAL is complete, i.e. for the
        frame after next."""
        if not self._au.slices:
            return
        hdr = self._buf.find(b"\x00\x00\x01") + 3
        if hdr < 3 or hdr + 1 >= len(self._buf):
            return
        typ = self._buf[hdr] & 0x1F
        if typ in AU_START_TYPES or (1 <= typ <= 5 and self._buf[hdr + 1] & 0x80):
            out.append(self._au)
            self._au = AccessUnit()

    def _add_nal(self, data: bytes, t: float, out: list[AccessUnit]) -> None:
        hdr = data.find(b"\x00\x00\x01") + 3
        if hdr < 3 or hdr >= len(data):
            return  # empty NAL (start code only)
        b0 = data[hdr]
        if b0 & 0x80:
            self._errors.append("forbidden_zero_bit set in NAL header")
            return
        nal = Nal(data=data, type=b0 & 0x1F, ref_idc=(b0 >> 5) & 3, t_arrival=t)
        payload = data[hdr + 1 :]
        try:
            if nal.type == NAL_SPS:
                s = parse_sps(payload)
                self.sps[s.sps_id] = s
            elif nal.type == NAL_PPS:
                pps_id, sps_id = parse_pps_ids(payload)
                self.pps[pps_id] = sps_id
            elif 1 <= nal.type <= 5:
                nal.slice = parse_slice_header(payload, self.pps, self.sps)
        except BitstreamError as e:
            nal.error = str(e)
        au = self._au
        if au.slices and (
            nal.type in AU_START_TYPES
            or (nal.slice is not None and nal.slice.first_mb == 0)
        ):
            out.append(au)
            self._au = au = AccessUnit()
        au.nals.append(nal)
