"""Writing one session's MCAP file: raw frame batches, decoded samples, events, step results.

:class:`SessionFileWriter` owns the ``mcap`` ``Writer`` of one open, locked file and does the
whole encoding: it packs frames into ``/can/raw`` messages of up to
:data:`rig.recording.format.FRAMES_PER_BATCH` frames (layout in :mod:`rig.recording.format`)
and encodes decoded samples with a precompiled format string per sample class
(:class:`rig.recording.schema.SampleEncoder`). It runs wherever the recorder's writing runs:
the recorder's writer thread, or the writer process (:mod:`rig.recording.writer_process`);
:class:`rig.recording.writer.Recorder` is the producers' side.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import can

from drivers import FrameBatch, SampleBatch
from rig.recording.chunks import _ChunkAppender
from rig.recording.format import (
    DEVICE_TOPIC_PREFIX,
    EVENTS_TOPIC,
    FRAME_FLAGS,
    FRAME_SIZE,
    FRAME_STRUCT,
    FRAMES_PER_BATCH,
    JSON_ENCODING,
    JSON_SCHEMA_ENCODING,
    RAW_MESSAGE_ENCODING,
    RAW_SCHEMA,
    RAW_SCHEMA_ENCODING,
    RAW_SCHEMA_NAME,
    RAW_SCHEMA_VERSION,
    RAW_TOPIC,
    STEPS_TOPIC,
    encode_batch,
    frame_dtype,
    log_time_ns,
)
from rig.recording.metadata import _MEDIA_TYPES, _metadata_value
from rig.recording.schema import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    STEP_SCHEMA,
    STEP_SCHEMA_NAME,
    SampleEncoder,
    encode_json,
)


@dataclasses.dataclass
class RecorderStats:
    """Counters of one recorder (what was written, what could not be)."""

    frames: int = 0
    frame_batches: int = 0
    samples: int = 0
    events: int = 0
    steps: int = 0
    flushes: int = 0
    unsupported_frames: int = 0  # CAN FD frames longer than 8 bytes (not representable)
    listener_errors: int = 0
    backlog_max: int = 0


#: A drain of the recorder's queues: ``(frames, samples, items)``. ``frames``: frames in
#: arrival order, each a ``can.Message``, a :class:`drivers.FrameBatch` or ``bytes`` (frames
#: already packed as :data:`FRAME_STRUCT` records); ``samples``: per device, its samples in
#: order (sample objects or :class:`drivers.SampleBatch`); ``items``: events (``("e", kind,
#: t_s, fields)``), step results (``("r", result)``), metadata (``("m", name, values)``) and
#: flush requests (``("f", token)``) in the order they were queued.
Drain = tuple[list[Any], dict[str, list[Any]], list[tuple[Any, ...]]]


#: the compiled path's bound on the recording clock's offset (and a default time): with a
#: time below 2**32 s, a ``log_time`` then fits int64 (:func:`rig.recording._record_kernel.
#: log_times_ns`)
_OFFSET_LIMIT = 2**62


class SessionFileWriter:
    """Writes one recording to ``file`` (open for writing, locked by its opener).

    ``offset_ns``: added to a bus-clock time to give its ``log_time`` (the file's one clock);
    ``stats``: the counters to update (:class:`RecorderStats`).
    """

    #: sample batches go through the compiled path (:meth:`_write_packed`); False: the
    #: Python path, the one definition of the bytes (the tests compare the two)
    compiled_samples = True

    def __init__(self, file: IO[bytes], offset_ns: int, stats: RecorderStats) -> None:
        self._file = file
        self._offset_ns = offset_ns
        self.stats = stats
        self._dtype = frame_dtype()
        self._encoders: dict[tuple[str, type], SampleEncoder] = {}
        self._device_channels: dict[str, int] = {}
        #: the latest frame's bus time (s): the time of an event or sample without one
        self.last_time_s = 0.0

    def start(self, metadata: Mapping[str, Mapping[str, Any]],
              files: Iterable[tuple[str, bytes]], chunk_size: int, started_ns: int) -> None:
        """The header, the metadata records, the attachments and the fixed channels."""
        from mcap.writer import CompressionType, IndexType, Writer

        # All the MCAP indexes, message indexes included (16 bytes a message, uncompressed,
        # about a third of the file): readers then seek to one channel's messages (the raw
        # frames for replay and analysis) without walking the decoded samples.
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._writer.start(profile="", library="aberdeen-rig recorder")
        appender = _ChunkAppender(self._writer)
        self._append = appender.add
        self._add_many = appender.add_many
        self._add_packed = appender.add_packed
        for name, values in metadata.items():
            self.add_metadata(name, values)
        for name, data in files:  # at the recording's start, on the recording clock
            media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
            self._writer.add_attachment(started_ns, started_ns, name, media, data)
        raw_schema = self._writer.register_schema(
            RAW_SCHEMA_NAME, RAW_SCHEMA_ENCODING, RAW_SCHEMA.encode()
        )
        self._raw_channel = self._writer.register_channel(
            RAW_TOPIC,
            RAW_MESSAGE_ENCODING,
            raw_schema,
            {"schema_version": RAW_SCHEMA_VERSION},
        )
        self._events_channel = self._json_channel(EVENTS_TOPIC, EVENT_SCHEMA_NAME, EVENT_SCHEMA)
        self._steps_channel = self._json_channel(STEPS_TOPIC, STEP_SCHEMA_NAME, STEP_SCHEMA)
        self._writer.flush()

    def _json_channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
        schema_id = self._writer.register_schema(
            schema_name, JSON_SCHEMA_ENCODING, json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic, JSON_ENCODING, schema_id)

    # -- one drain ----------------------------------------------------------------------------
    def write(self, drain: Drain, flushed: Any = None) -> None:
        """Frames, then samples, then the items in order; ``flushed(token)`` is called after
        each flush request is done."""
        frames, samples, items = drain
        self.write_frames(frames)
        self.write_samples(samples)
        for item in items:
            tag = item[0]
            if tag == "e":
                self.write_event(item[1], item[2], item[3])
            elif tag == "r":
                self._write_json(self._steps_channel, item[1], self._result_time_ns(item[1]))
                self.stats.steps += 1
            elif tag == "m":
                self.add_metadata(item[1], item[2])
            elif tag == "f":
                self.flush()
                if flushed is not None:
                    flushed(item[1])

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        self._writer.add_metadata(name, {str(k): _metadata_value(v) for k, v in values.items()})

    def flush(self) -> None:
        """Close the chunk and flush the file."""
        self._writer.flush()
        self.stats.flushes += 1

    def finish(self, **final_stats: Any) -> None:
        """The ``recorder`` metadata record, the summary and indexes; closes the file."""
        stats = dataclasses.asdict(self.stats)
        stats.update(final_stats)
        stats["finished_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self._writer.add_metadata("recorder", {k: str(v) for k, v in stats.items()})
        self._writer.finish()
        self._file.close()

    # -- frames -------------------------------------------------------------------------------
    def write_frames(self, items: list[Any]) -> None:
        """Frames in arrival order (``can.Message``, :class:`FrameBatch` or packed ``bytes``)
        as ``/can/raw`` messages of up to FRAMES_PER_BATCH records each."""
        if not items:
            return
        if all(type(item) is can.Message for item in items):
            self._write_records(pack_messages(items, self.stats))
            return
        batches: list[FrameBatch] = [item for item in items  # type: ignore[misc]
                                     if type(item) is FrameBatch]
        packed = self._batch_records(batches).tobytes() if batches else b""
        pieces: list[bytes] = []
        messages: list[can.Message] = []
        offset = end = 0

        def close_messages() -> None:
            nonlocal messages, offset
            pieces.append(packed[offset:end])
            offset = end
            if messages:
                pieces.append(pack_messages(messages, self.stats))
                messages = []

        for item in items:  # the batches' records and the messages' in arrival order
            if type(item) is FrameBatch:
                if messages:
                    close_messages()
                end += len(item) * FRAME_SIZE
            elif type(item) is bytes:
                close_messages()
                pieces.append(item)
            else:
                messages.append(item)
        close_messages()
        self._write_records(b"".join(pieces))

    def _batch_records(self, batches: list[FrameBatch]) -> Any:
        """Frame batches as records of :data:`FRAME_STRUCT` (received 11-bit data frames):
        one numpy fill per column for all of them."""
        import numpy as np

        columns = [np.concatenate(c) for c in zip(*batches)] if len(batches) > 1 \
            else list(batches[0])
        timestamp, arbitration_id, dlc, data = columns
        records = np.empty(timestamp.shape[0], dtype=self._dtype)
        records["timestamp"] = timestamp
        records["arbitration_id"] = arbitration_id
        records["flags"] = FRAME_FLAGS["is_rx"]
        records["dlc"] = dlc
        records["data"] = data
        return records

    def _write_records(self, records: bytes) -> None:
        """Packed frame records, FRAMES_PER_BATCH to a ``/can/raw`` message (CDR,
        :func:`encode_batch`)."""
        import numpy as np

        frames = np.frombuffer(records, dtype=self._dtype)
        timestamps = frames["timestamp"]
        add = self._append
        for start in range(0, len(frames), FRAMES_PER_BATCH):
            batch = frames[start : start + FRAMES_PER_BATCH]
            first = float(timestamps[start])
            last = float(timestamps[start + len(batch) - 1])
            self.last_time_s = last
            self.stats.frames += len(batch)
            self.stats.frame_batches += 1
            log_ns, publish_ns = self._batch_times_ns(first, last)
            add(self._raw_channel, log_ns, encode_batch(batch), publish_ns,
                self.stats.frame_batches)

    def _log_ns(self, t_s: float) -> int:
        """A bus-clock time as a recording-clock ``log_time`` (the file's one clock)."""
        return log_time_ns(t_s, self._offset_ns)

    def _batch_times_ns(self, first_s: float, last_s: float) -> tuple[int, int]:
        """``(log_time, publish_time)`` of a raw batch: its last frame's time (when the batch
        was complete) and its first frame's, so publish_time is never after log_time."""
        log_ns, publish_ns = self._log_ns(last_s), self._log_ns(first_s)
        return log_ns, min(publish_ns, log_ns)

    # -- samples ------------------------------------------------------------------------------
    def _batch_encoder(self, device: str, batch: SampleBatch[Any]) -> tuple[int, SampleEncoder]:
        """:meth:`_encoder` of a batch's samples (one is made only the first time)."""
        encoder = self._encoders.get((device, batch.sample_type))
        if encoder is not None:
            return self._device_channels[device], encoder
        return self._encoder(device, batch.sample(0))

    def _encoder(self, device: str, sample: Any) -> tuple[int, SampleEncoder]:
        key = (device, type(sample))
        encoder = self._encoders.get(key)
        if encoder is None:
            encoder = SampleEncoder(device, sample)
            self._encoders[key] = encoder
            if device not in self._device_channels:
                self._device_channels[device] = self._json_channel(
                    DEVICE_TOPIC_PREFIX + device, encoder.schema_name, encoder.schema
                )
        return self._device_channels[device], encoder

    def write_samples(self, queued: Mapping[str, list[Any]]) -> None:
        """Each device's queued samples (sample objects or batches), one loop per device."""
        add_many = self._add_many
        for device, samples in queued.items():
            if not samples:
                continue
            last_ns = self._log_ns(self.last_time_s)
            n = 0
            for run in _runs_of_one_type(samples):
                if type(run) is SampleBatch:  # from its columns: no sample objects
                    if not len(run):
                        continue
                    channel, encoder = self._batch_encoder(device, run)
                    if self._write_packed(channel, encoder, run, last_ns):
                        n += len(run)
                        continue
                    datas, times = encoder.encode_batch(run)
                else:
                    channel, encoder = self._encoder(device, run[0])
                    datas, times = encoder.encode_many(run)
                add_many(channel, self._sample_log_times(times, last_ns), datas)
                n += len(datas)
            self.stats.samples += n

    def _write_packed(self, channel: int, encoder: SampleEncoder, batch: SampleBatch[Any],
                      default_ns: int) -> bool:
        """A sample batch written by the compiled path (:meth:`SampleEncoder.encode_packed`,
        :meth:`_ChunkAppender.add_packed`): the same bytes as :meth:`SampleEncoder.
        encode_batch` then ``add_many``; False (nothing written) when it does not apply."""
        if not (self.compiled_samples and 0 <= self._offset_ns < _OFFSET_LIMIT
                and 0 <= default_ns < _OFFSET_LIMIT):
            return False
        packed = encoder.encode_packed(batch)
        if packed is None:
            return False
        import numpy as np

        n = len(packed.offsets) - 1
        log_times = np.empty(n, dtype=np.int64)
        if packed.times is None:
            log_times.fill(default_ns)
        else:
            from rig.recording._record_kernel import log_times_ns

            log_times_ns(packed.times, self._offset_ns, log_times)
        if packed.redone:
            rows = [row for row, _ in packed.redone]
            redone = self._sample_log_times([t for _, t in packed.redone], default_ns)
            if not all(0 <= t < 2**63 for t in redone):  # a time far off: lists, as before
                times = log_times.tolist()
                for row, t in zip(rows, redone):
                    times[row] = t
                raw, bounds = packed.data.tobytes(), packed.offsets.tolist()
                self._add_many(channel, times, [raw[bounds[i]:bounds[i + 1]] for i in range(n)])
                return True
            log_times[rows] = redone
        self._add_packed(channel, log_times, packed.data, packed.offsets)
        return True

    def _sample_log_times(self, times: list[Any], default_ns: int) -> list[int]:
        """The ``log_time`` of each sample: its ``rx_time_s`` (else ``t_s``) on the recording
        clock, ``default_ns`` (the latest frame's) for a sample without a time."""
        offset = self._offset_ns
        return [
            default_ns if t is None else (int(t * 1e9 + 0.5) if t > 0 else 0) + offset
            for t in times
        ]

    # -- events and results -------------------------------------------------------------------
    def write_event(self, kind: str, t_s: float | None, fields: Mapping[str, Any]) -> None:
        when = self.last_time_s if t_s is None else float(t_s)
        event = {"kind": str(kind), "t_s": when}
        event.update({k: v for k, v in fields.items() if k not in event})
        self._write_json(self._events_channel, event, self._log_ns(when))
        self.stats.events += 1

    def _result_time_ns(self, result: Mapping[str, Any]) -> int:
        end = result.get("window_end_s")
        if isinstance(end, (int, float)) and math.isfinite(end):
            return self._log_ns(end)
        return self._log_ns(self.last_time_s)

    def _write_json(self, channel: int, value: Mapping[str, Any], t_ns: int) -> None:
        self._append(channel, t_ns, encode_json(value), t_ns)


def pack_messages(messages: list[can.Message], stats: RecorderStats) -> bytes:
    """``can.Message`` objects as records of :data:`FRAME_STRUCT` (CAN FD frames longer
    than 8 bytes are counted unsupported in ``stats`` and left out)."""
    pack_into = FRAME_STRUCT.pack_into
    fd_flag = FRAME_FLAGS["is_fd"]
    buf = bytearray(len(messages) * FRAME_SIZE)
    offset = 0
    for m in messages:
        data = m.data
        if len(data) > 8:
            stats.unsupported_frames += 1
            continue
        flags = (
            m.is_extended_id
            | (m.is_remote_frame << 1)
            | (m.is_error_frame << 2)
            | (m.is_rx << 6)
        )
        if m.is_fd:
            flags |= fd_flag | (m.bitrate_switch << 4) | (m.error_state_indicator << 5)
        pack_into(buf, offset, m.timestamp, m.arbitration_id, flags, m.dlc, data)
        offset += FRAME_SIZE
    return bytes(buf[:offset]) if offset < len(buf) else bytes(buf)


def _runs_of_one_type(samples: list[Any]) -> list[Any]:
    """``samples`` cut into consecutive runs of one class (usually one run), each
    ``SampleBatch`` a run of its own."""
    types = list(map(type, samples))
    if types.count(types[0]) == len(types) and types[0] is not SampleBatch:
        return [samples]
    runs: list[Any] = []
    start = 0
    for i in range(1, len(samples) + 1):
        if types[start] is SampleBatch:
            runs.append(samples[start])
            start = i
        elif i == len(samples) or types[i] is not types[start]:
            runs.append(samples[start:i])
            start = i
    return runs
