"""The robust schedule's rounds (shfes_opt.workflows.robust_schedule): every violating worst plant found over the
range joins every design point's plants, the next round starts from this round's design points, and the rounds
stop at the first with no violation (robust as far as searched) or with the evidence."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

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
