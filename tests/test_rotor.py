"""Open-loop rotor physics against closed forms: negative-stiffness poles, the gyroscopic tilt pair, imbalance."""

from __future__ import annotations

import numpy as np
import pytest

from shfes_opt.components.rotor import imbalance_force, imbalance_phasor
from shfes_opt.units import RPM


def _nearest(poles: np.ndarray, target: complex) -> complex:
    return poles[np.argmin(np.abs(poles - target))]


def test_rigid_housing_unstable_poles_match_sqrt_kp_over_m(model, rigid_plant):
    """At standstill with a rigid housing and no current the rotor's poles are +-sqrt(|Kp|/m) (m s^2 = -Kp per axis)."""
    poles = rigid_plant.linearize(0.0).poles()
    kp, m = model.bearing.kp(), model.rotor.mass_matrix().diagonal()
    expected = np.sqrt(np.abs(kp) / m)          # [41.9, 41.9, 18.5, 18.5, 69.1] 1/s
    assert expected[4] == pytest.approx(69.1, abs=0.05) and expected[2] == pytest.approx(18.5, abs=0.05)
    unstable = np.sort(poles[poles.real > 1e-9].real)
    np.testing.assert_allclose(unstable, np.sort(expected), rtol=1e-6)
    for lam in expected:
        assert abs(_nearest(poles, -lam) + lam) < 1e-6 * lam


@pytest.mark.parametrize("speed_rpm", [100.0, 300.0, 404.0, 500.0, 2500.0, 5000.0])
def test_gyroscopic_tilt_pair_matches_closed_form(model, rigid_plant, speed_rpm):
    """It s^2 - j Ip w s - k = 0 (and its conjugate) for phi = theta_x + j theta_y, k = |Kp_tilt|."""
    w = speed_rpm * RPM
    it, ip = model.rotor.transverse_inertia_kg_m2, model.rotor.polar_inertia_kg_m2
    k = -model.bearing.kp_tilt_n_m_per_rad
    roots = np.roots([it, -1j * ip * w, -k])
    roots = np.concatenate([roots, roots.conj()])
    poles = rigid_plant.linearize(w).poles()
    for r in roots:
        got = _nearest(poles, r)
        assert abs(got - r) <= 1e-6 * abs(r), (speed_rpm, r, got)


def test_tilt_pair_gyroscopically_stabilised_above_405_rpm(model, rigid_plant):
    """The open-loop tilt pair is real below 2 sqrt(It k)/Ip (about 405 rpm) and imaginary above."""
    it, ip = model.rotor.transverse_inertia_kg_m2, model.rotor.polar_inertia_kg_m2
    k = -model.bearing.kp_tilt_n_m_per_rad
    w_crit = 2 * np.sqrt(it * k) / ip
    assert w_crit / RPM == pytest.approx(405, abs=2)
    tilt_scale = np.sqrt(k / it)
    below = rigid_plant.linearize(0.95 * w_crit).poles()
    above = rigid_plant.linearize(1.05 * w_crit).poles()
    # the eddy fits' own poles (real, open loop) are not the rotor's: leave them out of the window
    eddy = np.concatenate([f.poles for f in rigid_plant.eddy_fits.values()])
    rotor = lambda p: p[np.abs(p[:, None] - eddy[None, :]).min(axis=1) > 1e-6 * tilt_scale]  # noqa: E731
    near = lambda p: rotor(p)[np.abs(np.abs(rotor(p)) - tilt_scale) < 0.5 * tilt_scale]  # noqa: E731
    assert near(below).real.max() > 0.1 * tilt_scale
    assert abs(near(above).real).max() < 1e-6 * tilt_scale


def test_nutation_is_forward_whirl(model, rigid_plant):
    """At 5000 rpm the fast tilt mode sits near +w Ip/It (about 164.8 Hz) and whirls with the spin."""
    w = 5000 * RPM
    lin = rigid_plant.linearize(w)
    lam, vec = np.linalg.eig(lin.A)
    nut = w * model.rotor.polar_inertia_kg_m2 / model.rotor.transverse_inertia_kg_m2
    assert nut / (2 * np.pi) == pytest.approx(164.8, abs=0.2)
    k = np.argmin(np.abs(lam - 1j * nut))
    assert abs(lam[k] - 1j * nut) < 0.01 * nut        # stiffness shifts it by less than 1 %
    q = rigid_plant.layout["rotor_q"]
    tx, ty = vec[q][0, k], vec[q][1, k]
    # forward: theta_x = cos(wt), theta_y = sin(wt)  <=>  theta_y / theta_x = -j for the +j eigenvalue
    assert abs(ty / tx - (-1j)) < 1e-3


def test_imbalance_force_is_m_e_w2_rotating_forward(model):
    r = model.rotor
    w = 5000 * RPM
    assert r.eccentricity_m == pytest.approx(2.5e-3 / w)
    f = imbalance_force(r, np.array([0.0, np.pi / 2]), w)
    amp = r.mass_kg * r.eccentricity_m * w**2            # ~7.1 kN at 5000 rpm with G2.5
    assert amp == pytest.approx(7125, rel=1e-3)
    np.testing.assert_allclose(f[0], [0, 0, amp, 0, 0], atol=1e-9 * amp)
    np.testing.assert_allclose(f[1], [0, 0, 0, amp, 0], atol=1e-9 * amp)


def test_imbalance_phasor_is_the_rotating_force_of_eq_14(model):
    """Re(F exp(j phi)) is m e w^2 [0, 0, cos phi, sin phi, 0] at every spin angle phi."""
    r = model.rotor
    w = 4000 * RPM
    amp = r.mass_kg * r.eccentricity_m * w**2
    phi = np.linspace(0.0, 2 * np.pi, 7)
    f = np.real(imbalance_phasor(r, w)[None, :] * np.exp(1j * phi)[:, None])
    ref = np.zeros((phi.size, 5))
    ref[:, 2], ref[:, 3] = amp * np.cos(phi), amp * np.sin(phi)
    np.testing.assert_allclose(f, ref, rtol=0, atol=1e-12 * amp)
    np.testing.assert_allclose(f, imbalance_force(r, phi, w), rtol=0, atol=1e-12 * amp)
