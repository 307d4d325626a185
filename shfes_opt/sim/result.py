"""A scenario run from files to result folder: set-up, the run, the summary, the figures, the folder.

The folder holds ``summary.json``, ``timeseries.npz`` (decimated, float32; ``timeseries.csv`` on request), the
figures (as the paper's Figs. 9-22: attitudes, trajectory, controller output and amplifier voltage, stator
vibration; the lift-up's target profile), the scenario, the controller (or schedule) and the resolved model, so
that the run can be repeated from the folder alone. It is written whole or not at all (:func:`shfes_opt.output.files.
write_folder`).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import Controller, load_controller
from shfes_opt.inputs.model import ModelParams
from shfes_opt.system.plant import build_plant
from shfes_opt.sim.loop import LoopSettings, SampledLoop
from shfes_opt.sim.run import RunInputs, TimeSeries, rest_state, run
from shfes_opt.sim.scenario import Scenario
from shfes_opt.sim.summary import growth_fit, summarise
from shfes_opt.units import to_rpm


@dataclass
class SimulationResult:
    """A finished run: its time series, summary and what it was run with."""

    scenario: Scenario
    model: ModelParams
    controller: Controller
    schedule_path: str
    series: TimeSeries
    summary: dict

    # ---- files -------------------------------------------------------------------------------------------------
    def files(self, decimate: int = 5, csv: bool = False) -> dict[str, bytes]:
        """The result folder's files (name -> bytes)."""
        from shfes_opt.inputs.data import record_name
        ts = self.series
        sl = slice(None, None, max(int(decimate), 1))
        arrays = {"t": ts.t[sl], "omega": ts.omega[sl], "u_target": ts.u_target[sl]}
        arrays.update({k: v[sl] for k, v in ts.data.items()})
        arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        summary = dict(self.summary, files={
            "scenario": record_name(self.scenario.path), "scenario_sha256": self.scenario.sha256,
            "controller": record_name(self.controller.path), "controller_sha256": self.controller.sha256,
            "schedule": record_name(self.schedule_path) if self.schedule_path else None,
            "model": record_name(self.model.path), "model_sha256": self.model.sha256,
            "timeseries": "timeseries.npz", "timeseries_decimation": int(decimate),
            "timeseries_units": "SI (s, rad/s, V, rad, m, A, N); axes theta_x, theta_y, x, y, z"})
        out = {"summary.json": (json.dumps(summary, indent=1, default=_json_default) + "\n").encode(),
               "timeseries.npz": buf.getvalue(),
               "scenario.toml": Path(self.scenario.path).read_bytes(),
               "model.resolved.json": json.dumps(self.model.resolved(), indent=1, default=float).encode()}
        out["controller.toml"] = (Path(self.controller.path).read_bytes() if self.controller.path
                                  else self.controller.save_toml().encode())
        if self.schedule_path:
            out["schedule.json"] = Path(self.schedule_path).read_bytes()
        if csv:
            cols = ["t", "omega"] + [f"{k}[{a}]" for k in ts.data for a in AXIS_NAMES]
            mat = np.column_stack([ts.t[sl], ts.omega[sl]] + [ts.data[k][sl] for k in ts.data])
            text = io.StringIO()
            np.savetxt(text, mat, delimiter=",", header=",".join(cols), comments="", fmt="%.7g")
            out["timeseries.csv"] = text.getvalue().encode()
        for name, fig in self.plot().items():
            out[name] = _png(fig)
        return out

    def save(self, out_dir: str | Path, decimate: int = 5, csv: bool = False) -> None:
        """Write the result folder whole (:func:`shfes_opt.output.files.write_folder`: built beside it and swapped into
        place; a summary holding NaN or infinity is refused, :class:`shfes_opt.output.files.NonFiniteOutput`)."""
        from shfes_opt.output.files import require_finite, write_folder
        require_finite(self.summary, "summary.json")    # names the place; write_folder's parse only the file
        write_folder(out_dir, self.files(decimate=decimate, csv=csv))

    # ---- figures -------------------------------------------------------------------------------------------------
    def plot(self) -> dict:
        """Figures like the paper's; returns {file name: matplotlib Figure} (never shown)."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        ts = self.series
        t, q, qb = ts.t, ts["q_rotor"], ts["q_bearing"]
        title = f"{self.scenario.name}: {self.controller.name}"
        figs = {}
        fig, ax = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        ax[0].plot(t, np.degrees(q[:, 0]) * 1e3, lw=0.6, label="theta_x")
        ax[0].plot(t, np.degrees(q[:, 1]) * 1e3, lw=0.6, label="theta_y")
        ax[0].set_ylabel("tilt [mdeg]")
        ax[1].plot(t, q[:, 2] * 1e3, lw=0.6, label="x")
        ax[1].plot(t, q[:, 3] * 1e3, lw=0.6, label="y")
        ax[1].set_ylabel("radial [mm]")
        ax[2].plot(t, q[:, 4] * 1e3, lw=0.6, label="z")
        ax[2].set_ylabel("axial [mm]")
        ax[2].set_xlabel("time [s]")
        for a in ax:
            a.legend(loc="upper right", fontsize=7)
            a.grid(alpha=0.3)
        ax[0].set_title(f"{title} - flywheel attitudes (cf. Figs. 10, 15, 19)", fontsize=9)
        figs["attitudes.png"] = fig
        fig, ax = plt.subplots(1, 2, figsize=(8, 4))
        win = slice(max(t.size - t.size // 4, 0), None)
        ax[0].plot(np.degrees(q[win, 0]) * 1e3, np.degrees(q[win, 1]) * 1e3, lw=0.5)
        ax[0].set_xlabel("theta_x [mdeg]")
        ax[0].set_ylabel("theta_y [mdeg]")
        ax[0].set_title("tilt orbit, last quarter", fontsize=9)
        ax[1].plot(q[win, 2] * 1e3, q[win, 3] * 1e3, lw=0.5)
        ax[1].set_xlabel("x [mm]")
        ax[1].set_ylabel("y [mm]")
        ax[1].set_title("radial orbit, last quarter (cf. Figs. 11, 16, 20)", fontsize=9)
        for a in ax:
            a.set_aspect("equal", adjustable="datalim")
            a.grid(alpha=0.3)
        figs["trajectory.png"] = fig
        fig, ax = plt.subplots(5, 1, figsize=(7, 8), sharex=True)
        for k, name in enumerate(AXIS_NAMES):
            ax[k].plot(t, ts["v_amp"][:, k], lw=0.5, label="amplifier voltage [V]")
            ax[k].plot(t, ts["v_cmd"][:, k] * 10, lw=0.5, label="controller output x 10 [V]")
            ax[k].set_ylabel(name, fontsize=8)
            ax[k].grid(alpha=0.3)
        ax[0].legend(loc="upper right", fontsize=7)
        ax[0].set_title(f"{title} - controller and amplifier (cf. Figs. 12, 17, 21)", fontsize=9)
        ax[-1].set_xlabel("time [s]")
        figs["amplifiers.png"] = fig
        fig, ax = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
        sag0 = self.summary["stator_static_sag_mm"]
        ax[0].plot(t, -(sag0 - qb[:, 4] * 1e3), lw=0.6)
        ax[0].set_ylabel("stator z [mm]\n(from unloaded)")
        ax[1].plot(t, np.degrees(qb[:, 0]) * 1e3, lw=0.5, label="theta_x")
        ax[1].plot(t, np.degrees(qb[:, 1]) * 1e3, lw=0.5, label="theta_y")
        ax[1].set_ylabel("stator tilt [mdeg]")
        ax[1].legend(fontsize=7)
        ax[1].set_xlabel("time [s]")
        for a in ax:
            a.grid(alpha=0.3)
        ax[0].set_title(f"{title} - stator at the bearing (cf. Figs. 14, 18, 22)", fontsize=9)
        figs["stator.png"] = fig
        if self.scenario.kind == "liftup":
            gain = self.model.sensor.gains()[4]
            fig, ax = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
            ax[0].plot(t, -ts.u_target[:, 4] / gain * 1e3, label="axial target")
            ax[0].plot(t, q[:, 4] * 1e3, lw=0.8, label="rotor z")
            ax[0].set_ylabel("z from equilibrium [mm]")
            ax[0].legend(fontsize=7)
            ax[0].set_title(f"{title} - axial target and lift-off (cf. Figs. 9, 13)", fontsize=9)
            ki = self.model.bearing.ki_axial_n_per_a
            ax[1].plot(t, ki * ts["i_coil"][:, 4] / 1e3, label="Ki i (current force)")
            ax[1].plot(t, ts["f_contact"][:, 4] / 1e3, label="catcher contact")
            ax[1].set_ylabel("force [kN]")
            ax[1].set_xlabel("time [s]")
            ax[1].legend(fontsize=7)
            for a in ax:
                a.grid(alpha=0.3)
            figs["target.png"] = fig
        return figs


def _png(fig) -> bytes:
    """A simulation figure (made through pyplot) as PNG at 80 dpi, then closed."""
    import matplotlib.pyplot as plt
    from shfes_opt.output.files import png_bytes
    blob = png_bytes(fig, 80)
    plt.close(fig)
    return blob


def _json_default(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def smooth_step(t: np.ndarray, start: float, length: float) -> np.ndarray:
    """0 before ``start``, a raised cosine to 1 over ``length`` [s], 1 after."""
    if length <= 0:
        return (np.asarray(t) >= start).astype(float)
    s = np.clip((np.asarray(t, float) - start) / length, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def linear_verdict(loop: SampledLoop, omega: float, theta: np.ndarray | None = None) -> dict:
    """The linearised continuous loop's (Pade dead time) rightmost root at ``omega`` [rad/s], and its rightmost
    oscillatory one (damping below 0.9: the fitted eddy model's real poles, about -0.53 1/s, are no vibration)."""
    from shfes_opt.system.closedloop import build_closed_loop
    cl = build_closed_loop(loop.plant, loop.controller)
    lam = np.linalg.eigvals(cl.system_matrix(omega, theta))
    k = int(np.argmax(lam.real))
    osc = lam[(lam.imag > 0) & (-lam.real / np.abs(lam) < 0.9)]
    j = int(np.argmax(osc.real))
    return {"speed_rpm": to_rpm(omega), "max_real_part_per_s": float(lam[k].real),
            "oscillatory_max_real_part_per_s": float(osc[j].real),
            "frequency_hz": float(osc[j].imag / (2 * np.pi)), "root": [float(osc[j].real), float(osc[j].imag)]}


def settled_sensors(plant, x0: np.ndarray) -> np.ndarray:
    """``x0`` with the sensor filters' states at what they measure (no runout at t = 0: it fades in), so that a
    run started away from the equilibrium does not see the sensor filter's 16 us rise as a step."""
    sl = plant.layout["sensor"]
    if sl.stop == sl.start:
        return x0
    x = np.asarray(x0, float).copy()
    x[sl] = 0.0
    xdot = np.asarray(plant.function(x, np.zeros(5), np.zeros(5), np.zeros(5), 0.0, np.zeros(5))[0]).ravel()
    x[sl] = plant.model.sensor.time_constant_s * xdot[sl]
    return x


def prepare(scenario: Scenario, model: ModelParams, controller: Controller, schedule=None,
            duration_s: float | None = None, settings: LoopSettings | None = None
            ) -> tuple[SampledLoop, RunInputs, float, Scenario]:
    """The loop and the run's inputs for a scenario (``duration_s`` overrides the file's)."""
    if duration_s is not None:
        scenario = replace(scenario, duration_s=float(duration_s))
    if model.catcher is None:
        raise ValueError(f"{model.path}: the model has no [catcher] table (the simulation needs the catcher bearing)")
    clearance = model.catcher.radial_clearance_m
    if abs(scenario.initial_radial_m) >= clearance:
        from shfes_opt.inputs.params import InputError
        raise InputError(scenario.path, "run.initial_radial_m", scenario.initial_radial_m,
                         f"must lie inside the model's catcher.radial_clearance_m = {clearance:g} m ({model.path}; "
                         "the rotor cannot start inside the catcher ring)")
    plant = build_plant(model)
    s = settings or LoopSettings()
    s = replace(s, runout_scale=scenario.runout_scale, imbalance_scale=scenario.imbalance_scale)
    loop = SampledLoop(plant, controller, model.catcher, s)
    w0 = scenario.speed_rad_per_s
    envelope = (lambda t: smooth_step(t, 0.0, scenario.fade_in_s)) if scenario.fade_in_s > 0 else None
    theta = None
    if schedule is not None:
        theta = lambda w: schedule.theta(to_rpm(w))  # noqa: E731
    if scenario.kind == "liftup":
        x0 = rest_state(plant, model.catcher)
        x0[plant.layout["rotor_q"].start + 2] = scenario.initial_radial_m      # resting off centre (friction-free)
        x0 = settled_sensors(plant, x0)
        # target in sensor volts, u = G (q_s - q_f): from the resting reading (the stator deflected by the
        # resting rotor's pull included) up to the equilibrium (u = 0)
        u0 = loop.out.sensor @ x0

        def u_target(t):
            # a raised-cosine ramp (Fig. 9's gradual rise): no corner for the derivative term to kick on
            r = smooth_step(t, scenario.ramp_start_s, scenario.ramp_duration_s)
            out = np.zeros((np.size(t), 5))
            out[:, 4] = u0[4] * (1 - r)
            return out
        inputs = RunInputs(scenario.duration_s, lambda t: np.zeros_like(t), lambda t: np.zeros_like(t), u_target,
                           x0, theta=theta, envelope=envelope)
        return loop, inputs, 0.0, scenario
    x0 = np.zeros(plant.layout.n)
    x0[plant.layout["rotor_q"].start] = scenario.initial_tilt_rad
    x0[plant.layout["rotor_q"].start + 2] = scenario.initial_radial_m
    x0 = settled_sensors(plant, x0)
    zero_target = lambda t: np.zeros((np.size(t), 5))  # noqa: E731
    if scenario.kind == "fullspeed":
        inputs = RunInputs(scenario.duration_s, lambda t: np.full_like(t, w0), lambda t: w0 * np.asarray(t),
                           zero_target, x0, theta=theta, envelope=envelope)
        return loop, inputs, 0.0, scenario
    w1, t0, length = scenario.to_speed_rad_per_s, scenario.ramp_start_s, scenario.ramp_duration_s
    alpha = (w1 - w0) / length

    def omega(t):
        return w0 + alpha * np.clip(np.asarray(t, float) - t0, 0.0, length)

    def phase(t):
        t = np.asarray(t, float)
        tau = np.clip(t - t0, 0.0, length)
        return w0 * t + 0.5 * alpha * tau ** 2 + alpha * length * np.clip(t - t0 - length, 0.0, None)
    inputs = RunInputs(scenario.duration_s, omega, phase, zero_target, x0, theta=theta, envelope=envelope,
                       segment_rpm=scenario.segment_rpm)
    return loop, inputs, 0.0, scenario


def simulate(scenario: Scenario, model: ModelParams, controller: Controller | None = None, schedule=None,
             schedule_path: str = "", duration_s: float | None = None, settings: LoopSettings | None = None,
             progress: bool = False) -> SimulationResult:
    """Run a scenario and summarise it (the linear loop's verdict and, when it is unstable, the growth fit)."""
    if controller is None:
        controller = (schedule.structure if schedule is not None
                      else load_controller(scenario.resolve(scenario.controller)))
    loop, inputs, z_end, scenario = prepare(scenario, model, controller, schedule, duration_s, settings)
    ts = run(loop, inputs, progress=progress)
    theta_of = (lambda w: schedule.theta(to_rpm(w))) if schedule is not None else (lambda w: None)
    speeds = sorted({float(ts.omega[0]), float(ts.omega[-1])}, reverse=True)
    linear = {f"{to_rpm(w):.0f}_rpm": linear_verdict(loop, w, theta_of(w)) for w in speeds}
    summary = summarise(ts, scenario, loop, z_end, linear=linear)
    lin0 = linear[f"{to_rpm(speeds[0]):.0f}_rpm"]
    if scenario.kind == "fullspeed" and lin0["oscillatory_max_real_part_per_s"] > 0:
        sat_tilt = np.flatnonzero(np.any((ts["sat_voltage"][:, :2] > 0) & (ts.t[:, None] > scenario.fade_in_s + 0.1),
                                         axis=1))
        t_to = float(ts.t[sat_tilt[0]]) if sat_tilt.size else float(ts.t[-1])
        t_from = scenario.fade_in_s + 0.1
        if t_to - t_from > 0.2:
            fit = growth_fit(ts, complex(*lin0["root"]), t_from, t_to)
            fit["linear_model_per_s"] = lin0["oscillatory_max_real_part_per_s"]
            fit["linear_model_frequency_hz"] = lin0["frequency_hz"]
            summary["growth"] = fit
        summary["tilt_first_voltage_saturation_s"] = t_to if sat_tilt.size else None
    return SimulationResult(scenario, model, controller, schedule_path, ts, summary)
