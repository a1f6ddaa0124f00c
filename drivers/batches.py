"""Columns of the columnar path: received frames (:class:`FrameBatch`) and the samples decoded
from them (:class:`SampleBatch`)."""

from __future__ import annotations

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
    """

    __slots__ = ("columns", "sample_type")

    def __init__(self, sample_type: type[SampleT], columns: dict[str, Any]) -> None:
        self.sample_type = sample_type
        self.columns = columns

    def __len__(self) -> int:
        return int(self.columns["t_s"].shape[0])

    def __getitem__(self, name: str) -> Any:
        return self.columns[name]

    def samples(self) -> list[SampleT]:
        """The samples as ``sample_type`` objects (Python numbers, as the per-frame path)."""
        return list(map(self.sample_type, *(c.tolist() for c in self.columns.values())))

    def sample(self, i: int) -> SampleT:
        """Sample ``i`` as a ``sample_type`` object."""
        return self.sample_type(*(c[i].item() for c in self.columns.values()))
