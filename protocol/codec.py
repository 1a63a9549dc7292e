"""Encoding and validating decoding of protocol messages.

Decoding never raises into the caller's loop: a malformed, wrong-kind or wrong-version message
is dropped, counted per reason, and logged once per (message kind, reason).
"""
from __future__ import annotations

import logging
import struct
from collections import Counter
from typing import Generic, Optional, TypeVar

import msgspec
import numpy as np

from protocol.messages import FrameHeader
from protocol.version import SCHEMA_VERSION

log = logging.getLogger(__name__)

T = TypeVar("T", bound=msgspec.Struct)

_encoder = msgspec.msgpack.Encoder()
_HEADER_LEN = struct.Struct("<I")
_MAX_HEADER = 4096
_CHANNELS = {"rgb24": 3, "gray8": 1}


class _Envelope(msgspec.Struct):
    """What every message has, read first so a wrong version is told apart from garbage."""

    kind: str
    v: int


_envelope_decoder = msgspec.msgpack.Decoder(_Envelope)


def encode(msg: msgspec.Struct) -> bytes:
    """Serialise a protocol message to msgpack bytes (non-blocking, ~µs)."""
    return _encoder.encode(msg)


class _DropCounter:
    def __init__(self, name: str) -> None:
        self.name = name
        self.dropped: Counter[str] = Counter()
        self.last_reason = ""

    def drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        self.last_reason = reason
        if self.dropped[reason] == 1:
            log.warning("dropping %s message (%s): %s; further drops of this kind are only counted",
                        self.name, reason, detail)

    @property
    def total(self) -> int:
        return sum(self.dropped.values())


class MessageDecoder(Generic[T], _DropCounter):
    """Validating decoder for one message type.

    `decode(buf)` returns the message, or None (counted in `dropped[reason]`) when the bytes are
    not msgpack, not this kind, another schema version, or fail type validation.
    """

    def __init__(self, msg_type: type[T]) -> None:
        _DropCounter.__init__(self, msg_type.__name__)
        self.msg_type = msg_type
        self.kind = msg_type.__struct_config__.tag
        self._decoder = msgspec.msgpack.Decoder(msg_type)

    def decode(self, buf: bytes | bytearray | memoryview) -> Optional[T]:
        try:
            env = _envelope_decoder.decode(buf)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.drop("malformed", str(exc))
            return None
        if env.kind != self.kind:
            self.drop("wrong_kind", f"expected {self.kind!r}, got {env.kind!r}")
            return None
        if env.v != SCHEMA_VERSION:
            self.drop("wrong_version", f"expected v{SCHEMA_VERSION}, got v{env.v}")
            return None
        try:
            return self._decoder.decode(buf)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.drop("invalid", str(exc))
            return None


def encode_frame(header: FrameHeader, pixels: np.ndarray) -> bytes:
    """Frame wire format: u32 little-endian header length, msgpack header, raw C-order pixels.

    `pixels` must be uint8 of shape (height, width, 3) for rgb24. Raises ValueError otherwise.
    """
    channels = _CHANNELS.get(header.pixel_format)
    if channels is None:
        raise ValueError(f"pixel_format must be one of {sorted(_CHANNELS)}, got {header.pixel_format!r}")
    expected = (header.height, header.width, channels) if channels > 1 else (header.height, header.width)
    if pixels.dtype != np.uint8 or pixels.shape != expected:
        raise ValueError(f"pixels must be uint8 {expected}, got {pixels.dtype} {pixels.shape}")
    head = _encoder.encode(header)
    return b"".join((_HEADER_LEN.pack(len(head)), head, np.ascontiguousarray(pixels).data))


class FrameDecoder(_DropCounter):
    """Validating decoder of `encode_frame` buffers. Returns (header, pixels) or None (counted)."""

    def __init__(self) -> None:
        super().__init__("frame")
        self._headers: MessageDecoder[FrameHeader] = MessageDecoder(FrameHeader)

    def decode(self, buf: bytes | bytearray | memoryview) -> Optional[tuple[FrameHeader, np.ndarray]]:
        view = memoryview(buf)
        if len(view) < _HEADER_LEN.size:
            self.drop("malformed", f"{len(view)} bytes is shorter than the length prefix")
            return None
        (n,) = _HEADER_LEN.unpack_from(view)
        if n > _MAX_HEADER or _HEADER_LEN.size + n > len(view):
            self.drop("malformed", f"header length {n} does not fit a {len(view)}-byte buffer")
            return None
        header = self._headers.decode(view[_HEADER_LEN.size:_HEADER_LEN.size + n])
        if header is None:
            self.dropped[self._headers.last_reason] += 1
            self.last_reason = self._headers.last_reason
            return None
        channels = _CHANNELS.get(header.pixel_format)
        if channels is None or header.width <= 0 or header.height <= 0:
            self.drop("invalid", f"bad geometry/format {header.width}x{header.height} {header.pixel_format!r}")
            return None
        body = view[_HEADER_LEN.size + n:]
        size = header.width * header.height * channels
        if len(body) != size:
            self.drop("invalid", f"pixel buffer is {len(body)} bytes, header says {size}")
            return None
        shape = (header.height, header.width, channels) if channels > 1 else (header.height, header.width)
        pixels = np.frombuffer(body, dtype=np.uint8).reshape(shape)
        return header, pixels
