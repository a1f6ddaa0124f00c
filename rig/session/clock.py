"""Clocks: who owns time in a session.

- :class:`AcceleratedClock` (bus spec ``sim``): the simulator owns time. ``sleep(dt)``
  advances in chunks of at most 10 ms of simulated time; per chunk: the pollers (the motor
  driver's ``poll(now)`` sends due MOTOR_CMD frames), ``sim.advance(chunk)``, then the host
  bus is drained synchronously (all waiting frames, no thread) into the listeners, then the tick
  hooks (``on_tick``: the runner's interlocks) run with the new time. Columnar path: a
  simulated rig with a ``column_sink`` hands the chunk's frames over as arrays instead of
  sending them on the bus; they reach each listener as one ``drivers.FrameBatch``
  (``on_frame_batch``; a listener without it gets ``can.Message`` objects), before the frames
  that did come over the bus (fault-mode and late frames, nothing else). No threads: a run is
  deterministic for a seed. Time is kept as integer nanoseconds, never ``t += dt``.
- :class:`WallClock` (any other bus): ``now()`` is ``time.time()`` (the time base of received
  frames), ``sleep`` sleeps in chunks of at most 5 ms and runs the tick hooks after each.

A tick hook that raises stops the ``sleep`` and the exception propagates to the caller.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import can
from can.interfaces.virtual import VirtualBus

from drivers import FrameBatch

TickHook = Callable[[float], None]
#: The wall clock's tick: its sleeps end this often to run the tick hooks.
CHUNK_S = 0.005
#: The accelerated clock's chunk: the most simulated time between two looks of the host at
#: the frames (the interlocks see every sample, at the latest this long after it).
ACCELERATED_CHUNK_S = 0.010


class Clock(Protocol):
    """What plans and the runner see of time."""

    def now(self) -> float: ...

    def sleep(self, dt_s: float) -> None: ...

    def on_tick(self, callback: TickHook) -> Callable[[], None]: ...


def _check_duration(dt_s: float) -> float:
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not math.isfinite(dt_s) \
            or dt_s < 0:
        raise ValueError(f"sleep duration must be a finite number >= 0 s, got {dt_s!r}")
    return float(dt_s)


class _Ticking:
    def __init__(self) -> None:
        self._ticks: list[TickHook] = []

    def on_tick(self, callback: TickHook) -> Callable[[], None]:
        """Call ``callback(now_s)`` after every chunk of a sleep; returns a remover."""
        self._ticks.append(callback)

        def remove() -> None:
            if callback in self._ticks:
                self._ticks.remove(callback)

        return remove

    def _run_ticks(self, now_s: float) -> None:
        for callback in list(self._ticks):
            callback(now_s)


class AcceleratedClock(_Ticking):
    """Simulated time driven by ``sleep``; see the module docstring."""

    def __init__(
        self,
        sim: Any,
        bus: can.BusABC,
        listeners: Sequence[can.Listener],
        pollers: Sequence[Callable[[float], Any]] = (),
        *,
        chunk_s: float = ACCELERATED_CHUNK_S,
    ) -> None:
        super().__init__()
        if not 0 < chunk_s <= ACCELERATED_CHUNK_S:
            raise ValueError(f"chunk_s must be in (0, {ACCELERATED_CHUNK_S}] s, got {chunk_s!r}")
        self.sim = sim
        self.bus = bus
        self.listeners = listeners  # live: the session's list (listeners may be added later)
        self.pollers = list(pollers)
        self._chunk_ns = round(chunk_s * 1e9)
        self._ns = round(float(getattr(sim, "time_s", 0.0)) * 1e9)
        self.frames_drained = 0
        # the host bus's receive queue when it is a python-can virtual bus: an empty one
        # means nothing to drain (checked without a call; what _batches would find)
        rx_queue = getattr(bus, "queue", None) if isinstance(bus, VirtualBus) else None
        self._rx_deque = getattr(rx_queue, "queue", None)
        self._columns: list[tuple[Any, ...]] = []
        if hasattr(sim, "column_sink"):
            sim.column_sink = self._columns.append

    def now(self) -> float:
        return self._ns / 1e9

    def sleep(self, dt_s: float) -> None:
        target = self._ns + round(_check_duration(dt_s) * 1e9)
        while self._ns < target:
            self._step(min(self._chunk_ns, target - self._ns))

    def _step(self, chunk_ns: int) -> None:
        now = self._ns / 1e9
        for poll in self.pollers:
            poll(now)
        self.sim.advance(chunk_ns / 1e9)
        self._ns += chunk_ns
        if self._columns:
            self._hand_over_columns()
        rx = self._rx_deque
        if rx is None or rx:
            self.drain()
        if self._ticks:
            self._run_ticks(self._ns / 1e9)

    def _hand_over_columns(self) -> None:
        """The frames the simulated rig handed over as arrays, to every listener at once."""
        parts = self._columns
        if len(parts) == 1:
            batch = FrameBatch(*parts[0])
        else:
            import numpy as np

            batch = FrameBatch(*(np.concatenate(cols) for cols in zip(*parts)))
        parts.clear()
        messages: list[can.Message] | None = None
        for listener in self.listeners:
            try:
                on_batch = getattr(listener, "on_frame_batch", None)
                if on_batch is not None:
                    on_batch(batch)
                    continue
                if messages is None:
                    messages = batch.messages()
                handle = listener.on_message_received
                for msg in messages:
                    handle(msg)
            except Exception as err:  # like can.Notifier: the listener's on_error
                listener.on_error(err)
        self.frames_drained += len(batch)

    def drain(self) -> int:
        """Hand every frame waiting on the host bus to the listeners; returns how many."""
        n = 0
        handlers = None
        for batch in self._batches():
            n += len(batch)
            # bound once per drain, frame-major order as before (every listener sees frame i
            # before any sees frame i + 1)
            if handlers is None:
                handlers = [(listener.on_message_received, listener)
                            for listener in self.listeners]
            for msg in batch:
                for handle, listener in handlers:
                    try:
                        handle(msg)
                    except Exception as err:  # like can.Notifier: the listener's on_error
                        listener.on_error(err)
        self.frames_drained += n
        return n

    def _batches(self) -> Iterator[list[can.Message]]:
        """The waiting frames, in order, in batches.

        The host bus of an accelerated session is a python-can virtual bus on a private
        channel that only this (single) thread reads: its queue is taken whole, which is
        several times cheaper than one ``bus.recv(timeout=0)`` per frame. Any other bus
        (or one with filters) goes through ``recv``.
        """
        bus = self.bus
        rx_queue = getattr(bus, "queue", None)
        if isinstance(bus, VirtualBus) and not bus.filters and rx_queue is not None:
            while rx_queue.queue:  # (an unlocked peek: only this thread takes from it)
                with rx_queue.mutex:
                    batch = list(rx_queue.queue)
                    rx_queue.queue.clear()
                    rx_queue.not_full.notify_all()
                if not batch:
                    return
                yield batch
            return
        else:
            while (msg := bus.recv(timeout=0)) is not None:
                yield [msg]


class WallClock(_Ticking):
    """Real time. ``check`` (e.g. the session's Notifier health) runs after every chunk."""

    def __init__(self, check: Callable[[], None] | None = None, *, chunk_s: float = CHUNK_S):
        super().__init__()
        self._check = check
        self._chunk_s = chunk_s

    def now(self) -> float:
        return time.time()

    def sleep(self, dt_s: float) -> None:
        deadline = time.monotonic() + _check_duration(dt_s)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(self._chunk_s, remaining))
            if self._check is not None:
                self._check()
            self._run_ticks(self.now())
