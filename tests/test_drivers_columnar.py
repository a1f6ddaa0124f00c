"""The columnar path: batch decoders against cantools, and the drivers fed frame batches
(row by row, and numpy per id) against the same frames fed one ``can.Message`` at a time."""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import DriverSet, FrameBatch
from drivers.codec import Codec
from tests.test_drivers_codec import SYNTHETIC_DBC


@pytest.mark.parametrize("which", ["rig", "synthetic"])
def test_batch_decoder_matches_cantools_on_random_payloads(which: str, db: Any) -> None:
    database = db if which == "rig" else cantools.database.load_string(
        SYNTHETIC_DBC, database_format="dbc", strict=True)
    codec = Codec(database)
    rng = random.Random(99)
    for message in database.messages:
        mc = codec.message(message.name)
        names = [s.name for s in message.signals]
        payloads = [bytes(rng.getrandbits(8) for _ in range(message.length)) for _ in range(500)]
        rows = np.zeros((len(payloads), 8), dtype=np.uint8)
        for i, p in enumerate(payloads):
            rows[i, : len(p)] = np.frombuffer(p, dtype=np.uint8)
        columns = mc.batch_decoder(names)(rows)
        flags = columns[-1]
        per_frame = mc.decoder(names)
        for i, p in enumerate(payloads):
            theirs = database.decode_message(message.frame_id, p, decode_choices=False,
                                             scaling=True)
            for k, name in enumerate(names):
                ours = columns[k][i].item()
                assert math.isclose(ours, theirs[name], rel_tol=1e-12, abs_tol=1e-12), name
                assert type(ours) is type(per_frame(p)[k]), name  # int stays int
            assert bool(flags[i]) == per_frame(p)[-1]  # the same out-of-range verdict


def _sim_frames(db: Any, rig_raw: dict[str, Any], seconds: float) -> list[FrameBatch]:
    """The simulated rig's frames as it hands them over (5 ms chunks), motor turning."""
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    channel = f"columnar-{id(db)}"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True,
                  preserve_timestamps=True)
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        rig = SimulatedRig(bus, db, rig_raw, plant_config=load_plant_config(), seed=3)
        chunks: list[tuple[Any, ...]] = []
        rig.column_sink = chunks.append
        cmd = db.get_message_by_name("MOTOR_CMD")
        data = cmd.encode({"MotorCmd_TargetSpeed": 30.0, "MotorCmd_Enable": 1,
                           "MotorCmd_QuickStop": 0, "MotorCmd_FaultReset": 0,
                           "MotorCmd_Accel": 60.0, "MotorCmd_Heartbeat": 0})
        out = []
        for i in range(round(seconds / 0.005)):
            if i % 4 == 0:
                host.send(can.Message(arbitration_id=cmd.frame_id, data=data,
                                      is_extended_id=False, timestamp=rig.time_s))
            rig.advance(0.005)
            out.extend(FrameBatch(*c) for c in chunks)
            chunks.clear()
        rig.close()
        return out
    finally:
        bus.shutdown()
        host.shutdown()


def _damaged(batches: list[FrameBatch]) -> list[FrameBatch]:
    """The same stream with trouble: a lost DYN_FXY, a repeated frame, a wrong length, an
    unknown id, and a counter gap of an encoder."""
    out = []
    for i, b in enumerate(batches):
        if i == 40:  # drop the first DYN_FXY of the chunk: its DYN_FZMZ gets NaN
            drop = int(np.flatnonzero(b.arbitration_id == 0x100)[0])
            keep = np.array([j for j in range(len(b)) if j != drop])
            b = b.take(keep)
        if i == 60:  # a frame repeated (the same counter twice)
            b = b.take(np.concatenate((np.arange(len(b)), [len(b) - 1])))
        if i in (80, 81):  # the encoder misses frames (a counter gap)
            b = b.take(np.flatnonzero(b.arbitration_id != 0x110))
        if i == 100:
            dlc = b.dlc.copy()
            dlc[0] = 3
            b = FrameBatch(b.timestamp, b.arbitration_id, dlc, b.data)
        if i == 120:
            ids = b.arbitration_id.copy()
            ids[1] = 0x555
            b = FrameBatch(b.timestamp, ids, b.dlc, b.data)
        out.append(b)
    return out


def _record(drivers: DriverSet) -> dict[str, list[Any]]:
    """Every sample each driver publishes; every batch's extremes checked on the way."""
    seen: dict[str, list[Any]] = {name: [] for name in drivers.drivers}

    def on_batch(batch: Any, out: list[Any]) -> None:
        samples = batch.samples()
        _check_extremes(batch, samples)
        out.extend(samples)

    for name, driver in drivers.drivers.items():
        driver.subscribe(seen[name].append,
                         on_batch=lambda batch, out=seen[name]: on_batch(batch, out))
    return seen


def _check_extremes(batch: Any, samples: list[Any]) -> None:
    """``batch.extremes`` of every float field is the least and greatest of its samples'
    values, both NaN when any is NaN (what the suspenders' quick look relies on)."""
    for f in dataclasses.fields(samples[0]):
        values = [getattr(s, f.name) for s in samples]
        if type(values[0]) is not float:
            continue
        low, high = batch.extremes(f.name)
        if any(v != v for v in values):
            assert low != low and high != high, (f.name, values, low, high)
        else:
            assert (low, high) == (min(values), max(values)), (f.name, values, low, high)
            assert type(low) is float and type(high) is float


def _same_samples(a: list[Any], b: list[Any]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        dx, dy = dataclasses.astuple(x), dataclasses.astuple(y)
        for vx, vy in zip(dx, dy):
            assert type(vx) is type(vy)
            assert vx == vy or (vx != vx and vy != vy), (x, y)  # NaN matches NaN


@pytest.mark.parametrize("how", ["rows", "columns", "compiled"])
def test_frame_batches_give_the_same_samples_and_health_as_messages(
        how: str, db: Any, rig_raw: dict[str, Any]) -> None:
    batches = _damaged(_sim_frames(db, rig_raw, 1.0))
    reference = DriverSet.from_config(None, db, rig_raw)
    columnar = DriverSet.from_config(None, db, rig_raw)
    ref_seen, col_seen = _record(reference), _record(columnar)
    for b in batches:
        for msg in b.messages():
            reference.on_message_received(msg)
    if how in ("rows", "compiled"):
        columnar.compiled_chunks = how == "compiled"
        for b in batches:
            columnar.on_frame_batch(b)
    else:  # numpy per id: batches of 50 ms, every batch above the threshold
        columnar.vector_min_frames = 1
        for k in range(0, len(batches), 10):
            part = batches[k: k + 10]
            columnar.on_frame_batch(FrameBatch(*(np.concatenate(c) for c in zip(*part))))
    assert sum(len(s) for s in ref_seen.values()) > 2000
    for name in reference.drivers:
        _same_samples(ref_seen[name], col_seen[name])
        assert reference[name].health.as_dict() == columnar[name].health.as_dict(), name
    assert reference.health == columnar.health
    assert columnar.accounted() == columnar.health.received
    if how == "compiled":  # the compiled loop took nearly all, and handed the trouble back
        chunks = columnar._chunks
        assert chunks is not None and chunks.frames_compiled > 0.9 * columnar.health.received
        assert 5 <= chunks.handed_back <= 40
    else:
        assert columnar._chunks is None
    dyn = ref_seen["dynamometer"]
    assert any(math.isnan(s.fx_N) for s in dyn) and reference["dynamometer"].health.lost
    assert reference["top_encoder"].health.lost and reference["dynamometer"].health.duplicates
    assert reference["motor"].health.wrong_length + sum(
        d.health.wrong_length for d in reference) >= 1


def _session_recording(path: Any, rig_config: Any, how: str) -> dict[str, Any]:
    from rig.recording.writer import record_session
    from rig.session.core import Session

    with Session("sim", config=rig_config, seed=7) as s:
        if how == "bus":  # the per-frame path: the frames go over the virtual bus
            s.sim.column_sink = None
        elif how.startswith("columns"):  # every 5 ms chunk decoded with numpy, samples as batches
            s.drivers.vector_min_frames = 1
        # "...-process": written by the writer process (rig run's), not the writer thread
        recorder = record_session(s, path, process=how.endswith("-process"))
        s.motor.enable()
        s.motor.set_speed_rpm(20.0)
        s.sleep(1.5)
        health = s.drivers.report(s.now())
        s.close()
    recorder.close()
    return health


def test_the_columnar_session_records_what_the_bus_path_records(tmp_path: Any,
                                                                 rig_config: Any) -> None:
    from rig.recording.reader import open_recording

    hows = ("rows", "columns", "rows-process", "columns-process")
    health = {how: _session_recording(tmp_path / f"{how}.mcap", rig_config, how)
              for how in ("bus", *hows)}
    assert all(health[how] == health["bus"] for how in hows)
    for how in hows:
        with open_recording(tmp_path / "bus.mcap") as bus, \
                open_recording(tmp_path / f"{how}.mcap") as col:
            a, b = bus.frame_array(), col.frame_array()
            assert len(a) > 5000 and a.tobytes() == b.tobytes()  # the same raw records
            assert bus.device_topics() == col.device_topics()
            for topic in bus.device_topics():  # log times on each file's own anchored clock
                assert [(t - bus.log_time_offset_ns(), m) for t, m in bus.messages(topic)] == \
                    [(t - col.log_time_offset_ns(), m) for t, m in col.messages(topic)], \
                    (how, topic)


# ------------------------------------------------------------ the compiled chunk decoder
_STREAM: dict[str, list[FrameBatch]] = {}


def _stream(db: Any, rig_raw: dict[str, Any]) -> list[FrameBatch]:
    if "frames" not in _STREAM:
        _STREAM["frames"] = _sim_frames(db, rig_raw, 1.0)
    return _STREAM["frames"]


def _mutated(batches: list[FrameBatch], edits: list[tuple[int, int, int, int]],
             ids: list[int], codec: Codec) -> list[FrameBatch]:
    """``batches`` with ``edits`` (chunk, operation, id, value) applied (each to the first
    frame of that id in the chunk)."""
    out = [FrameBatch(b.timestamp.copy(), b.arbitration_id.copy(), b.dlc.copy(), b.data.copy())
           for b in batches]
    for chunk, op, frame, value in edits:
        b = out[chunk % len(out)]
        n = len(b)
        if n == 0:
            continue
        same = np.flatnonzero(b.arbitration_id == ids[frame % len(ids)])
        j = int(same[0]) if same.size else frame % n  # a frame of the chosen id
        if op == 0:  # lose a frame
            out[chunk % len(out)] = b.take(np.array([k for k in range(n) if k != j], dtype=int))
        elif op == 1:  # a frame twice
            out[chunk % len(out)] = b.take(np.insert(np.arange(n), j, j))
        elif op == 2:  # two frames swapped (out of order)
            order = np.arange(n)
            order[j], order[(j + 1) % n] = order[(j + 1) % n], order[j]
            out[chunk % len(out)] = b.take(order)
        elif op == 3:  # one signal: a status, a counter, a saturation bit, a value
            message = codec.for_frame(int(b.arbitration_id[j]))
            layouts = [x for x in (message.signals.values() if message else ())
                       if not x.big_endian]
            if layouts:
                sig = layouts[value % len(layouts)]
                raw = (0, 1, 2, 3, 4, 5, 15, sig.raw_max, sig.raw_min, value)[value // 7 % 10]
                word = int.from_bytes(bytes(b.data[j]), "little")
                word &= ~(sig.mask << sig.shift)
                word |= (raw & sig.mask) << sig.shift
                b.data[j] = np.frombuffer(word.to_bytes(8, "little"), dtype=np.uint8)
        elif op == 4:  # a wrong length
            b.dlc[j] = value % 9
        elif op == 5:  # another id (known or not)
            b.arbitration_id[j] = ids[value % len(ids)]
        else:  # a receive-time jump (a silence of the node)
            b.timestamp[j:] += (value % 2000) * 1e-3
            for later in out[chunk % len(out) + 1:]:
                later.timestamp[:] += (value % 2000) * 1e-3
    return out


def _compiled_against_messages(db: Any, rig_raw: dict[str, Any],
                               batches: list[FrameBatch]) -> tuple[DriverSet, DriverSet]:
    """``batches`` through the compiled decoder and, as ``can.Message`` objects one at a time,
    through a second set: the same samples (bit for bit) and counts, or the test fails."""
    reference = DriverSet.from_config(None, db, rig_raw)
    compiled = DriverSet.from_config(None, db, rig_raw)
    ref_seen, comp_seen = _record(reference), _record(compiled)
    for b in batches:
        for msg in b.messages():
            reference.on_message_received(msg)
        compiled.on_frame_batch(b)
    compiled.close()
    for name in reference.drivers:
        _same_samples(ref_seen[name], comp_seen[name])
        assert reference[name].health.as_dict() == compiled[name].health.as_dict(), name
    assert reference.health == compiled.health
    return reference, compiled


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.integers(0, 199), st.integers(0, 6), st.integers(0, 20),
                                st.integers(0, 4000)), max_size=12))
def test_the_compiled_chunk_decoder_is_the_per_frame_path(edits: list[tuple[int, int, int, int]],
                                                          db: Any,
                                                          rig_raw: dict[str, Any]) -> None:
    """Adversarial: a simulated stream with random losses, repeats, reorderings, corrupted
    bytes (statuses, counters, saturation bits, values out of range), wrong lengths, foreign
    ids and silences, through the compiled decoder (one call per 5 ms chunk) and as
    ``can.Message`` objects one at a time: the same samples, bit for bit, and the same counts."""
    ids = sorted({int(i) for b in _stream(db, rig_raw) for i in b.arbitration_id}) + [0x555, 0x7FF]
    batches = _mutated(_stream(db, rig_raw), edits, ids, Codec(db))
    reference, compiled = _compiled_against_messages(db, rig_raw, batches)
    for name in reference.drivers:
        assert reference[name].last_rx_s == compiled[name].last_rx_s, name
        assert reference[name].node_state == compiled[name].node_state, name
        latest = [reference[name].latest, compiled[name].latest]
        assert (latest[0] is None) == (latest[1] is None), name
        if latest[0] is not None:
            _same_samples(latest[:1], latest[1:])
    assert reference.health == compiled.health
    chunks = compiled._chunks
    assert chunks is not None and chunks.frames_compiled > 0.5 * compiled.health.received


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(per_frame=st.lists(st.booleans(), min_size=1, max_size=200),
       edits=st.lists(st.tuples(st.integers(0, 199), st.integers(0, 6), st.integers(0, 20),
                                st.integers(0, 4000)), max_size=6))
def test_frames_one_at_a_time_between_compiled_chunks_see_the_state_the_chunks_left(
        per_frame: list[bool], edits: list[tuple[int, int, int, int]], db: Any,
        rig_raw: dict[str, Any]) -> None:
    """An accelerated session hands a chunk's frames over as a batch (compiled decoder) and
    fault-mode or late frames one at a time, as ``can.Message`` objects, through the listener
    bound once per drain: chunk ``k`` goes one way or the other as ``per_frame`` says (cycled).
    Sample clocks, counters and pending halves pass between the compiled loop and the per-frame
    path in both directions: the same samples, bit for bit, and counts as all of it per frame."""
    ids = sorted({int(i) for b in _stream(db, rig_raw) for i in b.arbitration_id}) + [0x555]
    batches = _mutated(_stream(db, rig_raw), edits, ids, Codec(db))
    reference = DriverSet.from_config(None, db, rig_raw)
    mixed = DriverSet.from_config(None, db, rig_raw)
    ref_seen, mixed_seen = _record(reference), _record(mixed)
    for k, b in enumerate(batches):
        messages = b.messages()
        for msg in messages:
            reference.on_message_received(msg)
        if per_frame[k % len(per_frame)]:
            handle = mixed.on_message_received  # (bound once, as the clock's drain does)
            for msg in messages:
                handle(msg)
        else:
            mixed.on_frame_batch(b)
    for name in reference.drivers:
        _same_samples(ref_seen[name], mixed_seen[name])
        assert reference[name].health.as_dict() == mixed[name].health.as_dict(), name
        assert reference[name].last_rx_s == mixed[name].last_rx_s, name
    assert reference.health == mixed.health
    if not all(per_frame):
        chunks = mixed._chunks
        assert chunks is not None and chunks.frames_compiled > 0
    mixed.close()


@pytest.mark.parametrize("ranges", ["rig", "narrowed"])
def test_every_signal_at_its_telling_values_through_the_compiled_decoder(
        ranges: str, db: Any, rig_raw: dict[str, Any]) -> None:
    """Systematic: every signal of every frame the simulated rig sends set, in one chunk each,
    to 0, 1, 3 (SATURATED), 5 (an undefined status), its smallest and largest raw value and
    7/8 and 1/2 of them (over a force limit but under the amplifier's range): compiled and
    per-message agree on every sample and count. "narrowed": the rig's DBC with narrower
    ranges than the bits hold for the LVDT and eddy voltages (the DBC range check)."""
    if ranges == "narrowed":
        from rig.config.paths import DEFAULT_DBC

        text = Path(DEFAULT_DBC).read_text()
        for wide, narrow in (("[0|16.777215]", "[0|12]"), ("[-16.384|16.3835]", "[-10|10]")):
            assert wide in text
            text = text.replace(wide, narrow)
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    codec = Codec(db)
    stream = _stream(db, rig_raw)
    ids = sorted({int(i) for b in stream for i in b.arbitration_id})
    cases = [(fid, k, raw) for fid in ids
             for k, sig in enumerate(codec.for_frame(fid).signals.values())  # type: ignore[union-attr]
             for raw in (0, 1, 3, 5, sig.raw_min, sig.raw_max, sig.raw_min * 7 // 8,
                         sig.raw_max * 7 // 8, sig.raw_min // 2, sig.raw_max // 2)]
    assert len(cases) > 300
    flagged = applied = 0
    for start in range(0, len(cases), 80):  # one case every other chunk (the next one clean)
        edits = []
        for n, (fid, k, raw) in enumerate(cases[start:start + 80]):
            message = codec.for_frame(fid)
            assert message is not None
            edits.append((20 + 2 * n, fid, list(message.signals.values())[k], raw))
        batches = [FrameBatch(b.timestamp.copy(), b.arbitration_id.copy(), b.dlc.copy(),
                              b.data.copy()) for b in stream]
        for chunk, fid, sig, raw in edits:
            b = batches[chunk]
            rows = np.flatnonzero(b.arbitration_id == fid)
            if not rows.size:  # a 100 Hz frame: in the next chunk
                b = batches[chunk + 1]
                rows = np.flatnonzero(b.arbitration_id == fid)
            if not rows.size:  # a heartbeat (10 Hz): its cases are left to the property test
                continue
            applied += 1
            j = int(rows[0])
            word = int.from_bytes(bytes(b.data[j]), "little")
            word = (word & ~(sig.mask << sig.shift)) | ((raw & sig.mask) << sig.shift)
            b.data[j] = np.frombuffer(word.to_bytes(8, "little"), dtype=np.uint8)
        reference, _ = _compiled_against_messages(db, rig_raw, batches)
        flagged += sum(d.health.out_of_range for d in reference)
    assert flagged > 10  # the edits did reach the range checks
    assert applied > 0.7 * len(cases)


@pytest.mark.parametrize("how", ["rows", "columns", "compiled"])
def test_a_closed_driver_set_publishes_nothing_on_any_path(how: str, db: Any,
                                                            rig_raw: dict[str, Any]) -> None:
    stream = _stream(db, rig_raw)
    drivers = DriverSet.from_config(None, db, rig_raw)
    seen = _record(drivers)
    drivers.compiled_chunks = how == "compiled"
    drivers.vector_min_frames = 1 if how == "columns" else 256
    for b in stream[:20]:
        drivers.on_frame_batch(b)
    before = {name: len(s) for name, s in seen.items()}
    assert sum(before.values()) > 100
    drivers.close()
    for b in stream[20:40]:
        drivers.on_frame_batch(b)
    assert {name: len(s) for name, s in seen.items()} == before


def test_a_failing_compiled_decoder_leaves_every_frame_to_the_per_frame_path(
        db: Any, rig_raw: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    """If the compiled loop cannot run (here: its kernel raises, as a numba that fails to
    load would), the chunk and all later ones go per frame: nothing lost, nothing twice."""
    from drivers import _chunk_kernel

    stream = _stream(db, rig_raw)
    reference = DriverSet.from_config(None, db, rig_raw)
    broken = DriverSet.from_config(None, db, rig_raw)
    ref_seen, broken_seen = _record(reference), _record(broken)
    for b in stream[:30]:  # the compiled path works for a while
        reference.on_frame_batch(b)
        broken.on_frame_batch(b)

    def fail(*args: Any) -> int:
        raise RuntimeError("no compiled loop")

    monkeypatch.setattr(_chunk_kernel, "decode_chunk", fail)
    for b in stream[30:60]:
        for msg in b.messages():
            reference.on_message_received(msg)
        broken.on_frame_batch(b)
    assert not broken.compiled_chunks
    for name in reference.drivers:
        _same_samples(ref_seen[name], broken_seen[name])
        assert reference[name].health.as_dict() == broken[name].health.as_dict(), name


def test_the_compiled_extremes_are_numpys_with_nan_anywhere() -> None:
    """The compiled decoder's per-route extremes (what the suspenders' quick look reads):
    numpy's min and max of the rows written, NaN (both) when any of them is NaN, wherever it
    is; rows past a route's count are not looked at. 2,000 random tables."""
    from drivers import _chunk_kernel as kern

    rng = np.random.default_rng(5)
    for _ in range(2000):
        nr, nf, cap = int(rng.integers(1, 5)), kern.NF, int(rng.integers(1, 12))
        fout = rng.normal(0.0, 10.0, (nr, nf, cap))
        fout[rng.random(fout.shape) < 0.05] = math.nan
        cnt = np.zeros((nr, kern.NCNT))
        cnt[:, kern.C_ROWS] = rng.integers(0, cap + 1, nr)
        ext = np.full((nr, 2, nf), -7.0)
        kern.extremes(fout, cnt, ext)
        for r in range(nr):
            rows = int(cnt[r, kern.C_ROWS])
            if rows == 0:
                assert (ext[r] == -7.0).all()  # untouched
                continue
            part = fout[r, :, :rows]
            np.testing.assert_array_equal(ext[r, 0], part.min(axis=1))  # NaN propagates
            np.testing.assert_array_equal(ext[r, 1], part.max(axis=1))


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_one_sample_of_a_batch_of_rows_is_that_of_its_lists(data: Any) -> None:
    """``SampleBatch.sample(i)`` (what ``latest`` gives, from a generated builder per layout)
    is sample ``i`` of ``samples()`` and of the same batch made of columns: the same values,
    NaN and -0.0 included, and the same Python types (bool rows as bool)."""
    from drivers.batches import SampleBatch

    kinds = data.draw(st.lists(st.sampled_from("fib"), min_size=1, max_size=8), label="kinds")
    n = data.draw(st.integers(1, 5), label="n")
    n_f = sum(k == "f" for k in kinds)
    n_i = len(kinds) - n_f
    floats = np.array(data.draw(st.lists(st.lists(
        st.floats(allow_nan=True, allow_infinity=True), min_size=n, max_size=n),
        min_size=n_f, max_size=n_f), label="floats"), dtype=np.float64).reshape(n_f, n)
    ints = np.array(data.draw(st.lists(st.lists(
        st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n),
        min_size=n_i, max_size=n_i), label="ints"), dtype=np.int64).reshape(n_i, n)
    # rows in a drawn order (a layout need not take the rows in order)
    f_rows = data.draw(st.permutations(range(n_f)), label="f_rows")
    i_rows = data.draw(st.permutations(range(n_i)), label="i_rows")
    layout: dict[str, tuple[str, int]] = {}
    fi = ii = 0
    for j, kind in enumerate(kinds):
        if kind == "f":
            layout[f"c{j}"] = ("f", f_rows[fi])
            fi += 1
        else:
            layout[f"c{j}"] = (kind, i_rows[ii])
            ii += 1
    sample_type = dataclasses.make_dataclass("S", list(layout))
    rows = SampleBatch.from_rows(sample_type, floats, ints, layout)
    columns = SampleBatch(sample_type, {name: rows[name] for name in layout})
    i = data.draw(st.integers(-n, n - 1), label="i")
    want = SampleBatch.from_rows(sample_type, floats, ints, layout).samples()[i]
    _same_samples([rows.sample(i)], [want])
    _same_samples([columns.sample(i)], [want])
    for name, (src, _) in layout.items():
        value = getattr(rows.sample(i), name)
        assert type(value) is (float if src == "f" else int if src == "i" else bool)
