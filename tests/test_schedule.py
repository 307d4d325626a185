"""Gain schedules: interpolation between two design points (geometric for positive parameters, arithmetic for
signed ones, held outside the range), the file round trip, shfes-check and shfes-analyze on a schedule, and bad
schedule files refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from shfes_opt.cli.analyze import main as analyze_main
from shfes_opt.cli.check import main as check_main
from shfes_opt.control.controller import load_controller
from shfes_opt.output.files import json_bytes
from shfes_opt.tuning.schedule import GainSchedule, load_schedule

ROOT = Path(__file__).resolve().parent.parent
TUNED = ROOT / "results" / "tune-5000" / "controller.toml"


def _write(tmp_path: Path, sched: GainSchedule, claims: dict | None = None) -> Path:
    shutil.copy(sched.structure.path, tmp_path / "structure.toml")
    body = dict(sched.to_dict(), structure_file="structure.toml")
    if claims:
        body["claims"] = claims
    p = tmp_path / "schedule.json"
    p.write_bytes(json_bytes(body))
    return p


def test_interpolation_between_two_design_points(tmp_path):
    ctrl = load_controller(TUNED)
    a = ctrl.pack()
    b = a.copy()
    names = ctrl.parameter_names()
    i_p, i_x = names.index("tilt.p"), names.index("cross.d")
    b[i_p] = a[i_p] * 4.0
    b[i_x] = -a[i_x]                                   # signed: interpolated as a value, not a logarithm
    sched = GainSchedule.from_designs(ctrl, [4000.0, 5000.0], [a, b])
    mid = sched.theta(4500.0)
    assert mid[i_p] == pytest.approx(2.0 * a[i_p], rel=1e-12)          # geometric mean of a and 4a
    assert mid[i_x] == pytest.approx(0.0, abs=1e-12)                   # arithmetic mean of x and -x
    assert sched.theta(4250.0)[i_p] == pytest.approx(np.sqrt(2.0) * a[i_p], rel=1e-12)
    np.testing.assert_array_equal(sched.theta(3000.0), a)              # held below the range
    np.testing.assert_array_equal(sched.theta(6000.0), b)
    back = load_schedule(_write(tmp_path, sched))
    for rpm in np.linspace(3900, 5100, 13):
        np.testing.assert_allclose(back.theta(rpm), sched.theta(rpm), rtol=1e-15)


def test_check_of_a_constant_schedule_matches_the_controller(tmp_path, capsys):
    ctrl = load_controller(TUNED)
    sched = GainSchedule.from_designs(ctrl, [4750.0, 5250.0], [ctrl.pack(), ctrl.pack()])
    path = _write(tmp_path, sched, claims=dict(ctrl.claims))
    assert check_main([str(path), "--claimed", "--step", "10"]) == 0
    out_s = capsys.readouterr().out
    assert check_main([str(TUNED), "--claimed", "--step", "10"]) == 0
    out_c = capsys.readouterr().out
    tail = lambda s: s.split("; worst: ")[1]  # noqa: E731
    assert tail(out_s.splitlines()[0]) == tail(out_c.splitlines()[0])
    assert analyze_main(["--schedule", str(path), "--speed", "5000", "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert analyze_main(["--controller", str(TUNED), "--speed", "5000", "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(np.array(a["poles"]), np.array(b["poles"]), rtol=1e-12, atol=1e-9)  # exp(log x)


@pytest.mark.parametrize("key, value", [("kind", "something else"), ("design_speeds_rpm", [5000.0, 4000.0]),
                                        ("theta", [[1.0, 2.0]]), ("parameters", ["tilt.p"])])
def test_bad_schedule_is_refused_in_one_line(tmp_path, capsys, key, value):
    ctrl = load_controller(TUNED)
    sched = GainSchedule.from_designs(ctrl, [4000.0, 5000.0], [ctrl.pack(), ctrl.pack()])
    path = _write(tmp_path, sched)
    body = json.loads(path.read_text())
    body[key] = value
    path.write_text(json.dumps(body))
    assert check_main([str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]


def _fake_result(names, g, theta, status="Solve_Succeeded"):
    """A stand-in for :class:`~shfes_opt.tuning.nlp.SolveResult`: the constraints ``g`` (met where <= 0)."""
    from types import SimpleNamespace
    g = np.asarray(g, float)
    return SimpleNamespace(names=names, g=g, theta=theta, status=status,
                           failing=lambda: [(n, float(v)) for n, v in zip(names, g) if v > 0])


def test_a_refinement_point_that_cannot_be_met_is_named(monkeypatch):
    """Where the interpolation falls short between two design points, a point is added midway, warm-started from
    the end nearer the first shortfall; when that point cannot be met, _refine says so (not "every design point
    met") and returns no new point; a point that is met is returned."""
    from types import SimpleNamespace

    import shfes_opt.tuning.nlp as nlp
    from shfes_opt.workflows.schedule import _refine
    seen = []

    def fake_solve(prob, stream=None, max_iter=None):
        speeds, theta = prob
        seen.append((speeds[1], float(theta[0])))
        ok = speeds[1] != 3620.0
        return _fake_result(["nominal @ 3620 rpm: min_damping"], [-1.0 if ok else 0.4], theta,
                            "Maximum_Iterations_Exceeded")

    monkeypatch.setattr(nlp, "solve", fake_solve)
    points = {s: SimpleNamespace(theta=np.array([s])) for s in (3500.0, 3750.0, 4000.0)}
    spec = SimpleNamespace(spread=0.05, neighbour_max_iter=40)
    base = SimpleNamespace(retarget=lambda speeds, theta: (speeds, theta))
    done = lambda rpm, res, how: None  # noqa: E731
    assert _refine([3880.0], [3500.0, 3750.0, 4000.0], points, spec, base, None, done) == ([3880.0], [])
    assert seen[-1] == (3880.0, 4000.0)                         # warm-started from the nearer end
    added, failure = _refine([3600.0], [3500.0, 3750.0, 4000.0], points, spec, base, None, done)
    assert added == [] and len(failure) == 1
    assert "3620 rpm is not met" in failure[0] and "min_damping at nominal @ 3620 rpm +0.4" in failure[0]
    assert "every design point met" not in failure[0]


def test_two_neighbour_chains_cover_a_point_one_of_them_fails(monkeypatch):
    """The schedule's design points as two fixed halves (down from the top, up from the bottom): a point the down
    chain cannot meet, and those below it, are tuned by the up chain carrying on from its end, each point
    warm-started from its own chain."""
    from types import SimpleNamespace

    import shfes_opt.tuning.nlp as nlp
    from shfes_opt.workflows.schedule import _chains
    designs = np.arange(5000.0, 2499.0, -250.0)
    calls, iters = [], []

    def fake_solve(prob, stream=None, max_iter=None):
        rpm, theta = prob
        calls.append((rpm, float(theta[0])))
        iters.append(max_iter)
        ok = not (rpm == 4250.0 and theta[0] == 1.0)            # the down chain fails at 4250 rpm
        return _fake_result(["g"], [-1.0 if ok else 0.5], theta)

    monkeypatch.setattr(nlp, "solve", fake_solve)
    spec = SimpleNamespace(start=None, start_high=SimpleNamespace(pack=lambda: np.array([1.0])),
                           start_low=SimpleNamespace(pack=lambda: np.array([0.0])), spread=0.05, max_iter=100,
                           neighbour_max_iter=40)
    base = SimpleNamespace(retarget=lambda speeds, theta: (speeds[1], theta))
    got = {}
    _chains(designs, spec, None, base, 1, None, lambda rpm, res, ch: got.update({rpm: (float(res.g[0]) < 0, ch)}),
            False)
    assert sorted(got) == sorted(designs)
    assert all(ok for ok, _ in got.values())
    assert {r for r, (_, ch) in got.items() if ch == "down chain"} == {5000.0, 4750.0, 4500.0}
    assert {r for r, (_, ch) in got.items() if ch == "up chain"} == set(designs[designs <= 4250])
    # the up chain's own half first (2500-3500 rpm), then the hand-over 3750, 4000, 4250 from its end
    assert [r for r, t in calls if t == 0.0] == [2500.0, 2750.0, 3000.0, 3250.0, 3500.0, 3750.0, 4000.0, 4250.0]
    assert calls.count((4250.0, 1.0)) == 1 and len(calls) == len(designs) + 1     # each point tried once a side
    # the up chain's first point (a cold start) gets the spec's max_iter; the others, warm-started from a
    # neighbour or from start_high, neighbour_max_iter
    assert [r for (r, _), n in zip(calls, iters) if n == 100] == [2500.0]
    assert set(iters) == {100, 40}


SCHEDULE = ROOT / "results" / "schedule-2500-5000"


def test_committed_schedule_was_made_from_the_committed_files():
    """results/schedule-2500-5000 holds the hashes of today's spec and model (re-run ``shfes-schedule`` after
    changing either), its structure is the spec's start, its claims cover 2500-5000 rpm, and its report says
    the interpolated gains were verified every 10 rpm there."""
    import hashlib
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    body = json.loads((SCHEDULE / "schedule.json").read_text())
    rep = json.loads((SCHEDULE / "report.json").read_text())
    assert body["spec_sha256"] == sha(ROOT / "tuning" / "schedule.toml")
    assert body["model_sha256"] == sha(ROOT / "models" / "shfes-100kwh.toml")
    assert body["start_high_sha256"] == sha(ROOT / "results" / "tune-5000" / "controller.toml")
    assert body["start_low_sha256"] == sha(ROOT / "tuning" / "schedule-low-start.toml")
    assert (SCHEDULE / "spec.toml").read_bytes() == (ROOT / "tuning" / "schedule.toml").read_bytes()
    assert (SCHEDULE / "structure.toml").read_bytes() == (ROOT / "tuning" / "full-speed-start.toml").read_bytes()
    assert (body["claims"]["from_rpm"], body["claims"]["to_rpm"]) == (2500.0, 5000.0)
    grid = [2500.0 + 250.0 * k for k in range(11)]
    added = [s for s in body["design_speeds_rpm"] if s not in grid]       # midway points the verification added
    assert sorted(grid + added) == body["design_speeds_rpm"] and added == rep["refinements_rpm"]
    assert rep["verification"]["passed"] and rep["verification"]["speeds"] == 251
    assert set(rep["verification"]["plants"]) == {"nominal", "weak (+-0.1)", "strong (+-0.1)"}


@pytest.mark.parametrize("folder", [SCHEDULE, pytest.param(SCHEDULE.parent / "schedule-2500-5000-robust",
                                                             marks=pytest.mark.slow)], ids=lambda f: f.name)
def test_committed_schedule_verdict_survives_refining_the_model(model, capsys, folder):
    """The interpolated schedule every 10 rpm over 2500-5000 rpm with eddy fit orders 6 and 12 (fitted and exact
    eddy response), and with the full 144-DOF housing midway between design points, where interpolation is
    least like any tuned point: the chain schedule (default run) and the robust one (slow, the same test)."""
    from shfes_opt.analysis.metrics import speed_metrics
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.system.plant import build_plant
    from shfes_opt.tuning.spec import load_spec
    peak_limit = load_spec(ROOT / "tuning" / "schedule.toml").peak_limit     # the spec's zone-A bound
    path = folder / "schedule.json"
    for order in ("6", "12"):
        assert check_main([str(path), "--claimed", "--eddy-order", order]) == 0
    capsys.readouterr()
    sched = load_schedule(path)
    claims = json.loads(path.read_text())["claims"]
    cl = build_closed_loop(build_plant(model.with_options(housing="full")), sched.structure)
    for rpm in (2625.0, 3125.0, 3625.0, 4125.0, 4625.0):
        m = speed_metrics(cl, rpm, sched.theta(rpm), exact=True)
        assert m.exact.unstable_count == 0 and m.min_damping_ratio >= claims["min_damping"]
        assert max(p.peak_abs for p in m.peaks) <= peak_limit


def test_warm_started_design_points_start_from_their_own_point(monkeypatch):
    """With a warm schedule every design point is tuned from the warm schedule's value at its own speed (no
    chain: a point's result does not feed another's), with the spec's neighbour_max_iter, and a failing point
    does not stop the others."""
    from types import SimpleNamespace

    import shfes_opt.tuning.nlp as nlp
    from shfes_opt.workflows.schedule import _warm_points
    ctrl = load_controller(TUNED)
    th = ctrl.pack()
    warm = GainSchedule.from_designs(ctrl, [2500.0, 3620.0, 5000.0], [th * 0.5, th, th * 2.0])
    calls = []

    def fake_solve(prob, stream=None, max_iter=None):
        rpm, theta = prob
        calls.append((rpm, theta.copy(), max_iter))
        return _fake_result(["g"], [0.5 if rpm == 3620.0 else -1.0], theta * 10.0)

    monkeypatch.setattr(nlp, "solve", fake_solve)
    spec = SimpleNamespace(spread=0.05, neighbour_max_iter=60)
    base = SimpleNamespace(retarget=lambda speeds, theta: (speeds[1], theta))
    got = {}
    _warm_points(np.array([5000.0, 3620.0, 2500.0]), spec, None, base, warm, 1, None,
                 lambda rpm, res, how: got.update({rpm: (res, how)}), False)
    assert [c[0] for c in calls] == [5000.0, 3620.0, 2500.0]
    for rpm, theta, n in calls:
        np.testing.assert_array_equal(theta, warm.theta(rpm))
        assert n == 60
    assert sorted(got) == [2500.0, 3620.0, 5000.0] and {h for _, h in got.values()} == {"warm start"}
    assert got[3620.0][0].failing() and not got[2500.0][0].failing()


def test_a_warm_schedule_must_hold_both_ends_of_the_range():
    from shfes_opt.workflows.schedule import schedule
    ctrl = load_controller(TUNED)
    warm = GainSchedule.from_designs(ctrl, [4000.0, 5000.0], [ctrl.pack(), ctrl.pack()])
    with pytest.raises(ValueError, match="must include both ends"):
        schedule(3000.0, 5000.0, 250.0, warm=warm)


def test_a_spec_names_its_warm_schedule(tmp_path):
    """``[structure] start_schedule``: the committed chain schedule for the robust spec (its design speeds, 3620
    rpm among them, and a hash of the file); a schedule of other stages is one line naming the key."""
    from shfes_opt.inputs.params import InputError
    from shfes_opt.tuning.spec import load_spec
    spec = load_spec(ROOT / "tuning" / "schedule-robust.toml")
    committed = load_schedule(ROOT / "results" / "schedule-2500-5000" / "schedule.json")
    np.testing.assert_array_equal(spec.start_schedule.design_rpm, committed.design_rpm)
    assert 3620.0 in spec.start_schedule.design_rpm
    assert len(spec.start_schedule.meta["file_sha256"]) == 64
    assert "file_sha256" not in spec.start_schedule.to_dict()
    siso = load_controller(ROOT / "tuning" / "baseline-siso.toml")
    other = _write(tmp_path, GainSchedule.from_designs(siso, [5000.0], [siso.pack()]))
    text = (ROOT / "tuning" / "schedule-robust.toml").read_text()
    for name in ("full-speed-start.toml", "uncertainty.toml"):
        shutil.copy(ROOT / "tuning" / name, tmp_path / name)
    bad = tmp_path / "spec.toml"
    bad.write_text(text.replace('start_schedule = "../results/schedule-2500-5000/schedule.json"',
                                f'start_schedule = "{other.name}"'))
    with pytest.raises(InputError, match="start_schedule") as e:
        load_spec(bad)
    assert "\n" not in str(e.value)
