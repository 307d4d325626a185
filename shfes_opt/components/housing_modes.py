"""The housing's modes: natural frequencies, Table 4's axial and moment modes, static compliance and sag, the
modal reduction with static correction, and the calibration to Table 4 and Sec. 5.1.

The model itself (parameters, geometry, assembly, damping and maps) is :mod:`shfes_opt.components.housing`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
import scipy.optimize as sopt

from shfes_opt.components.housing import (
    HousingModel,
    HousingParams,
    build_housing,
    modal_damping_ratios,
)
from shfes_opt.components.validation import require

__all__ = [
    "HousingTargets", "ReducedHousing", "CalibrationError", "natural_frequencies", "bearing_motion",
    "classify_modes", "bearing_compliance", "static_sag", "reduce", "calibrate",
]


@dataclass(frozen=True)
class HousingTargets:
    """What :func:`calibrate` fits the housing to: the paper's only numbers on it (model file
    ``[housing.calibration]``).

    Parameters
    ----------
    axial_mode_hz, moment_mode_hz : float
        The stator's first axial and moment (tilt) modes [Hz] (Table 4, beam FEM), as :func:`classify_modes`
        identifies them.
    sag_m : float
        Static sag of the bearing under the flywheel's weight [m] (Sec. 5.1).
    """

    axial_mode_hz: float
    moment_mode_hz: float
    sag_m: float

    def __post_init__(self) -> None:
        require("HousingTargets", self, ("axial_mode_hz", "moment_mode_hz", "sag_m"))


@dataclass(frozen=True)
class ReducedHousing:
    """Housing reduced by modal truncation with static correction, in orthonormal Ritz coordinates.

    Attributes
    ----------
    basis : numpy.ndarray
        Psi, 144 x n; physical DOF u = Psi eta.
    M_r, K_r, C_r : numpy.ndarray
        n x n reduced mass (identity), stiffness (diagonal, omega^2 [1/s^2]) and modal damping
        ``diag(2 zeta_i w_i)`` with the floored Rayleigh ratios of :func:`modal_damping_ratios` [1/s].
    bearing_map_r, sensor_map_r : numpy.ndarray
        5 x n maps T Psi and S Psi.
    frequencies_hz : numpy.ndarray
        sqrt(diag K_r) / (2 pi) [Hz], increasing.
    n : int
        Number of reduced coordinates.
    n_modes_kept : int
        How many of them are (to round-off) full-model modes below the cutoff; the remaining
        ``n - n_modes_kept`` come from the static correction.
    cutoff_hz : float
        The truncation frequency [Hz].
    """

    basis: np.ndarray
    M_r: np.ndarray
    K_r: np.ndarray
    C_r: np.ndarray
    bearing_map_r: np.ndarray
    sensor_map_r: np.ndarray
    frequencies_hz: np.ndarray
    n: int
    n_modes_kept: int
    cutoff_hz: float


# --------------------------------------------------------------------------- analysis

def natural_frequencies(model: HousingModel, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies and mass-normalised mode shapes.

    Parameters
    ----------
    model : HousingModel
        The assembled model.
    n : int, optional
        Number of lowest modes to return (all 144 by default).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Frequencies [Hz], increasing, and modes (144 x n) with ``Phi^T M Phi = I``.
    """
    if n is not None and not (1 <= n <= model.n_dof):
        raise ValueError(f"n must be in 1..{model.n_dof}, got {n!r}")
    subset = None if n is None else (0, n - 1)
    lam, phi = sla.eigh(model.K, model.M, subset_by_index=subset)
    return np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi), phi


def bearing_motion(model: HousingModel, modes: np.ndarray) -> np.ndarray:
    """Bearing motion T phi of each mode, rotations scaled by the bearing radius.

    Returns a 5 x n array [r theta_x, r theta_y, x, y, z] [m per unit modal coordinate], so
    rotations and translations are compared as the displacements they cause at the bearing rim.
    """
    q = model.bearing_map @ modes
    q[:2] *= model.params.bearing_radius_m
    return q


def classify_modes(model: HousingModel, dominance: float = 0.5, significance: float = 0.25) -> dict:
    """Find the axial and moment (tilt) modes of the housing, as Table 4 reports them.

    Criterion: for each mass-normalised mode phi with circular frequency w take the bearing motion
    ``u = [r theta_x, r theta_y, x, y, z] = T phi`` (r the bearing radius, so a rotation counts as
    the displacement it causes at the bearing rim) and the mode's share of the static bearing
    compliance C = T K^-1 T^T in each direction, ``c_k = (T phi)_k^2 / (w^2 C_kk)`` (the shares of
    all modes add up to 1 in each direction). A mode is

    * *axial* if ``u_z^2 >= dominance |u|^2`` and ``c_z >= significance``;
    * *moment* if ``u_thx^2 + u_thy^2 >= dominance |u|^2`` and ``c_thx + c_thy >= significance``
      (for an x/y degenerate pair this sum is the pair's share of either tilt compliance).

    The lowest mode of each kind is returned. The significance test keeps out local modes of the
    hangers and ring that move the bearing a little but almost purely in tilt or z.

    Parameters
    ----------
    model : HousingModel
        The assembled model.
    dominance : float
        Required fraction of |u|^2 [-].
    significance : float
        Required share of the static compliance [-].

    Returns
    -------
    dict
        ``"axial_hz"``, ``"moment_hz"`` [Hz] (NaN if none qualifies), ``"axial_index"``,
        ``"moment_index"`` (0-based mode numbers, -1 if none) and ``"all"`` (all natural frequencies,
        increasing, as a list [Hz]).
    """
    f, phi = natural_frequencies(model)
    u = bearing_motion(model, phi)
    un2 = np.sum(u**2, axis=0)
    q = model.bearing_map @ phi
    share = q**2 / ((2.0 * np.pi * f) ** 2 * np.diag(bearing_compliance(model))[:, None])
    axial = (u[4] ** 2 >= dominance * un2) & (share[4] >= significance)
    moment = (u[0] ** 2 + u[1] ** 2 >= dominance * un2) & (share[0] + share[1] >= significance)
    ia = int(np.argmax(axial)) if axial.any() else -1
    im = int(np.argmax(moment)) if moment.any() else -1
    return {
        "axial_hz": float(f[ia]) if ia >= 0 else float("nan"),
        "moment_hz": float(f[im]) if im >= 0 else float("nan"),
        "axial_index": ia,
        "moment_index": im,
        "all": [float(v) for v in f],
    }


def bearing_compliance(model: HousingModel) -> np.ndarray:
    """Static compliance of the bearing, ``T K^-1 T^T`` (5 x 5) [m/N, rad/(N m), ...]."""
    return model.bearing_map @ sla.solve(model.K, model.bearing_map.T, assume_a="pos")


def static_sag(model: HousingModel, load_n: float) -> float:
    """Downward static bearing displacement under a downward force `load_n` [N] applied as T^T F.

    Returns
    -------
    float
        Sag [m], positive downwards (Sec. 5.1: 0.13 mm under the flywheel weight).
    """
    force = np.array([0.0, 0.0, 0.0, 0.0, -float(load_n)])
    q = model.bearing_map @ sla.solve(model.K, model.bearing_map.T @ force, assume_a="pos")
    return float(-q[4])


def reduce(model: HousingModel, cutoff_hz: float) -> ReducedHousing:
    """Modal truncation with static correction for the five bearing load directions.

    The Ritz basis is the mass-normalised modes below `cutoff_hz` plus the residual attachment
    vectors ``K^-1 T^T`` with their components along the kept modes removed (M-orthogonal
    projection). The small eigenproblem on that basis is then solved so that ``M_r = I`` and
    ``K_r`` is diagonal. Because ``K^-1 T^T`` lies in the basis, the reduced model reproduces the
    static bearing compliance ``T K^-1 T^T`` exactly.

    Parameters
    ----------
    model : HousingModel
        Full model.
    cutoff_hz : float
        Keep the modes below this frequency [Hz].

    Returns
    -------
    ReducedHousing
    """
    require("reduce", {"cutoff_hz": cutoff_hz}, ("cutoff_hz",))
    f, phi = natural_frequencies(model)
    kept = phi[:, f < cutoff_hz]
    resid = sla.solve(model.K, model.bearing_map.T, assume_a="pos")
    resid = resid - kept @ (kept.T @ (model.M @ resid))
    # M-orthonormalise the residual vectors, dropping any that the kept modes already span.
    gram = resid.T @ model.M @ resid
    gram = 0.5 * (gram + gram.T)
    gval, gvec = np.linalg.eigh(gram)
    ok = gval > 1e-12 * max(float(gval.max()), np.finfo(float).tiny)
    resid = resid @ (gvec[:, ok] / np.sqrt(gval[ok]))
    resid = resid - kept @ (kept.T @ (model.M @ resid))
    basis = np.hstack([kept, resid])
    mb = basis.T @ model.M @ basis
    kb = basis.T @ model.K @ basis
    lam, q = sla.eigh(0.5 * (kb + kb.T), 0.5 * (mb + mb.T))
    psi = basis @ q
    n = psi.shape[1]
    k_r = np.diag(lam)
    # Each reduced coordinate is a full-model mode (or, for the static-correction vectors, a mode-like Ritz
    # vector above the cutoff): it gets the floored Rayleigh ratio of its own frequency.
    w_r = np.sqrt(np.clip(lam, 0.0, None))
    c_r = np.diag(2.0 * modal_damping_ratios(model.params, w_r / (2.0 * np.pi)) * w_r)
    return ReducedHousing(basis=psi, M_r=np.eye(n), K_r=k_r, C_r=c_r,
                          bearing_map_r=model.bearing_map @ psi, sensor_map_r=model.sensor_map @ psi,
                          frequencies_hz=np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi), n=n,
                          n_modes_kept=kept.shape[1], cutoff_hz=float(cutoff_hz))


# --------------------------------------------------------------------------- calibration

class CalibrationError(RuntimeError):
    """The calibration did not reach its targets."""


_MASS_REF_KG = 100.0  # scale of the added-mass knob: x[2] = ln(added_mass_kg / 100 kg)


def _with_knobs(p: HousingParams, x: np.ndarray) -> HousingParams:
    return replace(p, i_beam_stiffness_factor=math.exp(x[0]), solid_stiffness_factor=math.exp(x[1]),
                   added_mass_kg=_MASS_REF_KG * math.exp(x[2]))


def calibrate(p: HousingParams, targets: HousingTargets, load_n: float, rtol: float = 5e-3) -> HousingParams:
    """Fit the housing to Table 4's axial and moment modes and Sec. 5.1's sag.

    Three knobs for three targets: ``i_beam_stiffness_factor`` (mostly sets the sag),
    ``added_mass_kg`` (with it, the axial mode) and ``solid_stiffness_factor`` (the stiffness of the
    thin-walled cylinder, which sets the moment mode relative to the axial one). Geometry, sections,
    material and bearing mass stay as given. ``scipy.optimize.least_squares`` (Levenberg-Marquardt)
    works on the logarithms of the knobs, which keeps them positive, and of the ratios to target.
    The modes are identified by :func:`classify_modes`. From the model file's sections with factors 1 it
    takes a few seconds.

    Parameters
    ----------
    p : HousingParams
        Starting parameters; its knob values are the initial guess (added mass at least 50 kg).
    targets : HousingTargets
        The modes and the sag to meet (Table 4, Sec. 5.1; the model file's ``[housing.calibration]``).
    load_n : float
        Downward load producing the sag [N] (the flywheel's weight, :attr:`RotorParams.weight_n`).
    rtol : float
        Largest accepted relative error on any target [-].

    Returns
    -------
    HousingParams
        `p` with the three knobs replaced by their fitted values.

    Raises
    ------
    CalibrationError
        If a target is missed by more than `rtol`; the message gives each error and the knobs.
    """
    for name, v in (("load_n", load_n), ("rtol", rtol)):
        require("calibrate", {name: v}, (name,))
    target = np.array([targets.axial_mode_hz, targets.moment_mode_hz, targets.sag_m])

    def metrics(x: np.ndarray) -> np.ndarray:
        model = build_housing(_with_knobs(p, x))
        c = classify_modes(model)
        return np.array([c["axial_hz"], c["moment_hz"], static_sag(model, load_n)])

    def residual(x: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.log(metrics(x) / target)
        return np.where(np.isfinite(r), r, 10.0)   # a mode not found counts as far off

    x0 = np.array([math.log(p.i_beam_stiffness_factor), math.log(p.solid_stiffness_factor),
                   math.log(max(p.added_mass_kg, 0.5 * _MASS_REF_KG) / _MASS_REF_KG)])
    with warnings.catch_warnings():
        # Trial steps may visit nearly singular structures; their residuals are simply poor.
        warnings.simplefilter("ignore", sla.LinAlgWarning)
        sol = sopt.least_squares(residual, x0, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    err = metrics(sol.x) / target - 1.0
    if not np.all(np.abs(err) <= rtol):
        raise CalibrationError(
            "housing calibration missed its targets: "
            f"axial {err[0]:+.2%}, moment {err[1]:+.2%}, sag {err[2]:+.2%} (limit {rtol:.2%}); "
            f"knobs: I-beam factor {math.exp(sol.x[0]):.4g}, solid factor {math.exp(sol.x[1]):.4g}, "
            f"added mass {_MASS_REF_KG * math.exp(sol.x[2]):.4g} kg")
    return _with_knobs(p, sol.x)
