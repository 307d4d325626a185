"""Analyse the plant alone or the closed loop at one speed, or sweep the closed loop over speeds
(``shfes-analyze``): poles and damping, ISO 14839-3 sensitivity, loop-at-a-time margins, the amplifiers'
steady amplitudes under runout and imbalance, Campbell and damping maps."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.analysis.metrics import (
    F_CAP_HZ,
    SENS_BAND_HZ,
    ClosedLoopAnalysis,
    campbell,
    modal_form_of,
    speed_metrics,
)
from shfes_opt.analysis.metrics import analyze as analyze_loop
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.numerics.campbell import CampbellSweep
from shfes_opt.numerics.iso14839 import ZONE_LIMITS, zone
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import (
    csv_bytes,
    json_bytes,
    png_bytes,
    require_finite,
)
from shfes_opt.output.result import Result
from shfes_opt.system.closedloop import ClosedLoop, build_closed_loop
from shfes_opt.system.openloop import OpenLoopReport, open_loop_report
from shfes_opt.system.plant import Plant, build_plant
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.units import to_rad_per_s
from shfes_opt.workflows.common import (
    PathLike,
    as_controller,
    as_model,
    as_schedule,
    claimed_model_file,
    require_speed,
)

#: Highest frequency of the sweep's Campbell diagram [Hz].
CAMPBELL_F_MAX_HZ = 400.0
#: Resolution of the sweep's figures [dots per inch].
SWEEP_DPI = 120

def _controller_info(controller: Controller) -> dict:
    return {"name": controller.name, "path": record_name(controller.path) if controller.path else "",
            "sha256": controller.sha256}


def _model_info(model: ModelParams) -> dict:
    return {"name": model.name, "path": record_name(model.path), "sha256": model.sha256}


@dataclass(frozen=True)
class ClosedLoopResult(Result):
    """The closed loop analysed at one speed: :attr:`analysis` holds the numbers
    (:class:`~shfes_opt.analysis.metrics.ClosedLoopAnalysis`), with the model and controller it was made on."""

    analysis: ClosedLoopAnalysis
    model: ModelParams
    controller: Controller
    loop: ClosedLoop = field(repr=False)
    theta: np.ndarray | None = field(default=None, repr=False)

    @property
    def speed_rpm(self) -> float:
        return self.analysis.speed_rpm

    @property
    def stable(self) -> bool:
        """No pole in the right half-plane, fitted and exact eddy response."""
        return self.analysis.steady

    def summary(self) -> dict:
        """The ``--json`` output of ``shfes-analyze --controller``."""
        return dict(self.analysis.to_dict(), controller=_controller_info(self.controller),
                    model=_model_info(self.model))

    def heading(self) -> str:
        """The report's first line: the model and the controller (names and files)."""
        return (f"model {self.model.name} ({record_name(self.model.path)}); controller {self.controller.name} "
                f"({record_name(self.controller.path) if self.controller.path else ''})\n")

    def to_text(self) -> str:
        """The text report of ``shfes-analyze --controller``."""
        return self.heading() + self.analysis.to_text()

    def files(self) -> dict[str, bytes]:
        """``analysis.json``, ``analysis.txt``, the figures, the controller and the resolved model."""
        return {"analysis.json": json_bytes(self.summary()), "analysis.txt": (self.to_text() + "\n").encode(),
                "controller.toml": self.controller.save_toml().encode(),
                "model.resolved.json": json_bytes(self.model.resolved()),
                **{n: png_bytes(f) for n, f in self.plot().items()}}

    def plot(self) -> dict[str, Figure]:
        """``poles.png`` (below 1 kHz) and ``sensitivity.png`` (|S| per axis with the ISO 14839-3 limits)."""
        lam = self.analysis.poles
        lam = lam[(np.abs(lam) < 2 * np.pi * self.analysis.f_cap_hz) & (lam.imag >= 0)]
        fig_p = Figure(figsize=(7, 4))
        ax = fig_p.add_subplot()
        ax.scatter(lam.real, lam.imag / (2 * np.pi), s=12, marker="x")
        ax.axvline(0.0, color="k", lw=0.7)
        ax.set_xlabel("Re [1/s]")
        ax.set_ylabel("Im / 2 pi [Hz]")
        ax.set_title(f"closed-loop poles below {self.analysis.f_cap_hz:g} Hz at {self.speed_rpm:g} rpm")
        ax.grid(alpha=0.3)
        fig_s = Figure(figsize=(7, 4))
        ax = fig_s.add_subplot()
        if self.stable:
            lin = self.loop.linearize(to_rad_per_s(self.speed_rpm), self.theta)
            d = lin.input_slice("d_in")
            w = 2 * np.pi * np.logspace(np.log10(SENS_BAND_HZ[0]), np.log10(SENS_BAND_HZ[1]), 1500)
            diag = modal_form_of(self.loop, lin).transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d]).diagonal(1j * w)
            for k in (0, 2, 4):
                ax.semilogx(w / (2 * np.pi), 20 * np.log10(np.abs(diag[:, k])), label=AXIS_NAMES[k])
            for letter in ("A", "B", "C"):
                ax.axhline(20 * np.log10(ZONE_LIMITS[letter]), color="grey", lw=0.7, ls="--")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "unstable loop: no sensitivity", ha="center", transform=ax.transAxes)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|S| [dB]")
        ax.set_title(f"ISO 14839-3 sensitivity at {self.speed_rpm:g} rpm (zone limits A/B/C dashed)")
        ax.grid(alpha=0.3, which="both")
        return {"poles.png": fig_p, "sensitivity.png": fig_s}


def _plant(model: ModelParams, options: dict | None, eddy_order: int | None) -> ModelParams:
    if options:
        model = model.with_options(**options)
    if eddy_order is not None:
        model = model.with_eddy_order(eddy_order)
    return model


@single_blas_thread()
def analyze(controller: Controller | PathLike | None = None, speed_rpm: float = 0.0, *,
            schedule: GainSchedule | PathLike | None = None, model: ModelParams | PathLike | None = None,
            options: dict | None = None, eddy_order: int | None = None,
            plant: Plant | None = None) -> OpenLoopReport | ClosedLoopResult:
    """Analyse the plant alone (no ``controller`` nor ``schedule``) or the closed loop at ``speed_rpm`` [rpm].

    Parameters
    ----------
    controller : Controller or path, optional
        The controller (a controller file).
    speed_rpm : float
        Spin speed [rpm].
    schedule : GainSchedule or path, optional
        A gain schedule (``schedule.json``), its gains interpolated at ``speed_rpm``, instead of a controller.
    model : ModelParams or path, optional
        The plant (default: the model the controller's or schedule's claims name, else the shipped default).
    options : dict, optional
        Component options to override (``housing``, ``eddy``, ``amplifier``, ``sensor``).
    eddy_order : int, optional
        A fixed order of every eddy-current fit (a study of the fit).
    plant : Plant, optional
        The plant already built from the model with these options (to share one build).

    Returns
    -------
    OpenLoopReport or ClosedLoopResult
    """
    if controller is not None and schedule is not None:
        raise ValueError("give a controller or a schedule, not both")
    sched = as_schedule(schedule) if schedule is not None else None
    ctrl = sched.structure if sched is not None else as_controller(controller) if controller is not None else None
    owner = sched or ctrl
    owner_name = str(schedule) if isinstance(schedule, (str, Path)) else ctrl.path if ctrl else ""
    model = _plant(as_model(claimed_model_file(model, owner.claims if owner else {}, owner_name)), options, eddy_order)
    require_speed("speed_rpm", speed_rpm, model)
    plant = plant if plant is not None else build_plant(model)
    if ctrl is None:
        return open_loop_report(plant, speed_rpm)
    cl = build_closed_loop(plant, ctrl)
    theta = sched.theta(speed_rpm) if sched is not None else None
    return ClosedLoopResult(analyze_loop(cl, speed_rpm, theta), model, ctrl, cl, theta)


def _per_speed_table(cl: ClosedLoop, speeds_rpm: np.ndarray, lins: dict, n_freq: int = 300) -> list[dict]:
    """Per speed: max real part (fitted and exact eddy), min damping (poles below 1 kHz), sensitivity peak and
    zone per axis, amplifier voltage and current amplitude bounds per axis."""
    rows = []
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


@dataclass(frozen=True)
class SweepResult(Result):
    """The closed loop swept over speeds: the Campbell sweep (eigenvalues with whirl labels), a per-speed table
    and its summary (the worst values and where)."""

    model: ModelParams
    controller: Controller
    speeds_rpm: np.ndarray
    campbell: CampbellSweep = field(repr=False)
    rows: list[dict] = field(repr=False)

    def summary(self) -> dict:
        """``summary.json``: the worst max real part (fitted and exact eddy) and least damping and their speeds,
        the unstable speeds."""
        rows, speeds = self.rows, self.speeds_rpm
        maxre = np.array([r["max_real_part"] for r in rows])
        exact = np.array([r["exact_eddy_max_real_part"] for r in rows])
        zeta = np.array([r["min_damping_ratio"] for r in rows])
        return dict(self.campbell.metadata, speeds_rpm=[float(s) for s in speeds],
                    worst_max_real_part=float(maxre.max()), worst_max_real_speed_rpm=float(speeds[maxre.argmax()]),
                    worst_exact_eddy_max_real_part=float(exact.max()),
                    exact_eddy_unstable_speeds_rpm=[float(s) for s, r in zip(speeds, rows)
                                                    if r["exact_eddy_unstable_count"] > 0],
                    worst_min_damping_ratio=float(zeta.min()),
                    worst_min_damping_speed_rpm=float(speeds[zeta.argmin()]),
                    unstable_speeds_rpm=[float(s) for s, m in zip(speeds, maxre) if m >= 0])

    def files(self) -> dict[str, bytes]:
        """``campbell.{csv,json,npz,png}``, ``damping.png``, ``per_speed.csv``, ``summary.json``, the resolved
        model and the controller as used (``controller.toml``) and as read (``controller.source.toml``)."""
        summary = self.summary()
        require_finite({"per_speed": self.rows, "summary": summary}, "sweep")
        out = self.campbell.files(f_max_hz=CAMPBELL_F_MAX_HZ)
        with np.load(io.BytesIO(out["campbell.npz"])) as npz:
            require_finite({k: npz[k] for k in npz.files}, "sweep: campbell.npz")
        out.update({n: png_bytes(f, SWEEP_DPI) for n, f in self.plot().items()})
        out["per_speed.csv"] = csv_bytes(self.rows)
        out["summary.json"] = json_bytes(summary)
        out["model.resolved.json"] = json_bytes(self.model.resolved())
        out["controller.toml"] = self.controller.save_toml().encode()
        if self.controller.path:
            with open(self.controller.path, "rb") as fh:
                out["controller.source.toml"] = fh.read()
        return out

    def plot(self) -> dict[str, Figure]:
        """``campbell.png`` (below 400 Hz, with the runout harmonics) and ``damping.png`` (poles below 1 kHz)."""
        harmonics = tuple(self.model.sensor.runout.harmonics)
        name = self.controller.name
        fig_c = self.campbell.plot_campbell(f_max_hz=CAMPBELL_F_MAX_HZ, harmonics=harmonics,
                                            title=f"Campbell diagram: {name}")
        fig_d = self.campbell.plot_damping(f_max_hz=F_CAP_HZ, zeta_floor=0.0,
                                           title=f"damping map: {name} (poles below {F_CAP_HZ / 1000:g} kHz)")
        fig_d.axes[0].set_ylim(-0.02, 0.25)          # the region that decides stability; well-damped poles sit above
        return {"campbell.png": fig_c, "damping.png": fig_d}


@single_blas_thread()
def sweep(controller: Controller | PathLike, speeds_rpm, *, model: ModelParams | PathLike | None = None,
          options: dict | None = None, eddy_order: int | None = None, plant: Plant | None = None) -> SweepResult:
    """Sweep the closed loop over ``speeds_rpm`` [rpm]: eigenvalues with whirl labels at every speed, and per
    speed the max real part (fitted and exact eddy), the least damping, the sensitivity peaks and the amplifier
    amplitudes. ``model``, ``options``, ``eddy_order`` and ``plant`` as for :func:`analyze`."""
    ctrl = as_controller(controller)
    model = _plant(as_model(claimed_model_file(model, ctrl.claims, ctrl.path)), options, eddy_order)
    speeds = np.asarray(speeds_rpm, float)
    for s in (speeds.min(), speeds.max()):
        require_speed("speeds_rpm", s, model)
    cl = build_closed_loop(plant if plant is not None else build_plant(model), ctrl)
    meta = {"model": model.name, "model_sha256": model.sha256, "controller": ctrl.name,
            "controller_sha256": ctrl.sha256}
    lins = {rpm: cl.linearize(to_rad_per_s(rpm)) for rpm in speeds}          # one linearisation per speed
    camp = campbell(cl, speeds, metadata=meta, lins=lins)
    return SweepResult(model, ctrl, speeds, camp, _per_speed_table(cl, speeds, lins))
