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
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from rig.errors import RecordingError

if TYPE_CHECKING:  # pragma: no cover
    import can
    import numpy as np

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
RAW_MESSAGE_ENCODING = "x-aberdeen-can-frames"
RAW_SCHEMA_NAME = "aberdeen.CanFrameBatch.v1"
RAW_SCHEMA_ENCODING = "x-aberdeen-struct"
RAW_SCHEMA: dict[str, Any] = {
    "title": RAW_SCHEMA_NAME,
    "description": (
        "A batch of raw CAN frames in arrival order: the message payload is a concatenation "
        "of fixed-size little-endian records, no header. log_time = first frame's timestamp, "
        "publish_time = last frame's timestamp (ns). data is zero-padded to 8 bytes; the "
        "frame's bytes are data[:dlc] (none for a remote frame)."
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
METADATA_NAMES = ("rig", "protocol", "software", "session", "recorder")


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


# MCAP record header inside a chunk: opcode u8, length u64; a Message record then has
# channel_id u16, sequence u32, log_time u64, publish_time u64, data.
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_SCAN_HEADER = struct.Struct("<BQH")  # opcode, length, and channel_id if it is a Message
_MESSAGE_OPCODE = 0x05


class RecordingReader:
    """Indexed reader of a finished recording (use :func:`open_recording`).

    Reads only the chunks and the messages of the channels asked for, using the MCAP chunk
    and message indexes, so that reading the raw frames of an hour-long session does not
    parse its decoded samples.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot open ({err.strerror})") from err
        try:
            head = self._file.read(8)
            if head != b"\x89MCAP0\r\n":
                raise RecordingError(
                    f"{self.path}: not an MCAP file (expected the MCAP magic, found {head[:8]!r})"
                )
            self._file.seek(0)
            self._reader = SeekingReader(self._file)
            try:
                summary = self._reader.get_summary()
            except (McapError, struct.error, ValueError, OSError, StopIteration):
                summary = None
                cause = "no MCAP footer at the end of the file"
            else:
                cause = "no summary section"
            if summary is None:
                raise RecordingError(
                    f"{self.path}: truncated or unfinished MCAP file ({cause}); "
                    f"rebuild it with: rig recover {self.path} -o FIXED.mcap"
                )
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
        import zstandard

        stream = self._file
        stream.seek(chunk_index.chunk_start_offset + 9)
        head = stream.read(8 + 8 + 8 + 4 + 4)
        if len(head) < 32:
            raise RecordingError(
                f"{self.path}: chunk at {chunk_index.chunk_start_offset} is cut short"
            )
        _, _, uncompressed_size, _, comp_len = struct.unpack("<QQQII", head)
        compression = stream.read(comp_len).decode()
        (data_len,) = struct.unpack("<Q", stream.read(8))
        data = stream.read(data_len)
        if len(data) != data_len:
            raise RecordingError(
                f"{self.path}: chunk at {chunk_index.chunk_start_offset} is cut short"
            )
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
        if compression == "":
            return data
        if compression == "lz4":
            try:
                import lz4.frame  # type: ignore[import-not-found]
            except ImportError as err:
                raise RecordingError(f"{self.path}: lz4 chunks need the lz4 package") from err
            return bytes(lz4.frame.decompress(data))
        raise RecordingError(f"{self.path}: unknown chunk compression {compression!r}")

    def _message_offsets(self, chunk_index: Any, channel_id: int) -> list[int]:
        offset = chunk_index.message_index_offsets.get(channel_id)
        if offset is None:
            return []
        self._file.seek(offset)
        opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
        body = self._file.read(length)
        if opcode != 0x07 or len(body) < 6:
            raise RecordingError(f"{self.path}: bad message index at byte {offset}")
        (records_len,) = struct.unpack_from("<I", body, 2)
        pairs = struct.unpack_from(f"<{records_len // 8}Q", body, 6)
        return sorted(pairs[1::2])

    def _chunk_messages(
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
                if opcode != _MESSAGE_OPCODE or cid not in channel_ids:
                    raise RecordingError(f"{self.path}: message index points at a wrong record")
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
            raise RecordingError(
                f"{self.path}: chunk at byte {chunk_index.chunk_start_offset} is damaged"
            )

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
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name updates the earlier)."""
        out: dict[str, dict[str, str]] = {}
        try:
            for record in self._reader.iter_metadata():
                out.setdefault(record.name, {}).update(record.metadata)
        except Exception as err:  # mcap raises plain errors on damaged indexes
            raise RecordingError(f"{self.path}: cannot read metadata ({err})") from err
        return out

    def attachments(self) -> dict[str, bytes]:
        """Attachments (config files, DBC) by name."""
        try:
            return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}
        except Exception as err:
            raise RecordingError(f"{self.path}: cannot read attachments ({err})") from err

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


# -- recovery of truncated files ----------------------------------------------------------
_OPCODES = {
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
