"""The sampled-data simulator against independent references: scipy's expm, a fine solve_ivp of the coil, the
continuous controller's frequency response, CasADi's CVODES on the nonlinear plant, the linearised loop's
harmonic response and its rightmost root, and the catcher's static closed form."""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from shfes_opt.cli.simulate import main as simulate_main
from shfes_opt.components.bearing import AXIS_GROUPS
from shfes_opt.control.blocks import bilinear
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.params import InputError
from shfes_opt.sim.coil import coil_correction, coil_exact
from shfes_opt.sim.discrete import build_discrete
from shfes_opt.sim.loop import LoopSettings, SampledLoop
from shfes_opt.sim.modal_step import modal_step
from shfes_opt.sim.prepare import prepare, settled_sensors
from shfes_opt.sim.reference import reference_run
from shfes_opt.sim.run import RunInputs, rest_state, run
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.workflows.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
TUNED = ROOT / "results" / "tune-5000" / "controller.toml"
W5000 = 5000 * 2 * np.pi / 60


@pytest.fixture(scope="module")
def tuned():
    return load_controller(TUNED)


def _const_inputs(plant, duration, tilt=0.0, envelope=None):
    x0 = np.zeros(plant.layout.n)
    x0[plant.layout["rotor_q"].start] = tilt
    x0 = settled_sensors(plant, x0)
    return RunInputs(duration, lambda t: np.full_like(t, W5000), lambda t: W5000 * np.asarray(t),
                     lambda t: np.zeros((np.size(t), 5)), x0, envelope=envelope)


# ---- the pieces --------------------------------------------------------------------------------------------------
def test_modal_step_is_the_exact_zoh_foh_discretisation(plant):
    """Against scipy's expm of the augmented matrix (ZOH input and a linearly interpolated one)."""
    lin = plant.linearize(W5000)
    n, h = lin.A.shape[0], 1e-4
    ms = modal_step(lin.A, {"v": (lin.B_v, "zoh"), "f": (lin.B_f, "foh")}, h)
    m = np.zeros((n + 15, n + 15))
    m[:n, :n], m[:n, n:n + 5], m[:n, n + 5:n + 10] = lin.A * h, lin.B_v * h, lin.B_f * h
    m[n + 5:n + 10, n + 10:] = np.eye(5)                       # f(t) = f0 + (t/h)(f1 - f0)
    e = sla.expm(m)
    rng = np.random.default_rng(1)
    x, u, f0, f1 = rng.normal(size=n), rng.normal(size=5), rng.normal(size=5), rng.normal(size=5)
    ref = e[:n, :n] @ x + e[:n, n:n + 5] @ u + e[:n, n + 5:n + 10] @ f0 + e[:n, n + 10:] @ (f1 - f0)
    got = ms.from_modal @ ms.advance(ms.to_modal @ x, {"v": u, "f0": f0, "f1": f1})
    assert np.max(np.abs(got - ref)) < 1e-11 * np.max(np.abs(ref))
    assert ms.condition < 1e6


@pytest.mark.parametrize("i0, v_cmd", [(0.0, 10.0), (3.0, -10.0), (0.5, 0.3), (0.0, 0.002), (14.0, 10.0)])
def test_coil_exact_against_a_fine_integration(model, i0, v_cmd):
    """The closed-form saturating coil over one sample against solve_ivp at rtol 1e-12 (saturated throughout,
    leaving the saturation inside the step, linear, current demand clipped); and the FOH correction puts the
    linear coil equation exactly on that current."""
    ch = model.amplifier.channels()
    tilt = ch[0]
    h = 1e-4
    d = float(np.clip(tilt.command_gain_a_per_v * v_cmd, -tilt.current_limit_a, tilt.current_limit_a))

    def rhs(t, i):
        v = np.clip(tilt.gain_v_per_a * (d - i), -tilt.voltage_limit_v, tilt.voltage_limit_v)
        return (v - tilt.resistance_ohm * i) / tilt.inductance_h
    ref = solve_ivp(rhs, (0, h), [i0], method="Radau", rtol=1e-12, atol=1e-14).y[0, -1]
    i_s, d_s, dl_s = ca.SX.sym("i", 5), ca.SX.sym("d", 5), ca.SX.sym("dl", 5)
    f = ca.Function("c", [i_s, d_s, dl_s], [coil_exact(ch, i_s, d_s, h), *coil_correction(ch, i_s, d_s, dl_s, h)])
    d_lin = tilt.command_gain_a_per_v * v_cmd
    i1, dv0, dv1, _, _ = (float(np.asarray(o)[0, 0]) for o in f([i0] * 5, [d] * 5, [d_lin] * 5))
    assert abs(i1 - ref) < 1e-9 * max(abs(ref), 1.0)
    mu = (tilt.gain_v_per_a + tilt.resistance_ohm) / tilt.inductance_h

    def lin_rhs(t, i):                              # the linear coil with the FOH correction
        dv = dv0 + (dv1 - dv0) * t / h
        return (tilt.gain_v_per_a * (d_lin - i) + dv - tilt.resistance_ohm * i) / tilt.inductance_h
    lin_end = solve_ivp(lin_rhs, (0, h), [i0], method="Radau", rtol=1e-12, atol=1e-14).y[0, -1]
    assert abs(lin_end - ref) < 1e-8 * max(abs(ref), 1.0), mu


def test_discrete_controller_against_the_continuous_one_below_a_tenth_of_the_sample_rate(tuned):
    """Tustin stages (notches prewarped) against the continuous stages of Eqs. (21)-(26) times the one-sample
    computation delay, 10 Hz to 1 kHz. The bilinear map evaluates the continuous response at the warped
    frequency (2/T) tan(w T/2), a relative shift of tan(x)/x - 1 (x = w T/2: 0.33 % at 300 Hz, 3.4 % at 1 kHz);
    a stage prewarped at w0 is exact there and shifted by at most 1 - x0/tan(x0) elsewhere below it. To first
    order the error is the response's log-slope |dH/d ln w| times the shift: the error (of each channel's
    scale) must stay below 1.3 x the channel's largest log-slope (of its scale) x the sum of the two shifts
    (about 4-6 % at 1 kHz, 0.3-0.7 % at 300 Hz)."""
    dc = build_discrete(tuned)
    fs = tuned.digital.sample_rate_hz
    f = np.logspace(1, 3, 200)
    hd = dc.frequency_response(f, W5000)
    s = 2j * np.pi * f
    gains, cross, der = tuned.gains, tuned.cross, tuned.derivative
    hc = np.zeros_like(hd)
    x0 = np.array([st.omega_n(W5000) / (2 * fs) for g in AXIS_GROUPS for st in tuned.stages[g]
                   if type(st).__name__ in ("Notch", "Lowpass")])
    prewarp = float(np.max(1 - x0 / np.tan(x0))) if x0.size else 0.0
    assert prewarp < 3e-3
    filt = {}
    for axis, g in enumerate(AXIS_GROUPS):
        fk = np.ones_like(s)
        for st in tuned.stages[g]:
            fk = fk * st.transfer(s, W5000)
        filt[axis] = fk
    p = np.diag([gains[g].p for g in AXIS_GROUPS]).astype(complex)
    dm = np.diag([gains[g].d for g in AXIS_GROUPS]).astype(complex)
    p[0, 1], p[1, 0] = cross.p, -cross.p
    dm[0, 1], dm[1, 0] = -cross.d, cross.d
    for k in range(f.size):
        fd = np.array([filt[a][k] for a in range(5)])
        hc[k] = (p * fd[None, :] + dm * (fd * der.transfer(s[k]))[None, :]) * np.exp(-s[k] * dc.delay / fs)
    for i in range(5):
        for j in range(5):
            scale = np.max(np.abs(hc[:, i, j]))
            if scale == 0:
                assert np.max(np.abs(hd[:, i, j])) == 0
                continue
            err = np.abs(hd[:, i, j] - hc[:, i, j]) / scale
            x = np.pi * f / fs
            slope = np.max(np.abs(np.gradient(hc[:, i, j], np.log(f)))) / scale
            bound = 1.3 * max(slope, 1.0) * ((np.tan(x) / x - 1) + prewarp)
            assert np.all(err < bound), (i, j, np.max(err / bound))


def test_prewarped_tracking_notch_removes_its_harmonic_exactly(tuned):
    """A tracking notch's discrete zero sits at its harmonic of the spin at any speed (re-discretised)."""
    st = next(s for s in tuned.stages["radial"] if getattr(s, "harmonic", 0) == 2)
    fs = tuned.digital.sample_rate_hz
    for rpm in (4750.0, 5000.0):
        w = st.omega_n(rpm * 2 * np.pi / 60)
        num = [(1 - st.depth) * a + st.depth * b for a, b in
               zip([1, 2 * st.zeta * st.beta * w, (st.beta * w) ** 2], [1, 0, w ** 2])]
        b, a = bilinear(num, [1, 2 * st.zeta * st.beta * w, (st.beta * w) ** 2], fs, w)
        z = np.exp(1j * w / fs)
        h = np.polyval(b[::-1], 1 / z) / np.polyval(a[::-1], 1 / z)
        assert abs(h - (1 - st.depth)) < 1e-9


# ---- the loop against references -----------------------------------------------------------------------------------
def test_fast_scheme_converges_to_cvodes_under_saturation(plant, model, siso):
    """SISO at 5000 rpm, runout switched on at t = 0 and a 0.2 mrad tilt: every amplifier saturates. Against
    CVODES at rtol 1e-10 on the nonlinear plant: the coil-current error falls at least 4x per halving of the
    plant step (order >= 2; measured ~3) and is below 1e-3 of the signal at one step per sample."""
    inputs = _const_inputs(plant, 0.01, tilt=2e-4)
    loop = SampledLoop(plant, siso, model.catcher, LoopSettings(jit=False, unroll=50))
    ref = reference_run(loop, inputs, rtol=1e-10, atol=1e-13)
    assert ref["sat_voltage"].mean() > 0.05
    errs = []
    for m in (1, 2, 4):
        ts = run(SampledLoop(plant, siso, model.catcher, LoopSettings(jit=False, unroll=50, substeps=m)), inputs)
        errs.append(np.max(np.abs(ts["i_coil"] - ref["i_coil"])) / np.max(np.abs(ref["i_coil"])))
    assert errs[0] < 1e-3, errs
    assert errs[0] / errs[1] > 4 and errs[1] / errs[2] > 4, errs


def test_linear_regime_is_exact_against_cvodes(plant, model, tuned):
    """Unsaturated (MIMO, a thousandth of the runout and imbalance switched on at t = 0): the fast scheme is exact
    up to CVODES' tolerance."""
    inputs = _const_inputs(plant, 0.01, tilt=1e-7)
    loop = SampledLoop(plant, tuned, model.catcher, LoopSettings(jit=False, unroll=50, runout_scale=1e-3,
                                                                 imbalance_scale=1e-3))
    ref = reference_run(loop, inputs, rtol=1e-11, atol=1e-15)
    ts = run(loop, inputs)
    assert not ts["sat_voltage"].any()
    for name in ("q_rotor", "i_coil", "v_amp"):
        scale = np.max(np.abs(ref[name]))
        assert np.max(np.abs(ts[name] - ref[name])) < 1e-6 * scale, name


def _harmonics(t, y, w, orders):
    cols = [np.ones_like(t)]
    for n in orders:
        cols += [np.cos(n * w * t), np.sin(n * w * t)]
    coef, *_ = np.linalg.lstsq(np.array(cols).T, y, rcond=None)
    return {n: coef[1 + 2 * k] - 1j * coef[2 + 2 * k] for k, n in enumerate(orders)}     # y = Re(Y e^{jnwt})


def test_steady_state_against_the_linear_harmonic_response(plant, model, tuned):
    """MIMO at 5000 rpm: the simulated steady harmonics (rotor tilt and x, tilt coil current) against the
    linearised continuous loop's (Pade dead time) harmonic response to the same runout and imbalance. They
    differ by the sampling (Tustin warping, ZOH; measured 0.2-0.5 %): within 1 % of the largest harmonic of each
    signal."""
    inputs = _const_inputs(plant, 1.0, envelope=lambda t: np.clip(np.asarray(t) / 0.2, 0, 1))
    loop = SampledLoop(plant, tuned, model.catcher, LoopSettings(jit=True))
    ts = run(loop, inputs)
    cl = build_closed_loop(plant, tuned)
    lin = cl.linearize(W5000)
    cols = np.r_[lin.input_slice("runout"), lin.input_slice("f_imbalance")]
    rotor = model.rotor
    sel = ts.t > 0.6
    for out, axis in (("q_rotor", 0), ("q_rotor", 2), ("i_coil", 0)):
        sim = _harmonics(ts.t[sel], ts[out][sel, axis], W5000, (1, 2, 3))
        linear = {}
        for n, c in model.sensor.runout.phasors():
            u = np.concatenate([c, np.zeros(5)])
            if n == 1:
                u = u + np.concatenate([np.zeros(5), rotor.mass_kg * rotor.eccentricity_m * W5000 ** 2
                                        * np.array([0, 0, 1, -1j, 0])])
            x = np.linalg.solve(1j * n * W5000 * np.eye(lin.A.shape[0]) - lin.A, lin.B[:, cols] @ u)
            linear[n] = (lin.C[out] @ x + lin.D[out][:, cols] @ u)[axis]
        scale = max(abs(v) for v in linear.values())
        for n in (1, 2, 3):
            assert abs(sim[n] - linear[n]) < 0.01 * scale, (out, axis, n, sim[n], linear[n])


def test_siso_full_speed_grows_at_the_linear_rate_and_saturates(plant, model, siso):
    """The paper's SISO case at 5000 rpm (Figs. 15-18): the nutation grows at the linearised loop's rate
    (+2.574 1/s at 165.3 Hz) until the tilt amplifiers saturate."""
    scen = load_scenario(ROOT / "tuning" / "fullspeed.toml")
    res = simulate(scen, controller=siso, model=model, duration_s=2.0)
    g = res.summary()["growth"]
    lin = res.summary()["linear"]["5000_rpm"]
    assert lin["oscillatory_max_real_part_per_s"] == pytest.approx(2.574, abs=0.01)
    assert g["growth_rate_per_s"] == pytest.approx(lin["oscillatory_max_real_part_per_s"], rel=0.02)
    assert abs(g["frequency_hz"]) == pytest.approx(lin["frequency_hz"], rel=1e-3)
    assert res.summary()["tilt_first_voltage_saturation_s"] is not None
    assert res.summary()["channels"]["theta_x"]["saturated_fraction_window"] > 0.5
    assert not res.summary()["stable"]


def test_mimo_full_speed_stays_bounded(model, tuned):
    """The tuned MIMO controller at 5000 rpm (Figs. 19-22): bounded, unsaturated, levitated."""
    scen = load_scenario(ROOT / "tuning" / "fullspeed.toml")
    res = simulate(scen, controller=tuned, model=model, duration_s=1.0)
    s = res.summary()
    assert s["stable"] and s["levitated"] and not s["saturated_anywhere"]
    # the imbalance: with 1x notches the rotor spins about its inertia axis, |x| = e = G / w
    assert s["vibration"]["radial_mm"] == pytest.approx(model.rotor.eccentricity_m * 1e3, rel=0.02)


# ---- the catcher bearing -------------------------------------------------------------------------------------------
def test_dropped_rotor_comes_to_rest_at_its_clearance(model, rigid_plant):
    """Controller off at the equilibrium: the rotor falls onto the catcher ring and comes to rest where the ring
    carries the net pull, z = -c k/(k - |Kp|) (rigid housing: the closed form)."""
    cat = model.catcher
    x0 = np.zeros(rigid_plant.layout.n)
    x0[rigid_plant.layout["rotor_q"].start + 4] = -1e-6       # a nudge down
    inputs = RunInputs(0.6, lambda t: np.zeros_like(t), lambda t: np.zeros_like(t),
                       lambda t: np.zeros((np.size(t), 5)), x0, enable=lambda t: np.zeros_like(t))
    loop = SampledLoop(rigid_plant, load_controller(ROOT / "tuning" / "baseline-siso.toml"), cat,
                       LoopSettings(jit=False))
    ts = run(loop, inputs)
    k, kp = cat.axial_stiffness_n_per_m, abs(model.bearing.kp_axial_n_per_m)
    z_rest = -cat.axial_clearance_m * k / (k - kp)
    z = ts["q_rotor"][:, 4]
    assert np.any(ts["f_contact"][:, 4] > 0)
    assert abs(z[-1] - z_rest) < 1e-3 * cat.axial_clearance_m
    assert np.ptp(z[-500:]) < 1e-4 * cat.axial_clearance_m              # at rest
    assert ts["f_contact"][-1, 4] == pytest.approx(kp * -z_rest, rel=1e-3)
    x_rest = rest_state(rigid_plant, cat)
    assert x_rest[rigid_plant.layout["rotor_q"].start + 4] == pytest.approx(z_rest, rel=1e-9)


def test_liftup_leaves_the_catcher_and_reaches_the_equilibrium(model):
    """Sec. 5.1: on the catcher for a while after switch-on, then levitated at the equilibrium gap."""
    scen = load_scenario(ROOT / "tuning" / "liftup.toml")
    res = simulate(scen, model=model)
    s = res.summary()
    assert s["levitated"] and s["stable"]
    assert 0.5 < s["contact_s"] < scen.duration_s - 1.0
    assert abs(s["axial_position_end_mm"]) < 0.01 * model.catcher.axial_clearance_m * 1e3
    assert s["stator_sag_mm"] == pytest.approx(0.130, abs=0.002)


# ---- files and the command line -----------------------------------------------------------------------------------
@pytest.mark.parametrize("line, key", [
    ("speed_rpm = { value = 5000.0,", "run.speed_rpm"),
    ("duration_s = { value = 2.0,", "run.duration_s"),
])
def test_bad_scenario_value_refused_with_its_key(tmp_path, capsys, line, key):
    text = (ROOT / "tuning" / "fullspeed.toml").read_text()
    assert line in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(line, line.split("=")[0] + "= { value = -1.0,"))
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        load_scenario(bad)
    assert simulate_main([str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and key in err and "-1" in err
    assert not (tmp_path / "out").exists()


def test_bad_scenario_kind_and_path(tmp_path):
    text = (ROOT / "tuning" / "fullspeed.toml").read_text()
    for old, new, key in (('kind = "fullspeed"', 'kind = "sprint"', "run.kind"),
                          ('controller = "results/tune-5000/controller.toml"', 'controller = "nope.toml"',
                           "run.controller")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new))
        with pytest.raises(InputError, match=key.replace(".", r"\.")):
            load_scenario(bad)


def test_cli_writes_the_result_folder(tmp_path, capsys):
    out = tmp_path / "sim"
    assert simulate_main(["fullspeed", "--controller", str(TUNED), "--duration", "0.3", "--out", str(out),
                          "--quiet", "--csv"]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("stable", "levitated", "vibration", "stator_sag_mm", "contact_s", "wall_s", "realtime_factor"):
        assert key in s
    for ch in s["channels"].values():
        assert {"amplifier_voltage_pkpk_v", "current_peak_a", "saturated_fraction"} <= set(ch)
    assert set(s["vibration"]) == {"axial_mm", "radial_mm", "tilt_mdeg"}
    for name in ("timeseries.npz", "timeseries.csv", "attitudes.png", "amplifiers.png", "scenario.toml",
                 "controller.toml", "model.resolved.json"):
        assert (out / name).is_file(), name
    d = np.load(out / "timeseries.npz")
    assert d["t"].size == 600 and d["q_rotor"].shape == (600, 5)
    assert "stable" in capsys.readouterr().out


def test_ramp_follows_a_schedule(tmp_path, model, tuned):
    """A schedule's gains reach the loop as the speed falls: a two-point schedule whose low-speed design has
    the tilt P gain 20 % higher gives the interpolated gain at each chunk's speed (checked on the tilt stiffness
    through the static tilt response to the same run without the schedule)."""
    from shfes_opt.tuning.schedule import GainSchedule
    names = tuned.parameter_names()
    th_hi = tuned.pack()
    th_lo = th_hi.copy()
    th_lo[names.index("tilt.p")] *= 1.2
    sched = GainSchedule.from_designs(tuned, [4000.0, 5000.0], [th_lo, th_hi])
    path = tmp_path / "schedule.json"
    data = sched.to_dict()
    data["structure"] = str(TUNED)
    path.write_text(json.dumps(data))
    scen = load_scenario(ROOT / "tuning" / "ramp.toml")
    loop, inputs, scen = prepare(scen, model, tuned, sched, duration_s=0.05)
    assert inputs.theta(4500 * 2 * np.pi / 60)[names.index("tilt.p")] == pytest.approx(th_hi[names.index("tilt.p")]
                                                                                        * np.sqrt(1.2))
    assert simulate_main(["ramp", "--schedule", str(path), "--duration", "0.2", "--out", str(tmp_path / "r"),
                          "--quiet"]) == 0
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["files"]["schedule"] is not None and (tmp_path / "r" / "schedule.json").is_file()


def test_committed_simulations_were_made_from_the_committed_files():
    """Each results/sim-* folder names the hashes of its scenario, controller and model: they must be today's
    files (re-run the scenario after changing any), and its copies must be byte-identical."""
    import hashlib
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    folders = sorted((ROOT / "results").glob("sim-*"))
    assert folders
    total = 0
    for folder in folders:
        files = json.loads((folder / "summary.json").read_text())["files"]
        for key in ("scenario", "controller", "model"):
            assert files[f"{key}_sha256"] == sha(ROOT / files[key]), (folder, key)
        assert (folder / "scenario.toml").read_bytes() == (ROOT / files["scenario"]).read_bytes()
        assert (folder / "controller.toml").read_bytes() == (ROOT / files["controller"]).read_bytes()
        if files["schedule"] and (ROOT / files["schedule"]).is_file():
            assert (folder / "schedule.json").read_bytes() == (ROOT / files["schedule"]).read_bytes(), folder
        total += (folder / "timeseries.npz").stat().st_size
    assert total < 2.5e6, total                  # committed time series stay small (decimated, float32)


def test_committed_liftup_regenerates_from_its_committed_inputs(tmp_path):
    """``results/regenerate.sh``'s lift-up line run again reproduces the committed folder: the time series to 1e-6
    of each signal's range (not bit for bit: another compiler or BLAS may round differently) and every number of
    the summary but the wall time and real-time factor to 1e-6 relative."""
    line = next(ln for ln in (ROOT / "results" / "regenerate.sh").read_text().splitlines() if " liftup " in ln)
    args = line.split("$S ", 1)[1].split()
    args[args.index("--out") + 1] = str(tmp_path / "liftup")
    assert simulate_main(args + ["--quiet"]) == 0
    ref, new = ROOT / "results" / "sim-liftup", tmp_path / "liftup"
    a, b = np.load(ref / "timeseries.npz"), np.load(new / "timeseries.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        scale = max(float(np.max(np.abs(a[k]))), 1e-30)
        np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-6 * scale, err_msg=k)

    def numbers(x, path=""):
        if isinstance(x, dict):
            return {k2: v for k, v in x.items() if k not in ("wall_s", "realtime_factor")
                    for k2, v in numbers(v, f"{path}.{k}").items()}
        if isinstance(x, list):
            return {k2: v for i, v in enumerate(x) for k2, v in numbers(v, f"{path}[{i}]").items()}
        return {path: x}
    old_s, new_s = (numbers(json.loads((d / "summary.json").read_text())) for d in (ref, new))
    assert old_s.keys() == new_s.keys()

    def kind(key: str) -> str:
        """A per-channel quantity's name with the channel taken out (``.channels.*.voltage_peak_v``)."""
        parts = key.split(".")
        return ".".join("*" if i > 0 and parts[i - 1] == "channels" else p for i, p in enumerate(parts))
    # a channel the run does not excite (the lift-up's tilt and radial coils) holds rounding noise, 1e-10 of the
    # axial channel's volts: each number is compared to 1e-6 of the largest of its kind over the channels
    scale: dict[str, float] = {}
    for k, v in old_s.items():
        if isinstance(v, float):
            scale[kind(k)] = max(scale.get(kind(k), 0.0), abs(v))
    for k, v in old_s.items():
        if isinstance(v, float):
            assert new_s[k] == pytest.approx(v, rel=1e-6, abs=1e-6 * scale[kind(k)] + 1e-300), k
        else:
            assert new_s[k] == v, k


def test_cli_reference_method(tmp_path):
    """``--method cvodes`` runs the same scenario through CVODES and records the method."""
    out = tmp_path / "ref"
    assert simulate_main(["fullspeed", "--method", "cvodes", "--duration", "0.003", "--out", str(out),
                          "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["method"]["name"] == "cvodes" and s["samples"] == 30
    assert simulate_main(["ramp", "--method", "cvodes", "--duration", "0.003", "--out", str(out), "--quiet"]) == 2


def test_a_start_inside_the_catcher_is_refused(tmp_path, capsys):
    """An initial radial offset beyond the model's catcher clearance (0.5 mm) is bad input: exit 2, one line."""
    import re
    text = (ROOT / "tuning" / "liftup.toml").read_text()
    bad = tmp_path / "liftup.toml"
    bad.write_text(re.sub(r"^(initial_radial_m = \{ value = )[^,]+", r"\g<1>0.8e-3", text, count=1, flags=re.M))
    assert simulate_main([str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run.initial_radial_m" in err[0] and "radial_clearance_m" in err[0]
    assert not (tmp_path / "out").exists()
