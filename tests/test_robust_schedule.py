"""The robust schedule's rounds (shfes_opt.workflows.robust_schedule): every violating worst plant found over the
range joins every design point's plants, the next round starts from this round's design points, and the rounds
stop at the first with no violation (robust as far as searched) or with the evidence."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from recorded_box import check_worst_plants

import shfes_opt.workflows.robust_schedule as rs
from shfes_opt.inputs.data import DATA
from shfes_opt.workflows.tune import NotMet

SPEC = DATA / "tuning" / "schedule-robust.toml"


def _search(violating: list[tuple[str, tuple]]):
    """A stand-in worst-case result whose rows ``(name, x)`` violate their goals (value > 0)."""
    rows = tuple(SimpleNamespace(name=n, value=0.1, speed_rpm=3000.0, x=np.asarray(x)) for n, x in violating)
    return SimpleNamespace(rows=rows, verified=(), summary=lambda: {"rows": []}, models=lambda: {})


def _schedule(gains):
    """A stand-in schedule that passed, with two design points."""
    pt = SimpleNamespace(status="Maximum_Iterations_Exceeded", iterations=60, failing=lambda: [])
    return SimpleNamespace(passed=True, speeds_rpm=[2500.0, 5000.0], gains=gains, failure=(), wall_s=1.0,
                           points={2500.0: pt, 5000.0: pt}, refinements_rpm=())


def test_violating_plants_join_every_round_and_warm_start_the_next(monkeypatch):
    calls = []
    plans = iter([[("min_damping", (1.01,) * 26), ("decay", (0.99,) * 26)], [("min_damping", (1.02,) * 26)], []])

    def fake_schedule(lo, hi, step, *, spec, model, jobs, max_iter, progress, warm):
        calls.append(([p.label for p in spec.plants], warm))
        return _schedule(f"gains {len(calls)}")

    monkeypatch.setattr(rs, "schedule", fake_schedule)
    monkeypatch.setattr(rs, "worst_case", lambda *a, **k: _search(next(plans)))
    r = rs.robust_schedule(spec=SPEC, rounds=5)
    assert len(r.rounds) == 3 and r.robust
    assert calls[0] == (["nominal", "weak (+-0.1)", "strong (+-0.1)"], None)      # round 1: as the spec says
    assert calls[1][0][3:] == ["worst min_damping (round 1)", "worst decay (round 1)"] and calls[1][1] == "gains 1"
    assert calls[2][0][5:] == ["worst min_damping (round 2)"] and calls[2][1] == "gains 2"
    assert r.uncertainty.scale == pytest.approx(0.1)                 # the spec's box_scale


def test_rounds_run_out_with_the_evidence_and_nothing_saved(monkeypatch, tmp_path):
    monkeypatch.setattr(rs, "schedule", lambda *a, **k: _schedule("g"))
    monkeypatch.setattr(rs, "worst_case", lambda *a, **k: _search([("sensitivity_tilt", (1.0,) * 26)]))
    r = rs.robust_schedule(spec=SPEC, rounds=2)
    assert not r.robust and len(r.rounds) == 2
    stop = r.summary()["stopped"]
    assert stop["reason"] == "rounds exhausted with violating plants"
    assert stop["violations"][0]["row"] == "sensitivity_tilt" and stop["violations"][0]["speed_rpm"] == 3000.0
    with pytest.raises(NotMet):
        r.save(tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_shfes_schedule_robust_needs_a_spec_that_names_its_uncertainty(tmp_path, capsys):
    from shfes_opt.cli.schedule import main
    assert main(["--robust", "--spec", str(DATA / "tuning" / "schedule.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "names no uncertainty" in err[0]
    assert not (tmp_path / "o").exists()


ROBUST = DATA / "results" / "schedule-2500-5000-robust"


@pytest.mark.skipif(not (ROBUST / "schedule.json").exists(), reason="no committed robust schedule")
def test_the_committed_robust_schedule_claims_its_box_and_worst_plants_and_starts_from_the_chain():
    """results/schedule-2500-5000-robust: its claims name the spec's uncertainty file and box scale and exactly
    the worst plants in its folder, each holding the base model's values at the point robust.json reports (inside
    the scaled box its folder's copy of the uncertainty file records); its design speeds are those of the chain
    schedule it was warm-started from, whose file hash it records; its spec is today's tuning/schedule-robust.toml;
    the last round found no violating plant."""
    import hashlib
    import json

    from shfes_opt.inputs.data import record_name
    from shfes_opt.tuning.schedule import load_schedule
    from shfes_opt.tuning.spec import load_spec
    spec = load_spec(SPEC)
    sched = load_schedule(ROBUST / "schedule.json")
    claims = sched.claims
    assert claims["uncertainty"] == record_name(spec.uncertainty) == "tuning/uncertainty.toml"
    assert claims["box_scale"] == spec.box_scale == 0.1
    files = sorted(p.relative_to(ROBUST).as_posix() for p in (ROBUST / "worst").glob("*.toml"))
    assert sorted(claims["worst_plants"]) == files and files
    chain = DATA / "results" / "schedule-2500-5000" / "schedule.json"
    np.testing.assert_array_equal(sched.design_rpm, load_schedule(chain).design_rpm)
    body = json.loads((ROBUST / "schedule.json").read_text())
    assert body["start_schedule_sha256"] == hashlib.sha256(chain.read_bytes()).hexdigest()
    assert body["spec_sha256"] == spec.sha256
    assert (ROBUST / "spec.toml").read_bytes() == SPEC.read_bytes()
    rep = json.loads((ROBUST / "robust.json").read_text())
    assert rep["robust_as_far_as_searched"] and rep["box_scale"] == 0.1
    last = rep["rounds"][-1]
    assert last["schedule_passed"] and last["violations"] == []
    # the box it was designed over: the copy in its folder (tuning/uncertainty.toml has changed since)
    assert check_worst_plants(ROBUST, spec.box_scale) == files


def test_shfes_schedule_robust_that_runs_out_says_so_and_writes_nothing(monkeypatch, tmp_path, capsys):
    """The command's end (cli.robust.finish_rounds, shared with shfes-tune --robust): a line per round with its
    violations, the reason it is not robust, exit 1 and no folder."""
    import shfes_opt.cli.schedule as cli
    monkeypatch.setattr(rs, "schedule", lambda *a, **k: _schedule("g"))
    monkeypatch.setattr(rs, "worst_case", lambda *a, **k: _search([("sensitivity_tilt", (1.0,) * 26)]))
    monkeypatch.setattr(cli, "robust_schedule", lambda *a, **k: rs.robust_schedule(spec=SPEC, rounds=1))
    assert cli.main(["--robust", "--spec", str(SPEC), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("  round 1: 3 plants, 2 design points") and "sensitivity_tilt +0.1 at 3000 rpm" in out[0]
    assert "not robust over shfes-100kwh-box x0.1" in out[1] and "rounds exhausted with violating plants" in out[1]
    assert not (tmp_path / "o").exists()
