"""The flywheel: a 5-DOF rigid body with gyroscopics and imbalance, Eqs. (14)-(15).

Coordinates are the paper's ``q_f = [theta_x, theta_y, x, y, z]`` (Eq. 14) about the levitated equilibrium;
spin is about +z at ``omega`` [rad/s]. With angular momentum ``Ip omega`` along the tilted spin axis
``(theta_y, -theta_x, 1)`` the moment equations are

    It theta_x'' + Ip omega theta_y' = M_x,
    It theta_y'' - Ip omega theta_x' = M_y,

which is Eq. (15)'s ``G_f`` with ``G[0, 1] = +Ip omega`` and ``G[1, 0] = -Ip omega``. In the complex tilt
``phi = theta_x + j theta_y`` the free rotor whirls at ``s = +j omega Ip / It``, i.e. forward (with the spin).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from shfes_opt.components.validation import require

#: Gravity [m/s^2], to the three figures the housing's calibration load (5443 kg x 9.81 m/s^2) was fitted with.
GRAVITY_M_PER_S2 = 9.81


@dataclass(frozen=True)
class RotorParams:
    """Flywheel mass properties and balance quality.

    Parameters
    ----------
    mass_kg
        Flywheel mass [kg] (Table 1).
    polar_inertia_kg_m2
        Polar moment of inertia Ip [kg m^2] (Table 1).
    transverse_inertia_kg_m2
        Transverse moment of inertia It about a diameter through the centre of mass [kg m^2].
    balance_grade_m_per_s
        ISO 1940 balance grade G = e * omega_rated [m/s] (G2.5 is 2.5e-3 m/s).
    rated_speed_rad_per_s
        Speed at which the balance grade is defined [rad/s].
    """

    mass_kg: float
    polar_inertia_kg_m2: float
    transverse_inertia_kg_m2: float
    balance_grade_m_per_s: float
    rated_speed_rad_per_s: float

    def __post_init__(self) -> None:
        require("RotorParams", self, ("mass_kg", "polar_inertia_kg_m2", "transverse_inertia_kg_m2",
                                      "rated_speed_rad_per_s"))
        require("RotorParams", self, ("balance_grade_m_per_s",), "nonnegative")

    @property
    def weight_n(self) -> float:
        """The flywheel's weight m g [N]: the load the housing sags under (Sec. 5.1)."""
        return self.mass_kg * GRAVITY_M_PER_S2

    @property
    def eccentricity_m(self) -> float:
        """Mass eccentricity e = G / omega_rated [m] implied by the balance grade."""
        return self.balance_grade_m_per_s / self.rated_speed_rad_per_s

    def mass_matrix(self) -> np.ndarray:
        """M_f = diag(It, It, m, m, m) of Eq. (14) [kg m^2, kg]."""
        it, m = self.transverse_inertia_kg_m2, self.mass_kg
        return np.diag([it, it, m, m, m])

    def gyroscopic_unit(self) -> np.ndarray:
        """G_f / omega of Eq. (15) [kg m^2]: G_f(omega) = omega * gyroscopic_unit()."""
        g = np.zeros((5, 5))
        g[0, 1] = self.polar_inertia_kg_m2
        g[1, 0] = -self.polar_inertia_kg_m2
        return g

    def acceleration(self, q_dot: ca.SX | ca.MX, force: ca.SX | ca.MX, omega: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """q_f'' = M_f^-1 (f - G_f(omega) q_f'), Eq. (14) [rad/s^2, m/s^2].

        Parameters
        ----------
        q_dot
            Rotor velocities [rad/s, m/s], 5-vector.
        force
            Generalised forces on the rotor [N m, N], 5-vector (bearing plus imbalance).
        omega
            Spin speed [rad/s].
        """
        minv = np.diag(1.0 / np.diag(self.mass_matrix()))
        return ca.mtimes(minv, force - omega * ca.mtimes(self.gyroscopic_unit(), q_dot))


def imbalance_phasor(rotor: RotorParams, omega_rad_per_s: float) -> np.ndarray:
    """Complex amplitude F of the imbalance force of Eq. (14) at a constant speed: f_im(t) = Re(F exp(j omega t)).

    Parameters
    ----------
    rotor
        Rotor parameters (mass and eccentricity).
    omega_rad_per_s
        Spin speed [rad/s].

    Returns
    -------
    ndarray
        Shape ``(5,)`` complex, over ``[theta_x, theta_y, x, y, z]`` [N m, N]: ``m e w^2 [0, 0, 1, -j, 0]``, the
        phasor of :func:`imbalance_force` at spin angle ``omega t``.
    """
    return rotor.mass_kg * rotor.eccentricity_m * omega_rad_per_s**2 * np.array([0, 0, 1, -1j, 0])


def imbalance_force(rotor: RotorParams, phase_rad: np.ndarray | float, omega_rad_per_s: np.ndarray | float
                    ) -> np.ndarray:
    """Imbalance force of Eq. (14), f_im = [0, 0, m e w^2 cos(wt), m e w^2 sin(wt), 0] [N].

    Parameters
    ----------
    rotor
        Rotor parameters (mass and eccentricity).
    phase_rad
        Spin angle [rad] (omega t at constant speed; the integral of the speed on a ramp).
    omega_rad_per_s
        Spin speed [rad/s].

    Returns
    -------
    ndarray
        Shape ``(..., 5)`` generalised force in the rotor's coordinates.
    """
    phase = np.asarray(phase_rad, dtype=float)
    amp = rotor.mass_kg * rotor.eccentricity_m * np.asarray(omega_rad_per_s, dtype=float) ** 2
    out = np.zeros(np.broadcast(phase, amp).shape + (5,))
    out[..., 2] = amp * np.cos(phase)
    out[..., 3] = amp * np.sin(phase)
    return out
