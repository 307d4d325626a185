"""The combination magnetic bearing (CAMB), Eq. (5), with eddy-current dynamics, Eq. (6).

    f_em = K_p (q_s* - q_f) + K_i TF_if(s) i                                             (Eq. 5)

in the bearing's coordinates ``[theta_x, theta_y, x, y, z]``. Table 2 gives negative ``K_p``: with the relative
displacement ``q_s* - q_f`` this is a destabilising negative stiffness on the rotor (the permanent-magnet bias
attracts the rotor further the closer it gets). ``f_em`` acts on the rotor; ``-f_em`` acts on the stator
(Eq. 7). ``TF_if`` is one rational transfer function per axis with unit DC gain, fitted by vector fitting to the
eddy-current response (:mod:`shfes_opt.components.eddy`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from shfes_opt.components.eddy import EddyFit, EddyParams
from shfes_opt.components.validation import require

#: The five control axes in the paper's order (the one definition: every module names the axes from here), and
#: the actuator group of each.
AXIS_NAMES = ("theta_x", "theta_y", "x", "y", "z")
AXIS_GROUPS = ("tilt", "tilt", "radial", "radial", "axial")
#: The three actuator groups, each once, in the axes' order (Table 2's): the keys of every per-group table (gains,
#: stages, eddy models, amplifier channels, tuning goals).
GROUPS = tuple(dict.fromkeys(AXIS_GROUPS))


@dataclass(frozen=True)
class BearingParams:
    """Static coefficients (Table 2) and eddy-current models of the CAMB.

    Parameters
    ----------
    kp_tilt_n_m_per_rad, kp_radial_n_per_m, kp_axial_n_per_m
        Position stiffness K_p [N m/rad, N/m, N/m]; negative (destabilising), Table 2.
    ki_tilt_n_m_per_a, ki_radial_n_per_a, ki_axial_n_per_a
        Current stiffness K_i [N m/A, N/A, N/A], Table 2.
    eddy_tilt, eddy_radial, eddy_axial
        Eddy-current response of each actuator group, Eq. (6).
    """

    kp_tilt_n_m_per_rad: float
    kp_radial_n_per_m: float
    kp_axial_n_per_m: float
    ki_tilt_n_m_per_a: float
    ki_radial_n_per_a: float
    ki_axial_n_per_a: float
    eddy_tilt: EddyParams
    eddy_radial: EddyParams
    eddy_axial: EddyParams

    def __post_init__(self) -> None:
        # a permanent-magnet biased bearing's position stiffness is negative (Table 2)
        require("BearingParams", self, ("kp_tilt_n_m_per_rad", "kp_radial_n_per_m", "kp_axial_n_per_m"), "negative")
        require("BearingParams", self, ("ki_tilt_n_m_per_a", "ki_radial_n_per_a", "ki_axial_n_per_a"))

    def kp(self) -> np.ndarray:
        """K_p per axis [N m/rad x2, N/m x3]."""
        kp = {"tilt": self.kp_tilt_n_m_per_rad, "radial": self.kp_radial_n_per_m, "axial": self.kp_axial_n_per_m}
        return np.array([kp[g] for g in AXIS_GROUPS])

    def ki(self) -> np.ndarray:
        """K_i per axis [N m/A x2, N/A x3]."""
        ki = {"tilt": self.ki_tilt_n_m_per_a, "radial": self.ki_radial_n_per_a, "axial": self.ki_axial_n_per_a}
        return np.array([ki[g] for g in AXIS_GROUPS])

    def eddy(self, group: str) -> EddyParams:
        """Eddy model of an axis group (one of :data:`GROUPS`)."""
        return {"tilt": self.eddy_tilt, "radial": self.eddy_radial, "axial": self.eddy_axial}[group]


def bearing_force(bearing: BearingParams, q_stator: ca.SX, q_rotor: ca.SX, i_eff: ca.SX) -> ca.SX:
    """The bearing force on the rotor, Eq. (5): ``f_em = K_p (q_s* - q_f) + K_i i_eff`` [N m, N].

    Parameters
    ----------
    bearing
        Table 2's coefficients.
    q_stator, q_rotor
        Bearing stator motion q_s* and rotor motion q_f, each ``[theta_x, theta_y, x, y, z]`` [rad, m].
    i_eff
        The eddy-filtered coil currents ``TF_if(s) i`` [A] (:func:`eddy_state_space`).
    """
    return bearing.kp() * (q_stator - q_rotor) + bearing.ki() * i_eff


def eddy_state_space(fits: list[EddyFit]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Block-diagonal state space ``(A, B, C, D)`` of the five per-axis eddy transfer functions TF_if of Eq. (5)
    (input: the coil currents [A]; output: the effective currents [A])."""
    n = sum(f.A.shape[0] for f in fits)
    A = np.zeros((n, n))
    B = np.zeros((n, 5))
    C = np.zeros((5, n))
    D = np.zeros((5, 5))
    k = 0
    for axis, f in enumerate(fits):
        m = f.A.shape[0]
        A[k:k + m, k:k + m] = f.A
        B[k:k + m, axis] = np.asarray(f.B).ravel()
        C[axis, k:k + m] = np.asarray(f.C).ravel()
        D[axis, axis] = float(np.asarray(f.D).ravel()[0])
        k += m
    return A, B, C, D
