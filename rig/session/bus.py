"""Opening a CAN bus from one spec string: ``virtual:NAME``, ``socketcan:vcan0``, ``INTERFACE:CHANNEL``.

A spec may carry python-can options after a ``?``: ``pcan:PCAN_USBBUS1?bitrate=500000``,
``slcan:/dev/ttyACM0?tty_baudrate=115200``, ``socketcan:can0?fd=true`` (values are read as
int, float or true/false where they look like one). The rig config's ``bus.bitrate_bps`` reaches
every interface that takes a ``bitrate`` (PCAN, Kvaser, Vector, slcan, gs_usb, ...); SocketCAN
takes none: its bitrate is set with ``ip link set can0 type can bitrate 1000000``. Precedence:
the spec's options, then the config's ``bus.options``, then the config's bitrate.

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


#: interfaces whose bitrate is not set through python-can (the OS or nothing sets it)
NO_BITRATE_INTERFACES = frozenset({"socketcan", "virtual", "udp_multicast", "socketcand"})


@dataclass(frozen=True, slots=True)
class BusSpec:
    """A parsed bus spec."""

    interface: str
    channel: str
    options: tuple[tuple[str, Any], ...] = ()

    def __str__(self) -> str:
        if not self.options:
            return f"{self.interface}:{self.channel}"
        return f"{self.interface}:{self.channel}?" + "&".join(
            f"{k}={_option_text(v)}" for k, v in self.options)


def _option_text(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def _option_value(text: str) -> Any:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _parse_options(spec: str, text: str) -> tuple[tuple[str, Any], ...]:
    out = []
    for item in text.split("&"):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not key.strip().isidentifier():
            raise BusError(f"bus spec {spec!r}: option {item!r}: expected KEY=VALUE "
                           "(e.g. bitrate=500000)")
        out.append((key.strip(), _option_value(value.strip())))
    return tuple(out)


def parse_bus_spec(spec: str) -> BusSpec:
    """``INTERFACE:CHANNEL`` -> BusSpec (``sim`` is rejected here: it is a session, not a bus)."""
    if not isinstance(spec, str) or not spec.strip():
        raise BusError(f"bus spec {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")
    spec = spec.strip()
    if spec == SIM_SPEC:
        raise BusError("bus spec 'sim': the simulated rig is opened by rig.session.core.Session")
    head, qmark, option_text = spec.partition("?")
    interface, sep, channel = head.partition(":")
    options = _parse_options(spec, option_text) if qmark else ()
    if not sep or not interface or not channel:
        raise BusError(f"bus spec {spec!r}: expected INTERFACE:CHANNEL "
                       "(virtual:NAME, socketcan:vcan0, ...) or 'sim'")
    if interface not in can.VALID_INTERFACES:
        raise BusError(f"bus spec {spec!r}: unknown interface {interface!r} "
                       f"(python-can knows {', '.join(sorted(can.VALID_INTERFACES))})")
    return BusSpec(interface, channel, options)


def bus_options(spec: str | BusSpec, bitrate_bps: int | None = None,
                options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The keyword arguments ``can.Bus`` gets for ``spec`` (see the module docstring)."""
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    out: dict[str, Any] = {}
    if bitrate_bps is not None and parsed.interface not in NO_BITRATE_INTERFACES:
        out["bitrate"] = int(bitrate_bps)
    out.update(options or {})
    out.update(dict(parsed.options))
    out.update(interface=parsed.interface, channel=parsed.channel, ignore_config=True)
    return out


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


def open_bus(spec: str, *, bitrate_bps: int | None = None,
             options: dict[str, Any] | None = None, **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec`` with :func:`bus_options`; extra keyword arguments go to
    ``can.Bus`` as well (they win over the rest)."""
    options = {**bus_options(spec, bitrate_bps, options), **kwargs}
    try:
        return can.Bus(**options)
    except Exception as err:  # python-can raises OSError, CanError, ImportError, ValueError...
        raise BusError(f"cannot open bus {spec!r}: {_cause(err)}") from err
