"""Tuning specifications (``tuning/*.toml`` with a ``[spec]`` table): what to tune, where, against what.

A spec names its start controller (structure and starting point, a controller file), the design speeds, the
plants of a multi-model design, the free tuning variables with bounds and scaling, the objective and the goals
(:mod:`shfes_opt.tuning.goals`). Every number is ``{ value, source }``; a bad entry is one line naming the file,
the key and the value (``InputError``, exit status 2 at the command line).

Example (``tuning/full-speed.toml``)::

    [spec]
    name = "full-speed"
    description = "..."
    [structure]
    start = "full-speed-start.toml"          # controller file: stages and start values, relative to this file
    start_low = "schedule-low-start.toml"    # optional: a schedule's warm start at its lowest speed (same stages)
    start_high = "../results/tune-5000/controller.toml"     # optional: the same at its highest speed
    start_schedule = "../results/schedule-2500-5000/schedule.json"   # optional: every design point's warm start
    [speeds]
    design_rpm = { value = 5000.0, source = "paper: Table 1" }
    spread = { value = 0.05, source = "assumed: ..." }   # speeds design x (1 - spread, 1, 1 + spread)
    [plants]
    scale = { value = 0.1, source = "assumed: ..." }     # Kp, Ki, coil L and eddy lag scaled together
    [variables]
    "tilt.p" = { lo = 0.5, hi = 2.0 }                      # factors of the start value (log scaling)
    "cross.p" = { lo = 0.0, hi = 2e4, linear = 1e3 }       # absolute bounds, linear scaling with that unit
    [objective]
    type = "max_sensitivity"
    gain_change_weight = { value = 1e-3, source = "designed: ..." }
    [goals.min_damping] ...
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from shfes_opt.components.bearing import GROUPS
from shfes_opt.control.controller import Controller, load_controller
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import InputError, Provenance, Section, open_parameter_file
from shfes_opt.inputs.ranges import CONTROLLER_RANGES, SPEC_RANGES
from shfes_opt.tuning.goals import (
    AmplifierHeadroom,
    Goal,
    MaxSensitivity,
    MinDamping,
    MinDecay,
)
from shfes_opt.tuning.schedule import GainSchedule, load_schedule

PLANT_FACTORS = ("kp", "ki", "inductance", "eddy_lag")


@dataclass(frozen=True)
class Variable:
    """One free tuning variable: ``log`` scaling, theta = start exp(z), z in [ln lo, ln hi] (lo, hi factors of
    the start value); or ``linear`` scaling, theta = start + unit z, theta in [lo, hi] (absolute)."""

    name: str
    lo: float
    hi: float
    unit: float | None = None                 # None: log scaling

    @property
    def log(self) -> bool:
        return self.unit is None


@dataclass(frozen=True)
class PlantVariant:
    """A copy of the nominal plant with Kp, Ki, coil inductance and eddy lag scaled by these factors."""

    label: str
    factors: dict

    def apply(self, model: ModelParams) -> ModelParams:
        f = self.factors
        b = model.bearing
        bearing = dataclasses.replace(
            b, kp_tilt_n_m_per_rad=b.kp_tilt_n_m_per_rad * f["kp"], kp_radial_n_per_m=b.kp_radial_n_per_m * f["kp"],
            kp_axial_n_per_m=b.kp_axial_n_per_m * f["kp"], ki_tilt_n_m_per_a=b.ki_tilt_n_m_per_a * f["ki"],
            ki_radial_n_per_a=b.ki_radial_n_per_a * f["ki"], ki_axial_n_per_a=b.ki_axial_n_per_a * f["ki"],
            **{f"eddy_{g}": dataclasses.replace(b.eddy(g), datum_phase_deg=b.eddy(g).datum_phase_deg * f["eddy_lag"])
               for g in GROUPS})
        amp = model.amplifier
        amplifier = dataclasses.replace(amp, **{g: dataclasses.replace(getattr(amp, g), inductance_h=getattr(
            amp, g).inductance_h * f["inductance"]) for g in GROUPS})
        return dataclasses.replace(model, bearing=bearing, amplifier=amplifier)


def box_corners(scale: float) -> tuple[PlantVariant, ...]:
    """Every corner of the box ``1 +- scale`` on Kp, Ki, coil inductance and eddy lag, each factor at either end
    independently (16 plants for a positive ``scale``; none for 0), labelled by their signs, e.g.
    ``kp+ ki- inductance+ eddy_lag+``; the spec's weak and strong corners are two of them."""
    if scale <= 0:
        return ()
    return tuple(PlantVariant(" ".join(f"{k}{'+' if s > 0 else '-'}" for k, s in zip(PLANT_FACTORS, signs)),
                              {k: 1 + s * scale for k, s in zip(PLANT_FACTORS, signs)})
                 for signs in itertools.product((1, -1), repeat=len(PLANT_FACTORS)))


@dataclass(frozen=True)
class TuningSpec:
    name: str
    description: str
    path: str
    sha256: str
    start: Controller
    speeds_rpm: tuple[float, ...]
    spread: float
    plants: tuple[PlantVariant, ...]
    variables: tuple[Variable, ...]
    goals: tuple[Goal, ...]
    peak_limit: float
    gain_change_weight: float
    max_iter: int
    #: a gain schedule's iterations at a design point warm-started from its chain neighbour (else max_iter)
    neighbour_max_iter: int
    provenance: tuple[Provenance, ...]
    #: a gain schedule's warm starts at its lowest and highest design speeds (same structure as ``start``, whose
    #: values stay the anchor of the log bounds), or None (then ``start``)
    start_low: Controller | None = None
    start_high: Controller | None = None
    #: a gain schedule whose design points warm-start a schedule's (``[structure] start_schedule``: its design
    #: speeds become the schedule's, each tuned from its own point, none from a chain), or None
    start_schedule: GainSchedule | None = None
    #: the half-width of the plants' box (``[plants] scale``), whose every corner the re-verification checks
    plant_scale: float = 0.0
    #: ``[robust]``: the uncertainty file the spec is tuned against (a path, None: not a robust spec), the scale of
    #: its box about the nominal point and the rounds of tune-and-search (:mod:`shfes_opt.workflows.robust_tune`)
    uncertainty: str | None = None
    box_scale: float = 1.0
    robust_rounds: int = 3
    #: ``[goals] design_margin``: the NLP's damping floors and decay rate are the goals' times (1 + margin); the
    #: claims, the re-verification and the worst-case search keep the goals' own (:attr:`design_goals`)
    design_margin: float = 0.0

    @property
    def design_goals(self) -> tuple[Goal, ...]:
        """The goals the NLP holds its iterates to: :attr:`goals` with the damping floors (structural and
        rigid-body) and the decay rate raised by ``design_margin``, so that plants the NLP never saw have that
        much to lose before the goals themselves fail. The goals, not these, are what a result claims."""
        m = self.design_margin
        if m == 0:
            return self.goals
        out = []
        for g in self.goals:
            if isinstance(g, MinDamping):
                g = dataclasses.replace(g, floor=g.floor * (1 + m), rigid_floor=g.rigid_floor * (1 + m))
            elif isinstance(g, MinDecay):
                g = dataclasses.replace(g, rate_per_s=g.rate_per_s * (1 + m))
            out.append(g)
        return tuple(out)

    @property
    def corners(self) -> tuple[PlantVariant, ...]:
        """Every corner of the spec's box of plants (:func:`box_corners`), which the optimiser sees only two of."""
        return box_corners(self.plant_scale)

    def with_speed(self, design_rpm: float) -> "TuningSpec":
        """The same spec about another design speed [rpm] (same relative spread)."""
        return dataclasses.replace(self, speeds_rpm=speeds_around(design_rpm, self.spread))


def provenance_key(name: str) -> str:
    """The controller file's key of a tuning variable, e.g. ``tilt.stage0.lead.center_hz`` ->
    ``stages.tilt[0].center_hz``, ``tilt.p`` -> ``gains.tilt.p``; the cross path's ``cross.stage0.lag.zero_hz``
    -> ``cross.stages[0].zero_hz`` and ``cross.derivative.cutoff_hz`` -> ``cross.cutoff_hz``."""
    parts = name.split(".")
    if len(parts) == 4 and parts[1].startswith("stage"):
        if parts[0] == "cross":
            return f"cross.stages[{int(parts[1][5:])}].{parts[3]}"
        return f"stages.{parts[0]}[{int(parts[1][5:])}].{parts[3]}"
    if parts[0] == "derivative":
        return name
    if parts[:2] == ["cross", "derivative"]:
        return f"cross.{parts[2]}"
    return f"gains.{name}"


def speeds_around(design_rpm: float, spread: float) -> tuple[float, ...]:
    """The design speed and the speeds ``spread`` (a fraction) either side of it [rpm]."""
    return tuple(sorted({design_rpm * (1 - spread), design_rpm, design_rpm * (1 + spread)}))


def _variables(sec: Section, start: Controller) -> tuple[Variable, ...]:
    names = start.parameter_names()
    values = dict(zip(names, start.pack()))
    out = []
    for key in sec.keys():
        raw = sec.raw(key)
        if key not in names:
            raise sec.error(key, raw, f"not a tuning variable of the start controller (one of: {', '.join(names)})")
        if not isinstance(raw, dict) or set(raw) - {"lo", "hi", "linear"} or not {"lo", "hi"} <= set(raw):
            raise sec.error(key, raw, "expected { lo = ..., hi = ... } (factors) or { lo, hi, linear = unit }")
        nums = {}
        for k, v in raw.items():
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, int) and abs(v) > 2**63)
                    or not math.isfinite(v)):
                raise sec.error(f"{key}.{k}", v, "expected a finite number")
            bad = SPEC_RANGES.violation(f"variables.{key}.{k}", float(v))
            if bad:
                raise sec.error(f"{key}.{k}", v, bad)
            nums[k] = float(v)
        start_v = values[key]
        if "linear" in nums:
            if nums["linear"] <= 0 or not nums["lo"] <= start_v <= nums["hi"]:
                raise sec.error(key, raw, f"needs linear > 0 and lo <= start value ({start_v:g}) <= hi")
            out.append(Variable(key, nums["lo"], nums["hi"], nums["linear"]))
            lo, hi = nums["lo"], nums["hi"]
        else:
            if start_v <= 0 or not 0 < nums["lo"] <= 1 <= nums["hi"]:
                raise sec.error(key, raw, f"log scaling needs a positive start value ({start_v:g}) and "
                                          "0 < lo <= 1 <= hi (factors of it)")
            out.append(Variable(key, nums["lo"], nums["hi"]))
            lo, hi = start_v * nums["lo"], start_v * nums["hi"]
        # the tuner must not reach a controller that the controller file's ranges refuse
        rng = CONTROLLER_RANGES.lookup(provenance_key(key))
        if rng is not None and not rng.lo <= lo <= hi <= rng.hi:
            raise sec.error(key, raw, f"bounds {lo:g}..{hi:g} reach outside the controller's physical range "
                                      f"{rng.describe()} of {provenance_key(key)} ({rng.reason})")
    if not out:
        raise sec.table_error("no free variables")
    return tuple(out)


def load_spec(path: str | Path, start: str | Path | None = None) -> TuningSpec:
    """Read and validate a tuning specification (see the module docstring); ``start`` replaces the spec's
    start controller (it must have the spec's variables, whose bounds are checked against it)."""
    top, record, digest, name, description = open_parameter_file(path, "spec", SPEC_RANGES)
    path = Path(path)
    st = top.section("structure")
    spec_start = path.parent / st.string("start")
    ends = {key: path.parent / st.string(key) for key in ("start_low", "start_high") if st.has(key)}
    warm_file = path.parent / st.string("start_schedule") if st.has("start_schedule") else None
    st.done()
    start = load_controller(spec_start if start is None else start)
    chain_starts = {}
    for key, file in ends.items():
        chain_starts[key] = load_controller(file)
        if chain_starts[key].parameter_names() != start.parameter_names():
            raise st.error(key, str(file), "must have the start controller's stages (the same parameters in the "
                           "same order)")
    warm = None
    if warm_file is not None:
        warm = load_schedule(warm_file)
        if warm.structure.parameter_names() != start.parameter_names():
            raise st.error("start_schedule", str(warm_file), "must have the start controller's stages (the same "
                           "parameters in the same order)")

    sp = top.section("speeds")
    design = sp.number("design_rpm", positive=True, hi=1e5)
    spread = sp.number("spread", nonnegative=True, hi=0.5)
    sp.done()

    pl = top.section("plants")
    scale = pl.number("scale", nonnegative=True, hi=0.5)
    pl.done()
    plants = [PlantVariant("nominal", {k: 1.0 for k in PLANT_FACTORS})]
    if scale > 0:
        # the two corners where every change points one way: Kp more negative, Ki lower, coil slower, eddy lag
        # larger (the loop's margins shrink) and the opposite (the notches and the housing see more gain)
        plants.append(PlantVariant(f"weak (+-{scale:g})", {"kp": 1 + scale, "ki": 1 - scale,
                                                            "inductance": 1 + scale, "eddy_lag": 1 + scale}))
        plants.append(PlantVariant(f"strong (+-{scale:g})", {"kp": 1 - scale, "ki": 1 + scale,
                                                              "inductance": 1 - scale, "eddy_lag": 1 - scale}))

    variables = _variables(top.section("variables"), start)

    ob = top.section("objective")
    ob.string("type", ("max_sensitivity",))
    weight = ob.number("gain_change_weight", nonnegative=True, hi=1e3)
    max_iter = ob.number("max_iter", integer=True, lo=1, hi=10000)
    neighbour_iter = ob.number("neighbour_max_iter", integer=True, lo=1, hi=10000) \
        if ob.has("neighbour_max_iter") else max_iter
    ob.done()

    robust = {}
    if top.has("robust"):
        rb = top.section("robust")
        unc = path.parent / rb.string("uncertainty")
        if not unc.is_file():
            raise rb.error("uncertainty", str(unc), "no such uncertainty file (a path relative to the spec's folder)")
        robust = {"uncertainty": str(unc),
                  "box_scale": rb.number("box_scale", positive=True, hi=1.0) if rb.has("box_scale") else 1.0,
                  "robust_rounds": int(rb.number("rounds", integer=True, lo=1, hi=20)) if rb.has("rounds") else 3}
        rb.done()

    gs = top.section("goals")
    margin = gs.number("design_margin", nonnegative=True, hi=1.0) if gs.has("design_margin") else 0.0
    goals: list[Goal] = []
    if gs.has("min_damping"):
        s = gs.section("min_damping")
        goals.append(MinDamping(floor=s.number("floor", positive=True, hi=1.0),
                                rigid_floor=s.number("rigid_body_floor", positive=True, hi=1.0),
                                f_max_hz=s.number("f_max_hz", positive=True)))
        s.done()
    if gs.has("min_decay"):
        s = gs.section("min_decay")
        goals.append(MinDecay(rate_per_s=s.number("rate_per_s", positive=True)))
        s.done()
    peak = math.inf
    if gs.has("max_sensitivity"):
        s = gs.section("max_sensitivity")
        peak = s.number("peak", lo=1.0)
        goals.append(MaxSensitivity(peak=peak))
        s.done()
    if gs.has("amplifier_headroom"):
        s = gs.section("amplifier_headroom")
        goals.append(AmplifierHeadroom(headroom=s.number("headroom", nonnegative=True, hi=0.99)))
        s.done()
    gs.done()
    if not any(isinstance(g, MaxSensitivity) for g in goals):
        raise InputError(path, "goals.max_sensitivity", None, "the objective needs the max_sensitivity goal")
    top.done()
    return TuningSpec(name=name, description=description, path=str(path), sha256=digest, start=start,
                      speeds_rpm=speeds_around(design, spread), spread=spread, plants=tuple(plants),
                      variables=variables,
                      goals=tuple(goals), peak_limit=peak, gain_change_weight=weight, max_iter=int(max_iter),
                      neighbour_max_iter=int(neighbour_iter),
                      provenance=tuple(record), start_low=chain_starts.get("start_low"),
                      start_high=chain_starts.get("start_high"), start_schedule=warm, plant_scale=scale,
                      design_margin=float(margin),
                      **robust)
