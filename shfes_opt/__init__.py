"""shfes-opt: modelling and MIMO control design of a magnetically levitated, shaftless energy-storage flywheel.

The plant is the 100 kWh SHFES of Li, Palazzolo et al., ASME J. Dyn. Sys. Meas. Control 140 (2018),
"Multi-Input-Multi-Output Control of a Utility-Scale, Shaftless Energy Storage Flywheel With a
Five-Degrees-of-Freedom Combination Magnetic Bearing". Units are SI inside; rpm only at the edges.

The public API (each workflow returns a frozen result object with ``summary()``, ``save(folder)`` and
``plot()``; the commands ``shfes-*`` are shells over these)::

    import shfes_opt as s
    r = s.tune(speed_rpm=5000)            # TuneResult
    r.save("results/tune-5000")           # the folder `shfes-tune --speed 5000` writes
    s.check(r.controller, 4750, 5250)     # CheckReport
    s.analyze(r.controller, 5000)         # ClosedLoopResult (no controller: the plant alone, OpenLoopReport)
    s.sweep(r.controller, range(0, 5001, 50))
    s.schedule(2500, 5000)                # ScheduleResult
    s.simulate("fullspeed", controller=r.controller)   # SimulationResult
    s.monte_carlo(r.controller, draws=50)  # MonteCarloResult over tuning/uncertainty.toml's box
    s.worst_case(r.controller)            # WorstCaseResult: the worst plant found for every goal (lower bounds)
    s.robust_tune(spec="tuning/full-speed-robust.toml")   # RobustTuneResult: tune, search, add, tune again
    s.robust_schedule(spec="tuning/schedule-robust.toml")  # RobustScheduleResult: the same, every design point

Layers, bottom up: :mod:`.units`, :mod:`.inputs` (parameter files, the model, the shipped data),
:mod:`.output` (result files), :mod:`.numerics` (plant-agnostic linear tools), :mod:`.components` and
:mod:`.control` (the plant's parts and the controller's blocks), :mod:`.system` (the plant and the closed loop
as CasADi functions), :mod:`.analysis` (the loop's metrics and the check), :mod:`.tuning` (specs, the NLP,
schedules), :mod:`.sim` (the sampled-data simulator), :mod:`.workflows` (the functions below), :mod:`.cli`.
"""

from shfes_opt.control.controller import Controller, load_controller
from shfes_opt.inputs.data import DATA, DEFAULT_MODEL, DEFAULT_SPEC, SCHEDULE_SPEC
from shfes_opt.inputs.model import ModelParams, load_model
from shfes_opt.inputs.params import InputError
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.system.openloop import OpenLoopReport
from shfes_opt.tuning.schedule import GainSchedule, load_schedule
from shfes_opt.tuning.spec import TuningSpec, load_spec
from shfes_opt.workflows.analyze import ClosedLoopResult, SweepResult, analyze, sweep
from shfes_opt.workflows.check import CheckReport, check
from shfes_opt.workflows.robust import MonteCarloResult, monte_carlo
from shfes_opt.workflows.robust_schedule import RobustScheduleResult, robust_schedule
from shfes_opt.workflows.robust_tune import RobustTuneResult, robust_tune
from shfes_opt.workflows.schedule import ScheduleResult, schedule
from shfes_opt.workflows.simulate import SimulationResult, simulate
from shfes_opt.workflows.tune import NotMet, TuneResult, tune
from shfes_opt.workflows.worstcase import WorstCaseResult, largest_box, worst_case

__version__ = "0.1.0"

__all__ = [
    "CheckReport", "ClosedLoopResult", "Controller", "DATA", "DEFAULT_MODEL", "DEFAULT_SPEC", "GainSchedule",
    "InputError", "ModelParams", "MonteCarloResult", "NotMet", "OpenLoopReport", "RobustScheduleResult",
    "RobustTuneResult", "SCHEDULE_SPEC",
    "ScheduleResult", "SimulationResult", "SweepResult", "TuneResult", "TuningSpec", "WorstCaseResult", "analyze",
    "check", "largest_box", "load_controller", "load_model", "load_scenario", "load_schedule", "load_spec",
    "monte_carlo", "robust_schedule", "robust_tune", "schedule", "simulate", "sweep", "tune", "worst_case",
]
