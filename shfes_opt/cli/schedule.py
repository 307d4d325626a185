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
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from shfes_opt.inputs.data import DEFAULT_MODEL, SCHEDULE_SPEC, record_name
from shfes_opt.cli import MAX_OVERSPEED, Parser, UsageError, check_grid, check_speed, rated_rpm, run, stage
from shfes_opt.output.files import locked_out_folder, write_folder


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-schedule", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="lo", type=float, default=2500.0, help="lowest design speed [rpm] (2500)")
    p.add_argument("--to", dest="hi", type=float, default=5000.0,
                   help=f"highest design speed [rpm] (5000; at most {MAX_OVERSPEED:g} x the model's rated speed)")
    p.add_argument("--step", type=float, default=250.0, help="design-speed step [rpm] (250)")
    p.add_argument("--spec", default=str(SCHEDULE_SPEC), help="tuning specification [default: %(default)s]")
    p.add_argument("--model", default=str(DEFAULT_MODEL),
                   help=f"plant description [default: {record_name(DEFAULT_MODEL)}]")
    p.add_argument("--out", metavar="DIR", help="result folder (default: results/schedule-FROM-TO)")
    p.add_argument("--jobs", type=int, default=1, help="processes: 2 tunes the two chains at once (1)")
    p.add_argument("--max-iter", type=int, help="IPOPT iterations per design point (default: the spec's)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def _chain_worker(spec_path: str, model_path: str, name: str, rpms: list, theta0, iters: list, echo: bool):
    """One chain in a worker process (CasADi callbacks do not pickle: the problem is rebuilt there)."""
    from shfes_opt.inputs.model import load_model
    from shfes_opt.numerics.parallel import single_blas_thread
    from shfes_opt.tuning.nlp import TuningProblem
    from shfes_opt.tuning.spec import load_spec
    with single_blas_thread():
        spec = load_spec(spec_path)
        base = TuningProblem.build(spec, load_model(model_path))
        show = (lambda rpm, res: print(_progress(rpm, res, f"{name} chain"), file=sys.stderr, flush=True)) \
            if echo else None
        return _run_chain(base, spec.spread, rpms, np.asarray(theta0), iters, show)


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-schedule``: 0 written, 1 not met, 2 bad input, 3 the model could not be evaluated."""
    args = _parser().parse_args(argv)
    return run("shfes-schedule", lambda: _main(args))


def _main(args) -> int:
    from shfes_opt.analysis.check import speed_grid
    from shfes_opt.inputs.model import load_model
    from shfes_opt.tuning.spec import load_spec
    for name in ("lo", "hi", "step"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{ {'lo': 'from', 'hi': 'to'}.get(name, name)} = {v!r}: must be a finite speed > 0 "
                             "[rpm]")
    if args.hi < args.lo or (args.hi - args.lo) / args.step > 100:
        raise UsageError(f"--from {args.lo:g} --to {args.hi:g} --step {args.step:g}: need FROM <= TO and at "
                         "most 100 design points")
    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs = {args.jobs}: must be in 1..64")
    if args.max_iter is not None and not 1 <= args.max_iter <= 10000:
        raise UsageError(f"--max-iter = {args.max_iter}: must be in 1..10000")
    spec = load_spec(args.spec)
    model = load_model(args.model)
    check_speed("--to", args.hi, rated_rpm(model), positive=True)
    check_grid("the verification grid (every 10 rpm)", args.lo, args.hi, 10.0)
    out = Path(args.out) if args.out else Path("results") / f"schedule-{args.lo:g}-{args.hi:g}"
    designs = speed_grid(args.lo, args.hi, args.step)[::-1]            # top speed first
    from shfes_opt.numerics.parallel import single_blas_thread
    with locked_out_folder(out), single_blas_thread(), stage("tuning and verifying the schedule"):
        return _run(args, spec, model, designs, out)


def _run(args, spec, model, designs, out: Path) -> int:
    """Tune the design points, verify the interpolated schedule (adding design points where it falls short)
    and write the folder; 1, with nothing written, when a design point or the verification fails."""
    from shfes_opt.tuning import result as R
    t0 = time.perf_counter()
    base, results, chain_of, done = _tune_designs(args, spec, model, designs)
    if _unmet_designs(designs, results):
        return 1
    floors = R.spec_floors(spec)
    verified = _verify(args, spec, model, base, results, done, floors)
    if verified is None:
        return 1
    sched, grid, plants, verdicts, refinements = verified
    speeds = sorted(results)
    verdict = verdicts[plants[0][0]]
    rows = _per_speed_rows(plants[0][1], grid, sched)
    free = [v.name for v in spec.variables]
    idx = [spec.start.parameter_names().index(n) for n in free]
    gains_csv = _gains_csv(grid, sched, free, idx)
    per_speed_csv = _rows_csv(rows)
    body = _schedule_body(sched, speeds, floors, model)
    report = {"designs": {f"{s:g}": {"chain": chain_of[s], "status": results[s][0].status,
                                     "returned": results[s][0].returned, "iterations": results[s][0].iterations,
                                     "wall_s": results[s][0].wall_s, "worst_sensitivity_peak": float(results[s][0].x[-1])}
                          for s in speeds},
              "wall_s": time.perf_counter() - t0, "jobs": args.jobs,
              "refinements_rpm": refinements,
              "verification": {"speeds": int(grid.size), "floors": floors.describe(), "passed": True,
                               "worst": {k: float(v) for k, v in verdict.worst.items()},
                               "plants": {label: {k: float(x) for k, x in v.worst.items()}
                                          for label, v in verdicts.items()}}}
    files = {"schedule.json": R.to_json(body), "structure.toml": Path(spec.start.path).read_bytes(),
             "gains.csv": gains_csv, "per_speed.csv": per_speed_csv,
             "spec.toml": Path(spec.path).read_bytes(), "model.resolved.json": R.to_json(model.resolved()),
             "report.json": R.to_json(report)}
    files.update(_figures(grid, rows, sched, free, idx))
    write_folder(out, files)
    print(f"shfes-schedule: {len(speeds)} design points {min(speeds):g}-{max(speeds):g} rpm tuned in "
          f"{report['wall_s']:.0f} s; interpolated schedule verified every 10 rpm ({grid.size} speeds, fitted and "
          f"exact eddy): worst damping {verdict.worst['min_damping_ratio']:.4f}, sensitivity "
          f"{verdict.worst['sensitivity_peak']:.3f}; wrote {out}")
    return 0


def _tune_designs(args, spec, model, designs):
    """Build the tuning problem and tune the design points as two chains (:func:`_chains`).

    Returns ``(base, results, chain_of, done)``: the problem, ``{rpm: (result, failing constraints)}``,
    ``{rpm: chain name}``, and the callback that records a tuned point (and prints its progress line unless
    ``--quiet``), used again by the refinement.
    """
    from shfes_opt.tuning.nlp import TuningProblem
    stream = None if args.quiet else sys.stderr
    base = TuningProblem.build(spec, model)
    results, chain_of = {}, {}

    def done(rpm, res, chain, echo=True):
        if stream and echo:
            print(_progress(rpm, res, chain), file=stream, flush=True)
        results[rpm] = (res, _failing(res))
        chain_of[rpm] = chain
    done.echo = stream is not None

    _chains(designs, spec, model, base, args, done)
    return base, results, chain_of, done


def _unmet_designs(designs, results) -> bool:
    """Print the design points not met or not reached, worst constraints first; True if there are any."""
    bad = {rpm: fl for rpm, (res, fl) in results.items() if fl}
    bad.update({rpm: [] for rpm in designs if rpm not in results})
    if not bad:
        return False
    print(f"shfes-schedule: {len(bad)} of {len(designs)} design points not met (nothing written):")
    for rpm, fl in sorted(bad.items()):
        if rpm not in results:
            print(f"  {rpm:g} rpm: not reached (both chains stopped before it)")
            continue
        print(f"  {rpm:g} rpm ({results[rpm][0].status}): {_worst(fl)}")
    return True


def _verify(args, spec, model, base, results, done, floors):
    """Check the interpolated schedule every 10 rpm for every plant of the spec; where the interpolation
    between two design points falls short, add a design point midway (warm-started from the nearer
    neighbour, recorded in ``results`` by ``done``) and check the whole range again.

    Returns ``(schedule, grid, plants, verdicts, refinements)``: ``plants`` as ``[(label, closed loop)]``,
    ``verdicts`` by plant label, ``refinements`` the design speeds added [rpm]; or None (after printing the
    shortfalls) when it still falls short after ``MAX_REFINEMENTS`` rounds or a midway point cannot be met.
    """
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.analysis.check import check, speed_grid
    from shfes_opt.system.plant import build_plant
    from shfes_opt.tuning.schedule import GainSchedule
    meta = {"spec": spec.name, "spec_sha256": spec.sha256, "model_sha256": model.sha256,
            **{f"{k}_sha256": c.sha256 for k, c in (("start_high", spec.start_high), ("start_low", spec.start_low))
               if c}}
    plants = [(v.label, build_closed_loop(build_plant(v.apply(model)), spec.start)) for v in spec.plants]
    refinements: list[float] = []
    for round_ in range(MAX_REFINEMENTS + 1):
        speeds = sorted(results)
        sched = GainSchedule.from_designs(spec.start, speeds, [results[s][0].theta for s in speeds], meta)
        grid = speed_grid(min(speeds), max(speeds), 10.0)
        verdicts = {label: check(c, grid, floors, theta=sched.theta) for label, c in plants}
        short = sorted({f.speed_rpm for v in verdicts.values() for f in v.shortfalls})
        if not short:
            return sched, grid, plants, verdicts, refinements
        added = _refine(short, speeds, results, spec, base, args, done) if round_ < MAX_REFINEMENTS else []
        if added is None:                # a refinement point could not be met: _refine said which
            return None
        if not added:
            print("shfes-schedule: every design point met the spec, but the interpolated schedule fails between "
                  "them (nothing written):")
            for label, v in verdicts.items():
                if not v.passed:
                    print(f"  plant {label}:\n{v.table()}")
            return None
        refinements += added
    # not reached: the last round either passes or returns None (no refinement is tried in it)


def _per_speed_rows(cl, grid, sched) -> list[dict]:
    """One row per verification speed for the first plant: the least damping ratio, the sensitivity peaks and
    the amplifier voltage amplitudes per axis (``per_speed.csv`` and the figures)."""
    from shfes_opt.components.bearing import AXIS_NAMES
    from shfes_opt.analysis.metrics import speed_metrics
    rows = []
    for rpm in grid:
        m = speed_metrics(cl, rpm, sched.theta(rpm))
        row = {"speed_rpm": float(rpm), "min_damping_ratio": m.min_damping_ratio}
        row.update({f"sensitivity_{AXIS_NAMES[p.channel]}": p.peak_abs for p in m.peaks})
        row.update({f"v_amp_{a}_v": float(m.harmonic.amplitude["v_amp"][k]) for k, a in enumerate(AXIS_NAMES)})
        rows.append(row)
    return rows


def _gains_csv(grid, sched, free, idx) -> bytes:
    """``gains.csv``: the interpolated free parameters (names ``free``, indices ``idx`` in the tuning vector)
    at every verification speed."""
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow(["speed_rpm"] + free)
    for rpm in grid:
        w.writerow([f"{rpm:g}"] + [f"{v:.10g}" for v in sched.theta(rpm)[idx]])
    return text.getvalue().encode()


def _rows_csv(rows: list[dict]) -> bytes:
    """``per_speed.csv`` from :func:`_per_speed_rows`."""
    text = io.StringIO()
    dw = csv.DictWriter(text, fieldnames=list(rows[0]))
    dw.writeheader()
    dw.writerows(rows)
    return text.getvalue().encode()


def _schedule_body(sched, speeds, floors, model) -> dict:
    """``schedule.json``: the schedule with its structure file and the claims it was verified for (on `model`)."""
    from shfes_opt.tuning import result as R
    return dict(sched.to_json(), structure_file="structure.toml",
                claims=R.claims(model, floors, min(speeds), max(speeds)))


#: rounds of adding a design point midway where the interpolated schedule falls short
MAX_REFINEMENTS = 2


def _refine(short, speeds, results, spec, base, args, done) -> list[float] | None:
    """Tune a design point midway in every design interval holding a speed that falls short (warm-started
    from the interval's end nearer to its first such speed); the new speeds ([] when no interval can be split),
    or None, after saying so, when an added point cannot be met."""
    from shfes_opt.tuning.nlp import solve
    from shfes_opt.tuning.spec import speeds_around
    added = []
    for a, b in zip(speeds[:-1], speeds[1:]):
        inside = [s for s in short if a < s < b]
        mid = 10.0 * round((a + b) / 20.0)
        if not inside or mid in (a, b):
            continue
        near = a if inside[0] - a <= b - inside[0] else b
        res = solve(base.retarget(speeds_around(mid, spec.spread), results[near][0].theta), stream=None,
                    max_iter=args.max_iter or spec.neighbour_max_iter)
        done(mid, res, f"refinement from {near:g}")
        if not _ok(res):
            print(f"shfes-schedule: the interpolated schedule fails between {a:g} and {b:g} rpm, and the design "
                  f"point added at {mid:g} rpm is not met ({res.status}; nothing written): {_worst(_failing(res))}")
            return None
        added.append(mid)
    return added


def _worst(failing: list) -> str:
    """The four worst of ``(name, value)`` constraints as 'quantity at scenario +value' (names 'scenario: qty')."""
    return "; ".join(f"{n.split(': ')[1]} at {n.split(': ')[0]} {g:+.3g}"
                     for n, g in sorted(failing, key=lambda r: -r[1])[:4])


def _failing(res) -> list:
    return [(n, g) for n, g in zip(res.names, res.g) if g > 1e-6]


def _ok(res) -> bool:
    """A design point counts when every constraint holds (optimal, or where IPOPT stopped short of it)."""
    return not _failing(res)


def _progress(rpm, res, chain: str) -> str:
    return (f"shfes-schedule: {rpm:g} rpm ({chain}): {res.status}, {res.iterations} iterations, {res.wall_s:.1f} s, "
            f"worst peak {res.x[-1]:.3f}, {len(_failing(res))} constraints not met")


def _run_chain(base, spread, rpms, theta, iters, on_point=None) -> list:
    """Tune ``rpms`` in order, each warm-started from the previous result; stop after the first that fails.
    Returns [(rpm, result), ...]."""
    from shfes_opt.tuning.nlp import solve
    from shfes_opt.tuning.spec import speeds_around
    out = []
    for rpm, n in zip(rpms, iters):
        res = solve(base.retarget(speeds_around(rpm, spread), theta), stream=None, max_iter=n)
        out.append((rpm, res))
        if on_point is not None:
            on_point(rpm, res)
        if not _ok(res):
            break
        theta = res.theta
    return out


def _chains(designs, spec, model, base, args, done) -> None:
    """Tune the design points (``designs``: top speed first) as two neighbour chains that meet.

    The *down* chain tunes the upper half from the top speed down, starting from the spec's ``start_high`` (else
    its start); the *up* chain (when the spec names ``start_low``) the lower half from the lowest speed up, from
    that start. Each point is warm-started from its chain's previous one. The halves are fixed, so the schedule
    does not depend on which process finishes first. Where a chain stops at a point it cannot meet, the other
    chain, if it reached its end, carries on from there through the points left. ``--jobs 2`` runs the two
    halves in two processes; the hand-over runs in this one.
    """
    top = spec.start_high or spec.start
    n_up = len(designs) // 2 if spec.start_low is not None and len(designs) > 1 else 0
    plans = [("down", list(designs[:len(designs) - n_up]), top.pack(), spec.start_high is not None)]
    if n_up:
        plans.append(("up", list(designs[len(designs) - n_up:][::-1]), spec.start_low.pack(), False))

    def iterations(count: int, warm: bool) -> list:
        """max_iter from a cold start, neighbour_max_iter from a controller that meets the goals nearby (a
        neighbour, or start_high); --max-iter for all."""
        if args.max_iter is not None:
            return [args.max_iter] * count
        return [spec.neighbour_max_iter if warm else spec.max_iter] + [spec.neighbour_max_iter] * (count - 1)

    jobs = [(name, rpms, theta, iterations(len(rpms), warm)) for name, rpms, theta, warm in plans]
    if args.jobs == 1 or len(jobs) == 1:
        runs = [_run_chain(base, spec.spread, rpms, theta, iters,
                           lambda rpm, res, name=name: done(rpm, res, f"{name} chain"))
                for name, rpms, theta, iters in jobs]
    else:
        with ProcessPoolExecutor(max_workers=len(jobs)) as pool:
            futs = [pool.submit(_chain_worker, spec.path, str(model.path), name, rpms, theta, iters, done.echo)
                    for name, rpms, theta, iters in jobs]
            runs = [f.result() for f in futs]
        for (name, *_), got in zip(jobs, runs):
            for rpm, res in got:
                done(rpm, res, f"{name} chain", echo=False)
    # the hand-over: a chain that stopped short leaves its failed point and those after it to the other one,
    # if that one reached its end; it carries on from there (each chain stops after its first failure)
    complete = [len(got) == len(rpms) and _ok(got[-1][1]) for (_, rpms, _, _), got in zip(jobs, runs)]
    for k in range(len(jobs) if len(jobs) == 2 else 0):
        if complete[k] or not complete[1 - k]:
            continue
        left, other = jobs[k][1][len(runs[k]) - 1:], jobs[1 - k][0]
        _run_chain(base, spec.spread, left[::-1], runs[1 - k][-1][1].theta, iterations(len(left), True),
                   lambda rpm, res: done(rpm, res, f"{other} chain"))


#: Panels of ``gains.png``: (title, test on a free parameter's name, plotted relative to its top-speed value).
_GAIN_PANELS = (("PD gains (Eq. 21) and cross feedback (Eqs. 22-23)", lambda n: n.endswith((".p", ".d")), True),
                ("lead stages (Eq. 24)", lambda n: ".lead." in n, True),
                ("notch shapes (Eq. 26)", lambda n: ".notch." in n and not n.endswith(".depth"), True),
                ("notch depths (1 = the paper's full notch)", lambda n: n.endswith(".depth"), False))


def _gains_figure(grid, th: np.ndarray, free: list[str], design_rpm) -> bytes:
    """``gains.png``: the interpolated free parameters ``th`` (speeds x parameters) in one panel per kind, gains
    relative to their top-speed value, notch depths as they are (a depth near 0 has no useful ratio); thin lines
    at the design speeds."""
    from matplotlib.figure import Figure
    from shfes_opt.output.files import png_bytes
    from shfes_opt.tuning.result import FIGURE_DPI
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for ax, (title, member, relative) in zip(axes, _GAIN_PANELS):
        for j, name in enumerate(free):
            if member(name):
                ax.plot(grid, th[:, j] / th[-1, j] if relative else th[:, j], label=name)
        for rpm in design_rpm:
            ax.axvline(rpm, color="0.8", lw=0.6, zorder=0)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("value / value at the top speed" if relative else "depth [-]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    for ax in axes[2:]:
        ax.set_xlabel("speed [rpm]")
    fig.suptitle("gain schedule (thin lines: design speeds)")
    return png_bytes(fig, FIGURE_DPI)


def _figures(grid, rows, sched, free, idx) -> dict[str, bytes]:
    from matplotlib.figure import Figure
    from shfes_opt.output.files import png_bytes
    from shfes_opt.tuning.result import FIGURE_DPI
    out = {"gains.png": _gains_figure(grid, np.array([sched.theta(r)[idx] for r in grid]), free, sched.design_rpm)}
    for key, ylabel, fname in (("min_damping_ratio", "least damping ratio (poles < 1 kHz)", "damping.png"),
                               ("sensitivity", "ISO 14839-3 sensitivity peak", "sensitivity.png"),
                               ("v_amp", "amplifier voltage amplitude [V]", "amplifiers.png")):
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        for col in rows[0]:
            if col.startswith(key) and not col.endswith(("_y", "y_v", "theta_y", "theta_y_v")):
                ax.plot(grid, [r[col] for r in rows], label=col)
        ax.set_xlabel("speed [rpm]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        out[fname] = png_bytes(fig, FIGURE_DPI)
    return out


if __name__ == "__main__":
    sys.exit(main())
