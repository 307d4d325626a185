"""Benchmark: what one Monte Carlo draw of the robust schedule costs (issue 17's speed goal), part by part, against
the previous code paths kept in the same process.

Target ``results/schedule-2500-5000-robust/schedule.json`` over its claimed 2500-5000 rpm every ``--step`` rpm
(default 10: 251 speeds, what ``shfes-robust`` checks), on draw 0 of seed 0 of its claimed box (``tuning/
uncertainty.toml`` at its claimed scale); BLAS on one thread. Figures, medians of ``--repeats``:

1. the check of the draw's plant (``run_check`` with the claimed floors, the plant built outside the timing):
   - now: the exact-eddy count proven by :func:`~shfes_opt.system.exact_eddy.small_gain` where it can be (the
     sampled winding otherwise), the sensitivity peaks taken to their maxima by Newton's method;
   - baseline: ``prove=False`` (the sampled winding at every speed) and ``newton=False`` (the zoom's four levels),
     the code paths before them, same process;
   the time a speed, the ratio, whether every verdict is the same and the largest relative difference of the
   worst values;
2. the parts of a speed, over every ``--part-step`` rpm of the range: linearisation, the modal form (the three
   symmetry blocks' eigendecompositions), the exact-eddy verdict (now and baseline), the peaks (now and baseline),
   the harmonic response, the rigid-body classification;
3. the draw's plant build;
4. 1,000 draws on this machine's 2 cores, extrapolated from 1 and 3 (two processes, no contention assumed), against
   the issue's 30 minutes; and the floor a draw cannot go under with one eigendecomposition a speed: the
   linearisation and the modal form alone, with the build.

    python benchmarks/bench_draw.py [--step 10] [--part-step 250] [--repeats 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import timed  # noqa: E402

from shfes_opt.analysis import metrics  # noqa: E402
from shfes_opt.inputs.uncertainty import load_uncertainty  # noqa: E402
from shfes_opt.numerics import modal  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.system import exact_eddy  # noqa: E402
from shfes_opt.system.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402
from shfes_opt.units import RPM  # noqa: E402
from shfes_opt.workflows.check import plan_check, run_check  # noqa: E402
from shfes_opt.workflows.robust import label, resolve_box  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "results" / "schedule-2500-5000-robust" / "schedule.json"
GOAL_MIN = 30.0                     # issue 17: 1,000 draws of the schedule in under 30 minutes on this 2-core machine


class baseline:
    """The previous code paths (sampled winding, four zoom levels) in place of the current ones, inside ``with``."""

    def __enter__(self):
        self._saved = metrics.exact_verdict, metrics.diagonal_peaks
        metrics.exact_verdict = functools.partial(exact_eddy.exact_verdict, prove=False)
        metrics.diagonal_peaks = functools.partial(modal.diagonal_peaks, newton=False)

    def __exit__(self, *exc):
        metrics.exact_verdict, metrics.diagonal_peaks = self._saved


def median_part(fn, speeds, repeats: int) -> float:
    """Median over ``speeds`` of the median of ``repeats`` calls of ``fn(rpm)`` [s]."""
    return statistics.median(timed(lambda: fn(rpm), repeats)[0] for rpm in speeds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=10.0, help="check grid step [rpm]")
    ap.add_argument("--part-step", type=float, default=250.0, help="speeds of the part timings, every [rpm]")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"load at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min; {os.cpu_count()} cores)")
    path, scale = resolve_box(str(TARGET), None, None)
    unc = load_uncertainty(path).scaled(scale)
    model = unc.apply(unc.model_path(), unc.sample(1, 0)[0], label(0, 0))
    plan = dataclasses.replace(plan_check(str(TARGET), model=model, claimed=True), step_rpm=args.step)
    n = plan.speeds_rpm.size
    with single_blas_thread():
        t_build, plant = timed(lambda: build_plant(model), args.repeats)
        t_now, now = timed(lambda: run_check(plan, model, plant=plant).result, args.repeats)
        with baseline():
            t_old, old = timed(lambda: run_check(plan, model, plant=plant).result, args.repeats)
        same = (now.passed == old.passed
                and [s.quantity for s in now.shortfalls] == [s.quantity for s in old.shortfalls])
        diff = max((abs(now.worst[k] - old.worst[k]) / abs(old.worst[k]) for k in now.worst
                    if np.isfinite(old.worst[k]) and old.worst[k] != 0), default=0.0)
        print(f"1. check of one draw's plant, {n} speeds ({plan.from_rpm:g}-{plan.to_rpm:g} rpm every {args.step:g}): "
              f"{1e3 * t_now / n:.2f} ms a speed ({t_now:.2f} s), baseline {1e3 * t_old / n:.2f} ms "
              f"({t_old:.2f} s): {t_old / t_now:.2f}x; verdicts the same: {same}; worst values within {diff:.1e}")

        cl = build_closed_loop(plant, plan.controller)
        speeds = np.arange(plan.from_rpm, plan.to_rpm + 1e-9, args.part_step)
        lins = {rpm: cl.linearize(rpm * RPM, plan.theta(rpm)) for rpm in speeds}
        forms = {rpm: metrics.modal_form_of(cl, lins[rpm]) for rpm in speeds}
        trs = {}
        for rpm in speeds:
            lin, d = lins[rpm], lins[rpm].input_slice("d_in")
            trs[rpm] = forms[rpm].transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
        band = dict(w_min=2 * np.pi * metrics.SENS_BAND_HZ[0], w_max=2 * np.pi * metrics.SENS_BAND_HZ[1], n=400)
        parts = {
            "linearisation": lambda rpm: cl.linearize(rpm * RPM, plan.theta(rpm)),
            "modal form (3 blocks' eigendecompositions)": lambda rpm: metrics.modal_form_of(cl, lins[rpm]),
            "exact-eddy verdict, small-gain proof": lambda rpm: exact_eddy.exact_verdict(
                lins[rpm], forms[rpm], plant.eddy_fits, rpm),
            "exact-eddy verdict, sampled winding (baseline)": lambda rpm: exact_eddy.exact_verdict(
                lins[rpm], forms[rpm], plant.eddy_fits, rpm, prove=False),
            "sensitivity peaks, Newton": lambda rpm: modal.diagonal_peaks(trs[rpm], forms[rpm].poles(), **band),
            "sensitivity peaks, zoom (baseline)": lambda rpm: modal.diagonal_peaks(trs[rpm], forms[rpm].poles(),
                                                                                    newton=False, **band),
            "harmonic response": lambda rpm: metrics.harmonic_amplitudes(cl, lins[rpm], forms[rpm]),
            "rigid-body classification": lambda rpm: metrics.rigid_body_poles(cl, forms[rpm]),
            "speed_metrics (all of a speed)": lambda rpm: metrics.speed_metrics(cl, rpm, plan.theta(rpm), exact=True,
                                                                                rigid=True),
        }
        got = {k: median_part(f, speeds, args.repeats) for k, f in parts.items()}
    print(f"2. parts of a speed, medians over {speeds.size} speeds:")
    for k, v in got.items():
        print(f"   {k:48s} {1e3 * v:7.2f} ms")
    print(f"3. the draw's plant build: {t_build:.2f} s")
    per_draw = t_build + t_now * 251 / n
    floor = t_build + 251 * (got["linearisation"] + got["modal form (3 blocks' eigendecompositions)"])
    print(f"4. 1,000 draws over 251 speeds on 2 processes: {1000 * per_draw / 2 / 60:.1f} min "
          f"({per_draw:.2f} s a draw; baseline {1000 * (t_build + t_old * 251 / n) / 2 / 60:.1f} min), goal "
          f"{GOAL_MIN:g} min; the floor of one eigendecomposition a speed (linearisation, modal form, build): "
          f"{1000 * floor / 2 / 60:.1f} min ({floor:.2f} s a draw)")
    print(f"load at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
