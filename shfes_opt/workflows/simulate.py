"""Simulate a scenario: the sampled-data closed loop (the digital controller exactly as it runs) on the nonlinear
plant (amplifier saturation, catcher contact), summarised and checked against the linear loop's verdict
(``shfes-simulate``'s folder)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import DATA
from shfes_opt.inputs.model import ModelParams
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.sim.loop import LoopSettings
from shfes_opt.sim.prepare import prepare
from shfes_opt.sim.reference import reference_run
from shfes_opt.sim.result import SimulationResult
from shfes_opt.sim.run import run
from shfes_opt.sim.scenario import Scenario, load_scenario
from shfes_opt.sim.summary import growth_fit, linear_verdict, summarise
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.units import to_rpm
from shfes_opt.workflows.common import (
    PathLike,
    as_controller,
    as_model,
    as_schedule,
    claimed_model_file,
)

#: Integration methods: ``modal`` the exact modal step with the amplifier clip solved exactly per coil (the
#: default), ``cvodes`` CasADi's CVODES over every sample (constant speed only; slow, the reference).
METHODS = ("modal", "cvodes")


def scenario_file(name: PathLike) -> Path:
    """A scenario file: ``name`` as a path, or the shipped ``tuning/NAME.toml`` for a bare name (``liftup``,
    ``fullspeed``, ``ramp``) that is not a file here."""
    p = Path(name)
    shipped = DATA / "tuning" / f"{name}.toml"
    if not p.suffix and not p.exists() and shipped.is_file():
        return shipped
    return p


@single_blas_thread()
def simulate(scenario: Scenario | PathLike, *, controller: Controller | PathLike | None = None,
             schedule: GainSchedule | PathLike | None = None, model: ModelParams | PathLike | None = None,
             duration_s: float | None = None, method: str = "modal", substeps: int = 1, rtol: float = 1e-8,
             jit: bool = True, progress: bool = False) -> SimulationResult:
    """Run a scenario and summarise it.

    Parameters
    ----------
    scenario : Scenario or path
        A scenario, a scenario file, or the name of a shipped one (``liftup``, ``fullspeed``, ``ramp``).
    controller : Controller or path, optional
        The controller (default: the scenario's).
    schedule : GainSchedule or path, optional
        A gain schedule, its gains following the speed, instead of a controller (default: the scenario's
        ``schedule`` when it names one and no controller is given).
    model : ModelParams or path, optional
        The plant (default: the model the controller's or schedule's claims name, else the shipped default).
    duration_s : float, optional
        Simulated time [s] (default: the scenario's).
    method : {"modal", "cvodes"}
        Integration (:data:`METHODS`).
    substeps : int
        Plant steps per sample (modal method).
    rtol : float
        CVODES relative tolerance (its absolute tolerance is ``1e-6 rtol``).
    jit : bool
        Compile the sample step (needs a C compiler; slower without).
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    SimulationResult
        The summary carries the linear loop's verdict at the start and end speeds and, for an unstable
        full-speed loop, the growth rate fitted to the run; ``save(folder, decimate=5)`` writes the folder.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
    if duration_s is not None and not (math.isfinite(duration_s) and 0 < duration_s <= 600):
        raise ValueError(f"duration_s = {duration_s!r}: must be in (0, 600] s")
    if not 1 <= substeps <= 64:
        raise ValueError(f"substeps = {substeps}: must be in 1..64")
    if not (math.isfinite(rtol) and 1e-14 <= rtol <= 1e-2):
        raise ValueError(f"rtol = {rtol!r}: must be in [1e-14, 1e-2]")
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario_file(scenario))
    if controller is not None and schedule is not None:
        raise ValueError("give a controller or a schedule, not both")
    sched, schedule_path = None, ""
    if schedule is None and controller is None and scen.schedule:
        schedule = scen.resolve(scen.schedule)
    if schedule is not None:
        sched = as_schedule(schedule)
        schedule_path = "" if isinstance(schedule, GainSchedule) else str(schedule)
        ctrl = sched.structure
    else:
        ctrl = as_controller(controller if controller is not None else scen.resolve(scen.controller))
    owner = sched or ctrl
    mdl = as_model(claimed_model_file(model, owner.claims, schedule_path or ctrl.path))
    settings = LoopSettings(substeps=substeps, jit=jit)
    if method == "cvodes" and scen.kind == "ramp":
        raise ValueError(f"method cvodes: {scen.path} is a speed ramp; the reference runs constant speeds")
    loop, inputs, scen = prepare(scen, mdl, ctrl, sched, duration_s, settings)
    ts = (run(loop, inputs, progress=progress) if method == "modal"
          else reference_run(loop, inputs, rtol=rtol, atol=rtol * 1e-6))
    theta_of = (lambda w: sched.theta(to_rpm(w))) if sched is not None else (lambda w: None)
    speeds = sorted({float(ts.omega[0]), float(ts.omega[-1])}, reverse=True)
    linear = {f"{to_rpm(w):.0f}_rpm": linear_verdict(loop, w, theta_of(w)) for w in speeds}
    report = summarise(ts, scen, loop, linear=linear)
    lin0 = linear[f"{to_rpm(speeds[0]):.0f}_rpm"]
    if scen.kind == "fullspeed" and lin0["oscillatory_max_real_part_per_s"] > 0:
        report.update(_growth(ts, scen, lin0))
    report["method"] = {"name": method, "substeps": substeps, "rtol": rtol if method == "cvodes" else None}
    return SimulationResult(scen, mdl, ctrl, schedule_path, ts, report, sched)


def _growth(ts, scen: Scenario, lin0: dict) -> dict:
    """An unstable full-speed loop: the growth rate of its tilt mode fitted to the run up to the first tilt
    voltage saturation (beside the linear model's), and when that saturation came."""
    sat_tilt = np.flatnonzero(np.any((ts["sat_voltage"][:, :2] > 0) & (ts.t[:, None] > scen.fade_in_s + 0.1), axis=1))
    t_to = float(ts.t[sat_tilt[0]]) if sat_tilt.size else float(ts.t[-1])
    t_from = scen.fade_in_s + 0.1
    out = {}
    if t_to - t_from > 0.2:
        fit = growth_fit(ts, complex(*lin0["root"]), t_from, t_to)
        fit["linear_model_per_s"] = lin0["oscillatory_max_real_part_per_s"]
        fit["linear_model_frequency_hz"] = lin0["frequency_hz"]
        out["growth"] = fit
    out["tilt_first_voltage_saturation_s"] = t_to if sat_tilt.size else None
    return out


__all__ = ["METHODS", "SimulationResult", "scenario_file", "simulate"]
