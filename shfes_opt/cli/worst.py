"""``shfes-worst``: the worst plant of the uncertainty box for a controller or gain schedule, goal by goal.

For each goal row of the spec (the damping and rigid-body floors, the decay rate, each axis group's sensitivity
peak, each group's amplifier voltage, current and DAC amplitude) searches the uncertainty file's box: the nominal
plant over the claimed range every 100 rpm, the corners of the four most influential parameters at its worst
speed, then a local NLP with exact derivatives with respect to the uncertain parameters (L-BFGS-B for the decay
rate; SLSQP subject to the decay rate for every other goal, so that they are searched over plants the loop keeps
stable), then every goal the worst over all the plants found. A local search gives a LOWER BOUND on the worst case:
a worse plant may exist that it did not reach.

Each worst plant found is written as ``worst/<row>.toml`` (``shfes-check FILE --claimed --model`` takes it),
rebuilt from that file and checked over the whole claimed range every 10 rpm with the claimed floors (fitted and
exact eddy). Writes ``report.json``, ``worst.csv``, ``worst.png``, the uncertainty file and the model files.
Exit status: 0 every row's worst found meets its goal and every worst plant passes the check, 1 not (the folder
is written), 2 bad input (one line), 3 the model could not be evaluated.

The command is a shell over :func:`shfes_opt.workflows.worstcase.worst_case`.
"""

from __future__ import annotations

import argparse
import sys

from shfes_opt.cli import (
    Parser,
    UsageError,
    check_input_file,
    run,
    stage,
)
from shfes_opt.cli.robust import add_box_options, box_of, check_box_range
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.worstcase import default_spec, largest_box, worst_case


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-worst", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="controller file (TOML) or gain schedule (schedule.json)")
    add_box_options(p, "search")
    p.add_argument("--spec", help="tuning spec whose goals are searched (default: tuning/full-speed.toml for a "
                                  "controller, tuning/schedule.toml for a schedule)")
    p.add_argument("--from", dest="from_rpm", type=float, help="lowest speed [rpm] (default: the claims')")
    p.add_argument("--to", dest="to_rpm", type=float, help="highest speed [rpm] (default: the claims')")
    p.add_argument("--largest-box", metavar="ROW",
                   help="instead: the largest scaling of the box about its nominal point over which ROW (a goal row, "
                        "e.g. min_decay) holds, by bisection (an upper bound: the search's values are lower bounds); "
                        "writes largest-box.json")
    p.add_argument("--out", metavar="DIR", required=True, help="result folder")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-worst``: 0 every worst plant found meets every goal, 1 not, 2 bad input, 3 evaluation failure."""
    args = _parser().parse_args(argv)
    return run("shfes-worst", lambda: _main(args))


def _main(args) -> int:
    args.uncertainty, scale = box_of(args)
    check_box_range(args.file, args.uncertainty, args.from_rpm, args.to_rpm, 10.0)
    box = load_uncertainty(args.uncertainty).scaled(scale)
    if args.spec is not None:
        check_input_file(args.spec)
    if args.largest_box is not None:
        spec = load_spec(args.spec if args.spec is not None else default_spec(args.file))
        rows = [n for g in spec.goals for n in g.names()]
        if args.largest_box not in rows:
            raise UsageError(f"--largest-box = {args.largest_box!r}: not a goal row of {record_name(spec.path)} "
                             f"({', '.join(rows)})")
        if args.box_scale is not None:
            raise UsageError("--largest-box bisects the scale of the uncertainty file's whole box: give no --box-scale")
        with locked_out_folder(args.out) as out, stage(f"bisecting {args.uncertainty} for {args.largest_box}"):
            b = largest_box(args.file, args.largest_box, args.uncertainty, spec, from_rpm=args.from_rpm,
                            to_rpm=args.to_rpm)
            write_folder(out, b.files())
        for t in b.trials:
            print(f"  scale {t['scale']:.6g}: worst {b.row} found {t['value']:+.4g} at {t['speed_rpm']:g} rpm "
                  f"({'met' if t['met'] else 'violated'})")
        print(f"shfes-worst: {b.row} holds over the box scaled by {b.held:g} and not by "
              f"{'n/a' if b.failed is None else f'{b.failed:g}'} (as far as searched: an upper bound); wrote {out}")
        return 0
    with locked_out_folder(args.out) as out, stage(f"searching {args.uncertainty} for the worst plants"):
        r = worst_case(args.file, box, args.spec, from_rpm=args.from_rpm, to_rpm=args.to_rpm,
                       progress=not args.quiet)
        write_folder(out, r.files())
    failing = [row for row in r.rows if row.value > 0]
    print(f"shfes-worst: {len(r.rows)} goal rows of {record_name(r.spec.path)} searched over "
          f"{r.uncertainty.name} ({record_name(r.uncertainty.path)}, {len(r.uncertainty.keys)} parameters), "
          f"{r.plan.from_rpm:g}.."
          f"{r.plan.to_rpm:g} rpm; {r.evaluations} evaluations in {r.search_s:.1f} s; "
          f"{len(r.rows) - len(failing)} rows met at the worst plant found (a lower bound on the worst case); "
          f"{sum(1 for v in r.verified if v.passed)} of {len(r.verified)} worst plants pass the check; "
          f"{r.wall_s:.1f} s; wrote {out}")
    for row in r.rows:
        print(f"  {row.name:22s} nominal {row.nominal_value:+9.4f}  corner {row.corner_value:+9.4f}  worst "
              f"{row.value:+9.4f} at {row.speed_rpm:g} rpm ({row.stage})")
    for v in r.verified:
        if not v.passed:
            why = v.refused or v.report.table().splitlines()[-1]
            print(f"{v.file} ({', '.join(v.rows)}) fails: {why}: shfes-check {args.file} --claimed --model "
                  f"{out / v.file}")
    return 0 if r.passed else 1


if __name__ == "__main__":
    sys.exit(main())
