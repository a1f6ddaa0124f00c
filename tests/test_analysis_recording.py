"""``rig analyze`` on a real MCAP recording written by the project's recorder.

The frames are made here from known signals (a Stribeck TOB curve per WOB, a line at 5 f_rot
in one step only, a backward-whirl orbit in another, a known ROP) and packed with the DBC's
signal layout; cantools cross-checks the packing. The analysis must find the known numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
import yaml

from rig.analysis.report import analyze_recording
from rig.analysis.tob_models import TOB_MODELS
from rig.cli import main
from rig.recording.writer import Recorder

ROOT = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(str(ROOT / "config" / "aberdeen.dbc"), database_format="dbc",
                                 strict=True)
CAL = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())["calibration"]

STEP_S, SETTLE_S = 10.0, 2.0
SPEEDS_RPM = [4.0, 8.0, 12.0, 18.0, 24.0, 32.0, 42.0, 54.0]
STACKS = {0: 1000.0, 4: 1670.0}                     # n_disks -> WOB (N)
TRUE = {0: [6.0, 9.0, 0.8, 1.5, 0.6], 4: [10.0, 15.0, 1.0, 1.2, 1.1]}   # stribeck_viscous
REGEN_STEP, WHIRL_STEP = 11, 5
ROP_M_PER_S = 2e-5


def _pack(message: Any, values: dict[str, np.ndarray]) -> np.ndarray:
    """Pack physical values into (n, 8) frame bytes with the DBC's little-endian layout."""
    n = len(next(iter(values.values())))
    words = np.zeros(n, dtype=np.uint64)
    for sig in message.signals:
        v = values.get(sig.name, np.zeros(n))
        raw = np.round((np.asarray(v, dtype=float) - sig.offset) / sig.scale).astype(np.int64)
        raw &= (1 << sig.length) - 1
        words |= raw.astype(np.uint64) << np.uint64(sig.start)
    return words.view(np.uint8).reshape(n, 8)


def _messages(name: str, t: np.ndarray, values: dict[str, np.ndarray]) -> list[can.Message]:
    msg = DB.get_message_by_name(name)
    counter = next(s.name for s in msg.signals if s.name.endswith(("_Counter", "_Heartbeat")))
    values = dict(values)
    values[counter] = np.arange(t.size) % 256
    data = _pack(msg, values)
    for row in (0, t.size // 2, t.size - 1):           # the packing agrees with cantools
        decoded = msg.decode(bytes(data[row]), decode_choices=False)
        for key, v in values.items():
            sig = msg.get_signal_by_name(key)
            assert decoded[key] == pytest.approx(float(v[row]), abs=sig.scale)
    raw = data.tobytes()
    return [can.Message(timestamp=float(ts), arbitration_id=msg.frame_id, is_extended_id=False,
                        dlc=8, data=raw[8 * i: 8 * i + 8], check=False)
            for i, ts in enumerate(t)]


def _plan() -> list[dict[str, Any]]:
    """Steps of SETTLE_S plus an averaging window of whole revolutions (about STEP_S)."""
    steps = []
    start = 0.0
    for stack_index, (n_disks, wob) in enumerate(STACKS.items()):
        for rpm in SPEEDS_RPM:
            i = len(steps)
            w = rpm * 2 * math.pi / 60
            revs = max(1, round(STEP_S * rpm / 60))
            tob = float(TOB_MODELS["stribeck_viscous"].evaluate(np.array([w]), TRUE[n_disks],
                                                                np.zeros(1), {})[0])
            steps.append({"step": i, "stack_index": stack_index, "n_disks": n_disks,
                          "wob_N": wob, "rpm": rpm, "w": w, "tob": tob, "start": start,
                          "revolutions": revs,
                          "window": (start + SETTLE_S, start + SETTLE_S + revs * 60 / rpm)})
            start = steps[-1]["window"][1]
    return steps


def write_synthetic_recording(path: Path) -> list[dict[str, Any]]:
    """A two-stack TOB session: known means per step, known lines and orbit."""
    rng = np.random.default_rng(11)
    steps = _plan()
    total = steps[-1]["window"][1]
    t_dyn = np.arange(int(total * 1000)) / 1000.0
    t_enc = np.arange(int(total * 500)) / 500.0
    t_lv = np.arange(int(total * 100)) / 100.0
    ends = np.array([st["window"][1] for st in steps])
    def which(t):
        return np.minimum(np.searchsorted(ends, t, side="right"), len(steps) - 1)
    w_of = np.array([s["w"] for s in steps])
    wob_of = np.array([s["wob_N"] for s in steps])
    tob_of = np.array([s["tob"] for s in steps])
    k_dyn, k_enc = which(t_dyn), which(t_enc)
    # bottom speed piecewise constant, angle its integral (each step starts at angle 0 mod
    # 2 pi, the windows span whole revolutions), plus a small ripple at f_rot
    starts = np.array([st["start"] for st in steps])
    angle = w_of[k_enc] * (t_enc - starts[k_enc]) + np.concatenate([[0.0], np.cumsum(
        [st["w"] * (st["window"][1] - st["start"]) for st in steps])])[k_enc]
    w_bot = w_of[k_enc] * (1 + 0.02 * np.cos(angle))
    angle = angle + 0.02 * np.sin(angle)
    phase_dyn = np.interp(t_dyn, t_enc, angle)
    fz = wob_of[k_dyn] + 5.0 * rng.standard_normal(t_dyn.size)
    mz = tob_of[k_dyn] + 0.3 * rng.standard_normal(t_dyn.size) + 0.8 * np.sin(phase_dyn)
    for s in steps:   # the f_rot line does not average out over part of a revolution
        a, b = s["window"]
        sel = (t_dyn >= a) & (t_dyn < b)
        s["tob_window"] = s["tob"] + 0.8 * float(np.mean(np.sin(phase_dyn[sel])))
        sel = (t_enc + 1e-4 >= a) & (t_enc + 1e-4 < b)
        s["rpm_window"] = float(np.mean(w_bot[sel])) * 60 / (2 * np.pi)
    regen = k_dyn == REGEN_STEP
    fz[regen] += 60.0 * np.sin(5 * phase_dyn[regen])
    mz[regen] += 1.5 * np.sin(5 * phase_dyn[regen] + 0.4)
    # eddy probes: noise around an offset centre; one step whirls backward at 0.7 f_rot
    x = 0.2e-3 + 1e-6 * rng.standard_normal(t_enc.size)
    y = -0.3e-3 + 1e-6 * rng.standard_normal(t_enc.size)
    whirl = k_enc == WHIRL_STEP
    theta = -0.7 * angle[whirl]
    x[whirl] += 80e-6 * np.cos(theta)
    y[whirl] += 80e-6 * np.sin(theta)
    position = 0.05 + ROP_M_PER_S * t_lv
    cal = CAL
    frames = []
    frames += _messages("DYN_FZMZ", t_dyn, {
        "Dyn_FzCharge": fz * cal["dynamometer"]["fz_pC_per_N"],
        "Dyn_MzCharge": mz * cal["dynamometer"]["mz_pC_per_Nm"]})
    frames += _messages("ENC_BOT", t_enc + 1e-4, {
        "EncBot_Count": np.round(angle / (2 * np.pi) * cal["bottom_encoder"]["counts_per_rev"])
        % 65536, "EncBot_Speed": w_bot})
    frames += _messages("ENC_TOP", t_enc + 2e-4, {
        "EncTop_Count": np.zeros(t_enc.size), "EncTop_Speed": w_of[k_enc]})
    frames += _messages("EDDY_XY", t_enc + 3e-4, {
        "Eddy_XVoltage": (x - cal["eddy_probes"]["x_offset_m"]) / cal["eddy_probes"]["x_gain_m_per_V"],
        "Eddy_YVoltage": (y - cal["eddy_probes"]["y_offset_m"]) / cal["eddy_probes"]["y_gain_m_per_V"]})
    frames += _messages("LVDT", t_lv + 4e-4, {
        "Lvdt_Voltage": (position - cal["lvdt"]["offset_m"]) / cal["lvdt"]["gain_m_per_V"]})
    frames.sort(key=lambda m: m.timestamp)
    with Recorder(path, metadata={"rig": {"rig": "synthetic"}},
                  attachments={"rig.yaml": ROOT / "config" / "rig.yaml",
                               "aberdeen.dbc": ROOT / "config" / "aberdeen.dbc"}) as rec:
        for msg in frames:
            rec.on_message_received(msg)
        for s in steps:
            a, b = s["window"]
            rec.step_result({
                "session": "synthetic", "stack_index": s["stack_index"],
                "n_disks": s["n_disks"], "wob_nominal_N": s["wob_N"],
                "wob_mean_N": s["wob_N"], "wob_std_N": 5.0, "speed_cmd_rpm": s["rpm"],
                "top_speed_mean_rpm": s["rpm"], "bottom_speed_mean_rpm": s["rpm"],
                "tob_mean_Nm": s["tob"], "tob_std_Nm": 0.3,
                "revolutions": s["revolutions"],
                "rop_m_per_h": ROP_M_PER_S * 3600, "settled": True, "settle_time_s": SETTLE_S,
                "window_start_s": a, "window_end_s": b, "tripped": False, "stick_slip": False})
    return steps


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    path = tmp_path_factory.mktemp("analysis") / "synthetic.mcap"
    return path, write_synthetic_recording(path)


@pytest.fixture(scope="module")
def analysed(synthetic) -> tuple[Any, list[dict[str, Any]]]:
    path, truth = synthetic
    return analyze_recording(path, figures=False), truth


def test_recomputed_steps_match_the_known_signals(analysed) -> None:
    report, truth = analysed
    assert report.sources["windows"] == "results"
    assert "attachment" in report.sources["calibration"]
    assert len(report.steps) == len(truth)
    for s, t in zip(report.steps, truth):
        assert s["wob_mean_N"] == pytest.approx(t["wob_N"], abs=2.0)
        assert s["tob_mean_Nm"] == pytest.approx(t["tob_window"], abs=0.02)
        assert s["bottom_speed_mean_rpm"] == pytest.approx(t["rpm_window"], abs=0.002)
        assert s["rop_m_per_h"] == pytest.approx(ROP_M_PER_S * 3600, rel=1e-3)
        assert s["revolutions"] == pytest.approx(t["revolutions"], abs=0.01)
        diff = s["live_difference"]["tob_mean_Nm"]
        assert diff["difference"] == pytest.approx(t["tob_window"] - t["tob"], abs=0.02)
        assert diff["live"] == pytest.approx(t["tob"])
        assert s["whirl_direction"] == ("backward" if s["step"] == WHIRL_STEP else "none")
        assert not s["stick_slip"]
    whirl = report.steps[WHIRL_STEP]["whirl"]
    assert whirl["radius_mean_m"] == pytest.approx(80e-6, rel=0.03)
    assert whirl["frequency_ratio"] == pytest.approx(-0.7, rel=0.03)


def test_only_the_step_with_the_5_frot_line_is_flagged(analysed) -> None:
    report, _ = analysed
    reg = report.regenerative
    assert reg["n_blades"] == 5 and reg["steps_flagged"] == [REGEN_STEP]
    assert reg["max_index"] == report.steps[REGEN_STEP]["regenerative_index_dB"] > 15
    others = [s for s in report.steps if s["step"] != REGEN_STEP]
    resolved = [s for s in others if s["regenerative_index_dB"] is not None]
    assert len(resolved) == len(others)
    # noise only: below the threshold that noise passes once in 1000 for the estimate
    assert all(s["regenerative_index_dB"] < s["regenerative"]["threshold_dB"] for s in resolved)
    assert all(s["regenerative"]["threshold_dB"] >= 10.0 for s in report.steps)
    # Welch needs the window to resolve f_rot (1/T < f_rot / 2: more than 2 revolutions);
    # shorter windows of whole turns fall back to one periodogram over the harmonics
    for s in report.steps:
        assert s["regenerative_method"] == ("welch" if s["revolutions"] > 2.01 else "harmonic")
    long = [s for s in resolved if s["revolutions"] > 6]
    assert long and all(s["regenerative"]["mz_at_f_rot"]["index_dB"] > 10 for s in long)


def test_fits_recover_the_stribeck_parameters_per_wob(analysed) -> None:
    report, _ = analysed
    assert set(report.fits) == {"stack_0", "stack_1"}
    names = TOB_MODELS["stribeck_viscous"].parameter_names
    for key, n_disks in (("stack_0", 0), ("stack_1", 4)):
        fit = report.fits[key]
        assert fit["success"] and fit["n_points"] == len(SPEEDS_RPM) and fit["dof"] == 3
        assert fit["r_squared"] > 0.999
        for name, true in zip(names, TRUE[n_disks]):
            assert fit["parameters"][name] == pytest.approx(true, rel=0.05, abs=0.05), name
            assert fit["uncertainties"][name] > 0


def test_cli_json_and_figures(synthetic, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path, truth = synthetic
    out = tmp_path / "figs"
    assert main(["analyze", str(path), "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert set(doc) >= {"steps", "fits", "regenerative", "figures"}
    assert set(doc["regenerative"]) >= {"n_blades", "max_index", "steps_flagged"}
    assert len(doc["figures"]) == 3 + len(truth)
    for fig in doc["figures"]:
        assert Path(fig).is_file() and Path(fig).read_bytes()[:4] == b"\x89PNG"
    assert captured.err == ""                    # no progress bar with --json


def test_cli_text_summary(synthetic, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path, _ = synthetic
    assert main(["analyze", str(path), "--out", str(tmp_path), "--no-step-figures"]) == 0
    out = capsys.readouterr().out
    assert f"flagged steps: [{REGEN_STEP}]" in out and "fit stack_0" in out


def test_bad_input_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "not.mcap"
    bad.write_text("hello")
    assert main(["analyze", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP file" in err[0] and str(bad) in err[0]
    assert main(["analyze", str(tmp_path / "missing.mcap")]) == 2
    assert "cannot open" in capsys.readouterr().err
    cfg = tmp_path / "a.yaml"
    cfg.write_text("tob_fit: {model: cubic}\n")
    assert main(["analyze", str(bad), "--config", str(cfg)]) == 2
    assert "tob_fit.model" in capsys.readouterr().err


def test_recording_without_steps_uses_the_command_plateaus(tmp_path: Path) -> None:
    """No results, no events: windows from the commanded speed in MOTOR_CMD frames."""
    t_cmd = np.arange(0, 30, 0.02)
    rpm = np.where(t_cmd < 15, 30.0, 60.0)
    t_dyn = np.arange(0, 30, 0.001)
    frames = _messages("MOTOR_CMD", t_cmd, {"MotorCmd_TargetSpeed": rpm,
                                            "MotorCmd_Enable": np.ones(t_cmd.size),
                                            "MotorCmd_Accel": np.full(t_cmd.size, 100.0)})
    frames += _messages("DYN_FZMZ", t_dyn, {
        "Dyn_FzCharge": np.full(t_dyn.size, 1200.0) * CAL["dynamometer"]["fz_pC_per_N"],
        "Dyn_MzCharge": np.where(t_dyn < 15, 10.0, 12.0) * CAL["dynamometer"]["mz_pC_per_Nm"]})
    frames.sort(key=lambda m: m.timestamp)
    path = tmp_path / "plain.mcap"
    with Recorder(path) as rec:
        for m in frames:
            rec.on_message_received(m)
    report = analyze_recording(path, figures=False)
    assert report.sources["windows"] == "command"
    assert [s["speed_cmd_rpm"] for s in report.steps] == [30.0, 60.0]
    assert [s["tob_mean_Nm"] for s in report.steps] == pytest.approx([10.0, 12.0], abs=0.01)
    assert report.steps[0]["live_difference"] is None
    assert report.fits["wob_0"]["success"] is False   # two points: no fit
