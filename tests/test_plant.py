"""The assembled plant: CasADi linearisation against finite differences, component poles against closed forms,
saturation, the reduced housing against the full 144-DOF one, and the parts' kinetic energies against x^H M x."""

from __future__ import annotations

import numpy as np
import pytest

from shfes_opt.system.plant import build_plant
from shfes_opt.units import RPM


def _f(plant, x, v=None, r=None, fi=None, w=0.0):
    z = np.zeros(5)
    out = plant.function(x=x, v_cmd=z if v is None else v, runout=z if r is None else r,
                         f_imbalance=z if fi is None else fi, omega=w)
    return {k: np.array(val, dtype=float).ravel() for k, val in out.items()}


def test_axis_groups_follow_table_2(model, plant):
    """The one list of groups, in Table 2's order, and the per-axis coefficients it maps to the axes
    [theta_x, theta_y, x, y, z]: Table 2's K_p and K_i (tilt, tilt, radial, radial, axial)."""
    from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS
    assert GROUPS == ("tilt", "radial", "axial") and set(AXIS_GROUPS) == set(GROUPS)
    assert tuple(plant.eddy_fits) == GROUPS
    np.testing.assert_array_equal(model.bearing.kp(), [-2.737e6, -2.737e6, -1.858e6, -1.858e6, -2.599e7])
    np.testing.assert_array_equal(model.bearing.ki(), [546.0, 546.0, 320.0, 320.0, 3714.0])


def test_linearisation_matches_central_differences(plant):
    """A, B of CasADi's Jacobians against central differences of the nonlinear function (unsaturated)."""
    w = 5000 * RPM
    lin = plant.linearize(w)
    n = plant.layout.n
    h = 1e-6                                                    # small states: far from any limit
    # Unsaturated, the plant is linear in x, so the differences carry only rounding: every column, each entry to
    # 1e-7 of itself; the floor (about 5 ulp of the largest entry, 4.6e8) only admits entries that are rounding
    # themselves (~1e-11, from the housing's matrix products).
    atol = 1e-15 * np.abs(lin.A).max()
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        fd = (_f(plant, e, w=w)["xdot"] - _f(plant, -e, w=w)["xdot"]) / (2 * h)
        np.testing.assert_allclose(fd, lin.A[:, j], rtol=1e-7, atol=atol, err_msg=f"column {j}")
    for j in range(5):
        e = np.zeros(5)
        e[j] = 1e-3
        fd = (_f(plant, np.zeros(n), v=e, w=w)["xdot"] - _f(plant, np.zeros(n), v=-e, w=w)["xdot"]) / 2e-3
        np.testing.assert_allclose(fd, lin.B_v[:, j], rtol=1e-7, atol=1e-9 * np.abs(lin.B_v).max())
        fd = (_f(plant, np.zeros(n), r=e * 1e-3, w=w)["u_sensor"]
              - _f(plant, np.zeros(n), r=-e * 1e-3, w=w)["u_sensor"]) / 2e-6
        np.testing.assert_allclose(fd, lin.D_ur[:, j], rtol=1e-7, atol=1e-9 * np.abs(lin.D_ur).max())


def test_amplifier_and_sensor_poles(model, rigid_plant):
    """The coil loop's pole is -(K_PA + R)/L per channel (Eq. 16) and the sensor's -2 pi 10 kHz (Eq. 19)."""
    poles = rigid_plant.linearize(0.0).poles()
    for ch in model.amplifier.channels():
        p = -(ch.gain_v_per_a + ch.resistance_ohm) / ch.inductance_h
        assert np.min(np.abs(poles - p)) < 1e-6 * abs(p)
    p = -2 * np.pi * model.sensor.bandwidth_hz
    assert np.sum(np.abs(poles - p) < 1e-6 * abs(p)) == 5


def test_amplifier_static_gain_and_saturation(model, rigid_plant):
    """Steady current K_PA G_PA v/(K_PA + R) (Eq. 16) inside the limits; demand and voltage clip at the limits."""
    lay = rigid_plant.layout
    ch = model.amplifier.channels()
    v = np.array([0.1, -0.2, 0.3, -0.1, 0.05])
    x = np.zeros(lay.n)
    i_ss = np.array([c.static_gain_a_per_v for c in ch]) * v
    x[lay["coil_current"]] = i_ss
    out = _f(rigid_plant, x, v=v)
    np.testing.assert_allclose(out["xdot"][lay["coil_current"]], 0, atol=1e-9)
    np.testing.assert_allclose(out["v_amp"], [c.resistance_ohm for c in ch] * i_ss, rtol=1e-12)
    # a huge command: demand clipped to the current limit, voltage to the voltage limit
    big = np.full(5, 1e3)
    out = _f(rigid_plant, np.zeros(lay.n), v=big)
    np.testing.assert_allclose(out["v_amp"], [c.voltage_limit_v for c in ch])
    x[lay["coil_current"]] = [c.current_limit_a for c in ch]
    out = _f(rigid_plant, x, v=big)        # demand == limit == current: the error is zero
    np.testing.assert_allclose(out["v_amp"], 0, atol=1e-9)


def test_sensor_reads_relative_motion_with_runout(model, rigid_plant):
    """Ideal-sensor output G_sn (q_s - q_f + q_r), Eq. (19), with the tilt gain G_sn r_probe."""
    p = build_plant(model.with_options(housing="rigid", sensor="ideal"))
    lay = p.layout
    x = np.zeros(lay.n)
    q = np.array([1e-5, -2e-5, 3e-5, -4e-5, 5e-5])
    r = np.array([2e-6, 1e-6, -1e-6, 4e-6, 1e-6])
    x[lay["rotor_q"]] = q
    out = _f(p, x, r=r)
    g = model.sensor.sensitivity_v_per_m
    gains = np.array([g * model.sensor.probe_radius_m] * 2 + [g] * 3)
    np.testing.assert_allclose(out["u_sensor"], gains * (-q + r), rtol=1e-12)


def test_bearing_force_is_destabilising_and_reacts_on_stator(model, plant):
    """A rotor displacement toward the stator raises the force pulling it further (Kp < 0 in Eq. 5)."""
    lay = plant.layout
    x = np.zeros(lay.n)
    x[lay["rotor_q"]] = [0, 0, 0, 0, 1e-5]
    out = _f(plant, x)
    assert out["f_bearing"][4] == pytest.approx(-model.bearing.kp_axial_n_per_m * 1e-5, rel=1e-12)
    assert out["f_bearing"][4] > 0


@pytest.fixture(scope="module")
def full(model):
    """The plant with all 144 housing DOF (a build takes ~8 s: once for this module)."""
    return build_plant(model.with_options(housing="full"))


def test_reduced_and_full_housing_agree_below_1khz(plant, full):
    """Poles of the coupled open-loop plant below 1 kHz: reduced (modal + static correction) against 144 DOF."""
    assert full.layout.sizes()["housing_q"] == 144
    assert plant.layout.sizes()["housing_q"] < 144
    for w in (0.0, 5000 * RPM):
        pr = plant.linearize(w).poles()
        pf = full.linearize(w).poles()
        sel = np.abs(pf) < 2 * np.pi * 1000
        assert sel.sum() >= 20
        for p in pf[sel]:
            err = np.min(np.abs(pr - p))
            assert err <= 1e-3 * max(abs(p), 1.0), (w, p, err)


def test_open_loop_cli_json_reports_calibrated_housing_and_eddy_fit(capsys):
    """Issue 2's acceptance: Table 4's 96.7 / 192 Hz within 3 %, the 60 Hz eddy datum within 0.02 and 1 deg."""
    import json

    from shfes_opt.cli.analyze import main
    assert main(["--open-loop", "--speed", "5000", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["speed_rpm"] == 5000.0 and out["n_states"] == len(out["poles"])
    assert out["housing_modes_hz"]["axial"] == pytest.approx(96.7, rel=0.03)
    assert out["housing_modes_hz"]["moment"] == pytest.approx(192.0, rel=0.03)
    assert len(out["housing_modes_hz"]["all"]) == 144
    e = out["eddy_fit"]
    assert e["f_hz"] == 60.0 and abs(e["magnitude"] - 0.6) < 0.02 and abs(e["phase_deg"] + 30.0) < 1.0
    # the order the file's bounds choose: the fit meets them (checked on a dense grid in test_eddy.py)
    assert e["order"] == 10 and e["max_phase_error_deg"] <= e["bound_max_phase_error_deg"] and e["meets_bounds"]
    assert len(out["model"]["sha256"]) == 64 and out["model"]["path"].endswith("shfes-100kwh.toml")
    assert main(["--open-loop", "--speed", "0", "--json", "--housing", "rigid"]) == 0
    rigid = json.loads(capsys.readouterr().out)
    unstable = sorted(p[0] for p in rigid["poles"] if p[0] > 1e-9)
    assert unstable == pytest.approx([18.4758, 18.4758, 41.8788, 41.8788, 69.1009], rel=1e-4)


def test_dae_integrates_like_the_linearisation_at_small_amplitude(model):
    """CasADi's cvodes on the nonlinear plant DAE against the exact linear solution expm(A t) x0 (rigid housing,
    5000 rpm, a 1 um / 1 urad initial offset, no input): far inside every limit the two must agree."""
    import casadi as ca
    from scipy.linalg import expm
    p = build_plant(model.with_options(housing="rigid"))
    dae = p.dae()
    t_end = 0.02
    f = ca.integrator("f", "cvodes", dae, 0.0, t_end, {"abstol": 1e-14, "reltol": 1e-10})
    x0 = np.zeros(p.layout.n)
    x0[p.layout["rotor_q"]] = [1e-6, -1e-6, 1e-6, 2e-6, -1e-6]
    par = np.zeros(16)
    par[15] = 5000 * RPM
    x_nl = np.array(f(x0=x0, p=par)["xf"]).ravel()
    x_lin = expm(p.linearize(5000 * RPM).A * t_end) @ x0
    q = p.layout["rotor_q"]
    assert np.abs(x_lin[q]).max() > 2e-6                          # the unstable plant has moved (not trivial)
    np.testing.assert_allclose(x_nl, x_lin, rtol=1e-6, atol=1e-9 * np.abs(x_lin).max())


def test_dae_saturated_coil_current_follows_the_voltage_limit(model):
    """A full-scale command on the axial coil: the voltage clips at V_lim, so i(t) = V_lim/R (1 - exp(-R t/L))
    until the demand clip (current_limit_a) takes over - a closed form for the nonlinear (saturated) model."""
    import casadi as ca
    p = build_plant(model.with_options(housing="rigid"))
    ch = model.amplifier.axial
    t_end = 2e-3                                                   # i stays far below the 20 A limit
    f = ca.integrator("f", "cvodes", p.dae(), 0.0, t_end, {"abstol": 1e-12, "reltol": 1e-10})
    par = np.zeros(16)
    par[4] = 10.0                                                  # v_cmd z: +10 V -> 20 A demand (clipped)
    x = np.array(f(x0=np.zeros(p.layout.n), p=par)["xf"]).ravel()
    i_z = x[p.layout["coil_current"]][4]
    expected = ch.voltage_limit_v / ch.resistance_ohm * (1 - np.exp(-ch.resistance_ohm * t_end / ch.inductance_h))
    assert expected == pytest.approx(2.0, rel=0.01)                # 300 V into 0.3 H for 2 ms
    assert i_z == pytest.approx(expected, rel=1e-6)
    assert ch.gain_v_per_a * (ch.current_limit_a - i_z) > ch.voltage_limit_v   # the voltage clip was active


@pytest.mark.parametrize("option", ["full", "flexible"])
def test_stator_acceleration_solves_eq_7(model, plant, option):
    """q_h'' of Eq. (7) against a direct solve of M q'' = -(C q' + K q + T^T f_em) in the option's coordinates."""
    import casadi as ca

    from shfes_opt.components.stator import stator_coordinates
    hm = plant.housing_model
    st = stator_coordinates(hm, option, model.housing_reduction_cutoff_hz)
    if option == "full":
        m, c, k, t = hm.M, hm.C, hm.K, hm.bearing_map
    else:
        red = st.reduced
        m, c, k, t = red.M_r, red.C_r, red.K_r, red.bearing_map_r
    rng = np.random.default_rng(1)
    q, v, f = rng.normal(size=st.n) * 1e-6, rng.normal(size=st.n) * 1e-4, rng.normal(size=5) * 1e3
    got = np.array(ca.evalf(st.acceleration(ca.DM(q), ca.DM(v), ca.DM(f)))).ravel()
    ref = np.linalg.solve(m, -(c @ v + k @ q + t.T @ f))
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def _dense_modes(cl, rpm):
    """Closed-loop poles, their eigenvectors (dense, independent of the modal form) and the linearisation."""
    lin = cl.linearize(rpm * RPM)
    lam, vec = np.linalg.eig(lin.A)
    return lin, lam, vec


def test_rotor_energy_share_weighs_the_housing_by_its_mass_matrix(full, plant, mimo):
    """The rotor's share of a closed-loop mode's kinetic energy, as the tuner's rigid-body floor
    (goals.CaseEval.rotor_share) and the check's mode names (symmetry.describe_mode) take it, against
    x^H M x with M = diag(It, It, m, m, m) (Eq. 14) and the housing FE's own mass matrix, on dense eigenvectors
    (5000 rpm, poles well apart from their neighbours, so that each eigenvector is unique). On the full 144-DOF
    housing the physical DOF are not mass-normalised: weighing them by 1 (the rule the tuner had) puts up to
    0.74 of the energy in the wrong part and calls housing modes (e.g. the 96 Hz axial one) rotor modes. On the
    reduced housing (the default) the coordinates are mass-normalised modes and the two rules agree."""
    from scipy.linalg import block_diag

    from shfes_opt.analysis.metrics import modal_form_of
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.system.symmetry import describe_mode
    from shfes_opt.tuning.goals import CaseEval

    for p in (full, plant):
        cl = build_closed_loop(p, mimo)
        lin, lam, vec = _dense_modes(cl, 5000.0)
        lay = p.layout
        rows = np.r_[np.arange(lay["rotor_q"].start, lay["rotor_q"].stop),
                     np.arange(lay["housing_q"].start, lay["housing_q"].stop)]
        h_mass = p.housing_model.M if p is full else p.housing_reduced.M_r
        m = block_diag(p.model.rotor.mass_matrix(), h_mass)
        q = vec[rows]
        energy = np.real(np.einsum("ik,ij,jk->k", q.conj(), m, q))
        e_rotor = np.real(np.einsum("ik,ij,jk->k", q[:5].conj(), m[:5, :5], q[:5]))
        ref = e_rotor / energy
        unit = e_rotor / (e_rotor + np.sum(np.abs(q[5:]) ** 2, axis=0))       # housing DOF weighed by 1

        form = modal_form_of(cl, lin)
        ev = CaseEval("5000", 5000.0, cl, lin, form, {}, 0)
        got_lam, got = ev.pole_values(), ev.rotor_share()
        gap = np.sort(np.abs(lam[None, :] - lam[:, None]), axis=1)[:, 1]
        checked, wrong = 0, []
        for z, share in zip(got_lam, got):
            k = int(np.argmin(np.abs(lam - z)))
            if gap[k] < 1e-6 * abs(z):
                continue
            checked += 1
            assert share == pytest.approx(ref[k], abs=1e-9), z
            if abs(z) < 2 * np.pi * 1000 and (unit[k] > 0.5) != (ref[k] > 0.5):
                wrong.append(z)
            if abs(z) < 2 * np.pi * 1000 and abs(z.imag) > 1e-9 * abs(z):
                parts = {"tilt": m[0, 0] * np.sum(np.abs(q[:2, k]) ** 2), "radial": m[2, 2] *
                         np.sum(np.abs(q[2:4, k]) ** 2), "axial": m[4, 4] * np.abs(q[4, k]) ** 2,
                         "housing": energy[k] - e_rotor[k]}
                assert describe_mode(cl, form, z)[0].split()[0] == max(parts, key=parts.get), z
        assert checked > 100
        if p is full:
            assert np.max(np.abs(unit - ref)) > 0.5 and len(wrong) >= 5     # the old rule misjudges modes
        else:
            np.testing.assert_allclose(p.housing_reduced.M_r, np.eye(h_mass.shape[0]), rtol=0, atol=1e-12)
            np.testing.assert_allclose(unit, ref, rtol=1e-12, atol=1e-15)
            assert not wrong
