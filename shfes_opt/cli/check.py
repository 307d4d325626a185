"""``shfes-check``: refuse a controller that falls short of the pole-margin floors anywhere in a speed range.

Exit status: 0 when every speed meets every floor, 1 with a table of the speeds and quantities that fall short, 2 on
a bad file or argument, 3 when the model could not be evaluated. With ``--claimed`` the range and floors come from
the controller file's ``[claims]`` table (what the file says it passes); CI runs that on every committed controller
that has one. The plant is the model the claims name, with or without ``--claimed`` (``--model`` overrides). A
robust result's claims also name the uncertainty box they hold over and the worst plants its search found
(``worst_plants``, model files next to the controller): with ``--claimed`` (and no ``--model``) each of those is
checked too, over the same range with the same floors.

The command is a shell over :func:`shfes_opt.check`.
"""

from __future__ import annotations

import argparse
import math
import sys

from shfes_opt.cli import (
    MAX_GRID_POINTS,
    Parser,
    UsageError,
    build_plant_checked,
    check_grid,
    check_input_file,
    check_speed,
    emit_text,
    run,
    stage,
)
from shfes_opt.inputs.data import DEFAULT_MODEL, record_name
from shfes_opt.inputs.model import MAX_EDDY_ORDER, load_model
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.workflows.check import NoClaims, plan_check, run_certificate, run_check, worst_plant_plans
from shfes_opt.workflows.common import MAX_OVERSPEED, rated_rpm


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
    p.add_argument("--certify", action="store_true",
                   help="also bound every root of the fitted loop between the grid speeds (a controller of fixed "
                        "gains): the ranges where no root can reach Re = 0, or -rate with a decay floor; exit 1 "
                        "where it does not hold (shfes_opt.analysis.certify)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="check the speeds in N processes (the same result for any N; default 1)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-check``: 0 pass, 1 shortfalls, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-check", lambda: _main(args))


def _main(args) -> int:
    if not (math.isfinite(args.step) and 0 < args.step <= 10.0):
        raise UsageError(f"--step = {args.step!r}: must be in (0, 10] rpm (the check sweeps densely)")
    if not 1 <= args.jobs <= 256:
        raise UsageError(f"--jobs = {args.jobs}: must be in 1..256")
    if args.certify and any(str(f).endswith(".json") for f in args.files):
        raise UsageError("--certify: a gain schedule's interpolated gains are not a polynomial in speed; the "
                         "certificate covers a controller file of fixed gains")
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

    plans = []
    for f in args.files:
        check_input_file(f)
        try:
            plan = plan_check(f, args.from_rpm, args.to_rpm, args.step, model=args.model,
                              min_damping=args.min_damping, zone=args.zone, headroom=args.headroom,
                              claimed=args.claimed, exact_eddy=args.exact_eddy)
        except NoClaims as exc:
            raise UsageError(f"{exc.path}: --claimed but the file has no [claims] table") from None
        path, lo, hi, floors = plan.controller.path, plan.from_rpm, plan.to_rpm, plan.floors
        name = str(plan.model_file)
        rated = rated_rpm(model_of(name))
        if not (0 <= lo <= hi) or not (0 <= floors.headroom < 1) or not (0 <= floors.min_damping < 1):
            raise UsageError(f"{path}: range {lo:g}..{hi:g} rpm, min damping {floors.min_damping:g} or "
                             f"headroom {floors.headroom:g} out of bounds")
        claims = plan.controller.claims if args.claimed else {}
        check_speed("--to" if args.to_rpm is not None else f"{path}: claims.to_rpm" if "to_rpm" in claims
                    else "--to (default)", hi, rated)
        check_grid(f"{path}: range", lo, hi, args.step)
        plans.append((plan, name))
        if args.model is None:
            # a robust result's claims hold over a box: its recorded worst plants are checked besides its model
            for wplan in worst_plant_plans(plan):
                rated_rpm(model_of(str(wplan.model_file)))
                plans.append((wplan, str(wplan.model_file)))
    plants = {name: build_plant_checked(model) for name, model in models.items()}
    status = 0
    for plan, name in plans:
        speeds, path = plan.speeds_rpm, plan.controller.path
        with stage(f"checking {path} over {speeds[0]:g}..{speeds[-1]:g} rpm"), single_blas_thread():
            report = run_check(plan, models[name], plants[name], jobs=args.jobs)
        worst, floors = report.worst, plan.floors
        exact = (f" (exact eddy {worst['exact_eddy_max_real_part']:.4g})" if floors.exact_eddy else "")
        body = (f"{speeds.size} speeds {speeds[0]:g}..{speeds[-1]:g} rpm on {record_name(name)}; floors: "
                f"{floors.describe()}"
                f"{' (claimed)' if args.claimed else ''}; {report.wall_s:.1f} s; worst: max Re "
                f"{worst['max_real_part']:.4g}{exact} 1/s, damping {worst['min_damping_ratio']:.4g}, "
                f"sensitivity {_num(worst['sensitivity_peak'], '.3f')}, voltage "
                f"{_num(worst['voltage_fraction'], '.2f')} and current "
                f"{_num(worst['current_fraction'], '.2f')} of the limits")
        emit_text(body, f"checking {path}", head=f"{path}: ")
        if args.certify:
            with stage(f"certifying {path} between the grid speeds"), single_blas_thread():
                cert = run_certificate(plan, plants[name])
            print(cert.describe())
            status = status if cert.held else 1
        if report.passed:
            print("PASS" if not args.certify or cert.held else "PASS on the grid; certificate: NOT HELD")
        else:
            print(report.table())
            print("FAIL")
            status = 1
    return status


def _num(x: float, fmt: str) -> str:
    return "n/a" if math.isnan(x) else format(x, fmt)


if __name__ == "__main__":
    sys.exit(main())
