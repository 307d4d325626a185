"""The frequency-domain tools the package uses, against independent references.

References: python-control's transfer-function evaluation on a fine grid and a dense solve per frequency
(``tests/reference_freq.py``) for the modal sensitivity peaks of a narrow resonance, python-control's margins,
closed forms and Routh/pole checks of the stability interval for the loop margins, and the ISO 14839-3 zone
limits.
"""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
import scipy.linalg as sla
from numpy.testing import assert_allclose
from reference_freq import dense_freqresp
from scipy import optimize

from shfes_opt.numerics import iso14839
from shfes_opt.numerics.margins import loop_margins
from shfes_opt.numerics.modal import diagonal_peaks, modal_form
from shfes_opt.output.files import json_bytes

S = control.tf("s")


# --------------------------------------------------------------------------------------------
# Sensitivity peak of a narrow resonance (the modal sums and their peak search, numerics.modal)
# --------------------------------------------------------------------------------------------
WP = 600.0  # flexible mode [rad/s]


@pytest.fixture(scope="module")
def resonant_loop():
    """Unstable rigid plant 1/(s^2 - 100) plus a non-collocated mode (zeta 0.005 at 600 rad/s),
    PD control with a derivative filter. The closed-loop mode near 600 rad/s has zeta ~ 0.004."""
    P = 1 / (S**2 - 100) - 0.03 / (S**2 + 2 * 0.005 * WP * S + WP**2)
    K = 1000 + 42 * S / (1 + S / 3000)
    sens = control.feedback(1, P * K)
    poles = control.poles(sens)
    assert poles.real.max() < 0
    ss = control.ss(sens)
    return sens, (ss.A, ss.B, ss.C, ss.D), poles


def _physical_realisation():
    """The same loop built from physical state-space blocks (well-conditioned eigenvectors)."""
    rigid = control.ss([[0, 1], [100, 0]], [[0], [1]], [[1, 0]], 0)
    mode = control.ss([[0, 1], [-(WP**2), -2 * 0.005 * WP]], [[0], [-0.03]], [[1, 0]], 0)
    pd = control.ss([[-3000.0]], [[3000.0]], [[-126000.0]], [[127000.0]])  # 1000 + 42 s/(1 + s/3000)
    sens = control.feedback(control.ss([], [], [], 1), (rigid + mode) * pd)
    return sens.A, sens.B, sens.C, sens.D


def _peaks(A, B, C, D, **kw):
    form = modal_form(np.asarray(A, float))
    return diagonal_peaks(form.transfer(np.asarray(C, float), np.asarray(B, float), np.asarray(D, float)),
                          form.poles(), **kw)


@pytest.mark.parametrize("realisation", ["companion", "physical"])
def test_sensitivity_peak_refined_matches_fine_grid(resonant_loop, realisation):
    """The modal peak search against python-control's transfer function on a million points around the mode.
    The companion form (control.ss of a transfer function) has eigenvector condition ~9e8, the physical one
    ~700; the peak search's own error is below 1e-6 (measured 1e-7 on 300 points, 5e-9 on 2000)."""
    sens, (A, B, C, D), poles = resonant_loop
    if realisation == "physical":
        A, B, C, D = _physical_realisation()
        assert_allclose(np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(poles), rtol=1e-9)
    zeta = -poles.real / np.abs(poles)
    assert zeta.min() < 0.005  # the point of the example: a very lightly damped closed-loop mode
    w_fine = np.linspace(0.95 * WP, 1.05 * WP, 1_000_000)
    mag = np.abs(sens(1j * w_fine))  # python-control transfer-function evaluation
    ref, w_ref = mag.max(), w_fine[mag.argmax()]
    for n in (300, 2000):
        (pk,) = _peaks(A, B, C, D, w_min=1.0, w_max=1e4, n=n)
        assert pk.channel == 0
        assert_allclose(pk.peak_abs, ref, rtol=1e-6)      # the fine grid is good to ~1e-9
        assert_allclose(pk.w_peak_rad_per_s, w_ref, rtol=1e-5)
        assert_allclose(pk.f_peak_hz, pk.w_peak_rad_per_s / (2 * np.pi), rtol=1e-12)
        assert_allclose(pk.peak_db, 20 * np.log10(pk.peak_abs), rtol=1e-12)
    # The 300-point grid alone misses the resonance (a sharp peak falls between grid points): 1.04 against 1.28.
    coarse = np.abs(dense_freqresp(A, B, C, D, np.logspace(0, 4, 300))[:, 0, 0]).max()
    assert coarse < 0.9 * ref


def test_sensitivity_peaks_mimo_channels(resonant_loop):
    _, (A, B, C, D), _ = resonant_loop
    # Two decoupled copies, the second scaled in frequency: per-channel peaks stay separate.
    A2 = sla.block_diag(A, 2 * A)
    B2 = sla.block_diag(B, 2 * B)
    C2 = sla.block_diag(C, C)
    D2 = sla.block_diag(D, D)
    p0, p1 = _peaks(A2, B2, C2, D2, w_min=1.0, w_max=1e4, n=500)
    assert (p0.channel, p1.channel) == (0, 1)
    assert_allclose(p1.peak_abs, p0.peak_abs, rtol=1e-6)  # S(s/2) has the same peak...
    # ...at twice the frequency, to the search's frequency resolution (8e-4 |Re lambda|: 3e-6 relative here)
    assert_allclose(p1.w_peak_rad_per_s, 2 * p0.w_peak_rad_per_s, rtol=1e-5)


# --------------------------------------------------------------------------------------------
# Loop margins
# --------------------------------------------------------------------------------------------
W_MARGIN = np.logspace(-3, 3, 20000)


def test_loop_margins_stable_open_loop_against_python_control():
    L = 2 / (S * (S + 1) * (S + 2))
    m = loop_margins(1 / (1 + L(1j * W_MARGIN)), W_MARGIN)
    gm, pm, sm, wpc, wgc, _ = control.stability_margins(L)
    assert_allclose(m.gm_upper, 3.0, rtol=1e-6)  # closed form: 1/|L(j sqrt 2)| = 3
    assert_allclose(m.gm_upper, gm, rtol=1e-6)
    assert_allclose(m.w_gm_upper_rad_per_s, math.sqrt(2), rtol=1e-6)
    assert_allclose(m.gm_upper_db, 20 * math.log10(3), atol=1e-5)
    assert m.gm_lower == 0.0 and math.isinf(m.gm_lower_db)  # stable open loop: no lower margin
    assert_allclose(m.pm_deg, pm, atol=1e-4)
    assert_allclose(m.w_pm_rad_per_s, wgc, rtol=1e-6)
    assert_allclose(m.modulus_margin, sm, rtol=1e-6)
    assert_allclose(m.s_peak_abs, 1 / sm, rtol=1e-6)


def test_loop_margins_unstable_open_loop_closed_forms():
    """L = K(1 + Ts)/((s^2 - 1)(1 + s/p)^2), K = 3, T = 1, p = 10 (a PD on an unstable plant, two lags).

    Closed forms: lower gain factor 1/K at DC (L(0) = -K); phase crossover where
    atan(T w) = 2 atan(w/p), i.e. w^2 = p^2 - 2p/T = 80, gain factor (1 + w^2)(1 + w^2/p^2)/(K sqrt(1 + w^2))
    = 5.4; PM = atan(w_c) - 2 atan(w_c/p) at |L(j w_c)| = 1.
    """
    K, T, p = 3.0, 1.0, 10.0
    L = K * (1 + T * S) / ((S**2 - 1) * (1 + S / p) ** 2)
    m = loop_margins(1 / (1 + L(1j * W_MARGIN)), W_MARGIN)
    w180 = math.sqrt(p**2 - 2 * p / T)
    gm_up = (1 + w180**2) * (1 + w180**2 / p**2) / (K * math.sqrt(1 + (T * w180) ** 2))
    assert_allclose(m.gm_lower, 1 / K, rtol=1e-5)
    assert m.w_gm_lower_rad_per_s == 0.0
    assert_allclose(m.gm_upper, gm_up, rtol=1e-6)
    assert_allclose(m.w_gm_upper_rad_per_s, w180, rtol=1e-6)
    wc = optimize.brentq(lambda w: K * math.hypot(1, T * w) - (1 + w**2) * (1 + (w / p) ** 2), 0.1, 100)
    assert_allclose(m.w_pm_rad_per_s, wc, rtol=1e-6)
    assert_allclose(m.pm_deg, math.degrees(math.atan(T * wc) - 2 * math.atan(wc / p)), atol=1e-4)

    # Independent check of the gain interval from the closed-loop poles (den + f num).
    num, den = np.array(L.num[0][0]), np.array(L.den[0][0])

    def stable(f):
        return np.roots(np.polyadd(den, f * num)).real.max() < 0

    assert stable(1.0)
    for edge in (m.gm_lower, m.gm_upper):
        assert stable(edge * 1.001 if edge < 1 else edge * 0.999)
        assert not stable(edge * 0.999 if edge < 1 else edge * 1.001)

    doc = json.loads(json_bytes(m.to_dict()))
    assert_allclose(doc["gm_upper"], m.gm_upper)
    assert len(doc["phase_crossovers_rad_per_s"]) == 2


def test_loop_margins_json_without_crossings():
    L = 0.5 / (S + 1)  # |L| < 1 everywhere and phase above -90: no crossings at all
    m = loop_margins(1 / (1 + L(1j * W_MARGIN)), W_MARGIN)
    assert math.isinf(m.gm_upper) and math.isinf(m.pm_deg) and m.gm_lower == 0.0
    doc = json.loads(json_bytes(m.to_dict()))
    assert doc["gm_upper"] is None and doc["pm_deg"] is None and doc["w_pm_rad_per_s"] is None


# --------------------------------------------------------------------------------------------
# ISO 14839-3
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "peak, letter",
    [(0.0, "A"), (2.999999, "A"), (3.0, "B"), (3.999999, "B"), (4.0, "C"), (4.999999, "C"), (5.0, "D"), (1e6, "D")],
)
def test_iso_zone_boundaries(peak, letter):
    assert iso14839.zone(peak) == letter


def test_iso_zone_limits_and_at_most():
    assert [iso14839.zone_limit(z) for z in "ABC"] == [3.0, 4.0, 5.0]
    assert math.isinf(iso14839.zone_limit("D"))
    assert_allclose([20 * math.log10(iso14839.ZONE_LIMITS[z]) for z in "ABC"], [9.5, 12.0, 14.0], atol=0.1)
    assert iso14839.zone_at_most(3.5, "B") and not iso14839.zone_at_most(4.0, "B")
    assert iso14839.zone_at_most(2.0, "a") and iso14839.zone_at_most(1e9, "D")
    with pytest.raises(ValueError, match="zone"):
        iso14839.zone_limit("E")
    with pytest.raises(ValueError, match="non-negative"):
        iso14839.zone(float("nan"))
