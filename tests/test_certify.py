"""The certificate between grid speeds (shfes_opt.analysis.certify, issue 20 item 4): on a loop whose boundary
speed is known in closed form, and on the committed 5000 rpm controller, against eigenvalues at speeds off the
grid."""

from __future__ import annotations

import numpy as np
import pytest

from shfes_opt.analysis.certify import certify, certify_function
from shfes_opt.analysis.check import speed_grid
from shfes_opt.cli.check import main as check_main
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DATA
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.units import RPM
from shfes_opt.workflows.common import as_schedule

K, C1 = (2 * np.pi * 50.0) ** 2, 0.01
BOUNDARY_RPM = 3000.0
C0 = C1 * BOUNDARY_RPM * RPM


def oscillator(w: float) -> np.ndarray:
    """x'' + (c0 - c1 omega) x' + k x = 0: Re lambda = -(c0 - c1 omega) / 2, zero at omega = c0 / c1 (3000 rpm)."""
    return np.array([[0.0, 1.0], [-K, -(C0 - C1 * w)]])


def blocks(w: float, a: np.ndarray):
    lam, v = np.linalg.eig(a)
    return [(lam, np.linalg.inv(v), v)]


@pytest.mark.parametrize("rate", [0.0, 0.02])
def test_the_certificate_holds_below_the_closed_form_boundary_and_never_beyond_it(rate):
    """Re lambda = -rate at omega_r = (c0 - 2 rate) / c1: no certified interval reaches it, every interval ending
    5 rpm short of it is certified (the halvings get there), and each bound is above the true largest real
    part at 11 speeds inside its interval."""
    boundary = (C0 - 2 * rate) / C1 / RPM
    cert = certify_function(oscillator, blocks, speed_grid(2000.0, 4000.0, 100.0), rate_per_s=rate)
    assert all(iv.to_rpm < boundary for iv in cert.intervals if iv.held)
    assert all(iv.held for iv in cert.intervals if iv.to_rpm <= boundary - 5.0)
    assert not cert.held and cert.ranges(True)[0][0] == 2000.0
    assert cert.ranges(True)[-1][1] > boundary - 15.0
    for iv in cert.intervals:
        for rpm in np.linspace(iv.from_rpm, iv.to_rpm, 11):
            true = float(np.max(np.linalg.eigvals(oscillator(rpm * RPM)).real)) + rate
            assert true <= iv.edge_per_s + 1e-12, (iv, rpm)


def test_the_5000_rpm_controller_is_certified_over_its_band_between_the_grid_speeds(plant):
    """results/tune-5000 over its claimed 4750-5250 rpm with the claimed decay floor (0.5 1/s): every interval
    about the 10 rpm grid holds, and at 25 speeds off the grid every root lies left of the bound."""
    ctrl = load_controller(DATA / "results" / "tune-5000" / "controller.toml")
    cl = build_closed_loop(plant, ctrl)
    cert = certify(cl, speed_grid(4750.0, 5250.0, 10.0), rate_per_s=0.5)
    assert cert.held and cert.ranges(True) == [(4750.0, 5250.0)]
    top = max(iv.edge_per_s for iv in cert.intervals) - 0.5
    rng = np.random.default_rng(2)
    for rpm in rng.uniform(4750.0, 5250.0, 25):
        assert float(np.max(np.linalg.eigvals(cl.linearize(rpm * RPM).A).real)) <= top
    assert top < -0.5


def test_a_schedule_is_refused(plant):
    sched = as_schedule(DATA / "results" / "schedule-2500-5000" / "schedule.json")
    with pytest.raises(ValueError, match="schedule"):
        certify(build_closed_loop(plant, sched.structure), speed_grid(3000.0, 3100.0, 10.0), theta=sched.theta)


def test_shfes_check_certify_says_where_the_certificate_holds(capsys):
    assert check_main([str(DATA / "results" / "tune-5000" / "controller.toml"), "--claimed", "--certify"]) == 0
    out = capsys.readouterr().out
    assert "certificate (Re < 0 for every root of the fitted loop, between the grid speeds too): holds over " \
           "4750-5250 rpm (51 of 51 intervals" in out        # its claims judge no decay floor: the rate is 0
    assert out.strip().endswith("PASS")
    assert check_main([str(DATA / "results" / "schedule-2500-5000" / "schedule.json"), "--certify"]) == 2
