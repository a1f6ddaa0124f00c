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
import getpass
import json
import logging
import math
import operator
import os
import platform
import socket
import struct
import subprocess
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import can

from rig.errors import RecordingError
from rig.recording.reader import (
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
    RAW_TOPIC,
    STEPS_TOPIC,
)

log = logging.getLogger(__name__)

# -- units from key suffixes (DESIGN.md: keys carry units) --------------------------------
_UNIT_SUFFIXES = (
    ("_rpm_per_s", "rpm/s"),
    ("_rad_s2", "rad/s^2"),
    ("_rad_s", "rad/s"),
    ("_m_per_h", "m/h"),
    ("_m_per_s", "m/s"),
    ("_Nm", "N m"),
    ("_kN", "kN"),
    ("_rpm", "rpm"),
    ("_rad", "rad"),
    ("_deg", "deg"),
    ("_mm", "mm"),
    ("_mV", "mV"),
    ("_pC", "pC"),
    ("_Hz", "Hz"),
    ("_N", "N"),
    ("_m", "m"),
    ("_s", "s"),
    ("_V", "V"),
)


def unit_of(name: str) -> str | None:
    """The unit a key carries in its suffix (``fz_N`` -> ``N``), or None."""
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return None


def _property(name: str, json_type: Any, description: str | None = None) -> dict[str, Any]:
    prop: dict[str, Any] = {"type": json_type}
    unit = unit_of(name)
    if unit:
        prop["unit"] = unit
        prop["description"] = f"{description + ', ' if description else ''}in {unit}"
    elif description:
        prop["description"] = description
    return prop


_FLOAT_TYPE = ["number", "null"]  # null: a non-finite value (JSON has no NaN)


def _json_type_of_annotation(annotation: Any) -> str:
    text = (
        annotation
        if isinstance(annotation, str)
        else getattr(annotation, "__name__", str(annotation))
    )
    text = text.replace(" ", "")
    base = text.replace("|None", "").replace("Optional[", "").rstrip("]")
    return {"float": "float", "int": "int", "bool": "bool", "str": "str"}.get(base, "any")


def _json_type_of_value(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    return "any"


_SCHEMA_TYPES: dict[str, Any] = {
    "float": _FLOAT_TYPE,
    "int": "integer",
    "bool": "boolean",
    "str": "string",
}


def _plain(value: Any) -> Any:
    """A value made JSON-safe (non-finite floats become None, enums their value)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bool, int, str)) or value is None:
        return value.value if hasattr(value, "value") and not isinstance(value, bool) else value
    if hasattr(value, "value"):
        return _plain(value.value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "tolist"):
        return _plain(value.tolist())
    return str(value)


_BOOL_JSON = ("false", "true")
FLOAT_FORMAT = "%.12g"
_TIME_FIELDS = ("t_s", "rx_time_s")


class SampleEncoder:
    """Encodes samples of one class to JSON bytes, with the matching JSON Schema.

    Dataclass samples get a precompiled ``%``-format over their fields: times (``t_s``,
    ``*_time_s``) with ``%.9f`` (ns), other floats with ``%.12g`` (12 significant digits:
    a relative rounding below 1e-12, far finer than any sensor, and no float noise digits to
    spoil compression), ints with ``%d``, bools mapped to ``true``/``false``. One sum over
    the float fields checks they are all finite; anything the fast path cannot express
    exactly (NaN, None, enums, strings) falls back to ``json.dumps`` for that sample.
    Mapping samples always take ``json.dumps``.
    """

    def __init__(self, device: str, first: Any) -> None:
        self.device = device
        if dataclasses.is_dataclass(first) and not isinstance(first, type):
            fields = dataclasses.fields(first)
            self.names = [f.name for f in fields]
            kinds = [_json_type_of_annotation(f.type) for f in fields]
            kinds = [
                k if k != "any" else _json_type_of_value(getattr(first, n))
                for k, n in zip(kinds, self.names)
            ]
            getter = operator.attrgetter(*self.names)
            self._getter: Callable[[Any], Any] | None = (
                getter if len(self.names) > 1 else (lambda obj, g=getter: (g(obj),))
            )
        elif isinstance(first, Mapping):
            self.names = [str(k) for k in first]
            kinds = [_json_type_of_value(v) for v in first.values()]
            self._getter = None
        else:
            raise RecordingError(
                f"device {device!r}: cannot record a sample of type {type(first).__name__} "
                "(expected a dataclass or a mapping)"
            )
        self.kinds = kinds
        self._bool_fields = [i for i, k in enumerate(kinds) if k == "bool"]
        float_fields = [i for i, k in enumerate(kinds) if k == "float"]
        self._floats: Callable[[Any], Any] | None = None
        if float_fields:
            picker = operator.itemgetter(*float_fields)
            self._floats = picker if len(float_fields) > 1 else (lambda v, p=picker: (p(v),))
        self._time_index = next(
            (self.names.index(n) for n in ("rx_time_s", "t_s") if n in self.names), None
        )
        specs = []
        for name, kind in zip(self.names, kinds):
            if kind == "float":
                specs.append(
                    "%.9f" if name in _TIME_FIELDS or name.endswith("_time_s") else FLOAT_FORMAT
                )
            else:
                specs.append({"int": "%d", "bool": "%s"}.get(kind, "%s"))
        self._fast = self._getter is not None and all(k in ("float", "int", "bool") for k in kinds)
        self._format = (
            "{" + ",".join(f"{json.dumps(n)}:{spec}" for n, spec in zip(self.names, specs)) + "}"
        )
        self._batch: tuple[Callable[[Any], Any], Callable[[Any], Any] | None, Any,
                           int | None, Callable[[Any], Any] | None] | None = None
        if self._fast and len(self._bool_fields) <= 1:
            self._batch = self._batch_plan(specs)
        cls_name = type(first).__name__
        self.schema: dict[str, Any] = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"{device} sample ({cls_name})",
            "description": (
                f"decoded samples of device {device}; SI units, each key carries its unit"
            ),
            "type": "object",
            "properties": {
                n: _property(n, _SCHEMA_TYPES.get(k, {}) if k != "any" else None)
                for n, k in zip(self.names, kinds)
            },
            "required": list(self.names),
        }
        for prop in self.schema["properties"].values():
            if prop["type"] is None or prop["type"] == {}:
                del prop["type"]
        self.schema_name = f"aberdeen.{cls_name}"

    def _batch_plan(self, specs: list[str]) -> tuple[Any, ...]:
        """What :meth:`encode_many` needs: a getter of the non-bool fields, a getter of the
        (at most one) bool field, the format (a pair false/true with the bool as a literal),
        the time's index and a picker of the floats, both in the non-bool row."""
        names, kinds = self.names, self.kinds
        keep = [i for i, k in enumerate(kinds) if k != "bool"]
        if not keep:
            return None  # type: ignore[return-value]
        row_getter = operator.attrgetter(*(names[i] for i in keep))
        if len(keep) == 1:
            def row_getter(obj, g=row_getter):
                return ((g(obj),))  # type: ignore[misc]

        def fmt(literal: str | None) -> str:
            parts = [
                f"{json.dumps(n)}:{literal if i in self._bool_fields else spec}"
                for i, (n, spec) in enumerate(zip(names, specs))
            ]
            return "{" + ",".join(parts) + "}"

        bool_getter = None
        formats: Any = fmt(None)
        if self._bool_fields:
            bool_getter = operator.attrgetter(names[self._bool_fields[0]])
            formats = (fmt(_BOOL_JSON[0]), fmt(_BOOL_JSON[1]))
        floats = [j for j, i in enumerate(keep) if kinds[i] == "float"]
        picker = None
        if floats:
            picker = operator.itemgetter(*floats)
            if len(floats) == 1:
                def picker(v, p=picker):
                    return ((p(v),))  # type: ignore[misc]
        time_index = None
        if self._time_index is not None:
            time_index = keep.index(self._time_index)
        return row_getter, bool_getter, formats, time_index, picker

    def encode_many(self, samples: list[Any]) -> tuple[list[bytes], list[Any]]:
        """``(JSON bytes, times)`` of many samples of this class: the same bytes and times as
        :meth:`encode` one by one (which it falls back to when a value is not finite)."""
        plan = self._batch
        if plan is not None:
            row_getter, bool_getter, formats, time_index, picker = plan
            rows = list(map(row_getter, samples))
            try:
                finite = picker is None or math.isfinite(sum(map(sum, map(picker, rows))))
            except (TypeError, ValueError):
                finite = False
            if finite:
                try:
                    if bool_getter is None:
                        datas = [(formats % row).encode() for row in rows]
                    else:
                        datas = [
                            (formats[bool(b)] % row).encode()
                            for b, row in zip(map(bool_getter, samples), rows)
                        ]
                except (TypeError, ValueError):
                    pass
                else:
                    if time_index is None:
                        return datas, [None] * len(datas)
                    return datas, [row[time_index] for row in rows]
        encoded = [self.encode(sample) for sample in samples]
        return [e[0] for e in encoded], [e[1] for e in encoded]

    def to_dict(self, sample: Any) -> dict[str, Any]:
        """The sample as a JSON-safe dict."""
        if self._getter is None:
            return {str(k): _plain(v) for k, v in sample.items()}
        return {n: _plain(v) for n, v in zip(self.names, self._getter(sample))}

    def encode(self, sample: Any) -> tuple[bytes, float | None]:
        """``(JSON bytes, time of the sample in s or None)``: rx_time_s, else t_s."""
        if self._fast:
            values = self._getter(sample)  # type: ignore[misc]
            t = values[self._time_index] if self._time_index is not None else None
            try:
                finite = self._floats is None or math.isfinite(sum(self._floats(values)))
                if finite:
                    if self._bool_fields:
                        values = list(values)
                        for i in self._bool_fields:
                            values[i] = _BOOL_JSON[bool(values[i])]
                        values = tuple(values)
                    return (self._format % values).encode(), t
            except (TypeError, ValueError):
                pass
            return json.dumps(self.to_dict(sample), separators=(",", ":")).encode(), _time_or_none(
                t
            )
        plain = self.to_dict(sample)
        t = plain.get("rx_time_s", plain.get("t_s"))
        return json.dumps(plain, separators=(",", ":")).encode(), _time_or_none(t)


def _time_or_none(t: Any) -> float | None:
    return float(t) if isinstance(t, (int, float)) and math.isfinite(t) else None


def _fast_message_index_class() -> type:
    """``mcap.records.MessageIndex`` whose ``write`` packs all entries with one ``struct`` call
    (the stock one makes two calls per message); same bytes."""
    import itertools

    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    class FastMessageIndex(MessageIndex):  # type: ignore[misc]
        def write(self, stream: Any) -> None:
            stream.start_record(Opcode.MESSAGE_INDEX)
            stream.write2(self.channel_id)
            stream.write4(len(self.records) * 16)
            stream.write(
                struct.pack(
                    f"<{2 * len(self.records)}Q", *itertools.chain.from_iterable(self.records)
                )
            )
            stream.finish_record()

    return FastMessageIndex


class _ChunkAppender:
    """Appends Message records to the open chunk of an ``mcap`` ``Writer``, fast.

    ``Writer.add_message`` builds a ``Message`` object and writes it field by field (about
    4 us a message); this does the same bookkeeping (statistics, chunk times, message index)
    with one precompiled ``struct`` per record, byte for byte the same output (a test checks
    it). It uses the Writer's private chunk builder; if a future ``mcap`` changes those, it
    switches itself off and ``add`` goes through ``Writer.add_message``.
    """

    _HEADER = struct.Struct("<BQHIQQ")

    def __init__(self, writer: Any) -> None:
        self._writer = writer
        try:
            self._builder = writer._Writer__chunk_builder
            self._stats = writer._Writer__statistics
            self._chunk_size = int(writer._Writer__chunk_size)
            self._finalize = writer._Writer__maybe_finalize_chunk
            self._records = self._builder.record_writer
            _ = self._records._buffer
            self._index_type = _fast_message_index_class()
            from mcap.writer import IndexType

            self._index_messages = bool(writer._Writer__index_types & IndexType.MESSAGE)
            _ = (
                self._builder.message_indices,
                self._builder.num_messages,
                self._stats.channel_message_counts,
                self._stats.message_count,
            )
            self.fast = self._builder is not None
        except (AttributeError, ImportError, TypeError):
            self.fast = False

    def add(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self.fast:
            self._writer.add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._stats
        if stats.message_count == 0:
            stats.message_start_time = log_time
        elif log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        builder = self._builder
        if builder.num_messages == 0:
            builder.message_start_time = log_time
        elif log_time < builder.message_start_time:
            builder.message_start_time = log_time
        if log_time > builder.message_end_time:
            builder.message_end_time = log_time
        buffer = self._records._buffer  # replaced by a new BytesIO whenever a chunk is closed
        offset = buffer.tell()
        if self._index_messages:
            index = builder.message_indices.get(channel_id)
            if not index:
                index = builder.message_indices[channel_id] = self._index_type(
                    channel_id=channel_id, records=[]
                )
            index.records.append((log_time, offset))
        builder.num_messages += 1
        buffer.write(
            self._HEADER.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time)
        )
        buffer.write(data)
        if offset + 31 + len(data) > self._chunk_size:
            self._finalize()

    def add_many(self, channel_id: int, log_times: list[int], datas: list[bytes]) -> None:
        """:meth:`add` of each ``(log_times[i], datas[i])`` (publish time = log time,
        sequence 0), byte for byte; the bookkeeping is done once per run of records that
        ends a chunk (or the batch)."""
        if not self.fast:
            for log_time, data in zip(log_times, datas):
                self._writer.add_message(channel_id, log_time, data, log_time, 0)
            return
        pack = self._HEADER.pack
        limit = self._chunk_size
        n = len(datas)
        i = 0
        while i < n:
            builder = self._builder
            buffer = self._records._buffer
            offset = buffer.tell()
            index = None
            if self._index_messages:
                index = builder.message_indices.get(channel_id)
                if not index:
                    index = builder.message_indices[channel_id] = self._index_type(
                        channel_id=channel_id, records=[]
                    )
                index = index.records
            start = i
            parts = []
            full = False
            while i < n:
                data = datas[i]
                log_time = log_times[i]
                size = len(data)
                parts.append(pack(5, 22 + size, channel_id, 0, log_time, log_time))
                parts.append(data)
                if index is not None:
                    index.append((log_time, offset))
                offset += 31 + size
                i += 1
                if offset > limit:
                    full = True
                    break
            run = log_times[start:i] if start or i < n else log_times
            low, high = min(run), max(run)
            count = i - start
            stats = self._stats
            if stats.message_count == 0 or low < stats.message_start_time:
                stats.message_start_time = low
            if high > stats.message_end_time:
                stats.message_end_time = high
            stats.channel_message_counts[channel_id] += count
            stats.message_count += count
            if builder.num_messages == 0 or low < builder.message_start_time:
                builder.message_start_time = low
            if high > builder.message_end_time:
                builder.message_end_time = high
            builder.num_messages += count
            buffer.write(b"".join(parts))
            if full:
                self._finalize()


EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "run event",
    "description": (
        "a run event; kind is one of run_started, stack_changed, wob_checked, step_started, "
        "step_settled, step_done, interlock_tripped, paused, resumed, operator_note, "
        "checkpoint, run_ended (others allowed); further keys depend on the kind"
    ),
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "t_s": _property("t_s", "number", "sample time of the event"),
    },
    "required": ["kind", "t_s"],
}

_STEP_FIELDS: dict[str, Any] = {
    "session": "string",
    "stack_index": "integer",
    "n_disks": "integer",
    "wob_nominal_N": _FLOAT_TYPE,
    "wob_mean_N": _FLOAT_TYPE,
    "wob_std_N": _FLOAT_TYPE,
    "speed_cmd_rpm": _FLOAT_TYPE,
    "top_speed_mean_rpm": _FLOAT_TYPE,
    "bottom_speed_mean_rpm": _FLOAT_TYPE,
    "tob_mean_Nm": _FLOAT_TYPE,
    "tob_std_Nm": _FLOAT_TYPE,
    "revolutions": _FLOAT_TYPE,
    "rop_m_per_h": _FLOAT_TYPE,
    "settled": "boolean",
    "settle_time_s": _FLOAT_TYPE,
    "window_start_s": _FLOAT_TYPE,
    "window_end_s": _FLOAT_TYPE,
    "tripped": "boolean",
    "stick_slip": "boolean",
}
STEP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "TOB step result",
    "description": "one finished step of the TOB experiment (docs/ARCHITECTURE.md)",
    "type": "object",
    "properties": {name: _property(name, t) for name, t in _STEP_FIELDS.items()},
}


# -- metadata helpers ----------------------------------------------------------------------
def git_commit(path: str | os.PathLike[str] | None = None) -> str:
    """The git commit of the source tree (``-dirty`` if modified), or ``unknown``."""
    where = Path(path) if path else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5
        )
        if commit.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return commit.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def software_metadata() -> dict[str, str]:
    """The ``software`` metadata record: versions of this package and its key libraries."""
    from importlib.metadata import PackageNotFoundError, version

    from rig import __version__

    out = {
        "package": "aberdeen-rig",
        "version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
    }
    for dist in ("python-can", "cantools", "mcap", "rerun-sdk", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def session_metadata(
    bus: str = "",
    operator_name: str | None = None,
    bit: str = "",
    rock: str = "",
    notes: str = "",
    **extra: Any,
) -> dict[str, str]:
    """The ``session`` metadata record: who, where, when, on which bus, bit and rock."""
    try:
        user = operator_name or getpass.getuser()
    except (KeyError, OSError):
        user = operator_name or "unknown"
    out = {
        "host": socket.gethostname(),
        "operator": user,
        "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "bus": bus,
        "bit": bit,
        "rock": rock,
        "notes": notes,
    }
    out.update({k: _metadata_value(v) for k, v in extra.items()})
    return out


def _metadata_value(value: Any) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(_plain(value))


_MEDIA_TYPES = {
    ".yaml": "application/yaml",
    ".yml": "application/yaml",
    ".dbc": "text/plain",
    ".json": "application/json",
    ".txt": "text/plain",
}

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
    ) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.stats = RecorderStats()
        self._frames: collections.deque[can.Message] = collections.deque()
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
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as err:
            raise RecordingError(
                f"{self.path}: cannot create the recording ({err.strerror})"
            ) from err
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
        for name, values in meta.items():
            self._writer.add_metadata(name, {str(k): _metadata_value(v) for k, v in values.items()})
        for name, data in self._attachment_items(attachments):
            now = time.time_ns()
            media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
            self._writer.add_attachment(now, now, name, media, data)
        raw_schema = self._writer.register_schema(
            RAW_SCHEMA_NAME, RAW_SCHEMA_ENCODING, json.dumps(RAW_SCHEMA, indent=1).encode()
        )
        self._raw_channel = self._writer.register_channel(
            RAW_TOPIC,
            RAW_MESSAGE_ENCODING,
            raw_schema,
            {"struct": FRAME_STRUCT.format, "record_size": str(FRAME_SIZE)},
        )
        self._events_channel = self._json_channel(EVENTS_TOPIC, "aberdeen.RunEvent", EVENT_SCHEMA)
        self._steps_channel = self._json_channel(STEPS_TOPIC, "aberdeen.StepResult", STEP_SCHEMA)
        self._writer.flush()
        self._thread = threading.Thread(
            target=self._run, name=f"recorder {self.path.name}", daemon=True
        )
        self._thread.start()
        _open_recorders.add(self)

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

    def subscribe_drivers(self, drivers: Mapping[str, Any]) -> None:
        """Record the samples of every driver (``{device: driver}``, each with ``subscribe``)."""
        for device, driver in drivers.items():
            driver.subscribe(self.sample_callback(device))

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

    def _check_alive(self) -> None:
        if self._failure is not None:
            raise RecordingError(
                f"{self.path}: the recorder stopped: {self._failure}"
            ) from self._failure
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
            raise RecordingError(
                f"{self.path}: the recorder failed: {self._failure}"
            ) from self._failure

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
            log.error("recorder %s: writer thread stopped: %s", self.path, err)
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
        frames = self._frames
        pack_into = FRAME_STRUCT.pack_into
        add = self._append
        fd_flag = FRAME_FLAGS["is_fd"]
        while count > 0:
            n = min(count, FRAMES_PER_BATCH)
            count -= n
            buf = bytearray(n * FRAME_SIZE)
            offset = 0
            first = last = None
            for _ in range(n):
                m = frames.popleft()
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
                if first is None:
                    first = m.timestamp
                last = m.timestamp
            if first is None:
                continue
            self._last_time_s = last
            written = offset // FRAME_SIZE
            self.stats.frames += written
            self.stats.frame_batches += 1
            add(
                self._raw_channel,
                _ns(first),
                bytes(buf[:offset]) if offset < len(buf) else bytes(buf),
                _ns(last),
                self.stats.frame_batches,
            )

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
            last_ns = _ns(self._last_time_s)
            for run in _runs_of_one_type(samples):
                channel, encoder = self._encoder(device, run[0])
                datas, times = encoder.encode_many(run)
                log_times = [
                    last_ns if t is None else (int(t * 1e9 + 0.5) if t > 0 else 0) for t in times
                ]
                add_many(channel, log_times, datas)
            self.stats.samples += n

    def _write_event(self, kind: str, t_s: float | None, fields: Mapping[str, Any]) -> None:
        when = self._last_time_s if t_s is None else float(t_s)
        event = {"kind": str(kind), "t_s": when}
        event.update({k: v for k, v in fields.items() if k not in event})
        self._write_json(self._events_channel, event, _ns(when))
        self.stats.events += 1

    def _result_time_ns(self, result: Mapping[str, Any]) -> int:
        end = result.get("window_end_s")
        if isinstance(end, (int, float)) and math.isfinite(end):
            return _ns(end)
        return _ns(self._last_time_s)

    def _write_json(self, channel: int, value: Mapping[str, Any], t_ns: int) -> None:
        data = json.dumps(_plain(value), separators=(",", ":")).encode()
        self._append(channel, t_ns, data, t_ns)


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


def _ns(t_s: float) -> int:
    """Seconds to MCAP nanoseconds (uint64: negative or non-finite times become 0)."""
    try:
        return max(0, int(round(t_s * 1e9)))
    except (OverflowError, ValueError):
        return 0


def record_session(
    session: Any,
    path: str | os.PathLike[str],
    *,
    protocol: Mapping[str, Any] | None = None,
    operator_name: str | None = None,
    bit: str = "",
    rock: str = "",
    notes: str = "",
    attachments: Iterable[str | os.PathLike[str]] = (),
    **recorder_kwargs: Any,
) -> Recorder:
    """A :class:`Recorder` wired to a :class:`rig.session.core.Session`.

    Writes the ``rig``, ``session``, ``software`` (and ``protocol`` if given) metadata,
    attaches the rig config, its DBC and ``attachments`` (e.g. the protocol file), adds the
    recorder as a listener of every frame (received and sent) and subscribes it to every
    driver's samples. The session stops (closes) the recorder when it closes.
    """
    config = session.config
    metadata: dict[str, Mapping[str, Any]] = {
        "rig": {
            "rig": config.rig,
            "config": str(config.path),
            "dbc": str(config.dbc_path),
            "bus": session.spec,
            "mode": getattr(session, "mode", ""),
            "devices": list(config.devices),
        },
        "session": session_metadata(
            bus=session.spec, operator_name=operator_name, bit=bit, rock=rock, notes=notes
        ),
        "software": software_metadata(),
    }
    if protocol is not None:
        metadata["protocol"] = protocol
    files: dict[str, str | os.PathLike[str]] = {
        Path(config.path).name: config.path,
        Path(config.dbc_path).name: config.dbc_path,
    }
    for extra in attachments:
        files.setdefault(Path(extra).name, extra)
    recorder = Recorder(path, metadata=metadata, attachments=files, **recorder_kwargs)
    try:
        session.add_listener(recorder)
        recorder.subscribe_drivers(dict(session.drivers.drivers))
    except BaseException:
        recorder.close()
        raise
    return recorder
