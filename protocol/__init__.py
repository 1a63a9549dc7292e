"""Wire protocol of oavat: message types, key expressions and codecs.

Depends on nothing of ours (only msgspec and numpy), so any client in any process can use it.
"""
from protocol.version import SCHEMA_VERSION
from protocol.keys import Keys, validate_vehicle
from protocol.messages import (
    CandidateMsg,
    CategoryLabels,
    Detections,
    FrameHeader,
    Health,
    OperatorReply,
    OperatorRequest,
    PlannedPath,
    PrototypeUpdate,
    Telemetry,
    TrackState,
    VelocityCommand,
)
from protocol.codec import MessageDecoder, encode, encode_frame, FrameDecoder

__all__ = [
    "SCHEMA_VERSION", "Keys", "validate_vehicle", "CandidateMsg", "CategoryLabels", "Detections",
    "FrameHeader", "Health", "OperatorReply", "OperatorRequest", "PlannedPath", "PrototypeUpdate",
    "Telemetry", "TrackState", "VelocityCommand", "MessageDecoder", "encode", "encode_frame",
    "FrameDecoder",
]
