"""``shfes-schedule``: a gain schedule over a speed range, tuned design point by design point and verified
every 10 rpm between them.

The design points are tuned as two neighbour chains that meet: the upper half down from the top speed (from the
spec's ``start_high``, else its start) and, when the spec names ``start_low``, the lower half up from the lowest
speed (from that start); each point is warm-started from its chain's previous point, and the spec's gain-change
weight pulls it towards that neighbour. Where one chain stops at a point it cannot meet, the other carries on
through the points left (``--jobs 2``: the two halves in two processes; the halves are fixed, so the result does
not depend on which finishes first). The interpolated schedule (:mod:`shfes_opt.tuning.schedule`) is then checked every
10 rpm over the whole range for every plant of the spec with its floors, fitted and exact eddy response; where it
falls short between two design points, a design point is added midway (warm-started from the nearer one) and the
range checked again (at most two rounds). Writes ``schedule.json`` (``shfes-check FILE`` and
``shfes-analyze --schedule FILE --speed S`` take it), ``structure.toml``, ``gains.csv``, ``per_speed.csv``, the
figures, the spec, the resolved model and ``report.json``; nothing if a design point or the verification fails
(exit 1, naming what failed); 2 on bad input.

The command is a shell over :func:`shfes_opt.schedule`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shfes_opt.cli import Parser, UsageError, check_grid, check_speed, run, stage
from shfes_opt.cli.robust import finish_rounds
from shfes_opt.inputs.data import DEFAULT_MODEL, SCHEDULE_SPEC, record_name
from shfes_opt.inputs.model import load_model
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.common import MAX_OVERSPEED, rated_rpm
from shfes_opt.workflows.robust_schedule import robust_schedule
from shfes_opt.workflows.schedule import MAX_DESIGN_POINTS, schedule


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-schedule", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="lo", type=float, default=2500.0, help="lowest design speed [rpm] (2500)")
    p.add_argument("--to", dest="hi", type=float, default=5000.0,
                   help=f"highest design speed [rpm] (5000; at most {MAX_OVERSPEED:g} x the model's rated speed)")
    p.add_argument("--step", type=float, default=250.0, help="design-speed step [rpm] (250)")
    p.add_argument("--spec", default=str(SCHEDULE_SPEC),
                   help=f"tuning specification [default: the shipped {record_name(SCHEDULE_SPEC)}]")
    p.add_argument("--model", default=str(DEFAULT_MODEL),
                   help=f"plant description [default: the shipped {record_name(DEFAULT_MODEL)}]")
    p.add_argument("--out", metavar="DIR",
                   help="result folder (default: results/schedule-FROM-TO under the working folder)")
    p.add_argument("--jobs", type=int, default=1, help="processes: 2 tunes the two chains at once (1)")
    p.add_argument("--max-iter", type=int, help="IPOPT iterations per design point (default: the spec's)")
    p.add_argument("--require-corners", action="store_true",
                   help="fail a schedule that falls short on a corner of the spec's box of plants (checked every "
                        "50 rpm; default: report them)")
    p.add_argument("--robust", action="store_true",
                   help="robust schedule: schedule, search the worst plant of every goal over the whole range in the "
                        "uncertainty box the spec names ([robust] uncertainty, box_scale, rounds), add the violating "
                        "plants, schedule again from the last round's design points; writes the folder (and "
                        "robust.json) only when the worst plants found meet every goal")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-schedule``: 0 written, 1 not met, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-schedule", lambda: _main(args))


def _main(args) -> int:
    for name in ("lo", "hi", "step"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{ {'lo': 'from', 'hi': 'to'}.get(name, name)} = {v!r}: must be a finite speed > 0 "
                             "[rpm]")
    if args.hi < args.lo or (args.hi - args.lo) / args.step > MAX_DESIGN_POINTS - 1:
        raise UsageError(f"--from {args.lo:g} --to {args.hi:g} --step {args.step:g}: need FROM <= TO and at "
                         f"most {MAX_DESIGN_POINTS - 1} design points")
    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs = {args.jobs}: must be in 1..64")
    if args.max_iter is not None and not 1 <= args.max_iter <= 10000:
        raise UsageError(f"--max-iter = {args.max_iter}: must be in 1..10000")
    spec = load_spec(args.spec)
    model = load_model(args.model)
    check_speed("--to", args.hi, rated_rpm(model), positive=True)
    check_grid("the verification grid (every 10 rpm)", args.lo, args.hi, 10.0)
    out = Path(args.out) if args.out else Path("results") / f"schedule-{args.lo:g}-{args.hi:g}"
    if args.robust:
        if spec.uncertainty is None:
            raise UsageError(f"--robust: {args.spec} names no uncertainty (a [robust] table with uncertainty = FILE)")
        return _robust(args, spec, out)
    with locked_out_folder(out), single_blas_thread(), stage("tuning and verifying the schedule"):
        result = schedule(args.lo, args.hi, args.step, spec=spec, model=model, jobs=args.jobs,
                          max_iter=args.max_iter, progress=None if args.quiet else sys.stderr,
                          require_corners=args.require_corners)
        if not result.passed:
            print("\n".join(result.failure))
            return 1
        write_folder(out, result.files())
    speeds, worst = result.speeds_rpm, result.worst
    print(f"shfes-schedule: {len(speeds)} design points {min(speeds):g}-{max(speeds):g} rpm tuned in "
          f"{result.wall_s:.0f} s; interpolated schedule verified every 10 rpm ({result.grid_rpm.size} speeds, fitted "
          f"and exact eddy): worst damping {worst['min_damping_ratio']:.4f}, sensitivity "
          f"{worst['sensitivity_peak']:.3f} over every plant; wrote {out}")
    bad = result.failing_corners
    if result.corner_verdicts:
        print(f"shfes-schedule: {len(result.corner_verdicts)} more corners of the spec's box every "
              f"{result.corner_step_rpm:g} rpm: " + ("all hold" if not bad else
                                                      f"{len(bad)} fall short: {'; '.join(bad)} (report.json)"))
    return 0


def _robust(args, spec, out: Path) -> int:
    """``--robust``: the rounds of :func:`~shfes_opt.workflows.robust_schedule.robust_schedule`; the last round's
    schedule folder with ``robust.json`` beside when its search found no violating plant, else the evidence."""
    with locked_out_folder(out), single_blas_thread():
        with stage("robust schedule: scheduling and searching the worst plants"):
            r = robust_schedule(args.lo, args.hi, args.step, spec=spec, jobs=args.jobs, max_iter=args.max_iter,
                                progress=None if args.quiet else sys.stderr)
        return finish_rounds("shfes-schedule", r, out, lambda rnd: (
            f"{len(rnd.schedule.points)} design points, "
            + ("schedule verified" if rnd.schedule.passed else "schedule not met") + f" ({rnd.schedule.wall_s:.0f} s)"))


if __name__ == "__main__":
    sys.exit(main())
