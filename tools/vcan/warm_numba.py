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
    with can.Bus(interface="virtual", channel=f"warm-{os.getpid()}", ignore_config=True) as bus:
        sim = SimulatedRig(bus, db, config.raw, load_plant_config(), seed=0)
        sim.set_disk_stack(1)
        sim.advance(0.05)
        sim.close()
    print(f"warm_numba: simulated rig kernel ready in {time.monotonic() - start:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
