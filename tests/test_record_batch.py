"""The recorder's batch paths (``SampleEncoder.encode_many``, ``_ChunkAppender.add_many``)
give exactly what the one-by-one paths give."""

from __future__ import annotations

import io
import math
import random
from dataclasses import dataclass

from mcap.writer import Writer

from drivers.devices import DynamometerSample, EncoderSample
from rig.recording.chunks import _ChunkAppender
from rig.recording.file_writer import _runs_of_one_type
from rig.recording.schema import SampleEncoder


@dataclass(slots=True)
class TwoFlags:
    t_s: float
    ok: bool
    bad: bool


@dataclass(slots=True)
class OnlyFlag:
    ok: bool


def _dyn(rng: random.Random, n: int) -> list[DynamometerSample]:
    out = []
    for k in range(n):
        fx = math.nan if k % 5 == 0 else rng.uniform(-50, 50)  # NaN: json.dumps path
        out.append(DynamometerSample(k * 1e-3, 100 + k * 1e-3 + 1e-7, k & 0xFF, fx,
                                     rng.uniform(-50, 50), rng.uniform(0, 3000),
                                     rng.uniform(-30, 30), k % 3 == 0, k % 4))
    return out


def test_encode_many_equals_encode_one_by_one() -> None:
    rng = random.Random(4)
    dyn = _dyn(rng, 400)
    finite = [s for s in dyn if math.isfinite(s.fx_N)]
    enc = [EncoderSample(k * 1e-3, k * 1e-3, k & 0xFF, rng.uniform(-1e3, 1e3),
                         rng.uniform(-6, 6), 0) for k in range(300)]
    cases: list[list[object]] = [dyn, finite, enc, [TwoFlags(1.0, True, False)] * 3,
                                 [OnlyFlag(True), OnlyFlag(False)],
                                 [EncoderSample(1.0, math.inf, 1, 2.0, 3.0, 0)]]
    for samples in cases:
        encoder = SampleEncoder("dev", samples[0])
        datas, times = encoder.encode_many(samples)
        one_by_one = [encoder.encode(s) for s in samples]
        assert datas == [d for d, _ in one_by_one]
        assert times == [t for _, t in one_by_one]
    assert SampleEncoder("dev", finite[0])._batch is not None  # the fast path was taken


def _write(batch: bool) -> bytes:
    buf = io.BytesIO()
    writer = Writer(buf, chunk_size=3000)
    writer.start()
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/c{i}", "json", schema) for i in range(3)]
    appender = _ChunkAppender(writer)
    rng = random.Random(1)
    t = 100
    for round_ in range(60):
        channel = channels[round_ % 3]
        n = rng.randrange(1, 90)
        times = [t + rng.randrange(-50, 1000) for _ in range(n)]  # some out of order
        t = max(times)
        datas = [b'{"i":%d}' % rng.randrange(10**rng.randrange(1, 9)) for _ in range(n)]
        if batch:
            appender.add_many(channel, times, datas)
        else:
            for log_time, data in zip(times, datas):
                writer.add_message(channel, log_time, data, log_time, 0)
        if round_ % 17 == 16:
            writer.flush()
    writer.finish()
    return buf.getvalue()


def test_add_many_writes_the_same_bytes_as_add_message() -> None:
    slow, fast = _write(False), _write(True)
    assert len(slow) > 20_000
    assert fast == slow


def test_runs_of_one_type() -> None:
    a, b = OnlyFlag(True), TwoFlags(0.0, True, True)
    assert _runs_of_one_type([a, a]) == [[a, a]]
    assert _runs_of_one_type([a, b, b, a]) == [[a], [b, b], [a]]
    from drivers import SampleBatch

    c = SampleBatch(type(a), {})
    assert _runs_of_one_type([c]) == [c]
    assert _runs_of_one_type([a, c, c, b, b]) == [[a], c, c, [b, b]]
    assert _runs_of_one_type([c, a, a]) == [c, [a, a]]
