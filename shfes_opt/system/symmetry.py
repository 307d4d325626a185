"""The closed loop's four-fold rotation symmetry: the operator that turns its state by 90 deg about the spin axis.

Rotor, bearing (Table 2's x and y values are equal), eddy fits and amplifiers per axis group, the sensors and
the controller (x and y share one group's parameters; the tilt cross terms of Eqs. 22-23 are a skew matrix,
which commutes with a quarter turn) are axisymmetric, and the housing frame is four-fold symmetric
(:mod:`shfes_opt.components.housing`). A quarter turn maps (theta_x, theta_y, x, y, z) to
(-theta_y, theta_x, -y, x, z), axis block by axis block, and permutes and turns the housing's nodes. The
operator is built from the layout and the frame's geometry, and it is used only where it is verified to commute
with the linearised loop (:func:`closed_loop_basis`), so a model without the symmetry falls back to dense
algebra rather than to a wrong answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from shfes_opt.components.bearing import AXIS_GROUPS
from shfes_opt.numerics.modal import SYMMETRY_RTOL, SymmetryBasis, commutes

if TYPE_CHECKING:                      # annotations only: closedloop imports this module
    from shfes_opt.system.closedloop import ClosedLoop

def _per_axis(sizes: list[int]) -> np.ndarray:
    """The quarter turn on five consecutive per-axis blocks of the given sizes (x and y blocks of equal size)."""
    if sizes[0] != sizes[1] or sizes[2] != sizes[3]:
        raise ValueError(f"per-axis blocks {sizes}: x and y differ, no quarter-turn symmetry")
    off = np.concatenate([[0], np.cumsum(sizes)])
    s = np.zeros((off[-1], off[-1]))
    for a, b in ((0, 1), (2, 3)):
        for i in range(sizes[a]):
            s[off[a] + i, off[b] + i] = -1.0
            s[off[b] + i, off[a] + i] = 1.0
    for i in range(sizes[4]):
        s[off[4] + i, off[4] + i] = 1.0
    return s


def frame_quarter_turn(housing_model) -> np.ndarray:
    """Quarter turn on the housing's free DOF: node permutation with translations and rotations turned.

    Raises ValueError if the frame's nodes are not four-fold symmetric about the bearing axis.
    """
    xyz = housing_model.node_coords_m
    centre = housing_model.bearing_centre_m
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    free = housing_model.free_nodes
    index = {n: k for k, n in enumerate(free)}
    n = 6 * len(free)
    r = np.zeros((n, n))
    scale = max(float(np.abs(xyz).max()), 1.0)
    for node in free:
        rel = xyz[node - 1] - [centre[0], centre[1], 0.0]
        target = rz @ rel + [centre[0], centre[1], 0.0]
        dist = np.linalg.norm(xyz - target, axis=1)
        image = int(np.argmin(dist)) + 1
        if dist[image - 1] > 1e-9 * scale or image not in index:
            raise ValueError(f"housing node N{node} has no quarter-turn image")
        i, j = 6 * index[node], 6 * index[image]
        r[j:j + 3, i:i + 3] = rz
        r[j + 3:j + 6, i + 3:i + 6] = rz
    return r


def rotation_operator(cl: ClosedLoop) -> np.ndarray:
    """The quarter turn ``S`` on the closed loop's state (plant layout, then controller states)."""
    plant = cl.plant
    blocks = dict(plant.layout.blocks)
    parts = []
    for name in ("rotor_q", "rotor_v"):
        parts.append(_per_axis([1] * 5) if blocks[name] else np.zeros((0, 0)))
    n_h = blocks["housing_q"]
    if n_h:
        r = frame_quarter_turn(plant.housing_model)
        red = plant.housing_reduced
        s_h = r if red is None else red.basis.T @ plant.housing_model.M @ r @ red.basis
        parts += [s_h, s_h]
    parts.append(_per_axis([plant.eddy_fits[g].order for g in AXIS_GROUPS]))
    for name in ("coil_current", "sensor"):
        parts.append(_per_axis([1] * 5) if blocks[name] else np.zeros((0, 0)))
    parts.append(_per_axis([cl.controller.channel_states(g) for g in AXIS_GROUPS]))
    n = sum(p.shape[0] for p in parts)
    s = np.zeros((n, n))
    k = 0
    for p in parts:
        s[k:k + p.shape[0], k:k + p.shape[0]] = p
        k += p.shape[0]
    return s


@dataclass(frozen=True)
class QuarterTurn:
    """The quarter turn as a signed permutation ``(S x)[i] = sign[i] x[perm[i]]`` where it is one (cheap
    commutation checks), else as a sparse matrix."""

    matrix: sp.csr_matrix
    perm: np.ndarray | None
    sign: np.ndarray | None

    @classmethod
    def of(cls, s: np.ndarray) -> "QuarterTurn":
        nz = np.abs(s) > 1e-6                     # the reduced housing's turn carries 1e-11 of round-off
        if np.all(nz.sum(axis=1) == 1) and np.all(nz.sum(axis=0) == 1) and \
                np.allclose(np.abs(s[nz]), 1.0, rtol=0, atol=1e-9):
            perm = np.argmax(nz, axis=1)
            return cls(sp.csr_matrix(s), perm, s[np.arange(s.shape[0]), perm])
        return cls(sp.csr_matrix(s), None, None)

    def commutes(self, a: np.ndarray, rtol: float = SYMMETRY_RTOL) -> bool:
        """``S A = A S`` row by row to ``rtol`` of the largest entry of the rows compared."""
        if self.perm is None:
            return commutes(self.matrix, a, rtol)
        sa = self.sign[:, None] * a[self.perm, :]
        inv = np.empty_like(self.perm)
        inv[self.perm] = np.arange(self.perm.size)
        as_ = a[:, inv] * self.sign[inv][None, :]                                  # (A S)[:, j] = A[:, i] s_ij
        row = np.abs(a).max(axis=1)
        diff = np.abs(sa - as_).max(axis=1)
        return bool(np.all(diff <= rtol * (row[self.perm] + row) + 1e-300))


def structural_basis(cl: ClosedLoop) -> tuple[SymmetryBasis, QuarterTurn] | None:
    """The symmetry basis of ``cl``'s state and its quarter turn, or None if the layout has none."""
    try:
        s = rotation_operator(cl)
    except ValueError:
        return None
    return SymmetryBasis.from_operator(s), QuarterTurn.of(s)


def closed_loop_basis(cl: ClosedLoop, a: np.ndarray) -> SymmetryBasis | None:
    """The symmetry basis of ``cl`` if its quarter turn commutes with ``a`` (a linearisation), else None."""
    sym = cl.symmetry
    if sym is None:
        return None
    basis, turn = sym
    return basis if turn.commutes(a) else None


def describe_mode(cl: ClosedLoop, form, lam: complex) -> tuple[str, str]:
    """A closed-loop pole in words: the motion with most kinetic energy and its whirl sense, and its frequency.

    E.g. ``("tilt forward whirl", "167.4 Hz")``: forward is the spin's sense (+z), read from the symmetry block
    (``mu = j`` with a positive frequency, see :meth:`ModalForm.mode`); without the symmetry only the
    frequency and the coordinate are given.
    """
    mu, v = form.mode(lam)
    share = {part: float(e) for part, e in cl.plant.kinetic_energies(v).items()}
    what = max(share, key=share.get)
    f = abs(lam.imag) / (2 * np.pi)
    if abs(lam.imag) <= 1e-9 * abs(lam):
        return f"{what} real mode", f"{lam.real:.4g} 1/s"
    if mu in (1j, -1j):
        sense = "forward" if (lam.imag > 0) == (mu == 1j) else "backward"
        return f"{what} {sense} whirl", f"{f:.4g} Hz"
    return f"{what} mode", f"{f:.4g} Hz"
