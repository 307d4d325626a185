"""``shfes-export``: the digital controller exactly as the simulator runs it, as C99 for a DSP.

    shfes-export FILE --out DIR [--model FILE] [--speed RPM ...] [--hil SCENARIO]

FILE is a controller file (TOML, its own tuning vector compiled in as constants) or a gain schedule
(``schedule.json``: the tuning vector computed in C from the measured speed, with the schedule's interpolation).
Writes ``DIR/shfes_controller.h`` and ``shfes_controller.c`` (double), ``shfes_controller_f.h`` and
``shfes_controller_f.c`` (float, single precision throughout), each with the API

    shfes_state s;  shfes_init(&s);                       /* shfes_f_state, shfes_f_init, ... for float */
    shfes_step(&s, u_volts, omega_rad_per_s, dac_volts);  /* once a sample: 5 sensor volts in, 5 DAC volts out */

(``shfes_set_target`` sets the set point, zero by default; ``shfes_theta`` gives the tuning vector at a speed),
and ``sections.json``: every axis's sections (b, a) at the speeds ``--speed`` names (default: a schedule's design
speeds, a controller's claimed range's middle) and the metadata (sample rate, delay, DAC limit, the source file's
SHA-256). The error is scaled by the calibrated sensor gains of the model the file's claims name (``--model``
overrides). The folder is written whole. Compile with e.g. ``cc -std=c99 -O2 -c shfes_controller.c``.

With ``--hil SCENARIO`` (a constant-speed scenario file, or ``fullspeed`` for the shipped one) the folder also
holds the plant of the simulator at the scenario's speed for hardware-in-the-loop: ``shfes_plant.h`` and
``shfes_plant.c`` (``shfes_plant_init(&p)``, then per sample ``shfes_plant_sense(&p, u_volts)`` and
``shfes_plant_step(&p, dac_volts, record)``), ``shfes_hil.c`` (a program running the exported double controller
against it at the fixed step from shfes-simulate's initial states, writing the trajectory and printing its
microseconds per sample) and ``hil.json`` (the scenario, speed, model SHA-256 and initial states baked in).
Build it with ``cc -std=c99 -O2 shfes_hil.c shfes_plant.c shfes_controller.c -o shfes_hil -lm``.

Exit status: 0 written; 2 bad input (one line naming the file, key and value); 3 the export failed.
"""

from __future__ import annotations

import argparse
import math
import sys

from shfes_opt.cli import Parser, UsageError, check_input_file, check_speed, run, stage
from shfes_opt.export.controller_c import FILES, export_files, load_source
from shfes_opt.export.plant_c import HIL_FILES, hil_files, hil_setup, load_hil_scenario
from shfes_opt.inputs.data import DEFAULT_MODEL, record_name
from shfes_opt.inputs.params import InputError
from shfes_opt.output.files import locked_out_folder, write_folder
from shfes_opt.workflows.common import rated_rpm

#: Most speeds ``--speed`` may name.
MAX_SPEEDS = 100


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="controller file (TOML) or gain schedule (schedule.json)")
    p.add_argument("--out", required=True, metavar="DIR", help="result folder")
    p.add_argument("--model", help="plant description whose sensor gains scale the error (default: the model the "
                                    f"file's [claims] name, else {record_name(DEFAULT_MODEL)})")
    p.add_argument("--speed", type=float, action="append", metavar="RPM",
                   help="a speed [rpm] at which sections.json states the sections (repeatable; default: a "
                        "schedule's design speeds, a controller's claimed range's middle, else 0)")
    p.add_argument("--hil", metavar="SCENARIO",
                   help="also write the plant at this constant-speed scenario's speed and a harness program for "
                        "hardware-in-the-loop (a scenario file, or fullspeed)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-export``: 0 written, 2 bad input, 3 the export failed."""
    args = _parser().parse_args(argv)
    return run("shfes-export", lambda: _main(args))


def _main(args) -> int:
    speeds = args.speed
    if speeds is not None:
        if len(speeds) > MAX_SPEEDS:
            raise UsageError(f"--speed: {len(speeds)} speeds, more than {MAX_SPEEDS}")
        for s in speeds:
            if not math.isfinite(s):
                raise UsageError(f"--speed = {s!r}: must be a finite number [rpm]")
    out_folder = locked_out_folder(args.out)     # refuses an unusable --out before anything is read
    check_input_file(args.file)
    src = load_source(args.file, args.model)
    if speeds is not None:
        rated = rated_rpm(src.model)
        for s in speeds:
            check_speed("--speed", s, rated)
    setup = None
    if args.hil is not None:
        scenario = load_hil_scenario(args.hil)
        try:
            setup = hil_setup(src, scenario)
        except InputError:
            raise
        except ValueError as exc:           # the model's own checks (no catcher, a sensor latency, ...)
            raise UsageError(f"--hil {args.hil}: {exc}") from None
    with out_folder as out:
        with stage("generating the C"):
            files = export_files(src, speeds)
            if setup is not None:
                files.update(hil_files(setup, src))
        write_folder(out, files)
    names = ", ".join(n for pair in FILES.values() for n in pair)
    if setup is not None:
        names += ", " + ", ".join(HIL_FILES)
    print(f"{record_name(src.path)} ({src.kind} {src.controller.name}): {names}, sections.json -> {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
