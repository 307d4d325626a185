"""``shfes-analyze``: analysis of the plant (and, later, the closed loop) at one speed."""

from __future__ import annotations

import argparse
import json
import math
import sys

from shfes_opt.model import AMPLIFIER_OPTIONS, DEFAULT_MODEL, EDDY_OPTIONS, HOUSING_OPTIONS, SENSOR_OPTIONS
from shfes_opt.params import ModelError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shfes-analyze", description=__doc__)
    p.add_argument("--open-loop", action="store_true", help="analyse the open-loop plant")
    p.add_argument("--speed", type=float, default=0.0, help="spin speed [rpm] (default 0)")
    p.add_argument("--model", default=str(DEFAULT_MODEL), help="plant description (TOML) [default: %(default)s]")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--housing", choices=HOUSING_OPTIONS, help="override the model's housing option")
    p.add_argument("--eddy", choices=EDDY_OPTIONS, help="override the model's eddy-current option")
    p.add_argument("--amplifier", choices=AMPLIFIER_OPTIONS, help="override the model's amplifier option")
    p.add_argument("--sensor", choices=SENSOR_OPTIONS, help="override the model's sensor option")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-analyze``; returns the exit status (0 ok, 2 bad input)."""
    args = _parser().parse_args(argv)
    if not args.open_loop:
        print("shfes-analyze: nothing to analyse: give --open-loop", file=sys.stderr)
        return 2
    if not math.isfinite(args.speed) or args.speed < 0:
        print(f"shfes-analyze: --speed = {args.speed!r}: must be a finite speed >= 0 [rpm]", file=sys.stderr)
        return 2
    from shfes_opt.model import load_model
    from shfes_opt.openloop import open_loop_report
    from shfes_opt.plant import build_plant
    try:
        model = load_model(args.model)
    except ModelError as exc:
        print(f"shfes-analyze: {exc}", file=sys.stderr)
        return 2
    overrides = {k: getattr(args, k) for k in ("housing", "eddy", "amplifier", "sensor") if getattr(args, k)}
    if overrides:
        model = model.with_options(**overrides)
    report = open_loop_report(build_plant(model), args.speed)
    print(json.dumps(report.to_json(), indent=1) if args.json else report.to_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
