"""The bit-rock law in physical (SI) units: one implementation for every plant.

Plain Python functions that numba compiles unchanged: ``sim.rig.kernel`` jit-compiles them
into its hot loop, :class:`sim.model.simulate.BitRockInteraction` and the closed-form steady
characteristic of ``sim.rig.config`` call them directly. (The name starts with ``_kernel``
so that ``sim.rig.kernel``'s cache check sees changes to it.)

Terms (a: bit radius, d: total depth of cut per revolution, w: bit speed):

- cutting force (seed Eq 1): ``Wc = xi eps a d``;
- cutting torque (seed Eq 2): ``Tc = a^2 eps d / 2``;
- wear-flat friction torque (seed Eq 3): ``Tf = mu gamma a Wf / 2``, Wf the load the wear
  flats carry (at most sigma a l);
- cutting-face friction (NOT in the seed's model; an assumption, named here so it is one term
  of the law and not a factor applied to its output): a friction torque on the cutting faces
  proportional to the cutting force, with a velocity-weakening (Stribeck-type) and a viscous
  part, ``Tcf = gamma a Wc / 2 * mu_cf(w)``, ``mu_cf(w) = dmu exp(-(|w| / w_s)^delta) +
  c_v |w|``. It acts only while the cutters cut (Wc > 0), so below the wear-flat capacity the
  torque stays speed-independent (the seed's flat Fig. 5 curves below 1.10 kN); above it the
  torque falls with speed (minimum where dmu/w_s exp(-|w|/w_s) = c_v for delta = 1), then
  rises. A velocity-weakening wear-flat friction (mu(w) in Tf) would instead make the curves
  below 1.10 kN fall with speed too, against Fig. 5, which is why the weakening is put on the
  cutting faces.
"""

from __future__ import annotations

import math


def cutting_force(d: float, a: float, eps: float, xi: float) -> float:
    """Wc = xi eps a d (seed Eq 1), N."""
    return xi * eps * a * d


def cutting_torque(d: float, a: float, eps: float) -> float:
    """Tc = a^2 eps d / 2 (seed Eq 2), N m."""
    return a * a * eps * d / 2.0


def wear_flat_torque(w_contact: float, a: float, mu: float, gamma: float) -> float:
    """Tf = mu gamma a Wf / 2 (seed Eq 3), N m, for the wear-flat load ``w_contact``."""
    return mu * gamma * a * w_contact / 2.0


def cutting_face_friction(speed: float, dmu: float, w_s: float, delta: float,
                          c_v: float) -> float:
    """mu_cf(w) = dmu exp(-(|w| / w_s)^delta) + c_v |w| (module docstring)."""
    aw = abs(speed)
    x = aw / w_s
    if delta != 1.0:
        x = x ** delta
    return dmu * math.exp(-x) + c_v * aw


def cutting_face_lever(a: float, gamma: float) -> float:
    """Tcf per cutting force and per unit mu_cf: gamma a / 2, m."""
    return gamma * a / 2.0


def cutting_face_torque(w_cut: float, speed: float, a: float, gamma: float, dmu: float,
                        w_s: float, delta: float, c_v: float) -> float:
    """Tcf = gamma a Wc / 2 * mu_cf(w), N m (module docstring)."""
    return cutting_face_lever(a, gamma) * w_cut * cutting_face_friction(speed, dmu, w_s, delta,
                                                                         c_v)
