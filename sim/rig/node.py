"""The simulated rig as a node on a python-can bus.

:class:`SimulatedRig` owns the plant (:mod:`sim.rig.kernel`) and speaks the frames of
``config/aberdeen.dbc``: it receives MOTOR_CMD and sends every device's periodic frames,
encoded with its own codec built from the DBC (it never imports ``drivers``).

Two ways to run it:

- accelerated (the simulator owns time): the caller opens the bus with
  ``preserve_timestamps=True`` and calls :meth:`SimulatedRig.advance`; every frame due in the
  interval is sent at once, stamped with its simulated sample time;
- real time: :meth:`SimulatedRig.run_realtime` paces the same frames to the wall clock and
  reports how late they went out against their schedule.
"""

from __future__ import annotations

import errno
import heapq
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from sim.errors import ConfigError
from sim.rig import kernel as K
from sim.rig.codec import build_layouts, layout_tables, value_table
from sim.rig.config import GRAVITY_M_PER_S2, PlantParams, RigCalibration
from sim.rig.faults import DEVICE_NAMES, Fault, coerce_faults, faults_from_config
from sim.rig.frames import FAST_PATH, make_frame, make_handed_over_frame

# Messages in kernel order with their signal slots (data slots first, then status, counter).
BINDINGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("MOTOR_STATUS", ("Motor_ActualSpeed", "Motor_Torque", "Motor_State", "Motor_Status",
                      "Motor_FaultCode", "Motor_Counter")),
    ("DYN_FXY", ("Dyn_FxCharge", "Dyn_FyCharge", "Dyn_FxySat", "Dyn_Fxy_Status", "Dyn_Fxy_Counter")),
    ("DYN_FZMZ", ("Dyn_FzCharge", "Dyn_MzCharge", "Dyn_FzMzSat", "Dyn_FzMz_Status",
                  "Dyn_FzMz_Counter")),
    ("ENC_TOP", ("EncTop_Count", "EncTop_Speed", "EncTop_Status", "EncTop_Counter")),
    ("ENC_BOT", ("EncBot_Count", "EncBot_Speed", "EncBot_Status", "EncBot_Counter")),
    ("EDDY_XY", ("Eddy_XVoltage", "Eddy_YVoltage", "Eddy_Status", "Eddy_Counter")),
    ("LVDT", ("Lvdt_Voltage", "Lvdt_Status", "Lvdt_Counter")),
    ("LOADCELL", ("Load_Signal", "Load_Status", "Load_Counter")),
    ("HB_MOTOR", ("Motor_HbState", "Motor_HbCounter")),
    ("HB_DYNO", ("Dyn_HbState", "Dyn_HbCounter")),
    ("HB_ENC_TOP", ("EncTop_HbState", "EncTop_HbCounter")),
    ("HB_ENC_BOT", ("EncBot_HbState", "EncBot_HbCounter")),
    ("HB_EDDY", ("Eddy_HbState", "Eddy_HbCounter")),
    ("HB_LVDT", ("Lvdt_HbState", "Lvdt_HbCounter")),
    ("HB_LOADCELL", ("Load_HbState", "Load_HbCounter")),
)
DATA_SLOTS = (2, 3, 3, 2, 2, 2, 1, 1, 0, 0, 0, 0, 0, 0, 0)  # slots a stuck sensor freezes
MESSAGE_DEVICE = (0, 1, 1, 2, 3, 4, 5, 6, 0, 1, 2, 3, 4, 5, 6)  # device index of each message
COMMAND_SIGNALS = (
    "MotorCmd_TargetSpeed", "MotorCmd_Enable", "MotorCmd_QuickStop", "MotorCmd_FaultReset",
    "MotorCmd_Accel", "MotorCmd_Heartbeat",
)
SEND_RETRIES = 200  # a full socketcan transmit queue (errno 105): retry every 0.5 ms for 0.1 s
SEND_RETRY_SLEEP_S = 0.0005
NOISE_BLOCK_TICKS = 2000  # noise rows drawn at once (2 s of ticks)
MAX_CHUNK_TICKS = 10  # the kernel is called for at most 10 ms of simulated time at once
MAX_CHUNK_FRAMES = MAX_CHUNK_TICKS * K.N_MESSAGES  # at most one frame per message and tick
#: rows of one block of frame columns (about 2 s of frames); the columnar hand-over gives
#: out slices of the block, which are never written again (see ``_emit``)
COLUMN_BLOCK_ROWS = 8192
#: the kernel's integer codes, by the DBC's names (VAL_ tables of MOTOR_STATUS); checked
#: against the DBC when a rig is built, so the DBC stays the one source of the names
KERNEL_STATES = {"DISABLED": K.ST_DISABLED, "READY": K.ST_READY, "RUNNING": K.ST_RUNNING,
                 "QUICK_STOP": K.ST_QUICK_STOP, "FAULT": K.ST_FAULT}
KERNEL_FAULTS = {"NONE": K.FAULT_NONE, "HEARTBEAT_LOST": K.FAULT_HEARTBEAT_LOST,
                 "OVERCURRENT": K.FAULT_OVERCURRENT, "OVERSPEED": K.FAULT_OVERSPEED,
                 "BUS_OFF": K.FAULT_BUS_OFF}
_VALUE_FAULTS = ("stuck_sensor", "noise_burst", "torque_spike")
_FRAME_FAULTS = ("dropped_frames", "silent_node", "late_frames", "bus_off")
_INF = math.inf


@dataclass(frozen=True, slots=True)
class RealtimeReport:
    """What a real-time run did: frames sent and their lateness against the schedule."""

    sim_duration_s: float
    wall_s: float
    frames: int
    p50_lateness_s: float
    p99_lateness_s: float
    max_lateness_s: float
    #: simulated seconds per wall second of the run
    time_scale: float = 1.0
    #: times the schedule slipped (``max_lag_s``) and the wall seconds it slipped by in all
    slips: int = 0
    slipped_s: float = 0.0


@dataclass(frozen=True, slots=True)
class PlantState:
    """The plant's true physical state (for tests and diagnostics; never sent on the bus)."""

    t_s: float
    motor_speed_rad_s: float
    bit_speed_rad_s: float
    motor_angle_rad: float
    bit_angle_rad: float
    motor_torque_Nm: float
    tob_Nm: float
    bit_force_N: float
    wob_static_N: float
    cutting_force_N: float
    contact_force_N: float
    depth_of_cut_m: float
    axial_position_m: float
    axial_speed_m_s: float
    lateral_force_x_N: float
    lateral_force_y_N: float
    motor_state: str
    fault_code: str


class SimulatedRig:
    """A simulated Aberdeen rig: plant and sensor models speaking the DBC on ``bus``.

    ``rig_config`` is the validated ``config/rig.yaml`` mapping (calibration, limits, WOB disks),
    ``plant_config`` the validated ``config/sim.yaml`` (``rig.config.sim.load_plant_config``:
    ``sim`` reads no file). Faults come
    from ``plant_config["faults"]`` plus ``faults`` (:class:`Fault`, spec strings or mappings).
    The bus and database belong to the caller; :meth:`close` does not shut the bus down.
    """

    def __init__(
        self,
        bus: Any,
        db: Any,
        rig_config: Mapping[str, Any],
        plant_config: Mapping[str, Any],
        seed: int = 0,
        faults: Iterable[Fault | str | Mapping[str, Any]] = (),
    ) -> None:
        self._bus = bus
        self.calibration = RigCalibration.from_rig_config(rig_config)
        raw = plant_config
        self.params = PlantParams.from_config(raw)
        source = str(raw.get("_file", "sim.yaml"))
        self.faults: list[Fault] = faults_from_config(raw.get("faults"), source)
        self.faults.extend(coerce_faults(faults))
        self._layouts = build_layouts(db)
        self._lf, self._li = layout_tables(self._layouts, BINDINGS)
        self._ids = [self._layouts[name].frame_id for name, _ in BINDINGS]
        self._dlcs = [self._layouts[name].length for name, _ in BINDINGS]
        #: accelerated mode: when set, :meth:`advance` hands the frames (when no frame fault is
        #: active) to ``column_sink((timestamp_s, arbitration_id, dlc, data))`` as arrays
        #: instead of sending them on the bus (the columnar path of the in-process session);
        #: the arrays are the receiver's to keep (never written again, see :meth:`_columns`)
        self.column_sink: Callable[[tuple[np.ndarray, ...]], None] | None = None
        periods = [self._period_ticks(name) for name, _ in BINDINGS]
        #: the kernel's message table (columns ``K.MT_*``)
        self._messages = np.zeros((K.N_MESSAGES, K.N_MT), dtype=np.int64)
        self._messages[:, K.MT_PERIOD] = periods
        self._messages[:, K.MT_DATA] = DATA_SLOTS
        self._messages[:, K.MT_ID] = self._ids
        self._messages[:, K.MT_DLC] = self._dlcs
        self._cmd_layout = self._layouts["MOTOR_CMD"]
        self._cmd_id = self._cmd_layout.frame_id
        self._decode_command = self._cmd_layout.decoder(COMMAND_SIGNALS)
        self.state_names = value_table(db, "MOTOR_STATUS", "Motor_State")
        self.fault_names = value_table(db, "MOTOR_STATUS", "Motor_FaultCode")
        _check_codes(self.state_names, KERNEL_STATES, "MOTOR_STATUS.Motor_State")
        _check_codes(self.fault_names, KERNEL_FAULTS, "MOTOR_STATUS.Motor_FaultCode")
        for name in COMMAND_SIGNALS:
            if name not in self._cmd_layout.signals:
                raise ConfigError("aberdeen.dbc", f"MOTOR_CMD.{name}", "a signal of MOTOR_CMD", "missing")
        self._h = self.params.substep_s
        self._spt = self.params.substeps_per_tick
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros((0, K.N_NOISE))
        self._noise_next = 0
        self._noise_rows_n = 0
        self._fault_rng = np.random.default_rng([seed, 1])
        self._init_state()
        self._disk_stack = -1
        self.set_disk_stack(self.params.initial_stack)
        self._pending_s = 0.0
        self._commands: list[tuple[float, list[float]]] = []
        self._late: list[tuple[float, int, Any]] = []
        self._late_seq = 0
        self._fault_started: set[int] = set()
        self._fault_ended: set[int] = set()
        self._realtime_epoch: float | None = None
        self._reusable_frames = (
            [make_frame(0.0, i, bytes(d)) for i, d in zip(self._ids, self._dlcs)]
            if FAST_PATH and isinstance(bus, VirtualBus)
            else None
        )
        # the receive queue of a python-can virtual bus, peeked at before recv (an empty
        # deque: nothing arrived, no recv call); None for any other bus
        rx = getattr(bus, "queue", None) if isinstance(bus, VirtualBus) else None
        self._rx_deque = getattr(rx, "queue", None) if rx is not None else None
        self._closed = False
        self._warm_up()
        self.frames_sent = 0
        self.frames_dropped = 0
        self.commands_received = 0

    # ---- set-up --------------------------------------------------------------------------
    def _period_ticks(self, name: str) -> int:
        cycle = self._layouts[name].cycle_time_s
        if cycle is None:
            raise ConfigError("aberdeen.dbc", f"{name}.GenMsgCycleTime", "a cycle time in ms", None)
        ticks = cycle / (self._h_tick())
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            raise ConfigError("aberdeen.dbc", f"{name}.GenMsgCycleTime", "a whole number of ms", cycle)
        return round(ticks)

    def _h_tick(self) -> float:
        return self.params.substep_s * self.params.substeps_per_tick

    def _init_state(self) -> None:
        p, c = self.params, self.calibration
        self._S = np.zeros(K.N_S)
        self._Q = np.zeros(K.N_Q, dtype=np.int64)
        self._Q[K.Q_HB] = -1
        self._S[K.S_ACCEL] = p.max_accel_rad_s2
        P = np.zeros(K.N_P)
        P[K.P_H] = p.substep_s
        P[K.P_SPT] = p.substeps_per_tick
        P[K.P_JM] = p.motor_inertia
        P[K.P_WMAX] = p.max_speed_rad_s
        P[K.P_TMAX] = p.max_torque_Nm
        P[K.P_AMAX] = p.max_accel_rad_s2
        P[K.P_QSDEC] = p.quick_stop_decel_rad_s2
        P[K.P_KP] = p.speed_kp
        P[K.P_KI] = p.speed_ki
        P[K.P_WDOG] = p.watchdog_timeout_s
        P[K.P_FLEX] = 1.0 if p.flexible else 0.0
        P[K.P_JPIPE] = p.pipe_inertia
        P[K.P_A] = p.bit_radius_m
        P[K.P_EPS] = p.eps_Pa
        P[K.P_MU] = p.mu
        P[K.P_TLP] = p.mean_rop_filter_s
        P[K.P_P0] = p.spindle_initial_m
        P[K.P_CX] = p.lat_cx
        P[K.P_CY] = p.lat_cy
        P[K.P_ECC] = p.lat_eccentricity
        P[K.P_WN] = p.lat_wn
        P[K.P_ZETA_L] = p.lat_zeta
        P[K.P_CLEAR] = p.lat_clearance
        P[K.P_COMPL] = p.lat_compliance
        P[K.P_TLOAD] = p.load_filter_s
        P[K.P_N_FX], P[K.P_N_FY], P[K.P_N_FZ], P[K.P_N_MZ] = p.noise_fx, p.noise_fy, p.noise_fz, p.noise_mz
        P[K.P_DR_FX], P[K.P_DR_FY], P[K.P_DR_FZ], P[K.P_DR_MZ] = p.drift_fx, p.drift_fy, p.drift_fz, p.drift_mz
        P[K.P_N_ENC] = p.noise_enc_speed
        P[K.P_N_EDDY] = p.noise_eddy_V
        P[K.P_N_LVDT] = p.noise_lvdt_V
        P[K.P_N_LOAD] = p.noise_load_mV
        P[K.P_N_MRPM] = p.noise_motor_rpm
        P[K.P_N_MNM] = p.noise_motor_Nm
        P[K.P_S_FX], P[K.P_S_FY], P[K.P_S_FZ], P[K.P_S_MZ] = (
            c.fx_pC_per_N, c.fy_pC_per_N, c.fz_pC_per_N, c.mz_pC_per_Nm,
        )
        P[K.P_SAT] = c.amplifier_range_pC
        P[K.P_CPR_TOP] = c.top_counts_per_rev
        P[K.P_CPR_BOT] = c.bottom_counts_per_rev
        P[K.P_LV_G], P[K.P_LV_O] = c.lvdt_gain_m_per_V, c.lvdt_offset_m
        P[K.P_EX_G], P[K.P_EX_O] = c.eddy_x_gain_m_per_V, c.eddy_x_offset_m
        P[K.P_EY_G], P[K.P_EY_O] = c.eddy_y_gain_m_per_V, c.eddy_y_offset_m
        P[K.P_LC_G], P[K.P_LC_O] = c.load_gain_N_per_mV, c.load_offset_N
        self._P = P
        # the plant: sim.model's profile and step state in the rig's configuration
        self._geo = K.plant_arrays(p)
        P[K.P_HGRID] = 2.0 * math.pi / p.profile_cells
        P[K.P_HET_A] = p.heterogeneity
        P[K.P_HET_TAU] = p.heterogeneity_time_s
        self._counters = np.zeros(K.N_MESSAGES, dtype=np.int64)
        self._boot = np.ones(K.N_DEVICES, dtype=np.int64)  # the first heartbeat is a boot-up
        self._held = np.zeros((K.N_MESSAGES, 8))
        self._held_ok = np.zeros(K.N_MESSAGES, dtype=np.int64)
        self._F_idle = self._empty_fault_table()
        self._out_msg = np.zeros(MAX_CHUNK_FRAMES, dtype=np.int64)
        self._out_sub = np.zeros(MAX_CHUNK_FRAMES, dtype=np.int64)
        self._new_column_block()
        self._no_cmds = np.zeros((0, K.N_C))

    def _new_column_block(self) -> None:
        """Fresh frame columns (timestamp, id, dlc, payload) the kernel writes into. The old
        block is not reused: slices of it may still be held by whoever got them."""
        rows = COLUMN_BLOCK_ROWS
        self._col_t = np.zeros(rows)
        self._col_id = np.zeros(rows, dtype=np.int64)
        self._col_dlc = np.zeros(rows, dtype=np.int64)
        self._col_data = np.zeros((rows, 8), dtype=np.uint8)
        self._col_row = 0  # the first row not handed over

    def _warm_up(self) -> None:
        """Load (or compile) the kernel now, not at the first real-time tick."""
        K.run_chunk(
            0, self._S, self._Q, self._P, self._geo, self._no_cmds, 0,
            np.zeros((1, K.N_NOISE)), 0, self._F_idle, self._messages,
            self._counters, self._boot, self._held, self._held_ok, self._lf, self._li,
            0, self._col_t, self._col_id, self._col_dlc, self._col_data, self._out_msg,
            self._out_sub,
        )

    @staticmethod
    def _empty_fault_table() -> np.ndarray:
        F = np.full((K.N_DEVICES, K.N_F), _INF)
        F[:, K.F_NOISE_GAIN] = 1.0
        F[:, K.F_SPIKE_NM] = 0.0
        return F

    # ---- public API ----------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time: the substep count times the substep (never accumulated)."""
        return int(self._Q[K.Q_SUB]) * self._h

    @property
    def disk_stack(self) -> int:
        """Number of WOB disks on the BHA."""
        return self._disk_stack

    @property
    def wob_static_N(self) -> float:
        """Dead weight of the current stack (what the bit carries at rest)."""
        return float(self._S[K.S_WDEAD])

    def set_disk_stack(self, n_disks: int) -> None:
        """Operator action on the plant: put ``n_disks`` disks on the BHA (not a frame)."""
        available = len(self.calibration.disks_N)
        if isinstance(n_disks, bool) or not isinstance(n_disks, (int, np.integer)) or not 0 <= n_disks <= available:
            raise ConfigError("set_disk_stack", "n_disks", f"an integer 0..{available}", n_disks)
        n = int(n_disks)
        weight = self.calibration.stack_weight_N(n)
        self._S[K.S_WDEAD] = weight
        self._S[K.S_MASS] = weight / GRAVITY_M_PER_S2
        self._S[K.S_JBHA] = self.params.bha_inertia + n * self.params.disk_inertia
        if self._disk_stack < 0:  # at start the bit rests on the rock under its dead weight
            self._S[K.S_FZ] = weight
            self._S[K.S_LOADF] = weight
        self._disk_stack = n

    def add_fault(self, fault: Fault | str | Mapping[str, Any]) -> Fault:
        """Inject one more fault (object, spec string or mapping) while running."""
        (added,) = coerce_faults([fault])
        self.faults.append(added)
        return added

    def plant_state(self) -> PlantState:
        """The true physical state of the plant now."""
        S, Q = self._S, self._Q
        return PlantState(
            t_s=self.time_s,
            motor_speed_rad_s=float(S[K.S_W_M]),
            bit_speed_rad_s=float(S[K.S_W_B]),
            motor_angle_rad=float(S[K.S_TH_M]),
            bit_angle_rad=float(S[K.S_TH_B]),
            motor_torque_Nm=float(S[K.S_TAU]),
            tob_Nm=float(S[K.S_TOB]),
            bit_force_N=float(S[K.S_FZ]),
            wob_static_N=float(S[K.S_WDEAD]),
            cutting_force_N=float(S[K.S_WC]),
            contact_force_N=float(S[K.S_WCONT]),
            depth_of_cut_m=float(S[K.S_D]),
            axial_position_m=float(S[K.S_U]),
            axial_speed_m_s=float(S[K.S_V]),
            lateral_force_x_N=float(S[K.S_FX]),
            lateral_force_y_N=float(S[K.S_FY]),
            motor_state=self.state_names.get(int(Q[K.Q_STATE]), str(int(Q[K.Q_STATE]))),
            fault_code=self.fault_names.get(int(Q[K.Q_FAULT]), str(int(Q[K.Q_FAULT]))),
        )

    def advance(self, dt_s: float) -> int:
        """Accelerated mode: apply received commands, step the plant by ``dt_s``, send the frames.

        Every frame whose sample time falls in ``(time_s, time_s + dt_s]`` is sent, stamped with
        that simulated time. Returns the number of frames sent.
        """
        if self._closed:
            self._check_open()
        if not (dt_s >= 0.0) or not math.isfinite(dt_s):
            raise ConfigError("advance", "dt_s", "a finite time >= 0", dt_s)
        h = self._h
        pending = self._pending_s + dt_s
        n_total = math.floor(pending / h + 1e-9)
        self._pending_s = max(pending - n_total * h, 0.0)
        sub0 = int(self._Q[K.Q_SUB])
        self._receive_commands(sub0 * h, (sub0 + n_total) * h)
        sent = 0
        spt = self._spt
        max_sub = MAX_CHUNK_TICKS * spt
        faults = self.faults
        while n_total > 0:
            # any max_sub consecutive substeps end at most MAX_CHUNK_TICKS ticks (the frame
            # buffer's size), wherever they start: a chunk need not start on a tick (one that
            # did not split every later chunk in two after a sleep of a part of a tick)
            n = min(n_total, max_sub)
            if faults:
                n = self._split_at_transitions(sub0, n)
            sent += self._emit(*self._run(n, sub0), realtime=False)
            n_total -= n
            sub0 += n
        if self._late:
            sent += self._flush_late(self.time_s, realtime=False)
        return sent

    def run_realtime(
        self,
        duration_s: float | None = None,
        stop_event: threading.Event | None = None,
        *,
        time_scale: float = 1.0,
        max_lag_s: float | None = None,
        between: Callable[[], bool] | None = None,
    ) -> RealtimeReport:
        """Real-time mode: pace the frames to the wall clock until ``duration_s`` or ``stop_event``.

        Frames are produced 1 ms at a time and each one is sent when the wall clock reaches its
        sample time; its lateness is the send time minus that scheduled time.

        ``time_scale`` is simulated seconds per wall second (1 = real time; 0.15 runs the rig
        at 0.15x, for machines that cannot keep up, as the QEMU guest of the vcan tests).
        ``max_lag_s`` (wall seconds): when the loop falls further behind its schedule than
        this it slips the schedule instead of sending the backlog in a burst (counted in the
        report); None never slips. ``between`` is called before every 1 ms of plant; when it
        returns True time stood still meanwhile (a pause) and the schedule restarts from now.
        """
        self._check_open()
        if not (math.isfinite(time_scale) and time_scale > 0.0):
            raise ConfigError("run_realtime", "time_scale", "a finite number > 0", time_scale)
        if max_lag_s is not None and not (max_lag_s > 0.0):
            raise ConfigError("run_realtime", "max_lag_s", "a time > 0 or None", max_lag_s)
        tick = self._h_tick()
        wall_per_sub = self._h / time_scale
        start_sub = int(self._Q[K.Q_SUB])
        wall0 = time.perf_counter()
        schedule0 = wall0  # wall time at which substep start_sub is due (moves on a slip)
        self._realtime_epoch = time.time() - self.time_s
        lateness: list[float] = []
        n_ticks = None if duration_s is None else round(duration_s / tick)
        done = 0
        slips, slipped = 0, 0.0
        try:
            while n_ticks is None or done < n_ticks:
                if between is not None and between():
                    schedule0 = time.perf_counter() - (int(self._Q[K.Q_SUB]) - start_sub) * wall_per_sub
                if stop_event is not None and stop_event.is_set():
                    break
                sub0 = int(self._Q[K.Q_SUB])
                n = self._spt - (sub0 % self._spt)
                if self.faults:
                    n = self._split_at_transitions(sub0, n)
                due = schedule0 + (sub0 + n - start_sub) * wall_per_sub
                if max_lag_s is not None:
                    behind = time.perf_counter() - due
                    if behind > max_lag_s:
                        schedule0 += behind
                        due += behind
                        slips += 1
                        slipped += behind
                self._receive_commands(self.time_s, self.time_s)
                frames = self._run(n, sub0)
                self._sleep_until(due)
                self._emit(*frames, realtime=True, schedule_wall0=schedule0, start_sub=start_sub,
                           lateness=lateness, wall_per_sub=wall_per_sub)
                self._flush_late(self.time_s, realtime=True)
                if int(self._Q[K.Q_SUB]) % self._spt == 0:
                    done += 1
        finally:
            self._realtime_epoch = None
        wall = time.perf_counter() - wall0
        arr = np.array(lateness) if lateness else np.zeros(1)
        return RealtimeReport(
            sim_duration_s=(int(self._Q[K.Q_SUB]) - start_sub) * self._h,
            wall_s=wall,
            frames=len(lateness),
            p50_lateness_s=float(np.percentile(arr, 50)),
            p99_lateness_s=float(np.percentile(arr, 99)),
            max_lateness_s=float(arr.max()),
            time_scale=time_scale,
            slips=slips,
            slipped_s=slipped,
        )

    def close(self) -> None:
        """Stop the node (idempotent). The bus stays open: it belongs to the caller."""
        self._closed = True
        self._late.clear()

    def __enter__(self) -> SimulatedRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- internals -----------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("SimulatedRig is closed")

    @staticmethod
    def _sleep_until(due: float) -> None:
        """Sleep (no busy wait: the host may share this process and its GIL) until ``due``."""
        remaining = due - time.perf_counter()
        if remaining > 0.0:
            time.sleep(remaining)

    def _receive_commands(self, t_start: float, t_end: float) -> None:
        """Drain the bus (non-blocking) and queue the MOTOR_CMD frames at their timestamps."""
        rx = self._rx_deque
        if rx is not None and not rx:
            return  # an empty virtual-bus queue: recv(0) would return None
        cmd_id = self._cmd_id
        length = self._cmd_layout.length
        decode = self._decode_command
        motor_off = bool(self.faults) and self._bus_off_active("motor", t_start)
        fresh = False
        for msg in self._received():
            if (
                msg.arbitration_id != cmd_id
                or msg.is_error_frame
                or msg.is_remote_frame
                or msg.is_extended_id
                or len(msg.data) < length
            ):
                continue
            if motor_off:
                continue
            ts = float(msg.timestamp)
            if not (t_start - 1e-9 <= ts <= t_end + 1e-9):
                ts = t_start  # stamped on another clock (wall time, or late): apply now
            self._commands.append((ts, [ts, *decode(msg.data)]))
            self.commands_received += 1
            fresh = True
        if fresh:
            self._commands.sort(key=lambda c: c[0])

    def _received(self) -> Iterable[Any]:
        """Every frame waiting on the bus, in order (what ``recv(0)`` until None gives).

        An open python-can virtual bus without filters has its queue taken whole, under the
        queue's lock (as ``recv`` takes one frame); any other bus goes through ``recv``."""
        bus = self._bus
        rx = self._rx_deque
        if rx is not None and not bus.filters and getattr(bus, "_open", False):
            rx_queue = bus.queue
            with rx_queue.mutex:
                batch = list(rx)
                rx.clear()
                rx_queue.not_full.notify_all()
            return batch
        return iter(lambda: bus.recv(0.0), None)

    def _bus_off_active(self, device: str, t: float) -> bool:
        for f in self.faults:
            if f.name == "bus_off" and f.active(t) and (f.device is None or f.device == device):
                return True
        return False

    def _commands_until(self, t_last_sub: float) -> np.ndarray:
        """Queued commands the next chunk applies (timestamp <= its last substep start)."""
        if not self._commands:
            return self._no_cmds
        n = 0
        while n < len(self._commands) and self._commands[n][0] <= t_last_sub + 1e-12:
            n += 1
        if n == 0:
            return self._no_cmds
        rows = np.array([c[1] for c in self._commands[:n]], dtype=np.float64)
        del self._commands[:n]
        return rows

    def _fault_table(self, t0: float, t1: float) -> np.ndarray:
        """Kernel fault table for the chunk ``[t0, t1]`` (value faults only)."""
        F = None
        for f in self.faults:
            if f.name not in _VALUE_FAULTS or not f.overlaps(t0, t1 + 1e-12):
                continue
            if F is None:
                F = self._empty_fault_table()
            d = DEVICE_NAMES.index(f.device or "dynamometer")
            if f.name == "stuck_sensor":
                F[d, K.F_STUCK_FROM], F[d, K.F_STUCK_TO] = f.at_s, f.end_s
            elif f.name == "noise_burst":
                F[d, K.F_NOISE_FROM], F[d, K.F_NOISE_TO] = f.at_s, f.end_s
                F[d, K.F_NOISE_GAIN] = f.param("factor")
            else:
                amplitude = f.params.get("amplitude_Nm", 1.3 * self.calibration.tob_limit_Nm)
                F[K.D_DYNO, K.F_SPIKE_FROM], F[K.D_DYNO, K.F_SPIKE_TO] = f.at_s, f.end_s
                F[K.D_DYNO, K.F_SPIKE_NM] = amplitude
        return self._F_idle if F is None else F

    def _transition_substeps(self) -> list[int]:
        """Substeps after which a bus-off starts or ends (a chunk must end there)."""
        marks = []
        for f in self.faults:
            if f.name == "bus_off":
                marks.append(round(f.at_s / self._h) - 1)
                marks.append(round(f.end_s / self._h) - 1)
        return marks

    def _split_at_transitions(self, sub0: int, n: int) -> int:
        for mark in self._transition_substeps():
            if sub0 < mark < sub0 + n:
                n = mark - sub0
        return n

    def _bus_off_transitions(self, t0: float) -> None:
        """Start and end effects of bus-off faults reached by the substep starting at ``t0``."""
        t_next = t0 + self._h + 1e-9  # the first frame this chunk can send is at t0 + h
        for i, f in enumerate(self.faults):
            if f.name != "bus_off":
                continue
            devices = range(K.N_DEVICES) if f.device is None else [DEVICE_NAMES.index(f.device)]
            if i not in self._fault_started and t_next >= f.at_s:
                self._fault_started.add(i)
                if K.D_MOTOR in devices:
                    self._Q[K.Q_FAULT_REQ] = K.FAULT_BUS_OFF
            if i not in self._fault_ended and t_next >= f.end_s:
                self._fault_ended.add(i)
                for d in devices:  # the node restarts: counters from 0, boot-up heartbeat
                    self._boot[d] = 1
                    for m, dev in enumerate(MESSAGE_DEVICE):
                        if dev == d:
                            self._counters[m] = 0

    def _noise_rows(self, n_ticks: int) -> int:
        """Where the next ``n_ticks`` rows of the noise stream start in ``self._noise`` (one
        row per tick, whatever the chunking; blocks of NOISE_BLOCK_TICKS rows drawn as needed)."""
        start = self._noise_next
        if start + n_ticks > self._noise_rows_n:
            rest = self._noise[start:]
            fresh = self._rng.standard_normal((NOISE_BLOCK_TICKS, K.N_NOISE))
            self._noise = np.concatenate((rest, fresh))
            self._noise_rows_n = self._noise.shape[0]
            start = 0
        self._noise_next = start + n_ticks
        return start

    def _run(self, n_sub: int, sub0: int) -> tuple[int, bool]:
        """Run the kernel for ``n_sub`` substeps from substep ``sub0`` (the current one);
        returns (frames packed, frame faults active). The frames are at rows
        ``self._col_row ...`` of the column block (moved on only when handed over)."""
        h = self._h
        t0 = sub0 * h
        t1 = (sub0 + n_sub) * h
        faults = self.faults
        if faults:
            self._bus_off_transitions(t0)
        cmds = self._commands_until(t1 - h) if self._commands else self._no_cmds
        spt = self._spt
        noise_row0 = self._noise_rows((sub0 + n_sub) // spt - sub0 // spt)
        F = self._fault_table(t0, t1) if faults else self._F_idle
        if self._col_row + MAX_CHUNK_FRAMES > COLUMN_BLOCK_ROWS:
            self._new_column_block()
        n_out = K.run_chunk(
            n_sub, self._S, self._Q, self._P, self._geo,
            cmds, cmds.shape[0], self._noise, noise_row0, F, self._messages, self._counters,
            self._boot, self._held, self._held_ok, self._lf, self._li,
            self._col_row, self._col_t, self._col_id, self._col_dlc, self._col_data,
            self._out_msg, self._out_sub,
        )
        frame_faults = bool(faults) and any(
            f.name in _FRAME_FAULTS and f.overlaps(t0, t1 + 1e-12) for f in faults
        )
        return n_out, frame_faults

    def _emit(
        self,
        n_out: int,
        frame_faults: bool,
        *,
        realtime: bool,
        schedule_wall0: float = 0.0,
        start_sub: int = 0,
        lateness: list[float] | None = None,
        wall_per_sub: float | None = None,
    ) -> int:
        if n_out == 0:
            return 0
        if not frame_faults and not realtime and self.column_sink is not None:
            # the columnar hand-over: the frames as arrays, no can.Message, no bus
            self.column_sink(self._columns(n_out))
            self.frames_sent += n_out
            return n_out
        row0 = self._col_row
        data = self._col_data[row0 : row0 + n_out].tobytes()
        msgs = self._out_msg[:n_out].tolist()
        subs = self._out_sub[:n_out].tolist()
        ids, dlcs, h = self._ids, self._dlcs, self._h
        epoch = self._realtime_epoch if realtime else None
        send = self._bus.send
        sent = 0
        if not frame_faults and not realtime:  # the hot path of accelerated mode
            reuse = self._reusable_frames
            if reuse is not None and self._one_receiver():
                # exactly one receiving bus: it gets each freshly built frame itself
                for i in range(n_out):
                    m = msgs[i]
                    o = 8 * i
                    send(make_handed_over_frame(subs[i] * h, ids[m], data[o : o + dlcs[m]]))
                self.frames_sent += n_out
                return n_out
            if reuse is not None:
                # the virtual bus hands every receiver a deep copy: one frame object per message
                for i in range(n_out):
                    m = msgs[i]
                    frame = reuse[m]
                    frame.timestamp = subs[i] * h
                    o = 8 * i
                    frame.data = data[o : o + dlcs[m]]
                    send(frame)
                self.frames_sent += n_out
                return n_out
            send_counted = self._send_with_retry
            for i in range(n_out):
                m = msgs[i]
                o = 8 * i
                sent += send_counted(make_frame(subs[i] * h, ids[m], data[o : o + dlcs[m]]))
            self.frames_sent += sent
            return sent
        perf = time.perf_counter
        wall_h = h if wall_per_sub is None else wall_per_sub
        send_counted = self._send_with_retry
        for i in range(n_out):
            m = msgs[i]
            o = 8 * i
            t = subs[i] * h
            delay = 0.0
            if frame_faults:
                verdict, delay = self._frame_verdict(MESSAGE_DEVICE[m], m, t)
                if verdict == "drop":
                    self.frames_dropped += 1
                    continue
            stamp = t + delay + (epoch if epoch is not None else 0.0)
            frame = make_frame(stamp, ids[m], data[o : o + dlcs[m]])
            if delay > 0.0:
                heapq.heappush(self._late, (t + delay, self._late_seq, frame))
                self._late_seq += 1
                continue
            if realtime and lateness is not None:
                lateness.append(perf() - (schedule_wall0 + (subs[i] - start_sub) * wall_h))
            sent += send_counted(frame)
        self.frames_sent += sent
        return sent

    def _columns(self, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The ``n_out`` frames the kernel just packed as ``(timestamp_s, arbitration_id, dlc,
        data)`` arrays (float64, int64, int64 and (n, 8) uint8: the kernel packs whole 64-bit
        words, so the bytes past a frame's dlc are zero), in send order, handed over: slices
        of the column block whose rows are never written again (the next chunk's frames go to
        the rows after them, or to a fresh block)."""
        r0 = self._col_row
        r1 = r0 + n_out
        self._col_row = r1
        return self._col_t[r0:r1], self._col_id[r0:r1], self._col_dlc[r0:r1], self._col_data[r0:r1]

    def _one_receiver(self) -> bool:
        """True if this virtual bus delivers to exactly one other bus (and not to itself)."""
        bus = self._bus
        return len(bus.channel) == 2 and not bus.receive_own_messages

    def _send_with_retry(self, frame: Any) -> int:
        """Send one frame; on a full transmit queue (ENOBUFS) retry for up to 0.1 s, then drop."""
        for _ in range(SEND_RETRIES):
            try:
                self._bus.send(frame)
                return 1
            except can.CanOperationError as err:
                if getattr(err, "error_code", None) != errno.ENOBUFS and "105" not in str(err):
                    raise
                time.sleep(SEND_RETRY_SLEEP_S)
        self.frames_dropped += 1
        return 0

    def _frame_verdict(self, device: int, message: int, t: float) -> tuple[str, float]:
        name = DEVICE_NAMES[device]
        delay = 0.0
        for f in self.faults:
            if f.name not in _FRAME_FAULTS or not f.active(t):
                continue
            if f.name == "bus_off" and (f.device is None or f.device == name):
                return "drop", 0.0
            if f.device != name:
                continue
            if f.name == "silent_node":
                return "drop", 0.0
            if f.name == "dropped_frames" and self._fault_rng.random() < f.param("fraction"):
                return "drop", 0.0
            if f.name == "late_frames":
                delay = max(delay, f.param("delay_s"))
        return "send", delay

    def _flush_late(self, t_now: float, *, realtime: bool) -> int:
        """Send held-back late frames whose delivery time has come."""
        sent = 0
        while self._late and self._late[0][0] <= t_now + 1e-12:
            _, _, frame = heapq.heappop(self._late)
            sent += self._send_with_retry(frame)
        self.frames_sent += sent
        return sent


def _check_codes(names: Mapping[int, str], kernel: Mapping[str, int], where: str) -> None:
    """Every code the kernel uses has the DBC's name for it."""
    for name, code in kernel.items():
        if names.get(code) != name:
            raise ConfigError("aberdeen.dbc", f"VAL_ {where}", f"{code} \"{name}\"",
                              f"{code} {names.get(code)!r}")
