"""The Monte Carlo certificate (issue 17, item 4): the Clopper-Pearson bound against scipy's exact binomial
interval, the same draws for 1 and 2 processes and on a Dask LocalCluster, a failing draw's model file that
reproduces the failure through ``check``, a refused draw counted apart, and the command's bad input."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

import shfes_opt as s
from shfes_opt.cli.robust import main
from shfes_opt.inputs.params import read_input_file, tomllib
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.workflows.robust import clopper_pearson_upper, monte_carlo

TARGET = s.DATA / "results" / "tune-5000" / "controller.toml"
UNCERTAINTY = s.DATA / "tuning" / "uncertainty.toml"
#: A short band of the claimed 4750-5250 rpm (two speeds) keeps a draw at a plant build and two speeds' check.
BAND = {"from_rpm": 4990.0, "to_rpm": 5000.0, "step_rpm": 10.0}


@pytest.mark.parametrize("k, n", [(0, 1), (0, 10), (0, 1000), (1, 3), (3, 50), (17, 200), (9, 10), (10, 10)])
def test_clopper_pearson_is_the_upper_end_of_the_exact_90_percent_interval(k, n):
    # the two-sided 90 % exact interval's upper end is the one-sided 95 % upper bound
    ref = binomtest(k, n).proportion_ci(confidence_level=0.90, method="exact").high
    np.testing.assert_allclose(clopper_pearson_upper(k, n), ref, rtol=1e-10, atol=1e-14)


def test_no_failure_in_1000_draws_bounds_the_failure_probability_by_0_3_percent():
    b = clopper_pearson_upper(0, 1000)
    assert b <= 0.003
    np.testing.assert_allclose(b, 1 - 0.05 ** (1 / 1000), rtol=1e-12, atol=0)
    with pytest.raises(ValueError):
        clopper_pearson_upper(0, 0)


@pytest.fixture(scope="module")
def three_draws():
    return monte_carlo(TARGET, UNCERTAINTY, draws=3, seed=0, **BAND)


def test_the_draws_do_not_depend_on_the_workers(three_draws):
    distributed = pytest.importorskip("distributed")
    two = monte_carlo(TARGET, UNCERTAINTY, draws=3, seed=0, jobs=2, **BAND)
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None) as lc, \
            distributed.Client(lc) as client:
        dask = monte_carlo(TARGET, UNCERTAINTY, draws=3, seed=0, scheduler=client, **BAND)
    assert [d.index for d in three_draws.draws] == [0, 1, 2]
    np.testing.assert_array_equal(np.array([d.x for d in three_draws.draws]),
                                  load_uncertainty(UNCERTAINTY).sample(3, 0))
    assert two.draws == three_draws.draws
    assert dask.draws == three_draws.draws
    assert two.files() == three_draws.files() == dask.files()
    assert (three_draws.workers, two.workers) == ("1 process", "2 processes")


def test_a_failing_draw_is_written_as_a_model_file_that_reproduces_it(three_draws, tmp_path):
    r = three_draws
    # draw 2 of seed 0 has its least damping 0.0045 at 4990-5000 rpm, below the claimed floor 0.005
    assert r.failing, "the shipped box's draws 0-2 of seed 0 all pass: pick a draw that fails the claimed floors"
    assert not r.passed and r.summary()["failed"] == len(r.failing)
    out = r.save(tmp_path / "mc")
    for d in r.failing:
        path = out / "failing" / f"draw-{d.index}.toml"
        assert d.model_sha256 == s.load_model(path).sha256          # the drawn model itself, byte for byte
        again = s.check(TARGET, BAND["from_rpm"], BAND["to_rpm"], BAND["step_rpm"], model=path, claimed=True)
        assert not again.passed
        assert tuple(dict.fromkeys(x.quantity for x in again.result.shortfalls)) == d.shortfalls
        assert again.worst["min_damping_ratio"] == d.worst["min_damping_ratio"]
    ok = [d for d in r.draws if d.passed]
    assert all(not (out / "failing" / f"draw-{d.index}.toml").exists() for d in ok)
    report = tomllib.loads((out / "uncertainty.toml").read_text())    # the box as read, beside the draws
    assert report["base"]["model"] == "models/shfes-100kwh.toml"
    rows = (out / "draws.csv").read_text().splitlines()
    assert len(rows) == 4 and rows[0].startswith("index,refused,passed,")


def test_a_refused_draw_is_counted_apart(tmp_path):
    # It down to x0.9: below x0.989 (Ip/It = 1.978) a draw breaks the inertia triangle Ip <= 2 It and the loader
    # refuses it; seed 0 draws It x0.958, x0.936 (refused) and x1.049 (checked)
    text = read_input_file(UNCERTAINTY).decode()
    text, n = re.subn(r'(\[parameters\."rotor\.transverse_inertia_kg_m2"\]\s*\nkind = "factor"\s*\nlo = \{ value = )'
                      r"[0-9.]+", r"\g<1>0.9", text)
    assert n == 1
    bad = tmp_path / "uncertainty.toml"
    bad.write_text(text)
    r = monte_carlo(TARGET, bad, draws=3, seed=0, **BAND)
    it = load_uncertainty(bad).sample(3, 0)[:, -1]
    assert [d.index for d in r.refused] == [i for i in range(3) if it[i] < 0.989] == [0, 1]
    assert [d.index for d in r.checked] == [2] and all(not d.failed for d in r.refused)
    assert all("inertia" in d.refused.lower() or "ip" in d.refused.lower() for d in r.refused)
    summary = r.summary()
    assert (summary["draws"], summary["refused"], summary["checked"]) == (3, 2, 1)
    assert summary["refused_draws"][0]["draw"] == 0


@pytest.mark.parametrize("argv, says", [
    (["--draws", "3", "--uncertainty", "no-such-uncertainty.toml"], "no-such-uncertainty.toml"),
    (["--draws", "0"], "--draws"),
    (["--draws", "2", "--jobs", "0"], "--jobs"),
])
def test_bad_input_is_one_line_and_exit_2(argv, says, tmp_path, capsys):
    assert main([str(TARGET), *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and says in err and err.startswith("shfes-robust: ")
    assert not (tmp_path / "out").exists()


def test_the_command_writes_the_folder_and_exits_1_on_a_failing_draw(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main([str(TARGET), "--draws", "3", "--from", "4990", "--to", "5000", "--out", str(out), "--quiet"]) == 1
    said = capsys.readouterr().out
    row = list(csv.DictReader((out / "draws.csv").read_text().splitlines()))[2]
    assert row["met_damping"] == "0" and float(row["min_damping_ratio"]) < 0.005
    assert f"draw 2 fails damping (least damping {float(row['min_damping_ratio']):.4g}" in said
    assert "failing/draw-2.toml" in said
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "draws.csv", "failing/draw-2.toml", "model.toml", "report.json", "robust.png", "uncertainty.toml"]
    assert Path(out / "uncertainty.toml").read_bytes() == read_input_file(UNCERTAINTY)
    assert Path(out / "model.toml").read_bytes() == read_input_file(s.DATA / "models" / "shfes-100kwh.toml")


def test_a_robust_claim_names_the_box_its_draws_come_from(tmp_path, capsys):
    """A controller whose claims name an uncertainty file and a box scale is drawn from that box, scaled about
    nominal: each point is nominal + s (point of the whole box - nominal), the same draw index of the same seed
    (uniform and truncated-normal ranges are both affine in their ends); an explicit box or scale replaces the
    claims'."""
    text = TARGET.read_text().replace("[claims]\n", '[claims]\nuncertainty = "tuning/uncertainty.toml"\n'
                                                    "box_scale = 0.25\n", 1)
    claimed = tmp_path / "controller.toml"
    claimed.write_text(text)
    band = {"from_rpm": 5000.0, "to_rpm": 5000.0}
    r = monte_carlo(claimed, draws=2, seed=0, **band)
    unc = load_uncertainty(UNCERTAINTY)
    whole, nom = unc.sample(2, 0), unc.nominal()
    np.testing.assert_allclose(np.array([d.x for d in r.draws]), nom + 0.25 * (whole - nom), rtol=1e-12, atol=1e-15)
    summary = r.summary()
    assert summary["box_scale"] == 0.25 and summary["box"].endswith("x0.25")
    assert r.uncertainty.scale == 0.25 and r.uncertainty.scaled(0.5).scale == 0.125
    full = monte_carlo(claimed, UNCERTAINTY, draws=1, seed=0, **band)          # the file given: its whole box
    np.testing.assert_array_equal(full.draws[0].x, whole[0])
    half = monte_carlo(claimed, draws=1, seed=0, box_scale=0.5, **band)
    np.testing.assert_allclose(half.draws[0].x, nom + 0.5 * (whole[0] - nom), rtol=1e-12)
    assert main([str(claimed), "--draws", "1", "--from", "5000", "--to", "5000", "--out", str(tmp_path / "o"),
                 "--quiet"]) in (0, 1)
    said = capsys.readouterr().out
    assert "tuning/uncertainty.toml (box x0.25)" in said
    assert main([str(claimed), "--draws", "1", "--box-scale", "0", "--out", str(tmp_path / "p")]) == 2
    assert "--box-scale" in capsys.readouterr().err


def test_a_spec_judges_every_draw_on_its_goals_floors(tmp_path, capsys):
    """--spec SPEC: every draw judged with the floors of the spec's goals (all seven), the range still the
    claims': the same verdicts and worst values as a copy of the controller whose claims name those floors."""
    spec = s.DATA / "tuning" / "full-speed-robust.toml"
    text = TARGET.read_text()
    old = 'floors = ["stability", "damping", "zone", "headroom"]\n'
    assert old in text
    copy = tmp_path / "controller.toml"
    copy.write_text(text.replace(old, 'rigid_body_damping = 0.01\nmin_decay_per_s = 0.5\ndac_headroom = 0.2\nfloors = '
                                      '["stability", "damping", "zone", "headroom", "rigid_body", "decay", "dac"]\n'))
    assert main([str(TARGET), "--draws", "2", "--from", "5000", "--to", "5000", "--spec", str(spec),
                 "--out", str(tmp_path / "a"), "--quiet"]) in (0, 1)
    assert f"the floors of {spec}" in capsys.readouterr().out
    a = json.loads((tmp_path / "a" / "report.json").read_text())
    b = monte_carlo(copy, UNCERTAINTY, draws=2, seed=0, from_rpm=5000.0, to_rpm=5000.0).summary()
    seven = ["stability", "damping", "zone", "headroom", "rigid_body", "decay", "dac"]
    assert list(a["floor_failure_upper_95"]) == list(b["floor_failure_upper_95"]) == ["stable_fitted", "stable_exact",
                                                                                      *seven]
    assert not a["claimed"] and b["claimed"] and a["floors"] == b["floors"]
    assert (a["fraction"], a["worst"], a["failing"]) == (b["fraction"], b["worst"], b["failing"])
    assert main([str(TARGET), "--draws", "1", "--spec", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "c")]) == 2
    assert "nope.toml" in capsys.readouterr().err and not (tmp_path / "c").exists()


CERTIFICATES = sorted(p.parent.name for p in (s.DATA / "results").glob("mc-*/report.json"))


@pytest.mark.parametrize("folder", CERTIFICATES)
def test_a_committed_certificate_is_of_the_committed_file_and_its_bound_is_the_exact_one(folder):
    """Each committed Monte Carlo folder (results/mc-*): the file it certifies is today's (SHA-256), its box is
    the one its line of results/regenerate.sh names, its counts add up over draws.csv, and its 95 % bound is
    scipy's exact binomial interval for those counts."""
    import hashlib
    import shlex
    out = s.DATA / "results" / folder
    rep = json.loads((out / "report.json").read_text())
    text = (s.DATA / "results" / "regenerate.sh").read_text().replace("\\\n", " ")
    line = next(shlex.split(x) for x in text.splitlines() if x.startswith("shfes-robust ") and f"results/{folder}" in x)
    assert hashlib.sha256((s.DATA / line[1]).read_bytes()).hexdigest() == rep["file_sha256"]
    opt = {w: line[i + 1] for i, w in enumerate(line[:-1]) if w.startswith("--")}
    assert rep["draws"] == int(opt["--draws"]) and rep["seed"] == int(opt.get("--seed", 0))
    target = s.DATA / line[1]
    claims = (s.load_schedule(target) if target.suffix == ".json" else s.load_controller(target)).claims
    assert rep["box_scale"] == float(opt.get("--box-scale", claims.get("box_scale", 1.0)))
    rows = (out / "draws.csv").read_text().splitlines()[1:]
    assert len(rows) == rep["draws"] == rep["checked"] + rep["refused"]
    failed = sum(1 for r in rows if r.split(",")[2] == "0")
    assert failed == rep["failed"] == len(rep["failing_files"])
    ref = binomtest(failed, rep["checked"]).proportion_ci(confidence_level=0.90, method="exact").high
    np.testing.assert_allclose(rep["failure_probability_upper_95"], ref, rtol=1e-10)
