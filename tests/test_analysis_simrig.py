"""``rig analyze`` on recordings of the simulated rig (sim.rig on the in-process bus).

The plant's steady TOB has a closed form (config/sim.yaml, torque_characteristic): the
recomputed step means must match it. A uniform 5-blade bit keeps the 5-fold bottom-hole
pattern and its 5 f_rot line; a strongly uneven bit does not.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from rig.analysis.report import analyze_recording
from rig.cli import main
from rig.config.sim import load_plant_config
from rig.run.constant_speed import record_constant_speed_steps

STACK, RPM = 4, 54.0


def closed_form_tob_Nm(wob_N: float, speed_rad_s: float) -> float:
    """Steady TOB of the simulated plant (the formula in config/sim.yaml's comment)."""
    plant = load_plant_config()
    rock, tc, a = plant["rock"], plant["torque_characteristic"], plant["bit"]["radius_m"]
    wf_max = rock["contact_strength_Pa"] * a * rock["wear_flat_length_m"]
    w_contact = min(wob_N, wf_max)
    w_cut = wob_N - w_contact
    gamma, mu = rock["cutter_orientation_gamma"], rock["friction_coefficient"]
    depth = w_cut / (rock["cutter_inclination"] * rock["intrinsic_specific_energy_Pa"] * a)
    interface = tc["stribeck_dmu"] * math.exp(-(abs(speed_rad_s) / tc["stribeck_speed_rad_s"])
                                              ** tc["stribeck_exponent"]) \
        + tc["viscous_coefficient_s_per_rad"] * abs(speed_rad_s)
    return (a ** 2 * rock["intrinsic_specific_energy_Pa"] * depth / 2
            + mu * gamma * a * w_contact / 2 + gamma * a * w_cut / 2 * interface)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("simrig")
    out = {}
    for key, blades in (("uniform", [72.0] * 5), ("strong", [50.0, 95.0, 60.0, 85.0, 70.0])):
        path = folder / f"{key}.mcap"
        record_constant_speed_steps(path, blades, [STACK], [RPM], settle_s=5.0, window_s=10.0,
                                    label=key)
        out[key] = (path, analyze_recording(path, figures=False))
    return out


def test_steps_match_the_plants_closed_form(recordings: dict[str, Any]) -> None:
    for key, (_, report) in recordings.items():
        assert report.sources["windows"] == "events"
        (step,) = report.steps
        assert step["bottom_speed_mean_rpm"] == pytest.approx(RPM, rel=0.01)
        assert step["wob_mean_N"] == pytest.approx(850.0 + STACK * 167.5, rel=0.02)
        expected = closed_form_tob_Nm(step["wob_mean_N"], step["bottom_speed_mean_rad_s"])
        assert step["tob_mean_Nm"] == pytest.approx(expected, rel=0.02), key
        assert step["rop_m_per_h"] > 0 and not step["stick_slip"]
        assert step["live_difference"] is None


def test_uniform_bit_shows_the_5_frot_line_strongly_uneven_does_not(
        recordings: dict[str, Any]) -> None:
    uniform = recordings["uniform"][1].regenerative
    strong = recordings["strong"][1].regenerative
    assert uniform["n_blades"] == strong["n_blades"] == 5
    assert uniform["blade_angles_deg"] == [72.0] * 5
    assert "metadata" in uniform["n_blades_source"]
    assert strong["steps_flagged"] == [] and strong["max_index"] < 10
    assert uniform["max_index"] > strong["max_index"] + 6


def test_cli_on_a_simulated_rig_recording(recordings: dict[str, Any], tmp_path: Path,
                                          capsys: pytest.CaptureFixture) -> None:
    path, _ = recordings["uniform"]
    assert main(["analyze", str(path), "--out", str(tmp_path), "--no-step-figures"]) == 0
    out = capsys.readouterr().out
    assert "regenerative check (5 blades from recording metadata" in out
    assert "windows from events" in out
    assert (tmp_path / "tob_curves.png").is_file() and (tmp_path / "orbit.png").is_file()


def test_rig_run_tob_recording_recomputed_equals_live(tmp_path: Path) -> None:
    """The runner's live step results and the recomputation from the raw frames (decoded
    apart from the drivers) agree to within the sensors' resolution."""
    import yaml

    from rig.commands.run import TobRunOptions, run_tob

    root = Path(__file__).resolve().parents[1]
    doc = yaml.safe_load((root / "config" / "protocols" / "tob-quick.yaml").read_text())
    doc.update(stacks={"n_disks": [STACK]}, speeds_rpm=[20.0, RPM])
    doc["averaging"]["min_s"] = 4.0          # 54 rpm: 4 turns, enough for Welch spectra
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(yaml.safe_dump(doc, sort_keys=False))
    outcome = run_tob(TobRunOptions(protocol=str(protocol), out=str(tmp_path / "rec"),
                                    live=False, keyboard=False, quiet=True))
    assert outcome.status == "finished"
    report = analyze_recording(outcome.recording, tmp_path / "out", figures=False)
    assert report.sources["windows"] == "results" and len(report.steps) == 2
    tolerance = {"wob_mean_N": 1.0, "tob_mean_Nm": 0.02, "bottom_speed_mean_rpm": 0.05,
                 "top_speed_mean_rpm": 0.05, "revolutions": 0.02, "wob_std_N": 1.0,
                 "tob_std_Nm": 0.02, "rop_m_per_h": 1e-3}
    for step in report.steps:
        diff = step["live_difference"]
        assert set(tolerance) <= set(diff)
        for name, tol in tolerance.items():
            assert abs(diff[name]["difference"]) <= tol, (name, diff[name])
        assert step["regenerative_index_dB"] is not None
    assert report.fits["stack_0"]["success"] is False      # two speeds: no fit
    assert report.regenerative["n_blades"] == 5


def test_recomputed_steps_match_the_runner_across_lost_frames_and_a_silence(tmp_path: Path) -> None:
    """``rig analyze`` times the samples as the drivers do, so with a tenth of the dynamometer's
    frames dropped and a 0.6 s silence of it (600 frames: more than two counter wraps) its step
    means still equal the runner's within 0.5 %."""
    import yaml

    from rig.commands.run import TobRunOptions, run_tob

    root = Path(__file__).resolve().parents[1]
    doc = yaml.safe_load((root / "config" / "protocols" / "tob-quick.yaml").read_text())
    doc.update(stacks={"n_disks": [STACK]}, speeds_rpm=[20.0, RPM])
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(yaml.safe_dump(doc, sort_keys=False))
    # a tenth of the dynamometer's and the LVDT's frames lost all along (rarely five in a
    # row: the devices do not go stale), and the dynamometer silent for 0.6 s
    plant = yaml.safe_load((root / "config" / "sim.yaml").read_text())
    plant["faults"] = [{"name": "dropped_frames", "at_s": 0.0, "duration_s": 10000.0,
                        "device": device, "fraction": 0.1} for device in ("dynamometer", "lvdt")]
    (tmp_path / "sim.yaml").write_text(yaml.safe_dump(plant, sort_keys=False))
    outcome = run_tob(TobRunOptions(protocol=str(protocol), out=str(tmp_path / "rec"),
                                    live=False, keyboard=False, quiet=True,
                                    plant=str(tmp_path / "sim.yaml"),
                                    faults=["silent_node@4:0.6:dynamometer"]))
    assert outcome.status == "finished", outcome.reason
    report = analyze_recording(outcome.recording, tmp_path / "out", figures=False)
    assert report.sources["windows"] == "results" and len(report.steps) == 2
    for step in report.steps:
        diff = step["live_difference"]
        for name in ("wob_mean_N", "tob_mean_Nm", "bottom_speed_mean_rpm"):
            live = diff[name]["live"]
            assert abs(diff[name]["difference"]) <= 0.005 * abs(live), (name, diff[name])
