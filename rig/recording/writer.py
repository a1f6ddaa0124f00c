"""The session recorder: every CAN frame, decoded samples, events and step results to MCAP.

One :class:`Recorder` writes one MCAP file (zstd chunks). It is a ``can.Listener``: the
session adds it beside the drivers, so the bus thread (or the accelerated clock) hands it
every frame. The producers' side (this module) only appends to deques; ONE writer thread
drains them in batches and hands each drain to the file writer
(:class:`rig.recording.file_writer.SessionFileWriter`, which packs the ``/can/raw`` batches and
encodes the samples). With ``process=True`` that encoding runs in a writer process of its own
(:mod:`rig.recording.writer_process`, off this process's GIL): the writer thread then only
ships each drain there; the file, its lock and the failure report stay the same.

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
import logging
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import can

from drivers import FrameBatch
from rig.errors import RecordingError
from rig.output import open_locked
from rig.recording.chunks import _ChunkAppender  # noqa: F401 - re-exported (tests)
from rig.recording.file_writer import (
    Drain,
    RecorderStats,
    SessionFileWriter,
)
from rig.recording.format import CLOCK_METADATA, clock_metadata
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
        process: encode and write in a writer process (:mod:`rig.recording.writer_process`)
            instead of this process's writer thread: the same file, byte for byte but for the
            times in it; for a session whose own process is busy (the accelerated rig).
        decode: with ``process``, ``{"dbc": PATH, "rig": rig.yaml mapping}``: the writer
            process decodes the frames itself with the same drivers (:func:`record_session`
            does this for an accelerated session whose drivers have seen no frame yet), so
            the session's drivers need not hand their samples over.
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
        process: bool = False,
        decode: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self._started_ns = time.time_ns()
        simulated = simulated_start_s is not None
        self._offset_ns = (
            0 if simulated_start_s is None
            else self._started_ns - int(round(float(simulated_start_s) * 1e9))
        )
        self.flush_interval_s = float(flush_interval_s)
        self.stats = RecorderStats()
        self._frames: collections.deque[can.Message] = collections.deque()
        self._items: collections.deque[tuple[Any, ...]] = collections.deque()
        self._sample_queues: dict[str, collections.deque[Any]] = {}
        self._last_frame_s = 0.0
        self._failure: BaseException | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self._pipelined = bool(process)  # flush(): see there
        self._pending_flush: threading.Event | None = None
        meta = {name: dict(values) for name, values in (metadata or {}).items()}
        meta.setdefault("software", software_metadata())
        meta[CLOCK_METADATA] = clock_metadata(self._offset_ns, simulated, self._started_ns)
        #: the metadata records written at the start (the live view shows the session's)
        self.metadata: dict[str, dict[str, Any]] = meta
        files = self._attachment_items(attachments)  # read before the output is created
        self._file = open_locked(self.path, force=force)
        self._sink: Any
        try:
            if process:
                from rig.recording.writer_process import WriterProcess

                self._sink = WriterProcess(self._file, self._offset_ns, self.stats, meta,
                                           files, chunk_size, self._started_ns, decode)
            else:
                self._sink = SessionFileWriter(self._file, self._offset_ns, self.stats)
                self._sink.start(meta, files, chunk_size, self._started_ns)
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

        Blocks until the writer thread has done it, at most ``timeout_s``. With a writer
        process the flushes are pipelined: this one is queued and the call waits for the
        previous one to be on disk (what was queued is already the process's, which finishes
        the file even if this process dies), so a step boundary does not wait for the encoding.
        """
        self._check_alive()
        done: threading.Event | None = threading.Event()
        self._items.append(("f", done))
        self._wake.set()
        if self._pipelined:
            done, self._pending_flush = self._pending_flush, done
            if done is None:
                return
        assert done is not None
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
        sink = self._sink
        try:
            while True:
                self._wake.wait(0.05)
                self._wake.clear()
                stopping = self._stop
                drain = self._take()
                now = time.monotonic()
                data_s = self._last_frame_s
                if flushed_data_s is None:
                    flushed_data_s = data_s
                # at least every flush_interval_s of wall time, and of recording time (an
                # accelerated simulation runs many recorded seconds per wall second)
                if (
                    now - last_flush >= self.flush_interval_s
                    or data_s - flushed_data_s >= self.flush_interval_s
                ):
                    drain[2].append(("f", None))
                    last_flush, flushed_data_s = now, data_s
                sink.write(drain, _flushed)
                if stopping:
                    sink.write(self._take(), _flushed)
                    sink.finish(listener_errors=self.stats.listener_errors,
                                backlog_max=self.stats.backlog_max)
                    return
        except BaseException as err:
            self._failure = err
            self._frames = collections.deque(maxlen=1)  # producers' appends now go nowhere
            # info, not error: the failure is raised to the owner (flush, event, close) and a
            # command reports it in one line
            log.info("recorder %s: writer thread stopped: %s", self.path, err)
            for item in self._items:  # no flush() waits in vain
                if item[0] == "f":
                    item[1].set()
            try:
                getattr(sink, "abort", self._file.close)()
            except OSError:
                pass

    def _take(self) -> Drain:
        """Everything queued now: frames, each device's samples, then the items (counted
        first, so a flush request covers every frame and sample queued before it)."""
        items = self._items
        n_items = len(items)
        frames = self._frames
        backlog = len(frames)
        if backlog > self.stats.backlog_max:
            self.stats.backlog_max = backlog
        popleft = frames.popleft
        taken = [popleft() for _ in range(backlog)]
        if taken:
            last = taken[-1]
            self._last_frame_s = (float(last.timestamp[-1]) if type(last) is FrameBatch
                                  else float(last.timestamp))
        samples: dict[str, list[Any]] = {}
        for device, queue in list(self._sample_queues.items()):
            n = len(queue)
            if n:
                pop = queue.popleft
                samples[device] = [pop() for _ in range(n)]
        return taken, samples, [items.popleft() for _ in range(n_items)]


def _flushed(done: Any) -> None:
    """A flush request (its event; None for the periodic flush) is done."""
    if done is not None:
        done.set()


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
    if mode != "accelerated":
        # real time: the thread keeps up with a bus's rates, and a process pays only where the
        # session's own process is CPU-bound (the accelerated rig); on a slow host (the TCG
        # guest) a writer process held a step-boundary flush past its 10 s timeout
        recorder_kwargs["process"] = False
    if mode == "accelerated":  # frames carry simulated time: anchor it to the wall clock
        recorder_kwargs.setdefault("simulated_start_s", session.now())
        if recorder_kwargs.get("process") and _decodable(session):
            recorder_kwargs.setdefault(
                "decode", {"dbc": str(config.dbc_path), "rig": dict(config.raw)})
    recorder = Recorder(path, metadata=metadata, attachments=files, **recorder_kwargs)
    try:
        session.add_listener(recorder)
        if not recorder_kwargs.get("decode"):
            recorder.subscribe_drivers(dict(session.drivers.drivers))
    except BaseException:
        recorder.close()
        raise
    return recorder


def _decodable(session: Any) -> bool:
    """True if a writer process decoding the frames itself gets the session's samples: the
    drivers were built from the config's DBC and have seen no frame yet (so both sets of
    drivers start from the same first frame; frames flow only when the accelerated clock
    steps)."""
    drivers = session.drivers
    try:
        same_db = session.db is session.config.load_dbc()
    except Exception:
        return False
    return same_db and drivers.health.received == 0 and all(
        d.health.received == 0 for d in drivers.drivers.values())
