"""The closed loop: the paper's central result (the SISO case with its runout notches loses the nutation,
MIMO without notches holds it), the
cross-feedback sign against the gyroscopic convention, sensitivity against python-control, the harmonic
response against a time-domain run, and the CLI and check."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import control
import numpy as np
import pytest
from scipy.signal import lsim

from shfes_opt.analysis.metrics import analyze, harmonic_amplitudes
from shfes_opt.cli.analyze import main as analyze_main
from shfes_opt.control.blocks import CrossGains
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.units import RPM

W5000 = 5000 * RPM
TUNING = Path(__file__).resolve().parent.parent / "tuning"


def _max_re(cl, w, theta=None):
    return float(np.linalg.eigvals(cl.linearize(w, theta).A).real.max())


def test_siso_unstable_at_5000_stable_at_standstill(cl_siso):
    # the rightmost fitted pole at standstill is the eddy fit's slowest pole (-0.53 1/s), a stand-in for the
    # fractional response's branch cut (see test_exact_eddy.py)
    assert _max_re(cl_siso, 0.0) < -0.1
    assert _max_re(cl_siso, W5000) > 1.0           # a true instability (2.57 1/s), not round-off


def test_mimo_stable_at_5000_and_standstill(cl_mimo):
    assert _max_re(cl_mimo, 0.0) < -0.1
    assert _max_re(cl_mimo, W5000) < -0.1


@pytest.mark.parametrize("which", ["cl_siso", "cl_mimo"])
def test_no_closed_loop_pole_sits_on_the_branch_cut_damping(which, request):
    """The cut between vibration and the eddy fit's branch-cut stand-ins lies in a gap of the loops' damping
    ratios at every speed checked: the Pade dead time's pairs (sqrt(3)/2 = 0.866 alone, 0.866 to 0.875 in the
    loop) and the housing and controller modes below, the fit's nearly real pairs above 0.97, nothing within
    0.015 of the cut; so which side a pole falls on does not hang on rounding or on a small change of the loop."""
    from shfes_opt.numerics.poles import BRANCH_CUT_DAMPING, damping_ratios
    cl = request.getfixturevalue(which)
    for rpm in (0.0, 2500.0, 5000.0):
        zeta = damping_ratios(cl.linearize(rpm * RPM).poles())
        assert not np.any(np.abs(zeta - BRANCH_CUT_DAMPING) < 0.015), (rpm, np.sort(zeta[np.abs(zeta - 0.9) < 0.05]))
        assert np.sum((zeta > 0.85) & (zeta < 0.885)) >= 10     # the 5 channels' Pade pairs, moved by the loop


def test_siso_loses_the_nutation(cl_siso, model):
    """With the 2x tilt notch the unstable pole at 5000 rpm is the nutation: a forward tilt whirl near
    w Ip/It (164.8 Hz), which the notch at 2w (166.7 Hz) strips of phase (the paper's Sec. 5.2 failure)."""
    lin = cl_siso.linearize(W5000)
    lam, vec = np.linalg.eig(lin.A)
    k = np.argmax(lam.real - 1e3 * (lam.imag <= 0))          # the unstable one with Im > 0
    ratio = model.rotor.polar_inertia_kg_m2 / model.rotor.transverse_inertia_kg_m2
    assert lam[k].real > 1.0 and lam[k].imag == pytest.approx(ratio * W5000, rel=0.01)
    q = cl_siso.plant.layout["rotor_q"]
    tx, ty = vec[q][0, k], vec[q][1, k]
    r = cl_siso.plant.model.sensor.probe_radius_m              # tilt as rim displacement, to compare with x, y, z
    assert abs(tx) * r > 10 * np.abs(vec[q][2:, k]).max()
    assert abs(ty / tx + 1j) < 0.05                          # theta_y/theta_x = -j: forward (backward is +j)


def test_cross_feedback_sign_follows_the_gyroscopic_convention(plant, mimo, cl_mimo):
    """Mirror symmetry: spin -w with the cross terms negated is the reflection theta_y -> -theta_y of the loop
    at +w, so its poles are the same; flipping the cross terms alone (wrong sign for this convention) must
    destabilise at 5000 rpm."""
    flipped = dataclasses.replace(mimo, cross=CrossGains(p=-mimo.cross.p, d=-mimo.cross.d))
    cl_f = build_closed_loop(plant, flipped)
    p_ref = np.sort_complex(cl_mimo.linearize(W5000).poles())
    p_mirror = np.sort_complex(cl_f.linearize(-W5000).poles())
    np.testing.assert_allclose(p_mirror, p_ref, rtol=1e-6, atol=1e-6)
    assert _max_re(cl_f, W5000) > 0.1


def test_sensitivity_peak_matches_python_control(cl_mimo):
    """The refined peak against python-control's frequency response of the exported StateSpace."""
    res = analyze(cl_mimo, 5000.0)
    sys_ = cl_mimo.state_space(W5000)
    for k in (0, 4):                                   # tilt and axial (python-control solves densely: slow)
        p = res.sensitivity[k]
        sub = sys_[k, k]                               # d_in[k] -> e[k]
        w = p.w_peak_rad_per_s * np.linspace(0.995, 1.005, 401)
        mag = np.abs(control.frequency_response(sub, w).complex).ravel()
        assert p.peak_abs == pytest.approx(mag.max(), rel=1e-4)
        assert p.peak_abs >= mag.max() * (1 - 1e-5)           # the refinement finds the top, not a flank
        assert 1.0 < p.peak_abs < 5.0                 # Bode: a stable loop around an unstable plant peaks above 1


def test_harmonic_amplitudes_match_time_domain(cl_mimo):
    """Steady amplitude of the axial amplifier under 1x axial runout at 5000 rpm: phasor against lsim, both the
    dense solve and the modal sum that analyze (through speed_metrics) reports."""
    lin = cl_mimo.linearize(W5000)
    model = cl_mimo.plant.model
    amp = model.sensor.runout.axial_m[0]
    dense = harmonic_amplitudes(cl_mimo, lin)
    modal = analyze(cl_mimo, 5000.0).harmonic
    # time domain: only the 1x axial runout (z = amp sin(w t)); the axial loop settles within a second
    t = np.arange(0.0, 1.5, 2e-5)
    u = np.zeros((t.size, lin.B.shape[1]))
    u[:, lin.input_slice("runout").start + 4] = amp * np.sin(W5000 * t)
    c = np.vstack([lin.C["v_amp"], lin.C["i_coil"]])
    d = np.vstack([lin.D["v_amp"], lin.D["i_coil"]])
    _, y, _ = lsim((lin.A, lin.B, c, d), u, t)
    tail = t > 1.3
    v_peak = np.abs(y[tail, 4]).max()
    i_peak = np.abs(y[tail, 9]).max()
    for h in (dense, modal):
        assert v_peak == pytest.approx(h.by_source["v_amp"]["runout_1x"][4] * 1.0, rel=2e-3)
        assert i_peak == pytest.approx(h.by_source["i_coil"]["runout_1x"][4], rel=2e-3)


@pytest.mark.parametrize("rpm", [0.0, 2500.0, 5000.0])
def test_reported_harmonic_response_is_the_dense_one(cl_mimo, rpm):
    """analyze reports the harmonic response of speed_metrics' modal form (computed once): every source's
    amplitude of every output agrees with a dense solve per source to 1e-6 of that output's largest amplitude
    (measured: 2e-11 at 2500 and 5000 rpm, 9e-8 at standstill). The stator's motion is held to the rotor's
    scale: at standstill the runout is static, the static bearing force on the free rotor is zero, and so is the
    stator's motion (4e-17 m modal, 6e-21 m dense, against the rotor's 2e-5 m)."""
    from shfes_opt.system.closedloop import LIN_OUTPUTS
    res = analyze(cl_mimo, rpm)
    dense = harmonic_amplitudes(cl_mimo, cl_mimo.linearize(rpm * RPM))
    for name in LIN_OUTPUTS:
        scale = float(dense.amplitude["q_rotor" if name == "q_bearing" else name].max())
        np.testing.assert_allclose(res.harmonic.amplitude[name], dense.amplitude[name], rtol=0, atol=1e-6 * scale)
        for src, a in dense.by_source[name].items():
            np.testing.assert_allclose(res.harmonic.by_source[name][src], a, rtol=0, atol=1e-6 * scale)


def test_cli_closed_loop_json(capsys):
    assert analyze_main(["--speed", "5000", "--controller", str(TUNING / "baseline-siso.toml"), "--json"]) == 0
    siso = json.loads(capsys.readouterr().out)
    assert siso["unstable_count"] >= 1 and siso["max_real_part"] > 0
    assert siso["amplifier_voltage_amplitude_v"] is None and siso["steady_state"].startswith("none")
    assert analyze_main(["--speed", "5000", "--controller", str(TUNING / "baseline-mimo.toml"), "--json"]) == 0
    mimo = json.loads(capsys.readouterr().out)
    assert mimo["unstable_count"] == 0
    for key in ("speed_rpm", "poles", "min_damping_ratio", "max_real_part", "sensitivity_peak",
                "amplifier_voltage_amplitude_v", "amplifier_current_amplitude_a"):
        assert key in mimo
    assert set(mimo["sensitivity_peak"]["theta_x"]) >= {"abs", "db", "zone"}
    assert mimo["sensitivity_peak"]["z"]["db"] == pytest.approx(20 * np.log10(mimo["sensitivity_peak"]["z"]["abs"]))
    for f in ("baseline-siso", "baseline-mimo"):
        assert analyze_main(["--speed", "0", "--controller", str(TUNING / f"{f}.toml"), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["unstable_count"] == 0


def test_cli_bad_controller_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((TUNING / "baseline-mimo.toml").read_text().replace("p = { value = 1.0e4", "p = { value = -1.0e4"))
    assert analyze_main(["--speed", "0", "--controller", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "gains.axial.p" in err and "-10000" in err


def _static(d) -> control.StateSpace:
    d = np.atleast_2d(np.asarray(d, dtype=float))
    return control.ss(np.zeros((0, 0)), np.zeros((0, d.shape[1])), np.zeros((d.shape[0], 0)), d)


def _stage_tf(st, omega: float) -> control.TransferFunction:
    """One filter stage from its closed form (Eqs. 24-26 and the blocks' docstrings), not from its ``ode``."""
    two_pi = 2.0 * np.pi
    kind = type(st).__name__
    if kind == "Lead":                   # (alpha T s + 1)/(T s + 1), alpha = (1 + sin phi)/(1 - sin phi)
        sin = np.sin(np.radians(st.max_phase_deg))
        alpha = (1 + sin) / (1 - sin)
        t = 1.0 / (two_pi * st.center_hz * np.sqrt(alpha))
        return control.tf([alpha * t, 1.0], [t, 1.0])
    if kind == "Lag":                    # (s + z)/(s + p)
        return control.tf([1.0, two_pi * st.zero_hz], [1.0, two_pi * st.pole_hz])
    if kind == "Notch":                  # 1 - depth + depth (s^2 + w^2)/(s^2 + 2 zeta beta w s + (beta w)^2)
        w = two_pi * st.frequency_hz
        if st.harmonic:
            w = max(st.harmonic * abs(omega), w)
        den = np.array([1.0, 2.0 * st.zeta * st.beta * w, (st.beta * w) ** 2])
        return control.tf((1.0 - st.depth) * den + st.depth * np.array([1.0, 0.0, w**2]), den)
    if kind == "Lowpass":                # w^2/(s^2 + 2 zeta w s + w^2)
        w = two_pi * st.frequency_hz
        return control.tf([w**2], [1.0, 2.0 * st.zeta * w, w**2])
    raise NotImplementedError(kind)


def _eq21_controller(ctrl, sensor_gains, omega: float) -> control.StateSpace:
    """Eq. (21) as a python-control interconnection, sensor volts u -> amplifier commands v [V]:
    ``v = Pade(T) [P D] [I; tau s/(s + tau)] (stages per axis) diag(1/G_sn) u``, with P, D of Eqs. (22)-(23) and
    T the computation delay plus half a sample (the second-order Pade approximant of the dead time)."""
    groups = ("tilt", "tilt", "radial", "radial", "axial")                 # [theta_x, theta_y, x, y, z]
    p = np.diag([ctrl.gains[g].p for g in groups])
    d = np.diag([ctrl.gains[g].d for g in groups])
    p[0, 1], p[1, 0] = ctrl.cross.p, -ctrl.cross.p                         # tilt P block [[P, Pc], [-Pc, P]]
    d[0, 1], d[1, 0] = -ctrl.cross.d, ctrl.cross.d                         # tilt D block [[D, -Dc], [Dc, D]]
    chains = []
    for g in groups:
        chain = _static(1.0)
        for st in ctrl.stages[g]:                                          # in file order
            chain = control.ss(_stage_tf(st, omega)) * chain
        chains.append(chain)
    tau = 2.0 * np.pi * ctrl.derivative.cutoff_hz
    derivative = control.append(*[control.ss(control.tf([tau, 0.0], [1.0, tau]))] * 5)
    t = ctrl.digital.computation_delay_s + 0.5 / ctrl.digital.sample_rate_hz
    pade = control.ss(control.tf([t**2 / 12, -t / 2, 1.0], [t**2 / 12, t / 2, 1.0]))
    eye = np.eye(5)
    pd_law = _static(np.hstack([p, d])) * control.append(_static(eye), derivative) * _static(np.vstack([eye, eye]))
    return control.append(*[pade] * 5) * pd_law * control.append(*chains) * _static(np.diag(1.0 / sensor_gains))


def _reference_poles(cl, rpm: float) -> np.ndarray:
    """Closed-loop poles from the plant's own linearisation fed back through :func:`_eq21_controller`."""
    lin = cl.plant.linearize(rpm * RPM)
    plant = control.ss(lin.A, lin.B_v, lin.C_u, np.zeros((5, 5)))      # v_cmd -> u_sensor, no feedthrough
    ctrl = _eq21_controller(cl.controller, cl.plant.model.sensor.gains(), rpm * RPM)
    loop = control.feedback(plant, ctrl, sign=+1)                        # Eq. (21): v = K (u - u_T), no minus
    assert loop.nstates == cl.n
    return np.linalg.eigvals(loop.A)


def test_sweep_matches_an_independent_closed_loop_and_writes_a_reproducible_folder(cl_mimo, tmp_path):
    """The sweep's eigenvalues against a loop closed outside :func:`build_closed_loop`: the plant's own
    linearisation (``Plant.linearize``) and the controller of Eq. (21) built with python-control from the stages'
    transfer functions, joined by ``control.feedback`` with the sign of Eq. (21). It guards the closed-loop
    assembly and its linearisation: the feedback sign, the sensor scaling T_u2v, the axis order and cross terms,
    the loop's dead time and the controller blocks' state-space realisations (a wrong sign or delay moves the
    poles by orders of magnitude more than the tolerance). Every eigenvalue is matched one to one, then the
    quantities the sweep reports, the rightmost real part and the least damping ratio below 1 kHz, are compared."""
    from scipy.optimize import linear_sum_assignment

    from shfes_opt.analysis.metrics import campbell
    from shfes_opt.control.controller import load_controller
    from shfes_opt.numerics.poles import damping_ratios
    from shfes_opt.workflows.analyze import sweep as sweep_loop
    # Both sides are exact linearisations of the same loop in different state coordinates, so they differ only
    # by eigenvalue rounding: measured at most 2.1e-10 relative to |lambda| here (0, 2500, 5000 rpm; worst at
    # the 40-90 rad/s modes), where the reference's companion-form blocks make ||A|| ~ 7e14 against ~ 2e11 for
    # the CasADi loop. RTOL allows 10x that. A relative eigenvalue error delta moves zeta = -Re/|lambda| by at
    # most 2 delta, hence the damping tolerance.
    rtol = 2e-9
    speeds = np.array([0.0, 2500.0, 5000.0])
    camp = campbell(cl_mimo, speeds)
    for k, rpm in enumerate(speeds):
        ref, got = _reference_poles(cl_mimo, rpm), camp.eigenvalues[k]
        assert got.shape == ref.shape
        i, j = linear_sum_assignment(np.abs(ref[:, None] - got[None, :]))
        rel = np.abs(got[j] - ref[i]) / np.abs(ref[i])
        worst = int(np.argmax(rel))
        assert rel[worst] <= rtol, f"{rpm:g} rpm: eigenvalue {ref[i][worst]:.6g} off by {rel[worst]:.2e} (relative)"
        r_ref, r_got = ref[np.argmax(ref.real)], got[np.argmax(got.real)]
        assert abs(r_got.real - r_ref.real) <= rtol * abs(r_ref)
        low_ref, low_got = np.abs(ref) < 2 * np.pi * 1000, np.abs(got) < 2 * np.pi * 1000
        assert abs(damping_ratios(got[low_got]).min() - damping_ratios(ref[low_ref]).min()) <= 2 * rtol
    result = sweep_loop(cl_mimo.controller, speeds, model=cl_mimo.plant.model, plant=cl_mimo.plant)
    result.save(tmp_path)
    summary = result.summary()
    names = {p.name for p in tmp_path.iterdir()}
    assert {"campbell.csv", "campbell.json", "campbell.png", "damping.png", "per_speed.csv", "summary.json",
            "model.resolved.json", "controller.toml"} <= names
    assert not any(n.endswith(".tmp") for n in names)                    # atomic writes leave no debris
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert summary["worst_max_real_part"] < 0 and summary["unstable_speeds_rpm"] == []
    resolved = json.loads((tmp_path / "model.resolved.json").read_text())
    assert resolved["sha256"] == cl_mimo.plant.model.sha256 and resolved["rotor"]["mass_kg"] == 5443.0
    again = load_controller(tmp_path / "controller.toml")                 # the controller as used, re-loadable
    np.testing.assert_array_equal(again.pack(), cl_mimo.controller.pack())
    assert again.parameter_names() == cl_mimo.controller.parameter_names()


def test_text_report_of_an_unstable_loop_says_n_a(capsys):
    """The paper's SISO case at 2500 rpm is unstable (the nutation, from 2249 rpm): the text report exits 0 with
    its verdict and n/a where no finite sensitivity peak or steady amplitude exists (JSON has null there)."""
    from pathlib import Path

    from shfes_opt.cli.analyze import main as analyze_main
    siso = Path(__file__).resolve().parent.parent / "tuning" / "baseline-siso.toml"
    assert analyze_main(["--controller", str(siso), "--speed", "2500"]) == 0
    out = capsys.readouterr().out
    assert " 2 unstable" in out.splitlines()[1]                 # the forward nutation pair
    rows = [ln for ln in out.splitlines() if ln.startswith(("theta_x", "z "))]
    # peak, dB, at Hz, GM+, PM and both amplitudes n/a (GM- may say none); no zone
    assert len(rows) == 2 and all(r.split()[1:3] == ["n/a"] * 2 and r.split()[3] == "-"
                                  and r.split()[-4:] == ["n/a"] * 4 for r in rows), rows
    assert analyze_main(["--controller", str(siso), "--speed", "2500", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert all(v["abs"] is None and v["zone"] is None for v in j["sensitivity_peak"].values())
    assert all(v is None for v in j["margins"].values())


@pytest.mark.parametrize("housing", ["flexible", "full"])
def test_near1_housing_verdicts_hold_on_the_full_housing(mimo, housing):
    """README's near-1 study: on models/shfes-100kwh-near1.toml the MIMO reference loses an axisymmetric housing
    mode near 265 Hz (+2.34 1/s), and the start with two structural notches (tuning/full-speed-near1-start.toml)
    holds it at 5000 rpm; both with the reduced and with the full 144-DOF housing."""
    from shfes_opt.control.controller import load_controller
    from shfes_opt.inputs.data import DEFAULT_MODEL
    from shfes_opt.inputs.model import load_model
    from shfes_opt.system.plant import build_plant
    plant = build_plant(load_model(DEFAULT_MODEL.parent / "shfes-100kwh-near1.toml").with_options(housing=housing))
    lam = np.linalg.eigvals(build_closed_loop(plant, mimo).linearize(0.0).A)
    top = lam[np.argmax(lam.real)]
    assert top.real > 2.0 and abs(abs(top.imag) / (2 * np.pi) - 265.0) < 2.0, top
    notched = build_closed_loop(plant, load_controller(TUNING / "full-speed-near1-start.toml"))
    lam = np.linalg.eigvals(notched.linearize(W5000).A)
    assert lam.real.max() < -0.1                    # the fitted model's slowest eddy pole (-0.53 1/s) is rightmost
