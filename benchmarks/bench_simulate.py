"""Speed of the sampled-data nonlinear closed loop at 5000 rpm (tuned MIMO controller), against CasADi's CVODES
and scipy's solve_ivp on the same plant, controller and inputs, in this process.

    python benchmarks/bench_simulate.py [--seconds 1] [--repeats 3] [--reference-seconds 0.02]

1. Accuracy: the fast scheme (exact-modal, 1 and 2 plant steps per sample) against CVODES at rtol 1e-10 over
   ``--reference-seconds`` (runout and imbalance switched on at t = 0 and a tilt of 0.2 mrad: the amplifiers
   saturate, the hard case) - the largest error of the coil currents and the rotor's motion, relative to each
   signal's peak.
2. Speed: the fast scheme's median wall time for ``--seconds`` of the fullspeed scenario (build and compile
   excluded, reported apart), the real-time factor; CVODES and solve_ivp (Radau, BDF, LSODA with CasADi's exact
   Jacobian; RK45 explicit) at the tolerance that reaches the fast scheme's accuracy, timed on the reference
   window and scaled to one second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import timed  # noqa: E402

from shfes_opt.control.controller import load_controller  # noqa: E402
from shfes_opt.inputs.model import load_model  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402
from shfes_opt.sim.loop import LoopSettings, SampledLoop  # noqa: E402
from shfes_opt.sim.reference import reference_run  # noqa: E402
from shfes_opt.sim.prepare import prepare, settled_sensors  # noqa: E402
from shfes_opt.sim.run import RunInputs, run  # noqa: E402
from shfes_opt.sim.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
W = 5000 * 2 * np.pi / 60


def _error(ts, ref) -> float:
    return max(float(np.max(np.abs(ts[k] - ref[k])) / np.max(np.abs(ref[k]))) for k in ("i_coil", "q_rotor"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference-seconds", type=float, default=0.02)
    args = ap.parse_args()
    model = load_model()
    ctrl = load_controller(ROOT / "results" / "tune-5000" / "controller.toml")
    with single_blas_thread():
        t0 = time.perf_counter()
        plant = build_plant(model)
        t_plant = time.perf_counter() - t0

        # ---- accuracy on the hard case --------------------------------------------------------------------
        x0 = np.zeros(plant.layout.n)
        x0[plant.layout["rotor_q"].start] = 2e-4
        hard = RunInputs(args.reference_seconds, lambda t: np.full_like(t, W), lambda t: W * np.asarray(t),
                         lambda t: np.zeros((np.size(t), 5)), settled_sensors(plant, x0))
        loop_ref = SampledLoop(plant, ctrl, model.catcher, LoopSettings(jit=False, unroll=50))
        ref = reference_run(loop_ref, hard, rtol=1e-10, atol=1e-13)
        print(f"reference: CVODES rtol 1e-10 over {args.reference_seconds:g} s: {ref.wall_s:.2f} s wall; "
              f"saturated samples {100 * np.mean(np.any(ref['sat_voltage'] > 0, axis=1)):.0f} %")
        errors = {}
        for m in (1, 2, 4):
            ts = run(SampledLoop(plant, ctrl, model.catcher, LoopSettings(jit=False, unroll=50, substeps=m)), hard)
            errors[m] = _error(ts, ref)
            print(f"  exact-modal, {m} plant step(s) per sample: max relative error {errors[m]:.2e}")
        target = errors[1]

        # ---- the fast scheme's speed on the scenario -------------------------------------------------------
        scen = load_scenario(ROOT / "tuning" / "fullspeed.toml")
        t0 = time.perf_counter()
        loop, inputs, scen = prepare(scen, model, ctrl, duration_s=args.seconds)
        loop.chunk_function(loop.settings.unroll)
        t_build = time.perf_counter() - t0
        cpu0 = time.process_time()
        wall, ts = timed(lambda: run(loop, inputs), args.repeats)
        cpu = (time.process_time() - cpu0) / args.repeats
        fast_rt = args.seconds / wall
        print(f"exact-modal (JIT, {loop.settings.unroll} samples a call): {args.seconds:g} s simulated in {wall:.3f} s "
              f"(median of {args.repeats}) = {fast_rt:.1f}x real time (CPU time {cpu:.3f} s a run: "
              f"{args.seconds / cpu:.1f}x per CPU second); plant build {t_plant:.1f} s, loop build and compile "
              f"{t_build:.1f} s (once); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

        # ---- adaptive integrators at the same accuracy -----------------------------------------------------
        rows = []
        for method in ("cvodes", "Radau", "BDF", "LSODA", "RK45"):
            best = None
            for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
                t0 = time.perf_counter()
                try:
                    r = reference_run(loop_ref, hard, method=method, rtol=rtol, atol=rtol * 1e-6)
                except Exception as exc:  # a failed step at loose tolerance: try the next
                    print(f"  {method} rtol {rtol:g}: failed ({type(exc).__name__})")
                    continue
                wall_m = time.perf_counter() - t0
                err = _error(r, ref)
                if err <= target:
                    best = (rtol, err, wall_m)
                    break
                if wall_m > 120:
                    break
            if best is None:
                print(f"  {method}: did not reach {target:.1e} at rtol >= 1e-8 within the time box")
                continue
            rt = args.reference_seconds / best[2]
            rows.append((method, best, rt))
            print(f"  {method} at rtol {best[0]:g}: error {best[1]:.1e}, {best[2]:.2f} s for "
                  f"{args.reference_seconds:g} s = {rt:.3f}x real time; the fast scheme is {fast_rt / rt:.0f}x faster")
        best_ivp = max((r for r in rows if r[0] != "cvodes"), key=lambda r: r[2], default=None)
        if best_ivp is not None:
            print(f"best solve_ivp: {best_ivp[0]} ({best_ivp[2]:.3f}x real time) against exact-modal "
                  f"{fast_rt:.1f}x: {fast_rt / best_ivp[2]:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
