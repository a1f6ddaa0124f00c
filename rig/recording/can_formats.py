"""Raw CAN for other tools: one MCAP message per frame, and ``.mcap`` for python-can.

``rig export --format mcap-frames`` writes the recording's frames as ROS 2 ``can_msgs/msg/Frame``
messages (schema encoding ``ros2msg``, message encoding ``cdr``, profile ``ros2``) on the topic
:data:`FRAMES_TOPIC`, one message per frame, ``log_time`` = ``publish_time`` = ``header.stamp``
= the frame's time on the recording clock; the recording's metadata and attachments are copied.
Foxglove, Lichtblick and ROS 2 tools (``ros2 bag`` with the MCAP storage plugin) decode it.

python-can loads third-party file formats from the entry point groups
``can.io.message_reader`` and ``can.io.message_writer`` (keyed by suffix; python-can >= 4.2).
This package registers ``.mcap`` in both (pyproject.toml): :class:`McapCanReader` reads the
raw frames of a recording, :class:`McapCanWriter` writes a recording of raw frames, so
``python -m can.logger -f x.mcap``, ``python -m can.player x.mcap`` and
``python -m can.logconvert x.mcap x.blf`` work on our recordings.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from rig.errors import RecordingError

FRAMES_TOPIC = "/can/frames"
FRAME_SCHEMA_NAME = "can_msgs/msg/Frame"
#: ``can_msgs/msg/Frame`` (ros-perception/ros_canopen, ROS 2) with its dependencies, as a
#: ``ros2msg`` schema (the definitions concatenated, the way rosbag2 writes them to MCAP)
FRAME_MSG_DEFINITION = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian


def frame_cdr_prefix(frame_id: str) -> tuple[bytes, struct.Struct]:
    """The frame_id part of a ``can_msgs/msg/Frame`` CDR message and the struct of the rest.

    CDR aligns each primitive to its size, counted from after the 4-byte encapsulation:
    ``sec`` i32 @0, ``nanosec`` u32 @4, ``frame_id`` (u32 length with the NUL, bytes, NUL)
    @8, then ``id`` u32 (aligned to 4), 3 bools, ``dlc`` u8 and ``data`` u8[8] (no length).
    """
    text = frame_id.encode() + b"\x00"
    end = 12 + len(text)
    pad = (-end) % 4
    return struct.pack("<I", len(text)) + text + b"\x00" * pad, struct.Struct("<I???B8s")


def frame_messages(
    rec: Any, frame_id: str = "can0"
) -> Iterator[tuple[int, bytes]]:
    """``(log_time_ns, CDR bytes)`` of every raw frame of an open recording, in order."""
    offset = rec.log_time_offset_ns()
    prefix, body = frame_cdr_prefix(frame_id)
    head = struct.Struct("<iI")
    for batch in rec.frame_batches():
        stamps = (batch["timestamp"] * 1e9).round().astype("int64") + offset
        for t_ns, arb, flags, dlc, data in zip(stamps.tolist(), batch["arbitration_id"].tolist(),
                                               batch["flags"].tolist(), batch["dlc"].tolist(),
                                               batch["data"]):
            t_ns = max(0, t_ns)
            payload = _CDR_LE + head.pack(t_ns // 10**9, t_ns % 10**9) + prefix + body.pack(
                arb, bool(flags & 0x02), bool(flags & 0x01), bool(flags & 0x04), dlc,
                data.tobytes())
            yield t_ns, payload


def export_mcap_frames(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    frame_id: str = "can0",
    force: bool = False,
) -> int:
    """Write the frames of a recording as ``can_msgs/msg/Frame`` (module docstring); returns
    the count. Through :func:`rig.output.atomic_output`."""
    from mcap.writer import CompressionType, Writer

    from rig.output import atomic_output
    from rig.recording.metadata import _MEDIA_TYPES
    from rig.recording.reader import open_recording

    count = 0
    with atomic_output(output, force=force, inputs=(path,)) as tmp, open_recording(path) as rec:
        if not rec.has_frames():
            raise RecordingError(f"{path}: no raw frames to export (channel /can/raw is missing)")
        with open(tmp, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="aberdeen-rig export")
            schema = writer.register_schema(FRAME_SCHEMA_NAME, "ros2msg",
                                            FRAME_MSG_DEFINITION.encode())
            channel = writer.register_channel(FRAMES_TOPIC, "cdr", schema)
            for name, values in rec.metadata().items():
                writer.add_metadata(name, values)
            started = int(rec.metadata().get("clock", {}).get("started_ns", "0") or 0)
            for name, data in rec.attachments().items():
                media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
                writer.add_attachment(started, started, name, media, data)
            for t_ns, payload in frame_messages(rec, frame_id):
                writer.add_message(channel, t_ns, payload, t_ns, count & 0xFFFFFFFF)
                count += 1
            writer.finish()
    return count


class McapCanReader(can.io.generic.MessageReader):
    """python-can reader of a recording's raw frames (``can.LogReader("x.mcap")``)."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        from rig.recording.reader import open_recording

        self._rec = open_recording(file)

    def __iter__(self) -> Iterator[can.Message]:
        yield from self._rec.frames()

    def stop(self) -> None:
        self._rec.close()


class McapCanWriter(can.io.generic.MessageWriter):
    """python-can writer of a recording of raw frames (``can.Logger("x.mcap")``): the
    recorder (:class:`rig.recording.writer.Recorder`) without a session, the bus clock taken
    as the wall clock (python-can's timestamps are epoch seconds)."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        from rig.recording.writer import Recorder

        if not isinstance(file, (str, os.PathLike)):
            raise RecordingError("can.Logger .mcap: expected a file name, found an open file")
        self._recorder = Recorder(file, force=bool(kwargs.get("force", False)))

    def on_message_received(self, msg: can.Message) -> None:
        self._recorder.on_message_received(msg)

    def stop(self) -> None:
        self._recorder.close()
