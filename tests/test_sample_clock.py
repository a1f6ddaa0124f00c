"""One sample clock: the analysis times samples by the drivers' algorithm
(``drivers.sample_clock.SampleClock``), across lost frames, silences longer than a counter wrap,
repeated and out-of-order counters. Judged against the drivers decoding the same frames."""

from __future__ import annotations

import uuid

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import DriverSet
from drivers.sample_clock import SampleClock
from rig.analysis.frames import FrameCollector, frames_to_channels

PERIOD = 0.001


def _per_frame(counters, rx):
    clock = SampleClock(PERIOD)
    out = [(i, clock.update(int(c), float(r))) for i, (c, r) in enumerate(zip(counters, rx))]
    return [(i, t[0]) for i, t in out if t is not None]


@st.composite
def _frame_streams(draw):
    """Counters and receive times of a 1 kHz device with losses, silences, repeats, late frames."""
    n = draw(st.integers(1, 400))
    k, t = draw(st.integers(0, 255)), draw(st.floats(0.0, 100.0))
    counters, rx = [], []
    for _ in range(n):
        event = draw(st.sampled_from(["next"] * 8 + ["lost", "silence", "repeat", "late"]))
        if event == "lost":
            gap = draw(st.integers(2, 200))
        elif event == "silence":
            gap = draw(st.integers(257, 3000))
        elif event == "repeat" and counters:
            counters.append(counters[-1])
            rx.append(rx[-1] + draw(st.floats(0.0, 2e-4)))
            continue
        elif event == "late" and counters:
            counters.append((counters[-1] - draw(st.integers(1, 5))) % 256)
            rx.append(rx[-1] + 1e-5)
            continue
        else:
            gap = 1
        k += gap
        t += gap * PERIOD + draw(st.floats(-3e-4, 3e-4))
        counters.append(k % 256)
        rx.append(t)
    return np.array(counters), np.array(rx)


@settings(max_examples=300, deadline=None)
@given(_frame_streams())
def test_the_batch_clock_is_the_per_frame_clock(stream):
    counters, rx = stream
    expected = _per_frame(counters, rx)
    times, kept = SampleClock(PERIOD).update_many(counters, rx)
    assert np.flatnonzero(kept).tolist() == [i for i, _ in expected]
    assert times.tolist() == [t for _, t in expected]  # the same floats, not approximately


def test_a_batch_continues_where_the_last_left_off():
    counters = np.arange(1000) % 256
    rx = 5.0 + np.arange(1000) * PERIOD
    whole = SampleClock(PERIOD).update_many(counters, rx)[0]
    clock = SampleClock(PERIOD)
    parts = np.concatenate([clock.update_many(counters[:300], rx[:300])[0],
                            clock.update_many(counters[300:], rx[300:])[0]])
    assert parts.tolist() == whole.tolist()


def test_a_silence_of_900_frames_is_900_ms_for_drivers_and_analysis(db, rig_raw):
    """The reviewer's case: 800+ frames lost at 1 kHz. The drivers and the analysis both
    say the samples after the silence are 0.9 s later, not 0.9 s mod 256 frames."""
    msg_def = db.get_message_by_name("DYN_FZMZ")
    ks = list(range(100)) + list(range(1000, 1100))       # 900 frames silent
    frames = []
    for k in ks:
        data = msg_def.encode({"Dyn_FzCharge": -3000.0, "Dyn_MzCharge": -1500.0,
                               "Dyn_FzMz_Status": 0, "Dyn_FzMzSat": 0,
                               "Dyn_FzMz_Counter": k % 256}, strict=False)
        frames.append(can.Message(arbitration_id=msg_def.frame_id, data=data,
                                  timestamp=20.0 + k * PERIOD + 2e-5, is_extended_id=False))
    # drivers
    channel = f"clock-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        drivers = DriverSet.from_config(bus, db, rig_raw)
        got = []
        drivers["dynamometer"].subscribe(got.append)
        for m in frames:
            drivers.on_message_received(m)
    finally:
        bus.shutdown()
    driver_t = np.array([s.t_s for s in got])
    # analysis
    collector = FrameCollector()
    for m in frames:
        collector.add(m)
    ch = frames_to_channels(collector.arrays(), db, rig_raw)
    assert ch.dyn_t_s.size == driver_t.size == 200
    np.testing.assert_array_equal(ch.dyn_t_s, driver_t)
    assert ch.dyn_t_s[100] - ch.dyn_t_s[99] == pytest.approx(0.901, abs=1e-9)
