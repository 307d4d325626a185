"""The closed loop: plant plus controller as one CasADi function of the states, the spin speed and the
controller's tuning vector, and its linearisation at any speed.

Signals (per axis, order [theta_x, theta_y, x, y, z]):

    u      = sensor output [V] (plant)
    e      = u + d_in - u_T, the controller's input [V]; ``d_in`` is the ISO 14839-3 injection point
    v      = clip(controller(T_u2v e), +-DAC) [V], the amplifier commands

The sensitivity seen at axis k is the transfer d_in_k -> e_k with every loop closed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import control
import numpy as np

from shfes_opt.components.amplifier import clip
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import Controller, sensor_scaling
from shfes_opt.numerics.poles import eigenvalues
from shfes_opt.system.plant import Plant
from shfes_opt.system.symmetry import structural_basis

CL_INPUTS = ("x", "omega", "theta", "runout", "f_imbalance", "d_in", "u_target")
CL_OUTPUTS = ("xdot", "e", "v_cmd", "v_amp", "i_coil", "q_rotor", "q_bearing")


#: Inputs of the linear closed loop, in column order of ``B`` and ``D``: 5 each.
LIN_INPUTS = ("d_in", "runout", "f_imbalance", "d_eddy")
#: Outputs of the linear closed loop: 5 each.
LIN_OUTPUTS = ("e", "v_cmd", "v_amp", "i_coil", "q_rotor", "q_bearing")


@dataclass(frozen=True)
class LinearClosedLoop:
    """Linear closed loop at one speed: ``x' = A x + B w``, ``y_name = C[name] x + D[name] w`` with
    ``w = [d_in, runout, f_imbalance, d_eddy]`` (20) and the outputs of :data:`LIN_OUTPUTS` (5 each)."""

    omega_rad_per_s: float
    A: np.ndarray
    B: np.ndarray
    C: dict
    D: dict

    def input_slice(self, name: str) -> slice:
        k = LIN_INPUTS.index(name)
        return slice(5 * k, 5 * k + 5)

    def poles(self) -> np.ndarray:
        """Eigenvalues of A [1/s], sorted by real part, then imaginary part."""
        return eigenvalues(self.A)


@dataclass(frozen=True)
class ClosedLoop:
    """Plant and controller structure closed into one function; the tuning vector stays symbolic."""

    plant: Plant
    controller: Controller
    function: ca.Function
    linear_function: ca.Function
    n_plant: int
    n_controller: int

    @property
    def n(self) -> int:
        return self.n_plant + self.n_controller

    @cached_property
    def _triplets(self) -> list[tuple[tuple[int, int], np.ndarray, np.ndarray]]:
        """(shape, rows, columns) of each linear output's structural nonzeros (fixed by the structure)."""
        out = []
        for k in range(self.linear_function.n_out()):
            sp = self.linear_function.sparsity_out(k)
            rows, cols = sp.get_triplet()
            out.append((sp.shape, np.asarray(rows, int), np.asarray(cols, int)))
        return out

    @cached_property
    def symmetry(self):
        """The quarter-turn :class:`~shfes_opt.numerics.modal.SymmetryBasis` of the state and its operator, or
        None when the structure has none (checked against each linearisation before use)."""
        return structural_basis(self)

    @cached_property
    def _a_function(self) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        """A alone (the eigenvalue sweeps need nothing else): a slice of the linear function's graph."""
        omega, theta = ca.SX.sym("omega"), ca.SX.sym("theta", self.linear_function.size1_in(1))
        f = ca.Function("closed_loop_A", [omega, theta], [self.linear_function(omega, theta)[0]])
        rows, cols = f.sparsity_out(0).get_triplet()
        return f, np.asarray(rows, int), np.asarray(cols, int)

    @property
    def n_theta(self) -> int:
        """Length of the loop's tuning vector: the controller's, plus a parametric plant's own parameters
        (:mod:`shfes_opt.system.parametric`)."""
        return self.linear_function.size1_in(1)

    def _theta(self, theta: np.ndarray | None) -> np.ndarray:
        """``theta`` as floats (default: the controller's own), refused loudly when its length is not the loop's."""
        th = self.controller.pack() if theta is None else np.asarray(theta, dtype=float)
        if th.shape != (self.n_theta,):
            what = "the controller's own theta" if theta is None else f"theta of shape {th.shape}"
            raise ValueError(f"closed loop: {what} does not fit: the loop's tuning vector has {self.n_theta} "
                             f"entries (the controller's {len(self.controller.parameter_names())}, then "
                             f"{self.n_theta - len(self.controller.parameter_names())} plant parameters)")
        return th

    def system_matrix(self, omega_rad_per_s: float, theta: np.ndarray | None = None) -> np.ndarray:
        """The closed-loop A at ``omega_rad_per_s`` [rad/s] (the ``A`` of :meth:`linearize`, cheaper)."""
        th = self._theta(theta)
        f, rows, cols = self._a_function
        a = np.zeros((self.n, self.n))
        a[rows, cols] = f(omega_rad_per_s, th).nonzeros()
        return a

    def linearize(self, omega_rad_per_s: float, theta: np.ndarray | None = None) -> LinearClosedLoop:
        """Exact linearisation at ``omega_rad_per_s`` [rad/s] for tuning vector ``theta`` (default: own)."""
        th = self._theta(theta)
        mats = []
        for m, (shape, rows, cols) in zip(self.linear_function(omega_rad_per_s, th), self._triplets):
            dense = np.zeros(shape)
            dense[rows, cols] = m.nonzeros()        # scattering the nonzeros is 5x faster than DM -> ndarray
            mats.append(dense)
        a, b = mats[0], mats[1]
        c = dict(zip(LIN_OUTPUTS, mats[2::2]))
        d = dict(zip(LIN_OUTPUTS, mats[3::2]))
        return LinearClosedLoop(float(omega_rad_per_s), a, b, c, d)

    def state_space(self, omega_rad_per_s: float, theta: np.ndarray | None = None):
        """python-control ``StateSpace`` from [d_in (5), runout (5), f_imbalance (5), d_eddy (5)] to [e (5), v_cmd (5),
        v_amp (5), i_coil (5), q_rotor (5), q_bearing (5)] at one speed."""
        lin = self.linearize(omega_rad_per_s, theta)
        c = np.vstack([lin.C[k] for k in LIN_OUTPUTS])
        d = np.vstack([lin.D[k] for k in LIN_OUTPUTS])
        names_in = [f"{s}[{a}]" for s in LIN_INPUTS for a in AXIS_NAMES]
        names_out = [f"{s}[{a}]" for s in LIN_OUTPUTS for a in AXIS_NAMES]
        return control.ss(lin.A, lin.B, c, d, inputs=names_in, outputs=names_out)


def build_closed_loop(plant: Plant, controller: Controller) -> ClosedLoop:
    """Close the loop of ``plant`` with the structure of ``controller`` (its tuning vector symbolic).

    A parametric plant (:mod:`shfes_opt.system.parametric`), whose function takes its own parameters as an input
    ``p`` and gives the sensor gains the controller is calibrated to as an output ``sensor_calibration``, has them
    appended to the loop's tuning vector, ``theta = [controller.pack(); p]``, and the controller's T_u2v (Eq. 21)
    follows those gains (and its sensor latency and speed estimate, outputs ``sensor_latency`` and
    ``speed_estimate``, the controller's extra dead time and notch speed).

    The plant's sensor chain: the controller's T_u2v divides by the calibrated gains (``sensor.sensitivity_v_per_m``)
    while the probes read with the true ones (times ``sensor.sensitivity_factor``); its dead time is its own plus
    ``sensor.latency_s``, and its tracking notches see the speed ``sensor.speed_estimate_factor`` x omega (the plant
    itself turns at omega).
    """
    n_p, n_c = plant.layout.n, controller.n_states
    n_ctrl = len(controller.parameter_names())
    n_extra = plant.function.size1_in("p") if "p" in plant.function.name_in() else 0
    theta = ca.SX.sym("theta", n_ctrl + n_extra)
    ctrl = controller.unpack(theta[:n_ctrl] if n_extra else theta)
    extra = {"p": theta[n_ctrl:]} if n_extra else {}
    x = ca.SX.sym("x", n_p + n_c)
    omega = ca.SX.sym("omega")
    runout, f_imb = ca.SX.sym("runout", 5), ca.SX.sym("f_imbalance", 5)
    d_in, u_target = ca.SX.sym("d_in", 5), ca.SX.sym("u_target", 5)
    d_eddy = ca.SX.sym("d_eddy", 5)

    xp, xc = x[:n_p], x[n_p:]
    # The sensor output does not depend on the command: evaluate the plant once for u, once for the rest.
    sensed = plant.function(x=xp, v_cmd=ca.SX.zeros(5), runout=runout, f_imbalance=f_imb, omega=omega, **extra)
    u = sensed["u_sensor"]
    e = u + d_in - u_target
    scale = 1.0 / sensed["sensor_calibration"] if n_extra else sensor_scaling(plant.model.sensor.calibrated_gains())
    sn = plant.model.sensor
    latency, estimate = ((sensed["sensor_latency"], sensed["speed_estimate"]) if n_extra
                         else (sn.latency_s, sn.speed_estimate_factor))
    xc_dot, v_raw = ctrl.ode(xc, scale * e, estimate * omega, latency)      # CasADi folds 1.0 * omega to omega
    v_cmd = clip(v_raw, np.full(5, controller.digital.dac_limit_v))
    res = plant.function(x=xp, v_cmd=v_cmd, runout=runout, f_imbalance=f_imb, omega=omega, d_eddy=d_eddy, **extra)
    xdot = ca.vertcat(res["xdot"], xc_dot)
    outs = [xdot, e, v_cmd, res["v_amp"], res["i_coil"], res["q_rotor"], res["q_bearing"]]
    # d_eddy is an input of the linearisation only (the exact-eddy verification); the nonlinear loop has none.
    function = ca.Function("closed_loop", [x, omega, theta, runout, f_imb, d_in, u_target],
                           ca.substitute(outs, [d_eddy], [ca.SX.zeros(5)]), list(CL_INPUTS), list(CL_OUTPUTS))

    w = ca.vertcat(d_in, runout, f_imb, d_eddy)
    signals = ca.vertcat(x, w, u_target)
    zero = ca.DM.zeros(signals.numel())
    jac = lambda out, wrt: ca.substitute(ca.jacobian(out, wrt), signals, zero)  # noqa: E731
    lin_out = [jac(xdot, x), jac(xdot, w)]
    for name in LIN_OUTPUTS:
        y = outs[CL_OUTPUTS.index(name)]
        lin_out += [jac(y, x), jac(y, w)]
    lin_names = ["A", "B"] + [f"{m}_{name}" for name in LIN_OUTPUTS for m in ("C", "D")]
    linear_function = ca.Function("closed_loop_linear", [omega, theta], lin_out, ["omega", "theta"], lin_names)
    return ClosedLoop(plant=plant, controller=controller, function=function, linear_function=linear_function,
                      n_plant=n_p, n_controller=n_c)
