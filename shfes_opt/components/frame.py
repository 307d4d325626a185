"""Three-dimensional Euler-Bernoulli frame (beam) element.

Two nodes, six degrees of freedom per node. The local degree-of-freedom order is

    [u_i, v_i, w_i, theta_x_i, theta_y_i, theta_z_i, u_j, v_j, w_j, theta_x_j, theta_y_j, theta_z_j]

with local x along the element from node i to node j, u axial, v and w the transverse
displacements along local y and z, theta_x the twist, and theta_y, theta_z the bending
rotations (right-hand rule, so theta_z = +dv/dx and theta_y = -dw/dx).

Section properties (see :class:`BeamSection`):

* ``iz_m4`` resists bending in the local x-y plane (deflection v, rotation theta_z);
* ``iy_m4`` resists bending in the local x-z plane (deflection w, rotation theta_y);
* ``torsion_j_m4`` is the St Venant torsion constant (stiffness G J / L);
* the torsional (polar) mass uses the polar second moment ``iy_m4 + iz_m4``, not J.

The element has no shear deformation and no rotary inertia of bending (Euler-Bernoulli);
the mass matrix is the consistent one (cubic Hermite shape functions for bending, linear for
axial and torsion). The local axes are oriented by a reference vector lying in the local x-y
plane (the convention of most frame codes): local y is the part of the reference vector normal
to the element axis, and local z = x cross y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from shfes_opt.components.validation import require

__all__ = [
    "BeamSection",
    "rectangular_section",
    "local_stiffness",
    "local_mass",
    "rotation_matrix",
    "transformation_matrix",
    "element_matrices",
    "rigid_body_modes",
]


@dataclass(frozen=True)
class BeamSection:
    """Cross-section of a prismatic beam.

    Parameters
    ----------
    area_m2 : float
        Cross-section area [m^2].
    iy_m4 : float
        Second moment of area about local y [m^4]; resists deflection along local z.
    iz_m4 : float
        Second moment of area about local z [m^4]; resists deflection along local y.
    torsion_j_m4 : float
        St Venant torsion constant [m^4].
    """

    area_m2: float
    iy_m4: float
    iz_m4: float
    torsion_j_m4: float

    def __post_init__(self) -> None:
        require("BeamSection", self, [f.name for f in fields(self)])

    def scaled(self, bending: float = 1.0, area: float = 1.0) -> "BeamSection":
        """Return a copy with iy, iz and J multiplied by `bending` and the area by `area` [-]."""
        return BeamSection(
            area_m2=self.area_m2 * area,
            iy_m4=self.iy_m4 * bending,
            iz_m4=self.iz_m4 * bending,
            torsion_j_m4=self.torsion_j_m4 * bending,
        )


def rectangular_section(depth_y_m: float, width_z_m: float) -> BeamSection:
    """Solid rectangular section with side `depth_y_m` along local y and `width_z_m` along local z [m].

    ``iz = width depth^3 / 12`` (deflection along y), ``iy = depth width^3 / 12`` and the St Venant
    constant ``J = b t^3 (1/3 - 0.21 (t/b) (1 - t^4 / (12 b^4)))`` with b, t the long and short sides
    (Roark's formula, within about 1 % for any aspect ratio).
    """
    require("rectangular_section", {"depth_y_m": depth_y_m, "width_z_m": width_z_m}, ("depth_y_m", "width_z_m"))
    b, t = max(depth_y_m, width_z_m), min(depth_y_m, width_z_m)
    j = b * t**3 * (1.0 / 3.0 - 0.21 * (t / b) * (1.0 - t**4 / (12.0 * b**4)))
    return BeamSection(area_m2=depth_y_m * width_z_m, iy_m4=depth_y_m * width_z_m**3 / 12.0,
                       iz_m4=width_z_m * depth_y_m**3 / 12.0, torsion_j_m4=j)


def _check_length(length_m: float) -> None:
    if not math.isfinite(length_m) or length_m <= 0.0:
        raise ValueError(f"element length must be positive and finite, got {length_m!r} m")


def local_stiffness(youngs_modulus_pa: float, shear_modulus_pa: float, section: BeamSection,
                    length_m: float) -> np.ndarray:
    """Element stiffness matrix in local coordinates.

    Parameters
    ----------
    youngs_modulus_pa : float
        Young's modulus E [Pa].
    shear_modulus_pa : float
        Shear modulus G [Pa].
    section : BeamSection
        Cross-section properties.
    length_m : float
        Element length L [m].

    Returns
    -------
    numpy.ndarray
        12 x 12 symmetric stiffness matrix [N/m, N/rad, N m/rad] in the local DOF order.
    """
    _check_length(length_m)
    e, g, s, L = youngs_modulus_pa, shear_modulus_pa, section, length_m
    k = np.zeros((12, 12))

    ka = e * s.area_m2 / L
    k[np.ix_([0, 6], [0, 6])] = ka * np.array([[1.0, -1.0], [-1.0, 1.0]])
    kt = g * s.torsion_j_m4 / L
    k[np.ix_([3, 9], [3, 9])] = kt * np.array([[1.0, -1.0], [-1.0, 1.0]])

    # Bending in x-y: (v, theta_z) with theta_z = +dv/dx.
    c = e * s.iz_m4 / L**3
    kxy = c * np.array([
        [12.0, 6 * L, -12.0, 6 * L],
        [6 * L, 4 * L**2, -6 * L, 2 * L**2],
        [-12.0, -6 * L, 12.0, -6 * L],
        [6 * L, 2 * L**2, -6 * L, 4 * L**2],
    ])
    k[np.ix_([1, 5, 7, 11], [1, 5, 7, 11])] = kxy
    # Bending in x-z: (w, theta_y) with theta_y = -dw/dx, hence the flipped coupling signs.
    c = e * s.iy_m4 / L**3
    kxz = c * np.array([
        [12.0, -6 * L, -12.0, -6 * L],
        [-6 * L, 4 * L**2, 6 * L, 2 * L**2],
        [-12.0, 6 * L, 12.0, 6 * L],
        [-6 * L, 2 * L**2, 6 * L, 4 * L**2],
    ])
    k[np.ix_([2, 4, 8, 10], [2, 4, 8, 10])] = kxz
    return k


def local_mass(density_kg_per_m3: float, section: BeamSection, length_m: float) -> np.ndarray:
    """Consistent element mass matrix in local coordinates.

    Parameters
    ----------
    density_kg_per_m3 : float
        Material density rho [kg/m^3].
    section : BeamSection
        Cross-section properties; the twist inertia uses the polar moment iy + iz.
    length_m : float
        Element length L [m].

    Returns
    -------
    numpy.ndarray
        12 x 12 symmetric positive definite mass matrix [kg, kg m, kg m^2].
    """
    _check_length(length_m)
    L = length_m
    m = density_kg_per_m3 * section.area_m2 * L
    mm = np.zeros((12, 12))
    lin = np.array([[2.0, 1.0], [1.0, 2.0]]) / 6.0
    mm[np.ix_([0, 6], [0, 6])] = m * lin
    polar = density_kg_per_m3 * (section.iy_m4 + section.iz_m4) * L
    mm[np.ix_([3, 9], [3, 9])] = polar * lin

    mxy = (m / 420.0) * np.array([
        [156.0, 22 * L, 54.0, -13 * L],
        [22 * L, 4 * L**2, 13 * L, -3 * L**2],
        [54.0, 13 * L, 156.0, -22 * L],
        [-13 * L, -3 * L**2, -22 * L, 4 * L**2],
    ])
    mm[np.ix_([1, 5, 7, 11], [1, 5, 7, 11])] = mxy
    # Same shape functions with theta_y = -dw/dx: the translation-rotation terms change sign.
    flip = np.diag([1.0, -1.0, 1.0, -1.0])
    mm[np.ix_([2, 4, 8, 10], [2, 4, 8, 10])] = flip @ mxy @ flip
    return mm


def rotation_matrix(xi_m: np.ndarray, xj_m: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Direction-cosine matrix from global to local axes.

    Parameters
    ----------
    xi_m, xj_m : array_like, shape (3,)
        Global coordinates of node i and node j [m].
    ref : array_like, shape (3,), optional
        Reference vector in the local x-y plane [-]. Default: global Z, or global X when the
        element is within about 0.6 deg of vertical.

    Returns
    -------
    numpy.ndarray
        3 x 3 orthonormal matrix R whose rows are the local x, y, z axes in global
        coordinates, so that v_local = R v_global.
    """
    d = np.asarray(xj_m, dtype=float) - np.asarray(xi_m, dtype=float)
    length = float(np.linalg.norm(d))
    _check_length(length)
    ex = d / length
    if ref is None:
        ref = np.array([0.0, 0.0, 1.0]) if abs(ex[2]) < 0.99995 else np.array([1.0, 0.0, 0.0])
    ref = np.asarray(ref, dtype=float)
    ey = ref - (ref @ ex) * ex
    norm = float(np.linalg.norm(ey))
    if norm < 1e-8 * max(1.0, float(np.linalg.norm(ref))):
        raise ValueError(f"reference vector {ref.tolist()} is parallel to the element axis {ex.tolist()}")
    ey /= norm
    ez = np.cross(ex, ey)
    return np.vstack([ex, ey, ez])


def transformation_matrix(rotation: np.ndarray) -> np.ndarray:
    """12 x 12 block-diagonal transformation T with u_local = T u_global (four 3 x 3 blocks)."""
    return np.kron(np.eye(4), rotation)


def element_matrices(xi_m: np.ndarray, xj_m: np.ndarray, section: BeamSection, youngs_modulus_pa: float,
                     shear_modulus_pa: float, density_kg_per_m3: float,
                     ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Global stiffness and consistent mass matrices of one frame element.

    Parameters
    ----------
    xi_m, xj_m : array_like, shape (3,)
        Global node coordinates [m].
    section : BeamSection
        Cross-section.
    youngs_modulus_pa, shear_modulus_pa : float
        E and G [Pa].
    density_kg_per_m3 : float
        Density [kg/m^3].
    ref : array_like, shape (3,), optional
        Orientation vector in the local x-y plane (see :func:`rotation_matrix`).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        K and M (12 x 12) in global axes, DOF order [x, y, z, theta_x, theta_y, theta_z] per node.
    """
    r = rotation_matrix(xi_m, xj_m, ref)
    length = float(np.linalg.norm(np.asarray(xj_m, dtype=float) - np.asarray(xi_m, dtype=float)))
    t = transformation_matrix(r)
    k = t.T @ local_stiffness(youngs_modulus_pa, shear_modulus_pa, section, length) @ t
    m = t.T @ local_mass(density_kg_per_m3, section, length) @ t
    return 0.5 * (k + k.T), 0.5 * (m + m.T)


def rigid_body_modes(xi_m: np.ndarray, xj_m: np.ndarray) -> np.ndarray:
    """The six rigid-body motions of a two-node element in global DOFs.

    Columns: unit translations along x, y, z, then unit rotations about x, y, z through the origin
    (a point p moves by omega x p). Shape 12 x 6.
    """
    modes = np.zeros((12, 6))
    for node, p in enumerate((np.asarray(xi_m, dtype=float), np.asarray(xj_m, dtype=float))):
        o = 6 * node
        modes[o:o + 3, 0:3] = np.eye(3)
        for a in range(3):
            omega = np.zeros(3)
            omega[a] = 1.0
            modes[o:o + 3, 3 + a] = np.cross(omega, p)
            modes[o + 3 + a, 3 + a] = 1.0
    return modes
