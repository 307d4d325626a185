"""The robust tuning loop's design plants (shfes_opt.workflows.robust_tune): a plant of the uncertainty box enters
the NLP as the model file the box draws, nothing else."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from recorded_box import check_worst_plants

from shfes_opt.analysis.worstcase import RowWorst
from shfes_opt.cli.tune import main as tune_main
from shfes_opt.inputs.data import DATA, DEFAULT_SPEC
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import InputError
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.tuning.spec import load_spec
from shfes_opt.workflows.robust_tune import DrawnPlant, RobustTuneResult, Round
from shfes_opt.workflows.tune import NotMet

UNC = DATA / "tuning" / "uncertainty.toml"


def test_a_drawn_plant_is_the_model_file_of_its_point():
    unc = load_uncertainty(UNC)
    x = tuple(float(v) for v in unc.sample(1, 7)[0])
    plant = DrawnPlant("worst min_decay (round 1)", unc, x)
    base = load_model(unc.model_path())
    got = plant.apply(base)
    ref = unc.apply(unc.model_path(), np.asarray(x), "worst min_decay (round 1)")
    assert got.sha256 == ref.sha256 and got.sha256 != base.sha256
    assert plant.factors == dict(zip(unc.keys, x))
    j = unc.keys.index("bearing.ki_tilt_n_m_per_a")
    assert got.bearing.ki_tilt_n_m_per_a == pytest.approx(base.bearing.ki_tilt_n_m_per_a * x[j], rel=1e-15)


def test_a_drawn_plant_refuses_another_base_model():
    unc = load_uncertainty(UNC)
    other = dataclasses.replace(load_model(unc.model_path()), sha256="0" * 64, path="elsewhere.toml")
    with pytest.raises(ValueError, match="not from elsewhere.toml"):
        DrawnPlant("p", unc, tuple(unc.nominal())).apply(other)


ROBUST_SPEC = DATA / "tuning" / "full-speed-robust.toml"


def test_a_robust_spec_names_its_uncertainty_box_scale_and_rounds():
    spec = load_spec(ROBUST_SPEC)
    assert Path(spec.uncertainty).resolve() == UNC.resolve()
    assert spec.box_scale == 0.1 and spec.robust_rounds == 4 and spec.design_margin == 0.1
    plain = load_spec(DEFAULT_SPEC)
    assert plain.uncertainty is None and plain.box_scale == 1.0 and plain.design_margin == 0.0
    # the rest is tuning/full-speed.toml's: the same goals (the margin raises the NLP's floors only)
    assert [g for g in spec.goals] == [g for g in plain.goals] and spec.variables == plain.variables
    assert spec.design_goals != spec.goals and plain.design_goals == plain.goals


@pytest.mark.parametrize("edit, says", [
    (('box_scale = { value = 0.1,', 'box_scale = { value = 2.0,'), "robust.box_scale"),
    (('design_margin = { value = 0.1,', 'design_margin = { value = 1.5,'), "goals.design_margin"),
    (('uncertainty = "uncertainty.toml"', 'uncertainty = "nowhere.toml"'), "no such uncertainty file"),
    (('rounds = { value = 4,', 'rounds = { value = 0,'), "robust.rounds"),
])
def test_a_bad_robust_table_is_one_line_naming_the_key(edit, says, tmp_path):
    for name in ("full-speed-start.toml", "uncertainty.toml"):
        shutil.copy(DATA / "tuning" / name, tmp_path / name)
    text = ROBUST_SPEC.read_text()
    assert edit[0] in text
    (tmp_path / "spec.toml").write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(InputError, match=says) as err:
        load_spec(tmp_path / "spec.toml")
    assert "\n" not in str(err.value)


def test_shfes_tune_robust_needs_a_spec_that_names_its_uncertainty(tmp_path, capsys):
    out = tmp_path / "out"
    assert tune_main(["--robust", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--robust" in err and "names no uncertainty" in err and "\n" not in err
    assert not out.exists()


def test_a_result_that_is_not_robust_refuses_to_save(tmp_path):
    unc = load_uncertainty(UNC)

    class _Tune:                                      # a round whose tune did not pass
        passed, status, iterations, failing = False, "Maximum_Iterations_Exceeded", 60, [("g", 1.0)]
        reverification = None                         # the solve stopped short: nothing re-verified
    r = RobustTuneResult((Round(("nominal",), _Tune()),), unc)
    assert not r.robust and r.summary()["stopped"]["reason"] == "the tune did not meet its constraints"
    with pytest.raises(NotMet):
        r.save(tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_worst_plant_the_search_calls_met_but_the_rebuilt_plant_fails_is_a_violation():
    row = RowWorst("min_damping", np.ones(26), 4750.0, -0.01, "local", -0.2, 4750.0, -0.1, np.ones(26), 4750.0, ())
    other = dataclasses.replace(row, name="sensitivity_tilt", x=np.full(26, 1.01))

    class _Verified:
        def __init__(self, rows, passed):
            self.rows, self.passed = rows, passed

    class _Search:
        rows = (row, other)
        verified = (_Verified(("min_damping",), False), _Verified(("sensitivity_tilt",), True))

    class _Tune:
        passed = True
    rnd = Round(("nominal",), _Tune(), _Search())
    assert [v[0] for v in rnd.violations] == ["min_damping"]
    assert not RobustTuneResult((rnd,), load_uncertainty(UNC)).robust


ROBUST = DATA / "results" / "tune-5000-robust"


@pytest.mark.skipif(not (ROBUST / "controller.toml").exists(), reason="no committed robust result")
def test_the_committed_robust_result_claims_the_box_its_spec_names_and_its_worst_plants():
    """results/tune-5000-robust: its claims name the uncertainty file and box scale of its spec's [robust] table
    and exactly the worst plants in its folder; each worst plant's model file holds, for every varied key, the
    base model's value at the point robust.json reports for it, a point inside the scaled box its folder's copy of
    the uncertainty file records; and the last
    round found no violating plant."""
    import json

    from shfes_opt.control.controller import load_controller
    from shfes_opt.inputs.data import record_name
    spec = load_spec(DATA / "tuning" / "full-speed-robust.toml")
    claims = load_controller(ROBUST / "controller.toml").claims
    assert claims["uncertainty"] == record_name(spec.uncertainty) == "tuning/uncertainty.toml"
    assert claims["box_scale"] == spec.box_scale
    files = sorted(p.relative_to(ROBUST).as_posix() for p in (ROBUST / "worst").glob("*.toml"))
    assert sorted(claims["worst_plants"]) == files and files
    rep = json.loads((ROBUST / "robust.json").read_text())
    assert rep["robust_as_far_as_searched"] and rep["box_scale"] == spec.box_scale
    last = rep["rounds"][-1]
    assert last["tune_passed"] and last["violations"] == [] and last["reverification_shortfalls"] == []
    assert json.loads((ROBUST / "report.json").read_text())["spec_sha256"] == spec.sha256
    # the box it was designed over: the copy in its folder (tuning/uncertainty.toml has changed since)
    assert check_worst_plants(ROBUST, spec.box_scale) == files
