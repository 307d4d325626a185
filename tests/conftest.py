"""Shared fixtures: the default model and plants built from it (built once per session: a build takes ~1 s)."""

from __future__ import annotations

from pathlib import Path

import pytest

from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    """BLAS pinned to one thread for the whole run, as the commands pin it (shfes_opt.numerics.parallel): on the shared
    2-core machine threaded BLAS made a tuner test take 293 s instead of 26 s."""
    from shfes_opt.numerics.parallel import single_blas_thread
    with single_blas_thread():
        yield


@pytest.fixture(scope="session")
def model():
    return load_model(DEFAULT_MODEL)


@pytest.fixture(scope="session")
def plant(model):
    return build_plant(model)


@pytest.fixture(scope="session")
def rigid_plant(model):
    return build_plant(model.with_options(housing="rigid"))


TUNING = Path(__file__).resolve().parent.parent / "tuning"


@pytest.fixture(scope="session")
def siso():
    return load_controller(TUNING / "baseline-siso.toml")


@pytest.fixture(scope="session")
def mimo():
    return load_controller(TUNING / "baseline-mimo.toml")


@pytest.fixture(scope="session")
def cl_siso(plant, siso):
    return build_closed_loop(plant, siso)


@pytest.fixture(scope="session")
def cl_mimo(plant, mimo):
    return build_closed_loop(plant, mimo)
