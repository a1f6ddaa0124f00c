"""Rebuilding a truncated or damaged recording into a finished, indexed one (``rig recover``).

The data section is read record by record (the layout ``mcap``'s ``StreamReader`` walks).
Every record is checked before its content is kept: a chunk must decompress and pass its CRC,
an attachment its CRC, the other records must parse to exactly their length. A record that
fails starts a gap: the reader resynchronises on the next record that checks out (a chunk,
an attachment or a metadata record, found by scanning for its opcode and validating it), so
every intact chunk after a damaged one is kept. Exact duplicates of a chunk (same CRC, size
and times) are kept once. Channels and schemas come from the data section, else from the
summary section when the footer is intact (a damaged first chunk does not orphan the rest).

Each gap is reported with its byte range, the time span it leaves in the recording and an
estimate of the raw frames lost. Nothing recovered is an error (the output is not written).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.errors import RecordingError
from rig.output import atomic_output, check_output
from rig.recording.format import (
    CHUNK_OPCODE,
    CLOCK_METADATA,
    FRAME_SIZE,
    MCAP_MAGIC,
    OPCODES,
    RAW_MESSAGE_ENCODING,
    RAW_TOPIC,
    cdr_batch_size,
)
from rig.recording.format import RECORD_HEADER as _RECORD_HEADER

_SKIPPED = {0x01, 0x07, 0x08, 0x0A, 0x0B, 0x0D, 0x0E}  # header and index records: rebuilt
_END = {0x02, 0x0F}  # footer, data end
_RESYNC = (0x06, 0x09, 0x0C)  # records a resynchronisation may land on (checkable)
_COMPRESSIONS = (b"zstd", b"", b"lz4")


class _Damaged(Exception):
    """A record that does not check out (internal)."""


@dataclass
class _Gap:
    from_byte: int
    to_byte: int
    cause: str
    before_ns: int | None = None  # last raw frame time before the gap
    after_ns: int | None = None  # first raw frame time after it

    def as_dict(self, rate_hz: float | None, offset_ns: int = 0) -> dict[str, Any]:
        """The gap in the report, its times on the bus clock (log times less ``offset_ns``,
        the recording's ``clock`` record)."""
        start = None if self.before_ns is None else (self.before_ns - offset_ns) / 1e9
        end = None if self.after_ns is None else (self.after_ns - offset_ns) / 1e9
        lost = None
        if start is not None and end is not None and rate_hz:
            lost = max(0, round((end - start) * rate_hz) - 1)
        return {"from_byte": self.from_byte, "to_byte": self.to_byte, "cause": self.cause,
                "start_s": start, "end_s": end, "frames_lost": lost}


@dataclass
class _State:
    """What the walk has found so far."""

    report: dict[str, Any]
    writer: Any
    summary: Any = None
    schemas: dict[int, int] = field(default_factory=dict)
    channels: dict[int, int] = field(default_factory=dict)
    topics: dict[int, str] = field(default_factory=dict)
    cdr: set[int] = field(default_factory=set)  # channels of CDR messages (raw batches v3)
    pending: dict[int, Any] = field(default_factory=dict)
    seen_chunks: set[tuple[int, int, int, int]] = field(default_factory=set)
    gaps: list[_Gap] = field(default_factory=list)
    t_first: int | None = None
    t_last: int | None = None
    last_raw_ns: int | None = None
    #: log_time less bus time (the ``clock`` metadata record, once read): the report's times
    #: are on the bus clock, as ``rig info``'s
    offset_ns: int = 0
    #: messages whose channel is not defined yet (a chunk moved before the one defining it)
    orphans: dict[int, list[Any]] = field(default_factory=dict)


def _body(data: bytes, offset: int) -> tuple[int, int, int]:
    """``(opcode, body start, end)`` of the record at ``offset``; _Damaged if it cannot fit."""
    if offset + 9 > len(data):
        raise _Damaged(f"file ends at byte {len(data)} inside a record header")
    opcode, length = _RECORD_HEADER.unpack_from(data, offset)
    end = offset + 9 + length
    if end > len(data):
        raise _Damaged(
            f"{OPCODES.get(opcode, f'opcode 0x{opcode:02x}')} record at byte {offset} is cut "
            f"short ({len(data) - offset - 9} of {length} bytes)"
        )
    return opcode, offset + 9, end


def _stream(data: bytes, start: int, end: int) -> Any:
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(data[start:end]))


def _read_exact(reader: Any, data: bytes, start: int, end: int, *args: Any) -> Any:
    """``reader(stream)`` that must consume exactly the record's body."""
    stream = _stream(data, start, end)
    record = reader(stream, *args)
    if stream.count != end - start:
        raise _Damaged(f"{end - start}-byte record parsed as {stream.count} bytes")
    return record


def _check_chunk_header(data: bytes, start: int, end: int) -> None:
    """Cheap checks of a chunk body's layout (before decompressing it)."""
    if end - start < 40:
        raise _Damaged("chunk too short")
    (comp_len,) = struct.unpack_from("<I", data, start + 28)
    if comp_len > 4 or data[start + 32 : start + 32 + comp_len] not in _COMPRESSIONS:
        raise _Damaged("unknown chunk compression")
    (records_len,) = struct.unpack_from("<Q", data, start + 32 + comp_len)
    if start + 40 + comp_len + records_len != end:
        raise _Damaged("chunk length disagrees with its records")


def _chunk(data: bytes, start: int, end: int) -> tuple[Any, list[Any]]:
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    _check_chunk_header(data, start, end)
    chunk = _read_exact(Chunk.read, data, start, end)
    if chunk.uncompressed_size > 1 << 30:
        raise _Damaged("chunk claims more than 1 GiB")
    records = list(breakup_chunk(chunk, validate_crc=True))
    return chunk, records


def _check_attachment_header(data: bytes, start: int, end: int) -> None:
    """The attachment's fields must add up to its length exactly (no copy made)."""
    try:
        (name_len,) = struct.unpack_from("<I", data, start + 16)
        at = start + 20 + name_len
        (media_len,) = struct.unpack_from("<I", data, at)
        at += 4 + media_len
        (data_len,) = struct.unpack_from("<Q", data, at)
    except struct.error:
        raise _Damaged("attachment too short") from None
    if name_len > 4096 or media_len > 4096 or at + 8 + data_len + 4 != end:
        raise _Damaged("attachment fields disagree with its length")


def _check_metadata_header(data: bytes, start: int, end: int) -> None:
    try:
        (name_len,) = struct.unpack_from("<I", data, start)
        (map_len,) = struct.unpack_from("<I", data, start + 4 + name_len)
    except struct.error:
        raise _Damaged("metadata too short") from None
    if name_len > 4096 or start + 8 + name_len + map_len != end:
        raise _Damaged("metadata fields disagree with its length")


def _attachment(data: bytes, start: int, end: int) -> Any:
    from mcap.records import Attachment

    _check_attachment_header(data, start, end)
    view = memoryview(data)
    if zlib.crc32(view[start : end - 4]) != struct.unpack_from("<I", data, end - 4)[0]:
        raise _Damaged("attachment CRC mismatch")
    return _read_exact(Attachment.read, data, start, end)


def _checks_out(data: bytes, offset: int) -> bool:
    """True if a chunk, attachment or metadata record at ``offset`` is whole and checks out."""
    from mcap.records import Metadata

    try:
        opcode, start, end = _body(data, offset)
        if opcode == CHUNK_OPCODE:
            _chunk(data, start, end)
        elif opcode == 0x09:
            _attachment(data, start, end)
        elif opcode == 0x0C:
            _check_metadata_header(data, start, end)
            record = _read_exact(Metadata.read, data, start, end)
            if not record.name.isprintable() or not record.name:
                return False
            if end < len(data) and data[end] not in OPCODES:
                return False
        else:
            return False
    except Exception:
        return False
    return True


def _resync(data: bytes, offset: int, candidates: list[int]) -> int | None:
    """The first offset after ``offset`` where a checkable record starts, or None."""
    best: int | None = None
    for start in candidates:  # chunk starts from an intact summary: the likely answers
        if start > offset and _checks_out(data, start):
            best = start
            break
    positions = [p for p in (data.find(bytes((op,)), offset + 1) for op in _RESYNC) if p >= 0]
    while positions:
        p = min(positions)
        if best is not None and p >= best:
            break
        if _checks_out(data, p):
            return p
        op = data[p]
        nxt = data.find(bytes((op,)), p + 1)
        positions.remove(p)
        if nxt >= 0:
            positions.append(nxt)
    return best


def _summary(data: bytes) -> Any:
    """The summary section, if the footer and summary are intact enough to parse."""
    from mcap.reader import SeekingReader

    if data[-8:] != MCAP_MAGIC:
        return None
    try:
        return SeekingReader(io.BytesIO(data)).get_summary()
    except Exception:
        return None


def recover_recording(
    source: str | os.PathLike[str], output: str | os.PathLike[str], *, force: bool = False
) -> dict[str, Any]:
    """Rebuild a truncated or damaged recording ``source`` into ``output``.

    Returns a report: ``{"source", "output", "complete", "file_bytes", "recovered_bytes",
    "stopped", "chunks", "damaged_chunks", "duplicate_chunks", "frames", "messages":
    {topic: n}, "metadata": [names], "attachments": [names], "start_s", "end_s", "gaps":
    [{"from_byte", "to_byte", "cause", "start_s", "end_s", "frames_lost"}]}``
    (``frames_lost`` an estimate from the frame rate). ``output`` follows :mod:`rig.output`
    (never the source, never an existing file without ``force``, renamed into place only on
    success); nothing recovered is a RecordingError and ``output`` is not written.
    """
    from mcap.writer import CompressionType, IndexType, Writer

    source, output = Path(source), Path(output)
    check_output(output, force=force, inputs=(source,))
    try:
        data = source.read_bytes()
    except OSError as err:
        raise RecordingError(f"{source}: cannot read ({err.strerror})") from err
    if data[:8] != MCAP_MAGIC:
        raise RecordingError(
            f"{source}: not an MCAP file (expected the MCAP magic, found {data[:8]!r})"
        )
    report: dict[str, Any] = {
        "source": str(source), "output": str(output), "complete": False,
        "file_bytes": len(data), "recovered_bytes": 8, "stopped": "", "chunks": 0,
        "damaged_chunks": 0, "duplicate_chunks": 0, "frames": 0, "messages": {},
        "metadata": [], "attachments": [], "start_s": None, "end_s": None, "gaps": [],
    }
    with atomic_output(output, force=force, inputs=(source,)) as tmp, open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        writer.start(profile="", library="aberdeen-rig recover")
        state = _State(report=report, writer=writer, summary=_summary(data))
        _walk(data, state)
        if not report["messages"]:
            raise RecordingError(
                f"{source}: nothing could be recovered ({report['stopped']}); "
                f"{output} was not written"
            )
        writer.finish()
    _finish_report(state)
    return report


def _walk(data: bytes, state: _State) -> None:
    report = state.report
    indexed = {c.chunk_start_offset: c for c in state.summary.chunk_indexes} \
        if state.summary is not None else {}
    candidates = sorted(indexed)
    offset = 8
    good_end = 8
    while offset < len(data):
        try:
            opcode, start, end = _body(data, offset)
            if opcode in _END and not _is_end(data, opcode, start, end):
                raise _Damaged(f"a {OPCODES[opcode]} record where the data goes on")
            if opcode in _END:
                report["complete"] = not state.gaps
                report["stopped"] = "the file was complete" if not state.gaps else (
                    f"reached the end of the data at byte {offset}")
                good_end = end
                break
            _record(data, opcode, start, end, offset, state)
            offset = good_end = end
        except _Damaged as err:
            cause = str(err)
        except Exception as err:  # mcap's parsers raise plain errors on damaged bytes
            cause = f"{type(err).__name__}: {err}".split("\n")[0]
        else:
            continue
        kept_end = _as_chunk(data, offset, state) if offset in indexed else None
        if kept_end is not None:  # only the chunk's opcode was hit
            offset = good_end = kept_end
            continue
        name = "chunk" if offset in indexed else OPCODES.get(data[offset],
                                                              f"opcode 0x{data[offset]:02x}")
        if "cut short" not in cause and "inside a record header" not in cause:
            cause = f"{name} record at byte {offset} is damaged ({cause})"
        if name == "chunk":
            report["damaged_chunks"] += 1
        nxt = _resync(data, offset, candidates)
        gap = _Gap(offset, len(data) if nxt is None else nxt, cause, before_ns=state.last_raw_ns)
        known = indexed.get(offset)
        if known is not None:  # the summary knows the damaged chunk's times
            gap.before_ns, gap.after_ns = known.message_start_time, known.message_end_time
        state.gaps.append(gap)
        if nxt is None:
            report["stopped"] = cause
            break
        offset = nxt
    else:
        report["stopped"] = f"file ends at byte {len(data)} without a footer"
    report["recovered_bytes"] = good_end


def _as_chunk(data: bytes, offset: int, state: _State) -> int | None:
    """The summary says a chunk starts at ``offset`` but its opcode is damaged: the chunk is
    still kept if the rest of it checks out (CRC). Returns its end, or None."""
    if data[offset] == CHUNK_OPCODE:
        return None  # a real chunk opcode: the damage is elsewhere in it
    try:
        _opcode, start, end = _body(data, offset)
        _chunk(data, start, end)
    except Exception:
        return None
    _record(data, CHUNK_OPCODE, start, end, offset, state)
    return end


_SUMMARY_OPCODES = {0x02, 0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D, 0x0E}


def _is_end(data: bytes, opcode: int, start: int, end: int) -> bool:
    """A footer or data-end record that really ends the data section (a flipped chunk opcode
    can read as either)."""
    if opcode == 0x02:
        return end - start == 20 and end == len(data) - len(MCAP_MAGIC) \
            and data.endswith(MCAP_MAGIC)
    if end - start != 4:
        return False
    return end == len(data) or data[end] in _SUMMARY_OPCODES


def _record(data: bytes, opcode: int, start: int, end: int, offset: int, state: _State) -> None:
    """Check one record of the data section and copy what it holds."""
    from mcap.records import Channel, Message, Metadata, Schema

    if opcode == CHUNK_OPCODE:
        chunk, records = _chunk(data, start, end)
        key = (chunk.uncompressed_crc, chunk.uncompressed_size, chunk.message_start_time,
               chunk.message_end_time)
        if key in state.seen_chunks:
            state.report["duplicate_chunks"] += 1
            return
        state.seen_chunks.add(key)
        for rec in records:
            if isinstance(rec, Schema):
                _add_schema(state, rec)
            elif isinstance(rec, Channel):
                _add_channel(state, rec)
            elif isinstance(rec, Message):
                _add_message(state, rec)
        state.report["chunks"] += 1
    elif opcode == 0x03:
        _add_schema(state, _read_exact(Schema.read, data, start, end))
    elif opcode == 0x04:
        _add_channel(state, _read_exact(Channel.read, data, start, end))
    elif opcode == 0x05:
        _add_message(state, Message.read(_stream(data, start, end), end - start))
    elif opcode == 0x0C:
        _check_metadata_header(data, start, end)
        rec = _read_exact(Metadata.read, data, start, end)
        state.writer.add_metadata(rec.name, rec.metadata)
        state.report["metadata"].append(rec.name)
        if rec.name == CLOCK_METADATA:
            try:
                state.offset_ns = int(rec.metadata.get("log_time_offset_ns", "0"))
            except ValueError:
                pass  # a damaged clock record: log times reported as they are
    elif opcode == 0x09:
        rec = _attachment(data, start, end)
        state.writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                    rec.data)
        state.report["attachments"].append(rec.name)
    elif opcode == 0x07:
        if end - start < 6 or struct.unpack_from("<I", data, start + 2)[0] != end - start - 6:
            raise _Damaged("message index length disagrees with its entries")
    elif opcode not in _SKIPPED:
        raise _Damaged(f"unknown opcode 0x{opcode:02x}")


def _add_schema(state: _State, rec: Any) -> None:
    if rec.id not in state.schemas:
        state.schemas[rec.id] = state.writer.register_schema(rec.name, rec.encoding, rec.data)


def _add_channel(state: _State, rec: Any) -> None:
    if rec.id in state.channels:
        return
    if rec.schema_id and rec.schema_id not in state.schemas:
        schema = state.summary.schemas.get(rec.schema_id) if state.summary is not None else None
        if schema is None:
            state.pending[rec.id] = rec
            return
        _add_schema(state, schema)
    state.channels[rec.id] = state.writer.register_channel(
        rec.topic, rec.message_encoding, state.schemas.get(rec.schema_id, 0), dict(rec.metadata)
    )
    state.topics[rec.id] = rec.topic
    if rec.message_encoding == RAW_MESSAGE_ENCODING:
        state.cdr.add(rec.id)
    for message in state.orphans.pop(rec.id, ()):
        _add_message(state, message)


def _add_message(state: _State, rec: Any) -> None:
    if rec.channel_id not in state.channels:
        for cid, pending in list(state.pending.items()):
            if pending.schema_id in state.schemas:
                del state.pending[cid]
                _add_channel(state, pending)
        known = state.summary.channels.get(rec.channel_id) if state.summary is not None else None
        if rec.channel_id not in state.channels and known is not None:
            _add_channel(state, known)
        if rec.channel_id not in state.channels:
            state.orphans.setdefault(rec.channel_id, []).append(rec)
            return
    state.writer.add_message(
        state.channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence
    )
    topic = state.topics[rec.channel_id]
    report = state.report
    report["messages"][topic] = report["messages"].get(topic, 0) + 1
    start = end = rec.log_time
    if topic == RAW_TOPIC:  # a batch reaches from its first frame to its last (any version)
        report["frames"] += (cdr_batch_size(rec.data) if rec.channel_id in state.cdr
                             else len(rec.data) // FRAME_SIZE)
        start = min(rec.log_time, rec.publish_time)
        end = max(rec.log_time, rec.publish_time)
        for gap in state.gaps:
            if gap.after_ns is None:
                gap.after_ns = start
        state.last_raw_ns = end
    state.t_first = start if state.t_first is None else min(state.t_first, start)
    state.t_last = end if state.t_last is None else max(state.t_last, end)


def _finish_report(state: _State) -> None:
    report = state.report
    offset = state.offset_ns
    report["start_s"] = None if state.t_first is None else (state.t_first - offset) / 1e9
    report["end_s"] = None if state.t_last is None else (state.t_last - offset) / 1e9
    rate = None  # frames per second of the time the recovered frames cover (gaps left out)
    if state.t_first is not None and state.t_last and state.t_last > state.t_first:
        missing_ns = sum(max(0, g.after_ns - g.before_ns) for g in state.gaps
                         if g.before_ns is not None and g.after_ns is not None)
        covered_ns = state.t_last - state.t_first - missing_ns
        if covered_ns > 0:
            rate = report["frames"] / (covered_ns / 1e9)
    report["gaps"] = [gap.as_dict(rate, offset) for gap in state.gaps]
    lost = sum(len(v) for v in state.orphans.values())
    if lost:
        report["orphaned_messages"] = lost  # their channel was never defined
