"""The simulated plant's bit-rock interaction is the drill-string model's (sim.model)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim.model.simulate import BitRockInteraction
from tests.test_simrig_host import SimRigHost


def test_depth_of_cut_follows_the_models_bottom_hole_profile(db: Any, rig_raw: dict[str, Any]) -> None:
    """Replaying the plant's bit motion through sim.model's BitRockInteraction gives its depths."""
    with SimRigHost(db, rig_raw, seed=1, stack=6) as host:
        p = host.rig.params
        model = BitRockInteraction(
            radius_m=p.bit_radius_m, blade_angles_rad=p.blade_spacing_rad, eps_Pa=p.eps_Pa,
            xi=p.xi, sigma_Pa=p.sigma_Pa, wear_flat_m=p.wear_flat_m, mu=p.mu, gamma=p.gamma,
            profile_points=p.profile_cells,
        )
        model.reset(phi_rad=0.0, u_m=0.0, depth_per_rev_m=0.0)
        host.set(40.0, enable=1)
        ours, theirs = [], []
        for k in range(3000):
            if k % 20 == 0:
                host._send_command()
            host.rig.advance(0.001)
            host.bus.queue.queue.clear()  # type: ignore[attr-defined]
            state = host.rig.plant_state()
            forces = model.step(state.bit_angle_rad, state.bit_speed_rad_s,
                                state.axial_position_m, state.axial_speed_m_s)
            if k >= 1500:
                ours.append(state.depth_of_cut_m)
                theirs.append(forces.total_depth_m)
        ours_a, theirs_a = np.array(ours), np.array(theirs)
        expected = p.steady_depth_of_cut_m(host.rig.wob_static_N)
        assert ours_a.mean() == pytest.approx(expected, rel=0.02)
        assert theirs_a.mean() == pytest.approx(ours_a.mean(), rel=0.02)
        # and the model's cutting torque law gives the plant's cutting part of the torque
        cutting = p.bit_radius_m ** 2 * p.eps_Pa * theirs_a.mean() / 2.0
        assert cutting == pytest.approx(
            p.bit_radius_m * (host.rig.wob_static_N - p.wear_flat_capacity_N) / (2 * p.xi), rel=0.03)
        assert math.isclose(sum(p.blade_spacing_rad), 2 * math.pi)
        assert len(set(np.round(np.degrees(p.blade_spacing_rad), 6))) > 1  # uneven blades
