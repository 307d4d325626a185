"""A tuning run's result: the tuned controller, its independent re-verification, the report and the figures,
written as one folder that appears whole or not at all."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from shfes_opt.analysis.metrics import modal_form_of, speed_metrics
from shfes_opt.numerics.iso14839 import zone as iso_zone
from shfes_opt.analysis.check import Floors, check, speed_grid
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import CLAIMABLE_FLOORS, Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.output.files import png_bytes
from shfes_opt.inputs.model import ModelParams
from shfes_opt.units import RPM
from shfes_opt.inputs.params import Provenance
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.goals import AmplifierHeadroom, MinDamping
from shfes_opt.tuning.nlp import SolveResult
from shfes_opt.tuning.spec import TuningSpec, provenance_key

#: Resolution of the tuner's and the schedule's figures [dots per inch].
FIGURE_DPI = 110


def tuned_controller(spec: TuningSpec, theta: np.ndarray, label: str) -> Controller:
    """The start controller with the tuned values; the free variables' sources say how they were found."""
    start = spec.start
    ctrl = start.unpack(theta)
    free = {provenance_key(v.name) for v in spec.variables}
    names = start.parameter_names()
    values = {provenance_key(n): float(x) for n, x in zip(names, theta)}
    prov = []
    for p in start.provenance:
        if p.key in free:
            prov.append(Provenance(p.key, values[p.key], "tuned", f"tuned: {label}"))
        else:
            prov.append(p)
    return dataclasses.replace(ctrl, name=f"tuned-{spec.name}", provenance=tuple(prov),
                               description=f"{start.description}; tuned by shfes-tune ({label})", path="", sha256="")


def claims(model: ModelParams, floors: Floors, lo: float, hi: float) -> dict:
    """What a verification over ``lo``..``hi`` rpm established: the band, the floors and the model file it ran on
    (a controller's ``[claims]``, a schedule's ``claims``)."""
    return {"from_rpm": float(lo), "to_rpm": float(hi), "min_damping": floors.min_damping, "zone": floors.zone,
            "headroom": floors.headroom, "floors": list(CLAIMABLE_FLOORS), "model": record_name(model.path)}


def claims_toml(table: dict) -> str:
    """The ``[claims]`` table of a controller file (numbers as ``%g``, strings and lists as JSON)."""
    lines = [f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {json.dumps(v)}" for k, v in table.items()]
    return "[claims]\n" + "\n".join(lines) + "\n\n"


def spec_floors(spec: TuningSpec) -> Floors:
    """The check's floors that the spec's goals imply (its zone from the peak limit)."""
    damp = next((g for g in spec.goals if isinstance(g, MinDamping)), None)
    head = next((g for g in spec.goals if isinstance(g, AmplifierHeadroom)), None)
    zone = next(z for z, lim in (("A", 3.0), ("B", 4.0), ("C", 5.0), ("D", np.inf)) if spec.peak_limit <= lim)
    return Floors(min_damping=damp.floor if damp else 0.0, zone=zone, headroom=head.headroom if head else 0.0,
                  f_cap_hz=damp.f_max_hz if damp else 1000.0)


def verify(spec: TuningSpec, model: ModelParams, ctrl: Controller, step_rpm: float = 10.0) -> dict:
    """Independent re-verification of a tuned controller: for every plant of the spec, ``check`` over the
    spec's speed band every ``step_rpm`` (fitted and exact eddy response, every floor), and at the design
    speeds the dense (unsplit) eigenvalues against the symmetry blocks'."""
    lo, hi = min(spec.speeds_rpm), max(spec.speeds_rpm)
    grid = speed_grid(lo, hi, step_rpm)
    floors = spec_floors(spec)
    out = {"band_rpm": [lo, hi], "step_rpm": step_rpm, "floors": floors.describe(), "plants": {}}
    ok = True
    for variant in spec.plants:
        cl = build_closed_loop(build_plant(variant.apply(model)), ctrl)
        res = check(cl, grid, floors)
        dense_gap = 0.0
        for rpm in spec.speeds_rpm:
            lin = cl.linearize(rpm * RPM)
            dense = np.sort_complex(np.linalg.eigvals(lin.A))
            blocks = np.sort_complex(modal_form_of(cl, lin).poles())
            dense_gap = max(dense_gap, float(np.abs(dense - blocks).max() / np.abs(dense).max()))
        out["plants"][variant.label] = {
            "passed": res.passed, "speeds": int(grid.size), "shortfalls": len(res.shortfalls),
            "table": None if res.passed else res.table(),
            "worst": {k: (None if not np.isfinite(v) else float(v)) for k, v in res.worst.items()},
            "dense_vs_block_eigenvalues_rel": dense_gap}
        ok &= res.passed and dense_gap < 1e-8
    out["passed"] = bool(ok)
    return out


def design_point_summary(cl, rpm: float) -> dict:
    """Damping, sensitivity per axis and amplifier amplitudes per channel and source at one speed."""
    m = speed_metrics(cl, rpm, exact=True)
    out = {"speed_rpm": rpm, "max_real_part": m.max_real_part, "exact_eddy_max_real_part": m.exact.max_real_part,
           "exact_eddy_unstable_count": m.exact.unstable_count, "min_damping_ratio": m.min_damping_ratio}
    if m.peaks is not None:
        out["sensitivity_peak"] = {AXIS_NAMES[p.channel]: {"abs": p.peak_abs, "zone": iso_zone(p.peak_abs),
                                                     "f_hz": p.f_peak_hz} for p in m.peaks}
        h = m.harmonic
        out["amplifier_voltage_amplitude_v"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["v_amp"])))
        out["amplifier_current_amplitude_a"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["i_coil"])))
        out["dac_amplitude_v"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["v_cmd"])))
        out["amplifier_voltage_by_source_v"] = {src: dict(zip(AXIS_NAMES, map(float, a)))
                                                for src, a in h.by_source["v_amp"].items()}
    return out


def report(res: SolveResult, verification: dict, before: dict, after: dict, meta: dict) -> dict:
    cons = []
    for name, g, lam in zip(res.names, res.g, res.lam_g):
        cons.append({"name": name, "value": float(g), "limit": 0.0, "holds": bool(g <= 1e-6),
                     "multiplier": float(lam)})
    return dict(meta, status=res.status, success=res.success, returned=res.returned, iterations=res.iterations,
                wall_s=res.wall_s,
                objective=res.objective, worst_sensitivity_peak=float(res.x[-1]),
                constraints_note="each constraint is g <= 0: damping and decay as KS smooth maxima of normalised "
                                 "margins, sensitivity as |S(jw*)| - t at the peak frequencies, headroom as "
                                 "amplitude / allowed - 1",
                constraints=cons, min_damping_ratio=after["min_damping_ratio"],
                sensitivity_peak=after.get("sensitivity_peak"),
                amplifier_voltage_amplitude_v=after.get("amplifier_voltage_amplitude_v"),
                amplifier_current_amplitude_a=after.get("amplifier_current_amplitude_a"),
                design_point_before=before, design_point_after=after, verification=verification)


def figures(cl_before, cl_after, rpm: float) -> dict[str, bytes]:
    """Poles before and after, sensitivity per axis, amplifier voltage per source (PNG bytes)."""
    from matplotlib.figure import Figure
    out = {}
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    for cl, label, mk in ((cl_before, "start", "x"), (cl_after, "tuned", "o")):
        lam = modal_form_of(cl, cl.linearize(rpm * RPM)).poles()
        lam = lam[(np.abs(lam) < 2 * np.pi * 1000) & (lam.imag >= 0)]
        ax.scatter(lam.real, lam.imag / (2 * np.pi), marker=mk, s=14, label=label, facecolors="none"
                   if mk == "o" else None)
    ax.set_xlim(-60, 2)
    ax.set_xlabel("Re [1/s]")
    ax.set_ylabel("Im / 2 pi [Hz]")
    ax.set_title(f"closed-loop poles below 1 kHz at {rpm:g} rpm")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    out["poles.png"] = png_bytes(fig, FIGURE_DPI)
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    w = 2 * np.pi * np.logspace(-1, np.log10(5000), 1500)
    for cl, ls in ((cl_before, ":"), (cl_after, "-")):
        lin = cl.linearize(rpm * RPM)
        d = lin.input_slice("d_in")
        diag = modal_form_of(cl, lin).transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d]).diagonal(1j * w)
        for k in (0, 2, 4):
            ax.semilogx(w / (2 * np.pi), 20 * np.log10(np.abs(diag[:, k])), ls,
                        label=f"{AXIS_NAMES[k]} ({'start' if ls == ':' else 'tuned'})")
    for lim in (3, 4, 5):
        ax.axhline(20 * np.log10(lim), color="grey", lw=0.7, ls="--")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|S| [dB]")
    ax.set_title(f"ISO 14839-3 sensitivity at {rpm:g} rpm (zone limits A/B/C dashed)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both")
    out["sensitivity.png"] = png_bytes(fig, FIGURE_DPI)
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    m = speed_metrics(cl_after, rpm)
    if m.harmonic is not None:
        srcs = list(m.harmonic.by_source["v_amp"])
        x = np.arange(3)
        for j, src in enumerate(srcs):
            ax.bar(x + 0.8 * j / len(srcs), [m.harmonic.by_source["v_amp"][src][k] for k in (0, 2, 4)],
                   width=0.8 / len(srcs), label=src)
        ch = cl_after.plant.model.amplifier.channels()
        ax.scatter(x + 0.3, [ch[k].voltage_limit_v for k in (0, 2, 4)], marker="_", s=400, color="k",
                   label="voltage limit")
        ax.set_xticks(x + 0.3, ["tilt", "radial", "axial"])
        ax.set_ylabel("voltage amplitude [V]")
        ax.set_title(f"tuned: amplifier voltage per source at {rpm:g} rpm (sum bounds the peak)")
        ax.legend(fontsize=7)
    out["amplifiers.png"] = png_bytes(fig, FIGURE_DPI)
    return out


def to_json(obj) -> bytes:
    def default(o):
        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(type(o))
    return json.dumps(obj, indent=1, default=default).encode()
