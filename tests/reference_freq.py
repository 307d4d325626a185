"""Independent frequency-domain references for the tests and benchmarks (not package code).

The package evaluates frequency responses and sensitivity peaks as modal sums over the closed loop's symmetry
blocks (:mod:`shfes_opt.numerics.modal`). The references here reach the same numbers by other routes, so that a
test or a benchmark compares two code paths rather than one with itself:

* :func:`dense_freqresp`: ``C (jw I - A)^-1 B + D`` by one dense solve per frequency (O(n^3) each), the plain
  definition;
* :class:`FrequencyEvaluator`: one dense eigendecomposition of the whole ``A`` (``"eig"``: residues over
  unit-norm eigenvectors, used when the 1-norm condition estimate of V is below 1e8), else the complex Schur
  form ``A = Z T Z^H`` and one triangular solve per frequency and input (``"schur"``, backward stable whatever
  the eigenvector conditioning); ``"dense"`` is :func:`dense_freqresp`. A few frequencies are checked against a
  dense solve and ``"eig"`` falls back to ``"schur"`` if they disagree by more than 1e-6;
* :func:`sensitivity_peaks`: the peak of every diagonal channel from a log grid of that evaluator, the largest
  grid maxima and every lightly damped pole refined by bounded Brent search in log10(w).

These were ``shfes_opt.analysis.freq`` (later ``numerics.freq``) before the modal sums replaced them; they are
kept here as references, unchanged. Frequencies are angular [rad/s].
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import blas, lapack
from scipy.optimize import minimize_scalar

from shfes_opt.numerics.modal import PeakResult
from shfes_opt.numerics.poles import damping_ratios

Method = Literal["auto", "eig", "schur", "dense"]

# Eigenvector-matrix condition number above which the eig route is not trusted.
_COND_MAX = 1e8
# Frequencies are evaluated in blocks of this many so the (nw, n) resolvent stays small.
_BLOCK = 2048
# Log-grid peaks and pole frequencies refined per channel in sensitivity_peaks.
_N_REFINE = 6
# Bounded Brent tolerance in log10(w): far below a resonance's width (~zeta decades).
_XATOL_LOG10 = 1e-11


def dense_freqresp(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None,
                   w_rad_per_s: ArrayLike) -> NDArray[np.complex128]:
    """``C (jw I - A)^-1 B + D``, shape (nw, ny, nu), by one dense solve per frequency ``w`` [rad/s]."""
    A, B, C, D = _as_system(A, B, C, D)
    eye = np.eye(A.shape[0])
    return np.array([C @ np.linalg.solve(1j * wk * eye - A, B) + D for wk in _as_omega(w_rad_per_s)])


def _as_system(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None):
    A = np.asarray(A)
    B = np.asarray(B)
    C = np.asarray(C)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim == 1:
        B = B[:, None]
    if C.ndim == 1:
        C = C[None, :]
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have {n} rows to match A {A.shape}, got shape {B.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"C must have {n} columns to match A {A.shape}, got shape {C.shape}")
    ny, nu = C.shape[0], B.shape[1]
    if D is None or np.ndim(D) == 0 and np.asarray(D) == 0:
        D = np.zeros((ny, nu))
    D = np.asarray(D)
    if D.shape != (ny, nu):
        raise ValueError(f"D must have shape {(ny, nu)}, got {D.shape}")
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} contains NaN or inf")
    return A, B, C, D


def _as_omega(w_rad_per_s: ArrayLike) -> NDArray[np.float64]:
    w = np.atleast_1d(np.asarray(w_rad_per_s, dtype=float))
    if w.ndim != 1:
        raise ValueError(f"frequencies must be a scalar or 1-D array, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("frequencies contain NaN or inf")
    return w


class FrequencyEvaluator:
    """A state-space system prepared for repeated frequency-response evaluation.

    The decomposition (eigen or Schur) is computed once in the constructor; calls are cheap.

    Parameters
    ----------
    A, B, C, D : array_like
        State-space matrices, shapes (n, n), (n, nu), (ny, n), (ny, nu); ``D=None`` means zero.
    method : {"auto", "eig", "schur", "dense"}
        Evaluation route (see the module docstring). ``"auto"`` takes ``"eig"`` if the eigenvector
        condition estimate is below ``cond_max``, else ``"schur"``.
    cond_max : float
        Threshold on the 1-norm condition estimate of the eigenvector matrix [-].

    Attributes
    ----------
    method : str
        The route actually used.
    eigvec_cond : float
        1-norm condition estimate of the unit-column eigenvector matrix (nan if eig was not tried).
    poles : complex ndarray, shape (n,)
        Eigenvalues of A [1/s].
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike,
        D: ArrayLike | None = None,
        *,
        method: Method = "auto",
        cond_max: float = _COND_MAX,
    ) -> None:
        if method not in ("auto", "eig", "schur", "dense"):
            raise ValueError(f"method must be 'auto', 'eig', 'schur' or 'dense', got {method!r}")
        self.A, self.B, self.C, self.D = _as_system(A, B, C, D)
        self.n = self.A.shape[0]
        self.ny, self.nu = self.D.shape
        self.eigvec_cond = math.nan
        if method in ("auto", "eig"):
            lam, V = np.linalg.eig(self.A)
            with warnings.catch_warnings():  # a singular V (exactly defective A) is handled below
                warnings.simplefilter("ignore", sla.LinAlgWarning)
                lu = sla.lu_factor(V, check_finite=False)
            rcond, _ = lapack.zgecon(lu[0], np.linalg.norm(V, 1), norm="1")
            self.eigvec_cond = math.inf if rcond <= 0.0 else 1.0 / float(rcond)
            self.poles = lam
            if method == "eig" or self.eigvec_cond < cond_max:
                self.method = "eig"
                self._lam = lam
                cv = self.C @ V  # (ny, n)
                wb = sla.lu_solve(lu, self.B.astype(complex), check_finite=False)  # (n, nu)
                self._gain = (cv[:, :, None] * wb[None, :, :]).transpose(1, 0, 2)  # (n, ny, nu)
                return
            method = "schur"
        if method == "schur":
            T, Z = sla.schur(self.A, output="complex")
            self.poles = np.diag(T).copy()
            self.method = "schur"
            self._zb = np.asfortranarray(Z.conj().T @ self.B)
            self._cz = self.C @ Z
            self._minus_t = np.asfortranarray(-T)
            self._t_diag = np.diag(T).copy()
            return
        self.method = "dense"
        if not hasattr(self, "poles"):
            self.poles = np.linalg.eigvals(self.A)

    # ----------------------------------------------------------------------------------------
    def __call__(self, w_rad_per_s: ArrayLike) -> NDArray[np.complex128]:
        """Frequency response H(jw), shape (nw, ny, nu), at angular frequencies ``w`` [rad/s]."""
        w = _as_omega(w_rad_per_s)
        if self.method == "eig":
            out = np.empty((w.size, self.ny, self.nu), dtype=complex)
            g = self._gain.reshape(self.n, -1)
            with np.errstate(divide="ignore", invalid="ignore"):
                for k in range(0, w.size, _BLOCK):
                    r = 1.0 / (1j * w[k : k + _BLOCK, None] - self._lam[None, :])
                    out[k : k + _BLOCK] = (r @ g).reshape(-1, self.ny, self.nu)
            return out + self.D
        if self.method == "schur":
            return self._schur(w)
        return self._dense(w)

    def diagonal(self, w_rad_per_s: ArrayLike) -> NDArray[np.complex128]:
        """Diagonal entries H_kk(jw), shape (nw, min(ny, nu)), at ``w`` [rad/s]."""
        w = _as_omega(w_rad_per_s)
        m = min(self.ny, self.nu)
        if self.method == "eig":
            idx = np.arange(m)
            g = self._gain[:, idx, idx]  # (n, m)
            with np.errstate(divide="ignore", invalid="ignore"):
                r = 1.0 / (1j * w[:, None] - self._lam[None, :])
            return r @ g + np.diag(self.D)[:m]
        return np.diagonal(self(w), axis1=1, axis2=2)

    def verify(self, w_rad_per_s: ArrayLike) -> float:
        """Largest discrepancy with a dense solve at ``w`` [rad/s], relative to ``||C X|| + ||D||``."""
        w = _as_omega(w_rad_per_s)
        fast = self(w)
        worst = 0.0
        eye = np.eye(self.n)
        for k, wk in enumerate(w):
            try:
                X = np.linalg.solve(1j * wk * eye - self.A, self.B)
            except np.linalg.LinAlgError:
                continue  # jw is an eigenvalue: nothing to compare
            ref = self.C @ X + self.D
            scale = np.linalg.norm(self.C) * np.linalg.norm(X) + np.linalg.norm(self.D)
            if scale > 0.0 and np.all(np.isfinite(fast[k])):
                worst = max(worst, float(np.linalg.norm(fast[k] - ref) / scale))
            elif not np.all(np.isfinite(fast[k])):
                worst = math.inf
        return worst

    # ----------------------------------------------------------------------------------------
    def _schur(self, w: NDArray[np.float64]) -> NDArray[np.complex128]:
        # Level-2 ztrsv per input column rather than ztrtrs (level-3 ztrsm): OpenBLAS threads ztrsm
        # and, with the other core busy, one 300x300 solve took 10 ms instead of 0.15 ms.
        out = np.empty((w.size, self.ny, self.nu), dtype=complex)
        M = self._minus_t.copy(order="F")
        diag = np.arange(self.n)
        x = np.empty((self.n, self.nu), dtype=complex)
        singular = False
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, wk in enumerate(w):
                d = 1j * wk - self._t_diag
                M[diag, diag] = d
                if not np.all(d):
                    singular = True
                for j in range(self.nu):
                    x[:, j] = blas.ztrsv(M, self._zb[:, j])
                out[k] = self._cz @ x
        if singular:
            warnings.warn("frequency response evaluated at an eigenvalue of A", RuntimeWarning, stacklevel=3)
        return out + self.D

    def _dense(self, w: NDArray[np.float64]) -> NDArray[np.complex128]:
        out = np.empty((w.size, self.ny, self.nu), dtype=complex)
        eye = np.eye(self.n)
        for k, wk in enumerate(w):
            out[k] = self.C @ np.linalg.solve(1j * wk * eye - self.A, self.B)
        return out + self.D


def _verify_points(H: NDArray[np.complex128], count: int) -> NDArray[np.int64]:
    """Up to ``count`` indices to check: the two ends, then the largest responses (where errors peak)."""
    nw = H.shape[0]
    if nw == 0 or count <= 0:
        return np.zeros(0, dtype=int)
    norms = np.linalg.norm(H.reshape(nw, -1), axis=1)
    order = np.argsort(np.where(np.isfinite(norms), norms, -1.0))[::-1]
    picks: list[int] = []
    for i in [0, nw - 1, *order]:
        if len(picks) == min(count, nw):
            break
        if int(i) not in picks:
            picks.append(int(i))
    return np.array(picks, dtype=int)


def _evaluator_checked(
    A, B, C, D, w: NDArray[np.float64], method: Method, cond_max: float, verify: int, verify_rtol: float
) -> tuple[FrequencyEvaluator, NDArray[np.complex128]]:
    ev = FrequencyEvaluator(A, B, C, D, method=method, cond_max=cond_max)
    H = ev(w)
    if verify > 0 and ev.method in ("eig", "schur") and w.size:
        err = ev.verify(w[_verify_points(H, verify)])
        if err > verify_rtol:
            if ev.method == "eig" and method == "auto":
                ev = FrequencyEvaluator(A, B, C, D, method="schur")
                H = ev(w)
                err = ev.verify(w[_verify_points(H, verify)])
            if err > verify_rtol:
                warnings.warn(
                    f"frequency response ({ev.method} route) differs from a dense solve by {err:.2e} "
                    f"(relative), above verify_rtol={verify_rtol:.1e}",
                    RuntimeWarning,
                    stacklevel=3,
                )
    return ev, H




def sensitivity_peaks(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike | None,
    *,
    w_min: float,
    w_max: float,
    n: int = 2000,
    zeta_light: float = 0.3,
    method: Method = "auto",
) -> list[PeakResult]:
    """Peak magnitude of every diagonal channel of a square sensitivity system S(jw).

    ``(A, B, C, D)`` must realise the sensitivity matrix itself (A is the closed-loop matrix). For
    each channel k, |S_kk| is evaluated on a log grid of ``n`` points; then the largest grid local
    maxima and every lightly damped pole of A in range are refined by bounded Brent search in
    log10(w). A pole lambda = sigma + j wd counts as lightly damped if its damping ratio is below
    ``zeta_light``; it is evaluated at exactly w = wd and searched over
    ``[wd - 4|sigma|, wd + 4|sigma|]`` widened to the neighbouring grid cells, so resonances far
    narrower than the grid spacing are found.

    Parameters
    ----------
    A, B, C, D : array_like
        Closed-loop sensitivity realisation; ``ny == nu`` required. ``D=None`` means zero.
    w_min, w_max : float
        Frequency range searched [rad/s], 0 < w_min < w_max.
    n : int
        Points of the log grid [-].
    zeta_light : float
        Damping ratio below which a pole's frequency is always examined [-].
    method : {"auto", "eig", "schur", "dense"}
        Frequency-response route (see :class:`FrequencyEvaluator`).

    Returns
    -------
    list of PeakResult
        One per channel, in channel order.

    Warns
    -----
    RuntimeWarning
        If A has an eigenvalue with non-negative real part: the peak of an unstable loop's
        "sensitivity" says nothing about robustness (a grid peak can look fine for an unstable loop).
    """
    if not (0.0 < w_min < w_max) or not math.isfinite(w_max):
        raise ValueError(f"need 0 < w_min < w_max < inf, got w_min={w_min!r}, w_max={w_max!r}")
    if n < 3:
        raise ValueError(f"n must be at least 3, got {n!r}")
    A, B, C, D = _as_system(A, B, C, D)
    if C.shape[0] != B.shape[1]:
        raise ValueError(f"sensitivity system must be square, got {C.shape[0]} outputs and {B.shape[1]} inputs")
    grid = np.logspace(math.log10(w_min), math.log10(w_max), n)
    ev, H = _evaluator_checked(A, B, C, D, grid, method, _COND_MAX, 3, 1e-6)
    mag = np.abs(np.diagonal(H, axis1=1, axis2=2))  # (n, m)
    _warn_if_unstable(ev.poles)
    wd, pole_lo, pole_hi = _light_pole_brackets(ev.poles, grid, w_min, w_max, zeta_light)
    pole_mag = np.abs(ev.diagonal(wd)) if wd.size else np.zeros((0, mag.shape[1]))
    return [
        _channel_peak(ev, k, grid, mag[:, k], (pole_mag[:, k], wd, pole_lo, pole_hi))
        for k in range(mag.shape[1])
    ]


def _warn_if_unstable(lam: NDArray[np.complex128]) -> None:
    """Warn, at the caller of :func:`sensitivity_peaks`, if a pole has a non-negative real part."""
    if np.max(lam.real) >= 0.0:
        warnings.warn(
            f"A has an eigenvalue with Re = {np.max(lam.real):.3g} >= 0: the closed loop is not stable "
            "and its sensitivity peak is not a robustness measure",
            RuntimeWarning,
            stacklevel=3,
        )


def _light_pole_brackets(lam: NDArray[np.complex128], grid, w_min: float, w_max: float, zeta_light: float):
    """Damped frequencies ``wd`` of the lightly damped poles in [w_min, w_max] and their search brackets.

    Returns ``(wd, lo, hi)`` [rad/s]: ``[wd - 4|sigma|, wd + 4|sigma|]`` widened to the neighbouring grid
    cells and clipped to the range.
    """
    zeta = damping_ratios(lam, at_origin=1.0)
    light = (lam.imag > 0) & (zeta < zeta_light) & (lam.imag >= w_min) & (lam.imag <= w_max)
    wd = lam.imag[light]
    half = 4.0 * np.abs(lam.real[light])
    ratio = grid[1] / grid[0]
    pole_lo = np.maximum(w_min, np.minimum(wd - half, wd / ratio))
    pole_hi = np.minimum(w_max, np.maximum(wd + half, wd * ratio))
    return wd, pole_lo, pole_hi


def _peak_candidates(m, grid, poles) -> list[tuple]:
    """Where one channel's peak may be, largest |S_kk| first, as ``(value, w, lo, hi)``.

    ``m`` is |S_kk| on ``grid``; every grid local maximum is bracketed by its neighbouring grid points.
    ``poles`` holds the lightly damped poles' arrays ``(|S_kk(j wd)|, wd, lo, hi)``, their brackets as given.
    """
    n = grid.size
    pole_mag, wd, pole_lo, pole_hi = poles
    left = np.r_[-np.inf, m[:-1]]
    right = np.r_[m[1:], -np.inf]
    loc = np.flatnonzero((m >= left) & (m >= right))
    cands = [
        (m[i], grid[i], grid[max(i - 1, 0)], grid[min(i + 1, n - 1)]) for i in loc
    ] + [(pole_mag[j], wd[j], pole_lo[j], pole_hi[j]) for j in range(wd.size)]
    cands.sort(key=lambda c: -c[0] if np.isfinite(c[0]) else np.inf)
    return cands


def _channel_peak(ev: FrequencyEvaluator, k: int, grid, m, poles) -> PeakResult:
    """Peak of channel k: the best of the ``_N_REFINE`` largest candidates (:func:`_peak_candidates`), each
    refined by bounded Brent search in log10(w) over its bracket."""
    best_val, best_w = -1.0, grid[int(np.argmax(m))]
    for val, w0, lo, hi in _peak_candidates(m, grid, poles)[:_N_REFINE]:
        if val > best_val:
            best_val, best_w = float(val), float(w0)
        if hi <= lo:
            continue

        def neg(x: float) -> float:
            return -float(np.abs(ev.diagonal(10.0**x)[0, k]))

        res = minimize_scalar(
            neg,
            bounds=(math.log10(lo), math.log10(hi)),
            method="bounded",
            options={"xatol": _XATOL_LOG10, "maxiter": 200},
        )
        if np.isfinite(res.fun) and -res.fun > best_val:
            best_val, best_w = float(-res.fun), float(10.0**res.x)
    return PeakResult(
        channel=k,
        peak_abs=best_val,
        peak_db=20.0 * math.log10(best_val) if best_val > 0 else -math.inf,
        w_peak_rad_per_s=best_w,
        f_peak_hz=best_w / (2.0 * math.pi),
    )


