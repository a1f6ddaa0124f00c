#!/usr/bin/env python3
"""Fill numba's on-disk cache on the host before the QEMU guest runs the socketcan tests.

Run it with the same ``NUMBA_CPU_NAME`` the guest gets (``make test-vcan`` uses ``generic``,
which makes the cache portable between the host CPU and QEMU's emulated one). Inside the TCG
guest a cache miss costs minutes of LLVM compilation; with the cache it is a file read.
"""

from __future__ import annotations

import os
import sys
import time

import can


def main() -> int:
    if os.environ.get("NUMBA_CPU_NAME") != "generic":
        print("warm_numba: set NUMBA_CPU_NAME=generic (the guest uses it)", file=sys.stderr)
        return 2
    from rig.config.rig import load_rig_config
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    start = time.monotonic()
    config = load_rig_config()
    db = config.load_dbc()
    from drivers import DriverSet, FrameBatch

    chunks: list[tuple[object, ...]] = []
    with can.Bus(interface="virtual", channel=f"warm-{os.getpid()}", ignore_config=True) as bus:
        sim = SimulatedRig(bus, db, config.raw, load_plant_config(), seed=0)
        sim.set_disk_stack(1)
        sim.column_sink = chunks.append  # the frames as the accelerated session gets them
        sim.advance(0.05)
        sim.close()
    drivers = DriverSet.from_config(None, db, config.raw)
    for chunk in chunks:  # the compiled chunk decoder (drivers.chunks)
        drivers.on_frame_batch(FrameBatch(*chunk))
    drivers.close()
    print(f"warm_numba: simulated rig kernel and chunk decoder ready in "
          f"{time.monotonic() - start:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
