"""The reference (accurate) mode: the nonlinear plant integrated over each sample interval by an adaptive
integrator, CasADi's CVODES (or, for the benchmark, ``scipy.integrate.solve_ivp``), with the same discrete
controller, held DAC output, runout and imbalance at the spin phase and the catcher contact in the right-hand
side. It uses ``Plant.function`` itself - the clips of Eq. (16)-(17) as written - and no modal form, so it is
independent of the fast scheme's discretisation.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from shfes_opt.components.catcher import contact_force
from shfes_opt.sim.loop import (
    RECORD,
    SampledLoop,
    _imbalance_map,
    _runout_map,
    exo_state,
)
from shfes_opt.sim.run import RunInputs, TimeSeries


def _rhs(loop: SampledLoop):
    """Symbolic right-hand side x' = f(x, t; v, phase0, omega) with t the time since the sample [s]."""
    plant = loop.plant
    n = plant.layout.n
    x, t = ca.SX.sym("x", n), ca.SX.sym("t")
    v, phase0, omega = ca.SX.sym("v", 5), ca.SX.sym("phase0"), ca.SX.sym("omega")
    amp = ca.SX.sym("envelope")                  # held over the sample, as in the fast scheme
    phase = phase0 + omega * t
    w = amp * ca.vertcat(*[f(h * phase) for h in loop.harmonics for f in (ca.cos, ca.sin)])
    runout = ca.mtimes(ca.DM(_runout_map(plant, loop.harmonics, loop.settings.runout_scale)), w)
    f_unit = _imbalance_map(plant, loop.harmonics, 1.0, loop.settings.imbalance_scale)
    f_imb = omega ** 2 * ca.mtimes(ca.DM(f_unit), w)
    q, qd = x[plant.layout["rotor_q"]], x[plant.layout["rotor_v"]]
    f_c = contact_force(loop.catcher, plant.model.rotor.mass_kg, q, qd) if loop.settings.contact else ca.SX.zeros(5)
    res = plant.function(x=x, v_cmd=v, runout=runout, f_imbalance=f_imb + f_c, omega=omega)
    return x, t, ca.vertcat(v, phase0, omega, amp), res["xdot"], runout, f_c


def reference_run(loop: SampledLoop, inputs: RunInputs, method: str = "cvodes", rtol: float = 1e-10,
                  atol: float = 1e-14) -> TimeSeries:
    """Run ``inputs`` (constant speed) with an adaptive integrator over every sample interval.

    Parameters
    ----------
    method
        ``"cvodes"`` (CasADi, BDF with its exact Jacobian) or a ``scipy.integrate.solve_ivp`` method
        (``"Radau"``, ``"BDF"``, ``"LSODA"``, ``"RK45"``, ...; implicit ones get CasADi's Jacobian).
    rtol, atol
        Tolerances [-, state units].
    """
    plant = loop.plant
    ts = loop.ts
    n_total = int(round(inputs.duration_s / ts))
    t_all = np.arange(n_total) * ts
    omega_all = np.broadcast_to(np.asarray(inputs.omega(t_all), float), t_all.shape)
    if np.ptp(omega_all) > 0:
        raise ValueError("reference_run: constant speed only")
    omega = float(omega_all[0])
    phase_all = np.broadcast_to(np.asarray(inputs.phase(t_all), float), t_all.shape)
    ut_all = np.asarray(inputs.u_target(t_all), float).reshape(n_total, 5)
    env_all = np.ones(n_total) if inputs.envelope is None else np.broadcast_to(inputs.envelope(t_all), t_all.shape)
    en_all = np.ones(n_total) if inputs.enable is None else np.broadcast_to(inputs.enable(t_all), t_all.shape)
    x, t, p, xdot, runout, f_c = _rhs(loop)
    if method == "cvodes":
        step = ca.integrator("step", "cvodes", {"x": x, "t": t, "p": p, "ode": xdot}, 0.0, ts,
                             {"abstol": atol, "reltol": rtol, "max_num_steps": 100000})
    else:
        f_num = ca.Function("f", [t, x, p], [xdot])
        j_num = ca.Function("j", [t, x, p], [ca.jacobian(xdot, x)])

        def step(x0, p):
            pv = np.asarray(p, float)
            kw = {"jac": lambda tt, xx: np.asarray(j_num(tt, xx, pv))} if method in ("Radau", "BDF", "LSODA") else {}
            sol = solve_ivp(lambda tt, xx: np.asarray(f_num(tt, xx, pv)).ravel(), (0.0, ts), np.asarray(x0).ravel(),
                            method=method, rtol=rtol, atol=atol, **kw)
            return {"xf": sol.y[:, -1]}
    outs = ca.Function("outs", [x, t, p], [runout, f_c])
    xs = ca.SX.sym("xs", plant.layout.n)
    vs, rs = ca.SX.sym("v", 5), ca.SX.sym("r", 5)
    pf = plant.function(x=xs, v_cmd=vs, runout=rs, f_imbalance=ca.SX.zeros(5), omega=omega)
    probe = ca.Function("probe", [xs, vs, rs], [pf["u_sensor"], pf["q_rotor"], pf["q_bearing"], pf["i_coil"],
                                                pf["v_amp"]])
    ch = loop.channels
    vlim = np.array([c.voltage_limit_v for c in ch])
    ilim = np.array([c.current_limit_a for c in ch])
    gain = np.array([c.command_gain_a_per_v for c in ch])
    theta = loop.controller.pack() if inputs.theta is None else inputs.theta(omega)
    xk = np.asarray(inputs.x0, float).copy()
    u0 = loop.out.sensor @ np.asarray(inputs.x0, float)
    xc = en_all[0] * loop.discrete.steady_state(loop.scale * (u0 - ut_all[0]), omega, theta)
    rec = np.zeros((n_total, 5 * len(RECORD)))
    start = time.perf_counter()
    for k in range(n_total):
        pk0 = np.concatenate([np.zeros(5), [phase_all[k], omega, env_all[k]]])
        r_k, fc_k = (np.asarray(o, float).ravel() for o in outs(xk, 0.0, pk0))
        u, q, qb, i_c, _ = (np.asarray(o, float).ravel() for o in probe(xk, np.zeros(5), r_k))
        e = loop.scale * (u - ut_all[k])
        xc_next, v_out = loop.discrete.step(xc, e, omega, theta)
        v_out = en_all[k] * np.asarray(v_out, float).ravel()
        v_amp = np.asarray(probe(xk, v_out, r_k)[4], float).ravel()
        rec[k] = np.concatenate([q, qb, i_c, v_amp, v_out, fc_k, np.abs(v_amp) >= vlim * (1 - 1e-9),
                                 np.abs(gain * v_out) > ilim])
        pk = np.concatenate([v_out, [phase_all[k], omega, env_all[k]]])
        xk = np.asarray(step(x0=xk, p=pk)["xf"] if method == "cvodes" else step(xk, pk)["xf"], float).ravel()
        xc = np.asarray(xc_next, float).ravel()
    wall = time.perf_counter() - start
    data = {name: rec[:, 5 * j:5 * j + 5] for j, name in enumerate(RECORD)}
    return TimeSeries(t=t_all, omega=np.full(n_total, omega), u_target=ut_all, enable=np.asarray(en_all),
                      data=data, wall_s=wall, meta={"final_state": xk, "method": method, "rtol": rtol, "atol": atol})


__all__ = ["reference_run", "exo_state"]
