"""Tests of shfes_opt.numerics.vectfit against rational functions with known poles and residues."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from shfes_opt.numerics.vectfit import RationalFit, fit_residues, vector_fit

TWO_PI = 2.0 * np.pi

# Two real poles and two complex pairs spanning 1 Hz .. 1 kHz, residues of mixed sign, and d.
TRUE_POLES = TWO_PI * np.array([-1.0, -300.0, -4 + 20j, -4 - 20j, -40 + 900j, -40 - 900j])
TRUE_RESIDUES = TWO_PI * np.array([3.0, -50.0, 2 + 7j, 2 - 7j, 30 - 90j, 30 + 90j])
TRUE_D = 0.3


def _true_h(s, d=TRUE_D):
    return d + (TRUE_RESIDUES / (s[:, None] - TRUE_POLES)).sum(axis=1)


def _match(reference, found):
    """Reorder `found` to the nearest entry for each reference pole (one to one)."""
    idx = [int(np.argmin(np.abs(found - p))) for p in reference]
    assert len(set(idx)) == len(idx), "poles did not match one to one"
    return np.asarray(idx)


@pytest.fixture(scope="module")
def samples():
    f = np.geomspace(0.1, 1e4, 300)
    s = 1j * TWO_PI * f
    return s, _true_h(s)


def test_recovers_known_poles_and_residues(samples):
    s, h = samples
    fit = vector_fit(s, h, 6)
    idx = _match(TRUE_POLES, fit.poles)
    # Noiseless data of exactly the model's order: relative recovery to ~1e-8 (seen: ~1e-13).
    assert_allclose(fit.poles[idx], TRUE_POLES, rtol=1e-8, atol=0)
    assert_allclose(fit.residues[idx], TRUE_RESIDUES, rtol=1e-8, atol=0)
    assert fit.d == pytest.approx(TRUE_D, rel=1e-8)
    assert np.all(fit.poles.real < 0)


def test_strictly_proper_fit_without_d(samples):
    s, _ = samples
    h = _true_h(s, d=0.0)
    fit = vector_fit(s, h, 6, fit_d=False)
    idx = _match(TRUE_POLES, fit.poles)
    assert fit.d == 0.0
    assert_allclose(fit.poles[idx], TRUE_POLES, rtol=1e-8, atol=0)
    assert_allclose(fit.residues[idx], TRUE_RESIDUES, rtol=1e-8, atol=0)


def test_odd_order_with_default_real_start_pole():
    # One real pole at 5 Hz and a pair at 50 Hz: n = 3 exercises the odd default start.
    poles = TWO_PI * np.array([-5.0, -3 + 50j, -3 - 50j])
    res = TWO_PI * np.array([10.0, 1 - 2j, 1 + 2j])
    s = 1j * TWO_PI * np.geomspace(0.5, 500, 120)
    h = (res / (s[:, None] - poles)).sum(axis=1)
    fit = vector_fit(s, h, 3)
    idx = _match(poles, fit.poles)
    assert_allclose(fit.poles[idx], poles, rtol=1e-8, atol=0)
    assert_allclose(fit.residues[idx], res, rtol=1e-8, atol=0)


def test_unstable_start_poles_are_flipped(samples):
    s, h = samples
    start = TWO_PI * np.array([2.0, 100.0, 10 + 10j, 10 - 10j, 5 + 500j, 5 - 500j])
    fit = vector_fit(s, h, 6, initial_poles=start)
    idx = _match(TRUE_POLES, fit.poles)
    assert_allclose(fit.poles[idx], TRUE_POLES, rtol=1e-8, atol=0)


def test_unstable_data_gives_stable_fit():
    # h = 1/(s - a) with a > 0 cannot be matched by a stable pole: the fit must stay stable.
    a = TWO_PI * 10.0
    s = 1j * TWO_PI * np.geomspace(0.1, 1e3, 100)
    fit = vector_fit(s, 1.0 / (s - a), 2)
    assert np.all(fit.poles.real < 0)


def test_state_space_matches_evaluate(samples):
    s, h = samples
    fit = vector_fit(s, h, 6)
    a, b, c, d = fit.state_space()
    assert a.shape == (6, 6) and b.shape == (6, 1) and c.shape == (1, 6) and d.shape == (1, 1)
    for m in (a, b, c, d):
        assert m.dtype == np.float64
    assert_allclose(np.sort_complex(np.linalg.eigvals(a)), np.sort_complex(fit.poles),
                    rtol=1e-12, atol=0)
    w = TWO_PI * np.geomspace(0.05, 2e4, 97)
    ref = fit.evaluate(1j * w)
    scale = np.max(np.abs(ref))
    # Independent 1: scipy's frequency response of the state-space system.
    _, h_ss = signal.freqresp(signal.StateSpace(a, b, c, d), w)
    assert_allclose(h_ss, ref, rtol=1e-9, atol=1e-12 * scale)
    # Independent 2: direct C (sI - A)^-1 B + D.
    direct = np.array([(c @ np.linalg.solve(1j * wk * np.eye(6) - a, b))[0, 0] + d[0, 0]
                       for wk in w])
    assert_allclose(direct, ref, rtol=1e-10, atol=1e-13 * scale)
    # Independent 3: transfer-function polynomials from ss2tf.
    num, den = signal.ss2tf(a, b, c, d)
    assert_allclose(np.polyval(num[0], 1j * w) / np.polyval(den, 1j * w), ref,
                    rtol=1e-7, atol=1e-10 * scale)


def test_evaluate_matches_true_function_and_dc_gain(samples):
    s, h = samples
    fit = vector_fit(s, h, 6)
    assert_allclose(fit.evaluate(s), h, rtol=1e-10, atol=0)
    dc_true = float(np.real(TRUE_D - np.sum(TRUE_RESIDUES / TRUE_POLES)))
    assert fit.dc_gain() == pytest.approx(dc_true, rel=1e-9)
    a, b, c, d = fit.state_space()
    assert (d - c @ np.linalg.solve(a, b))[0, 0] == pytest.approx(dc_true, rel=1e-9)
    assert fit.evaluate(np.array(0.0)).shape == ()


def test_fit_residues_dc_constraint_is_exact(samples):
    s, h = samples
    # Constrain the DC gain to a value the data does not have; it must hold exactly anyway.
    fit = fit_residues(s, h, TRUE_POLES, dc_gain=2.0)
    assert fit.dc_gain() == pytest.approx(2.0, abs=1e-12)
    free = fit_residues(s, h, TRUE_POLES)
    assert_allclose(free.evaluate(s), h, rtol=1e-10, atol=0)


def test_rational_fit_rejects_unpaired_complex_pole():
    with pytest.raises(ValueError, match="conjugate"):
        RationalFit(np.array([-1 + 2j, -3 + 0j]), np.array([1 + 0j, 1 + 0j]), 0.0)


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(n_poles=0), "n_poles"),
        (dict(n_poles=2.5), "n_poles"),
        (dict(h_len=10), "same shape"),
        (dict(h_nan=True), "non-finite"),
        (dict(s_inf=True), "non-finite"),
        (dict(initial_poles=np.array([-1.0, -2.0])), "initial_poles"),
        (dict(initial_poles=np.array([-1 + 1j, -2.0, -3.0, -4.0, -5.0, -6.0])), "conjugate"),
        (dict(weight=-np.ones(50)), "weight"),
        (dict(weight=np.ones(49)), "weight"),
        (dict(n_poles=60), "samples"),
        (dict(n_iter=0), "n_iter"),
    ],
)
def test_bad_input_raises(kwargs, pattern):
    s = 1j * TWO_PI * np.geomspace(1, 100, 50)
    h = 1.0 / (s + 10.0)
    n_poles = kwargs.pop("n_poles", 6)
    if kwargs.pop("h_len", None):
        h = h[:10]
    if kwargs.pop("h_nan", False):
        h = h.copy()
        h[3] = np.nan
    if kwargs.pop("s_inf", False):
        s = s.copy()
        s[0] = np.inf
    with pytest.raises(ValueError, match=pattern):
        vector_fit(s, h, n_poles, **kwargs)
