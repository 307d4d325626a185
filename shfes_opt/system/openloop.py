"""Open-loop plant report: poles, housing modes, eddy fit and a model summary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from matplotlib.figure import Figure

from shfes_opt.inputs.data import record_name
from shfes_opt.output.files import json_bytes, png_bytes
from shfes_opt.output.result import Result
from shfes_opt.system.plant import Plant
from shfes_opt.units import to_rad_per_s

MARGINAL_RTOL = 1e-6


@dataclass(frozen=True)
class OpenLoopReport(Result):
    """Open-loop analysis of the plant at one speed.

    Attributes
    ----------
    speed_rpm
        Spin speed [rpm].
    poles
        Open-loop eigenvalues [1/s].
    housing_modes_hz
        Stator-alone natural frequencies [Hz]: ``axial``, ``moment`` and ``all``.
    housing_targets_hz
        The axial and moment modes the housing was calibrated to (Table 4) [Hz].
    eddy
        Per actuator group, the eddy fit's summary.
    states
        Number of states per block of the layout.
    """

    speed_rpm: float
    poles: np.ndarray
    housing_modes_hz: dict
    housing_targets_hz: tuple[float, float]
    eddy: dict
    states: dict
    model: dict
    options: dict
    assumptions: list
    resolved_model: dict = field(default_factory=dict, repr=False)

    @property
    def unstable_poles(self) -> np.ndarray:
        """Poles with Re > 1e-6 |s| (a gyroscopically stabilised pair sits on the axis to round-off)."""
        return self.poles[self.poles.real > MARGINAL_RTOL * np.maximum(np.abs(self.poles), 1.0)]

    @property
    def marginal_poles(self) -> np.ndarray:
        """Poles on the imaginary axis to within 1e-6 |s| (undamped gyroscopic whirl, free modes)."""
        return self.poles[np.abs(self.poles.real) <= MARGINAL_RTOL * np.maximum(np.abs(self.poles), 1.0)]

    def summary(self) -> dict:
        """JSON-ready dictionary (the ``--json`` output of ``shfes-analyze --open-loop``)."""
        return {
            "speed_rpm": self.speed_rpm,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "unstable_count": int(self.unstable_poles.size),
            "marginal_count": int(self.marginal_poles.size),
            "housing_modes_hz": self.housing_modes_hz,
            "eddy_fit": self.eddy["tilt"],
            "eddy_fits": self.eddy,
            "n_states": int(sum(self.states.values())),
            "states": self.states,
            "options": self.options,
            "model": self.model,
            "assumptions": self.assumptions,
        }

    def to_text(self) -> str:
        """Human-readable report."""
        lines = [f"model {self.model['name']} ({self.model['path']}, sha256 {self.model['sha256'][:12]})",
                 "options: " + ", ".join(f"{k}={v}" for k, v in self.options.items()),
                 f"speed {self.speed_rpm:g} rpm; {sum(self.states.values())} states: "
                 + ", ".join(f"{k} {v}" for k, v in self.states.items() if v),
                 "",
                 f"housing (stator alone): axial {self.housing_modes_hz['axial']:.1f} Hz, "
                 f"moment {self.housing_modes_hz['moment']:.1f} Hz (calibration targets, Table 4: {self.housing_targets_hz[0]:g}, "
                 f"{self.housing_targets_hz[1]:g}); first modes "
                 + ", ".join(f"{f:.1f}" for f in self.housing_modes_hz["all"][:8]) + " Hz"]
        for g, e in self.eddy.items():
            lines.append(f"eddy fit {g:6s}: {e['kind']}, order {e['order']}, at {e['f_hz']:g} Hz |F| = "
                         f"{e['magnitude']:.3f}, phase {e['phase_deg']:.2f} deg, max rel. error {e['max_rel_error']:.2e}")
        shown = self.poles[(np.abs(self.poles) < 2e4) & (self.poles.imag >= 0)]
        unstable = shown.real > MARGINAL_RTOL * np.maximum(np.abs(shown), 1.0)
        shown = shown[np.lexsort((np.abs(shown), ~unstable))]
        lines += ["", f"open-loop poles [1/s]: {self.unstable_poles.size} unstable, {self.marginal_poles.size} marginal;"
                  " unstable first, then by |s|; |s| < 2e4 and Im >= 0 shown:",
                  f"{'re':>14s} {'im':>14s} {'|s|/2pi [Hz]':>13s}"]
        for p in shown:
            lines.append(f"{p.real:14.4f} {p.imag:14.4f} {abs(p) / (2 * np.pi):13.2f}")
        lines.append(f"assumed values in this model: {len(self.assumptions)} (see the model file and "
                     "docs/assumptions.md)")
        return "\n".join(lines)

    def files(self) -> dict[str, bytes]:
        """``open_loop.json``, ``open_loop.txt``, ``poles.png`` and the resolved model."""
        return {"open_loop.json": json_bytes(self.summary()), "open_loop.txt": (self.to_text() + "\n").encode(),
                "model.resolved.json": json_bytes(self.resolved_model),
                **{n: png_bytes(f) for n, f in self.plot().items()}}

    def plot(self) -> dict[str, Figure]:
        """``poles.png``: the open-loop poles below 2 kHz (unstable ones marked)."""
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        lam = self.poles[(np.abs(self.poles) < 2 * np.pi * 2000) & (self.poles.imag >= 0)]
        bad = lam.real > MARGINAL_RTOL * np.maximum(np.abs(lam), 1.0)
        ax.scatter(lam[~bad].real, lam[~bad].imag / (2 * np.pi), s=12, marker="x", label="stable or marginal")
        ax.scatter(lam[bad].real, lam[bad].imag / (2 * np.pi), s=30, marker="o", facecolors="none", color="r",
                   label="unstable")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re [1/s] (symmetric log)")
        ax.set_ylabel("Im / 2 pi [Hz]")
        ax.set_title(f"open-loop poles at {self.speed_rpm:g} rpm ({self.model['name']})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        return {"poles.png": fig}


def open_loop_report(plant: Plant, speed_rpm: float) -> OpenLoopReport:
    """Linearise the plant at ``speed_rpm`` [rpm] and collect the open-loop report."""
    lin = plant.linearize(to_rad_per_s(speed_rpm))
    modes = plant.housing_modes
    m = plant.model
    return OpenLoopReport(
        speed_rpm=float(speed_rpm),
        poles=lin.poles(),
        housing_modes_hz={"axial": float(modes["axial_hz"]), "moment": float(modes["moment_hz"]),
                          "all": [float(f) for f in modes["all"]]},
        housing_targets_hz=(m.housing_targets.axial_mode_hz, m.housing_targets.moment_mode_hz),
        eddy={g: fit.summary() for g, fit in plant.eddy_fits.items()},
        states=plant.layout.sizes(),
        model={"name": m.name, "path": record_name(m.path), "sha256": m.sha256},
        options={k: getattr(m.options, k) for k in ("housing", "eddy", "amplifier", "sensor")},
        assumptions=[p.key for p in m.assumptions()],
        resolved_model=m.resolved(),
    )
