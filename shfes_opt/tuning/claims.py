"""What a tuning run establishes and writes into its controller: the tuned controller with its sources, the
check's floors that the spec implies, the independent re-verification over the spec's band, and the claims
(``[claims]`` of a controller file, ``claims`` of a schedule) that ``shfes-check --claimed`` re-checks in CI."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from shfes_opt.analysis.check import CheckResult, Floors, check, speed_grid
from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.control.controller import CLAIMABLE_FLOORS, Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import Provenance
from shfes_opt.numerics.iso14839 import zone_of_limit
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.goals import AmplifierHeadroom, MinDamping
from shfes_opt.tuning.spec import TuningSpec, provenance_key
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
    """What a verification over ``lo_rpm``..``hi_rpm`` [rpm] established: the band, the floors and the model file
    it ran on (a controller's ``[claims]``, a schedule's ``claims``)."""
    return {"from_rpm": float(lo_rpm), "to_rpm": float(hi_rpm), "min_damping": floors.min_damping,
            "zone": floors.zone, "headroom": floors.headroom, "floors": list(CLAIMABLE_FLOORS),
            "model": record_name(model.path)}


def claims_toml(table: dict) -> str:
    """The ``[claims]`` table of a controller file (numbers as ``%g``, strings and lists as JSON)."""
    lines = [f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {json.dumps(v)}" for k, v in table.items()]
    return "[claims]\n" + "\n".join(lines) + "\n\n"


def spec_floors(spec: TuningSpec) -> Floors:
    """The check's floors that the spec's goals imply: its damping floor and band, its amplifier headroom, and
    the ISO 14839-3 zone its peak limit asks for (:func:`~shfes_opt.numerics.iso14839.zone_of_limit`)."""
    damp = next((g for g in spec.goals if isinstance(g, MinDamping)), None)
    head = next((g for g in spec.goals if isinstance(g, AmplifierHeadroom)), None)
    return Floors(min_damping=damp.floor if damp else 0.0, zone=zone_of_limit(spec.peak_limit),
                  headroom=head.headroom if head else 0.0, f_cap_hz=damp.f_max_hz if damp else 1000.0)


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


@dataclass(frozen=True)
class Reverification:
    """A tuned controller re-verified on every plant of its spec over the spec's band [rpm]."""

    band_rpm: tuple[float, float]
    step_rpm: float
    floors: Floors
    plants: dict[str, PlantVerdict]

    @property
    def passed(self) -> bool:
        return all(v.passed for v in self.plants.values())

    def to_dict(self) -> dict:
        return {"band_rpm": list(self.band_rpm), "step_rpm": self.step_rpm, "floors": self.floors.describe(),
                "plants": {label: v.to_dict() for label, v in self.plants.items()}, "passed": self.passed}


def reverify(spec: TuningSpec, model: ModelParams, ctrl: Controller, step_rpm: float = 10.0) -> Reverification:
    """Independent re-verification of a tuned controller: for every plant of the spec, :func:`check` over the
    spec's speed band every ``step_rpm`` [rpm] (fitted and exact eddy response, every floor), and at the design
    speeds the dense (unsplit) eigenvalues against the symmetry blocks'."""
    lo, hi = min(spec.speeds_rpm), max(spec.speeds_rpm)
    grid = speed_grid(lo, hi, step_rpm)
    floors = spec_floors(spec)
    plants = {}
    for variant in spec.plants:
        cl = build_closed_loop(build_plant(variant.apply(model)), ctrl)
        res = check(cl, grid, floors)
        gap = 0.0
        for rpm in spec.speeds_rpm:
            lin = cl.linearize(to_rad_per_s(rpm))
            dense = np.sort_complex(np.linalg.eigvals(lin.A))
            blocks = np.sort_complex(modal_form_of(cl, lin).poles())
            gap = max(gap, float(np.abs(dense - blocks).max() / np.abs(dense).max()))
        plants[variant.label] = PlantVerdict(res, gap)
    return Reverification((lo, hi), step_rpm, floors, plants)
