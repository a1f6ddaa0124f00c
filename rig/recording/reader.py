"""Reading session recordings (MCAP files written by :mod:`rig.recording.writer`).

The channels and the layout of the ``/can/raw`` batches (v3 CDR; v1/v2 22-byte records) are
described once, in :mod:`rig.recording.format` (and ``docs/ARCHITECTURE.md``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

from rig.errors import RecordingError
from rig.recording.format import (  # noqa: F401 - names re-exported for older imports
    CHUNK_OPCODE,
    CLOCK_METADATA,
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
    RAW_SCHEMA_NAMES,
    RAW_STRUCT_MESSAGE_ENCODING,
    RAW_STRUCT_SCHEMA,
    RAW_STRUCT_SCHEMA_ENCODING,
    RAW_STRUCT_SCHEMA_NAMES,
    RAW_TOPIC,
    RECORD_HEADER,
    STEPS_TOPIC,
    array_to_messages,
    cdr_batch_size,
    decode_batch,
    frame_dtype,
)

if TYPE_CHECKING:  # pragma: no cover
    import can
    import numpy as np
    import pandas as pd

from rig.recording.mcap_index import (  # noqa: F401 - re-exported
    MAX_CHUNK_BYTES,
    ChannelInfo,
    IndexedMcap,
)


class RecordingReader(IndexedMcap):
    """Reader of a finished recording (use :func:`open_recording`): raw frames as arrays or
    ``can.Message``, JSON channels, metadata, attachments and the summary of ``rig info``."""

    def _check_raw_channel(self) -> ChannelInfo:
        """The ``/can/raw`` channel, checked to be one of :data:`RAW_SCHEMA_NAMES`."""
        channel = self._channel(RAW_TOPIC)
        if (channel.schema_name, channel.message_encoding, channel.schema_encoding) == (
            RAW_SCHEMA_NAME, RAW_MESSAGE_ENCODING, RAW_SCHEMA_ENCODING
        ):
            return channel
        if (
            channel.schema_name not in RAW_STRUCT_SCHEMA_NAMES
            or channel.message_encoding != RAW_STRUCT_MESSAGE_ENCODING
        ):
            raise RecordingError(
                f"{self.path}: channel {RAW_TOPIC}: expected schema "
                f"{RAW_SCHEMA_NAME!r} ({RAW_SCHEMA_ENCODING}) with encoding "
                f"{RAW_MESSAGE_ENCODING!r}, or an older "
                f"{' or '.join(repr(n) for n in RAW_STRUCT_SCHEMA_NAMES)} with "
                f"{RAW_STRUCT_MESSAGE_ENCODING!r}, found {channel.schema_name!r} "
                f"({channel.schema_encoding or 'no schema'}) with {channel.message_encoding!r}"
            )
        schema = channel.json_schema()
        if schema.get("struct") != FRAME_STRUCT.format or schema.get("record_size") != FRAME_SIZE:
            raise RecordingError(
                f"{self.path}: channel {RAW_TOPIC}: schema mismatch: expected records "
                f"{FRAME_STRUCT.format!r} of {FRAME_SIZE} bytes, found "
                f"{schema.get('struct')!r} of {schema.get('record_size')!r}"
            )
        return channel

    def _raw_batch(self, payload: bytes, log_time: int, cdr: bool) -> "np.ndarray":
        """One ``/can/raw`` message as a :func:`frame_dtype` array (v3 CDR, or v1/v2 records)."""
        import numpy as np

        if cdr:
            try:
                return decode_batch(payload)
            except ValueError as err:
                raise RecordingError(
                    f"{self.path}: channel {RAW_TOPIC}: the batch at {log_time} ns is not a "
                    f"{RAW_SCHEMA_NAME} message ({err})"
                ) from None
        if len(payload) % FRAME_SIZE:
            raise RecordingError(
                f"{self.path}: channel {RAW_TOPIC}: a batch of {len(payload)} bytes is "
                f"not a whole number of {FRAME_SIZE}-byte frames (schema mismatch)"
            )
        return np.frombuffer(payload, dtype=frame_dtype())

    def log_time_offset_ns(self) -> int:
        """``log_time - bus time`` in ns (metadata ``clock``; 0 in files without it, whose
        log times are bus times): see :mod:`rig.recording.format`."""
        cached = getattr(self, "_offset_ns", None)
        if cached is not None:
            return int(cached)
        text = self.metadata().get(CLOCK_METADATA, {}).get("log_time_offset_ns", "0")
        try:
            offset = int(text)
        except ValueError:
            raise RecordingError(
                f"{self.path}: metadata {CLOCK_METADATA}.log_time_offset_ns: expected an "
                f"integer (ns), found {text!r}"
            ) from None
        self._offset_ns = offset
        return offset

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

        cdr = self._check_raw_channel().message_encoding == RAW_MESSAGE_ENCODING
        for topic in topics:
            self._check_json_channel(topic)
        offset = self.log_time_offset_ns() if start_s is not None or end_s is not None else 0
        start_ns = None if start_s is None else int(start_s * 1e9) - 1 + offset
        end_ns = None if end_s is None else int(end_s * 1e9) + 1 + offset
        for topic, _log, _pub, payload in self.iter_topics((RAW_TOPIC, *topics), start_ns, end_ns):
            if topic != RAW_TOPIC:
                yield topic, self._json(topic, _log, payload)
                continue
            batch = self._raw_batch(payload, _log, cdr)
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

    def to_dataframe(self, device: str) -> "pd.DataFrame":
        """One device's samples (or a JSON topic's messages, ``/results/steps``) as a pandas
        DataFrame: one row per sample, calibrated SI columns, ``t_s`` the device time,
        ``log_time`` UTC (:func:`rig.recording.tables.topic_dataframe`)."""
        from rig.recording.tables import topic_dataframe

        return topic_dataframe(self, device)

    # -- metadata, attachments, summary --------------------------------------------------
    def frame_count(self) -> int:
        """Number of raw CAN frames (reads the batch sizes, not the frames)."""
        if RAW_TOPIC not in self.channels:
            return 0
        if self._check_raw_channel().message_encoding == RAW_MESSAGE_ENCODING:
            return sum(cdr_batch_size(p) for _, _, p in self.iter_raw(RAW_TOPIC))
        return sum(len(p) // FRAME_SIZE for _, _, p in self.iter_raw(RAW_TOPIC))

    def time_range_ns(self) -> tuple[int, int]:
        """``(first, last)`` message time in ns over every channel, on the bus clock (the
        frames' timestamps; :meth:`log_time_offset_ns` less than the log times). A raw batch
        reaches from its first frame to its last."""
        start, end = self._log_time_range_ns()
        offset = self.log_time_offset_ns()
        return start - offset, end - offset

    def _log_time_range_ns(self) -> tuple[int, int]:
        stats = self._summary.statistics
        start = stats.message_start_time if stats else 0
        end = stats.message_end_time if stats else 0
        if self._chunks:
            start = min(c.message_start_time for c in self._chunks)
            end = max(c.message_end_time for c in self._chunks)
        if RAW_TOPIC in self.channels and self._chunks:
            raw = frozenset((self.channels[RAW_TOPIC].id,))
            first = last = None
            for chunk_index in self._chunks:
                for _cid, log, pub, _p in self._chunk_messages(chunk_index, raw):
                    first = min(log, pub)
                    break
                if first is not None:
                    break
            for chunk_index in reversed(self._chunks):
                for _cid, log, pub, _p in self._chunk_messages(chunk_index, raw):
                    last = max(log, pub)
                if last is not None:
                    break
            if first is not None:
                start = min(start, first)
            if last is not None:
                end = max(end, last)
        return start, end

    def summary(self) -> dict[str, Any]:
        """What ``rig info --json`` prints.

        ``{"path", "start_utc" (first log time), "start_s", "end_s" (bus clock), "duration_s", "frames", "channels": {topic:
        {"messages", "schema"}}, "metadata": [names], "attachments": [names]}``.
        """
        start_ns, end_ns = self.time_range_ns()
        import datetime as dt

        started = dt.datetime.fromtimestamp(self._log_time_range_ns()[0] / 1e9, dt.timezone.utc)
        return {
            "path": str(self.path),
            "start_utc": started.isoformat(timespec="milliseconds"),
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
