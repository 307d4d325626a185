"""Benchmark: the real closed loop (default model, MIMO baseline), as the analysis and the check use it.

Figures, each the median of ``--repeats`` runs in this process: one plant build, one closed-loop build, one
linearisation, and the 101-speed Campbell sweep (eigenvectors and whirl labels, dense). The eigenvalue sweep,
the check and the sensitivity against python-control are in ``bench_check.py``.

    OPENBLAS_NUM_THREADS=1 python3 benchmarks/bench_closed_loop.py [--repeats 5]

On a shared 2-core machine threaded OpenBLAS slows the dense kernels many times over: pin it to one thread.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import timed  # noqa: E402

from shfes_opt.analysis.metrics import campbell  # noqa: E402
from shfes_opt.system.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.control.controller import load_controller  # noqa: E402
from shfes_opt.inputs.model import load_model  # noqa: E402
from shfes_opt.units import RPM  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]



def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    plant = build_plant(load_model())
    t_plant = time.perf_counter() - t0
    ctrl = load_controller(ROOT / "tuning" / "baseline-mimo.toml")
    t_cl, cl = timed(lambda: build_closed_loop(plant, ctrl), args.repeats)
    theta = ctrl.pack()
    t_lin, lin = timed(lambda: cl.linearize(5000 * RPM, theta), args.repeats)
    print(f"closed loop: {cl.n} states ({cl.n_plant} plant + {cl.n_controller} controller)")
    print(f"plant build (once)                         {t_plant:8.3f} s")
    print(f"closed-loop build, median                  {t_cl:8.3f} s")
    print(f"linearisation at one speed, median         {t_lin * 1e3:8.2f} ms")

    speeds = np.linspace(0, 5000, 101)
    t_sweep, _ = timed(lambda: campbell(cl, speeds), args.repeats)
    print(f"101-speed Campbell sweep (with whirl labels, eigenvectors) {t_sweep:8.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
