"""Judging a run from its recorded raw frames (not from the engine's bookkeeping).

Decodes MOTOR_CMD and the interlocked signals with cantools from the DBC and the calibration
of rig.yaml, then checks the trip policy: no motor command with enable set and a non-zero
target while an interlock condition holds or within the hold-off after it (a reaction
latency allowed at its start), and the last command zero and disabled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import yaml

from rig.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[1]
DBC = cantools.database.load_file(str(ROOT / "config" / "aberdeen.dbc"),
                                  database_format="dbc", strict=True)
RIG = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())
LIMITS = RIG["limits"]
CAL = RIG["calibration"]
#: From the offending sample to the quick stop on the bus: one 5 ms clock chunk; frames the
#: drive was already sent in that time are allowed (20 ms: one MOTOR_CMD period).
REACTION_S = 0.020
#: A device silent this long has certainly paused the run (stale after 5 periods or 50 ms,
#: then 0.2 s of grace, checked every 20 ms tick).
SILENT_S = 0.35
#: Values this close to a limit may go either way (float rounding of the two decoders).
MARGIN = 0.01
#: Frames of the devices the TOB plan needs (a silent one pauses the run).
REQUIRED_IDS = {"motor": (0x081,), "dynamometer": (0x100, 0x101), "top_encoder": (0x110,),
                "bottom_encoder": (0x111,), "lvdt": (0x130,)}


@dataclass
class RecordedRun:
    commands: list[tuple[float, int, int, float]]  # t, enable, quick_stop, target rpm
    over_limit_t: np.ndarray  # times of samples over a limit (sorted)
    silences: list[tuple[float, float, str]]  # (last frame, next frame or inf, device)
    events: list[dict[str, Any]]
    motor_speed: list[tuple[float, float]]


def _signal(frames: np.ndarray, message: str, signal: str) -> np.ndarray:
    """A signed little-endian 16-bit signal on a byte boundary, scaled (vectorised: the
    dynamometer sends 2,000 frames/s); checked against the DBC's definition."""
    sig = DBC.get_message_by_name(message).get_signal_by_name(signal)
    assert sig.length == 16 and sig.is_signed and sig.start % 8 == 0
    assert sig.byte_order == "little_endian"
    raw = np.ascontiguousarray(frames["data"][:, sig.start // 8: sig.start // 8 + 2])
    return raw.view("<i2")[:, 0].astype(float) * sig.scale + sig.offset


def read_run(path: str | Path) -> RecordedRun:
    by_id: dict[int, list[tuple[float, bytes]]] = {}
    arrays: dict[int, list[np.ndarray]] = {}
    with open_recording(path) as rec:
        events = [m for _, m in rec.messages("/events")]
        for batch in rec.frame_batches():
            for fid in (0x080, 0x081, 0x100, 0x101, 0x110, 0x111, 0x130):
                arrays.setdefault(fid, []).append(batch[batch["arbitration_id"] == fid])
    frames = {fid: np.concatenate(parts) for fid, parts in arrays.items()}
    for fid in (0x080, 0x081):
        by_id[fid] = [(float(r["timestamp"]), bytes(r["data"])) for r in frames[fid]]
    dyn = CAL["dynamometer"]
    commands = []
    speeds = []
    for t, data in by_id.get(0x080, []):
        d = DBC.decode_message(0x080, data, decode_choices=False)
        commands.append((t, int(d["MotorCmd_Enable"]), int(d["MotorCmd_QuickStop"]),
                         float(d["MotorCmd_TargetSpeed"])))
    k = 1.0 + MARGIN
    f = frames[0x101]
    mz = _signal(f, "DYN_FZMZ", "Dyn_MzCharge") / dyn["mz_pC_per_Nm"]
    fz = _signal(f, "DYN_FZMZ", "Dyn_FzCharge") / dyn["fz_pC_per_N"]
    over_sel = (np.abs(mz) > LIMITS["tob_Nm"] * k) | (fz > LIMITS["wob_N"]["max"] * k) \
        | (fz < LIMITS["wob_N"]["min"] * k)
    over: list[float] = f["timestamp"][over_sel].tolist()
    f = frames[0x100]
    fx = _signal(f, "DYN_FXY", "Dyn_FxCharge") / dyn["fx_pC_per_N"]
    fy = _signal(f, "DYN_FXY", "Dyn_FyCharge") / dyn["fy_pC_per_N"]
    over += f["timestamp"][np.maximum(np.abs(fx), np.abs(fy))
                           > LIMITS["lateral_force_N"] * k].tolist()
    for fid, parts in frames.items():
        if fid not in by_id:
            by_id[fid] = [(float(t), b"") for t in parts["timestamp"]]
    for t, data in by_id.get(0x081, []):
        d = DBC.decode_message(0x081, data, decode_choices=False)
        speeds.append((t, float(d["Motor_ActualSpeed"])))
        if abs(d["Motor_Torque"]) > LIMITS["motor_torque_Nm"] * k:
            over.append(t)
    silences = []
    for device, ids in REQUIRED_IDS.items():
        for fid in ids:
            times = [t for t, _ in by_id.get(fid, [])]
            times.append(np.inf)
            for a, b in zip(times[:-1], times[1:]):
                if b - a > SILENT_S:
                    silences.append((a, b, device))
    return RecordedRun(commands, np.array(sorted(over)), silences, events, speeds)


def moving_commands(run: RecordedRun) -> list[float]:
    """Times of MOTOR_CMD frames with enable set and a non-zero target."""
    return [t for t, en, _qs, target in run.commands if en == 1 and target != 0.0]


def violations(run: RecordedRun, hold_off_s: float) -> list[str]:
    """Every motor command that moves while a condition holds or within the hold-off."""
    out = []
    over = run.over_limit_t
    for t in moving_commands(run):
        # the newest over-limit sample at least REACTION_S before this command
        i = int(np.searchsorted(over, t - REACTION_S, side="right")) - 1
        if i >= 0 and t - over[i] < hold_off_s - 1e-6:
            out.append(f"motor commanded at {t:.4f} s, {t - over[i]:.4f} s after a sample "
                       f"over a limit at {over[i]:.4f} s (hold-off {hold_off_s:g} s)")
        for a, b, device in run.silences:
            if a + SILENT_S < t < b + hold_off_s - 1e-6:
                out.append(f"motor commanded at {t:.4f} s while {device} was silent "
                           f"({a:.4f}-{b:.4f} s) or within the hold-off after")
    return out


def last_command_is_zero_and_disabled(run: RecordedRun) -> bool:
    if not run.commands:
        return False
    _, enable, _, target = run.commands[-1]
    return enable == 0 and target == 0.0
