"""Benchmark: the worst-case search (issue 17, item 2 and its speed goal: under 2 minutes per controller over its
band), each figure against a baseline in this process.

Target ``results/tune-5000/controller.toml`` over its claimed band (4750-5250 rpm), or any controller or schedule
with ``--target`` (the box and range of its claims, as ``shfes-worst``); the shipped ``tuning/uncertainty.toml``
(26 parameters) and the target's spec's goals (15 rows). Figures:

1. the one-off costs: the parametric loop's build (``build_parametric_loop``) and its derivative functions
   (``LoopRows``);
2. one evaluation at random points of the box (medians of ``--repeats``):
   a. every row's value and exact gradient in the 26 parameters, the eigenvalue derivatives formed for the
      weighted poles only (``LoopRows(selective=True)``, the search's) against every pole (``selective=False``),
      and the largest difference of their gradients;
   b. the values alone (``LoopRows.values``: no derivative formed), which the search's sweeps, corners and
      pooling use, against the full evaluation;
   c. the sensitivity rows' peaks refined by Newton's method (the search's) against the tuner's four-level zoom
      (``MaxSensitivity(newton=False)``), values only, and their largest difference;
   d. the contraction ``l dA_p r`` of every pole the goals weight, by the stacked CSR of ``SparseDerivative``
      against the COO sum it replaced (a gather of every nonzero and a sparse matrix of the parameters, written
      out below as the baseline), and their largest difference;
3. the whole search (``search``: nominal sweep, corners, local NLP, pooling; no verification), wall time, the
   evaluations and those with the gradient; with ``--baseline`` also the search as it was before the values-only
   evaluations and Newton's peaks (every evaluation with its gradient, the zoom), same process.

BLAS runs on one thread, as in the commands. The load average is printed at the start and the end.

    python benchmarks/bench_worstcase.py [--repeats 5] [--target results/schedule-2500-5000/schedule.json]
                                         [--baseline]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np
import scipy.sparse as sp
from timing import timed

from shfes_opt.analysis.worstcase import LoopRows, search
from shfes_opt.inputs.data import DATA
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.tuning.derivatives import eigen_vectors
from shfes_opt.tuning.goals import MaxSensitivity
from shfes_opt.workflows.robust import DEFAULT_UNCERTAINTY
from shfes_opt.workflows.worstcase import GUARD_ROW, SEARCH_STEP_RPM, _prepare


def coo_contract(sd, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The baseline contraction: every nonzero's term gathered, summed per parameter by a sparse matrix."""
    to_par = sp.csr_matrix((sd.values, (sd.par, np.arange(sd.par.size))), shape=(sd.n_par, sd.par.size))
    terms = left[:, sd.rows] * right[sd.cols, :].T
    return np.asarray(to_par @ terms.T).T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--target", default=str(DATA / "results" / "tune-5000" / "controller.toml"))
    ap.add_argument("--baseline", action="store_true", help="also the whole search the way it was before")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    with single_blas_thread():
        t = time.perf_counter()
        unc, plan, tspec, rows, speeds = _prepare(args.target, DEFAULT_UNCERTAINTY, None, None, None, 10.0,
                                                  SEARCH_STEP_RPM, True)
        t_prep = time.perf_counter() - t
        loop, theta_of_rpm = rows.loop, rows.theta_of_rpm
        lo, hi, nominal = unc.lo, unc.hi, unc.nominal()
        full = LoopRows(loop, theta_of_rpm, tspec.goals, selective=False)
        zoom = LoopRows(loop, theta_of_rpm, tspec.goals)
        zoom.goals = tuple(dataclasses.replace(g, newton=False) if isinstance(g, MaxSensitivity) else g
                           for g in zoom.goals)
        print(f"1. {args.target}: box {unc.name} x{unc.scale:g}, {len(rows.names)} rows, {len(unc.keys)} parameters, "
              f"{speeds.size} search speeds {speeds[0]:g}..{speeds[-1]:g} rpm; the parametric loop and the rows' "
              f"derivative functions {t_prep:.1f} s (once)")
        points = unc.sample(args.repeats, 0)
        rpm = float(speeds[len(speeds) // 2])

        def each(fn):
            it = iter(range(10**9))
            return timed(lambda: fn(points[next(it) % len(points)], rpm), args.repeats)[0]

        t_sel, t_all, t_val, t_zoom = each(rows), each(full), each(rows.values), each(zoom.values)
        diff = max(float(np.abs(rows(p, rpm)[1] - full(p, rpm)[1]).max()) for p in points[:2])
        same = all(np.array_equal(rows.values(p, rpm), rows(p, rpm)[0]) for p in points[:2])
        dz = max(float(np.abs(rows.values(p, rpm) - zoom.values(p, rpm)).max()) for p in points[:2])
        print(f"2a. one evaluation with the gradient at {rpm:g} rpm: {1e3 * t_sel:.0f} ms with the weighted poles' "
              f"eigenvalue derivatives, {1e3 * t_all:.0f} ms with every pole's (baseline): {t_all / t_sel:.1f}x; "
              f"largest gradient difference {diff:.2g}")
        print(f"2b. the values alone: {1e3 * t_val:.0f} ms against {1e3 * t_sel:.0f} ms with the gradient: "
              f"{t_sel / t_val:.1f}x; values {'equal bit for bit' if same else 'DIFFERENT'}")
        print(f"2c. the values with Newton's peaks {1e3 * t_val:.0f} ms, with the zoom's {1e3 * t_zoom:.0f} ms "
              f"(baseline): {t_zoom / t_val:.1f}x; largest row difference {dz:.2g} (the zoom counts a maximum "
              "twice where two candidates stop apart on it)")
        # 2d: the contraction, on the poles the goals weight at one point
        ev = rows._case(points[0], rpm, True)
        d_a = ev.d["A"]
        pairs = [eigen_vectors(blk) for blk in ev.form.blocks]
        t_csr = timed(lambda: [d_a.contract(left, right) for right, left in pairs], args.repeats)[0]
        t_coo = timed(lambda: [coo_contract(d_a, left, right) for right, left in pairs], args.repeats)[0]
        dc = max(float(np.abs(d_a.contract(left, right) - coo_contract(d_a, left, right)).max()
                       / np.abs(coo_contract(d_a, left, right)).max()) for right, left in pairs)
        n_pole = sum(r.shape[1] for r, _ in pairs)
        print(f"2d. l dA_p r for all {n_pole} block poles ({d_a.values.size} nonzeros of dA in "
              f"{d_a.touched.size} of {d_a.shape[0]} rows): stacked CSR {1e3 * t_csr:.1f} ms, COO sum "
              f"{1e3 * t_coo:.1f} ms (baseline): {t_coo / t_csr:.1f}x; largest relative difference {dc:.2g}")
        guard = rows.names.index(GUARD_ROW)
        runs = [("the search", rows)]
        if args.baseline:
            runs.append(("the search as before (every evaluation with its gradient, the zoom's peaks)",
                         lambda x, s: zoom(x, s)))
        found = {}
        for what, evaluator in runs:
            t = time.perf_counter()
            found[what], n = search(evaluator, rows.names, lo, hi, nominal, speeds, guard=guard)
            dt = time.perf_counter() - t
            worst = max(found[what], key=lambda w: w.value)
            print(f"3. {what}: {dt:.1f} s, {n} evaluations ({dt / n * 1e3:.0f} ms each); worst row {worst.name} "
                  f"{worst.value:+.4g} at {worst.speed_rpm:g} rpm; with the build {dt + t_prep:.1f} s "
                  "(goal: 2 minutes)")
        if args.baseline:
            a, b = (found[w] for w, _ in runs)
            same = [p.name for p, q in zip(a, b) if np.array_equal(p.x, q.x)]
            print(f"   the same worst plant for {len(same)} of {len(a)} rows; per row, worst found (stage) by the "
                  "search / as before:")
            for p, q in zip(a, b):
                print(f"     {p.name:20s} {p.value:+.6g} ({p.stage}) / {q.value:+.6g} ({q.stage})")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
