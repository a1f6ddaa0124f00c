"""Rebuilding a truncated or damaged recording into a finished, indexed one."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

from rig.errors import RecordingError
from rig.recording.format import FRAME_SIZE, RAW_TOPIC
from rig.recording.format import OPCODES as _OPCODES
from rig.recording.format import RECORD_HEADER as _RECORD_HEADER


def recover_recording(
    source: str | os.PathLike[str], output: str | os.PathLike[str]
) -> dict[str, Any]:
    """Rebuild a truncated or unfinished recording into a finished, indexed one.

    Reads ``source`` record by record (the data section), checks every record is whole and
    every chunk decompresses and passes its CRC before copying its messages, and stops at the
    first record that is cut short or damaged. Returns a report: ``{"source", "output",
    "complete", "file_bytes", "recovered_bytes", "stopped", "chunks", "frames", "messages":
    {topic: n}, "metadata": [names], "attachments": [names], "start_s", "end_s"}``.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk
    from mcap.writer import CompressionType, IndexType, Writer

    source, output = Path(source), Path(output)
    if source.resolve() == output.resolve():
        raise RecordingError(f"{output}: the output must not be the file being recovered")
    try:
        data = source.read_bytes()
    except OSError as err:
        raise RecordingError(f"{source}: cannot read ({err.strerror})") from err
    if data[:8] != b"\x89MCAP0\r\n":
        raise RecordingError(
            f"{source}: not an MCAP file (expected the MCAP magic, found {data[:8]!r})"
        )

    report: dict[str, Any] = {
        "source": str(source),
        "output": str(output),
        "complete": False,
        "file_bytes": len(data),
        "recovered_bytes": 8,
        "stopped": "",
        "chunks": 0,
        "frames": 0,
        "messages": {},
        "metadata": [],
        "attachments": [],
        "start_s": None,
        "end_s": None,
    }
    schemas: dict[int, int] = {}
    schema_records: dict[int, Any] = {}
    channels: dict[int, int] = {}
    channel_topics: dict[int, str] = {}
    pending_channels: dict[int, Any] = {}
    t_first: int | None = None
    t_last: int | None = None

    output.parent.mkdir(parents=True, exist_ok=True)
    with open(output, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        writer.start(profile="", library="aberdeen-rig recover")

        def add_schema(rec: Any) -> None:
            if rec.id not in schemas:
                schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                schema_records[rec.id] = rec

        def add_channel(rec: Any) -> None:
            if rec.id in channels:
                return
            if rec.schema_id and rec.schema_id not in schemas:
                pending_channels[rec.id] = rec
                return
            channels[rec.id] = writer.register_channel(
                rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), dict(rec.metadata)
            )
            channel_topics[rec.id] = rec.topic

        def add_message(rec: Any) -> None:
            nonlocal t_first, t_last
            if rec.channel_id not in channels:
                return
            writer.add_message(
                channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence
            )
            topic = channel_topics[rec.channel_id]
            report["messages"][topic] = report["messages"].get(topic, 0) + 1
            if topic == RAW_TOPIC:
                report["frames"] += len(rec.data) // FRAME_SIZE
            end = max(rec.log_time, rec.publish_time) if topic == RAW_TOPIC else rec.log_time
            t_first = rec.log_time if t_first is None else min(t_first, rec.log_time)
            t_last = end if t_last is None else max(t_last, end)

        offset = 8
        while True:
            if offset + 9 > len(data):
                report["stopped"] = (
                    f"file ends at byte {len(data)} inside a record header"
                    if offset < len(data)
                    else f"file ends at byte {len(data)} without a footer"
                )
                break
            opcode, length = _RECORD_HEADER.unpack_from(data, offset)
            end = offset + 9 + length
            name = _OPCODES.get(opcode, f"opcode 0x{opcode:02x}")
            if end > len(data):
                report["stopped"] = (
                    f"{name} record at byte {offset} is cut short "
                    f"({len(data) - offset - 9} of {length} bytes)"
                )
                break
            body = ReadDataStream(io.BytesIO(data[offset + 9 : end]))
            try:
                if opcode == 0x06:
                    chunk = Chunk.read(body)
                    inner = breakup_chunk(chunk, validate_crc=True)
                    for rec in inner:
                        if isinstance(rec, Schema):
                            add_schema(rec)
                        elif isinstance(rec, Channel):
                            add_channel(rec)
                        elif isinstance(rec, Message):
                            add_message(rec)
                    report["chunks"] += 1
                elif opcode == 0x03:
                    add_schema(Schema.read(body))
                elif opcode == 0x04:
                    add_channel(Channel.read(body))
                elif opcode == 0x05:
                    add_message(Message.read(body, length))
                elif opcode == 0x0C:
                    rec = Metadata.read(body)
                    writer.add_metadata(rec.name, rec.metadata)
                    report["metadata"].append(rec.name)
                elif opcode == 0x09:
                    rec = Attachment.read(body)
                    writer.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
                    report["attachments"].append(rec.name)
                elif opcode in (0x0F, 0x02):
                    report["complete"] = True
                    report["stopped"] = "the file was complete"
                    offset = end
                    break
            except Exception as err:
                report["stopped"] = (
                    f"{name} record at byte {offset} is damaged ({err or type(err).__name__})"
                )
                break
            for cid, rec in list(pending_channels.items()):
                if rec.schema_id in schemas:
                    del pending_channels[cid]
                    add_channel(rec)
            offset = end
        report["recovered_bytes"] = offset
        writer.finish()
    report["start_s"] = None if t_first is None else t_first / 1e9
    report["end_s"] = None if t_last is None else t_last / 1e9
    return report
