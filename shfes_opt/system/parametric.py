"""One closed loop for a whole uncertainty box: the point ``x`` of the box is a symbolic input (issue 17, item 4).

:func:`build_parametric_loop` builds the plant of :func:`shfes_opt.system.plant.build_plant` once, with every varied
key of an :class:`~shfes_opt.inputs.uncertainty.Uncertainty` an expression of ``x`` (its factors and offsets), and
closes it with :func:`~shfes_opt.system.closedloop.build_closed_loop`; the loop's tuning vector is then
``[controller.pack(); x]``. A worst-case search gets exact CasADi derivatives of the loop's matrices with respect
to ``x`` (:class:`~shfes_opt.tuning.derivatives.LoopDerivatives` of ``ParametricLoop.cl``), and a Monte Carlo draw
costs a linearisation (:meth:`ParametricLoop.at`), not a housing FEM, a reduction and a vector fit.

How each key enters
-------------------
Exact (the loop equals the rebuilt plant's to round-off): bearing K_p and K_i (Eq. 5, linear), coil L and R
(Eq. 16-18), the sensor chain's latency and speed estimate (the controller's dead time and notch speed,
:func:`~shfes_opt.system.closedloop.build_closed_loop`), sensor sensitivity (Eq. 19, and the controller's T_u2v
of Eq. 21, which
:func:`~shfes_opt.system.closedloop.build_closed_loop` takes from the drawn model's gains, so it follows the draw;
the loop's poles therefore do not depend on this key), the rotor's It (Eq. 14), and the housing damping
(zeta_1, zeta_2, floor: Eq. 9's Rayleigh ratio, floored) while the housing's stiffness and mass keys are nominal:
the modal damping of the reduced coordinates is ``2 zeta(w_i) w_i = max(a + b w_i^2, 2 zeta_floor w_i)`` with
(a, b) linear in the two ratios, a closed form of the keys at the fixed modal frequencies.

Approximate, with the errors measured on tuning/uncertainty.toml's box (numbers below):

* Housing stiffness factors and added mass. The FE matrices are affine in them (checked at build to 1e-12:
  ``K = K_0 + f_I K_I + f_S K_S``, ``M = M_0 + m_add M_u``; the factors scale bending and torsion only). The
  coordinates are those of the nominal reduction (``housing_modes.reduce``: the modes below the cutoff and the
  static correction, M-orthonormal, ``Psi_0``), carried along the stiffness keys by a first-order Ritz basis
  ``V(x) = Psi_0 + sum_k d_k Z_k``: ``Z_k`` is the derivative of the M-orthogonal projector onto the reduced
  subspace (modes below the cutoff and ``K^-1 T^T``) applied to ``Psi_0``, less its part in ``span Psi_0``
  (central differences of the projector, step 1e-4 of the key; symmetrised under the frame's quarter turn), so
  the basis follows the subspace to first order and is ``Psi_0`` at the nominal point. Then
  ``K_r(x) = V^T K(x) V`` (a cubic polynomial of the two factors, exact), while the mass is projected on the fixed
  basis, ``M_r(x) = I + d_m Psi_0^T M_u Psi_0``, whose inverse is closed form (the added mass is lumped on 8
  nodes: rank 24, eigen-decomposed once). Measured over the 8 corners of the three keys against
  ``reduce(build_housing(...))`` of the rebuilt plant: the housing modes below 1 kHz agree to 5.6e-4 (0.056 %;
  the fixed nominal basis alone: 0.63 %, the same first-order basis with the exact ``V^T M V``: 0.025 %);
  between 1 kHz and the 2 kHz cutoff the error grows to a few % for the modes that cross the cutoff (the rebuilt
  plants keep 77 to 86 modes below it, the nominal 81: this loop keeps the nominal's number of coordinates).
  The modal damping follows each coordinate's Rayleigh quotient ``w_i^2 = K_r,ii / M_r,ii`` (the nominal Ritz
  vectors as approximate modes): ``C_r = M_r diag(g_i / M_r,ii) M_r`` with ``g_i = max(a + b w_i^2,
  2 zeta_floor w_i)``; exact at the nominal housing (any damping keys), otherwise second order in the mode
  shapes' change. (Keeping Eq. (9)'s ``a M_r + b K_r`` exact and only the floor's excess approximate is worse:
  above 205 Hz b K_r is large and negative, its off-diagonal part at a draw is first order, and the damping of
  the 500 Hz and 1 kHz coupled poles was off by 2e-3.)
* Eddy datum phase and magnitude (kind "fractional" only). The nominal vector fit's poles stay; the residues
  and d are the fixed-weight (nominal 1/|F|) least squares of :func:`~shfes_opt.numerics.vectfit.fit_residues`
  with unit DC gain, which is affine in the target samples, and the target
  ``F(j w) = 1 / (1 + |z| (w / w_d)^alpha e^(j arg z))``, ``z = e^(-j phi) / m - 1``, ``alpha = 2 arg(z) / pi``
  (:func:`~shfes_opt.components.eddy.calibrate_fractional` in closed form), is a CasADi expression of the datum.
  The rebuilt plant refits the poles (and may choose another order). :meth:`ParametricLoop.at` measures each
  draw's fit against the drawn target on the check grid and refuses (:class:`FitBoundsError`) a draw whose fit
  misses the model's bounds (``EddyFit.meets_bounds``), unless told otherwise. Meeting the bounds is not enough:
  at the tilt datum (phase x0.8, magnitude x1.1), whose fit meets them, the closed-loop poles below 1 kHz differ
  from the refitted plant's by 2.7e-2 of |lambda| (1e-2 in damping) at 0 rpm and by 0.55 (0.13) at 5000 rpm
  (``tests/test_parametric.py::test_eddy_corners_poles``). So the loop proposes plants; verdicts are the rebuilt
  plant's.

Everything else stays numeric. Only the model options flexible housing, fitted eddy, coil amplifier and filtered
sensor are built (the model files' options); another option or a key this module does not know is refused.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg as sla

from shfes_opt.components import housing as hsg
from shfes_opt.components import housing_modes
from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS
from shfes_opt.components.eddy import EddyFit, fit_eddy, fit_errors, target_response
from shfes_opt.components.housing import _modal_damping_matrix, rayleigh_coefficients
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.uncertainty import Uncertainty, file_numbers
from shfes_opt.numerics.vectfit import fit_residues
from shfes_opt.system.closedloop import (
    ClosedLoop,
    build_closed_loop,
)
from shfes_opt.system.plant import INPUT_NAMES, OUTPUT_NAMES, Plant, StateLayout
from shfes_opt.system.symmetry import frame_quarter_turn

#: The keys this module can make symbolic, by the model file's dotted key.
BEARING_KEYS = ("bearing.kp_tilt_n_m_per_rad", "bearing.kp_radial_n_per_m", "bearing.kp_axial_n_per_m",
                "bearing.ki_tilt_n_m_per_a", "bearing.ki_radial_n_per_a", "bearing.ki_axial_n_per_a")
EDDY_KEYS = tuple(f"bearing.eddy.{g}.{q}" for g in GROUPS for q in ("datum_phase_deg", "datum_magnitude"))
COIL_KEYS = tuple(f"amplifier.{g}.{q}" for g in GROUPS for q in ("inductance_h", "resistance_ohm"))
HOUSING_STIFFNESS_KEYS = ("housing.i_beam_stiffness_factor", "housing.solid_stiffness_factor")
HOUSING_KEYS = HOUSING_STIFFNESS_KEYS + ("housing.added_mass_kg", "housing.damping_zeta_1",
                                         "housing.damping_zeta_2", "housing.damping_floor_zeta")
OTHER_KEYS = ("sensor.sensitivity_factor", "rotor.transverse_inertia_kg_m2", "sensor.latency_s",
              "sensor.speed_estimate_factor")
#: The model options a parametric plant is built for.
OPTIONS = {"housing": "flexible", "eddy": "fitted", "amplifier": "coil", "sensor": "filtered"}
#: Relative step of the central differences of the reduced subspace's projector [-]: its truncation error
#: (h^2 times the third derivative) and round-off (1e-16 / h) both stay near 1e-8 of the basis correction.
PROJECTOR_STEP = 1e-4


class FitBoundsError(ValueError):
    """A draw whose fixed-pole eddy fit misses the model's fit bounds (``EddyFit.meets_bounds`` False)."""


def _base_value(model: ModelParams, key: str) -> float:
    """The value of a model key in ``model`` (the key names the dataclass field, as the model file does)."""
    parts = key.split(".")
    if parts[:2] == ["bearing", "eddy"]:
        return float(getattr(model.bearing.eddy(parts[2]), parts[3]))
    node = model
    for part in parts:
        node = getattr(node, part)
    return float(node)


class _Values:
    """Each model key's value as an expression of the box point ``p`` (varied) or a float (not varied)."""

    def __init__(self, model: ModelParams, unc: Uncertainty, p):
        self.model, self.unc, self.p = model, unc, p
        self.index = {k: j for j, k in enumerate(unc.keys)}

    def __call__(self, key: str):
        base = _base_value(self.model, key)
        j = self.index.get(key)
        if j is None:
            return base
        q = self.unc.parameters[j]
        return base * self.p[j] if q.kind == "factor" else base + self.p[j]

    def delta(self, key: str):
        """Value minus its nominal: 0 when not varied."""
        j = self.index.get(key)
        if j is None:
            return 0.0
        q = self.unc.parameters[j]
        return _base_value(self.model, key) * (self.p[j] - 1.0) if q.kind == "factor" else self.p[j]


# --------------------------------------------------------------------------- housing

def _poly_mul(a: dict, b: dict) -> dict:
    """Product of two matrix polynomials {exponent tuple: matrix}."""
    out: dict = {}
    for (ea, ma), (eb, mb) in itertools.product(a.items(), b.items()):
        e = tuple(i + j for i, j in zip(ea, eb))
        out[e] = out.get(e, 0.0) + ma @ mb
    return out


def _monomial(d: list, e: tuple):
    out = 1.0
    for v, k in zip(d, e):
        for _ in range(k):
            out = out * v
    return out


@dataclass(frozen=True)
class _HousingFamily:
    """The reduced housing as a function of its stiffness factors, added mass and damping keys (see the module
    docstring): everything here is numeric, built once from the nominal model."""

    nominal: hsg.HousingModel
    reduced: housing_modes.ReducedHousing
    k_unit: tuple[np.ndarray, np.ndarray]       #: dK/d(factor) of the I-beam and solid members, 144 x 144 [N/m ...]
    m_unit: np.ndarray                          #: dM/d(added mass) [1/kg x kg]
    z: tuple[np.ndarray, np.ndarray]            #: first-order basis corrections per unit factor, 144 x n
    k_poly: dict = field(repr=False)            #: {(i, j): n x n}: K_r = sum d_I^i d_S^j K_ij
    t_poly: dict = field(repr=False)            #: {(i, j): 5 x n}: bearing map T V(x)
    s_poly: dict = field(repr=False)            #: {(i, j): 5 x n}: sensor map S V(x)
    mass_q: np.ndarray = field(repr=False)      #: n x r, eigenvectors of Psi^T M_u Psi with nonzero eigenvalue
    mass_p: np.ndarray = field(repr=False)      #: their eigenvalues [1/kg]
    rayleigh_inv: np.ndarray = field(repr=False)  #: [a, b] = rayleigh_inv @ [zeta_1, zeta_2]

    @property
    def n(self) -> int:
        return self.reduced.n

    @classmethod
    def build(cls, model: ModelParams) -> _HousingFamily:
        p0 = model.housing
        h0 = hsg.build_housing(p0)
        r0 = housing_modes.reduce(h0, model.housing_reduction_cutoff_hz)
        one = lambda **kw: hsg.build_housing(dataclasses.replace(p0, **kw))
        k_i = one(i_beam_stiffness_factor=p0.i_beam_stiffness_factor + 1.0).K - h0.K
        k_s = one(solid_stiffness_factor=p0.solid_stiffness_factor + 1.0).K - h0.K
        m_u = one(added_mass_kg=p0.added_mass_kg + 1.0).M - h0.M
        probe = one(i_beam_stiffness_factor=1.3 * p0.i_beam_stiffness_factor,
                    solid_stiffness_factor=0.7 * p0.solid_stiffness_factor, added_mass_kg=2.0 * p0.added_mass_kg + 1.0)
        k_probe = h0.K + 0.3 * p0.i_beam_stiffness_factor * k_i - 0.3 * p0.solid_stiffness_factor * k_s
        m_probe = h0.M + (p0.added_mass_kg + 1.0) * m_u
        bad = max(np.abs(k_probe - probe.K).max() / np.abs(h0.K).max(), np.abs(m_probe - probe.M).max() / np.abs(h0.M).max())
        if bad > 1e-12:
            raise ValueError(f"parametric housing: K and M are not affine in the stiffness factors and the added mass "
                             f"(relative misfit {bad:.3g}); the Ritz family assumes they are")
        psi = r0.basis
        cut = model.housing_reduction_cutoff_hz
        turn = frame_quarter_turn(h0)
        s_h = psi.T @ h0.M @ turn @ psi

        def projector_image(k: np.ndarray) -> np.ndarray:
            """Pi(K) Psi_0: the M_0-orthogonal projection of Psi_0 on the reduced subspace of (K, M_0)."""
            lam, phi = sla.eigh(k, h0.M)
            f = np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi)
            if np.count_nonzero(f < cut) != r0.n_modes_kept:
                raise ValueError("parametric housing: a housing mode lies within the projector's step of the "
                                 f"{cut:g} Hz cutoff; move the cutoff")
            b = np.hstack([phi[:, f < cut], sla.solve(k, h0.bearing_map.T, assume_a="pos")])
            return b @ np.linalg.solve(b.T @ h0.M @ b, b.T @ (h0.M @ psi))

        z = []
        for k_unit, f0 in ((k_i, p0.i_beam_stiffness_factor), (k_s, p0.solid_stiffness_factor)):
            h = PROJECTOR_STEP * f0
            d = (projector_image(h0.K + h * k_unit) - projector_image(h0.K - h * k_unit)) / (2.0 * h)
            d = d - psi @ (psi.T @ (h0.M @ d))                           # only what leaves span Psi_0 matters
            sym = np.zeros_like(d)
            rk, sk = np.eye(turn.shape[0]), np.eye(s_h.shape[0])
            for _ in range(4):                                           # the quarter turn's average: R Z = Z S_h
                sym += rk @ d @ sk.T
                rk, sk = turn @ rk, s_h @ sk
            z.append(sym / 4.0)
        v_poly = {(0, 0): psi, (1, 0): z[0], (0, 1): z[1]}
        k_poly_full = {(0, 0): h0.K, (1, 0): k_i, (0, 1): k_s}
        vt = {e: m.T for e, m in v_poly.items()}
        k_poly = _poly_mul(_poly_mul(vt, k_poly_full), v_poly)
        k_poly[(0, 0)] = r0.K_r.copy()                                   # the nominal reduction, as built
        k_poly = {e: 0.5 * (m + m.T) for e, m in k_poly.items()}
        t_poly = {e: h0.bearing_map @ m for e, m in v_poly.items()}
        t_poly[(0, 0)] = r0.bearing_map_r
        s_poly = {e: h0.sensor_map @ m for e, m in v_poly.items()}
        s_poly[(0, 0)] = r0.sensor_map_r
        pm = psi.T @ m_u @ psi
        w, q = np.linalg.eigh(0.5 * (pm + pm.T))
        keep = w > 1e-12 * w.max()
        f1, f2 = 2 * np.pi * p0.damping_f1_hz, 2 * np.pi * p0.damping_f2_hz
        ray = np.linalg.inv(np.array([[1.0 / (2 * f1), f1 / 2], [1.0 / (2 * f2), f2 / 2]]))
        return cls(nominal=h0, reduced=r0, k_unit=(k_i, k_s), m_unit=m_u, z=(z[0], z[1]), k_poly=k_poly,
                   t_poly=t_poly, s_poly=s_poly, mass_q=q[:, keep], mass_p=w[keep], rayleigh_inv=ray)

    def matrices(self, vals: _Values):
        """The housing block's matrices at the box point, as expressions: M_r^-1 K_r, M_r^-1 C_r,
        M_r^-1 V^T T^T, T V and S V (Eq. 7 in the family's coordinates)."""
        d = [vals.delta(HOUSING_STIFFNESS_KEYS[0]), vals.delta(HOUSING_STIFFNESS_KEYS[1])]
        dm = vals.delta("housing.added_mass_kg")
        zeta = ca.vertcat(vals("housing.damping_zeta_1"), vals("housing.damping_zeta_2"))
        ab = ca.mtimes(self.rayleigh_inv, zeta)
        a, b = ab[0], ab[1]
        floor = vals("housing.damping_floor_zeta")
        k_r = sum(_monomial(d, e) * ca.DM(m) for e, m in self.k_poly.items())
        g = dm * self.mass_p / (1.0 + dm * self.mass_p)
        solve = lambda y: y - ca.mtimes(self.mass_q, g * ca.mtimes(self.mass_q.T, y))   # M_r^-1 y, closed form
        m_diag = 1.0 + dm * ca.mtimes(self.mass_q ** 2, self.mass_p)
        lam = ca.diag(k_r) / m_diag                                       # Rayleigh quotients of the coordinates
        g_r = ca.fmax(a + b * lam, 2.0 * floor * ca.sqrt(ca.fmax(lam, 0.0)))     # 2 zeta(w) w, Eq. (9) floored
        kk = solve(k_r)
        m_r = ca.DM.eye(self.n) + dm * ca.DM((self.mass_q * self.mass_p) @ self.mass_q.T)
        # C_r = M_r diag(g / m) M_r, so M_r^-1 C_r = diag(g / m) M_r
        cc = ca.repmat(g_r / m_diag, 1, self.n) * m_r
        t = sum(_monomial(d, e) * ca.DM(m) for e, m in self.t_poly.items())
        s = sum(_monomial(d, e) * ca.DM(m) for e, m in self.s_poly.items())
        return kk, cc, solve(t.T), t, s

    # -- the drawn housing's objects (numeric)
    def drawn(self, params: hsg.HousingParams) -> tuple[hsg.HousingModel, housing_modes.ReducedHousing]:
        """The drawn FE model (its exact K and M; damping from its own modes) and the family's reduced housing
        at the draw (basis V(x), M_r, K_r, C_r as the loop uses them)."""
        p0, h0, r0 = self.nominal.params, self.nominal, self.reduced
        d = [params.i_beam_stiffness_factor - p0.i_beam_stiffness_factor,
             params.solid_stiffness_factor - p0.solid_stiffness_factor]
        dm = params.added_mass_kg - p0.added_mass_kg
        k = h0.K + d[0] * self.k_unit[0] + d[1] * self.k_unit[1]
        m = h0.M + dm * self.m_unit
        fe = dataclasses.replace(h0, params=params, K=k, M=m, C=_modal_damping_matrix(params, m, k),
                                 rayleigh=rayleigh_coefficients(params.damping_zeta_1, params.damping_f1_hz,
                                                                params.damping_zeta_2, params.damping_f2_hz))
        n = self.n
        k_r = sum(_monomial(d, e) * mm for e, mm in self.k_poly.items())
        m_r = np.eye(n) + dm * (self.mass_q * self.mass_p) @ self.mass_q.T
        basis = r0.basis + d[0] * self.z[0] + d[1] * self.z[1]
        t = sum(_monomial(d, e) * mm for e, mm in self.t_poly.items())
        s = sum(_monomial(d, e) * mm for e, mm in self.s_poly.items())
        lam = sla.eigh(k_r, m_r, eigvals_only=True)
        a, b = fe.rayleigh
        lq = np.diag(k_r) / np.diag(m_r)
        g = np.maximum(a + b * lq, 2.0 * params.damping_floor_zeta * np.sqrt(np.clip(lq, 0.0, None)))
        c_r = m_r @ np.diag(g / np.diag(m_r)) @ m_r
        red = dataclasses.replace(r0, basis=basis, M_r=m_r, K_r=k_r, C_r=c_r, bearing_map_r=t, sensor_map_r=s,
                                  frequencies_hz=np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi))
        return fe, red


# --------------------------------------------------------------------------- eddy

@dataclass(frozen=True)
class _EddyFamily:
    """One group's fixed-pole eddy fit as an affine function of its target samples (see the module docstring)."""

    nominal: EddyFit
    h0: np.ndarray = field(repr=False)          #: nominal target at the fit's samples
    jac: np.ndarray = field(repr=False)         #: d C / d [Re h; Im h], (order, 2 K)
    a_inv_b: np.ndarray = field(repr=False)     #: A^-1 B, for D = 1 + C A^-1 B (unit DC gain)

    @classmethod
    def build(cls, fit: EddyFit) -> _EddyFamily:
        f = fit.f_hz
        s = 2j * np.pi * f
        weight = 1.0 / np.abs(fit.target)

        def c_of(h: np.ndarray) -> np.ndarray:
            _, _, c, _ = fit_residues(s, h, fit.poles, weight=weight, fit_d=True, dc_gain=1.0).state_space()
            return c[0]

        a, _, _, _ = fit_residues(s, fit.target, fit.poles, weight=weight, fit_d=True, dc_gain=1.0).state_space()
        if not np.allclose(a, fit.A, rtol=0, atol=1e-12 * np.abs(fit.A).max()):
            raise ValueError("parametric eddy: the fit's poles do not give back its realisation")
        zero = c_of(np.zeros_like(fit.target))
        k = f.size
        cols = [c_of(np.eye(k)[i]) - zero for i in range(k)] + [c_of(1j * np.eye(k)[i]) - zero for i in range(k)]
        return cls(nominal=fit, h0=fit.target, jac=np.array(cols).T, a_inv_b=np.linalg.solve(fit.A, fit.B)[:, 0])

    def target(self, vals: _Values, group: str):
        """Re and Im of the fractional target at the samples as expressions of the datum (calibrate_fractional
        in closed form)."""
        p = self.nominal.params
        m = vals(f"bearing.eddy.{group}.datum_magnitude")
        phi = vals(f"bearing.eddy.{group}.datum_phase_deg") * (math.pi / 180.0)
        zr, zi = ca.cos(phi) / m - 1.0, -ca.sin(phi) / m
        theta = ca.atan2(zi, zr)
        alpha = 2.0 * theta / math.pi
        rho = ca.sqrt(zr ** 2 + zi ** 2) * ca.exp(alpha * np.log(self.nominal.f_hz / p.datum_frequency_hz))
        re, im = 1.0 + rho * ca.cos(theta), rho * ca.sin(theta)
        den = re ** 2 + im ** 2
        return re / den, -im / den

    def realisation(self, vals: _Values, group: str):
        """(C, D) as expressions: C = C_0 + J (h - h_0), D = 1 + C A^-1 B."""
        re, im = self.target(vals, group)
        dh = ca.vertcat(re - self.h0.real, im - self.h0.imag)
        c = self.nominal.C[0] + ca.mtimes(self.jac, dh)
        return c, 1.0 + ca.dot(c, self.a_inv_b)

    def drawn(self, params, c: np.ndarray) -> EddyFit:
        """The draw's EddyFit: the nominal poles, the residues ``c`` of the loop, errors against the drawn target."""
        fit = self.nominal
        c = np.asarray(c, float).reshape(1, -1)
        d = np.array([[1.0 + float(c[0] @ self.a_inv_b)]])
        target = target_response(params, fit.f_hz)
        out = dataclasses.replace(fit, C=c, D=d, target=target, params=params, fitted=target * np.nan)
        fitted = out.response(fit.f_hz)
        ph, mag = fit_errors(out)
        return dataclasses.replace(out, fitted=fitted, max_rel_error=float(np.max(np.abs(fitted / target - 1.0))),
                                   max_phase_error_deg=ph, max_magnitude_error=mag)


# --------------------------------------------------------------------------- the loop

SUPPORTED_KEYS = BEARING_KEYS + EDDY_KEYS + COIL_KEYS + HOUSING_KEYS + OTHER_KEYS


def _bearing_vector(vals: _Values, what: str):
    names = {"kp": ("kp_tilt_n_m_per_rad", "kp_radial_n_per_m", "kp_axial_n_per_m"),
             "ki": ("ki_tilt_n_m_per_a", "ki_radial_n_per_a", "ki_axial_n_per_a")}[what]
    per_group = dict(zip(GROUPS, (vals(f"bearing.{n}") for n in names)))
    return ca.vertcat(*[per_group[g] for g in AXIS_GROUPS])


def _wrap(name: str, f: ca.Function, fixed: dict[str, np.ndarray], out_names: list[str]) -> ca.Function:
    """``f`` with the inputs in ``fixed`` held at numbers: an MX function calling ``f`` (no copy of its graph)."""
    ins = [ca.MX.sym(n, f.sparsity_in(n)) for n in f.name_in() if n not in fixed]
    args = dict(zip([n for n in f.name_in() if n not in fixed], ins))
    args.update({k: ca.DM(v) for k, v in fixed.items()})
    res = f.call(args)
    return ca.Function(name, ins, [res[o] for o in out_names], [n for n in f.name_in() if n not in fixed], out_names)


@dataclass(frozen=True)
class ParametricLoop:
    """The closed loop of an uncertainty box's plant with the box's point ``x`` inside its tuning vector.

    Attributes
    ----------
    cl
        A :class:`~shfes_opt.system.closedloop.ClosedLoop` whose ``theta`` is ``[controller.pack(); x]``
        (:meth:`theta`); pass that whole vector to its ``linearize`` (the controller's own is refused).
    model
        The box's base model (the nominal point's).
    uncertainty
        The box.
    """

    cl: ClosedLoop
    model: ModelParams
    uncertainty: Uncertainty
    _housing: _HousingFamily = field(repr=False)
    _eddy: dict = field(repr=False)
    _eddy_c: ca.Function = field(repr=False)
    _raw: ClosedLoop = field(repr=False)            #: the loop of theta = [theta_c; x; h] (h: the housing block)
    _housing_h: ca.Function = field(repr=False)     #: x -> h

    @property
    def n_controller_theta(self) -> int:
        return len(self.cl.controller.parameter_names())

    @property
    def n_x(self) -> int:
        return len(self.uncertainty.keys)

    def theta(self, theta_c: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The loop's tuning vector ``[theta_c; x]`` (``x`` checked against the box)."""
        theta_c = np.asarray(theta_c, float)
        if theta_c.shape != (self.n_controller_theta,):
            raise ValueError(f"parametric loop: controller theta of shape {theta_c.shape}, the controller has "
                             f"{self.n_controller_theta} parameters")
        return np.concatenate([theta_c, self.uncertainty._point(x)])

    def eddy_fits(self, x: np.ndarray, model: ModelParams) -> dict[str, EddyFit]:
        """The fixed-pole eddy fit of each group at ``x`` (``model``: the drawn model, for the drawn datum)."""
        cs = self._eddy_c(self.uncertainty._point(x))
        return {g: fam.drawn(model.bearing.eddy(g), np.asarray(c, float).ravel()) if fam is not None
                else self.cl.plant.eddy_fits[g] for (g, fam), c in zip(self._eddy.items(), cs)}

    def at(self, x: np.ndarray, model: ModelParams | None = None, label: str = "parametric draw",
           strict: bool = True) -> ClosedLoop:
        """The closed loop at the fixed point ``x``, with the controller's own theta.

        Its ``plant.model`` is the drawn model (``uncertainty.apply``, or ``model`` when given: it must be that
        draw), its eddy fits are the draw's fixed-pole fits and its housing the family's at the draw, and its
        functions call the parametric loop's with ``x`` held: no FEM, reduction or vector fit is made here.

        Raises
        ------
        FitBoundsError
            With ``strict``, when a group's fixed-pole eddy fit misses the model's fit bounds at ``x``.
        """
        point = self.uncertainty._point(x)
        drawn = self.uncertainty.apply(self.uncertainty.model_path(), point, label) if model is None else model
        fits = self.eddy_fits(point, drawn)
        if strict:
            bad = [f"{g}: phase {f.max_phase_error_deg:.3g} deg (bound {f.params.fit_max_phase_error_deg:g}), "
                   f"magnitude {f.max_magnitude_error:.3g} (bound {f.params.fit_max_magnitude_error:g})"
                   for g, f in fits.items() if f.meets_bounds is False]
            if bad:
                raise FitBoundsError(f"parametric loop at {self.uncertainty.describe(point)}: the fixed-pole eddy "
                                     f"fit misses the model's bounds: {'; '.join(bad)}; rebuild this draw's plant")
        fe, red = self._housing.drawn(drawn.housing)
        fixed = np.concatenate([point, np.asarray(self._housing_h(point), float).ravel()])
        raw_plant = self._raw.plant
        pf = _wrap("plant", raw_plant.function, {"p": fixed}, list(OUTPUT_NAMES))
        plf = _wrap("plant_linear", raw_plant.linear_function, {"p": fixed}, raw_plant.linear_function.name_out())
        plant = Plant(model=drawn, layout=raw_plant.layout, function=pf, linear_function=plf,
                      eddy_fits=fits, housing_model=fe, housing_reduced=red)
        n_c = self.n_controller_theta
        theta_c = ca.MX.sym("theta", n_c)
        full = ca.vertcat(theta_c, ca.DM(fixed))
        function = _compose("closed_loop", self._raw.function, {"theta": full}, {"theta": theta_c})
        linear = _compose("closed_loop_linear", self._raw.linear_function, {"theta": full}, {"theta": theta_c})
        cl = ClosedLoop(plant=plant, controller=self.cl.controller, function=function, linear_function=linear,
                        n_plant=self.cl.n_plant, n_controller=self.cl.n_controller)
        # The quarter turn in these coordinates is the nominal loop's at every x (V(x) turns as Psi_0 does), and
        # A alone is a slice of the held linear function: share both instead of re-deriving them per draw.
        _, rows, cols = self.cl._a_function
        omega = ca.MX.sym("omega")
        object.__setattr__(cl, "symmetry", self.cl.symmetry)
        object.__setattr__(cl, "_a_function", (ca.Function("closed_loop_A", [omega, theta_c],
                                                           [linear(omega, theta_c)[0]]), rows, cols))
        return cl


def build_parametric_loop(model: ModelParams, uncertainty: Uncertainty, controller: Controller) -> ParametricLoop:
    """Build the plant once with the box's point as a symbolic input and close it with ``controller``.

    Parameters
    ----------
    model
        The box's base model, as loaded (``load_model(uncertainty.model_path())``); its values are the nominal point.
    uncertainty
        The box: every key must be one of :data:`SUPPORTED_KEYS`.
    controller
        The controller structure (its theta stays symbolic, first in the loop's tuning vector).

    Raises
    ------
    ValueError
        A key this module does not make symbolic, a model option other than :data:`OPTIONS`, an eddy datum of a
        kind other than "fractional", or a file value of a key that differs from the model's (units).
    """
    unknown = [k for k in uncertainty.keys if k not in SUPPORTED_KEYS]
    if unknown:
        raise ValueError(f"parametric loop: {uncertainty.path} varies {unknown}, which this module does not make "
                         f"symbolic (it knows {list(SUPPORTED_KEYS)})")
    opts = {k: getattr(model.options, k) for k in OPTIONS}
    if opts != OPTIONS:
        raise ValueError(f"parametric loop: model {model.path} has options {opts}; only {OPTIONS} are built")
    file_values = file_numbers(model)
    for k in uncertainty.keys:
        if not math.isclose(file_values[k], _base_value(model, k), rel_tol=1e-15):
            raise ValueError(f"parametric loop: {k} is {file_values[k]!r} in {model.path} but "
                             f"{_base_value(model, k)!r} in the loaded model (units?)")
    n_x = len(uncertainty.keys)
    p = ca.SX.sym("p", n_x)
    vals = _Values(model, uncertainty, p)

    fits = {g: fit_eddy(model.bearing.eddy(g)) for g in GROUPS}
    eddy = {}
    for g in GROUPS:
        varied = [k for k in uncertainty.keys if k.startswith(f"bearing.eddy.{g}.")]
        if varied and fits[g].kind != "fractional":
            raise ValueError(f"parametric loop: {varied} vary an eddy model of kind {fits[g].kind!r}; only the "
                             "fractional datum has a closed form")
        eddy[g] = _EddyFamily.build(fits[g]) if varied else None
    housing = _HousingFamily.build(model)
    n_h = housing.n

    sizes = [fits[g].order for g in AXIS_GROUPS]
    n_e = sum(sizes)
    layout = StateLayout((("rotor_q", 5), ("rotor_v", 5), ("housing_q", n_h), ("housing_v", n_h),
                          ("eddy", n_e), ("coil_current", 5), ("sensor", 5)))
    x = ca.SX.sym("x", layout.n)
    v_cmd, runout, f_imb = ca.SX.sym("v_cmd", 5), ca.SX.sym("runout", 5), ca.SX.sym("f_imbalance", 5)
    omega, d_eddy = ca.SX.sym("omega"), ca.SX.sym("d_eddy", 5)
    q_f, v_f = x[layout["rotor_q"]], x[layout["rotor_v"]]
    q_h, v_h = x[layout["housing_q"]], x[layout["housing_v"]]
    x_eddy, i_coil, u_s = x[layout["eddy"]], x[layout["coil_current"]], x[layout["sensor"]]

    # Eq. (16)-(18) with L and R of the box
    channels = model.amplifier.channels()
    col = lambda name: np.array([getattr(c, name) for c in channels])
    per_group = lambda q: ca.vertcat(*[vals(f"amplifier.{g}.{q}") for g in AXIS_GROUPS])
    demand = ca.fmin(ca.fmax(col("command_gain_a_per_v") * v_cmd, -col("current_limit_a")), col("current_limit_a"))
    v_amp = ca.fmin(ca.fmax(col("gain_v_per_a") * (demand - i_coil), -col("voltage_limit_v")), col("voltage_limit_v"))
    di_dt = (v_amp - per_group("resistance_ohm") * i_coil) / per_group("inductance_h")

    # Eq. (5)-(6): the eddy blocks, their C and D from the box's datum where varied
    e_a = np.zeros((n_e, n_e))
    e_b = np.zeros((n_e, 5))
    rows_c, d_diag = [], []
    k = 0
    for axis, g in enumerate(AXIS_GROUPS):
        fit, m = fits[g], fits[g].order
        e_a[k:k + m, k:k + m] = fit.A
        e_b[k:k + m, axis] = fit.B[:, 0]
        c, d = eddy[g].realisation(vals, g) if eddy[g] is not None else (ca.DM(fit.C[0]), fit.D[0, 0])
        rows_c.append(ca.horzcat(ca.DM.zeros(1, k), ca.reshape(c, 1, m), ca.DM.zeros(1, n_e - k - m)))
        d_diag.append(d)
        k += m
    x_eddy_dot = ca.mtimes(e_a, x_eddy) + ca.mtimes(e_b, i_coil)
    i_eff = ca.mtimes(ca.vertcat(*rows_c), x_eddy) + ca.vertcat(*d_diag) * i_coil + d_eddy

    # The housing block's matrices enter as inputs of their own (h): the loop's Jacobians in the states then see
    # symbols, not the polynomials of the box point, which are composed in afterwards (housing_h).
    kk, cc, ff, t_e, s_e = housing.matrices(vals)
    housing_h = ca.Function("housing_matrices", [p], [ca.vertcat(*[ca.vec(m) for m in (kk, cc, ff, t_e, s_e)])])
    n_hs = housing_h.size1_out(0)
    h_sym = ca.SX.sym("h", n_hs)
    cuts = np.cumsum([0] + [m.numel() for m in (kk, cc, ff, t_e, s_e)])
    kk, cc, ff, t_map, s_map = [ca.reshape(h_sym[int(a):int(b)], m.shape) for a, b, m in
                                zip(cuts[:-1], cuts[1:], (kk, cc, ff, t_e, s_e))]
    q_bearing = ca.mtimes(t_map, q_h)
    f_em = _bearing_vector(vals, "kp") * (q_bearing - q_f) + _bearing_vector(vals, "ki") * i_eff
    rotor = model.rotor
    it = vals("rotor.transverse_inertia_kg_m2")
    minv = ca.vertcat(1.0 / it, 1.0 / it, 1.0 / rotor.mass_kg, 1.0 / rotor.mass_kg, 1.0 / rotor.mass_kg)
    a_f = minv * (f_em + f_imb - omega * ca.mtimes(rotor.gyroscopic_unit(), v_f))
    a_h = -ca.mtimes(cc, v_h) - ca.mtimes(kk, q_h) - ca.mtimes(ff, f_em)                # Eq. (7)

    calibrated = ca.DM(model.sensor.calibrated_gains())                 # what the controller's T_u2v divides by
    measured = vals("sensor.sensitivity_factor") * calibrated * (ca.mtimes(s_map, q_h) - q_f + runout)
    u_dot = (measured - u_s) / model.sensor.time_constant_s

    xdot = ca.vertcat(v_f, a_f, v_h, a_h, x_eddy_dot, di_dt, u_dot)
    p_raw = ca.vertcat(p, h_sym)
    # the sensor chain's latency and speed estimate reach the controller (build_closed_loop) as outputs
    latency, estimate = ca.SX(vals("sensor.latency_s")), ca.SX(vals("sensor.speed_estimate_factor"))
    raw_function = ca.Function("parametric_plant_raw", [x, v_cmd, runout, f_imb, omega, d_eddy, p_raw],
                               [xdot, u_s, v_amp, i_coil, q_f, q_bearing, f_em, calibrated, latency, estimate],
                               [*INPUT_NAMES, "p"], [*OUTPUT_NAMES, "sensor_calibration", "sensor_latency",
                                                     "speed_estimate"])
    signals = ca.vertcat(x, v_cmd, runout, f_imb, d_eddy)
    jac = lambda out, wrt: ca.substitute(ca.jacobian(out, wrt), signals, ca.DM.zeros(signals.numel()))
    raw_linear = ca.Function(
        "parametric_plant_linear", [omega, p_raw],
        [jac(xdot, x), jac(xdot, v_cmd), jac(xdot, runout), jac(xdot, f_imb),
         jac(u_s, x), jac(u_s, runout), jac(v_amp, x), jac(v_amp, v_cmd), jac(i_coil, x), jac(i_coil, v_cmd)],
        ["omega", "p"], ["A", "B_v", "B_r", "B_f", "C_u", "D_ur", "C_V", "D_Vv", "C_i", "D_iv"])
    raw_plant = Plant(model=model, layout=layout, function=raw_function, linear_function=raw_linear,
                      eddy_fits=fits, housing_model=housing.nominal, housing_reduced=housing.reduced)
    raw = build_closed_loop(raw_plant, controller)
    n_c = len(controller.parameter_names())

    # The loop of theta = [theta_c; x]: the raw loop with h = housing_h(x) composed in (MX calls, no graph copy).
    th = ca.MX.sym("theta", n_c + n_x)
    th_raw = ca.vertcat(th, housing_h(th[n_c:]))
    function = _compose("closed_loop", raw.function, {"theta": th_raw}, {"theta": th})
    linear = _compose("closed_loop_linear", raw.linear_function, {"theta": th_raw}, {"theta": th})
    px = ca.MX.sym("p", n_x)
    plant_function = _compose("parametric_plant", raw_function, {"p": ca.vertcat(px, housing_h(px))}, {"p": px})
    plant_linear = _compose("parametric_plant_linear", raw_linear, {"p": ca.vertcat(px, housing_h(px))}, {"p": px})
    plant = dataclasses.replace(raw_plant, function=plant_function, linear_function=plant_linear)
    cl = ClosedLoop(plant=plant, controller=controller, function=function, linear_function=linear,
                    n_plant=raw.n_plant, n_controller=raw.n_controller)
    omega_mx = ca.MX.sym("omega")
    a_f = ca.Function("closed_loop_A", [omega_mx, th], [linear(omega_mx, th)[0]])
    rows, cols = a_f.sparsity_out(0).get_triplet()
    object.__setattr__(cl, "_a_function", (a_f, np.asarray(rows, int), np.asarray(cols, int)))
    eddy_c = ca.Function("eddy_residues", [p], [eddy[g].realisation(vals, g)[0] if eddy[g] is not None
                                                 else ca.DM.zeros(1) for g in GROUPS])
    return ParametricLoop(cl=cl, model=model, uncertainty=uncertainty, _housing=housing, _eddy=eddy,
                          _eddy_c=eddy_c, _raw=raw, _housing_h=housing_h)


def _compose(name: str, f: ca.Function, given: dict, new_inputs: dict) -> ca.Function:
    """``f`` with some inputs replaced by expressions (``given``) of new MX inputs (``new_inputs``, same names)."""
    ins, args = [], []
    for n in f.name_in():
        if n in given:
            ins.append(new_inputs[n])
            args.append(given[n])
        else:
            v = ca.MX.sym(n, f.sparsity_in(n))
            ins.append(v)
            args.append(v)
    return ca.Function(name, ins, f(*args), list(f.name_in()), list(f.name_out()))

