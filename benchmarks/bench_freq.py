"""Benchmark: frequency response of a 300-state, 5x5 stiff system on 2000 frequencies.

Times what the package uses, the modal sums of :mod:`shfes_opt.numerics.modal` (``modal_form(A)`` once, then
``ModalForm.transfer(C, B, D)`` evaluated at ``jw``; here on one dense block, as for a loop without a symmetry),
against two baselines on the same system in the same process: python-control's state-space evaluation and a
dense ``numpy.linalg.solve`` per frequency (``tests/reference_freq.py``), and reports the largest discrepancy of
each against the dense solve. The modal form's cost is counted in the modal figure.

    python3 benchmarks/bench_freq.py [--states 300] [--freqs 2000] [--repeats 5] [--seed 0]

The system mimics the flywheel closed loop: modal 2x2 blocks with natural frequencies from 1 to
1e5 rad/s and damping ratios from 1e-3 to 0.3, half of them duplicated (x/y symmetry gives repeated
eigenvalues), mixed by a dense similarity transform of condition number 10.

On a 2-core machine with another busy process, threaded OpenBLAS slows every dense kernel here by
10-30x; run with OPENBLAS_NUM_THREADS=1 for stable figures.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import control
import numpy as np
import scipy.linalg as sla

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference_freq import dense_freqresp  # noqa: E402
from timing import timed  # noqa: E402

from shfes_opt.numerics.modal import modal_form  # noqa: E402


def build_system(n: int, n_io: int, seed: int):
    """Random stable (A, B, C, D) with lightly damped and repeated modes."""
    rng = np.random.default_rng(seed)
    n_pairs = n // 2
    n_unique = (n_pairs + 1) // 2
    wn = 10 ** rng.uniform(0, 5, n_unique)
    zeta = 10 ** rng.uniform(-3, math.log10(0.3), n_unique)
    blocks = []
    for k in range(n_pairs):
        j = k % n_unique  # the second half repeats the first: exactly repeated eigenvalues
        wd = wn[j] * math.sqrt(1 - zeta[j] ** 2)
        blocks.append(np.array([[-zeta[j] * wn[j], wd], [-wd, -zeta[j] * wn[j]]]))
    if n % 2:
        blocks.append(np.array([[-wn[0]]]))
    Am = sla.block_diag(*blocks)
    Q1, _ = np.linalg.qr(rng.standard_normal((n, n)))
    Q2, _ = np.linalg.qr(rng.standard_normal((n, n)))
    T = Q1 @ np.diag(np.logspace(0, 1, n)) @ Q2
    A = T @ Am @ np.linalg.inv(T)
    B = rng.standard_normal((n, n_io))
    C = rng.standard_normal((n_io, n))
    D = rng.standard_normal((n_io, n_io))
    return A, B, C, D



def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=300, help="number of states n [-]")
    parser.add_argument("--io", type=int, default=5, help="inputs = outputs [-]")
    parser.add_argument("--freqs", type=int, default=2000, help="number of frequencies [-]")
    parser.add_argument("--repeats", type=int, default=5, help="runs for the median of freqresp [-]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    A, B, C, D = build_system(args.states, args.io, args.seed)
    w = np.logspace(math.log10(0.1 * 2 * math.pi), math.log10(2e4 * 2 * math.pi), args.freqs)  # 0.1 Hz..20 kHz
    form = modal_form(A)
    cond = np.linalg.cond(form.blocks[0].V)
    print(f"system: n={args.states}, {args.io}x{args.io}, {args.freqs} frequencies; "
          f"eigenvector condition {cond:.3g}")
    print(f"max Re(lambda) = {np.linalg.eigvals(A).real.max():.3g} 1/s; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, cpus={os.cpu_count()}")

    t_modal, H_modal = timed(lambda: modal_form(A).transfer(C, B, D)(1j * w), args.repeats)
    t_diag, h_diag = timed(lambda: modal_form(A).transfer(C, B, D).diagonal(1j * w), args.repeats)
    t0 = time.perf_counter()
    H_ctrl = np.moveaxis(control.ss(A, B, C, D)(1j * w), 2, 0)
    t_ctrl = time.perf_counter() - t0
    t0 = time.perf_counter()
    H_dense = dense_freqresp(A, B, C, D, w)
    t_dense = time.perf_counter() - t0

    def err(H, ref=H_dense):
        return float(np.max(np.abs(H - ref)) / np.max(np.abs(ref)))

    rows = [(f"modal sums, full {args.io}x{args.io} (incl. modal form), median of {args.repeats}", t_modal,
             f"max err {err(H_modal):.1e}"),
            (f"modal sums, diagonal only (incl. modal form), median of {args.repeats}", t_diag,
             f"max err {err(h_diag, np.einsum('skk->sk', H_dense)):.1e}"),
            (f"python-control {control.__version__} ss(1j w), one run", t_ctrl, f"max err {err(H_ctrl):.1e}"),
            ("dense solve per frequency (reference_freq), one run", t_dense, "")]
    for label, sec, note in rows:
        print(f"{label + ':':58s} {sec:8.3f} s   {note}".rstrip())
    print(f"speed-up of the modal sums: {t_ctrl / t_modal:.1f}x over python-control, {t_dense / t_modal:.1f}x "
          "over dense")
    print("(max err: largest |H - H_dense| over all entries and frequencies, relative to max |H_dense|)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
