"""Open-loop plant report: poles, housing modes, eddy fit and a model summary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shfes_opt.units import RPM
from shfes_opt.system.plant import Plant

MARGINAL_RTOL = 1e-6


@dataclass(frozen=True)
class OpenLoopReport:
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

    @property
    def unstable_poles(self) -> np.ndarray:
        """Poles with Re > 1e-6 |s| (a gyroscopically stabilised pair sits on the axis to round-off)."""
        return self.poles[self.poles.real > MARGINAL_RTOL * np.maximum(np.abs(self.poles), 1.0)]

    @property
    def marginal_poles(self) -> np.ndarray:
        """Poles on the imaginary axis to within 1e-6 |s| (undamped gyroscopic whirl, free modes)."""
        return self.poles[np.abs(self.poles.real) <= MARGINAL_RTOL * np.maximum(np.abs(self.poles), 1.0)]

    def to_json(self) -> dict:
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
        lines.append(f"assumed values in this model: {len(self.assumptions)} (see the model file and README)")
        return "\n".join(lines)


def open_loop_report(plant: Plant, speed_rpm: float) -> OpenLoopReport:
    """Linearise the plant at ``speed_rpm`` [rpm] and collect the open-loop report."""
    lin = plant.linearize(speed_rpm * RPM)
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
        model={"name": m.name, "path": m.path, "sha256": m.sha256},
        options={k: getattr(m.options, k) for k in ("housing", "eddy", "amplifier", "sensor")},
        assumptions=[p.key for p in m.assumptions()],
    )
