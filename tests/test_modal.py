"""The quarter-turn symmetry split and the modal form: the symmetry is a property of the assembled physics (the
plant is never symmetrised), the split blocks give the dense eigenvalues, the modal sums give python-control's
frequency response, and the refined sensitivity peak is the top of a fine dense scan."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.numerics.modal import block_eigvals, diagonal_peaks, modal_form
from shfes_opt.system.symmetry import (
    closed_loop_basis,
    describe_mode,
    rotation_operator,
)
from shfes_opt.units import RPM

SPEEDS_RPM = (0.0, 1234.0, 5000.0)


def _match(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative distance between two eigenvalue sets under the best one-to-one matching."""
    d = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(d)
    return float((d[r, c] / np.maximum(np.abs(a[r]), 1.0)).max())


@pytest.mark.parametrize("which", ["siso", "mimo"])
def test_quarter_turn_commutes_with_the_loop_at_every_speed(which, request):
    cl = request.getfixturevalue(f"cl_{which}")
    s = rotation_operator(cl)
    np.testing.assert_allclose(s @ s.T, np.eye(s.shape[0]), atol=1e-12)            # orthogonal
    np.testing.assert_allclose(np.linalg.matrix_power(s, 4), np.eye(s.shape[0]), atol=1e-12)
    for rpm in SPEEDS_RPM:
        a = cl.linearize(rpm * RPM).A
        row = np.abs(a).max(axis=1)                                      # row by row: A spans 20 decades
        # 7e-12: the reduced housing basis is symmetric to the round-off of its degenerate mode pairs
        assert np.all(np.abs(s @ a - a @ s).max(axis=1) <= 1e-10 * (np.abs(s) @ row + row))
    # a loop whose x and y differ has no quarter-turn symmetry: the split is refused, not forced
    a = cl.linearize(5000 * RPM).A.copy()
    q = cl.plant.layout["rotor_v"]
    a[q.start + 2, q.start + 2] -= 1e-6 * np.abs(a[q.start + 2]).max()         # damp x only, slightly
    assert closed_loop_basis(cl, a) is None


def test_blocks_give_the_dense_eigenvalues(cl_mimo):
    for rpm in SPEEDS_RPM:
        lin = cl_mimo.linearize(rpm * RPM)
        basis = closed_loop_basis(cl_mimo, lin.A)
        assert basis is not None and sum(u.shape[1] * (2 if mu == 1j else 1) for mu, u in basis.blocks) == lin.A.shape[0]
        dense = np.linalg.eigvals(lin.A)
        assert _match(dense, block_eigvals(lin.A, basis)) < 1e-9
        assert _match(dense, modal_form_of(cl_mimo, lin).poles()) < 1e-9


def test_modal_transfer_against_python_control(cl_mimo):
    lin = cl_mimo.linearize(5000 * RPM)
    d = lin.input_slice("d_in")
    tr = modal_form_of(cl_mimo, lin).transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
    w = 2 * np.pi * np.array([0.3, 1.0, 12.0, 96.0, 167.0, 420.0, 2500.0])
    ref = control.frequency_response(control.ss(lin.A, lin.B[:, d], lin.C["e"], lin.D["e"][:, d]), w).complex
    full = tr(1j * w)                                                   # (freq, out, in)
    np.testing.assert_allclose(full, np.moveaxis(ref, -1, 0), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(tr.diagonal(1j * w), np.einsum("skk->sk", full), rtol=1e-12, atol=1e-14)
    assert tr.check(1j * w) < 1e-8                                      # modal sum against direct block solves


def test_peaks_are_the_top_of_a_fine_dense_scan(cl_siso):
    """Every channel's peak against a dense solve on 4001 points around it, at 2000 rpm (the SISO loop with
    its notches is stable there)."""
    lin = cl_siso.linearize(2000 * RPM)
    d = lin.input_slice("d_in")
    form = modal_form_of(cl_siso, lin)
    assert form.poles().real.max() < 0
    tr = form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
    peaks = diagonal_peaks(tr, form.poles(), w_min=2 * np.pi * 0.1, w_max=2 * np.pi * 5000, n=400)
    eye = np.eye(lin.A.shape[0])
    for p in (peaks[0], peaks[2], peaks[4]):                   # tilt, radial, axial (y mirrors x)
        k = p.channel
        w = p.w_peak_rad_per_s * np.linspace(0.997, 1.003, 301)
        dense = np.array([abs((lin.C["e"][k] @ np.linalg.solve(1j * wi * eye - lin.A, lin.B[:, d][:, k]))
                              + lin.D["e"][k, d][k]) for wi in w])
        assert p.peak_abs == pytest.approx(dense.max(), rel=5e-5)
        assert p.peak_abs >= dense.max() * (1 - 1e-6)
        assert p.peak_abs > 1.0                 # Bode: a stable loop around an unstable plant peaks above 1


def test_describe_mode_reads_the_whirl_from_the_eigenvector(cl_mimo, model):
    """Forward/backward from the symmetry block against the eigenvector's theta_y/theta_x = -j (forward) or
    +j (backward) of a dense eigendecomposition; the nutation is near w Ip/It."""
    w = 5000 * RPM
    lin = cl_mimo.linearize(w)
    form = modal_form_of(cl_mimo, lin)
    lam, vec = np.linalg.eig(lin.A)
    q = cl_mimo.plant.layout["rotor_q"]
    ratio = model.rotor.polar_inertia_kg_m2 / model.rotor.transverse_inertia_kg_m2
    nut = np.argmin(np.abs(lam - 1j * ratio * w) - 1e9 * (lam.imag > 0))
    prec = np.argmin(np.abs(lam.imag - 2 * np.pi * 0.96) + 1e9 * (lam.imag < 0))
    for k in (nut, prec):
        kind, where = describe_mode(cl_mimo, form, lam[k])
        sense = "forward" if abs(vec[q][1, k] / vec[q][0, k] + 1j) < 0.05 else "backward"
        assert abs(vec[q][1, k] / vec[q][0, k] - (-1j if sense == "forward" else 1j)) < 0.05
        assert kind == f"tilt {sense} whirl"
        assert float(where.split()[0]) == pytest.approx(abs(lam[k].imag) / (2 * np.pi), rel=1e-3)
    assert describe_mode(cl_mimo, form, lam[nut])[0] == "tilt forward whirl"
    assert describe_mode(cl_mimo, form, lam[prec])[0] == "tilt backward whirl"


def test_commutation_check_with_a_general_and_a_permutation_operator():
    """The signed-permutation fast path and the general (sparse-matrix) path give the same verdicts: the
    quarter turn of two lateral pairs, and the same turn in a basis that mixes the pairs (no longer a signed
    permutation)."""
    from shfes_opt.system.symmetry import QuarterTurn
    j = np.array([[0.0, -1.0], [1.0, 0.0]])
    s0 = np.kron(np.eye(2), j)
    a0 = np.zeros((4, 4))
    a0[:2, :2], a0[2:, 2:] = 2 * np.eye(2) + 3 * j, np.eye(2) + 0.5 * j        # polynomials in J commute
    for angle, fast in ((0.0, True), (0.3, False)):
        q = np.eye(4)
        q[[0, 0, 2, 2], [0, 2, 0, 2]] = np.cos(angle), -np.sin(angle), np.sin(angle), np.cos(angle)
        s, a = q @ s0 @ q.T, q @ a0 @ q.T
        turn = QuarterTurn.of(s)
        assert (turn.perm is not None) == fast
        assert turn.commutes(a)
        b = a.copy()
        b[0, 0] += 1e-6
        assert not turn.commutes(b)


def test_pruned_peaks_equal_the_full_zoom_over_the_committed_schedule(plant):
    """The check's pruned zoom (:data:`~shfes_opt.numerics.modal.PRUNE`) against zooming every candidate
    (``prune=None``), on the committed schedule every 250 rpm over 2500-5000 rpm and at 2770 rpm, where the 277 Hz
    housing mode has two candidates of one peak: every channel's peak within the zoom's 1e-6 and at the same
    frequency to 1e-5; and the full zoom is never beaten by more than that (the pruning drops no peak)."""
    from shfes_opt.analysis.metrics import SENS_BAND_HZ
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.tuning.schedule import GainSchedule
    from shfes_opt.workflows.common import as_schedule

    sched: GainSchedule = as_schedule("results/schedule-2500-5000/schedule.json")
    cl = build_closed_loop(plant, sched.structure)
    for rpm in (*np.arange(2500.0, 5001.0, 250.0), 2770.0):
        lin = cl.linearize(rpm * RPM, sched.theta(rpm))
        d = lin.input_slice("d_in")
        form = modal_form_of(cl, lin)
        tr = form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
        kw = dict(w_min=2 * np.pi * SENS_BAND_HZ[0], w_max=2 * np.pi * SENS_BAND_HZ[1], n=400)
        fast = diagonal_peaks(tr, form.poles(), **kw)
        full = diagonal_peaks(tr, form.poles(), prune=None, **kw)
        for a, b in zip(fast, full):
            assert a.peak_abs == pytest.approx(b.peak_abs, rel=1e-6), (rpm, a, b)
            assert a.w_peak_rad_per_s == pytest.approx(b.w_peak_rad_per_s, rel=1e-5), (rpm, a, b)
            assert a.peak_abs >= b.peak_abs * (1 - 1e-12), (rpm, a, b)      # Newton's maxima: never below the zoom


def test_local_peaks_by_newton_are_the_zooms_local_maxima_merged(plant):
    """``local=True`` (the goals' every local maximum) with Newton's refinement (the worst-case search's rows)
    against the four-level zoom (the tuner's), on the committed schedule: every Newton maximum is one the zoom
    found, within its 1e-6 and never below it; every zoom maximum is one of Newton's, within the zoom's
    resolution in frequency (the zoom's list also holds one maximum twice where two candidates stop more than
    the merge tolerance 1e-4 apart on it, which Newton's exact maxima do not)."""
    from shfes_opt.analysis.metrics import SENS_BAND_HZ
    from shfes_opt.system.closedloop import build_closed_loop
    from shfes_opt.workflows.common import as_schedule

    sched = as_schedule("results/schedule-2500-5000/schedule.json")
    cl = build_closed_loop(plant, sched.structure)
    for rpm in (2500.0, 2770.0, 3750.0, 5000.0):
        lin = cl.linearize(rpm * RPM, sched.theta(rpm))
        d = lin.input_slice("d_in")
        form = modal_form_of(cl, lin)
        tr = form.transfer(lin.C["e"], lin.B[:, d], lin.D["e"][:, d])
        kw = dict(w_min=2 * np.pi * SENS_BAND_HZ[0], w_max=2 * np.pi * SENS_BAND_HZ[1], n=400, local=True)
        by_newton = diagonal_peaks(tr, form.poles(), newton=True, **kw)
        by_zoom = diagonal_peaks(tr, form.poles(), newton=False, **kw)
        for k, (nt, zm) in enumerate(zip(by_newton, by_zoom)):
            assert nt and zm
            for w, v in nt:
                near = [(wz, vz) for wz, vz in zm if abs(w / wz - 1) <= 1e-4]
                assert near, (rpm, k, w)
                vz = max(vz for _, vz in near)
                assert v == pytest.approx(vz, rel=1e-6) and v >= vz * (1 - 1e-12), (rpm, k, w, v, vz)
            for wz, _ in zm:
                assert min(abs(wz / w - 1) for w, _ in nt) <= 1e-3, (rpm, k, wz)
            assert len({round(w, 6) for w, _ in nt}) == len(nt)


@pytest.mark.parametrize("zeta", [0.005, 0.05, 0.25])
def test_peak_of_a_second_order_resonance_against_its_closed_form(zeta):
    """H = w0^2 / (s^2 + 2 zeta w0 s + w0^2) peaks at w0 sqrt(1 - 2 zeta^2) with 1 / (2 zeta sqrt(1 - zeta^2)):
    the peak search with Newton's steps (the default) to 1e-12 in value and 1e-9 in frequency, the zoom alone
    (``newton=False``) to its stated 1e-6."""
    w0 = 2 * np.pi * 120.0
    a = np.array([[0.0, 1.0], [-w0**2, -2 * zeta * w0]])
    form = modal_form(a)
    tr = form.transfer(np.array([[1.0, 0.0]]), np.array([[0.0], [w0**2]]), np.zeros((1, 1)))
    peak = 1 / (2 * zeta * np.sqrt(1 - zeta**2))
    w_peak = w0 * np.sqrt(1 - 2 * zeta**2)
    kw = dict(w_min=2 * np.pi * 0.1, w_max=2 * np.pi * 5000)
    (got,) = diagonal_peaks(tr, form.poles(), **kw)
    assert got.peak_abs == pytest.approx(peak, rel=1e-12)
    assert got.w_peak_rad_per_s == pytest.approx(w_peak, rel=1e-9)
    (zoom,) = diagonal_peaks(tr, form.poles(), newton=False, **kw)
    assert zoom.peak_abs == pytest.approx(peak, rel=1e-6) and zoom.peak_abs <= got.peak_abs
    ((w_local, v_local), *_), = diagonal_peaks(tr, form.poles(), local=True, **kw)     # the goals' local maxima
    assert v_local == pytest.approx(peak, rel=1e-12) and w_local == pytest.approx(w_peak, rel=1e-9)
