"""The exported C controller in the simulated closed loop (issue 19, item 2): compiled by ``cc``, loaded by ctypes
(:class:`~shfes_opt.export.compiled.CompiledController`) and run by :func:`~shfes_opt.sim.run.run_external` in place
of the simulator's discrete controller, against :func:`~shfes_opt.sim.run.run` (the simulator with its own CasADi
controller inside the compiled step), every sample.

The driver itself adds nothing: with the CasADi controller outside the step it reproduces ``run`` bit for bit
(``test_the_driver_alone_reproduces_the_simulator``), so what differs below is the C's arithmetic alone.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from shfes_opt.export.compiled import CompiledController, compiler
from shfes_opt.export.controller_c import export_files, load_source
from shfes_opt.sim.loop import RECORD
from shfes_opt.sim.prepare import prepare
from shfes_opt.sim.run import run, run_external
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.units import to_rad_per_s
from shfes_opt.workflows.simulate import scenario_file

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = ROOT / "results" / "tune-5000" / "controller.toml"
SCHEDULE = ROOT / "results" / "schedule-2500-5000-robust" / "schedule.json"

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler: the exported C cannot be compiled")

#: Double: every recorded signal within this fraction of its record's largest value over the run (all five axes:
#: the physical scale of the quantity), every sample. The C folds constants where CasADi multiplies at run time
#: (one ulp a sample, 2e-14 of the output measured in tests/test_export.py); the closed loop carries those through
#: its lightly damped modes: 1.8e-13 measured on the coil currents at full speed over 0.3 s.
DOUBLE_RTOL = 1e-12
#: The amplifier's output voltage V = K_PA (G_PA v - i) is the difference of two terms of K_PA |i|, which cancel
#: by two orders of magnitude in steady levitation: it is held to the same fraction of its terms' scale, K_PA
#: times the run's largest coil current (as every record, over all five axes).
#: Float: the steady harmonic amplitudes (each one at least a tenth of its record's largest) within 1 % (the
#: issue's), against the double simulator; 3e-5 measured.
FLOAT_HARMONIC_RTOL = 0.01
#: Float, the deviation from the double run: single precision's 6e-8 a rounding, carried by the notches (about 900
#: samples of memory at their 5 % damping, tests/test_export.py) and the loop, leaves 1.2e-3 of each record's scale
#: measured at full speed, level over the 2 s (a stable loop does not accumulate it); asked: under 5e-3 throughout,
#: and the last half second no more than twice the first's.
FLOAT_DEVIATION = 5e-3


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Both exports (the 5000 rpm controller and the robust schedule), each compiled in both precisions."""
    out = {}
    for label, file in (("controller", CONTROLLER), ("schedule", SCHEDULE)):
        src = load_source(file)
        folder = tmp_path_factory.mktemp(label)
        for name, blob in export_files(src).items():
            (folder / name).write_bytes(blob)
        out[label] = (src, folder)
    return out


def _loop(src, scenario: str, duration_s: float, rpm: float | None = None):
    scen = load_scenario(scenario_file(scenario))
    if rpm is not None:
        scen = dataclasses.replace(scen, speed_rad_per_s=float(to_rad_per_s(rpm)))
    loop, inputs, scen = prepare(scen, src.model, src.controller, src.schedule, duration_s)
    return loop, inputs, scen


def _scale(ts, loop, name: str) -> np.ndarray:
    """Per axis, the scale a record's error is measured against (module docstring)."""
    if name == "v_amp":
        k = np.array([c.gain_v_per_a for c in loop.channels])
        return k * np.abs(ts["i_coil"]).max()
    return np.full(5, np.abs(ts[name]).max())


class CasadiController:
    """The simulator's own discrete step (CasADi) as an external controller: the driver's reference."""

    def __init__(self, loop):
        self.loop = loop
        self.xc, self.u_target = np.zeros(loop.discrete.layout.n), np.zeros(5)
        self.theta = loop.controller.pack()

    def reset(self, xc=None, u_target=None):
        self.xc[:], self.u_target[:] = xc, u_target

    def step(self, u, omega):
        e = ca.DM(self.loop.scale) * (ca.DM(u) - ca.DM(self.u_target))
        xn, v = self.loop.discrete.step(self.xc, e, omega, self.theta)
        self.xc[:] = np.asarray(xn, float).ravel()
        return np.asarray(v, float).ravel()


def test_the_driver_alone_reproduces_the_simulator(exported):
    src, _ = exported["controller"]
    loop, inputs, _ = _loop(src, "fullspeed", 0.05)
    ref, ext = run(loop, inputs), run_external(loop, inputs, CasadiController(loop))
    for name in RECORD:
        assert np.array_equal(ext[name], ref[name]), name


@pytest.mark.parametrize("label, scenario, rpm", [
    ("controller", "fullspeed", None),          # 5000 rpm, runout and imbalance fading in (the exosystem reset)
    ("controller", "liftup", None),             # at rest on the catcher: contact, a moving set point
    ("schedule", "fullspeed", 3730.0),          # between two designs: the C's interpolation at the loop's speed
])
def test_double_c_in_the_loop_matches_the_simulator_every_sample(exported, label, scenario, rpm):
    src, folder = exported[label]
    loop, inputs, _ = _loop(src, scenario, 0.3, rpm)
    ref = run(loop, inputs)
    ext = run_external(loop, inputs, CompiledController(folder, loop.discrete.layout.n, "double"))
    assert ext.t.size == ref.t.size == 3000
    for name in RECORD:
        if name.startswith("sat_"):
            assert np.array_equal(ext[name], ref[name]), name
            continue
        scale = _scale(ref, loop, name)
        if not scale.max() > 0:
            assert np.array_equal(ext[name], ref[name]), name
            continue
        err = np.abs(ext[name] - ref[name]).max(axis=0)
        assert np.all(err <= DOUBLE_RTOL * scale), (name, err / scale)


def _harmonics(ts, omega: float, harmonics, window: int) -> dict:
    """Per record, per harmonic, the five axes' amplitudes over the last ``window`` samples."""
    t = ts.t[-window:]
    out = {}
    for name in ("q_rotor", "q_bearing", "i_coil", "v_amp", "v_cmd"):
        x = ts[name][-window:]
        out[name] = {h: np.abs(2 * np.mean(x * np.exp(-1j * h * omega * t)[:, None], axis=0)) for h in harmonics}
    return out


def test_float_c_keeps_the_loop_stable_with_the_harmonics_within_one_percent(exported):
    src, folder = exported["controller"]
    loop, inputs, scen = _loop(src, "fullspeed", 2.0)
    ref = run(loop, inputs)
    ext = run_external(loop, inputs, CompiledController(folder, loop.discrete.layout.n, "float"))
    half = 5000
    for name in ("q_rotor", "q_bearing", "i_coil", "v_cmd"):
        scale = np.abs(ref[name]).max()
        dev = np.abs(ext[name] - ref[name]).max(axis=1) / scale
        assert dev.max() <= FLOAT_DEVIATION, (name, dev.max())
        assert dev[-half:].max() <= 2.0 * dev[:half].max(), name             # not growing: stable
    # 10 revolutions at 5000 rpm: 1200 samples, whole periods of every harmonic
    window = int(round(10 * 2 * np.pi / scen.speed_rad_per_s / loop.ts))
    a = _harmonics(ref, scen.speed_rad_per_s, loop.harmonics, window)
    b = _harmonics(ext, scen.speed_rad_per_s, loop.harmonics, window)
    checked = 0
    for name, by_h in a.items():
        top = max(v.max() for v in by_h.values())
        for h, amp in by_h.items():
            big = amp >= 0.1 * top
            checked += int(big.sum())
            rel = np.abs(b[name][h][big] / amp[big] - 1.0)
            assert np.all(rel <= FLOAT_HARMONIC_RTOL), (name, h, rel)
    assert checked >= 10
