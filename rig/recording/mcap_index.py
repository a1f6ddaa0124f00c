"""Indexed, checked access to a finished MCAP file (the layer under the recording reader).

Every failure to read is a :class:`rig.errors.RecordingError` naming the file; a damaged
chunk or record is named with its byte offset.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:  # typing.Self is Python 3.11+
    from typing_extensions import Self

from rig.errors import RecordingError
from rig.recording.format import (
    CHUNK_OPCODE,
    MCAP_MAGIC,
    MESSAGE_HEADER,
    MESSAGE_OPCODE,
    RECORD_HEADER,
)


@dataclass
class ChannelInfo:
    """One channel of a recording, with its schema and message count."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes = field(repr=False)
    messages: int = 0

    def json_schema(self) -> dict[str, Any]:
        """The channel's schema parsed as JSON (raises RecordingError if it is not JSON)."""
        try:
            return json.loads(self.schema_data) if self.schema_data else {}
        except ValueError as err:
            raise RecordingError(
                f"channel {self.topic}: schema {self.schema_name!r} is not JSON ({err})"
            ) from err


_RECORD_HEADER = RECORD_HEADER
_MESSAGE_HEADER = MESSAGE_HEADER
_SCAN_HEADER = struct.Struct("<BQH")  # opcode, length, and channel_id if it is a Message
_MESSAGE_OPCODE = MESSAGE_OPCODE
#: a chunk header claiming more uncompressed bytes than this is damaged (ours are 2 MiB)
MAX_CHUNK_BYTES = 1 << 30


def _cause(err: object) -> str:
    """An exception as a short cause for one error line."""
    if isinstance(err, BaseException):
        text = str(err).splitlines()[0] if str(err) else ""
        return f"{type(err).__name__}: {text}" if text else type(err).__name__
    return str(err)


class IndexedMcap:
    """Indexed access to a finished MCAP file: its summary, channels, chunks (checked against
    their CRC), the messages of chosen channels, metadata and attachments.

    Reads only the chunks and the messages of the channels asked for, using the MCAP chunk
    and message indexes, so that reading the raw frames of an hour-long session does not
    parse its decoded samples. Any damage is one RecordingError line naming the chunk (or
    record) and its byte offset, and how to ``rig recover`` the file.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:

        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot open ({err.strerror})") from err
        try:
            self._size = os.fstat(self._file.fileno()).st_size
            head = self._file.read(8)
            if head != MCAP_MAGIC:
                raise RecordingError(
                    f"{self.path}: not an MCAP file (expected the MCAP magic, found {head[:8]!r})"
                )
            summary = self._read_summary()
        except BaseException:
            self._file.close()
            raise
        self._summary = summary
        self.channels: dict[str, ChannelInfo] = {}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            self.channels[channel.topic] = ChannelInfo(
                id=channel.id,
                topic=channel.topic,
                message_encoding=channel.message_encoding,
                schema_name=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                schema_data=bytes(schema.data) if schema else b"",
                messages=int(counts.get(channel.id, 0)),
            )
        self._chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        self._chunk_number = {c.chunk_start_offset: i + 1 for i, c in enumerate(self._chunks)}

    def _read_summary(self) -> Any:
        """The MCAP summary; a missing or damaged one is one RecordingError line with the
        byte offset (the footer's, or the summary section's)."""
        from mcap.reader import SeekingReader

        recover = f"rebuild it with: rig recover {self.path} -o FIXED.mcap"
        tail_at = self._size - len(MCAP_MAGIC)
        self._file.seek(max(0, tail_at))
        if self._size < 2 * len(MCAP_MAGIC) + 29 or self._file.read(8) != MCAP_MAGIC:
            raise RecordingError(
                f"{self.path}: truncated or unfinished MCAP file (no MCAP footer at the end, "
                f"byte {self._size}); {recover}"
            )
        footer_at = tail_at - 29
        self._file.seek(footer_at)
        opcode, length, summary_start, _offsets, _crc = struct.unpack("<BQQQI", self._file.read(29))
        where = f"byte {summary_start}" if summary_start else f"the footer at byte {footer_at}"
        if opcode != 0x02 or length != 20 or summary_start > footer_at:
            raise RecordingError(
                f"{self.path}: damaged MCAP footer at byte {footer_at} (expected a footer "
                f"record, found opcode 0x{opcode:02x}, length {length}); {recover}"
            )
        self._file.seek(0)
        self._reader = SeekingReader(self._file)
        try:
            summary = self._reader.get_summary()
        except Exception as err:  # mcap raises plain errors on damaged records
            raise RecordingError(
                f"{self.path}: damaged summary section at {where} "
                f"({_cause(err)}); {recover}"
            ) from err
        if summary is None:
            raise RecordingError(
                f"{self.path}: unfinished MCAP file (no summary section); {recover}"
            )
        return summary

    def _damaged(self, chunk_index: Any, cause: object) -> RecordingError:
        offset = chunk_index.chunk_start_offset
        number = self._chunk_number.get(offset, 0)
        return RecordingError(
            f"{self.path}: chunk {number} of {len(self._chunks)} at byte {offset} is damaged "
            f"({_cause(cause)}); rebuild the intact chunks with: rig recover {self.path} "
            "-o FIXED.mcap"
        )

    # -- context manager -------------------------------------------------------------------
    def close(self) -> None:
        """Close the file (safe to call twice)."""
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- low level ------------------------------------------------------------------------
    def _channel(self, topic: str) -> ChannelInfo:
        try:
            return self.channels[topic]
        except KeyError:
            raise RecordingError(
                f"{self.path}: no channel {topic!r} "
                f"(channels: {', '.join(sorted(self.channels)) or 'none'})"
            ) from None

    def _read_chunk_data(self, chunk_index: Any) -> bytes:
        """The chunk's records, decompressed and checked against the chunk's CRC; any damage
        is one RecordingError naming the chunk and its byte offset."""
        try:
            return self._chunk_records(chunk_index)
        except RecordingError:
            raise
        except Exception as err:  # zstd, lz4, struct, MemoryError: all say "damaged"
            raise self._damaged(chunk_index, err) from err

    def _chunk_records(self, chunk_index: Any) -> bytes:
        import zstandard

        start = chunk_index.chunk_start_offset
        stream = self._file
        stream.seek(start)
        head = stream.read(9 + 32)
        if len(head) < 41:
            raise self._damaged(chunk_index, "cut short")
        opcode, length, _t0, _t1, size, crc, comp_len = struct.unpack("<BQQQQII", head)
        if opcode != CHUNK_OPCODE or start + 9 + length > self._size:
            raise self._damaged(
                chunk_index, f"expected a chunk record, found opcode 0x{opcode:02x} "
                f"of {length} bytes"
            )
        if comp_len > 16 or size != chunk_index.uncompressed_size or size > MAX_CHUNK_BYTES:
            raise self._damaged(chunk_index, "chunk header disagrees with the chunk index")
        compression = stream.read(comp_len).decode("ascii")
        (data_len,) = struct.unpack("<Q", stream.read(8))
        if data_len > length:
            raise self._damaged(chunk_index, "records longer than the chunk")
        data = stream.read(data_len)
        if len(data) != data_len:
            raise self._damaged(chunk_index, "cut short")
        if compression == "zstd":
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "":
            out = data
        elif compression == "lz4":
            try:
                import lz4.frame  # type: ignore[import-not-found]
            except ImportError as err:
                raise RecordingError(f"{self.path}: lz4 chunks need the lz4 package") from err
            out = bytes(lz4.frame.decompress(data))
        else:
            raise self._damaged(chunk_index, f"unknown chunk compression {compression!r}")
        if len(out) != size:
            raise self._damaged(chunk_index, f"{len(out)} bytes where the chunk says {size}")
        if crc and zlib.crc32(out) != crc:
            raise self._damaged(chunk_index, "CRC mismatch")
        return out

    def _message_offsets(self, chunk_index: Any, channel_id: int) -> list[int]:
        offset = chunk_index.message_index_offsets.get(channel_id)
        if offset is None:
            return []
        try:
            self._file.seek(offset)
            opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
            if opcode != 0x07 or length > self._size - offset:
                raise ValueError("not a message index")
            body = self._file.read(length)
            (records_len,) = struct.unpack_from("<I", body, 2)
            pairs = struct.unpack_from(f"<{records_len // 8}Q", body, 6)
        except (struct.error, ValueError, OverflowError, OSError) as err:
            raise self._damaged(
                chunk_index, f"its message index at byte {offset} is damaged: {err}"
            ) from err
        return sorted(pairs[1::2])

    def _chunk_messages(
        self, chunk_index: Any, channel_ids: frozenset[int]
    ) -> Iterator[tuple[int, int, int, bytes]]:
        """:meth:`_chunk_messages_unchecked`, with any damage one RecordingError line."""
        try:
            yield from self._chunk_messages_unchecked(chunk_index, channel_ids)
        except RecordingError:
            raise
        except (struct.error, ValueError, IndexError, OverflowError, MemoryError, OSError) as err:
            raise self._damaged(chunk_index, err) from err

    def _chunk_messages_unchecked(
        self, chunk_index: Any, channel_ids: frozenset[int]
    ) -> Iterator[tuple[int, int, int, bytes]]:
        """``(channel_id, log_time, publish_time, payload)`` of the wanted channels in one chunk,
        in record order.

        Uses the chunk's message indexes (our recorder writes them), else scans the chunk's
        records (files of other writers may have none).
        """
        unpack = _MESSAGE_HEADER.unpack_from
        if chunk_index.message_index_offsets:
            offsets = sorted(
                o for cid in channel_ids for o in self._message_offsets(chunk_index, cid)
            )
            if not offsets:
                return
            data = self._read_chunk_data(chunk_index)
            for off in offsets:
                opcode, length, cid, _seq, log_time, publish_time = unpack(data, off)
                if opcode != _MESSAGE_OPCODE or cid not in channel_ids or off + 9 + length > len(data):
                    raise self._damaged(chunk_index, "its message index points at a wrong record")
                yield cid, log_time, publish_time, data[off + 31 : off + 9 + length]
            return
        data = self._read_chunk_data(chunk_index)
        header = _SCAN_HEADER.unpack_from
        off, end = 0, len(data)
        try:
            while off < end:
                opcode, length, cid = header(data, off)
                if opcode == _MESSAGE_OPCODE and cid in channel_ids:
                    _op, _len, _cid, _seq, log_time, publish_time = unpack(data, off)
                    yield cid, log_time, publish_time, data[off + 31 : off + 9 + length]
                off += 9 + length
        except struct.error:
            off = -1
        if off != end:
            raise self._damaged(chunk_index, "a record runs past the end of the chunk")

    def iter_topics(
        self, topics: Iterable[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, int, int, bytes]]:
        """``(topic, log_time_ns, publish_time_ns, payload)`` of several topics in one pass,
        in file order.

        ``start_ns``/``end_ns`` skip chunks entirely outside ``[start_ns, end_ns]`` and
        messages ending before ``start_ns``; finer filtering is the caller's. (A raw batch
        reaches from the lesser of its ``log_time`` and ``publish_time`` to the greater, so
        one chunk past ``end_ns`` is read too: it may hold a batch logged at its last frame
        that began before ``end_ns``.)
        """
        by_id = {self._channel(t).id: t for t in topics}
        ids = frozenset(by_id)
        past_end = False
        for chunk_index in self._chunks:
            if chunk_index.message_index_offsets and ids.isdisjoint(
                chunk_index.message_index_offsets
            ):
                continue
            if end_ns is not None and chunk_index.message_start_time > end_ns:
                if past_end:
                    continue
                past_end = True
            for cid, log_time, publish_time, payload in self._chunk_messages(chunk_index, ids):
                if start_ns is not None and max(log_time, publish_time) < start_ns:
                    continue
                yield by_id[cid], log_time, publish_time, payload

    def iter_raw(
        self, topic: str, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, int, bytes]]:
        """``(log_time_ns, publish_time_ns, payload)`` of every message on ``topic``, in file
        order."""
        for _topic, log_time, publish_time, payload in self.iter_topics((topic,), start_ns, end_ns):
            yield log_time, publish_time, payload

    # -- frames ---------------------------------------------------------------------------
    def _summary_record(self, offset: int, opcode: int, what: str) -> Any:
        """The body of the record at ``offset`` (from the summary's indexes) as a stream."""
        from mcap.data_stream import ReadDataStream

        self._file.seek(offset)
        found, length = _RECORD_HEADER.unpack(self._file.read(9))
        if found != opcode or offset + 9 + length > self._size:
            raise ValueError(f"expected a {what} record, found opcode 0x{found:02x}")
        body = self._file.read(length)
        if opcode == 0x09 and zlib.crc32(body[:-4]) != struct.unpack_from("<I", body, len(body) - 4)[0]:
            raise ValueError("CRC mismatch")
        return ReadDataStream(io.BytesIO(body))

    def _record_error(self, what: str, name: str, offset: int, err: Exception) -> RecordingError:
        return RecordingError(
            f"{self.path}: {what} {name!r} at byte {offset} is damaged ({_cause(err)}); "
            f"rebuild the recording with: rig recover {self.path} -o FIXED.mcap"
        )

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name updates the earlier)."""
        from mcap.records import Metadata

        out: dict[str, dict[str, str]] = {}
        for index in sorted(self._summary.metadata_indexes, key=lambda m: m.offset):
            try:
                record = Metadata.read(self._summary_record(index.offset, 0x0C, "metadata"))
            except Exception as err:  # mcap raises plain errors on damaged records
                raise self._record_error("metadata record", index.name, index.offset, err) from err
            out.setdefault(record.name, {}).update(record.metadata)
        return out

    def attachments(self) -> dict[str, bytes]:
        """Attachments (config files, DBC) by name, each checked against its CRC."""
        from mcap.records import Attachment

        out: dict[str, bytes] = {}
        for index in sorted(self._summary.attachment_indexes, key=lambda a: a.offset):
            try:
                record = Attachment.read(self._summary_record(index.offset, 0x09, "attachment"))
            except Exception as err:
                raise self._record_error("attachment", index.name, index.offset, err) from err
            out[record.name] = bytes(record.data)
        return out

    def attachment_names(self) -> list[str]:
        """Names of the attachments, from the index (no data read)."""
        return [a.name for a in self._summary.attachment_indexes]

    def metadata_names(self) -> list[str]:
        """Names of the metadata records, from the index."""
        names: list[str] = []
        for m in self._summary.metadata_indexes:
            if m.name not in names:
                names.append(m.name)
        return names

