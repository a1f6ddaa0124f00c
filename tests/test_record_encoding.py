"""The recorder's fast paths give exactly what the slow, obvious ones give."""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from mcap.writer import Writer

from rig.recording.writer import SampleEncoder, _ChunkAppender, unit_of


@dataclass(slots=True)
class FakeSample:
    t_s: float
    rx_time_s: float
    counter: int
    fz_N: float
    mz_Nm: float
    saturated: bool


def _write(fast: bool) -> bytes:
    buf = io.BytesIO()
    writer = Writer(buf, chunk_size=4000)
    writer.start()
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/c{i}", "json", schema) for i in range(3)]
    add = _ChunkAppender(writer).add if fast else writer.add_message
    for i in range(2500):
        log_time = 10**6 - i if i % 7 == 0 else 1000 * i  # some out of order
        add(channels[i % 3], log_time, b'{"i":%d}' % i, log_time + 3, i)
        if i % 600 == 599:
            writer.flush()
    writer.finish()
    return buf.getvalue()


def test_chunk_appender_writes_the_same_bytes_as_add_message() -> None:
    assert _ChunkAppender(Writer(io.BytesIO())).fast
    slow, fast = _write(False), _write(True)
    assert len(slow) > 10_000
    assert fast == slow


@pytest.mark.parametrize(
    "sample",
    [
        FakeSample(1.25, 1700000000.0000112, 7, 1497.142857142857, 20.15625, True),
        FakeSample(0.0, 0.001, 255, -0.0, 1e-300, False),
        FakeSample(3.0, 3.0, 1, 1e20, -123456.789, False),
    ],
)
def test_fast_json_equals_json_dumps(sample: FakeSample) -> None:
    encoder = SampleEncoder("dynamometer", sample)
    data, t = encoder.encode(sample)
    assert t == sample.rx_time_s
    decoded = json.loads(data)
    expected = json.loads(
        json.dumps(
            {
                "t_s": sample.t_s,
                "rx_time_s": sample.rx_time_s,
                "counter": sample.counter,
                "fz_N": sample.fz_N,
                "mz_Nm": sample.mz_Nm,
                "saturated": sample.saturated,
            }
        )
    )
    assert decoded.keys() == expected.keys()
    for key in ("counter", "fz_N", "mz_Nm", "saturated"):
        assert decoded[key] == pytest.approx(expected[key], rel=1e-11, abs=0)  # 12 digits
    for key in ("t_s", "rx_time_s"):
        assert decoded[key] == pytest.approx(expected[key], abs=1e-9)  # times to the ns


def test_non_finite_and_odd_values_fall_back_to_valid_json() -> None:
    encoder = SampleEncoder("dynamometer", FakeSample(0.0, 0.0, 0, 1.0, 1.0, False))
    for sample, fz in (
        (FakeSample(1.0, 1.0, 1, math.nan, 2.0, False), None),
        (FakeSample(1.0, 1.0, 1, math.inf, 2.0, False), None),
        (FakeSample(1.0, 1.0, 1, np.float64(3.5), 2.0, np.bool_(True)), 3.5),
        (FakeSample(1.0, 1.0, 1, None, 2.0, False), None),  # type: ignore[arg-type]
    ):
        data, _ = encoder.encode(sample)
        text = data.decode()
        assert "nan" not in text.lower() and "inf" not in text.lower() and "np." not in text
        decoded = json.loads(data)
        assert decoded.get("fz_N") == fz
        if fz is None:  # no value: left out (no null), the other fields kept
            assert "fz_N" not in decoded and decoded["mz_Nm"] == 2.0


def test_schema_carries_units_and_types() -> None:
    encoder = SampleEncoder("dynamometer", FakeSample(0.0, 0.0, 0, 1.0, 1.0, False))
    props = encoder.schema["properties"]
    assert props["fz_N"]["unit"] == "N" and props["mz_Nm"]["unit"] == "N m"
    assert props["counter"]["type"] == "integer" and props["saturated"]["type"] == "boolean"
    assert props["fz_N"]["type"] == "number"  # one type string (Foxglove), no null
    assert encoder.schema["required"] == ["counter", "saturated"]  # floats may be left out
    assert [unit_of(n) for n in ("speed_rad_s", "position_m", "x_V", "signal_mV", "counter")] == [
        "rad/s",
        "m",
        "V",
        "mV",
        None,
    ]
