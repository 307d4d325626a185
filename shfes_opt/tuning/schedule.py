"""Gain schedules: tuned controllers at design speeds and their interpolation between them.

Interpolation is piecewise linear in the speed, in the coordinates the tuner works in: the logarithm of every
parameter that is positive at every design point (gains, frequencies, widths), the value itself for the others
(the cross terms). Between two neighbouring designs each parameter therefore moves monotonically from one tuned
value to the next, a geometric mean halfway for gains; nothing about that interpolation guarantees stability, so
the schedule is verified every 10 rpm across the whole range, between the design points as at them
(:func:`shfes_opt.analysis.check.check` with the schedule as a function of speed). Outside the range the end
designs hold.

File (``schedule.json``)::

    {"kind": "shfes-opt gain schedule", "structure": "<controller file>", "structure_sha256": "...",
     "parameters": [names...], "log": [bool...], "design_speeds_rpm": [...], "theta": [[...], ...], ...}
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shfes_opt.control.controller import Controller, claimed_model, load_controller, read_uncertainty_claims
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.params import FILE_KEY, InputError, read_input_file

KIND = "shfes-opt gain schedule"


@dataclass(frozen=True)
class GainSchedule:
    structure: Controller
    design_rpm: np.ndarray
    thetas: np.ndarray                  # (n_design, n_theta)
    log: np.ndarray                     # (n_theta,) interpolate in log
    meta: dict

    @classmethod
    def from_designs(cls, structure: Controller, design_rpm, thetas, meta: dict | None = None) -> "GainSchedule":
        thetas = np.asarray(thetas, float)
        order = np.argsort(design_rpm)
        return cls(structure, np.asarray(design_rpm, float)[order], thetas[order], np.all(thetas > 0, axis=0),
                   dict(meta or {}))

    @property
    def claims(self) -> dict:
        """What the schedule's verification established (``schedule.json``'s ``claims``), as a controller's."""
        return self.meta.get("claims", {})

    def theta(self, rpm: float) -> np.ndarray:
        """The interpolated tuning vector at ``rpm`` [rpm] (see the module docstring); a design speed gives its
        design exactly, speeds outside the range the end design."""
        d = self.design_rpm
        i = int(np.searchsorted(d, rpm))
        if rpm <= d[0] or rpm >= d[-1] or d[min(i, d.size - 1)] == rpm:
            return self.thetas[0 if rpm <= d[0] else -1 if rpm >= d[-1] else i].copy()
        a, b, w = self.thetas[i - 1], self.thetas[i], (rpm - d[i - 1]) / (d[i] - d[i - 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            geometric = np.exp((1 - w) * np.log(a) + w * np.log(b))
        return np.where(self.log, geometric, (1 - w) * a + w * b)

    def to_dict(self) -> dict:
        meta = {k: v for k, v in self.meta.items() if k != "file_sha256"}      # a loaded file's own hash
        return dict(meta, kind=KIND, structure=record_name(self.structure.path),
                    structure_sha256=self.structure.sha256,
                    parameters=self.structure.parameter_names(), log=[bool(b) for b in self.log],
                    design_speeds_rpm=[float(s) for s in self.design_rpm],
                    theta=[[float(v) for v in row] for row in self.thetas],
                    interpolation="piecewise linear in speed; log of the parameters positive at every design")


def load_schedule(path: str | Path) -> GainSchedule:
    """Read a ``schedule.json`` (a regular file of at most a megabyte, as every input file); a bad file is one
    InputError line naming the key and the value."""
    p = Path(path)
    blob = read_input_file(p)
    try:
        data = json.loads(blob.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(p, FILE_KEY, str(p), f"is not a readable JSON schedule: {exc}") from None
    except RecursionError:
        raise InputError(p, FILE_KEY, str(p), "is not a readable JSON schedule: nested too deeply") from None
    if not isinstance(data, dict) or data.get("kind") != KIND:
        raise InputError(p, "kind", data.get("kind") if isinstance(data, dict) else data, f"must be {KIND!r}")
    structure_path = p.parent / str(data.get("structure_file", ""))
    structure = load_controller(structure_path if structure_path.is_file() else Path(str(data.get("structure"))))
    names = structure.parameter_names()
    if data.get("parameters") != names:
        raise InputError(p, "parameters", data.get("parameters"), "do not match the structure's tuning variables")
    speeds = np.asarray(data.get("design_speeds_rpm"), float)
    thetas = np.asarray(data.get("theta"), float)
    if speeds.ndim != 1 or speeds.size < 1 or not np.all(np.isfinite(speeds)) or np.any(np.diff(speeds) <= 0):
        raise InputError(p, "design_speeds_rpm", data.get("design_speeds_rpm"), "must be increasing finite speeds")
    if thetas.shape != (speeds.size, len(names)) or not np.all(np.isfinite(thetas)):
        raise InputError(p, "theta", f"shape {thetas.shape}", f"must be {speeds.size} x {len(names)} finite numbers")
    claims = data.get("claims", {})
    if not isinstance(claims, dict):
        raise InputError(p, "claims", claims, "must be a table")
    if "model" in claims:
        claimed_model(claims["model"], lambda reason: InputError(p, "claims.model", claims["model"], reason))
    claims = {**claims, **read_uncertainty_claims(claims.__contains__, claims.get,
                                                  lambda k, v, reason: InputError(p, f"claims.{k}", v, reason))}
    meta = {k: v for k, v in data.items() if k in ("spec", "spec_sha256", "model_sha256", "claims")}
    return GainSchedule.from_designs(structure, speeds, thetas,
                                     dict(meta, file_sha256=hashlib.sha256(blob).hexdigest()))
