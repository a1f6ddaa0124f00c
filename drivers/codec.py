"""A precompiled CAN codec built once from a cantools database.

cantools is used to *read* the DBC (layout, scaling, ranges); the hot path never calls it.
For each message, :meth:`MessageCodec.decoder` generates a small Python function with the
layout inlined: one ``int.from_bytes`` of the payload, then per signal a shift, a mask, a sign
extension and the scale/offset, returning a tuple in the order the caller asked for. A
trailing boolean says whether any value fell outside the DBC ``[min|max]`` of its signal
(checked only for signals whose DBC range is narrower than what their bits can hold).

:meth:`MessageCodec.batch_decoder` is the columnar twin: it decodes a whole batch of payloads
(an ``(n, 8)`` uint8 array, zero-padded) with numpy, one array per signal, the same numbers
as the per-frame decoder (both are checked against cantools by the tests).

Supported: integer signals, little- and big-endian, signed or unsigned, any scale/offset.
Not supported (rejected when the codec is built): IEEE float signals, multiplexed messages.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from drivers.errors import DriverError


class CodecError(DriverError, ValueError):
    """The database has a message the precompiled codec cannot handle, or a value is unencodable."""


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one signal sits in its message and how raw bits map to the physical value."""

    name: str
    big_endian: bool
    shift: int  # bit position of the LSB in the payload read as one integer (byte order above)
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    @property
    def is_integer(self) -> bool:
        """True if the physical value equals the raw integer (scale 1, offset 0)."""
        return self.scale == 1 and self.offset == 0

    def physical_bounds(self) -> tuple[float, float]:
        """The physical values of the smallest and largest raw value."""
        a = self.raw_min * self.scale + self.offset
        b = self.raw_max * self.scale + self.offset
        return (min(a, b), max(a, b))

    def needs_range_check(self) -> bool:
        """True if the DBC range is narrower than what the signal's bits can represent."""
        low, high = self.physical_bounds()
        tol = abs(self.scale) * 0.5
        return (self.minimum is not None and self.minimum > low + tol) or (
            self.maximum is not None and self.maximum < high - tol
        )


def _layout(signal: Any, message_length: int) -> SignalLayout:
    if getattr(signal, "is_float", False):
        raise CodecError(f"signal {signal.name}: IEEE float signals are not supported")
    big = signal.byte_order == "big_endian"
    if big:
        # DBC (Motorola) start bit: the MSB, numbered byte * 8 + bit-in-byte (7 = MSB of the
        # byte). Read the payload big-endian: byte b, bit i sits at 8 * (L - 1 - b) + i.
        msb = 8 * (message_length - 1 - signal.start // 8) + signal.start % 8
        shift = msb - signal.length + 1
    else:
        shift = signal.start
    if shift < 0 or shift + signal.length > 8 * message_length:
        raise CodecError(f"signal {signal.name}: does not fit in {message_length} bytes")
    return SignalLayout(
        name=signal.name,
        big_endian=big,
        shift=shift,
        length=signal.length,
        signed=bool(signal.is_signed),
        scale=float(signal.scale),
        offset=float(signal.offset),
        minimum=None if signal.minimum is None else float(signal.minimum),
        maximum=None if signal.maximum is None else float(signal.maximum),
        unit=signal.unit or "",
    )


class MessageCodec:
    """Layout of one message and generators of its fast decode/encode functions."""

    def __init__(self, message: Any) -> None:
        if message.is_multiplexed():
            raise CodecError(f"message {message.name}: multiplexed messages are not supported")
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_extended_id: bool = bool(message.is_extended_frame)
        cycle_ms = message.cycle_time
        #: Nominal period from the DBC's GenMsgCycleTime (None if the message has none).
        self.period_s: float | None = cycle_ms / 1000.0 if cycle_ms else None
        self.senders: tuple[str, ...] = tuple(message.senders)
        self.signals: dict[str, SignalLayout] = {
            s.name: _layout(s, message.length) for s in message.signals
        }
        self._decoders: dict[tuple[tuple[str, ...], bool], Callable[[bytes | bytearray], tuple[Any, ...]]] = {}
        self._batch_decoders: dict[tuple[tuple[str, ...], bool], Callable[[Any], tuple[Any, ...]]] = {}
        self._all = tuple(self.signals)

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:03X}, {self.length} bytes)"

    def signal(self, name: str) -> SignalLayout:
        try:
            return self.signals[name]
        except KeyError:
            raise CodecError(f"message {self.name} has no signal {name!r}") from None

    def decoder(
        self, names: Sequence[str] | None = None, *, range_flag: bool = True
    ) -> Callable[[bytes | bytearray], tuple[Any, ...]]:
        """A function ``payload -> (value_1, ..., value_n[, out_of_range])``.

        ``names`` chooses the signals and their order (default: all, in DBC order). Integral
        signals (scale 1, offset 0) come back as ``int``, others as ``float``. The payload must
        have ``self.length`` bytes (the caller checks: that is the hot path's one length test).
        """
        key = (tuple(names) if names is not None else self._all, range_flag)
        cached = self._decoders.get(key)
        if cached is None:
            cached = self._decoders[key] = self._compile_decoder(*key)
        return cached

    def _compile_decoder(self, names: tuple[str, ...], range_flag: bool) -> Callable[[bytes | bytearray], tuple[Any, ...]]:
        layouts = [self.signal(n) for n in names]
        lines = ["def decode(data, _from_bytes=int.from_bytes):"]
        if any(not s.big_endian for s in layouts):
            lines.append("    le = _from_bytes(data, 'little')")
        if any(s.big_endian for s in layouts):
            lines.append("    be = _from_bytes(data, 'big')")
        checks: list[str] = []
        for i, s in enumerate(layouts):
            src = "be" if s.big_endian else "le"
            expr = f"({src} >> {s.shift}) & {s.mask:#x}" if s.shift else f"{src} & {s.mask:#x}"
            lines.append(f"    v{i} = {expr}")
            if s.signed:
                sign = 1 << (s.length - 1)
                lines.append(f"    if v{i} & {sign:#x}: v{i} -= {1 << s.length:#x}")
            if not s.is_integer:
                term = f"v{i} * {s.scale!r}"
                if s.offset:
                    term += f" + {s.offset!r}"
                lines.append(f"    v{i} = {term}")
            if range_flag and s.needs_range_check():
                if s.minimum is not None:
                    checks.append(f"v{i} < {s.minimum!r}")
                if s.maximum is not None:
                    checks.append(f"v{i} > {s.maximum!r}")
        values = ", ".join(f"v{i}" for i in range(len(layouts)))
        if range_flag:
            flag = " or ".join(checks) if checks else "False"
            lines.append(f"    return ({values}{', ' if values else ''}{flag})")
        else:
            lines.append(f"    return ({values}{',' if len(layouts) == 1 else ''})")
        namespace: dict[str, Any] = {}
        exec(compile("\n".join(lines), f"<codec {self.name}>", "exec"), namespace)
        fn = namespace["decode"]
        fn.__doc__ = f"Decode {self.name} -> ({', '.join(names)}{', out_of_range' if range_flag else ''})"
        return fn  # type: ignore[no-any-return]

    def batch_decoder(
        self, names: Sequence[str] | None = None, *, range_flag: bool = True
    ) -> Callable[[Any], tuple[Any, ...]]:
        """The columnar :meth:`decoder`: ``payloads -> (array_1, ..., array_n[, out_of_range])``.

        ``payloads`` is an ``(n, 8)`` uint8 array, each row one frame's payload zero-padded to
        8 bytes (the caller checks the lengths). Integral signals come back as int64 arrays,
        others as float64 (``raw * scale + offset``, the same IEEE operations as the per-frame
        decoder); the flag is a bool array.
        """
        key = (tuple(names) if names is not None else self._all, range_flag)
        cached = self._batch_decoders.get(key)
        if cached is None:
            cached = self._batch_decoders[key] = self._build_batch_decoder(*key)
        return cached

    def _build_batch_decoder(self, names: tuple[str, ...],
                             range_flag: bool) -> Callable[[Any], tuple[Any, ...]]:
        import numpy as np

        layouts = [self.signal(n) for n in names]
        length = self.length
        checks = [(i, s) for i, s in enumerate(layouts) if range_flag and s.needs_range_check()]

        def decode(payloads: Any) -> tuple[Any, ...]:
            rows = np.ascontiguousarray(payloads, dtype=np.uint8).reshape(-1, 8)
            le = rows.view("<u8").reshape(-1).astype(np.int64, copy=False)
            be = None
            out: list[Any] = []
            for s in layouts:
                if s.big_endian:
                    if be is None:
                        be = (rows.view(">u8").reshape(-1) >> np.uint64(8 * (8 - length))) \
                            .astype(np.int64)
                    word = be
                else:
                    word = le
                raw = (word >> s.shift) & s.mask if s.shift else word & s.mask
                if s.signed:
                    raw = raw - ((raw & (1 << (s.length - 1))) << 1)
                out.append(raw if s.is_integer else raw * s.scale + s.offset)
            if range_flag:
                flag = np.zeros(rows.shape[0], dtype=bool)
                for i, s in checks:
                    if s.minimum is not None:
                        flag |= out[i] < s.minimum
                    if s.maximum is not None:
                        flag |= out[i] > s.maximum
                out.append(flag)
            return tuple(out)

        decode.__doc__ = f"Decode a batch of {self.name} -> ({', '.join(names)})"
        return decode

    def decode(self, data: bytes | bytearray) -> dict[str, float | int]:
        """Decode all signals to a dict (convenience; the hot path uses :meth:`decoder`)."""
        if len(data) != self.length:
            raise CodecError(f"{self.name}: expected {self.length} bytes, got {len(data)}")
        values = self.decoder(range_flag=False)(bytes(data))
        return dict(zip(self._all, values))

    def encode(self, values: Mapping[str, float], *, strict: bool = True) -> bytes:
        """Encode physical values (missing signals are 0 raw) into a payload.

        Values are rounded to the signal resolution. With ``strict``, a value outside the DBC
        range or the signal's bits raises :class:`CodecError` (never silently wrapped).
        """
        le = 0
        be = 0
        for name, value in values.items():
            s = self.signal(name)
            if strict and (
                (s.minimum is not None and value < s.minimum - abs(s.scale) * 0.5)
                or (s.maximum is not None and value > s.maximum + abs(s.scale) * 0.5)
            ):
                raise CodecError(
                    f"{self.name}.{name}: {value!r} outside [{s.minimum}, {s.maximum}]"
                )
            raw = round((value - s.offset) / s.scale)
            if not s.raw_min <= raw <= s.raw_max:
                raise CodecError(f"{self.name}.{name}: {value!r} does not fit in {s.length} bits")
            bits = (raw & s.mask) << s.shift
            if s.big_endian:
                be |= bits
            else:
                le |= bits
        out = le.to_bytes(self.length, "little")
        if be:
            mixed = int.from_bytes(out, "big") | be
            out = mixed.to_bytes(self.length, "big")
        return out


class Codec:
    """Precompiled codecs of every message of a database, by name and by frame id."""

    _cache: dict[int, tuple[Any, Codec]] = {}

    def __init__(self, db: Any) -> None:
        self.db = db
        self.messages: dict[str, MessageCodec] = {}
        self.by_id: dict[tuple[int, bool], MessageCodec] = {}
        for message in db.messages:
            codec = MessageCodec(message)
            self.messages[codec.name] = codec
            self.by_id[(codec.frame_id, codec.is_extended_id)] = codec

    @classmethod
    def for_database(cls, db: Any) -> Codec:
        """The codec of ``db``, built once per database object."""
        entry = cls._cache.get(id(db))
        if entry is None or entry[0] is not db:
            entry = cls._cache[id(db)] = (db, cls(db))
        return entry[1]

    def message(self, name: str) -> MessageCodec:
        try:
            return self.messages[name]
        except KeyError:
            raise CodecError(f"the database has no message {name!r}") from None

    def for_frame(self, frame_id: int, is_extended_id: bool = False) -> MessageCodec | None:
        return self.by_id.get((frame_id, is_extended_id))

    def __iter__(self) -> Iterator[MessageCodec]:
        return iter(self.messages.values())


def value_table(db: Any, message: str, signal: str) -> dict[int, str]:
    """The DBC's ``VAL_`` table of ``message.signal`` as ``{code: name}`` (the one source of
    state, status and fault names)."""
    choices = db.get_message_by_name(message).get_signal_by_name(signal).choices or {}
    return {int(code): str(name) for code, name in choices.items()}
