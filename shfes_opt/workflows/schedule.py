"""A gain schedule over a speed range, tuned design point by design point and verified every 10 rpm between
them (``shfes-schedule``'s folder).

The design points are tuned as two neighbour chains that meet: the upper half down from the top speed (from the
spec's ``start_high``, else its start) and, when the spec names ``start_low``, the lower half up from the lowest
speed (from that start); each point is warm-started from its chain's previous point, and the spec's gain-change
weight pulls it towards that neighbour. Where one chain stops at a point it cannot meet, the other carries on
through the points left (``jobs=2``: the two halves in two processes; the halves are fixed, so the result does
not depend on which finishes first). The interpolated schedule (:mod:`shfes_opt.tuning.schedule`) is then checked
every 10 rpm over the whole range for every plant of the spec with its floors, fitted and exact eddy response;
where it falls short between two design points, a design point is added midway (warm-started from the nearer
one) and the range checked again (at most two rounds). The schedule that passes is then checked on every corner
of the spec's box of plants that the optimiser did not see (14 of the 16 corners of ``[plants] scale``), every
:data:`CORNER_STEP_RPM`, with the same floors (every goal of the spec); a corner that falls short is reported
(``report.json``: ``verification.corners``) and, with ``require_corners``, fails the schedule.
"""

from __future__ import annotations

import csv
import io
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, TextIO

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.analysis.check import CheckResult, Floors, check, speed_grid, worst_over
from shfes_opt.analysis.metrics import speed_metrics
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.inputs.data import SCHEDULE_SPEC
from shfes_opt.inputs.model import ModelParams
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import csv_bytes, json_bytes, png_bytes
from shfes_opt.system.closedloop import ClosedLoop, build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning import nlp
from shfes_opt.tuning.claims import claims, spec_floors
from shfes_opt.tuning.nlp import SolveResult, TuningProblem
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.tuning.spec import TuningSpec, load_spec, speeds_around
from shfes_opt.workflows.common import PathLike, Result, as_model, require_speed
from shfes_opt.workflows.tune import NotMet

#: Rounds of adding a design point midway where the interpolated schedule falls short.
MAX_REFINEMENTS = 2
#: Most design points of one schedule.
MAX_DESIGN_POINTS = 101
#: Grid step of the corners' verification [rpm]. Assumed: coarser than the spec's plants' 10 rpm, because 14
#: corners every 10 rpm over 2500-5000 rpm (3,514 checks, about 150 s) would add 40 % to a 6-minute run, every
#: 50 rpm (714, about 30 s) under 10 %; the spec's own plants keep the full 10 rpm grid, where the refinement
#: needs it. (The committed schedule holds every floor on all 16 corners every 50 rpm.)
CORNER_STEP_RPM = 50.0


@dataclass(frozen=True)
class ScheduleResult(Result):
    """A schedule run: every design point's solve, the interpolated schedule and its verification.

    ``passed`` is True when every design point met the spec and the interpolated schedule met every floor
    every 10 rpm on every plant of the spec; otherwise ``failure`` holds the lines that say why.
    """

    spec: TuningSpec
    model: ModelParams
    designs_rpm: tuple[float, ...]
    points: dict[float, SolveResult]
    chain_of: dict[float, str]
    wall_s: float
    jobs: int
    refinements_rpm: tuple[float, ...] = ()
    gains: GainSchedule | None = None
    grid_rpm: np.ndarray | None = field(default=None, repr=False)
    verdicts: dict[str, CheckResult] | None = field(default=None, repr=False)
    floors: Floors | None = None
    failure: tuple[str, ...] = ()
    nominal_loop: ClosedLoop | None = field(default=None, repr=False)
    #: the corners of the spec's box not among its plants, checked every ``corner_step_rpm`` (by label)
    corner_verdicts: dict[str, CheckResult] | None = field(default=None, repr=False)
    corner_step_rpm: float | None = None
    require_corners: bool = False
    #: claims beyond the range, floors and model (a robust schedule's uncertainty box and worst plants)
    extra_claims: dict = field(default_factory=dict, repr=False)

    @property
    def failing_corners(self) -> list[str]:
        """The corners of the spec's box where the schedule falls short of a floor."""
        return [label for label, v in (self.corner_verdicts or {}).items() if not v.passed]

    @property
    def passed(self) -> bool:
        return not self.failure and self.gains is not None

    @property
    def speeds_rpm(self) -> list[float]:
        """The design speeds tuned [rpm], refinements included, increasing."""
        return sorted(self.points)

    @property
    def worst(self) -> dict:
        """The worst values over the verification grids of every plant checked (the spec's and the corners')."""
        return worst_over({**self.verdicts, **(self.corner_verdicts or {})})[0]

    @property
    def claims(self) -> dict:
        speeds = self.speeds_rpm
        return {**claims(self.model, self.floors, min(speeds), max(speeds)), **self.extra_claims}

    def _free(self) -> tuple[list[str], list[int]]:
        free = [v.name for v in self.spec.variables]
        return free, [self.spec.start.parameter_names().index(n) for n in free]

    def rows(self) -> list[dict]:
        """``per_speed.csv``: the nominal plant's least damping, sensitivity peaks and voltage amplitudes every
        10 rpm."""
        return _per_speed_rows(self.nominal_loop, self.grid_rpm, self.gains)

    def summary(self) -> dict:
        """``report.json``: each design point's solve, the wall time, the refinements and the verification."""
        pts = self.points
        verdicts = self.verdicts or {}
        corners = self.corner_verdicts or {}
        return {"designs": {f"{s:g}": {"chain": self.chain_of[s], "status": pts[s].status,
                                       "returned": pts[s].returned, "iterations": pts[s].iterations,
                                       "guarded_points": pts[s].guarded_points, "wall_s": pts[s].wall_s,
                                       "worst_sensitivity_peak": float(pts[s].x[-1])}
                            for s in self.speeds_rpm},
                "wall_s": self.wall_s, "jobs": self.jobs, "refinements_rpm": list(self.refinements_rpm),
                "verification": {"speeds": int(self.grid_rpm.size) if self.grid_rpm is not None else 0,
                                 "floors": self.floors.describe() if self.floors else None, "passed": self.passed,
                                 "worst": _numbers(self.worst) if verdicts else None,
                                 "worst_plant": worst_over({**verdicts, **corners})[1] if verdicts else None,
                                 "plants": {label: _numbers(v.worst) for label, v in verdicts.items()},
                                 "plants_passed": {label: v.passed for label, v in verdicts.items()},
                                 "corners": {"count": len(corners), "step_rpm": self.corner_step_rpm,
                                             "speeds": int(speed_grid(min(self.speeds_rpm), max(self.speeds_rpm),
                                                                      self.corner_step_rpm).size)
                                             if corners else 0,
                                             "required": self.require_corners, "failing": self.failing_corners,
                                             "plants": {label: {"passed": v.passed, "shortfalls": len(v.shortfalls),
                                                                "worst": _numbers(v.worst),
                                                                "table": None if v.passed else v.table()}
                                                        for label, v in corners.items()}}}}

    def schedule_json(self) -> dict:
        """``schedule.json``: the schedule with its structure file and the claims it was verified for."""
        return dict(self.gains.to_dict(), structure_file="structure.toml", claims=self.claims)

    def files(self) -> dict[str, bytes]:
        if not self.passed:
            raise NotMet("the schedule did not meet its spec; nothing to save: " + " ".join(self.failure[:1]))
        free, idx = self._free()
        rows = self.rows()
        out = {"schedule.json": json_bytes(self.schedule_json()),
               "structure.toml": _read(self.spec.start.path),
               "gains.csv": _gains_csv(self.grid_rpm, self.gains, free, idx), "per_speed.csv": csv_bytes(rows),
               "spec.toml": _read(self.spec.path), "model.resolved.json": json_bytes(self.model.resolved()),
               "report.json": json_bytes(self.summary())}
        out.update({n: png_bytes(f) for n, f in _figures(self.grid_rpm, rows, self.gains, free,
                                                                        idx).items()})
        return out

    def plot(self) -> dict[str, Figure]:
        """``gains.png``, ``damping.png``, ``sensitivity.png``, ``amplifiers.png``."""
        if not self.passed:
            raise NotMet("the schedule did not meet its spec; nothing to plot")
        free, idx = self._free()
        return _figures(self.grid_rpm, self.rows(), self.gains, free, idx)


def _numbers(d: dict) -> dict:
    """JSON has no infinity or NaN: non-finite numbers become null."""
    return {k: (float(v) if np.isfinite(v) else None) for k, v in d.items()}


def _read(path: str) -> bytes:
    with open(path, "rb") as fh:
        return fh.read()


@single_blas_thread()
def schedule(from_rpm: float = 2500.0, to_rpm: float = 5000.0, step_rpm: float = 250.0, *,
             spec: TuningSpec | PathLike = SCHEDULE_SPEC, model: ModelParams | PathLike | None = None,
             jobs: int = 1, max_iter: int | None = None, progress: TextIO | None = None,
             require_corners: bool = False, warm: GainSchedule | None = None) -> ScheduleResult:
    """Tune a gain schedule over ``from_rpm``..``to_rpm`` [rpm] with design points every ``step_rpm`` [rpm] and
    verify it every 10 rpm.

    Parameters
    ----------
    from_rpm, to_rpm, step_rpm : float
        The design speeds [rpm] (the top speed is tuned first).
    spec : TuningSpec or path
        The schedule's specification (default: the shipped ``tuning/schedule.toml``).
    model : ModelParams or path, optional
        Plant description (default: the shipped model).
    jobs : int
        Processes: 2 tunes the two chains at once.
    max_iter : int, optional
        IPOPT iterations per design point (default: the spec's).
    progress : text stream, optional
        Where a line per tuned design point is printed (None: quiet).
    require_corners : bool
        Fail a schedule that falls short on a corner of the spec's box (default: report it).
    warm : GainSchedule, optional
        Warm starts (default: the spec's ``start_schedule``, if any): its design speeds in ``from_rpm``..``to_rpm``
        (which must be two of them; ``step_rpm`` is then unused) are the design points, each tuned from its own
        point with the spec's ``neighbour_max_iter`` (no chain: the points are independent, ``jobs`` processes
        share them).

    Returns
    -------
    ScheduleResult
        ``passed`` and ``failure`` say whether it met the spec; ``save(folder)`` writes ``shfes-schedule``'s folder.
    """
    spec = spec if isinstance(spec, TuningSpec) else load_spec(spec)
    model = as_model(model)
    for name, v in (("from_rpm", from_rpm), ("to_rpm", to_rpm), ("step_rpm", step_rpm)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r}: must be a finite speed > 0 [rpm]")
    if to_rpm < from_rpm or (to_rpm - from_rpm) / step_rpm > MAX_DESIGN_POINTS - 1:
        raise ValueError(f"from_rpm {from_rpm:g}, to_rpm {to_rpm:g}, step_rpm {step_rpm:g}: need from_rpm <= to_rpm "
                         f"and at most {MAX_DESIGN_POINTS - 1} steps")
    if not 1 <= jobs <= 64:
        raise ValueError(f"jobs = {jobs}: must be in 1..64")
    if max_iter is not None and not 1 <= max_iter <= 10000:
        raise ValueError(f"max_iter = {max_iter}: must be in 1..10000")
    require_speed("to_rpm", to_rpm, model, positive=True)
    warm = spec.start_schedule if warm is None else warm
    if warm is None:
        designs = speed_grid(from_rpm, to_rpm, step_rpm)[::-1]        # top speed first
    else:
        designs = np.array([d for d in warm.design_rpm[::-1] if from_rpm - 1e-9 <= d <= to_rpm + 1e-9])
        if designs.size == 0 or designs[0] != to_rpm or designs[-1] != from_rpm:
            raise ValueError(f"from_rpm {from_rpm:g}, to_rpm {to_rpm:g}: the warm-start schedule's design points "
                             f"({', '.join(f'{d:g}' for d in warm.design_rpm)} rpm) must include both ends")
    t0 = time.perf_counter()
    base = TuningProblem.build(spec, model)
    points: dict[float, SolveResult] = {}
    chain_of: dict[float, str] = {}

    def done(rpm: float, res: SolveResult, chain: str, echo: bool = True) -> None:
        if progress is not None and echo:
            print(_progress(rpm, res, chain), file=progress, flush=True)
        points[rpm] = res
        chain_of[rpm] = chain

    if warm is None:
        _chains(designs, spec, model, base, jobs, max_iter, done, progress is not None)
    else:
        _warm_points(designs, spec, model, base, warm, jobs, max_iter, done, progress is not None)
    partial = dict(spec=spec, model=model, designs_rpm=tuple(float(d) for d in designs), points=points,
                   chain_of=chain_of, jobs=jobs)
    unmet = _unmet_designs(designs, points)
    if unmet:
        return ScheduleResult(**partial, wall_s=time.perf_counter() - t0, failure=tuple(unmet))
    floors = spec_floors(spec)
    sched, grid, plants, verdicts, refinements, failure = _verify(spec, model, base, points, done, floors, max_iter)
    corners = None if failure else _verify_corners(spec, model, sched, floors)
    bad = [label for label, v in (corners or {}).items() if not v.passed]
    if require_corners and bad:
        head = (f"shfes-schedule: the schedule falls short on {len(bad)} corners of the spec's box (every "
                f"{CORNER_STEP_RPM:g} rpm; nothing written):")
        failure = [head] + [f"  corner {label}:\n{corners[label].table()}" for label in bad]
    return ScheduleResult(**partial, wall_s=time.perf_counter() - t0, refinements_rpm=tuple(refinements),
                          gains=None if failure else sched, grid_rpm=grid, verdicts=verdicts, floors=floors,
                          failure=tuple(failure), nominal_loop=plants[0][1], corner_verdicts=corners,
                          corner_step_rpm=CORNER_STEP_RPM if corners else None, require_corners=require_corners)


def _warm_points(designs, spec, model, base, warm: GainSchedule, jobs: int, max_iter: int | None, done,
                 echo: bool) -> None:
    """Tune every design point from the warm schedule's own point there (``neighbour_max_iter`` iterations, or
    ``max_iter``): independent solves, in ``jobs`` processes as contiguous groups of speeds (each builds the
    problem once), so the result does not depend on ``jobs``."""
    iters = max_iter or spec.neighbour_max_iter
    thetas = [warm.theta(rpm) for rpm in designs]
    groups = [list(g) for g in np.array_split(np.arange(len(designs)), min(jobs, len(designs))) if g.size]
    if len(groups) == 1:
        for rpm, th in zip(designs, thetas):
            done(float(rpm), nlp.solve(base.retarget(speeds_around(rpm, spec.spread), th), stream=None,
                                       max_iter=iters), "warm start")
        return
    with ProcessPoolExecutor(max_workers=len(groups)) as pool:
        futs = [pool.submit(_warm_worker, spec, model, [float(designs[i]) for i in g], [thetas[i] for i in g],
                            iters, echo) for g in groups]
        for f in futs:
            for rpm, res in f.result():
                done(rpm, res, "warm start", echo=False)


def _warm_worker(spec: TuningSpec, model: ModelParams, rpms: list, thetas: list, iters: int, echo: bool) -> list:
    """One group of warm-started design points in a worker process (the problem is rebuilt there)."""
    with single_blas_thread():
        base = TuningProblem.build(spec, model)
        out = []
        for rpm, th in zip(rpms, thetas):
            res = nlp.solve(base.retarget(speeds_around(rpm, spec.spread), np.asarray(th)), stream=None,
                            max_iter=iters)
            if echo:
                print(_progress(rpm, res, "warm start"), file=sys.stderr, flush=True)
            out.append((rpm, res))
        return out


def _verify_corners(spec: TuningSpec, model: ModelParams, sched: GainSchedule, floors: Floors) -> dict:
    """The schedule checked on every corner of the spec's box that is not one of its plants (those have the full
    grid already), every :data:`CORNER_STEP_RPM` over the design range; by corner label."""
    seen = [p.factors for p in spec.plants]
    lo, hi = min(sched.design_rpm), max(sched.design_rpm)
    grid = speed_grid(lo, hi, CORNER_STEP_RPM)
    return {v.label: check(build_closed_loop(build_plant(v.apply(model)), spec.start), grid, floors,
                           theta=sched.theta)
            for v in spec.corners if v.factors not in seen}


def _unmet_designs(designs, points: dict) -> list[str]:
    """The lines naming the design points not met or not reached, worst constraints first ([] if none)."""
    bad = {rpm: res.failing() for rpm, res in points.items() if res.failing()}
    bad.update({rpm: [] for rpm in designs if rpm not in points})
    if not bad:
        return []
    lines = [f"shfes-schedule: {len(bad)} of {len(designs)} design points not met (nothing written):"]
    for rpm, fl in sorted(bad.items()):
        if rpm not in points:
            lines.append(f"  {rpm:g} rpm: not reached (both chains stopped before it)")
            continue
        lines.append(f"  {rpm:g} rpm ({points[rpm].status}): {_worst(fl)}")
    return lines


def _verify(spec, model, base, points, done, floors, max_iter):
    """Check the interpolated schedule every 10 rpm for every plant of the spec; where the interpolation
    between two design points falls short, add a design point midway (warm-started from the nearer
    neighbour, recorded in ``points`` by ``done``) and check the whole range again.

    Returns ``(schedule, grid, plants, verdicts, refinements, failure)``: ``plants`` as ``[(label, closed
    loop)]``, ``verdicts`` by plant label, ``refinements`` the design speeds added [rpm], ``failure`` the lines
    that say why it falls short ([] when it passes) after ``MAX_REFINEMENTS`` rounds or when a midway point
    cannot be met.
    """
    meta = {"spec": spec.name, "spec_sha256": spec.sha256, "model_sha256": model.sha256,
            **{f"{k}_sha256": c.sha256 for k, c in (("start_high", spec.start_high), ("start_low", spec.start_low))
               if c},
            **({"start_schedule_sha256": spec.start_schedule.meta.get("file_sha256")} if spec.start_schedule else {})}
    plants = [(v.label, build_closed_loop(build_plant(v.apply(model)), spec.start)) for v in spec.plants]
    refinements: list[float] = []
    for round_ in range(MAX_REFINEMENTS + 1):
        speeds = sorted(points)
        sched = GainSchedule.from_designs(spec.start, speeds, [points[s].theta for s in speeds], meta)
        grid = speed_grid(min(speeds), max(speeds), 10.0)
        verdicts = {label: check(c, grid, floors, theta=sched.theta) for label, c in plants}
        short = sorted({f.speed_rpm for v in verdicts.values() for f in v.shortfalls})
        if not short:
            return sched, grid, plants, verdicts, refinements, []
        added, failure = (_refine(short, speeds, points, spec, base, max_iter, done) if round_ < MAX_REFINEMENTS
                          else ([], []))
        if failure:
            return sched, grid, plants, verdicts, refinements, failure
        if not added:
            lines = ["shfes-schedule: every design point met the spec, but the interpolated schedule fails between "
                     "them (nothing written):"]
            lines += [f"  plant {label}:\n{v.table()}" for label, v in verdicts.items() if not v.passed]
            return sched, grid, plants, verdicts, refinements, lines
        refinements += added
    raise AssertionError("not reached: the last round passes or fails")      # pragma: no cover


def _refine(short, speeds, points, spec, base, max_iter, done) -> tuple[list[float], list[str]]:
    """Tune a design point midway in every design interval holding a speed that falls short (warm-started
    from the interval's end nearer to its first such speed). Returns the new speeds ([] when no interval can be
    split) and, when an added point cannot be met, the line that says so (else [])."""
    added = []
    for a, b in zip(speeds[:-1], speeds[1:]):
        inside = [s for s in short if a < s < b]
        mid = 10.0 * round((a + b) / 20.0)
        if not inside or mid in (a, b):
            continue
        near = a if inside[0] - a <= b - inside[0] else b
        res = nlp.solve(base.retarget(speeds_around(mid, spec.spread), points[near].theta), stream=None,
                        max_iter=max_iter or spec.neighbour_max_iter)
        done(mid, res, f"refinement from {near:g}")
        if res.failing():
            return added, [f"shfes-schedule: the interpolated schedule fails between {a:g} and {b:g} rpm, and the "
                           f"design point added at {mid:g} rpm is not met ({res.status}; nothing written): "
                           f"{_worst(res.failing())}"]
        added.append(mid)
    return added, []


def _worst(failing: list) -> str:
    """The four worst of ``(name, value)`` constraints as 'quantity at scenario +value' (names 'scenario: qty')."""
    return "; ".join(f"{n.split(': ')[1]} at {n.split(': ')[0]} {g:+.3g}"
                     for n, g in sorted(failing, key=lambda r: -r[1])[:4])


def _progress(rpm, res, chain: str) -> str:
    return (f"shfes-schedule: {rpm:g} rpm ({chain}): {res.status}, {res.iterations} iterations, {res.wall_s:.1f} s, "
            f"worst peak {res.x[-1]:.3f}, {len(res.failing())} constraints not met")


def _run_chain(base, spread, rpms, theta, iters, on_point: Callable | None = None) -> list:
    """Tune ``rpms`` in order, each warm-started from the previous result; stop after the first that fails.
    Returns [(rpm, result), ...]."""
    out = []
    for rpm, n in zip(rpms, iters):
        res = nlp.solve(base.retarget(speeds_around(rpm, spread), theta), stream=None, max_iter=n)
        out.append((rpm, res))
        if on_point is not None:
            on_point(rpm, res)
        if res.failing():
            break
        theta = res.theta
    return out


def _chain_worker(spec: TuningSpec, model: ModelParams, name: str, rpms: list, theta0, iters: list, echo: bool):
    """One chain in a worker process (CasADi callbacks do not pickle: the problem is rebuilt there)."""
    with single_blas_thread():
        base = TuningProblem.build(spec, model)
        show = (lambda rpm, res: print(_progress(rpm, res, f"{name} chain"), file=sys.stderr, flush=True)) \
            if echo else None
        return _run_chain(base, spec.spread, rpms, np.asarray(theta0), iters, show)


def _chains(designs, spec, model, base, jobs: int, max_iter: int | None, done, echo: bool) -> None:
    """Tune the design points (``designs``: top speed first) as two neighbour chains that meet.

    The *down* chain tunes the upper half from the top speed down, starting from the spec's ``start_high`` (else
    its start); the *up* chain (when the spec names ``start_low``) the lower half from the lowest speed up, from
    that start. Each point is warm-started from its chain's previous one. The halves are fixed, so the schedule
    does not depend on which process finishes first. Where a chain stops at a point it cannot meet, the other
    chain, if it reached its end, carries on from there through the points left. ``jobs=2`` runs the two
    halves in two processes; the hand-over runs in this one.
    """
    top = spec.start_high or spec.start
    n_up = len(designs) // 2 if spec.start_low is not None and len(designs) > 1 else 0
    plans = [("down", list(designs[:len(designs) - n_up]), top.pack(), spec.start_high is not None)]
    if n_up:
        plans.append(("up", list(designs[len(designs) - n_up:][::-1]), spec.start_low.pack(), False))

    def iterations(count: int, warm: bool) -> list:
        """max_iter from a cold start, neighbour_max_iter from a controller that meets the goals nearby (a
        neighbour, or start_high); ``max_iter`` for all when given."""
        if max_iter is not None:
            return [max_iter] * count
        return [spec.neighbour_max_iter if warm else spec.max_iter] + [spec.neighbour_max_iter] * (count - 1)

    chains = [(name, rpms, theta, iterations(len(rpms), warm)) for name, rpms, theta, warm in plans]
    if jobs == 1 or len(chains) == 1:
        runs = [_run_chain(base, spec.spread, rpms, theta, iters,
                           lambda rpm, res, name=name: done(rpm, res, f"{name} chain"))
                for name, rpms, theta, iters in chains]
    else:
        with ProcessPoolExecutor(max_workers=len(chains)) as pool:
            futs = [pool.submit(_chain_worker, spec, model, name, rpms, theta, iters, echo)
                    for name, rpms, theta, iters in chains]
            runs = [f.result() for f in futs]
        for (name, *_), got in zip(chains, runs):
            for rpm, res in got:
                done(rpm, res, f"{name} chain", echo=False)
    # the hand-over: a chain that stopped short leaves its failed point and those after it to the other one,
    # if that one reached its end; it carries on from there (each chain stops after its first failure)
    complete = [len(got) == len(rpms) and not got[-1][1].failing() for (_, rpms, _, _), got in zip(chains, runs)]
    for k in range(len(chains) if len(chains) == 2 else 0):
        if complete[k] or not complete[1 - k]:
            continue
        left, other = chains[k][1][len(runs[k]) - 1:], chains[1 - k][0]
        _run_chain(base, spec.spread, left[::-1], runs[1 - k][-1][1].theta, iterations(len(left), True),
                   lambda rpm, res: done(rpm, res, f"{other} chain"))


def _per_speed_rows(cl, grid, sched) -> list[dict]:
    """One row per verification speed for the first plant: the least damping ratio, the sensitivity peaks and
    the amplifier voltage amplitudes per axis (``per_speed.csv`` and the figures)."""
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


#: Panels of ``gains.png``: (title, test on a free parameter's name, plotted relative to its top-speed value).
_GAIN_PANELS = (("PD gains (Eq. 21) and cross feedback (Eqs. 22-23)", lambda n: n.endswith((".p", ".d")), True),
                ("lead stages (Eq. 24)", lambda n: ".lead." in n, True),
                ("notch shapes (Eq. 26)", lambda n: ".notch." in n and not n.endswith(".depth"), True),
                ("notch depths (1 = the paper's full notch)", lambda n: n.endswith(".depth"), False))


def _gains_figure(grid, th: np.ndarray, free: list[str], design_rpm) -> Figure:
    """``gains.png``: the interpolated free parameters ``th`` (speeds x parameters) in one panel per kind, gains
    relative to their top-speed value, notch depths as they are (a depth near 0 has no useful ratio); thin lines
    at the design speeds."""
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
    return fig


def _figures(grid, rows, sched, free, idx) -> dict[str, Figure]:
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
        out[fname] = fig
    return out
