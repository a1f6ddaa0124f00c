"""Which channels of an MCAP file Foxglove Studio's open-source line and Lichtblick would skip.

A port of their channel parser, written from the source of Lichtblick (the maintained fork of
Foxglove Studio's open-source code; the same files exist in foxglove/studio before it closed):

- ``packages/mcap-support/src/parseChannel.ts``: a ``json`` channel needs schema encoding
  ``jsonschema`` (or no schema); an empty schema is fine; a schema must parse to a JSON
  object, then goes through ``parseJsonSchema``. Other message encodings are read only with
  their own schema encoding (``protobuf``/``protobuf``, ``flatbuffer``/``flatbuffer``,
  ``ros1``/``ros1msg``, ``cdr``/``ros2msg|ros2idl|omgidl``); any other message encoding
  throws ``Unsupported encoding``.
- ``packages/mcap-support/src/parseJsonSchema.ts``: the root (and every nested object) needs
  ``"type": "object"``; each property either has ``oneOf`` alternatives that all have a
  numeric ``const``, or ONE ``type`` string among ``boolean``, ``string`` (``contentEncoding``
  none or ``base64``), ``number``, ``integer``, ``object`` (recursed), ``array`` (``items.type``
  one of ``boolean``, ``string`` without ``contentEncoding``, ``number``, ``integer``,
  ``object``); anything else (a type list such as ``["number", "null"]``, ``"null"``, no type)
  throws ``Unsupported type``.
- ``packages/suite-base/src/players/IterablePlayer/Mcap/McapIndexedIterableSource.ts``: a
  channel whose ``parseChannel`` throws is skipped (a "problem", its topic not listed), and the
  datatypes of all channels are merged by schema name ("an unholy union"), so two channels
  with one schema name and different schemas show one of them with the other's fields.

Read at Lichtblick-Suite/lichtblick commit 9554e1e429c2c6409d4ea44d2f0e3082049f82ab.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

_OTHER_ENCODINGS = {
    "protobuf": ("protobuf",),
    "flatbuffer": ("flatbuffer",),
    "ros1": ("ros1msg",),
    "cdr": ("ros2msg", "ros2idl", "omgidl"),
}
_ROS_SCHEMA_ENCODINGS = ("ros1msg", "ros2msg", "ros2idl")
_KNOWN_EMPTY = ("std_msgs/Empty", "std_msgs/msg/Empty")
_INTEGER_ITEM = ("boolean", "string", "number", "integer")


class Unsupported(ValueError):
    """What ``parseChannel``/``parseJsonSchema`` would throw."""


def _json_schema_fields(schema: Any, type_name: str, key_path: list[str],
                        datatypes: dict[str, list[tuple[str, str]]]) -> None:
    """``addFieldsRecursive`` of parseJsonSchema.ts: the fields of one object type."""
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = schema.get("type") if isinstance(schema, dict) else schema
        raise Unsupported(f'Expected "type": "object" for schema {type_name}, got '
                          f"{json.dumps(got)}")
    fields: list[tuple[str, str]] = []
    properties = schema.get("properties") or {}
    for name, prop in properties.items():
        where = ".".join([*key_path, name])
        if isinstance(prop.get("oneOf"), list):
            if all(isinstance(alt.get("const"), (int, float)) and not isinstance(
                    alt.get("const"), bool) for alt in prop["oneOf"]):
                fields.append((name, "uint32"))
                continue
            raise Unsupported(f"Unsupported type for {where}: oneOf alternatives must have "
                              "number values")
        kind = prop.get("type")
        if kind in ("boolean", "number", "integer"):
            fields.append((name, kind))
        elif kind == "string":
            if prop.get("contentEncoding") not in (None, "base64"):
                raise Unsupported(f"Unsupported contentEncoding "
                                  f"{json.dumps(prop['contentEncoding'])} in {where}")
            fields.append((name, "bytes" if prop.get("contentEncoding") else "string"))
        elif kind == "object":
            nested = f"{type_name}.{name}"
            _json_schema_fields(prop, nested, [*key_path, name], datatypes)
            fields.append((name, nested))
        elif kind == "array":
            items = prop.get("items") or {}
            item_type = items.get("type")
            if item_type in _INTEGER_ITEM:
                if item_type == "string" and items.get("contentEncoding") is not None:
                    raise Unsupported(f"Unsupported contentEncoding for array item {where}")
                fields.append((name, f"{item_type}[]"))
            elif item_type == "object":
                nested = f"{type_name}.{name}"
                _json_schema_fields(items, nested, [*key_path, name], datatypes)
                fields.append((name, f"{nested}[]"))
            else:
                raise Unsupported(f"Unsupported type {json.dumps(item_type)} for array item "
                                  f"{where}")
        else:
            raise Unsupported(f"Unsupported type {json.dumps(kind)} for {where}")
    datatypes[type_name] = fields


def parse_channel(message_encoding: str, schema: Any) -> dict[str, list[tuple[str, str]]]:
    """The datatypes of one channel (``schema``: an ``mcap`` Schema or None), or raises
    :class:`Unsupported` as ``parseChannel`` would."""
    encoding = schema.encoding if schema is not None else ""
    if (schema is not None and encoding in _ROS_SCHEMA_ENCODINGS and not schema.data
            and schema.name not in _KNOWN_EMPTY):
        raise Unsupported(f"Schema for {schema.name} is empty")
    if message_encoding == "json":
        if schema is None:
            return {}
        if encoding != "jsonschema":
            raise Unsupported(f"Message encoding json with schema encoding '{encoding}' is not "
                              "supported (expected jsonschema or no schema)")
        if not schema.data:
            return {}
        doc = json.loads(bytes(schema.data))
        if not isinstance(doc, dict):
            raise Unsupported(f"Invalid schema, expected JSON object, got {type(doc).__name__}")
        datatypes: dict[str, list[tuple[str, str]]] = {}
        _json_schema_fields(doc, schema.name, [], datatypes)
        return datatypes
    if message_encoding in _OTHER_ENCODINGS:
        if encoding not in _OTHER_ENCODINGS[message_encoding]:
            raise Unsupported(f"Message encoding {message_encoding} with schema encoding "
                              f"'{encoding}' is not supported")
        return {schema.name: [("(parsed by its own parser)", encoding)]}
    raise Unsupported(f"Unsupported encoding {message_encoding}")


@dataclass
class FoxgloveReport:
    """What a Foxglove/Lichtblick user sees of one file."""

    shown: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> the error shown
    collisions: dict[str, list[str]] = field(default_factory=dict)  # schema name -> topics


def foxglove_report(path: str | os.PathLike[str]) -> FoxgloveReport:
    """Every channel of the MCAP file at ``path`` (read with the ``mcap`` library) through
    :func:`parse_channel`, and the schema names two channels share with different fields."""
    from mcap.reader import make_reader

    report = FoxgloveReport()
    seen: dict[str, tuple[Any, list[str]]] = {}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, f"{path}: no summary"
    for channel in sorted(summary.channels.values(), key=lambda c: c.id):
        schema = summary.schemas.get(channel.schema_id) if channel.schema_id else None
        try:
            datatypes = parse_channel(channel.message_encoding, schema)
        except Unsupported as err:
            report.skipped[channel.topic] = f"Error in topic {channel.topic}: {err}"
            continue
        name = schema.name if schema is not None else ""
        report.shown[channel.topic] = name
        root = datatypes.get(name)
        if name in seen and seen[name][0] != root:
            report.collisions.setdefault(name, list(seen[name][1])).append(channel.topic)
        seen.setdefault(name, (root, []))[1].append(channel.topic)
    return report
