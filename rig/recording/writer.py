"""The session recorder: every CAN frame, decoded samples, events and step results to MCAP.

One :class:`Recorder` writes one MCAP file (zstd chunks). It is a ``can.Listener``: the
session adds it beside the drivers, so the bus thread (or the accelerated clock) hands it
every frame. The listener only appends the frame to a deque; ONE writer thread owns the
``mcap`` ``Writer`` and does the work in batches: it packs up to
:data:`rig.recording.reader.FRAMES_PER_BATCH` frames into one ``/can/raw`` message with a
precompiled ``struct`` (layout in :mod:`rig.recording.reader`), and encodes decoded samples with a
precompiled format string per sample class.

Nothing is lost wholesale: the writer closes its chunk and flushes the file at least every
``flush_interval_s`` of wall time and whenever :meth:`Recorder.flush` is called (the runner
does at step boundaries), so a process killed with SIGKILL loses at most the last second;
``rig recover`` rebuilds such a file. :meth:`Recorder.close` finishes the file (summary and
indexes); it is called on Ctrl-C by the commands, and at interpreter exit for any recorder
left open.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import datetime as _dt
import json
import logging
import math
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import can

from drivers import FrameBatch, SampleBatch
from rig.errors import RecordingError
from rig.output import open_locked
from rig.recording.chunks import _ChunkAppender
from rig.recording.format import (
    CLOCK_METADATA,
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
    clock_metadata,
    encode_batch,
    frame_dtype,
    log_time_ns,
)
from rig.recording.metadata import (  # noqa: F401 - re-exported
    _MEDIA_TYPES,
    _metadata_value,
    git_commit,
    rig_metadata,
    session_metadata,
    software_metadata,
)
from rig.recording.schema import (  # noqa: F401 - re-exported (tests, older imports)
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    STEP_SCHEMA,
    STEP_SCHEMA_NAME,
    SampleEncoder,
    _plain,
    encode_json,
    unit_of,
)

log = logging.getLogger(__name__)

_open_recorders: "weakref.WeakSet[Recorder]" = weakref.WeakSet()


@atexit.register
def _close_open_recorders() -> None:  # pragma: no cover - exercised at interpreter exit
    for recorder in list(_open_recorders):
        try:
            recorder.close()
        except Exception:
            log.exception("closing recording %s at exit failed", recorder.path)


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


_FLUSH = object()  # marker in the item queue


class Recorder(can.Listener):
    """Writes one session to one MCAP file (see the module docstring).

    Args:
        path: the ``.mcap`` file to write (its folder is created).
        metadata: metadata records by name (``rig``, ``protocol``, ``software``,
            ``session``); values are turned into strings (JSON for non-strings).
            ``software`` is filled in when not given.
        attachments: files to attach, by name: a path, or bytes.
        flush_interval_s: close the chunk and flush the file at least this often (wall time).
        chunk_size: bytes of uncompressed messages per chunk at most.
        force: replace an existing file (never one another recorder is writing: the file
            holds an exclusive lock while it is written, see :func:`rig.output.open_locked`).
        simulated_start_s: the bus time (frame timestamps) now, for a session whose frames
            carry simulated time: every ``log_time`` is then anchored to the wall-clock time
            the recording started (``log_time = bus time + offset``, metadata ``clock``,
            :mod:`rig.recording.format`). None: the bus clock is the wall clock (offset 0).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        attachments: Mapping[str, str | os.PathLike[str] | bytes]
        | Iterable[str | os.PathLike[str]]
        | None = None,
        flush_interval_s: float = 1.0,
        chunk_size: int = 2 * 1024 * 1024,
        force: bool = False,
        simulated_start_s: float | None = None,
    ) -> None:
        self.path = Path(path)
        self._started_ns = time.time_ns()
        self._simulated = simulated_start_s is not None
        self._offset_ns = (
            0 if simulated_start_s is None
            else self._started_ns - int(round(float(simulated_start_s) * 1e9))
        )
        self.flush_interval_s = float(flush_interval_s)
        self.stats = RecorderStats()
        self._frames: collections.deque[can.Message] = collections.deque()
        self._dtype = frame_dtype()
        self._items: collections.deque[tuple[Any, ...]] = collections.deque()
        self._encoders: dict[tuple[str, type], SampleEncoder] = {}
        self._sample_queues: dict[str, collections.deque[Any]] = {}
        self._device_channels: dict[str, int] = {}
        self._last_time_s = 0.0
        self._failure: BaseException | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        files = self._attachment_items(attachments)  # read before the output is created
        self._file = open_locked(self.path, force=force)
        try:
            self._start(metadata, files, chunk_size)
        except BaseException as err:
            self._file.close()
            self.path.unlink(missing_ok=True)  # ours, and not even started
            if isinstance(err, OSError) and not isinstance(err, RecordingError):
                raise RecordingError(
                    f"{self.path}: cannot write the recording ({err.strerror or err})"
                ) from err
            raise
        self._thread = threading.Thread(
            target=self._run, name=f"recorder {self.path.name}", daemon=True
        )
        self._thread.start()
        _open_recorders.add(self)

    def _start(self, metadata: Any, files: list[tuple[str, bytes]], chunk_size: int) -> None:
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
        meta = {name: dict(values) for name, values in (metadata or {}).items()}
        meta.setdefault("software", software_metadata())
        meta[CLOCK_METADATA] = clock_metadata(self._offset_ns, self._simulated, self._started_ns)
        #: the metadata records written at the start (the live view shows the session's)
        self.metadata: dict[str, dict[str, Any]] = meta
        for name, values in meta.items():
            self._writer.add_metadata(name, {str(k): _metadata_value(v) for k, v in values.items()})
        for name, data in files:  # at the recording's start, on the recording clock
            media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
            self._writer.add_attachment(self._started_ns, self._started_ns, name, media, data)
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

    @staticmethod
    def _attachment_items(attachments: Any) -> list[tuple[str, bytes]]:
        if not attachments:
            return []
        items = (
            attachments.items()
            if isinstance(attachments, Mapping)
            else ((Path(p).name, p) for p in attachments)
        )
        out = []
        for name, source in items:
            if isinstance(source, (bytes, bytearray)):
                out.append((str(name), bytes(source)))
                continue
            try:
                out.append((str(name), Path(source).read_bytes()))
            except OSError as err:
                raise RecordingError(
                    f"{source}: cannot attach to the recording ({err.strerror})"
                ) from err
        return out

    def _json_channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
        schema_id = self._writer.register_schema(
            schema_name, JSON_SCHEMA_ENCODING, json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic, JSON_ENCODING, schema_id)

    # -- producers (any thread) -------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """Queue one frame (the whole per-frame cost on the bus thread: a deque append)."""
        self._frames.append(msg)

    def on_frame_batch(self, frames: FrameBatch) -> None:
        """Queue a batch of received frames (the columnar path of an accelerated session)."""
        self._frames.append(frames)  # type: ignore[arg-type]

    def on_error(self, exc: Exception) -> None:
        """Count and log a listener error; never raise into the Notifier."""
        self.stats.listener_errors += 1
        log.warning("recorder %s: bus error: %s", self.path, exc)

    def _sample_queue(self, device: str) -> collections.deque[Any]:
        queue = self._sample_queues.get(device)
        if queue is None:
            queue = self._sample_queues.setdefault(device, collections.deque())
        return queue

    def sample(self, device: str, sample: Any) -> None:
        """Queue one decoded sample of ``device`` (a dataclass with SI fields, or a mapping)."""
        self._sample_queue(device).append(sample)

    def sample_callback(self, device: str) -> Callable[[Any], None]:
        """A callback for ``driver.subscribe(...)`` that records ``device``'s samples: the
        bound ``append`` of the device's queue, so a sample costs the driver one C call."""
        return self._sample_queue(device).append

    def batch_callback(self, device: str) -> Callable[[Any], None]:
        """The ``on_batch`` twin of :meth:`sample_callback` (a ``drivers.SampleBatch`` is
        queued whole; the writer thread turns it into samples)."""
        return self._sample_queue(device).append

    def subscribe_drivers(self, drivers: Mapping[str, Any]) -> None:
        """Record the samples of every driver (``{device: driver}``, each with ``subscribe``)."""
        for device, driver in drivers.items():
            driver.subscribe(self.sample_callback(device), on_batch=self.batch_callback(device))

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        """Queue one run event ``{"kind", "t_s", ...}`` (``t_s``: the latest frame's time if
        not given)."""
        self._check_alive()
        self._items.append(("e", kind, t_s, fields))
        if kind in ("step_done", "run_ended", "interlock_tripped", "checkpoint"):
            self._wake.set()

    def step_result(self, result: Mapping[str, Any]) -> None:
        """Queue one per-step result (the columns of docs/ARCHITECTURE.md)."""
        self._check_alive()
        self._items.append(("r", dict(result)))

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Queue one more metadata record (e.g. the protocol once it is known)."""
        self._items.append(("m", name, dict(values)))

    def flush(self, timeout_s: float = 10.0) -> None:
        """Write everything queued so far and close the chunk (call at step boundaries).

        Blocks until the writer thread has done it, at most ``timeout_s``.
        """
        self._check_alive()
        done = threading.Event()
        self._items.append(("f", done))
        self._wake.set()
        if not done.wait(timeout_s):
            self._check_alive()
            raise RecordingError(
                f"{self.path}: flushing the recording took longer than {timeout_s} s"
            )
        self._check_alive()

    @property
    def failed(self) -> BaseException | None:
        """The error that stopped the writer thread, if any."""
        return self._failure

    def failure_message(self) -> str:
        """One line: which file failed, why, and that ``rig recover`` rebuilds it."""
        err = self._failure
        cause = (err.strerror or str(err)) if isinstance(err, OSError) else str(err)
        return (
            f"{self.path}: writing the recording failed ({cause or type(err).__name__}); "
            f"it stopped after {self.stats.frames} frames; rebuild what was written with: "
            f"rig recover {self.path} -o FIXED.mcap"
        )

    def _check_alive(self) -> None:
        if self._failure is not None:
            raise RecordingError(self.failure_message()) from self._failure
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is already closed")

    def close(self) -> None:
        """Write what is queued, finish the file (summary, indexes) and close it. Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop = True
        self._wake.set()
        self._thread.join()
        _open_recorders.discard(self)
        if self._failure is not None:
            raise RecordingError(self.failure_message()) from self._failure

    stop = close  # can.Listener API

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread ------------------------------------------------------------------------
    def _run(self) -> None:
        last_flush = time.monotonic()
        flushed_data_s = None  # recording time (frame timestamps) at the last flush
        try:
            while True:
                self._wake.wait(0.05)
                self._wake.clear()
                stopping = self._stop
                self._drain()
                now = time.monotonic()
                data_s = self._last_time_s
                if flushed_data_s is None:
                    flushed_data_s = data_s
                # at least every flush_interval_s of wall time, and of recording time (an
                # accelerated simulation runs many recorded seconds per wall second)
                if (
                    now - last_flush >= self.flush_interval_s
                    or data_s - flushed_data_s >= self.flush_interval_s
                ):
                    self._writer.flush()
                    self.stats.flushes += 1
                    last_flush, flushed_data_s = now, data_s
                if stopping:
                    self._drain()
                    self._finish()
                    return
        except BaseException as err:
            self._failure = err
            self._frames = collections.deque(maxlen=1)  # producers' appends now go nowhere
            # info, not error: the failure is raised to the owner (flush, event, close) and a
            # command reports it in one line
            log.info("recorder %s: writer thread stopped: %s", self.path, err)
            try:
                self._file.close()
            except OSError:
                pass

    def _finish(self) -> None:
        stats = dataclasses.asdict(self.stats)
        stats["finished_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self._writer.add_metadata("recorder", {k: str(v) for k, v in stats.items()})
        self._writer.finish()
        self._file.close()

    def _drain(self) -> None:
        backlog = len(self._frames)
        if backlog > self.stats.backlog_max:
            self.stats.backlog_max = backlog
        self._write_frames(backlog)
        self._write_samples()
        items = self._items
        for _ in range(len(items)):
            item = items.popleft()
            tag = item[0]
            if tag == "e":
                self._write_event(item[1], item[2], item[3])
            elif tag == "r":
                self._write_json(self._steps_channel, item[1], self._result_time_ns(item[1]))
                self.stats.steps += 1
            elif tag == "m":
                self._writer.add_metadata(
                    item[1], {str(k): _metadata_value(v) for k, v in item[2].items()}
                )
            elif tag == "f":
                self._write_frames(len(self._frames))
                self._write_samples()
                self._writer.flush()
                self.stats.flushes += 1
                item[1].set()

    def _write_frames(self, count: int) -> None:
        """The first ``count`` queued items (frames, or frame batches of the columnar path)
        as ``/can/raw`` messages of up to FRAMES_PER_BATCH records each."""
        if count <= 0:
            return
        frames = self._frames
        items = [frames.popleft() for _ in range(count)]
        if all(type(item) is not FrameBatch for item in items):
            self._write_records(self._pack_messages(items))
            return
        batches: list[FrameBatch] = [item for item in items  # type: ignore[misc]
                                     if type(item) is FrameBatch]
        packed = self._batch_records(batches).tobytes()  # every batch in one numpy fill
        pieces: list[bytes] = []
        messages: list[can.Message] = []
        offset = end = 0
        for item in items:  # the batches' records and the messages' in arrival order
            if type(item) is FrameBatch:
                if messages:
                    pieces.append(packed[offset:end])
                    pieces.append(self._pack_messages(messages))
                    messages = []
                    offset = end
                end += len(item) * FRAME_SIZE  # type: ignore[arg-type]
            else:
                messages.append(item)
        pieces.append(packed[offset:end])
        if messages:
            pieces.append(self._pack_messages(messages))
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

    def _pack_messages(self, messages: list[can.Message]) -> bytes:
        """``can.Message`` objects as records of :data:`FRAME_STRUCT` (CAN FD frames longer
        than 8 bytes are counted unsupported and left out)."""
        pack_into = FRAME_STRUCT.pack_into
        fd_flag = FRAME_FLAGS["is_fd"]
        buf = bytearray(len(messages) * FRAME_SIZE)
        offset = 0
        for m in messages:
            data = m.data
            if len(data) > 8:
                self.stats.unsupported_frames += 1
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
            self._last_time_s = last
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

    def _write_samples(self) -> None:
        """Everything queued in the per-device sample queues (one loop per device)."""
        add_many = self._add_many
        for device, queue in list(self._sample_queues.items()):
            n = len(queue)
            if not n:
                continue
            popleft = queue.popleft
            samples = [popleft() for _ in range(n)]
            if SampleBatch in set(map(type, samples)):
                samples = _expand_batches(samples)
                n = len(samples)
                if not n:
                    continue
            last_ns = self._log_ns(self._last_time_s)
            for run in _runs_of_one_type(samples):
                channel, encoder = self._encoder(device, run[0])
                datas, times = encoder.encode_many(run)
                add_many(channel, self._sample_log_times(times, last_ns), datas)
            self.stats.samples += n

    def _sample_log_times(self, times: list[Any], default_ns: int) -> list[int]:
        """The ``log_time`` of each sample: its ``rx_time_s`` (else ``t_s``) on the recording
        clock, ``default_ns`` (the latest frame's) for a sample without a time."""
        offset = self._offset_ns
        return [
            default_ns if t is None else (int(t * 1e9 + 0.5) if t > 0 else 0) + offset
            for t in times
        ]

    def _write_event(self, kind: str, t_s: float | None, fields: Mapping[str, Any]) -> None:
        when = self._last_time_s if t_s is None else float(t_s)
        event = {"kind": str(kind), "t_s": when}
        event.update({k: v for k, v in fields.items() if k not in event})
        self._write_json(self._events_channel, event, self._log_ns(when))
        self.stats.events += 1

    def _result_time_ns(self, result: Mapping[str, Any]) -> int:
        end = result.get("window_end_s")
        if isinstance(end, (int, float)) and math.isfinite(end):
            return self._log_ns(end)
        return self._log_ns(self._last_time_s)

    def _write_json(self, channel: int, value: Mapping[str, Any], t_ns: int) -> None:
        self._append(channel, t_ns, encode_json(value), t_ns)


def _expand_batches(items: list[Any]) -> list[Any]:
    """Queued samples with every ``SampleBatch`` replaced by its samples, in order."""
    out: list[Any] = []
    for item in items:
        if type(item) is SampleBatch:
            out.extend(item.samples())
        else:
            out.append(item)
    return out


def _runs_of_one_type(samples: list[Any]) -> list[list[Any]]:
    """``samples`` cut into consecutive runs of one class (usually one run)."""
    types = list(map(type, samples))
    if types.count(types[0]) == len(types):
        return [samples]
    runs: list[list[Any]] = []
    start = 0
    for i in range(1, len(samples)):
        if types[i] is not types[start]:
            runs.append(samples[start:i])
            start = i
    runs.append(samples[start:])
    return runs


def record_session(
    session: Any,
    path: str | os.PathLike[str],
    *,
    protocol: Mapping[str, Any] | None = None,
    operator_name: str | None = None,
    bit: str = "",
    rock: str = "",
    notes: str = "",
    attachments: Iterable[str | os.PathLike[str]] | Mapping[str, Any] = (),
    session_fields: Mapping[str, Any] | None = None,
    plant: Mapping[str, Any] | None = None,
    **recorder_kwargs: Any,
) -> Recorder:
    """A :class:`Recorder` wired to a :class:`rig.session.core.Session`: the one way every
    command opens a recording of a session (``rig record``, ``rig run tob``, the constant-speed
    study), so every recording has the same metadata shape.

    Writes the ``rig`` record (:func:`rig.recording.metadata.rig_metadata`, schema
    ``RIG_METADATA_SCHEMA``), ``session`` (who, where, bit, rock, notes, plus
    ``session_fields``), ``software`` and, if given, ``protocol``; attaches the rig config, its
    DBC, the simulated plant as ``sim.yaml`` (``plant``, or the session's own) and
    ``attachments`` (paths, or a mapping name -> path or bytes); adds the recorder as a listener
    of every frame (received and sent) and subscribes it to every driver's samples. The session
    stops (closes) the recorder when it closes.
    """
    import yaml

    config = session.config
    mode = getattr(session, "mode", "")
    if plant is None:
        plant = getattr(session, "plant_config", None)
    metadata: dict[str, Mapping[str, Any]] = {
        "rig": rig_metadata(config, session.spec, mode, plant),
        "session": session_metadata(
            bus=session.spec, operator_name=operator_name, bit=bit, rock=rock, notes=notes,
            **{"mode": "accelerated" if mode == "accelerated" else "realtime",
               **dict(session_fields or {})},
        ),
        "software": software_metadata(),
    }
    if protocol is not None:
        metadata["protocol"] = protocol
    files: dict[str, Any] = {
        Path(config.path).name: config.path,
        Path(config.dbc_path).name: config.dbc_path,
    }
    if plant is not None:
        files["sim.yaml"] = yaml.safe_dump(
            {k: v for k, v in plant.items() if not str(k).startswith("_")},
            sort_keys=False).encode()
    if isinstance(attachments, Mapping):
        files.update(attachments)
    else:
        for extra in attachments:
            files.setdefault(Path(extra).name, extra)
    if mode == "accelerated":  # frames carry simulated time: anchor it to the wall clock
        recorder_kwargs.setdefault("simulated_start_s", session.now())
    recorder = Recorder(path, metadata=metadata, attachments=files, **recorder_kwargs)
    try:
        session.add_listener(recorder)
        recorder.subscribe_drivers(dict(session.drivers.drivers))
    except BaseException:
        recorder.close()
        raise
    return recorder
