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


# ---------------------------------------------------------------- order chosen by the error bounds (issue 6)
GROUPS = ("tilt", "radial", "axial")


def errors_on(fit, f_hz):
    """Max phase error [deg] and max | |fit|/|target| - 1 | on `f_hz`, from the matrices and Cole-Cole."""
    p = fit.params
    alpha, fc = calibrate_fractional(p.datum_frequency_hz, p.datum_magnitude, p.datum_phase_deg)
    ratio = freqresp(fit, f_hz) / cole_cole(f_hz, alpha, fc)
    return np.max(np.abs(np.degrees(np.angle(ratio)))), np.max(np.abs(np.abs(ratio) - 1.0))


def offset_grid(p):
    """1999 log-spaced frequencies halfway between the 2000 check frequencies: none is a check or fit sample."""
    f = p.check_frequencies_hz()
    return np.sqrt(f[:-1] * f[1:])


@pytest.fixture(scope="module")
def chosen_fits(model):
    return {g: fit_eddy(model.bearing.eddy(g)) for g in GROUPS}


def test_model_file_states_bounds_not_order(model):
    for g in GROUPS:
        p = model.bearing.eddy(g)
        assert p.fit_order is None and p.has_bounds() and p.fit_max_order >= 1
        assert p.fit_max_phase_error_deg < 0.375  # the order-6 precession-band error that flipped a verdict


@pytest.mark.parametrize("group", GROUPS)
def test_chosen_fit_meets_bounds_on_independent_grids(chosen_fits, group):
    fit = chosen_fits[group]
    p = fit.params
    assert fit.chosen_by_bounds and fit.meets_bounds
    assert fit.max_phase_error_deg <= p.fit_max_phase_error_deg
    assert fit.max_magnitude_error <= p.fit_max_magnitude_error
    # The reported errors are the check grid's, recomputed here from the matrices and an independent target.
    ph, mag = errors_on(fit, p.check_frequencies_hz())
    assert fit.max_phase_error_deg == pytest.approx(ph, rel=1e-6)
    assert fit.max_magnitude_error == pytest.approx(mag, rel=1e-6)
    # Between the check frequencies, over the whole band, and densely on the low band (0.1-3 Hz) and the
    # precession band (0.58-0.95 Hz).
    for f in (offset_grid(p), np.geomspace(0.1, 3.0, 1501), np.geomspace(0.58, 0.95, 301)):
        ph, mag = errors_on(fit, f)
        assert ph <= p.fit_max_phase_error_deg and mag <= p.fit_max_magnitude_error, (f[0], ph, mag)
    # The loop's state budget: each order costs 5 closed-loop states.
    assert 1 <= fit.order <= 10


@pytest.mark.parametrize("group", GROUPS)
def test_chosen_order_is_minimal(chosen_fits, group):
    fit = chosen_fits[group]
    p = fit.params
    if fit.order == 1:
        return
    lower = fit_eddy(dataclasses.replace(p, fit_order=fit.order - 1))
    assert lower.order == fit.order - 1 and not lower.chosen_by_bounds
    assert lower.meets_bounds is False
    ph, mag = errors_on(lower, p.check_frequencies_hz())
    assert ph > p.fit_max_phase_error_deg or mag > p.fit_max_magnitude_error


def test_error_falls_with_order_on_check_grid():
    # Measured (tilt datum): phase 0.41, 0.15, 0.053, 0.0044 deg and magnitude 9.9e-3, 3.9e-3, 5.0e-4, 1.7e-4
    # at orders 6, 8, 10, 12.
    fits = [fit_eddy(params(order=n)) for n in (6, 8, 10, 12)]
    for lo, hi in zip(fits[:-1], fits[1:]):
        assert hi.max_phase_error_deg < 0.7 * lo.max_phase_error_deg
        assert hi.max_magnitude_error < 0.7 * lo.max_magnitude_error
    # Order 6's phase error in the precession band, where it flipped a verdict.
    ph6, _ = errors_on(fits[0], np.geomspace(0.58, 0.95, 301))
    assert ph6 == pytest.approx(0.375, abs=0.01)


def test_unmeetable_bound_raises_naming_bounds_and_best():
    p = params(order=None, fit_max_phase_error_deg=1e-4, fit_max_magnitude_error=1e-3, fit_max_order=5)
    with pytest.raises(ValueError, match=r"max_phase_error_deg = 0\.0001 .*max_magnitude_error = 0\.001") as info:
        fit_eddy(p)
    msg = str(info.value)
    assert "\n" not in msg and "1..5" in msg and "best reached" in msg
    best = fit_eddy(params(order=5))
    assert f"{best.max_phase_error_deg:.3g} deg (order 5)" in msg


def test_fixed_order_reports_bounds(model):
    fit = fit_eddy(dataclasses.replace(model.bearing.eddy("tilt"), fit_order=6))
    assert fit.order == 6 and not fit.chosen_by_bounds and fit.meets_bounds is False
    sm = json.loads(json.dumps(fit.summary()))
    assert sm["order_chosen_by"] == "fixed" and sm["meets_bounds"] is False
    assert sm["bound_max_phase_error_deg"] == model.bearing.eddy_tilt.fit_max_phase_error_deg
    assert sm["bound_max_magnitude_error"] == model.bearing.eddy_tilt.fit_max_magnitude_error
    assert sm["max_phase_error_deg"] == fit.max_phase_error_deg and sm["n_check"] == 2000
    assert fit_eddy(params()).meets_bounds is None  # no bounds given


@pytest.mark.parametrize("order", [6, 8, 10, 12])
def test_with_eddy_order_forces_every_group(model, order):
    forced = model.with_eddy_order(order)
    for g in GROUPS:
        fit = fit_eddy(forced.bearing.eddy(g))
        assert fit.order == order and not fit.chosen_by_bounds
        assert forced.bearing.eddy(g).fit_max_phase_error_deg == model.bearing.eddy(g).fit_max_phase_error_deg
    back = forced.with_eddy_order(None)
    assert back.bearing == model.bearing


@pytest.mark.parametrize("order", [0, -1, 6.0, True, 31])
def test_with_eddy_order_refuses_bad_order(model, order):
    with pytest.raises(ValueError, match="order"):
        model.with_eddy_order(order)


def test_forced_order_sets_plant_eddy_states(model):
    from shfes_opt.system.plant import build_plant
    for order in (6, 12):
        plant = build_plant(model.with_eddy_order(order).with_options(housing="rigid"))
        assert plant.layout.sizes()["eddy"] == 5 * order


@pytest.mark.parametrize(
    "field, value",
    [
        ("fit_max_phase_error_deg", None),
        ("fit_max_magnitude_error", None),
        ("fit_max_order", None),
        ("fit_max_phase_error_deg", -0.1),
        ("fit_max_phase_error_deg", 0.0),
        ("fit_max_magnitude_error", float("nan")),
        ("fit_max_order", 0),
        ("fit_max_order", 3.0),
        ("fit_n_samples", 20),  # < 2 * fit_max_order
    ],
)
def test_bound_params_validation_names_field(field, value):
    good = dict(order=None, fit_max_phase_error_deg=0.1, fit_max_magnitude_error=1e-3, fit_max_order=12)
    params(**good)
    good[field] = value
    with pytest.raises(ValueError, match=field):
        params(**good)


# ---------------------------------------------------------------- [bearing.eddy_fit] in the model file
BAD_FIT = [
    ("negative phase bound", (r"^(max_phase_error_deg = \{ value = )0\.1", r"\1-0.1"),
     "bearing.eddy_fit.max_phase_error_deg", "> 0"),
    ("zero magnitude bound", (r"^(max_magnitude_error = \{ value = )1e-3", r"\g<1>0.0"),
     "bearing.eddy_fit.max_magnitude_error", "> 0"),
    ("NaN phase bound", (r"^(max_phase_error_deg = \{ value = )0\.1", r"\1nan"),
     "bearing.eddy_fit.max_phase_error_deg", "finite"),
    ("max_order 0", (r"^(max_order = \{ value = )12", r"\g<1>0"), "bearing.eddy_fit.max_order", ">= 1"),
    ("max_order not whole", (r"^(max_order = \{ value = )12", r"\g<1>7.5"), "bearing.eddy_fit.max_order",
     "whole number"),
    ("too few samples", (r"^(n_samples = \{ value = )200", r"\g<1>20"), "bearing.eddy_fit.n_samples",
     "2 * max_order"),
    ("missing bound", (r"^max_magnitude_error = .*\n", ""), "bearing.eddy_fit.max_magnitude_error", "missing"),
    ("old fixed order", (r"^(max_order = .*)$", r'\1\norder = { value = 6, source = "assumed: x" }'),
     "bearing.eddy_fit.order", "unknown key"),
]


@pytest.mark.parametrize("label,edit,key,reason", BAD_FIT, ids=[b[0] for b in BAD_FIT])
def test_bad_eddy_fit_entry_is_refused_in_one_line(tmp_path, label, edit, key, reason):
    import re

    from shfes_opt.inputs.data import DEFAULT_MODEL
    from shfes_opt.inputs.model import load_model
    from shfes_opt.inputs.params import InputError
    text, n = re.subn(edit[0], edit[1], DEFAULT_MODEL.read_text(), count=1, flags=re.M)
    assert n == 1, edit[0]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)) and key in msg and reason in msg, msg


def test_cli_unmeetable_bound_exits_2_with_one_line(tmp_path, capsys):
    import re

    from shfes_opt.cli.analyze import main
    from shfes_opt.inputs.data import DEFAULT_MODEL
    text, n = re.subn(r"^(max_magnitude_error = \{ value = )1e-3", r"\g<1>1e-9", DEFAULT_MODEL.read_text(),
                      count=1, flags=re.M)
    assert n == 1
    path = tmp_path / "tight.toml"
    path.write_text(text)
    assert main(["--open-loop", "--model", str(path), "--housing", "rigid"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(path) in err and "max_magnitude_error = 1e-09" in err and "best reached" in err


def test_cli_eddy_order_flag(capsys):
    from shfes_opt.cli.analyze import main
    assert main(["--open-loop", "--json", "--housing", "rigid", "--eddy-order", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {e["order"] for e in out["eddy_fits"].values()} == {8}
    assert {e["order_chosen_by"] for e in out["eddy_fits"].values()} == {"fixed"}
    assert main(["--open-loop", "--eddy-order", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--eddy-order" in err
