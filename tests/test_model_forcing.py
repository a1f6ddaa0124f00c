"""The noise-driven model runs of the regenerative study keep the static WOB on the bit."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config.model import load_model
from sim.model.forcing import noise_driven_run

STABLE_POINT = (7.336, 0.6417)  # seed Fig. 3 point 1, stable for the 5-blade bit too


@pytest.fixture(scope="module")
def run():  # type: ignore[no-untyped-def]
    model = load_model().with_blades(5).dimensionless()
    return model, noise_driven_run(model, *STABLE_POINT, duration=150.0, discard=50.0,
                                   noise=0.02, seed=3)


def test_bit_stays_on_bottom_under_noise(run) -> None:  # type: ignore[no-untyped-def]
    model, r = run
    # the static WOB is kept: the load on the bit scatters around w0, and the bit drills
    assert r.static_load == pytest.approx(model.steady_load(STABLE_POINT[1]), rel=1e-12)
    # (a hook load of w0 (1 + noise) takes the whole WOB off: the bit lifts off at once)
    assert r.in_contact.all() and not r.stuck.any()
    assert abs(r.load.mean() / r.static_load - 1) < 0.005
    assert 0.01 < r.load.std() / r.static_load < 0.03
    # drilling at the steady rate: mean depth of cut near 2 pi v, bit turning at omega0
    assert r.depth.mean() == pytest.approx(model.steady_depth_of_cut(STABLE_POINT[1]), rel=0.02)
    assert r.speed.mean() == pytest.approx(STABLE_POINT[0], rel=0.01)


def test_noise_moves_the_bit(run) -> None:  # type: ignore[no-untyped-def]
    _, r = run
    # the forcing reaches the bit: its depth of cut fluctuates (not a steady state)
    assert np.std(r.depth) > 1e-3 * r.depth.mean()


def test_discard_checked() -> None:
    model = load_model().with_blades(5).dimensionless()
    with pytest.raises(ValueError, match="discard"):
        noise_driven_run(model, *STABLE_POINT, duration=10.0, discard=10.0)
