"""The TOB characteristic without an assumed form (``rig.analysis.tob_formfree``) beside the
named model's fit: per-speed means, their shape-preserving curve and its features, and how far
the Stribeck-plus-viscous fit lies from a characteristic that form cannot follow."""

from __future__ import annotations

import numpy as np
import pytest

from rig.analysis.tob_formfree import form_free_characteristic
from rig.config.analysis import load_analysis_config

RPM = np.array([0.5, 1, 2, 3, 5, 8, 12, 17, 25, 35, 54], dtype=float)


def _w(rpm: np.ndarray) -> np.ndarray:
    return rpm * 2 * np.pi / 60


def test_repeated_speeds_are_averaged_and_the_minimum_is_a_measured_mean() -> None:
    w = _w(np.array([1.0, 1.0, 5.0, 20.0, 20.0, 54.0]))
    t = np.array([20.0, 22.0, 18.0, 16.0, 17.0, 19.0])
    char = form_free_characteristic(w[::-1], t[::-1])   # order does not matter
    assert char is not None
    assert char.steps_per_speed == [2, 1, 2, 1]
    assert char.tob_mean_Nm == pytest.approx([21.0, 18.0, 16.5, 19.0])
    assert char.minimum_speed_rad_s == pytest.approx(_w(np.array([20.0]))[0])
    assert (char.fall_Nm, char.rise_Nm) == pytest.approx((4.5, 2.5))
    assert char.shape == "falls then rises"
    grid = np.linspace(char.speed_rad_s[0], char.speed_rad_s[-1], 500)
    curve = char.curve(grid)
    # shape-preserving: no value outside the means' range, through every mean
    assert curve.min() >= char.minimum_Nm - 1e-12 and curve.max() <= max(char.tob_mean_Nm) + 1e-12
    assert char.curve(np.array(char.speed_rad_s)) == pytest.approx(char.tob_mean_Nm)


@pytest.mark.parametrize(("tob", "shape"), [
    (np.full(RPM.size, 6.5), "flat"),
    (6.5 + 0.001 * np.sin(RPM), "flat"),
    (30.0 - 0.2 * RPM, "falls"),
    (10.0 + 0.3 * RPM, "rises"),
])
def test_shapes(tob: np.ndarray, shape: str) -> None:
    char = form_free_characteristic(_w(RPM), tob)
    assert char is not None and char.shape == shape


def test_the_named_fit_is_reported_against_the_form_free_means() -> None:
    """A characteristic with a hump (rises, then falls, then rises: not a Stribeck curve):
    the Stribeck-plus-viscous fit misses the means by far more than it misses a Stribeck-
    shaped one, and the form-free minimum is where the data put it."""
    from rig.analysis.report import fit_groups

    config = load_analysis_config()
    w = _w(RPM)
    stribeck = 20.0 + 8.0 * np.exp(-w / 1.0) + 0.5 * w
    hump = stribeck + 6.0 * np.exp(-((RPM - 5.0) / 2.0) ** 2)
    steps = []
    for stack, tob in ((0, stribeck), (1, hump)):
        for wi, ti in zip(w, tob):
            steps.append({"step": len(steps), "stack_index": stack, "n_disks": stack,
                          "wob_mean_N": 2000.0, "bottom_speed_mean_rad_s": float(wi),
                          "tob_mean_Nm": float(ti)})
    fits, _ = fit_groups(steps, config)
    smooth, bumpy = fits["stack_0"]["form_free"], fits["stack_1"]["form_free"]
    assert smooth["fit_max_deviation_Nm"] < 0.05
    assert bumpy["fit_max_deviation_Nm"] > 1.0
    assert bumpy["minimum_speed_rad_s"] == pytest.approx(w[int(np.argmin(hump))])
    assert smooth["shape"] == bumpy["shape"] == "falls then rises"
