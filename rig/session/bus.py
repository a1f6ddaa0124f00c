"""Opening a CAN bus from one spec string: ``virtual:NAME``, ``socketcan:vcan0``, ``INTERFACE:CHANNEL``.

``sim`` (the in-process simulated rig) is not a bus of its own: :mod:`rig.session.core` handles it.
Buses are always opened with ``ignore_config=True`` so a stray python-can config file on a lab
PC changes nothing. Any failure is a :class:`rig.errors.BusError` with one line naming the
spec and the cause.
"""

from __future__ import annotations

import errno as errno_names
import os
from dataclasses import dataclass
from typing import Any

import can

from rig.errors import BusError

SIM_SPEC = "sim"


@dataclass(frozen=True, slots=True)
class BusSpec:
    """A parsed bus spec."""

    interface: str
    channel: str

    def __str__(self) -> str:
        return f"{self.interface}:{self.channel}"


def parse_bus_spec(spec: str) -> BusSpec:
    """``INTERFACE:CHANNEL`` -> BusSpec (``sim`` is rejected here: it is a session, not a bus)."""
    if not isinstance(spec, str) or not spec.strip():
        raise BusError(f"bus spec {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")
    spec = spec.strip()
    if spec == SIM_SPEC:
        raise BusError("bus spec 'sim': the simulated rig is opened by rig.session.core.Session")
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise BusError(f"bus spec {spec!r}: expected INTERFACE:CHANNEL "
                       "(virtual:NAME, socketcan:vcan0, ...) or 'sim'")
    if interface not in can.VALID_INTERFACES:
        raise BusError(f"bus spec {spec!r}: unknown interface {interface!r} "
                       f"(python-can knows {', '.join(sorted(can.VALID_INTERFACES))})")
    return BusSpec(interface, channel)


def _cause(err: BaseException) -> str:
    """One line describing why opening failed (errno name and text when there is one)."""
    code = getattr(err, "errno", None)
    if code is None:
        code = getattr(err, "error_code", None)
    lines = str(err).strip().splitlines()
    text = getattr(err, "strerror", None) or (lines[0] if lines else type(err).__name__)
    if isinstance(code, int):
        name = errno_names.errorcode.get(code, "")
        hint = ""
        if code == errno_names.EAFNOSUPPORT:
            hint = " (this kernel has no SocketCAN: use a lab PC, or the QEMU guest of make test-vcan)"
        elif code == errno_names.ENODEV:
            hint = " (no such CAN interface: e.g. ip link add dev vcan0 type vcan && ip link set up vcan0)"
        return f"errno {code} {name}: {text or os.strerror(code)}{hint}"
    return f"{type(err).__name__}: {text}"


def open_bus(spec: str, **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec``. Extra keyword arguments go to ``can.Bus``."""
    parsed = parse_bus_spec(spec)
    options: dict[str, Any] = {"interface": parsed.interface, "channel": parsed.channel,
                               "ignore_config": True}
    options.update(kwargs)
    try:
        return can.Bus(**options)
    except Exception as err:  # python-can raises OSError, CanError, ImportError, ValueError...
        raise BusError(f"cannot open bus {spec!r}: {_cause(err)}") from err
