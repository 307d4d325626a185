"""The worst plant of the uncertainty box for a controller or gain schedule, searched goal by goal and verified
(``shfes-worst``; issue 17, item 2).

The search (:mod:`shfes_opt.analysis.worstcase`) runs on one closed loop with the uncertain parameters as
symbolic inputs (:mod:`shfes_opt.system.parametric`): for each row of the spec's goals (the damping and rigid-body
floors, the decay rate, each axis group's sensitivity peak, each group's amplifier voltage, current and DAC
amplitude) the nominal plant over a coarse speed grid, the screened corners, then a local NLP with exact gradients
with respect to the uncertain parameters. Every value it finds is a **lower bound** on the worst case over the box:
a local search can miss a worse plant elsewhere.

Each row's worst plant is then written as a model file (``worst/<row>.toml``, which ``shfes-check FILE --claimed
--model`` takes) and *verified*: rebuilt from that file (the housing FEM and the eddy fit made anew, so the
verdict does not rest on the parametric loop's approximations) and checked over the whole range at every
``step_rpm`` with the target's floors, fitted and exact eddy response.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.analysis.check import Floors, speed_grid
from shfes_opt.analysis.worstcase import (
    LOCAL_ITERATIONS,
    SCREEN_KEYS,
    LoopRows,
    RowWorst,
    largest_scale,
    search,
)
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import DEFAULT_SPEC, SCHEDULE_SPEC, record_name
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import read_input_file
from shfes_opt.inputs.uncertainty import DrawError, Uncertainty, load_uncertainty
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import csv_bytes, json_bytes, png_bytes
from shfes_opt.system.parametric import build_parametric_loop
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.tuning.spec import TuningSpec, load_spec
from shfes_opt.workflows.check import CheckPlan, CheckReport, run_check
from shfes_opt.workflows.common import PathLike, Result
from shfes_opt.workflows.robust import DEFAULT_UNCERTAINTY, plan_draws

#: Speeds of the search's grid at most this far apart [rpm] (the verification then checks every ``step_rpm``):
#: 11 speeds over the 4750-5250 rpm band of the 5000 rpm design, 26 over 2500-5000 rpm.
SEARCH_STEP_RPM = 100.0
#: The row every other row is searched subject to: the spec's decay rate (the loop stable with its margin), so
#: that damping, sensitivity and amplitudes are the worst over plants the controller keeps stable (search's guard).
GUARD_ROW = "min_decay"


@dataclass(frozen=True)
class Verified:
    """One worst plant rebuilt from its model file and checked over the range (``report`` None: refused by
    the model loader, ``refused`` its line)."""

    file: str
    x: tuple[float, ...]
    rows: tuple[str, ...]
    report: CheckReport | None = field(default=None, repr=False)
    refused: str = ""

    @property
    def passed(self) -> bool | None:
        return None if self.report is None else self.report.passed


@dataclass(frozen=True)
class WorstCaseResult(Result):
    """Per goal row the worst plant found (a lower bound on the worst case), and each such plant verified."""

    target: str
    target_file: str | None
    schedule: bool
    uncertainty: Uncertainty = field(repr=False)
    model_text: str = field(repr=False)
    spec: TuningSpec = field(repr=False)
    plan: CheckPlan = field(repr=False)
    search_speeds_rpm: np.ndarray = field(repr=False)
    rows: tuple[RowWorst, ...] = ()
    verified: tuple[Verified, ...] = ()
    evaluations: int = 0
    search_s: float = 0.0
    wall_s: float = 0.0

    @property
    def passed(self) -> bool:
        """Every row's worst value found meets its goal and every worst plant passes the verification."""
        return all(r.value <= 0 for r in self.rows) and all(v.passed for v in self.verified)

    def point(self, x: np.ndarray) -> dict[str, float]:
        return {k: float(v) for k, v in zip(self.uncertainty.keys, x)}

    def summary(self) -> dict[str, Any]:
        """``report.json``: the search (grid, stages, evaluations), per row the nominal, corner and local values
        and the worst plant, and the verification of each worst plant."""
        keys = self.uncertainty.keys
        return {
            "controller": self.target, "file": self.target_file, "schedule": self.schedule,
            "uncertainty": record_name(self.uncertainty.path), "uncertainty_sha256": self.uncertainty.sha256,
            "box": self.uncertainty.name, "box_scale": self.uncertainty.scale, "model": self.uncertainty.model,
            "spec": record_name(self.spec.path) if self.spec.path else None,
            "from_rpm": self.plan.from_rpm, "to_rpm": self.plan.to_rpm,
            "search_speeds_rpm": [float(s) for s in self.search_speeds_rpm],
            "search": (f"per row: the nominal plant at every search speed; the 2^{SCREEN_KEYS} corners of the "
                       f"{SCREEN_KEYS} parameters of largest first-order reach at the row's worst speed; from the "
                       "worst corner, with the exact gradient, L-BFGS-B (the decay row) or SLSQP subject to the decay "
                       "row (every other row); then every row the worst over all the rows' plants"),
            "lower_bound": ("a local search: every value found is a lower bound on the row's worst case over the "
                            "box, not the worst case itself"),
            "guard": (f"every row but {GUARD_ROW} is searched over plants that meet {GUARD_ROW} (on an unstable "
                      "loop a sensitivity or an amplitude has no meaning)"),
            "rows_met_at": "value <= 0 (the spec's goals normalised as the tuner's constraints; sensitivity rows "
                           "peak / limit - 1)",
            "evaluations": self.evaluations, "search_s": round(self.search_s, 3), "passed": self.passed,
            "rows": [{"row": r.name, "value": r.value, "speed_rpm": r.speed_rpm, "stage": r.stage,
                      "nominal": {"value": r.nominal_value, "speed_rpm": r.nominal_speed_rpm},
                      "corner": {"value": r.corner_value, "speed_rpm": r.corner_speed_rpm},
                      "most_influential": [keys[j] for j in r.ranked[:SCREEN_KEYS]],
                      "local_search": r.local_message, "found_by": r.found_by or r.name,
                      "file": _file_of(self.verified, r.name),
                      "x": self.point(r.x)} for r in self.rows],
            "verification": {
                "how": (f"each worst plant rebuilt from its model file and checked {self.plan.from_rpm:g}.."
                        f"{self.plan.to_rpm:g} rpm every {self.plan.step_rpm:g}: {self.plan.floors.describe()}"),
                "plants": [{"file": v.file, "rows": list(v.rows), "passed": v.passed, "refused": v.refused or None,
                            "worst": ({k: (float(w) if np.isfinite(w) else None)
                                       for k, w in v.report.worst.items()} if v.report is not None else None),
                            "shortfalls": (len(v.report.result.shortfalls) if v.report is not None else None)}
                           for v in self.verified]},
        }

    def table(self) -> list[dict[str, Any]]:
        """``worst.csv``: one row per goal row, its values by stage and its worst plant's point."""
        return [{"row": r.name, "nominal": repr(r.nominal_value), "corner": repr(r.corner_value),
                 "worst": repr(r.value), "speed_rpm": repr(r.speed_rpm), "stage": r.stage,
                 **{k: repr(float(v)) for k, v in zip(self.uncertainty.keys, r.x)}} for r in self.rows]

    def models(self) -> dict[str, bytes]:
        """Each verified plant's model file (``worst/<row>.toml``)."""
        return {v.file: self.uncertainty.model_text(self.model_text, np.asarray(v.x), _label(v, self)).encode()
                for v in self.verified}

    def files(self) -> dict[str, bytes]:
        return {"report.json": json_bytes(self.summary()), "worst.csv": csv_bytes(self.table()),
                "uncertainty.toml": read_input_file(self.uncertainty.path),
                **{n: png_bytes(f) for n, f in self.plot().items()}, **self.models()}

    def plot(self) -> dict[str, Figure]:
        """``worst.png``: each row's value at the nominal plant, the worst corner and the local search's end."""
        fig = Figure(figsize=(8, 4), layout="constrained")
        ax = fig.subplots()
        k = np.arange(len(self.rows))
        for off, key, what in ((-0.25, "nominal_value", "nominal"), (0.0, "corner_value", "worst corner"),
                               (0.25, "value", "worst found")):
            ax.bar(k + off, [getattr(r, key) for r in self.rows], width=0.25, label=what)
        ax.axhline(0.0, color="r", lw=0.8, ls="--", label="goal met below")
        ax.set_xticks(k, [r.name for r in self.rows], rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("goal row (met <= 0)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.suptitle(f"{self.target}: worst plants found over {record_name(self.uncertainty.path)} "
                     "(lower bounds on the worst case)", fontsize=10)
        return {"worst.png": fig}


def _file_of(verified: tuple[Verified, ...], row: str) -> str | None:
    return next((v.file for v in verified if row in v.rows), None)


def _label(v: Verified, r: WorstCaseResult) -> str:
    return f"worst plant found for {', '.join(v.rows)} of {r.target}"


def default_spec(target: Controller | GainSchedule | PathLike) -> PathLike:
    schedule = isinstance(target, GainSchedule) or str(target).endswith(".json")
    return SCHEDULE_SPEC if schedule else DEFAULT_SPEC


def _prepare(target, uncertainty, spec, from_rpm, to_rpm, step_rpm, search_step_rpm, claimed):
    """The box, the check plan, the spec, the rows' evaluator on the parametric loop and the search's speeds."""
    unc = uncertainty if isinstance(uncertainty, Uncertainty) else load_uncertainty(str(uncertainty))
    ref = str(target) if not isinstance(target, (Controller, GainSchedule)) else target
    plan, _ = plan_draws(ref, unc, from_rpm, to_rpm, step_rpm, claimed=claimed)
    tspec = spec if isinstance(spec, TuningSpec) else load_spec(spec if spec is not None else default_spec(target))
    controller = plan.controller
    own = controller.pack()
    theta_of_rpm = plan.theta if plan.theta is not None else (lambda rpm: own)
    loop = build_parametric_loop(load_model(unc.model_path()), unc, controller)
    return (unc, plan, tspec, LoopRows(loop, theta_of_rpm, tspec.goals),
            speed_grid(plan.from_rpm, plan.to_rpm, search_step_rpm))


def _row_indices(rows, names) -> tuple[int, ...]:
    unknown = [r for r in rows if r not in names]
    if unknown:
        raise ValueError(f"rows {unknown}: the spec's goal rows are {list(names)}")
    return tuple(names.index(r) for r in rows)


@dataclass(frozen=True)
class LargestBoxResult(Result):
    """The bisection of :func:`largest_box`: one record per trial (``scale``, ``met``, the row's worst value found,
    its speed [rpm], stage and point), in trial order."""

    row: str
    uncertainty: Uncertainty = field(repr=False)
    spec: TuningSpec = field(repr=False)
    trials: tuple[dict[str, Any], ...] = ()

    @property
    def held(self) -> float:
        """The largest scale the search found no violating plant at (0 when none)."""
        return max((t["scale"] for t in self.trials if t["met"]), default=0.0)

    @property
    def failed(self) -> float | None:
        """The smallest scale the search found a violating plant at (None when none)."""
        return min((t["scale"] for t in self.trials if not t["met"]), default=None)

    def summary(self) -> dict[str, Any]:
        """``largest-box.json``."""
        return {"row": self.row, "uncertainty": record_name(self.uncertainty.path),
                "spec": record_name(self.spec.path) if self.spec.path else None, "held": self.held,
                "failed": self.failed,
                "bound": "upper: the largest scale met is an upper bound on the largest box the row holds over",
                "trials": list(self.trials)}

    def files(self) -> dict[str, bytes]:
        return {"largest-box.json": json_bytes(self.summary())}

    def plot(self) -> dict[str, Figure]:
        return {}


@single_blas_thread()
def largest_box(target: Controller | GainSchedule | PathLike, row: str = GUARD_ROW,
                uncertainty: Uncertainty | PathLike = DEFAULT_UNCERTAINTY, spec: TuningSpec | PathLike | None = None,
                *, steps: int = 6, from_rpm: float | None = None, to_rpm: float | None = None,
                claimed: bool = True) -> LargestBoxResult:
    """The largest scaling of the box about its nominal point over which the search finds no plant violating
    ``row`` (:func:`~shfes_opt.analysis.worstcase.largest_scale`: the whole box, then ``steps`` bisections; an
    upper bound on the largest box the goal holds over, the search's values being lower bounds)."""
    unc, _, tspec, evaluator, speeds = _prepare(target, uncertainty, spec, from_rpm, to_rpm, 10.0, SEARCH_STEP_RPM,
                                                claimed)
    names = evaluator.names
    (r,) = _row_indices((row,), names)
    guard = names.index(GUARD_ROW) if GUARD_ROW in names else None
    trials = largest_scale(evaluator, names, r, unc.lo, unc.hi, unc.nominal(), speeds, steps=steps, guard=guard)
    return LargestBoxResult(row, unc, tspec, tuple(
        {"scale": t["scale"], "met": t["met"], "value": t["worst"].value, "speed_rpm": t["worst"].speed_rpm,
         "stage": t["worst"].stage, "x": {k: float(v) for k, v in zip(unc.keys, t["worst"].x)}} for t in trials))


@single_blas_thread()
def worst_case(target: Controller | GainSchedule | PathLike,
               uncertainty: Uncertainty | PathLike = DEFAULT_UNCERTAINTY,
               spec: TuningSpec | PathLike | None = None, *, from_rpm: float | None = None,
               to_rpm: float | None = None, step_rpm: float = 10.0, search_step_rpm: float = SEARCH_STEP_RPM,
               claimed: bool = True, screen_keys: int = SCREEN_KEYS, max_iter: int = LOCAL_ITERATIONS,
               rows: tuple[str, ...] | None = None, verify: bool = True, floors: Floors | None = None,
               progress: bool = False) -> WorstCaseResult:
    """Search the uncertainty box for the worst plant of each goal of ``spec`` and verify each plant found.

    Parameters
    ----------
    target : Controller, GainSchedule or path
        A controller, a schedule, a controller file (TOML) or a ``schedule.json``.
    uncertainty : Uncertainty or path
        The uncertainty file (default: the shipped ``tuning/uncertainty.toml``); its base model is the plant varied.
    spec : TuningSpec or path, optional
        Whose goals are searched (default: ``tuning/full-speed.toml`` for a controller, ``tuning/schedule.toml``
        for a schedule).
    from_rpm, to_rpm, step_rpm
        The range [rpm] (default: the claims') and the verification's grid step [rpm].
    search_step_rpm
        The search's speed grid step, at most [rpm].
    rows
        The goal rows to search (default: all the spec's).
    verify
        Rebuild each worst plant found from its model file and check it over the range (else the search alone).
    floors
        The verification's floors (default: the target's claimed ones, else the check's defaults).
    progress
        One line per row on stderr.
    """
    t0 = time.perf_counter()
    unc, plan, tspec, evaluator, speeds = _prepare(target, uncertainty, spec, from_rpm, to_rpm, step_rpm,
                                                  search_step_rpm, claimed)
    model_text = read_input_file(unc.model_path()).decode("utf-8")
    plan = plan if floors is None else dataclasses.replace(plan, floors=floors)
    controller, names = plan.controller, evaluator.names
    chosen = None if rows is None else _row_indices(rows, names)
    say = (lambda line: print(f"shfes-worst: {line}", file=sys.stderr)) if progress else None
    guard = names.index(GUARD_ROW) if GUARD_ROW in names else None
    found, n_eval = search(evaluator, names, unc.lo, unc.hi, unc.nominal(), speeds, screen_keys=screen_keys,
                           max_iter=max_iter, rows=chosen, guard=guard, progress=say)
    t_search = time.perf_counter() - t0
    plants: dict[tuple[float, ...], list[str]] = {}
    for r in found:
        plants.setdefault(tuple(float(v) for v in r.x), []).append(r.name)
    verified = []
    for x, names_x in (plants.items() if verify else ()):
        file = f"worst/{names_x[0]}.toml"
        label = f"worst plant found for {', '.join(names_x)} of {controller.name}"
        try:
            drawn = unc.apply(unc.model_path(), np.asarray(x), label)
        except DrawError as exc:
            verified.append(Verified(file, x, tuple(names_x), refused=str(exc)))
            continue
        verified.append(Verified(file, x, tuple(names_x), run_check(dataclasses.replace(plan, model_file=drawn),
                                                                     drawn)))
        if say is not None:
            say(f"{file}: {'PASS' if verified[-1].passed else 'FAIL'} over {plan.from_rpm:g}..{plan.to_rpm:g} rpm")
    return WorstCaseResult(
        target=controller.name, target_file=record_name(controller.path) if controller.path else None,
        schedule=plan.theta is not None, uncertainty=unc, model_text=model_text, spec=tspec, plan=plan,
        search_speeds_rpm=speeds, rows=tuple(found), verified=tuple(verified), evaluations=n_eval,
        search_s=t_search, wall_s=time.perf_counter() - t0)


__all__ = ["GUARD_ROW", "SEARCH_STEP_RPM", "LargestBoxResult", "Verified", "WorstCaseResult", "default_spec", "largest_box",
           "worst_case"]
