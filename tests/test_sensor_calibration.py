"""The probes' sensitivity against the controller's calibration (issue 17, item 1): ``sensor.sensitivity_factor``.

The controller's T_u2v (Eq. 21) divides the sensor volts by the calibrated gains (``sensor.sensitivity_v_per_m``);
the probes read with their true gains, the factor times those. References: Eq. (19) with the true gain; the
linear loop's structure (the controller sees the plant only through the sensor volts, so a factor f scales the
controller's rows of the plant columns by f and leaves every other entry of A); the parametric loop against the
rebuilt plant and its derivative against central differences; the uncertainty loader refusing the calibrated key,
whose drawn values would move the plant and the controller alike (as it did before this key: it varied nothing).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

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

TUNED = "results/tune-5000/controller.toml"
F = 1.04


def _with_factor(model, f):
    return dataclasses.replace(model, sensor=dataclasses.replace(model.sensor, sensitivity_factor=f))


@pytest.fixture(scope="module")
def base():
    model = load_model()
    return model, load_controller(named_file(TUNED)), build_plant(model)


def test_the_committed_model_leaves_the_key_out_and_reads_as_calibrated(base):
    model, _, _ = base
    assert "sensitivity_factor" not in named_file("models/shfes-100kwh.toml").read_text()     # its hash, pinned
    assert model.sensor.sensitivity_factor == 1.0
    np.testing.assert_array_equal(model.sensor.gains(), model.sensor.calibrated_gains())


def test_the_probes_read_with_the_true_gain(base):
    """Eq. (19) with an ideal sensor: u = f G_sn (q_s - q_f + q_r), the tilt gain G_sn r_probe."""
    model, _, _ = base
    p = build_plant(_with_factor(model, F).with_options(housing="rigid", sensor="ideal"))
    x = np.zeros(p.layout.n)
    q = np.array([1e-5, -2e-5, 3e-5, -4e-5, 5e-5])
    r = np.array([2e-6, 1e-6, -1e-6, 4e-6, 1e-6])
    x[p.layout["rotor_q"]] = q
    out = p.function(x=x, v_cmd=np.zeros(5), runout=r, f_imbalance=np.zeros(5), omega=0.0)
    g = model.sensor.sensitivity_v_per_m
    gains = F * np.array([g * model.sensor.probe_radius_m] * 2 + [g] * 3)
    np.testing.assert_allclose(np.ravel(out["u_sensor"]), gains * (-q + r), rtol=1e-12)


def test_a_calibration_error_scales_what_the_probes_read_and_nothing_else(base):
    """The sensor filter's rows (T_sn u' = f G_sn (q_s - q_f + q_r) - u, Eq. 19) of the motion's columns scale by
    f; every other entry of A is the nominal loop's (the controller still divides by the calibrated G_sn)."""
    model, ctrl, plant = base
    nom = build_closed_loop(plant, ctrl)
    off = build_closed_loop(build_plant(_with_factor(model, F)), ctrl)
    rows = np.arange(plant.layout.n)[plant.layout["sensor"]]
    cols = np.setdiff1d(np.arange(nom.n_plant), rows)
    for rpm in (0.0, 5000.0):
        a, b = off.linearize(rpm * RPM).A, nom.linearize(rpm * RPM).A
        read = b[np.ix_(rows, cols)]
        assert np.abs(read).max() > 0
        np.testing.assert_allclose(a[np.ix_(rows, cols)], F * read, rtol=0, atol=1e-12 * np.abs(read).max())
        a[np.ix_(rows, cols)] = b[np.ix_(rows, cols)]
        np.testing.assert_array_equal(a, b)


def test_the_calibrated_key_varies_nothing_so_the_box_may_not_vary_it(tmp_path):
    """Scaling sensitivity_v_per_m alone gives the nominal loop (the controller is calibrated to it), so an
    uncertainty file that varies it is refused in one line naming the file, the key and the way to vary it."""
    text = named_file("tuning/uncertainty.toml").read_text()
    bad = tmp_path / "box.toml"
    bad.write_text(text.replace('[parameters."sensor.sensitivity_factor"]',
                                '[parameters."sensor.sensitivity_v_per_m"]'))
    with pytest.raises(InputError, match="sensitivity_factor") as e:
        load_uncertainty(bad)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{bad}: parameters.sensor.sensitivity_v_per_m")


def test_a_rescaled_calibration_is_the_nominal_loop(base):
    model, ctrl, plant = base
    g = model.sensor.sensitivity_v_per_m
    other = dataclasses.replace(model, sensor=dataclasses.replace(model.sensor, sensitivity_v_per_m=1.05 * g))
    a = build_closed_loop(build_plant(other), ctrl).linearize(5000 * RPM).A
    b = build_closed_loop(plant, ctrl).linearize(5000 * RPM).A
    # the sensor states carry volts, 5 % more of them (a similarity transform): the loop's poles are the same
    assert np.abs(a - b).max() > 0
    la, lb = np.sort_complex(np.linalg.eigvals(a)), np.sort_complex(np.linalg.eigvals(b))
    np.testing.assert_allclose(la, lb, rtol=1e-8)


@pytest.fixture(scope="module")
def parametric(base):
    """The parametric loop of the factor alone (a box of just it)."""
    model, ctrl, _ = base
    full = load_uncertainty(named_file("tuning/uncertainty.toml"))
    keep = tuple(q for q in full.parameters if q.key == "sensor.sensitivity_factor")
    unc = dataclasses.replace(full, parameters=keep)
    assert len(unc.parameters) == 1
    return unc, build_parametric_loop(model, unc, ctrl)


def test_the_parametric_loop_equals_the_rebuilt_one_and_its_derivative_central_differences(base, parametric):
    _, ctrl, _ = base
    unc, pl = parametric
    x = np.array([1.03])
    ref = build_closed_loop(build_plant(unc.apply(unc.model_path(), x, "test")), ctrl)
    omega = 5000 * RPM
    b = ref.linearize(omega)
    np.testing.assert_allclose(pl.at(x).linearize(omega).A, b.A, rtol=0, atol=1e-10 * np.abs(b.A).max())
    th = pl.theta(ctrl.pack(), x)
    d = LoopDerivatives(pl.cl)(omega, th)["A"]
    n_c = pl.n_controller_theta
    exact = np.zeros(b.A.shape)
    sel = d.par == n_c
    np.add.at(exact, (d.rows[sel], d.cols[sel]), d.values[sel])
    h = 1e-4
    tp, tm = th.copy(), th.copy()
    tp[n_c] += h
    tm[n_c] -= h
    fd = (pl.cl.linearize(omega, tp).A - pl.cl.linearize(omega, tm).A) / (2 * h)
    assert np.abs(exact).max() > 0 and np.abs(exact - fd).max() <= 1e-7 * np.abs(exact).max()
