"""Whirl classification and Campbell sweeps on a synthetic gyroscopic rotor with known whirl.

The rotor: tilt coordinates (theta_x, theta_y), spin about +z at omega, with the project's equations
(shfes_opt.components.rotor)

    It theta_x'' + c theta_x' + Ip omega theta_y' + k theta_x = 0,
    It theta_y'' + c theta_y' - Ip omega theta_x' + k theta_y = 0.

In phi = theta_x + j theta_y: It s^2 + (c - j Ip omega) s + k = 0. For c = 0 the forward mode (phi
turning with the spin) is at w_f = (Ip omega + sqrt((Ip omega)^2 + 4 It k)) / (2 It), tending to
(Ip/It) omega, and the backward one at w_b = (sqrt((Ip omega)^2 + 4 It k) - Ip omega) / (2 It).
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from matplotlib.figure import Figure
from numpy.testing import assert_allclose
from scipy.optimize import linear_sum_assignment

from shfes_opt.numerics.campbell import (
    BACKWARD,
    FORWARD,
    NONE,
    PLANAR,
    CampbellSweep,
    campbell_sweep,
    classify_whirl,
    whirl_direction,
)

IT, IP, K_TILT = 1.0, 2.0, 1.0e4  # [kg m^2], [kg m^2], [N m/rad]: Ip/It = 2 like the flywheel


def rotor_matrix(omega: float, c: float = 0.0) -> np.ndarray:
    """State (theta_x, theta_y, theta_x', theta_y') [rad, rad/s] at spin ``omega`` [rad/s]."""
    G = np.array([[0.0, IP], [-IP, 0.0]]) * omega
    A = np.zeros((4, 4))
    A[:2, 2:] = np.eye(2)
    A[2:, :2] = -K_TILT / IT * np.eye(2)
    A[2:, 2:] = -(c * np.eye(2) + G) / IT
    return A


def analytic_whirl_hz(omega: float) -> tuple[float, float]:
    root = math.sqrt((IP * omega) ** 2 + 4 * IT * K_TILT)
    return (IP * omega + root) / (2 * IT) / (2 * math.pi), (root - IP * omega) / (2 * IT) / (2 * math.pi)


# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("phase", [0.0, 0.7, -2.0])
def test_whirl_direction_circles_ellipses_and_phase(phase):
    rot = np.exp(1j * phase)  # eigenvectors are defined up to a complex factor
    assert whirl_direction(rot * 1.0, rot * -1j) == FORWARD  # x = cos, y = sin
    assert whirl_direction(rot * 1.0, rot * 1j) == BACKWARD  # x = cos, y = -sin
    assert whirl_direction(rot * 1.0, rot * 0.3) == PLANAR  # in-phase: a straight line
    # Ellipse a = 1, b = 0.3 rotated by 40 deg in the plane: signed axis ratio +0.3.
    a, b, psi = 1.0, 0.3, math.radians(40)
    X, Y = a, -1j * b
    Xr, Yr = math.cos(psi) * X - math.sin(psi) * Y, math.sin(psi) * X + math.cos(psi) * Y
    assert whirl_direction(rot * Xr, rot * Yr) == FORWARD
    assert whirl_direction(rot * Xr, rot * Yr, margin=0.35) == PLANAR
    assert whirl_direction(rot * np.conj(Xr), rot * np.conj(Yr)) == BACKWARD
    assert whirl_direction(0.0, 0.0) == NONE
    assert whirl_direction(1e-9, 1e-9j, atol=1e-6) == NONE


def test_whirl_direction_combines_pairs():
    # Tilt pair forward, translation pair weakly backward: the larger energy wins.
    assert whirl_direction([1.0, 0.1], [-1j, 0.1j]) == FORWARD
    with pytest.raises(ValueError, match="same shape"):
        whirl_direction([1.0, 2.0], [1.0])


@pytest.mark.parametrize("omega", [50.0, 300.0, 3000.0])
def test_gyroscopic_rotor_forward_mode_is_the_upper_one(omega):
    lam, V = np.linalg.eig(rotor_matrix(omega))
    labels = classify_whirl(lam, V, [(0, 1)])
    pos = lam.imag > 0
    f = lam.imag[pos] / (2 * np.pi)
    f_fwd, f_bwd = analytic_whirl_hz(omega)
    upper, lower = np.argmax(f), np.argmin(f)
    assert labels[pos][upper] == FORWARD and labels[pos][lower] == BACKWARD
    assert_allclose(f[upper], f_fwd, rtol=1e-9)
    assert_allclose(f[lower], f_bwd, rtol=1e-9)
    # The conjugate eigenvalues describe the same physical modes: same labels.
    neg = lam.imag < 0
    for lab, l_neg in zip(labels[neg], lam[neg]):
        assert lab == labels[np.argmin(np.abs(lam - np.conj(l_neg)))]


def test_forward_mode_tends_to_ip_over_it_times_spin():
    omega = 2e4  # (Ip omega)^2 >> 4 It k
    lam, V = np.linalg.eig(rotor_matrix(omega))
    labels = classify_whirl(lam, V, [(0, 1)])
    w_fwd = lam.imag[(labels == FORWARD) & (lam.imag > 0)]
    assert w_fwd.size == 1
    # w_f / omega = Ip/It + It k/(Ip omega^2) + ...: 2 + 1.25e-5 here.
    assert_allclose(w_fwd[0] / omega, IP / IT, rtol=1e-4)
    assert w_fwd[0] / omega > IP / IT


def test_classify_whirl_real_and_axial_modes():
    # Add an uncoupled axial state pair (z, z') and a real pole: both "none".
    A = np.zeros((7, 7))
    A[:4, :4] = rotor_matrix(500.0, c=1.0)
    A[4:6, 4:6] = [[0.0, 1.0], [-1e4, -2.0]]
    A[6, 6] = -50.0
    lam, V = np.linalg.eig(A)
    labels = classify_whirl(lam, V, [(0, 1)])
    axial = np.abs(np.abs(lam.imag) - math.sqrt(1e4 - 1.0)) < 1e-6
    assert np.all(labels[axial] == NONE)
    assert labels[np.argmin(np.abs(lam + 50.0))] == NONE
    assert set(labels[~axial & (lam.imag != 0)]) == {FORWARD, BACKWARD}
    with pytest.raises(ValueError, match="pairs"):
        classify_whirl(lam, V, [(0, 9)])


# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sweep() -> CampbellSweep:
    c = 2.0  # [N m s/rad]: zeta ~ c / (2 sqrt(k It)) = 0.01 at rest
    return campbell_sweep(
        np.linspace(0.0, 30000.0, 16),
        lambda omega: rotor_matrix(omega, c=c),
        [(0, 1)],
        metadata={"model": "synthetic gyroscopic rotor", "Ip_over_It": IP / IT, "c": np.float64(c)},
    )


def test_sweep_properties_against_analytic(sweep):
    assert sweep.eigenvalues.shape == (16, 4) and sweep.whirl.shape == (16, 4)
    lam = sweep.eigenvalues
    # Closed form: the roots of It s^2 + (c -+ j Ip omega) s + k = 0 (the module docstring's equation and its
    # conjugate), matched one-to-one to the sweep's eigenvalues.
    c = 2.0
    for i, rpm in enumerate(sweep.speeds_rpm):
        g = IP * rpm * 2 * np.pi / 60
        exact = np.concatenate([np.roots([IT, c - 1j * g, K_TILT]), np.roots([IT, c + 1j * g, K_TILT])])
        _, idx = linear_sum_assignment(np.abs(exact[:, None] - lam[i][None, :]))   # one-to-one (double at rest)
        assert_allclose(lam[i, idx], exact, rtol=1e-9)
        assert_allclose(sweep.frequencies_hz[i, idx], np.abs(exact.imag) / (2 * np.pi), rtol=1e-9)
        assert_allclose(sweep.damping_ratios[i, idx], -exact.real / np.abs(exact), rtol=1e-7)
        assert_allclose(sweep.max_real()[i], exact.real.max(), rtol=1e-7)
        assert_allclose(sweep.min_damping()[i], (-exact.real / np.abs(exact)).min(), rtol=1e-7)
    assert np.all(sweep.max_real() < 0)
    # At rest zeta = c / (2 sqrt(k It)) for both (degenerate) modes.
    assert_allclose(sweep.min_damping()[0], 2.0 / (2 * math.sqrt(K_TILT * IT)), rtol=1e-9)
    fwd = (sweep.whirl == FORWARD) & (lam.imag > 0)
    assert np.all(fwd[1:].sum(axis=1) == 1)  # exactly one forward mode at every nonzero speed
    with pytest.raises(AttributeError):
        sweep.speeds_rpm = np.zeros(3)  # frozen
    with pytest.raises(ValueError):
        sweep.eigenvalues[0, 0] = 0.0  # read-only arrays


def test_damping_ratio_of_hand_made_sweep():
    lam = np.array([[-1 + 10j, -1 - 10j, -5.0, 0.0]])
    sw = CampbellSweep(np.array([100.0]), lam, np.array([[FORWARD, FORWARD, NONE, NONE]]))
    assert_allclose(sw.damping_ratios[0], [1 / math.sqrt(101), 1 / math.sqrt(101), 1.0, 0.0], rtol=1e-15)
    assert sw.min_damping()[0] == 0.0
    assert_allclose(sw.min_damping(f_max_hz=1.0)[0], 0.0)  # real poles count (f = 0)
    with pytest.raises(ValueError, match="whirl labels"):
        CampbellSweep(np.array([1.0]), lam, np.array([["sideways"] * 4]))
    with pytest.raises(ValueError, match="shape"):
        CampbellSweep(np.array([1.0, 2.0]), lam, np.array([[NONE] * 4]))


def test_save_writes_parsable_files_atomically(sweep, tmp_path):
    cap = 40.0
    paths = sweep.save(tmp_path / "run", f_max_hz=cap)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["campbell.csv", "campbell.json", "campbell.npz"]
    with paths["csv"].open() as fh:
        rows = list(csv.DictReader(fh))
    keep = (sweep.eigenvalues.imag > 0) & (sweep.frequencies_hz <= cap)
    assert len(rows) == int(keep.sum()) > 0
    assert list(rows[0]) == ["speed_rpm", "re", "im", "f_hz", "zeta", "whirl"]
    first = sweep.eigenvalues[tuple(np.argwhere(keep)[0])]  # rows run speed by speed, column by column
    assert_allclose([float(rows[0]["re"]), float(rows[0]["im"])], [first.real, first.imag], rtol=1e-15)
    assert all(float(r["f_hz"]) <= cap and r["whirl"] in (FORWARD, BACKWARD, PLANAR, NONE) for r in rows)
    doc = json.loads(paths["json"].read_text())
    assert doc["metadata"]["model"] == "synthetic gyroscopic rotor" and doc["metadata"]["c"] == 2.0
    assert len(doc["summary"]) == 16
    assert_allclose([s["max_real_per_s"] for s in doc["summary"]], sweep.max_real(), rtol=1e-15)
    assert all(s["stable"] for s in doc["summary"])
    back = CampbellSweep.load(tmp_path / "run")
    assert_allclose(back.eigenvalues, sweep.eigenvalues, rtol=0, atol=0)
    assert np.array_equal(back.whirl, sweep.whirl) and back.metadata == doc["metadata"]
    sweep.save(tmp_path / "run")  # overwriting in place leaves no temporary files
    assert len(list((tmp_path / "run").iterdir())) == 3


def test_plots_return_figures_with_expected_artists(sweep, tmp_path):
    fig = sweep.plot_campbell(f_max_hz=200.0, harmonics=(1, 2, 3))
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert len(ax.get_lines()) == 3  # the 1x, 2x, 3x lines
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    shown = set(sweep.whirl[(sweep.eigenvalues.imag > 0) & (sweep.frequencies_hz <= 200.0)])
    groups = {FORWARD, BACKWARD} & shown | ({PLANAR} if shown & {PLANAR, NONE} else set())
    assert len(ax.collections) == len(groups)
    # At rest the two modes are degenerate, so LAPACK's basis there may add a "planar" entry.
    assert labels[:2] == ["forward whirl", "backward whirl"] and labels[-3:] == ["1x", "2x", "3x"]
    assert len(labels) == len(ax.collections) + 3
    # 2x line reaches 2 * 30000/60 = 1000 Hz at the top speed.
    assert_allclose(ax.get_lines()[1].get_ydata()[-1], 1000.0)
    fig.savefig(tmp_path / "campbell.png")

    fig = sweep.plot_damping(f_max_hz=200.0, zeta_floor=0.005)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]  # [1] is the colour bar
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "floor zeta = 0.005" in labels and "forward whirl" in labels
    assert_allclose(ax.get_lines()[0].get_ydata(), [0.005, 0.005])
    fig.savefig(tmp_path / "damping.png")
