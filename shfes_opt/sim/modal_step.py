"""Exact discretisation of a linear system over one step, in real modal coordinates.

For ``x' = A x + sum_j B_j u_j(t)`` over ``[0, h]`` with each input held (ZOH: ``u(t) = u0``) or linearly
interpolated (FOH: ``u(t) = u0 (1 - t/h) + u1 t/h``), the step is exact for such inputs:

    x(h) = e^{A h} x(0) + sum_j (G_j0 u_j0 [+ G_j1 u_j1])

With ``A = V diag(lambda) V^-1`` (the plant is diagonalisable: distinct modes, and the x/y copies that the
quarter-turn symmetry makes are semisimple) each mode's step is a scalar: ``e^{lambda h}`` and the kernels

    I0 = (e^{lambda h} - 1)/lambda,     I1 = int_0^h e^{lambda (h - s)} s ds = (e^{lambda h} - 1 - lambda h)/lambda^2

(ZOH: I0; FOH: start I0 - I1/h, end I1/h; series near lambda h = 0). A complex pair is carried as the real and
imaginary parts of one modal coordinate, so the state update is a 2x2-block-diagonal product: ``a * z + b *
z[perm]`` elementwise, O(n) instead of the O(n^2) of a dense e^{A h}. Inputs and outputs are dense n x m and
p x n products.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np


@dataclass(frozen=True)
class ModalStep:
    """One exact step of ``x' = A x + B u`` in real modal coordinates ``z`` (``x = V_r z``, ``z = W_r x``).

    ``z+ = a * z + b * z[perm] + sum G[name] u[name]``.
    """

    h: float
    a: np.ndarray
    b: np.ndarray
    perm: np.ndarray
    gamma: dict
    to_modal: np.ndarray        # W_r (n x n)
    from_modal: np.ndarray      # V_r (n x n)
    eigenvalues: np.ndarray     # the representative eigenvalue of each real coordinate
    condition: float            # cond(V) of the complex eigenvectors

    def advance(self, z: np.ndarray, inputs: dict) -> np.ndarray:
        """One step in numpy (the reference for the compiled step)."""
        out = self.a * z + self.b * z[self.perm]
        for name, u in inputs.items():
            out = out + self.gamma[name] @ u
        return out

    def output(self, c: np.ndarray) -> np.ndarray:
        """An output matrix C of x in modal coordinates (C V_r)."""
        return c @ self.from_modal


def _kernels(lam: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e^{lambda h}, I0 and I1 per eigenvalue (series for |lambda h| < 0.1, 12 terms: error < 1e-16)."""
    x = lam * h
    phi = np.exp(x)
    small = np.abs(x) < 0.1
    with np.errstate(divide="ignore", invalid="ignore"):
        i0 = np.where(small, 0, (phi - 1) / lam)
        i1 = np.where(small, 0, (phi - 1 - x) / lam ** 2)
    s0 = sum(x ** k / factorial(k + 1) for k in range(12)) * h
    s1 = sum(x ** k / factorial(k + 2) for k in range(12)) * h * h
    return phi, np.where(small, s0, i0), np.where(small, s1, i1)


def modal_step(a_mat: np.ndarray, inputs: dict, h: float) -> ModalStep:
    """Exact step of ``x' = A x + sum B u`` over ``h`` [s].

    Parameters
    ----------
    a_mat
        System matrix A (n x n).
    inputs
        ``name -> (B, hold)`` with hold ``"zoh"`` or ``"foh"``; an FOH input gives two entries of ``gamma``,
        ``name + "0"`` (its value at the step's start) and ``name + "1"`` (at its end).
    h
        Step [s].
    """
    lam, vec = np.linalg.eig(a_mat)
    w = np.linalg.inv(vec)
    n = lam.size
    keep = np.flatnonzero(lam.imag >= 0)
    rows_w, cols_v, eig, a, b, perm = [], [], [], [], [], []
    phi, i0, i1 = _kernels(lam, h)
    modal_gain = {"I0": i0, "I0-I1/h": i0 - i1 / h, "I1/h": i1 / h}
    coord = []                                    # (mode index, part) for every real coordinate
    for k in keep:
        if lam[k].imag == 0:
            coord.append((k, "r"))
        else:
            coord.append((k, "re"))
            coord.append((k, "im"))
    if len(coord) != n:
        raise ValueError(f"modal_step: eigenvalues of A do not pair into {n} real coordinates (not a real matrix?)")
    for j, (k, part) in enumerate(coord):
        eig.append(lam[k])
        if part == "r":
            rows_w.append(w[k].real)
            cols_v.append(vec[:, k].real)
            a.append(phi[k].real)
            b.append(0.0)
            perm.append(j)
        elif part == "re":
            rows_w.append(w[k].real)
            cols_v.append(2 * vec[:, k].real)
            a.append(phi[k].real)
            b.append(-phi[k].imag)               # xi+ = Re(phi) xi - Im(phi) eta
            perm.append(j + 1)
        else:
            rows_w.append(w[k].imag)
            cols_v.append(-2 * vec[:, k].imag)
            a.append(phi[k].real)
            b.append(phi[k].imag)                # eta+ = Im(phi) xi + Re(phi) eta
            perm.append(j - 1)
    w_r, v_r = np.array(rows_w), np.array(cols_v).T
    gamma = {}
    for name, (bmat, hold) in inputs.items():
        wb = w @ np.asarray(bmat, float)
        kinds = {"zoh": [("", "I0")], "foh": [("0", "I0-I1/h"), ("1", "I1/h")]}[hold]
        for suffix, kern in kinds:
            g = modal_gain[kern][:, None] * wb
            rows = [g[k].real if part in ("r", "re") else g[k].imag for k, part in coord]
            gamma[name + suffix] = np.array(rows)
    return ModalStep(h=h, a=np.array(a), b=np.array(b), perm=np.array(perm), gamma=gamma, to_modal=w_r,
                     from_modal=v_r, eigenvalues=np.array(eig), condition=float(np.linalg.cond(vec)))
