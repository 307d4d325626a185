"""The tilt cross terms' own path (issue 18, item 1): ``[cross]`` in a controller file.

References: the closed forms of the path's transfer (its stages times tau_c s/(s + tau_c)) and of the
controller's tilt cross entries (-P_c G + D_c G tau_c s/(s + tau_c), times the Pade dead time); scipy's bilinear
transform for the sampled path; an own path that copies the direct path's stages and cut-off is Eq. (21) (the
same closed-loop poles); central differences for the loop's derivatives in the path's variables; and the
gyroscopic cancellation in closed form (the ideal case: rigid housing, ideal amplifiers and sensors, no eddy lag,
an ideal PD law; with D_c = Ip omega / (Ki k_a) and no P_c the tilt poles at 5000 rpm are those at standstill).
"""

from __future__ import annotations

import dataclasses
import re

import casadi as ca
import numpy as np
import pytest
from scipy import signal

from shfes_opt.control.blocks import CrossGains, CrossPath, DerivativeFilter, Lag, Lead, PDGains, pd_matrices
from shfes_opt.control.controller import load_controller, sensor_scaling
from shfes_opt.inputs.data import named_file
from shfes_opt.inputs.params import InputError
from shfes_opt.sim.discrete import build_discrete
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.derivatives import LoopDerivatives
from shfes_opt.tuning.spec import provenance_key
from shfes_opt.units import RPM

TUNED = "results/tune-5000/controller.toml"
CROSS = '''
[cross]
cutoff_hz = { value = 250.0, source = "assumed: test" }

[[cross.stages]]
type = "lead"
max_phase_deg = { value = 30.0, source = "assumed: test" }
center_hz = { value = 164.0, source = "assumed: test" }

[[cross.stages]]
type = "lag"
zero_hz = { value = 20.0, source = "assumed: test" }
pole_hz = { value = 5.0, source = "assumed: test" }
'''


def _study():
    """examples/cross_feedback_study.py as a module."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "examples" / "cross_feedback_study.py"
    spec = importlib.util.spec_from_file_location("cross_feedback_study", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _with_cross(tmp_path, text=CROSS, name="cross.toml"):
    path = tmp_path / name
    path.write_text(named_file(TUNED).read_text() + text)
    return load_controller(path)


def test_a_file_without_the_table_has_no_own_path_and_the_table_loads(tmp_path):
    assert load_controller(named_file(TUNED)).cross_path is None
    c = _with_cross(tmp_path)
    assert c.cross_path == CrossPath(DerivativeFilter(250.0), (Lead(30.0, 164.0), Lag(20.0, 5.0)))
    names = c.parameter_names()
    assert names[-5:] == ["cross.derivative.cutoff_hz", "cross.stage0.lead.max_phase_deg",
                          "cross.stage0.lead.center_hz", "cross.stage1.lag.zero_hz", "cross.stage1.lag.pole_hz"]
    assert [provenance_key(n) for n in names[-5:]] == ["cross.cutoff_hz", "cross.stages[0].max_phase_deg",
                                                       "cross.stages[0].center_hz", "cross.stages[1].zero_hz",
                                                       "cross.stages[1].pole_hz"]
    # the tilt axes carry the path's 3 states, the others none
    base = load_controller(named_file(TUNED))
    assert c.channel_states("tilt") == base.channel_states("tilt") + 3
    assert [c.channel_states(g) for g in ("radial", "axial")] == [base.channel_states(g) for g in ("radial", "axial")]
    # pack and unpack are inverse, and the saved text loads to the same controller
    np.testing.assert_array_equal(c.unpack(c.pack()).pack(), c.pack())
    again = tmp_path / "again.toml"
    again.write_text(c.save_toml())
    d = load_controller(again)
    assert d.cross_path == c.cross_path and np.array_equal(d.pack(), c.pack())


def test_the_path_transfer_is_its_stages_times_its_derivative_filter():
    cp = CrossPath(DerivativeFilter(250.0), (Lead(30.0, 164.0), Lag(20.0, 5.0)))
    s = 2j * np.pi * np.array([0.3, 10.0, 164.0, 700.0])
    alpha = (1 + np.sin(np.pi / 6)) / (1 - np.sin(np.pi / 6))
    t = 1 / (2 * np.pi * 164.0 * np.sqrt(alpha))
    g = (alpha * t * s + 1) / (t * s + 1) * (s + 2 * np.pi * 20.0) / (s + 2 * np.pi * 5.0)
    tau = 2 * np.pi * 250.0
    y, d = cp.transfer(s)
    np.testing.assert_allclose(y, g, rtol=1e-13)
    np.testing.assert_allclose(d, g * tau * s / (s + tau), rtol=1e-13)


def _controller_response(ctrl, s, omega=0.0):
    """The controller's linear response from e to v (5 x 5 per s), from its ODE's Jacobians."""
    xc, e = ca.SX.sym("xc", ctrl.n_states), ca.SX.sym("e", 5)
    dx, v = ctrl.ode(xc, e, omega)
    f = ca.Function("lin", [xc, e], [ca.jacobian(dx, xc), ca.jacobian(dx, e), ca.jacobian(v, xc),
                                     ca.jacobian(v, e)])
    a, b, c, d = (np.array(m, float) for m in f(np.zeros(ctrl.n_states), np.zeros(5)))
    eye = np.eye(a.shape[0])
    return np.array([c @ np.linalg.solve(sk * eye - a, b) + d for sk in s])


def test_the_controllers_cross_entries_are_the_paths_closed_form(tmp_path):
    c = _with_cross(tmp_path)
    s = 2j * np.pi * np.array([1.0, 40.0, 164.0, 400.0])
    k = _controller_response(c, s)
    y, d = c.cross_path.transfer(s)
    num, den = c.digital.tf()
    pade = np.polyval(num, s) / np.polyval(den, s)
    pc, dc = c.cross.p, c.cross.d
    np.testing.assert_allclose(k[:, 1, 0], (-pc * y + dc * d) * pade, rtol=1e-9)
    np.testing.assert_allclose(k[:, 0, 1], (pc * y - dc * d) * pade, rtol=1e-9)
    # the direct tilt entry is the direct law alone: P G_t + D G_t tau s/(s + tau) with the tilt stages G_t
    base = load_controller(named_file(TUNED))
    no_cross = dataclasses.replace(base, cross=CrossGains(0.0, 0.0))
    np.testing.assert_allclose(k[:, 0, 0], _controller_response(no_cross, s)[:, 0, 0], rtol=1e-9)
    assert np.all(k[:, 2:, :2] == 0) and np.all(k[:, :2, 2:] == 0)


def test_the_sampled_path_is_the_bilinear_transform_of_its_closed_form(tmp_path):
    """Lead, lag and derivative filter: plain Tustin (c = 2 fs), so scipy.signal.bilinear of the closed forms."""
    c = _with_cross(tmp_path)
    dc = build_discrete(c)
    fs = c.digital.sample_rate_hz
    f_hz = np.array([1.0, 40.0, 164.0, 400.0, 2000.0])
    z = np.exp(2j * np.pi * f_hz / fs)
    h = dc.frequency_response(f_hz, 0.0)

    def dz(num, den):
        b, a = signal.bilinear(num, den, fs)              # coefficients in z, highest power first
        return np.polyval(b, z) / np.polyval(a, z)

    g = np.ones_like(z)
    for st in c.cross_path.stages:
        g = g * dz(*st.tf())
    deriv = g * dz(*c.cross_path.derivative.tf())
    delay = z ** (-dc.delay)
    np.testing.assert_allclose(h[:, 1, 0], (-c.cross.p * g + c.cross.d * deriv) * delay, rtol=1e-9)
    np.testing.assert_allclose(h[:, 0, 1], (c.cross.p * g - c.cross.d * deriv) * delay, rtol=1e-9)


def _copying_path(base):
    return dataclasses.replace(base, cross_path=CrossPath(base.derivative, base.stages["tilt"]))


def test_an_own_path_that_copies_the_direct_one_is_equation_21(model):
    """Cross terms on a path with the tilt stages and the direct cut-off: the same loop as the paper's, whose
    cross terms act on the direct path's output (poles equal; the state has the copy's extra states, whose
    poles are the stages' and the filter's, each doubled and each unobservable from the output)."""
    base = load_controller(named_file(TUNED))
    plant = build_plant(model)
    ref = build_closed_loop(plant, base).linearize(5000 * RPM)
    own = build_closed_loop(plant, _copying_path(base)).linearize(5000 * RPM)
    # the transfers from a sensor injection to the coil voltages agree
    s = 2j * np.pi * np.array([0.5, 30.0, 164.0, 410.0])

    def tf(lin):
        b = lin.B[:, lin.input_slice("d_in")]
        c = lin.C["v_amp"]
        eye = np.eye(lin.A.shape[0])
        return np.array([c @ np.linalg.solve(sk * eye - lin.A, b) for sk in s])
    g_ref, g_own = tf(ref), tf(own)
    np.testing.assert_allclose(g_own, g_ref, rtol=1e-7, atol=1e-9 * np.abs(g_ref).max())


def test_the_loop_derivatives_in_the_paths_variables_equal_central_differences(tmp_path, model):
    c = _with_cross(tmp_path)
    cl = build_closed_loop(build_plant(model), c)
    th = c.pack()
    names = c.parameter_names()
    omega = 5000 * RPM
    d = LoopDerivatives(cl)(omega, th)["A"]
    for name in ("cross.derivative.cutoff_hz", "cross.stage0.lead.center_hz", "cross.stage1.lag.zero_hz"):
        j = names.index(name)
        h = 1e-6 * th[j]
        tp, tm = th.copy(), th.copy()
        tp[j] += h
        tm[j] -= h
        fd = (cl.linearize(omega, tp).A - cl.linearize(omega, tm).A) / (2 * h)
        exact = np.zeros(fd.shape)
        sel = d.par == j
        np.add.at(exact, (d.rows[sel], d.cols[sel]), d.values[sel])
        assert np.abs(exact).max() > 0 and np.abs(exact - fd).max() <= 1e-6 * np.abs(exact).max(), name


def test_gyroscopic_cancellation_in_the_ideal_case(model):
    """Rigid housing, ideal amplifiers and sensors, no eddy lag, an ideal PD law v = (P + D s) T_u2v u over the
    plant's own linearisation: the cross damping D_c = Ip omega / (Ki k_a) with P_c = 0 (pd_matrices' sign
    convention; the value examples/cross_feedback_study.py takes its fractions of) makes the tilt poles at
    5000 rpm equal those at standstill, to 1e-8; the other sign doubles the gyroscopic coupling instead."""
    ideal = model.with_options(housing="rigid", eddy="none", amplifier="ideal", sensor="ideal")
    plant = build_plant(ideal)
    tilt = PDGains(p=30000.0, d=60.0)
    other = PDGains(p=1e5, d=200.0)
    w = 5000 * RPM
    d_cancel = _study().cancelling_cross_damping(ideal, 5000.0)      # the value the study's fractions are of
    assert d_cancel == pytest.approx(3087.0 * w / (546.0 * 1.5), rel=1e-3)   # Ip w / (Ki k_a), the 1974
    scale = np.diag(sensor_scaling(ideal.sensor.calibrated_gains()))

    def tilt_poles(omega, d_c):
        lp = plant.linearize(omega)
        p, dm = pd_matrices(tilt, other, other, CrossGains(0.0, d_c))
        k = p @ scale @ lp.C_u + dm @ scale @ lp.C_u @ lp.A       # e = T_u2v u, e' = T_u2v C_u x' (no lag)
        acl = lp.A + lp.B_v @ k
        idx = np.array([0, 1, 5, 6])                            # theta_x, theta_y and their rates
        rest = np.setdiff1d(np.arange(acl.shape[0]), idx)
        assert not acl[np.ix_(idx, rest)].any() and not acl[np.ix_(rest, idx)].any()  # tilt decouples exactly
        lam = np.linalg.eigvals(acl[np.ix_(idx, idx)])
        return lam[np.lexsort((np.round(lam.imag, 6), np.round(lam.real, 6)))]   # a double pair at standstill

    assert dict(plant.layout.blocks)["housing_q"] == 0 and plant.layout.n == 10      # rotor q and v alone
    still = tilt_poles(0.0, 0.0)
    spun = tilt_poles(w, d_cancel)
    np.testing.assert_allclose(spun, still, rtol=1e-8, atol=1e-8 * np.abs(still).max())
    wrong = tilt_poles(w, -d_cancel)
    assert np.abs(wrong - still).max() > 1e-2 * np.abs(still).max()


@pytest.mark.parametrize("edit, key", [
    ("cutoff_hz = { value = 250.0", "cross.cutoff_hz"),
    ("center_hz = { value = 164.0", "cross.stages[0].center_hz"),
])
def test_a_cross_frequency_above_nyquist_is_one_line(tmp_path, edit, key):
    text = CROSS.replace(edit, edit.replace(re.search(r"[\d.]+$", edit).group(), "6000.0"))
    with pytest.raises(InputError, match="Nyquist") as e:
        _with_cross(tmp_path, text)
    assert "\n" not in str(e.value) and f": {key} = 6000.0" in str(e.value)


def test_an_unknown_key_in_the_table_is_one_line(tmp_path):
    with pytest.raises(InputError, match="unknown") as e:
        _with_cross(tmp_path, CROSS.replace("[cross]\n", "[cross]\ngain = 3\n"))
    assert "\n" not in str(e.value) and "cross.gain" in str(e.value)

