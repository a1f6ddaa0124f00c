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
        """``records`` holds ``(log_time, offset)`` tuples and, from
        :meth:`_ChunkAppender.add_packed`, ``(n, 2)`` uint64 arrays of them (``blocks``
        counts those), in the order they were added."""

        blocks = 0

        def write(self, stream: Any) -> None:
            stream.start_record(Opcode.MESSAGE_INDEX)
            stream.write2(self.channel_id)
            if not self.blocks:
                stream.write4(len(self.records) * 16)
                stream.write(
                    struct.pack(
                        f"<{2 * len(self.records)}Q", *itertools.chain.from_iterable(self.records)
                    )
                )
            else:
                parts: list[bytes] = []
                count = 0
                run: list[tuple[int, int]] = []
                for entry in self.records:
                    if type(entry) is tuple:
                        run.append(entry)
                        continue
                    if run:
                        parts.append(struct.pack(f"<{2 * len(run)}Q",
                                                 *itertools.chain.from_iterable(run)))
                        count += len(run)
                        run = []
                    parts.append(entry.tobytes())  # type: ignore[attr-defined]
                    count += len(entry)
                if run:
                    parts.append(struct.pack(f"<{2 * len(run)}Q",
                                             *itertools.chain.from_iterable(run)))
                    count += len(run)
                stream.write4(count * 16)
                stream.write(b"".join(parts))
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
            self._count(builder, channel_id, min(run), max(run), i - start)
            buffer.write(b"".join(parts))
            if full:
                self._finalize()

    def _count(self, builder: Any, channel_id: int, low: int, high: int, count: int) -> None:
        """The statistics and the chunk's times after ``count`` messages of ``channel_id``
        with log times from ``low`` to ``high``."""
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

    def add_packed(self, channel_id: int, log_times: Any, data: Any, offsets: Any) -> None:
        """:meth:`add_many` of the messages ``data[offsets[i]:offsets[i + 1]]`` (uint8; int64
        ``n + 1``) at ``log_times[i]`` (int64), byte for byte: the records made in one
        compiled call (:func:`rig.recording._record_kernel.pack_messages`), each run of
        them that ends a chunk (or the batch) written, indexed and counted at once."""
        import numpy as np

        n = int(log_times.shape[0])
        if not self.fast:
            raw = data.tobytes()
            bounds = offsets.tolist()
            self.add_many(channel_id, log_times.tolist(),
                          [raw[bounds[i]:bounds[i + 1]] for i in range(n)])
            return
        from rig.recording import _record_kernel as kern

        records = np.empty(int(offsets[n]) + kern.HEADER_SIZE * n, dtype=np.uint8)
        kern.pack_messages(data, offsets, log_times, channel_id, records)
        ends = offsets[1:] + kern.HEADER_SIZE * np.arange(1, n + 1, dtype=np.int64)
        limit = self._chunk_size
        i = 0
        while i < n:
            builder = self._builder
            buffer = self._records._buffer
            offset = buffer.tell()
            base = int(ends[i - 1]) if i else 0
            # the first record after which the chunk is over its size, as add_many finds it
            k = i + int(np.searchsorted(ends[i:], limit - offset + base, side="right"))
            full = k < n
            j = k + 1 if full else n
            run = log_times[i:j]
            if self._index_messages:
                index = builder.message_indices.get(channel_id)
                if not index:
                    index = builder.message_indices[channel_id] = self._index_type(
                        channel_id=channel_id, records=[]
                    )
                entries = np.empty((j - i, 2), dtype="<u8")
                entries[:, 0] = run
                entries[0, 1] = offset
                entries[1:, 1] = ends[i:j - 1] - base + offset
                if type(index) is self._index_type:
                    index.records.append(entries)  # type: ignore[attr-defined]
                    index.blocks += 1  # type: ignore[attr-defined]
                else:
                    index.records.extend(map(tuple, entries.tolist()))
            self._count(builder, channel_id, int(run.min()), int(run.max()), j - i)
            buffer.write(records[base:int(ends[j - 1])])
            if full:
                self._finalize()
            i = j
