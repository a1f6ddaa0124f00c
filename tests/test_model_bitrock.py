"""The bit-rock law (sim.model._kernel_bitrock): the properties its docstring and
config/sim.yaml claim for the seed's Fig. 5, on the rig's parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.config.sim import load_plant_config
from sim.model import _kernel_bitrock as law
from sim.rig.config import PlantParams

RPM = 2 * math.pi / 60


@pytest.fixture(scope="module")
def plant() -> PlantParams:
    return PlantParams.from_config(load_plant_config())


def test_below_the_wear_flat_capacity_the_torque_does_not_depend_on_speed(plant) -> None:
    speeds = np.linspace(0.5, 54.0, 40) * RPM
    for wob in (0.5 * plant.wear_flat_capacity_N, 0.999 * plant.wear_flat_capacity_N):
        tob = [plant.steady_tob_Nm(wob, w) for w in speeds]
        assert max(tob) == pytest.approx(min(tob), rel=1e-12)
        # all of it is wear-flat friction, seed Eq 3
        assert tob[0] == pytest.approx(plant.mu * plant.gamma * plant.bit_radius_m * wob / 2)


def test_above_it_the_torque_grows_with_wob_falls_then_rises_with_speed(plant) -> None:
    speeds = np.linspace(0.5, 54.0, 400) * RPM
    curves = [np.array([plant.steady_tob_Nm(wob, w) for w in speeds])
              for wob in (1520.0, 1850.0, 2190.0)]
    for low, high in zip(curves, curves[1:]):
        assert np.all(high > low)
    for tob in curves:
        k = int(np.argmin(tob))
        assert 0 < k < speeds.size - 1             # an interior minimum ...
        assert tob[0] > tob[k] < tob[-1]
        # ... where the velocity-weakening slope meets the viscous one (delta = 1)
        w_star = plant.stribeck_speed * math.log(plant.stribeck_dmu
                                                 / (plant.stribeck_speed
                                                    * plant.viscous_coefficient))
        assert speeds[k] == pytest.approx(w_star, abs=speeds[1] - speeds[0])


def test_the_cutting_face_term_vanishes_without_cutting_and_is_even_in_speed() -> None:
    assert law.cutting_face_torque(0.0, 3.0, 0.04, 1.0, 0.5, 1.0, 1.0, 0.08) == 0.0
    a = law.cutting_face_torque(500.0, 2.0, 0.04, 1.0, 0.5, 1.0, 1.3, 0.08)
    b = law.cutting_face_torque(500.0, -2.0, 0.04, 1.0, 0.5, 1.0, 1.3, 0.08)
    assert a == b > 0
    # cutting force and torque of seed Eqs 1-2: T / W = a / (2 xi) for any depth of cut
    for d in (1e-6, 3e-4):
        ratio = law.cutting_torque(d, 0.04, 1.5e8) / law.cutting_force(d, 0.04, 1.5e8, 0.8)
        assert ratio == pytest.approx(0.04 / (2 * 0.8), rel=1e-14)
