"""``shfes-tune``: tune the controller of a specification at a design speed (IPOPT, exact derivatives).

Writes ``DIR/controller.toml`` (loadable by shfes-analyze and shfes-check; its ``[claims]`` are what the run
verified), ``report.json``, figures, the spec, the start controller and the resolved model. Progress goes to
stderr (``--quiet`` silences it). Exit status: 0 solved (or stopped at the iteration limit at a point meeting
every constraint, which the report's status says) and re-verified; 1 the solve failed, the spec cannot be met
or the re-verification failed (the failing constraints are named; nothing is written); 2 bad input (also an
``--out`` that is a file, not writable or being written by another run: checked before anything is computed);
3 the model could not be evaluated (one line naming the stage).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shfes_opt.cli import MAX_OVERSPEED, Parser, UsageError, check_speed, rated_rpm, run, stage
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.inputs.data import DEFAULT_MODEL, DEFAULT_SPEC, record_name



def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-tune", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", type=float,
                   help=f"design speed [rpm] (default: the spec's; at most {MAX_OVERSPEED:g} x the model's rated speed)")
    p.add_argument("--spec", default=str(DEFAULT_SPEC), help="tuning specification [default: %(default)s]")
    p.add_argument("--from", dest="start", metavar="CONTROLLER",
                   help="start controller file (structure and starting point; default: the spec's)")
    p.add_argument("--model", default=str(DEFAULT_MODEL),
                   help=f"plant description [default: {record_name(DEFAULT_MODEL)}]")
    p.add_argument("--out", metavar="DIR", help="result folder (default: results/tune-SPEED)")
    p.add_argument("--max-iter", type=int, help="IPOPT iterations (default: the spec's)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-tune``: 0 tuned and written, 1 not met, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-tune", lambda: _main(args))


def _main(args) -> int:
    from shfes_opt.inputs.model import load_model
    from shfes_opt.tuning.spec import load_spec
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed = {args.speed!r}: must be a finite speed > 0 [rpm]")
    if args.max_iter is not None and not 1 <= args.max_iter <= 10000:
        raise UsageError(f"--max-iter = {args.max_iter}: must be in 1..10000")
    spec = load_spec(args.spec, start=args.start)
    model = load_model(args.model)
    rated = rated_rpm(model)
    if args.speed is not None:
        check_speed("--speed", args.speed, rated, positive=True)
        spec = spec.with_speed(args.speed)
    check_speed(f"{args.spec}: design speeds up to", max(spec.speeds_rpm), rated)
    design = sorted(spec.speeds_rpm)[len(spec.speeds_rpm) // 2]
    out = Path(args.out) if args.out else Path("results") / f"tune-{design:g}"
    from shfes_opt.numerics.parallel import single_blas_thread
    with locked_out_folder(out), single_blas_thread():
        return _run(args, spec, model, design, out)


def _run(args, spec, model, design: float, out: Path) -> int:
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.output.files import require_finite
    from shfes_opt.system.plant import build_plant
    from shfes_opt.tuning import result as R
    from shfes_opt.tuning.nlp import TuningProblem, solve
    stream = None if args.quiet else sys.stderr
    if stream:
        print(f"shfes-tune: spec {spec.name}: {len(spec.plants)} plants x speeds "
              f"{', '.join(f'{s:g}' for s in spec.speeds_rpm)} rpm, {len(spec.variables)} variables",
              file=stream, flush=True)
    with stage("building the tuning problem"):
        prob = TuningProblem.build(spec, model)
    with stage("solving the tuning problem"):
        res = solve(prob, stream=stream, max_iter=args.max_iter)
    failing = [(n, g) for n, g in zip(res.names, res.g) if g > 1e-6]
    # a point meeting every constraint where IPOPT stopped short of optimality (the iteration limit, or its best
    # feasible iterate) is a usable controller, not a proven optimum: kept, and said
    usable = res.success or not failing
    if failing or not usable:
        print(f"shfes-tune: {res.status} after {res.iterations} iterations ({res.wall_s:.1f} s); "
              f"{len(failing)} constraints not met (g > 0; nothing written):")
        for n, g in sorted(failing, key=lambda r: -r[1])[:20]:
            print(f"  {n}: {g:+.4g}")
        return 1
    label = f"spec {spec.name} at {design:g} rpm"
    with stage("re-verifying the tuned controller"):
        tuned = R.tuned_controller(spec, res.theta, label)
        verification = R.verify(spec, model, tuned)
    if not verification["passed"]:
        print(f"shfes-tune: solved ({res.status}, {res.iterations} iterations) but the re-verification "
              f"over {verification['band_rpm'][0]:g}-{verification['band_rpm'][1]:g} rpm failed (nothing written):")
        for label_p, v in verification["plants"].items():
            if not v["passed"]:
                print(f"  plant {label_p}:\n{v['table']}")
        return 1
    with stage("summarising and writing the result"):
        plant = build_plant(model)
        cl_before, cl_after = build_closed_loop(plant, spec.start), build_closed_loop(plant, tuned)
        before, after = R.design_point_summary(cl_before, design), R.design_point_summary(cl_after, design)
        floors = R.spec_floors(spec)
        band = verification["band_rpm"]
        meta = {"spec": spec.name, "spec_sha256": spec.sha256, "start_controller": spec.start.name,
                "start_controller_sha256": spec.start.sha256, "model": model.name, "model_sha256": model.sha256,
                "design_speed_rpm": design, "speeds_rpm": list(spec.speeds_rpm),
                "plants": {p.label: p.factors for p in spec.plants},
                "variables": {v.name: float(x) for v, x in zip(spec.variables, res.theta[prob.free])}}
        rep = R.report(res, verification, before, after, meta)
        files = {"controller.toml": (R.claims_toml(R.claims(model, floors, band[0], band[1])) + tuned.save_toml()).encode(),
                 "report.json": R.to_json(rep), "spec.toml": Path(spec.path).read_bytes(),
                 "start-controller.toml": Path(spec.start.path).read_bytes(),
                 "model.resolved.json": R.to_json(model.resolved())}
        files.update(R.figures(cl_before, cl_after, design))
        require_finite(rep, "report.json")
        write_folder(out, files)
    sens = after.get("sensitivity_peak", {})
    if not res.success:
        print(f"shfes-tune: {res.status}: every constraint is met ({res.returned}), but optimality is not proven")
    print(f"shfes-tune: {res.status}, {res.iterations} iterations, {res.wall_s:.1f} s; worst sensitivity peak "
          f"{res.x[-1]:.3f} over {len(prob.scenarios)} scenarios; at {design:g} rpm: min damping "
          f"{after['min_damping_ratio']:.4f}, S " + ", ".join(f"{a} {sens[a]['abs']:.2f}" for a in ("theta_x", "x", "z"))
          + f"; re-verified over {band[0]:g}-{band[1]:g} rpm (fitted and exact eddy); wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
