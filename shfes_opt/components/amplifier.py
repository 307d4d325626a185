"""Power amplifiers and coils, Eqs. (16)-(18).

Each channel is a proportional current-feedback amplifier driving a coil:

    V = sat_V( K_PA (sat_I(G_PA v) - i) ),      L di/dt + R i = V                      (Eq. 16-17)

``v`` is the controller's command [V], ``i`` the coil current [A] and ``V`` the amplifier's output voltage [V].
The limits are exact clips (``fmin``/``fmax``), not smooth approximations: about the unsaturated operating
point the linearisation is then exactly the linear amplifier, and a smooth ``tanh`` would bend the gain well
inside the limits. The current limit acts on the current demand, as in a current-commanded amplifier, so the
steady coil current stays within ``+-current_limit_a`` (to within the loop's small static error).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from shfes_opt.components.validation import require


@dataclass(frozen=True)
class AmplifierChannel:
    """One amplifier and its coil.

    Parameters
    ----------
    inductance_h
        Coil inductance L [H] (Eq. 18).
    resistance_ohm
        Coil resistance R [ohm] (Eq. 18).
    gain_v_per_a
        Current-loop gain K_PA [V/A] (Eq. 16).
    command_gain_a_per_v
        Command sensitivity G_PA [A/V] (Eq. 16).
    voltage_limit_v
        Output voltage limit V_lim [V] (Eq. 17).
    current_limit_a
        Current-demand limit [A].
    """

    inductance_h: float
    resistance_ohm: float
    gain_v_per_a: float
    command_gain_a_per_v: float
    voltage_limit_v: float
    current_limit_a: float

    def __post_init__(self) -> None:
        require("AmplifierChannel", self, [f.name for f in fields(self)])

    @property
    def bandwidth_rad_per_s(self) -> float:
        """Closed current-loop pole (K_PA + R) / L [rad/s]."""
        return (self.gain_v_per_a + self.resistance_ohm) / self.inductance_h

    @property
    def static_gain_a_per_v(self) -> float:
        """Steady current per command volt, G_PA K_PA / (K_PA + R) [A/V]."""
        return self.command_gain_a_per_v * self.gain_v_per_a / (self.gain_v_per_a + self.resistance_ohm)


def clip(x: ca.SX | ca.MX, limit: np.ndarray) -> ca.SX | ca.MX:
    """Elementwise exact saturation to +-limit."""
    return ca.fmin(ca.fmax(x, -limit), limit)


def coil_model(channels: tuple[AmplifierChannel, ...], v_cmd: ca.SX | ca.MX, current: ca.SX | ca.MX
               ) -> tuple[ca.SX | ca.MX, ca.SX | ca.MX]:
    """Coil-current derivative and amplifier voltage, Eqs. (16)-(17).

    Parameters
    ----------
    channels
        One :class:`AmplifierChannel` per control axis.
    v_cmd
        Controller voltage commands v [V].
    current
        Coil currents i [A] (states).

    Returns
    -------
    (di/dt [A/s], V [V])
    """
    col = lambda name: np.array([getattr(c, name) for c in channels])  # noqa: E731
    demand = clip(col("command_gain_a_per_v") * v_cmd, col("current_limit_a"))
    volts = clip(col("gain_v_per_a") * (demand - current), col("voltage_limit_v"))
    di_dt = (volts - col("resistance_ohm") * current) / col("inductance_h")
    return di_dt, volts


def ideal_current(channels: tuple[AmplifierChannel, ...], v_cmd: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """Ideal amplifier (a study option): the current follows the clipped demand instantly [A]."""
    gain = np.array([c.command_gain_a_per_v for c in channels])
    return clip(gain * v_cmd, np.array([c.current_limit_a for c in channels]))
