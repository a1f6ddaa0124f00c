"""Where a run's events and results go, by declaration: a ``required`` sink (the recorder)
failing stops the run safely (:class:`SinkFailed`), an ``optional`` one (the live view)
failing is logged and dropped."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from rig.errors import RigError
from rig.run.interlocks import Trip

log = logging.getLogger("rig.run.sinks")


class AbortRun(RigError):
    """The run must end now (safely)."""

    def __init__(self, reason: str, trip: Trip | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.trip = trip


class SinkFailed(AbortRun):
    """A required sink (the recorder) failed: the run stops safely."""


class EventSink(Protocol):
    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None: ...

    def step_result(self, result: Mapping[str, Any]) -> None: ...

    def flush(self) -> None: ...


class Sinks:
    """Where events and results go. A ``required`` sink failing stops the run
    (:class:`SinkFailed`); an ``optional`` one failing is logged and dropped."""

    def __init__(self, required: Sequence[Any] = (), optional: Sequence[Any] = ()) -> None:
        self.required = list(required)
        self.optional = list(optional)
        self.failed: list[tuple[Any, BaseException]] = []

    def _each(self, what: str, call: Callable[[Any], None]) -> None:
        for sink in self.required:
            try:
                call(sink)
            except Exception as err:
                raise SinkFailed(f"required sink {type(sink).__name__} failed ({what}): "
                                 f"{err}") from err
        for sink in list(self.optional):
            try:
                call(sink)
            except Exception as err:
                log.warning("optional sink %s failed (%s), dropped: %s", type(sink).__name__,
                            what, err)
                self.failed.append((sink, err))
                self.optional.remove(sink)

    def event(self, kind: str, t_s: float | None, **fields: Any) -> None:
        self._each("event", lambda s: s.event(kind, t_s, **fields))

    def step_result(self, result: Mapping[str, Any]) -> None:
        self._each("step_result", lambda s: s.step_result(result))

    def flush(self) -> None:
        self._each("flush", lambda s: s.flush() if hasattr(s, "flush") else None)


class ListSink:
    """Keeps events and results in memory (tests)."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []
        self.results: list[dict[str, Any]] = []

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        self.events.append({"kind": kind, "t_s": t_s, **fields})

    def step_result(self, result: Mapping[str, Any]) -> None:
        self.results.append(dict(result))

    def flush(self) -> None:
        pass
