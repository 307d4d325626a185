"""``shfes-simulate``: the sampled-data closed loop on the nonlinear plant, one scenario.

    shfes-simulate SCENARIO [--controller FILE | --schedule FILE] [--duration S] --out DIR

SCENARIO is a scenario file or the name of one under ``tuning/`` (``liftup``, ``fullspeed``, ``ramp``). Writes
``DIR/summary.json`` (stable, levitated, per channel amplifier_voltage_pkpk_v, current_peak_a and
saturated_fraction, vibration peaks over the last revolutions, stator_sag_mm, contact_s, wall_s,
realtime_factor, the linear loop's verdict and, for an unstable loop, the growth rate fitted to the run), the
time series (``timeseries.npz``, decimated; ``--csv`` adds ``timeseries.csv``), figures like the paper's
Figs. 9-22, the scenario, the controller or schedule and the resolved model. The folder is written whole.

Integration (``--method``): ``modal`` (default) the exact modal step of the plant's linear part with the
amplifier saturation solved exactly per coil and the contact held over each step (``--substeps`` refines it);
``cvodes`` the full nonlinear plant integrated by CasADi's CVODES over each sample (``--rtol``), slow, the
reference. A summary line goes to stdout; a progress bar to stderr (``--quiet`` silences it).

Exit status: 0 written; 2 bad input (one line naming the file, key and value); 3 the run diverged.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shfes_opt.cli import model_file
from shfes_opt.output.files import locked_out_folder
from shfes_opt.inputs.data import DATA, DEFAULT_MODEL, record_name

TUNING = DATA / "tuning"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shfes-simulate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario file, or liftup | fullspeed | ramp (tuning/NAME.toml)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--controller", help="controller file (default: the scenario's)")
    g.add_argument("--schedule", help="gain schedule (schedule.json): gains interpolated at the speed")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--out", required=True, metavar="DIR", help="result folder")
    p.add_argument("--model", help="plant description (default: the model the controller's or schedule's [claims] "
                                    f"name, else {record_name(DEFAULT_MODEL)})")
    p.add_argument("--method", choices=("modal", "cvodes"), default="modal", help="integration [default: modal]")
    p.add_argument("--substeps", type=int, default=1, help="plant steps per sample, modal method [default: 1]")
    p.add_argument("--rtol", type=float, default=1e-8, help="CVODES relative tolerance [default: 1e-8]")
    p.add_argument("--decimate", type=int, default=5, help="keep every N-th sample in the files [default: 5]")
    p.add_argument("--csv", action="store_true", help="also write timeseries.csv")
    p.add_argument("--no-jit", action="store_true", help="do not compile the step (slower; no C compiler needed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _scenario_path(name: str) -> Path:
    p = Path(name)
    if not p.suffix and not p.exists() and (TUNING / f"{name}.toml").is_file():
        return TUNING / f"{name}.toml"
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-simulate``; returns the exit status."""
    args = _parser().parse_args(argv)
    from shfes_opt.inputs.params import InputError
    try:
        return _main(args)
    except (InputError, ValueError) as exc:
        print(f"shfes-simulate: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except (FloatingPointError, ArithmeticError, RuntimeError) as exc:
        print(f"shfes-simulate: the run failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 3


def _main(args) -> int:
    from shfes_opt.control.controller import load_controller
    from shfes_opt.inputs.model import load_model
    from shfes_opt.numerics.parallel import single_blas_thread
    from shfes_opt.sim.loop import LoopSettings
    from shfes_opt.sim.result import simulate
    from shfes_opt.sim.scenario import load_scenario
    from shfes_opt.tuning.schedule import load_schedule

    if args.duration is not None and not (math.isfinite(args.duration) and 0 < args.duration <= 600):
        raise ValueError(f"--duration = {args.duration!r}: must be in (0, 600] s")
    if not 1 <= args.substeps <= 64:
        raise ValueError(f"--substeps = {args.substeps}: must be in 1..64")
    if not 1 <= args.decimate <= 1000:
        raise ValueError(f"--decimate = {args.decimate}: must be in 1..1000")
    if not (math.isfinite(args.rtol) and 1e-14 <= args.rtol <= 1e-2):
        raise ValueError(f"--rtol = {args.rtol!r}: must be in [1e-14, 1e-2]")
    out_folder = locked_out_folder(args.out)     # refuses an unusable --out before anything is read
    scenario = load_scenario(_scenario_path(args.scenario))
    schedule, schedule_path, controller = None, "", None
    sched = args.schedule or (scenario.resolve(scenario.schedule) if scenario.schedule and not args.controller
                              else None)
    if sched:
        if scenario.kind != "ramp" and args.schedule:
            print("shfes-simulate: note: a schedule on a constant-speed scenario uses its gains at that speed",
                  file=sys.stderr)
        schedule, schedule_path = load_schedule(sched), str(sched)
        controller = schedule.structure
    else:
        controller = load_controller(args.controller or scenario.resolve(scenario.controller))
    owner = schedule or controller
    model = load_model(model_file(args.model, owner.claims, schedule_path or controller.path))
    settings = LoopSettings(substeps=args.substeps, jit=not args.no_jit)
    with out_folder as out, single_blas_thread():
        if args.method == "cvodes":
            result = _reference(scenario, model, controller, schedule, schedule_path, args)
        else:
            result = simulate(scenario, model, controller, schedule, schedule_path, args.duration, settings,
                              progress=not args.quiet)
        result.summary["method"] = {"name": args.method, "substeps": args.substeps,
                                    "rtol": args.rtol if args.method == "cvodes" else None}
        result.save(out, decimate=args.decimate, csv=args.csv)
    s = result.summary
    vib = s["vibration"]
    print(f"{scenario.name} ({result.controller.name}): stable {str(s['stable']).lower()}, levitated "
          f"{str(s['levitated']).lower()}; vibration axial {vib['axial_mm']:.3g} mm, radial {vib['radial_mm']:.3g} mm, "
          f"tilt {vib['tilt_mdeg']:.3g} mdeg; amplifier pk-pk "
          + ", ".join(f"{k} {c['amplifier_voltage_pkpk_v']:.3g} V" for k, c in s["channels"].items())
          + f"; contact {s['contact_s']:.3g} s; {s['realtime_factor']:.3g}x real time -> {out}")
    return 0


def _reference(scenario, model, controller, schedule, schedule_path, args):
    """The CVODES reference run of a constant-speed scenario."""
    from shfes_opt.sim.reference import reference_run
    from shfes_opt.sim.result import SimulationResult, linear_verdict, prepare
    from shfes_opt.sim.summary import summarise
    if scenario.kind == "ramp":
        raise ValueError(f"--method cvodes: {scenario.path} is a speed ramp; the reference runs constant speeds")
    loop, inputs, z_end, scenario = prepare(scenario, model, controller, schedule, args.duration)
    ts = reference_run(loop, inputs, rtol=args.rtol, atol=args.rtol * 1e-6)
    w = float(ts.omega[0])
    lin = {f"{w * 60 / 6.283185307179586:.0f}_rpm": linear_verdict(loop, w)}
    return SimulationResult(scenario, model, controller, schedule_path, ts, summarise(ts, scenario, loop, z_end, lin))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
