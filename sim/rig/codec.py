"""The simulated rig's own frame codec, built once from the cantools database.

cantools only *reads* the DBC here (layout, scaling, ranges) when the simulated rig starts;
the hot path never calls it. Each message becomes a :class:`MessageLayout`: per signal the
start bit, length, signedness, scale, offset and the raw range allowed by the DBC ``[min|max]``.
Little-endian integer signals only (that is all ``config/aberdeen.dbc`` uses); anything else is
rejected when the layout is built, so a DBC change cannot silently produce wrong frames.

Two encoders share these layouts: :meth:`MessageLayout.encode` (pure Python, one 64-bit word
and ``int.to_bytes``; for tests and rare frames) and the compiled plant kernel, which receives
the same numbers as arrays (:func:`layout_tables`) and packs every periodic frame itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.errors import ConfigError


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one signal sits in its frame and how its physical value maps to raw bits."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    raw_min: int  # smallest raw value allowed (DBC minimum, within the bits)
    raw_max: int

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def to_raw(self, value: float) -> int:
        """Physical value -> raw integer: rounded to the resolution, clamped to the DBC range."""
        raw = math.floor((value - self.offset) / self.scale + 0.5)
        return min(max(raw, self.raw_min), self.raw_max)

    def from_raw(self, raw: int) -> float:
        return raw * self.scale + self.offset


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One DBC message: id, length, cycle time and its signals by name."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    signals: Mapping[str, SignalLayout]

    def encode(self, values: Mapping[str, float]) -> bytes:
        """Pack physical values (missing signals are 0) into the frame's payload."""
        word = 0
        for name, sig in self.signals.items():
            raw = sig.to_raw(values.get(name, 0.0))
            word |= (raw & sig.mask) << sig.start
        return word.to_bytes(8, "little")[: self.length]

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Unpack a payload into physical values (the sim decodes only MOTOR_CMD this way)."""
        word = int.from_bytes(bytes(data[: self.length]).ljust(8, b"\0"), "little")
        out: dict[str, float] = {}
        for name, sig in self.signals.items():
            raw = (word >> sig.start) & sig.mask
            if sig.signed and raw >> (sig.length - 1):
                raw -= 1 << sig.length
            out[name] = sig.from_raw(raw)
        return out

    def decoder(self, names: Sequence[str]) -> Callable[[bytes | bytearray], list[float]]:
        """A decoder of the signals ``names`` (in that order) into physical values: the same
        numbers as :meth:`decode`, without building a dict (the sim's MOTOR_CMD receiver)."""
        fields = []
        for name in names:
            sig = self.signals[name]
            sign = 1 << (sig.length - 1) if sig.signed else 0
            fields.append((sig.start, sig.mask, sign, 1 << sig.length, sig.scale, sig.offset))
        length = self.length
        from_bytes = int.from_bytes

        def decode(data: bytes | bytearray) -> list[float]:
            word = from_bytes(bytes(data[:length]).ljust(8, b"\0"), "little")
            out = []
            for start, mask, sign, span, scale, offset in fields:
                raw = (word >> start) & mask
                if raw & sign:
                    raw -= span
                out.append(raw * scale + offset)
            return out

        return decode


def _signal_layout(message_name: str, signal: Any) -> SignalLayout:
    where = f"{message_name}.{signal.name}"
    if signal.byte_order != "little_endian":
        raise ConfigError("aberdeen.dbc", where, "a little-endian signal", signal.byte_order)
    if getattr(signal, "is_float", False):
        raise ConfigError("aberdeen.dbc", where, "an integer signal", "IEEE float")
    if signal.start + signal.length > 64:
        raise ConfigError("aberdeen.dbc", where, "a signal within 64 bits", signal.start + signal.length)
    scale = float(signal.scale)
    offset = float(signal.offset)
    bits_min = -(1 << (signal.length - 1)) if signal.is_signed else 0
    bits_max = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    raw_min, raw_max = bits_min, bits_max
    if signal.minimum is not None and signal.maximum is not None:
        a = (float(signal.minimum) - offset) / scale
        b = (float(signal.maximum) - offset) / scale
        raw_min = max(bits_min, math.ceil(min(a, b) - 1e-9))
        raw_max = min(bits_max, math.floor(max(a, b) + 1e-9))
    return SignalLayout(
        name=signal.name,
        start=int(signal.start),
        length=int(signal.length),
        signed=bool(signal.is_signed),
        scale=scale,
        offset=offset,
        raw_min=int(raw_min),
        raw_max=int(raw_max),
    )


def build_layouts(db: Any) -> dict[str, MessageLayout]:
    """Every message of a cantools database as a :class:`MessageLayout`, by message name."""
    layouts: dict[str, MessageLayout] = {}
    for message in db.messages:
        if message.is_extended_frame:
            raise ConfigError("aberdeen.dbc", message.name, "an 11-bit identifier", "extended id")
        if getattr(message, "is_multiplexed", lambda: False)():
            raise ConfigError("aberdeen.dbc", message.name, "a message without multiplexing", "multiplexed")
        cycle = message.cycle_time
        layouts[message.name] = MessageLayout(
            name=message.name,
            frame_id=int(message.frame_id),
            length=int(message.length),
            cycle_time_s=None if not cycle else cycle / 1000.0,
            signals={s.name: _signal_layout(message.name, s) for s in message.signals},
        )
    return layouts


# Columns of the float and integer layout tables handed to the kernel (one row per signal slot).
F_SCALE, F_OFFSET = 0, 1
I_START, I_LENGTH, I_RAWMIN, I_RAWMAX, I_PRESENT = 0, 1, 2, 3, 4


def layout_tables(
    layouts: Mapping[str, MessageLayout], bindings: Sequence[tuple[str, Sequence[str]]]
) -> tuple[np.ndarray, np.ndarray]:
    """Kernel tables for the messages and signal slots in ``bindings``.

    ``bindings`` lists ``(message name, [signal name per slot, ...])`` in the kernel's order.
    Returns ``(f, i)``: ``f[m, k] = (scale, offset)`` and
    ``i[m, k] = (start, length, raw_min, raw_max, present)``.
    """
    slots = max(len(names) for _, names in bindings)
    f = np.zeros((len(bindings), slots, 2), dtype=np.float64)
    i = np.zeros((len(bindings), slots, 5), dtype=np.int64)
    for m, (message_name, signal_names) in enumerate(bindings):
        if message_name not in layouts:
            raise ConfigError("aberdeen.dbc", message_name, "a message the simulated rig sends", "missing")
        layout = layouts[message_name]
        for k, signal_name in enumerate(signal_names):
            if signal_name not in layout.signals:
                raise ConfigError(
                    "aberdeen.dbc", f"{message_name}.{signal_name}", "a signal of this message", "missing"
                )
            sig = layout.signals[signal_name]
            f[m, k] = (sig.scale, sig.offset)
            i[m, k] = (sig.start, sig.length, sig.raw_min, sig.raw_max, 1)
    return f, i


def value_table(db: Any, message: str, signal: str) -> dict[int, str]:
    """The DBC's ``VAL_`` table of ``message.signal`` as ``{code: name}`` (the one source of
    state, status and fault names)."""
    choices = db.get_message_by_name(message).get_signal_by_name(signal).choices or {}
    return {int(code): str(name) for code, name in choices.items()}
