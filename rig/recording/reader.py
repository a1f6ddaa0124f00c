"""Reading session recordings (MCAP files written by :mod:`rig.recording.writer`).

A recording is one MCAP file with these channels (see ``docs/ARCHITECTURE.md``):

``/can/raw``
    every CAN frame, in arrival order, packed in batches: one MCAP message holds up to
    :data:`FRAMES_PER_BATCH` frames as consecutive little-endian records of
    :data:`FRAME_STRUCT` (22 bytes: ``timestamp`` float64 s, ``arbitration_id`` uint32,
    ``flags`` uint8, ``dlc`` uint8, ``data`` 8 bytes zero-padded). ``flags`` bits: see
    :data:`FRAME_FLAGS`. The message's ``log_time`` is its first frame's time and its
    ``publish_time`` its last frame's time (ns). The channel's schema (encoding
    :data:`RAW_SCHEMA_ENCODING`) is a JSON document that spells this layout out.
``/devices/<device>``
    decoded samples, one JSON object per sample, with a JSON Schema whose properties carry
    ``unit``; ``log_time`` is the host receive time of the sample (``rx_time_s``).
``/events``, ``/results/steps``
    run events and per-step results, JSON.

Times given to and returned by this module are on the recording's own clock: the clock of
``can.Message.timestamp`` (simulated time for ``--bus sim``, epoch seconds on a real bus).
Every failure to read is a :class:`rig.errors.RecordingError` naming the file.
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

from rig.errors import RecordingError
from rig.recording.format import (  # noqa: F401 - names re-exported for older imports
    CHUNK_OPCODE,
    DEVICE_TOPIC_PREFIX,
    EVENTS_TOPIC,
    FRAME_FLAGS,
    FRAME_SIZE,
    FRAME_STRUCT,
    FRAMES_PER_BATCH,
    JSON_ENCODING,
    JSON_SCHEMA_ENCODING,
    MCAP_MAGIC,
    MESSAGE_HEADER,
    MESSAGE_OPCODE,
    METADATA_NAMES,
    RAW_MESSAGE_ENCODING,
    RAW_SCHEMA,
    RAW_SCHEMA_ENCODING,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    RECORD_HEADER,
    STEPS_TOPIC,
    array_to_messages,
    frame_dtype,
)

if TYPE_CHECKING:  # pragma: no cover
    import can
    import numpy as np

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


class RecordingReader:
    """Indexed reader of a finished recording (use :func:`open_recording`).

    Reads only the chunks and the messages of the channels asked for, using the MCAP chunk
    and message indexes, so that reading the raw frames of an hour-long session does not
    parse its decoded samples.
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

    def __enter__(self) -> "RecordingReader":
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
        except (struct.error, ValueError, OverflowError) as err:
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
        except (struct.error, ValueError, IndexError, OverflowError, MemoryError) as err:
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
        reaches from its ``log_time`` to its ``publish_time``.)
        """
        by_id = {self._channel(t).id: t for t in topics}
        ids = frozenset(by_id)
        for chunk_index in self._chunks:
            if chunk_index.message_index_offsets and ids.isdisjoint(
                chunk_index.message_index_offsets
            ):
                continue
            if end_ns is not None and chunk_index.message_start_time > end_ns:
                continue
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
    def _check_raw_channel(self) -> ChannelInfo:
        channel = self._channel(RAW_TOPIC)
        if (
            channel.schema_name != RAW_SCHEMA_NAME
            or channel.message_encoding != RAW_MESSAGE_ENCODING
        ):
            raise RecordingError(
                f"{self.path}: channel {RAW_TOPIC}: expected schema {RAW_SCHEMA_NAME!r} with "
                f"encoding {RAW_MESSAGE_ENCODING!r}, found {channel.schema_name!r} "
                f"with {channel.message_encoding!r}"
            )
        schema = channel.json_schema()
        if schema.get("struct") != FRAME_STRUCT.format or schema.get("record_size") != FRAME_SIZE:
            raise RecordingError(
                f"{self.path}: channel {RAW_TOPIC}: schema mismatch: expected records "
                f"{FRAME_STRUCT.format!r} of {FRAME_SIZE} bytes, found "
                f"{schema.get('struct')!r} of {schema.get('record_size')!r}"
            )
        return channel

    def has_frames(self) -> bool:
        """True if the recording has a ``/can/raw`` channel."""
        return RAW_TOPIC in self.channels

    def frame_batches(
        self, start_s: float | None = None, end_s: float | None = None
    ) -> Iterator["np.ndarray"]:
        """Raw frames as structured arrays (:func:`frame_dtype`), in arrival order.

        Only frames with ``start_s <= timestamp <= end_s`` are kept. This is the fast path
        (no Python object per frame).
        """
        for _topic, batch in self.frames_and_messages(start_s, end_s, ()):
            yield batch  # type: ignore[misc]

    def frames_and_messages(
        self, start_s: float | None = None, end_s: float | None = None, topics: Iterable[str] = ()
    ) -> Iterator[tuple[str, Any]]:
        """One pass over the file: ``(RAW_TOPIC, frame batch array)`` and ``(topic, dict)`` of
        the JSON ``topics`` asked for, in file order (JSON messages are not time-filtered)."""
        import numpy as np

        self._check_raw_channel()
        for topic in topics:
            self._check_json_channel(topic)
        dtype = frame_dtype()
        start_ns = None if start_s is None else int(start_s * 1e9) - 1
        end_ns = None if end_s is None else int(end_s * 1e9) + 1
        for topic, _log, _pub, payload in self.iter_topics((RAW_TOPIC, *topics), start_ns, end_ns):
            if topic != RAW_TOPIC:
                yield topic, self._json(topic, _log, payload)
                continue
            if len(payload) % FRAME_SIZE:
                raise RecordingError(
                    f"{self.path}: channel {RAW_TOPIC}: a batch of {len(payload)} bytes is "
                    f"not a whole number of {FRAME_SIZE}-byte frames (schema mismatch)"
                )
            batch = np.frombuffer(payload, dtype=dtype)
            if start_s is not None or end_s is not None:
                t = batch["timestamp"]
                keep = np.ones(len(batch), dtype=bool)
                if start_s is not None:
                    keep &= t >= start_s
                if end_s is not None:
                    keep &= t <= end_s
                if not keep.all():
                    batch = batch[keep]
            if len(batch):
                yield RAW_TOPIC, batch

    def frame_array(self, start_s: float | None = None, end_s: float | None = None) -> "np.ndarray":
        """All raw frames in ``[start_s, end_s]`` as one structured array."""
        import numpy as np

        batches = list(self.frame_batches(start_s, end_s))
        if not batches:
            return np.zeros(0, dtype=frame_dtype())
        return np.concatenate(batches)

    def frames(
        self, start_s: float | None = None, end_s: float | None = None
    ) -> Iterator["can.Message"]:
        """Every raw frame in ``[start_s, end_s]`` as a ``can.Message``, in arrival order."""
        for batch in self.frame_batches(start_s, end_s):
            yield from array_to_messages(batch)

    # -- JSON channels -------------------------------------------------------------------
    def device_topics(self) -> list[str]:
        """The ``/devices/<device>`` topics present."""
        return sorted(t for t in self.channels if t.startswith(DEVICE_TOPIC_PREFIX))

    def schema(self, topic: str) -> dict[str, Any]:
        """The JSON Schema of a JSON channel."""
        return self._channel(topic).json_schema()

    def _check_json_channel(self, topic: str) -> ChannelInfo:
        channel = self._channel(topic)
        if channel.message_encoding != JSON_ENCODING:
            raise RecordingError(
                f"{self.path}: channel {topic}: expected {JSON_ENCODING!r} messages, found "
                f"{channel.message_encoding!r}"
            )
        return channel

    def _json(self, topic: str, log_time: int, payload: bytes) -> Any:
        try:
            return json.loads(payload)
        except ValueError as err:
            raise RecordingError(
                f"{self.path}: channel {topic}: a message at {log_time} ns is not JSON ({err})"
            ) from err

    def messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """``(log_time_ns, message)`` of every JSON message on ``topic``, in recorded order."""
        self._check_json_channel(topic)
        for log_time, _pub, payload in self.iter_raw(topic):
            yield log_time, self._json(topic, log_time, payload)

    def message_batches(
        self, topic: str, batch_size: int = 4096
    ) -> Iterator[tuple[list[int], list[dict[str, Any]]]]:
        """JSON messages of ``topic`` in lists of at most ``batch_size``: (log times, dicts).

        Parses a whole list with one ``json.loads`` call, several times faster than
        :meth:`messages` for long device channels.
        """
        self._check_json_channel(topic)
        times: list[int] = []
        payloads: list[bytes] = []

        def parse() -> tuple[list[int], list[dict[str, Any]]]:
            try:
                return times, json.loads(b"[" + b",".join(payloads) + b"]")
            except ValueError as err:
                raise RecordingError(
                    f"{self.path}: channel {topic}: a message is not JSON ({err})"
                ) from err

        for log_time, _pub, payload in self.iter_raw(topic):
            times.append(log_time)
            payloads.append(payload)
            if len(payloads) >= batch_size:
                yield parse()
                times, payloads = [], []
        if payloads:
            yield parse()

    # -- metadata, attachments, summary --------------------------------------------------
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

    def frame_count(self) -> int:
        """Number of raw CAN frames (reads the batch sizes, not the frames)."""
        if RAW_TOPIC not in self.channels:
            return 0
        self._check_raw_channel()
        return sum(len(p) // FRAME_SIZE for _, _, p in self.iter_raw(RAW_TOPIC))

    def time_range_ns(self) -> tuple[int, int]:
        """``(first, last)`` message time in ns over every channel (raw batches: last frame)."""
        stats = self._summary.statistics
        start = stats.message_start_time if stats else 0
        end = stats.message_end_time if stats else 0
        if self._chunks:
            start = min(c.message_start_time for c in self._chunks)
            end = max(c.message_end_time for c in self._chunks)
        if RAW_TOPIC in self.channels and self._chunks:
            last = None
            raw_id = self.channels[RAW_TOPIC].id
            for chunk_index in reversed(self._chunks):
                for _cid, _log, pub, _p in self._chunk_messages(chunk_index, frozenset((raw_id,))):
                    last = pub
                if last is not None:
                    break
            if last is not None:
                end = max(end, last)
        return start, end

    def summary(self) -> dict[str, Any]:
        """What ``rig info --json`` prints.

        ``{"path", "start_s", "end_s", "duration_s", "frames", "channels": {topic:
        {"messages", "schema"}}, "metadata": [names], "attachments": [names]}``.
        """
        start_ns, end_ns = self.time_range_ns()
        return {
            "path": str(self.path),
            "start_s": start_ns / 1e9,
            "end_s": end_ns / 1e9,
            "duration_s": max(0.0, (end_ns - start_ns) / 1e9),
            "frames": self.frame_count(),
            "channels": {
                topic: {"messages": ch.messages, "schema": ch.schema_name}
                for topic, ch in sorted(self.channels.items())
            },
            "metadata": self.metadata_names(),
            "attachments": self.attachment_names(),
        }


def open_recording(path: str | os.PathLike[str]) -> RecordingReader:
    """Open a finished recording for reading (``RecordingError`` if it is not one)."""
    return RecordingReader(path)


def recover_recording(*args: Any, **kwargs: Any) -> dict[str, Any]:
    """See :func:`rig.recording.recover.recover_recording` (kept importable from here)."""
    from rig.recording.recover import recover_recording as recover

    return recover(*args, **kwargs)
