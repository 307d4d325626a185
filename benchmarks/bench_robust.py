"""Benchmark: Monte Carlo throughput (issue 17, item 4 and its speed goal), against ``jobs=1`` in this process.

Target ``results/tune-5000/controller.toml`` over its claimed band (4750-5250 rpm, every 10 rpm: 51 speeds),
drawn from the shipped ``tuning/uncertainty.toml`` (every draw checked with the claimed floors, fitted and exact
eddy). Figures:

1. throughput, draws per minute and seconds per draw (wall time over the draws), medians of ``--repeats`` runs of
   ``monte_carlo`` with the same ``--draws`` and ``--seed``:
   - ``jobs=1``: in this process (the baseline of the ratios);
   - ``jobs=2``: a process pool (its start-up is part of every run, as it is of every ``monte_carlo`` call);
   - a ``dask.distributed`` ``LocalCluster`` with 1 and 2 workers (processes, one thread each): the cluster's
     start-up (its workers are spawned and import this script's modules, the project's among them) and an
     explicit import of ``shfes_opt.workflows.robust`` on every worker are timed apart and excluded from the
     throughput;
   and whether every run of every configuration gives the same per-draw records (and the same ``report.json``
   and ``draws.csv`` bytes);
2. a draw's cost split: its set-up (uncertainty file, drawn model, plan), ``build_plant`` on the drawn model and
   the check alone (``run_check`` on that plant), medians of ``--repeats``;
3. 1,000 draws of the committed schedule ``results/schedule-2500-5000/schedule.json`` over 2500-5000 rpm (251
   speeds), extrapolated from ``--schedule-draws`` draws of it in this process (one core) and twice as many on a
   process pool of 2 (two at a time, both cores), against the issue's goal of 30 minutes on this 2-core machine.

The Dask workers run with Dask's default ``distributed.nanny.pre-spawn-environ``, as ``shfes-robust --scheduler``
gets them: its ``MALLOC_TRIM_THRESHOLD_=65536`` slows a draw by about a third (measured apart: 3.3-3.7 s against
2.5-2.8 s a draw, and the same slowdown in this process with that variable set), which is most of the gap between
a Dask worker and a process.

BLAS runs on one thread in every draw (``check_draw`` pins it) and in this process's timings. The load average
is printed at the start and the end (and the 1-minute figure beside each run): a busy machine slows the 2-worker
figures first.

    python benchmarks/bench_robust.py [--draws 8] [--seed 0] [--repeats 3] [--schedule-draws 2]
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import timed

from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import csv_bytes, json_bytes
from shfes_opt.system.plant import build_plant
from shfes_opt.workflows.check import plan_check, run_check
from shfes_opt.workflows.robust import DEFAULT_UNCERTAINTY, label, monte_carlo

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "results" / "tune-5000" / "controller.toml"
SCHEDULE = ROOT / "results" / "schedule-2500-5000" / "schedule.json"
GOAL_MIN = 30.0                                  # issue 17: 1,000 schedule draws in under 30 minutes, 2 cores


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min; {os.cpu_count()} cores)"


def speeds_of(target: Path) -> int:
    """The number of speeds of the target's claimed band, every 10 rpm."""
    return int(plan_check(str(target), claimed=True).speeds_rpm.size)


def records(res) -> tuple:
    """What must not depend on the workers: the per-draw verdicts and the report and table bytes."""
    return res.draws, json_bytes(res.summary()), csv_bytes(res.rows())


def run_config(name: str, repeats: int, draws: int, seed: int, **kw) -> dict:
    walls, recs, res = [], [], None
    for _ in range(repeats):
        t = time.perf_counter()
        res = monte_carlo(str(TARGET), DEFAULT_UNCERTAINTY, draws, seed, claimed=True, **kw)
        walls.append(time.perf_counter() - t)
        recs.append(records(res))
    return {"name": name, "wall": statistics.median(walls), "walls": walls, "recs": recs, "res": res,
            "load1": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=8, help="draws of each throughput run (default 8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each configuration and timing (median)")
    ap.add_argument("--schedule-draws", type=int, default=2, help="schedule draws the extrapolation measures")
    args = ap.parse_args(argv)
    if args.draws < 1 or args.repeats < 1 or args.schedule_draws < 1:
        ap.error("--draws, --repeats and --schedule-draws must be at least 1")
    from distributed import Client, LocalCluster

    t_start = time.perf_counter()
    print(f"load average at start: {load()}")
    print(f"target {TARGET.relative_to(ROOT)}, claimed band, uncertainty {DEFAULT_UNCERTAINTY.relative_to(ROOT)}, "
          f"{args.draws} draws of seed {args.seed}; medians of {args.repeats} runs")

    # ---- 1. throughput -----------------------------------------------------------------------------------------
    runs = [run_config("jobs=1, in process", args.repeats, args.draws, args.seed, jobs=1),
            run_config("jobs=2, process pool", args.repeats, args.draws, args.seed, jobs=2)]
    startups = {}
    for n in (1, 2):
        t = time.perf_counter()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        client = Client(cluster)
        client.wait_for_workers(n)
        t_cluster = time.perf_counter() - t
        t = time.perf_counter()
        client.run(importlib.import_module, "shfes_opt.workflows.robust")
        t_import = time.perf_counter() - t
        startups[n] = (t_cluster, t_import)
        try:
            runs.append(run_config(f"Dask LocalCluster, {n} worker{'s' if n > 1 else ''}", args.repeats,
                                   args.draws, args.seed, scheduler=client))
        finally:
            client.close()
            cluster.close()

    base = runs[0]
    res = base["res"]
    print(f"1. throughput, {len(res.draws)} draws over {res.from_rpm:g}-{res.to_rpm:g} rpm every "
          f"{res.step_rpm:g} rpm ({speeds_of(TARGET)} speeds)"
          f": {len(res.checked)} checked, {len(res.failing)} failing, {len(res.refused)} refused")
    print("   configuration                   wall [s]   draws/min   s/draw   vs jobs=1   load (1 min)")
    for r in runs:
        print(f"   {r['name']:<30s} {r['wall']:8.1f}   {60 * args.draws / r['wall']:9.1f}   "
              f"{r['wall'] / args.draws:6.2f}   {base['wall'] / r['wall']:8.2f}x   {r['load1']:6.2f}")
    for n, (t_cluster, t_import) in startups.items():
        print(f"   Dask {n} worker{'s' if n > 1 else ' '} start-up (excluded): cluster and client {t_cluster:.1f} s, "
              f"project import on the workers {t_import:.1f} s")
    for r in runs:
        print(f"   every run of {r['name']:<30s} " + " / ".join(f"{w:.1f}" for w in r["walls"]) + " s")
    ref = base["recs"][0]
    differ = [r["name"] for r in runs if any(rec != ref for rec in r["recs"])]
    n_runs = sum(len(r["recs"]) for r in runs)
    if differ:
        print(f"   per-draw records: DIFFER from jobs=1 in {', '.join(differ)}")
    else:
        print(f"   per-draw records: the same in all {n_runs} runs of the {len(runs)} configurations "
              f"(draws, report.json and draws.csv bytes identical)")

    # ---- 2. a draw's cost split ----------------------------------------------------------------------------------
    with single_blas_thread():
        def setup():
            unc = load_uncertainty(DEFAULT_UNCERTAINTY)
            x = unc.sample(1, args.seed)[0]
            model = unc.apply(unc.model_path(), x, label(0, args.seed))
            return model, plan_check(str(TARGET), model=model, claimed=True)
        t_setup, (model, plan) = timed(setup, args.repeats)
        t_build, plant = timed(lambda: build_plant(model), args.repeats)
        t_check, rep = timed(lambda: run_check(plan, model, plant), args.repeats)
    n_speeds = plan.speeds_rpm.size
    total = t_setup + t_build + t_check
    print(f"2. one draw (draw 0 of seed {args.seed}) split, medians of {args.repeats}, one core")
    rows = [("set-up (uncertainty, drawn model, plan)", t_setup, ""),
            ("build_plant on the drawn model", t_build, f"   ({t_build / total:.0%})"),
            (f"run_check alone, {n_speeds} speeds", t_check,
             f"   ({t_check / total:.0%}; {t_check / n_speeds * 1e3:.0f} ms a speed; passed {rep.passed})"),
            ("sum", total, f"   (the in-process run: {base['wall'] / args.draws:.2f} s a draw)")]
    for what, sec, note in rows:
        print(f"   {what:<40s} {sec:6.2f} s{note}")

    # ---- 3. the schedule, extrapolated -------------------------------------------------------------------------
    k = args.schedule_draws
    t = time.perf_counter()
    s1 = monte_carlo(str(SCHEDULE), DEFAULT_UNCERTAINTY, k, args.seed, claimed=True, jobs=1)
    w1 = time.perf_counter() - t
    load1 = os.getloadavg()[0]
    t = time.perf_counter()
    s2 = monte_carlo(str(SCHEDULE), DEFAULT_UNCERTAINTY, 2 * k, args.seed, claimed=True, jobs=2)
    w2 = time.perf_counter() - t
    load2 = os.getloadavg()[0]
    same = s2.draws[:k] == s1.draws
    n_sched = speeds_of(SCHEDULE)
    per1, per2 = w1 / k, w2 / (2 * k)
    print(f"3. schedule {SCHEDULE.relative_to(ROOT)} over {s1.from_rpm:g}-{s1.to_rpm:g} rpm ({n_sched} speeds)")
    print(f"   {k:2d} draw{'s' if k > 1 else ' '} in process           {w1:7.1f} s   {per1:6.1f} s a draw   "
          f"-> 1,000 draws on one core   {1000 * per1 / 60:6.1f} min   (load {load1:.2f})")
    print(f"   {2 * k:2d} draws, jobs=2 (2 at once) {w2:7.1f} s   {per2:6.1f} s a draw   "
          f"-> 1,000 draws on two cores  {1000 * per2 / 60:6.1f} min   (load {load2:.2f})")
    print(f"   goal: under {GOAL_MIN:.0f} min on 2 cores: {'met' if 1000 * per2 / 60 < GOAL_MIN else 'NOT met'} "
          f"({1000 * per2 / 60 / GOAL_MIN:.1f}x the goal); of a draw, the plant build is about "
          f"{t_build:.2f} s (figure 2), so a plant built once (item 4) would save {1000 * t_build / 60:.1f} core-minutes of the 1,000")
    print(f"   the first {k} draw{'s' if k > 1 else ''} the same in both runs: {'yes' if same else 'NO'}; "
          f"{len(s2.checked)} checked, {len(s2.failing)} failing, {len(s2.refused)} refused")
    print(f"load average at end: {load()}; {time.perf_counter() - t_start:.0f} s in all")
    return 1 if differ or not same else 0


if __name__ == "__main__":
    sys.exit(main())
