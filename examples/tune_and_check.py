"""From Python, what the README's first command does: tune the MIMO controller at 5000 rpm on the default plant
and spec, save the result folder (the same files as ``shfes-tune --speed 5000``), check the tuned controller over
the band it claims, and save the check's figure beside it.

    python examples/tune_and_check.py [--out DIR]

Exit status 0 when the controller was tuned, re-verified and passes its claimed check; 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import shfes_opt as s


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/tune-5000", help="result folder [default: %(default)s]")
    p.add_argument("--speed", type=float, default=5000.0, help="design speed [rpm] [default: %(default)s]")
    args = p.parse_args(argv)

    result = s.tune(speed_rpm=args.speed)                   # IPOPT, exact derivatives; then re-verified
    if not result.passed:
        print(f"not met: {result.status}; {len(result.failing)} constraints not met", file=sys.stderr)
        return 1
    folder = result.save(args.out)
    print(f"{result.status} in {result.iterations} iterations; wrote {folder}")

    lo, hi = result.band_rpm                                # the band the tuner verified, and claims
    report = s.check(result.controller, lo, hi, model=result.model, min_damping=result.floors.min_damping,
                     zone=result.floors.zone, headroom=result.floors.headroom)
    worst = report.worst
    print(f"check {lo:g}-{hi:g} rpm every 10 rpm: {'PASS' if report.passed else 'FAIL'}; least damping "
          f"{worst['min_damping_ratio']:.4f}, worst sensitivity peak {worst['sensitivity_peak']:.3f}, "
          f"max Re {worst['max_real_part']:.3f} 1/s (exact eddy {worst['exact_eddy_max_real_part']:.3f})")
    figure = Path(folder).parent / f"{Path(folder).name}-check.png"
    report.plot()["check.png"].savefig(figure, dpi=110)
    print(f"figure: {figure}")
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
