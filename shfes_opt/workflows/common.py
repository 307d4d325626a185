"""What every workflow shares: inputs given as a path or as a loaded object, the plant a controller runs on
(the rule of the commands' ``--model``), speed arguments, and the base of the result objects
(:class:`~shfes_opt.output.result.Result`)."""

from __future__ import annotations

import math
from pathlib import Path

from shfes_opt.control.controller import Controller, load_controller
from shfes_opt.inputs.data import DEFAULT_MODEL, named_file
from shfes_opt.inputs.model import ModelParams, load_model
from shfes_opt.inputs.params import InputError
from shfes_opt.output.result import Result
from shfes_opt.tuning.schedule import GainSchedule, load_schedule
from shfes_opt.units import to_rpm

#: Highest speed a workflow accepts, as a factor of the model's rated speed: overspeed tests of rotating machinery
#: run at 115-120 % of rated (API 617, ISO 7919), and nothing in the model is meant for more.
MAX_OVERSPEED = 1.2

PathLike = str | Path

__all__ = ["MAX_OVERSPEED", "PathLike", "Result", "as_controller", "as_model", "as_schedule",
           "claimed_model_file", "rated_rpm", "require_speed"]


def as_model(model: ModelParams | PathLike | None) -> ModelParams:
    """A loaded model: ``model`` itself, the file it names, or the shipped default when None."""
    if isinstance(model, ModelParams):
        return model
    return load_model(DEFAULT_MODEL if model is None else model)


def as_controller(controller: Controller | PathLike) -> Controller:
    """A loaded controller: ``controller`` itself or the controller file it names."""
    return controller if isinstance(controller, Controller) else load_controller(controller)


def as_schedule(schedule: GainSchedule | PathLike) -> GainSchedule:
    """A loaded gain schedule: ``schedule`` itself or the ``schedule.json`` it names."""
    return schedule if isinstance(schedule, GainSchedule) else load_schedule(schedule)


def claimed_model_file(explicit: ModelParams | PathLike | None, claims: dict, owner: str) -> ModelParams | PathLike:
    """The plant a controller or schedule runs on: ``explicit`` when given, else the model its claims name
    (InputError naming ``owner`` and ``claims.model`` when there is no such file), else the default model."""
    if explicit is not None:
        return explicit
    if "model" not in claims:
        return DEFAULT_MODEL
    path = named_file(claims["model"])
    if not path.is_file():
        raise InputError(owner, "claims.model", claims["model"],
                         f"no such model file {path} (names are relative to the data root, shfes_opt/data: models/, "
                         "tuning/, results/; --model FILE overrides)")
    return path


def rated_rpm(model: ModelParams) -> float:
    """The model's rated speed [rpm]."""
    return to_rpm(model.rotor.rated_speed_rad_per_s)


def speed_within(name: str, speed_rpm: float, rated: float, *, positive: bool = False) -> float:
    """A speed [rpm] named ``name``: finite, >= 0 (> 0 with ``positive``), at most MAX_OVERSPEED x the rated speed
    ``rated`` [rpm]; ValueError naming it otherwise (the commands say the same with their flag's name)."""
    top = MAX_OVERSPEED * rated
    v = float(speed_rpm)
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0) and v <= top):
        raise ValueError(f"{name} = {speed_rpm!r}: must be in {'(0' if positive else '[0'}, {top:g}] rpm "
                         f"({MAX_OVERSPEED:g} x the model's rated {rated:g} rpm)")
    return v


def require_speed(name: str, speed_rpm: float, model: ModelParams, *, positive: bool = False) -> float:
    """:func:`speed_within` the model's rated speed."""
    return speed_within(name, speed_rpm, rated_rpm(model), positive=positive)
