"""Closed-loop sweep across speeds: Campbell diagram, damping map, sensitivity and harmonic response per speed,
written to a result folder with the resolved model and controller that produced it."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from shfes_opt.analysis.metrics import F_CAP_HZ, speed_metrics, sweep
from shfes_opt.numerics.iso14839 import zone
from shfes_opt.system.closedloop import ClosedLoop
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.units import RPM
from shfes_opt.output.files import building_folder, png_bytes, require_finite, write_bytes_atomic, write_text_atomic

CAMPBELL_F_MAX_HZ = 400.0
FIGURE_DPI = 120


def per_speed_table(cl: ClosedLoop, speeds_rpm: np.ndarray, n_freq: int = 300, lins: dict | None = None) -> list[dict]:
    """Per speed: max real part (fitted and exact eddy), min damping (poles below 1 kHz), sensitivity peak and
    zone per axis, amplifier voltage and current amplitude bounds per axis."""
    rows = []
    lins = lins or {}
    for rpm in speeds_rpm:
        m = speed_metrics(cl, rpm, n_freq=n_freq, exact=True, lin=lins.get(rpm))
        row = {"speed_rpm": float(rpm), "max_real_part": m.max_real_part,
               "exact_eddy_max_real_part": m.exact.max_real_part,
               "exact_eddy_unstable_count": m.exact.unstable_count, "min_damping_ratio": m.min_damping_ratio}
        if m.peaks is not None:
            for p in m.peaks:
                row[f"sensitivity_{AXIS_NAMES[p.channel]}"] = p.peak_abs
                row[f"zone_{AXIS_NAMES[p.channel]}"] = zone(p.peak_abs)
            for k, a in enumerate(AXIS_NAMES):
                row[f"v_amp_{a}_v"] = float(m.harmonic.amplitude["v_amp"][k])
                row[f"i_coil_{a}_a"] = float(m.harmonic.amplitude["i_coil"][k])
        rows.append(row)
    return rows


def run_sweep(cl: ClosedLoop, speeds_rpm: np.ndarray, out: Path) -> dict:
    """Sweep, write the folder, return the summary (also written as ``summary.json``).

    The folder is built under a temporary name beside ``out`` and swapped into place when every file is written
    (:class:`shfes_opt.output.files.building_folder`): a sweep that fails or is killed leaves the previous folder whole.
    """
    with building_folder(out) as tmp:
        return _write_sweep(cl, speeds_rpm, tmp)


def _write_sweep(cl: ClosedLoop, speeds_rpm: np.ndarray, out: Path) -> dict:
    meta = {"model": cl.plant.model.name, "model_sha256": cl.plant.model.sha256,
            "controller": cl.controller.name, "controller_sha256": cl.controller.sha256}
    lins = {rpm: cl.linearize(rpm * RPM) for rpm in speeds_rpm}          # one linearisation per speed
    camp = sweep(cl, speeds_rpm, metadata=meta, lins=lins)
    camp.save(out, f_max_hz=CAMPBELL_F_MAX_HZ)
    harmonics = tuple(cl.plant.model.sensor.runout.harmonics)
    fig = camp.plot_campbell(f_max_hz=CAMPBELL_F_MAX_HZ, harmonics=harmonics,
                             title=f"Campbell diagram: {cl.controller.name}")
    write_bytes_atomic(out / "campbell.png", png_bytes(fig, FIGURE_DPI))
    fig = camp.plot_damping(f_max_hz=F_CAP_HZ, zeta_floor=0.0,
                            title=f"damping map: {cl.controller.name} (poles below {F_CAP_HZ / 1000:g} kHz)")
    fig.axes[0].set_ylim(-0.02, 0.25)          # the region that decides stability; well-damped poles sit above
    write_bytes_atomic(out / "damping.png", png_bytes(fig, FIGURE_DPI))
    rows = per_speed_table(cl, speeds_rpm, lins=lins)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(out / "per_speed.csv", buf.getvalue())
    maxre = np.array([r["max_real_part"] for r in rows])
    exact = np.array([r["exact_eddy_max_real_part"] for r in rows])
    zeta = np.array([r["min_damping_ratio"] for r in rows])
    summary = dict(meta, speeds_rpm=[float(s) for s in speeds_rpm],
                   worst_max_real_part=float(maxre.max()), worst_max_real_speed_rpm=float(speeds_rpm[maxre.argmax()]),
                   worst_exact_eddy_max_real_part=float(exact.max()),
                   exact_eddy_unstable_speeds_rpm=[float(s) for s, r in zip(speeds_rpm, rows)
                                                   if r["exact_eddy_unstable_count"] > 0],
                   worst_min_damping_ratio=float(zeta.min()),
                   worst_min_damping_speed_rpm=float(speeds_rpm[zeta.argmin()]),
                   unstable_speeds_rpm=[float(s) for s, m in zip(speeds_rpm, maxre) if m >= 0])
    require_finite({"per_speed": rows, "summary": summary}, "sweep")
    with np.load(out / "campbell.npz") as npz:
        require_finite({k: npz[k] for k in npz.files}, "sweep: campbell.npz")
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1))
    cl.plant.model.save_resolved(out / "model.resolved.json")
    write_text_atomic(out / "controller.toml", cl.controller.save_toml())
    if cl.controller.path:
        write_bytes_atomic(out / "controller.source.toml", Path(cl.controller.path).read_bytes())
    return summary
