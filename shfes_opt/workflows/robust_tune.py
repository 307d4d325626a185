"""Robust tuning at a design speed (issue 17, item 3): tune on a set of plants, search the uncertainty box for
the worst plant of every goal, add every plant that violates a goal to the set, and tune again, until the worst
plants found meet every goal or the rounds run out.

The set starts as the spec's own plants (the nominal one and its ``plants.scale`` corners). Each round is one
:func:`~shfes_opt.workflows.tune.tune` of the spec with the plants added so far (a plant of the box enters the
NLP as a model file drawn by :meth:`~shfes_opt.inputs.uncertainty.Uncertainty.apply`: rebuilt, not the
parametric loop's approximation), from the spec's own start (the bounds stay the spec's), and one
:func:`~shfes_opt.workflows.worstcase.worst_case` search of the tuned controller over the design band, each worst
plant found rebuilt from its model file and checked every 10 rpm with every goal of the spec as a floor (a plant
the search calls met but the rebuilt plant fails counts as violating). The
search gives lower bounds on the worst case: a round whose worst plants found all meet their goals is *robust as
far as the search sees*, not certified; the Monte Carlo (``shfes-robust``) is the certificate.

Where the rounds run out first, the result says which goal, which plant and which speed stopped it, and with what
value: never a loosened floor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, TextIO

import numpy as np

from shfes_opt.inputs.data import DEFAULT_SPEC, record_name
from shfes_opt.inputs.model import ModelParams, load_model
from shfes_opt.inputs.params import read_input_file
from shfes_opt.inputs.uncertainty import Uncertainty, load_uncertainty
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import json_bytes
from shfes_opt.tuning.claims import spec_floors
from shfes_opt.tuning.spec import TuningSpec, load_spec
from shfes_opt.workflows.common import PathLike, Result, require_speed
from shfes_opt.workflows.robust import DEFAULT_UNCERTAINTY
from shfes_opt.workflows.tune import NotMet, TuneResult, tune
from shfes_opt.workflows.worstcase import WorstCaseResult, worst_case

#: Rounds of tune-and-search (each adds the violating plants its search found).
ROUNDS = 3


@dataclass(frozen=True)
class DrawnPlant:
    """A plant of the uncertainty box as a design plant of the NLP (the interface of
    :class:`~shfes_opt.tuning.spec.PlantVariant`): ``factors`` the point's factors and offsets by key."""

    label: str
    uncertainty: Uncertainty = field(repr=False)
    x: tuple[float, ...]

    @property
    def factors(self) -> dict[str, float]:
        return dict(zip(self.uncertainty.keys, self.x))

    def apply(self, model: ModelParams) -> ModelParams:
        if model.sha256 != load_model(self.uncertainty.model_path()).sha256:
            raise ValueError(f"{self.label}: drawn from {self.uncertainty.model}, not from {model.path}")
        return self.uncertainty.apply(self.uncertainty.model_path(), np.asarray(self.x), self.label)


def violations_of(search: WorstCaseResult | None) -> list[tuple[str, float, float, tuple[float, ...]]]:
    """(row, value, speed [rpm], point) of every row of ``search`` whose worst plant found violates its goal: in the
    search (value > 0, on the parametric loop) or in the verification of that plant rebuilt from its model file
    ([] without a search)."""
    if search is None:
        return []
    failed = {row for v in search.verified if not v.passed for row in v.rows}
    return [(r.name, r.value, r.speed_rpm, tuple(float(v) for v in r.x)) for r in search.rows
            if r.value > 0 or r.name in failed]


def resolve_uncertainty(spec: TuningSpec, uncertainty: Uncertainty | PathLike | None,
                        rounds: int | None) -> tuple[Uncertainty, int]:
    """The box and the rounds of robust tuning: ``uncertainty`` as given, else the spec's ``[robust]`` (its file
    scaled by its ``box_scale``), else the shipped ``tuning/uncertainty.toml``; ``rounds`` as given, else the
    spec's, else :data:`ROUNDS`."""
    if isinstance(uncertainty, Uncertainty):
        unc = uncertainty
    elif uncertainty is not None:
        unc = load_uncertainty(str(uncertainty))
    elif spec.uncertainty is not None:
        unc = load_uncertainty(spec.uncertainty).scaled(spec.box_scale)
    else:
        unc = load_uncertainty(DEFAULT_UNCERTAINTY)
    return unc, int((spec.robust_rounds if spec.uncertainty is not None else ROUNDS) if rounds is None else rounds)


@dataclass(frozen=True)
class Round:
    """One round: the plants it tuned on, its tune and its search (None where the tune did not pass)."""

    plants: tuple[str, ...]
    tune: TuneResult = field(repr=False)
    search: WorstCaseResult | None = field(default=None, repr=False)

    @property
    def violations(self) -> list[tuple[str, float, float, tuple[float, ...]]]:
        """(row, value, speed [rpm], point) of every row whose worst plant found violates its goal
        (:func:`violations_of`)."""
        return violations_of(self.search)

    @property
    def reverification_shortfalls(self) -> list[str]:
        """Where the tune's own re-verification (its plants every 10 rpm, every goal) fell short: per failing
        plant its first shortfall and how many there are, as one line (empty when it passed or did not run)."""
        rv = self.tune.reverification
        out = []
        for label, v in (rv.plants.items() if rv is not None else ()):
            if not v.passed:
                s = v.check.shortfalls[0] if v.check.shortfalls else None
                out.append(f"{label}: {s.quantity} {s.value:.4g} against {s.limit:.4g} at {s.speed_rpm:g} rpm"
                           f" ({len(v.check.shortfalls)} shortfalls)"
                           if s is not None else f"{label}: the dense and block eigenvalues differ")
        return out

    def to_dict(self) -> dict[str, Any]:
        t = self.tune
        return {"plants": list(self.plants), "tune_status": t.status, "tune_iterations": t.iterations,
                "tune_passed": t.passed, "constraints_not_met": len(t.failing),
                "reverification_shortfalls": self.reverification_shortfalls,
                "search": self.search.summary()["rows"] if self.search is not None else None,
                "violations": [{"row": n, "value": v, "speed_rpm": s} for n, v, s, _ in self.violations]}


@dataclass(frozen=True)
class RobustRounds(Result):
    """Rounds of a design and its worst-case search over a box: what a robust tune and a robust schedule share.
    Saved (the last round's design folder, claiming the box and the worst plants its search found, and
    ``robust.json``) only when :attr:`robust`; else :class:`~shfes_opt.workflows.tune.NotMet`. Subclasses say
    which result a round designed (:meth:`design`) and why an unmet one stopped (:meth:`unmet`)."""

    rounds: tuple
    uncertainty: Uncertainty = field(repr=False)
    #: what the rounds make, in messages
    what: ClassVar[str] = "robust design"

    def design(self, rnd) -> Any:
        """The round's design result (a :class:`TuneResult` or a schedule's)."""
        raise NotImplementedError

    def unmet(self, rnd) -> dict[str, Any]:
        """``robust.json``'s ``stopped`` when the round's design did not pass."""
        raise NotImplementedError

    @property
    def robust(self) -> bool:
        """The last round's design passed and its search found no violating plant."""
        last = self.rounds[-1]
        return self.design(last).passed and last.search is not None and not last.violations

    def summary(self) -> dict[str, Any]:
        last = self.rounds[-1]
        stop = None if self.robust else (
            self.unmet(last) if not self.design(last).passed else
            {"reason": "rounds exhausted with violating plants",
             "violations": [{"row": n, "value": v, "speed_rpm": s, "x": dict(zip(self.uncertainty.keys, x))}
                            for n, v, s, x in last.violations]})
        return {"robust_as_far_as_searched": self.robust, "uncertainty": record_name(self.uncertainty.path),
                "box": self.uncertainty.name, "box_scale": self.uncertainty.scale,
                "rounds": [r.to_dict() for r in self.rounds], "stopped": stop,
                "note": "the search gives lower bounds on the worst case; the Monte Carlo is the certificate"}

    def files(self) -> dict[str, bytes]:
        """The last round's design folder, claiming the box (``uncertainty``, ``box_scale``) and the worst plants
        its search found (``worst_plants``: ``worst/<row>.toml``, written here, which ``shfes-check --claimed``
        checks), the uncertainty file and ``robust.json``; :class:`NotMet` unless :attr:`robust`."""
        if not self.robust:
            raise NotMet(f"{self.what} over {self.uncertainty.name}: not robust as far as searched "
                         f"({len(self.rounds)} rounds); nothing to save")
        last = self.rounds[-1]
        worst = last.search.models()
        design = dataclasses.replace(self.design(last), extra_claims={
            "uncertainty": record_name(self.uncertainty.path), "box_scale": float(self.uncertainty.scale),
            "worst_plants": sorted(worst)})
        return {**design.files(), **worst, "uncertainty.toml": read_input_file(self.uncertainty.path),
                "robust.json": json_bytes(self.summary())}

    def plot(self) -> dict[str, Any]:
        """The last round's design's figures; :class:`NotMet` unless :attr:`robust`."""
        if not self.robust:
            raise NotMet(f"{self.what} over {self.uncertainty.name}: not robust; nothing to plot")
        return self.design(self.rounds[-1]).plot()


def add_violating(added: list[DrawnPlant], rnd: Any, unc: Uncertainty, number: int) -> None:
    """Append the worst plant of every row of round ``number`` (1-based) that violates its goal to ``added``,
    each point once."""
    seen = {p.x for p in added}
    for name, _, _, x in rnd.violations:
        if x not in seen:
            seen.add(x)
            added.append(DrawnPlant(f"worst {name} (round {number})", unc, x))


@dataclass(frozen=True)
class RobustTuneResult(RobustRounds):
    """The rounds of :func:`robust_tune`, and the last passing tune (``result``; None when no round's tune
    passed)."""

    what: ClassVar[str] = "robust tuning"

    def design(self, rnd: Round) -> TuneResult:
        return rnd.tune

    def unmet(self, rnd: Round) -> dict[str, Any]:
        return {"reason": "the tune did not meet its constraints" if rnd.tune.failing else
                "the tune met its constraints at its design speeds but its re-verification fell short",
                "failing": [n for n, _ in rnd.tune.failing[:10]],
                "reverification_shortfalls": rnd.reverification_shortfalls}

    @property
    def result(self) -> TuneResult | None:
        passing = [r.tune for r in self.rounds if r.tune.passed]
        return passing[-1] if passing else None


@single_blas_thread()
def robust_tune(speed_rpm: float | None = None, *, spec: TuningSpec | PathLike = DEFAULT_SPEC,
                uncertainty: Uncertainty | PathLike | None = None, rounds: int | None = None,
                max_iter: int | None = None, progress: TextIO | None = None) -> RobustTuneResult:
    """Tune, search the worst plants, add the violating ones, tune again (module docstring).

    ``uncertainty`` and ``rounds`` default to the spec's ``[robust]`` (its file scaled by its ``box_scale``), else
    the shipped ``tuning/uncertainty.toml`` and :data:`ROUNDS`; ``max_iter`` replaces the spec's IPOPT iterations
    per round (an iteration budget, not a goal)."""
    base = spec if isinstance(spec, TuningSpec) else load_spec(spec)
    unc, rounds = resolve_uncertainty(base, uncertainty, rounds)
    model = load_model(unc.model_path())
    if speed_rpm is not None:
        base = base.with_speed(require_speed("speed_rpm", speed_rpm, model, positive=True))
    lo, hi = min(base.speeds_rpm), max(base.speeds_rpm)
    added: list[DrawnPlant] = []
    done: list[Round] = []
    say = (lambda line: print(f"robust tune: {line}", file=progress, flush=True)) if progress else (lambda _: None)
    for k in range(int(rounds)):
        current = dataclasses.replace(base, plants=base.plants + tuple(added))
        say(f"round {k + 1}: tuning on {len(current.plants)} plants")
        t = tune(spec=current, model=model, max_iter=max_iter)
        if not t.passed:
            done.append(Round(tuple(p.label for p in current.plants), t))
            short = done[-1].reverification_shortfalls
            say(f"round {k + 1}: the tune did not pass ({t.status}, {len(t.failing)} constraints not met"
                + (f"; re-verification short on {len(short)} plants: {'; '.join(short[:3])}" if short else "") + ")")
            break
        w = worst_case(t.controller, unc, current, from_rpm=lo, to_rpm=hi, claimed=False,
                       floors=spec_floors(current), progress=progress is not None)
        rnd = Round(tuple(p.label for p in current.plants), t, w)
        done.append(rnd)
        say(f"round {k + 1}: {len(rnd.violations)} rows violated at the worst plants found")
        if not rnd.violations:
            break
        add_violating(added, rnd, unc, k + 1)
    return RobustTuneResult(tuple(done), unc)


__all__ = ["ROUNDS", "DrawnPlant", "RobustRounds", "RobustTuneResult", "Round", "add_violating", "resolve_uncertainty",
           "robust_tune", "violations_of"]
