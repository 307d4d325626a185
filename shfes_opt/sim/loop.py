"""The sampled-data closed loop on the nonlinear plant: a compiled step per controller sample.

Scheme ("exact-modal", the fast mode). Over each sample interval [t_k, t_k+1) the DAC holds the command, and
the plant is linear apart from the amplifiers' limits, the catcher bearing and, on a ramp, the spin speed. So:

* the plant's linear part at a reference speed (``Plant.linearize``), augmented with an exosystem that generates
  the runout (Eq. 20) and imbalance (Eq. 14) harmonics at the spin phase, is stepped *exactly* in real modal
  coordinates (:mod:`shfes_opt.sim.modal_step`), with the held command as a ZOH input;
* the amplifier limits enter as a voltage correction ``dV = V_true - K (G v - i)`` on the coil rows, whose end
  values come from the exact scalar coil solution (:mod:`shfes_opt.sim.coil`), interpolated linearly over the
  step (FOH; exact while the amplifier is linear, second order while it saturates);
* the catcher contact force, and on a ramp the gyroscopic and imbalance corrections for the speed's distance
  from the reference, are held over the step (ZOH, first order);
* the exosystem is reset at every sample to the exact spin phase (a ramp's phase is the integral of its speed);
* ``substeps`` plant steps per sample refine the correction terms (the convergence study).

``method="cvodes"`` (the reference and accurate mode) instead integrates ``Plant.function`` - the full nonlinear
plant with its clips - with CasADi's CVODES over each sample interval with the same held command, runout and
imbalance as functions of time and the contact force inside the right-hand side, to a stated tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from shfes_opt.components.catcher import CatcherParams, contact_force, contact_margin
from shfes_opt.control.controller import Controller, sensor_scaling
from shfes_opt.sim.coil import coil_correction
from shfes_opt.sim.discrete import DiscreteController, build_discrete
from shfes_opt.sim.modal_step import ModalStep, modal_step
from shfes_opt.system.plant import Plant

#: The numbers of one discretisation that the compiled step takes as inputs.
PARAMETERS = ("phi", "gamma_v", "gamma_rare", "c_sample", "c_velocity", "w_out", "w_in",
              "omega_ref")
#: Inputs and outputs of the compiled sample and chunk functions, by name (the per-sample inputs omega ...
#: reset are one column a sample in the chunk function).
STEP_INPUTS = ("z", "xd", "omega", "w", "u_target", "theta", "enable", "reset") + PARAMETERS
STEP_OUTPUTS = ("z_next", "xd_next", "record")
#: Per-sample record, 5 values each (axis order theta_x, theta_y, x, y, z).
RECORD = ("q_rotor", "q_bearing", "i_coil", "v_amp", "v_cmd", "f_contact", "sat_voltage", "sat_current")


def tridiagonal(n: int) -> ca.Sparsity:
    """Sparsity of the modal step's state matrix: diagonal plus the 2x2 blocks of complex pairs."""
    return ca.Sparsity.banded(n, 1)


def _exo_harmonics(plant: Plant) -> list[int]:
    return sorted(set(plant.model.sensor.runout.harmonics) | {1})


def exo_state(harmonics: list[int], phase: np.ndarray) -> np.ndarray:
    """Exosystem values [cos n phase, sin n phase] per harmonic, shape (..., 2 len(harmonics))."""
    phase = np.asarray(phase, float)
    return np.stack([f(n * phase) for n in harmonics for f in (np.cos, np.sin)], axis=-1)


def _runout_map(plant: Plant, harmonics: list[int], scale: float) -> np.ndarray:
    """R (5 x 2H): runout = R w with w the exosystem state."""
    r = np.zeros((5, 2 * len(harmonics)))
    for n, c in plant.model.sensor.runout.phasors():
        j = harmonics.index(n)
        r[:, 2 * j] += scale * c.real                     # Re(c e^{j n phi}) = Re c cos - Im c sin
        r[:, 2 * j + 1] += -scale * c.imag
    return r


def _imbalance_map(plant: Plant, harmonics: list[int], omega: float, scale: float) -> np.ndarray:
    """F (5 x 2H): imbalance force = F w at speed ``omega`` (Eq. 14)."""
    rotor = plant.model.rotor
    amp = scale * rotor.mass_kg * rotor.eccentricity_m * omega ** 2
    f = np.zeros((5, 2 * len(harmonics)))
    j = harmonics.index(1)
    f[2, 2 * j] = amp
    f[3, 2 * j + 1] = amp
    return f


@dataclass
class PlantOutputs:
    """Output matrices of the plant state (rows of x)."""

    sensor: np.ndarray
    sensor_runout: np.ndarray
    q_rotor: np.ndarray
    v_rotor: np.ndarray
    q_bearing: np.ndarray


def plant_outputs(plant: Plant) -> PlantOutputs:
    """Sensor, rotor and stator-at-bearing outputs as matrices of the plant state (the coil currents are carried
    beside the controller state by the compiled step, not read from the plant's)."""
    n = plant.layout.n
    x, r = ca.SX.sym("x", n), ca.SX.sym("r", 5)
    res = plant.function(x=x, v_cmd=ca.SX.zeros(5), runout=r, f_imbalance=ca.SX.zeros(5), omega=0.0)
    jac = ca.Function("j", [x, r], [ca.jacobian(res["u_sensor"], x), ca.jacobian(res["u_sensor"], r),
                                    ca.jacobian(res["q_bearing"], x)])
    c_u, d_ur, c_qb = (np.array(m, float) for m in jac(np.zeros(n), np.zeros(5)))
    sel = lambda block: np.eye(n)[plant.layout[block]]  # noqa: E731
    return PlantOutputs(sensor=c_u, sensor_runout=d_ur, q_rotor=sel("rotor_q"), v_rotor=sel("rotor_v"),
                        q_bearing=c_qb)


@dataclass
class Segment:
    """The exact-modal discretisation at one reference speed: matrices for the compiled step."""

    omega_ref: float
    step: ModalStep
    n_exo: int
    outputs: dict = field(repr=False)


@dataclass
class LoopSettings:
    """Scenario-independent settings of a run.

    Parameters
    ----------
    substeps
        Plant steps per controller sample (exact-modal mode) [-].
    unroll
        Samples per compiled call (unrolled in one CasADi function) [-].
    jit, jit_flags
        Compile the step with the machine's C compiler, with these flags.
    runout_scale, imbalance_scale
        Factors on the model's runout and imbalance (0 switches them off) [-].
    contact
        Include the catcher bearing.
    """

    substeps: int = 1
    unroll: int = 250
    jit: bool = True
    jit_flags: tuple[str, ...] = ("-O2",)     # -O3 -march=native measured no faster
    runout_scale: float = 1.0
    imbalance_scale: float = 1.0
    contact: bool = True


class SampledLoop:
    """Plant, discrete controller and catcher bearing closed at the controller's sample rate.

    Parameters
    ----------
    plant
        The nonlinear plant (:func:`shfes_opt.system.plant.build_plant`).
    controller
        Controller structure and its own tuning vector (a schedule passes others per call).
    catcher
        Catcher-bearing parameters.
    settings
        :class:`LoopSettings`.
    """

    def __init__(self, plant: Plant, controller: Controller, catcher: CatcherParams,
                 settings: LoopSettings | None = None) -> None:
        self.plant = plant
        self.controller = controller
        self.catcher = catcher
        self.settings = settings or LoopSettings()
        self.discrete: DiscreteController = build_discrete(controller)
        self.ts = self.discrete.sample_time_s
        self.harmonics = _exo_harmonics(plant)
        self.n_exo = 2 * len(self.harmonics)
        self.out = plant_outputs(plant)
        self.n_plant = plant.layout.n
        self.n = self.n_plant + self.n_exo
        self.scale = sensor_scaling(plant.model.sensor.calibrated_gains())
        self.channels = plant.model.amplifier.channels()
        self._segments: dict[float, Segment] = {}
        self._functions: dict[tuple, ca.Function] = {}

    # ---- the exact-modal discretisation ----------------------------------------------------------------------
    def augmented(self, omega_ref: float) -> tuple[np.ndarray, dict]:
        """Plant + exosystem at ``omega_ref`` [rad/s]: A and the input matrices (v, dV, f)."""
        lin = self.plant.linearize(omega_ref)
        n_p, n_e = self.n_plant, self.n_exo
        a = np.zeros((self.n, self.n))
        a[:n_p, :n_p] = lin.A
        rmap = _runout_map(self.plant, self.harmonics, self.settings.runout_scale)
        fmap = _imbalance_map(self.plant, self.harmonics, omega_ref, self.settings.imbalance_scale)
        a[:n_p, n_p:] = lin.B_r @ rmap + lin.B_f @ fmap
        for j, h in enumerate(self.harmonics):
            w = h * omega_ref
            a[n_p + 2 * j, n_p + 2 * j + 1] = -w
            a[n_p + 2 * j + 1, n_p + 2 * j] = w
        pad = lambda b: np.vstack([b, np.zeros((n_e, b.shape[1]))])  # noqa: E731
        ell = np.array([c.inductance_h for c in self.channels])
        b_dv = np.zeros((n_p, 5))
        b_dv[self.plant.layout["coil_current"], :] = np.diag(1.0 / ell)
        return a, {"v": (pad(lin.B_v), "zoh"), "dv": (pad(b_dv), "foh"), "f": (pad(lin.B_f), "zoh")}

    def segment(self, omega_ref: float) -> Segment:
        """The discretisation at ``omega_ref`` [rad/s] (cached)."""
        key = float(omega_ref)
        if key not in self._segments:
            a, inputs = self.augmented(key)
            step = modal_step(a, inputs, self.ts / self.settings.substeps)
            n_p = self.n_plant
            o = self.out
            pad = lambda c: np.hstack([c, np.zeros((c.shape[0], self.n_exo))])  # noqa: E731
            rmap = _runout_map(self.plant, self.harmonics, self.settings.runout_scale)
            c_u = np.hstack([o.sensor, o.sensor_runout @ rmap])
            exo_sel = np.hstack([np.zeros((self.n_exo, n_p)), np.eye(self.n_exo)])
            outputs = {"u": step.output(c_u), "q": step.output(pad(o.q_rotor)), "v": step.output(pad(o.v_rotor)),
                       "qb": step.output(pad(o.q_bearing)),
                       "w": step.output(exo_sel), "w_in": step.to_modal[:, n_p:]}
            self._segments[key] = Segment(key, step, self.n_exo, outputs)
        return self._segments[key]

    # ---- the compiled step --------------------------------------------------------------------------------------
    def segment_parameters(self, seg: Segment) -> list[np.ndarray]:
        """The numbers of one discretisation, in the compiled step's parameter order (:data:`PARAMETERS`)."""
        st, o = seg.step, seg.outputs
        n = self.n
        up, down = np.zeros(n), np.zeros(n)           # 2x2 blocks: xi+ += b eta (eta above), eta+ += b xi (below)
        for j, p in enumerate(st.perm):
            if p == j + 1:
                up[j] = st.b[j]
            elif p == j - 1:
                down[j] = st.b[j]
        tri = np.concatenate([[st.a[0], down[1]]] + [[up[j - 1], st.a[j], down[j + 1]] for j in range(1, n - 1)]
                             + [[up[n - 2], st.a[n - 1]]])
        return [ca.DM(tridiagonal(n), tri), st.gamma["v"], np.hstack([st.gamma[k] for k in ("dv0", "dv1", "f")]),
                np.vstack([o["u"], o["qb"], o["q"]]), o["v"], o["w"], o["w_in"],
                np.array([seg.omega_ref])]

    def _parameters(self) -> list:
        """Symbols of one discretisation's numbers (:data:`PARAMETERS`), in the compiled step's shapes."""
        n, n_e = self.n, self.n_exo
        shapes = [tridiagonal(n), (n, 5), (n, 15), (15, n), (5, n), (n_e, n), (n, n_e), (1, 1)]
        return [ca.MX.sym(name, sh) if isinstance(sh, ca.Sparsity) else ca.MX.sym(name, *sh)
                for name, sh in zip(PARAMETERS, shapes)]

    @staticmethod
    def _sense(z, w_exact, reset, par) -> tuple:
        """The start of a sample: the modal state with the exosystem reset where prescribed, and the sampled
        outputs ``y`` (sensor voltages u 0..4, bearing displacements 5..9, rotor coordinates 10..14)."""
        phi, g_v, g_rare, c_sample, c_vel, w_out, w_in, omega_ref = par
        # exact phase and envelope where prescribed (a ramp, a fade-in); elsewhere the exosystem's oscillators
        # are exact at the segment's speed and the reset is skipped (a short-circuiting branch)
        z0 = ca.if_else(reset > 0, z + ca.mtimes(w_in, w_exact - ca.mtimes(w_out, z)), z, True)
        return z0, ca.mtimes(c_sample, z0)

    def _actuate(self, z0, y, i_coil, v_out, omega, w_exact, par) -> tuple:
        """The plant over one sample interval from the DAC command ``v_out`` held over it (the amplifiers'
        current and voltage limits, the catcher contact, off the reference speed the gyroscopic and imbalance
        corrections): the next modal state, the coil currents at the interval's end and the sample's record."""
        s = self.settings
        ch = self.channels
        n = self.n
        phi, g_v, g_rare, c_sample, c_vel, w_out, w_in, omega_ref = par
        gain = ca.DM(np.array([c.command_gain_a_per_v for c in ch]))
        ilim = ca.DM(np.array([c.current_limit_a for c in ch]))
        vlim = np.array([c.voltage_limit_v for c in ch])
        h = self.ts / s.substeps
        rotor = self.plant.model.rotor
        gyro = ca.DM(rotor.gyroscopic_unit())
        f_unit = ca.DM(_imbalance_map(self.plant, self.harmonics, 1.0, s.imbalance_scale))

        # elementwise pieces as SX functions
        i_s, d_s = ca.SX.sym("i", 5), ca.SX.sym("d", 5)
        dl_s = ca.SX.sym("d_lin", 5)
        coil = ca.Function("coil", [i_s, d_s, dl_s], list(coil_correction(ch, i_s, d_s, dl_s, h)))
        q_s, v_s = ca.SX.sym("q", 5), ca.SX.sym("v", 5)
        fc = contact_force(self.catcher, rotor.mass_kg, q_s, v_s) if s.contact else ca.SX.zeros(5)
        contact = ca.Function("contact", [q_s, v_s], [fc])
        contact_gap = ca.Function("gap", [q_s], [contact_margin(self.catcher, q_s)])

        qb, q_start = y[5:10], y[10:15]
        d_lin = gain * v_out
        d = ca.fmin(ca.fmax(d_lin, -ilim), ilim)
        off_speed = omega - omega_ref
        rec = None
        zj = z0
        for j in range(s.substeps):
            i0 = i_coil
            q_r = q_start if j == 0 else ca.mtimes(c_sample[10:15, :], zj)
            dv0, dv1, v_amp0, i_coil = coil(i0, d, d_lin)
            # the rotor's velocity is needed only in contact or off the reference speed: evaluated there alone
            near = contact_gap(q_r) if s.contact else ca.DM(-1.0)
            f_c = ca.if_else(near > 0, contact(q_r, ca.mtimes(c_vel, zj)), ca.DM.zeros(5), True)
            corr = ca.if_else(ca.fabs(off_speed) > 0,
                              -off_speed * ca.mtimes(gyro, ca.mtimes(c_vel, zj))
                              + (omega ** 2 - omega_ref ** 2) * ca.mtimes(f_unit, w_exact), ca.DM.zeros(5), True)
            f_in = f_c + corr
            if j == 0:
                sat_v = ca.fabs(v_amp0) >= ca.DM(vlim) * (1 - 1e-9)
                sat_i = ca.fabs(d_lin) > ilim
                rec = ca.vertcat(q_r, qb, i0, v_amp0, v_out, f_c, sat_v, sat_i)
            rare = ca.vertcat(dv0, dv1, f_in)
            active = ca.sum1(ca.fabs(rare)) > 0
            zj = (ca.mtimes(phi, zj) + ca.mtimes(g_v, v_out)
                  + ca.if_else(active, ca.mtimes(g_rare, rare), ca.DM.zeros(n), True))
        return zj, i_coil, rec

    def _sample_function(self) -> ca.Function:
        """One controller sample in modal coordinates; the discretisation's numbers are inputs, so that one
        compiled function serves every segment of a ramp: :meth:`_sense`, the discrete controller on the scaled
        error, :meth:`_actuate`."""
        z = ca.MX.sym("z", self.n)
        n_c = self.discrete.layout.n
        xd = ca.MX.sym("xd", n_c + 5)         # controller state and the coil currents (tracked exactly)
        xc, i_coil = xd[:n_c], xd[n_c:]
        omega = ca.MX.sym("omega")            # speed at the sample [rad/s]
        w_exact = ca.MX.sym("w", self.n_exo)  # exosystem at the sample's exact phase and envelope
        u_target = ca.MX.sym("u_target", 5)
        theta = ca.MX.sym("theta", len(self.controller.parameter_names()))
        enable = ca.MX.sym("enable")          # 1: controller on, 0: commands zero (a drop)
        reset = ca.MX.sym("reset")            # 1: reset the exosystem to w at this sample
        par = self._parameters()
        z0, y = self._sense(z, w_exact, reset, par)
        e = ca.DM(self.scale) * (y[0:5] - u_target)
        xc_next, v_out = self.discrete.step(xc, e, omega, theta)
        zj, i_next, rec = self._actuate(z0, y, i_coil, enable * v_out, omega, w_exact, par)
        return ca.Function("sample", [z, xd, omega, w_exact, u_target, theta, enable, reset] + par,
                           [zj, ca.vertcat(xc_next, i_next), rec], list(STEP_INPUTS), list(STEP_OUTPUTS))

    def plant_functions(self) -> tuple[ca.Function, ca.Function]:
        """The plant's side of one sample without the controller, for a controller that runs elsewhere (the
        exported C, a real-time target): ``sense(z, w, reset, *par) -> (z0, y)`` and
        ``actuate(z0, y, i_coil, v_dac, omega, w, *par) -> (z_next, i_coil_next, record)``, with ``y[0:5]`` the
        sensor voltages the controller reads and ``v_dac`` the DAC commands it holds over the interval (after
        its delay and clip; zero where the controller is disabled). ``sense``, the controller and ``actuate``
        in turn are one sample of :meth:`chunk_function`, the same expressions."""
        z, z0 = ca.MX.sym("z", self.n), ca.MX.sym("z0", self.n)
        y, i_coil, v_dac = ca.MX.sym("y", 15), ca.MX.sym("i_coil", 5), ca.MX.sym("v_dac", 5)
        omega, w_exact, reset = ca.MX.sym("omega"), ca.MX.sym("w", self.n_exo), ca.MX.sym("reset")
        par = self._parameters()
        sense = ca.Function("sense", [z, w_exact, reset] + par, list(self._sense(z, w_exact, reset, par)),
                            ["z", "w", "reset", *PARAMETERS], ["z0", "y"])
        actuate = ca.Function("actuate", [z0, y, i_coil, v_dac, omega, w_exact] + par,
                              list(self._actuate(z0, y, i_coil, v_dac, omega, w_exact, par)),
                              ["z0", "y", "i_coil", "v_dac", "omega", "w", *PARAMETERS],
                              ["z_next", "i_coil_next", "record"])
        return sense, actuate

    def chunk_function(self, n_samples: int) -> ca.Function:
        """``n_samples`` samples in one call (compiled when ``settings.jit``; cached). Inputs (:data:`STEP_INPUTS`,
        bound by name): z, xd (controller state and coil currents), then per sample (one column each) omega, w,
        u_target, theta, enable and reset, then the segment's parameters (:meth:`segment_parameters`). Outputs
        (:data:`STEP_OUTPUTS`): final z, final xd, records (one column a sample). The samples are unrolled in one
        graph calling the sample function (a ``mapaccum`` would copy the parameters once per sample)."""
        key = int(n_samples)
        if key not in self._functions:
            f = self._sample_function()
            z = ca.MX.sym("z", self.n)
            xc = ca.MX.sym("xd", self.discrete.layout.n + 5)
            om = ca.MX.sym("omega", 1, key)
            w = ca.MX.sym("w", self.n_exo, key)
            ut = ca.MX.sym("u_target", 5, key)
            th = ca.MX.sym("theta", len(self.controller.parameter_names()), key)   # per sample: a schedule
            en = ca.MX.sym("enable", 1, key)
            rs = ca.MX.sym("reset", 1, key)
            par = [ca.MX.sym(name, f.sparsity_in(name)) for name in PARAMETERS]
            zk, xk, recs = z, xc, []
            for k in range(key):
                zk, xk, r = f(zk, xk, om[:, k], w[:, k], ut[:, k], th[:, k], en[:, k], rs[:, k], *par)
                recs.append(r)
            opts = {}
            if self.settings.jit:
                opts = {"jit": True, "compiler": "shell", "jit_options": {"flags": list(self.settings.jit_flags),
                                                                            "verbose": False}}
            self._functions[key] = ca.Function("chunk", [z, xc, om, w, ut, th, en, rs] + par,
                                               [zk, xk, ca.horzcat(*recs)], list(STEP_INPUTS), list(STEP_OUTPUTS),
                                               opts)
        return self._functions[key]

    # ---- state conversions -------------------------------------------------------------------------------------
    def to_modal(self, omega_ref: float, x_plant: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self.segment(omega_ref).step.to_modal @ np.concatenate([x_plant, w])

    def from_modal(self, omega_ref: float, z: np.ndarray) -> np.ndarray:
        return (self.segment(omega_ref).step.from_modal @ z)[:self.n_plant]
