"""Benchmark: the sensitivity peak search's pruned zoom (``diagonal_peaks``' default :data:`PRUNE`) against zooming
every candidate (``prune=None``, the previous code path), in this process.

Target: the committed chain schedule ``results/schedule-2500-5000/schedule.json`` on the default model, every
``--step`` rpm over 2500-5000 rpm, BLAS on one thread. Figures (medians of ``--repeats``):

1. ``diagonal_peaks`` alone at every speed of the grid (the loop's modal transfer built once per speed, outside
   the timing), pruned and full, their ratio, and the largest relative difference of any channel's peak;
2. the whole check (``check`` with the schedule's claimed floors, fitted and exact eddy) over the grid, with the
   pruned and the full zoom, per speed and their ratio: what a Monte Carlo draw of the schedule costs, less its
   plant build.

    python benchmarks/bench_peaks.py [--step 50] [--repeats 3]
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import timed  # noqa: E402

from shfes_opt.analysis import metrics  # noqa: E402
from shfes_opt.analysis.check import check, speed_grid  # noqa: E402
from shfes_opt.analysis.metrics import SENS_BAND_HZ, modal_form_of  # noqa: E402
from shfes_opt.inputs.model import load_model  # noqa: E402
from shfes_opt.numerics import modal  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.system.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402
from shfes_opt.tuning.schedule import load_schedule  # noqa: E402
from shfes_opt.units import RPM  # noqa: E402
from shfes_opt.workflows.check import plan_check  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCHEDULE = ROOT / "results" / "schedule-2500-5000" / "schedule.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--step", type=float, default=50.0, help="speed step [rpm] (50: 51 speeds)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    sched = load_schedule(SCHEDULE)
    cl = build_closed_loop(build_plant(load_model()), sched.structure)
    grid = speed_grid(2500.0, 5000.0, args.step)
    kw = dict(w_min=2 * np.pi * SENS_BAND_HZ[0], w_max=2 * np.pi * SENS_BAND_HZ[1], n=400)
    cases = []
    for rpm in grid:
        lin = cl.linearize(rpm * RPM, sched.theta(rpm))
        d = lin.input_slice("d_in")
        form = modal_form_of(cl, lin)
        cases.append((form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d]), form.poles()))

    def peaks(prune):
        return [modal.diagonal_peaks(tr, poles, prune=prune, **kw) for tr, poles in cases]

    t_new, fast = timed(lambda: peaks(modal.PRUNE), args.repeats)
    t_old, full = timed(lambda: peaks(None), args.repeats)
    diff = max(abs(a.peak_abs / b.peak_abs - 1) for fa, fb in zip(fast, full) for a, b in zip(fa, fb))
    n = grid.size
    print(f"1. diagonal_peaks at {n} speeds: pruned {1e3 * t_new / n:.2f} ms a speed, full zoom (baseline) "
          f"{1e3 * t_old / n:.2f} ms: {t_old / t_new:.1f}x; largest peak difference {diff:.1e} (relative)")

    plan = plan_check(str(SCHEDULE), claimed=True)
    full_zoom = functools.partial(modal.diagonal_peaks, prune=None)
    t_check, _ = timed(lambda: check(cl, grid, plan.floors, theta=sched.theta), args.repeats)
    metrics.diagonal_peaks = full_zoom
    try:
        t_base, _ = timed(lambda: check(cl, grid, plan.floors, theta=sched.theta), args.repeats)
    finally:
        metrics.diagonal_peaks = modal.diagonal_peaks
    print(f"2. check with the claimed floors at {n} speeds: {1e3 * t_check / n:.1f} ms a speed, with the full zoom "
          f"(baseline) {1e3 * t_base / n:.1f} ms: {t_base / t_check:.2f}x")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    with single_blas_thread():
        main()
