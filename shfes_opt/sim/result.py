"""A simulation's result object: the time series, the figures of merit, the figures and the result folder.

The folder holds ``summary.json``, ``timeseries.npz`` (decimated, float32; ``timeseries.csv`` on request), the
figures (as the paper's Figs. 9-22: attitudes, trajectory, controller output and amplifier voltage, stator
vibration; the lift-up's target profile), the scenario, the controller (or schedule) and the resolved model, so
that the run can be repeated from the folder alone. It is written whole or not at all (:func:`shfes_opt.output.files.
write_folder`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.output.files import json_bytes, png_bytes, require_finite, save_folder
from shfes_opt.output.result import Result
from shfes_opt.sim.run import TimeSeries
from shfes_opt.sim.scenario import Scenario
from shfes_opt.tuning.schedule import GainSchedule

#: Resolution of the simulation figures [dots per inch].
FIGURE_DPI = 80


@dataclass(frozen=True)
class SimulationResult(Result):
    """A finished run: its time series, its figures of merit (:meth:`summary`) and what it was run with."""

    scenario: Scenario
    model: ModelParams
    controller: Controller
    schedule_path: str
    series: TimeSeries = field(repr=False)
    report: dict = field(repr=False)
    #: the gain schedule run, when one was (its file is ``schedule_path``; "" for one built in memory)
    schedule: GainSchedule | None = field(default=None, repr=False)

    @property
    def stable(self) -> bool:
        return bool(self.report["stable"])

    @property
    def levitated(self) -> bool:
        return bool(self.report["levitated"])

    def summary(self) -> dict:
        """The figures of merit (``summary.json`` without its ``files`` table): stability, levitation, per
        channel amplifier pk-pk voltage, peak current and saturated fraction, vibration peaks, stator sag,
        contact time, wall time and real-time factor, and the linear loop's verdict."""
        return dict(self.report)

    # ---- files -------------------------------------------------------------------------------------------------
    def files(self, decimate: int = 5, csv: bool = False) -> dict[str, bytes]:
        """The result folder's files (name -> bytes): ``summary.json``, ``timeseries.npz`` (every ``decimate``-th
        sample, float32; with ``csv`` also ``timeseries.csv``), the scenario, the controller or schedule, the
        resolved model and the figures."""
        require_finite(self.report, "summary.json")    # names the place; the folder writer parses only the file
        ts = self.series
        sl = slice(None, None, max(int(decimate), 1))
        arrays = {"t": ts.t[sl], "omega": ts.omega[sl], "u_target": ts.u_target[sl]}
        arrays.update({k: v[sl] for k, v in ts.data.items()})
        arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        summary = dict(self.report, files={
            "scenario": record_name(self.scenario.path), "scenario_sha256": self.scenario.sha256,
            "controller": record_name(self.controller.path), "controller_sha256": self.controller.sha256,
            "schedule": record_name(self.schedule_path) if self.schedule_path else None,
            "model": record_name(self.model.path), "model_sha256": self.model.sha256,
            "timeseries": "timeseries.npz", "timeseries_decimation": int(decimate),
            "timeseries_units": "SI (s, rad/s, V, rad, m, A, N); axes theta_x, theta_y, x, y, z"})
        out = {"summary.json": json_bytes(summary, newline=True),
               "timeseries.npz": buf.getvalue(),
               "scenario.toml": Path(self.scenario.path).read_bytes(),
               "model.resolved.json": json_bytes(self.model.resolved())}
        out["controller.toml"] = (Path(self.controller.path).read_bytes() if self.controller.path
                                  else self.controller.save_toml().encode())
        if self.schedule_path:
            out["schedule.json"] = Path(self.schedule_path).read_bytes()
        elif self.schedule is not None:             # a schedule from memory: its file as it would be written
            out["schedule.json"] = json_bytes(dict(self.schedule.to_dict(), structure_file="controller.toml"))
        if csv:
            cols = ["t", "omega"] + [f"{k}[{a}]" for k in ts.data for a in AXIS_NAMES]
            mat = np.column_stack([ts.t[sl], ts.omega[sl]] + [ts.data[k][sl] for k in ts.data])
            text = io.StringIO()
            np.savetxt(text, mat, delimiter=",", header=",".join(cols), comments="", fmt="%.7g")
            out["timeseries.csv"] = text.getvalue().encode()
        out.update({name: png_bytes(fig, FIGURE_DPI) for name, fig in self.plot().items()})
        return out

    def save(self, folder: str | Path, decimate: int = 5, csv: bool = False) -> Path:
        """Write the result folder whole, one writer at a time (:func:`shfes_opt.output.files.save_folder`); a
        summary holding NaN or infinity is refused (:class:`shfes_opt.output.files.NonFiniteOutput`)."""
        return save_folder(folder, self.files(decimate=decimate, csv=csv))

    # ---- figures -------------------------------------------------------------------------------------------------
    def plot(self) -> dict[str, Figure]:
        """Figures like the paper's; returns {file name: matplotlib Figure} (never shown)."""
        ts = self.series
        t, q, qb = ts.t, ts["q_rotor"], ts["q_bearing"]
        title = f"{self.scenario.name}: {self.controller.name}"
        figs = {}
        fig = Figure(figsize=(7, 6))
        ax = fig.subplots(3, 1, sharex=True)
        ax[0].plot(t, np.degrees(q[:, 0]) * 1e3, lw=0.6, label="theta_x")
        ax[0].plot(t, np.degrees(q[:, 1]) * 1e3, lw=0.6, label="theta_y")
        ax[0].set_ylabel("tilt [mdeg]")
        ax[1].plot(t, q[:, 2] * 1e3, lw=0.6, label="x")
        ax[1].plot(t, q[:, 3] * 1e3, lw=0.6, label="y")
        ax[1].set_ylabel("radial [mm]")
        ax[2].plot(t, q[:, 4] * 1e3, lw=0.6, label="z")
        ax[2].set_ylabel("axial [mm]")
        ax[2].set_xlabel("time [s]")
        for a in ax:
            a.legend(loc="upper right", fontsize=7)
            a.grid(alpha=0.3)
        ax[0].set_title(f"{title} - flywheel attitudes (cf. Figs. 10, 15, 19)", fontsize=9)
        figs["attitudes.png"] = fig
        fig = Figure(figsize=(8, 4))
        ax = fig.subplots(1, 2)
        win = slice(max(t.size - t.size // 4, 0), None)
        ax[0].plot(np.degrees(q[win, 0]) * 1e3, np.degrees(q[win, 1]) * 1e3, lw=0.5)
        ax[0].set_xlabel("theta_x [mdeg]")
        ax[0].set_ylabel("theta_y [mdeg]")
        ax[0].set_title("tilt orbit, last quarter", fontsize=9)
        ax[1].plot(q[win, 2] * 1e3, q[win, 3] * 1e3, lw=0.5)
        ax[1].set_xlabel("x [mm]")
        ax[1].set_ylabel("y [mm]")
        ax[1].set_title("radial orbit, last quarter (cf. Figs. 11, 16, 20)", fontsize=9)
        for a in ax:
            a.set_aspect("equal", adjustable="datalim")
            a.grid(alpha=0.3)
        figs["trajectory.png"] = fig
        fig = Figure(figsize=(7, 8))
        ax = fig.subplots(5, 1, sharex=True)
        for k, name in enumerate(AXIS_NAMES):
            ax[k].plot(t, ts["v_amp"][:, k], lw=0.5, label="amplifier voltage [V]")
            ax[k].plot(t, ts["v_cmd"][:, k] * 10, lw=0.5, label="controller output x 10 [V]")
            ax[k].set_ylabel(name, fontsize=8)
            ax[k].grid(alpha=0.3)
        ax[0].legend(loc="upper right", fontsize=7)
        ax[0].set_title(f"{title} - controller and amplifier (cf. Figs. 12, 17, 21)", fontsize=9)
        ax[-1].set_xlabel("time [s]")
        figs["amplifiers.png"] = fig
        fig = Figure(figsize=(7, 4.5))
        ax = fig.subplots(2, 1, sharex=True)
        sag0 = self.report["stator_static_sag_mm"]
        ax[0].plot(t, -(sag0 - qb[:, 4] * 1e3), lw=0.6)
        ax[0].set_ylabel("stator z [mm]\n(from unloaded)")
        ax[1].plot(t, np.degrees(qb[:, 0]) * 1e3, lw=0.5, label="theta_x")
        ax[1].plot(t, np.degrees(qb[:, 1]) * 1e3, lw=0.5, label="theta_y")
        ax[1].set_ylabel("stator tilt [mdeg]")
        ax[1].legend(fontsize=7)
        ax[1].set_xlabel("time [s]")
        for a in ax:
            a.grid(alpha=0.3)
        ax[0].set_title(f"{title} - stator at the bearing (cf. Figs. 14, 18, 22)", fontsize=9)
        figs["stator.png"] = fig
        if self.scenario.kind == "liftup":
            gain = self.model.sensor.gains()[4]
            fig = Figure(figsize=(7, 4.5))
            ax = fig.subplots(2, 1, sharex=True)
            ax[0].plot(t, -ts.u_target[:, 4] / gain * 1e3, label="axial target")
            ax[0].plot(t, q[:, 4] * 1e3, lw=0.8, label="rotor z")
            ax[0].set_ylabel("z from equilibrium [mm]")
            ax[0].legend(fontsize=7)
            ax[0].set_title(f"{title} - axial target and lift-off (cf. Figs. 9, 13)", fontsize=9)
            ki = self.model.bearing.ki_axial_n_per_a
            ax[1].plot(t, ki * ts["i_coil"][:, 4] / 1e3, label="Ki i (current force)")
            ax[1].plot(t, ts["f_contact"][:, 4] / 1e3, label="catcher contact")
            ax[1].set_ylabel("force [kN]")
            ax[1].set_xlabel("time [s]")
            ax[1].legend(fontsize=7)
            for a in ax:
                a.grid(alpha=0.3)
            figs["target.png"] = fig
        return figs
