"""Device sample times from a rolling counter (:class:`SampleClock`): the one implementation,
used per frame by the drivers, per batch on the columnar path and by ``rig analyze``."""

from __future__ import annotations

from typing import Any


class SampleClock:
    """Rebuilds device sample times from a rolling 8-bit counter.

    ``t_s = t_first + k * period_s`` where ``k`` is the unwrapped counter and ``t_first`` the
    receive time of the first frame. Gaps of more than one counter wrap are resolved with the
    receive times (a silent node for 1 s at 1 kHz is 1000 lost frames, not 1000 mod 256).
    """

    __slots__ = ("k", "last_counter", "last_rx_s", "modulo", "next_max_elapsed", "period_s",
                 "t_first_s")

    def __init__(self, period_s: float, modulo: int = 256) -> None:
        self.period_s = period_s
        self.modulo = modulo
        #: For the next counter (step 1): the most periods since the last frame before the
        #: receive times are trusted instead (``elapsed > step + modulo // 2``).
        self.next_max_elapsed = 1 + modulo // 2
        self.t_first_s: float | None = None
        self.k = 0
        self.last_counter = 0
        self.last_rx_s = 0.0

    def reset(self) -> None:
        self.t_first_s = None
        self.k = 0

    def update(self, counter: int, rx_s: float) -> tuple[float, int] | None:
        """``(t_s, lost)`` for a frame, or None for a repeated/out-of-order counter."""
        if self.t_first_s is None:
            self.t_first_s = rx_s
            self.k = 0
            self.last_counter = counter
            self.last_rx_s = rx_s
            return rx_s, 0
        modulo = self.modulo
        step = (counter - self.last_counter) % modulo
        elapsed = (rx_s - self.last_rx_s) / self.period_s
        half = modulo // 2
        if elapsed > step + half:  # more than a wrap went by: trust the receive times
            step += modulo * round((elapsed - step) / modulo)
        elif step == 0 or (step > half and elapsed < step - half):
            return None  # repeated counter, or an older frame arriving late (out of order)
        self.k += step
        self.last_counter = counter
        self.last_rx_s = rx_s
        return self.t_first_s + self.k * self.period_s, step - 1

    def update_many(self, counters: Any, rx_s: Any) -> tuple[Any, Any]:
        """:meth:`update` for a whole array of frames: ``(t_s, kept)`` where ``kept`` marks the
        frames :meth:`update` would time (the others are repeated or out-of-order counters) and
        ``t_s`` holds their sample times. Vectorised (numpy) when no frame is rejected, else
        frame by frame through :meth:`update`; both give the same numbers (tested)."""
        import numpy as np

        c = np.asarray(counters, dtype=np.int64)
        rx = np.asarray(rx_s, dtype=np.float64)
        n = c.size
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=bool)
        modulo = self.modulo
        t_first = self.t_first_s
        if t_first is not None:  # the common case: every frame the next counter, in time
            c_last = int(c[-1])
            if (c_last - self.last_counter) % modulo == n % modulo and (
                    float(rx[-1]) - self.last_rx_s) / self.period_s <= n + modulo // 2:
                d = np.diff(c, prepend=self.last_counter) % modulo
                gaps = np.diff(rx, prepend=self.last_rx_s) / self.period_s
                if bool((d == 1).all()) and float(gaps.max()) <= self.next_max_elapsed:
                    k = np.arange(self.k + 1, self.k + n + 1)
                    self.k += n
                    self.last_counter = c_last
                    self.last_rx_s = float(rx[-1])
                    return t_first + k * self.period_s, np.ones(n, dtype=bool)
        half = modulo // 2
        if self.t_first_s is None:
            prev_c = np.concatenate(([c[0]], c[:-1]))
            prev_rx = np.concatenate(([rx[0]], rx[:-1]))
        else:
            prev_c = np.concatenate(([self.last_counter], c[:-1]))
            prev_rx = np.concatenate(([self.last_rx_s], rx[:-1]))
        step = (c - prev_c) % modulo
        elapsed = (rx - prev_rx) / self.period_s
        wrap = elapsed > step + half
        step = np.where(wrap, step + modulo * np.round((elapsed - step) / modulo).astype(np.int64),
                        step)
        rejected = ~wrap & ((step == 0) | ((step > half) & (elapsed < step - half)))
        first = self.t_first_s is None
        if first:
            rejected[0] = False
            step[0] = 0
        if rejected.any():  # the reference frame changes after a rejection: go one by one
            times: Any = np.empty(n)
            kept = np.zeros(n, dtype=bool)
            for i, (ci, ri) in enumerate(zip(c.tolist(), rx.tolist())):
                timed = self.update(ci, ri)
                if timed is not None:
                    times[i] = timed[0]
                    kept[i] = True
            return times[kept], kept
        if first:
            self.t_first_s = float(rx[0])
            self.k = 0
        k = self.k + np.cumsum(step)
        t_first = self.t_first_s
        assert t_first is not None
        self.k = int(k[-1])
        self.last_counter = int(c[-1])
        self.last_rx_s = float(rx[-1])
        times = t_first + k * self.period_s
        if first:
            times[0] = rx[0]  # update() returns the receive time itself for the first frame
        return times, np.ones(n, dtype=bool)
