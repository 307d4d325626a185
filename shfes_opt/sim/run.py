"""Running the sampled loop: speed profile, targets, gain schedule, initial states, time series.

The run advances ``unroll`` samples per compiled call. On a speed ramp the plant's discretisation is rebuilt
at reference speeds ``segment_rpm`` apart (the state carried over through the physical coordinates), the
exosystem is reset to the exact phase every sample, and the gyroscopic and imbalance terms are corrected for
the speed's distance from the reference (:mod:`shfes_opt.sim.loop`); the tuning vector follows the schedule
chunk by chunk.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import casadi as ca
import numpy as np
from tqdm import tqdm

from shfes_opt.components.catcher import CatcherParams
from shfes_opt.sim.loop import PARAMETERS, RECORD, SampledLoop, exo_state
from shfes_opt.system.plant import Plant
from shfes_opt.units import RPM


@dataclass
class TimeSeries:
    """Per-sample record of a run (full rate), SI units; arrays of shape (N,) or (N, 5)."""

    t: np.ndarray
    omega: np.ndarray
    u_target: np.ndarray
    enable: np.ndarray
    data: dict
    wall_s: float
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]


@dataclass
class RunInputs:
    """What a scenario prescribes, per sample.

    ``envelope`` (0..1 at time t, or None: 1) scales the runout and imbalance (a fade-in).

    Parameters
    ----------
    duration_s
        Simulated time [s].
    omega
        Spin speed at time t [rad/s] (vectorised callable).
    phase
        Spin angle at time t [rad] (the integral of ``omega``).
    u_target
        Sensor target u_T at time t [V], shape (N, 5).
    x0
        Initial plant state (SI, the plant's layout).
    theta
        Tuning vector at a speed [rad/s] (a gain schedule), or None: the controller's own.
    enable
        Controller on (1) or off (0, commands zero) at time t, or None: always on.
    """

    duration_s: float
    omega: Callable[[np.ndarray], np.ndarray]
    phase: Callable[[np.ndarray], np.ndarray]
    u_target: Callable[[np.ndarray], np.ndarray]
    x0: np.ndarray
    theta: Callable[[float], np.ndarray] | None = None
    enable: Callable[[np.ndarray], np.ndarray] | None = None
    segment_rpm: float = 50.0
    envelope: Callable[[np.ndarray], np.ndarray] | None = None


@dataclass
class SampledInputs:
    """A run's inputs on the sample grid (whole chunks): time [s], speed [rad/s], exosystem state, exosystem
    reset flag, sensor target [V] and controller enable, one row per sample; ``varying`` when the speed moves."""

    t: np.ndarray
    omega: np.ndarray
    varying: bool
    w: np.ndarray
    reset: np.ndarray
    u_target: np.ndarray
    enable: np.ndarray


def run(loop: SampledLoop, inputs: RunInputs, progress: bool = False) -> TimeSeries:
    """Simulate ``inputs.duration_s`` seconds of the sampled loop (the exact-modal scheme)."""
    ts = loop.ts
    n_total = int(round(inputs.duration_s / ts))
    chunk = loop.settings.unroll
    n_chunks = -(-n_total // chunk)
    s = sample_inputs(loop, inputs, np.arange(n_chunks * chunk) * ts)
    theta_own = loop.controller.pack()
    xc = bumpless_start(loop, inputs, s, theta_own)
    w_ref = _reference_speed(s, 0, chunk, inputs.segment_rpm)
    z = np.ascontiguousarray(loop.to_modal(w_ref, inputs.x0, s.w[0]))
    xc = np.ascontiguousarray(xc, dtype=float)
    f = loop.chunk_function(chunk)              # built (and compiled) before the clock starts
    # Evaluation into numpy memory (CasADi's buffer interface): no conversion to and from DM per call. Matrices
    # are column-major in CasADi, so a (samples, k) C-ordered block is the (k, samples) input as it stands.
    buf, evaluate = f.buffer()
    z_out, xc_out = np.empty_like(z), np.empty_like(xc)
    rec = np.empty((n_chunks * chunk, 5 * len(RECORD)))
    per_sample = {"omega": np.ascontiguousarray(s.omega), "w": np.ascontiguousarray(s.w),
                  "u_target": np.ascontiguousarray(s.u_target), "theta": _theta_per_sample(inputs, s.omega, theta_own),
                  "enable": np.ascontiguousarray(s.enable, dtype=float), "reset": np.ascontiguousarray(s.reset)}
    keep = []                                   # the parameter arrays must outlive the evaluations
    _bind_segment(loop, f, buf, w_ref, keep)
    buf.set_arg(f.index_in("z"), memoryview(z))
    buf.set_arg(f.index_in("xd"), memoryview(xc))
    buf.set_res(f.index_out("z_next"), memoryview(z_out))
    buf.set_res(f.index_out("xd_next"), memoryview(xc_out))
    i_record = f.index_out("record")
    bar = None
    if progress:
        bar = tqdm(total=n_total, unit="sample", desc="simulating", leave=False)
    start = time.perf_counter()
    for c in range(n_chunks):
        k0 = c * chunk
        w_new = _reference_speed(s, k0, chunk, inputs.segment_rpm)
        if w_new != w_ref:
            x = loop.segment(w_ref).step.from_modal @ z
            z[:] = loop.segment(w_new).step.to_modal @ x
            w_ref = w_new
            _bind_segment(loop, f, buf, w_ref, keep)
        sl = slice(k0, k0 + chunk)
        for name, arr in per_sample.items():
            buf.set_arg(f.index_in(name), memoryview(arr[sl]))
        buf.set_res(i_record, memoryview(rec[sl]))
        evaluate()
        z[:] = z_out
        xc[:] = xc_out
        if bar is not None:
            bar.update(min(chunk, n_total - k0))
        if not np.all(np.isfinite(z)):
            raise FloatingPointError(f"the simulation diverged (non-finite state) at t = {s.t[k0]:.4f} s")
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    return _series(s, rec[:n_total], wall, z, w_ref)


class ExternalController(Protocol):
    """A digital controller that runs outside the compiled step (the exported C: :class:`~shfes_opt.export.
    compiled.CompiledController`): its state ``xc`` and set point ``u_target`` as arrays, ``reset(xc, u_target)``,
    and ``step(u_volts, omega) -> dac_volts`` (the DAC commands to hold over this sample, after its delay and
    clip)."""

    u_target: np.ndarray

    def reset(self, xc: np.ndarray | None = None, u_target: np.ndarray | None = None) -> None: ...

    def step(self, u_volts: np.ndarray, omega_rad_per_s: float) -> np.ndarray: ...


def run_external(loop: SampledLoop, inputs: RunInputs, controller: ExternalController) -> TimeSeries:
    """:func:`run` with the digital controller outside the compiled step, sample by sample: the plant's
    ``sense``, ``controller.step`` on the five sensor voltages and the speed, the plant's ``actuate`` with its
    DAC commands (:meth:`SampledLoop.plant_functions`: the same expressions as :func:`run`'s step, evaluated by
    CasADi one sample a call). The controller starts from :func:`run`'s bumpless state and follows the run's
    set point; a schedule's tuning vector is the controller's own business (the exported C computes it from the
    speed). Tens of microseconds a sample in Python: for checks, not for long runs."""
    ts = loop.ts
    n_total = int(round(inputs.duration_s / ts))
    chunk = loop.settings.unroll
    s = sample_inputs(loop, inputs, np.arange(-(-n_total // chunk) * chunk) * ts)
    xd = bumpless_start(loop, inputs, s, loop.controller.pack())
    n_c = loop.discrete.layout.n
    controller.reset(xd[:n_c], s.u_target[0])
    w_ref = _reference_speed(s, 0, chunk, inputs.segment_rpm)
    sense, actuate = loop.plant_functions()
    # both evaluated into numpy memory (CasADi's buffer interface, as run() does), the segment's numbers bound once
    (b_s, sense_eval), (b_a, actuate_eval) = sense.buffer(), actuate.buffer()
    z, z0, y = np.ascontiguousarray(loop.to_modal(w_ref, inputs.x0, s.w[0])), np.empty(loop.n), np.empty(15)
    i_coil, i_next, omega, reset = np.array(xd[n_c:]), np.empty(5), np.zeros(1), np.zeros(1)
    dac, w_k, r = np.zeros(5), np.zeros(loop.n_exo), np.empty(5 * len(RECORD))
    for name, arr in (("z", z), ("w", w_k), ("reset", reset)):
        b_s.set_arg(sense.index_in(name), memoryview(arr))
    b_s.set_res(0, memoryview(z0))
    b_s.set_res(1, memoryview(y))
    for name, arr in (("z0", z0), ("y", y), ("i_coil", i_coil), ("v_dac", dac), ("omega", omega), ("w", w_k)):
        b_a.set_arg(actuate.index_in(name), memoryview(arr))
    for k, arr in enumerate((z, i_next, r)):
        b_a.set_res(k, memoryview(arr))
    keep: list = []
    _bind_segment(loop, sense, b_s, w_ref, keep)
    keep_a: list = []
    _bind_segment(loop, actuate, b_a, w_ref, keep_a)
    rec = np.empty((n_total, 5 * len(RECORD)))
    start = time.perf_counter()
    for k in range(n_total):
        if k % chunk == 0:
            w_new = _reference_speed(s, k, chunk, inputs.segment_rpm)
            if w_new != w_ref:
                z[:] = loop.segment(w_new).step.to_modal @ (loop.segment(w_ref).step.from_modal @ z)
                w_ref = w_new
                _bind_segment(loop, sense, b_s, w_ref, keep)
                _bind_segment(loop, actuate, b_a, w_ref, keep_a)
        w_k[:], reset[0], omega[0] = s.w[k], s.reset[k], s.omega[k]
        sense_eval()
        controller.u_target[:] = s.u_target[k]
        dac[:] = s.enable[k] * controller.step(y[:5], float(s.omega[k]))
        actuate_eval()
        i_coil[:] = i_next
        rec[k] = r
        if not np.all(np.isfinite(z)):
            raise FloatingPointError(f"the simulation diverged (non-finite state) at t = {s.t[k]:.4f} s")
    return _series(s, rec, time.perf_counter() - start, z, w_ref)


def _series(s: SampledInputs, rec: np.ndarray, wall_s: float, z: np.ndarray, w_ref: float) -> TimeSeries:
    """A run's time series from its records (one row a sample, :data:`RECORD`'s five values each)."""
    n = rec.shape[0]
    data = {name: rec[:, 5 * k:5 * k + 5] for k, name in enumerate(RECORD)}
    return TimeSeries(t=s.t[:n], omega=s.omega[:n], u_target=s.u_target[:n], enable=np.asarray(s.enable[:n]),
                      data=data, wall_s=wall_s, meta={"final_modal_state": z, "final_reference_speed": w_ref})


def sample_inputs(loop: SampledLoop, inputs: RunInputs, t_all: np.ndarray) -> SampledInputs:
    """The scenario's speed, exosystem state (faded in by the envelope), target and enable at ``t_all``."""
    omega_all = np.broadcast_to(np.asarray(inputs.omega(t_all), float), t_all.shape).copy()
    varying = bool(np.ptp(omega_all) > 0)
    phase_all = np.broadcast_to(np.asarray(inputs.phase(t_all), float), t_all.shape)
    w_all = exo_state(loop.harmonics, phase_all)
    reset_all = np.full(t_all.shape, 1.0 if varying else 0.0)
    if inputs.envelope is not None:
        env = np.broadcast_to(np.asarray(inputs.envelope(t_all), float), t_all.shape)
        w_all = w_all * env[:, None]
        faded = np.flatnonzero(env < 1)
        if faded.size:
            reset_all[:faded[-1] + 2] = 1.0          # through the first sample at full amplitude
    ut_all = np.asarray(inputs.u_target(t_all), float).reshape(t_all.size, 5)
    en_all = (np.ones_like(t_all) if inputs.enable is None
              else np.broadcast_to(np.asarray(inputs.enable(t_all), float), t_all.shape))
    return SampledInputs(t=t_all, omega=omega_all, varying=varying, w=w_all, reset=reset_all, u_target=ut_all,
                         enable=en_all)


def bumpless_start(loop: SampledLoop, inputs: RunInputs, s: SampledInputs, theta_own: np.ndarray) -> np.ndarray:
    """The initial controller state: as if it had seen the initial error for a long time (zero when the
    controller starts disabled), followed by the plant's initial coil currents, which ride with the controller
    state so the compiled step tracks them exactly (sim/coil.py)."""
    th0 = theta_own if inputs.theta is None else inputs.theta(float(s.omega[0]))
    u0 = loop.out.sensor @ np.asarray(inputs.x0, float)
    xc = s.enable[0] * loop.discrete.steady_state(loop.scale * (u0 - s.u_target[0]), float(s.omega[0]), th0)
    return np.concatenate([xc, np.asarray(inputs.x0, float)[loop.plant.layout["coil_current"]]])


def _reference_speed(s: SampledInputs, k0: int, chunk: int, segment_rpm: float) -> float:
    """Reference speed [rad/s] of the plant's discretisation for the chunk starting at sample ``k0``: the
    chunk's mean speed rounded to a multiple of ``segment_rpm`` on a ramp, else the constant speed."""
    if not s.varying:
        return float(s.omega[0])
    mid = s.omega[k0:k0 + chunk].mean()
    step = segment_rpm * RPM
    return float(np.round(mid / step) * step)


def _theta_per_sample(inputs: RunInputs, omega_all: np.ndarray, theta_own: np.ndarray) -> np.ndarray:
    """The tuning vector per sample (C-contiguous, one row per sample, so column-major for CasADi): a
    schedule's gains move with the speed sample by sample, not in steps at chunk boundaries (a step kicks the
    filters' states)."""
    if inputs.theta is None:
        th_all = np.tile(np.asarray(theta_own, float), (omega_all.size, 1))
    else:
        # the schedule on a 0.5 rpm grid, linear between grid points (the schedule is itself piecewise smooth
        # in speed; the difference is of order 1e-8 of a parameter)
        grid = np.arange(omega_all.min(), omega_all.max() + 0.5 * RPM, 0.5 * RPM)
        table = np.array([inputs.theta(float(w)) for w in grid])
        th_all = np.column_stack([np.interp(omega_all, grid, table[:, j]) for j in range(table.shape[1])])
    return np.ascontiguousarray(th_all)


def _bind_segment(loop: SampledLoop, f: ca.Function, buf, w: float, keep: list) -> None:
    """Point the chunk function ``f``'s parameter inputs (:data:`PARAMETERS`, by name) at the discretisation
    for reference speed ``w`` [rad/s]; ``keep`` holds the arrays, which must outlive the evaluations."""
    keep.clear()
    for name, p in zip(PARAMETERS, loop.segment_parameters(loop.segment(w)), strict=True):
        arr = (np.asarray(p.nonzeros(), float) if isinstance(p, ca.DM)
               else np.asarray(p, float).reshape(-1, order="F").copy())
        keep.append(arr)
        buf.set_arg(f.index_in(name), memoryview(arr))


def rest_state(plant: Plant, catcher: CatcherParams) -> np.ndarray:
    """The plant resting level on the catcher's axial ring, coils unpowered: the static solution of the linear
    plant at standstill with the ring in full contact (F = -k (z + c_a), no tilt, no radial contact)."""
    lin = plant.linearize(0.0)
    n = plant.layout.n
    iz = plant.layout["rotor_q"].start + 4
    k = catcher.axial_stiffness_n_per_m
    a = lin.A.copy()
    a[:, iz] -= k * lin.B_f[:, 4]
    rhs = k * catcher.axial_clearance_m * lin.B_f[:, 4]
    return np.linalg.solve(a, rhs).reshape(n)
