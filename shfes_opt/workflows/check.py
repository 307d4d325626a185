"""Check a controller or a gain schedule over a speed range: every floor at every speed, swept densely
(``shfes-check``; CI runs it with ``claimed=True`` on every committed controller and schedule)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.analysis.certify import Certificate, certify
from shfes_opt.analysis.check import OPTIONAL_FLOORS, CheckResult, Floors, speed_grid
from shfes_opt.analysis.check import check as check_loop
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import InputError
from shfes_opt.numerics.iso14839 import zone_limit
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import json_bytes, png_bytes
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import Plant, build_plant
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.workflows.common import (
    PathLike,
    Result,
    as_controller,
    as_model,
    as_schedule,
    claimed_model_file,
    require_speed,
)

#: The speed range checked when neither the call nor the claims give one [rpm]: the paper's operating range.
DEFAULT_RANGE_RPM = (2500.0, 5000.0)

class NoClaims(ValueError):
    """A check asked for the claimed range and floors of a file that claims nothing."""

    def __init__(self, path: str) -> None:
        self.path = path
        super().__init__(f"{path}: claimed, but the file has no [claims] table")


@dataclass(frozen=True)
class CheckPlan:
    """What one check will do: the controller (a schedule's structure), its tuning vector (None: its own; a
    function of speed [rpm] for a schedule), the model file, the range [rpm] and the floors."""

    controller: Controller
    theta: Callable[[float], np.ndarray] | None
    model_file: ModelParams | PathLike
    from_rpm: float
    to_rpm: float
    step_rpm: float
    floors: Floors
    claimed: bool

    @property
    def speeds_rpm(self) -> np.ndarray:
        return speed_grid(self.from_rpm, self.to_rpm, self.step_rpm)


def plan_check(target: Controller | GainSchedule | PathLike, from_rpm: float | None = None,
               to_rpm: float | None = None, step_rpm: float = 10.0, *, model: ModelParams | PathLike | None = None,
               min_damping: float | None = None, zone: str | None = None, headroom: float | None = None,
               claimed: bool = False, exact_eddy: bool = True) -> CheckPlan:
    """Resolve a check's inputs: a value given here, else (with ``claimed``) the target's claims, else the
    default (2500-5000 rpm, :class:`Floors`). The optional floors (rotor rigid-body damping, decay rate, DAC
    headroom) are judged where the claims name them (a file written before they were claimable names none).
    :class:`NoClaims` when ``claimed`` and the target has none."""
    controller, theta = _target(target)
    claims = controller.claims if claimed else {}
    if claimed and not claims:
        raise NoClaims(controller.path)

    def get(value, key, default):
        return value if value is not None else claims.get(key, default)
    floors = Floors(min_damping=get(min_damping, "min_damping", Floors.min_damping),
                    zone=get(zone, "zone", Floors.zone),
                    headroom=get(headroom, "headroom", Floors.headroom), exact_eddy=exact_eddy,
                    checks=tuple(claims.get("floors", Floors.checks)),
                    # the optional floors (rigid-body damping, decay, DAC headroom): judged where claimed
                    **{key: claims.get(key) for key in OPTIONAL_FLOORS.values()})
    return CheckPlan(controller, theta, claimed_model_file(model, controller.claims, controller.path),
                     float(get(from_rpm, "from_rpm", DEFAULT_RANGE_RPM[0])),
                     float(get(to_rpm, "to_rpm", DEFAULT_RANGE_RPM[1])), float(step_rpm), floors, claimed)


def worst_plant_plans(plan: CheckPlan) -> list[CheckPlan]:
    """The same check on each worst plant a robust result's claims record (``claims.worst_plants``, model files
    relative to the claiming file's folder), which a claimed check runs besides the claimed model; empty for a
    plan that is not the claims' or claims no box. ``InputError`` naming the key for a file that is not there."""
    if not plan.claimed:
        return []
    out = []
    for wp in plan.controller.claims.get("worst_plants", ()):
        wfile = Path(plan.controller.path).parent / wp
        if not wfile.is_file():
            raise InputError(plan.controller.path, "claims.worst_plants", wp, "no such model file next to it")
        out.append(dataclasses.replace(plan, model_file=str(wfile)))
    return out


def claims_of(target: Controller | GainSchedule | PathLike) -> dict:
    """What a controller, a schedule or such a file claims (its ``[claims]``; empty when it claims nothing)."""
    return dict(_target(target)[0].claims)


def _target(target) -> tuple[Controller, Callable | None]:
    """A controller (its own gains) or a gain schedule (its structure, with the schedule's claims and path, and
    the interpolated gains at each speed)."""
    if isinstance(target, GainSchedule):
        return dataclasses.replace(target.structure, claims=target.claims), target.theta
    if isinstance(target, Controller):
        return target, None
    if str(target).endswith(".json"):
        sched = as_schedule(target)
        return dataclasses.replace(sched.structure, path=str(target), claims=sched.claims), sched.theta
    return as_controller(target), None


@dataclass(frozen=True)
class CheckReport(Result):
    """A controller or schedule checked over a range: ``passed``, the shortfalls (:meth:`table`), the worst
    values and the per-speed quantities."""

    plan: CheckPlan
    model: ModelParams
    result: CheckResult = field(repr=False)
    wall_s: float

    @property
    def passed(self) -> bool:
        return self.result.passed

    @property
    def worst(self) -> dict:
        return self.result.worst

    @property
    def speeds_rpm(self) -> np.ndarray:
        return self.result.speeds_rpm

    def table(self) -> str:
        """The shortfalls grouped by quantity (speed ranges, worst value and its speed)."""
        return self.result.table()

    def summary(self) -> dict:
        """``check.json``: what was checked, on which model, the floors, the verdict, the worst values and the
        shortfalls."""
        r, p = self.result, self.plan
        return {"controller": p.controller.name, "file": record_name(p.controller.path) if p.controller.path else None,
                "schedule": p.theta is not None, "model": record_name(self.model.path),
                "model_sha256": self.model.sha256, "from_rpm": p.from_rpm, "to_rpm": p.to_rpm,
                "step_rpm": p.step_rpm, "speeds": int(r.speeds_rpm.size), "floors": p.floors.describe(),
                "claimed": p.claimed, "passed": r.passed,
                "worst": {k: (float(v) if np.isfinite(v) else None) for k, v in r.worst.items()},
                "shortfalls": [dataclasses.asdict(s) for s in r.shortfalls], "wall_s": self.wall_s}

    def files(self) -> dict[str, bytes]:
        """``check.json``, ``check.png`` and the resolved model."""
        return {"check.json": json_bytes(self.summary()), "model.resolved.json": json_bytes(self.model.resolved()),
                **{n: png_bytes(f) for n, f in self.plot().items()}}

    def plot(self) -> dict[str, Figure]:
        """``check.png``: max real part, least damping, sensitivity peak and amplifier fractions against speed,
        each with its floor."""
        r, fl = self.result, self.plan.floors
        s = r.speeds_rpm
        fig = Figure(figsize=(8, 7), layout="constrained")
        ax = fig.subplots(4, 1, sharex=True)
        ax[0].plot(s, r.per_speed["max_real_part"], label="fitted eddy")
        if np.isfinite(r.per_speed["exact_eddy_max_real_part"]).any():
            ax[0].plot(s, r.per_speed["exact_eddy_max_real_part"], "--", label="exact eddy")
        ax[0].axhline(0.0, color="k", lw=0.7)
        ax[0].set_ylabel("max Re [1/s]")
        ax[1].plot(s, r.per_speed["min_damping_ratio"])
        ax[1].axhline(fl.min_damping, color="r", lw=0.7, ls="--", label=f"floor {fl.min_damping:g}")
        ax[1].set_ylabel(f"least damping\n(< {fl.f_cap_hz:g} Hz)")
        ax[2].plot(s, r.per_speed["sensitivity_peak"])
        ax[2].axhline(zone_limit(fl.zone) if fl.zone != "D" else np.nan, color="r", lw=0.7, ls="--",
                      label=f"zone {fl.zone} limit")
        ax[2].set_ylabel("sensitivity peak")
        ax[3].plot(s, r.per_speed["voltage_fraction"], label="voltage")
        ax[3].plot(s, r.per_speed["current_fraction"], label="current")
        ax[3].axhline(1 - fl.headroom, color="r", lw=0.7, ls="--", label=f"headroom {fl.headroom:g}")
        ax[3].set_ylabel("fraction of limit")
        ax[3].set_xlabel("speed [rpm]")
        for a in ax:
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
        fig.suptitle(f"{self.plan.controller.name} on {self.model.name}: "
                     f"{'PASS' if r.passed else 'FAIL'} ({len(r.shortfalls)} shortfalls)", fontsize=10)
        return {"check.png": fig}


@single_blas_thread()
def run_check(plan: CheckPlan, model: ModelParams, plant: Plant | None = None, jobs: int = 1) -> CheckReport:
    """Run a planned check on ``model`` (``plant``: that model built already, to share one build), its speeds in
    ``jobs`` processes (:func:`~shfes_opt.analysis.check.check`: the same result for any number)."""
    require_speed("to_rpm", plan.to_rpm, model)
    if not (0 <= plan.from_rpm <= plan.to_rpm):
        raise ValueError(f"range {plan.from_rpm:g}..{plan.to_rpm:g} rpm: need 0 <= from <= to")
    t0 = time.perf_counter()
    cl = build_closed_loop(plant if plant is not None else build_plant(model), plan.controller)
    res = check_loop(cl, plan.speeds_rpm, plan.floors, theta=plan.theta, jobs=jobs)
    return CheckReport(plan, model, res, time.perf_counter() - t0)


def run_certificate(plan: CheckPlan, plant: Plant) -> Certificate:
    """The certificate between the grid speeds of a planned check (:func:`~shfes_opt.analysis.certify.certify`):
    every root left of 0, or of ``-min_decay_per_s`` where the plan judges the decay floor."""
    rate = plan.floors.min_decay_per_s if "decay" in plan.floors.judged else 0.0
    return certify(build_closed_loop(plant, plan.controller), plan.speeds_rpm, theta=plan.theta, rate_per_s=rate)


@single_blas_thread()
def check(target: Controller | GainSchedule | PathLike, from_rpm: float | None = None, to_rpm: float | None = None,
          step_rpm: float = 10.0, *, model: ModelParams | PathLike | None = None, min_damping: float | None = None,
          zone: str | None = None, headroom: float | None = None, claimed: bool = False,
          exact_eddy: bool = True, jobs: int = 1) -> CheckReport:
    """Check a controller or a gain schedule at every speed of a range against the pole-margin floors.

    One plant: the model given, else the one the claims name. A robust result's claims also record worst plants
    (``claims.worst_plants``); ``shfes-check --claimed`` runs :func:`worst_plant_plans` of the claimed plan with
    :func:`run_check` on each, as a caller of this function can.

    Parameters
    ----------
    target : Controller, GainSchedule or path
        A controller, a schedule, a controller file (TOML) or a ``schedule.json``.
    from_rpm, to_rpm : float, optional
        The range [rpm] (default: the claims' with ``claimed``, else 2500-5000).
    step_rpm : float
        Grid step [rpm].
    model : ModelParams or path, optional
        The plant (default: the model the target's claims name, else the shipped default).
    min_damping, zone, headroom : optional
        Floors (damping ratio below 1 kHz [-], ISO 14839-3 zone letter, fraction of each amplifier limit kept
        free [-]); default: the claims' with ``claimed``, else :class:`~shfes_opt.analysis.check.Floors`'.
    claimed : bool
        Take the range and floors the target claims (its ``[claims]`` table).
    exact_eddy : bool
        Also judge stability with the exact (unfitted) eddy response.
    jobs : int
        Processes the speeds are checked in (the same result for any number).

    Returns
    -------
    CheckReport
    """
    plan = plan_check(target, from_rpm, to_rpm, step_rpm, model=model, min_damping=min_damping, zone=zone,
                      headroom=headroom, claimed=claimed, exact_eddy=exact_eddy)
    return run_check(plan, as_model(plan.model_file), jobs=jobs)


__all__ = ["CheckPlan", "CheckReport", "NoClaims", "check", "claims_of", "plan_check", "run_certificate", "run_check",
           "worst_plant_plans"]
