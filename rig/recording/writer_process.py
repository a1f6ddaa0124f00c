"""The recorder's writer process: encoding and writing a recording off the session's GIL.

``Recorder(..., process=True)`` (what ``rig run`` uses) starts a Python process running
:func:`main` with the recording's open, locked file descriptor and one
end of a socket pair. The recorder's writer thread sends each drain of its queues there
(:class:`WriterProcess.write`, one pickled message); the process runs the same
:class:`rig.recording.file_writer.SessionFileWriter` as the thread would, so the file is the
same. What crosses the pipe is cheap to build: frame batches as numpy arrays, frames as
packed records, samples of a plain dataclass as tuples of their fields (the process rebuilds
the objects: the same values), anything else pickled as is.

Replies come back on the same pipe: ``("flushed", token, stats)`` when a flush request is
done, ``("done", stats)`` at the end, ``("failed", errno, strerror, text, stats)`` when
writing failed (the recorder reports it as in the thread: one line, ``rig recover``). The
process ignores SIGINT, SIGTERM and SIGHUP (the session's process handles them and closes the
recorder); if that process dies, the pipe's end finishes the file with what arrived.
"""

from __future__ import annotations

import dataclasses
import operator
import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable, Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from drivers import FrameBatch, SampleBatch
from rig.errors import RecordingError
from rig.recording.file_writer import (
    Drain,
    RecorderStats,
    SessionFileWriter,
    _runs_of_one_type,
    pack_messages,
)
from rig.recording.format import frame_dtype

#: the counters the writer process keeps (the others are the producers')
_PROCESS_STATS = ("frames", "frame_batches", "samples", "events", "steps", "flushes")


class WriterProcess:
    """The session's side of the writer process: the sink of the recorder's writer thread.

    Starts the process with ``file`` (its descriptor: the lock goes with it) and sends it the
    file's start (metadata, attachments, channels). ``stats`` is updated from the process's
    replies; a failure (of the start too) is raised by the next :meth:`write`.
    """

    def __init__(self, file: IO[bytes], offset_ns: int, stats: RecorderStats,
                 metadata: Mapping[str, Mapping[str, Any]], files: Iterable[tuple[str, bytes]],
                 chunk_size: int, started_ns: int,
                 decode: Mapping[str, Any] | None = None) -> None:
        self.stats = stats
        self.failure: BaseException | None = None
        self._tokens: dict[int, Any] = {}
        self._next_token = 0
        self._done = threading.Event()
        self._rows: dict[type, Callable[[Any], Any] | None] = {}
        ours, theirs = socket.socketpair()
        self._conn = Connection(ours.detach())
        fd = file.fileno()
        root = str(Path(__file__).resolve().parents[2])  # this process's rig, not the cwd's
        code = (f"import sys; sys.path.insert(0, {root!r}); "
                "from rig.recording.writer_process import main; sys.exit(main())")
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", code, str(fd), str(theirs.fileno())],
                pass_fds=(fd, theirs.fileno()), stdin=subprocess.DEVNULL, close_fds=True,
            )
        finally:
            theirs.close()
        file.close()  # the process holds the file (and its lock) from here
        self._send(("start", offset_ns, {k: dict(v) for k, v in metadata.items()},
                    list(files), chunk_size, started_ns, dict(decode) if decode else None))
        # not waited for: the process imports while the session starts; a failure of the
        # start (disk full) is the recorder's failure like any later one
        self._reader = threading.Thread(target=self._read, name="recorder replies",
                                        daemon=True)
        self._reader.start()

    # -- the recorder's writer thread -------------------------------------------------------
    def write(self, drain: Drain, flushed: Callable[[Any], None]) -> None:
        """Ship one drain (frames, samples, items); ``flushed(event)`` comes from the reply.

        Raises the process's failure once it is known."""
        if self.failure is not None:
            raise self.failure
        frames, samples, items = drain
        if not (frames or samples or items):
            return
        out_items = []
        for item in items:
            if item[0] == "f":
                token = self._next_token
                self._next_token += 1
                self._tokens[token] = (flushed, item[1])
                item = ("f", token)
            out_items.append(item)
        self._send(("d", self._frames(frames), {d: self._samples(s) for d, s in samples.items()},
                    out_items))

    def finish(self, **final_stats: Any) -> None:
        """Finish the file (summary, indexes) and wait for the process to end."""
        if self.failure is None:
            self._send(("stop", final_stats))
            self._done.wait()
        self._reader.join()
        self._process.wait()
        self._conn.close()
        if self.failure is not None:
            raise self.failure

    def abort(self) -> None:
        """After a failure: let the process end (it has closed the file)."""
        try:
            self._conn.close()
        except OSError:
            pass
        try:
            self._process.wait(30)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()

    # -- what crosses the pipe ----------------------------------------------------------------
    def _frames(self, items: list[Any]) -> list[Any]:
        """What the pipe carries of a drain's frames: runs of ``can.Message`` packed as
        records, and every :class:`FrameBatch` joined into one, with where the rest goes
        (:func:`_merged`; a pickled array costs as much as a few thousand frames' bytes, and
        the host's MOTOR_CMD between every two chunks would cut the batches into hundreds).
        The process gets back the same list (:func:`_unmerged`)."""
        out: list[Any] = []
        messages: list[can.Message] = []
        for item in items:
            if type(item) is FrameBatch:
                if messages:
                    out.append(pack_messages(messages, self.stats))
                    messages = []
                out.append(item)
            elif isinstance(item, can.Message):
                messages.append(item)
            else:
                if messages:
                    out.append(pack_messages(messages, self.stats))
                    messages = []
                out.append(item)
        if messages:
            out.append(pack_messages(messages, self.stats))
        return _merged(out)

    def _samples(self, samples: list[Any]) -> list[tuple[Any, ...]]:
        """Runs of one class: ``("rows", cls, [field tuples])`` for a plain dataclass,
        ``("objects", [samples])`` otherwise."""
        out: list[tuple[Any, ...]] = []
        for run in _runs_of_one_type(samples):
            batch = type(run) is SampleBatch
            cls = run.sample_type if batch else type(run[0])
            if cls not in self._rows:
                self._rows[cls] = _row_getter(cls)
            getter = self._rows[cls]
            if getter is None:
                out.append(("objects", run.samples() if batch else run))
            else:  # a batch's rows from its columns: the field tuples of its samples
                out.append(("rows", cls, list(zip(*run.lists().values())) if batch
                            else list(map(getter, run))))
        return out

    # -- the pipe -----------------------------------------------------------------------------
    def _send(self, message: Any) -> None:
        try:
            self._conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError as err:
            self.failure = self.failure or self._gone(err)
            raise self.failure from err

    def _recv(self) -> Any:
        try:
            return pickle.loads(self._conn.recv_bytes())
        except (EOFError, OSError) as err:
            return ("failed", None, None, str(self._gone(err)), {})

    def _gone(self, err: BaseException) -> RecordingError:
        code = self._process.poll()
        return RecordingError(f"the writer process ended unexpectedly (exit code {code}, {err!r})")

    def _read(self) -> None:
        """The replies, until the end or a failure."""
        while True:
            reply = self._recv()
            kind = reply[0]
            if kind == "started":
                continue
            if kind == "flushed":
                self._update(reply[2])
                flushed, event = self._tokens.pop(reply[1])
                flushed(event)
                continue
            if kind == "done":
                self._update(reply[1])
            else:
                self._update(reply[4])
                self.failure = self._error(reply)
                for flushed, event in self._tokens.values():  # no flush() waits in vain
                    flushed(event)
            self._done.set()
            return

    def _update(self, stats: Mapping[str, int]) -> None:
        for name, value in stats.items():
            setattr(self.stats, name, value)

    @staticmethod
    def _error(reply: tuple[Any, ...]) -> BaseException:
        _, code, strerror, text, _stats = reply
        if code is not None:
            return OSError(code, strerror)
        return RecordingError(text)


def _row_getter(cls: type) -> Callable[[Any], Any] | None:
    """A getter of a sample's fields as a tuple, if ``cls(*fields)`` rebuilds it (a dataclass
    whose fields are all ``__init__`` arguments, without ``__post_init__``), else None."""
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__"):
        return None
    fields = dataclasses.fields(cls)
    if not fields or not all(f.init for f in fields):
        return None
    getter = operator.attrgetter(*(f.name for f in fields))
    if len(fields) == 1:
        return lambda sample: (getter(sample),)
    return getter


def _joined(batches: list[FrameBatch]) -> FrameBatch:
    if len(batches) == 1:
        return batches[0]
    return FrameBatch(*(np.concatenate(column) for column in zip(*batches)))


#: the first item of a merged drain (:func:`_merged`)
_MERGED = "merged frames"


def _merged(items: list[Any]) -> list[Any]:
    """``items`` (frame batches and other items, in order) as ``[_MERGED, batch, cuts,
    others]``: every batch joined into one, and each other item with the number of batch
    frames before it; unchanged when there are fewer than two batches."""
    batches = [item for item in items if type(item) is FrameBatch]
    if len(batches) < 2:
        return items
    cuts: list[int] = []
    others: list[Any] = []
    n = 0
    for item in items:
        if type(item) is FrameBatch:
            n += len(item)
        else:
            cuts.append(n)
            others.append(item)
    return [_MERGED, _joined(batches), cuts, others]


def _unmerged(items: list[Any]) -> list[Any]:
    """The list :func:`_merged` was given (the batches as views of the joined one, cut
    where the other items were; an empty piece is left out, as it was no batch)."""
    if len(items) != 4 or type(items[0]) is not str or items[0] != _MERGED:
        return items
    _, batch, cuts, others = items
    out: list[Any] = []
    start = 0
    for cut, other in zip(cuts, others):
        if cut > start:
            out.append(batch.take(slice(start, cut)))
        out.append(other)
        start = cut
    if len(batch) > start:
        out.append(batch.take(slice(start, len(batch))))
    return out


# -- the process --------------------------------------------------------------------------------
class _Decoder:
    """The session's drivers once more (:meth:`drivers.DriverSet.from_config` on the same DBC
    and rig.yaml mapping), fed every frame the recorder gets but the host's own (the DBC's
    HOST frames, which the session's drivers never receive), in order: their samples are the
    session's (its drivers saw no frame before the recorder; tested)."""

    def __init__(self, spec: Mapping[str, Any]) -> None:
        from drivers import DriverSet
        from rig.config.rig import load_dbc
        from rig.recording.to_bus import actuator_ids

        db = load_dbc(spec["dbc"])
        self.drivers = DriverSet.from_config(None, db, spec["rig"])
        self._host_ids = actuator_ids(db)
        self.queues: dict[str, list[Any]] = {}
        for device, driver in self.drivers.drivers.items():
            queue = self.queues.setdefault(device, [])
            driver.subscribe(queue.append, on_batch=queue.append)
        self._dtype = frame_dtype()

    def decode(self, frames: list[Any], samples: dict[str, list[Any]]) -> None:
        """Decode ``frames`` (FrameBatch or packed records); their samples go to ``samples``."""
        from rig.recording.format import array_to_messages

        batches: list[FrameBatch] = []  # joined across the host's frames between them (the
        for item in frames:  # MOTOR_CMD every 20 ms): ~1 s batches, the drivers' numpy path
            if type(item) is FrameBatch:
                batches.append(item)
                continue
            received = [msg for msg in array_to_messages(np.frombuffer(item, dtype=self._dtype))
                        if msg.is_extended_id or msg.arbitration_id not in self._host_ids]
            if received:
                if batches:
                    self.drivers.on_frame_batch(_joined(batches))
                    batches = []
                for msg in received:
                    self.drivers.on_message_received(msg)
        if batches:
            self.drivers.on_frame_batch(_joined(batches))
        for device, queue in self.queues.items():
            if queue:
                samples.setdefault(device, []).extend(queue)
                queue.clear()


def _rebuild(samples: list[tuple[Any, ...]]) -> list[Any]:
    out: list[Any] = []
    for packed in samples:
        if packed[0] == "rows":
            cls = packed[1]
            out.extend(cls(*row) for row in packed[2])
        else:
            out.extend(packed[1])
    return out


def _stats(stats: RecorderStats) -> dict[str, int]:
    return {name: getattr(stats, name) for name in _PROCESS_STATS}


def serve(file_fd: int, conn: Connection) -> int:
    """Write the recording on ``file_fd`` from the messages on ``conn`` (see the module)."""
    stats = RecorderStats()
    writer: SessionFileWriter | None = None
    file = os.fdopen(file_fd, "wb")
    try:
        message = pickle.loads(conn.recv_bytes())
        _, offset_ns, metadata, files, chunk_size, started_ns, decode = message
        writer = SessionFileWriter(file, offset_ns, stats)
        writer.start(metadata, files, chunk_size, started_ns)
        decoder = _Decoder(decode) if decode else None
        conn.send_bytes(pickle.dumps(("started",)))

        def flushed(token: Any) -> None:
            conn.send_bytes(pickle.dumps(("flushed", token, _stats(stats))))

        final: dict[str, Any] = {}
        while True:
            try:
                message = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):  # the session's process is gone (perhaps in the
                break  # middle of a message): finish with what came whole
            if message[0] == "stop":
                final = message[1]
                break
            _, frames, packed, items = message
            frames = _unmerged(frames)
            samples = {d: _rebuild(s) for d, s in packed.items()}
            if decoder is not None:
                decoder.decode(frames, samples)
            writer.write((frames, samples, items), flushed)
        writer.finish(**final)
        _reply(conn, ("done", _stats(stats)))
        return 0
    except BaseException as err:  # reported to the session, which says it in one line
        try:
            file.close()
        except OSError:
            pass
        code = err.errno if isinstance(err, OSError) else None
        strerror = err.strerror if isinstance(err, OSError) else None
        _reply(conn, ("failed", code, strerror, str(err) or type(err).__name__, _stats(stats)))
        return 1


def _reply(conn: Connection, message: Any) -> None:
    try:
        conn.send_bytes(pickle.dumps(message))
    except OSError:
        pass  # the session's process is gone


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    conn = Connection(int(args[1]))
    try:
        return serve(int(args[0]), conn)
    finally:
        conn.close()


if __name__ == "__main__":
    sys.exit(main())
