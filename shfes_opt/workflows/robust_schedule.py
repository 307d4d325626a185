"""A robust gain schedule (issue 17, item 3): the rounds of :mod:`~shfes_opt.workflows.robust_tune` over a speed
range, every design point at once.

Each round is one :func:`~shfes_opt.workflows.schedule.schedule` of the spec with the plants added so far (every
design point tunes on all of them; a plant of the box enters as a model file drawn by
:meth:`~shfes_opt.inputs.uncertainty.Uncertainty.apply`), verified every 10 rpm on all of them, and one
:func:`~shfes_opt.workflows.worstcase.worst_case` search of the interpolated schedule over the whole range, each
worst plant found rebuilt from its model file and checked every 10 rpm with every goal of the spec as a floor.
Every plant that violates a goal joins the set, and the next round tunes every design point warm-started from this
round's (its design speeds, refinements included, and its values there): a point that met its goals on fewer
plants is the nearest start for more of them, and the points stay independent of one another. The first round
starts as the spec says (its ``start_schedule``, else the chains).

The search gives lower bounds on the worst case: a schedule whose round finds no violating plant is *robust as
far as the search sees*; the Monte Carlo (``shfes-robust``) is the certificate. Where the rounds run out, the
result says which goal, which plant and which speed stopped it: never a loosened floor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, TextIO

from shfes_opt.inputs.data import SCHEDULE_SPEC
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import Uncertainty
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.tuning.claims import spec_floors
from shfes_opt.tuning.spec import TuningSpec, load_spec
from shfes_opt.workflows.common import PathLike
from shfes_opt.workflows.robust_tune import (
    DrawnPlant,
    RobustRounds,
    add_violating,
    resolve_uncertainty,
    violations_of,
)
from shfes_opt.workflows.schedule import ScheduleResult, schedule
from shfes_opt.workflows.worstcase import WorstCaseResult, worst_case


@dataclass(frozen=True)
class ScheduleRound:
    """One round: the plants it tuned on, its schedule and its search (None where the schedule did not pass)."""

    plants: tuple[str, ...]
    schedule: ScheduleResult = field(repr=False)
    search: WorstCaseResult | None = field(default=None, repr=False)

    @property
    def violations(self) -> list[tuple[str, float, float, tuple[float, ...]]]:
        """(row, value, speed [rpm], point) of every row whose worst plant found violates its goal."""
        return violations_of(self.search)

    def to_dict(self) -> dict[str, Any]:
        s = self.schedule
        return {"plants": list(self.plants), "schedule_passed": s.passed, "wall_s": s.wall_s,
                "design_points": {f"{rpm:g}": {"status": s.points[rpm].status, "iterations": s.points[rpm].iterations,
                                               "constraints_not_met": len(s.points[rpm].failing())}
                                  for rpm in s.speeds_rpm},
                "refinements_rpm": list(s.refinements_rpm), "failure": list(s.failure[:20]),
                "search": self.search.summary()["rows"] if self.search is not None else None,
                "violations": [{"row": n, "value": v, "speed_rpm": r} for n, v, r, _ in self.violations]}


@dataclass(frozen=True)
class RobustScheduleResult(RobustRounds):
    """The rounds of :func:`robust_schedule`; saved as the last round's schedule folder (with ``robust.json``)
    only when robust (:class:`~shfes_opt.workflows.robust_tune.RobustRounds`)."""

    what: ClassVar[str] = "robust schedule"

    def design(self, rnd: ScheduleRound) -> ScheduleResult:
        return rnd.schedule

    def unmet(self, rnd: ScheduleRound) -> dict[str, Any]:
        return {"reason": "the schedule did not meet its spec", "failure": list(rnd.schedule.failure[:20])}


@single_blas_thread()
def robust_schedule(from_rpm: float = 2500.0, to_rpm: float = 5000.0, step_rpm: float = 250.0, *,
                    spec: TuningSpec | PathLike = SCHEDULE_SPEC, uncertainty: Uncertainty | PathLike | None = None,
                    rounds: int | None = None, jobs: int = 1, max_iter: int | None = None,
                    progress: TextIO | None = None) -> RobustScheduleResult:
    """Schedule, search the worst plants over the range, add the violating ones, schedule again from this round's
    design points (module docstring). ``uncertainty`` and ``rounds`` default as in
    :func:`~shfes_opt.workflows.robust_tune.robust_tune`; ``jobs`` and ``max_iter`` are
    :func:`~shfes_opt.workflows.schedule.schedule`'s."""
    base = spec if isinstance(spec, TuningSpec) else load_spec(spec)
    unc, rounds = resolve_uncertainty(base, uncertainty, rounds)
    model = load_model(unc.model_path())
    added: list[DrawnPlant] = []
    done: list[ScheduleRound] = []
    warm = None
    say = (lambda line: print(f"robust schedule: {line}", file=progress, flush=True)) if progress else (lambda _: None)
    for k in range(int(rounds)):
        current = dataclasses.replace(base, plants=base.plants + tuple(added))
        say(f"round {k + 1}: scheduling on {len(current.plants)} plants"
            + (" from the last round's design points" if warm is not None else ""))
        s = schedule(from_rpm, to_rpm, step_rpm, spec=current, model=model, jobs=jobs, max_iter=max_iter,
                     progress=progress, warm=warm)
        if not s.passed:
            done.append(ScheduleRound(tuple(p.label for p in current.plants), s))
            say(f"round {k + 1}: the schedule did not pass: " + (s.failure[0] if s.failure else ""))
            break
        lo, hi = min(s.speeds_rpm), max(s.speeds_rpm)
        w = worst_case(s.gains, unc, current, from_rpm=lo, to_rpm=hi, claimed=False, floors=spec_floors(current),
                       progress=progress is not None)
        rnd = ScheduleRound(tuple(p.label for p in current.plants), s, w)
        done.append(rnd)
        say(f"round {k + 1}: {len(rnd.violations)} rows violated at the worst plants found")
        if not rnd.violations:
            break
        add_violating(added, rnd, unc, k + 1)
        warm = s.gains
    return RobustScheduleResult(tuple(done), unc)


__all__ = ["RobustScheduleResult", "ScheduleRound", "robust_schedule"]
