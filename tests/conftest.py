"""Shared fixtures: the default model and plants built from it (built once per session: a build takes ~1 s)."""

from __future__ import annotations

import pytest

from shfes_opt.model import DEFAULT_MODEL, load_model
from shfes_opt.plant import build_plant


@pytest.fixture(scope="session")
def model():
    return load_model(DEFAULT_MODEL)


@pytest.fixture(scope="session")
def plant(model):
    return build_plant(model)


@pytest.fixture(scope="session")
def rigid_plant(model):
    return build_plant(model.with_options(housing="rigid"))
