"""The tuner: every constraint's gradient against finite differences at a non-default point, a one-variable
problem whose optimum a dense scan with an independent peak finder locates, the NLP's return path on a toy
problem with closed-form multipliers (KKT at the optimum, the best feasible iterate's own multipliers, one
feasibility tolerance, the guard's count), an unreachable spec refused with its constraint named, the written
controller loading back to the same poles, and bad specs refused in one line."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from reference_freq import sensitivity_peaks

from shfes_opt.cli.tune import main as tune_main
from shfes_opt.control.controller import load_controller
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.tuning import nlp
from shfes_opt.tuning.goals import MaxSensitivity, MinDecay
from shfes_opt.tuning.nlp import (
    FEASIBILITY_TOL,
    SolveResult,
    TuningProblem,
    _Progress,
    case_eval,
    solve,
)
from shfes_opt.tuning.schedule import load_schedule
from shfes_opt.tuning.spec import load_spec, provenance_key
from shfes_opt.units import RPM
from shfes_opt.workflows.tune import schedule_point

TUNING = Path(__file__).resolve().parent.parent / "tuning"


def small_spec(tmp_path: Path, variables: str, goals: str, *, scale: float = 0.0, spread: float = 0.0,
               max_iter: int = 30, name: str = "small", weight: float = 0.0) -> Path:
    text = f'''
[spec]
name = "{name}"
description = "test spec"
[structure]
start = "{(TUNING / "full-speed-start.toml").as_posix()}"
[speeds]
design_rpm = {{ value = 5000.0, source = "paper: Table 1" }}
spread = {{ value = {spread}, source = "assumed: test" }}
[plants]
scale = {{ value = {scale}, source = "assumed: test" }}
[variables]
{variables}
[objective]
type = "max_sensitivity"
gain_change_weight = {{ value = {weight}, source = "designed: test" }}
max_iter = {{ value = {max_iter}, source = "designed: test" }}
{goals}
'''
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


ALL_GOALS = '''
[goals.min_damping]
floor = { value = 0.005, source = "designed: test" }
rigid_body_floor = { value = 0.01, source = "designed: test" }
f_max_hz = { value = 1000.0, source = "designed: test" }
[goals.min_decay]
rate_per_s = { value = 0.5, source = "designed: test" }
[goals.max_sensitivity]
peak = { value = 3.0, source = "assumed: zone A" }
[goals.amplifier_headroom]
headroom = { value = 0.2, source = "designed: test" }
'''
FEW_VARIABLES = '''
"tilt.d" = { lo = 0.5, hi = 2.0 }
"radial.p" = { lo = 0.5, hi = 2.0 }
"axial.d" = { lo = 0.5, hi = 2.0 }
"cross.p" = { lo = 0.0, hi = 20000.0, linear = 1000.0 }
"cross.d" = { lo = -50.0, hi = 80.0, linear = 10.0 }
"tilt.stage0.lead.center_hz" = { lo = 0.5, hi = 2.0 }
"tilt.stage2.notch.zeta" = { lo = 0.2, hi = 4.0 }
"tilt.stage2.notch.beta" = { lo = 0.5, hi = 2.0 }
'''


@pytest.fixture(scope="module")
def fd_problem(tmp_path_factory, model):
    spec = load_spec(small_spec(tmp_path_factory.mktemp("fd"), FEW_VARIABLES, ALL_GOALS))
    return TuningProblem.build(spec, model)


def _sens_rows(prob) -> np.ndarray:
    from shfes_opt.tuning.nlp import sens_mask
    return sens_mask(prob)


def _ks_at(goal, pairs, h):
    """Central difference of the KS aggregate of peak values, the peaks held at their frequencies."""
    ks = lambda v: v.max() + np.log(np.exp(goal.rho * (v - v.max())).sum()) / goal.rho  # noqa: E731
    plus, minus = np.array([p for p, _ in pairs]), np.array([m for _, m in pairs])
    return (ks(plus) - ks(minus)) / (2 * h)


def test_every_constraint_gradient_against_finite_differences(fd_problem):
    """At a point away from the start (every variable moved): the pole and headroom rows against central
    differences of the constraint vector itself; the sensitivity rows, whose peak frequency the derivative
    holds fixed (envelope theorem), against central differences of |S_kk(j w*)| by dense solves at that w*."""
    prob = fd_problem
    rng = np.random.default_rng(7)
    x = np.r_[rng.uniform(-0.15, 0.15, prob.nx - 1), 2.5]
    g, jac = prob.evaluate(x)
    assert jac.shape == (g.size, prob.nx)
    sens = _sens_rows(prob)
    goal = next(gl for gl in prob.spec.goals if isinstance(gl, MaxSensitivity))
    sc = prob.cases[0]
    ev0 = case_eval(sc, prob.theta(x[:-1]))
    peaks = goal.peaks(ev0)
    assert {k for k, _ in peaks} == {0, 2, 4} and sens.sum() == 3

    def s_at(z, k, w):
        lin = sc.cl.linearize(sc.speed_rpm * RPM, prob.theta(z))
        d = lin.input_slice("d_in")
        col = np.linalg.solve(1j * w * np.eye(lin.A.shape[0]) - lin.A, lin.B[:, d.start + k])
        return abs(lin.C["e"][k] @ col + lin.D["e"][k, d.start + k])

    # h = 1e-5 in the log/linear scaled variables: truncation error ~1e-10; the evaluations are accurate to
    # ~1e-10 (eigenvalues, dense solves), so the differences carry ~1e-5 of noise: the absolute floor below
    h = 1e-5
    for k in range(prob.nx - 1):
        e = h * np.eye(prob.nx)[k]
        fd = (prob.evaluate(x + e)[0] - prob.evaluate(x - e)[0]) / (2 * h)
        fd[sens] = [_ks_at(goal, [(s_at(x[:-1] + e[:-1], ax, w), s_at(x[:-1] - e[:-1], ax, w))
                                  for ax, w in peaks if ax == k_ax], h) for k_ax in (0, 2, 4)]
        err = np.abs(jac[:, k] - fd) / (1e-4 * np.abs(fd) + 1e-5)
        worst = int(np.argmax(err))
        assert err[worst] <= 1.0, (prob.spec.variables[k].name, prob.names[worst], jac[worst, k], fd[worst])
    assert np.all(jac[sens, -1] == -1.0) and np.all(jac[~sens, -1] == 0.0)       # the epigraph variable
    assert np.all(np.abs(jac[:, :-1]).max(axis=0) > 1e-3)                        # every variable moves something


def test_one_variable_optimum_matches_a_dense_scan(tmp_path, model):
    """Minimise the worst sensitivity peak over tilt.d alone from a perturbed start; the optimum against a scan
    of tilt.d whose peaks come from the dense-eigendecomposition/Schur finder of tests/reference_freq.py (another
    code path than the tuner's modal sums)."""
    spec = load_spec(small_spec(tmp_path, '"tilt.d" = { lo = 0.4, hi = 1.6 }', '''
[goals.max_sensitivity]
peak = { value = 10.0, source = "assumed: loose" }
''', max_iter=40))
    prob = TuningProblem.build(spec, model)
    prob.theta0 = prob.theta0.copy()
    i = prob.free[0]
    d0 = prob.theta0[i]
    prob.theta0[i] = d0 * 1.3                                   # perturbed start
    res = solve(prob, stream=None)
    assert res.success
    d_opt = res.theta[i]
    cl = prob.cases[0].cl

    def worst_peak(d):
        th = prob.theta0.copy()
        th[i] = d
        lin = cl.linearize(5000 * RPM, th)
        sl = lin.input_slice("d_in")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            pk = sensitivity_peaks(lin.A, lin.B[:, sl], lin.C["e"], lin.D["e"][:, sl],
                                   w_min=2 * np.pi * 0.1, w_max=2 * np.pi * 5000, n=600)
        return max(p.peak_abs for p in pk)

    ds = d0 * 1.3 * np.geomspace(0.4, 1.6, 25)
    vals = np.array([worst_peak(d) for d in ds])
    j = int(np.argmin(vals))
    fine = np.geomspace(ds[max(j - 1, 0)], ds[min(j + 1, ds.size - 1)], 21)
    fvals = np.array([worst_peak(d) for d in fine])
    assert worst_peak(d_opt) <= fvals.min() * (1 + 2e-3)
    assert res.x[-1] == pytest.approx(worst_peak(d_opt), rel=2e-3)


class ToyProblem:
    """A stand-in for :class:`TuningProblem` whose solution and multipliers are known in closed form.

    ``x = [z, t]``; minimise ``t + w z^2`` subject to the "sensitivity" rows ``(z - 1)^2 + 1 - t <= 0`` and
    ``0.5 - t <= 0`` (twice, never active) and the "decay" row ``exp(k (z - 1/2)) - 1 <= 0``, steep like a pole's
    real part near the imaginary axis. The optimum is ``z = 1/2, t = 5/4`` (for w < 1), where stationarity,
    ``1 - lam_s = 0`` in t and ``2 w z + 2 (z - 1) lam_s + k lam_c = 0`` in z, gives ``lam_s = 1`` and
    ``lam_c = (1 - w)/k``; the bounds are inactive (``lam_x = 0``). ``above`` collects the distinct points
    evaluated where the decay row exceeds ``above_level``.
    """

    names = ["sensitivity_tilt", "sensitivity_radial", "sensitivity_axial", "min_decay"]
    nx = 2
    cases = [None]

    def __init__(self, k: float = 20.0, w: float = 0.2, max_iter: int = 50, above_level: float = np.inf):
        self.k, self.w, self.above_level, self.above = k, w, above_level, set()
        self.spec = SimpleNamespace(peak_limit=3.0, gain_change_weight=w, max_iter=max_iter,
                                    goals=(MaxSensitivity(peak=3.0), MinDecay(rate_per_s=1.0)))
        self.spec.design_goals = self.spec.goals

    def bounds(self):
        return np.array([-5.0, 1.0]), np.array([5.0, 3.0])

    def theta(self, z):
        return np.array(z, float)

    def evaluate(self, x):
        z, t = x
        e = np.exp(self.k * (z - 0.5))
        if e - 1 > self.above_level:
            self.above.add(np.asarray(x, float).tobytes())
        g = np.array([(z - 1) ** 2 + 1 - t, 0.5 - t, 0.5 - t, e - 1])
        return g, np.array([[2 * (z - 1), -1.0], [0.0, -1.0], [0.0, -1.0], [self.k * e, 0.0]])


def test_multipliers_at_the_optimum_are_the_closed_form_ones():
    """IPOPT's last iterate at the toy's optimum: the point, lam_g = (1, 0, 0, (1 - w)/k), lam_x = 0, and the KKT
    stationarity grad f + J^T lam_g + lam_x = 0 there (f = t + w z^2)."""
    prob = ToyProblem()
    res = solve(prob, stream=None)
    assert res.success and res.returned == "last iterate" and res.met
    np.testing.assert_allclose(res.x, [0.5, 1.25], atol=1e-6)
    np.testing.assert_allclose(res.lam_g, [1.0, 0.0, 0.0, (1 - prob.w) / prob.k], atol=1e-5)
    np.testing.assert_allclose(res.lam_x, 0.0, atol=1e-6)
    _, jac = prob.evaluate(res.x)
    grad_f = np.array([2 * prob.w * res.x[0], 1.0])
    np.testing.assert_allclose(grad_f + jac.T @ res.lam_g + res.lam_x, 0.0, atol=1e-5)


def test_best_feasible_iterate_is_returned_with_its_own_multipliers():
    """Stopped by the iteration limit where the last iterate misses the decay row, the solve returns its best
    feasible iterate k; its point and multipliers are the ones IPOPT itself returns when stopped at iteration k
    (where that iterate is the last), not those of the infeasible last iterate."""
    for n in range(2, 15):
        res = solve(ToyProblem(max_iter=n), stream=None)
        if res.returned.startswith("best feasible iterate"):
            break
    else:
        pytest.fail("no iteration limit leaves the toy's last iterate infeasible")
    k, of = map(int, re.fullmatch(r"best feasible iterate \((\d+) of (\d+)\)", res.returned).groups())
    assert of == n == res.iterations and k < n and res.met
    at_k = solve(ToyProblem(max_iter=k), stream=None)
    assert at_k.returned == "last iterate" and at_k.met
    np.testing.assert_allclose(res.x, at_k.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.lam_g, at_k.lam_g, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.lam_x, at_k.lam_x, rtol=1e-9, atol=1e-12)
    # and they are not yet the optimum's: the iterate is returned as it was
    assert abs(res.lam_g[0] - 1.0) > 1e-3


def test_one_feasibility_tolerance_on_both_paths():
    """A decay row at +5e-7 is met both by the best-feasible fallback's test of each iterate and by the final
    check of the point returned (SolveResult.met, which solve asks of its last iterate); at +2e-6 by neither."""
    assert 5e-7 < FEASIBILITY_TOL < 2e-6
    sens = np.array([True, True, True, False])
    lam_g = np.array([0.9, 0.0, 0.0, 0.05])
    for value, met in ((5e-7, True), (2e-6, False)):
        g = np.array([-0.01, -0.75, -0.75, value])
        progress = _Progress(2, 4, None, 0.0, sens, 3.0, 0.0)
        progress(x=ca.DM([0.4, 1.37]), f=1.37, g=ca.DM(g), lam_x=ca.DM([0.0, 0.0]), lam_g=ca.DM(lam_g))
        assert (progress.best is not None) == met, value
        if met:
            np.testing.assert_array_equal(progress.best.lam_g, lam_g)
            assert progress.best.objective == pytest.approx(1.37)
        res = SolveResult(x=np.array([0.4, 1.37]), theta=np.array([0.4]), status="", success=False, iterations=1,
                          wall_s=0.0, objective=1.37, g=g, lam_g=lam_g, names=ToyProblem.names)
        assert res.met == met and res.failing() == ([] if met else [("min_decay", value)])
    # a NaN row is not met
    nan = SolveResult(x=np.zeros(2), theta=np.zeros(1), status="", success=False, iterations=1, wall_s=0.0,
                      objective=0.0, g=np.array([-1.0, -1.0, -1.0, np.nan]), lam_g=np.zeros(4),
                      names=ToyProblem.names)
    assert not nan.met and nan.failing()[0][0] == "min_decay"


def test_guard_counts_the_trial_points_it_refuses(monkeypatch):
    """The decay row starts at -1, so the guard is GUARD = 5: IPOPT's long early steps land where
    exp(k (z - 1/2)) - 1 > 5, and exactly those distinct trial points are counted. With the guard off the count
    is zero, and both runs reach the same closed-form optimum."""
    assert nlp.GUARD == 5.0
    prob = ToyProblem(above_level=nlp.GUARD)
    res = solve(prob, stream=None)
    assert res.guarded_points > 0 and res.guarded_points == len(prob.above)
    monkeypatch.setattr(nlp, "GUARD", np.inf)
    prob_off = ToyProblem(above_level=5.0)
    off = solve(prob_off, stream=None)
    assert off.guarded_points == 0 and len(prob_off.above) > 0      # the same kind of trial points, not refused
    for r in (res, off):
        assert r.success
        np.testing.assert_allclose(r.x, [0.5, 1.25], atol=1e-6)


def test_unreachable_spec_is_refused_naming_the_constraint(tmp_path, capsys):
    """A sensitivity peak of 1.2 is below what this loop around an unstable plant can reach (its peaks stay
    near 2): exit 1, the sensitivity rows named with their excess, nothing written."""
    spec = small_spec(tmp_path, FEW_VARIABLES, ALL_GOALS.replace('peak = { value = 3.0', 'peak = { value = 1.2'),
                      max_iter=15)
    out = tmp_path / "out"
    assert tune_main(["--spec", str(spec), "--out", str(out), "--quiet"]) == 1
    text = capsys.readouterr().out
    assert "constraints not met" in text and "sensitivity_" in text
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
    # the best point is kept for inspection beside, never claimed, and one line says where and what gets there
    kept = tmp_path / "out-failing"
    body = (kept / "failing-controller.toml").read_text()
    assert body.startswith("# NOT MET, never claimed") and "[claims]" not in body
    assert json.loads((kept / "report.json").read_text())["status"]
    assert sorted(p.name for p in kept.iterdir()) == ["failing-controller.toml", "report.json", "spec.toml",
                                                     "start-controller.toml"]
    assert f"the best point reached is kept in {kept}" in text and "--from-schedule" in text


RELAXED_GOALS = ALL_GOALS.replace('floor = { value = 0.005', 'floor = { value = 0.002').replace(
    'rigid_body_floor = { value = 0.01', 'rigid_body_floor = { value = 0.004')
THREE_VARIABLES = '''
"tilt.d" = { lo = 0.5, hi = 2.0 }
"cross.p" = { lo = 0.0, hi = 20000.0, linear = 5000.0 }
"tilt.stage2.notch.beta" = { lo = 0.5, hi = 2.0 }
'''


def test_cli_writes_a_controller_that_loads_back_to_the_same_poles(tmp_path, model, capsys):
    spec_path = small_spec(tmp_path, THREE_VARIABLES, RELAXED_GOALS, max_iter=60, weight=1e-3)
    out = tmp_path / "tuned"
    assert tune_main(["--spec", str(spec_path), "--out", str(out), "--quiet"]) == 0
    files = {p.name for p in out.iterdir()}
    assert {"controller.toml", "report.json", "spec.toml", "start-controller.toml", "model.resolved.json",
            "poles.png", "sensitivity.png", "amplifiers.png"} <= files
    rep = json.loads((out / "report.json").read_text())
    assert rep["success"] and all(c["holds"] for c in rep["constraints"]) and rep["verification"]["passed"]
    assert set(rep["sensitivity_peak"]) == {"theta_x", "theta_y", "x", "y", "z"}
    ctrl = load_controller(out / "controller.toml")
    assert ctrl.claims["zone"] == "A" and ctrl.claims["from_rpm"] == 5000
    spec = load_spec(spec_path)
    theta = np.array([rep["variables"].get(n, v) for n, v in zip(spec.start.parameter_names(), spec.start.pack())])
    from shfes_opt.system.plant import build_plant
    plant = build_plant(model)
    a = np.sort_complex(build_closed_loop(plant, ctrl).linearize(5000 * RPM).poles())
    b = np.sort_complex(build_closed_loop(plant, spec.start).linearize(5000 * RPM, theta).poles())
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    assert all(p.kind == "tuned" for p in ctrl.provenance if p.key in {provenance_key(v.name) for v in spec.variables})


def test_a_design_margin_raises_the_nlps_floors_and_not_the_claims(tmp_path, model):
    """``[goals] design_margin = m``: the NLP's damping and decay rows are those of floors x (1 + m), read
    against the least damping and the rightmost oscillatory root of the loop's own dense eigenvalues; the
    claims (spec_floors) keep the goals' floors."""
    from shfes_opt.numerics.poles import oscillatory
    from shfes_opt.tuning.claims import spec_floors
    m = 0.3
    goals = ALL_GOALS.replace("[goals.min_damping]", f"[goals]\ndesign_margin = {{ value = {m}, "
                              'source = "designed: test" }\n[goals.min_damping]')
    spec = load_spec(small_spec(tmp_path, '"tilt.d" = { lo = 0.5, hi = 2.0 }', goals))
    plain = load_spec(small_spec(tmp_path, '"tilt.d" = { lo = 0.5, hi = 2.0 }', ALL_GOALS, name="plain"))
    assert spec.design_margin == m and plain.design_margin == 0.0 and plain.design_goals == plain.goals
    assert spec_floors(spec) == spec_floors(plain)
    assert spec_floors(spec).min_damping == 0.005 and spec_floors(spec).min_decay_per_s == 0.5
    prob = TuningProblem.build(spec, model)
    g, _ = prob.evaluate(np.r_[np.zeros(prob.nx - 1), 3.0])
    rows = dict(zip(prob.names, g))
    lam = np.linalg.eigvals(prob.cases[0].cl.linearize(5000 * RPM, prob.theta0).A)
    osc = oscillatory(lam) & (np.abs(lam) <= 2 * np.pi * 1000.0) & (np.abs(lam) > 0)
    zeta = -lam[osc].real / np.abs(lam[osc])
    floor = 0.005 * (1 + m)
    exact = (floor - zeta.min()) / floor                      # KS is above the max by at most log(N)/rho
    got = rows["nominal @ 5000 rpm: min_damping"]
    assert exact <= got <= exact + np.log(zeta.size) / 40.0 + 1e-9
    rate = 0.5 * (1 + m)
    exact = (rate + lam[oscillatory(lam)].real.max()) / rate
    got = rows["nominal @ 5000 rpm: min_decay"]
    assert exact <= got <= exact + np.log(oscillatory(lam).sum()) / 40.0 + 1e-9


@pytest.mark.parametrize("old, new, key", [
    ('"tilt.d" = { lo = 0.5, hi = 2.0 }', '"tilt.dd" = { lo = 0.5, hi = 2.0 }', "variables.tilt.dd"),
    ('"tilt.d" = { lo = 0.5, hi = 2.0 }', '"tilt.d" = { lo = 1.5, hi = 2.0 }', "variables.tilt.d"),
    ('peak = { value = 3.0', 'peak = { value = 0.5', "goals.max_sensitivity.peak"),
    ('rate_per_s = { value = 0.5', 'rate_per_s = { value = -1', "goals.min_decay.rate_per_s"),
    ('type = "max_sensitivity"', 'type = "min_voltage"', "objective.type"),
    ('[goals.min_damping]', '[goals]\ndesign_margin = { value = -0.1, source = "designed: x" }\n'
     '[goals.min_damping]', "goals.design_margin"),
])
def test_bad_spec_is_refused_in_one_line(tmp_path, capsys, old, new, key):
    p = small_spec(tmp_path, FEW_VARIABLES, ALL_GOALS)
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    assert tune_main(["--spec", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and str(p) in err[0]


TUNE_RESULTS = sorted(p.parent.name for p in (TUNING.parent / "results").glob("tune-*/report.json"))


def _regenerate_tune_lines() -> dict[str, dict[str, str]]:
    """results/regenerate.sh's shfes-tune lines: result folder -> its --spec, --model (the commands' defaults
    where not given)."""
    import shlex
    text = (TUNING.parent / "results" / "regenerate.sh").read_text().replace("\\\n", " ")
    lines = {}
    for line in text.splitlines():
        if line.startswith("shfes-tune "):
            words = shlex.split(line)
            opt = {w: words[i + 1] for i, w in enumerate(words[:-1]) if w.startswith("--")}
            lines[opt.get("--out", "results/tune-5000")] = {"spec": opt.get("--spec", "tuning/full-speed.toml"),
                                                            "model": opt.get("--model", "models/shfes-100kwh.toml")}
    return lines


@pytest.mark.parametrize("folder", TUNE_RESULTS)
def test_committed_tune_result_was_made_from_the_committed_files(folder):
    """Each committed tuning result was made by its line of results/regenerate.sh from today's files: the spec,
    start controller and model hashes are those of the files that line names (re-run it after changing any of
    them), and its controller claims what it verified, on that model."""
    import hashlib
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    root = TUNING.parent
    out = root / "results" / folder
    line = _regenerate_tune_lines()[f"results/{folder}"]
    rep = json.loads((out / "report.json").read_text())
    spec_file = root / line["spec"]
    assert rep["spec_sha256"] == sha(spec_file)
    assert (out / "spec.toml").read_bytes() == spec_file.read_bytes()
    assert rep["start_controller_sha256"] == sha(Path(load_spec(spec_file).start.path))
    assert rep["model_sha256"] == sha(root / line["model"])
    ctrl = load_controller(out / "controller.toml")
    assert ctrl.claims["model"] == line["model"]
    assert (ctrl.claims["from_rpm"], ctrl.claims["to_rpm"]) == tuple(rep["verification"]["band_rpm"])
    assert rep["verification"]["passed"] and rep["worst_sensitivity_peak"] <= 3.0


@pytest.mark.parametrize("folder", [pytest.param(f, marks=pytest.mark.slow) if f.endswith("-robust") else f
                                    for f in TUNE_RESULTS])
def test_tuned_verdict_survives_refining_the_model(folder, capsys):
    """Each committed tuned controller over its claimed band, on its claimed model (and a robust result's worst
    plants, which its claims name), with fit orders 6 and 12 (fitted and exact eddy), and at its design speeds
    with the full 144-DOF housing. The robust result's run (11 plants, about 2 minutes) is a slow test; CI's
    shfes-check --claimed checks its plants at the model's own fit order."""
    from shfes_opt.analysis.metrics import speed_metrics
    from shfes_opt.cli.check import main as check_main
    from shfes_opt.inputs.data import named_file
    from shfes_opt.inputs.model import load_model
    from shfes_opt.system.plant import build_plant
    path = TUNING.parent / "results" / folder / "controller.toml"
    for order in ("6", "12"):
        assert check_main([str(path), "--claimed", "--eddy-order", order]) == 0
    assert "on " + load_controller(path).claims["model"] in capsys.readouterr().out
    ctrl = load_controller(path)
    model = load_model(named_file(ctrl.claims["model"]))
    cl = build_closed_loop(build_plant(model.with_options(housing="full")), ctrl)
    for rpm in (4750.0, 5000.0, 5250.0):
        m = speed_metrics(cl, rpm, exact=True)
        assert m.exact.unstable_count == 0 and m.min_damping_ratio >= ctrl.claims["min_damping"]
        assert max(p.peak_abs for p in m.peaks) <= 3.0


def test_decentralised_twin_is_unstable_whatever_the_refinement(model, plant):
    """The tuned controller with its cross terms at zero, 5000 rpm: unstable with the exact eddy response
    for fit orders 6 and 12 and the full housing (the paper's decentralised failure, notches in place)."""
    import dataclasses

    from shfes_opt.analysis.metrics import speed_metrics
    from shfes_opt.control.blocks import CrossGains
    from shfes_opt.system.plant import build_plant
    ctrl = load_controller(TUNING.parent / "results" / "tune-5000" / "controller.toml")
    twin = dataclasses.replace(ctrl, cross=CrossGains(p=0.0, d=0.0))
    roots = []
    for m in (model.with_eddy_order(6), model.with_eddy_order(12), model.with_options(housing="full")):
        r = speed_metrics(build_closed_loop(build_plant(m), twin), 5000.0, exact=True, steady=False).exact
        assert r.unstable_count == 2 and r.max_real_part > 0.01
        roots.append(r.max_real_part)
    assert np.ptp(roots) < 1e-6
    assert speed_metrics(build_closed_loop(plant, ctrl), 5000.0, exact=True, steady=False).exact.unstable_count == 0


SCHEDULE = Path(__file__).resolve().parents[1] / "results" / "schedule-2500-5000" / "schedule.json"


def test_a_schedule_point_is_the_schedules_interpolation_as_a_controller_file(tmp_path):
    """The start of a design at any speed (issue 20, item 2): the committed schedule's point at a speed between
    two designs, written as a controller file and read back, is GainSchedule.theta there bit for bit, and every
    scheduled value says where it came from."""
    sched = load_schedule(SCHEDULE)
    file = tmp_path / "point.toml"
    file.write_text(schedule_point(SCHEDULE, 3370.0))
    ctrl = load_controller(file)
    assert np.array_equal(ctrl.pack(), sched.theta(3370.0))
    assert ctrl.parameter_names() == sched.structure.parameter_names()
    sources = {p.key: p.source for p in ctrl.provenance}
    assert all("schedule-2500-5000/schedule.json at 3370 rpm" in sources[provenance_key(n)]
               for n in ctrl.parameter_names())


@pytest.mark.parametrize("argv, says", [
    (["--speed", "2000"], "outside results/schedule-2500-5000/schedule.json's design speeds 2500-5000 rpm"),
    (["--speed", "3000", "--from-schedule", str(SCHEDULE), "--from", "tuning/full-speed-start.toml"],
     "--from-schedule: give it with --speed, and not with --from"),
    (["--from-schedule", str(SCHEDULE)], "--from-schedule: give it with --speed"),
    (["--speed", "3000", "--from-schedule", "no-such.json"], "no-such.json"),
])
def test_a_schedule_start_it_cannot_take_is_one_line_exit_2(argv, says, tmp_path, capsys):
    out = tmp_path / "o"
    assert tune_main([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and "Traceback" not in err[0]
    assert not out.exists()


@pytest.mark.slow
def test_tune_between_designs_starts_from_the_committed_schedule(tmp_path, capsys):
    """``shfes-tune --speed 3370`` (outside the default spec's 4750-5250 rpm, between two designs of the committed
    schedule): one line says it starts from the schedule's point with the schedule's spec, the report and
    start-controller.toml name that start, and the design meets its spec over 3200-3540 rpm (a few iterations:
    the schedule's point there is feasible, and the best feasible iterate is returned)."""
    out = tmp_path / "t"
    assert tune_main(["--speed", "3370", "--max-iter", "3", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "3370 rpm lies outside tuning/full-speed.toml's band: starting from " \
           "results/schedule-2500-5000/schedule.json at 3370 rpm with tuning/schedule.toml" in err
    rep = json.loads((out / "report.json").read_text())
    assert rep["spec"] == "schedule" and rep["start_controller"] == "schedule-point-3370"
    assert rep["bounds_about"] == "full-speed-start"
    assert rep["verification"]["passed"] and rep["speeds_rpm"] == pytest.approx([3201.5, 3370.0, 3538.5])
    assert (out / "start-controller.toml").read_text() == schedule_point(SCHEDULE, 3370.0)
