"""Scenario files (``tuning/liftup.toml``, ``tuning/fullspeed.toml``, ``tuning/ramp.toml``).

Read like the other parameter files (:mod:`shfes_opt.inputs.params`): every number ``{ value, source }``, unknown and
missing keys refused, one-line :class:`~shfes_opt.inputs.params.InputError` naming the file, the key and the value.
Speeds are in rpm in the file, rad/s inside.

Kinds:

* ``liftup``: at standstill, the rotor resting on the catcher bearing, the controller on at t = 0, the axial
  target raised from the resting position to the equilibrium gap over ``[liftup]``'s ramp;
* ``fullspeed``: constant speed with runout and imbalance, from the levitated equilibrium with an initial tilt;
* ``ramp``: a speed ramp ``[ramp] from_rpm -> to_rpm`` (a spin-down in compressed time), the gains following a
  schedule when one is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shfes_opt.inputs.data import named_file
from shfes_opt.inputs.params import InputError, Section, open_parameter_file
from shfes_opt.inputs.ranges import SCENARIO_RANGES
from shfes_opt.units import RPM

KINDS = ("liftup", "fullspeed", "ramp")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI units)."""

    name: str
    description: str
    kind: str
    path: str
    sha256: str
    controller: str
    schedule: str
    duration_s: float
    speed_rad_per_s: float
    runout_scale: float
    imbalance_scale: float
    initial_tilt_rad: float
    initial_radial_m: float
    evaluation_revolutions: float
    evaluation_window_s: float
    fade_in_s: float
    ramp_start_s: float = 0.0
    ramp_duration_s: float = 0.0
    to_speed_rad_per_s: float = 0.0
    segment_rpm: float = 50.0
    provenance: tuple = ()

    def resolve(self, path: str) -> Path:
        """A file named in the scenario: relative to the data root (:func:`shfes_opt.inputs.data.named_file`)."""
        return named_file(path)


def _path_string(sec: Section, key: str, allow_empty: bool = False) -> str:
    value = sec.string(key)
    if not value and allow_empty:
        return ""
    if not named_file(value).is_file():
        raise sec.error(key, value, "no such file (names are relative to the data root, shfes_opt/data: models/, "
                        "tuning/, results/)")
    return value


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises
    ------
    InputError
        One line naming the file, the key and the value.
    """
    top, record, digest, name, description = open_parameter_file(path, "scenario", SCENARIO_RANGES)
    r = top.section("run")
    kind = r.string("kind", KINDS)
    controller = _path_string(r, "controller")
    schedule = _path_string(r, "schedule", allow_empty=True) if r.has("schedule") else ""
    duration = r.number("duration_s", positive=True, hi=600.0)
    speed = r.number("speed_rpm", nonnegative=True, hi=1e5) * RPM
    runout = r.number("runout_scale", nonnegative=True, hi=100.0)
    imbalance = r.number("imbalance_scale", nonnegative=True, hi=100.0)
    tilt = r.number("initial_tilt_rad", lo=-1e-3, hi=1e-3)
    radial = r.number("initial_radial_m", lo=-1e-3, hi=1e-3)
    revs = r.number("evaluation_revolutions", positive=True, hi=1e4)
    window = r.number("evaluation_window_s", positive=True, hi=600.0)
    fade = r.number("fade_in_s", nonnegative=True, hi=600.0)
    r.done()
    if window >= duration:
        raise r.error("evaluation_window_s", window, f"must be shorter than duration_s = {duration:g}")
    extra = {}
    if kind == "liftup":
        if speed != 0.0:
            raise r.error("speed_rpm", speed / RPM, "a lift-up is at standstill (0 rpm)")
        s = top.section("liftup")
        extra = dict(ramp_start_s=s.number("ramp_start_s", nonnegative=True),
                     ramp_duration_s=s.number("ramp_duration_s", positive=True))
        s.done()
    elif kind == "ramp":
        s = top.section("ramp")
        extra = dict(ramp_start_s=s.number("ramp_start_s", nonnegative=True),
                     ramp_duration_s=s.number("ramp_duration_s", positive=True),
                     to_speed_rad_per_s=s.number("to_rpm", positive=True, hi=1e5) * RPM,
                     segment_rpm=s.number("segment_rpm", positive=True, hi=1000.0))
        s.done()
        if speed <= 0:
            raise r.error("speed_rpm", speed / RPM, "a ramp starts from a positive speed")
    else:
        if speed <= 0:
            raise r.error("speed_rpm", speed / RPM, "a full-speed run needs a positive speed")
    if extra and extra["ramp_start_s"] + extra["ramp_duration_s"] > duration:
        raise InputError(path, f"{kind}.ramp_duration_s", extra["ramp_duration_s"],
                         f"ramp_start_s + ramp_duration_s must not exceed run.duration_s = {duration:g}")
    top.done()
    return Scenario(name=name, description=description, kind=kind, path=str(path), sha256=digest,
                    controller=controller, schedule=schedule, duration_s=duration, speed_rad_per_s=speed,
                    runout_scale=runout, imbalance_scale=imbalance, initial_tilt_rad=tilt, initial_radial_m=radial,
                    provenance=tuple(record),
                    evaluation_revolutions=revs, evaluation_window_s=window, fade_in_s=fade, **extra)
