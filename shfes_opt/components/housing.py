"""Flexible housing (stator) of the SHFES: a 28-node beam finite-element model.

Implements Sec. 3.2 of Li, Palazzolo et al. (ASME JDSMC 2018): the stator obeys
``M q'' + C q' + K q = -f_em`` (Eq. 7) with Rayleigh damping (Eq. 9) fixed by 2 % at 60 Hz and 1 % at
100 Hz, applied mode by mode and floored (the paper's data make b < 0; see :func:`modal_damping_ratios`).
Bearing forces enter through the bearing map T (the role of D_f, Eqs. 10-11); the proximity sensors read the
housing through S (D_s, Eqs. 12-13, Table 3).

The paper gives the topology (28 nodes, 144 DOF, an octagon of solid beams approximating the thin
wall that carries the bearing, I-beams elsewhere) and three numbers (axial mode 96.7 Hz and moment
mode 192 Hz, Table 4; 0.13 mm sag under the flywheel's weight, Sec. 5.1), but no geometry. The layout
and the sections below are assumptions, data of the model file (``[housing]`` and its member-group
sub-tables); two stiffness factors and a non-structural mass are fitted to those three numbers by
:func:`shfes_opt.components.housing_modes.calibrate` (the fitted values, and how far from 1 they are for each
model file's sections, are in the model files and docs/model.md's "Housing sections and their calibration").
The modes, their classification, the reduction and the calibration are in
:mod:`shfes_opt.components.housing_modes`.

Assumed layout (z up along the spin axis, nodes 1..28), member groups in brackets
---------------------------------------------------------------------------------
* Four I-beam columns [column] stand at (+-a, +-a) (``column_half_span_m``), clamped at z = 0, each in
  two elements with a mid node at H/2 (``column_height_m`` = H). Mid-height girts and a top perimeter
  join neighbouring columns [beam].
* Twelve I-beam spokes [beam] at z = H: each column top joins the top-octagon node on its own diagonal
  and the two nodes on the neighbouring axes.
* The thin-walled cylinder (solid beams): a top octagon [flange] of 8 nodes at radius r
  (``bearing_radius_m``) and angles 0, 45, ..., 315 deg, 8 vertical hangers [wall] of length h
  (``hanger_length_m``) and the bearing octagon [band] at z = H - h, which carries the combination
  bearing, lumped 1/8 on each of its nodes.

Numbering follows the paper's reaction nodes (Table 3). Quadrant q = 0..3 (column at 45 + 90 q deg)
owns five consecutive numbers [foot, column mid, column top, top-octagon node at 90 q deg,
top-octagon node at 90 q + 45 deg] starting at 1, 9, 16 and 23; the bearing octagon is
N6 (0 deg), N7 (45), N8 (90), N14 (135), N15 (180), N21 (225), N22 (270), N28 (315).
Grounded: N1, N9, N16, N23, leaving 24 free nodes x 6 = 144 DOF.

Free-DOF ordering: free nodes in increasing number, 6 DOF each in global axes
``[x, y, z, theta_x, theta_y, theta_z]`` (index ``6 k + c`` for the k-th free node). Eq. (8)'s stator vector
``q_s = [theta_x,1, theta_y,1, x_1, y_1, z_1, ...]`` has five DOF a node in another order and no torsion; the
frame keeps the torsion (theta_z) that 3D beam elements carry, and the bearing coordinates the loop sees are
Eq. (8)'s five in its order (``BEARING_COORDS``), taken from these DOF by the bearing map.

Member orientation (see :mod:`shfes_opt.components.frame` for iy / iz): horizontal I-beams have local
y vertical, so ``iz_m4`` is the strong axis of an I-beam with its web vertical; columns have local y
radial. A solid section is a strip of the cylinder, thickness along local y: hangers and the bearing
octagon have local y radial (wall strips and a vertical band, ``iy_m4`` resisting tangential and
vertical bending), the top octagon has local y vertical (a flat flange). The layout keeps a four-fold
symmetry, so x/y and theta_x/theta_y modes come in exact pairs.

Bearing coordinates follow the paper's order (Eq. 12): ``q = [theta_x, theta_y, x, y, z]``.

Caution: the paper's damping data make the Rayleigh b negative, so its ratio is negative above 204.9 Hz
(see :func:`rayleigh_coefficients`); the damping matrix therefore uses the Rayleigh ratio floored at
``damping_floor_zeta`` mode by mode (:func:`modal_damping_ratios`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import scipy.linalg as sla

from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.components.frame import (
    BeamSection,
    local_mass,
    local_stiffness,
    rotation_matrix,
    transformation_matrix,
)
from shfes_opt.components.validation import require

__all__ = [
    "BeamSection", "HousingParams", "HousingModel",
    "build_housing", "rayleigh_coefficients", "rayleigh_damping_ratio", "modal_damping_ratios",
    "N_NODES", "GROUNDED_NODES", "BEARING_NODES", "TOP_OCTAGON_NODES", "DOF_NAMES", "BEARING_COORDS",
    "I_BEAM_GROUPS", "SOLID_GROUPS", "MEMBER_GROUPS",
]

N_NODES = 28
GROUNDED_NODES: tuple[int, ...] = (1, 9, 16, 23)
#: Bearing-octagon nodes at 0, 45, ..., 315 deg (Table 3's reaction nodes).
BEARING_NODES: tuple[int, ...] = (6, 7, 8, 14, 15, 21, 22, 28)
#: Top-frame octagon nodes at 0, 45, ..., 315 deg (directly above the bearing nodes).
TOP_OCTAGON_NODES: tuple[int, ...] = (4, 5, 12, 13, 19, 20, 26, 27)
_QUADRANT_BASE: tuple[int, ...] = (1, 9, 16, 23)
DOF_NAMES: tuple[str, ...] = ("x", "y", "z", "theta_x", "theta_y", "theta_z")
BEARING_COORDS: tuple[str, ...] = AXIS_NAMES

# Table 3 sensor nodes per bearing coordinate.
_SENSOR_X_NODES = (6, 15)
_SENSOR_Y_NODES = (8, 22)
_SENSOR_Z_NODES = (6, 15, 8, 22)
_SENSOR_TX_NODES = (8, 22)
_SENSOR_TY_NODES = (15, 6)

#: Member groups, each with its own section: the steel frame's I-beams and the cylinder's solid strips.
I_BEAM_GROUPS: tuple[str, ...] = ("column", "beam")
SOLID_GROUPS: tuple[str, ...] = ("flange", "wall", "band")
MEMBER_GROUPS: tuple[str, ...] = I_BEAM_GROUPS + SOLID_GROUPS


@dataclass(frozen=True)
class HousingParams:
    """Parameters of the housing beam model (all SI).

    Parameters
    ----------
    youngs_modulus_pa, shear_modulus_pa : float
        Young's and shear moduli of the structure [Pa].
    density_kg_per_m3 : float
        Density of the structural members [kg/m^3].
    column_half_span_m : float
        Half the distance between columns; columns stand at (+-a, +-a) [m].
    column_height_m : float
        Height H of the top frame above the clamped column feet [m].
    bearing_radius_m : float
        Radius r of the bearing octagon and of the top octagon above it [m].
    hanger_length_m : float
        Length h of the hangers (the thin wall), from the top frame down to the bearing plane [m].
    column, beam : BeamSection
        Sections of the I-beam members: the four columns, and the girts, perimeter and spokes.
    flange, wall, band : BeamSection
        Sections of the solid members, strips of the thin-walled cylinder: the top octagon (its flange),
        the eight hangers (the wall) and the bearing octagon (the band that carries the bearing).
    i_beam_stiffness_factor, solid_stiffness_factor : float
        Factors [-] on the bending and torsion stiffness (E iy, E iz, G J) of the I-beam members
        (:data:`I_BEAM_GROUPS`) and of the solid ones (:data:`SOLID_GROUPS`); the areas, and so the masses,
        are unchanged. Calibration knobs (1 is the beam model as built): they stand for what a beam model
        misses (gusseted joints, the shell action of the wall).
    bearing_mass_kg : float
        Mass of the combination magnetic bearing, lumped 1/8 on each bearing node [kg].
    added_mass_kg : float
        Non-structural mass on the top frame (cover, fittings), lumped 1/8 on each top-octagon
        node [kg]; zero allowed. A calibration knob.
    damping_zeta_1, damping_zeta_2 : float
        Rayleigh damping ratios [-] imposed at ``damping_f1_hz`` and ``damping_f2_hz`` (Eq. 9).
    damping_f1_hz, damping_f2_hz : float
        The two frequencies [Hz] of the damping ratios.
    """

    youngs_modulus_pa: float
    shear_modulus_pa: float
    density_kg_per_m3: float
    column_half_span_m: float
    column_height_m: float
    bearing_radius_m: float
    hanger_length_m: float
    column: BeamSection
    beam: BeamSection
    flange: BeamSection
    wall: BeamSection
    band: BeamSection
    i_beam_stiffness_factor: float
    solid_stiffness_factor: float
    bearing_mass_kg: float
    added_mass_kg: float
    damping_zeta_1: float
    damping_f1_hz: float
    damping_zeta_2: float
    damping_f2_hz: float
    damping_floor_zeta: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in MEMBER_GROUPS:
                if not isinstance(value, BeamSection):
                    raise TypeError(f"HousingParams.{f.name} must be a BeamSection, got {value!r}")
                continue
            require("HousingParams", self, (f.name,), "nonnegative" if f.name == "added_mass_kg" else "positive")
        for name in ("damping_zeta_1", "damping_zeta_2", "damping_floor_zeta"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"HousingParams.{name} must be below 1, got {getattr(self, name)!r}")
        if self.damping_f1_hz == self.damping_f2_hz:
            raise ValueError(f"HousingParams.damping_f1_hz and damping_f2_hz must differ, both are "
                             f"{self.damping_f1_hz!r}")
        if self.bearing_radius_m >= self.column_half_span_m:
            raise ValueError(f"HousingParams.bearing_radius_m = {self.bearing_radius_m!r} must be less than "
                             f"column_half_span_m = {self.column_half_span_m!r}")
        if self.hanger_length_m >= self.column_height_m:
            raise ValueError(f"HousingParams.hanger_length_m = {self.hanger_length_m!r} must be less than "
                             f"column_height_m = {self.column_height_m!r}")


@dataclass(frozen=True)
class HousingModel:
    """Assembled housing model.

    Attributes
    ----------
    params : HousingParams
        The parameters it was built from.
    node_coords_m : numpy.ndarray
        28 x 3 node coordinates [m]; row k is node k + 1.
    elements : tuple of (int, int, str)
        (node i, node j, member group) with 1-based nodes and a group of :data:`MEMBER_GROUPS`.
    grounded_nodes, free_nodes : tuple of int
        Clamped nodes and the 24 free nodes (increasing order).
    dof_labels : tuple of str
        Label of each free DOF, e.g. ``"N6.z"``.
    M, K, C : numpy.ndarray
        144 x 144 mass [kg, kg m, kg m^2], stiffness [N/m, N/rad, N m/rad] and Rayleigh damping
        matrices in the free-DOF order.
    rayleigh : (float, float)
        Rayleigh coefficients (a [1/s], b [s]) of ``C = a M + b K`` (Eq. 9).
    bearing_map : numpy.ndarray
        5 x 144 T: least-squares rigid-body fit of the 8 bearing nodes' translations,
        ``q = T u`` with q = [theta_x, theta_y, x, y, z] [rad, m]; forces F map to ``T^T F``.
    sensor_map : numpy.ndarray
        5 x 144 S: the Table 3 sensor combination of nodal translations, same q order.
    bearing_centre_m : numpy.ndarray
        Centre of the bearing octagon [m].
    """

    params: HousingParams
    node_coords_m: np.ndarray
    elements: tuple[tuple[int, int, str], ...]
    grounded_nodes: tuple[int, ...]
    free_nodes: tuple[int, ...]
    dof_labels: tuple[str, ...]
    M: np.ndarray
    K: np.ndarray
    C: np.ndarray
    rayleigh: tuple[float, float]
    bearing_map: np.ndarray
    sensor_map: np.ndarray
    bearing_centre_m: np.ndarray

    @property
    def n_dof(self) -> int:
        """Number of free DOF (144)."""
        return self.K.shape[0]

    def dof(self, node: int, component: str) -> int:
        """Index of DOF `component` (one of :data:`DOF_NAMES`) of free node `node` (1-based)."""
        if node not in self.free_nodes:
            raise ValueError(f"node {node!r} is not a free node of the housing")
        if component not in DOF_NAMES:
            raise ValueError(f"component {component!r} is not one of {DOF_NAMES}")
        return 6 * self.free_nodes.index(node) + DOF_NAMES.index(component)


# --------------------------------------------------------------------------- geometry

def _geometry(p: HousingParams) -> tuple[np.ndarray, list[tuple[int, int, str, np.ndarray]]]:
    """Node coordinates (28 x 3) and elements (i, j, member group, orientation vector in local x-y)."""
    a, h_col, r = p.column_half_span_m, p.column_height_m, p.bearing_radius_m
    xyz = np.zeros((N_NODES, 3))
    for k in range(8):
        c, s = math.cos(math.radians(45.0 * k)), math.sin(math.radians(45.0 * k))
        xyz[BEARING_NODES[k] - 1] = (r * c, r * s, h_col - p.hanger_length_m)
        xyz[TOP_OCTAGON_NODES[k] - 1] = (r * c, r * s, h_col)
    columns = []
    for q, base in enumerate(_QUADRANT_BASE):
        alpha = math.radians(45.0 + 90.0 * q)
        cx, cy = math.sqrt(2.0) * a * math.cos(alpha), math.sqrt(2.0) * a * math.sin(alpha)
        for offset, z in enumerate((0.0, 0.5 * h_col, h_col)):
            xyz[base - 1 + offset] = (cx, cy, z)
        columns.append((base, base + 1, base + 2))

    up = np.array([0.0, 0.0, 1.0])

    def outward(i: int, j: int) -> np.ndarray:
        v = 0.5 * (xyz[i - 1] + xyz[j - 1])
        v[2] = 0.0
        return v / np.linalg.norm(v)

    elems: list[tuple[int, int, str, np.ndarray]] = []
    for q, (foot, mid, top) in enumerate(columns):
        nxt = columns[(q + 1) % 4]
        elems.append((foot, mid, "column", outward(foot, mid)))
        elems.append((mid, top, "column", outward(mid, top)))
        elems.append((mid, nxt[1], "beam", up))                                   # girt
        elems.append((top, nxt[2], "beam", up))                                   # perimeter
        for k in (2 * q, 2 * q + 1, (2 * q + 2) % 8):                              # spokes
            elems.append((top, TOP_OCTAGON_NODES[k], "beam", up))
    for k in range(8):
        i, j = TOP_OCTAGON_NODES[k], TOP_OCTAGON_NODES[(k + 1) % 8]
        elems.append((i, j, "flange", up))                                        # top flange
    for k in range(8):
        i, j = TOP_OCTAGON_NODES[k], BEARING_NODES[k]
        elems.append((i, j, "wall", outward(i, j)))                               # wall
    for k in range(8):
        i, j = BEARING_NODES[k], BEARING_NODES[(k + 1) % 8]
        elems.append((i, j, "band", outward(i, j)))                               # bearing band
    return xyz, elems


# --------------------------------------------------------------------------- damping

def rayleigh_coefficients(zeta1: float, f1_hz: float, zeta2: float, f2_hz: float) -> tuple[float, float]:
    """Rayleigh coefficients from two damping ratios (Eq. 9).

    Solves ``zeta(w) = a / (2 w) + b w / 2`` at w1 = 2 pi f1 and w2 = 2 pi f2.

    Parameters
    ----------
    zeta1, zeta2 : float
        Damping ratios [-].
    f1_hz, f2_hz : float
        Frequencies [Hz], distinct and positive.

    Returns
    -------
    (float, float)
        a [1/s] (mass-proportional) and b [s] (stiffness-proportional).

    Notes
    -----
    b is negative whenever ``zeta2 w2 < zeta1 w1``, and then the damping ratio changes sign at
    ``w0 = sqrt(-a / b)``: modes above w0 are negatively damped and C is indefinite. The paper's data
    (2 % at 60 Hz, 1 % at 100 Hz) are such a case, with a = 16.49 1/s, b = -9.947e-6 s and
    f0 = 204.9 Hz.
    """
    for name, v in (("zeta1", zeta1), ("f1_hz", f1_hz), ("zeta2", zeta2), ("f2_hz", f2_hz)):
        require("rayleigh_coefficients", {name: v}, (name,))
    if f1_hz == f2_hz:
        raise ValueError(f"rayleigh_coefficients: f1_hz and f2_hz must differ, both are {f1_hz!r}")
    w1, w2 = 2.0 * math.pi * f1_hz, 2.0 * math.pi * f2_hz
    a, b = np.linalg.solve(np.array([[1.0 / (2 * w1), w1 / 2], [1.0 / (2 * w2), w2 / 2]]),
                           np.array([zeta1, zeta2]))
    return float(a), float(b)


def modal_damping_ratios(p: HousingParams, f_hz: np.ndarray) -> np.ndarray:
    """Damping ratio of modes at ``f_hz`` [Hz]: Eq. (9)'s Rayleigh ratio, floored at ``damping_floor_zeta``.

    With the paper's 2 % at 60 Hz and 1 % at 100 Hz the stiffness coefficient ``b`` is negative and the
    Rayleigh ratio a/(2w) + b w/2 crosses zero at 204.9 Hz: taken literally, every housing mode above it
    would feed energy into the structure and no controller could stabilise the plant. The floor keeps the
    paper's ratios where they are physical (they are exact at 60 and 100 Hz) and a small positive
    structural damping above.
    """
    a, b = rayleigh_coefficients(p.damping_zeta_1, p.damping_f1_hz, p.damping_zeta_2, p.damping_f2_hz)
    return np.maximum(rayleigh_damping_ratio(a, b, np.asarray(f_hz, dtype=float)), p.damping_floor_zeta)


def _modal_damping_matrix(p: HousingParams, m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """C = M Phi diag(2 zeta_i w_i) Phi^T M (mass-normalised Phi): each mode gets its own damping ratio."""
    lam, phi = sla.eigh(k, m)
    w = np.sqrt(np.clip(lam, 0.0, None))
    zeta = modal_damping_ratios(p, w / (2.0 * np.pi))
    mp = m @ phi
    c = (mp * (2.0 * zeta * w)) @ mp.T
    return 0.5 * (c + c.T)


def rayleigh_damping_ratio(a: float, b: float, f_hz: float | np.ndarray) -> float | np.ndarray:
    """Damping ratio a / (2 w) + b w / 2 of Rayleigh damping at frequency `f_hz` [Hz]."""
    w = 2.0 * np.pi * np.asarray(f_hz, dtype=float)
    return a / (2.0 * w) + b * w / 2.0


# --------------------------------------------------------------------------- maps

def _rigid_fit_map(xyz: np.ndarray, nodes: tuple[int, ...], free_index: dict[int, int],
                   n_dof: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid-body fit q = [theta_x, theta_y, x, y, z] of the nodes' translations."""
    centre = xyz[[n - 1 for n in nodes]].mean(axis=0)
    g = np.zeros((3 * len(nodes), 6))          # u = g @ [x, y, z, theta_x, theta_y, theta_z]
    for i, n in enumerate(nodes):
        d = xyz[n - 1] - centre
        g[3 * i:3 * i + 3, 0:3] = np.eye(3)
        # omega x d, columns for omega = e_x, e_y, e_z
        g[3 * i:3 * i + 3, 3:6] = np.array([[0.0, d[2], -d[1]], [-d[2], 0.0, d[0]], [d[1], -d[0], 0.0]])
    fit = np.linalg.pinv(g)[[3, 4, 0, 1, 2], :]     # rows theta_x, theta_y, x, y, z
    t = np.zeros((5, n_dof))
    for i, n in enumerate(nodes):
        o = 6 * free_index[n]
        t[:, o:o + 3] = fit[:, 3 * i:3 * i + 3]
    return t, centre


def _sensor_map(xyz: np.ndarray, centre: np.ndarray, free_index: dict[int, int], n_dof: int) -> np.ndarray:
    """Table 3's sensor combination (Eqs. 12-13) with right-hand-rule rotation signs."""
    s = np.zeros((5, n_dof))

    def put(row: int, node: int, comp: int, w: float) -> None:
        s[row, 6 * free_index[node] + comp] += w

    for n in _SENSOR_X_NODES:
        put(2, n, 0, 1.0 / len(_SENSOR_X_NODES))
    for n in _SENSOR_Y_NODES:
        put(3, n, 1, 1.0 / len(_SENSOR_Y_NODES))
    for n in _SENSOR_Z_NODES:
        put(4, n, 2, 1.0 / len(_SENSOR_Z_NODES))
    # theta_x lifts a point at +y: z = +y theta_x; theta_y lowers a point at +x: z = -x theta_y.
    dy = np.array([xyz[n - 1, 1] - centre[1] for n in _SENSOR_TX_NODES])
    for n, w in zip(_SENSOR_TX_NODES, dy / (dy @ dy)):
        put(0, n, 2, w)
    dx = np.array([xyz[n - 1, 0] - centre[0] for n in _SENSOR_TY_NODES])
    for n, w in zip(_SENSOR_TY_NODES, -dx / (dx @ dx)):
        put(1, n, 2, w)
    return s


# --------------------------------------------------------------------------- assembly

def build_housing(p: HousingParams) -> HousingModel:
    """Assemble the housing model (Eqs. 7-9) and its bearing and sensor maps (Eqs. 10-13).

    Parameters
    ----------
    p : HousingParams
        Geometry, sections, masses and damping.

    Returns
    -------
    HousingModel
        Matrices in the free-DOF order described in the module docstring.
    """
    xyz, elems = _geometry(p)
    free_nodes = tuple(n for n in range(1, N_NODES + 1) if n not in GROUNDED_NODES)
    free_index = {n: k for k, n in enumerate(free_nodes)}
    n_all = 6 * N_NODES
    k_all = np.zeros((n_all, n_all))
    m_all = np.zeros((n_all, n_all))
    factors = {**{g: p.i_beam_stiffness_factor for g in I_BEAM_GROUPS},
               **{g: p.solid_stiffness_factor for g in SOLID_GROUPS}}
    for i, j, group, ref in elems:
        section, factor = getattr(p, group), factors[group]
        tr = transformation_matrix(rotation_matrix(xyz[i - 1], xyz[j - 1], ref))
        length = float(np.linalg.norm(xyz[j - 1] - xyz[i - 1]))
        # The stiffness factor acts on E iy, E iz and G J only; the mass stays that of the section.
        kl = local_stiffness(p.youngs_modulus_pa, p.shear_modulus_pa, section.scaled(bending=factor), length)
        ke = tr.T @ kl @ tr
        me = tr.T @ local_mass(p.density_kg_per_m3, section, length) @ tr
        idx = np.r_[6 * (i - 1):6 * i, 6 * (j - 1):6 * j]
        k_all[np.ix_(idx, idx)] += ke
        m_all[np.ix_(idx, idx)] += me
    for nodes, mass in ((BEARING_NODES, p.bearing_mass_kg), (TOP_OCTAGON_NODES, p.added_mass_kg)):
        for n in nodes:
            o = 6 * (n - 1)
            m_all[o:o + 3, o:o + 3] += np.eye(3) * mass / len(nodes)
    keep = np.concatenate([np.arange(6 * (n - 1), 6 * n) for n in free_nodes])
    k = k_all[np.ix_(keep, keep)]
    m = m_all[np.ix_(keep, keep)]
    k = 0.5 * (k + k.T)
    m = 0.5 * (m + m.T)
    a, b = rayleigh_coefficients(p.damping_zeta_1, p.damping_f1_hz, p.damping_zeta_2, p.damping_f2_hz)
    t, centre = _rigid_fit_map(xyz, BEARING_NODES, free_index, k.shape[0])
    s = _sensor_map(xyz, centre, free_index, k.shape[0])
    labels = tuple(f"N{n}.{c}" for n in free_nodes for c in DOF_NAMES)
    elements = tuple((i, j, group) for i, j, group, _ in elems)
    return HousingModel(params=p, node_coords_m=xyz, elements=elements, grounded_nodes=GROUNDED_NODES,
                        free_nodes=free_nodes, dof_labels=labels, M=m, K=k, C=_modal_damping_matrix(p, m, k),
                        rayleigh=(a, b), bearing_map=t, sensor_map=s, bearing_centre_m=centre)
