"""The accelerated session's chunks, decoded by one compiled call (:class:`ChunkDecoder`).

The simulated rig hands over every chunk (10 ms: about 40 frames of 14 ids) as arrays
(:class:`drivers.batches.FrameBatch`). Frame by frame in Python that costs a few
microseconds a frame; numpy per id costs more than it saves on so few frames. Here one call
of :func:`drivers._chunk_kernel.decode_chunk` decodes the whole chunk, times it and converts
it, and each driver publishes one :class:`drivers.batches.SampleBatch` per route.

One source of the rules: the compiled loop does only the common case (every value in range,
nothing saturated, the next counter, in time; a device status other than OK is counted as
the hooks count it), with the per-frame hooks' formulas; the first frame
that is anything else, and the rest of its chunk, go to the per-frame path
(:meth:`drivers.DriverSet._on_rows`), which owns every rule, error and count. While the
compiled loop runs, the sample clocks' and drivers' state lives in its arrays; it is written
back (:meth:`ChunkDecoder.release`) before any frame takes the per-frame path, so the two
never disagree (tested sample for sample, counts included, on a stream with losses,
repeats, wrong lengths and unknown ids).

What each driver contributes is its ``_chunk_rule(route)``: the kind of rule, its constants
(calibration, limits) and the sample class, or None for a route that always takes the
per-frame path; and ``_chunk_take``/``_chunk_release`` for its own state (an encoder's count,
the dynamometer's pending DYN_FXY).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.batches import FrameBatch, SampleBatch

if TYPE_CHECKING:
    from drivers.base import DeviceDriver, Route

#: Kinds of compiled rule (the codes of ``drivers._chunk_kernel``; kept here so that the
#: drivers can name them without importing numba).
K_SLOW, K_ENC, K_FXY, K_FZMZ, K_EDDY, K_LVDT, K_LOAD, K_MOTOR, K_HB = range(9)

#: Where the compiled loop writes each sample field: (name, "f"/"i"/"b", column) in the
#: sample dataclass's field order ("b": a 0/1 integer column published as bool).
_COLUMNS: dict[int, tuple[tuple[str, str, int], ...]] = {
    K_ENC: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0),
            ("angle_rad", "f", 2), ("speed_rad_s", "f", 3), ("status", "i", 1)),
    K_FZMZ: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0), ("fx_N", "f", 2),
             ("fy_N", "f", 3), ("fz_N", "f", 4), ("mz_Nm", "f", 5), ("saturated", "b", 1),
             ("status", "i", 2)),
    K_EDDY: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0), ("x_m", "f", 2),
             ("y_m", "f", 3), ("x_V", "f", 4), ("y_V", "f", 5), ("status", "i", 1)),
    K_LVDT: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0),
             ("position_m", "f", 2), ("voltage_V", "f", 3), ("status", "i", 1)),
    K_LOAD: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0), ("force_N", "f", 2),
             ("signal_mV", "f", 3), ("status", "i", 1)),
    K_MOTOR: (("t_s", "f", 0), ("rx_time_s", "f", 1), ("counter", "i", 0),
              ("speed_rad_s", "f", 2), ("torque_Nm", "f", 3), ("state", "i", 1),
              ("status", "i", 2), ("fault_code", "i", 3)),
}
#: The same as :meth:`drivers.batches.SampleBatch.from_rows` layouts
COLUMNS: dict[int, dict[str, tuple[str, int]]] = {
    kind: {name: (src, c) for name, src, c in fields} for kind, fields in _COLUMNS.items()}
#: The signals (in the route's order) each kind needs integral (int in the samples) and
#: non-integral (float); a DBC that differs makes the route take the per-frame path.
_INTEGRAL: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {
    K_ENC: ((0, 2, 3), (1,)),
    K_FXY: ((2, 3, 4), (0, 1)),
    K_FZMZ: ((2, 3, 4), (0, 1)),
    K_EDDY: ((2, 3), (0, 1)),
    K_LVDT: ((1, 2), (0,)),
    K_LOAD: ((1, 2), (0,)),
    K_MOTOR: ((2, 3, 4, 5), (0, 1)),
    K_HB: ((0, 1), ()),
}


class ChunkDecoder:
    """The compiled decoding of a :class:`drivers.DriverSet`'s chunks (see the module)."""

    def __init__(self, routes: Mapping[int, tuple[DeviceDriver[Any], Route]]) -> None:
        from drivers import _chunk_kernel as kern

        self._kern = kern
        entries: list[tuple[DeviceDriver[Any], Route, int, tuple[float, ...]]] = []
        sample_types: dict[int, Any] = {}
        for _, (driver, route) in sorted(routes.items()):
            rule = driver._chunk_rule(route)
            kind, consts, sample_type = (K_SLOW, (), None) if rule is None else rule
            if kind != K_SLOW and not self._fits(route, kind):
                kind, consts = K_SLOW, ()
            sample_types[len(entries)] = sample_type
            entries.append((driver, route, kind, tuple(consts)))
        nr = len(entries)
        self.route_of_id = np.full(2048, -1, dtype=np.int64)
        self.par = np.zeros((nr, kern.NPAR))
        self.sig = np.zeros((nr, kern.MAXSIG, kern.NSIGPAR))
        self.st = np.zeros((nr, kern.NSTATE))
        self.cnt = np.zeros((nr, kern.NCNT))
        self._entries = entries
        for r, (_, route, kind, consts) in enumerate(entries):
            self.route_of_id[route.codec.frame_id] = r
            self.par[r, kern.P_KIND] = kind
            self.par[r, kern.P_LENGTH] = route.length
            self.par[r, kern.P_NSIG] = len(route.signals)
            self.par[r, kern.P_PARTNER] = -1
            self.par[r, kern.P_C0:kern.P_C0 + len(consts)] = consts
            for j, name in enumerate(route.signals):
                s = route.codec.signal(name)
                checked = route.range_flag and s.needs_range_check()
                self.sig[r, j] = (s.shift, s.length, s.big_endian, s.signed, s.is_integer,
                                  s.scale, s.offset,
                                  s.minimum if checked and s.minimum is not None else -math.inf,
                                  s.maximum if checked and s.maximum is not None else math.inf)
        for r, (driver, _, kind, _) in enumerate(entries):
            if kind == K_FXY:  # the pending DYN_FXY lives on the same driver's DYN_FZMZ route
                partner = [p for p, (d, _, k, _) in enumerate(entries) if d is driver
                           and k == K_FZMZ]
                if len(partner) == 1:
                    self.par[r, kern.P_PARTNER] = partner[0]
                else:
                    self.par[r, kern.P_KIND] = K_SLOW
        # per driver: its data routes, heartbeat routes and publishing routes
        self._by_driver: list[tuple[DeviceDriver[Any], list[int], list[int],
                                    list[tuple[int, Any, dict[str, tuple[str, int]]]]]] = []
        for driver in dict.fromkeys(d for d, *_ in entries):
            data, beats, publish = [], [], []
            for r, (d, _, kind, _) in enumerate(entries):
                if d is not driver or self.par[r, kern.P_KIND] == K_SLOW:
                    continue
                if kind == K_HB:
                    beats.append(r)
                    continue
                data.append(r)
                if kind in COLUMNS:
                    publish.append((r, sample_types[r], COLUMNS[kind]))
            if data or beats:
                self._by_driver.append((driver, data, beats, publish))
        #: the last chunk's output arrays (``fout[r, column, row]``), fresh ones per chunk
        self.fout = self.iout = np.zeros((nr, 0, 0))
        #: and the extremes of its float columns (``ext[r, 0 least | 1 greatest, column]``)
        self.ext = np.zeros((nr, 2, 0))
        self._deliver = _deliverer(self._by_driver, self._flag)
        #: True while the clocks' and drivers' state lives in the arrays (see the module)
        self.owns_state = False
        #: frames handled by the compiled loop, and chunks it handed (partly) back
        self.frames_compiled = 0
        self.handed_back = 0

    @staticmethod
    def _fits(route: Route, kind: int) -> bool:
        integral, real = _INTEGRAL[kind]
        layouts = [route.codec.signal(n) for n in route.signals]
        if len(layouts) > 7 or any(s.length > 32 for s in layouts):
            return False
        if kind == K_HB:
            return route.kind == "heartbeat" and len(layouts) == 2
        if route.kind != "data" or route.clock is None:
            return False
        return (max(integral + real) < len(layouts)
                and all(layouts[j].is_integer for j in integral)
                and not any(layouts[j].is_integer for j in real))

    # ----- state -----------------------------------------------------------------------
    def take(self) -> None:
        """Copy the clocks' and drivers' state into the arrays (the compiled loop owns it)."""
        kern = self._kern
        st = self.st
        for r, (driver, route, _, _) in enumerate(self._entries):
            clock = route.clock
            if clock is not None:
                st[r, :kern.S_D0] = (math.nan if clock.t_first_s is None else clock.t_first_s,
                                     clock.k, clock.last_counter, clock.last_rx_s,
                                     clock.period_s, clock.modulo, clock.next_max_elapsed)
            if self.par[r, kern.P_KIND] != K_SLOW:
                driver._chunk_take(route, st[r, kern.S_D0:])
        self.owns_state = True

    def release(self) -> None:
        """Write the arrays' state back to the clocks and drivers (the per-frame path's)."""
        if not self.owns_state:
            return
        kern = self._kern
        for r, (driver, route, _, _) in enumerate(self._entries):
            clock = route.clock
            row = self.st[r].tolist()
            if clock is not None:
                clock.t_first_s = None if math.isnan(row[0]) else row[0]
                clock.k = int(row[kern.S_K])
                clock.last_counter = int(row[kern.S_LAST_COUNTER])
                clock.last_rx_s = row[kern.S_LAST_RX]
            if self.par[r, kern.P_KIND] != K_SLOW:
                driver._chunk_release(route, row[kern.S_D0:])
        self.owns_state = False

    @staticmethod
    def _flag(driver: DeviceDriver[Any], bad: int, undefined: int, saturated: int,
              status: int) -> None:
        """The per-frame hooks' ``_flag(False, False, status)`` of ``bad`` frames."""
        health = driver.health
        health.status_not_ok += bad
        if undefined:
            health.out_of_range += undefined
            driver._note("out_of_range", "%s: value out of range (status %d)", driver.name,
                         status)
        if saturated:
            health.saturated += saturated
            driver._note("saturated", "%s: saturated", driver.name)

    # ----- a chunk -----------------------------------------------------------------------
    def run(self, frames: FrameBatch) -> int:
        """The compiled loop over ``frames``: returns how many frames, from the first on, it
        handled (the caller hands the rest to the per-frame path, after :meth:`release`);
        :meth:`deliver` then publishes them. If it raises (it does so before it starts: a
        numba that cannot load or type the call), nothing of ``frames`` was handled and
        :meth:`release` gives the state after the chunks before."""
        n = len(frames)
        if not self.owns_state:
            self.take()
        cnt = self.cnt
        cnt[:] = 0.0
        nr = cnt.shape[0]
        kern = self._kern
        # fresh output arrays (a route has at most n rows): the batches are views of them
        self.fout = fout = np.empty((nr, kern.NF, n))
        self.iout = iout = np.empty((nr, kern.NI, n), dtype=np.int64)
        self.ext = ext = np.empty((nr, 2, kern.NF))
        done = int(kern.decode_chunk(frames.timestamp, frames.arbitration_id, frames.dlc,
                                     frames.data, self.route_of_id, self.par, self.sig,
                                     self.st, fout, iout, cnt, ext))
        self.frames_compiled += done
        if done < n:
            self.handed_back += 1
        return done

    def deliver(self, done: int) -> None:
        """Count and publish what :meth:`run` handled: per driver its frame and heartbeat
        counts, receive times, and one sample batch per route (:func:`_deliverer`)."""
        if done == 0:
            return
        # the chunk's output arrays are its own (fresh ones per chunk, never written
        # again): each batch is a view of them
        self._deliver(self.cnt.tolist(), self.fout, self.iout, self.ext)


def _deliverer(by_driver: list[tuple[DeviceDriver[Any], list[int], list[int],
                                     list[tuple[int, Any, dict[str, tuple[str, int]]]]]],
               flag: Callable[..., None]) -> Callable[[list[list[float]], Any, Any, Any], None]:
    """``deliver(counts, fout, iout, ext)`` for one decoder's routes, as straight-line code.

    Per driver, in order: for each data route with frames, ``health.frames``, the receive
    time of its last frame (``last_rx_s``: the route whose last frame came last) and the
    status counts (:meth:`ChunkDecoder._flag`); for each heartbeat route with beats,
    ``health.heartbeats``, ``node_state`` and ``last_heartbeat_rx_s``; then one
    :class:`SampleBatch` per route with rows, to ``_publish_batch``. This runs once per
    chunk (about 300,000 times in the full protocol), so the loops over drivers and
    routes are unrolled once here, with the route numbers as constants (the rules are the
    same as written out; tested against per-frame delivery, counts included).
    """
    env: dict[str, Any] = {"flag": flag, "from_rows": SampleBatch.from_rows}
    lines = ["def deliver(counts, fout, iout, ext):"]
    for k, (driver, data, beats, publish) in enumerate(by_driver):
        d = f"d{k}"
        env[d] = driver
        if data:
            lines.append("    last = -1.0")
        for r in data:
            lines += [f"    row = counts[{r}]",
                      "    if row[1]:",
                      f"        {d}.health.frames += int(row[1])",
                      "        if row[2] > last:",
                      "            last = row[2]",
                      f"            {d}.last_rx_s = row[3]",
                      "        if row[5]:",
                      f"            flag({d}, int(row[5]), int(row[6]), int(row[7]), int(row[8]))"]
        for r in beats:
            lines += [f"    row = counts[{r}]",
                      "    if row[0]:",
                      f"        {d}.health.heartbeats += int(row[0])",
                      f"        {d}.node_state = int(row[4])",
                      f"        {d}.last_heartbeat_rx_s = row[3]"]
        for r, sample_type, columns in publish:
            env[f"t{r}"], env[f"c{r}"] = sample_type, columns
            lines += [f"    n = int(counts[{r}][0])",
                      "    if n:",
                      f"        {d}._publish_batch(from_rows(t{r}, fout[{r}, :, :n], "
                      f"iout[{r}, :, :n], c{r}, ext[{r}]))"]
    if len(lines) == 1:
        lines.append("    return")
    exec(compile("\n".join(lines), f"<drivers.chunks deliver {len(by_driver)} drivers>",
                 "exec"), env)  # our own code: route numbers and names only
    return env["deliver"]  # type: ignore[no-any-return]
