"""Assembly of the whole electromechanical plant as one CasADi symbolic model.

The plant is an ODE (a DAE without algebraic variables: the amplifier voltage, the only quantity defined
implicitly in Eq. (16), is an explicit saturated function of the states and inputs)

    x' = f(x, v_cmd, runout, f_imbalance, omega)

with the state vector laid out by :class:`StateLayout`:

==============  ==========================================================  =========================
block           meaning                                                     equations
==============  ==========================================================  =========================
rotor_q         flywheel ``[theta_x, theta_y, x, y, z]`` [rad, m]           Eq. (14)-(15)
rotor_v         their rates [rad/s, m/s]                                    Eq. (14)-(15)
housing_q       housing coordinates (modal, reduced; or all 144 DOF)        Eq. (7), (9)
housing_v       their rates
eddy            states of the fitted eddy-current transfer functions        Eq. (5)-(6)
coil_current    coil currents [A]                                           Eq. (16)-(18)
sensor          sensor output voltages [V]                                  Eq. (19)
==============  ==========================================================  =========================

Inputs: ``v_cmd`` (5 controller voltage commands [V]), ``runout`` (5, [rad, m], Eq. 20), ``f_imbalance``
(5 generalised forces on the rotor [N m, N], Eq. 14), ``omega`` (spin speed [rad/s]) and ``d_eddy`` (5, [A]: an
additive perturbation of the eddy-filtered current of Eq. (5), zero in operation; it is where the exact-eddy
verification, :mod:`shfes_opt.system.exact_eddy`, closes the difference between the fitted and the exact response).
The operating point is the levitated equilibrium: every state and input zero, amplifiers unsaturated.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np

from shfes_opt.components import amplifier as amp
from shfes_opt.components import housing as hsg
from shfes_opt.components import housing_modes
from shfes_opt.components.bearing import (
    AXIS_GROUPS,
    GROUPS,
    bearing_force,
    eddy_state_space,
)
from shfes_opt.components.eddy import EddyFit, fit_eddy
from shfes_opt.components.sensor import sensor_lag, sensor_reading
from shfes_opt.components.stator import stator_coordinates
from shfes_opt.inputs.model import ModelParams
from shfes_opt.numerics.poles import eigenvalues

INPUT_NAMES = ("x", "v_cmd", "runout", "f_imbalance", "omega", "d_eddy")
OUTPUT_NAMES = ("xdot", "u_sensor", "v_amp", "i_coil", "q_rotor", "q_bearing", "f_bearing")


@dataclass(frozen=True)
class StateLayout:
    """Names and slices of the plant's state vector."""

    blocks: tuple[tuple[str, int], ...]

    @property
    def n(self) -> int:
        return sum(size for _, size in self.blocks)

    def __getitem__(self, name: str) -> slice:
        start = 0
        for block, size in self.blocks:
            if block == name:
                return slice(start, start + size)
            start += size
        raise KeyError(f"no state block {name!r}; blocks are {[b for b, _ in self.blocks]}")

    def sizes(self) -> dict[str, int]:
        return dict(self.blocks)


@dataclass(frozen=True)
class LinearPlant:
    """Linearisation of the plant at one spin speed about the levitated equilibrium.

    ``x' = A x + B_v v_cmd + B_r runout + B_f f_imbalance``; ``u_sensor = C_u x + D_ur runout``;
    ``v_amp = C_V x + D_Vv v_cmd``; ``i_coil = C_i x + D_iv v_cmd``.
    """

    omega_rad_per_s: float
    A: np.ndarray
    B_v: np.ndarray
    B_r: np.ndarray
    B_f: np.ndarray
    C_u: np.ndarray
    D_ur: np.ndarray
    C_V: np.ndarray
    D_Vv: np.ndarray
    C_i: np.ndarray
    D_iv: np.ndarray

    def poles(self) -> np.ndarray:
        """Eigenvalues of A [1/s], sorted by real part, then imaginary part."""
        return eigenvalues(self.A)


@dataclass(frozen=True)
class Plant:
    """The assembled plant: one CasADi function, its state layout and its linearisation.

    Build with :func:`build_plant`.
    """

    model: ModelParams
    layout: StateLayout
    function: ca.Function
    linear_function: ca.Function
    eddy_fits: dict[str, EddyFit] = field(repr=False)
    housing_model: "hsg.HousingModel | None" = field(repr=False)
    housing_reduced: "housing_modes.ReducedHousing | None" = field(repr=False)

    def linearize(self, omega_rad_per_s: float) -> LinearPlant:
        """Exact (CasADi Jacobian) linearisation at spin speed ``omega_rad_per_s`` [rad/s]."""
        out = self.linear_function(omega_rad_per_s)
        mats = [np.array(m, dtype=float) for m in out]
        return LinearPlant(float(omega_rad_per_s), *mats)

    def dae(self) -> dict:
        """The plant as a CasADi DAE dict ``{x, p, ode}`` for ``ca.integrator``; p = [v_cmd, runout, f_imb, omega]."""
        x = ca.MX.sym("x", self.layout.n)
        p = ca.MX.sym("p", 16)
        res = self.function(x=x, v_cmd=p[0:5], runout=p[5:10], f_imbalance=p[10:15], omega=p[15])
        return {"x": x, "p": p, "ode": res["xdot"]}

    @cached_property
    def housing_mass(self) -> np.ndarray:
        """Mass matrix of the housing coordinates ``housing_q`` [kg, kg m^2]: the FE mass matrix of all 144 DOF
        (housing "full"), the reduced model's (the identity: its modes are mass-normalised, "flexible"), or
        empty ("rigid")."""
        n = self.layout.sizes()["housing_q"]
        if not n:
            return np.zeros((0, 0))
        return self.housing_reduced.M_r if self.housing_reduced is not None else self.housing_model.M

    def kinetic_energies(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Each part's kinetic energy in the modes ``x`` (state vectors, one per column, led by this plant's
        layout: a closed loop's modes will do), up to the modes' common factor ``|lambda|^2 / 2``.

        A mode ``x e^{lambda t}`` moves every coordinate at ``lambda q``, so the parts' energies are
        ``q^H M q`` with the rotor's M_f = diag(It, It, m, m, m) of Eq. (14) summed per axis group (keys
        :data:`~shfes_opt.components.bearing.GROUPS`) and the housing's :attr:`housing_mass` ("housing"; zero for
        a rigid housing); their ratios are the parts' shares of the mode's kinetic energy.

        Returns
        -------
        dict
            Part name -> energies, shape ``x.shape[1:]`` [kg m^2 or kg times the coordinates' units squared].
        """
        x = np.asarray(x)
        q = x[self.layout["rotor_q"]]
        w = np.diag(self.model.rotor.mass_matrix())
        out = {g: np.zeros(x.shape[1:]) for g in GROUPS}
        for k, g in enumerate(AXIS_GROUPS):
            out[g] = out[g] + w[k] * np.abs(q[k]) ** 2
        h = x[self.layout["housing_q"]]
        out["housing"] = np.real(np.sum(h.conj() * (self.housing_mass @ h), axis=0))
        return out

    def rotor_energy_share(self, x: np.ndarray) -> np.ndarray:
        """The rotor's share [-] of the kinetic energy (rotor and housing) of each mode ``x`` (columns, as for
        :meth:`kinetic_energies`); 1 for a rigid housing, 0 for a mode that moves neither."""
        e = self.kinetic_energies(x)
        rotor = sum(e[g] for g in GROUPS)
        return rotor / np.maximum(rotor + e["housing"], 1e-300)

    @cached_property
    def housing_modes(self) -> dict | None:
        """The stator's modes alone (bearing mass included, no magnetic coupling), as Table 4 [Hz]."""
        if self.housing_model is None:
            return None
        return housing_modes.classify_modes(self.housing_model)


def build_plant(model: ModelParams) -> Plant:
    """Assemble the plant's CasADi function from validated model parameters.

    Parameters
    ----------
    model
        Parameters from :func:`shfes_opt.inputs.model.load_model`; ``model.options`` selects the components
        (rigid, reduced or full housing; fitted or no eddy currents; coil or ideal amplifier; filtered or ideal
        sensor).
    """
    opts = model.options
    rotor, bearing, sensor = model.rotor, model.bearing, model.sensor
    channels = model.amplifier.channels()

    # The stator FEM is built even for a rigid-housing study: its modes (Table 4) are reported either way.
    housing_model = hsg.build_housing(model.housing)
    stator = stator_coordinates(housing_model, opts.housing, model.housing_reduction_cutoff_hz)
    n_h = stator.n

    fits = {g: fit_eddy(bearing.eddy(g) if opts.eddy == "fitted" else replace(bearing.eddy(g), kind="none"))
            for g in GROUPS}
    e_a, e_b, e_c, e_d = eddy_state_space([fits[g] for g in AXIS_GROUPS])
    n_e = e_a.shape[0]
    n_i = 5 if opts.amplifier == "coil" else 0
    n_s = 5 if opts.sensor == "filtered" else 0

    layout = StateLayout((("rotor_q", 5), ("rotor_v", 5), ("housing_q", n_h), ("housing_v", n_h),
                          ("eddy", n_e), ("coil_current", n_i), ("sensor", n_s)))

    x = ca.SX.sym("x", layout.n)
    v_cmd = ca.SX.sym("v_cmd", 5)
    runout = ca.SX.sym("runout", 5)
    f_imb = ca.SX.sym("f_imbalance", 5)
    omega = ca.SX.sym("omega")
    d_eddy = ca.SX.sym("d_eddy", 5)

    q_f, v_f = x[layout["rotor_q"]], x[layout["rotor_v"]]
    q_h, v_h = x[layout["housing_q"]], x[layout["housing_v"]]
    x_eddy = x[layout["eddy"]]

    if n_i:
        i_coil = x[layout["coil_current"]]
        di_dt, v_amp = amp.coil_model(channels, v_cmd, i_coil)
    else:
        i_coil = amp.ideal_current(channels, v_cmd)
        di_dt = ca.SX(0, 1)
        v_amp = np.array([c.resistance_ohm for c in channels]) * i_coil  # quasi-static: no inductance

    x_eddy_dot = ca.mtimes(e_a, x_eddy) + ca.mtimes(e_b, i_coil)                          # TF_if of Eq. (5)
    i_eff = ca.mtimes(e_c, x_eddy) + ca.mtimes(e_d, i_coil) + d_eddy

    q_bearing = stator.bearing_motion(q_h)
    f_em = bearing_force(bearing, q_bearing, q_f, i_eff)                                   # Eq. (5)
    a_f = rotor.acceleration(v_f, f_em + f_imb, omega)                                     # Eq. (14)
    a_h = stator.acceleration(q_h, v_h, f_em)                                              # Eq. (7)

    measured = sensor_reading(sensor, stator.sensor_motion(q_h), q_f, runout)              # Eq. (19)
    if n_s:
        u_s = x[layout["sensor"]]
        u_dot = sensor_lag(sensor, measured, u_s)
    else:
        u_s = measured
        u_dot = ca.SX(0, 1)

    xdot = ca.vertcat(v_f, a_f, v_h, a_h, x_eddy_dot, di_dt, u_dot)
    function = ca.Function("plant", [x, v_cmd, runout, f_imb, omega, d_eddy],
                           [xdot, u_s, v_amp, i_coil, q_f, q_bearing, f_em], list(INPUT_NAMES), list(OUTPUT_NAMES))

    # Linearisation about the equilibrium (all zero), speed left symbolic: one build serves every speed.
    signals = ca.vertcat(x, v_cmd, runout, f_imb, d_eddy)
    jac = lambda out, wrt: ca.substitute(ca.jacobian(out, wrt), signals, ca.DM.zeros(signals.numel()))  # noqa: E731
    linear_function = ca.Function(
        "plant_linear", [omega],
        [jac(xdot, x), jac(xdot, v_cmd), jac(xdot, runout), jac(xdot, f_imb),
         jac(u_s, x), jac(u_s, runout), jac(v_amp, x), jac(v_amp, v_cmd), jac(i_coil, x), jac(i_coil, v_cmd)],
        ["omega"], ["A", "B_v", "B_r", "B_f", "C_u", "D_ur", "C_V", "D_Vv", "C_i", "D_iv"])

    return Plant(model=model, layout=layout, function=function, linear_function=linear_function,
                 eddy_fits=fits, housing_model=housing_model, housing_reduced=stator.reduced)

