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

The command is a shell over :func:`shfes_opt.simulate`.
"""

from __future__ import annotations

import argparse
import math
import sys

from shfes_opt.inputs.data import DEFAULT_MODEL, record_name
from shfes_opt.inputs.params import InputError
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.workflows.simulate import scenario_file, simulate


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shfes-simulate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario file, or liftup | fullspeed | ramp (the shipped tuning/NAME.toml)")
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


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-simulate``; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return _main(args)
    except (InputError, ValueError) as exc:
        print(f"shfes-simulate: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except (FloatingPointError, ArithmeticError, RuntimeError) as exc:
        print(f"shfes-simulate: the run failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 3


def _main(args) -> int:
    if args.duration is not None and not (math.isfinite(args.duration) and 0 < args.duration <= 600):
        raise ValueError(f"--duration = {args.duration!r}: must be in (0, 600] s")
    if not 1 <= args.substeps <= 64:
        raise ValueError(f"--substeps = {args.substeps}: must be in 1..64")
    if not 1 <= args.decimate <= 1000:
        raise ValueError(f"--decimate = {args.decimate}: must be in 1..1000")
    if not (math.isfinite(args.rtol) and 1e-14 <= args.rtol <= 1e-2):
        raise ValueError(f"--rtol = {args.rtol!r}: must be in [1e-14, 1e-2]")
    out_folder = locked_out_folder(args.out)     # refuses an unusable --out before anything is read
    scenario = load_scenario(scenario_file(args.scenario))
    if args.schedule and scenario.kind != "ramp":
        print("shfes-simulate: note: a schedule on a constant-speed scenario uses its gains at that speed",
              file=sys.stderr)
    if args.method == "cvodes" and scenario.kind == "ramp":
        raise ValueError(f"--method cvodes: {scenario.path} is a speed ramp; the reference runs constant speeds")
    with out_folder as out, single_blas_thread():
        result = simulate(scenario, controller=args.controller, schedule=args.schedule, model=args.model,
                          duration_s=args.duration, method=args.method, substeps=args.substeps, rtol=args.rtol,
                          jit=not args.no_jit, progress=not args.quiet)
        write_folder(out, result.files(decimate=args.decimate, csv=args.csv))
    s = result.summary()
    vib = s["vibration"]
    print(f"{scenario.name} ({result.controller.name}): stable {str(s['stable']).lower()}, levitated "
          f"{str(s['levitated']).lower()}; vibration axial {vib['axial_mm']:.3g} mm, radial {vib['radial_mm']:.3g} mm, "
          f"tilt {vib['tilt_mdeg']:.3g} mdeg; amplifier pk-pk "
          + ", ".join(f"{k} {c['amplifier_voltage_pkpk_v']:.3g} V" for k, c in s["channels"].items())
          + f"; contact {s['contact_s']:.3g} s; {s['realtime_factor']:.3g}x real time -> {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
