"""Benchmark: the certificate between grid speeds (``shfes-check --certify``, issue 20 item 4) against the grid
check of the same range in this process.

Target ``results/tune-5000/controller.toml`` on its claimed model over its claimed 4750-5250 rpm every 10 rpm
(51 intervals): the grid check (every floor, exact eddy at every speed), and the certificate with rate 0 and with
the decay floor 0.5 1/s; wall times (medians of ``--repeats``), the time an interval, and the largest bound.

    python benchmarks/bench_certify.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os

from timing import timed

from shfes_opt.analysis.certify import certify
from shfes_opt.analysis.check import check, speed_grid
from shfes_opt.inputs.data import DATA
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.workflows.check import plan_check
from shfes_opt.workflows.common import as_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    with single_blas_thread():
        plan = plan_check(DATA / "results" / "tune-5000" / "controller.toml", claimed=True)
        cl = build_closed_loop(build_plant(as_model(plan.model_file)), plan.controller)
        grid = speed_grid(4750.0, 5250.0, 10.0)
        t_grid, res = timed(lambda: check(cl, grid, plan.floors), args.repeats)
        print(f"grid check, {grid.size} speeds (baseline): {t_grid:.2f} s ({1e3 * t_grid / grid.size:.0f} ms a speed); "
              f"worst max Re {res.worst['max_real_part']:.4f} 1/s")
        for rate in (0.0, 0.5):
            t, cert = timed(lambda: certify(cl, grid, rate_per_s=rate), args.repeats)
            n = len(cert.intervals)
            print(f"certificate, rate {rate:g} 1/s: {t:.2f} s for {n} intervals ({1e3 * t / n:.0f} ms each; "
                  f"{t / t_grid:.1f}x the grid check); holds: {cert.held}; largest bound "
                  f"{max(iv.edge_per_s for iv in cert.intervals) - rate:.4f} 1/s")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
