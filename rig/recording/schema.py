"""JSON encoding of decoded samples and the JSON Schemas of the recording's JSON channels."""

from __future__ import annotations

import dataclasses
import json
import math
import operator
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from rig.errors import RecordingError
from rig.values import json_safe

# -- units from key suffixes (DESIGN.md: keys carry units) --------------------------------
_UNIT_SUFFIXES = (
    ("_rpm_per_s", "rpm/s"),
    ("_rad_s2", "rad/s^2"),
    ("_rad_s", "rad/s"),
    ("_m_per_h", "m/h"),
    ("_m_per_s", "m/s"),
    ("_Nm", "N m"),
    ("_kN", "kN"),
    ("_rpm", "rpm"),
    ("_rad", "rad"),
    ("_deg", "deg"),
    ("_mm", "mm"),
    ("_mV", "mV"),
    ("_pC", "pC"),
    ("_Hz", "Hz"),
    ("_N", "N"),
    ("_m", "m"),
    ("_s", "s"),
    ("_V", "V"),
)


def unit_of(name: str) -> str | None:
    """The unit a key carries in its suffix (``fz_N`` -> ``N``), or None."""
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return None


def _property(name: str, json_type: Any, description: str | None = None) -> dict[str, Any]:
    prop: dict[str, Any] = {"type": json_type}
    unit = unit_of(name)
    if unit:
        prop["unit"] = unit
        prop["description"] = f"{description + ', ' if description else ''}in {unit}"
    elif description:
        prop["description"] = description
    return prop


#: Every property has ONE type string: Foxglove's and Lichtblick's JSON-Schema parser
#: (packages/mcap-support/src/parseJsonSchema.ts) skips the whole channel on a type list such as
#: ``["number", "null"]``. A non-finite float (JSON has no NaN) is omitted from the message
#: instead (:func:`present_fields`), so readers take a missing number as NaN.
_FLOAT_TYPE = "number"


def _json_type_of_annotation(annotation: Any) -> str:
    text = (
        annotation
        if isinstance(annotation, str)
        else getattr(annotation, "__name__", str(annotation))
    )
    text = text.replace(" ", "")
    base = text.replace("|None", "").replace("Optional[", "").rstrip("]")
    return {"float": "float", "int": "int", "bool": "bool", "str": "str"}.get(base, "any")


def _json_type_of_value(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    return "any"


_SCHEMA_TYPES: dict[str, Any] = {
    "float": _FLOAT_TYPE,
    "int": "integer",
    "bool": "boolean",
    "str": "string",
}


_plain = json_safe  # the one NaN/None rule (rig.values)


def present_fields(value: Mapping[str, Any]) -> dict[str, Any]:
    """``value`` made JSON-safe (:func:`rig.values.json_safe`) without the keys whose value is
    then ``None`` (a NaN, an infinity, a missing value): how every JSON message of a recording
    says "no value", since its schema has one type string per property (``_FLOAT_TYPE``)."""
    return {k: v for k, v in _plain(value).items() if v is not None}


def encode_json(value: Mapping[str, Any]) -> bytes:
    """The compact JSON bytes of one message (:func:`present_fields`)."""
    return json.dumps(present_fields(value), separators=(",", ":")).encode()


_BOOL_JSON = ("false", "true")
FLOAT_FORMAT = "%.12g"
_TIME_FIELDS = ("t_s", "rx_time_s")


#: what the sample-time fields mean (said in every device schema: the clocks of a recording,
#: docs/ARCHITECTURE.md "Clocks")
_TIME_DESCRIPTIONS = {
    "t_s": "device sample time, rebuilt from the device's sample counter and nominal period "
           "(the device clock: simulated time in a simulated session)",
    "rx_time_s": "host receive time of the sample's frame (the bus clock: simulated time in a "
                 "simulated session); the message's log_time is this time on the recording "
                 "clock",
}


def device_schema_name(device: str, cls_name: str) -> str:
    """The schema name of one device's channel: one per device (``aberdeen.top_encoder.
    EncoderSample``), since Foxglove keeps one datatype per schema name over a whole file."""
    return f"aberdeen.{device}.{cls_name}"


def device_schema(
    device: str, cls_name: str, names: list[str], kinds: list[str]
) -> dict[str, Any]:
    """The JSON Schema of one device's samples: one type string per property (a field of no
    simple type is left out of ``properties``: its value is still in the message), units in
    ``unit``; ``required`` lists the fields never omitted (all but the floats, see
    :func:`present_fields`)."""
    properties = {
        n: _property(n, _SCHEMA_TYPES[k], _TIME_DESCRIPTIONS.get(n))
        for n, k in zip(names, kinds)
        if k in _SCHEMA_TYPES
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{device} sample ({cls_name})",
        "description": (
            f"decoded samples of device {device}; SI units, each key carries its unit; a "
            "number that is not finite is left out of the message"
        ),
        "type": "object",
        "properties": properties,
        "required": [n for n, k in zip(names, kinds) if k in _SCHEMA_TYPES and k != "float"],
    }


class SampleEncoder:
    """Encodes samples of one class to JSON bytes, with the matching JSON Schema.

    Dataclass samples get a precompiled ``%``-format over their fields: times (``t_s``,
    ``*_time_s``) with ``%.9f`` (ns), other floats with ``%.12g`` (12 significant digits:
    a relative rounding below 1e-12, far finer than any sensor, and no float noise digits to
    spoil compression), ints with ``%d``, bools mapped to ``true``/``false``. One sum over
    the float fields checks they are all finite; anything the fast path cannot express
    exactly (NaN, None, enums, strings) falls back to ``json.dumps`` for that sample.
    Mapping samples always take ``json.dumps``.
    """

    def __init__(self, device: str, first: Any) -> None:
        self.device = device
        if dataclasses.is_dataclass(first) and not isinstance(first, type):
            fields = dataclasses.fields(first)
            self.names = [f.name for f in fields]
            kinds = [_json_type_of_annotation(f.type) for f in fields]
            kinds = [
                k if k != "any" else _json_type_of_value(getattr(first, n))
                for k, n in zip(kinds, self.names)
            ]
            getter = operator.attrgetter(*self.names)
            self._getter: Callable[[Any], Any] | None = (
                getter if len(self.names) > 1 else (lambda obj, g=getter: (g(obj),))
            )
        elif isinstance(first, Mapping):
            self.names = [str(k) for k in first]
            kinds = [_json_type_of_value(v) for v in first.values()]
            self._getter = None
        else:
            raise RecordingError(
                f"device {device!r}: cannot record a sample of type {type(first).__name__} "
                "(expected a dataclass or a mapping)"
            )
        self.kinds = kinds
        self._bool_fields = [i for i, k in enumerate(kinds) if k == "bool"]
        float_fields = [i for i, k in enumerate(kinds) if k == "float"]
        self._floats: Callable[[Any], Any] | None = None
        if float_fields:
            picker = operator.itemgetter(*float_fields)
            self._floats = picker if len(float_fields) > 1 else (lambda v, p=picker: (p(v),))
        self._time_index = next(
            (self.names.index(n) for n in ("rx_time_s", "t_s") if n in self.names), None
        )
        specs = []
        for name, kind in zip(self.names, kinds):
            if kind == "float":
                specs.append(
                    "%.9f" if name in _TIME_FIELDS or name.endswith("_time_s") else FLOAT_FORMAT
                )
            else:
                specs.append({"int": "%d", "bool": "%s"}.get(kind, "%s"))
        self._specs = specs
        self._compiled: dict[int, Any] = {}  # id(layout) -> (layout, plan or None)
        self._column_layout: dict[str, tuple[str, int]] | None = None  # (_matrices)
        self._fast = self._getter is not None and all(k in ("float", "int", "bool") for k in kinds)
        self._format = (
            "{" + ",".join(f"{json.dumps(n)}:{spec}" for n, spec in zip(self.names, specs)) + "}"
        )
        self._batch: tuple[Callable[[Any], Any], Callable[[Any], Any] | None, Any,
                           int | None, Callable[[Any], Any] | None, list[int]] | None = None
        self._type = type(first)
        if self._fast and len(self._bool_fields) <= 1:
            self._batch = self._batch_plan(specs)
        cls_name = type(first).__name__
        self.schema_name = device_schema_name(device, cls_name)
        self.schema: dict[str, Any] = device_schema(device, cls_name, self.names, kinds)

    def _batch_plan(self, specs: list[str]) -> tuple[Any, ...]:
        """What :meth:`encode_many` needs: a getter of the non-bool fields, a getter of the
        (at most one) bool field, the format (a pair false/true with the bool as a literal),
        the time's index and a picker of the floats, both in the non-bool row."""
        names, kinds = self.names, self.kinds
        keep = [i for i, k in enumerate(kinds) if k != "bool"]
        if not keep:
            return None  # type: ignore[return-value]
        row_getter = operator.attrgetter(*(names[i] for i in keep))
        if len(keep) == 1:
            def row_getter(obj, g=row_getter):  # type: ignore[misc]
                return ((g(obj),))  # type: ignore[misc]

        def fmt(literal: str | None) -> str:
            parts = [
                f"{json.dumps(n)}:{literal if i in self._bool_fields else spec}"
                for i, (n, spec) in enumerate(zip(names, specs))
            ]
            return "{" + ",".join(parts) + "}"

        bool_getter = None
        formats: Any = fmt(None)
        if self._bool_fields:
            bool_getter = operator.attrgetter(names[self._bool_fields[0]])
            formats = (fmt(_BOOL_JSON[0]), fmt(_BOOL_JSON[1]))
        floats = [j for j, i in enumerate(keep) if kinds[i] == "float"]
        picker = None
        if floats:
            picker = operator.itemgetter(*floats)
            if len(floats) == 1:
                def picker(v, p=picker):  # type: ignore[misc]
                    return ((p(v),))  # type: ignore[misc]
        time_index = None
        if self._time_index is not None:
            time_index = keep.index(self._time_index)
        return row_getter, bool_getter, formats, time_index, picker, keep

    def encode_many(self, samples: list[Any]) -> tuple[list[bytes], list[Any]]:
        """``(JSON bytes, times)`` of many samples of this class: the same bytes and times as
        :meth:`encode` one by one (which it falls back to when a value is not finite)."""
        plan = self._batch
        if plan is not None:
            row_getter, bool_getter = plan[0], plan[1]
            fast = self._encode_rows(list(map(row_getter, samples)),
                                     None if bool_getter is None else map(bool_getter, samples))
            if fast is not None:
                return fast
        encoded = [self.encode(sample) for sample in samples]
        return [e[0] for e in encoded], [e[1] for e in encoded]

    def encode_batch(self, batch: Any) -> tuple[list[bytes], list[Any]]:
        """:meth:`encode_many` of a ``drivers.SampleBatch``'s samples, from its columns (no
        sample objects are made): the same bytes and times."""
        plan = self._batch
        if plan is not None and batch.sample_type is self._type:
            lists = batch.lists()
            names = self.names
            rows = list(zip(*[lists[names[i]] for i in plan[5]]))
            bools = lists[names[self._bool_fields[0]]] if self._bool_fields else None
            fast = self._encode_rows(rows, bools)
            if fast is not None:
                return fast
        return self.encode_many(batch.samples())

    def encode_packed(self, batch: Any) -> PackedRows | None:
        """:meth:`encode_batch` of a ``drivers.SampleBatch``, compiled
        (:mod:`rig.recording._record_kernel`) and packed: the messages' bytes one after
        another, or None when the batch is not one the kernel takes (then
        :meth:`encode_batch`). A batch from rows (``SampleBatch.from_rows``) is taken as it
        is, one of columns as two matrices (:meth:`_matrices`). A row with a value out of
        the kernel's ranges is encoded by :meth:`encode`: the same bytes and time as
        :meth:`encode_batch` in every case."""
        if batch.sample_type is not self._type or self._batch is None:
            return None
        import numpy as np

        rows = batch.rows()
        if rows is None:
            rows = self._matrices(batch.columns)
            if rows is None:
                return None
        floats, ints, layout = rows
        plan = self._compiled_plan(layout)
        if plan is None or floats.dtype.str != "<f8" or ints.dtype.str != "<i8" \
                or floats.ndim != 2 or ints.ndim != 2:
            return None

        lit, lit_off, spec, src, row_bytes, time_row = plan
        floats = np.ascontiguousarray(floats)  # one type for numba (one compiled version)
        ints = np.ascontiguousarray(ints)
        kern = _record_kernel()
        n = int(floats.shape[1])
        out = np.empty(n * row_bytes, dtype=np.uint8)
        offsets = np.empty(n + 1, dtype=np.int64)
        bad = np.zeros(n, dtype=np.uint8)
        nbad = kern.encode_rows(floats, floats.view(np.uint64), ints, lit, lit_off, spec, src,
                                out, offsets, bad)
        data = out[: int(offsets[n])]
        times = None if time_row is None else floats[time_row]
        redone: list[tuple[int, float | None]] = []
        if nbad:
            bad_rows = np.flatnonzero(bad).tolist()
            encoded = [self.encode(self._row_sample(floats, ints, layout, i)) for i in bad_rows]
            data, offsets = _splice(data, offsets, bad_rows, [e[0] for e in encoded])
            redone = [(i, e[1]) for i, e in zip(bad_rows, encoded)]
        return PackedRows(data, offsets, times, redone)

    def _matrices(self, columns: Mapping[str, Any]) -> tuple[Any, Any, Any] | None:
        """A batch's columns as :meth:`drivers.SampleBatch.from_rows` holds them (float64 and
        int64 matrices and their layout), when they are what the kernel takes: numpy arrays in
        field order, floats of a float dtype, ints of an integer dtype that int64 holds, bools
        of dtype bool (their Python values are then the matrices'); else None."""
        import numpy as np

        if list(columns) != self.names:
            return None
        layout = self._column_layout
        if layout is None:
            counts = {"f": 0, "i": 0}
            layout = {}
            for name, kind in zip(self.names, self.kinds):
                src = {"float": "f", "int": "i", "bool": "b"}[kind]
                matrix = "f" if src == "f" else "i"
                layout[name] = (src, counts[matrix])
                counts[matrix] += 1
            self._column_layout = layout
        n = None
        for name, kind in zip(self.names, self.kinds):
            c = columns[name]
            if not isinstance(c, np.ndarray) or c.ndim != 1 or (n is not None and len(c) != n):
                return None
            n = len(c)
            dt = c.dtype
            if not (dt.kind == "f" if kind == "float" else dt.kind == "b" if kind == "bool"
                    else dt.kind == "i" or (dt.kind == "u" and dt.itemsize < 8)):
                return None
        floats = np.empty((sum(k == "float" for k in self.kinds), n or 0))
        ints = np.empty((len(self.kinds) - len(floats), n or 0), dtype=np.int64)
        for name, (src, row) in layout.items():
            (floats if src == "f" else ints)[row] = columns[name]
        return floats, ints, layout

    def _compiled_plan(self, layout: Mapping[str, tuple[str, int]]) -> tuple[Any, ...] | None:
        """What :meth:`encode_packed` hands the kernel for batches of ``layout`` (made once
        per layout), or None when the layout does not match the format's fields (its names
        in order, floats in the float rows, ints in the integer rows, bools as integers)."""
        entry = self._compiled.get(id(layout))
        if entry is not None and entry[0] is layout:
            return entry[1]  # type: ignore[no-any-return]
        plan = None
        items = list(layout.items())
        sources = {"float": "f", "int": "i", "bool": "b"}
        time_kind = None if self._time_index is None else self.kinds[self._time_index]
        if time_kind in (None, "float") and [name for name, _ in items] == self.names and all(
            src == sources.get(kind) for (_, (src, _)), kind in zip(items, self.kinds)
        ):
            import numpy as np

            kern = _record_kernel()
            codes = {"%.9f": kern.SPEC_TIME, FLOAT_FORMAT: kern.SPEC_FLOAT, "%d": kern.SPEC_INT}
            literals = [("{" if k == 0 else ",") + json.dumps(name) + ":"
                        for k, name in enumerate(self.names)] + ["}"]
            spec = [kern.SPEC_BOOL if kind == "bool" else codes.get(s, -1)
                    for kind, s in zip(self.kinds, self._specs)]
            text = "".join(literals)
            if -1 not in spec and "%" not in text and text.isascii():
                lit = np.frombuffer(text.encode(), dtype=np.uint8).copy()
                lit_off = np.cumsum([0] + [len(x) for x in literals], dtype=np.int64)
                time_row = None
                if self._time_index is not None:
                    time_row = int(items[self._time_index][1][1])
                plan = (lit, lit_off, np.array(spec, dtype=np.int64),
                        np.array([int(row) for _, (_, row) in items], dtype=np.int64),
                        len(lit) + kern.FIELD_MAX * len(spec), time_row)
        self._compiled[id(layout)] = (layout, plan)
        return plan

    def _row_sample(self, floats: Any, ints: Any, layout: Mapping[str, tuple[str, int]],
                    i: int) -> Any:
        """Sample ``i`` of a batch from rows (the values :meth:`SampleBatch.lists` gives)."""
        values = [float(floats[row, i]) if src == "f" else int(ints[row, i]) if src == "i"
                  else bool(ints[row, i] != 0) for src, row in layout.values()]
        return self._type(*values)

    def _encode_rows(self, rows: list[Any], bools: Any) -> tuple[list[bytes], list[Any]] | None:
        """The fast path of :meth:`encode_many` on the non-bool fields' rows (and the bool
        field's values), None when a value needs :meth:`encode`."""
        plan = self._batch
        assert plan is not None
        formats, time_index, picker = plan[2], plan[3], plan[4]
        try:
            finite = picker is None or math.isfinite(sum(map(sum, map(picker, rows))))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            return None
        try:
            if bools is None:
                datas = [(formats % row).encode() for row in rows]
            else:
                datas = [(formats[bool(b)] % row).encode() for b, row in zip(bools, rows)]
        except (TypeError, ValueError):
            return None
        if time_index is None:
            return datas, [None] * len(datas)
        return datas, [row[time_index] for row in rows]

    def to_dict(self, sample: Any) -> dict[str, Any]:
        """The sample as a JSON-safe dict, without its non-finite (or None) values."""
        if self._getter is None:
            return present_fields(sample)
        return present_fields(dict(zip(self.names, self._getter(sample))))

    def encode(self, sample: Any) -> tuple[bytes, float | None]:
        """``(JSON bytes, time of the sample in s or None)``: rx_time_s, else t_s."""
        if self._fast:
            values = self._getter(sample)  # type: ignore[misc]
            t = values[self._time_index] if self._time_index is not None else None
            try:
                finite = self._floats is None or math.isfinite(sum(self._floats(values)))
                if finite:
                    if self._bool_fields:
                        values = list(values)
                        for i in self._bool_fields:
                            values[i] = _BOOL_JSON[bool(values[i])]
                        values = tuple(values)
                    return (self._format % values).encode(), t
            except (TypeError, ValueError):
                pass
            return json.dumps(self.to_dict(sample), separators=(",", ":")).encode(), _time_or_none(
                t
            )
        plain = self.to_dict(sample)
        t = plain.get("rx_time_s", plain.get("t_s"))
        return json.dumps(plain, separators=(",", ":")).encode(), _time_or_none(t)


class PackedRows(NamedTuple):
    """The messages of a batch, packed (:meth:`SampleEncoder.encode_packed`): message ``i``
    is ``data[offsets[i]:offsets[i + 1]]`` (uint8, int64 ``n + 1``); its time (for its
    ``log_time``) is ``times[i]`` (float64, or None: no time field), except for the rows in
    ``redone``, ``(row, time or None)``, encoded by :meth:`SampleEncoder.encode`."""

    data: Any
    offsets: Any
    times: Any
    redone: list[tuple[int, float | None]]


def _record_kernel() -> Any:
    """:mod:`rig.recording._record_kernel` (numba: imported when first needed)."""
    from rig.recording import _record_kernel as kern

    return kern


def _splice(data: Any, offsets: Any, rows: list[int], pieces: list[bytes]) -> tuple[Any, Any]:
    """``(data, offsets)`` with the (empty) messages at ``rows`` (ascending) replaced by
    ``pieces``."""
    import numpy as np

    parts: list[Any] = []
    prev = 0
    for row, piece in zip(rows, pieces):
        cut = int(offsets[row])
        parts.append(data[prev:cut])
        parts.append(piece)
        prev = cut
    parts.append(data[prev:])
    lengths = np.diff(offsets)
    lengths[rows] = [len(p) for p in pieces]
    new_offsets = np.zeros(len(offsets), dtype=np.int64)
    np.cumsum(lengths, out=new_offsets[1:])
    return np.frombuffer(bytearray(b"".join(parts)), dtype=np.uint8), new_offsets


def _time_or_none(t: Any) -> float | None:
    return float(t) if isinstance(t, (int, float)) and math.isfinite(t) else None


EVENT_SCHEMA_NAME = "aberdeen.RunEvent"
STEP_SCHEMA_NAME = "aberdeen.StepResult"
EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "run event",
    "description": (
        "a run event; kind is one of run_started, stack_changed, wob_checked, step_started, "
        "step_settled, step_done, interlock_tripped, paused, resumed, operator_note, "
        "checkpoint, run_ended (others allowed); further keys depend on the kind; a number "
        "that is not finite is left out"
    ),
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "t_s": _property("t_s", "number", "time of the event on the bus clock (simulated time "
                         "in a simulated session); log_time is this time on the recording clock"),
    },
    "required": ["kind", "t_s"],
}

_STEP_FIELDS: dict[str, Any] = {
    "session": "string",
    "stack_index": "integer",
    "n_disks": "integer",
    "wob_nominal_N": _FLOAT_TYPE,
    "wob_mean_N": _FLOAT_TYPE,
    "wob_std_N": _FLOAT_TYPE,
    "speed_cmd_rpm": _FLOAT_TYPE,
    "top_speed_mean_rpm": _FLOAT_TYPE,
    "bottom_speed_mean_rpm": _FLOAT_TYPE,
    "tob_mean_Nm": _FLOAT_TYPE,
    "tob_std_Nm": _FLOAT_TYPE,
    "revolutions": _FLOAT_TYPE,
    "rop_m_per_h": _FLOAT_TYPE,
    "settled": "boolean",
    "settle_time_s": _FLOAT_TYPE,
    "window_start_s": _FLOAT_TYPE,
    "window_end_s": _FLOAT_TYPE,
    "tripped": "boolean",
    "stick_slip": "boolean",
}
STEP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "TOB step result",
    "description": "one finished step of the TOB experiment (docs/ARCHITECTURE.md); a number "
                   "that is not finite is left out",
    "type": "object",
    "properties": {name: _property(name, t) for name, t in _STEP_FIELDS.items()},
}
