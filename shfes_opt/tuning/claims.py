"""What a tuning run establishes and writes into its controller: the tuned controller with its sources, the
check's floors that the spec implies (every goal of it), the independent re-verification over the spec's band, and
the claims (``[claims]`` of a controller file, ``claims`` of a schedule) that ``shfes-check --claimed`` re-checks
in CI.

The re-verification runs on the spec's own plants (the optimiser's: nominal and the two corners where every
factor moves one way) and on every corner of the spec's box of plants (``[plants] scale``: Kp, Ki, coil inductance
and eddy lag at either end independently, 16 plants, 14 of which the optimiser never saw). Its verdict
(:attr:`Reverification.passed`) is the spec's plants' -- what the spec asks and the claims state, on the nominal
plant -- unless the corners are required (``require_corners``); a corner that falls short is reported as such in
any case (:attr:`Reverification.failing_corners`, ``report.json``), never dropped.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from shfes_opt.analysis.check import CheckResult, Floors, check, speed_grid, worst_over
from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.control.controller import CLAIM_KEYS, Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import Provenance
from shfes_opt.numerics.iso14839 import zone_of_limit
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.goals import AmplifierHeadroom, MinDamping, MinDecay
from shfes_opt.tuning.spec import PlantVariant, TuningSpec, provenance_key
from shfes_opt.units import to_rad_per_s

#: Largest relative gap between the dense eigenvalues and the symmetry blocks' at a design speed that the
#: re-verification accepts (the blocks are exact up to rounding: 1e-8 is far above rounding, far below a mode).
DENSE_VS_BLOCKS_RTOL = 1e-8


def tuned_controller(spec: TuningSpec, theta: np.ndarray, label: str) -> Controller:
    """The start controller with the tuned values ``theta``; the free variables' sources say how they were
    found (``tuned: <label>``)."""
    start = spec.start
    ctrl = start.unpack(theta)
    free = {provenance_key(v.name) for v in spec.variables}
    values = {provenance_key(n): float(x) for n, x in zip(start.parameter_names(), theta)}
    prov = [Provenance(p.key, values[p.key], "tuned", f"tuned: {label}") if p.key in free else p
            for p in start.provenance]
    return dataclasses.replace(ctrl, name=f"tuned-{spec.name}", provenance=tuple(prov),
                               description=f"{start.description}; tuned by shfes-tune ({label})", path="", sha256="")


def claims(model: ModelParams, floors: Floors, lo_rpm: float, hi_rpm: float) -> dict:
    """What a verification over ``lo_rpm``..``hi_rpm`` [rpm] established: the band, the floors judged with their
    values and the model file it ran on (a controller's ``[claims]``, a schedule's ``claims``)."""
    judged = floors.judged
    values = {CLAIM_KEYS[c]: getattr(floors, CLAIM_KEYS[c]) for c in judged if c in CLAIM_KEYS}
    return {"from_rpm": float(lo_rpm), "to_rpm": float(hi_rpm), **{k: (v if isinstance(v, str) else float(v))
                                                                    for k, v in values.items()},
            "floors": list(judged), "model": record_name(model.path)}


def claims_toml(table: dict) -> str:
    """The ``[claims]`` table of a controller file (numbers as ``%g``, strings and lists as JSON)."""
    lines = [f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {json.dumps(v)}" for k, v in table.items()]
    return "[claims]\n" + "\n".join(lines) + "\n\n"


def spec_floors(spec: TuningSpec) -> Floors:
    """The check's floors that the spec's goals imply, every goal of it: its damping floor and band and its
    rigid-body floor, its decay rate, its amplifier headroom (the DAC's too, as the goal applies it), and the
    ISO 14839-3 zone its peak limit asks for (:func:`~shfes_opt.numerics.iso14839.zone_of_limit`)."""
    damp = next((g for g in spec.goals if isinstance(g, MinDamping)), None)
    decay = next((g for g in spec.goals if isinstance(g, MinDecay)), None)
    head = next((g for g in spec.goals if isinstance(g, AmplifierHeadroom)), None)
    return Floors(min_damping=damp.floor if damp else 0.0, zone=zone_of_limit(spec.peak_limit),
                  headroom=head.headroom if head else 0.0, f_cap_hz=damp.f_max_hz if damp else 1000.0,
                  rigid_body_damping=damp.rigid_floor if damp else None,
                  min_decay_per_s=decay.rate_per_s if decay else None,
                  dac_headroom=head.headroom if head else None)


@dataclass(frozen=True)
class PlantVerdict:
    """The re-verification on one plant of the spec: the check over the band, and the largest relative gap
    between the dense eigenvalues and the symmetry blocks' at the design speeds."""

    check: CheckResult
    dense_vs_blocks_rel: float

    @property
    def passed(self) -> bool:
        return self.check.passed and self.dense_vs_blocks_rel < DENSE_VS_BLOCKS_RTOL

    def to_dict(self) -> dict:
        res = self.check
        return {"passed": res.passed, "speeds": int(res.speeds_rpm.size), "shortfalls": len(res.shortfalls),
                "table": None if res.passed else res.table(),
                "worst": {k: (None if not np.isfinite(v) else float(v)) for k, v in res.worst.items()},
                "dense_vs_block_eigenvalues_rel": self.dense_vs_blocks_rel}


def _finite(d: dict) -> dict:
    """JSON has no infinity: non-finite numbers become null."""
    return {k: (float(v) if isinstance(v, (float, np.floating)) and np.isfinite(v) else
                None if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Reverification:
    """A tuned controller re-verified over the spec's band [rpm] on every plant of its spec (``plants``, every
    ``step_rpm``) and on every corner of the spec's box (``corners``, every ``corner_step_rpm``; a corner that is
    one of the spec's plants shares that plant's verdict, ``same_as``).

    ``passed``: the spec's plants pass, and with ``require_corners`` every corner too.
    """

    band_rpm: tuple[float, float]
    step_rpm: float
    floors: Floors
    plants: dict[str, PlantVerdict]
    corners: dict[str, PlantVerdict] = dataclasses.field(default_factory=dict)
    corner_step_rpm: float | None = None
    same_as: dict[str, str] = dataclasses.field(default_factory=dict)
    require_corners: bool = False

    @property
    def plants_passed(self) -> bool:
        return all(v.passed for v in self.plants.values())

    @property
    def failing_corners(self) -> list[str]:
        """The corners of the box where the controller falls short of a floor (box order)."""
        return [label for label, v in self.corners.items() if not v.passed]

    @property
    def corners_passed(self) -> bool:
        return not self.failing_corners

    @property
    def passed(self) -> bool:
        return self.plants_passed and (self.corners_passed or not self.require_corners)

    @property
    def worst(self) -> tuple[dict, dict]:
        """The worst value of every quantity over ALL plants verified (the spec's and the corners), and the plant
        where each occurs."""
        return worst_over({**{label: v.check for label, v in self.plants.items()},
                           **{label: v.check for label, v in self.corners.items() if label not in self.same_as}})

    def to_dict(self) -> dict:
        worst, where = self.worst
        return {"band_rpm": list(self.band_rpm), "step_rpm": self.step_rpm, "floors": self.floors.describe(),
                "plants": {label: v.to_dict() for label, v in self.plants.items()}, "passed": self.passed,
                "corners": {"count": len(self.corners), "step_rpm": self.corner_step_rpm,
                            "required": self.require_corners, "passed": self.corners_passed,
                            "failing": self.failing_corners,
                            "plants": {label: dict(v.to_dict(), **({"same_as": self.same_as[label]}
                                                                     if label in self.same_as else {}))
                                       for label, v in self.corners.items()}},
                "worst": _finite(worst), "worst_plant": where}


def reverify(spec: TuningSpec, model: ModelParams, ctrl: Controller, step_rpm: float = 10.0, *,
             corner_step_rpm: float | None = None, require_corners: bool = False) -> Reverification:
    """Independent re-verification of a tuned controller: for every plant of the spec, :func:`check` over the
    spec's speed band every ``step_rpm`` [rpm] (fitted and exact eddy response, every goal of the spec as a
    floor), and at the design speeds the dense (unsplit) eigenvalues against the symmetry blocks'; then the same
    check on every corner of the spec's box that is not a plant of the spec, every ``corner_step_rpm`` [rpm]
    (default ``step_rpm``)."""
    lo, hi = min(spec.speeds_rpm), max(spec.speeds_rpm)
    floors = spec_floors(spec)
    plants = {v.label: _verdict(v, spec, model, ctrl, speed_grid(lo, hi, step_rpm), floors) for v in spec.plants}
    step_c = step_rpm if corner_step_rpm is None else corner_step_rpm
    corners, same_as = {}, {}
    for v in spec.corners:
        twin = next((p for p in spec.plants if p.factors == v.factors), None)
        if twin is not None:
            corners[v.label], same_as[v.label] = plants[twin.label], twin.label
        else:
            corners[v.label] = _verdict(v, spec, model, ctrl, speed_grid(lo, hi, step_c), floors)
    return Reverification((lo, hi), step_rpm, floors, plants, corners, step_c if corners else None, same_as,
                          require_corners)


def _verdict(variant: PlantVariant, spec: TuningSpec, model: ModelParams, ctrl: Controller, grid: np.ndarray,
             floors: Floors) -> PlantVerdict:
    """One plant's re-verification: the check over ``grid`` [rpm], the dense eigenvalues at the design speeds."""
    cl = build_closed_loop(build_plant(variant.apply(model)), ctrl)
    res = check(cl, grid, floors)
    gap = 0.0
    for rpm in spec.speeds_rpm:
        lin = cl.linearize(to_rad_per_s(rpm))
        dense = np.sort_complex(np.linalg.eigvals(lin.A))
        blocks = np.sort_complex(modal_form_of(cl, lin).poles())
        gap = max(gap, float(np.abs(dense - blocks).max() / np.abs(dense).max()))
    return PlantVerdict(res, gap)
