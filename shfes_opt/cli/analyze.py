"""``shfes-analyze``: analysis of the open-loop plant, or of the closed loop with a controller, at one speed
or over a sweep of speeds. A shell over :func:`shfes_opt.analyze` and :func:`shfes_opt.sweep`."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from shfes_opt.analysis.check import speed_grid
from shfes_opt.cli import (
    MAX_GRID_POINTS,
    Parser,
    UsageError,
    build_plant_checked,
    check_grid,
    check_speed,
    emit_json,
    emit_text,
    model_file,
    run,
    stage,
)
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DEFAULT_MODEL, record_name
from shfes_opt.inputs.model import (
    AMPLIFIER_OPTIONS,
    EDDY_OPTIONS,
    HOUSING_OPTIONS,
    MAX_EDDY_ORDER,
    SENSOR_OPTIONS,
    load_model,
)
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.tuning.schedule import load_schedule
from shfes_opt.workflows.analyze import analyze, sweep
from shfes_opt.workflows.common import MAX_OVERSPEED, rated_rpm


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-analyze", description=__doc__)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--open-loop", action="store_true", help="analyse the open-loop plant")
    what.add_argument("--controller", metavar="FILE", help="analyse the closed loop with this controller (TOML)")
    what.add_argument("--schedule", metavar="FILE",
                      help="analyse the closed loop with a gain schedule (schedule.json) at --speed")
    p.add_argument("--speed", type=float, default=0.0,
                   help=f"spin speed [rpm] (default 0; at most {MAX_OVERSPEED:g} x the model's rated speed)")
    p.add_argument("--sweep", metavar="FROM:TO:STEP",
                   help=f"closed-loop sweep over speeds [rpm], e.g. 0:5000:50 (needs --controller and --out; at "
                        f"most {MAX_GRID_POINTS} speeds)")
    p.add_argument("--out", metavar="DIR", help="folder for the sweep's CSV, JSON and PNG files")
    p.add_argument("--model", help="plant description (TOML) (default: the model the controller's or schedule's "
                                    f"[claims] name, else {record_name(DEFAULT_MODEL)})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--housing", choices=HOUSING_OPTIONS, help="override the model's housing option")
    p.add_argument("--eddy", choices=EDDY_OPTIONS, help="override the model's eddy-current option")
    p.add_argument("--eddy-order", type=int, metavar="N",
                   help="fixed order of every eddy-current fit [-] (default: the smallest order meeting the model's "
                        "[bearing.eddy_fit] error bounds)")
    p.add_argument("--amplifier", choices=AMPLIFIER_OPTIONS, help="override the model's amplifier option")
    p.add_argument("--sensor", choices=SENSOR_OPTIONS, help="override the model's sensor option")
    return p


def parse_sweep(text: str, rated: float | None = None) -> np.ndarray:
    """``FROM:TO:STEP`` [rpm] into the speeds, ends included (at most MAX_GRID_POINTS; with ``rated`` [rpm],
    TO at most MAX_OVERSPEED times it)."""
    try:
        a, b, step = (float(v) for v in text.split(":"))
    except ValueError:
        raise UsageError(f"--sweep = {text!r}: expected FROM:TO:STEP in rpm, e.g. 0:5000:50") from None
    if not all(math.isfinite(v) for v in (a, b, step)) or a < 0 or b < a or step <= 0:
        raise UsageError(f"--sweep = {text!r}: needs 0 <= FROM <= TO and STEP > 0 [rpm]")
    if rated is not None:
        check_speed("--sweep TO", b, rated)
    check_grid(f"--sweep = {text!r}", a, b, step)
    return speed_grid(a, b, step)


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-analyze``; returns the exit status (0 ok, 2 bad input, 3 the model could not be evaluated)."""
    args = _parser().parse_args(argv)
    return run("shfes-analyze", lambda: _main(args))


def _main(args) -> int:
    if not math.isfinite(args.speed) or args.speed < 0:
        raise UsageError(f"--speed = {args.speed!r}: must be a finite speed >= 0 [rpm]")
    if args.sweep and not (args.controller and args.out):
        raise UsageError("--sweep needs --controller FILE and --out DIR")
    speeds = parse_sweep(args.sweep) if args.sweep else None
    overrides = {k: getattr(args, k) for k in ("housing", "eddy", "amplifier", "sensor") if getattr(args, k)}
    if args.eddy_order is not None and not 1 <= args.eddy_order <= MAX_EDDY_ORDER:
        raise UsageError(f"--eddy-order = {args.eddy_order}: must be in 1..{MAX_EDDY_ORDER}")
    if args.schedule and args.sweep:
        raise UsageError("--sweep takes --controller, not --schedule (shfes-check FILE checks a schedule)")
    controller = load_controller(args.controller) if args.controller else None
    sched = load_schedule(args.schedule) if args.schedule else None
    owner = sched or controller
    model = load_model(model_file(args.model, owner.claims if owner else {}, args.schedule or args.controller))
    if overrides:
        model = model.with_options(**overrides)
    rated = rated_rpm(model)
    check_speed("--speed", args.speed, rated)
    if args.sweep:
        parse_sweep(args.sweep, rated)
    if args.eddy_order is not None:
        try:
            model = model.with_eddy_order(args.eddy_order)
        except ValueError as exc:  # e.g. --eddy-order above what the model's n_samples can fit
            raise UsageError(f"{model.path}: {exc}") from None
    if speeds is not None:
        with locked_out_folder(args.out), single_blas_thread():
            return _run(args, model, controller, speeds, sched)
    with single_blas_thread():
        return _run(args, model, controller, speeds, sched)


def _run(args, model, controller, speeds, sched=None) -> int:
    plant = build_plant_checked(model)
    if args.open_loop:
        with stage(f"open-loop analysis at {args.speed:g} rpm"):
            report = analyze(speed_rpm=args.speed, model=model, plant=plant)
            out = report.summary() if args.json else report.to_text()
        emit_json(out, "open-loop report") if args.json else emit_text(out, "open-loop report")
        return 0
    if speeds is not None:
        with stage(f"sweep over {len(speeds)} speeds {speeds[0]:g}..{speeds[-1]:g} rpm"):
            result = sweep(controller, speeds, model=model, plant=plant)
            write_folder(args.out, result.files())
            summary = result.summary()
        if args.json:
            emit_json(summary, "sweep summary")
        else:
            emit_text(f"swept {len(speeds)} speeds {speeds[0]:g}..{speeds[-1]:g} rpm: worst max Re "
                      f"{summary['worst_max_real_part']:.4g} 1/s at {summary['worst_max_real_speed_rpm']:g} rpm (exact "
                      f"eddy {summary['worst_exact_eddy_max_real_part']:.4g} 1/s), "
                      f"min damping {summary['worst_min_damping_ratio']:.4g} at "
                      f"{summary['worst_min_damping_speed_rpm']:g} rpm;", "sweep summary", tail=f" files in {args.out}")
        return 0
    with stage(f"closed-loop analysis at {args.speed:g} rpm"):
        result = analyze(controller if sched is None else None, args.speed, schedule=sched, model=model, plant=plant)
        out = result.summary() if args.json else result.analysis.to_text()
    if args.json:
        emit_json(out, "closed-loop report")
    else:
        emit_text(out, "closed-loop report", head=result.heading())
    return 0


if __name__ == "__main__":
    sys.exit(main())
