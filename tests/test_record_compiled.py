"""The compiled writing of sample batches (:mod:`rig.recording._record_kernel`) against the
Python path it reproduces: ``(formats % row).encode()`` per sample, ``_sample_log_times`` and
``_ChunkAppender.add_many``, byte for byte, in whole files too."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import SampleBatch
from drivers.chunks import COLUMNS, K_EDDY, K_ENC, K_FZMZ, K_LOAD, K_LVDT, K_MOTOR
from drivers.devices import (
    DynamometerSample,
    EddyProbeSample,
    EncoderSample,
    LoadCellSample,
    LvdtSample,
)
from drivers.motor import MotorStatusSample
from rig.recording import _record_kernel as kern
from rig.recording.file_writer import RecorderStats, SessionFileWriter
from rig.recording.format import DEVICE_TOPIC_PREFIX

FORMATS = {kern.SPEC_TIME: "%.9f", kern.SPEC_FLOAT: "%.12g"}


def _kernel_text(values: list[float], spec: int) -> list[str | None]:
    """Each value through :func:`encode_rows` as a one-field row ``{"x":value}``: the text of
    the value, or None where the kernel hands the row back."""
    n = len(values)
    floats = np.array(values, dtype=np.float64).reshape(1, n)
    ints = np.zeros((1, n), dtype=np.int64)
    lit = np.frombuffer(b'{"x":}', dtype=np.uint8).copy()
    lit_off = np.array([0, 5, 6], dtype=np.int64)
    out = np.empty(n * (len(lit) + kern.FIELD_MAX), dtype=np.uint8)
    offsets = np.empty(n + 1, dtype=np.int64)
    bad = np.zeros(n, dtype=np.uint8)
    nbad = kern.encode_rows(floats, floats.view(np.uint64), ints, lit, lit_off,
                            np.array([spec]), np.array([0]), out, offsets, bad)
    assert nbad == int(bad.sum())
    raw = out.tobytes()
    texts: list[str | None] = []
    for i in range(n):
        if bad[i]:
            assert offsets[i + 1] == offsets[i]
            texts.append(None)
        else:
            text = raw[offsets[i]:offsets[i + 1]].decode()
            assert text.startswith('{"x":') and text.endswith("}")
            texts.append(text[5:-1])
    return texts


def _in_range(x: float, spec: int) -> bool:
    if spec == kern.SPEC_TIME:
        return abs(x) < 2.0**32
    return x == 0.0 or 2.0**-49 <= abs(x) < 2.0**53


def _check(values: list[float]) -> None:
    for spec, fmt in FORMATS.items():
        for x, text in zip(values, _kernel_text(values, spec)):
            if text is None:  # handed back: only outside the kernel's range
                assert not _in_range(x, spec), (fmt, x)
            else:
                assert text == fmt % x, (fmt, x)


def _from_bits(bits: int) -> float:
    return float(struct.unpack("<d", struct.pack("<Q", bits))[0])


def _near(x: float, ulps: int) -> float:
    return float(np.nextafter(x, math.inf if ulps > 0 else -math.inf)) if ulps else x


_powers = st.builds(lambda k, u, s: s * _near(10.0**k, u) if abs(u) < 2 else
                    s * float(np.float64(10.0**k) + u * np.spacing(10.0**k)),
                    st.integers(-20, 20), st.integers(-4, 4), st.sampled_from([1.0, -1.0]))
#: exact ties at the rounding digit: odd / 2**10 for %.9f (x * 1e9 = odd * 5**9 / 2), odd /
#: 2**(k + 1) for %.12g with k = 11 - exponent, and integers (2q + 1) * 5 * 10**(j - 1)
_ties = st.one_of(
    st.builds(lambda m: (2 * m + 1) / 1024, st.integers(-2**40, 2**40)),
    st.builds(lambda m, e: (2 * m + 1) / 2.0**(12 - e), st.integers(0, 2**38),
              st.integers(-4, 11)),
    st.builds(lambda q, j: float((10 * q + 5) * 10**(j - 1)), st.integers(10**10, 10**11),
              st.integers(1, 4)),
)
#: the %g switch boundaries and the values that round up to the next power of ten
_edges = st.sampled_from([1e-4, 9.99999999999e-05, 9.999999999995e-05, 9.9999999999949e-05,
                          1e-5, 1e12, 999999999999.0, 999999999999.5, 999999999999.4999,
                          9.9999999999995, 9.99999999999949, 99999999999.95, 0.5, 2.5, 1.5,
                          0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e-15, 1e-16, 2.0**-49, 2.0**-49 * (1 - 2**-53), 2.0**53,
                          2.0**53 - 1, 2.0**32, 2.0**32 - 2**-20, math.inf, -math.inf, math.nan])
_any_double = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.builds(_from_bits, st.integers(0, 2**64 - 1)),
    st.builds(lambda m, e: m * 10.0**e, st.floats(-10, 10), st.integers(-17, 16)),
)
_doubles = st.one_of(_any_double, _powers, _ties, _edges,
                     st.builds(lambda x: -x, st.one_of(_ties, _edges)))


@settings(max_examples=400, deadline=None)
@given(st.lists(_doubles, min_size=1, max_size=40))
def test_the_kernel_formats_doubles_as_printf_does(values: list[float]) -> None:
    _check(values)


def test_the_kernel_formats_a_million_random_doubles_as_printf_does() -> None:
    """Bulk: random bits, random magnitudes over the whole range and the time range."""
    rng = np.random.default_rng(17)
    n = 300_000
    values = np.concatenate([
        rng.integers(0, 2**64 - 1, n, dtype=np.uint64, endpoint=True).view(np.float64),
        rng.uniform(-1, 1, n) * 10.0 ** rng.uniform(-16, 16, n),
        rng.uniform(0, 4000, n),  # times
        np.round(rng.uniform(-1e6, 1e6, n), 3),  # few digits: the zeros stripped
    ]).tolist()
    _check(values)
    in_range = sum(_in_range(x, kern.SPEC_FLOAT) for x in values)
    assert in_range > 2 * n  # the fast range is exercised, not only the hand-back


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.integers(-2**63, 2**63 - 1),
                          st.sampled_from([0, -1, 1, 2**63 - 1, -2**63, -2**63 + 1, 10**18,
                                           -10**18, 9, 10, 99, 100])),
                min_size=1, max_size=40),
       st.lists(st.integers(-3, 3), min_size=1, max_size=40))
def test_the_kernel_formats_ints_and_bools_as_the_format_does(values: list[int],
                                                              flags: list[int]) -> None:
    n = min(len(values), len(flags))
    ints = np.array([values[:n], flags[:n]], dtype=np.int64)
    lit = np.frombuffer(b'{"i":,"b":}', dtype=np.uint8).copy()
    lit_off = np.array([0, 5, 10, 11], dtype=np.int64)
    out = np.empty(n * (len(lit) + 2 * kern.FIELD_MAX), dtype=np.uint8)
    offsets = np.empty(n + 1, dtype=np.int64)
    bad = np.zeros(n, dtype=np.uint8)
    assert kern.encode_rows(np.zeros((0, n)), np.zeros((0, n), dtype=np.uint64), ints, lit,
                            lit_off,
                            np.array([kern.SPEC_INT, kern.SPEC_BOOL]), np.array([0, 1]),
                            out, offsets, bad) == 0
    formats = ('{"i":%d,"b":false}', '{"i":%d,"b":true}')
    for i in range(n):
        assert out[offsets[i]:offsets[i + 1]].tobytes() == \
            (formats[bool(flags[i])] % values[i]).encode()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(0, 2.0**32, exclude_max=True), st.floats(-10, 0),
                          st.floats(0, 1e-6), st.integers(0, 4000).map(lambda k: k * 1e-3)),
                min_size=1, max_size=40),
       st.integers(0, 2**62 - 1))
def test_log_times_are_the_python_paths(times: list[float], offset: int) -> None:
    out = np.empty(len(times), dtype=np.int64)
    kern.log_times_ns(np.array(times), offset, out)
    assert out.tolist() == [(int(t * 1e9 + 0.5) if t > 0 else 0) + offset for t in times]


# -- whole files ---------------------------------------------------------------------------------
_KINDS = {K_ENC: EncoderSample, K_FZMZ: DynamometerSample, K_EDDY: EddyProbeSample,
          K_LVDT: LvdtSample, K_LOAD: LoadCellSample, K_MOTOR: MotorStatusSample}
_DEVICES = {K_ENC: "top_encoder", K_FZMZ: "dynamometer", K_EDDY: "eddy", K_LVDT: "lvdt",
            K_LOAD: "load_cell", K_MOTOR: "motor"}
_ODD = [math.nan, math.inf, -math.inf, 5e-324, 1e300, -0.0, 0.0, 1e-20, 2.0**60]
#: in a time row (the Python path cannot take a time of 1e300 either: 1e309 ns), 2**33 s:
#: a log_time past int64 (the lists' path)
_ODD_TIMES = [math.nan, math.inf, -math.inf, 5e-324, -0.0, 0.0, -1.0, 2.0**33]


def _batch(kind: int, rng: np.random.Generator, n: int, t0: float,
           odd: bool) -> SampleBatch[Any]:
    """A batch as the compiled chunk decoder makes it (views of a wider matrix), with, if
    ``odd``, values the kernel hands back (NaN Fx, infinities, subnormals, huge values)."""
    layout = COLUMNS[kind]
    nf = 1 + max(row for src, row in layout.values() if src == "f")
    ni = 1 + max(row for src, row in layout.values() if src != "f")
    fwide = np.empty((nf, n + 7))
    iwide = np.empty((ni, n + 7), dtype=np.int64)
    t = t0 + np.arange(n) * 1e-3
    fwide[0, :n] = t
    fwide[1, :n] = t + rng.uniform(0, 1e-4, n)
    for row in range(2, nf):
        fwide[row, :n] = rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-6, 7, n)
    iwide[:, :n] = rng.integers(-5, 300, (ni, n))
    if kind == K_FZMZ:
        iwide[1, :n] = rng.integers(0, 2, n)  # saturated
    if odd:
        for _ in range(max(1, n // 20)):
            row = int(rng.integers(0, nf))
            odd_values = _ODD_TIMES if row < 2 else _ODD
            fwide[row, rng.integers(0, n)] = odd_values[rng.integers(len(odd_values))]
        iwide[0, rng.integers(0, n)] = -2**63
        fwide[2, 0] = math.nan  # at least one row handed back
    return SampleBatch.from_rows(_KINDS[kind], fwide[:, :n], iwide[:, :n], layout)


def _as_columns(batch: SampleBatch[Any], variant: int) -> SampleBatch[Any]:
    """``batch`` as a batch of columns (as the drivers' numpy decoders make them): float64,
    int64 and bool columns, or (variant 1) narrower dtypes, or (variant 2) a bool field held
    as integers (not one the kernel takes: the Python path)."""
    columns = dict(batch.columns)
    if variant == 1:
        for name, c in list(columns.items()):
            if c.dtype == np.float64 and name not in ("t_s", "rx_time_s"):
                with np.errstate(over="ignore"):  # 1e300: inf
                    columns[name] = c.astype(np.float32)
            elif c.dtype == np.int64 and name != "counter":
                columns[name] = c.astype(np.int16)
    if variant == 2:
        columns = {name: c.astype(np.int64) if c.dtype == bool else c
                   for name, c in columns.items()}
    return SampleBatch(batch.sample_type, columns)


def _drains(seed: int) -> list[tuple[Any, Any, Any]]:
    rng = np.random.default_rng(seed)
    drains = []
    t = 100.0
    for k in range(40):
        samples: dict[str, list[Any]] = {}
        for kind in _KINDS:
            n = int(rng.integers(1, 300))
            batches: list[Any] = [_batch(kind, rng, n, t, odd=k % 3 == 1)]
            if k % 4:
                batches[0] = _as_columns(batches[0], k % 4 - 1)
            if k % 5 == 2:  # objects and batches of one device in one drain
                batches.insert(0, _batch(kind, rng, 3, t, odd=False).samples())
                batches = [b for run in batches for b in (run if isinstance(run, list)
                                                          else [run])]
            samples[_DEVICES[kind]] = batches
        items: list[Any] = [("e", "checkpoint", t, {"k": k})]
        if k % 7 == 6:
            items.append(("f", k))
        drains.append(([], samples, items))
        t += 0.3
    return drains


def _write_file(path: Path, compiled: bool, chunk_size: int) -> tuple[bytes, RecorderStats]:
    stats = RecorderStats()
    with open(path, "wb") as file:
        writer = SessionFileWriter(file, 1_800_000_000_000_000_000, stats)
        writer.compiled_samples = compiled
        writer.start({"session": {"name": "x"}}, [], chunk_size, 1)
        for drain in _drains(5):
            writer.write(drain)
        writer.flush()
        file.flush()
        before_finish = path.read_bytes()  # the whole data section, every chunk and index
        writer.finish()
    return before_finish, stats


def _messages(path: Path) -> list[tuple[str, int, int, Any]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        out = [(channel.topic, message.log_time, message.publish_time, message.data)
               for _, channel, message in reader.iter_messages(log_time_order=False)]
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(out)
    return out


def test_a_file_written_by_the_compiled_path_is_the_python_paths(tmp_path: Path) -> None:
    for chunk_size in (4096, 1 << 20):
        python, python_stats = _write_file(tmp_path / "python.mcap", False, chunk_size)
        compiled, compiled_stats = _write_file(tmp_path / "compiled.mcap", True, chunk_size)
        assert len(python) > 500_000
        assert compiled == python
        assert compiled_stats == python_stats
        ours, theirs = _messages(tmp_path / "compiled.mcap"), _messages(tmp_path / "python.mcap")
        assert ours == theirs
        samples = [m for m in ours if m[0].startswith(DEVICE_TOPIC_PREFIX)]
        assert len(samples) > 20_000
        for _, _, _, data in samples[::97]:
            json.loads(data)
    # small chunks end in the middle of batches: many chunks
    from mcap.reader import make_reader

    with open(tmp_path / "python.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.chunk_count >= 2


def test_the_compiled_path_is_taken(tmp_path: Path) -> None:
    """The compiled path writes the batches (not the Python path under it): the encoder's
    packed form exists for each batch type, and a batch's rows come out of it."""
    from rig.recording.schema import SampleEncoder

    rng = np.random.default_rng(3)
    for kind in _KINDS:
        batch = _batch(kind, rng, 50, 10.0, odd=False)
        encoder = SampleEncoder("d", batch.sample(0))
        packed = encoder.encode_packed(batch)
        assert packed is not None and not packed.redone
        datas, times = encoder.encode_batch(batch)
        assert packed.data.tobytes() == b"".join(datas)
        assert packed.times.tolist() == times
        odd = _batch(kind, rng, 50, 10.0, odd=True)
        packed = encoder.encode_packed(odd)
        assert packed is not None and packed.redone
        datas, times = encoder.encode_batch(odd)
        raw = packed.data.tobytes()
        assert [raw[a:b] for a, b in zip(packed.offsets[:-1], packed.offsets[1:])] == datas
        for variant in (0, 1):  # batches of columns too
            columns = _as_columns(odd, variant)
            packed = encoder.encode_packed(columns)
            assert packed is not None and packed.redone
            raw = packed.data.tobytes()
            assert [raw[a:b] for a, b in zip(packed.offsets[:-1], packed.offsets[1:])] == \
                encoder.encode_batch(columns)[0]
        if kind == K_FZMZ:  # a bool field held as integers: the Python path
            assert encoder.encode_packed(_as_columns(odd, 2)) is None
