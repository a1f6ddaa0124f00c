"""Fast appending of Message records to the open chunk of an ``mcap`` ``Writer``."""

from __future__ import annotations

import struct
from typing import Any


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
