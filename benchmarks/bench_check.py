"""Benchmark: the pole-margin check and its parts, against the previous code path run in the same process.

Figures (default model, MIMO baseline, BLAS pinned to one thread by threadpoolctl as the commands do):

1. the 101-speed eigenvalue sweep (0..5000 rpm): linearisation plus all eigenvalues per speed.
   Baseline: CasADi DM -> ndarray conversion of A and dense ``eigvals`` (the previous code).
   Now: scattered nonzeros and ``block_eigvals`` on the quarter-turn symmetry blocks (commutation verified at
   every speed).
2. ``check`` over 0..5000 rpm every 10 rpm (501 speeds) with every floor: stability (fitted and exact eddy),
   damping, ISO zone, amplifier headroom. Baseline: the previous per-speed evaluation (dense eigvals,
   Schur-based ``sensitivity_peaks`` on 400 frequencies with scalar refinement, dense harmonic solves, no
   exact-eddy verification), timed on 21 of the 501 speeds and scaled to 501 (it would take minutes); and the
   same check with ``jobs=2`` against one process.
3. the exact-eddy verification at 5000 rpm (argument-principle count and Newton refinement);
4. the diagonal sensitivity (5 axes, 2000 frequencies, 5000 rpm) as modal sums over the symmetry blocks,
   against the previous ``FrequencyEvaluator`` (one dense eigendecomposition), a dense solve per frequency and
   python-control's ``frequency_response``.

    python benchmarks/bench_check.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import control
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference_freq import FrequencyEvaluator, sensitivity_peaks  # noqa: E402
from timing import timed  # noqa: E402

from shfes_opt.analysis.metrics import SENS_BAND_HZ, harmonic_amplitudes, modal_form_of  # noqa: E402
from shfes_opt.numerics.modal import block_eigvals  # noqa: E402
from shfes_opt.analysis.check import Floors, check, speed_grid  # noqa: E402
from shfes_opt.system.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.control.controller import load_controller  # noqa: E402
from shfes_opt.system.exact_eddy import exact_verdict  # noqa: E402
from shfes_opt.inputs.model import load_model  # noqa: E402
from shfes_opt.units import RPM  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402
from shfes_opt.system.symmetry import closed_loop_basis  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]



def old_speed_metrics(cl, rpm: float) -> None:
    """The previous per-speed evaluation (dense algebra throughout, fitted eddy model only)."""
    lin = cl.linearize(rpm * RPM)
    lam = np.linalg.eigvals(lin.A)
    if lam.real.max() >= 0:
        return
    d = lin.input_slice("d_in")
    with warnings.catch_warnings():      # its Schur route's 1e-6-level self-check warnings, as the old code did
        warnings.simplefilter("ignore", RuntimeWarning)
        sensitivity_peaks(lin.A, lin.B[:, d], lin.C["e"], lin.D["e"][:, d], w_min=2 * np.pi * SENS_BAND_HZ[0],
                          w_max=2 * np.pi * SENS_BAND_HZ[1], n=400)
    harmonic_amplitudes(cl, lin)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--eddy-order", type=int, help="force the eddy fit order (6 gives the 240-state loop)")
    args = ap.parse_args(argv)
    with single_blas_thread():
        model = load_model()
        plant = build_plant(model if args.eddy_order is None else model.with_eddy_order(args.eddy_order))
        cl = build_closed_loop(plant, load_controller(ROOT / "tuning" / "baseline-mimo.toml"))
        theta = cl.controller.pack()
        print(f"closed loop: {cl.n} states; medians of {args.repeats} runs unless said")
        speeds = np.linspace(0, 5000, 101)

        def sweep_old():
            return [np.linalg.eigvals(np.array(cl.linear_function(s * RPM, theta)[0], dtype=float)) for s in speeds]

        def sweep_new():
            out = []
            for s in speeds:
                a = cl.system_matrix(s * RPM, theta)
                out.append(block_eigvals(a, closed_loop_basis(cl, a)))
            return out

        t_old, lam_old = timed(sweep_old, args.repeats)
        t_new, lam_new = timed(sweep_new, args.repeats)
        err = max(np.abs(np.sort_complex(a) - np.sort_complex(b)).max() / np.abs(a).max()
                  for a, b in zip(lam_old, lam_new))
        print("1. 101-speed eigenvalue sweep (linearise + all eigenvalues)")
        print(f"   previous (DM -> ndarray, dense eigvals)  {t_old:7.3f} s")
        print(f"   symmetry blocks                          {t_new:7.3f} s   ({t_old / t_new:.1f}x faster; "
              f"eigenvalues agree to {err:.1e} relative)")

        grid = speed_grid(0, 5000, 10)
        sub = grid[::25]
        t_sub, _ = timed(lambda: [old_speed_metrics(cl, s) for s in sub], 1)
        t_old_check = t_sub / sub.size * grid.size
        t0 = time.perf_counter()
        res = check(cl, grid, Floors())
        t_check = time.perf_counter() - t0
        print(f"2. check 0..5000 rpm every 10 rpm ({grid.size} speeds), every floor, exact eddy at every speed (once)")
        print(f"   previous per-speed evaluation, {sub.size} speeds scaled to {grid.size}  {t_old_check:7.1f} s "
              f"({t_sub / sub.size * 1e3:.0f} ms a speed, fitted eddy only)")
        print(f"   now                                      {t_check:7.1f} s   ({t_old_check / t_check:.1f}x faster; "
              f"{t_check / grid.size * 1e3:.0f} ms a speed; {len(res.shortfalls)} shortfalls)")
        t0 = time.perf_counter()
        res2 = check(cl, grid, Floors(), jobs=2)
        t_two = time.perf_counter() - t0
        same = res2.shortfalls == res.shortfalls and all(
            np.array_equal(res2.per_speed[k], v, equal_nan=True) for k, v in res.per_speed.items())
        print(f"   jobs=2 (two forked processes)            {t_two:7.1f} s   ({t_check / t_two:.2f}x the one process; "
              f"result {'identical' if same else 'DIFFERENT'})")

        lin = cl.linearize(5000 * RPM)
        form = modal_form_of(cl, lin)
        t_ex, ex = timed(lambda: exact_verdict(lin, form, plant.eddy_fits, 5000.0), args.repeats)
        t_form, _ = timed(lambda: modal_form_of(cl, lin), args.repeats)
        print("3. exact-eddy verification at 5000 rpm")
        print(f"   count + Newton refinement                {t_ex * 1e3:7.1f} ms  (+ modal form {t_form * 1e3:.1f} ms;"
              f" max Re fitted {ex.fitted_max_real_part:.4f}, exact {ex.max_real_part:.4f} 1/s)")
        d = lin.input_slice("d_in")
        a, b, c, dd = lin.A, lin.B[:, d], lin.C["e"], lin.D["e"][:, d]
        w = 2 * np.pi * np.logspace(-1, np.log10(5000), 2000)
        t_modal, h_modal = timed(lambda: modal_form_of(cl, lin).transfer(c, b, dd).diagonal(1j * w), args.repeats)
        t_fe, _ = timed(lambda: FrequencyEvaluator(a, b, c, dd).diagonal(w), args.repeats)
        t0 = time.perf_counter()
        eye = np.eye(a.shape[0])
        h_dense = np.array([np.diag(c @ np.linalg.solve(1j * wk * eye - a, b) + dd) for wk in w])
        t_dense = time.perf_counter() - t0
        t0 = time.perf_counter()
        h_pc = np.moveaxis(control.frequency_response(control.ss(a, b, c, dd), w).complex, -1, 0)
        t_pc = time.perf_counter() - t0
        err = np.abs(h_modal - h_dense).max() / np.abs(h_dense).max()
        print("4. diagonal sensitivity, 5 axes x 2000 frequencies at 5000 rpm")
        print(f"   modal sums (incl. the modal form)        {t_modal * 1e3:7.1f} ms  (max rel. diff. to dense {err:.1e})")
        print(f"   previous FrequencyEvaluator              {t_fe * 1e3:7.1f} ms  ({t_fe / t_modal:.0f}x slower)")
        print(f"   dense solve per frequency, once          {t_dense * 1e3:7.1f} ms  ({t_dense / t_modal:.0f}x slower)")
        print(f"   python-control frequency_response, once  {t_pc * 1e3:7.1f} ms  ({t_pc / t_modal:.0f}x slower; "
              f"max rel. diff. to dense {np.abs(np.einsum('skk->sk', h_pc) - h_dense).max() / np.abs(h_dense).max():.1e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
