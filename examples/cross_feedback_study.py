"""Issue 18's design study: how much of the gyroscopic torque can the tilt cross feedback cancel at 5000 rpm, and
what stops it?

The paper's MIMO controller "cancels gyroscopic torques at the designed operational spinning speed" (Sec. 4.1):
the cross damping D_c of Eqs. (22)-(23) at its cancelling value Ip w / (Ki k_a) (1974 V s/rad at 5000 rpm, with
Ki and k_a the tilt bearing's current stiffness and its amplifier's command gain) removes the gyroscopic coupling,
so the nutation falls from w Ip/It (165 Hz) towards the standstill tilt mode, off the 2x runout, and a 2x tilt
notch becomes possible. Here `tuning/cross-2x.toml` (full-speed's goals on results/tune-5000's controller with a
2x tilt notch and the cross terms on their own path, `[cross]`) is tuned with D_c held at fractions of the
cancelling value, the rest free, and once with D_c free up to 2000. Each row reports the point the tuner returned
(met or not): its nutation (the tilt forward whirl rotor mode nearest w Ip/It) and its damping, the least damped
pole and the rightmost one (their modes in words), the worst sensitivity peak, the tilt amplifier's voltage
amplitude (the steady bound under runout and imbalance) and its 2x share, and which goal is furthest from met.

    python examples/cross_feedback_study.py [--fractions 0.015 0.05 0.1 0.25 0.5 1] [--max-iter 60]
                                            [--out results/study-cross-2x]

Writes ``study.csv``, ``study.json`` (with the spec, its start and the model they ran on), ``study.png`` and, per
row, the returned controller (``fraction-<f>.toml``: a study point, claiming nothing). Exit status 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
from matplotlib.figure import Figure

import shfes_opt as s
from shfes_opt.analysis.metrics import speed_metrics
from shfes_opt.control.blocks import CrossGains
from shfes_opt.inputs.params import read_input_file
from shfes_opt.output.files import csv_bytes, json_bytes, png_bytes, save_folder
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.system.symmetry import describe_mode
from shfes_opt.units import RPM

SPEC = "tuning/cross-2x.toml"
SPEED_RPM = 5000.0


def cancelling_cross_damping(model: s.ModelParams, speed_rpm: float) -> float:
    """Ip w / (Ki k_a) [V s/rad]: the cross damping whose torque equals the gyroscopic one (ideal loop)."""
    k_a = model.amplifier.channels()[0].command_gain_a_per_v
    return model.rotor.polar_inertia_kg_m2 * speed_rpm * RPM / (model.bearing.ki_tilt_n_m_per_a * k_a)


def nutation(cl, m, speed_rpm: float) -> complex | None:
    """The tilt forward whirl rotor mode nearest w Ip/It (the nutation) among the rigid-body poles (None: none)."""
    rotor = cl.plant.model.rotor
    target = speed_rpm * RPM * rotor.polar_inertia_kg_m2 / rotor.transverse_inertia_kg_m2
    best = None
    for lam in m.rigid_body_poles:
        if lam.imag <= 0 or "tilt forward" not in describe_mode(cl, m.form, lam)[0]:
            continue
        if best is None or abs(lam.imag - target) < abs(best.imag - target):
            best = lam
    return complex(best) if best is not None else None


#: The loop's lags, each removed alone (the plant's option or the controller's delay): which removal moves the
#: rightmost root left says which lag turns the cross torque into a destabilising one.
ABLATIONS = {"eddy currents": {"eddy": "none"}, "coil L/R": {"amplifier": "ideal"},
             "sensor filter": {"sensor": "ideal"}, "housing": {"housing": "rigid"}, "computation delay": None}


def ablations(model: s.ModelParams, ctrl: s.Controller) -> dict[str, float]:
    """The rightmost root at 5000 rpm [1/s] with each lag of :data:`ABLATIONS` removed alone."""
    out = {}
    for name, options in ABLATIONS.items():
        if options is None:
            c = dataclasses.replace(ctrl, digital=dataclasses.replace(ctrl.digital, computation_delay_s=0.0))
            cl = build_closed_loop(build_plant(model), c)
        else:
            cl = build_closed_loop(build_plant(model.with_options(**options)), ctrl)
        out[name] = float(speed_metrics(cl, SPEED_RPM, steady=False).max_real_part)
    return out


def row_of(fraction: float | None, d_star: float, result, plant, wall_s: float) -> tuple[dict, s.Controller]:
    spec = result.spec
    ctrl = result.controller if result.controller is not None else spec.start.unpack(result.solve.theta)
    cl = build_closed_loop(plant, ctrl)
    m = speed_metrics(cl, SPEED_RPM, exact=True, rigid=True)
    nut = nutation(cl, m, SPEED_RPM)
    lam = m.poles
    low = lam[np.abs(lam) <= 2 * np.pi * 1000.0]
    least = low[np.argmin(-low.real / np.abs(low))]
    right = lam[np.argmax(lam.real)]
    failing = result.failing
    row = {"fraction": fraction if fraction is not None else ctrl.cross.d / d_star, "cross_d_free": fraction is None,
           "cross_d_v_s_per_rad": float(ctrl.cross.d), "cross_p_v_per_rad": float(ctrl.cross.p),
           "cross_cutoff_hz": float(ctrl.cross_path.derivative.cutoff_hz),
           "status": result.status, "iterations": result.iterations, "solved": result.solved,
           "passed": result.passed, "furthest_goal": failing[0][0] if failing else "",
           "furthest_goal_g": float(failing[0][1]) if failing else 0.0,
           "nutation_hz": abs(nut.imag) / (2 * np.pi) if nut else None,
           "nutation_damping": -nut.real / abs(nut) if nut else None,
           "max_real_part_per_s": m.max_real_part, "rightmost": " ".join(describe_mode(cl, m.form, right)),
           "exact_eddy_max_real_part_per_s": m.exact.max_real_part,
           "min_damping_ratio": m.min_damping_ratio, "least_damped": " ".join(describe_mode(cl, m.form, least)),
           # an unstable loop has no steady state: no peak, no amplitude (None, "" in the table)
           "sensitivity_peak": max(p.peak_abs for p in m.peaks) if m.peaks else None,
           "tilt_voltage_amplitude_v": float(m.harmonic.amplitude["v_amp"][0]) if m.harmonic else None,
           "tilt_voltage_2x_v": float(m.harmonic.by_source["v_amp"]["runout_2x"][0]) if m.harmonic else None,
           "wall_s": wall_s}
    row.update({f"max_real_part_without_{k.replace(' ', '_').replace('/', '')}": v
                for k, v in ablations(result.model, ctrl).items()})
    return row, ctrl


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def figure(rows: list[dict], d_star: float) -> Figure:
    fig = Figure(figsize=(7.5, 6))
    ax = fig.subplots(3, 1, sharex=True)
    held = [r for r in rows if not r["cross_d_free"]]
    f = [r["fraction"] for r in held]
    mk = ["o" if r["solved"] else "x" for r in held]
    for k, (key, label) in enumerate((("nutation_hz", "nutation [Hz]"), ("nutation_damping", "nutation damping"),
                                      ("min_damping_ratio", "least damping"))):
        for x, y, m in zip(f, [r[key] for r in held], mk):
            if y is not None:
                ax[k].plot(x, y, m, color="C0")
        ax[k].set_ylabel(label)
        ax[k].grid(alpha=0.3)
    ax[0].axhline(2 * SPEED_RPM / 60, color="C3", ls="--", lw=0.8, label="2x runout")
    ax[0].legend(fontsize=7)
    ax[2].axhline(0.005, color="grey", ls="--", lw=0.8)
    ax[2].set_xscale("log")
    ax[2].set_xlabel(f"cross damping / cancelling value ({d_star:.0f} V s/rad)")
    ax[0].set_title(f"{SPEC} at {SPEED_RPM:g} rpm, D_c held (o: every goal met, x: not)", fontsize=9)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fractions", type=float, nargs="+", default=[0.015, 0.05, 0.1, 0.25, 0.5, 1.0])
    p.add_argument("--max-iter", type=int, default=None, help="IPOPT iterations [default: the spec's]")
    p.add_argument("--out", default="results/study-cross-2x")
    p.add_argument("--no-free", action="store_true", help="skip the run with D_c free")
    args = p.parse_args(argv)

    spec = s.load_spec(SPEC)
    model = s.load_model()
    plant = build_plant(model)
    d_star = cancelling_cross_damping(model, SPEED_RPM)
    held = tuple(v for v in spec.variables if v.name != "cross.d")
    runs = [(f, dataclasses.replace(spec, variables=held, start=dataclasses.replace(
        spec.start, cross=CrossGains(spec.start.cross.p, f * d_star)))) for f in args.fractions]
    if not args.no_free:
        runs.append((None, spec))
    rows, files = [], {}
    for f, sp in runs:
        t0 = time.perf_counter()
        result = s.tune(spec=sp, model=model, max_iter=args.max_iter)
        row, ctrl = row_of(f, d_star, result, plant, time.perf_counter() - t0)
        rows.append(row)
        name = "free" if f is None else f"{f:g}"
        files[f"fraction-{name}.toml"] = ctrl.save_toml().encode()
        print(f"D_c {row['cross_d_v_s_per_rad']:7.1f} ({row['fraction']:.3f} of {d_star:.0f}): {row['status']}, "
              f"{'met' if row['solved'] else 'not met: ' + row['furthest_goal']}; nutation "
              f"{_num(row['nutation_hz'])} Hz damping {_num(row['nutation_damping'])}; least damping "
              f"{row['min_damping_ratio']:.4f} ({row['least_damped']}); max Re {row['max_real_part_per_s']:.3g} "
              f"({row['rightmost']}); peak {_num(row['sensitivity_peak'])}; tilt "
              f"{_num(row['tilt_voltage_amplitude_v'])} V (2x {_num(row['tilt_voltage_2x_v'])} V); max Re without "
              "each lag: "
              + ", ".join(f"{k} {row['max_real_part_without_' + k.replace(' ', '_').replace('/', '')]:.3g}"
                          for k in ABLATIONS) + f"; {row['wall_s']:.0f} s", flush=True)
    files["study.csv"] = csv_bytes(rows)
    files["study.json"] = json_bytes({"spec": SPEC, "spec_sha256": spec.sha256, "model": str(model.path),
                                      "model_sha256": model.sha256, "speed_rpm": SPEED_RPM,
                                      "cancelling_cross_damping_v_s_per_rad": d_star, "rows": rows,
                                      "model_resolved": model.resolved()}, newline=True)
    files["spec.toml"] = read_input_file(spec.path)
    files["start.toml"] = read_input_file(spec.start.path)
    files["study.png"] = png_bytes(figure(rows, d_star))
    print(f"wrote {save_folder(args.out, files)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
