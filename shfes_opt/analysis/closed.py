"""Closed-loop analysis at one speed and across speeds: poles and damping, ISO 14839-3 sensitivity per axis,
loop-at-a-time margins, and the steady harmonic response to runout and imbalance.

Conventions
-----------
* Damping floors apply to the poles below ``f_cap_hz`` (default 1 kHz: the controlled rigid-body, nutation,
  precession and low housing modes); the maximum real part and the unstable count cover every pole.
* The sensitivity of axis k is the transfer from an injection added to sensor k's signal to the controller's
  input on axis k, every loop closed (ISO 14839-3).
* Harmonic response: runout harmonic n (Eq. 20) excites at n times the spin frequency, the imbalance
  (Eq. 14) at 1x. Their phases are unknown, so each output's amplitude is the SUM of the per-source
  amplitudes: a bound on the steady peak (reached when the phases line up).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shfes_opt.analysis.campbell import CampbellSweep, campbell_sweep
from shfes_opt.analysis.freq import FrequencyEvaluator, Margins, PeakResult, loop_margins, sensitivity_peaks
from shfes_opt.analysis.iso14839 import zone
from shfes_opt.closedloop import AXES, LIN_OUTPUTS, ClosedLoop, LinearClosedLoop
from shfes_opt.io import write_text_atomic
from shfes_opt.model import RPM

F_CAP_HZ = 1000.0
SENS_BAND_HZ = (0.1, 5000.0)


@dataclass(frozen=True)
class HarmonicResponse:
    """Steady amplitude bound of each output at one speed (sum over runout harmonics and imbalance).

    ``amplitude[name]`` is a 5-vector over the axes for every name in :data:`LIN_OUTPUTS`
    [V, V, V, A, rad or m, rad or m]; ``by_source[name]`` keeps each source's amplitudes.
    """

    speed_rpm: float
    amplitude: dict
    by_source: dict


def harmonic_response(cl: ClosedLoop, lin: LinearClosedLoop) -> HarmonicResponse:
    """Steady response of the linear closed loop to the model's runout and imbalance at ``lin``'s speed."""
    w = lin.omega_rad_per_s
    model = cl.plant.model
    sources = []  # (label, frequency, 15-vector input phasor)
    for n, c in model.sensor.runout.phasors():
        u = np.zeros(15, complex)
        u[lin.input_slice("runout")] = c
        sources.append((f"runout_{n}x", n * w, u))
    rotor = model.rotor
    u = np.zeros(15, complex)
    u[lin.input_slice("f_imbalance")] = rotor.mass_kg * rotor.eccentricity_m * w**2 * np.array([0, 0, 1, -1j, 0])
    sources.append(("imbalance_1x", w, u))
    by_source = {name: {} for name in LIN_OUTPUTS}
    amp = {name: np.zeros(5) for name in LIN_OUTPUTS}
    n_x = lin.A.shape[0]
    for label, f, u in sources:
        if f == 0.0:
            x = np.linalg.solve(-lin.A, lin.B @ u) if np.any(u) else np.zeros(n_x)
        else:
            x = np.linalg.solve(1j * f * np.eye(n_x) - lin.A, lin.B @ u)
        for name in LIN_OUTPUTS:
            a = np.abs(lin.C[name] @ x + lin.D[name] @ u)
            by_source[name][label] = a
            amp[name] = amp[name] + a
    return HarmonicResponse(lin.omega_rad_per_s / RPM, amp, by_source)


@dataclass(frozen=True)
class ClosedLoopAnalysis:
    """Closed-loop analysis at one speed. Frequencies [Hz], rates [1/s], voltages [V], currents [A]."""

    speed_rpm: float
    poles: np.ndarray
    f_cap_hz: float
    sensitivity: tuple[PeakResult, ...]
    margins: tuple[Margins, ...]
    harmonic: HarmonicResponse
    voltage_limit_v: np.ndarray
    current_limit_a: np.ndarray
    sens_w: np.ndarray = field(repr=False)
    sens_diag: np.ndarray = field(repr=False)

    @property
    def damping(self) -> np.ndarray:
        lam = self.poles
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(np.abs(lam) > 0, -lam.real / np.abs(lam), 0.0)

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

    def to_json(self) -> dict:
        h = self.harmonic.amplitude
        return {
            "speed_rpm": self.speed_rpm,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "min_damping_ratio": self.min_damping_ratio,
            "damping_f_cap_hz": self.f_cap_hz,
            "max_real_part": self.max_real_part,
            "unstable_count": self.unstable_count,
            "least_damped": self.least_damped(),
            "sensitivity_peak": {AXES[p.channel]: {"abs": _num(p.peak_abs), "db": _num(p.peak_db),
                                                   "zone": zone(p.peak_abs), "f_hz": _num(p.f_peak_hz)}
                                 for p in self.sensitivity},
            "margins": {AXES[k]: m.to_dict() for k, m in enumerate(self.margins)},
            "amplifier_voltage_amplitude_v": dict(zip(AXES, map(float, h["v_amp"]))),
            "amplifier_current_amplitude_a": dict(zip(AXES, map(float, h["i_coil"]))),
            "controller_output_amplitude_v": dict(zip(AXES, map(float, h["v_cmd"]))),
            "rotor_vibration_amplitude": dict(zip(AXES, map(float, h["q_rotor"]))),
            "stator_vibration_amplitude": dict(zip(AXES, map(float, h["q_bearing"]))),
            "voltage_limit_v": dict(zip(AXES, map(float, self.voltage_limit_v))),
            "current_limit_a": dict(zip(AXES, map(float, self.current_limit_a))),
        }

    def to_text(self) -> str:
        j = self.to_json()
        lines = [f"speed {self.speed_rpm:g} rpm: {self.poles.size} closed-loop poles, {self.unstable_count} unstable, "
                 f"max Re {self.max_real_part:.3f} 1/s, min damping {self.min_damping_ratio:.4f} "
                 f"(poles below {self.f_cap_hz:g} Hz)", "least-damped modes:"]
        lines += [f"  {m['f_hz']:9.2f} Hz  zeta {m['zeta']:+.4f}  ({m['re']:.3f} {m['im']:+.3f}j)"
                  for m in j["least_damped"]]
        lines.append("loop-at-a-time margins: GM- / GM+ the gain factors below / above 1 that destabilise "
                     "(none: no lower limit); amplitudes: runout + imbalance bound [V], [A]")
        lines.append(f"{'axis':8s} {'S peak':>7s} {'dB':>6s} zone {'at Hz':>8s} {'GM-':>6s} {'GM+':>6s} {'PM deg':>7s}"
                     f" {'V amp':>8s} {'i amp':>8s}")
        for k, a in enumerate(AXES):
            s, m = j["sensitivity_peak"][a], self.margins[k]
            p = self.sensitivity[k]
            gm_lo = f"{m.gm_lower:6.3f}" if m.gm_lower > 0 else "  none"      # no lower limit on the gain
            lines.append(f"{a:8s} {p.peak_abs:7.3f} {p.peak_db:6.2f}    {s['zone']} {p.f_peak_hz:8.2f} "
                         f"{gm_lo} {m.gm_upper:6.2f} {m.pm_deg:7.1f} "
                         f"{j['amplifier_voltage_amplitude_v'][a]:8.3f} {j['amplifier_current_amplitude_a'][a]:8.4f}")
        return "\n".join(lines)

    def save(self, folder: str | Path) -> None:
        """Write ``analysis.json`` and ``sensitivity.png`` into ``folder`` (atomically)."""
        save_analysis(self, folder)

    def plot(self):
        """The sensitivity figure (see :meth:`plot_sensitivity`)."""
        return self.plot_sensitivity()

    def plot_sensitivity(self):
        """Figure of |S_kk| per axis with the ISO 14839-3 zone limits."""
        from matplotlib.figure import Figure
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        f = self.sens_w / (2 * np.pi)
        for k, a in enumerate(AXES):
            ax.semilogx(f, 20 * np.log10(np.abs(self.sens_diag[:, k])), label=a)
        for lim, letter in ((3, "A/B"), (4, "B/C"), (5, "C/D")):
            ax.axhline(20 * np.log10(lim), color="grey", ls=":", lw=0.8)
            ax.text(f[0], 20 * np.log10(lim), f" {letter}", va="bottom", fontsize=7, color="grey")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|S| [dB]")
        ax.set_title(f"sensitivity at {self.speed_rpm:g} rpm (ISO 14839-3)")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        return fig


@dataclass(frozen=True)
class SpeedMetrics:
    """The quantities the check and the sweep judge at one speed.

    ``peaks`` and ``harmonic`` are None when the loop is unstable there (no steady state, no finite peak).
    """

    speed_rpm: float
    max_real_part: float
    min_damping_ratio: float
    peaks: tuple[PeakResult, ...] | None
    harmonic: HarmonicResponse | None


def speed_metrics(cl: ClosedLoop, speed_rpm: float, theta: np.ndarray | None = None, *,
                  f_cap_hz: float = F_CAP_HZ, n_freq: int = 400) -> SpeedMetrics:
    """Poles (max real part, min damping below ``f_cap_hz``), sensitivity peaks and harmonic response at one speed."""
    lin = cl.linearize(speed_rpm * RPM, theta)
    lam = np.linalg.eigvals(lin.A)
    max_re = float(lam.real.max())
    sel = np.abs(lam) <= 2 * np.pi * f_cap_hz
    zeta = float((-lam.real / np.maximum(np.abs(lam), 1e-300))[sel].min())
    if max_re >= 0:
        return SpeedMetrics(float(speed_rpm), max_re, zeta, None, None)
    d = lin.input_slice("d_in")
    with warnings.catch_warnings():
        # near the stability boundary the eigenvectors are ill-conditioned and the Schur route is used;
        # its check against a dense solve can differ by ~1e-5 (relative): ample for a zone decision
        warnings.simplefilter("ignore", RuntimeWarning)
        peaks = sensitivity_peaks(lin.A, lin.B[:, d], lin.C["e"], lin.D["e"][:, d],
                                  w_min=2 * np.pi * SENS_BAND_HZ[0], w_max=2 * np.pi * SENS_BAND_HZ[1], n=n_freq)
    return SpeedMetrics(float(speed_rpm), max_re, zeta, tuple(peaks), harmonic_response(cl, lin))


def analyze(cl: ClosedLoop, speed_rpm: float, theta: np.ndarray | None = None, *, f_cap_hz: float = F_CAP_HZ,
            n_freq: int = 2000) -> ClosedLoopAnalysis:
    """Full closed-loop analysis at ``speed_rpm`` [rpm]."""
    lin = cl.linearize(speed_rpm * RPM, theta)
    poles = lin.poles()
    b_d, c_e, d_ed = lin.B[:, lin.input_slice("d_in")], lin.C["e"], lin.D["e"][:, lin.input_slice("d_in")]
    w = 2 * np.pi * np.logspace(np.log10(SENS_BAND_HZ[0]), np.log10(SENS_BAND_HZ[1]), n_freq)
    if poles.real.max() < 0:
        peaks = tuple(sensitivity_peaks(lin.A, b_d, c_e, d_ed, w_min=w[0], w_max=w[-1], n=n_freq))
    else:   # an unstable loop has no meaningful sensitivity peak: report infinity
        peaks = tuple(PeakResult(k, float("inf"), float("inf"), float("nan"), float("nan")) for k in range(5))
    diag = FrequencyEvaluator(lin.A, b_d, c_e, d_ed).diagonal(w)
    margins = tuple(loop_margins(diag[:, k], w) for k in range(5))
    ch = cl.plant.model.amplifier.channels()
    return ClosedLoopAnalysis(speed_rpm=float(speed_rpm), poles=poles, f_cap_hz=f_cap_hz, sensitivity=peaks,
                              margins=margins, harmonic=harmonic_response(cl, lin),
                              voltage_limit_v=np.array([c.voltage_limit_v for c in ch]),
                              current_limit_a=np.array([c.current_limit_a for c in ch]),
                              sens_w=w, sens_diag=diag)


def whirl_pairs(cl: ClosedLoop) -> list[tuple[int, int]]:
    """State-index pairs (theta_x, theta_y) and (x, y) of the rotor, for whirl classification."""
    q = cl.plant.layout["rotor_q"]
    return [(q.start + 0, q.start + 1), (q.start + 2, q.start + 3)]


def sweep(cl: ClosedLoop, speeds_rpm: np.ndarray, theta: np.ndarray | None = None, *,
          metadata: dict | None = None) -> CampbellSweep:
    """Dense closed-loop eigenvalue sweep with whirl labels (Campbell diagram and damping map)."""
    th = cl.controller.pack() if theta is None else theta
    return campbell_sweep(speeds_rpm, lambda w: np.array(cl.linear_function(w, th)[0], dtype=float),
                          whirl_pairs(cl), metadata=metadata or {})


def save_analysis(result: ClosedLoopAnalysis, folder: str | Path) -> None:
    """Write analysis.json and sensitivity.png (atomically)."""
    folder = Path(folder)
    write_text_atomic(folder / "analysis.json", json.dumps(result.to_json(), indent=1, default=_json_default))
    fig = result.plot_sensitivity()
    _save_fig(fig, folder / "sensitivity.png")


def _num(x: float) -> float | None:
    """JSON has no infinity: non-finite numbers become null."""
    return float(x) if np.isfinite(x) else None


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _save_fig(fig, path: Path) -> None:
    import io
    from shfes_opt.io import write_bytes_atomic
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())
