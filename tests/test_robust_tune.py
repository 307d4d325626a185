"""The robust tuning loop's design plants (shfes_opt.workflows.robust_tune): a plant of the uncertainty box enters
the NLP as the model file the box draws, nothing else."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from shfes_opt.inputs.data import DATA
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.workflows.robust_tune import DrawnPlant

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
