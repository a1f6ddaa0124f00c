"""The analysis library on synthetic signals with known answers (no recording needed)."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
import yaml

from rig.analysis.dynamics import stick_slip_severity, whirl_indicators
from rig.analysis.frames import FrameArrays, decode_signals, device_times
from rig.analysis.spectra import line_prominence, regenerative_check, welch_spectrum
from rig.analysis.tob_models import TOB_MODELS, fit_tob_model
from rig.config.analysis import (
    DEFAULT_ANALYSIS_CONFIG,
    ParameterSpec,
    RegenerativeSettings,
    SpectralSettings,
    load_analysis_config,
    parse_analysis_config,
)
from rig.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
FS = 1000.0
SPECTRAL = SpectralSettings(segment_revolutions=8, overlap=0.5, min_segment_s=2.0)
REGEN = RegenerativeSettings(threshold_dB=10.0)


def _signal(f_rot: float, duration_s: float, lines: dict[float, float], noise: float,
            seed: int = 0) -> np.ndarray:
    """A constant 1000 plus sines of amplitude lines[f] plus white noise of std ``noise``."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * FS)) / FS
    x = 1000.0 + noise * rng.standard_normal(t.size)
    for f, amp in lines.items():
        x += amp * np.sin(2 * np.pi * f * t + 0.3)
    return x


@pytest.mark.parametrize("f_rot", [0.5, 0.1375, 0.9])
def test_line_at_n_frot_is_flagged_line_at_frot_is_not(f_rot: float) -> None:
    n = 5
    duration = max(120.0, 15 * 8 / f_rot)
    with_line = _signal(f_rot, duration, {n * f_rot: 5.0}, noise=2.0)
    rotation_only = _signal(f_rot, duration, {f_rot: 20.0}, noise=2.0, seed=1)
    noise_only = _signal(f_rot, duration, {}, noise=2.0, seed=2)
    spec_line = welch_spectrum(with_line, FS, f_rot, SPECTRAL)
    spec_rot = welch_spectrum(rotation_only, FS, f_rot, SPECTRAL)
    spec_noise = welch_spectrum(noise_only, FS, f_rot, SPECTRAL)

    flagged = regenerative_check(spec_line, spec_noise, f_rot, n, REGEN)
    assert flagged.flagged and flagged.fz.index_dB > 20
    assert flagged.fz.peak_frequency_Hz == pytest.approx(n * f_rot, abs=spec_line.resolution_Hz)
    assert flagged.mz.index_dB < 6           # pure noise: a few dB at most

    not_flagged = regenerative_check(spec_rot, spec_noise, f_rot, n, REGEN)
    assert not not_flagged.flagged
    assert not_flagged.index_dB is not None and not_flagged.index_dB < 6
    # the rotation line itself is there and measured by the same index
    assert not_flagged.fz_at_f_rot.index_dB > 25


def test_line_prominence_matches_the_closed_form_for_a_sine_in_white_noise() -> None:
    """Hann-windowed Welch density: a bin-centred sine of amplitude A gives A^2 N / (3 fs),
    white noise of variance s^2 gives 2 s^2 / fs, so the index is 10 log10(A^2 N / (6 s^2))."""
    f_rot, amp, noise = 0.5, 1.0, 3.0
    x = _signal(f_rot, 240.0, {5 * f_rot: amp}, noise=noise, seed=3)
    spec = welch_spectrum(x, FS, f_rot, SPECTRAL)
    assert spec.nperseg == 16000 and spec.resolution_Hz == pytest.approx(f_rot / 8)
    prom = line_prominence(spec, 5 * f_rot, REGEN, f_rot)
    expected = 10 * np.log10(amp ** 2 * spec.nperseg / (6 * noise ** 2))
    assert prom.index_dB == pytest.approx(expected, abs=1.0)
    assert prom.floor_psd == pytest.approx(2 * noise ** 2 / FS, rel=0.15)


def test_unresolved_when_the_record_is_too_short_for_the_rotation() -> None:
    f_rot = 0.01                              # 0.6 rpm, 2 s of data: less than one revolution
    x = _signal(f_rot, 2.0, {5 * f_rot: 5.0}, noise=1.0)
    check = regenerative_check(welch_spectrum(x, FS, f_rot, SPECTRAL),
                               welch_spectrum(x, FS, f_rot, SPECTRAL), f_rot, 5, REGEN)
    assert check.index_dB is None and not check.flagged
    assert "resolution" in check.fz.reason


def test_stribeck_fit_recovers_known_parameters_within_uncertainties() -> None:
    specs = load_analysis_config().tob_fit.parameters
    model = TOB_MODELS["stribeck_viscous"]
    true = {"Tc_Nm": 12.0, "Ts_Nm": 20.0, "ws_rad_s": 1.2, "delta": 1.6, "b_Nm_s_per_rad": 0.8}
    rpm = np.array([0.5, 1, 2, 3, 5, 8, 12, 18, 25, 35, 45, 54], dtype=float)
    w = np.repeat(rpm * 2 * np.pi / 60, 3)
    sigma = 0.15
    inside = {k: 0 for k in true}
    n_trials = 40
    for seed in range(n_trials):
        rng = np.random.default_rng(100 + seed)
        t = model.evaluate(w, list(true.values()), np.zeros_like(w), {}) \
            + sigma * rng.standard_normal(w.size)
        fit = fit_tob_model("stribeck_viscous", w, t, specs, sigma_Nm=sigma)
        assert fit.success and not fit.at_bound
        for k, v in true.items():
            z = abs(fit.parameters[k] - v) / fit.uncertainties[k]
            assert z < 4.0, (seed, k, fit.parameters[k], fit.uncertainties[k])
            inside[k] += z <= 1.0
        assert 0.3 < fit.reduced_chi2 < 2.5
        assert fit.r_squared > 0.95
    # the 1-sigma intervals cover about 68 % of the trials (binomial spread with 40 trials)
    for k, count in inside.items():
        assert 0.45 <= count / n_trials <= 0.9, (k, count)


def test_unweighted_fit_scales_covariance_with_residuals() -> None:
    specs = load_analysis_config().tob_fit.parameters
    w = np.linspace(0.05, 5.5, 30)
    true = [8.0, 11.0, 0.8, 1.0, 0.5]
    rng = np.random.default_rng(7)
    t = TOB_MODELS["stribeck_viscous"].evaluate(w, true, w * 0, {}) + 0.1 * rng.standard_normal(30)
    fit = fit_tob_model("stribeck_viscous", w, t, specs)
    assert fit.rmse_Nm == pytest.approx(0.1, rel=0.35)
    assert fit.reduced_chi2 == pytest.approx(fit.rss / fit.dof)
    assert fit.parameters["Tc_Nm"] == pytest.approx(8.0, abs=4 * fit.uncertainties["Tc_Nm"])


def test_friction_coefficient_model_uses_wob_and_bit_radius() -> None:
    cfg = yaml.safe_load(DEFAULT_ANALYSIS_CONFIG.read_text())
    cfg["tob_fit"]["model"] = "friction_coefficient"
    config = parse_analysis_config(cfg, "test.yaml")
    r = config.tob_fit.constants["bit_radius_m"]
    w = np.linspace(0.05, 5.0, 20)
    wob = np.full_like(w, 1500.0)
    true = [0.25, 0.40, 2.0, 0.3]
    t = TOB_MODELS["friction_coefficient"].evaluate(w, true, wob, {"bit_radius_m": r})
    fit = fit_tob_model("friction_coefficient", w, t, config.tob_fit.parameters, wob_N=wob,
                        constants=config.tob_fit.constants)
    assert [fit.parameters[k] for k in TOB_MODELS["friction_coefficient"].parameter_names] == \
        pytest.approx(true, rel=1e-4)


def test_too_few_points_is_not_a_fit() -> None:
    specs = [ParameterSpec(n, 1.0, 0.0, 10.0) for n in TOB_MODELS["stribeck_viscous"]
             .parameter_names]
    fit = fit_tob_model("stribeck_viscous", [0.1, 0.2], [1.0, 1.0], specs)
    assert not fit.success and "2 points" in fit.message


def test_stick_slip_severity_closed_form_and_stick() -> None:
    fs = 500.0
    t = np.arange(0, 20, 1 / fs)
    w0 = 3.0
    smooth = w0 * (1 + 0.3 * np.sin(2 * np.pi * 0.5 * t))
    s = stick_slip_severity(smooth, fs, smoothing_s=0.0, threshold=1.0)
    assert s.severity == pytest.approx(0.6, rel=1e-3) and not s.stick_slip
    sticking = np.maximum(0.0, w0 * (1 + 1.5 * np.sin(2 * np.pi * 0.5 * t)))
    s = stick_slip_severity(sticking, fs, smoothing_s=0.01, threshold=1.0)
    assert s.stick_slip and s.min_rad_s == pytest.approx(0.0, abs=1e-9)
    assert stick_slip_severity(np.zeros(100), fs, 0.01, 1.0).severity is None


@pytest.mark.parametrize("orbit_sense, bit_speed, expected",
                         [(+1, 2.0, "forward"), (-1, 2.0, "backward"), (-1, -2.0, "forward")])
def test_whirl_direction_from_the_orbit_sense(orbit_sense: int, bit_speed: float,
                                              expected: str) -> None:
    fs = 500.0
    t = np.arange(0, 10, 1 / fs)
    f_orbit, radius = 1.5, 1e-4
    rng = np.random.default_rng(0)
    x = 2e-4 + radius * np.cos(2 * np.pi * f_orbit * t) + 2e-6 * rng.standard_normal(t.size)
    y = -1e-4 + orbit_sense * radius * np.sin(2 * np.pi * f_orbit * t)
    wh = whirl_indicators(x, y, fs, bit_speed, min_radius_m=2e-5, min_coherence=0.5)
    assert wh.direction == expected
    assert wh.radius_mean_m == pytest.approx(radius, rel=0.02)
    assert wh.centre_x_m == pytest.approx(2e-4, abs=2e-6)
    assert abs(wh.orbit_frequency_Hz) == pytest.approx(f_orbit, rel=0.01)
    assert wh.frequency_ratio == pytest.approx(orbit_sense * f_orbit / (bit_speed / 2 / np.pi),
                                               rel=0.01)


def test_no_whirl_for_probe_noise() -> None:
    rng = np.random.default_rng(4)
    x, y = 1e-6 * rng.standard_normal((2, 5000))
    assert whirl_indicators(x, y, 500.0, 2.0, 2e-5, 0.5).direction == "none"


def test_vectorised_decode_equals_cantools() -> None:
    db = cantools.database.load_file(str(ROOT / "config" / "aberdeen.dbc"),
                                     database_format="dbc", strict=True)
    rng = np.random.default_rng(5)
    for msg in db.messages:
        rows, expected = [], []
        for _ in range(50):
            values = {}
            for sig in msg.signals:
                lo = sig.minimum if sig.minimum is not None else 0
                hi = sig.maximum if sig.maximum is not None else 1
                raw = rng.integers(round((lo - sig.offset) / sig.scale),
                                   round((hi - sig.offset) / sig.scale) + 1)
                values[sig.name] = float(raw * sig.scale + sig.offset)
            data = msg.encode(values, scaling=True, strict=False)
            rows.append(bytes(data) + bytes(8 - len(data)))
            expected.append(msg.decode(data, decode_choices=False))
        arrays = FrameArrays(msg.frame_id, np.zeros(len(rows)),
                             np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(-1, 8))
        got = decode_signals(msg, arrays)
        for sig in msg.signals:
            assert got[sig.name] == pytest.approx([e[sig.name] for e in expected], abs=1e-9), \
                (msg.name, sig.name)


def test_device_times_unwrap_the_counter_and_skip_lost_frames() -> None:
    counter = np.array([250, 251, 253, 254, 255, 0, 1, 5], dtype=float)   # 252, 2-4 lost
    t, kept = device_times(counter, np.linspace(10.0, 10.1, counter.size), 0.002)
    k = np.array([0, 1, 3, 4, 5, 6, 7, 11])
    assert kept.all()
    assert t == pytest.approx(10.0 + 0.002 * k)


def test_config_errors_name_file_key_and_value(tmp_path: Path) -> None:
    doc = yaml.safe_load(DEFAULT_ANALYSIS_CONFIG.read_text())
    doc["tob_fit"]["model"] = "cubic"
    with pytest.raises(ConfigError, match=r"bad.yaml: tob_fit.model: expected one of .*'cubic'"):
        parse_analysis_config(doc, "bad.yaml")
    doc = yaml.safe_load(DEFAULT_ANALYSIS_CONFIG.read_text())
    doc["tob_fit"]["models"]["stribeck_viscous"]["parameters"]["delta"]["min"] = 9.0
    with pytest.raises(ConfigError, match=r"parameters.delta: expected min < max"):
        parse_analysis_config(doc, "bad.yaml")
    doc = yaml.safe_load(DEFAULT_ANALYSIS_CONFIG.read_text())
    doc["regenerative"]["threshold_dB"] = "high"
    with pytest.raises(ConfigError, match=r"regenerative.threshold_dB: expected a number"):
        parse_analysis_config(doc, "bad.yaml")
    with pytest.raises(ConfigError, match=r"nope.yaml: \(file\)"):
        load_analysis_config(tmp_path / "nope.yaml")


def test_fallback_model_where_too_few_steps_for_the_chosen_one() -> None:
    from rig.analysis.report import fit_groups

    config = load_analysis_config()
    assert config.tob_fit.fallback is not None
    model = TOB_MODELS["stribeck_exp_viscous"]
    true = [9.0, 12.0, 1.0, 0.4]
    steps = []
    for stack, rpms in ((0, [1, 3, 8, 20, 54]), (1, [1, 3, 8, 20]), (2, [1, 2, 3, 5, 8, 20, 54])):
        for rpm in rpms:
            w = rpm * 2 * np.pi / 60
            tob = float(model.evaluate(np.array([w]), true, np.zeros(1), {})[0])
            steps.append({"step": len(steps), "stack_index": stack, "n_disks": stack,
                          "wob_mean_N": 1500.0 + stack, "bottom_speed_mean_rad_s": w,
                          "tob_mean_Nm": tob + 1e-3 * np.sin(7 * len(steps))})
    fits, _ = fit_groups(steps, config)
    assert fits["stack_0"]["fallback"] and fits["stack_0"]["model"] == "stribeck_exp_viscous"
    assert fits["stack_0"]["dof"] == 1
    assert fits["stack_0"]["parameters"]["ws_rad_s"] == pytest.approx(1.0, rel=0.05)
    assert not fits["stack_1"]["success"] and "need 6" in fits["stack_1"]["message"]
    assert not fits["stack_2"]["fallback"] and fits["stack_2"]["model"] == "stribeck_viscous"


def test_frame_collector_keeps_arrival_order_per_id() -> None:
    import can

    from rig.analysis.frames import FrameCollector
    from rig.recording.reader import frame_dtype

    batch = np.zeros(4, dtype=frame_dtype())
    batch["timestamp"] = [0.0, 0.1, 0.2, 0.3]
    batch["arbitration_id"] = [0x101, 0x120, 0x101, 0x555]
    batch["data"][:, 0] = [1, 2, 3, 4]
    batch["flags"][3] = 0x04                          # an error frame: dropped
    collector = FrameCollector(ids=[0x101, 0x120])
    collector.add_batch(batch)
    collector.add(can.Message(timestamp=0.4, arbitration_id=0x101, data=[9, 8], dlc=2,
                              is_extended_id=False))
    arrays = collector.arrays()
    assert set(arrays) == {0x101, 0x120} and collector.count == 4
    assert arrays[0x101].timestamp_s.tolist() == [0.0, 0.2, 0.4]
    assert arrays[0x101].data[:, 0].tolist() == [1, 3, 9]
    assert arrays[0x101].data[2].tolist() == [9, 8, 0, 0, 0, 0, 0, 0]


def test_harmonic_fallback_on_one_revolution() -> None:
    """One turn: the periodogram's bins are the harmonics of f_rot; the index is the 5th
    harmonic's power over the median of harmonics 3, 4, 6 and 7 (Welch cannot resolve it)."""
    from rig.analysis.spectra import revolution_spectrum

    f_rot = 0.9
    t = np.arange(round(FS / f_rot)) / FS
    rng = np.random.default_rng(8)
    amps = {k: 1.0 + 0.2 * rng.standard_normal() for k in range(1, 12)}
    plain = sum(a * np.sin(2 * np.pi * k * f_rot * t + k) for k, a in amps.items())
    strong = plain + 8.0 * np.sin(2 * np.pi * 5 * f_rot * t)
    assert regenerative_check(welch_spectrum(strong, FS, f_rot, SPECTRAL),
                              welch_spectrum(strong, FS, f_rot, SPECTRAL), f_rot, 5,
                              REGEN).index_dB is None
    floor = np.median([amps[k] ** 2 for k in (3, 4, 6, 7)])
    for x, a5, flagged in ((strong, np.hypot(8 + amps[5] * np.cos(5), amps[5] * np.sin(5)),
                            True), (plain, amps[5], False)):
        spec = revolution_spectrum(x, FS)
        check = regenerative_check(spec, spec, f_rot, 5, REGEN, harmonic=True)
        assert check.method == "harmonic" and check.flagged is flagged
        assert check.index_dB == pytest.approx(10 * np.log10(a5 ** 2 / floor), abs=0.5)


def test_harmonic_fallback_on_two_revolutions_in_noise() -> None:
    from rig.analysis.spectra import revolution_spectrum

    f_rot = 0.9
    duration = 2 / f_rot
    line = _signal(f_rot, duration, {5 * f_rot: 5.0}, noise=1.0, seed=9)
    rotation = _signal(f_rot, duration, {f_rot: 20.0}, noise=1.0, seed=10)
    for x, flagged in ((line, True), (rotation, False)):
        spec = revolution_spectrum(x, FS)
        assert spec.resolution_Hz == pytest.approx(f_rot / 2, rel=1e-3)
        check = regenerative_check(spec, spec, f_rot, 5, REGEN, harmonic=True)
        assert check.flagged is flagged, check.index_dB


def test_noise_quantile_matches_the_exponential_closed_form() -> None:
    """One bin of 2 dof is Exp(1); the median of many such bins is ln 2, so noise passes
    r = -ln(alpha) / ln 2 with probability alpha (6.64 = 8.2 dB for alpha = 1e-2)."""
    from rig.analysis.spectra import noise_index_quantile_dB

    expected = 10 * np.log10(-np.log(1e-2) / np.log(2))
    assert noise_index_quantile_dB(2, 1, 401, 1e-2) == pytest.approx(expected, abs=0.3)
    # more segments, less scatter; more peak bins, higher maxima
    assert noise_index_quantile_dB(20, 1, 40, 1e-3) < noise_index_quantile_dB(2, 1, 40, 1e-3)
    assert noise_index_quantile_dB(2, 3, 40, 1e-3) > noise_index_quantile_dB(2, 1, 40, 1e-3)


def test_degenerate_inputs_give_no_numbers_not_errors() -> None:
    assert stick_slip_severity([2.0], float("nan"), 0.01, 1.0).severity == 0.0
    assert stick_slip_severity([], 500.0, 0.01, 1.0).severity is None
    assert whirl_indicators([1e-4, 2e-4], [0.0, 1e-4], float("nan"), 2.0, 2e-5,
                            0.5).direction == "none"
    spec = welch_spectrum([], 1000.0, 1.0, SPECTRAL)
    check = regenerative_check(spec, spec, 1.0, 5, REGEN)
    assert check.index_dB is None and not check.flagged


def test_orbit_at_f_rot_is_synchronous_forward_not_whirl() -> None:
    fs, w_bit = 500.0, 5.65                              # 54 rpm
    t = np.arange(0, 10, 1 / fs)
    rng = np.random.default_rng(12)
    x = 8e-6 * np.cos(w_bit * t) + 1e-6 * rng.standard_normal(t.size)
    y = 8e-6 * np.sin(w_bit * t) + 1e-6 * rng.standard_normal(t.size)
    wh = whirl_indicators(x, y, fs, w_bit, min_radius_m=5e-6, min_coherence=0.5)
    assert wh.direction == "forward" and wh.synchronous
    assert wh.frequency_ratio == pytest.approx(1.0, abs=0.01)
    backward = whirl_indicators(x, -y, fs, w_bit, min_radius_m=5e-6, min_coherence=0.5)
    assert backward.direction == "backward" and not backward.synchronous


def test_noise_alone_is_rarely_flagged_with_the_noise_level_threshold() -> None:
    """400 noise-only steps of 10 s at 54 rpm (Welch: one segment of 8 turns). With the
    noise-level threshold (false alarm 1e-3 per spectrum) at most a few of the 800 spectra
    pass; with the 10 dB threshold alone, noise passes about 1 % of the time."""
    from dataclasses import replace

    f_rot = 0.9
    rng = np.random.default_rng(13)
    strict = plain = 0
    loose = replace(REGEN, false_alarm=0.0)
    for _ in range(400):
        fz = welch_spectrum(rng.standard_normal(10_000), FS, f_rot, SPECTRAL)
        mz = welch_spectrum(rng.standard_normal(10_000), FS, f_rot, SPECTRAL)
        strict += regenerative_check(fz, mz, f_rot, 5, REGEN).flagged
        plain += regenerative_check(fz, mz, f_rot, 5, loose).flagged
    assert strict <= 4                 # 1 with this seed
    assert plain >= 4                  # 12 with this seed: 1.5 % of the steps
