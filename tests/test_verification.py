"""Verification of every goal on plants the optimiser did not see (issue 17, item 5): the check's optional floors
(rotor rigid-body damping, decay rate, DAC headroom) against independent references (dense eigenvalues and
eigenvectors, a dense phasor solve) with a floor just above and just below the known value flipping the verdict;
the defaults unchanged; the spec's goals as floors and as claims that load back; the 16 corners of the spec's box;
the worst value over every plant verified, not the nominal one's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from shfes_opt.analysis.check import (
    GOAL_RTOL,
    PER_SPEED,
    CheckResult,
    Floors,
    Shortfall,
    check,
    worst_over,
)
from shfes_opt.analysis.metrics import harmonic_amplitudes, speed_metrics
from shfes_opt.control.controller import BASIC_FLOORS, CLAIMABLE_FLOORS, load_controller
from shfes_opt.inputs.params import InputError
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.tuning.claims import (
    PlantVerdict,
    Reverification,
    claims,
    claims_toml,
    reverify,
    spec_floors,
)
from shfes_opt.tuning.nlp import FEASIBILITY_TOL
from shfes_opt.tuning.spec import PLANT_FACTORS, box_corners, load_spec
from shfes_opt.units import RPM
from shfes_opt.workflows.check import plan_check

ROOT = Path(__file__).resolve().parent.parent
TUNING = ROOT / "tuning"
RPM_AT = 5000.0


def _dense_oscillatory(cl, rpm):
    """Dense eigenvalues and right eigenvectors of the loop at ``rpm``, with their damping ratios by hand."""
    lam, vec = np.linalg.eig(cl.linearize(rpm * RPM).A)
    zeta = -lam.real / np.abs(lam)
    return lam, vec, zeta


def test_decay_rate_against_dense_eigenvalues_and_the_floor_flips(cl_mimo):
    """The decay rate is the least -Re over the poles with damping below 0.9 (MinDecay's set); a floor 1 % above
    it fails, 1 % below passes, with the least-decaying mode's frequency in the note."""
    lam, _, zeta = _dense_oscillatory(cl_mimo, RPM_AT)
    ref = float(np.min(-lam.real[zeta < 0.9]))
    got = speed_metrics(cl_mimo, RPM_AT, steady=False).decay_rate_per_s
    assert got == pytest.approx(ref, rel=1e-8)
    above = check(cl_mimo, [RPM_AT], Floors(checks=("decay",), min_decay_per_s=1.01 * ref, exact_eddy=False))
    below = check(cl_mimo, [RPM_AT], Floors(checks=("decay",), min_decay_per_s=0.99 * ref, exact_eddy=False))
    assert below.passed and not above.passed
    (s,) = above.shortfalls
    assert s.quantity.startswith("decay rate") and s.value == pytest.approx(ref, rel=1e-8)
    osc = lam[zeta < 0.9]
    f_ref = abs(osc[np.argmin(-osc.real)].imag) / (2 * np.pi)
    assert s.note == f"at {f_ref:.1f} Hz"
    assert above.per_speed["decay_rate_per_s"][0] == pytest.approx(ref, rel=1e-8)


def test_rigid_body_damping_against_dense_eigenvectors_and_the_floor_flips(cl_mimo):
    """Rigid-body poles: oscillatory, below 1 kHz, more than half their kinetic energy in the rotor (MinDamping's
    rule), here from the dense eigenvectors rather than the symmetry blocks'; the least damping ratio among
    them agrees, and a floor just above / below it flips the verdict."""
    lam, vec, zeta = _dense_oscillatory(cl_mimo, RPM_AT)
    sel = (np.abs(lam) <= 2 * np.pi * 1000.0) & (zeta < 0.9) & (lam.imag >= 0)
    share = cl_mimo.plant.rotor_energy_share(vec[:, sel])
    rigid = lam[sel][share > 0.5]
    # the rotor's six rigid-body motions per sense of whirl: precession, nutation, radial pair, axial
    assert rigid.size >= 4 and np.all(np.abs(rigid) / (2 * np.pi) < 300)
    ref = float(np.min(-rigid.real / np.abs(rigid)))
    m = speed_metrics(cl_mimo, RPM_AT, steady=False, rigid=True)
    assert m.rigid_body_damping_ratio == pytest.approx(ref, rel=1e-7)
    assert speed_metrics(cl_mimo, RPM_AT, steady=False).rigid_body_damping_ratio != m.rigid_body_damping_ratio
    fl = {"checks": ("rigid_body",), "exact_eddy": False}
    assert check(cl_mimo, [RPM_AT], Floors(rigid_body_damping=0.999 * ref, **fl)).passed
    res = check(cl_mimo, [RPM_AT], Floors(rigid_body_damping=1.001 * ref, **fl))
    assert [s.quantity for s in res.shortfalls] == ["rigid-body damping ratio"]
    assert res.worst["rigid_body_damping_ratio"] == pytest.approx(ref, rel=1e-7)


def test_dac_fraction_against_a_dense_phasor_solve_and_the_floor_flips(plant):
    """The DAC command's steady amplitude (runout + imbalance, summed over sources) from the dense solve, over
    the controller's DAC limit; a headroom that leaves just more / less than it flips the verdict per axis (the
    tuned controller at 5000 rpm: the MIMO reference, without notches, runs its DAC past the limit there)."""
    cl_mimo = build_closed_loop(plant, load_controller(ROOT / "results" / "tune-5000" / "controller.toml"))
    lin = cl_mimo.linearize(RPM_AT * RPM)
    amp = harmonic_amplitudes(cl_mimo, lin).amplitude["v_cmd"]          # dense: no modal form
    limit = cl_mimo.controller.digital.dac_limit_v
    frac = float(amp.max() / limit)
    assert 1e-4 < frac < 1
    fl = {"checks": ("dac",), "exact_eddy": False}
    ok = check(cl_mimo, [RPM_AT], Floors(dac_headroom=1 - 1.01 * frac, **fl))
    bad = check(cl_mimo, [RPM_AT], Floors(dac_headroom=1 - 0.99 * frac, **fl))
    assert ok.passed and ok.worst["dac_fraction"] == pytest.approx(frac, rel=1e-7)
    assert bad.shortfalls and all(s.quantity.startswith("DAC command") for s in bad.shortfalls)
    worst = max(bad.shortfalls, key=lambda s: s.value)
    assert worst.value == pytest.approx(amp.max(), rel=1e-7)


def test_default_floors_check_what_they_always_did(cl_mimo):
    """Floors() judges the four basic floors only (the optional ones are off without a value), with the
    description the committed reports carry; the new quantities are recorded anyway."""
    fl = Floors()
    assert fl.judged == BASIC_FLOORS and set(CLAIMABLE_FLOORS) - set(BASIC_FLOORS) == {"rigid_body", "decay", "dac"}
    assert fl.describe() == ("max Re < 0 (fitted and exact eddy); damping >= 0.005 below 1000 Hz; "
                             "ISO 14839-3 zone <= C; amplifier headroom 0.2")
    res = check(cl_mimo, [RPM_AT], Floors(exact_eddy=False))
    same = check(cl_mimo, [RPM_AT], Floors(exact_eddy=False, checks=BASIC_FLOORS))
    assert res.shortfalls == same.shortfalls and set(res.per_speed) == set(PER_SPEED)
    assert np.isfinite(res.per_speed["rigid_body_damping_ratio"]).all()
    with pytest.raises(ValueError, match="min_decay_per_s"):
        Floors(min_decay_per_s=float("nan"))
    with pytest.raises(ValueError, match="checks"):
        Floors(checks=("stability", "decoy"))


def test_goal_tolerance_is_the_tuners():
    """The optional floors are judged as the tuner judges its goals met (a goal held active sits on its floor)."""
    assert GOAL_RTOL == FEASIBILITY_TOL


def test_spec_floors_are_every_goal_and_their_claims_load_back(tmp_path, model):
    """spec_floors gives the spec's rigid-body floor, decay rate and DAC headroom too; the claims written name
    them, and shfes-check --claimed plans them back; a file without them (the committed ones) plans as before."""
    spec = load_spec(TUNING / "full-speed.toml")
    fl = spec_floors(spec)
    assert (fl.rigid_body_damping, fl.min_decay_per_s, fl.dac_headroom) == (0.01, 0.5, 0.2)
    assert fl.judged == CLAIMABLE_FLOORS
    table = claims(model, fl, 4750.0, 5250.0)
    assert table["floors"] == list(CLAIMABLE_FLOORS) and table["min_decay_per_s"] == 0.5
    text = (TUNING / "baseline-mimo.toml").read_text()
    body = text[text.index("[controller]"):]
    path = tmp_path / "claimed.toml"
    path.write_text(claims_toml(table) + body)
    plan = plan_check(path, claimed=True)
    for key in ("min_damping", "zone", "headroom", "rigid_body_damping", "min_decay_per_s", "dac_headroom"):
        assert getattr(plan.floors, key) == getattr(fl, key), key
    assert plan.floors.judged == CLAIMABLE_FLOORS and (plan.from_rpm, plan.to_rpm) == (4750.0, 5250.0)
    old = plan_check(ROOT / "results" / "tune-5000" / "controller.toml", claimed=True)
    assert old.floors.judged == BASIC_FLOORS and old.floors.min_decay_per_s is None
    path.write_text(claims_toml(table).replace("min_decay_per_s = 0.5\n", "") + body)
    with pytest.raises(InputError, match="min_decay_per_s"):
        load_controller(path)


def test_box_corners_are_sixteen_distinct_plants_at_the_ends():
    corners = box_corners(0.1)
    assert len(corners) == 16 and len({c.label for c in corners}) == 16
    assert len({tuple(c.factors[k] for k in PLANT_FACTORS) for c in corners}) == 16
    for c in corners:
        assert set(c.factors) == set(PLANT_FACTORS)
        assert all(v in (pytest.approx(0.9), pytest.approx(1.1)) for v in c.factors.values())
    for k in PLANT_FACTORS:                                        # each factor at each end in half the corners
        assert sum(c.factors[k] > 1 for c in corners) == 8
    assert box_corners(0.0) == ()
    spec = load_spec(TUNING / "full-speed.toml")
    assert spec.corners == corners
    assert all(any(c.factors == p.factors for c in corners) for p in spec.plants[1:])   # weak, strong among them


def _result(label: str, worst: dict, short: int = 0) -> CheckResult:
    base = {q: 0.0 for q in PER_SPEED}
    sh = tuple(Shortfall(5000.0, "min damping ratio", 0.001, 0.005) for _ in range(short))
    return CheckResult(np.array([5000.0]), Floors(), sh, {**base, **worst})


def test_worst_is_over_every_plant_and_a_failing_corner_is_reported():
    """The worst damping is the least over all plants, the worst peak the largest, each with its plant; a corner
    that fails is listed and fails the verdict only when the corners are required."""
    plants = {"nominal": PlantVerdict(_result("nominal", {"min_damping_ratio": 0.006, "sensitivity_peak": 2.0}), 0.0)}
    corners = {"a": PlantVerdict(_result("a", {"min_damping_ratio": 0.004, "sensitivity_peak": 1.5}, short=1), 0.0),
               "b": PlantVerdict(_result("b", {"min_damping_ratio": 0.007, "sensitivity_peak": 2.5,
                                               "dac_fraction": np.nan}), 0.0)}
    rv = Reverification((4750.0, 5250.0), 10.0, Floors(), plants, corners, 50.0)
    worst, where = rv.worst
    assert (worst["min_damping_ratio"], where["min_damping_ratio"]) == (0.004, "a")
    assert (worst["sensitivity_peak"], where["sensitivity_peak"]) == (2.5, "b")
    assert rv.failing_corners == ["a"] and rv.passed and not rv.corners_passed
    assert not dataclasses.replace(rv, require_corners=True).passed
    d = rv.to_dict()
    assert d["worst"]["min_damping_ratio"] == 0.004 and d["corners"]["failing"] == ["a"]
    assert d["corners"]["plants"]["a"]["passed"] is False and d["worst_plant"]["sensitivity_peak"] == "b"
    w, at = worst_over({"x": _result("x", {"dac_fraction": np.nan}), "y": _result("y", {"dac_fraction": np.nan})})
    assert np.isnan(w["dac_fraction"]) and at["dac_fraction"] is None


@pytest.mark.slow
def test_tune_5000_on_the_corners_of_its_box(model):
    """The committed tune-5000 controller holds on the spec's three plants with every goal as a floor, and falls
    short on 7 of the 16 corners (damping below 0.005 at 4750 rpm on six of the eight with Ki raised; rigid-body
    damping 0.0098 at 5240-5250 rpm on kp- ki- inductance+ eddy_lag+), which the re-verification reports."""
    spec = load_spec(TUNING / "full-speed.toml")
    rv = reverify(spec, model, load_controller(ROOT / "results" / "tune-5000" / "controller.toml"))
    assert rv.plants_passed and rv.passed and len(rv.corners) == 16
    assert len(rv.failing_corners) == 7
    worst, where = rv.worst
    assert worst["min_damping_ratio"] < 0.005 and where["min_damping_ratio"] not in rv.plants
