#!/usr/bin/env bash
# Regenerate every committed result folder from the committed inputs (models/, tuning/), in dependency order:
# the schedule starts from results/tune-5000/controller.toml and the ramp simulations use the schedule.
# About 3 h 20 min on 2 cores, an estimate from its parts, not timed whole: 8 min 13-27 s in four runs before the
# robust lines; the robust 5000 rpm tune took 9 min, each of its 1,000-draw Monte Carlo runs 2360-2457 s on one
# process (about 20 min each with --jobs 2); the robust schedule 16 min 23 s, its 1,000 draws 3410 s with --jobs 2
# (57 min, 2026-12-20) and the chain schedule's 1,000 4287 s beside other jobs; issue 18's cross-2x tune about 2 min and its study 11 min. On the
# same machine every file comes out byte-identical except wall times and real-time factors (another compiler or BLAS may round
# the last bits differently: tests/test_simulate.py re-runs the lift-up and compares to 1e-6).
#   bash results/regenerate.sh            (from the project root, with the package installed)
set -euo pipefail
cd "$(dirname "$0")/.."
shfes-tune --speed 5000 --quiet
shfes-tune --model models/shfes-100kwh-near1.toml --spec tuning/full-speed-near1.toml --speed 5000 --quiet \
  --out results/tune-5000-near1
shfes-tune --spec tuning/full-speed-robust.toml --robust --quiet --out results/tune-5000-robust
# issue 18: a 2x tilt notch with the cross terms on their own path, and the cross-damping study (about 15 min)
shfes-tune --spec tuning/cross-2x.toml --quiet --out results/tune-5000-cross-2x
python examples/cross_feedback_study.py --no-free --out results/study-cross-2x
# the robust result's certificate, and results/tune-5000 on the same draws and floors (exit 1: it has failing draws)
shfes-robust results/tune-5000-robust/controller.toml --draws 1000 --seed 0 --jobs 2 --quiet \
  --out results/mc-tune-5000-robust
shfes-robust results/tune-5000/controller.toml --spec tuning/full-speed-robust.toml --uncertainty tuning/uncertainty.toml \
  --box-scale 0.1 --draws 1000 --seed 0 --jobs 2 --quiet --out results/mc-tune-5000-box0.1 || [ $? -eq 1 ]
shfes-analyze --sweep 0:5000:50 --controller tuning/baseline-mimo.toml --out results/sweep-baseline-mimo
shfes-analyze --sweep 0:5000:50 --controller tuning/baseline-siso.toml --out results/sweep-baseline-siso
shfes-schedule --jobs 2 --quiet
# the robust schedule, from the chain schedule's design points; its certificate, and the chain schedule on the same
# 1,000 draws and floors (exit 1 if it has failing draws)
shfes-schedule --robust --spec tuning/schedule-robust.toml --jobs 2 --quiet --out results/schedule-2500-5000-robust
shfes-robust results/schedule-2500-5000-robust/schedule.json --draws 1000 --seed 0 --jobs 2 --quiet \
  --out results/mc-schedule-2500-5000-robust
shfes-robust results/schedule-2500-5000/schedule.json --spec tuning/schedule-robust.toml \
  --uncertainty tuning/uncertainty.toml --box-scale 0.1 --draws 1000 --seed 0 --jobs 2 --quiet \
  --out results/mc-schedule-2500-5000-box0.1 || [ $? -eq 1 ]
S="shfes-simulate --quiet"
$S fullspeed --controller results/tune-5000/controller.toml --decimate 10 --out results/sim-fullspeed-mimo
$S fullspeed --controller tuning/baseline-siso.toml --decimate 10 --out results/sim-fullspeed-siso
$S fullspeed --controller results/tune-5000-cross-2x/controller.toml --decimate 10 --out results/sim-fullspeed-cross-2x
$S liftup --decimate 20 --out results/sim-liftup
$S ramp --schedule results/schedule-2500-5000/schedule.json --decimate 25 --out results/sim-ramp-schedule
$S ramp --controller results/tune-5000/controller.toml --decimate 25 --out results/sim-ramp-tune5000
