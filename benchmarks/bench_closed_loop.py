"""Benchmark: the real closed loop (default model, MIMO baseline), as the analysis and the check use it.

Figures, each the median of ``--repeats`` runs in this process:

1. a 101-speed closed-loop eigenvalue sweep (0..5000 rpm): CasADi linearisation + dense ``eigvals`` per speed;
2. the sensitivity of all five axes on 2000 frequencies at 5000 rpm: ``FrequencyEvaluator`` (one eigen-
   decomposition, then a cheap evaluation per frequency) against two baselines run once on the same matrices,
   python-control's ``frequency_response`` and a dense ``numpy.linalg.solve`` per frequency;
3. one closed-loop build (plant already built) and one linearisation.

    OPENBLAS_NUM_THREADS=1 python3 benchmarks/bench_closed_loop.py [--repeats 5]

On a shared 2-core machine threaded OpenBLAS slows the dense kernels many times over: pin it to one thread.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import control
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import timed  # noqa: E402

from shfes_opt.analysis.closed import sweep  # noqa: E402
from shfes_opt.analysis.freq import FrequencyEvaluator  # noqa: E402
from shfes_opt.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.control.controller import load_controller  # noqa: E402
from shfes_opt.model import RPM, load_model  # noqa: E402
from shfes_opt.plant import build_plant  # noqa: E402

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
    t_lin101, mats = timed(lambda: [np.array(cl.linear_function(s * RPM, theta)[0]) for s in speeds], args.repeats)
    t_eig, _ = timed(lambda: [np.linalg.eigvals(a) for a in mats], args.repeats)
    t_sweep, _ = timed(lambda: sweep(cl, speeds), args.repeats)
    print(f"101 linearisations                         {t_lin101:8.3f} s")
    print(f"101 dense eigvals ({cl.n} states)            {t_eig:8.3f} s   ({t_eig / 101 * 1e3:.1f} ms each)")
    print(f"101-speed Campbell sweep (with whirl labels, eigenvectors) {t_sweep:8.3f} s")

    d = lin.input_slice("d_in")
    a, b, c, dd = lin.A, lin.B[:, d], lin.C["e"], lin.D["e"][:, d]
    w = 2 * np.pi * np.logspace(-1, np.log10(5000), 2000)
    t_fast, h_fast = timed(lambda: FrequencyEvaluator(a, b, c, dd)(w), args.repeats)
    t0 = time.perf_counter()
    sys_ = control.ss(a, b, c, dd)
    h_pc = np.moveaxis(control.frequency_response(sys_, w).complex, -1, 0)
    t_pc = time.perf_counter() - t0
    t0 = time.perf_counter()
    eye = np.eye(a.shape[0])
    h_dense = np.array([c @ np.linalg.solve(1j * wk * eye - a, b) + dd for wk in w])
    t_dense = time.perf_counter() - t0
    err = np.abs(h_fast - h_dense).max() / np.abs(h_dense).max()
    print("sensitivity 5x5 on 2000 frequencies:")
    print(f"  shfes_opt FrequencyEvaluator, median     {t_fast:8.3f} s   (max rel. diff. to dense {err:.1e})")
    print(f"  python-control frequency_response, once  {t_pc:8.3f} s   ({t_pc / t_fast:.0f}x slower)")
    print(f"  dense solve per frequency, once          {t_dense:8.3f} s   ({t_dense / t_fast:.0f}x slower)")
    print(f"  python-control vs dense, max rel. diff.  {np.abs(h_pc - h_dense).max() / np.abs(h_dense).max():.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
