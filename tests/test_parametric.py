"""The parametric loop (shfes_opt.system.parametric): one build for the whole uncertainty box, checked against the
rebuilt plant of each draw (uncertainty.apply + build_plant + build_closed_loop) and against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import named_file
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.parametric import (
    FitBoundsError,
    ParametricLoop,
    build_parametric_loop,
)
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.derivatives import LoopDerivatives
from shfes_opt.tuning.goals import CaseEval, MinDamping
from shfes_opt.units import RPM

SPEEDS_RPM = (0.0, 5000.0)
EXACT_KEYS = ("bearing.kp_tilt_n_m_per_rad", "bearing.ki_radial_n_per_a", "amplifier.tilt.inductance_h",
              "amplifier.axial.resistance_ohm", "sensor.sensitivity_factor", "rotor.transverse_inertia_kg_m2",
              "housing.damping_zeta_1", "housing.damping_zeta_2", "housing.damping_floor_zeta")
HOUSING_KEYS = ("housing.i_beam_stiffness_factor", "housing.solid_stiffness_factor", "housing.added_mass_kg")
#: Closed-loop poles below 1 kHz, parametric against rebuilt, at the housing corners: the measured worst
#: (test_housing_corners_poles, tune-5000 at 0 and 5000 rpm) is 6.1e-4 of |lambda| and 5.5e-4 in damping ratio;
#: the bounds are about twice that. A damping error of 5.5e-4 is 11 % of the 0.005 floor: a draw within that of
#: the floor can get another damping verdict on the parametric loop than on its rebuilt plant.
POLE_RTOL = 1e-3
DAMPING_ATOL = 1e-3


@pytest.fixture(scope="module")
def setup():
    unc = load_uncertainty(named_file("tuning/uncertainty.toml"))
    model = load_model(unc.model_path())
    ctrl = load_controller(named_file("results/tune-5000/controller.toml"))
    return unc, model, ctrl, build_parametric_loop(model, unc, ctrl)


def _rebuilt(unc, ctrl, x):
    return build_closed_loop(build_plant(unc.apply(unc.model_path(), x, "test")), ctrl)


def _point(unc, **keys) -> np.ndarray:
    x = unc.nominal()
    for k, v in keys.items():
        x[unc.keys.index(k)] = v
    return x


def _assert_same_linearisation(a, b):
    assert a.A.shape == b.A.shape
    for m, n in [(a.A, b.A), (a.B, b.B)] + [(a.C[k], b.C[k]) for k in a.C] + [(a.D[k], b.D[k]) for k in a.D]:
        np.testing.assert_allclose(m, n, rtol=0, atol=1e-10 * max(np.abs(n).max(), 1e-300))


def test_nominal_equals_rebuilt(setup):
    unc, model, ctrl, pl = setup
    assert isinstance(pl, ParametricLoop) and pl.n_x == len(unc.keys) == 26
    ref = build_closed_loop(build_plant(model), ctrl)
    at = pl.at(unc.nominal())
    assert at.plant.model.housing == model.housing
    for rpm in SPEEDS_RPM:
        _assert_same_linearisation(at.linearize(rpm * RPM), ref.linearize(rpm * RPM))
        _assert_same_linearisation(pl.cl.linearize(rpm * RPM, pl.theta(ctrl.pack(), unc.nominal())),
                                   ref.linearize(rpm * RPM))


def test_controller_theta_alone_refused(setup):
    _unc, _model, ctrl, pl = setup
    with pytest.raises(ValueError, match="does not fit"):
        pl.cl.linearize(0.0)
    with pytest.raises(ValueError, match="does not fit"):
        pl.cl.linearize(0.0, ctrl.pack())


def test_exact_keys_corner_equals_rebuilt(setup):
    unc, _model, ctrl, pl = setup
    lo, hi = unc.lo, unc.hi
    x = unc.nominal()
    for j, k in enumerate(EXACT_KEYS):                  # alternate ends: a corner of the exact keys
        i = unc.keys.index(k)
        x[i] = hi[i] if j % 2 == 0 else lo[i]
    at, ref = pl.at(x), _rebuilt(unc, ctrl, x)
    assert at.plant.model.rotor == ref.plant.model.rotor
    for rpm in SPEEDS_RPM:
        _assert_same_linearisation(at.linearize(rpm * RPM), ref.linearize(rpm * RPM))


def _poles_below(lin, f_hz=1000.0):
    """The oscillatory poles below ``f_hz`` (damping under 0.9: the eddy fits' real stand-ins for the fractional
    response's branch cut, which a refit moves freely, are left out, as the check's exact-eddy verdict does)."""
    lam = np.linalg.eigvals(lin.A)
    lam = lam[(np.abs(lam) < 2 * np.pi * f_hz) & (lam.imag >= 0)]
    return lam[-lam.real / np.abs(lam) < 0.9]


def _compare_poles(a, b):
    """Worst relative pole distance and damping difference, each pole of ``b`` to its nearest in ``a``."""
    rel, dz = 0.0, 0.0
    for lam in b:
        near = a[np.argmin(np.abs(a - lam))]
        rel = max(rel, abs(near - lam) / abs(lam))
        dz = max(dz, abs(-near.real / abs(near) + lam.real / abs(lam)))
    return rel, dz


@pytest.mark.slow
@pytest.mark.parametrize("corner", [0, 3, 5, 7])
def test_housing_corners_poles(setup, corner):
    unc, _model, ctrl, pl = setup
    x = unc.corners(list(HOUSING_KEYS))[corner]
    at, ref = pl.at(x), _rebuilt(unc, ctrl, x)
    for rpm in SPEEDS_RPM:
        rel, dz = _compare_poles(_poles_below(at.linearize(rpm * RPM)), _poles_below(ref.linearize(rpm * RPM)))
        print(f"housing corner {x[[unc.keys.index(k) for k in HOUSING_KEYS]]} {rpm:g} rpm: rel {rel:.2e}, dzeta {dz:.2e}")
        assert rel < POLE_RTOL and dz < DAMPING_ATOL


#: The fixed-pole eddy fit's loop against the refitted plant's, as measured (docs/robustness.md), by datum corner
#: and speed: (0.8, 1.1) 2.7e-2 of |lambda| and 1.0e-2 in damping at 0 rpm, 0.55 and 0.13 at 5000 rpm;
#: (1.2, 0.9) 6.1e-4 / 5.6e-4 at 0 rpm, 2.6e-3 / 1.0e-3 at 5000 rpm. The bounds are those figures rounded up: this
#: test records how far the approximation is off (it fails if it gets worse), it does not make it good. At (0.8,
#: 1.1) and speed it is no approximation of the plant at all: the reason the parametric loop only proposes plants
#: and every verdict is the rebuilt plant's. Which fit is nearer the exact response is not yet resolved.
EDDY_POLE_RTOL = {((0.8, 1.1), 0.0): 3e-2, ((0.8, 1.1), 5000.0): 0.6,
                  ((1.2, 0.9), 0.0): 1e-3, ((1.2, 0.9), 5000.0): 3e-3}
EDDY_DAMPING_ATOL = {((0.8, 1.1), 0.0): 1.1e-2, ((0.8, 1.1), 5000.0): 0.14,
                     ((1.2, 0.9), 0.0): 1e-3, ((1.2, 0.9), 5000.0): 1.1e-3}


@pytest.mark.slow
@pytest.mark.parametrize("ends", [(0.8, 1.1), (1.2, 0.9)])
def test_eddy_corners_poles(setup, ends):
    """Tilt datum corners whose fixed-pole fit meets the model's bounds: poles within the documented error of the
    refitted plant's."""
    unc, _model, ctrl, pl = setup
    x = _point(unc, **{"bearing.eddy.tilt.datum_phase_deg": ends[0], "bearing.eddy.tilt.datum_magnitude": ends[1]})
    at, ref = pl.at(x), _rebuilt(unc, ctrl, x)
    for rpm in SPEEDS_RPM:
        a, b = at.linearize(rpm * RPM), ref.linearize(rpm * RPM)
        rel, dz = _compare_poles(_poles_below(a), _poles_below(b))
        print(f"eddy corner {ends} {rpm:g} rpm: rel {rel:.2e}, dzeta {dz:.2e}")
        assert rel < EDDY_POLE_RTOL[ends, rpm] and dz < EDDY_DAMPING_ATOL[ends, rpm]


def test_eddy_fit_outside_bounds_refused(setup):
    unc, _model, _ctrl, pl = setup
    x = _point(unc, **{"bearing.eddy.tilt.datum_phase_deg": 0.8, "bearing.eddy.tilt.datum_magnitude": 0.9})
    with pytest.raises(FitBoundsError, match="tilt"):
        pl.at(x)
    assert pl.at(x, strict=False).plant.eddy_fits["tilt"].meets_bounds is False


@pytest.fixture(scope="module")
def derivs(setup):
    return LoopDerivatives(setup[3].cl)


def _mixed_point(unc):
    rng = np.random.default_rng(3)
    return unc.lo + rng.uniform(0.2, 0.8, len(unc.keys)) * (unc.hi - unc.lo)


@pytest.mark.slow
def test_matrix_derivatives_against_central_differences(setup, derivs):
    unc, _model, ctrl, pl = setup
    x = _mixed_point(unc)
    th = pl.theta(ctrl.pack(), x)
    omega = 5000 * RPM
    d = derivs(omega, th)
    n_c = pl.n_controller_theta
    for j in range(pl.n_x):
        h = 1e-5 * (unc.hi[j] - unc.lo[j])
        tp, tm = th.copy(), th.copy()
        tp[n_c + j] += h
        tm[n_c + j] -= h
        lp, lm = pl.cl.linearize(omega, tp), pl.cl.linearize(omega, tm)
        for name, fd in (("A", (lp.A - lm.A) / (2 * h)), ("B", (lp.B - lm.B) / (2 * h)),
                         ("C_e", (lp.C["e"] - lm.C["e"]) / (2 * h))):
            sd = d[name]
            exact = np.zeros(sd.shape)
            sel = sd.par == n_c + j
            np.add.at(exact, (sd.rows[sel], sd.cols[sel]), sd.values[sel])
            scale = max(np.abs(exact).max(), np.abs(fd).max(), 1e-300)
            assert np.abs(exact - fd).max() <= 1e-5 * scale, (unc.keys[j], name)


@pytest.mark.slow
def test_pole_derivative_against_central_differences(setup, derivs):
    """d(damping goal)/dx through CaseEval and MinDamping, against central differences of the goal."""
    unc, _model, ctrl, pl = setup
    x = _mixed_point(unc)
    omega = 5000 * RPM
    goal = MinDamping(floor=0.005, rigid_floor=0.005)

    def value(th):
        lin = pl.cl.linearize(omega, th)
        ev = CaseEval("t", 5000.0, pl.cl, lin, modal_form_of(pl.cl, lin), derivs(omega, th), th.size)
        return goal.evaluate(ev)

    th = pl.theta(ctrl.pack(), x)
    _v, g = value(th)
    n_c = pl.n_controller_theta
    for key in ("housing.i_beam_stiffness_factor", "bearing.kp_tilt_n_m_per_rad", "amplifier.tilt.inductance_h",
                "bearing.eddy.tilt.datum_phase_deg", "housing.damping_floor_zeta"):
        j = unc.keys.index(key)
        h = 1e-5 * (unc.hi[j] - unc.lo[j])
        tp, tm = th.copy(), th.copy()
        tp[n_c + j] += h
        tm[n_c + j] -= h
        fd = (value(tp)[0] - value(tm)[0]) / (2 * h)
        np.testing.assert_allclose(g[:, n_c + j], fd, rtol=1e-4, atol=1e-6 * np.abs(g).max(), err_msg=key)
