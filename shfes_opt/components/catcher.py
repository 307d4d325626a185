"""The catcher (touch-down) bearing: one-sided, stiff, damped and friction-free contacts with clearance.

The catcher bearing sits underneath the flywheel (Sec. 2: "a touch-down bearing system is installed underneath
the flywheel") and is taken as grounded (on the foundation, not on the housing). It has two contacts, both in the
rotor's coordinates ``q_f = [theta_x, theta_y, x, y, z]`` about the levitated equilibrium:

* **axial ring** at radius ``r`` under the rotor, ``axial_clearance_m`` below it at the equilibrium. A tilted
  rotor's face at angle psi of the ring is at ``z + r (theta_x sin psi - theta_y cos psi)``; with the penetration
  ``p(psi) = a + b cos(psi - psi0)``, ``a = -(z + c_a)``, ``b = r |theta|``, the ring's distributed stiffness
  ``k / (2 pi)`` per radian gives in closed form (``u0 = arccos(-a/b)`` the half contact arc)::

      F = k / pi (a u0 + b sin u0),           M = -k r / pi (a sin u0 + b (u0 + sin u0 cos u0) / 2) theta/|theta|

  (full contact ``a >= b``: F = k a, M = -k r^2 theta / 2; no contact ``a <= -b``: 0). Damping acts on the
  penetration rates over the contact arc: ``c u0/pi (-z')`` axially and ``c r^2 (u0 + sin u0 cos u0)/(2 pi)
  (-theta')`` on the tilt, and the total force is never pulling (``max(F, 0)``).
* **radial** ring contact at ``radial_clearance_m``: ``F = -(k_r (|x| - c_r) + c_r' d|x|/dt) x/|x|`` while
  ``|x| > c_r`` and the bracket is positive; no friction (the catcher's rollers turn freely).

Gravity: the plant is written about the levitated equilibrium, where the permanent-magnet bias force carries the
weight; below it the negative stiffness Kp (Table 2) gives the net downward force ``|Kp| (-z)`` that the catcher
carries when the rotor rests on it (the linear bearing model extended to the catcher; see docs/simulation.md).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from shfes_opt.components.validation import require


@dataclass(frozen=True)
class CatcherParams:
    """Touch-down bearing.

    Parameters
    ----------
    axial_clearance_m
        Distance from the levitated equilibrium down to the axial catcher face [m].
    radial_clearance_m
        Radial clearance from the centred rotor to the radial catcher [m].
    ring_radius_m
        Radius of the axial contact ring [m].
    axial_stiffness_n_per_m
        Total stiffness of the axial ring in full contact [N/m].
    radial_stiffness_n_per_m
        Radial contact stiffness [N/m].
    damping_ratio
        Damping ratio of the rotor's bounce on each contact stiffness [-].
    """

    axial_clearance_m: float
    radial_clearance_m: float
    ring_radius_m: float
    axial_stiffness_n_per_m: float
    radial_stiffness_n_per_m: float
    damping_ratio: float

    def __post_init__(self) -> None:
        require("CatcherParams", self, [f.name for f in fields(self) if f.name != "damping_ratio"])
        require("CatcherParams", self, ("damping_ratio",), "nonnegative")

    def damping(self, mass_kg: float) -> tuple[float, float]:
        """Axial and radial contact damping [N s/m] from the damping ratio and the rotor mass."""
        return (2 * self.damping_ratio * np.sqrt(self.axial_stiffness_n_per_m * mass_kg),
                2 * self.damping_ratio * np.sqrt(self.radial_stiffness_n_per_m * mass_kg))


def contact_force(catcher: CatcherParams, mass_kg: float, q: ca.SX | ca.MX, v: ca.SX | ca.MX,
                  eps: float = 1e-12) -> ca.SX | ca.MX:
    """Generalised contact force on the rotor [N m, N m, N, N, N] (see the module docstring).

    Parameters
    ----------
    catcher
        Catcher-bearing parameters.
    mass_kg
        Rotor mass [kg] (sets the damping from the damping ratio).
    q, v
        Rotor coordinates [rad, m] and their rates [rad/s, m/s], 5-vectors.
    eps
        Regularisation of |theta| and |x| at zero [rad, m] (the directions are then irrelevant: b = 0).
    """
    c_ax, c_rad = catcher.damping(mass_kg)
    k, r = catcher.axial_stiffness_n_per_m, catcher.ring_radius_m
    th = q[0:2]
    th_norm = ca.sqrt(th[0] ** 2 + th[1] ** 2 + eps ** 2)
    a = -(q[4] + catcher.axial_clearance_m)
    b = r * th_norm
    cos_u0 = ca.fmin(ca.fmax(-a / ca.fmax(b, eps), -1.0), 1.0)
    u0 = ca.if_else(a >= b, np.pi, ca.if_else(a <= -b, 0.0, ca.acos(cos_u0)))
    sin_u0 = ca.sin(u0)
    f_spring = k / np.pi * (a * u0 + b * sin_u0)
    m_spring = k * r / np.pi * (a * sin_u0 + b * (u0 + sin_u0 * ca.cos(u0)) / 2)   # magnitude, opposes tilt
    f_ax = ca.fmax(f_spring + c_ax * u0 / np.pi * (-v[4]), 0.0)
    arc = u0 / np.pi
    m_damp = c_ax * r ** 2 * (u0 + sin_u0 * ca.cos(u0)) / (2 * np.pi)
    tilt = ca.if_else(arc > 0, -m_spring * th / th_norm - m_damp * v[0:2], ca.DM.zeros(2))
    tilt = ca.if_else(f_ax > 0, tilt, ca.DM.zeros(2))

    xy, vxy = q[2:4], v[2:4]
    rad = ca.sqrt(xy[0] ** 2 + xy[1] ** 2 + eps ** 2)
    n = xy / rad
    pen = rad - catcher.radial_clearance_m
    f_r = ca.fmax(catcher.radial_stiffness_n_per_m * pen + c_rad * ca.dot(n, vxy), 0.0)
    radial = ca.if_else(pen > 0, -f_r * n, ca.DM.zeros(2))
    return ca.vertcat(tilt, radial, f_ax)


def contact_margin(catcher: CatcherParams, q: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """Largest penetration of the axial ring or the radial contact [m]; > 0 in contact."""
    th = ca.sqrt(q[0] ** 2 + q[1] ** 2)
    axial = -(q[4] + catcher.axial_clearance_m) + catcher.ring_radius_m * th
    radial = ca.sqrt(q[2] ** 2 + q[3] ** 2) - catcher.radial_clearance_m
    return ca.fmax(axial, radial)
