"""The digital loop's implementation as uncertain model keys (issue 17, item 1): the sensor chain's latency beyond
the controller's computation delay and the speed estimate that places the tracking notches.

References: a latency L on every channel is the controller's computation delay lengthened by L (the same dead
time, reached through the controller file instead of the model); the speed estimate moves the controller's
dynamics alone (its rows of the loop are the nominal loop's at the estimated speed, the plant's rows those at the
true speed); a tracking notch at the estimated speed no longer nulls the runout harmonic (the amplifier's
response there is the notched controller's gain at (f - 1) of the harmonic off its centre); the parametric loop
equals the rebuilt plant's at a point of the two keys, and its derivatives in them equal central differences."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from shfes_opt.analysis.metrics import speed_metrics
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import named_file
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import InputError
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.parametric import build_parametric_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.derivatives import LoopDerivatives
from shfes_opt.units import RPM

BOX = "tuning/uncertainty-implementation.toml"
TUNED = "results/tune-5000/controller.toml"


def _with_sensor(model, **kw):
    return dataclasses.replace(model, sensor=dataclasses.replace(model.sensor, **kw))


@pytest.fixture(scope="module")
def base():
    model = load_model()
    ctrl = load_controller(named_file(TUNED))
    return model, ctrl, build_plant(model)


def test_the_committed_model_leaves_both_keys_out_and_means_the_ideal_chain(base):
    model, _, _ = base
    text = named_file("models/shfes-100kwh.toml").read_text()
    assert "latency_s" not in text and "speed_estimate_factor" not in text      # its hash, pinned, unchanged
    assert model.sensor.latency_s == 0.0 and model.sensor.speed_estimate_factor == 1.0


def test_a_latency_is_the_controllers_delay_lengthened(base):
    model, ctrl, plant = base
    lat = 1e-4
    a = build_closed_loop(dataclasses.replace(plant, model=_with_sensor(model, latency_s=lat)), ctrl)
    late = dataclasses.replace(ctrl, digital=dataclasses.replace(
        ctrl.digital, computation_delay_s=ctrl.digital.computation_delay_s + lat))
    b = build_closed_loop(plant, late)
    for rpm in (0.0, 5000.0):
        la, lb = a.linearize(rpm * RPM), b.linearize(rpm * RPM)
        np.testing.assert_allclose(la.A, lb.A, rtol=0, atol=1e-12 * np.abs(lb.A).max())
    # and the dead time's phase at the 164 Hz nutation is the two samples' and a half: -w T
    w, t = 2 * np.pi * 164.0, late.digital.dead_time_s
    num, den = late.digital.tf()
    ph = np.angle(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    assert t == pytest.approx(2.5e-4) and ph == pytest.approx(-w * t, abs=1e-4)


def test_the_speed_estimate_moves_the_controller_alone(base):
    model, ctrl, plant = base
    f = 1.005
    est = build_closed_loop(dataclasses.replace(plant, model=_with_sensor(model, speed_estimate_factor=f)), ctrl)
    nom = build_closed_loop(plant, ctrl)
    n_p = nom.n_plant
    w = 5000 * RPM
    a_est, a_true, a_fast = est.linearize(w).A, nom.linearize(w).A, nom.linearize(f * w).A
    np.testing.assert_allclose(a_est[:n_p], a_true[:n_p], rtol=0, atol=1e-14 * np.abs(a_true[:n_p]).max())  # at w
    tol = 1e-12 * np.abs(a_fast[n_p:]).max()                # the Pade dead time's 1.6e11 sets the scale
    np.testing.assert_allclose(a_est[n_p:], a_fast[n_p:], rtol=0, atol=tol)
    assert np.abs(a_fast[n_p:] - a_true[n_p:]).max() > 100 * tol       # and the tracking notches do move


def test_a_notch_off_its_harmonic_lets_the_runout_through(base):
    """At 5000 rpm the runout notches null their harmonics in the amplifier voltage (and the 1x ones the
    imbalance); with the speed estimate 0.5 % high every nulled source comes through, by orders of magnitude."""
    model, ctrl, plant = base
    nom = speed_metrics(build_closed_loop(plant, ctrl), 5000.0)
    off = speed_metrics(build_closed_loop(dataclasses.replace(
        plant, model=_with_sensor(model, speed_estimate_factor=1.005)), ctrl), 5000.0)
    by_n, by_o = nom.harmonic.by_source["v_amp"], off.harmonic.by_source["v_amp"]
    nulled = [(src, k) for src, v in by_n.items() for k in range(5) if 0 < v[k] < 1e-6]
    assert ("runout_3x", 0) in nulled and ("imbalance_1x", 2) in nulled     # the tilt 3x, the radial 1x
    for src, k in nulled:
        assert by_o[src][k] > 1e4 * by_n[src][k], (src, k)


def test_the_implementation_box_extends_the_plant_box_and_draws_write_the_keys():
    plant_box = load_uncertainty(named_file("tuning/uncertainty.toml"))
    box = load_uncertainty(named_file(BOX))
    assert box.keys[:26] == plant_box.keys and box.keys[26:] == ("sensor.latency_s", "sensor.speed_estimate_factor")
    assert box.sha256 != plant_box.sha256
    x = box.nominal()
    x[26], x[27] = 5e-5, 0.996
    drawn = box.apply(box.model_path(), x, "test draw")
    assert drawn.sensor.latency_s == 5e-5 and drawn.sensor.speed_estimate_factor == 0.996
    text = box.model_text(box.model_path().read_text(), x, "test draw")
    assert text.count("latency_s = { value = 5e-05") == 1 and "drawn from tuning/uncertainty-implementation" in text


def test_a_box_scale_narrows_the_plant_spread_and_leaves_the_implementation_ranges():
    box = load_uncertainty(named_file(BOX))
    tenth = box.scaled(0.1)
    np.testing.assert_array_equal(tenth.lo[26:], box.lo[26:])
    np.testing.assert_array_equal(tenth.hi[26:], box.hi[26:])
    np.testing.assert_allclose(tenth.hi[:26] - tenth.nominal()[:26], 0.1 * (box.hi[:26] - box.nominal()[:26]))
    assert [q.scales for q in box.parameters] == [True] * 26 + [False, False]


@pytest.mark.parametrize("edit, says", [
    (("distribution = \"uniform\"\nscales = false", "distribution = \"uniform\"\nscales = 1"), "scales"),
    (('extends = "uncertainty.toml"', 'extends = "no-such.toml"'), "extends"),
    (('[parameters."sensor.latency_s"]', '[parameters."bearing.kp_tilt_n_m_per_rad"]'), "varied by"),
    (('lo = { value = 0.0, source', 'lo = { value = -1.0e-4, source'), "latency_s"),
])
def test_a_bad_implementation_box_is_one_line(tmp_path, edit, says):
    text = named_file(BOX).read_text().replace(*edit)
    (tmp_path / "uncertainty.toml").write_bytes(named_file("tuning/uncertainty.toml").read_bytes())
    bad = tmp_path / "box.toml"
    bad.write_text(text)
    with pytest.raises(InputError, match=says) as e:
        load_uncertainty(bad)
    assert "\n" not in str(e.value)


def test_the_simulator_refuses_a_chain_it_cannot_run(base):
    from shfes_opt.sim.prepare import prepare
    from shfes_opt.sim.scenario import load_scenario
    model, ctrl, _ = base
    with pytest.raises(ValueError, match="latency_s"):
        prepare(load_scenario(named_file("tuning/fullspeed.toml")), _with_sensor(model, latency_s=1e-4), ctrl)


@pytest.fixture(scope="module")
def parametric(base):
    """The parametric loop of the two keys alone (a box of just them, extending nothing)."""
    model, ctrl, _ = base
    full = load_uncertainty(named_file(BOX))
    unc = dataclasses.replace(full, parameters=full.parameters[26:])
    return unc, build_parametric_loop(model, unc, ctrl)


def test_the_parametric_loop_equals_the_rebuilt_one(base, parametric):
    _, ctrl, _ = base
    unc, pl = parametric
    x = np.array([1e-4, 1.005])
    ref = build_closed_loop(build_plant(unc.apply(unc.model_path(), x, "test")), ctrl)
    for rpm in (0.0, 5000.0):
        a, b = pl.at(x).linearize(rpm * RPM), ref.linearize(rpm * RPM)
        np.testing.assert_allclose(a.A, b.A, rtol=0, atol=1e-10 * np.abs(b.A).max())
        c = pl.cl.linearize(rpm * RPM, pl.theta(ctrl.pack(), x))
        np.testing.assert_allclose(c.A, b.A, rtol=0, atol=1e-10 * np.abs(b.A).max())


def test_the_loop_derivatives_in_the_two_keys_equal_central_differences(base, parametric):
    _, ctrl, _ = base
    unc, pl = parametric
    d_fn = LoopDerivatives(pl.cl)
    th = pl.theta(ctrl.pack(), np.array([5e-5, 1.002]))
    omega = 5000 * RPM
    d = d_fn(omega, th)
    n_c = pl.n_controller_theta
    for j, step in enumerate((1e-4, 1e-2)):     # the notch terms are quadratic in the estimate: no truncation,
        h = step * (unc.hi[j] - unc.lo[j])      # and a larger step keeps their round-off down
        tp, tm = th.copy(), th.copy()
        tp[n_c + j] += h
        tm[n_c + j] -= h
        fd = (pl.cl.linearize(omega, tp).A - pl.cl.linearize(omega, tm).A) / (2 * h)
        sd = d["A"]
        exact = np.zeros(sd.shape)
        sel = sd.par == n_c + j
        np.add.at(exact, (sd.rows[sel], sd.cols[sel]), sd.values[sel])
        scale = np.abs(exact).max()
        assert scale > 0 and np.abs(exact - fd).max() <= 1e-6 * scale, unc.keys[j]
