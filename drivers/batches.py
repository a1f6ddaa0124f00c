"""Columns of the columnar path: received frames (:class:`FrameBatch`) and the samples decoded
from them (:class:`SampleBatch`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Generic, NamedTuple, TypeVar

import can
import numpy as np

SampleT = TypeVar("SampleT")


class FrameBatch(NamedTuple):
    """Received 11-bit classic data frames as columns, in arrival order (the columnar path).

    ``data`` is ``(n, 8)`` uint8, each payload zero-padded to 8 bytes; ``dlc`` its length.
    """

    timestamp: Any  # float64 (n,), s
    arbitration_id: Any  # integer (n,)
    dlc: Any  # integer (n,)
    data: Any  # uint8 (n, 8)

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.timestamp.shape[0])

    def take(self, rows: Any) -> FrameBatch:
        """The frames at ``rows`` (an index array, or a slice)."""
        return FrameBatch(self.timestamp[rows], self.arbitration_id[rows], self.dlc[rows],
                          self.data[rows])

    def messages(self) -> list[can.Message]:
        """The frames as received ``can.Message`` objects (for per-frame listeners)."""
        data = np.ascontiguousarray(self.data, dtype=np.uint8).tobytes()
        out = []
        for i, (t, arb, dlc) in enumerate(zip(self.timestamp.tolist(),
                                              self.arbitration_id.tolist(),
                                              self.dlc.tolist())):
            out.append(can.Message(timestamp=t, arbitration_id=arb, is_extended_id=False,
                                   dlc=dlc, data=data[8 * i: 8 * i + dlc], is_rx=True,
                                   check=False))
        return out


class SampleBatch(Generic[SampleT]):
    """Consecutive samples of one driver as columns: ``batch["t_s"]`` is a numpy array.

    ``sample_type`` is the sample dataclass; its fields are the column names, in order.
    Built from a dict of columns, or (:meth:`from_rows`, the compiled chunk decoder's form)
    from one float and one integer matrix with a column per row; the dict is then made only
    if asked for.
    """

    __slots__ = ("_columns", "_extremes", "_lists", "_rows", "sample_type")

    def __init__(self, sample_type: type[SampleT], columns: dict[str, Any]) -> None:
        self.sample_type = sample_type
        self._columns: dict[str, Any] | None = columns
        self._rows: tuple[Any, Any, Mapping[str, tuple[str, int]]] | None = None
        self._lists: dict[str, list[Any]] | None = None
        self._extremes: Any = None

    @classmethod
    def from_rows(cls, sample_type: type[SampleT], floats: Any, ints: Any,
                  layout: Mapping[str, tuple[str, int]],
                  extremes: Any = None) -> SampleBatch[SampleT]:
        """Columns as rows of ``floats`` (float64) and ``ints`` (int64), ``(n_columns, n)``:
        ``layout`` maps each field, in field order, to ``("f" | "i" | "b", row)`` ("b": an
        integer row published as bool). ``extremes`` (optional, ``(2, n_float_rows)``): the
        least and greatest value of each float row, NaN for a row with a NaN (the compiled
        decoder's; :meth:`extremes` computes them otherwise)."""
        batch = cls.__new__(cls)
        batch.sample_type = sample_type
        batch._columns = None
        batch._rows = (floats, ints, layout)
        batch._lists = None
        batch._extremes = extremes
        return batch

    def rows(self) -> tuple[Any, Any, Mapping[str, tuple[str, int]]] | None:
        """``(floats, ints, layout)`` of a batch made by :meth:`from_rows` (its matrices
        themselves, to be read only), None for a batch made of columns."""
        return self._rows

    def extremes(self, name: str) -> tuple[float, float]:
        """``(least, greatest)`` of column ``name`` as Python numbers; both NaN when a value
        is NaN (a quick look: a limit no sample can be over when the extremes are within)."""
        rows = self._rows
        if rows is not None and self._extremes is not None:
            src, row = rows[2][name]
            if src == "f":
                ext = self._extremes
                if type(ext) is not list:
                    ext = self._extremes = ext.tolist()
                return ext[0][row], ext[1][row]
        column = np.asarray(self[name])
        if column.dtype.kind == "f" and bool(np.isnan(column).any()):
            return math.nan, math.nan
        return column.min().item(), column.max().item()

    def lists(self) -> dict[str, list[Any]]:
        """Every column as a list of Python numbers (as the per-frame samples hold them), by
        field name in field order; made once per batch."""
        lists = self._lists
        if lists is None:
            if self._rows is not None:
                floats, ints, layout = self._rows
                lists = _list_builder(layout)(floats.tolist(), ints.tolist())
            else:
                lists = {name: c.tolist() for name, c in self.columns.items()}
            self._lists = lists
        return lists

    def column_list(self, name: str) -> list[Any]:
        """Column ``name`` as a list of Python numbers (the same as ``lists()[name]``), without
        the other columns' lists unless they are made already."""
        if self._lists is not None:
            return self._lists[name]
        return self[name].tolist()  # type: ignore[no-any-return]

    @property
    def columns(self) -> dict[str, Any]:
        """Every column by field name, in field order."""
        if self._columns is None:
            assert self._rows is not None
            self._columns = {name: self[name] for name in self._rows[2]}
        return self._columns

    def __len__(self) -> int:
        if self._rows is not None:
            return int(self._rows[0].shape[1])
        return int(self.columns["t_s"].shape[0])

    def __getitem__(self, name: str) -> Any:
        if self._columns is not None:
            return self._columns[name]
        assert self._rows is not None
        floats, ints, layout = self._rows
        src, row = layout[name]
        return floats[row] if src == "f" else ints[row] if src == "i" else ints[row] != 0

    def samples(self) -> list[SampleT]:
        """The samples as ``sample_type`` objects (Python numbers, as the per-frame path)."""
        return list(map(self.sample_type, *self.lists().values()))

    def sample(self, i: int) -> SampleT:
        """Sample ``i`` as a ``sample_type`` object (the same values as in :meth:`lists`;
        from a batch of rows without making its lists: ``latest`` is read every engine
        tick)."""
        if self._lists is None and self._rows is not None:
            floats, ints, layout = self._rows
            sample: SampleT = _sample_builder(layout)(self.sample_type, floats[:, i].tolist(),
                                                      ints[:, i].tolist())
            return sample
        return self.sample_type(*(column[i] for column in self.lists().values()))


_Builders = dict[int, tuple[Mapping[str, tuple[str, int]], Callable[..., Any]]]
_BUILDERS: _Builders = {}
_SAMPLE_BUILDERS: _Builders = {}


def _layout_values(layout: Mapping[str, tuple[str, int]], f: str, i: str,
                   as_bool: str) -> list[tuple[str, str]]:
    """``(field, expression)`` per entry of ``layout``, in order: ``f[row]`` for a float row,
    ``i[row]`` for an integer row, ``as_bool`` (formatted with ``i[row]``) for a bool row."""
    items = []
    for name, (src, row) in layout.items():
        if src not in ("f", "i", "b") or not name.isidentifier():
            raise ValueError(f"bad sample layout entry {name!r}: {(src, row)!r}")
        value = (f"{f}[{int(row)}]" if src == "f" else f"{i}[{int(row)}]" if src == "i"
                 else as_bool.format(f"{i}[{int(row)}]"))
        items.append((name, value))
    return items


def _cached(cache: _Builders, layout: Mapping[str, tuple[str, int]],
            make: Callable[[], str]) -> Callable[..., Any]:
    """The function ``eval(make())``, made once per layout (kept by the layout's id, with the
    layout itself, so that a new layout at a reused id is not given another's)."""
    entry = cache.get(id(layout))
    if entry is None or entry[0] is not layout:
        entry = cache[id(layout)] = (layout, eval(make()))  # our layout: checked in make
    return entry[1]


def _list_builder(layout: Mapping[str, tuple[str, int]]) -> Callable[[Any, Any], Any]:
    """``(float rows, int rows) -> {field: list}`` for ``layout``, generated once per layout
    (one dict display instead of a comprehension with tests: the hot path of every batch)."""
    return _cached(_BUILDERS, layout, lambda: "lambda fl, il: {" + ", ".join(
        f"{name!r}: {value}" for name, value in _layout_values(
            layout, "fl", "il", "list(map(bool, {}))")) + "}")


def _sample_builder(layout: Mapping[str, tuple[str, int]]) -> Callable[[Any, Any, Any], Any]:
    """``(sample_type, one column's floats, its ints) -> sample`` for ``layout``, generated
    once per layout (``latest`` makes one sample every engine tick)."""
    return _cached(_SAMPLE_BUILDERS, layout, lambda: "lambda T, f, n: T(" + ", ".join(
        value for _, value in _layout_values(layout, "f", "n", "bool({})")) + ")")
