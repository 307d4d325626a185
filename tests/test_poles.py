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


def test_the_branch_cut_damping_separates_the_eddy_fit_from_vibration(model):
    """Closed forms on either side of the cut: the Pade dead time's pair (s T)^2/12 + s T/2 + 1 has damping
    3/sqrt(12) = 0.866 and a Butterworth pair 0.707 (vibration); the default model's fitted eddy poles, the
    fractional response's stand-ins for its branch cut, are real and negative (damping 1: not vibration)."""
    from shfes_opt.components.bearing import GROUPS
    from shfes_opt.components.eddy import fit_eddy
    from shfes_opt.numerics.poles import BRANCH_CUT_DAMPING, oscillatory

    t = 1.5e-4
    pade = np.roots([t**2 / 12, t / 2, 1.0])
    assert_allclose(damping_ratios(pade), np.sqrt(3) / 2, rtol=1e-12)
    assert np.all(oscillatory(pade)) and np.sqrt(3) / 2 < BRANCH_CUT_DAMPING < 1.0
    w = 2 * np.pi * 150.0
    assert np.all(oscillatory(np.roots([1.0, np.sqrt(2) * w, w**2])))
    assert not np.any(oscillatory(np.roots([1.0, 2 * 0.95 * w, w**2])))
    # an unstable real pole and one at the origin are not branch-cut stand-ins: they count
    np.testing.assert_array_equal(oscillatory(np.array([-3.0, 0.0, 2.0])), [False, True, True])
    for g in GROUPS:
        fit = fit_eddy(model.bearing.eddy(g))
        assert fit.order > 0 and not np.any(oscillatory(fit.poles)), g
