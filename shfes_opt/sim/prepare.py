"""A scenario's run set up from its files: the sampled loop, the speed profile, the target, the initial state
and the gains (a controller's, or a schedule's as the speed changes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from shfes_opt.control.controller import Controller
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import InputError
from shfes_opt.sim.loop import LoopSettings, SampledLoop
from shfes_opt.sim.run import RunInputs, rest_state
from shfes_opt.sim.scenario import Scenario
from shfes_opt.system.plant import build_plant
from shfes_opt.units import to_rpm


def smooth_step(t: np.ndarray, start: float, length: float) -> np.ndarray:
    """0 before ``start``, a raised cosine to 1 over ``length`` [s], 1 after."""
    if length <= 0:
        return (np.asarray(t) >= start).astype(float)
    s = np.clip((np.asarray(t, float) - start) / length, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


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
            ) -> tuple[SampledLoop, RunInputs, Scenario]:
    """The loop, the run's inputs and the scenario as run (``duration_s`` overrides the file's)."""
    if duration_s is not None:
        scenario = replace(scenario, duration_s=float(duration_s))
    if model.catcher is None:
        raise ValueError(f"{model.path}: the model has no [catcher] table (the simulation needs the catcher bearing)")
    sn = model.sensor
    if sn.latency_s != 0.0 or sn.speed_estimate_factor != 1.0:
        raise ValueError(f"{model.path}: sensor.latency_s = {sn.latency_s!r}, sensor.speed_estimate_factor = "
                         f"{sn.speed_estimate_factor!r}: the simulator runs the controller's own delay (whole samples) "
                         "and its notches at the true speed; it takes 0 and 1 (the linear analysis takes any)")
    clearance = model.catcher.radial_clearance_m
    if abs(scenario.initial_radial_m) >= clearance:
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
        return loop, inputs, scenario
    x0 = np.zeros(plant.layout.n)
    x0[plant.layout["rotor_q"].start] = scenario.initial_tilt_rad
    x0[plant.layout["rotor_q"].start + 2] = scenario.initial_radial_m
    x0 = settled_sensors(plant, x0)
    zero_target = lambda t: np.zeros((np.size(t), 5))  # noqa: E731
    if scenario.kind == "fullspeed":
        inputs = RunInputs(scenario.duration_s, lambda t: np.full_like(t, w0), lambda t: w0 * np.asarray(t),
                           zero_target, x0, theta=theta, envelope=envelope)
        return loop, inputs, scenario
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
    return loop, inputs, scenario
