"""The worst-case search (shfes_opt.analysis.worstcase) on loops whose worst case is known in closed form."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import brentq

from shfes_opt.analysis.metrics import modal_form_of, speed_metrics
from shfes_opt.analysis.worstcase import (
    LoopRows,
    corner_points,
    largest_scale,
    search,
    weighted_eigen_derivatives,
)
from shfes_opt.cli.worst import main
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DATA, DEFAULT_SPEC
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.derivatives import NEEDED, LoopDerivatives
from shfes_opt.tuning.goals import CaseEval, MinDecay
from shfes_opt.tuning.spec import load_spec
from shfes_opt.units import RPM
from shfes_opt.workflows.worstcase import LargestBoxResult, worst_case

M_KG, K0, C0, FLOOR = 10.0, 4.0e4, 60.0, 0.05


def oscillator(x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
    """A mass on a spring k = K0 x0 (1 + (rpm/5000)^2) and a damper c = C0 x1; the third parameter acts nowhere.

    Damping ratio zeta = c / (2 sqrt(k m)), closed form; the row (FLOOR - zeta)/FLOOR is worst at the stiffest
    spring, the weakest damper and the top speed: the corner (hi, lo) at 5000 rpm.
    """
    s = 1.0 + (rpm / 5000.0) ** 2
    k, c = K0 * x[0] * s, C0 * x[1]
    zeta = c / (2.0 * np.sqrt(k * M_KG))
    dzeta = np.array([-0.5 * zeta / x[0], zeta / x[1], 0.0])
    return np.array([(FLOOR - zeta) / FLOOR]), (-dzeta / FLOOR)[None, :]


def test_the_search_finds_the_closed_form_worst_corner_and_speed():
    lo, hi, nominal = np.array([0.8, 0.7, 0.9]), np.array([1.2, 1.3, 1.1]), np.ones(3)
    speeds = np.linspace(2500.0, 5000.0, 11)
    (worst,), n = search(oscillator, ["damping"], lo, hi, nominal, speeds)
    assert worst.x[:2] == pytest.approx([1.2, 0.7], abs=1e-12)
    assert worst.speed_rpm == 5000.0
    zeta = C0 * 0.7 / (2.0 * np.sqrt(K0 * 1.2 * 2.0 * M_KG))
    assert worst.value == pytest.approx((FLOOR - zeta) / FLOOR, rel=1e-12)
    assert worst.corner_value == pytest.approx(worst.value, rel=1e-12)    # the corner stage already had it
    assert worst.value > worst.nominal_value
    assert worst.ranked[:2] in ((0, 1), (1, 0)) and worst.ranked[2] == 2   # the idle parameter ranks last
    assert n > 0


def bowl(x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
    """A row with its maximum inside the box, at (0.3, -0.1, anything), higher at lower speed: no corner is it."""
    w = 1.0 + rpm / 1e4
    v = 1.0 - w * ((x[0] - 0.3) ** 2 + 2.0 * (x[1] + 0.1) ** 2)
    g = -w * np.array([2.0 * (x[0] - 0.3), 4.0 * (x[1] + 0.1), 0.0])
    return np.array([v]), g[None, :]


class WithValues:
    """``oscillator`` with a ``values`` method (the rows without their gradient), counting both kinds of call."""

    def __init__(self):
        self.full, self.values_only = 0, 0

    def __call__(self, x, rpm):
        self.full += 1
        return oscillator(x, rpm)

    def values(self, x, rpm):
        self.values_only += 1
        return oscillator(x, rpm)[0]


def test_the_search_asks_for_gradients_only_where_it_uses_them():
    """An evaluator with ``values``: the same worst plant, speed and value as without, and the gradient formed
    only for the corner ranking and the local NLP (the sweeps, corners and pooling compare values)."""
    lo, hi, nominal = np.array([0.8, 0.7, 0.9]), np.array([1.2, 1.3, 1.1]), np.ones(3)
    speeds = np.linspace(2500.0, 5000.0, 11)
    ev = WithValues()
    (fast,), n_fast = search(ev, ["damping"], lo, hi, nominal, speeds)
    (plain,), n_plain = search(oscillator, ["damping"], lo, hi, nominal, speeds)
    assert np.array_equal(fast.x, plain.x) and fast.speed_rpm == plain.speed_rpm and fast.value == plain.value
    assert n_fast == n_plain                                    # the same points (and speeds) visited
    assert ev.values_only <= n_fast <= ev.values_only + ev.full  # a point's gradient may follow its values
    assert ev.values_only >= len(speeds) and ev.full < ev.values_only


def test_loop_rows_values_are_the_rows_of_the_full_evaluation(cl_mimo):
    """``LoopRows.values`` (no derivative formed) gives the values of ``LoopRows.__call__`` bit for bit, on a loop
    whose 'uncertain parameters' are the controller's last four tuning entries (the rows do not care what x is)."""
    th = cl_mimo.controller.pack()
    k = th.size - 4
    loop = SimpleNamespace(cl=cl_mimo, n_controller_theta=k, theta=lambda own, x: np.r_[own[:k], x])
    rows = LoopRows(loop, lambda rpm: th, load_spec(DEFAULT_SPEC).goals)
    for scale in (1.0, 1.05):
        v, g = rows(th[k:] * scale, 4900.0)
        assert g.shape == (len(rows.names), 4) and np.isfinite(g).all()
        assert np.array_equal(rows.values(th[k:] * scale, 4900.0), v)


def test_the_local_stage_reaches_an_interior_maximum():
    lo, hi = -np.ones(3), np.ones(3)
    (worst,), _ = search(bowl, ["bowl"], lo, hi, np.zeros(3) + 0.9, np.array([1000.0, 2000.0, 3000.0]))
    assert worst.stage == "local"
    assert worst.x[:2] == pytest.approx([0.3, -0.1], abs=1e-5)
    assert worst.speed_rpm == 1000.0
    assert worst.value == pytest.approx(1.0, abs=1e-9)
    assert worst.value > worst.corner_value


def test_corner_points_combine_the_most_influential_ends():
    grad = np.array([0.1, -3.0, 0.0, 2.0, -0.5])
    lo, hi, nominal = -np.ones(5), np.ones(5) * 2, np.zeros(5)
    pts, ranked = corner_points(grad, lo, hi, nominal, k=2)
    assert ranked[:2] == (1, 3)
    assert pts.shape == (4, 5) and len({tuple(p) for p in pts}) == 4
    # the others at the end their gradient points to, the idle one nominal
    assert np.all(pts[:, 0] == 2.0) and np.all(pts[:, 2] == 0.0) and np.all(pts[:, 4] == -1.0)
    assert {(p[1], p[3]) for p in pts} == {(-1.0, -1.0), (-1.0, 2.0), (2.0, -1.0), (2.0, 2.0)}


def test_loop_derivatives_of_a_slice_of_theta_are_those_columns_of_the_full_ones(cl_mimo):
    full, part = LoopDerivatives(cl_mimo), LoopDerivatives(cl_mimo, wrt=slice(2, 6))
    assert part.n_theta == 4
    th, w = cl_mimo.controller.pack(), 400.0
    a, b = full(w, th), part(w, th)
    for name in NEEDED:
        dense = np.zeros((full.n_theta, *a[name].shape))
        np.add.at(dense, (a[name].par, a[name].rows, a[name].cols), a[name].values)
        sub = np.zeros((4, *b[name].shape))
        np.add.at(sub, (b[name].par, b[name].rows, b[name].cols), b[name].values)
        assert np.array_equal(sub, dense[2:6]), name


def test_contract_is_the_dense_sum_over_every_parameters_matrix(cl_mimo):
    """``left dM_p right`` pair by pair for every p, against the dense derivative tensor: complex and real
    vectors, several pairs at once, and a matrix without derivatives (C_e of a controller's theta)."""
    derivs = LoopDerivatives(cl_mimo)
    d = derivs(400.0, cl_mimo.controller.pack())
    rng = np.random.default_rng(5)
    for name in ("A", "B", "C_e"):
        sd = d[name]
        dense = np.zeros((derivs.n_theta, *sd.shape))
        np.add.at(dense, (sd.par, sd.rows, sd.cols), sd.values)
        left = rng.normal(size=(3, sd.shape[0])) + 1j * rng.normal(size=(3, sd.shape[0]))
        for right in (rng.normal(size=(sd.shape[1], 3)) + 1j * rng.normal(size=(sd.shape[1], 3)),
                      rng.normal(size=(sd.shape[1], 3))):
            ref = np.einsum("kr,prc,ck->kp", left, dense, right)
            got = sd.contract(left, right)
            assert got.shape == (3, derivs.n_theta)
            assert np.abs(got - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300), name
    assert d["A"].touched.size < d["A"].shape[0]        # the rows without a derivative are left out


def guarded(x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
    """Row 0 grows as x0 falls (an amplitude as the loop loses margin); row 1, the guard, is met for x0 >= 0.8."""
    return np.array([1.0 / x[0] - 2.0, 0.8 - x[0]]), np.array([[-1.0 / x[0] ** 2, 0.0], [-1.0, 0.0]])


def test_a_guarded_row_is_searched_where_the_guard_holds_and_the_guard_row_unguarded():
    lo, hi = np.array([0.5, 0.0]), np.array([1.5, 1.0])
    found, _ = search(guarded, ["amplitude", "stability"], lo, hi, np.array([1.0, 0.5]), np.array([100.0]),
                      guard=1)
    amp, stab = found
    assert amp.x[0] == pytest.approx(0.8, abs=1e-6)            # on the guard's boundary, not at the corner 0.5
    assert amp.value == pytest.approx(1.0 / 0.8 - 2.0, abs=1e-5)
    assert stab.x[0] == 0.5 and stab.value == pytest.approx(0.3)
    (free,), _ = search(guarded, ["amplitude", "stability"], lo, hi, np.array([1.0, 0.5]), np.array([100.0]),
                        rows=(0,))
    assert free.x[0] == 0.5                                     # unguarded, the corner


@pytest.mark.slow
def test_the_worst_decay_found_is_what_the_rebuilt_plant_shows(tmp_path):
    """The search runs on the parametric loop; its worst plant, rebuilt from the model file it writes, must show
    the rightmost root the search saw, within the parametric loop's stated housing error (6.1e-4 of |lambda|, taken
    as 1e-3) plus the KS maximum's excess over the max (at most log(N)/rho of the row, N poles)."""
    r = worst_case("results/tune-5000/controller.toml", rows=("min_decay",))
    (row,), (plant,) = r.rows, r.verified
    assert row.value >= row.corner_value >= row.nominal_value
    goal = next(g for g in r.spec.goals if isinstance(g, MinDecay))
    seen_re = goal.rate_per_s * (row.value - 1.0)        # KS >= max: the search's largest Re, from above
    rebuilt = build_closed_loop(build_plant(load_model(Path(r.save(tmp_path / "worst")) / plant.file)),
                                load_controller("results/tune-5000/controller.toml"))
    lam = speed_metrics(rebuilt, row.speed_rpm, exact=False, steady=False).poles
    top = lam[np.argmax(lam.real)]
    ks_excess = goal.rate_per_s * np.log(lam.size) / goal.rho
    assert abs(top.real - seen_re) <= 1e-3 * abs(top) + ks_excess
    assert plant.report.worst["max_real_part"] >= top.real


@pytest.mark.parametrize("argv, says", [
    (["nope.toml"], "nope.toml: cannot be read"),
    (["results/tune-5000/controller.toml", "--uncertainty", "models/shfes-100kwh.toml"], "uncertainty"),
    (["results/tune-5000/controller.toml", "--to", "9999"], "--to = 9999"),
    (["results/tune-5000/controller.toml", "--largest-box", "nutation"], "--largest-box = 'nutation': not a goal row"),
    (["results/tune-5000/controller.toml", "--box-scale", "1.5"], "--box-scale = 1.5"),
    (["results/tune-5000/controller.toml", "--largest-box", "min_decay", "--box-scale", "0.5"],
     "--largest-box bisects the scale of the uncertainty file's whole box"),
])
def test_shfes_worst_bad_input_is_one_line_exit_2_and_writes_nothing(argv, says, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


class _Plain:
    """A closed loop as LoopRows' loop, with the controller's own parameters as the searched x."""

    n_controller_theta = 0

    def __init__(self, cl):
        self.cl = cl

    def theta(self, theta_c, x):
        return np.asarray(x, float)


def test_eigen_derivatives_of_the_weighted_poles_alone_give_the_full_gradient(cl_mimo):
    goals = load_spec(DEFAULT_SPEC).goals
    th = cl_mimo.controller.pack()
    full = LoopRows(_Plain(cl_mimo), lambda rpm: None, goals, selective=False)
    fast = LoopRows(_Plain(cl_mimo), lambda rpm: None, goals)
    for rpm in (0.0, 5000.0):
        (v0, g0), (v1, g1) = full(th, rpm), fast(th, rpm)
        assert np.array_equal(v0, v1)
        scale = np.abs(g0).max(axis=1, keepdims=True) + 1e-300
        assert np.abs(g1 - g0).max() / scale.max() < 1e-12
        assert np.all(np.abs(g1 - g0) <= 1e-10 * scale)
        lin = cl_mimo.linearize(rpm * RPM, th)
        ev = CaseEval("t", rpm, cl_mimo, lin, modal_form_of(cl_mimo, lin), fast.deriv(rpm * RPM, th), th.size)
        formed = [np.abs(d).sum(axis=1) > 0 for d in weighted_eigen_derivatives(ev, goals)]
        assert 0 < sum(f.sum() for f in formed) < sum(f.size for f in formed) / 4     # a few poles, not all


def test_the_largest_box_found_by_bisection_is_the_closed_form_one():
    """The oscillator's damping floor 0.025 holds over the box scaled by s about the nominal point while
    C0 (1 - 0.3 s) / (2 sqrt(K0 (1 + 0.2 s) 2 M)) >= 0.025 (the worst corner at the top speed): a root in s."""
    floor = 0.025

    def row(x, rpm):
        v, g = oscillator(x, rpm)                 # (FLOOR - zeta)/FLOOR -> (floor - zeta)/floor
        zeta = FLOOR * (1.0 - v[0])
        return np.array([(floor - zeta) / floor]), g * FLOOR / floor
    lo, hi = np.array([0.8, 0.7, 0.9]), np.array([1.2, 1.3, 1.1])
    exact = brentq(lambda s: C0 * (1 - 0.3 * s) / (2 * np.sqrt(K0 * (1 + 0.2 * s) * 2 * M_KG)) - floor, 0.0, 1.0)
    trials = largest_scale(row, ["damping"], 0, lo, hi, np.ones(3), np.array([2500.0, 5000.0]), steps=12)
    assert not trials[0]["met"] and trials[0]["scale"] == 1.0
    held = max(t["scale"] for t in trials if t["met"])
    failed = min(t["scale"] for t in trials if not t["met"])
    assert held <= exact <= failed and failed - held <= 2.0 ** -12


def saddle(x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
    """Row 0, x0 x1, is flat at the nominal point (no gradient to follow, no corner screened); row 1, x0 + x1, leads
    to (1, 1), where row 0 is 1: only pooling the rows' plants finds row 0's worst."""
    return np.array([x[0] * x[1], x[0] + x[1]]), np.array([[x[1], x[0]], [1.0, 1.0]])


def test_every_row_takes_the_worst_over_all_the_plants_found():
    (prod, total), _ = search(saddle, ["prod", "sum"], -np.ones(2), np.ones(2), np.zeros(2), np.array([0.0]))
    assert total.x == pytest.approx([1.0, 1.0]) and total.stage != "pooled"
    assert prod.value == pytest.approx(1.0) and prod.stage == "pooled" and prod.found_by == "sum"
    assert prod.nominal_value == 0.0 and prod.corner_value == 0.0


def test_the_largest_box_result_reads_its_trials():
    from_trials = LargestBoxResult("min_decay", load_uncertainty(DATA / "tuning" / "uncertainty.toml"),
                                   load_spec(DEFAULT_SPEC), tuple({"scale": sc, "met": met, "value": v}
                                                                  for sc, met, v in ((1.0, False, 40.7),
                                                                                     (0.5, True, -1.4),
                                                                                     (0.75, False, 1.2))))
    assert from_trials.held == 0.5 and from_trials.failed == 0.75
    body = json.loads(from_trials.files()["largest-box.json"])
    assert body["held"] == 0.5 and body["failed"] == 0.75 and len(body["trials"]) == 3
