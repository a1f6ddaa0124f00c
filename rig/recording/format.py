"""The recording format: topic names, the 22-byte frame layout of ``/can/raw``, schemas.

A recording is one MCAP file with these channels (see ``docs/ARCHITECTURE.md``):

``/can/raw``
    every CAN frame, in arrival order, packed in batches: one MCAP message holds up to
    :data:`FRAMES_PER_BATCH` frames as a ROS 2 message (schema :data:`RAW_SCHEMA_NAME`,
    encoding ``ros2msg``, text :data:`RAW_SCHEMA`; message encoding ``cdr``, little endian),
    a struct of arrays: ``float64[] timestamp`` (s), ``uint32[] arbitration_id``,
    ``uint8[] flags`` (bits: :data:`FRAME_FLAGS`), ``uint8[] dlc``, ``uint8[] data`` (8 bytes
    a frame, zero-padded), so Foxglove, Lichtblick and ROS 2 tools decode it
    (:func:`encode_batch` / :func:`decode_batch`, schema version 3). The message's
    ``log_time`` is its last frame's time (when the batch was complete) and its
    ``publish_time`` its first frame's time, both on the recording clock. Older files, still
    read: ``aberdeen.CanFrameBatch.v2`` (the same times) and ``v1`` (the times the other way
    round) held consecutive 22-byte records of :data:`FRAME_STRUCT` (message encoding
    :data:`RAW_STRUCT_MESSAGE_ENCODING`, a JSON schema :data:`RAW_STRUCT_SCHEMA`).
``/devices/<device>``
    decoded samples, one JSON object per sample, with a JSON Schema whose properties carry
    ``unit``; ``log_time`` is the host receive time of the sample (``rx_time_s``) on the
    recording clock; ``t_s`` is the device's sample time.
``/events``, ``/results/steps``
    run events and per-step results, JSON.

One clock per file (:data:`CLOCK_METADATA`): every ``log_time`` (and attachment time) is on
the recording clock, wall-clock UTC in ns. The frame ``timestamp`` and the ``t_s`` /
``rx_time_s`` fields are on the bus clock: wall-clock epoch seconds on a real bus, simulated
seconds in an accelerated simulated session. Then ``log_time = bus time + log_time_offset``,
the offset being the wall-clock time at which the session's simulated clock read zero, so
every tool shows the date the session ran; files without the record have offset 0.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    import can
    import numpy as np

MCAP_MAGIC = b"\x89MCAP0\r\n"

RAW_TOPIC = "/can/raw"
EVENTS_TOPIC = "/events"
STEPS_TOPIC = "/results/steps"
DEVICE_TOPIC_PREFIX = "/devices/"

#: one CAN frame inside a ``/can/raw`` batch
FRAME_STRUCT = struct.Struct("<dIBB8s")
FRAME_SIZE = FRAME_STRUCT.size  # 22
FRAMES_PER_BATCH = 1024
#: bit of each flag in the ``flags`` byte of a frame record
FRAME_FLAGS = {
    "is_extended_id": 0x01,
    "is_remote_frame": 0x02,
    "is_error_frame": 0x04,
    "is_fd": 0x08,
    "bitrate_switch": 0x10,
    "error_state_indicator": 0x20,
    "is_rx": 0x40,
}
#: the raw batches of schema version 3 (this writer): ROS 2 message, CDR
RAW_SCHEMA_NAME = "aberdeen_msgs/msg/CanFrameBatch"
RAW_SCHEMA_ENCODING = "ros2msg"
RAW_MESSAGE_ENCODING = "cdr"
RAW_SCHEMA_VERSION = "3"
RAW_SCHEMA = f"""\
# aberdeen.CanFrameBatch version {RAW_SCHEMA_VERSION}: the raw CAN frames of /can/raw in arrival
# order, up to {FRAMES_PER_BATCH} a message, as a struct of arrays of one length n: frame i is
# timestamp[i], arbitration_id[i], flags[i], dlc[i] and data[8*i : 8*i+8].
# MCAP log_time = the last frame's time, publish_time = the first frame's, on the recording
# clock (wall-clock UTC, ns since 1970): log_time = timestamp * 1e9 + log_time_offset_ns of
# the file's metadata record 'clock' (0 on a real bus, whose bus clock is wall-clock time).
# flags bits:{"".join(f"{chr(10)}#   0x{bit:02x} {name}" for name, bit in FRAME_FLAGS.items())}
# The frame's bytes are data[8*i : 8*i + min(dlc[i], 8)] (none for a remote frame).
float64[] timestamp # s on the bus clock (simulated s in an accelerated simulated session)
uint32[] arbitration_id # 11-bit, or 29-bit if flags & 0x01
uint8[] flags # bits above
uint8[] dlc # data length code
uint8[] data # 8 bytes per frame, zero-padded (length 8 n)
"""
#: the raw batches of schema versions 1 and 2 (still read): records of FRAME_STRUCT
RAW_STRUCT_SCHEMA_NAMES = ("aberdeen.CanFrameBatch.v1", "aberdeen.CanFrameBatch.v2")
RAW_STRUCT_MESSAGE_ENCODING = "x-aberdeen-can-frames"
RAW_STRUCT_SCHEMA_ENCODING = "x-aberdeen-struct"
#: raw batch schemas the readers know: v1 (log_time = first frame, publish_time = last frame),
#: v2 (the other way round: publish_time never after log_time) and v3 (CDR, v2's times)
RAW_SCHEMA_NAMES = (*RAW_STRUCT_SCHEMA_NAMES, RAW_SCHEMA_NAME)
RAW_STRUCT_SCHEMA: dict[str, Any] = {
    "title": RAW_STRUCT_SCHEMA_NAMES[1],
    "description": (
        "A batch of raw CAN frames in arrival order: the message payload is a concatenation "
        "of fixed-size little-endian records, no header. log_time = the last frame's time, "
        "publish_time = the first frame's time, on the recording clock (ns; metadata 'clock': "
        "log_time = timestamp + log_time_offset_s). timestamp is on the bus clock (s). data "
        "is zero-padded to 8 bytes; the frame's bytes are data[:dlc] (none for a remote "
        "frame)."
    ),
    "byte_order": "little",
    "struct": FRAME_STRUCT.format,
    "record_size": FRAME_SIZE,
    "fields": [
        {"name": "timestamp", "type": "float64", "unit": "s"},
        {"name": "arbitration_id", "type": "uint32"},
        {"name": "flags", "type": "uint8", "bits": FRAME_FLAGS},
        {"name": "dlc", "type": "uint8"},
        {"name": "data", "type": "uint8[8]"},
    ],
}
JSON_ENCODING = "json"
JSON_SCHEMA_ENCODING = "jsonschema"

#: metadata records this project writes
METADATA_NAMES = ("rig", "protocol", "software", "session", "recorder", "clock")
#: the metadata record that says how the file's clocks relate (module docstring)
CLOCK_METADATA = "clock"


def clock_metadata(log_time_offset_ns: int, simulated: bool, started_ns: int) -> dict[str, str]:
    """The :data:`CLOCK_METADATA` record: the recording clock, the bus clock, their offset
    and the recording's start on the recording clock (when its attachments are stamped)."""
    import datetime as dt

    started = dt.datetime.fromtimestamp(started_ns / 1e9, dt.timezone.utc)
    return {
        "recording_clock": "wall-clock UTC, ns since 1970 (every log_time and attachment time)",
        "bus_clock": "simulated" if simulated else "wall-clock",
        "log_time_offset_ns": str(log_time_offset_ns),
        "log_time_offset_s": f"{log_time_offset_ns / 1e9:.9f}",
        "started_ns": str(started_ns),
        "started_utc": started.isoformat(timespec="microseconds"),
        "fields": "frame timestamp, t_s (device sample time) and rx_time_s (host receive "
                  "time) are bus-clock seconds; log_time = rx_time_s (samples), the last "
                  "frame's timestamp (raw batches) or t_s (events) + log_time_offset_s",
    }


def log_time_ns(t_s: float, offset_ns: int = 0) -> int:
    """A bus-clock time in s as a recording-clock ``log_time`` (uint64 ns: a negative or
    non-finite time becomes 0)."""
    try:
        return max(0, int(round(t_s * 1e9)) + offset_ns)
    except (OverflowError, ValueError):
        return 0


def frame_dtype() -> "np.dtype":
    """The numpy structured dtype equal to :data:`FRAME_STRUCT` (22 bytes, unaligned)."""
    import numpy as np

    return np.dtype(
        [
            ("timestamp", "<f8"),
            ("arbitration_id", "<u4"),
            ("flags", "u1"),
            ("dlc", "u1"),
            ("data", "u1", (8,)),
        ]
    )


#: CDR encapsulation header: plain CDR, little endian, no options
CDR_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
#: the fields of a CDR batch in order: (name, bytes per element, alignment, elements a frame)
_CDR_FIELDS = (
    ("timestamp", 8, 8, 1),
    ("arbitration_id", 4, 4, 1),
    ("flags", 1, 1, 1),
    ("dlc", 1, 1, 1),
    ("data", 1, 1, 8),
)


def _cdr_layout(n: int) -> tuple[list[tuple[str, int, int, int]], int]:
    """``([(field, length offset, data offset, element count)], size)`` of a CDR batch of
    ``n`` frames; offsets in the payload, aligned relative to the body after the 4-byte
    encapsulation header (an element's alignment applies only if there is one)."""
    out = []
    body = 0
    for name, size, align, per_frame in _CDR_FIELDS:
        body += -body % 4
        length_at = body
        body += 4
        count = n * per_frame
        if count:
            body += -body % align
        out.append((name, 4 + length_at, 4 + body, count))
        body += size * count
    return out, 4 + body


def encode_batch(frames: "np.ndarray") -> bytes:
    """A structured array of :func:`frame_dtype` as one ``/can/raw`` message of schema
    :data:`RAW_SCHEMA` (CDR, little endian): numpy copies, no Python per frame."""
    layout, size = _cdr_layout(len(frames))
    buf = bytearray(size)
    buf[:4] = CDR_HEADER
    for name, length_at, data_at, count in layout:
        _U32.pack_into(buf, length_at, count)
        buf[data_at : data_at + count * frames.dtype[name].base.itemsize] = \
            frames[name].tobytes()
    return bytes(buf)


def cdr_batch_size(payload: bytes) -> int:
    """The number of frames of a CDR batch (its first array's length), without decoding."""
    if len(payload) < 8:
        return 0
    return int(_U32.unpack_from(payload, 4)[0])


def decode_batch(payload: bytes) -> "np.ndarray":
    """One ``/can/raw`` message of schema :data:`RAW_SCHEMA` as a structured array of
    :func:`frame_dtype` (raises ValueError, saying what is wrong, on a malformed one)."""
    import numpy as np

    if len(payload) < 8 or payload[:2] != CDR_HEADER[:2]:
        raise ValueError(f"expected a little-endian CDR message (header {CDR_HEADER[:2].hex()}"
                         f"...), found {payload[:4].hex() or 'nothing'}")
    n = cdr_batch_size(payload)
    layout, size = _cdr_layout(n)
    if not size <= len(payload) < size + 4:  # a serialiser may pad the end to 4 bytes
        raise ValueError(f"a batch of {n} frames is {size} bytes, found {len(payload)}")
    frames = np.empty(n, dtype=frame_dtype())
    for name, length_at, data_at, count in layout:
        found = _U32.unpack_from(payload, length_at)[0]
        if found != count:
            raise ValueError(f"field {name}: expected {count} elements, found {found}")
        base = frames.dtype[name].base
        values = np.frombuffer(payload, dtype=base, count=count, offset=data_at)
        frames[name] = values.reshape(frames[name].shape)
    return frames


def array_to_messages(frames: "np.ndarray") -> Iterator["can.Message"]:
    """Turn a structured array of :func:`frame_dtype` into ``can.Message`` objects."""
    import can

    ext, rtr, err, fd, brs, esi, rx = (FRAME_FLAGS[k] for k in FRAME_FLAGS)
    timestamps = frames["timestamp"].tolist()
    ids = frames["arbitration_id"].tolist()
    flags = frames["flags"].tolist()
    dlcs = frames["dlc"].tolist()
    data = frames["data"].tobytes()
    for i, (ts, arb, fl, dlc) in enumerate(zip(timestamps, ids, flags, dlcs)):
        start = 8 * i
        remote = bool(fl & rtr)
        yield can.Message(
            timestamp=ts,
            arbitration_id=arb,
            is_extended_id=bool(fl & ext),
            is_remote_frame=remote,
            is_error_frame=bool(fl & err),
            is_fd=bool(fl & fd),
            bitrate_switch=bool(fl & brs),
            error_state_indicator=bool(fl & esi),
            is_rx=bool(fl & rx),
            dlc=dlc,
            data=None if remote else data[start : start + min(dlc, 8)],
            check=False,
        )


# MCAP record header: opcode u8, length u64; a Message record then has channel_id u16,
# sequence u32, log_time u64, publish_time u64, data.
RECORD_HEADER = struct.Struct("<BQ")
MESSAGE_HEADER = struct.Struct("<BQHIQQ")
MESSAGE_OPCODE = 0x05
CHUNK_OPCODE = 0x06
OPCODES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message_index",
    0x08: "chunk_index",
    0x09: "attachment",
    0x0A: "attachment_index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata_index",
    0x0E: "summary_offset",
    0x0F: "data_end",
}
