"""Benchmark and side-by-side of the tuner on the default spec (tuning/full-speed.toml), in one process:

1. the NLP (IPOPT, exact derivatives): wall time, iterations, the worst sensitivity peak reached, feasibility;
2. a derivative-free search on the same objective and constraints: scipy's Nelder-Mead on the worst peak plus
   a quadratic penalty (weight 100) on every constraint's excess, from the same start, with a fixed budget of
   evaluations; wall time and the result reached;
3. the MIMO reference (tuning/baseline-mimo.toml) and the start point under the spec's goals;
4. the tuned controller's decentralised twin (its cross terms at zero) at 5000 rpm, fitted and exact eddy.

    python benchmarks/bench_tune.py [--budget 150]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shfes_opt.analysis.metrics import speed_metrics  # noqa: E402
from shfes_opt.system.closedloop import build_closed_loop  # noqa: E402
from shfes_opt.control.blocks import CrossGains  # noqa: E402
from shfes_opt.control.controller import load_controller  # noqa: E402
from shfes_opt.inputs.model import load_model  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.system.plant import build_plant  # noqa: E402
from shfes_opt.tuning.nlp import TuningProblem, sens_mask, solve  # noqa: E402
from shfes_opt.tuning.spec import load_spec  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def judge(prob: TuningProblem, z: np.ndarray) -> tuple[float, float, dict]:
    """Worst peak (KS) over the scenarios, largest constraint excess of the other goals, worst per goal."""
    g, _ = prob.evaluate(np.r_[z, 0.0])
    sens = sens_mask(prob)
    worst = {}
    for name, v in zip(prob.names, g):
        goal = name.split(": ")[1]
        worst[goal] = max(worst.get(goal, -np.inf), float(v))
    return float(g[sens].max()), float(max(g[~sens].max(), 0.0)), worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=150, help="Nelder-Mead evaluations")
    args = ap.parse_args(argv)
    with single_blas_thread():
        model = load_model()
        spec = load_spec(ROOT / "tuning" / "full-speed.toml")
        t0 = time.perf_counter()
        prob = TuningProblem.build(spec, model)
        t_build = time.perf_counter() - t0
        print(f"spec {spec.name}: {len(prob.cases)} scenarios, {len(spec.variables)} variables, "
              f"{len(prob.names)} constraints; problem build {t_build:.1f} s")
        peak0, exc0, _ = judge(prob, np.zeros(prob.nx - 1))
        print(f"start point:            worst peak {peak0:.3f}, largest excess of the other goals {exc0:.3g}")

        res = solve(prob, stream=None)
        peak, exc, _ = judge(prob, res.x[:-1])
        print(f"1. NLP (IPOPT, exact derivatives): {res.status}, {res.iterations} iterations, "
              f"{prob.n_evals} evaluations, {res.wall_s:.1f} s: worst peak {peak:.3f}, excess {exc:.2g}")

        lo, hi = prob.bounds()
        n_eval = [0]

        def penalised(z):
            n_eval[0] += 1
            z = np.clip(z, lo[:-1], hi[:-1])
            g, _ = prob.evaluate(np.r_[z, 0.0])
            sens = sens_mask(prob)
            return float(g[sens].max() + 100.0 * np.sum(np.maximum(g[~sens], 0.0) ** 2))

        t0 = time.perf_counter()
        nm = minimize(penalised, np.zeros(prob.nx - 1), method="Nelder-Mead",
                      options={"maxfev": args.budget, "initial_simplex": None, "xatol": 1e-4, "fatol": 1e-5})
        t_nm = time.perf_counter() - t0
        peak_nm, exc_nm, _ = judge(prob, np.clip(nm.x, lo[:-1], hi[:-1]))
        print(f"2. Nelder-Mead, penalty 100, budget {args.budget}: {n_eval[0]} evaluations, {t_nm:.1f} s: "
              f"worst peak {peak_nm:.3f}, excess {exc_nm:.2g}  (NLP {t_nm / res.wall_s:.1f}x faster)")

        mimo = load_controller(ROOT / "tuning" / "baseline-mimo.toml")
        names = set(mimo.parameter_names())
        ref = TuningProblem.build(dataclasses.replace(spec, start=mimo, variables=tuple(
            v for v in spec.variables if v.name in names)), model)
        peak_m, exc_m, worst_m = judge(ref, np.zeros(ref.nx - 1))
        print(f"3. MIMO reference under the spec: worst peak {peak_m:.3f}, largest excess {exc_m:.3g} "
              f"(worst per goal: " + ", ".join(f"{k} {v:+.3g}" for k, v in worst_m.items() if v > 0) + ")")

        tuned = load_controller(ROOT / "results" / "tune-5000" / "controller.toml")
        twin = dataclasses.replace(tuned, cross=CrossGains(p=0.0, d=0.0))
        plant = build_plant(model)
        for label, ctrl in (("tuned", tuned), ("decentralised twin", twin)):
            m = speed_metrics(build_closed_loop(plant, ctrl), 5000.0, exact=True)
            extra = ""
            if m.peaks is not None:
                extra = (f", S tilt {m.peaks[0].peak_abs:.2f}, damping {m.min_damping_ratio:.4f}, tilt voltage "
                         f"{m.harmonic.amplitude['v_amp'][0]:.1f} V")
            print(f"4. {label:19s} at 5000 rpm: fitted max Re {m.max_real_part:+.4f} 1/s, exact "
                  f"{m.exact.max_real_part:+.4f} 1/s ({m.exact.unstable_count} unstable){extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
