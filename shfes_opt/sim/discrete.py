"""The controller of Eq. (21) as the digital system it is: every stage discretised at the sample rate.

Built from the same :class:`~shfes_opt.control.controller.Controller` the linear analysis uses, but with a state
layout of its own (:class:`DiscreteLayout`): no Pade dead time. Per sample ``k``:

    e_k -> stages (Tustin) -> PD with cross terms (derivative filter, Tustin) -> clip to the DAC range
        -> computation delay (``d`` samples, a shift register) -> held by the DAC over [t_k, t_k+1)

(with a controller's own cross path, ``[cross]``, the tilt axes' e_k also run its stages and derivative filter,
discretised alike, and the cross terms act on those)

Discretisation (bilinear, ``s = c (1 - z^-1)/(1 + z^-1)``: each block's own ``discrete``,
:mod:`shfes_opt.control.blocks`):

* lead, lag and the derivative filter: Tustin, ``c = 2 fs``;
* notches and low-pass stages: Tustin prewarped at the stage frequency ``w``, ``c = w / tan(w / (2 fs))``, so
  the notch's zero lies exactly at ``w`` (a runout harmonic is removed, not 3 % off it at 250 Hz). A tracking
  notch's coefficients are CasADi expressions of the spin speed: re-discretised every sample as the speed moves.

Each stage is a direct-form-II-transposed section (1 or 2 states). ``computation_delay_s`` must be a whole
number of samples (here one: the output computed from sample k is applied at k + 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from shfes_opt.components.bearing import AXIS_GROUPS, AXIS_NAMES
from shfes_opt.control.blocks import pd_law
from shfes_opt.control.controller import Controller
from shfes_opt.system.plant import StateLayout


@dataclass(frozen=True)
class DiscreteLayout(StateLayout):
    """Names and slices of the discrete controller's state: per axis its stages, derivative filter, delay."""


def delay_samples(ctrl: Controller) -> int:
    """Computation delay in samples; it must be a whole number of samples."""
    d = ctrl.digital.computation_delay_s * ctrl.digital.sample_rate_hz
    if abs(d - round(d)) > 1e-6:
        raise ValueError(f"digital.computation_delay_s = {ctrl.digital.computation_delay_s!r}: the sampled-data "
                         f"simulator needs a whole number of samples at {ctrl.digital.sample_rate_hz:g} Hz")
    return int(round(d))


def _section(b, a, s, e):
    """Direct form II transposed: output and next state of one section."""
    y = b[0] * e + s[0]
    if len(b) == 2:
        return y, [b[1] * e - a[1] * y]
    return y, [b[1] * e - a[1] * y + s[1], b[2] * e - a[2] * y]


def discrete_layout(ctrl: Controller) -> DiscreteLayout:
    """The discrete controller's state layout (stages, derivative filter, delay line per axis)."""
    d = delay_samples(ctrl)
    blocks = []
    for axis, g in zip(AXIS_NAMES, AXIS_GROUPS):
        for k, st in enumerate(ctrl.stages[g]):
            blocks.append((f"{axis}.stage{k}.{type(st).__name__.lower()}", st.n_states))
        blocks.append((f"{axis}.derivative", 1))
        if ctrl.cross_path is not None and g == "tilt":
            for k, st in enumerate(ctrl.cross_path.stages):
                blocks.append((f"{axis}.cross.stage{k}.{type(st).__name__.lower()}", st.n_states))
            blocks.append((f"{axis}.cross.derivative", 1))
        if d:
            blocks.append((f"{axis}.delay", d))
    return DiscreteLayout(tuple(blocks))


@dataclass(frozen=True)
class DiscreteController:
    """The sampled controller as a CasADi function ``step(xc, e, omega, theta) -> (xc_next, v_out)``.

    ``e`` is T_u2v (u - u_T) [rad, m] at the sample; ``v_out`` is the DAC output applied over the *current*
    sample interval (computed ``delay`` samples earlier, clipped); ``theta`` the tuning vector
    (:meth:`Controller.pack`), symbolic so that a gain schedule can move it with the speed.
    """

    controller: Controller
    layout: DiscreteLayout
    delay: int
    step: ca.Function

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.controller.digital.sample_rate_hz

    def matrices(self, omega: float, theta: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """The step's (linear) state space at ``omega`` [rad/s]: xc+ = A xc + B e, v = C xc + D e (no DAC clip)."""
        th = self.controller.pack() if theta is None else np.asarray(theta, float)
        xc, e = ca.SX.sym("xc", self.layout.n), ca.SX.sym("e", 5)
        nxt, v = self.step(xc, e, omega, th)
        f = ca.Function("lin", [xc, e], [ca.jacobian(nxt, xc), ca.jacobian(nxt, e), ca.jacobian(v, xc),
                                         ca.jacobian(v, e)])
        return tuple(np.array(m, dtype=float) for m in f(np.zeros(self.layout.n), np.zeros(5)))

    def steady_state(self, e: np.ndarray, omega: float, theta: np.ndarray | None = None) -> np.ndarray:
        """The state the controller holds after a long constant input ``e`` [rad, m] (DAC limit ignored): a
        run that starts away from the equilibrium starts bumpless, as if the controller had been running."""
        a, b, _, _ = self.matrices(omega, theta)
        return np.linalg.solve(np.eye(a.shape[0]) - a, b @ np.asarray(e, float))

    def frequency_response(self, f_hz: np.ndarray, omega: float, theta: np.ndarray | None = None) -> np.ndarray:
        """H(e^{j 2 pi f / fs}) from e to the DAC output, shape (len(f), 5, 5) [V/m, V/rad]."""
        a, b, c, d = self.matrices(omega, theta)
        z = np.exp(2j * np.pi * np.asarray(f_hz, float) / self.controller.digital.sample_rate_hz)
        eye = np.eye(a.shape[0])
        return np.array([c @ np.linalg.solve(zk * eye - a, b) + d for zk in z])


def build_discrete(ctrl: Controller) -> DiscreteController:
    """Discretise ``ctrl``'s stages at its sample rate (see the module docstring)."""
    fs = ctrl.digital.sample_rate_hz
    layout = discrete_layout(ctrl)
    delay = delay_samples(ctrl)
    theta = ca.SX.sym("theta", len(ctrl.parameter_names()))
    sym = ctrl.unpack(theta)
    xc, e, omega = ca.SX.sym("xc", layout.n), ca.SX.sym("e", 5), ca.SX.sym("omega")
    nxt = [None] * layout.n

    def chain(prefix: str, stages: tuple, derivative, sig):
        for k, st in enumerate(stages):
            sl = layout[f"{prefix}.stage{k}.{type(st).__name__.lower()}"]
            b, a = st.discrete(fs, omega)
            sig, new = _section(b, a, [xc[i] for i in range(sl.start, sl.stop)], sig)
            for i, v in zip(range(sl.start, sl.stop), new):
                nxt[i] = v
        sl = layout[f"{prefix}.derivative"]
        b, a = derivative.discrete(fs, omega)
        dsig, new = _section(b, a, [xc[sl.start]], sig)
        nxt[sl.start] = new[0]
        return sig, dsig

    own = sym.cross_path
    filtered, deriv, c_filtered, c_deriv = [], [], [], []
    for axis, (name, g) in enumerate(zip(AXIS_NAMES, AXIS_GROUPS)):
        sig, dsig = chain(name, sym.stages[g], sym.derivative, e[axis])
        csig, cdsig = (chain(f"{name}.cross", own.stages, own.derivative, e[axis]) if own is not None and g == "tilt"
                       else (0.0, 0.0))
        filtered.append(sig)
        deriv.append(dsig)
        c_filtered.append(csig)
        c_deriv.append(cdsig)
    v_new = pd_law(sym.gains, sym.cross, filtered, deriv, *((c_filtered, c_deriv) if own is not None else ()))
    lim = ctrl.digital.dac_limit_v
    v_new = ca.fmin(ca.fmax(v_new, -lim), lim)
    out = []
    for axis, name in enumerate(AXIS_NAMES):
        if delay:
            sl = layout[f"{name}.delay"]
            reg = [xc[i] for i in range(sl.start, sl.stop)]
            out.append(reg[0])                          # oldest value: computed `delay` samples ago
            for i, v in zip(range(sl.start, sl.stop), reg[1:] + [v_new[axis]]):
                nxt[i] = v
        else:
            out.append(v_new[axis])
    step = ca.Function("controller_step", [xc, e, omega, theta], [ca.vertcat(*nxt), ca.vertcat(*out)],
                       ["xc", "e", "omega", "theta"], ["xc_next", "v_out"])
    return DiscreteController(controller=ctrl, layout=layout, delay=delay, step=step)
