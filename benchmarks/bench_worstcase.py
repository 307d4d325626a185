"""Benchmark: the worst-case search (issue 17, item 2 and its speed goal: under 2 minutes per controller over its
band), against the full eigenvalue derivatives in this process.

Target ``results/tune-5000/controller.toml`` over its claimed band (4750-5250 rpm), the shipped
``tuning/uncertainty.toml`` (26 parameters) and the goals of ``tuning/full-speed.toml`` (15 rows). Figures:

1. the one-off costs: the parametric loop's build (``build_parametric_loop``) and its derivative functions
   (``LoopRows``);
2. one evaluation (every row's value and exact gradient in the 26 parameters at one point and speed), medians of
   ``--repeats`` at random points of the box: with the eigenvalue derivatives formed for the weighted poles only
   (``LoopRows(selective=True)``, the search's) and for every pole (``selective=False``, the baseline), their
   ratio, and the largest difference of the gradients;
3. one row's whole search (``search(..., rows=(min_decay,))``: nominal sweep, corners, local NLP), wall time and
   evaluations.

BLAS runs on one thread, as in the commands. The load average is printed at the start and the end.

    python benchmarks/bench_worstcase.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from timing import timed

from shfes_opt.analysis.check import speed_grid
from shfes_opt.analysis.worstcase import LoopRows, search
from shfes_opt.inputs.data import DATA, DEFAULT_SPEC
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.system.parametric import build_parametric_loop
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.common import as_controller
from shfes_opt.workflows.worstcase import GUARD_ROW, SEARCH_STEP_RPM


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    with single_blas_thread():
        unc = load_uncertainty(DATA / "tuning" / "uncertainty.toml")
        model = load_model(unc.model_path())
        ctrl = as_controller(DATA / "results" / "tune-5000" / "controller.toml")
        goals = load_spec(DEFAULT_SPEC).goals
        t = time.perf_counter()
        loop = build_parametric_loop(model, unc, ctrl)
        t_build = time.perf_counter() - t
        t = time.perf_counter()
        fast = LoopRows(loop, lambda rpm: ctrl.pack(), goals)
        t_rows = time.perf_counter() - t
        full = LoopRows(loop, lambda rpm: ctrl.pack(), goals, selective=False)
        print(f"1. parametric loop build {t_build:.1f} s; the rows' derivative functions {t_rows:.1f} s (once)")
        points = unc.sample(args.repeats, 0)
        it = iter(range(10**9))
        t_fast, _ = timed(lambda: fast(points[next(it) % len(points)], 4800.0), args.repeats)
        it = iter(range(10**9))
        t_full, _ = timed(lambda: full(points[next(it) % len(points)], 4800.0), args.repeats)
        diff = max(float(np.abs(fast(p, 4800.0)[1] - full(p, 4800.0)[1]).max()) for p in points[:2])
        print(f"2. one evaluation (15 rows, 26 parameters): {1e3 * t_fast:.0f} ms with the weighted poles' "
              f"derivatives, {1e3 * t_full:.0f} ms with every pole's (baseline); ratio {t_full / t_fast:.1f}x; "
              f"largest gradient difference {diff:.2g}")
        names = fast.names
        speeds = speed_grid(4750.0, 5250.0, SEARCH_STEP_RPM)
        r = names.index(GUARD_ROW)
        t = time.perf_counter()
        (w,), n = search(fast, names, unc.lo, unc.hi, unc.nominal(), speeds, rows=(r,))
        print(f"3. one row's search ({GUARD_ROW}): {time.perf_counter() - t:.1f} s, {n} evaluations; worst found "
              f"{w.value:+.4g} at {w.speed_rpm:g} rpm ({w.stage})")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
