"""Closed-loop analysis at one speed and across speeds: poles and damping, ISO 14839-3 sensitivity per axis,
loop-at-a-time margins, and the steady harmonic response to runout and imbalance.

Conventions
-----------
* Damping floors apply to the poles below ``f_cap_hz`` (default 1 kHz: the controlled rigid-body, nutation,
  precession and low housing modes); the maximum real part and the unstable count cover every pole.
* The sensitivity of axis k is the transfer from an injection added to sensor k's signal to the controller's
  input on axis k, every loop closed (ISO 14839-3).
* Rigid-body modes (nutation, precession, radial, axial) are the oscillatory poles below ``f_cap_hz`` whose
  rotor share of kinetic energy (rotor and housing) is above :data:`RIGID_BODY_SHARE`
  (:meth:`~shfes_opt.system.plant.Plant.rotor_energy_share`): the tuning goal
  (:class:`~shfes_opt.tuning.goals.MinDamping`) and the check classify them by this one rule.
* Decay rate: the least ``-Re lambda`` [1/s] over the oscillatory poles (damping below
  :data:`~shfes_opt.numerics.poles.BRANCH_CUT_DAMPING`, any frequency) of the fitted loop, as the tuning goal
  :class:`~shfes_opt.tuning.goals.MinDecay` defines it (the eddy fit's real stand-ins for the branch cut left out).
* Harmonic response: runout harmonic n (Eq. 20) excites at n times the spin frequency, the imbalance
  (Eq. 14) at 1x. Their phases are unknown, so each output's amplitude is the SUM of the per-source
  amplitudes: a bound on the steady peak (reached when the phases line up).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.components.rotor import imbalance_phasor
from shfes_opt.inputs.model import ModelParams
from shfes_opt.numerics.campbell import CampbellSweep, campbell_sweep
from shfes_opt.numerics.iso14839 import zone
from shfes_opt.numerics.margins import Margins, loop_margins
from shfes_opt.numerics.modal import ModalForm, PeakResult, diagonal_peaks, modal_form
from shfes_opt.numerics.poles import damping_ratios, oscillatory
from shfes_opt.system.closedloop import LIN_OUTPUTS, ClosedLoop, LinearClosedLoop
from shfes_opt.system.exact_eddy import ExactEddyResult, exact_verdict
from shfes_opt.system.symmetry import closed_loop_basis
from shfes_opt.units import RPM, to_rad_per_s

F_CAP_HZ = 1000.0
SENS_BAND_HZ = (0.1, 5000.0)
#: Rotor share of a mode's kinetic energy [-] above which it is a rotor rigid-body mode: more than half its
#: energy in the rotor (the housing modes below 1 kHz carry a few per cent of it, the rigid-body modes over 90 %).
RIGID_BODY_SHARE = 0.5


@dataclass(frozen=True)
class HarmonicResponse:
    """Steady amplitude bound of each output at one speed (sum over runout harmonics and imbalance).

    ``amplitude[name]`` is a 5-vector over the axes for every name in :data:`LIN_OUTPUTS`
    [V, V, V, A, rad or m, rad or m]; ``by_source[name]`` keeps each source's amplitudes.
    """

    speed_rpm: float
    amplitude: dict
    by_source: dict


def harmonic_sources(model: ModelParams, omega_rad_per_s: float) -> list[tuple[str, float, np.ndarray]]:
    """The model's steady excitations at spin speed ``omega_rad_per_s`` [rad/s]: each runout harmonic n of
    Eq. (20) at n omega, the imbalance of Eq. (14) at omega.

    Returns
    -------
    list of (label, frequency [rad/s], phasor)
        The phasor is over the inputs ``[runout, f_imbalance]`` (10) [rad, m, N m, N].
    """
    w = omega_rad_per_s
    sources = [(f"runout_{n}x", n * w, np.concatenate([c, np.zeros(5)])) for n, c in model.sensor.runout.phasors()]
    sources.append(("imbalance_1x", w, np.concatenate([np.zeros(5), imbalance_phasor(model.rotor, w)])))
    return sources


def harmonic_amplitudes(cl: ClosedLoop, lin: LinearClosedLoop, form: ModalForm | None = None) -> HarmonicResponse:
    """Steady amplitude bound of the linear closed loop under the model's runout and imbalance at ``lin``'s speed.

    Each of :func:`harmonic_sources` solved as a phasor (as the generic
    phasor response of one system), the magnitudes summed. With ``form``
    (the loop's modal form) the transfer is a modal sum, as every analysis here uses it; without it, a dense
    solve per source (transfer first, then the phasor), the independent reference the tests hold it to: the two
    agree to 1e-8 of each output's largest amplitude at 2500 and 5000 rpm, 1e-7 at standstill.
    """
    sources = harmonic_sources(cl.plant.model, lin.omega_rad_per_s)
    cols = np.r_[lin.input_slice("runout"), lin.input_slice("f_imbalance")]
    b = lin.B[:, cols]
    c = np.vstack([lin.C[name] for name in LIN_OUTPUTS])
    d = np.vstack([lin.D[name] for name in LIN_OUTPUTS])[:, cols]
    freqs = np.array([f for _, f, _ in sources])
    if form is not None:
        g = form.transfer(c, b, d)(1j * freqs)
    else:
        n_x = lin.A.shape[0]
        g = np.stack([c @ np.linalg.solve(1j * f * np.eye(n_x) - lin.A, b) + d for f in freqs])
    by_source = {name: {} for name in LIN_OUTPUTS}
    amp = {name: np.zeros(5) for name in LIN_OUTPUTS}
    for (label, _, u), gk in zip(sources, g):
        y = np.abs(gk @ u)
        for j, name in enumerate(LIN_OUTPUTS):
            by_source[name][label] = y[5 * j:5 * j + 5]
            amp[name] = amp[name] + y[5 * j:5 * j + 5]
    return HarmonicResponse(lin.omega_rad_per_s / RPM, amp, by_source)


@dataclass(frozen=True)
class ClosedLoopAnalysis:
    """Closed-loop analysis at one speed. Frequencies [Hz], rates [1/s], voltages [V], currents [A]."""

    speed_rpm: float
    poles: np.ndarray
    f_cap_hz: float
    sensitivity: tuple[PeakResult, ...]
    margins: tuple[Margins, ...]
    harmonic: HarmonicResponse | None           # None: the fitted loop is unstable, no steady state
    voltage_limit_v: np.ndarray
    current_limit_a: np.ndarray
    exact: ExactEddyResult | None = None

    @property
    def damping(self) -> np.ndarray:
        return damping_ratios(self.poles)

    @property
    def min_damping_ratio(self) -> float:
        sel = np.abs(self.poles) <= 2 * np.pi * self.f_cap_hz
        return float(self.damping[sel].min())

    @property
    def max_real_part(self) -> float:
        return float(self.poles.real.max())

    @property
    def unstable_count(self) -> int:
        return int(np.sum(self.poles.real > 0))

    def least_damped(self, k: int = 6) -> list[dict]:
        sel = np.where((np.abs(self.poles) <= 2 * np.pi * self.f_cap_hz) & (self.poles.imag >= 0))[0]
        order = sel[np.argsort(self.damping[sel])][:k]
        return [{"re": float(self.poles[i].real), "im": float(self.poles[i].imag),
                 "f_hz": float(abs(self.poles[i]) / (2 * np.pi)), "zeta": float(self.damping[i])} for i in order]

    @property
    def steady(self) -> bool:
        """Whether the loop has a steady state (stable, fitted and, where verified, exact)."""
        return self.unstable_count == 0 and (self.exact is None or self.exact.unstable_count == 0)

    def to_dict(self) -> dict:
        def amp(name):    # an unstable loop has no steady state: null, with the reason beside
            return dict(zip(AXIS_NAMES, map(float, self.harmonic.amplitude[name]))) if self.steady else None
        return {
            "speed_rpm": self.speed_rpm,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "min_damping_ratio": self.min_damping_ratio,
            "damping_f_cap_hz": self.f_cap_hz,
            "max_real_part": self.max_real_part,
            "unstable_count": self.unstable_count,
            **(self.exact.to_dict() if self.exact is not None else {}),
            "least_damped": self.least_damped(),
            "sensitivity_peak": {AXIS_NAMES[p.channel]: {"abs": _num(p.peak_abs), "db": _num(p.peak_db),
                                                   "zone": zone(p.peak_abs) if np.isfinite(p.peak_abs) else None,
                                                   "f_hz": _num(p.f_peak_hz)}
                                 for p in self.sensitivity},
            # loop-at-a-time margins assume the loop stable at nominal gain: null for an unstable one
            "margins": {AXIS_NAMES[k]: m.to_dict() if self.steady else None for k, m in enumerate(self.margins)},
            "steady_state": "harmonic response under runout and imbalance" if self.steady else
                            "none: the loop is unstable, so it has no steady harmonic response",
            "amplifier_voltage_amplitude_v": amp("v_amp"),
            "amplifier_current_amplitude_a": amp("i_coil"),
            "controller_output_amplitude_v": amp("v_cmd"),
            "rotor_vibration_amplitude": amp("q_rotor"),
            "stator_vibration_amplitude": amp("q_bearing"),
            "voltage_limit_v": dict(zip(AXIS_NAMES, map(float, self.voltage_limit_v))),
            "current_limit_a": dict(zip(AXIS_NAMES, map(float, self.current_limit_a))),
        }

    def to_text(self) -> str:
        j = self.to_dict()
        lines = [f"speed {self.speed_rpm:g} rpm: {self.poles.size} closed-loop poles, {self.unstable_count} unstable, "
                 f"max Re {self.max_real_part:.3f} 1/s, min damping {self.min_damping_ratio:.4f} "
                 f"(poles below {self.f_cap_hz:g} Hz)"]
        if self.exact is not None:
            x = self.exact
            lines.append(f"exact eddy response: {x.unstable_count} unstable (argument principle), max Re "
                         f"{x.max_real_part:.4f} 1/s (Newton-refined roots below {x.f_cap_hz:g} Hz)"
                         + ("" if x.agrees else "  ** DISAGREES with the fitted model: the verdict hangs on the fit **"))
        lines.append("least-damped modes:")
        lines += [f"  {m['f_hz']:9.2f} Hz  zeta {m['zeta']:+.4f}  ({m['re']:.3f} {m['im']:+.3f}j)"
                  for m in j["least_damped"]]
        lines.append("loop-at-a-time margins: GM- / GM+ the gain factors below / above 1 that destabilise "
                     "(none: no lower limit); amplitudes: runout + imbalance bound [V], [A]")
        lines.append(f"{'axis':8s} {'S peak':>7s} {'dB':>6s} zone {'at Hz':>8s} {'GM-':>6s} {'GM+':>6s} {'PM deg':>7s}"
                     f" {'V amp':>8s} {'i amp':>8s}")
        def num(v: float, fmt: str, width: int) -> str:      # an unstable loop has no finite peak: n/a
            return format(v, fmt) if np.isfinite(v) else f"{'n/a':>{width}s}"

        for k, a in enumerate(AXIS_NAMES):
            s, m = j["sensitivity_peak"][a], self.margins[k]
            p = self.sensitivity[k]
            gm_lo = num(m.gm_lower, "6.3f", 6) if m.gm_lower > 0 else "  none"      # no lower limit on the gain
            margins = (f"{gm_lo} {num(m.gm_upper, '6.2f', 6)} {num(m.pm_deg, '7.1f', 7)}" if self.steady
                       else f"{'n/a':>6s} {'n/a':>6s} {'n/a':>7s}")     # margins of an unstable loop mean nothing
            amps = (f"{j['amplifier_voltage_amplitude_v'][a]:8.3f} {j['amplifier_current_amplitude_a'][a]:8.4f}"
                    if self.steady else f"{'n/a':>8s} {'n/a':>8s}")
            zone_label = s["zone"] or "-"
            lines.append(f"{a:8s} {num(p.peak_abs, '7.3f', 7)} {num(p.peak_db, '6.2f', 6)}    {zone_label} "
                         f"{num(p.f_peak_hz, '8.2f', 8)} {margins} {amps}")
        return "\n".join(lines)


def physical_pole_sets(form: ModalForm) -> list[np.ndarray]:
    """Per block of ``form``, the mask of its physical poles counted once: the upper half plane of a real block
    (its conjugates are the same motion), every pole of the ``mu = j`` block (which stands for its conjugate)."""
    return [np.ones(blk.lam.size, bool) if blk.paired else blk.lam.imag >= 0 for blk in form.blocks]


def rotor_shares(cl: ClosedLoop, form: ModalForm, masks: list[np.ndarray]) -> np.ndarray:
    """The rotor's share [-] of the kinetic energy of the poles ``masks`` selects, block by block of ``form``
    (:meth:`~shfes_opt.system.plant.Plant.rotor_energy_share` of their eigenvectors), in block order."""
    return np.concatenate([cl.plant.rotor_energy_share(np.asarray(blk.U @ blk.V[:, keep]))
                           for blk, keep in zip(form.blocks, masks)])


def rigid_body_poles(cl: ClosedLoop, form: ModalForm, f_cap_hz: float = F_CAP_HZ) -> np.ndarray:
    """The loop's rotor rigid-body poles [1/s], each once (:func:`physical_pole_sets`): oscillatory, nonzero,
    at most ``f_cap_hz`` [Hz] and more than :data:`RIGID_BODY_SHARE` of their kinetic energy in the rotor.
    Only these poles' eigenvectors are formed (the rotor share is per column)."""
    w_cap = 2 * np.pi * f_cap_hz
    masks = [keep & (np.abs(blk.lam) <= w_cap) & (np.abs(blk.lam) > 0) & oscillatory(blk.lam)
             for blk, keep in zip(form.blocks, physical_pole_sets(form))]
    lam = np.concatenate([blk.lam[m] for blk, m in zip(form.blocks, masks)])
    return lam[rotor_shares(cl, form, masks) > RIGID_BODY_SHARE] if lam.size else lam


def least_decaying(lam: np.ndarray) -> complex:
    """The oscillatory pole of ``lam`` [1/s] with the largest real part (the decay rate is minus its real part)."""
    osc = lam[oscillatory(lam)]
    return complex(osc[np.argmax(osc.real)]) if osc.size else complex(-np.inf)


@dataclass(frozen=True)
class SpeedMetrics:
    """The quantities the check and the sweep judge at one speed.

    ``peaks`` and ``harmonic`` are None when the fitted loop is unstable there (no steady state, no finite
    peak); ``exact`` is the exact-eddy verdict (:mod:`shfes_opt.system.exact_eddy`), None when not asked for;
    ``rigid_body_poles`` the rotor rigid-body poles (:func:`rigid_body_poles`), None when not asked for.
    """

    speed_rpm: float
    max_real_part: float
    min_damping_ratio: float
    peaks: tuple[PeakResult, ...] | None
    harmonic: HarmonicResponse | None
    exact: ExactEddyResult | None = None
    poles: np.ndarray | None = field(default=None, repr=False)
    form: ModalForm | None = field(default=None, repr=False)
    rigid_body_poles: np.ndarray | None = field(default=None, repr=False)

    @property
    def decay_rate_per_s(self) -> float:
        """The least decay rate ``-Re lambda`` [1/s] over the oscillatory poles (:func:`least_decaying`)."""
        return -least_decaying(self.poles).real

    @property
    def rigid_body_damping_ratio(self) -> float:
        """The least damping ratio of the rigid-body poles [-] (inf without any; NaN when not asked for)."""
        if self.rigid_body_poles is None:
            return float("nan")
        return float(damping_ratios(self.rigid_body_poles).min()) if self.rigid_body_poles.size else float("inf")


def modal_form_of(cl: ClosedLoop, lin: LinearClosedLoop) -> ModalForm:
    """The loop's modal form at one linearisation, split by its rotation symmetry where that holds."""
    return modal_form(lin.A, closed_loop_basis(cl, lin.A))


def speed_metrics(cl: ClosedLoop, speed_rpm: float, theta: np.ndarray | None = None, *,
                  f_cap_hz: float = F_CAP_HZ, n_freq: int = 400, exact: bool = False,
                  lin: LinearClosedLoop | None = None, steady: bool = True, rigid: bool = False) -> SpeedMetrics:
    """Poles (max real part, min damping below ``f_cap_hz``), sensitivity peaks, harmonic response and, with
    ``exact``, the exact-eddy verdict at one speed, from one linearisation (``lin``, made here if not given).
    ``steady=False`` skips the sensitivity peaks and the harmonic response (for floors that need neither);
    ``rigid`` classifies the rotor rigid-body poles (:func:`rigid_body_poles`, below ``f_cap_hz``)."""
    lin = cl.linearize(speed_rpm * RPM, theta) if lin is None else lin
    form = modal_form_of(cl, lin)
    lam = form.poles()
    max_re = float(lam.real.max())
    zeta = float(damping_ratios(lam)[np.abs(lam) <= 2 * np.pi * f_cap_hz].min())
    ex = exact_verdict(lin, form, cl.plant.eddy_fits, speed_rpm, f_cap_hz) if exact else None
    rb = rigid_body_poles(cl, form, f_cap_hz) if rigid else None
    if max_re >= 0 or not steady:
        return SpeedMetrics(float(speed_rpm), max_re, zeta, None, None, ex, lam, form, rb)
    d = lin.input_slice("d_in")
    tr = form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
    peaks = diagonal_peaks(tr, lam, w_min=2 * np.pi * SENS_BAND_HZ[0], w_max=2 * np.pi * SENS_BAND_HZ[1], n=n_freq)
    return SpeedMetrics(float(speed_rpm), max_re, zeta, tuple(peaks), harmonic_amplitudes(cl, lin, form), ex, lam,
                        form, rb)


def analyze(cl: ClosedLoop, speed_rpm: float, theta: np.ndarray | None = None, *, f_cap_hz: float = F_CAP_HZ,
            n_freq: int = 2000) -> ClosedLoopAnalysis:
    """Full closed-loop analysis at ``speed_rpm`` [rpm], with the exact-eddy verdict beside the fitted one: the
    poles, sensitivity peaks and harmonic response of :func:`speed_metrics` (one modal form), and the loop margins."""
    lin = cl.linearize(speed_rpm * RPM, theta)
    m = speed_metrics(cl, speed_rpm, theta, f_cap_hz=f_cap_hz, n_freq=n_freq, exact=True, lin=lin)
    d = lin.input_slice("d_in")
    tr = m.form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
    w = 2 * np.pi * np.logspace(np.log10(SENS_BAND_HZ[0]), np.log10(SENS_BAND_HZ[1]), n_freq)
    if m.peaks is not None:
        peaks = m.peaks
    else:   # an unstable loop has no meaningful sensitivity peak: report infinity
        peaks = tuple(PeakResult(k, float("inf"), float("inf"), float("nan"), float("nan")) for k in range(5))
    diag = tr.diagonal(1j * w)
    margins = tuple(loop_margins(diag[:, k], w) for k in range(5))
    ch = cl.plant.model.amplifier.channels()
    return ClosedLoopAnalysis(speed_rpm=float(speed_rpm), poles=m.poles, f_cap_hz=f_cap_hz, sensitivity=peaks,
                              margins=margins, harmonic=m.harmonic,
                              voltage_limit_v=np.array([c.voltage_limit_v for c in ch]),
                              current_limit_a=np.array([c.current_limit_a for c in ch]),
                              exact=m.exact)


def whirl_pairs(cl: ClosedLoop) -> list[tuple[int, int]]:
    """State-index pairs (theta_x, theta_y) and (x, y) of the rotor, for whirl classification."""
    q = cl.plant.layout["rotor_q"]
    return [(q.start + 0, q.start + 1), (q.start + 2, q.start + 3)]


def campbell(cl: ClosedLoop, speeds_rpm: np.ndarray, theta: np.ndarray | None = None, *,
          metadata: dict | None = None, lins: dict | None = None) -> CampbellSweep:
    """Dense closed-loop eigenvalue sweep with whirl labels (Campbell diagram and damping map).

    ``lins`` maps a speed of ``speeds_rpm`` [rpm], as given, to a linearisation already made there (the sweep
    folder reuses its per-speed table's); the other speeds are linearised here.
    """
    lins = lins or {}
    matrices = [lins[rpm].A if rpm in lins else cl.system_matrix(to_rad_per_s(rpm), theta) for rpm in speeds_rpm]
    return campbell_sweep(speeds_rpm, matrices, whirl_pairs(cl), metadata=metadata or {})


def _num(x: float) -> float | None:
    """JSON has no infinity: non-finite numbers become null."""
    return float(x) if np.isfinite(x) else None

