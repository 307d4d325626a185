"""Verdicts on the exact (unfitted) eddy response: a closed-form case solved independently, the argument-principle
count against fits of order 16, the baselines' verdicts unchanged from fit order 6 to 12 and with the full
(unreduced) housing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import fsolve

from shfes_opt.analysis.metrics import modal_form_of, speed_metrics
from shfes_opt.components.eddy import fit_eddy, target_response
from shfes_opt.numerics.modal import modal_form
from shfes_opt.system.closedloop import (
    LIN_INPUTS,
    LIN_OUTPUTS,
    LinearClosedLoop,
    build_closed_loop,
)
from shfes_opt.system.exact_eddy import EddyDifference, exact_verdict
from shfes_opt.system.plant import build_plant
from shfes_opt.units import RPM

W5000 = 5000 * RPM


def _oscillator(fit, w0: float, c: float, g: float) -> LinearClosedLoop:
    """x'' + c x' + w0^2 x = g F(s) x' : a velocity feedback through the eddy response on channel theta_x.

    States [x, v, eddy fit states]; the eddy block's input is v (the 'coil current'), its output the force."""
    n_e = fit.order
    n = 2 + n_e
    a = np.zeros((n, n))
    a[0, 1] = 1.0
    a[1, 0], a[1, 1] = -w0**2, -c + g * fit.D[0, 0]
    a[1, 2:] = g * fit.C[0]
    a[2:, 1] = fit.B[:, 0]
    a[2:, 2:] = fit.A
    b = np.zeros((n, 5 * len(LIN_INPUTS)))
    b[1, 5 * LIN_INPUTS.index("d_eddy")] = g                     # the perturbation adds to the eddy output
    cmat = {k: np.zeros((5, n)) for k in LIN_OUTPUTS}
    cmat["i_coil"][0, 1] = 1.0
    dmat = {k: np.zeros((5, b.shape[1])) for k in LIN_OUTPUTS}
    return LinearClosedLoop(0.0, a, b, cmat, dmat)


@pytest.mark.parametrize("c, expect_unstable", [(1.2, False), (0.5, True)])
def test_closed_form_oscillator(model, c, expect_unstable):
    """The exact root of s^2 + c s + w0^2 - g s F(s) = 0, solved by scipy from the fitted root, against the
    Newton refinement; the unstable count against the sign of that root. A coarse order-3 fit is used, so
    fitted and exact roots differ visibly."""
    params = dataclasses.replace(model.bearing.eddy("tilt"), fit_order=3)
    fit = fit_eddy(params)
    w0, g = 2 * np.pi * 20.0, 1.0
    lin = _oscillator(fit, w0, c, g)
    res = exact_verdict(lin, modal_form(lin.A), {"tilt": fit, "radial": fit, "axial": fit}, 0.0)
    par = fit.params.model_parameters()

    def char(z):
        s = z[0] + 1j * z[1]
        f = 1.0 / (1.0 + (s / (2 * np.pi * par["fc_hz"])) ** par["alpha"])      # the fractional model, by hand
        v = s**2 + c * s + w0**2 - g * s * f
        return [v.real, v.imag]

    fitted = res.fitted_roots[np.argmin(np.abs(res.fitted_roots - 1j * w0))]
    ref = complex(*fsolve(char, [fitted.real, fitted.imag], xtol=1e-14))
    got = res.roots[np.argmin(np.abs(res.roots - ref))]
    assert abs(got - ref) < 1e-8 * abs(ref)
    assert abs(fitted - ref) > 1e-4                               # the order-3 fit is visibly off
    assert (ref.real > 0) == expect_unstable
    assert res.unstable_count == (2 if expect_unstable else 0)


def test_eddy_difference_vanishes_at_dc_and_matches_the_fit_error(plant):
    df = EddyDifference(plant.eddy_fits)
    assert np.abs(df(np.array([0.0]))).max() < 1e-12              # both unit DC gain
    f = np.array([0.95, 60.0, 165.0])
    fit = plant.eddy_fits["tilt"]
    np.testing.assert_allclose(df(2j * np.pi * f)[:, 0], target_response(fit.params, f) - fit.response(f),
                               rtol=1e-9, atol=1e-15)


def _strip_notches(ctrl):
    stages = {g: tuple(s for s in st if type(s).__name__ != "Notch") for g, st in ctrl.stages.items()}
    return dataclasses.replace(ctrl, stages=stages)


@pytest.fixture(scope="module")
def plants_by_order(model):
    return {n: build_plant(model.with_eddy_order(n)) for n in (6, 8, 10, 12, 16)}


def test_siso_verdict_is_the_same_for_fit_orders_6_to_12_and_exact(plants_by_order, siso):
    """The paper's SISO case: the nutation is unstable at 2500 and 5000 rpm whatever the fit order, and the
    exact-eddy roots agree across orders to 1e-8 (they do not depend on the fit at all)."""
    for rpm in (2500.0, 5000.0):
        exact = []
        for n in (6, 8, 10, 12):
            m = speed_metrics(build_closed_loop(plants_by_order[n], siso), rpm, exact=True, steady=False)
            assert m.max_real_part > 1.0 and m.exact.unstable_count == 2 and m.exact.agrees
            exact.append(m.exact.max_real_part)
        assert np.ptp(exact) < 1e-8 * abs(exact[0])


def test_order_6_artefact_is_corrected_by_the_exact_response(plants_by_order, siso):
    """Without its notches the decentralised loop at 5000 rpm is unstable with the order-6 fit (a 0.95 Hz
    backward whirl, +0.027 1/s) and stable with the exact response and with every fit of order 8 or more;
    the exact root lies where the order-16 fit's converges."""
    ctrl = _strip_notches(siso)
    m6 = speed_metrics(build_closed_loop(plants_by_order[6], ctrl), 5000.0, exact=True, steady=False)
    assert m6.max_real_part > 0.01 and m6.exact.fitted_unstable_count == 2
    assert m6.exact.unstable_count == 0 and not m6.exact.agrees and m6.exact.max_real_part < -0.01
    m16 = speed_metrics(build_closed_loop(plants_by_order[16], ctrl), 5000.0, exact=True, steady=False)
    lam16 = m16.poles[np.argmax(m16.poles.real)]
    ex = m6.exact.roots[np.argmin(np.abs(m6.exact.roots - lam16))]
    assert abs(ex - lam16) < 1e-4 and abs(ex - m16.exact.roots[np.argmin(np.abs(m16.exact.roots - ex))]) < 1e-8
    for n in (8, 10, 12):
        assert speed_metrics(build_closed_loop(plants_by_order[n], ctrl), 5000.0).max_real_part < 0


@pytest.mark.parametrize("rpm", [0.0, 3000.0, 4250.0])
def test_argument_principle_count_against_order_16(plants_by_order, siso, plant, rpm):
    """Unstable counts of the SISO case (0, 4 and 6 at these speeds: nutation and notches on housing modes)
    from the order-10 model's exact count against the order-16 fit's eigenvalues."""
    m = speed_metrics(build_closed_loop(plant, siso), rpm, exact=True, steady=False)
    m16 = speed_metrics(build_closed_loop(plants_by_order[16], siso), rpm, exact=False, steady=False)
    assert m.exact.unstable_count == int(np.sum(m16.poles.real > 0))


def test_mimo_baseline_exact_and_fitted_agree(cl_mimo):
    lin = cl_mimo.linearize(W5000)
    res = exact_verdict(lin, modal_form_of(cl_mimo, lin), cl_mimo.plant.eddy_fits, 5000.0)
    assert res.unstable_count == 0 and res.agrees and res.consistent and res.max_real_part < -1.0


def test_verdicts_survive_the_full_housing(model, plant, siso, mimo):
    """The reduction cutoff: the full 144-DOF housing (392 states with the SISO case) against the reduced one,
    exact eddy response: the same unstable nutation for SISO, the same stable MIMO loop, to 1e-4 1/s."""
    full = build_plant(model.with_options(housing="full"))
    for ctrl, rpm in ((siso, 2500.0), (siso, 5000.0), (mimo, 5000.0)):
        a = speed_metrics(build_closed_loop(full, ctrl), rpm, exact=True, steady=False).exact
        b = speed_metrics(build_closed_loop(plant, ctrl), rpm, exact=True, steady=False).exact
        assert a.unstable_count == b.unstable_count and abs(a.max_real_part - b.max_real_part) < 1e-4


def _blocks(cl, rpm, theta=None):
    """The eddy channel's symmetry blocks of a closed loop at ``rpm``, with ``w_max`` as the verdict takes it."""
    from shfes_opt.system.exact_eddy import _Block

    lin = cl.linearize(rpm * RPM, theta)
    form = modal_form_of(cl, lin)
    tr = form.transfer(lin.C["i_coil"], lin.B[:, lin.input_slice("d_eddy")])
    df = EddyDifference(cl.plant.eddy_fits)
    w_max = 1e3 * float(np.abs(form.poles()).max())
    return [(_Block(tr, k, df), blk.paired) for k, blk in enumerate(form.blocks)], df, w_max


@pytest.mark.parametrize("order", [3, 10])
def test_eddy_difference_bound_holds_between_samples(model, order):
    """EddyDifference.bound against |dF(jw)| sampled densely inside each interval (finite ones and both tails),
    for the default fit and a coarse order-3 one (a larger dF): never exceeded, and finite everywhere (the
    certificate's use of it is tested below)."""
    fits = {g: fit_eddy(dataclasses.replace(model.bearing.eddy(g), fit_order=order))
            for g in ("tilt", "radial", "axial")}
    df = EddyDifference(fits)
    edges = np.geomspace(1e-3, 1e8, 121)
    a, b = np.r_[0.0, edges[:-1], 1e8], np.r_[1e-3, edges[1:], np.inf]
    ub = df.bound(a, b)
    for i in range(a.size):
        hi = b[i] if np.isfinite(b[i]) else 1e12
        w = np.r_[np.linspace(a[i], hi, 400), np.geomspace(max(a[i], 1e-9), hi, 400)]
        got = np.abs(df(1j * w)).max()
        assert got <= ub[i], (a[i], b[i], got, ub[i])
    assert np.isfinite(ub).all()


def test_small_gain_proves_the_robust_schedule_count_and_agrees_with_the_winding(plant):
    """The committed robust schedule at 2500, 3750 and 5000 rpm: every visible block's bound of ||dF H|| proven
    below 1, the sampled ||dF(jw) H(jw)|| below it, and the winding that the proof replaces zero."""
    from shfes_opt.system.exact_eddy import _winding, small_gain
    from shfes_opt.workflows.common import as_schedule

    sched = as_schedule("results/schedule-2500-5000-robust/schedule.json")
    cl = build_closed_loop(plant, sched.structure)
    for rpm in (2500.0, 3750.0, 5000.0):
        blocks, df, w_max = _blocks(cl, rpm, sched.theta(rpm))
        for blk, paired in blocks:
            if not (blk.weight > 0).any():
                continue
            bound = small_gain(blk, w_max, symmetric=not paired)
            assert bound < 1.0
            w = np.geomspace(1e-2, 1e6, 3000)
            w = np.r_[-w[::-1], w] if paired else w
            h = (1.0 / (1j * w[:, None] - blk.lam[None, :])) @ blk._xy
            r = blk._e.shape[1]
            m = (df(1j * w) @ blk._ee).reshape(-1, r, r) @ h.reshape(-1, r, r)
            assert np.linalg.norm(m, 2, axis=(1, 2)).max() < bound
            assert abs(_winding(blk, w_max, symmetric=not paired)) < 1e-9


def test_small_gain_fails_where_the_fit_changes_the_count(plants_by_order, siso):
    """The order-6 artefact (fitted unstable, exact stable: chi winds twice) cannot be proven by the bound, which
    would prove the winding zero; the verdict then comes from the sampled winding (the count above)."""
    from shfes_opt.system.exact_eddy import _winding, small_gain

    cl = build_closed_loop(plants_by_order[6], _strip_notches(siso))
    blocks, _, w_max = _blocks(cl, 5000.0)
    turns = {paired: _winding(blk, w_max, symmetric=not paired) for blk, paired in blocks if (blk.weight > 0).any()}
    assert any(abs(t) > 0.5 for t in turns.values())
    for blk, paired in blocks:
        if (blk.weight > 0).any() and abs(turns[paired]) > 0.5:
            assert small_gain(blk, w_max, symmetric=not paired) >= 1.0
