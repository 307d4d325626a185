"""The Python API (``import shfes_opt``): the workflows as functions with result objects, the same folders the
commands write, the example script, and the package working when installed from a wheel outside the checkout."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import shfes_opt as s
from shfes_opt.cli.tune import main as tune_main
from shfes_opt.units import to_rad_per_s

ROOT = Path(__file__).resolve().parent.parent
TUNE_5000 = ROOT / "results" / "tune-5000" / "controller.toml"


def _example():
    spec = importlib.util.spec_from_file_location("tune_and_check", ROOT / "examples" / "tune_and_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_public_api_names():
    for name in ("load_model", "load_controller", "load_spec", "analyze", "check", "tune", "schedule", "simulate",
                 "sweep"):
        assert callable(getattr(s, name)), name
    assert set(s.__all__) <= set(dir(s))


def test_example_writes_the_folder_the_command_writes(tmp_path, capsys):
    """examples/tune_and_check.py (tune, save, check, figure through the API) and ``shfes-tune --speed 5000``
    write the same folder, byte for byte but for report.json's wall time; the tuned controller is solved, in
    zone A and re-verified over 4750-5250 rpm, and the example's own check of it passes."""
    api, cli = tmp_path / "api" / "tune-5000", tmp_path / "cli"
    assert _example().main(["--out", str(api)]) == 0
    out = capsys.readouterr().out
    assert "check 4750-5250 rpm every 10 rpm: PASS" in out
    assert (api.parent / "tune-5000-check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert tune_main(["--speed", "5000", "--out", str(cli), "--quiet"]) == 0
    names = sorted(p.name for p in api.iterdir())
    assert names == sorted(p.name for p in cli.iterdir())
    assert {"controller.toml", "report.json", "spec.toml", "start-controller.toml", "model.resolved.json",
            "poles.png", "sensitivity.png", "amplifiers.png"} == set(names)
    for name in names:
        if name != "report.json":
            assert (api / name).read_bytes() == (cli / name).read_bytes(), name
    a, b = (json.loads((d / "report.json").read_text()) for d in (api, cli))
    assert a.pop("wall_s") > 0 and b.pop("wall_s") > 0
    assert a == b
    assert b["worst_sensitivity_peak"] <= 3.0 and b["verification"]["passed"]


def test_check_per_speed_against_dense_eigenvalues(plant):
    """The check's per-speed least damping and max real part (symmetry blocks of the modal form) against the
    dense eigenvalues of the loop's A at the same speeds (numpy, no symmetry split)."""
    ctrl = s.load_controller(TUNE_5000)
    report = s.check(ctrl, 4900, 5000, 50, model=plant.model, exact_eddy=False)
    assert report.passed and report.speeds_rpm.tolist() == [4900.0, 4950.0, 5000.0]
    cl = s.analyze(ctrl, 5000, model=plant.model, plant=plant).loop
    for k, rpm in enumerate(report.speeds_rpm):
        lam = np.linalg.eigvals(cl.system_matrix(to_rad_per_s(rpm)))
        low = np.abs(lam) <= 2 * np.pi * 1000
        zeta = -lam[low].real / np.abs(lam[low])
        assert report.result.per_speed["min_damping_ratio"][k] == pytest.approx(zeta.min(), rel=1e-7)
        assert report.result.per_speed["max_real_part"][k] == pytest.approx(lam.real.max(), rel=1e-7)
    summary = report.summary()
    assert summary["passed"] and summary["speeds"] == 3 and summary["model"] == "models/shfes-100kwh.toml"
    assert set(report.plot()) == {"check.png"}


def test_analyze_open_loop_poles_against_the_rigid_rotor_closed_form(model):
    """The plant alone at standstill with a rigid housing and no eddy currents: the rotor's unstable poles are
    +sqrt(|Kp|/m) (axial, radial) and +sqrt(|Kp|/It) (tilt), Table 2's negative stiffness (DESIGN.md)."""
    rep = s.analyze(speed_rpm=0.0, model=model, options={"housing": "rigid", "eddy": "none"})
    assert isinstance(rep, s.OpenLoopReport)
    r, b = model.rotor, model.bearing
    expected = sorted([np.sqrt(-b.kp_axial_n_per_m / r.mass_kg)] + [np.sqrt(-b.kp_radial_n_per_m / r.mass_kg)] * 2
                      + [np.sqrt(-b.kp_tilt_n_m_per_rad / r.transverse_inertia_kg_m2)] * 2)
    got = np.sort(rep.unstable_poles.real)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    assert rep.summary()["unstable_count"] == 5 and rep.summary()["model"]["path"] == "models/shfes-100kwh.toml"


def test_a_result_that_did_not_pass_is_not_saved(tmp_path):
    """A tuning stopped after one IPOPT iteration misses constraints: it says so and refuses to be saved (its
    folder would claim what was not met), leaving nothing behind."""
    r = s.tune(speed_rpm=5000, max_iter=1)
    assert not r.passed and r.failing and r.controller is None
    with pytest.raises(s.NotMet):
        r.save(tmp_path / "t")
    assert not (tmp_path / "t").exists() and list(tmp_path.iterdir()) == []


def test_bad_arguments_name_the_argument(model):
    with pytest.raises(ValueError, match="speed_rpm = 9000"):
        s.tune(speed_rpm=9000, model=model)
    with pytest.raises(ValueError, match="method"):
        s.simulate("fullspeed", method="euler")
    with pytest.raises(s.InputError, match="no-such.toml"):
        s.load_controller("no-such.toml")


@pytest.mark.slow
def test_installed_wheel_runs_from_an_empty_folder(tmp_path):
    """A wheel built from the checkout, installed into a fresh virtual environment (its dependencies seen from
    this one's site-packages, the checkout not), run from an empty folder: the shipped default model and data
    are found as package data, and the committed controller passes its claimed check on its claimed model."""
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheels), str(ROOT)], check=True)
    wheel = next(wheels.glob("shfes_opt-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True)
    # the dependencies (casadi, numpy, ...) from this environment's site-packages: a path line, whose own .pth
    # files (this environment's editable install of the checkout among them) are not processed
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "outer-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run([str(py), "-c", "import shfes_opt; print(shfes_opt.__file__, shfes_opt.DEFAULT_MODEL)"],
                           cwd=empty, env=env, capture_output=True, text=True, check=True).stdout
    assert str(ROOT) not in where and "site-packages" in where
    run = subprocess.run([str(venv / "bin" / "shfes-analyze"), "--open-loop", "--speed", "5000"], cwd=empty,
                         env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("model shfes-100kwh (models/shfes-100kwh.toml,")
    run = subprocess.run([str(venv / "bin" / "shfes-check"), str(TUNE_5000), "--claimed"], cwd=empty, env=env,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "on models/shfes-100kwh.toml" in run.stdout and run.stdout.strip().endswith("PASS")
    run = subprocess.run([str(venv / "bin" / "shfes-tune"), "--speed", "5000", "--max-iter", "1", "--quiet"],
                         cwd=empty, env=env, capture_output=True, text=True)
    assert run.returncode == 1 and "constraints not met" in run.stdout, run.stderr   # the shipped spec is found
    # a failed run writes no result folder: only the best point reached, kept for inspection and never claimed
    kept = empty / "results" / "tune-5000-failing"
    assert list(empty.iterdir()) == [empty / "results"] and list((empty / "results").iterdir()) == [kept]
    assert "[claims]" not in (kept / "failing-controller.toml").read_text()


def test_a_schedule_object_is_checked_on_its_own_claims(plant):
    """A loaded GainSchedule checked with claimed=True takes the schedule's claims (its floors, zone A), not its
    structure file's (which claims nothing), and its interpolated gains: the result equals the file's check."""
    sched_file = ROOT / "results" / "schedule-2500-5000" / "schedule.json"
    by_object = s.check(s.load_schedule(sched_file), 4990, 5000, claimed=True)
    by_file = s.check(sched_file, 4990, 5000, claimed=True)
    assert by_object.plan.floors == by_file.plan.floors and by_object.plan.floors.zone == "A"
    assert by_object.passed and by_object.worst == by_file.worst


def test_a_simulation_of_a_schedule_from_memory_saves_it(tmp_path):
    """A schedule passed as an object (no file) is written into the simulation's folder, loadable with its
    structure beside it, with the gains of the one simulated: the folder reproduces the run."""
    sched = s.load_schedule(ROOT / "results" / "schedule-2500-5000" / "schedule.json")
    sim = s.simulate("ramp", schedule=sched, duration_s=0.01)
    folder = sim.save(tmp_path / "ramp", decimate=10)
    again = s.load_schedule(folder / "schedule.json")
    np.testing.assert_array_equal(again.thetas, sched.thetas)
    np.testing.assert_array_equal(again.design_rpm, sched.design_rpm)
    assert json.loads((folder / "summary.json").read_text())["files"]["schedule"] is None


def test_workflows_pin_blas_to_one_thread(monkeypatch):
    """A workflow called from a process whose BLAS runs two threads computes on one, as the commands do (the
    same rounding as the command: a call and its command give the same numbers)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import shfes_opt.workflows.check as wc

    def blas_threads() -> int:
        return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
    seen, real = [], wc.check_loop

    def spy(*args, **kwargs):
        seen.append(blas_threads())
        return real(*args, **kwargs)
    monkeypatch.setattr(wc, "check_loop", spy)
    with threadpool_limits(limits=2, user_api="blas"):
        outside = blas_threads()
        s.check(TUNE_5000, 5000, 5000, exact_eddy=False)
    if outside < 2:
        pytest.skip("this BLAS runs one thread at most: nothing to pin")
    assert seen == [1]
