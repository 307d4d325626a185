"""Controller blocks against their formulas (Eqs. 21-26): the CasADi realisation of each block has the
transfer function the paper writes, a lead peaks at its centre with its maximum phase, a notch is a zero at
its frequency, and the Pade dead time matches exp(-sT) in the band that matters."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from shfes_opt.control.blocks import (
    CrossGains,
    DerivativeFilter,
    Digital,
    Lag,
    Lead,
    Lowpass,
    Notch,
    PDGains,
    pd_matrices,
)


def _realised_tf(block, s: np.ndarray, omega: float = 0.0) -> np.ndarray:
    """Transfer function of the block's ``ode`` realisation, from CasADi Jacobians (independent of ``transfer``)."""
    n = block.n_states
    x, e = ca.SX.sym("x", n), ca.SX.sym("e")
    dx, y = block.ode(x if n > 1 else x[0], e, omega)
    f = ca.Function("f", [x, e], [ca.jacobian(dx, x), ca.jacobian(dx, e), ca.jacobian(y, x), ca.jacobian(y, e)])
    a, b, c, d = (np.array(m, dtype=float) for m in f(np.zeros(n), 0.0))
    return np.array([(c @ np.linalg.solve(si * np.eye(n) - a, b) + d).item() for si in s])


S = 2j * np.pi * np.logspace(-1, 4, 301)


@pytest.mark.parametrize("block", [Lead(max_phase_deg=40.0, center_hz=150.0), Lag(zero_hz=2.0, pole_hz=0.5),
                                   Notch(zeta=0.2, beta=1.0, frequency_hz=83.3),
                                   Notch(zeta=0.1, beta=1.3, frequency_hz=190.0),
                                   Notch(zeta=0.1, beta=1.3, frequency_hz=190.0, depth=0.37),
                                   DerivativeFilter(cutoff_hz=1000.0), Lowpass(frequency_hz=150.0, zeta=0.5),
                                   Digital(sample_rate_hz=1e4, computation_delay_s=1e-4, dac_limit_v=10.0)])
def test_realisation_matches_formula(block):
    np.testing.assert_allclose(_realised_tf(block, S), block.transfer(S), rtol=1e-9, atol=1e-12)


def test_lead_maximum_phase_at_centre():
    lead = Lead(max_phase_deg=35.0, center_hz=120.0)
    f = np.linspace(60, 240, 20001)
    ph = np.angle(lead.transfer(2j * np.pi * f), deg=True)
    assert f[np.argmax(ph)] == pytest.approx(120.0, rel=1e-3)
    assert ph.max() == pytest.approx(35.0, abs=1e-6)
    alpha, _ = lead.alpha_t()
    assert abs(lead.transfer(np.array([1e9j]))[0]) == pytest.approx(alpha, rel=1e-6)   # high-frequency gain


def test_notch_depth_frequency_and_tracking():
    n = Notch(zeta=0.3, beta=1.0, frequency_hz=100.0)
    assert abs(n.transfer(np.array([2j * np.pi * 100.0]))[0]) < 1e-12           # a true zero at w
    assert abs(n.transfer(np.array([2j * np.pi * 1e-3]))[0]) == pytest.approx(1.0, abs=1e-9)
    # -3 dB width of (s^2+w^2)/(s^2+2 zeta w s+w^2) is 2 zeta w
    lo = (np.sqrt(1 + 0.3**2) - 0.3) * 100.0
    assert abs(n.transfer(np.array([2j * np.pi * lo]))[0]) == pytest.approx(np.sqrt(0.5), rel=1e-9)
    # beta offsets the poles: with beta > 1 the high-frequency gain is 1 and DC gain 1/beta^2
    nb = Notch(zeta=0.3, beta=1.5, frequency_hz=100.0)
    assert abs(nb.transfer(np.array([1e-6j]))[0]) == pytest.approx(1 / 1.5**2, rel=1e-9)
    track = Notch(zeta=0.2, beta=1.0, frequency_hz=20.0, harmonic=2)
    w = 5000 * 2 * np.pi / 60
    assert track.omega_n(w) == pytest.approx(2 * w)
    assert track.omega_n(0.0) == pytest.approx(2 * np.pi * 20.0)                   # parked below its speed


def test_notch_depth_blends_with_identity():
    """Depth d: 1 - d (1 - N). The gain at the notch frequency is 1 - d for any zeta and beta (N's zero), the DC
    and high-frequency gains blend N's, the response is the identity at d = 0, and the phase excursion is d times
    smaller when small. (That the state-space realisation has this transfer function is tested above.)"""
    w_hz = 100.0
    f = np.linspace(50.0, 200.0, 3001)
    s = 2j * np.pi * f
    for beta in (1.0, 1.4):
        for d in (0.0, 0.25, 0.9):
            part = Notch(zeta=0.2, beta=beta, frequency_hz=w_hz, depth=d)
            assert abs(part.transfer(np.array([2j * np.pi * w_hz]))[0]) == pytest.approx(1 - d, abs=1e-12)
            # DC gain: (1 - d) + d / beta^2 (the full notch's w^2 / (beta w)^2); high-frequency gain 1
            assert part.transfer(np.array([1e-9j]))[0].real == pytest.approx(1 - d + d / beta**2, rel=1e-9)
            assert abs(part.transfer(np.array([1e12j]))[0]) == pytest.approx(1.0, abs=1e-9)
        none = Notch(zeta=0.2, beta=beta, frequency_hz=w_hz, depth=0.0)
        np.testing.assert_allclose(none.transfer(s), 1.0, atol=1e-15)
    # small depth: phase = d Im N to first order (the excursion scales with d)
    n_full = Notch(zeta=0.2, beta=1.0, frequency_hz=w_hz).transfer(s)
    small = Notch(zeta=0.2, beta=1.0, frequency_hz=w_hz, depth=1e-4).transfer(s)
    np.testing.assert_allclose(np.angle(small), 1e-4 * n_full.imag, rtol=1e-3, atol=1e-10)


def test_lag_dc_gain_and_derivative_filter():
    lag = Lag(zero_hz=3.0, pole_hz=1.0)
    assert lag.transfer(np.array([0.0]))[0].real == pytest.approx(3.0)
    d = DerivativeFilter(cutoff_hz=1000.0)
    s = np.array([2j * np.pi * 1.0])
    np.testing.assert_allclose(d.transfer(s), s, rtol=1e-3)         # a derivative well below its cut-off


def test_pade_dead_time_phase():
    dig = Digital(sample_rate_hz=1e4, computation_delay_s=1e-4, dac_limit_v=10.0)
    assert dig.dead_time_s == pytest.approx(1.5e-4)
    for f in (165.0, 500.0):
        s = np.array([2j * np.pi * f])
        assert abs(dig.transfer(s)[0]) == pytest.approx(1.0, abs=1e-12)
        exact = -2 * np.pi * f * dig.dead_time_s
        assert np.angle(dig.transfer(s)[0]) == pytest.approx(exact, abs=1e-4)


def test_pd_matrices_cross_structure():
    p, d = pd_matrices(PDGains(1.0, 10.0), PDGains(2.0, 20.0), PDGains(3.0, 30.0), CrossGains(0.5, 5.0))
    np.testing.assert_array_equal(np.diag(p), [1, 1, 2, 2, 3])
    assert p[0, 1] == 0.5 and p[1, 0] == -0.5                          # Eq. (22)
    assert d[0, 1] == -5.0 and d[1, 0] == 5.0                          # Eq. (23)
    assert np.count_nonzero(p) == 7 and np.count_nonzero(d) == 7


def _warped(fs: float, warp):
    """The sample rate scipy's bilinear map needs for the map s = c (1 - 1/z)/(1 + 1/z) with c = 2 fs (plain)
    or c = w / tan(w / (2 fs)) (prewarped at w)."""
    return fs if warp is None else warp / np.tan(warp / (2 * fs)) / 2


@pytest.mark.parametrize("block, warp_hz", [
    (Lead(max_phase_deg=40.0, center_hz=150.0), None), (Lag(zero_hz=2.0, pole_hz=0.5), None),
    (DerivativeFilter(cutoff_hz=1500.0), None), (Lowpass(frequency_hz=700.0, zeta=0.6), 700.0),
    (Notch(zeta=0.1, beta=1.3, frequency_hz=190.0, depth=0.37), 190.0),
    (Notch(zeta=0.2, beta=1.0, frequency_hz=20.0, harmonic=2), 2 * 5000 / 60)])
def test_discrete_form_is_tustin_against_scipy(block, warp_hz):
    """Each stage's sampled form (what the simulator runs) against scipy.signal.bilinear of its transfer function:
    plain Tustin for lead, lag and derivative filter; prewarped at the stage frequency (a tracking notch's
    harmonic of the spin) for low-pass and notch stages, where the discrete response equals the continuous one
    exactly; and everywhere the bilinear identity H_d(e^{j w T}) = H(j c tan(w T / 2))."""
    from scipy.signal import bilinear as scipy_bilinear
    fs, omega = 1e4, 5000 * 2 * np.pi / 60
    b, a = block.discrete(fs, omega)
    assert len(b) == len(a) == block.n_states + 1
    warp = None if warp_hz is None else 2 * np.pi * warp_hz
    num, den = block.tf(omega)
    bz, az = scipy_bilinear(num, den, _warped(fs, warp))
    np.testing.assert_allclose(b, np.asarray(bz) / az[0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a, np.asarray(az) / az[0], rtol=1e-12, atol=1e-15)
    w = 2 * np.pi * np.array([1.0, 37.0, 190.0, 700.0, 3000.0])
    zi = np.exp(-1j * w / fs)
    hd = np.polyval(np.asarray(b)[::-1], zi) / np.polyval(np.asarray(a)[::-1], zi)
    c = 2 * _warped(fs, warp)
    np.testing.assert_allclose(hd, block.transfer(1j * c * np.tan(w / (2 * fs)), omega), rtol=1e-9, atol=1e-12)
    if warp is not None:
        hw = np.exp(-1j * warp / fs)
        exact = np.polyval(np.asarray(b)[::-1], hw) / np.polyval(np.asarray(a)[::-1], hw)
        assert abs(exact - block.transfer(np.array([1j * warp]), omega)[0]) < 1e-9


def test_tracking_notch_discrete_form_follows_a_symbolic_speed():
    """The simulator discretises a tracking notch with the speed symbolic: the CasADi coefficients evaluate to
    the numeric ones at every speed, parked or tracking."""
    n = Notch(zeta=0.2, beta=1.1, frequency_hz=20.0, harmonic=2, depth=0.8)
    w = ca.SX.sym("w")
    b, a = n.discrete(1e4, w)
    f = ca.Function("f", [w], [ca.vertcat(*b), ca.vertcat(*a)])
    for rpm in (0.0, 300.0, 5000.0):
        omega = rpm * 2 * np.pi / 60
        bn, an = n.discrete(1e4, omega)
        got_b, got_a = (np.array(v, dtype=float).ravel() for v in f(omega))
        np.testing.assert_allclose(got_b, bn, rtol=1e-14)
        np.testing.assert_allclose(got_a, an, rtol=1e-14)
