"""``shfes-tune``: tune the controller of a specification at a design speed (IPOPT, exact derivatives).

Writes ``DIR/controller.toml`` (loadable by shfes-analyze and shfes-check; its ``[claims]`` are what the run
verified), ``report.json``, figures, the spec, the start controller and the resolved model. Progress goes to
stderr (``--quiet`` silences it). Exit status: 0 solved (or stopped at the iteration limit at a point meeting
every constraint, which the report's status says) and re-verified; 1 the solve failed, the spec cannot be met
or the re-verification failed (the failing constraints are named, and one line says which command gets there;
nothing is written to DIR: the best point reached is kept for inspection in ``DIR-failing/`` as
``failing-controller.toml``, without claims, beside ``report.json``); 2 bad input (also an
``--out`` that is a file, not writable or being written by another run: checked before anything is computed);
3 the model could not be evaluated (one line naming the stage).

A design at any speed of the committed schedule's range: ``--speed S`` away from the spec's band (the default
spec's is 4750-5250 rpm) with neither ``--spec`` nor ``--from`` starts from the committed gain schedule's point
at S (``results/schedule-2500-5000/schedule.json``, interpolated as it runs) with the schedule's own spec
(``tuning/schedule.toml``), and says so; ``--from-schedule FILE`` does so from any schedule. The report names the
start (``start_controller``, and ``start-controller.toml`` holds it).

The command is a shell over :func:`shfes_opt.tune`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shfes_opt.cli import Parser, UsageError, check_input_file, check_speed, run, stage
from shfes_opt.cli.robust import finish_rounds
from shfes_opt.inputs.data import DEFAULT_MODEL, DEFAULT_SPEC, SCHEDULE_SPEC, record_name
from shfes_opt.inputs.model import load_model
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.common import MAX_OVERSPEED, rated_rpm
from shfes_opt.workflows.robust_tune import robust_tune
from shfes_opt.workflows.tune import (
    DEFAULT_SCHEDULE,
    TuneResult,
    default_schedule_start,
    require_in_schedule,
    route_to,
    tune,
)


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-tune", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", type=float,
                   help=f"design speed [rpm] (default: the spec's; at most {MAX_OVERSPEED:g} x the model's rated "
                        "speed)")
    p.add_argument("--spec",
                   help=f"tuning specification [default: the shipped {record_name(DEFAULT_SPEC)}; with a schedule "
                        f"start {record_name(SCHEDULE_SPEC)}]")
    p.add_argument("--from", dest="start", metavar="CONTROLLER",
                   help="start controller file (structure and starting point; default: the spec's)")
    p.add_argument("--from-schedule", dest="start_schedule", metavar="SCHEDULE",
                   help="start from this gain schedule's point at --speed (schedule.json; default away from the "
                        f"spec's band: {record_name(DEFAULT_SCHEDULE)})")
    p.add_argument("--model", default=str(DEFAULT_MODEL),
                   help=f"plant description [default: the shipped {record_name(DEFAULT_MODEL)}]")
    p.add_argument("--out", metavar="DIR", help="result folder (default: results/tune-SPEED under the working folder)")
    p.add_argument("--max-iter", type=int, help="IPOPT iterations (default: the spec's)")
    p.add_argument("--require-corners", action="store_true",
                   help="refuse a controller that falls short on any corner of the spec's box of plants (16 "
                        "corners of [plants] scale; default: report them in report.json and here)")
    p.add_argument("--robust", action="store_true",
                   help="robust tuning: tune, search the worst plant of every goal over the uncertainty box the spec "
                        "names ([robust] uncertainty, box_scale, rounds), add the violating plants, tune again; "
                        "writes the folder (and robust.json) only when the worst plants found meet every goal")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-tune``: 0 tuned and written, 1 not met, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-tune", lambda: _main(args))


def _main(args) -> int:
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed = {args.speed!r}: must be a finite speed > 0 [rpm]")
    if args.max_iter is not None and not 1 <= args.max_iter <= 10000:
        raise UsageError(f"--max-iter = {args.max_iter}: must be in 1..10000")
    model = load_model(args.model)
    rated = rated_rpm(model)
    if args.speed is not None:
        check_speed("--speed", args.speed, rated, positive=True)
    schedule_file = _schedule_start(args)
    spec = load_spec(args.spec or (SCHEDULE_SPEC if schedule_file else DEFAULT_SPEC),
                     start=None if schedule_file else args.start)
    if args.speed is not None:
        spec = spec.with_speed(args.speed)
    check_speed(f"{args.spec or record_name(spec.path)}: design speeds up to", max(spec.speeds_rpm), rated)
    design = sorted(spec.speeds_rpm)[len(spec.speeds_rpm) // 2]
    out = Path(args.out) if args.out else Path("results") / f"tune-{design:g}"
    if args.robust:
        if schedule_file:
            raise UsageError("--robust: starts from its spec's controller (--from-schedule is for a plain tune)")
        if spec.uncertainty is None:
            raise UsageError(f"--robust: {args.spec} names no uncertainty (a [robust] table with uncertainty = FILE)")
        return _robust(args, spec, out)
    with locked_out_folder(out), single_blas_thread():
        with stage("tuning and re-verifying the controller"):
            result = tune(args.speed, spec=spec, model=model,
                          start_schedule=schedule_file, max_iter=args.max_iter,
                          progress=None if args.quiet else sys.stderr, require_corners=args.require_corners)
        if not result.passed:
            _say_not_met(result)
            kept = out.with_name(out.name + "-failing")
            write_folder(kept, result.failing_files())
            print(f"shfes-tune: not met at {result.design_rpm:g} rpm; the best point reached is kept in {kept} (not "
                  f"claimed); {route_to(result.design_rpm, schedule_file is not None)}")
            return 1
        with stage("summarising and writing the result"):
            write_folder(out, result.files())
    _say_done(result, out)
    return 0


def _schedule_start(args) -> str | None:
    """The schedule a design starts from: ``--from-schedule``, else the library's default for ``--speed``
    (:func:`~shfes_opt.workflows.tune.default_schedule_start`) when neither ``--spec`` nor ``--from`` says
    otherwise (one line says so); None: the spec's start."""
    if args.start_schedule is not None:
        if args.speed is None or args.start is not None:
            raise UsageError("--from-schedule: give it with --speed, and not with --from")
        check_input_file(args.start_schedule)
        file = args.start_schedule
    elif args.speed is not None and args.spec is None and args.start is None and not args.robust:
        default = default_schedule_start(args.speed)
        if default is None:
            return None
        file = str(default)
        if not args.quiet:
            print(f"shfes-tune: {args.speed:g} rpm lies outside {record_name(DEFAULT_SPEC)}'s band: starting from "
                  f"{record_name(file)} at {args.speed:g} rpm with {record_name(SCHEDULE_SPEC)} (--spec or --from "
                  "choose another start)", file=sys.stderr)
    else:
        return None
    try:
        require_in_schedule(file, args.speed)
    except ValueError as exc:
        raise UsageError(f"--speed: {exc}") from None
    return file


def _robust(args, spec, out: Path) -> int:
    """``--robust``: the rounds of :func:`~shfes_opt.workflows.robust_tune.robust_tune`; the folder of the last
    round's tune with ``robust.json`` beside when its search found no violating plant, else the evidence."""
    with locked_out_folder(out), single_blas_thread():
        with stage("robust tuning: tuning and searching the worst plants"):
            r = robust_tune(spec=spec, max_iter=args.max_iter, progress=None if args.quiet else sys.stderr)
        return finish_rounds("shfes-tune", r, out, lambda rnd: (
            f"tune {rnd.tune.status} ({rnd.tune.iterations} iterations, "
            + ("met)" if rnd.tune.passed else f"{len(rnd.tune.failing)} constraints not met)")))


def _say_not_met(result: TuneResult) -> None:
    res = result.solve
    if not result.solved:
        print(f"shfes-tune: {res.status} after {res.iterations} iterations ({res.wall_s:.1f} s); "
              f"{len(result.failing)} constraints not met (g > 0; no result folder written):")
        for n, g in result.failing[:20]:
            print(f"  {n}: {g:+.4g}")
        return
    band = result.band_rpm
    print(f"shfes-tune: solved ({res.status}, {res.iterations} iterations) but the re-verification "
          f"over {band[0]:g}-{band[1]:g} rpm failed (no result folder written):")
    rv = result.reverification
    for label, v in rv.plants.items():
        if not v.passed:
            print(f"  plant {label}:\n{v.check.table()}")
    if rv.require_corners:
        for label in rv.failing_corners:
            print(f"  corner {label}:\n{rv.corners[label].check.table()}")


def _say_corners(result: TuneResult) -> None:
    """One line on the box's corners, and one per corner that falls short (its worst shortfall)."""
    rv = result.reverification
    if not rv.corners:
        return
    bad = rv.failing_corners
    print(f"shfes-tune: corners of the spec's box ({len(rv.corners)}, every {rv.corner_step_rpm:g} rpm): "
          + ("all hold" if not bad else f"{len(bad)} fall short (the claims hold on the nominal plant; "
                                        "report.json: verification.corners)"))
    for label in bad:
        res = rv.corners[label].check
        s = max(res.shortfalls, key=lambda r: abs(r.value - r.limit) / max(abs(r.limit), 1e-300))
        print(f"  {label}: {len(res.shortfalls)} shortfalls, worst {s.quantity} {s.value:.5g} (floor {s.limit:.4g}) "
              f"at {s.speed_rpm:g} rpm")


def _say_done(result: TuneResult, out: Path) -> None:
    res, design, band = result.solve, result.design_rpm, result.band_rpm
    sens = result.after.get("sensitivity_peak", {})
    if not res.success:
        print(f"shfes-tune: {res.status}: every constraint is met ({res.returned}), but optimality is not proven")
    print(f"shfes-tune: {res.status}, {res.iterations} iterations, {res.wall_s:.1f} s; worst sensitivity peak "
          f"{res.x[-1]:.3f} over {len(result.problem.cases)} design cases; at {design:g} rpm: min damping "
          f"{result.after['min_damping_ratio']:.4f}, S " + ", ".join(f"{a} {sens[a]['abs']:.2f}"
                                                                    for a in ("theta_x", "x", "z"))
          + f"; re-verified over {band[0]:g}-{band[1]:g} rpm (fitted and exact eddy); wrote {out}")
    _say_corners(result)


if __name__ == "__main__":
    sys.exit(main())
