"""``shfes-check``: refuse a controller that falls short of the pole-margin floors anywhere in a speed range.

Exit status: 0 when every speed meets every floor, 1 with a table of the speeds and quantities that fall short, 2 on
a bad file or argument, 3 when the model could not be evaluated. With ``--claimed`` the range and floors come from
the controller file's ``[claims]`` table (what the file says it passes); CI runs that on every committed controller
that has one. The plant is the model the claims name, with or without ``--claimed`` (``--model`` overrides).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from shfes_opt.cli import (MAX_GRID_POINTS, MAX_OVERSPEED, Parser, UsageError, build_plant_checked, check_grid,
                           check_input_file, check_speed, emit_text, model_file, rated_rpm, run, stage)
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import MAX_EDDY_ORDER
from shfes_opt.numerics.parallel import single_blas_thread


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-check", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="controller file(s) (TOML) or gain schedule(s) (schedule.json, checked with the "
                        "interpolated gains at every speed)")
    p.add_argument("--model", help="plant description (default: the model each file's [claims] name, else "
                                    f"{record_name(DEFAULT_MODEL)})")
    p.add_argument("--from", dest="from_rpm", type=float, help="lowest speed [rpm] (default 2500)")
    p.add_argument("--to", dest="to_rpm", type=float,
                   help=f"highest speed [rpm] (default 5000; at most {MAX_OVERSPEED:g} x the model's rated speed)")
    p.add_argument("--step", type=float, default=10.0,
                   help=f"sweep step [rpm], at most 10 (default 10; at most {MAX_GRID_POINTS} speeds)")
    p.add_argument("--min-damping", type=float, help="damping-ratio floor for poles below 1 kHz (default 0.005)")
    p.add_argument("--zone", choices=("A", "B", "C", "D"), help="ISO 14839-3 zone every axis must be in (default C)")
    p.add_argument("--headroom", type=float,
                   help="fraction of each amplifier limit kept free under runout and imbalance (default 0.2)")
    p.add_argument("--claimed", action="store_true", help="take range and floors from each file's [claims]")
    p.add_argument("--eddy-order", type=int, metavar="N",
                   help="fit every eddy-current response at order N (a study of the fit; default: the order the "
                        "model file's error bounds choose)")
    p.add_argument("--no-exact-eddy", dest="exact_eddy", action="store_false",
                   help="judge stability on the fitted eddy model only (skips the exact-eddy verification)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-check``: 0 pass, 1 shortfalls, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-check", lambda: _main(args))


def _main(args) -> int:
    from shfes_opt.analysis.check import Floors, check, speed_grid
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.inputs.model import load_model
    if not (math.isfinite(args.step) and 0 < args.step <= 10.0):
        raise UsageError(f"--step = {args.step!r}: must be in (0, 10] rpm (the check sweeps densely)")
    for flag, v in (("--from", args.from_rpm), ("--to", args.to_rpm), ("--min-damping", args.min_damping),
                    ("--headroom", args.headroom)):
        if v is not None and not math.isfinite(v):
            raise UsageError(f"{flag} = {v!r}: must be a finite number")
    if args.eddy_order is not None and not 1 <= args.eddy_order <= MAX_EDDY_ORDER:
        raise UsageError(f"--eddy-order = {args.eddy_order}: must be in 1..{MAX_EDDY_ORDER}")
    models: dict[str, object] = {}

    def model_of(name: str):
        """The model file `name` (loaded once), at the forced eddy order if one is given."""
        if name not in models:
            model = load_model(name)
            if args.eddy_order is not None:
                try:
                    model = model.with_eddy_order(args.eddy_order)
                except ValueError as exc:
                    raise UsageError(f"{name}: {exc}") from None
            models[name] = model
        return models[name]

    jobs = []
    for f in args.files:
        check_input_file(f)
        c, theta = _load(f)
        claims = c.claims if args.claimed else {}
        if args.claimed and not claims:
            raise UsageError(f"{c.path}: --claimed but the file has no [claims] table")
        model_name = model_file(args.model, c.claims, c.path)
        rated = rated_rpm(model_of(model_name))
        get = lambda key, default: (getattr(args, key) if getattr(args, key) is not None  # noqa: E731
                                    else claims.get(key, default))
        lo, hi = get("from_rpm", 2500.0), get("to_rpm", 5000.0)
        floors = Floors(min_damping=get("min_damping", Floors.min_damping), zone=get("zone", Floors.zone),
                        headroom=get("headroom", Floors.headroom), exact_eddy=args.exact_eddy,
                        checks=claims.get("floors", Floors.checks))
        if not (0 <= lo <= hi) or not (0 <= floors.headroom < 1) or not (0 <= floors.min_damping < 1):
            raise UsageError(f"{c.path}: range {lo:g}..{hi:g} rpm, min damping {floors.min_damping:g} or "
                             f"headroom {floors.headroom:g} out of bounds")
        check_speed("--to" if args.to_rpm is not None else f"{c.path}: claims.to_rpm" if "to_rpm" in claims
                    else "--to (default)", hi, rated)
        check_grid(f"{c.path}: range", lo, hi, args.step)
        jobs.append((c, speed_grid(lo, hi, args.step), floors, theta, model_name))
    plants = {name: build_plant_checked(model) for name, model in models.items()}
    status = 0
    for c, speeds, floors, theta, model_name in jobs:
        plant = plants[model_name]
        t0 = time.perf_counter()
        with stage(f"checking {c.path} over {speeds[0]:g}..{speeds[-1]:g} rpm"), single_blas_thread():
            result = check(build_closed_loop(plant, c), speeds, floors, theta=theta)
        exact = (f" (exact eddy {result.worst['exact_eddy_max_real_part']:.4g})" if floors.exact_eddy else "")
        body = (f"{speeds.size} speeds {speeds[0]:g}..{speeds[-1]:g} rpm on {record_name(model_name)}; floors: "
                f"{floors.describe()}"
                f"{' (claimed)' if args.claimed else ''}; {time.perf_counter() - t0:.1f} s; worst: max Re "
                f"{result.worst['max_real_part']:.4g}{exact} 1/s, damping {result.worst['min_damping_ratio']:.4g}, "
                f"sensitivity {_num(result.worst['sensitivity_peak'], '.3f')}, voltage "
                f"{_num(result.worst['voltage_fraction'], '.2f')} and current "
                f"{_num(result.worst['current_fraction'], '.2f')} of the limits")
        emit_text(body, f"checking {c.path}", head=f"{c.path}: ")
        if result.passed:
            print("PASS")
        else:
            print(result.table())
            print("FAIL")
            status = 1
    return status


def _load(path: str):
    """A controller file, or a gain schedule (``schedule.json``): (controller, theta or a function of speed)."""
    import dataclasses
    from shfes_opt.control.controller import load_controller
    from shfes_opt.tuning.schedule import load_schedule
    if path.endswith(".json"):
        sched = load_schedule(path)
        structure = dataclasses.replace(sched.structure, path=path, claims=sched.claims)
        return structure, sched.theta
    return load_controller(path), None


def _num(x: float, fmt: str) -> str:
    return "n/a" if math.isnan(x) else format(x, fmt)


if __name__ == "__main__":
    sys.exit(main())
