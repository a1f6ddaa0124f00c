"""The one YAML loader and the one validation mechanism of every configuration file.

Every file the software reads (rig.yaml, sim.yaml, model parameters, protocols,
analysis.yaml) goes through :func:`read_yaml` and is validated by a pydantic model built on
:class:`ConfigModel` (or a pydantic dataclass with :data:`STRICT`) with :func:`validate`.

The loader rejects duplicate keys, reads ``1e9`` as a number (YAML 1.1 wants ``1.0e+9``),
turns non-UTF-8 bytes and syntax errors into one line, and remembers the line of every key.
Every error is a :class:`rig.errors.ConfigError` reading
``FILE:LINE: KEY.PATH: expected ..., found ...``.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, TypeVar, get_args, get_origin

import yaml
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    TypeAdapter,
    ValidationError,
)
from pydantic_core import PydanticCustomError

from rig.errors import ConfigError, Found
from sim.errors import ConfigError as SimConfigError

T = TypeVar("T")
KeyPath = tuple[str | int, ...]

# ----------------------------------------------------------------------------- value types
def _integral(value: Any) -> Any:
    return int(value) if isinstance(value, float) and value.is_integer() else value


#: Options of every config model: unknown keys are errors, values are read-only.
STRICT = ConfigDict(extra="forbid", frozen=True, defer_build=True)
#: The same for pydantic dataclasses (frozen is the decorator's argument there).
DATACLASS = ConfigDict(extra="forbid", defer_build=True)
Number = Annotated[float, Strict(), AllowInfNan(False)]  # an int or a float, finite, no bool
Positive = Annotated[Number, Field(gt=0)]
NonNegative = Annotated[Number, Field(ge=0)]
Fraction = Annotated[Number, Field(ge=0, le=1)]
Integer = Annotated[int, Strict(), BeforeValidator(_integral)]  # 1e6 too, not 1.5 nor true
Text = Annotated[str, Strict(), Field(min_length=1)]
Flag = Annotated[bool, Strict()]


class ConfigModel(BaseModel):
    """Base of the config models: strict values, unknown keys rejected, frozen."""

    model_config = STRICT


def fail(expected: str, found: object, *path: str | int) -> PydanticCustomError:
    """The error a validator raises: ``path`` is relative to the value being validated."""
    return PydanticCustomError("config", "{expected}", {"expected": expected, "found": found,
                                                        "path": path})


def sim_rule(check: Any) -> Any:
    """Run a rule of ``sim`` on a value; its error becomes this model's (path kept)."""

    def run(value: Any) -> Any:
        try:
            check(value)
        except SimConfigError as err:
            parts = err.key.replace("[", ".[").split(".")
            path = [int(p[1:-1]) if p.startswith("[") else p for p in parts[1:] if p]
            raise fail(err.expected, err.found, *path) from None
        return value

    return AfterValidator(run)


# ----------------------------------------------------------------------------- YAML
_FLOAT = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X)


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads ``1e9`` as a float and refuses a key given twice in a mapping."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)  # type: ignore[no-untyped-call]
            line = key_node.start_mark.line + 1
            if key in seen:
                raise _DuplicateKey(key, line, seen[key])
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


class _DuplicateKey(Exception):
    def __init__(self, key: object, line: int, first: int) -> None:
        self.key, self.line, self.first = key, line, first


@dataclass(frozen=True)
class Document:
    """A parsed YAML file: its data and the line of every key path (``("limits", "tob_Nm")``)."""

    file: str
    data: Any
    lines: dict[KeyPath, int] = field(default_factory=dict)

    def line_of(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest ancestor present in the file (missing keys)."""
        for n in range(len(path), -1, -1):
            line = self.lines.get(path[:n])
            if line is not None:
                return line
        return None

    def error(self, path: KeyPath, expected: str, found: object) -> ConfigError:
        """A ConfigError at ``path`` of this document, with its line."""
        return ConfigError(self.file, dotted(path), expected, found, line=self.line_of(path))


def _walk(node: yaml.Node, path: KeyPath, lines: dict[KeyPath, int]) -> None:
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            sub = (*path, str(key_node.value))
            lines.setdefault(sub, key_node.start_mark.line + 1)
            _walk(value_node, sub, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines.setdefault((*path, i), item.start_mark.line + 1)
            _walk(item, (*path, i), lines)


def parse_yaml(source: bytes | str, file: object) -> Document:
    """Parse YAML text or bytes (``file`` names it in errors) into a :class:`Document`."""
    name = str(file)
    if isinstance(source, bytes):
        raw = source
        try:
            source = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise ConfigError(name, "(file)", "UTF-8 text",
                              Found(f"byte 0x{raw[err.start]:02x} at offset {err.start}"),
                              line=raw[: err.start].count(b"\n") + 1) from None
    loader = None
    try:
        loader = _Loader(source)
        root = loader.get_single_node()
        data = loader.construct_document(root) if root is not None else None
    except _DuplicateKey as dup:
        raise ConfigError(name, str(dup.key), "each key once in a mapping",
                          Found(f"a second {dup.key!r} (first on line {dup.first})"),
                          line=dup.line) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line: int | None = mark.line + 1 if mark is not None else None
        if isinstance(err, yaml.reader.ReaderError):  # a control character in the text
            line = source[: err.position].count("\n") + 1
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(name, "(syntax)", "valid YAML", Found(problem), line=line) from None
    finally:
        if loader is not None:
            loader.dispose()
    lines: dict[KeyPath, int] = {(): 1}
    if root is not None:
        _walk(root, (), lines)
    return Document(name, data, lines)


def read_yaml(path: Path | str) -> Document:
    """Read and parse a YAML file; unreadable, non-UTF-8 or malformed files raise ConfigError."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError(path, "(file)", "a readable YAML file",
                          Found(err.strerror or str(err))) from err
    return parse_yaml(data, path)


# ----------------------------------------------------------------------------- validation
_TYPES = {
    "float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
    "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
    "string_type": "a string", "bool_type": "true or false", "bool_parsing": "true or false",
    "model_type": "a mapping", "dict_type": "a mapping", "dataclass_type": "a mapping",
    "model_attributes_type": "a mapping", "list_type": "a list", "tuple_type": "a list",
    "string_too_short": "a non-empty string", "missing": "a value (key missing)",
}
_UNKNOWN = ("extra_forbidden", "unexpected_keyword_argument")
_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
           "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}


def dotted(path: KeyPath) -> str:
    """``("wob", "disks_N", 1)`` -> ``wob.disks_N[1]``; the empty path is ``(top level)``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _unwrap(node: Any) -> Any:
    """The type inside ``Annotated[...]`` and ``X | None``."""
    while True:
        args = get_args(node)
        if get_origin(node) is Annotated:
            node = args[0]
        elif type(None) in args and len(args) == 2:
            node = next(a for a in args if a is not type(None))
        else:
            return node


def _known_keys(root: Any, loc: KeyPath) -> list[str]:
    """The keys the model allows at ``loc`` (for 'unknown key' errors), best effort."""
    node = _unwrap(root)
    for part in loc:
        fields = getattr(node, "__pydantic_fields__", None)
        if fields is not None:
            if part not in fields:
                return []
            node = fields[part].annotation
        else:  # dict[K, V] -> V; list[X], tuple[X, ...] -> X
            args = get_args(node)
            if not args:
                return []
            node = args[-1] if get_origin(node) in (dict, Mapping) else args[0]
        node = _unwrap(node)
    return list(getattr(node, "__pydantic_fields__", {}))


def _convert(err: Mapping[str, Any], root: Any) -> tuple[KeyPath, str, object]:
    """(key path, expected, found) of one pydantic error."""
    kind, ctx = err["type"], err.get("ctx") or {}
    loc: KeyPath = tuple(p for p in err["loc"] if p != "[key]")
    found: object = err.get("input")
    if kind == "config":
        return (*loc, *ctx.get("path", ())), str(ctx["expected"]), ctx.get("found", found)
    if kind in _UNKNOWN:
        known = _known_keys(root, loc[:-1])
        expected = f"one of the keys {', '.join(known)}" if known else "no such key"
        return loc, expected, Found(f"unknown key {loc[-1]!r}")
    if kind == "missing":
        return loc, _TYPES[kind], Found("nothing")
    if kind in _BOUNDS:
        rel, name = _BOUNDS[kind]
        what = "an integer" if isinstance(found, int) and not isinstance(found, bool) else "a number"
        return loc, f"{what} {rel} {ctx[name]:g}", found
    if kind == "too_short":
        n = ctx.get("min_length", 1)
        return loc, "a non-empty list" if n == 1 else f"a list of at least {n} items", found
    if kind == "literal_error":
        return loc, f"one of {ctx['expected']}", found
    if kind == "value_error":
        return loc, str(err["msg"]).removeprefix("Value error, "), found
    return loc, _TYPES.get(kind, str(err["msg"])), found


@functools.lru_cache(maxsize=64)
def _adapter(kind: Any) -> TypeAdapter[Any]:
    return TypeAdapter(kind)


def validate(kind: type[T], data: Any, file: object = "<config>", *,
             doc: Document | None = None) -> T:
    """Validate ``data`` (or ``doc.data``) as ``kind``; the first error, by line, raises."""
    if doc is None:
        doc = Document(str(file), data)
    try:
        return _adapter(kind).validate_python(doc.data)  # type: ignore[no-any-return, arg-type]
    except ValidationError as exc:
        # the first by line; on one line an unknown key first (a typo explains a missing key)
        errors = [(_convert(e, kind), e["type"] not in _UNKNOWN)
                  for e in exc.errors(include_url=False)]
        (path, expected, found), _ = min(errors, key=lambda e: (doc.line_of(e[0][0]) or 0, e[1]))
        raise doc.error(path, expected, found) from None


def load(kind: type[T], path: Path | str) -> T:
    """Read ``path`` with the one loader and validate it as ``kind``."""
    doc = read_yaml(path)
    return validate(kind, doc.data, doc=doc)
