"""``shfes-robust``: a Monte Carlo certificate of a controller or gain schedule over the plant's uncertainty.

Draws N plants from an uncertainty file (default: the box FILE's claims name, a robust result's, with their
``box_scale``; else the shipped tuning/uncertainty.toml; seed S, PCG64) and checks
the controller or schedule FILE on each over its claimed range with its claimed floors (``shfes-check --claimed``:
fitted and exact eddy response, every 10 rpm). A draw the model loader refuses (e.g. one that breaks Ip <= 2 It)
is counted apart, never as a failure. Writes ``report.json`` (counts, the fractions stable and meeting each floor,
the one-sided 95 % Clopper-Pearson upper bound on the failure probability, the worst values), ``draws.csv``, the
uncertainty file, ``robust.png`` and every failing draw's model as ``failing/draw-<i>.toml``, which
``shfes-check FILE --claimed --model failing/draw-<i>.toml`` reproduces. A draw costs a plant build and a check.

``--jobs J`` runs the draws in J processes, ``--scheduler ADDRESS`` on a Dask distributed cluster (the optional
``dask`` extra; the files must be readable at the same paths on its workers); the result files are the same for
any number of workers. Exit status: 0 every checked draw passes, 1 some draw fails (the folder is written), 2 bad
input (one line), 3 the model could not be evaluated.

The command is a shell over :func:`shfes_opt.workflows.robust.monte_carlo`.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys

from shfes_opt.cli import (
    Parser,
    UsageError,
    check_grid,
    check_input_file,
    check_speed,
    run,
    stage,
)
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.tuning.claims import spec_floors
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.common import rated_rpm
from shfes_opt.workflows.robust import (
    DEFAULT_UNCERTAINTY,
    MAX_DRAWS,
    monte_carlo,
    plan_draws,
    resolve_box,
)


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-robust", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="controller file (TOML) or gain schedule (schedule.json)")
    p.add_argument("--draws", type=int, required=True, help=f"number of draws N (1..{MAX_DRAWS})")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=1, help="processes on this machine (default 1)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address, e.g. tcp://host:8786")
    add_box_options(p, "draw from")
    p.add_argument("--spec", help="judge every draw with the floors of this tuning spec's goals (every goal: "
                                  "damping, rigid-body damping, decay, zone, amplifier and DAC headroom) instead of "
                                  "FILE's claimed floors; the range stays the claims'")
    p.add_argument("--from", dest="from_rpm", type=float, help="lowest speed [rpm] (default: the claims')")
    p.add_argument("--to", dest="to_rpm", type=float, help="highest speed [rpm] (default: the claims')")
    p.add_argument("--step", type=float, default=10.0, help="sweep step [rpm], at most 10 (default 10)")
    p.add_argument("--out", metavar="DIR", required=True, help="result folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-robust``: 0 every draw passes, 1 some draw fails, 2 bad input, 3 evaluation failure."""
    args = _parser().parse_args(argv)
    return run("shfes-robust", lambda: _main(args))


def _main(args) -> int:
    if not 1 <= args.draws <= MAX_DRAWS:
        raise UsageError(f"--draws = {args.draws}: must be in 1..{MAX_DRAWS}")
    if args.seed < 0:
        raise UsageError(f"--seed = {args.seed}: must be >= 0")
    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs = {args.jobs}: must be in 1..64")
    if not (math.isfinite(args.step) and 0 < args.step <= 10.0):
        raise UsageError(f"--step = {args.step!r}: must be in (0, 10] rpm (the check sweeps densely)")
    if args.scheduler is not None and importlib.util.find_spec("distributed") is None:
        raise UsageError("--scheduler needs Dask: pip install 'shfes-opt[dask]'")
    uncertainty, scale = box_of(args)
    check_box_range(args.file, uncertainty, args.from_rpm, args.to_rpm, args.step)
    floors = None
    if args.spec is not None:
        check_input_file(args.spec)
        floors = spec_floors(load_spec(args.spec))
    box = record_name(uncertainty) + ("" if scale == 1 else f" x{scale:g}")
    with locked_out_folder(args.out) as out, stage(f"checking {args.draws} draws of {box}"):
        r = monte_carlo(args.file, uncertainty, args.draws, args.seed, box_scale=scale, from_rpm=args.from_rpm,
                        to_rpm=args.to_rpm, step_rpm=args.step, floors=floors, jobs=args.jobs, scheduler=args.scheduler,
                        progress=not args.quiet)
        write_folder(out, r.files())
    s = r.summary()
    frac, worst = s["fraction"], s["worst"]
    met = ", ".join(f"{f} {frac[f]:.1%}" for f in r.floors.checks)
    bound = s["failure_probability_upper_95"]
    judged = (f"the floors of {args.spec}" if floors is not None else "claimed floors" if r.claimed
              else "default floors")
    print(f"shfes-robust: {s['checked']} of {s['draws']} draws checked ({s['refused']} refused) from "
          f"{s['uncertainty']}{'' if scale == 1 else f' (box x{scale:g})'}, seed {r.seed}, "
          f"{r.from_rpm:g}..{r.to_rpm:g} rpm every {r.step_rpm:g} "
          f"({judged}: {r.floors.describe()}); "
          f"{s['checked'] - s['failed']} pass; stable {frac['stable_fitted']:.1%} (fitted), "
          f"{frac['stable_exact']:.1%} (exact eddy); {met}; failure probability <= "
          f"{bound:.3g} (one-sided 95 %, Clopper-Pearson); least damping {_num(worst['min_damping_ratio'])}, "
          f"worst sensitivity peak {_num(worst['sensitivity_peak'])}; {r.wall_s:.1f} s on {r.workers}; wrote {out}"
          if s["checked"] else f"shfes-robust: all {s['draws']} draws refused by the model loader; wrote {out}")
    band = "".join(f" {flag} {v:g}" for flag, v in (("--from", args.from_rpm), ("--to", args.to_rpm),
                                                      ("--step", None if args.step == 10.0 else args.step))
                   if v is not None)
    for d in r.failing:
        short = ", ".join(f for f in r.floors.checks if not d.met[f])
        where = out / f"failing/draw-{d.index}.toml"
        print(f"draw {d.index} fails {short} (least damping {_value(d.worst['min_damping_ratio'])}, sensitivity "
              f"peak {_value(d.worst['sensitivity_peak'])}): "
              + (f"its model {where}, judged on the floors of {args.spec}" if floors is not None else
                 f"shfes-check {args.file}{' --claimed' if r.claimed else ''}{band} --model {where}"))
    return 0 if r.passed else 1


def add_box_options(p: argparse.ArgumentParser, verb: str) -> None:
    """``--uncertainty`` and ``--box-scale`` of a command over an uncertainty box (shfes-robust, shfes-worst)."""
    p.add_argument("--uncertainty",
                   help="uncertainty file (default: the one FILE's claims name, else the shipped "
                        f"{record_name(DEFAULT_UNCERTAINTY)})")
    p.add_argument("--box-scale", type=float, metavar="S",
                   help=f"{verb} the box scaled by S about its nominal point, 0 < S <= 1 (default: the claims' "
                        "scale when the box is the claims', else 1)")


def box_of(args) -> tuple[str, float]:
    """The uncertainty file and box scale of ``args.file``'s run (:func:`~shfes_opt.workflows.robust.resolve_box`),
    after checking ``--box-scale`` and that FILE can be read."""
    if args.box_scale is not None and not (math.isfinite(args.box_scale) and 0 < args.box_scale <= 1):
        raise UsageError(f"--box-scale = {args.box_scale!r}: must be in (0, 1]")
    check_input_file(args.file)
    return resolve_box(args.file, args.uncertainty, args.box_scale)


def check_box_range(file: str, uncertainty: str, from_rpm: float | None, to_rpm: float | None, step: float) -> None:
    """The checks of a command that runs FILE over an uncertainty box (shfes-robust, shfes-worst), before anything
    is computed: finite ``--from``/``--to``, readable files, the range (given, else claimed) within 0 and the
    uncertainty's model's overspeed limit, and at most MAX_GRID_POINTS speeds every ``step``."""
    for flag, v in (("--from", from_rpm), ("--to", to_rpm)):
        if v is not None and not math.isfinite(v):
            raise UsageError(f"{flag} = {v!r}: must be a finite number")
    check_input_file(file)
    check_input_file(uncertainty)
    unc = load_uncertainty(uncertainty)
    plan, _ = plan_draws(file, unc, from_rpm, to_rpm, step)
    if not 0 <= plan.from_rpm <= plan.to_rpm:
        raise UsageError(f"{file}: range {plan.from_rpm:g}..{plan.to_rpm:g} rpm: need 0 <= from <= to")
    check_speed("--to" if to_rpm is not None else f"{file}: claims.to_rpm", plan.to_rpm,
                rated_rpm(load_model(unc.model_path())))
    check_grid(f"{file}: range", plan.from_rpm, plan.to_rpm, step)


def finish_rounds(prog: str, result, out, round_line) -> int:
    """The end of a ``--robust`` design command (``shfes-tune``, ``shfes-schedule``), inside its folder lock: one
    line per round (``round_line(round)``, then the round's violations), then either why it is not robust (exit 1,
    nothing written; an unmet last design's own failure lines after it) or the folder written (exit 0)."""
    for k, rnd in enumerate(result.rounds):
        print(f"  round {k + 1}: {len(rnd.plants)} plants, {round_line(rnd)}"
              + "".join(f"; {n} {v:+.4g} at {sp:g} rpm" for n, v, sp, _ in rnd.violations))
    if not result.robust:
        stopped = result.summary()["stopped"]
        print(f"{prog} --robust: not robust over {result.uncertainty.name} as far as searched "
              f"({len(result.rounds)} rounds; nothing written): {stopped['reason']}")
        for line in stopped.get("failure", ()):
            print(line)
        return 1
    with stage("summarising and writing the result"):
        write_folder(out, result.files())
    print(f"{prog} --robust: the worst plants found over {result.uncertainty.name} meet every goal (a search: lower "
          f"bounds on the worst case; shfes-robust certifies); wrote {out}")
    return 0


def _value(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _num(w: dict) -> str:
    return "n/a" if w["value"] is None else f"{w['value']:.4g} (draw {w['draw']})"


if __name__ == "__main__":
    sys.exit(main())
