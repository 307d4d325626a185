"""Tune a controller at a design speed: the NLP of a tuning specification solved by IPOPT with exact derivatives,
the result re-verified independently over the spec's band, as one result object (``shfes-tune``'s folder)."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.analysis.check import Floors
from shfes_opt.analysis.metrics import modal_form_of, speed_metrics
from shfes_opt.components.bearing import AXIS_NAMES, GROUPS
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import DATA, DEFAULT_SPEC, SCHEDULE_SPEC, record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import Provenance
from shfes_opt.numerics.iso14839 import zone
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import json_bytes, png_bytes
from shfes_opt.system.closedloop import ClosedLoop, build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.claims import (
    Reverification,
    claims,
    claims_toml,
    reverify,
    spec_floors,
    tuned_controller,
)
from shfes_opt.tuning.nlp import FEASIBILITY_TOL, SolveResult, TuningProblem, solve
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.tuning.spec import TuningSpec, load_spec, provenance_key
from shfes_opt.units import to_rad_per_s
from shfes_opt.workflows.common import PathLike, Result, as_model, as_schedule, require_speed

#: The committed gain schedule a design at a speed away from the default spec's band starts from (issue 20,
#: item 2): its point at the speed, with its own spec (:data:`SCHEDULE_SPEC`).
DEFAULT_SCHEDULE = DATA / "results" / "schedule-2500-5000" / "schedule.json"


class NotMet(ValueError):
    """A result that does not meet its spec has no folder: saving it is refused (the folder would claim it)."""


@dataclass(frozen=True)
class TuneResult(Result):
    """A tuning run: the solve, the tuned controller and its re-verification, the design point before and after.

    ``solved`` is True when every constraint holds at the point returned (optimal, or where IPOPT stopped short
    of optimality at a point meeting them all: ``status`` says which); then ``controller``, ``floors`` and
    ``reverification`` are set. ``passed`` is True when the re-verification passed too; then the design point
    ``before`` and ``after`` and the ``loops`` are set, and only then can the result be saved or plotted.
    """

    spec: TuningSpec
    model: ModelParams
    design_rpm: float
    solve: SolveResult
    problem: TuningProblem = field(repr=False)
    controller: Controller | None = None
    reverification: Reverification | None = None
    floors: Floors | None = None
    before: dict | None = field(default=None, repr=False)
    after: dict | None = field(default=None, repr=False)
    loops: tuple[ClosedLoop, ClosedLoop] | None = field(default=None, repr=False)
    #: claims beyond the band, floors and model (a robust result's uncertainty box and worst plants)
    extra_claims: dict = field(default_factory=dict, repr=False)
    #: the start's file as it was read (``start-controller.toml``; a schedule's point, :func:`schedule_point`) and
    #: its name (the report's ``start_controller``; the spec's start is then the bounds' reference alone)
    start_file: bytes = field(default=b"", repr=False)
    start_name: str = ""

    # ---- the verdict ------------------------------------------------------------------------------------------
    @property
    def failing(self) -> list[tuple[str, float]]:
        """The constraints not met at the point returned, as (name, g) with g > 0 (worst first)."""
        return sorted(self.solve.failing(), key=lambda r: -r[1])

    @property
    def solved(self) -> bool:
        """Every constraint holds at the point returned (optimal or not)."""
        return not self.failing

    @property
    def passed(self) -> bool:
        """Solved and re-verified over the spec's band."""
        return self.solved and self.reverification is not None and self.reverification.passed

    @property
    def status(self) -> str:
        return self.solve.status

    @property
    def iterations(self) -> int:
        return self.solve.iterations

    @property
    def band_rpm(self) -> tuple[float, float]:
        """The speed band [rpm] the re-verification covers (the spec's design speeds' span)."""
        return (min(self.spec.speeds_rpm), max(self.spec.speeds_rpm))

    @property
    def claims(self) -> dict:
        """The ``[claims]`` of the tuned controller: the band, the floors, the model (and any extra claims)."""
        lo, hi = self.band_rpm
        return {**claims(self.model, self.floors or spec_floors(self.spec), lo, hi), **self.extra_claims}

    # ---- files ------------------------------------------------------------------------------------------------
    def summary(self) -> dict:
        """``report.json``: the run (IPOPT's status, the point returned, its iterations and the trial points
        its guard refused), every constraint with the returned point's multiplier, the design point before and
        after and the re-verification."""
        res, spec = self.solve, self.spec
        cons = [{"name": n, "value": float(g), "limit": 0.0, "holds": bool(g <= FEASIBILITY_TOL),
                 "multiplier": float(lam)} for n, g, lam in zip(res.names, res.g, res.lam_g)]
        after = self.after or {}
        start = self.start_name or spec.start.name
        return {"spec": spec.name, "spec_sha256": spec.sha256, "start_controller": start,
                "start_controller_sha256": (spec.start.sha256 if start == spec.start.name
                                            else hashlib.sha256(self.start_file).hexdigest()),
                "bounds_about": spec.start.name, "model": self.model.name,
                "model_sha256": self.model.sha256, "design_speed_rpm": self.design_rpm,
                "speeds_rpm": list(spec.speeds_rpm), "design_margin": spec.design_margin,
                "plants": {p.label: p.factors for p in spec.plants},
                "variables": {v.name: float(x) for v, x in zip(spec.variables, res.theta[self.problem.free])},
                "status": res.status, "success": res.success, "returned": res.returned,
                "iterations": res.iterations, "guarded_points": res.guarded_points, "wall_s": res.wall_s,
                "objective": res.objective,
                "worst_sensitivity_peak": float(res.x[-1]),
                "constraints_note": "each constraint is g <= 0: damping and decay as KS smooth maxima of normalised "
                                    "margins, sensitivity as |S(jw*)| - t at the peak frequencies, headroom as "
                                    "amplitude / allowed - 1",
                "constraints": cons, "min_damping_ratio": after.get("min_damping_ratio"),
                "sensitivity_peak": after.get("sensitivity_peak"),
                "amplifier_voltage_amplitude_v": after.get("amplifier_voltage_amplitude_v"),
                "amplifier_current_amplitude_a": after.get("amplifier_current_amplitude_a"),
                "design_point_before": self.before, "design_point_after": self.after,
                "verification": self.reverification.to_dict() if self.reverification else None}

    def files(self) -> dict[str, bytes]:
        """The result folder: ``controller.toml`` (its ``[claims]`` first), ``report.json``, the spec, the start
        controller, the resolved model and the figures; :class:`NotMet` for a result that did not pass."""
        if not self.passed:
            raise NotMet(f"spec {self.spec.name} at {self.design_rpm:g} rpm: not met ({self.status}; "
                         f"{len(self.failing)} constraints not met, re-verification "
                         f"{'passed' if self.reverification and self.reverification.passed else 'failed or not run'})"
                         "; nothing to save")
        out = {"controller.toml": (claims_toml(self.claims) + self.controller.save_toml()).encode(),
               "report.json": json_bytes(self.summary()), "spec.toml": Path(self.spec.path).read_bytes(),
               "start-controller.toml": self.start_file or Path(self.spec.start.path).read_bytes(),
               "model.resolved.json": json_bytes(self.model.resolved())}
        out.update({name: png_bytes(fig) for name, fig in self.plot().items()})
        return out

    def failing_files(self) -> dict[str, bytes]:
        """For a result that did not pass, the best point reached, kept for inspection and never claimed
        (``failing-controller.toml``: no ``[claims]``, a first line saying so), with ``report.json``, the spec and
        the start: the folder ``shfes-tune`` writes as ``DIR-failing/``."""
        if self.passed:
            raise ValueError("failing_files: the result passed (its folder is files())")
        res = self.solve
        ctrl = tuned_controller(self.spec, res.theta, f"NOT MET: spec {self.spec.name} at {self.design_rpm:g} rpm "
                                                      f"({res.status})")
        head = (f"# NOT MET, never claimed: {res.status}, {len(self.failing)} constraints not met or the "
                "re-verification failed (report.json)\n")
        return {"failing-controller.toml": (head + ctrl.save_toml()).encode(),
                "report.json": json_bytes(self.summary()), "spec.toml": Path(self.spec.path).read_bytes(),
                "start-controller.toml": self.start_file or Path(self.spec.start.path).read_bytes()}

    def plot(self) -> dict[str, Figure]:
        """Poles before and after (``poles.png``), sensitivity per axis (``sensitivity.png``), amplifier voltage
        per source (``amplifiers.png``) at the design speed."""
        if self.loops is None:
            raise NotMet(f"spec {self.spec.name} at {self.design_rpm:g} rpm: not met; nothing to plot")
        return _figures(*self.loops, self.design_rpm)


def schedule_point(schedule: GainSchedule | PathLike, rpm: float) -> str:
    """A gain schedule's point at ``rpm`` [rpm] (its interpolation, :meth:`GainSchedule.theta`) as a controller
    file's text: the start of a design at that speed; every tuned value's source names the schedule and the speed.
    """
    sched = as_schedule(schedule)
    label = f"{record_name(schedule) if not isinstance(schedule, GainSchedule) else 'a gain schedule'} at {rpm:g} rpm"
    th = sched.theta(float(rpm))
    values = {provenance_key(n): float(x) for n, x in zip(sched.structure.parameter_names(), th)}
    source = f"tuned: {label} (the schedule's interpolation)"
    kept = tuple(p for p in sched.structure.provenance if p.key not in values)
    prov = kept + tuple(Provenance(k, v, "tuned", source) for k, v in values.items())
    ctrl = dataclasses.replace(sched.structure.unpack(th), name=f"schedule-point-{rpm:g}",
                               description=f"the gain schedule {label}", provenance=prov, path="", sha256="")
    return ctrl.save_toml()


def default_schedule_start(speed_rpm: float) -> Path | None:
    """The schedule a design at ``speed_rpm`` [rpm] starts from when the caller names no spec and no start:
    :data:`DEFAULT_SCHEDULE` away from the default spec's band, else None (the spec's own start)."""
    base = load_spec(DEFAULT_SPEC)
    return None if min(base.speeds_rpm) <= speed_rpm <= max(base.speeds_rpm) else DEFAULT_SCHEDULE


def require_in_schedule(schedule: GainSchedule | PathLike, speed_rpm: float) -> GainSchedule:
    """The schedule, loaded; ValueError (naming the command that designs there) for a speed outside its design
    speeds, where its point would be an end design held, not a design."""
    sched = as_schedule(schedule)
    d0, d1 = float(min(sched.design_rpm)), float(max(sched.design_rpm))
    if not d0 <= speed_rpm <= d1:
        name = record_name(schedule) if not isinstance(schedule, GainSchedule) else "the schedule"
        raise ValueError(f"speed {speed_rpm:g} rpm: outside {name}'s design speeds {d0:g}-{d1:g} rpm; "
                         f"shfes-schedule --from {min(d0, speed_rpm):g} --to {max(d1, speed_rpm):g} designs there")
    return sched


def route_to(speed_rpm: float, from_schedule: bool) -> str:
    """The command that gets a design at ``speed_rpm`` [rpm] where a tune did not: a start from the committed
    schedule's point inside its range (unless that was the start), else a schedule through the speed."""
    sched = as_schedule(DEFAULT_SCHEDULE)
    if not from_schedule and float(min(sched.design_rpm)) <= speed_rpm <= float(max(sched.design_rpm)):
        return (f"shfes-tune --speed {speed_rpm:g} --from-schedule {record_name(DEFAULT_SCHEDULE)} starts from the "
                "committed schedule's point there")
    return (f"shfes-schedule --from {min(2500.0, speed_rpm):g} --to {max(5000.0, speed_rpm):g} designs a chain "
            f"through {speed_rpm:g} rpm")


@single_blas_thread()
def tune(speed_rpm: float | None = None, *, spec: TuningSpec | PathLike | None = None,
         model: ModelParams | PathLike | None = None, start: Controller | PathLike | None = None,
         start_schedule: GainSchedule | PathLike | None = None, max_iter: int | None = None,
         progress: TextIO | None = None, require_corners: bool = False) -> TuneResult:
    """Tune the controller of a specification at a design speed.

    The result is re-verified over the spec's band on the spec's plants and on every corner of its box of
    plants (:func:`~shfes_opt.tuning.claims.reverify`, every goal as a floor). It passes (and saves, with claims
    on the nominal plant) when the spec's plants hold; a corner that does not is reported in ``report.json``
    (``verification.corners.failing``), and with ``require_corners`` the result does not pass.

    Parameters
    ----------
    speed_rpm : float, optional
        Design speed [rpm]; the spec's speeds are moved to it with the spec's spread (default: the spec's own).
    spec : TuningSpec or path, optional
        Tuning specification (default: the shipped ``tuning/full-speed.toml``; with ``start_schedule``,
        ``tuning/schedule.toml``, the committed schedules' own).
    model : ModelParams or path, optional
        Plant description (default: the shipped ``models/shfes-100kwh.toml``).
    start : Controller or path, optional
        Start controller (structure and starting point), instead of the spec's.
    start_schedule : GainSchedule or path, optional
        Start from this gain schedule's point at ``speed_rpm`` instead (:func:`schedule_point`; it must have the
        spec's stages; the variables' bounds stay about the spec's own start, as a schedule's design points'): a
        design at any speed of a committed schedule's range (:data:`DEFAULT_SCHEDULE`).
    max_iter : int, optional
        IPOPT iterations (default: the spec's).
    progress : text stream, optional
        Where IPOPT's iterations are printed (None: quiet).
    require_corners : bool
        Refuse a result that falls short on any corner of the spec's box (default: report it).

    Returns
    -------
    TuneResult
        ``passed`` says whether it met the spec and its re-verification; ``save(folder)`` writes
        ``shfes-tune``'s folder.
    """
    theta_start = None
    if start_schedule is not None:
        if start is not None or speed_rpm is None:
            raise ValueError("start_schedule: give it with a speed_rpm, and not with start")
        spec = spec if isinstance(spec, TuningSpec) else load_spec(SCHEDULE_SPEC if spec is None else spec)
        sched = require_in_schedule(start_schedule, speed_rpm)
        if sched.structure.parameter_names() != spec.start.parameter_names():
            raise ValueError(f"start_schedule: its structure's parameters are not those of {spec.name}'s start "
                             f"{spec.start.name} (a schedule of this spec's structure is needed)")
        theta_start = sched.theta(float(speed_rpm))
        start_file = schedule_point(start_schedule, speed_rpm).encode()
        start_name = f"schedule-point-{speed_rpm:g}"
    else:
        spec = DEFAULT_SPEC if spec is None else spec
        if start is not None and not isinstance(spec, TuningSpec):
            spec = load_spec(spec, start=start)
        elif not isinstance(spec, TuningSpec):
            spec = load_spec(spec)
        elif start is not None:
            raise ValueError("start: give it with a spec file, or replace the TuningSpec's start yourself")
        start_file = Path(spec.start.path).read_bytes() if spec.start.path else b""
        start_name = spec.start.name
    model = as_model(model)
    if max_iter is not None and not 1 <= int(max_iter) <= 10000:
        raise ValueError(f"max_iter = {max_iter}: must be in 1..10000")
    if speed_rpm is not None:
        spec = spec.with_speed(require_speed("speed_rpm", speed_rpm, model, positive=True))
    require_speed(f"{spec.path}: design speeds up to", max(spec.speeds_rpm), model)
    design = sorted(spec.speeds_rpm)[len(spec.speeds_rpm) // 2]
    if progress is not None:
        print(f"shfes-tune: spec {spec.name}: {len(spec.plants)} plants x speeds "
              f"{', '.join(f'{s:g}' for s in spec.speeds_rpm)} rpm, {len(spec.variables)} variables",
              file=progress, flush=True)
    prob = TuningProblem.build(spec, model)
    if theta_start is not None:
        # started at the schedule's point, the bounds still about the spec's own start (as shfes-schedule's
        # design points: TuningProblem.retarget)
        prob = prob.retarget(spec.speeds_rpm, theta_start)
    res = solve(prob, stream=progress, max_iter=max_iter)
    result = TuneResult(spec, model, design, res, prob, start_file=start_file, start_name=start_name)
    if not result.solved:
        return result
    tuned = tuned_controller(spec, res.theta, f"spec {spec.name} at {design:g} rpm")
    verification = reverify(spec, model, tuned, require_corners=require_corners)
    result = dataclasses.replace(result, controller=tuned, reverification=verification, floors=spec_floors(spec))
    if not verification.passed:
        return result
    plant = build_plant(model)
    cl_before, cl_after = build_closed_loop(plant, spec.start), build_closed_loop(plant, tuned)
    return dataclasses.replace(result, before=design_point_summary(cl_before, design),
                               after=design_point_summary(cl_after, design), loops=(cl_before, cl_after))


def design_point_summary(cl, rpm: float) -> dict:
    """Damping, sensitivity per axis and amplifier amplitudes per channel and source at one speed."""
    m = speed_metrics(cl, rpm, exact=True)
    out = {"speed_rpm": rpm, "max_real_part": m.max_real_part, "exact_eddy_max_real_part": m.exact.max_real_part,
           "exact_eddy_unstable_count": m.exact.unstable_count, "min_damping_ratio": m.min_damping_ratio}
    if m.peaks is not None:
        out["sensitivity_peak"] = {AXIS_NAMES[p.channel]: {"abs": p.peak_abs, "zone": zone(p.peak_abs),
                                                     "f_hz": p.f_peak_hz} for p in m.peaks}
        h = m.harmonic
        out["amplifier_voltage_amplitude_v"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["v_amp"])))
        out["amplifier_current_amplitude_a"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["i_coil"])))
        out["dac_amplitude_v"] = dict(zip(AXIS_NAMES, map(float, h.amplitude["v_cmd"])))
        out["amplifier_voltage_by_source_v"] = {src: dict(zip(AXIS_NAMES, map(float, a)))
                                                for src, a in h.by_source["v_amp"].items()}
    return out



def _figures(cl_before: ClosedLoop, cl_after: ClosedLoop, rpm: float) -> dict[str, Figure]:
    """Poles before and after, sensitivity per axis, amplifier voltage per source."""
    out = {}
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    for cl, label, mk in ((cl_before, "start", "x"), (cl_after, "tuned", "o")):
        lam = modal_form_of(cl, cl.linearize(to_rad_per_s(rpm))).poles()
        lam = lam[(np.abs(lam) < 2 * np.pi * 1000) & (lam.imag >= 0)]
        ax.scatter(lam.real, lam.imag / (2 * np.pi), marker=mk, s=14, label=label, facecolors="none"
                   if mk == "o" else None)
    ax.set_xlim(-60, 2)
    ax.set_xlabel("Re [1/s]")
    ax.set_ylabel("Im / 2 pi [Hz]")
    ax.set_title(f"closed-loop poles below 1 kHz at {rpm:g} rpm")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    out["poles.png"] = fig
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    w = 2 * np.pi * np.logspace(-1, np.log10(5000), 1500)
    for cl, ls in ((cl_before, ":"), (cl_after, "-")):
        lin = cl.linearize(to_rad_per_s(rpm))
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
    out["sensitivity.png"] = fig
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
        ax.set_xticks(x + 0.3, list(GROUPS))
        ax.set_ylabel("voltage amplitude [V]")
        ax.set_title(f"tuned: amplifier voltage per source at {rpm:g} rpm (sum bounds the peak)")
        ax.legend(fontsize=7)
    out["amplifiers.png"] = fig
    return out

