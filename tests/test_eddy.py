"""Tests of the eddy-current models and their rational fits (paper Sec. 3.1, Eq. (6))."""

import dataclasses
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from shfes_opt.components.eddy import (
    EddyParams,
    calibrate_diffusion,
    calibrate_fractional,
    fit_eddy,
    target_response,
)

TWO_PI = 2.0 * np.pi
# The paper's tilt-actuator datum: |F| = 0.6 and 30 deg of lag at 60 Hz.
F0, MAG0, PH0 = 60.0, 0.6, -30.0


def params(kind="fractional", order=6, **over):
    base = dict(kind=kind, datum_frequency_hz=F0, datum_magnitude=MAG0, datum_phase_deg=PH0,
                fit_order=order, fit_f_min_hz=0.1, fit_f_max_hz=5000.0, fit_n_samples=200)
    base.update(over)
    return EddyParams(**base)


def cole_cole(f_hz, alpha, fc_hz):
    """Independent evaluation of 1 / (1 + (j f / fc)^alpha)."""
    return 1.0 / (1.0 + (1j * np.asarray(f_hz) / fc_hz) ** alpha)


def freqresp(fit, f_hz):
    """Direct C (sI - A)^-1 B + D from the fit's matrices."""
    n = fit.A.shape[0]
    return np.array([(fit.C @ np.linalg.solve(1j * TWO_PI * f * np.eye(n) - fit.A, fit.B))[0, 0]
                     + fit.D[0, 0] for f in np.atleast_1d(f_hz)])


@pytest.fixture(scope="module")
def default_fit():
    return fit_eddy(params())


# ---------------------------------------------------------------- fractional calibration
def test_fractional_calibration_reproduces_datum():
    alpha, fc = calibrate_fractional(F0, MAG0, PH0)
    f = cole_cole(F0, alpha, fc)
    assert abs(f) == pytest.approx(MAG0, abs=1e-9)
    assert math.degrees(np.angle(f)) == pytest.approx(PH0, abs=1e-9)
    # Values quoted in the brief (alpha about 0.689, f_c about 65 Hz).
    assert alpha == pytest.approx(0.6887, abs=5e-4)
    assert fc == pytest.approx(65.24, abs=0.01)


@pytest.mark.parametrize("f_hz, mag, ph", [(60.0, 0.6, -30.0), (10.0, 0.9, -10.0),
                                           (500.0, 0.3, -60.0), (60.0, 0.5, -5.0)])
def test_fractional_calibration_other_data(f_hz, mag, ph):
    alpha, fc = calibrate_fractional(f_hz, mag, ph)
    f = cole_cole(f_hz, alpha, fc)
    assert 0 < alpha <= 1
    assert abs(f) == pytest.approx(mag, abs=1e-9)
    assert math.degrees(np.angle(f)) == pytest.approx(ph, abs=1e-9)


def test_fractional_single_pole_limit():
    # |F| = cos(phase) is one real pole: alpha = 1 and f_c = f / tan(lag).
    alpha, fc = calibrate_fractional(F0, math.cos(math.radians(30.0)), -30.0)
    assert alpha == pytest.approx(1.0, abs=1e-12)
    assert fc == pytest.approx(F0 / math.tan(math.radians(30.0)), rel=1e-10)


@pytest.mark.parametrize("mag, ph", [(0.9, -30.0), (0.6, 0.0), (0.6, -90.0), (0.0, -30.0),
                                     (0.6, 10.0)])
def test_fractional_unreachable_datum_raises(mag, ph):
    with pytest.raises(ValueError):
        calibrate_fractional(F0, mag, ph)


# ---------------------------------------------------------------- default fit (lead's settings)
def test_default_fit_matches_datum(default_fit):
    mag, ph = default_fit.at(F0)
    assert isinstance(mag, float) and isinstance(ph, float)
    assert mag == pytest.approx(MAG0, abs=0.02)
    assert ph == pytest.approx(PH0, abs=1.0)
    # Same numbers straight from the matrices.
    r = freqresp(default_fit, F0)[0]
    assert abs(r) == pytest.approx(mag, abs=1e-12)


def test_default_fit_unit_dc_gain_and_stable(default_fit):
    a, b, c, d = default_fit.A, default_fit.B, default_fit.C, default_fit.D
    assert a.shape == (6, 6) and b.shape == (6, 1) and c.shape == (1, 6) and d.shape == (1, 1)
    assert (d - c @ np.linalg.solve(a, b))[0, 0] == pytest.approx(1.0, abs=1e-12)
    eig = np.linalg.eigvals(a)
    assert np.all(eig.real < 0)
    assert_allclose(np.sort_complex(eig), np.sort_complex(default_fit.poles), rtol=1e-10)


def test_default_fit_error_against_independent_target(default_fit):
    alpha, fc = calibrate_fractional(F0, MAG0, PH0)
    f = np.geomspace(0.1, 5000.0, 200)
    assert_allclose(default_fit.f_hz, f, rtol=1e-14)
    ref = cole_cole(f, alpha, fc)
    assert_allclose(default_fit.target, ref, rtol=1e-12)
    err = np.max(np.abs(freqresp(default_fit, f) - ref) / np.abs(ref))
    assert default_fit.max_rel_error == pytest.approx(err, rel=1e-9)
    # Measured 0.0101 at order 6 (largest at the band edges).
    assert err < 0.02
    # Between the samples too.
    f_dense = np.geomspace(0.1, 5000.0, 1777)
    ref_dense = cole_cole(f_dense, alpha, fc)
    assert np.max(np.abs(default_fit.response(f_dense) - ref_dense) / np.abs(ref_dense)) < 0.02


def test_fit_error_falls_with_order():
    # Measured: 0.039, 0.010, 0.0040, 0.00097 at orders 4, 6, 8, 10.
    errs = [fit_eddy(params(order=n)).max_rel_error for n in (4, 6, 8, 10)]
    for lo, hi in zip(errs[:-1], errs[1:]):
        assert hi < 0.6 * lo
    assert errs[-1] < 2e-3


@pytest.mark.parametrize("order", [4, 5, 7, 9, 10])
def test_orders_4_to_10_work(order):
    fit = fit_eddy(params(order=order))
    assert fit.order == order
    assert np.all(np.linalg.eigvals(fit.A).real < 0)
    assert (fit.D - fit.C @ np.linalg.solve(fit.A, fit.B))[0, 0] == pytest.approx(1.0, abs=1e-12)
    mag, ph = fit.at(F0)
    assert mag == pytest.approx(MAG0, abs=0.02) and ph == pytest.approx(PH0, abs=1.5)


# ---------------------------------------------------------------- diffusion model
def slab(f_hz, tau):
    z = np.sqrt(1j * TWO_PI * np.asarray(f_hz, dtype=float) * tau)
    return np.tanh(z) / z


def test_diffusion_phase_matched_at_datum():
    tau = calibrate_diffusion(F0, PH0)
    assert tau > 0
    assert math.degrees(np.angle(slab(F0, tau))) == pytest.approx(PH0, abs=1e-9)
    # One parameter: the magnitude follows (0.803), it is not the paper's 0.6.
    p = params("diffusion")
    assert abs(target_response(p, F0)) == pytest.approx(abs(slab(F0, tau)), rel=1e-12)
    assert abs(slab(F0, tau)) == pytest.approx(0.803, abs=1e-3)


def test_diffusion_target_against_partial_fractions():
    # tanh(z)/z = sum_k 2 / (z^2 + ((k + 1/2) pi)^2), z^2 = s tau; tail of K terms ~ 2/(pi^2 K).
    tau = calibrate_diffusion(F0, PH0)
    lam2 = ((np.arange(200_000) + 0.5) * np.pi) ** 2
    f = np.array([0.0, 1.0, 60.0, 1000.0])
    series = np.array([np.sum(2.0 / (1j * TWO_PI * fk * tau + lam2)) for fk in f])
    assert_allclose(target_response(params("diffusion"), f), series, rtol=1e-5)


def test_diffusion_high_frequency_asymptote():
    p = params("diffusion")
    tau = calibrate_diffusion(F0, PH0)
    f = np.array([1e5, 1e6, 1e8]) / (TWO_PI * tau)  # omega tau = 1e5 .. 1e8
    r = target_response(p, f)
    assert_allclose(np.degrees(np.angle(r)), -45.0, atol=1e-9)
    assert_allclose(np.abs(r) * np.sqrt(TWO_PI * f * tau), 1.0, rtol=1e-9)


def test_diffusion_fit_poles_are_the_slab_poles():
    # The slab's poles are s = -((k + 1/2) pi)^2 / tau; the fit's slowest two must find them.
    fit = fit_eddy(params("diffusion"))
    tau = calibrate_diffusion(F0, PH0)
    slow = np.sort(fit.poles.real)[::-1][:2]
    assert_allclose(slow, -np.array([0.25, 2.25]) * np.pi**2 / tau, rtol=1e-3)
    assert fit.max_rel_error < 1e-5  # measured 3.7e-7 at order 6
    assert fit.at(F0)[1] == pytest.approx(PH0, abs=0.01)


@pytest.mark.parametrize("ph", [-45.0, -50.0, 0.0])
def test_diffusion_unreachable_phase_raises(ph):
    with pytest.raises(ValueError):
        calibrate_diffusion(F0, ph)


# ---------------------------------------------------------------- "none"
def test_none_is_unit_gain_order_zero():
    fit = fit_eddy(params("none"))
    assert fit.order == 0
    assert fit.A.shape == (0, 0) and fit.B.shape == (0, 1) and fit.C.shape == (1, 0)
    assert_allclose(fit.D, [[1.0]])
    assert_allclose(fit.response([0.0, 60.0, 1e4]), 1.0)
    assert fit.at(F0) == (1.0, 0.0)
    assert fit.max_rel_error == 0.0
    assert fit.summary()["order"] == 0


# ---------------------------------------------------------------- summary and validation
def test_summary_is_json_ready(default_fit):
    sm = json.loads(json.dumps(default_fit.summary()))
    assert sm["kind"] == "fractional" and sm["order"] == 6 and sm["f_hz"] == F0
    mag, ph = default_fit.at(F0)
    assert sm["magnitude"] == mag and sm["phase_deg"] == ph
    assert len(sm["poles"]) == 6 and all(len(p) == 2 for p in sm["poles"])
    alpha, fc = calibrate_fractional(F0, MAG0, PH0)
    assert sm["alpha"] == alpha and sm["fc_hz"] == fc
    sd = fit_eddy(params("diffusion")).summary()
    assert sd["tau_s"] == calibrate_diffusion(F0, PH0) and "alpha" not in sd


@pytest.mark.parametrize(
    "field, value",
    [
        ("kind", "laminated"),
        ("datum_frequency_hz", 0.0),
        ("datum_frequency_hz", float("nan")),
        ("datum_magnitude", 1.5),
        ("datum_phase_deg", 10.0),
        ("fit_order", 0),
        ("fit_order", 6.0),
        ("fit_f_min_hz", -1.0),
        ("fit_f_max_hz", 0.05),
        ("fit_n_samples", 5),
        ("fit_n_samples", True),
    ],
)
def test_params_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        params(**{field: value})


def test_params_unreachable_datum_rejected():
    with pytest.raises(ValueError, match="not reachable"):
        params(datum_magnitude=0.95)
    with pytest.raises(ValueError, match="not reachable"):
        params("diffusion", datum_phase_deg=-50.0)
    with pytest.raises(ValueError, match="fit band"):
        params(datum_frequency_hz=1e4)


def test_params_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        params().fit_order = 8
