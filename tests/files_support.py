"""Helpers of the file-contract tests (tests/test_files_*.py): run the CLI in-process, a small
recording with several chunks, and what each of its chunks holds."""

from __future__ import annotations

import contextlib
import hashlib
import io
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass
class CliResult:
    rc: int
    out: str
    err: str


def cli(argv: Sequence[str]) -> CliResult:
    """``rig.cli.main(argv)`` in this process; SystemExit (argparse) becomes the rc. Any other
    exception propagates: that is the traceback the contract forbids."""
    from rig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
    return CliResult(int(rc), out.getvalue(), err.getvalue())


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def make_recording(path: Path, duration_s: float = 1.2, steps: int = 6) -> Path:
    """A short simulated-rig recording with motor commands, events, step results and one chunk
    per step (at least ``steps`` chunks)."""
    from tests.record_helpers import record_sim

    speeds = tuple(10.0 * (i + 1) for i in range(steps))
    record_sim(path, duration_s=duration_s, speeds_rpm=speeds)
    return path


@dataclass
class ChunkInfo:
    offset: int
    length: int
    messages: frozenset[tuple[str, int, int]]  # (topic, log_time, crc32 of the payload)
    has_channels: bool  # the chunk holds Channel records


def chunks_of(path: Path) -> list[ChunkInfo]:
    """Each chunk of a finished recording with the messages it holds."""
    from mcap.reader import SeekingReader
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import breakup_chunk

    data = Path(path).read_bytes()
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        from mcap.data_stream import ReadDataStream

        start = index.chunk_start_offset
        body = data[start + 9 : start + index.chunk_length]
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        records = list(breakup_chunk(chunk))
        messages = frozenset(
            (topics[r.channel_id], r.log_time, zlib.crc32(r.data))
            for r in records if isinstance(r, Message)
        )
        out.append(ChunkInfo(start, index.chunk_length, messages,
                             any(isinstance(r, Channel) for r in records)))
    return out


def messages_of(path: Path) -> set[tuple[str, int, int]]:
    """Every message of a recording, read record by record (no index needed)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {
            (channel.topic, message.log_time, zlib.crc32(message.data))
            for _schema, channel, message in make_reader(fh).iter_messages()
        }
