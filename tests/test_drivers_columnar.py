"""The columnar path: batch decoders against cantools, and the drivers fed frame batches
(row by row, and numpy per id) against the same frames fed one ``can.Message`` at a time."""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Any

import can
import cantools
import numpy as np
import pytest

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
    seen: dict[str, list[Any]] = {name: [] for name in drivers.drivers}
    for name, driver in drivers.drivers.items():
        driver.subscribe(seen[name].append,
                         on_batch=lambda batch, out=seen[name]: out.extend(batch.samples()))
    return seen


def _same_samples(a: list[Any], b: list[Any]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        dx, dy = dataclasses.astuple(x), dataclasses.astuple(y)
        for vx, vy in zip(dx, dy):
            assert type(vx) is type(vy)
            assert vx == vy or (vx != vx and vy != vy), (x, y)  # NaN matches NaN


@pytest.mark.parametrize("how", ["rows", "columns"])
def test_frame_batches_give_the_same_samples_and_health_as_messages(
        how: str, db: Any, rig_raw: dict[str, Any]) -> None:
    batches = _damaged(_sim_frames(db, rig_raw, 1.0))
    reference = DriverSet.from_config(None, db, rig_raw)
    columnar = DriverSet.from_config(None, db, rig_raw)
    ref_seen, col_seen = _record(reference), _record(columnar)
    for b in batches:
        for msg in b.messages():
            reference.on_message_received(msg)
    if how == "rows":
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
