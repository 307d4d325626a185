"""Speed of the exported plant and controller on one core (issue 19, item 3: under 20 us a 10 kHz sample is the
goal, under 100 us what HIL needs), against the Python simulator on the same scenario in this process.

    python benchmarks/bench_hil.py [--samples 20000] [--repeats 5] [--cpu 0] [--flags -O2]

1. ``shfes-export results/tune-5000/controller.toml --hil fullspeed`` into a temporary folder, the harness
   compiled by ``compile_c`` (``-std=c99 -Wall -Wextra -Werror`` and ``--flags``) and run pinned to ``--cpu``: its
   own timing, the median over ``--repeats`` runs of ``--samples`` samples of microseconds per sample (sense,
   controller, step and the record stored; ``clock_gettime(CLOCK_MONOTONIC)`` around the loop).
2. Baseline: ``shfes_opt.sim.run.run`` (the Python simulator, its chunk function JIT-compiled as
   ``shfes-simulate`` runs it) on the same loop and the same core, median over ``--repeats`` of its wall time
   (compile excluded, as run() reports it) per sample, and the ratio.
3. The harness's trajectory against the baseline's, every sample: the largest difference relative to each
   signal's largest magnitude.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import timed  # noqa: E402

from shfes_opt.cli.export import main as export_main  # noqa: E402
from shfes_opt.export.compiled import compile_c  # noqa: E402
from shfes_opt.export.controller_c import load_source  # noqa: E402
from shfes_opt.export.plant_c import read_trajectory  # noqa: E402
from shfes_opt.numerics.parallel import single_blas_thread  # noqa: E402
from shfes_opt.sim.loop import RECORD, LoopSettings  # noqa: E402
from shfes_opt.sim.prepare import prepare  # noqa: E402
from shfes_opt.sim.run import run  # noqa: E402
from shfes_opt.sim.scenario import load_scenario  # noqa: E402
from shfes_opt.workflows.simulate import scenario_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = ROOT / "results" / "tune-5000" / "controller.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument("--flags", default="-O2", help="optimisation flags of the C compile (one string)")
    args = ap.parse_args()
    cpu = {args.cpu}
    os.sched_setaffinity(0, cpu)               # this process (the baseline) and the harness on the same core
    flags = args.flags.split()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "export"
        assert export_main([str(CONTROLLER), "--out", str(folder), "--hil", "fullspeed"]) == 0
        exe = compile_c([folder / "shfes_hil.c", folder / "shfes_plant.c", folder / "shfes_controller.c"],
                        folder / "shfes_hil", shared=False, optimise=flags[0], extra=tuple(flags[1:]))
        traj = folder / "trajectory.bin"
        res = subprocess.run([str(exe), str(args.samples), str(traj), str(args.repeats)], capture_output=True,
                             text=True, check=True, preexec_fn=lambda: os.sched_setaffinity(0, cpu))
        hil = json.loads(res.stdout)
        c = read_trajectory(traj)
    us_c = hil["us_per_sample"]["median"]
    print(f"harness (C, {args.flags}, cpu {args.cpu}): {args.samples} samples x {args.repeats} runs: "
          f"{us_c:.2f} us/sample median (min {hil['us_per_sample']['min']:.2f}, max "
          f"{hil['us_per_sample']['max']:.2f}); goal < 20 us, HIL < 100 us")

    src = load_source(CONTROLLER)
    scen = load_scenario(scenario_file("fullspeed"))
    with single_blas_thread():
        loop, inputs, _ = prepare(scen, src.model, src.controller, None, None, LoopSettings())
        inputs = replace(inputs, duration_s=args.samples * loop.ts)
        run(loop, replace(inputs, duration_s=loop.settings.unroll * loop.ts))   # build and compile the chunk
        walls = []

        def once():
            ts = run(loop, inputs)
            walls.append(ts.wall_s)
            return ts
        _, ts = timed(once, args.repeats)
    us_py = float(np.median(walls)) / args.samples * 1e6
    print(f"baseline run() (Python + CasADi JIT chunk of {loop.settings.unroll} samples, cpu {args.cpu}): "
          f"{us_py:.2f} us/sample median over {args.repeats} runs")
    print(f"ratio run() / harness: {us_py / us_c:.2f}")
    ref = np.hstack([ts[name] for name in RECORD])
    scale = np.max(np.abs(ref), axis=0)
    rel = np.abs(c - ref) / np.where(scale > 0, scale, 1.0)
    worst = int(np.argmax(np.max(rel, axis=0)))
    print(f"trajectory vs run(), {args.samples} samples: largest difference {np.max(rel):.3g} of its signal's "
          f"scale ({RECORD[worst // 5]}[{worst % 5}])")
    return 0


if __name__ == "__main__":
    sys.exit(main())
