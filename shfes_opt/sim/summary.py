"""Figures of merit of a run (``summary.json``) and the growth-rate fit of an unstable one.

Definitions (all over the *evaluation window*, the last ``evaluation_revolutions`` revolutions, or the last
``evaluation_window_s`` at standstill, unless stated):

* ``vibration``: peaks of the rotor's motion about the levitated equilibrium (the target at the end of a
  lift-up): ``axial_mm`` max |z|, ``radial_mm`` max(|x|, |y|) (the paper's "between -5e-2 and 5e-2 mm"),
  ``tilt_mdeg`` max |(theta_x, theta_y)|;
* per channel: ``amplifier_voltage_pkpk_v`` (window; the instantaneous voltage, which jumps by K G_PA dv at
  every DAC step), ``amplifier_voltage_sample_mean_pkpk_v`` (of the voltage averaged over each sample, L di/dt +
  R i), ``voltage_peak_v`` (max |V| over the whole run: the headroom), ``current_peak_a`` (max |i| over the whole run) and
  ``saturated_fraction`` (share of the run's samples with the amplifier voltage at its limit, the current demand
  clipped or the DAC at its range);
* ``contact_s``: time in contact with the catcher bearing; ``levitated``: no contact over the window and the
  axial position within 5 % of the catcher clearance of its target at the end; ``stable``: levitated, no
  saturation in the window, and no growth: every vibration peak of the window at most 1.05 x the peak over the
  window before it (or below 1e-6 of the clearances, i.e. at rest);
* ``stator_sag_mm``: the stator's downward displacement at the bearing under the magnetic force at the end,
  from the unloaded stator (the static sag under the weight, about which the plant is written, plus the run's
  deviation; mean over the window); ``stator_pull_down_mm``: its change from the start of the run.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.components.housing_modes import static_sag
from shfes_opt.numerics.poles import oscillatory
from shfes_opt.sim.loop import SampledLoop
from shfes_opt.sim.run import TimeSeries
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.units import to_rpm

GROWTH_TOL = 1.05


def _window(ts: TimeSeries, revolutions: float, window_s: float) -> tuple[slice, slice]:
    """The evaluation window and the one before it, as sample slices."""
    w_end = float(ts.omega[-1])
    length = revolutions * 2 * np.pi / w_end if w_end > 0 else window_s
    n = max(int(round(length / (ts.t[1] - ts.t[0]))), 2)
    n_total = ts.t.size
    n = min(n, n_total // 2)
    return slice(n_total - n, n_total), slice(n_total - 2 * n, n_total - n)


def _peaks(q: np.ndarray) -> dict:
    """Vibration peaks about the equilibrium (every scenario's end target)."""
    return {"axial_mm": float(np.max(np.abs(q[:, 4])) * 1e3),
            "radial_mm": float(np.max(np.abs(q[:, 2:4])) * 1e3),
            "tilt_mdeg": float(np.degrees(np.max(np.hypot(q[:, 0], q[:, 1]))) * 1e3)}


def growth_fit(ts: TimeSeries, lam0: complex, t_from: float, t_to: float, harmonics=(1, 2, 3)) -> dict:
    """Growth rate of the tilt's unstable mode: fit ``phi = theta_x + j theta_y`` over [t_from, t_to] by
    ``A e^{lambda t} + sum_n (B_n e^{j n W t} + C_n e^{-j n W t}) + D`` (variable projection: the amplitudes by
    linear least squares, lambda by Nelder-Mead from the linear model's root ``lam0``).

    Returns
    -------
    dict with ``growth_rate_per_s``, ``frequency_hz``, the window and the fit's relative residual.
    """
    sel = (ts.t >= t_from) & (ts.t <= t_to)
    t = ts.t[sel][::4]
    q = ts["q_rotor"][sel][::4]
    phi = q[:, 0] + 1j * q[:, 1]
    w = float(ts.omega[0])
    base = [np.ones_like(t, dtype=complex)]
    for n in harmonics:
        base += [np.exp(1j * n * w * t), np.exp(-1j * n * w * t)]
    base = np.array(base).T
    t0 = t[0]

    def resid(p):
        lam = p[0] + 1j * p[1]
        m = np.column_stack([np.exp(lam * (t - t0)), base])
        coef, *_ = np.linalg.lstsq(m, phi, rcond=None)
        return float(np.linalg.norm(m @ coef - phi))

    # the whirl's sense in phi is the sign of the frequency: start from the root and from its conjugate
    best = min((minimize(resid, [lam0.real, sgn * abs(lam0.imag)], method="Nelder-Mead",
                         options={"xatol": 1e-6, "fatol": 1e-16, "maxiter": 2000}) for sgn in (1.0, -1.0)),
               key=lambda r: r.fun)
    return {"growth_rate_per_s": float(best.x[0]), "frequency_hz": float(best.x[1] / (2 * np.pi)),
            "window_s": [float(t_from), float(t_to)],
            "relative_residual": float(best.fun / np.linalg.norm(phi))}


def summarise(ts: TimeSeries, scenario, loop, linear: dict | None = None) -> dict:
    """The summary of a run (see the module docstring); ``linear`` adds the linear model's verdict."""
    catcher = loop.catcher
    win, prev = _window(ts, scenario.evaluation_revolutions, scenario.evaluation_window_s)
    q = ts["q_rotor"]
    vib = _peaks(q[win])
    vib_prev = _peaks(q[prev])
    contact = np.any(ts["f_contact"] != 0, axis=1)
    dt = float(ts.t[1] - ts.t[0])
    ch = loop.channels
    dac = loop.controller.digital.dac_limit_v
    sat = (ts["sat_voltage"] > 0) | (ts["sat_current"] > 0) | (np.abs(ts["v_cmd"]) >= dac * (1 - 1e-12))
    channels = {}
    i_c = ts["i_coil"]
    for k, name in enumerate(AXIS_NAMES):
        # the voltage averaged over each sample, L di/dt + R i (what a harmonic analysis predicts): the
        # instantaneous one also holds the current loop's response to every DAC step, K G_PA dv, at its start
        ell, r = ch[k].inductance_h, ch[k].resistance_ohm
        v_avg = ell * np.diff(i_c[win, k]) / dt + r * 0.5 * (i_c[win, k][1:] + i_c[win, k][:-1])
        channels[name] = {"amplifier_voltage_pkpk_v": float(np.ptp(ts["v_amp"][win, k])),
                          "amplifier_voltage_sample_mean_pkpk_v": float(np.ptp(v_avg)),
                          "command_pkpk_v": float(np.ptp(ts["v_cmd"][win, k])),
                          "voltage_peak_v": float(np.max(np.abs(ts["v_amp"][:, k]))),
                          "current_peak_a": float(np.max(np.abs(ts["i_coil"][:, k]))),
                          "current_pkpk_a": float(np.ptp(ts["i_coil"][win, k])),
                          "saturated_fraction": float(np.mean(sat[:, k])),
                          "saturated_fraction_window": float(np.mean(sat[win, k])),
                          "voltage_limit_v": ch[k].voltage_limit_v, "current_limit_a": ch[k].current_limit_a}
    z_end = float(np.mean(q[win, 4]))
    # every scenario ends at the equilibrium gap (z = 0): levitated means there, off the catcher
    levitated = bool(not np.any(contact[win]) and abs(z_end) < 0.05 * catcher.axial_clearance_m)
    floor = {"axial_mm": 1e-6 * catcher.axial_clearance_m * 1e3, "radial_mm": 1e-6 * catcher.radial_clearance_m * 1e3,
             "tilt_mdeg": 1e-6 * np.degrees(catcher.axial_clearance_m / catcher.ring_radius_m) * 1e3}
    growing = [k for k in vib if vib[k] > GROWTH_TOL * vib_prev[k] and vib[k] > floor[k]]
    saturated_window = bool(np.any(sat[win]))
    stable = bool(levitated and not saturated_window and not growing)
    sag0 = loop_static_sag(loop)
    qb = ts["q_bearing"][:, 4]
    sag_end = sag0 - float(np.mean(qb[win]))
    out = {
        "scenario": scenario.name, "kind": scenario.kind, "controller": loop.controller.name,
        "duration_s": float(ts.t[-1] + dt), "samples": int(ts.t.size), "sample_rate_hz": 1.0 / dt,
        "speed_rpm_start": float(to_rpm(ts.omega[0])),
        "speed_rpm_end": float(to_rpm(ts.omega[-1])),
        "evaluation_window_s": [float(ts.t[win.start]), float(ts.t[-1] + dt)],
        "stable": stable, "levitated": levitated, "growing": growing, "saturated_in_window": saturated_window,
        "channels": channels,
        "vibration": vib, "vibration_previous_window": vib_prev, "vibration_run_peak": _peaks(q),
        "saturated_anywhere": bool(np.any(sat)),
        "axial_position_end_mm": z_end * 1e3,
        "stator_sag_mm": sag_end * 1e3, "stator_static_sag_mm": sag0 * 1e3,
        "stator_pull_down_mm": float(qb[0] - np.mean(qb[win])) * 1e3,
        "contact_s": float(np.sum(contact) * dt),
        "first_saturation_s": _first(ts.t, np.any(sat, axis=1)),
        "wall_s": float(ts.wall_s), "realtime_factor": float((ts.t[-1] + dt) / ts.wall_s),
    }
    if linear is not None:
        out["linear"] = linear
    return out


def _first(t: np.ndarray, flag: np.ndarray) -> float | None:
    idx = np.flatnonzero(flag)
    return float(t[idx[0]]) if idx.size else None


def loop_static_sag(loop) -> float:
    """The stator's static sag at the bearing under the flywheel's weight [m] (Sec. 5.1), which the plant's
    deviation coordinates leave out; 0 for a rigid housing. The reduced housing keeps the static compliance
    exactly, so the full model's sag is the loop's."""
    plant = loop.plant
    if plant.layout["housing_q"].stop == plant.layout["housing_q"].start:
        return 0.0
    return static_sag(plant.housing_model, plant.model.rotor.weight_n)


def linear_verdict(loop: SampledLoop, omega: float, theta: np.ndarray | None = None) -> dict:
    """The linearised continuous loop's (Pade dead time) rightmost root at ``omega`` [rad/s], and its rightmost
    oscillatory one (:func:`~shfes_opt.numerics.poles.oscillatory`: the fitted eddy model's real poles, about
    -0.53 1/s, are no vibration)."""
    cl = build_closed_loop(loop.plant, loop.controller)
    lam = np.linalg.eigvals(cl.system_matrix(omega, theta))
    k = int(np.argmax(lam.real))
    osc = lam[(lam.imag > 0) & oscillatory(lam)]
    j = int(np.argmax(osc.real))
    return {"speed_rpm": to_rpm(omega), "max_real_part_per_s": float(lam[k].real),
            "oscillatory_max_real_part_per_s": float(osc[j].real),
            "frequency_hz": float(osc[j].imag / (2 * np.pi)), "root": [float(osc[j].real), float(osc[j].imag)]}
