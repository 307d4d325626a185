"""Vector fitting: rational approximation of a sampled scalar frequency response.

Implements the pole-relocation method of Gustavsen and Semlyen (1999), "Rational approximation of
frequency domain responses by vector fitting", IEEE Trans. Power Delivery 14(3), 1052-1061 (the
paper's ref. [17]), with the relaxed non-triviality constraint of Gustavsen (2006), "Improving the
pole relocating properties of vector fitting", IEEE Trans. Power Delivery 21(3), 1587-1592.

The fitted model is

    h(s) ~= d + sum_n r_n / (s - p_n),

with real poles and complex-conjugate pole pairs (conjugate residues), so that it has a real
state-space realisation. The paper's Eq. (6) (a ratio of polynomials in s) is the same function
written in pole-residue form, which is far better conditioned numerically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["RationalFit", "vector_fit", "fit_residues"]

# Relative pole movement below which the pole relocation is taken as converged.
_POLE_TOL = 1e-10
# Relaxed VF falls back to the classic (d_sigma = 1) constraint if |d_sigma| leaves this range.
_DSIGMA_LOW = 1e-8
_DSIGMA_HIGH = 1e8
# Imaginary parts below this fraction of |p| are treated as a real pole.
_REAL_POLE_RTOL = 1e-12


# --------------------------------------------------------------------------------------------
# Result object
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RationalFit:
    """A real rational function in pole-residue form, h(s) = d + sum_n r_n / (s - p_n).

    Parameters
    ----------
    poles : complex ndarray, shape (n,)
        Poles p_n [rad/s]. Real poles first, then complex poles as adjacent conjugate pairs
        (positive imaginary part first).
    residues : complex ndarray, shape (n,)
        Residues r_n [units of h times rad/s], conjugate where the poles are.
    d : float
        Direct (high-frequency) term [units of h].
    """

    poles: NDArray[np.complex128]
    residues: NDArray[np.complex128]
    d: float

    def __post_init__(self) -> None:
        poles = np.asarray(self.poles, dtype=complex).ravel()
        residues = np.asarray(self.residues, dtype=complex).ravel()
        if poles.shape != residues.shape:
            raise ValueError(
                f"RationalFit: poles has {poles.size} entries but residues has {residues.size}"
            )
        if not (np.all(np.isfinite(poles)) and np.all(np.isfinite(residues))):
            raise ValueError("RationalFit: poles and residues must be finite")
        if not np.isfinite(self.d):
            raise ValueError(f"RationalFit: d must be finite, got {self.d!r}")
        _pair_structure(poles)  # raises if complex poles are not in conjugate pairs
        object.__setattr__(self, "poles", poles)
        object.__setattr__(self, "residues", residues)
        object.__setattr__(self, "d", float(self.d))

    @property
    def order(self) -> int:
        """Number of poles (state dimension of the realisation)."""
        return int(self.poles.size)

    def evaluate(self, s: ArrayLike) -> NDArray[np.complex128]:
        """Evaluate h(s).

        Parameters
        ----------
        s : array_like of complex
            Complex frequencies [rad/s], e.g. ``1j * omega``.

        Returns
        -------
        complex ndarray
            h(s), same shape as `s`.
        """
        s_arr = np.asarray(s, dtype=complex)
        flat = s_arr.ravel()
        out = np.full(flat.shape, self.d, dtype=complex)
        if self.poles.size:
            out += (self.residues[None, :] / (flat[:, None] - self.poles[None, :])).sum(axis=1)
        return out.reshape(s_arr.shape)

    def dc_gain(self) -> float:
        """Return h(0) = d - sum_n r_n / p_n (real) [units of h]."""
        if np.any(self.poles == 0):
            raise ValueError("RationalFit.dc_gain: a pole lies at s = 0, the DC gain is infinite")
        return float(np.real(self.d - np.sum(self.residues / self.poles)))

    def state_space(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Real state-space realisation (A, B, C, D) with C (sI - A)^-1 B + D == evaluate(s).

        A real pole p with residue r gives A = [[p]], B = [[1]], C = [[r]]. A pair (p, conj p)
        with p = a' + j a'' and residue r = c' + j c'' gives the 2 x 2 block
        A = [[a', a''], [-a'', a']], B = [[2], [0]], C = [[c', c'']], because
        C (sI - A)^-1 B = 2 (c' (s - a') - c'' a'') / ((s - a')^2 + a''^2)
                        = r/(s - p) + conj(r)/(s - conj p).

        Returns
        -------
        A : ndarray, shape (n, n) [1/s]
        B : ndarray, shape (n, 1)
        C : ndarray, shape (1, n)
        D : ndarray, shape (1, 1)
        """
        n = self.poles.size
        a_mat = np.zeros((n, n))
        b_vec = np.zeros((n, 1))
        c_vec = np.zeros((1, n))
        for i, kind in enumerate(_pair_structure(self.poles)):
            p, r = self.poles[i], self.residues[i]
            if kind == 0:
                a_mat[i, i] = p.real
                b_vec[i, 0] = 1.0
                c_vec[0, i] = r.real
            elif kind == 1:
                a_mat[i, i] = a_mat[i + 1, i + 1] = p.real
                a_mat[i, i + 1] = p.imag
                a_mat[i + 1, i] = -p.imag
                b_vec[i, 0] = 2.0
                c_vec[0, i] = r.real
                c_vec[0, i + 1] = r.imag
        return a_mat, b_vec, c_vec, np.array([[self.d]])


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------
def _pair_structure(poles: NDArray[np.complex128]) -> list[int]:
    """Classify poles: 0 real, 1 first of a conjugate pair, 2 second of a pair.

    Raises ValueError if a complex pole is not followed by its conjugate.
    """
    kinds: list[int] = []
    i = 0
    n = poles.size
    while i < n:
        p = poles[i]
        if p.imag == 0.0:
            kinds.append(0)
            i += 1
            continue
        if i + 1 >= n or abs(poles[i + 1] - np.conj(p)) > 1e-9 * abs(p):
            raise ValueError(
                f"complex pole {p} at index {i} is not followed by its complex conjugate; "
                "complex poles must come in adjacent conjugate pairs"
            )
        kinds.extend((1, 2))
        i += 2
    return kinds


def _normalise_poles(poles: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Snap near-real poles to the real axis and order as [real..., (p, conj p)...]."""
    poles = np.asarray(poles, dtype=complex).ravel()
    tiny = np.abs(poles.imag) <= _REAL_POLE_RTOL * np.abs(poles)
    real = np.sort(poles[tiny].real)
    upper = poles[(~tiny) & (poles.imag > 0)]
    lower = poles[(~tiny) & (poles.imag < 0)]
    if upper.size != lower.size:
        raise ValueError("complex poles must come in conjugate pairs")
    upper = upper[np.argsort(np.abs(upper))]
    out = [complex(x) for x in real]
    for p in upper:
        out.extend((complex(p), complex(np.conj(p))))
    return np.array(out, dtype=complex)


def _basis(s: NDArray[np.complex128], poles: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Real-coefficient partial-fraction basis, shape (len(s), n).

    Real pole a: 1/(s-a). Pair (p, conj p): 1/(s-p) + 1/(s-conj p) and j/(s-p) - j/(s-conj p), so
    that real coefficients (c', c'') multiply to the residue c' + j c'' of p.
    """
    phi = np.empty((s.size, poles.size), dtype=complex)
    for i, kind in enumerate(_pair_structure(poles)):
        p = poles[i]
        if kind == 0:
            phi[:, i] = 1.0 / (s - p)
        elif kind == 1:
            g1 = 1.0 / (s - p)
            g2 = 1.0 / (s - np.conj(p))
            phi[:, i] = g1 + g2
            phi[:, i + 1] = 1j * (g1 - g2)
    return phi


def _coeffs_to_residues(x: NDArray[np.float64],
                        poles: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Map real basis coefficients to complex residues of every pole."""
    res = np.empty(poles.size, dtype=complex)
    for i, kind in enumerate(_pair_structure(poles)):
        if kind == 0:
            res[i] = x[i]
        elif kind == 1:
            res[i] = x[i] + 1j * x[i + 1]
            res[i + 1] = x[i] - 1j * x[i + 1]
    return res


def _real_lstsq(a_cplx: NDArray[np.complex128], b_cplx: NDArray[np.complex128],
                extra_rows: NDArray[np.float64] | None = None,
                extra_rhs: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Least squares for real x in a x ~= b (complex rows split into Re/Im), columns scaled."""
    a = np.vstack((a_cplx.real, a_cplx.imag))
    b = np.concatenate((b_cplx.real, b_cplx.imag))
    if extra_rows is not None:
        a = np.vstack((a, extra_rows))
        b = np.concatenate((b, extra_rhs))
    # Partial fractions of poles decades apart differ in size by decades: scale the columns.
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    x, *_ = np.linalg.lstsq(a / scale, b, rcond=None)
    return x / scale


def _pole_matrix(poles: NDArray[np.complex128]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Real (A, b) of the basis: c^T (sI - A)^-1 b == sum_n c_n basis_n(s) for real c."""
    fit = RationalFit(poles, np.zeros_like(poles), 0.0)
    a_mat, b_vec, _, _ = fit.state_space()
    return a_mat, b_vec[:, 0]


def _default_poles(s: NDArray[np.complex128], n_poles: int) -> NDArray[np.complex128]:
    """Complex pairs -w/100 +- j w, w log-spaced over the band; one real pole if n is odd."""
    w = np.abs(s)
    w = w[w > 0]
    w_min, w_max = float(w.min()), float(w.max())
    if w_max <= w_min:
        w_max = 10.0 * w_min
    n_pairs = n_poles // 2
    poles: list[complex] = []
    if n_poles % 2:
        poles.append(complex(-np.sqrt(w_min * w_max)))
    for wk in np.geomspace(w_min, w_max, n_pairs) if n_pairs else []:
        poles.extend((complex(-wk / 100.0, wk), complex(-wk / 100.0, -wk)))
    return np.array(poles, dtype=complex)


def _check_inputs(
    s: ArrayLike, h: ArrayLike, n_poles: int, weight: ArrayLike | None
) -> tuple[NDArray[np.complex128], NDArray[np.complex128], NDArray[np.float64]]:
    if isinstance(n_poles, bool) or not isinstance(n_poles, (int, np.integer)):
        raise ValueError(f"n_poles must be an integer, got {n_poles!r}")
    if n_poles < 1:
        raise ValueError(f"n_poles must be >= 1, got {n_poles}")
    s_arr = np.asarray(s, dtype=complex)
    h_arr = np.asarray(h, dtype=complex)
    if s_arr.ndim != 1 or h_arr.ndim != 1:
        raise ValueError(f"s and h must be 1-D, got shapes {s_arr.shape} and {h_arr.shape}")
    if s_arr.shape != h_arr.shape:
        raise ValueError(f"s and h must have the same shape, got {s_arr.shape} and {h_arr.shape}")
    if not np.all(np.isfinite(s_arr)):
        raise ValueError("s contains non-finite values")
    if not np.all(np.isfinite(h_arr)):
        raise ValueError("h contains non-finite values")
    if not np.any(np.abs(s_arr) > 0):
        raise ValueError("s must contain at least one non-zero frequency")
    if weight is None:
        w_arr = np.ones(s_arr.size)
    else:
        w_arr = np.asarray(weight, dtype=float)
        if w_arr.shape != s_arr.shape:
            raise ValueError(f"weight must have the shape of s {s_arr.shape}, got {w_arr.shape}")
        if not np.all(np.isfinite(w_arr)) or np.any(w_arr <= 0):
            raise ValueError("weight must be finite and strictly positive")
    return s_arr, h_arr, w_arr


# --------------------------------------------------------------------------------------------
# Public functions
# --------------------------------------------------------------------------------------------
def fit_residues(
    s: ArrayLike,
    h: ArrayLike,
    poles: ArrayLike,
    *,
    weight: ArrayLike | None = None,
    fit_d: bool = True,
    dc_gain: float | None = None,
) -> RationalFit:
    """Weighted least-squares residues (and d) of h(s) for fixed poles.

    Parameters
    ----------
    s : array_like of complex, shape (K,)
        Complex frequencies [rad/s].
    h : array_like of complex, shape (K,)
        Response samples [units of h].
    poles : array_like of complex, shape (n,)
        Poles [rad/s]; complex poles must come in conjugate pairs (any order).
    weight : array_like of float, shape (K,), optional
        Positive weight of each sample (1/|h| gives a relative-error fit). Default: 1.
    fit_d : bool
        Fit the direct term d; if False, d = 0.
    dc_gain : float, optional
        If given, the fit is constrained so that h(0) = d - sum r/p equals it exactly (equality-
        constrained least squares, solved in the null space of the constraint).

    Returns
    -------
    RationalFit
    """
    s_arr, h_arr, w_arr = _check_inputs(s, h, max(1, np.asarray(poles).size), weight)
    p_arr = np.asarray(poles, dtype=complex).ravel()
    if not np.all(np.isfinite(p_arr)):
        raise ValueError("poles contains non-finite values")
    p_arr = _normalise_poles(p_arr)
    cols = [_basis(s_arr, p_arr)]
    if fit_d:
        cols.append(np.ones((s_arr.size, 1), dtype=complex))
    a_cplx = np.hstack(cols) * w_arr[:, None]
    b_cplx = h_arr * w_arr
    if dc_gain is None:
        x = _real_lstsq(a_cplx, b_cplx)
    else:
        if not np.isfinite(dc_gain):
            raise ValueError(f"dc_gain must be finite, got {dc_gain!r}")
        if np.any(p_arr == 0):
            raise ValueError("cannot constrain the DC gain with a pole at s = 0")
        g = np.real(_basis(np.zeros(1, dtype=complex), p_arr)[0])
        if fit_d:
            g = np.append(g, 1.0)
        # x = x0 + N z with g.x0 = dc_gain and g.N = 0.
        x0 = g * (dc_gain / (g @ g))
        q, _ = np.linalg.qr(np.column_stack((g, np.eye(g.size))))
        null = q[:, 1:g.size]
        z = _real_lstsq(a_cplx @ null, b_cplx - a_cplx @ x0)
        x = x0 + null @ z
    d = float(x[-1]) if fit_d else 0.0
    return RationalFit(p_arr, _coeffs_to_residues(x[: p_arr.size], p_arr), d)


def vector_fit(
    s: ArrayLike,
    h: ArrayLike,
    n_poles: int,
    *,
    initial_poles: ArrayLike | None = None,
    n_iter: int = 20,
    weight: ArrayLike | None = None,
    fit_d: bool = True,
) -> RationalFit:
    """Fit h(s) ~= d + sum_n r_n/(s - p_n) by (relaxed) vector fitting.

    Each iteration solves the linear problem sigma(s) h(s) ~= p(s), with sigma(s) = d_s +
    sum c~_n/(s - a_n) and p(s) = d + sum c_n/(s - a_n) on the current poles a_n, under the
    relaxed constraint Re sum_k sigma(s_k) = K (Gustavsen 2006). The zeros of sigma, the
    eigenvalues of A - b c~^T / d_s, become the new poles; unstable ones are flipped into the left
    half plane. Iteration stops when the poles move by less than 1e-10 (relative) or after
    `n_iter` iterations; the residues are then identified by linear least squares.

    Parameters
    ----------
    s : array_like of complex, shape (K,)
        Complex frequencies [rad/s], normally ``1j * omega``.
    h : array_like of complex, shape (K,)
        Response samples [units of h].
    n_poles : int
        Number of poles (>= 1); complex pairs count as two.
    initial_poles : array_like of complex, shape (n_poles,), optional
        Starting poles [rad/s], closed under conjugation. Default: pairs -w/100 +- j w with w
        log-spaced over [min |s|, max |s|] (Gustavsen and Semlyen 1999, Sec. 4), plus one real
        pole at minus the band's geometric mean if `n_poles` is odd.
    n_iter : int
        Maximum number of pole-relocation iterations (>= 1).
    weight : array_like of float, shape (K,), optional
        Positive sample weights; ``1/abs(h)`` gives a relative-error fit. Default: 1.
    fit_d : bool
        Fit the direct term d; if False the fit is strictly proper (d = 0).

    Returns
    -------
    RationalFit
        Stable (all Re p < 0), real-valued rational fit.

    Raises
    ------
    ValueError
        On n_poles < 1, mismatched or non-1-D shapes, non-finite data, bad weights or bad
        initial poles.
    """
    s_arr, h_arr, w_arr = _check_inputs(s, h, n_poles, weight)
    if isinstance(n_iter, bool) or not isinstance(n_iter, (int, np.integer)) or n_iter < 1:
        raise ValueError(f"n_iter must be an integer >= 1, got {n_iter!r}")
    if 2 * s_arr.size < 2 * n_poles + 2:
        raise ValueError(
            f"{s_arr.size} samples cannot determine {n_poles} poles; need at least {n_poles + 1}"
        )
    if initial_poles is None:
        poles = _default_poles(s_arr, n_poles)
    else:
        poles = np.asarray(initial_poles, dtype=complex).ravel()
        if poles.size != n_poles:
            raise ValueError(f"initial_poles has {poles.size} poles but n_poles is {n_poles}")
        if not np.all(np.isfinite(poles)):
            raise ValueError("initial_poles contains non-finite values")
        try:
            poles = _normalise_poles(poles)
        except ValueError as err:
            raise ValueError(f"initial_poles: {err}") from None
    poles = _stabilise(poles)

    n_s = s_arr.size
    for _ in range(n_iter):
        new_poles = _relocate(s_arr, h_arr, w_arr, poles, fit_d, n_s)
        step = np.max(np.abs(np.sort_complex(new_poles) - np.sort_complex(poles))
                      / np.maximum(np.abs(np.sort_complex(poles)), np.finfo(float).tiny))
        same_shape = new_poles.size == poles.size
        poles = new_poles
        if same_shape and step < _POLE_TOL:
            break
    return fit_residues(s_arr, h_arr, poles, weight=w_arr, fit_d=fit_d)


def _stabilise(poles: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Flip right-half-plane poles; nudge poles on the imaginary axis just into the left half."""
    re = -np.abs(poles.real)
    on_axis = re == 0
    re[on_axis] = -1e-6 * np.maximum(np.abs(poles[on_axis]), 1e-12)
    return _normalise_poles(re + 1j * poles.imag)


def _relocate(s: NDArray[np.complex128], h: NDArray[np.complex128], w: NDArray[np.float64],
              poles: NDArray[np.complex128], fit_d: bool, n_s: int) -> NDArray[np.complex128]:
    """One vector-fitting pole-relocation step; returns the new (stable) poles."""
    n = poles.size
    phi = _basis(s, poles)
    num_cols = [phi]
    if fit_d:
        num_cols.append(np.ones((s.size, 1), dtype=complex))
    num = np.hstack(num_cols) * w[:, None]
    n_num = num.shape[1]
    sig = -(h * w)[:, None] * np.hstack((phi, np.ones((s.size, 1), dtype=complex)))
    a_cplx = np.hstack((num, sig))

    # Relaxed non-triviality: Re sum_k sigma(s_k) = K, scaled like the data rows.
    scale = np.linalg.norm(w * h) / n_s
    extra = np.zeros((1, n_num + n + 1))
    extra[0, n_num:n_num + n] = scale * np.real(phi.sum(axis=0))
    extra[0, -1] = scale * n_s
    x = _real_lstsq(a_cplx, np.zeros(s.size, dtype=complex), extra, np.array([scale * n_s]))
    c_sig, d_sig = x[n_num:n_num + n], x[-1]

    if not (_DSIGMA_LOW < abs(d_sig) < _DSIGMA_HIGH):
        # Classic VF: sigma's direct term fixed to 1 (the relaxed solution is near-singular).
        b_cplx = (h * w).astype(complex)
        x = _real_lstsq(a_cplx[:, :-1], b_cplx)
        c_sig, d_sig = x[n_num:n_num + n], 1.0

    a_mat, b_vec = _pole_matrix(poles)
    zeros = np.linalg.eigvals(a_mat - np.outer(b_vec, c_sig) / d_sig)
    return _stabilise(zeros)
