"""shfes-export --hil: the exported plant and harness against the simulator (issue 19, item 3).

The reference is :func:`shfes_opt.sim.run.run` on the loop :func:`shfes_opt.sim.prepare.prepare` builds for the
scenario (what ``shfes-simulate`` runs), with the simulator's own discrete controller: CasADi's evaluation of the
MX graph with the segment's numbers as inputs, against the compiled C of the same graph with those numbers folded
in as constants and the exported controller's C. The harness runs as a separate program (subprocess) and writes
its trajectory to a file, every sample of which is compared.
"""

from __future__ import annotations

import ctypes
import json
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shfes_opt.cli.export import main
from shfes_opt.export.compiled import compile_c, compiler
from shfes_opt.export.controller_c import load_source
from shfes_opt.export.plant_c import HIL_FILES, read_trajectory, record_columns
from shfes_opt.sim.loop import RECORD, LoopSettings
from shfes_opt.sim.prepare import prepare
from shfes_opt.sim.run import run
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.workflows.simulate import scenario_file

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = ROOT / "results" / "tune-5000" / "controller.toml"
#: Samples compared: 0.5 s, through the 0.2 s fade-in (the exosystem reset every sample) and 0.3 s after it (the
#: exosystem running inside the modal state).
N_SAMPLES = 5000

#: Every sample of every signal within this fraction of that signal's (column's) largest magnitude over the run:
#: the issue's 1e-9. Both sides are double precision; the C folds the segment's numbers and the tuning vector into
#: constants (products with zero dropped, sums of the same terms in another order), one rounding a sample, which
#: the lightly damped modes carry over many samples: 4e-12 measured (the axial amplifier voltage), 250 times
#: inside. The saturation flags and the contact force (zero throughout this run) must agree exactly.
RTOL = 1e-9
#: One plant step in contact and saturation against CasADi's evaluation of the same step: a handful of roundings
#: in each output, nothing to accumulate (3e-16 measured).
STEP_RTOL = 1e-12

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler: the exported C cannot be compiled")


@pytest.fixture(scope="module")
def hil(tmp_path_factory):
    """The controller exported with ``--hil fullspeed``, compiled warning-free (``compile_c``: -std=c99 -Wall
    -Wextra -Werror): the plant and controller as a shared library, the harness program linked against it."""
    if compiler() is None:
        pytest.skip("no C compiler: the exported C cannot be compiled")
    folder = tmp_path_factory.mktemp("hil") / "export"
    assert main([str(CONTROLLER), "--out", str(folder), "--hil", "fullspeed"]) == 0
    lib = compile_c([folder / "shfes_plant.c", folder / "shfes_controller.c"], folder / "libshfes_hil.so")
    exe = compile_c([folder / "shfes_hil.c", lib], folder / "shfes_hil", shared=False,
                    extra=(f"-Wl,-rpath,{folder}",))
    src = load_source(CONTROLLER)
    scen = load_scenario(scenario_file("fullspeed"))
    loop, inputs, _ = prepare(scen, src.model, src.controller, None, N_SAMPLES * 1e-4, LoopSettings(jit=False))
    return {"folder": folder, "lib": lib, "exe": exe, "loop": loop, "inputs": inputs,
            "meta": json.loads((folder / "hil.json").read_text())}


@needs_cc
def test_folder_and_record(hil):
    """The folder holds the HIL files beside the controller's; hil.json names what was baked in."""
    folder, meta = hil["folder"], hil["meta"]
    for name in HIL_FILES:
        assert (folder / name).is_file()
    assert meta["scenario"]["name"] == "fullspeed"
    assert meta["speed_rpm"] == pytest.approx(5000.0)
    assert len(meta["model"]["sha256"]) == 64
    assert meta["exosystem_reset_samples"] == 2001          # the 0.2 s fade-in and its first full sample
    assert len(meta["initial_state"]["controller_xc"]) == hil["loop"].discrete.layout.n
    header = (folder / "shfes_plant.h").read_text()
    assert "libm functions called: " + ", ".join(meta["libm"]) in header
    assert "malloc" not in (folder / "shfes_plant.c").read_text()


@needs_cc
def test_harness_matches_the_simulator_every_sample(hil, tmp_path):
    """The harness's trajectory, sample by sample, against run() (the simulator's controller and plant)."""
    traj = tmp_path / "trajectory.bin"
    res = subprocess.run([str(hil["exe"]), str(N_SAMPLES), str(traj), "1"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["samples"] == N_SAMPLES and report["nonfinite"] == 0
    assert report["us_per_sample"]["median"] > 0
    c = record_columns(read_trajectory(traj))
    ref = run(hil["loop"], replace(hil["inputs"], duration_s=N_SAMPLES * hil["loop"].ts))
    assert ref["q_rotor"].shape == (N_SAMPLES, 5)
    for name in RECORD:
        a, b = c[name], ref[name]
        assert a.shape == b.shape, name
        if name in ("sat_voltage", "sat_current", "f_contact"):
            np.testing.assert_array_equal(a, b, err_msg=name)
            continue
        scale = np.max(np.abs(b), axis=0)
        assert np.all(scale > 0), name
        worst = np.max(np.abs(a - b) / scale)
        assert worst <= RTOL, f"{name}: {worst:.3g} of its scale"


@needs_cc
def test_one_step_in_contact_and_saturation(hil):
    """One plant step from a state in radial and axial contact, with commands beyond the amplifiers' limits:
    the compiled step against SampledLoop.plant_functions' actuate evaluated by CasADi (the full-speed run
    touches neither the catcher nor every limit)."""
    loop = hil["loop"]
    n, n_e = loop.n, loop.n_exo

    class State(ctypes.Structure):
        _fields_ = [("z", ctypes.c_double * n), ("i_coil", ctypes.c_double * 5), ("z0", ctypes.c_double * n),
                    ("y", ctypes.c_double * 15), ("w", ctypes.c_double * n_e), ("k", ctypes.c_long)]

    lib = ctypes.CDLL(str(hil["lib"]))
    arr = ctypes.POINTER(ctypes.c_double)
    lib.shfes_plant_init.argtypes, lib.shfes_plant_init.restype = [ctypes.c_void_p], None
    lib.shfes_plant_step.argtypes, lib.shfes_plant_step.restype = [ctypes.c_void_p, arr, arr], None
    omega = hil["meta"]["omega_rad_per_s"]
    _, actuate = loop.plant_functions()
    par = loop.segment_parameters(loop.segment(omega))
    rng = np.random.default_rng(3)
    z_init = np.asarray(hil["meta"]["initial_state"]["modal_z"])
    c_sample = np.asarray(par[3])
    v_clip = np.array([c.current_limit_a / c.command_gain_a_per_v for c in loop.channels])
    checked = {"contact": 0, "sat_voltage": 0, "sat_current": 0}
    for trial in range(4):
        z0 = z_init * (1 + rng.standard_normal(n)) + 1e-6 * rng.standard_normal(n) * np.abs(z_init).max()
        y = c_sample @ z0
        y[10:15] = [1.5e-3 * rng.uniform(0, 1), -1e-3, 0.4e-3 + 0.3e-3 * trial, -0.2e-3, -1.1e-3]   # q_rotor
        i_coil = rng.uniform(-20, 20, 5)
        dac = rng.uniform(0.5, 1.5, 5) * rng.choice([-1.0, 1.0], 5) * v_clip      # in and beyond the current limit
        s = State()
        lib.shfes_plant_init(ctypes.byref(s))
        s.z0[:], s.y[:], s.i_coil[:] = z0, y, i_coil
        dac_c, rec_c = (ctypes.c_double * 5)(*dac), (ctypes.c_double * 40)()
        lib.shfes_plant_step(ctypes.byref(s), dac_c, rec_c)
        z_ref, i_ref, rec_ref = (np.asarray(v, float).ravel()
                                 for v in actuate(z0, y, i_coil, dac, omega, np.zeros(n_e), *par))
        for got, want, label in ((np.array(s.z[:]), z_ref, "z"), (np.array(s.i_coil[:]), i_ref, "i_coil")):
            assert np.max(np.abs(got - want)) <= STEP_RTOL * np.max(np.abs(want)), label
        got = np.array(rec_c[:])
        for k, name in enumerate(RECORD):
            a, b = got[5 * k:5 * k + 5], rec_ref[5 * k:5 * k + 5]
            assert np.all(np.abs(a - b) <= STEP_RTOL * max(np.max(np.abs(b)), 1e-300)), (trial, name)
        checked["contact"] += int(np.any(rec_ref[25:30] != 0))
        checked["sat_voltage"] += int(np.any(rec_ref[30:35] != 0))
        checked["sat_current"] += int(np.any(rec_ref[35:40] != 0))
    assert all(v > 0 for v in checked.values()), checked


@pytest.mark.parametrize("scenario", ["ramp", "liftup", "no-such-scenario"])
def test_hil_refuses_other_scenarios(tmp_path, capsys, scenario):
    """A scenario that is not one constant speed, or no file: one line, exit 2, nothing written."""
    out = tmp_path / "out"
    assert main([str(CONTROLLER), "--out", str(out), "--hil", scenario]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and scenario in err
    assert not out.exists()
