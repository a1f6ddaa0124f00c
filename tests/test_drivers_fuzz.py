"""Fuzz: random frames through the driver stack. Nothing escapes; every frame is accounted."""

from __future__ import annotations

import random
import time
import uuid
from collections import Counter

import can
import pytest

from drivers import DriverSet

N_FRAMES = 120_000


def random_frames(db, n: int, seed: int):
    """Random frames plus the category each must land in (computed independently)."""
    rng = random.Random(seed)
    ours = {m.frame_id: m.length for m in db.messages}
    our_ids = sorted(ours)
    t = 0.0
    frames, expected = [], []
    for _ in range(n):
        t += rng.choice((0.0, 1e-6, 1e-4, 1e-3, 0.5, -0.01))  # bursts, gaps, time going back
        r = rng.random()
        if r < 0.04:
            frames.append(can.Message(is_error_frame=True, timestamp=t,
                                      arbitration_id=rng.getrandbits(11)))
            expected.append("error_frames")
            continue
        if r < 0.08:
            frames.append(can.Message(is_remote_frame=True, is_extended_id=False,
                                      arbitration_id=rng.choice(our_ids), dlc=rng.randint(0, 8),
                                      timestamp=t))
            expected.append("remote_frames")
            continue
        extended = r < 0.15
        if extended:
            frame_id = rng.choice(our_ids) if rng.random() < 0.5 else rng.getrandbits(29)
        elif r < 0.40:
            frame_id = rng.getrandbits(11)
        else:
            frame_id = rng.choice(our_ids)
        if frame_id in ours and not extended and rng.random() < 0.8:
            length = ours[frame_id]
        else:
            length = rng.randint(0, 8)
        data = bytes(rng.getrandbits(8) for _ in range(length))
        frames.append(can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data,
                                  timestamp=t))
        if extended or frame_id not in ours:
            expected.append("unknown")
        elif length != ours[frame_id]:
            expected.append("wrong_length")
        else:
            expected.append("decoded")
    return frames, Counter(expected)


def categories(drivers: DriverSet) -> Counter:
    got = Counter()
    got["unknown"] = drivers.health.unknown
    got["error_frames"] = drivers.health.error_frames
    got["remote_frames"] = drivers.health.remote_frames
    for d in drivers:
        h = d.health
        got["unknown"] += h.unknown
        got["error_frames"] += h.error_frames
        got["remote_frames"] += h.remote_frames
        got["wrong_length"] += h.wrong_length
        got["decoded"] += h.frames + h.heartbeats + h.commands_seen
        got["decode_errors"] += h.decode_errors
    return +got


def test_fuzz_driverset_accounts_for_every_frame(db, rig_raw):
    frames, expected = random_frames(db, N_FRAMES, seed=20261214)
    drivers = DriverSet.from_config(None, db, rig_raw)
    samples = Counter()
    for driver in drivers:
        driver.subscribe(lambda s, name=driver.name: samples.update([name]))
    for msg in frames:
        drivers.on_message_received(msg)  # must never raise
    assert drivers.health.received == len(frames) == N_FRAMES
    assert drivers.accounted() == N_FRAMES
    assert categories(drivers) == expected
    # random payloads: counters jump, values fly out of range, statuses are garbage
    assert sum(d.health.lost for d in drivers) > 0
    assert sum(d.health.out_of_range for d in drivers) > 0
    assert sum(d.health.duplicates for d in drivers) > 0
    assert sum(samples.values()) > 0
    for driver in drivers:
        driver.is_stale(frames[-1].timestamp)
    drivers.close()


def test_fuzz_through_a_notifier_on_a_virtual_bus(db, rig_raw):
    frames, expected = random_frames(db, 5_000, seed=7)
    channel = f"fuzz-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, ignore_config=True,
                 preserve_timestamps=True) as tx, \
            can.Bus(interface="virtual", channel=channel, ignore_config=True) as rx:
        drivers = DriverSet.from_config(rx, db, rig_raw)
        notifier = can.Notifier(rx, [drivers], timeout=0.01)
        try:
            for msg in frames:
                tx.send(msg)
            deadline = time.monotonic() + 20.0
            while drivers.health.received < len(frames) and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            notifier.stop()
        assert notifier.exception is None
    assert drivers.health.received == drivers.accounted() == len(frames)
    assert categories(drivers) == expected


@pytest.mark.parametrize("seed", range(3))
def test_fuzz_standalone_drivers(db, rig_raw, seed):
    """A driver registered on its own (no DriverSet) also accounts for every frame."""
    frames, _ = random_frames(db, 10_000, seed=seed)
    for driver in DriverSet.from_config(None, db, rig_raw):
        for msg in frames:
            driver.on_message_received(msg)
        assert driver.health.received == len(frames)
