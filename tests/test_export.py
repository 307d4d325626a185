"""shfes-export: the generated C against the simulator's own discrete controller (sim/discrete.py), sample by sample.

The reference is :class:`~shfes_opt.sim.discrete.DiscreteController.step` evaluated by CasADi in Python with the
error ``e = T_u2v (u - u_target)`` formed as ``SampledLoop`` forms it and, for a schedule, the tuning vector of
:meth:`GainSchedule.theta` at each sample's speed: an independent path from the compiled C (the same expression
graph, evaluated by CasADi's virtual machine instead of compiled code; the schedule's interpolation written once
in Python and once in the exported C).
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from shfes_opt.cli.export import main
from shfes_opt.export.controller_c import load_source, sections
from shfes_opt.sim.discrete import build_discrete
from shfes_opt.units import RPM

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = ROOT / "results" / "tune-5000" / "controller.toml"
SCHEDULE = ROOT / "results" / "schedule-2500-5000-robust" / "schedule.json"
CC = shutil.which("cc")
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-shared", "-fPIC"]

needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler `cc` on PATH: the exported C cannot be compiled")

#: Double: every output within this fraction of the run's largest output (and every state of its own largest).
DOUBLE_RTOL = 1e-12
#: Double, the controller's states: each within this fraction of its own largest value. The C folds constants
#: (T_u2v into the first section's coefficients, the lead's sin and sqrt) where CasADi's evaluation in Python
#: multiplies at run time: the same sums rounded in another order, one ulp a sample, which a notch's poles close to
#: the unit circle accumulate in its states (the axial notch's, 1.4e-12 measured) before the zero removes it again
#: from the output (4e-14 of its scale measured, against the 1e-12 asked of it).
STATE_RTOL = 1e-11
#: Float: single precision rounds every operation to u = 2^-24 (6e-8) of its result. A second-order section whose
#: poles lie at radius r keeps a rounding error for about 1/(1 - r) samples, so an axis's output, through its chain
#: of sections, carries at most about u (1 + sum_k 1/(1 - r_k)) of the signal it handles: the bound per axis is that
#: times the largest unclipped output of the run (the clip only lowers the error), with r_k at the run's lowest speed
#: (a tracking notch's poles move away from the unit circle as it tracks upward). The radial axes' three 5 %-damped
#: notches make the sum about 900 at 4000 rpm: 5e-5 of the output.
FLOAT_UNIT_ROUNDOFF = 2.0 ** -24


def _export(src: Path, out: Path) -> dict:
    assert main([str(src), "--out", str(out)]) == 0
    return json.loads((out / "sections.json").read_text())


def _compile(c_file: Path, extra: tuple = ()) -> Path:
    so = c_file.with_suffix(".so")
    res = subprocess.run([CC, *FLAGS, *extra, str(c_file), "-o", str(so), "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, f"{c_file.name} does not compile cleanly:\n{res.stderr}"
    return so


class _CController:
    """The compiled C through ctypes: init, step, theta."""

    def __init__(self, so: Path, prefix: str, real, n_state: int, n_theta: int) -> None:
        self.lib = ctypes.CDLL(str(so))
        self.real, self.n, self.nt = real, n_state, n_theta
        self.state = (real * (n_state + 5))()
        arr = ctypes.POINTER(real)
        self._init = getattr(self.lib, f"{prefix}_init")
        self._init.argtypes, self._init.restype = [ctypes.c_void_p], None
        self._step = getattr(self.lib, f"{prefix}_step")
        self._step.argtypes, self._step.restype = [ctypes.c_void_p, arr, real, arr], None
        self._theta = getattr(self.lib, f"{prefix}_theta")
        self._theta.argtypes, self._theta.restype = [real, arr], None
        self._init(ctypes.byref(self.state))

    def step(self, u: np.ndarray, omega: float) -> tuple[np.ndarray, np.ndarray]:
        uu = (self.real * 5)(*[float(x) for x in u])
        out = (self.real * 5)()
        self._step(ctypes.byref(self.state), uu, self.real(omega), out)
        return np.array(self.state[:self.n], float), np.array(out[:], float)

    def theta(self, omega: float) -> np.ndarray:
        th = (self.real * self.nt)()
        self._theta(self.real(omega), th)
        return np.array(th[:], float)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Both committed designs exported, each precision compiled (skipped without a C compiler)."""
    if CC is None:
        pytest.skip("no C compiler `cc` on PATH: the exported C cannot be compiled")
    out = {}
    for label, src in (("controller", CONTROLLER), ("schedule", SCHEDULE)):
        folder = tmp_path_factory.mktemp(label) / "export"
        sec = _export(src, folder)
        so_d = _compile(folder / "shfes_controller.c")
        so_f = _compile(folder / "shfes_controller_f.c", ("-Wdouble-promotion",))
        out[label] = {"folder": folder, "sections": sec, "src": load_source(src), "so": (so_d, so_f)}
    return out


def _inputs(n_samples: int, amplitude_v: float, rpm_from: float, rpm_to: float, seed: int = 19):
    """Sensor voltages (sinusoids at a few frequencies plus noise, their amplitude growing so that the run
    ends beyond the DAC range) and a speed ramp [rad/s]."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) * 1e-4
    grow = 0.05 + 2.0 * (t / t[-1]) ** 2
    u = np.zeros((n_samples, 5))
    for j in range(5):
        f1, f2, f3 = 40 + 13 * j, 170 + 31 * j, 900 + 57 * j
        u[:, j] = amplitude_v * grow * (0.5 * np.sin(2 * np.pi * f1 * t + j) + 0.3 * np.sin(2 * np.pi * f2 * t)
                                        + 0.05 * np.sin(2 * np.pi * f3 * t) + 0.01 * rng.standard_normal(n_samples))
    omega = np.linspace(rpm_from, rpm_to, n_samples) * RPM
    return u, omega


def _python_run(src, u: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's discrete controller, sample by sample: states after each sample and outputs."""
    dc = build_discrete(src.controller)
    scale = src.scale
    xc = np.zeros(dc.layout.n)
    xs, vs = [], []
    for k in range(u.shape[0]):
        e = scale * (u[k] - np.zeros(5))                 # SampledLoop: scale * (u - u_target), u_target = 0
        nxt, v = dc.step(xc, e, omega[k], src.theta(float(omega[k])))
        xc = np.array(nxt, float).ravel()
        xs.append(xc)
        vs.append(np.array(v, float).ravel())
    return np.array(xs), np.array(vs)


def _c_run(ctl: _CController, u: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xs, vs = [], []
    for k in range(u.shape[0]):
        x, v = ctl.step(u[k], omega[k])
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs)


N_SAMPLES = 6000
#: Sensor volts of the sinusoids at the start (x 0.05) to the end (x 2.05): the last of the run beyond the DAC range.
AMPLITUDE_V = 0.2
RAMPS = {"controller": (4000.0, 5600.0), "schedule": (2200.0, 3600.0)}   # across a notch's park, designs, an end


@pytest.fixture(scope="module")
def runs(exported):
    """Python and C (double and float) on the same input sequence, per design."""
    out = {}
    for label, ex in exported.items():
        src, sec = ex["src"], ex["sections"]
        lim = sec["dac_limit_v"]
        u, omega = _inputs(N_SAMPLES, AMPLITUDE_V, *RAMPS[label])
        xs_py, v_py = _python_run(src, u, omega)
        n, nt = sec["n_state"], sec["n_theta"]
        c_d = _CController(ex["so"][0], "shfes", ctypes.c_double, n, nt)
        c_f = _CController(ex["so"][1], "shfes_f", ctypes.c_float, n, nt)
        xs_d, v_d = _c_run(c_d, u, omega)
        xs_f, v_f = _c_run(c_f, np.float32(u), np.float32(omega))
        out[label] = dict(u=u, omega=omega, py=(xs_py, v_py), d=(xs_d, v_d), f=(xs_f, v_f), lim=lim,
                          delay=sec["delay_samples"], c_d=c_d, c_f=c_f, src=src)
    return out


@needs_cc
@pytest.mark.parametrize("label", ["controller", "schedule"])
def test_run_passes_the_delay_and_the_clip(runs, label):
    r = runs[label]
    v = r["py"][1]
    assert r["delay"] >= 1 and N_SAMPLES > 100 * r["delay"]
    assert np.all(v[:r["delay"]] == 0.0)                     # the delay line starts empty
    clipped = np.abs(v) >= r["lim"]
    assert clipped.any(), "the input sequence never reaches the DAC limit"
    assert (~clipped).sum() > 0.5 * v.size                   # and mostly runs inside the range
    assert np.max(np.abs(v)) == r["lim"]


@needs_cc
@pytest.mark.parametrize("label", ["controller", "schedule"])
def test_double_matches_the_simulator_every_sample(runs, label):
    r = runs[label]
    (xs_py, v_py), (xs_d, v_d) = r["py"], r["d"]
    out_scale = np.max(np.abs(v_py))
    err_v = np.max(np.abs(v_d - v_py)) / out_scale
    state_scale = np.maximum(np.max(np.abs(xs_py), axis=0), 1e-300)
    err_x = np.max(np.abs(xs_d - xs_py) / state_scale)
    print(f"\n{label}: double C vs Python, {N_SAMPLES} samples: output {err_v:.3g} of its scale "
          f"({out_scale:.3g} V), states {err_x:.3g} of their scales")
    assert err_v <= DOUBLE_RTOL
    assert err_x <= STATE_RTOL


def _float_bound(src, rpm: float, v_unclipped: np.ndarray) -> np.ndarray:
    """Per axis: u (1 + sum_k 1/(1 - r_k)) max|v_unclipped| (see FLOAT_UNIT_ROUNDOFF)."""
    at = sections(src, [rpm])["speeds"][0]["axes"]
    bound = []
    for j, ax in enumerate(at.values()):
        secs = ax["stages"] + [ax["derivative"]] + (ax["cross"]["stages"] if "cross" in ax else [])
        k = 1.0 + sum(1.0 / (1.0 - st["float_sensitivity"]["double"]["pole_radius"]) for st in secs
                      if "float_sensitivity" in st)
        bound.append(FLOAT_UNIT_ROUNDOFF * k * np.max(np.abs(v_unclipped[:, j])))
    return np.array(bound)


@needs_cc
@pytest.mark.parametrize("label", ["controller", "schedule"])
def test_float_within_its_bound(runs, label):
    r = runs[label]
    src = r["src"]
    v_py, v_f = r["py"][1], r["f"][1]
    # the same run without the DAC clip (the clip acts after every filter state: the states are the same)
    wide = dataclasses.replace(src.controller, digital=dataclasses.replace(src.controller.digital, dac_limit_v=1e9))
    v_wide = _python_run(dataclasses.replace(src, controller=wide), r["u"], r["omega"])[1]
    bound = _float_bound(src, RAMPS[label][0], v_wide)
    err = np.max(np.abs(v_f - v_py), axis=0)
    rms = np.sqrt(np.mean((v_f - v_py) ** 2))
    print(f"\n{label}: float C vs Python double: max {err.max():.3g} V = {err.max() / r['lim']:.3g} of the DAC "
          f"limit, rms {rms:.3g} V; per axis error / bound {np.round(err / bound, 3).tolist()} (bounds "
          f"{np.round(bound * 1e3, 3).tolist()} mV, unclipped peak {np.max(np.abs(v_wide)):.3g} V)")
    assert np.all(np.isfinite(v_f))
    assert np.all(err <= bound)


@needs_cc
def test_schedule_theta_in_c_is_the_schedules(runs):
    r = runs["schedule"]
    sched = r["src"].schedule
    d = sched.design_rpm
    omegas = []
    for rpm in d:                                            # exactly at the design speeds (as C computes rpm)
        w = rpm * RPM
        while w / RPM < rpm:
            w = np.nextafter(w, np.inf)
        while w / RPM > rpm:
            w = np.nextafter(w, -np.inf)
        omegas.append(w)
    rng = np.random.default_rng(7)
    between = [(a + (b - a) * f) * RPM for a, b in zip(d[:-1], d[1:]) for f in (0.5, 1e-6, 1 - 1e-6, rng.random())]
    outside = [x * RPM for x in (-100.0, 0.0, 1000.0, d[0] - 1e-9, d[-1] + 1e-9, 6000.0)]
    omegas += between + outside + list(rng.uniform(d[0], d[-1], 200) * RPM)
    worst_d = worst_f = 0.0
    for w in omegas:
        ref = sched.theta(w / RPM)
        got_d, got_f = r["c_d"].theta(w), r["c_f"].theta(float(np.float32(w)))
        at_design = w / RPM <= d[0] or w / RPM >= d[-1] or np.any(d == w / RPM)
        if at_design:
            assert np.array_equal(got_d, ref), f"omega {w!r}: a design or an end design is not exact"
        rel_d = np.max(np.abs(got_d - ref) / np.abs(ref).clip(1e-300))
        ref_f = sched.theta(float(np.float32(w)) / RPM)
        rel_f = np.max(np.abs(got_f - ref_f) / np.abs(ref_f).clip(1e-300))
        worst_d, worst_f = max(worst_d, rel_d), max(worst_f, rel_f)
    print(f"\nschedule theta in C vs GainSchedule.theta at {len(omegas)} speeds: double {worst_d:.3g}, "
          f"float {worst_f:.3g} relative")
    assert worst_d <= 1e-14
    assert worst_f <= 1e-5


@needs_cc
def test_controller_theta_is_its_own(runs):
    r = runs["controller"]
    own = r["src"].controller.pack()
    for w in (0.0, 300.0, 600.0):
        assert np.array_equal(r["c_d"].theta(w), own)


@needs_cc
def test_double_and_float_link_together(exported, tmp_path):
    folder = exported["schedule"]["folder"]
    so = tmp_path / "both.so"
    res = subprocess.run([CC, *FLAGS, str(folder / "shfes_controller.c"), str(folder / "shfes_controller_f.c"),
                          "-o", str(so), "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    main_c = tmp_path / "main.c"
    main_c.write_text(f'#include "{folder}/shfes_controller.h"\n#include "{folder}/shfes_controller_f.h"\n'
                      "int main(void) {\n  shfes_state s; shfes_f_state sf; double u[5] = {0}, v[5];\n"
                      "  float uf[5] = {0}, vf[5];\n  shfes_init(&s); shfes_f_init(&sf);\n"
                      "  shfes_step(&s, u, 300.0, v); shfes_f_step(&sf, uf, 300.0f, vf);\n"
                      "  return (v[0] == 0.0 && vf[0] == 0.0f) ? 0 : 1;\n}\n")
    exe = tmp_path / "main"
    res = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", str(main_c),
                          str(folder / "shfes_controller.c"), str(folder / "shfes_controller_f.c"), "-o", str(exe),
                          "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert subprocess.run([str(exe)]).returncode == 0


@needs_cc
def test_only_the_stated_libm_functions(exported):
    """The header states the libm functions; the compiled objects call those (or fewer: fabs is inlined) and
    nothing else of any library."""
    for ex in exported.values():
        for so, header in zip(ex["so"], ("shfes_controller.h", "shfes_controller_f.h")):
            text = (ex["folder"] / header).read_text()
            line = next(ln for ln in text.splitlines() if "libm functions called:" in ln)
            stated = set(line.split(":", 1)[1].split("(")[0].replace(",", " ").split())
            nm = shutil.which("nm")
            if nm is None:
                continue
            res = subprocess.run([nm, "-D", "--undefined-only", str(so)], capture_output=True, text=True)
            undefined = {ln.split()[-1].split("@")[0] for ln in res.stdout.splitlines() if ln.strip()}
            undefined -= {"__cxa_finalize", "_ITM_registerTMCloneTable", "_ITM_deregisterTMCloneTable",
                          "__gmon_start__"}
            assert undefined <= stated, f"{so.name} calls {sorted(undefined - stated)}, not stated in {header}"
            assert ex["sections"]["libm"]["double" if header == "shfes_controller.h" else "float"] == sorted(stated)


def test_sections_json(tmp_path):
    sec = _export(CONTROLLER, tmp_path / "c")
    src = load_source(CONTROLLER)
    assert sec["sample_rate_hz"] == 10000.0 and sec["delay_samples"] == 1 and sec["dac_limit_v"] == 10.0
    assert sec["source"]["sha256"] == __import__("hashlib").sha256(CONTROLLER.read_bytes()).hexdigest()
    assert [s["rpm"] for s in sec["speeds"]] == [5000.0]
    fs = sec["sample_rate_hz"]
    worst = 0.0
    for ax in sec["speeds"][0]["axes"].values():
        for st in ax["stages"]:
            assert st["a"][0] == 1.0 and len(st["a"]) == len(st["b"])
            if st["type"] == "notch":
                # the zero sits on the notch frequency (prewarped), at the stated speed
                ang = st["float_sensitivity"]["double"]["zero_angle_rad"]
                assert abs(ang * fs - st["omega_n_rad_per_s"]) <= 1e-6 * st["omega_n_rad_per_s"]
                if st["tracking"]:
                    assert st["omega_n_rad_per_s"] == pytest.approx(
                        max(st["harmonic"] * 5000 * RPM, 2 * np.pi * st["inputs"]["frequency_hz"]), rel=1e-15)
                dr = st["float_sensitivity"]["float32_minus_double"]["pole_radius"]
                worst = max(worst, abs(dr))
                assert st["float_sensitivity"]["float32"]["pole_radius"] < 1.0
    print(f"\nnotch pole radius, float32 coefficients vs double, at {fs:g} Hz: at most {worst:.3g}")
    assert worst < 1e-6
    assert len(sec["sensor_scaling_T_u2v"]) == 5 and np.allclose(sec["sensor_scaling_T_u2v"], src.scale, rtol=0)


def test_schedule_sections_at_its_design_speeds(tmp_path):
    sec = _export(SCHEDULE, tmp_path / "s")
    src = load_source(SCHEDULE)
    assert [s["rpm"] for s in sec["speeds"]] == [float(r) for r in src.schedule.design_rpm]
    assert sec["schedule"]["design_speeds_rpm"] == [float(r) for r in src.schedule.design_rpm]


@pytest.mark.parametrize("content,name", [("x = 1\n", "bad.toml"), ("{not json", "bad.json"),
                                          ('{"kind": "something else"}', "other.json")])
def test_bad_file_is_one_line_and_exit_2(tmp_path, capsys, content, name):
    f = tmp_path / name
    f.write_text(content)
    out = tmp_path / "out" / "export"
    assert main([str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shfes-export: ") and err.count("\n") == 1 and "Traceback" not in err
    assert str(f) in err
    assert not (tmp_path / "out").exists()


def test_bad_speed_and_missing_file(tmp_path, capsys):
    out = tmp_path / "o"
    assert main([str(CONTROLLER), "--out", str(out), "--speed", "inf"]) == 2
    assert main([str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(ln.startswith("shfes-export: ") for ln in err)
    assert not out.exists()
