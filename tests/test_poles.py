"""The shared pole conventions against closed forms."""

import numpy as np
from numpy.testing import assert_allclose

from shfes_opt.numerics.poles import damping_ratios, eigenvalues


def test_damping_ratio_of_a_second_order_pair_is_its_zeta():
    # s^2 + 2 zeta w s + w^2 has poles -zeta w +- j w sqrt(1 - zeta^2), whose ratio -Re/|lambda| is zeta.
    w = 2 * np.pi * 37.0
    for zeta in (0.0, 0.003, 0.2, 0.999):
        lam = np.roots([1.0, 2 * zeta * w, w**2])
        assert_allclose(damping_ratios(lam), [zeta, zeta], atol=1e-12)
    assert_allclose(damping_ratios(np.array([-5.0, 3.0])), [1.0, -1.0], rtol=0, atol=0)


def test_a_pole_at_the_origin_takes_the_given_value():
    assert damping_ratios(np.array([0j]))[0] == 0.0
    assert damping_ratios(np.array([0j]), at_origin=1.0)[0] == 1.0


def test_eigenvalues_are_sorted_by_real_then_imaginary_part():
    # Companion matrix of (s + 2)(s^2 + 2 s + 5)(s - 1): roots -2, -1 +- 2j, 1.
    A = np.diag([1.0, 1.0, 1.0], -1)
    A[0] = -np.poly([-2.0, -1 + 2j, -1 - 2j, 1.0]).real[1:]
    assert_allclose(eigenvalues(A), [-2.0, -1 - 2j, -1 + 2j, 1.0], atol=1e-12)
