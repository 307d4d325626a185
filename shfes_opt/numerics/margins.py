"""Loop-at-a-time stability margins of one channel of a closed loop, from its sensitivity S_kk(jw).

Plain numpy on sampled frequency responses; frequencies are angular [rad/s].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike


def _json_number(x):
    if isinstance(x, (tuple, list)):
        return [_json_number(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclass(frozen=True)
class Margins:
    """Loop-at-a-time stability margins of one channel.

    Gain margins are factors on the loop gain: the closed loop stays stable for loop-gain factors
    in (``gm_lower``, ``gm_upper``). An open-loop-unstable plant gives a lower margin below 1.

    Parameters
    ----------
    gm_lower : float
        Largest phase-crossover gain factor below 1 [-]; 0.0 if there is none (the gain may drop
        to zero).
    gm_lower_db : float
        20 log10(gm_lower) [dB] (negative; -inf if none).
    w_gm_lower_rad_per_s : float
        Phase-crossover frequency of ``gm_lower`` [rad/s]; 0.0 for a crossing at DC, nan if none.
    gm_upper : float
        Smallest phase-crossover gain factor above 1 [-]; inf if none.
    gm_upper_db : float
        20 log10(gm_upper) [dB].
    w_gm_upper_rad_per_s : float
        Phase-crossover frequency of ``gm_upper`` [rad/s]; nan if none.
    pm_deg : float
        Phase margin of smallest magnitude over the gain crossovers [deg]; inf if |L| never
        crosses 1 on the grid.
    w_pm_rad_per_s : float
        Gain-crossover frequency of ``pm_deg`` [rad/s]; nan if none.
    s_peak_abs : float
        max |S| on the grid [-].
    w_s_peak_rad_per_s : float
        Frequency of ``s_peak_abs`` [rad/s].
    modulus_margin : float
        1 / max|S| = min |1 + L|, the distance of the Nyquist curve from -1 [-].
    phase_crossovers_rad_per_s : tuple of float
        All phase crossovers found [rad/s] (0.0 = DC).
    gain_factors : tuple of float
        1/|L| at each phase crossover [-].
    gain_crossovers_rad_per_s : tuple of float
        All gain crossovers found [rad/s].
    phase_margins_deg : tuple of float
        Phase margin at each gain crossover [deg].
    """

    gm_lower: float
    gm_lower_db: float
    w_gm_lower_rad_per_s: float
    gm_upper: float
    gm_upper_db: float
    w_gm_upper_rad_per_s: float
    pm_deg: float
    w_pm_rad_per_s: float
    s_peak_abs: float
    w_s_peak_rad_per_s: float
    modulus_margin: float
    phase_crossovers_rad_per_s: tuple[float, ...]
    gain_factors: tuple[float, ...]
    gain_crossovers_rad_per_s: tuple[float, ...]
    phase_margins_deg: tuple[float, ...]

    def to_dict(self) -> dict:
        """Plain dict; non-finite numbers (no crossing) become None."""
        return {key: _json_number(val) for key, val in asdict(self).items()}


def loop_margins(
    S_kk: ArrayLike,
    w: ArrayLike,
    *,
    dc_phase_tol_deg: float = 5.0,
) -> Margins:
    """Loop-at-a-time gain and phase margins from one diagonal sensitivity entry.

    With all the other loops closed, the loop transfer L_k seen when channel k alone is broken
    satisfies ``S_kk = 1 / (1 + L_k)`` (block inversion of ``S = (I + M)^-1``:
    ``S_kk = 1 / (1 + m_kk - m_kr (I + M_rr)^-1 m_rk)``), so ``L_k = 1 / S_kk - 1``.

    Phase crossovers (arg L = -180 deg mod 360) are found from sign changes of the unwrapped phase
    against the levels (2m+1)*180 deg, gain crossovers from sign changes of log|L|; both are located
    by linear interpolation in log10(w) of the unwrapped phase and of log|L|. The gain factor at a
    phase crossover is 1/|L|. Since L is real-rational, L(0) is real: a crossing at DC is counted
    (reported at w = 0) when the lowest grid point has arg(-L) within ``dc_phase_tol_deg`` of 0
    and a flat |L| (log-log slope below 0.5 in magnitude, i.e. no pole at s = 0); this is the
    lower gain margin of a PD loop on an unstable plant, where L(0) = -K.

    The margins are those of a closed loop that is stable at nominal gain; this function cannot
    check that (use the closed-loop poles), and it only sees crossings inside the grid.

    Parameters
    ----------
    S_kk : complex array_like, shape (nw,)
        Diagonal sensitivity S_kk(jw) [-] on the grid ``w``.
    w : array_like, shape (nw,)
        Strictly increasing positive angular frequencies [rad/s].
    dc_phase_tol_deg : float
        Phase tolerance for the DC crossing [deg].

    Returns
    -------
    Margins
    """
    S, w = _checked_response(S_kk, w)
    L = 1.0 / S - 1.0
    logw = np.log10(w)
    with np.errstate(divide="ignore"):
        logmag = np.log10(np.abs(L))
    phase = np.unwrap(np.angle(L))
    pc_w, pc_gain = _phase_crossovers(L, logw, logmag, phase, dc_phase_tol_deg)
    gc_w, pm = _gain_crossovers(logw, logmag, phase)
    return _margins(S, w, pc_w, pc_gain, gc_w, pm)


def _checked_response(S_kk: ArrayLike, w: ArrayLike):
    """``S_kk`` (complex) and ``w`` (float) as 1-D arrays, or ValueError if they cannot give margins."""
    S = np.asarray(S_kk, dtype=complex).ravel()
    w = np.asarray(w, dtype=float).ravel()
    if S.shape != w.shape or w.size < 2:
        raise ValueError(f"S_kk and w must be 1-D of equal length >= 2, got {S.shape} and {w.shape}")
    if not (np.all(w > 0) and np.all(np.diff(w) > 0)):
        raise ValueError("w must be positive and strictly increasing [rad/s]")
    ok = np.isfinite(S) & (S != 0)
    if not np.all(ok):
        raise ValueError("S_kk must be finite and nonzero on the grid (L = 1/S - 1 is used)")
    return S, w


def _phase_crossovers(L, logw, logmag, phase, dc_phase_tol_deg: float) -> tuple[list[float], list[float]]:
    """Phase crossovers [rad/s] (0.0 for the one at DC) and the gain factor 1/|L| at each [-]."""
    pc_w: list[float] = []
    pc_gain: list[float] = []
    lev = np.floor((phase - np.pi) / (2.0 * np.pi))
    for i in np.flatnonzero(lev[1:] != lev[:-1]):
        lo, hi = sorted((lev[i], lev[i + 1]))
        for m in np.arange(lo + 1, hi + 1):
            level = np.pi + 2.0 * np.pi * m
            t = (level - phase[i]) / (phase[i + 1] - phase[i])
            lw = logw[i] + t * (logw[i + 1] - logw[i])
            lm = logmag[i] + t * (logmag[i + 1] - logmag[i])
            pc_w.append(float(10.0**lw))
            pc_gain.append(float(10.0 ** (-lm)))
    slope0 = (logmag[1] - logmag[0]) / (logw[1] - logw[0])
    if abs(math.degrees(np.angle(-L[0]))) <= dc_phase_tol_deg and abs(slope0) < 0.5:
        pc_w.insert(0, 0.0)
        pc_gain.insert(0, float(1.0 / abs(L[0])))
    return pc_w, pc_gain


def _gain_crossovers(logw, logmag, phase) -> tuple[list[float], list[float]]:
    """Gain crossovers (|L| = 1) [rad/s] and the phase margin at each [deg]."""
    gc_w: list[float] = []
    pm: list[float] = []
    sgn = np.sign(logmag)
    for i in np.flatnonzero(sgn[1:] * sgn[:-1] <= 0):
        if logmag[i] == logmag[i + 1]:
            continue
        t = -logmag[i] / (logmag[i + 1] - logmag[i])
        if not 0.0 <= t <= 1.0 or (t == 1.0 and i + 1 < logw.size - 1):
            continue  # an exact zero at i+1 is taken in the next interval
        lw = logw[i] + t * (logw[i + 1] - logw[i])
        ph = phase[i] + t * (phase[i + 1] - phase[i])
        gc_w.append(float(10.0**lw))
        pm.append(float(np.degrees(np.remainder(ph, 2.0 * np.pi)) - 180.0))
    return gc_w, pm


def _margins(S, w, pc_w: list[float], pc_gain: list[float], gc_w: list[float], pm: list[float]) -> Margins:
    """The :class:`Margins` from the crossovers: the nearest gain factors either side of 1, the phase margin
    of smallest magnitude, and the sensitivity peak on the grid."""
    lower = [(g, wc) for g, wc in zip(pc_gain, pc_w) if g < 1.0]
    upper = [(g, wc) for g, wc in zip(pc_gain, pc_w) if g >= 1.0]
    gm_lo, w_lo = max(lower) if lower else (0.0, math.nan)
    gm_up, w_up = min(upper) if upper else (math.inf, math.nan)
    if pm:
        j = int(np.argmin(np.abs(pm)))
        pm_deg, w_pm = pm[j], gc_w[j]
    else:
        pm_deg, w_pm = math.inf, math.nan
    i_pk = int(np.argmax(np.abs(S)))
    s_pk = float(np.abs(S[i_pk]))
    with np.errstate(divide="ignore"):
        return Margins(
            gm_lower=float(gm_lo),
            gm_lower_db=float(20.0 * np.log10(gm_lo)),
            w_gm_lower_rad_per_s=float(w_lo),
            gm_upper=float(gm_up),
            gm_upper_db=float(20.0 * np.log10(gm_up)),
            w_gm_upper_rad_per_s=float(w_up),
            pm_deg=float(pm_deg),
            w_pm_rad_per_s=float(w_pm),
            s_peak_abs=s_pk,
            w_s_peak_rad_per_s=float(w[i_pk]),
            modulus_margin=1.0 / s_pk,
            phase_crossovers_rad_per_s=tuple(pc_w),
            gain_factors=tuple(pc_gain),
            gain_crossovers_rad_per_s=tuple(gc_w),
            phase_margins_deg=tuple(pm),
        )
