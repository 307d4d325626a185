"""Position sensors and their runout, Eqs. (19)-(20).

Sensor output (per control axis, in volts):

    T_sn u' + u = G_sn (q_s - q_f + q_r)                                                 (Eq. 19)

with ``q_s`` the stator (sensor-carrier) motion and ``q_f`` the rotor's, both in the bearing's coordinates
``[theta_x, theta_y, x, y, z]``, and ``q_r`` the runout. The translational gain is the probes' 7.362 V/mm. A
tilt is read by a pair of axial probes at radius ``probe_radius_m``; the tilt channel carries their half
difference, so its gain is ``G_sn * probe_radius_m`` [V/rad]. Runout (Eq. 20) is a sum of spin-speed harmonics;
radial and tilt runout whirl forward (x, theta_x ~ cos, y, theta_y ~ sin), axial runout is ~ sin.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from shfes_opt.components.validation import require


@dataclass(frozen=True)
class RunoutParams:
    """Runout harmonics of Eq. (20).

    Parameters
    ----------
    harmonics
        Harmonic orders n of the spin frequency [-].
    radial_m, axial_m, tilt_rad
        Amplitude of each harmonic in the radial [m], axial [m] and tilt [rad] channels.
    """

    harmonics: tuple[int, ...]
    radial_m: tuple[float, ...]
    axial_m: tuple[float, ...]
    tilt_rad: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.harmonics)
        for name in ("radial_m", "axial_m", "tilt_rad"):
            vals = getattr(self, name)
            if len(vals) != n:
                raise ValueError(f"RunoutParams.{name} has {len(vals)} values for {n} harmonics")
            require(f"RunoutParams.{name}", dict(enumerate(vals)), range(n), "nonnegative")
        if any(h < 1 for h in self.harmonics):
            raise ValueError(f"RunoutParams.harmonics = {self.harmonics!r}: orders must be >= 1")

    def phasors(self) -> list[tuple[int, np.ndarray]]:
        """Complex amplitude per harmonic: q_r(t) = Re(c exp(j n phase)), c over [theta_x, theta_y, x, y, z]."""
        out = []
        for k, n in enumerate(self.harmonics):
            a_t, a_r, a_z = self.tilt_rad[k], self.radial_m[k], self.axial_m[k]
            out.append((n, np.array([a_t, -1j * a_t, a_r, -1j * a_r, -1j * a_z])))
        return out


#: The model file's optional sensor keys: dotted key -> (the value an absent key means, why). The model files
#: written before them leave them out, so their hashes (which the committed results pin) stay; an uncertainty
#: file may vary them all the same (:meth:`~shfes_opt.inputs.uncertainty.Uncertainty.model_text` writes the line).
OPTIONAL_KEYS = {
    "sensor.latency_s": (0.0, "default: absent from the model file, no delay beyond the controller file's "
                              "computation delay"),
    "sensor.speed_estimate_factor": (1.0, "default: absent from the model file, the tracking notches at the "
                                          "true spin speed"),
    "sensor.sensitivity_factor": (1.0, "default: absent from the model file, the probes read at the calibrated "
                                       "sensitivity the controller's T_u2v divides by"),
}
#: Model keys an uncertainty file may not vary, and why: the controller is calibrated to them, so a drawn value
#: moves the plant and the controller alike and changes no loop (a certificate over it would claim a spread that
#: no draw had).
CALIBRATED_KEYS = {
    "sensor.sensitivity_v_per_m": "the controller's T_u2v (Eq. 21) is calibrated to it, so a drawn value varies "
                                  "nothing; vary sensor.sensitivity_factor (the probe's true sensitivity over it)",
}


@dataclass(frozen=True)
class SensorParams:
    """Position-sensor parameters.

    Parameters
    ----------
    sensitivity_v_per_m
        Probe sensitivity G_sn [V/m] (7.362 V/mm, Sec. 3.4, Fig. 7).
    bandwidth_hz
        First-order sensor bandwidth [Hz]; T_sn = 1 / (2 pi bandwidth) (Sec. 3.4).
    probe_radius_m
        Radius of the axial probe pair that reads tilt [m].
    runout
        Runout harmonics, Eq. (20).
    latency_s
        The signal chain's delay beyond the controller file's computation delay [s] (ADC conversion, the
        anti-alias filter's group delay, a late interrupt): the loop's dead time is the controller's plus this,
        the same on every channel, so it joins the controller's Pade dead time (``Digital.ode``). Optional in a
        model file (:data:`OPTIONAL_KEYS`): absent, 0 (the controller's delay is the loop's).
    speed_estimate_factor
        The spin speed the controller's tracking notches are placed at, as a factor of the true speed [-] (the
        speed measurement's error). Optional: absent, 1 (the notches sit on the harmonics).
    sensitivity_factor
        The probes' true sensitivity as a factor of ``sensitivity_v_per_m`` [-], the calibrated value the
        controller's T_u2v (Eq. 21) divides by (a calibration's error, its drift with gap, temperature and target
        material): the plant reads with :meth:`gains`, the controller scales by :meth:`calibrated_gains`.
        Optional: absent, 1 (the probes read as calibrated).
    """

    sensitivity_v_per_m: float
    bandwidth_hz: float
    probe_radius_m: float
    runout: RunoutParams
    latency_s: float = 0.0
    speed_estimate_factor: float = 1.0
    sensitivity_factor: float = 1.0

    def __post_init__(self) -> None:
        require("SensorParams", self, ("sensitivity_v_per_m", "bandwidth_hz", "probe_radius_m"))

    @property
    def time_constant_s(self) -> float:
        """T_sn of Eq. (19) [s]."""
        return 1.0 / (2.0 * np.pi * self.bandwidth_hz)

    def gains(self) -> np.ndarray:
        """G_sn per axis, the probes' true gains [V/rad, V/rad, V/m, V/m, V/m] (the calibrated ones times
        ``sensitivity_factor``)."""
        return self.sensitivity_factor * self.calibrated_gains()

    def calibrated_gains(self) -> np.ndarray:
        """The gains the controller's T_u2v (Eq. 21) divides by: ``sensitivity_v_per_m`` per axis [V/rad, V/rad,
        V/m, V/m, V/m]."""
        g = self.sensitivity_v_per_m
        return np.array([g * self.probe_radius_m, g * self.probe_radius_m, g, g, g])


def sensor_reading(sensor: SensorParams, q_stator: ca.SX, q_rotor: ca.SX, runout: ca.SX) -> ca.SX:
    """The right-hand side of Eq. (19), ``G_sn (q_s - q_f + q_r)`` [V]: the output of an ideal sensor.

    Parameters
    ----------
    q_stator, q_rotor, runout
        Sensor-carrier motion q_s, rotor motion q_f and runout q_r, ``[theta_x, theta_y, x, y, z]`` [rad, m].
    """
    return sensor.gains() * (q_stator - q_rotor + runout)


def sensor_lag(sensor: SensorParams, reading: ca.SX, u: ca.SX) -> ca.SX:
    """u' of Eq. (19), ``(G_sn (q_s - q_f + q_r) - u) / T_sn`` [V/s].

    Parameters
    ----------
    reading
        :func:`sensor_reading` [V].
    u
        The sensor's output [V].
    """
    return (reading - u) / sensor.time_constant_s
