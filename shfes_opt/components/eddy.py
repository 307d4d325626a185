"""Eddy-current attenuation of the bearing's current-to-force response, TF_if in Eqs. (5)-(6).

The CAMB is not laminated, so eddy currents attenuate and delay the force produced by a coil
current as the frequency rises (paper Sec. 3.1, Fig. 4). For the tilt actuator the force at 60 Hz
is about 0.6 of its static value (40 % attenuation) and lags by about 30 deg. The measured
response is fractional-order-like; the paper curve-fits it by vector fitting (ref. [17]) to a
rational transfer function, Eq. (6), which is what enters the plant model.

The shape of the response away from the 60 Hz datum is not given in the paper, so the model
behind the fit is a selectable, documented assumption (``EddyParams.kind``):

- ``"fractional"``: Cole-Cole-like F(s) = 1 / (1 + (s/omega_c)^alpha), matched to the datum's
  magnitude and phase exactly (two parameters, closed form).
- ``"diffusion"``: flux diffusion into a conducting slab, F(s) = tanh(sqrt(s tau)) / sqrt(s tau),
  matched to the datum's phase only (one parameter); its magnitude at the datum then follows.
- ``"none"``: F = 1, no eddy-current dynamics.

A single real pole cannot reproduce the datum: 30 deg of lag from one pole comes with an
attenuation to cos(30 deg) = 0.866 only, not 0.6.

The rational fit is returned as a real state-space block (A, B, C, D) from coil current to
normalised force, with exactly unit DC gain so that the static current stiffness K_i of
Table 2 is preserved.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from shfes_opt.numerics.vectfit import fit_residues, vector_fit

__all__ = [
    "EddyParams",
    "EddyFit",
    "calibrate_fractional",
    "calibrate_diffusion",
    "target_response",
    "model_response",
    "fit_eddy",
    "fit_errors",
    "N_CHECK",
]

KINDS = ("fractional", "diffusion", "none")

# On 0 < omega*tau <= 7 the slab model's phase falls monotonically from 0 to about -46.5 deg (its
# minimum, -46.6 deg, is near omega*tau = 7.7; it then returns to the -45 deg asymptote), so every
# phase in (-45, 0) deg has exactly one solution in this bracket.
_DIFFUSION_BRACKET = (1e-12, 7.0)
# Below this |sqrt(s tau)| the slab response is evaluated from its Taylor series (0/0 at s = 0).
_DIFFUSION_SERIES_Z = 1e-3
#: Number of log-spaced frequencies over the fit band on which a fit's phase and magnitude errors are
#: measured against the bounds: ten times the usual fit samples, so that the error between the samples
#: (where a fit is least constrained) is seen, not only at them.
N_CHECK = 2000


# --------------------------------------------------------------------------------------------
# Calibration of the non-rational models
# --------------------------------------------------------------------------------------------
def calibrate_fractional(f_hz: float, magnitude: float, phase_deg: float) -> tuple[float, float]:
    """Closed-form alpha and corner frequency of F(s) = 1/(1 + (s/omega_c)^alpha) from one datum.

    Derivation: at s = j omega, (s/omega_c)^alpha = x e^{j theta} with x = (omega/omega_c)^alpha
    and theta = alpha pi/2. The datum F = m e^{j phi} gives
    1/F = (1/m) e^{-j phi} = 1 + x e^{j theta}, so z = (1/m) e^{-j phi} - 1 fixes both unknowns:

        theta = arg z,   alpha = 2 arg(z) / pi,   x = |z|,   omega_c = omega x^(-1/alpha).

    The datum is reachable with 0 < alpha <= 1 iff -90 < phi < 0 deg and 0 < m <= cos(phi)
    (Re z >= 0 and Im z > 0); m = cos(phi) is the single real pole (alpha = 1). For m = 0.6,
    phi = -30 deg at 60 Hz: alpha = 0.6887, f_c = 65.24 Hz.

    Parameters
    ----------
    f_hz : float
        Datum frequency [Hz], > 0.
    magnitude : float
        |F| at the datum [-], in (0, cos(phase)].
    phase_deg : float
        arg F at the datum [deg], in (-90, 0).

    Returns
    -------
    alpha : float
        Fractional order [-], in (0, 1].
    fc_hz : float
        Corner frequency omega_c / (2 pi) [Hz].

    Raises
    ------
    ValueError
        If the datum is not finite or not reachable by the model.
    """
    for name, val in (("f_hz", f_hz), ("magnitude", magnitude), ("phase_deg", phase_deg)):
        if not np.isfinite(val):
            raise ValueError(f"calibrate_fractional: {name} must be finite, got {val!r}")
    if f_hz <= 0:
        raise ValueError(f"calibrate_fractional: f_hz must be > 0, got {f_hz!r}")
    if not 0 < magnitude:
        raise ValueError(f"calibrate_fractional: magnitude must be > 0, got {magnitude!r}")
    if not -90.0 < phase_deg < 0.0:
        raise ValueError(
            f"calibrate_fractional: phase_deg must lie in (-90, 0) deg (a lag), got {phase_deg!r}"
        )
    phi = math.radians(phase_deg)
    m_max = math.cos(phi)
    if magnitude > m_max * (1.0 + 1e-12):
        raise ValueError(
            f"calibrate_fractional: datum |F| = {magnitude!r} at {phase_deg!r} deg is not "
            f"reachable with alpha <= 1; the magnitude must be <= cos(phase) = {m_max:.6g} "
            "(a single real pole, alpha = 1, gives exactly cos(phase))"
        )
    z = complex(math.cos(phi), -math.sin(phi)) / magnitude - 1.0
    alpha = min(2.0 * math.atan2(z.imag, z.real) / math.pi, 1.0)
    x = abs(z)
    fc_hz = f_hz * x ** (-1.0 / alpha)
    return float(alpha), float(fc_hz)


def _diffusion_shape(z2: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """tanh(z)/z as a function of z^2 = s tau (principal square root, Re z >= 0)."""
    z2 = np.asarray(z2, dtype=complex)
    z = np.sqrt(z2)
    out = np.empty_like(z)
    small = np.abs(z) < _DIFFUSION_SERIES_Z
    zs = z2[small]
    out[small] = 1.0 - zs / 3.0 + 2.0 * zs**2 / 15.0
    zl = z[~small]
    out[~small] = np.tanh(zl) / zl
    return out


def calibrate_diffusion(f_hz: float, phase_deg: float) -> float:
    """Slab diffusion time constant tau such that arg F(j 2 pi f) = phase_deg.

    F(s) = tanh(sqrt(s tau)) / sqrt(s tau) has one parameter, so only the phase is matched; the
    magnitude at the datum follows (0.803 for -30 deg, against the paper's 0.6). The phase
    falls monotonically from 0 and is -45 deg asymptotically; it dips to a minimum of -46.6 deg
    near omega tau = 7.7, but lags of 45 deg or more are rejected as outside the model's useful
    range (not unique, and the asymptotic regime).

    Parameters
    ----------
    f_hz : float
        Datum frequency [Hz], > 0.
    phase_deg : float
        Datum phase [deg], in (-45, 0).

    Returns
    -------
    float
        tau [s].
    """
    for name, val in (("f_hz", f_hz), ("phase_deg", phase_deg)):
        if not np.isfinite(val):
            raise ValueError(f"calibrate_diffusion: {name} must be finite, got {val!r}")
    if f_hz <= 0:
        raise ValueError(f"calibrate_diffusion: f_hz must be > 0, got {f_hz!r}")
    if not -45.0 < phase_deg < 0.0:
        raise ValueError(
            f"calibrate_diffusion: phase_deg = {phase_deg!r} is not reachable; the slab model's "
            "lag is below 45 deg (its high-frequency asymptote), so phase_deg must lie in (-45, 0)"
        )
    target = math.radians(phase_deg)

    def residual(wt: float) -> float:
        return float(np.angle(_diffusion_shape(np.array([1j * wt]))[0])) - target

    wtau = brentq(residual, *_DIFFUSION_BRACKET, xtol=1e-15, rtol=1e-14, maxiter=200)
    return float(wtau / (2.0 * math.pi * f_hz))


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------
def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class EddyParams:
    """Eddy-current model and fit settings.

    Parameters
    ----------
    kind : str
        "fractional", "diffusion" or "none".
    datum_frequency_hz : float
        Frequency of the measured datum [Hz] (paper: 60).
    datum_magnitude : float
        |F| at the datum [-], in (0, 1] (paper: 0.6). Not matched by "diffusion".
    datum_phase_deg : float
        arg F at the datum [deg], in (-90, 0] (paper: -30).
    fit_order : int or None
        Number of poles of the rational fit (>= 1; ignored, order 0, for "none"), or None: the
        smallest order in 1..`fit_max_order` whose fit meets both error bounds (see
        :func:`fit_eddy`).
    fit_f_min_hz, fit_f_max_hz : float
        Fit band [Hz], 0 < min < max; must contain the datum frequency.
    fit_n_samples : int
        Number of log-spaced samples over the band (>= 2 fit_order, >= 2 fit_max_order when the
        order is chosen, and >= 2).
    fit_max_phase_error_deg : float or None
        Bound on |arg(F_fit / F)| over the band [deg], > 0, checked on :data:`N_CHECK`
        log-spaced frequencies. Required when `fit_order` is None; with a fixed order it is only
        reported against (:attr:`EddyFit.meets_bounds`).
    fit_max_magnitude_error : float or None
        Bound on | |F_fit| / |F| - 1 | over the band [-], > 0; as `fit_max_phase_error_deg`.
    fit_max_order : int or None
        Largest order tried when `fit_order` is None (>= 1).
    """

    kind: str
    datum_frequency_hz: float
    datum_magnitude: float
    datum_phase_deg: float
    fit_order: int | None
    fit_f_min_hz: float
    fit_f_max_hz: float
    fit_n_samples: int
    fit_max_phase_error_deg: float | None = None
    fit_max_magnitude_error: float | None = None
    fit_max_order: int | None = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"EddyParams.{name} = {getattr(self, name)!r}: {why}")

        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise bad("kind", f"must be one of {KINDS}")
        for name in ("datum_frequency_hz", "datum_magnitude", "datum_phase_deg",
                     "fit_f_min_hz", "fit_f_max_hz"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                                     np.floating)):
                raise bad(name, "must be a real number")
            if not np.isfinite(v):
                raise bad(name, "must be finite")
        for name in ("fit_order", "fit_n_samples", "fit_max_order"):
            v = getattr(self, name)
            if not _is_int(v) and not (v is None and name != "fit_n_samples"):
                raise bad(name, "must be an integer" + ("" if name == "fit_n_samples" else " or None"))
        for name in ("fit_max_phase_error_deg", "fit_max_magnitude_error"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                                     np.floating)):
                raise bad(name, "must be a real number or None")
            if not np.isfinite(v) or v <= 0:
                raise bad(name, "must be finite and > 0")
        if self.fit_max_order is not None and self.fit_max_order < 1:
            raise bad("fit_max_order", "must be >= 1")
        if self.datum_frequency_hz <= 0:
            raise bad("datum_frequency_hz", "must be > 0")
        if not 0 < self.datum_magnitude <= 1:
            raise bad("datum_magnitude", "must lie in (0, 1] (eddy currents attenuate)")
        if not -90 < self.datum_phase_deg <= 0:
            raise bad("datum_phase_deg", "must lie in (-90, 0] deg (eddy currents lag)")
        if self.fit_f_min_hz <= 0:
            raise bad("fit_f_min_hz", "must be > 0")
        if self.fit_f_max_hz <= self.fit_f_min_hz:
            raise bad("fit_f_max_hz", f"must exceed fit_f_min_hz = {self.fit_f_min_hz!r}")
        if self.kind == "none":
            if self.fit_order is not None and self.fit_order < 0:
                raise bad("fit_order", "must be >= 0")
            if self.fit_n_samples < 2:
                raise bad("fit_n_samples", "must be >= 2")
            return
        if self.fit_order is None:
            for name in ("fit_max_phase_error_deg", "fit_max_magnitude_error", "fit_max_order"):
                if getattr(self, name) is None:
                    raise bad(name, "is needed when fit_order is None (order chosen by the bounds)")
            if self.fit_n_samples < max(2, 2 * self.fit_max_order):
                raise bad("fit_n_samples", f"must be >= 2 * fit_max_order = {2 * self.fit_max_order}")
        else:
            if self.fit_order < 1:
                raise bad("fit_order", f"must be >= 1 for kind {self.kind!r}")
            if self.fit_n_samples < max(2, 2 * self.fit_order):
                raise bad("fit_n_samples", f"must be >= 2 * fit_order = {2 * self.fit_order}")
        if not self.fit_f_min_hz <= self.datum_frequency_hz <= self.fit_f_max_hz:
            raise bad("datum_frequency_hz",
                      f"must lie inside the fit band [{self.fit_f_min_hz}, {self.fit_f_max_hz}] Hz")
        # Reachability of the datum is part of the parameters' validity.
        try:
            if self.kind == "fractional":
                calibrate_fractional(self.datum_frequency_hz, self.datum_magnitude,
                                     self.datum_phase_deg)
            else:
                calibrate_diffusion(self.datum_frequency_hz, self.datum_phase_deg)
        except ValueError as err:
            raise ValueError(f"EddyParams (kind {self.kind!r}): {err}") from None

    def model_parameters(self) -> dict[str, float]:
        """Calibrated parameters of the non-rational model: {alpha, fc_hz}, {tau_s} or {}."""
        if self.kind == "fractional":
            alpha, fc_hz = calibrate_fractional(self.datum_frequency_hz, self.datum_magnitude,
                                                self.datum_phase_deg)
            return {"alpha": alpha, "fc_hz": fc_hz}
        if self.kind == "diffusion":
            return {"tau_s": calibrate_diffusion(self.datum_frequency_hz, self.datum_phase_deg)}
        return {}

    def sample_frequencies_hz(self) -> NDArray[np.float64]:
        """The fit's log-spaced sample frequencies [Hz]."""
        return np.geomspace(self.fit_f_min_hz, self.fit_f_max_hz, self.fit_n_samples)

    def check_frequencies_hz(self) -> NDArray[np.float64]:
        """The :data:`N_CHECK` log-spaced frequencies over the band [Hz] where the error bounds are checked."""
        return np.geomspace(self.fit_f_min_hz, self.fit_f_max_hz, N_CHECK)

    def has_bounds(self) -> bool:
        """Whether both error bounds are set."""
        return self.fit_max_phase_error_deg is not None and self.fit_max_magnitude_error is not None


# --------------------------------------------------------------------------------------------
# Target (non-rational) response
# --------------------------------------------------------------------------------------------
def target_response(params: EddyParams, f_hz: ArrayLike) -> NDArray[np.complex128]:
    """The non-rational eddy model F(j 2 pi f) that the rational fit approximates.

    Parameters
    ----------
    params : EddyParams
    f_hz : array_like of float
        Frequencies [Hz], >= 0.

    Returns
    -------
    complex ndarray
        Normalised force per current, f(omega)/f(0) of Eq. (4) [-], shape of `f_hz`.
    """
    f = np.asarray(f_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f < 0):
        raise ValueError("target_response: f_hz must be finite and >= 0")
    return model_response(params.kind, params.model_parameters(), 2j * np.pi * f)


def model_response(kind: str, par: dict[str, float], s: ArrayLike) -> NDArray[np.complex128]:
    """The non-rational model of ``kind`` with calibrated parameters ``par`` (:meth:`EddyParams.model_parameters`)
    at complex points ``s`` [1/s], principal branches (the fractional model's cut lies on the negative real axis;
    the slab response is entire)."""
    s = np.asarray(s, dtype=complex)
    if kind == "none":
        return np.ones(s.shape, dtype=complex)
    if kind == "fractional":
        return 1.0 / (1.0 + (s / (2.0 * np.pi * par["fc_hz"])) ** par["alpha"])
    return _diffusion_shape((s * par["tau_s"]).ravel()).reshape(s.shape)


# --------------------------------------------------------------------------------------------
# Rational fit
# --------------------------------------------------------------------------------------------
def _freqresp(a: NDArray, b: NDArray, c: NDArray, d: NDArray,
              f_hz: NDArray[np.float64]) -> NDArray[np.complex128]:
    """C (sI - A)^-1 B + D at s = j 2 pi f (SISO)."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    flat = s.ravel()
    n = a.shape[0]
    if n == 0:
        return np.full(s.shape, d[0, 0], dtype=complex)
    m = flat[:, None, None] * np.eye(n)[None] - a[None]
    x = np.linalg.solve(m, np.broadcast_to(b.astype(complex), (flat.size, n, 1)))
    return ((c[None] @ x)[:, 0, 0] + d[0, 0]).reshape(s.shape)


@dataclass(frozen=True)
class EddyFit:
    """Rational (state-space) eddy-current block, current -> normalised force.

    Attributes
    ----------
    kind : str
        Model kind of `params`.
    order : int
        Number of states (0 for "none").
    A, B, C, D : ndarray
        Real realisation, shapes (n, n), (n, 1), (1, n), (1, 1); A [1/s]. DC gain
        -C A^-1 B + D is exactly 1.
    poles : complex ndarray
        Eigenvalues of A [1/s], all with negative real part.
    f_hz : ndarray
        Sample frequencies of the fit [Hz].
    target : complex ndarray
        Non-rational model at `f_hz`.
    fitted : complex ndarray
        Rational fit at `f_hz`.
    max_rel_error : float
        max |fitted - target| / |target| over the samples [-].
    max_phase_error_deg : float
        max |arg(fit / target)| on the :data:`N_CHECK` check frequencies over the band [deg].
    max_magnitude_error : float
        max | |fit| / |target| - 1 | on the check frequencies [-].
    chosen_by_bounds : bool
        True if the order was chosen by the bounds (``params.fit_order`` None), False if fixed.
    params : EddyParams
    """

    kind: str
    order: int
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    poles: NDArray[np.complex128]
    f_hz: NDArray[np.float64]
    target: NDArray[np.complex128]
    fitted: NDArray[np.complex128]
    max_rel_error: float
    max_phase_error_deg: float
    max_magnitude_error: float
    chosen_by_bounds: bool
    params: EddyParams = field(repr=False)

    @property
    def meets_bounds(self) -> bool | None:
        """Whether the check-grid errors are within the parameters' bounds (None if no bounds are set)."""
        p = self.params
        if not p.has_bounds():
            return None
        return bool(self.max_phase_error_deg <= p.fit_max_phase_error_deg
                    and self.max_magnitude_error <= p.fit_max_magnitude_error)

    def response(self, f_hz: ArrayLike) -> NDArray[np.complex128]:
        """Frequency response of the rational fit, C (j 2 pi f I - A)^-1 B + D [-].

        Parameters
        ----------
        f_hz : array_like of float
            Frequencies [Hz].
        """
        return _freqresp(self.A, self.B, self.C, self.D, np.asarray(f_hz, dtype=float))

    def at(self, f_hz: ArrayLike) -> tuple:
        """Magnitude [-] and phase [deg] of the rational fit at `f_hz` [Hz].

        Returns floats for a scalar frequency, arrays otherwise.
        """
        r = self.response(f_hz)
        mag, ph = np.abs(r), np.degrees(np.angle(r))
        if np.ndim(r) == 0:
            return float(mag), float(ph)
        return mag, ph

    def dc_gain(self) -> float:
        """-C A^-1 B + D [-] (1 by construction)."""
        if self.order == 0:
            return float(self.D[0, 0])
        return float(self.D[0, 0] - (self.C @ np.linalg.solve(self.A, self.B))[0, 0])

    def summary(self) -> dict:
        """JSON-ready summary: the fit at the datum, its error, poles and model parameters."""
        p = self.params
        mag, ph = self.at(p.datum_frequency_hz)
        out: dict = {
            "kind": self.kind,
            "order": self.order,
            "f_hz": float(p.datum_frequency_hz),
            "magnitude": mag,
            "phase_deg": ph,
            "datum_magnitude": float(p.datum_magnitude),
            "datum_phase_deg": float(p.datum_phase_deg),
            "max_rel_error": float(self.max_rel_error),
            "max_phase_error_deg": float(self.max_phase_error_deg),
            "max_magnitude_error": float(self.max_magnitude_error),
            "n_check": N_CHECK,
            "order_chosen_by": "bounds" if self.chosen_by_bounds else "fixed",
            "bound_max_phase_error_deg": _opt_float(p.fit_max_phase_error_deg),
            "bound_max_magnitude_error": _opt_float(p.fit_max_magnitude_error),
            "bound_max_order": None if p.fit_max_order is None else int(p.fit_max_order),
            "meets_bounds": self.meets_bounds,
            "dc_gain": self.dc_gain(),
            "fit_band_hz": [float(p.fit_f_min_hz), float(p.fit_f_max_hz)],
            "fit_n_samples": int(p.fit_n_samples),
            "poles": [[float(z.real), float(z.imag)] for z in self.poles],
        }
        out.update({k: float(v) for k, v in p.model_parameters().items()})
        return out


def _opt_float(v: float | None) -> float | None:
    return None if v is None else float(v)


def fit_errors(fit: EddyFit) -> tuple[float, float]:
    """Max phase error [deg] and max relative magnitude error [-] of `fit` against its target model.

    Measured on ``fit.params.check_frequencies_hz()`` (:data:`N_CHECK` log-spaced frequencies over the
    fit band): max |arg(F_fit / F)| and max | |F_fit| / |F| - 1 |.
    """
    f = fit.params.check_frequencies_hz()
    ratio = fit.response(f) / target_response(fit.params, f)
    return (float(np.max(np.abs(np.degrees(np.angle(ratio))))),
            float(np.max(np.abs(np.abs(ratio) - 1.0))))


def _fit_order(params: EddyParams, order: int, chosen_by_bounds: bool) -> EddyFit:
    """Vector fit with `order` poles (see :func:`fit_eddy`); RuntimeError if a pole is unstable."""
    f = params.sample_frequencies_hz()
    target = target_response(params, f)
    s = 2j * np.pi * f
    weight = 1.0 / np.abs(target)
    poles = vector_fit(np.append(0.0, s), np.append(1.0, target), order,
                       weight=np.append(1.0, weight)).poles
    rat = fit_residues(s, target, poles, weight=weight, fit_d=True, dc_gain=1.0)
    a, b, c, d = rat.state_space()
    d = np.array([[1.0 + (c @ np.linalg.solve(a, b))[0, 0]]])
    eig = np.linalg.eigvals(a)
    if not np.all(eig.real < 0):
        raise RuntimeError(f"fit_eddy: fitted poles of order {order} are not all stable: {eig}")
    fitted = _freqresp(a, b, c, d, f)
    err = float(np.max(np.abs(fitted - target) / np.abs(target)))
    fit = EddyFit(kind=params.kind, order=int(a.shape[0]), A=a, B=b, C=c, D=d,
                  poles=rat.poles.copy(), f_hz=f, target=target, fitted=fitted,
                  max_rel_error=err, max_phase_error_deg=math.nan, max_magnitude_error=math.nan,
                  chosen_by_bounds=chosen_by_bounds, params=params)
    ph, mag = fit_errors(fit)
    return dataclasses.replace(fit, max_phase_error_deg=ph, max_magnitude_error=mag)


def fit_eddy(params: EddyParams) -> EddyFit:
    """Vector-fit the eddy model to a stable rational block with exactly unit DC gain (Eq. (6)).

    The target is sampled at `fit_n_samples` log-spaced frequencies over the band and fitted with
    `fit_order` poles by relaxed vector fitting, weighted by 1/|target| (relative error). Unit DC
    gain: the point F(0) = 1 is appended to the samples while the poles are identified, the
    residues and d are then found by least squares under the equality constraint
    d - sum r/p = 1 (solved in the constraint's null space), and finally D is reset to
    1 + C A^-1 B of the real realisation, which removes the last rounding (a change of order
    1e-16), so -C A^-1 B + D == 1 to machine precision.

    If `fit_order` is None, the order is the smallest n in 1..`fit_max_order` whose fit has
    max |arg(F_fit/F)| <= `fit_max_phase_error_deg` and max | |F_fit|/|F| - 1 | <=
    `fit_max_magnitude_error` on :data:`N_CHECK` log-spaced frequencies over the band (a fit with an
    unstable pole counts as failing).

    Parameters
    ----------
    params : EddyParams

    Returns
    -------
    EddyFit

    Raises
    ------
    ValueError
        If the order is chosen by the bounds and no order up to `fit_max_order` meets both; the
        message names the bounds and the best errors reached.
    """
    if not isinstance(params, EddyParams):
        raise TypeError(f"fit_eddy: params must be EddyParams, got {type(params).__name__}")
    if params.kind == "none":
        f = params.sample_frequencies_hz()
        target = target_response(params, f)
        return EddyFit(kind="none", order=0, A=np.zeros((0, 0)), B=np.zeros((0, 1)),
                       C=np.zeros((1, 0)), D=np.ones((1, 1)), poles=np.zeros(0, dtype=complex),
                       f_hz=f, target=target, fitted=np.ones_like(target), max_rel_error=0.0,
                       max_phase_error_deg=0.0, max_magnitude_error=0.0,
                       chosen_by_bounds=params.fit_order is None, params=params)
    if params.fit_order is not None:
        return _fit_order(params, params.fit_order, chosen_by_bounds=False)

    best_ph = best_mag = (math.inf, 0)
    for n in range(1, params.fit_max_order + 1):
        try:
            fit = _fit_order(params, n, chosen_by_bounds=True)
        except RuntimeError:
            continue
        if fit.meets_bounds:
            return fit
        best_ph = min(best_ph, (fit.max_phase_error_deg, n))
        best_mag = min(best_mag, (fit.max_magnitude_error, n))
    raise ValueError(
        f"fit_eddy ({params.kind}, datum |F| = {params.datum_magnitude:g} at "
        f"{params.datum_phase_deg:g} deg, {params.datum_frequency_hz:g} Hz): no order in "
        f"1..{params.fit_max_order} meets max_phase_error_deg = {params.fit_max_phase_error_deg:g} "
        f"and max_magnitude_error = {params.fit_max_magnitude_error:g} on {N_CHECK} frequencies over "
        f"{params.fit_f_min_hz:g}..{params.fit_f_max_hz:g} Hz; best reached: phase "
        f"{best_ph[0]:.3g} deg (order {best_ph[1]}), magnitude {best_mag[0]:.3g} (order {best_mag[1]}); "
        "raise the bounds or max_order"
    )
