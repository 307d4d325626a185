"""Exact first derivatives of the closed loop's spectral and frequency-domain quantities with respect to the
controller's tuning vector.

The linearised loop's matrices are CasADi expressions of the tuning vector theta, so ``dA/dtheta`` (and B, C, D)
are exact CasADi Jacobians, built once per closed loop and evaluated per speed as sparse arrays. From them:

* a simple eigenvalue: ``d lambda = l dA r`` with r the right eigenvector and l the matching row of ``V^-1``
  (so ``l r = 1``); eigenvectors come from the symmetry blocks (:mod:`shfes_opt.numerics.modal`), where the x/y
  repeated eigenvalues are split and every eigenvalue is simple;
* a transfer value ``g = c^T (sI - A)^-1 b + d`` at a fixed point s:
  ``dg = y^T dA x + dc^T x + y^T db + dd`` with ``x = (sI - A)^-1 b`` and ``y^T = c^T (sI - A)^-1``.

A sensitivity peak is a maximum over frequency: at a simple interior maximum its derivative is the partial
derivative at the peak frequency (the envelope theorem), which is what the goals use.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from shfes_opt.numerics.modal import ModalForm
from shfes_opt.system.closedloop import LIN_OUTPUTS, ClosedLoop

#: The linear-function outputs whose derivatives the goals need.
NEEDED = ("A", "B") + tuple(f"{m}_{o}" for o in ("e", "v_cmd", "v_amp", "i_coil") for m in ("C", "D"))


@dataclass(frozen=True)
class SparseDerivative:
    """``dM/dtheta`` of one matrix as COO entries: ``dM[rows[k], cols[k]] / dtheta[par[k]] = values[k]``.

    ``stacked`` holds the same entries as one CSR matrix of shape ``(n_par * len(touched), shape[1])``: its row
    ``p * len(touched) + i`` is ``dM[touched[i], :] / dtheta[p]``, ``touched`` the rows of M with a nonzero
    derivative (101 of the 286 of A in the worst-case search's 26 parameters: the rotor's and housing's
    accelerations, the coils' currents), so that :meth:`contract` is one sparse product and a small dense one.
    """

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    par: np.ndarray
    values: np.ndarray
    n_par: int
    touched: np.ndarray
    stacked: sp.csr_matrix

    def contract(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """``left[:, rows] dM right[cols, :]`` per parameter, for stacked vectors: shape ``(k, n_par)``.

        ``left`` is ``(k, shape[0])`` and ``right`` ``(shape[1], k)``: the k pairs are contracted one by one,
        ``sum_i left[k, touched[i]] (dM_p right)[touched[i], k]`` with ``dM_p right`` for every p at once.
        """
        k = left.shape[0]
        if np.iscomplexobj(right):       # the real matrix times the real and imaginary parts (no complex copy)
            z = self.stacked @ np.concatenate([right.real, right.imag], axis=1)
            z = z[:, :k] + 1j * z[:, k:]
        else:
            z = self.stacked @ right
        z = z.reshape(self.n_par, self.touched.size, k)
        return np.einsum("ki,pik->kp", left[:, self.touched], z)


class LoopDerivatives:
    """CasADi Jacobians of the closed loop's linear matrices with respect to theta, evaluated per speed.

    ``wrt`` (default: all of theta) restricts them to a slice of theta: the worst-case search differentiates a
    loop whose theta is ``[controller; uncertain parameters]`` with respect to the parameters alone
    (``n_theta`` is then the slice's length, the parameters' indices count from its start).
    """

    def __init__(self, cl: ClosedLoop, wrt: slice | None = None):
        f = cl.linear_function
        omega, theta = ca.SX.sym("omega"), ca.SX.sym("theta", f.size1_in(1))
        outs = dict(zip(f.name_out(), f(omega, theta)))
        by = theta if wrt is None else theta[wrt]
        self.n_theta = by.numel()
        self._shapes, jacs = {}, []
        for name in NEEDED:
            m = outs[name]
            self._shapes[name] = m.shape
            jacs.append(ca.jacobian(ca.vec(m), by))
        self.function = ca.Function("closed_loop_dlinear", [omega, theta], jacs, ["omega", "theta"], list(NEEDED))
        self._layout = []
        for k, name in enumerate(NEEDED):
            r, c = self.function.sparsity_out(k).get_triplet()
            r, c = np.asarray(r, int), np.asarray(c, int)
            n_rows, n_cols = self._shapes[name]
            rows, cols = r % n_rows, r // n_rows                      # vec is column-major
            touched = np.unique(rows)
            # the stacked CSR's structure, once: entry k goes to row c * len(touched) + pos(rows[k]); `order`
            # takes the Jacobian's nonzeros (CasADi's order) to the CSR's
            srow = c * touched.size + np.searchsorted(touched, rows)
            order = np.lexsort((cols, srow))
            indptr = np.zeros(self.n_theta * touched.size + 1, np.int64)
            np.add.at(indptr, srow + 1, 1)
            self._layout.append((rows, cols, c, touched, order, cols[order], np.cumsum(indptr),
                                 (self.n_theta * touched.size, n_cols)))

    def __call__(self, omega_rad_per_s: float, theta: np.ndarray) -> dict[str, SparseDerivative]:
        out = {}
        for k, (name, jac) in enumerate(zip(NEEDED, self.function(omega_rad_per_s, theta))):
            rows, cols, par, touched, order, indices, indptr, shape = self._layout[k]
            values = np.asarray(jac.nonzeros(), float)
            stacked = sp.csr_matrix((values[order], indices, indptr), shape=shape)
            out[name] = SparseDerivative(self._shapes[name], rows, cols, par, values, self.n_theta, touched,
                                         stacked)
        return out


def eigen_derivatives(form: ModalForm, dA: SparseDerivative) -> list[np.ndarray]:
    """``d lambda / d theta`` of every block eigenvalue (block order of ``form``), each ``(m_block, n_par)``.

    The conjugate (``mu = -j``) block's derivatives are the conjugates of the ``mu = j`` block's.
    """
    out = []
    for blk in form.blocks:
        right, left = eigen_vectors(blk)
        out.append(dA.contract(left, right))
    return out


def block_solve(form: ModalForm, s: complex, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``(sI - A)^-1 rhs`` (or ``(sI - A)^-T rhs``) by the symmetry blocks, for a real ``rhs`` (n, k)."""
    out = np.zeros(rhs.shape, complex)
    for blk in form.blocks:
        u = blk.Ud
        z = s * np.eye(blk.A.shape[0]) - blk.A
        if not transpose:                      # U (sI - A_b)^-1 U^H rhs
            out += u @ np.linalg.solve(z, u.conj().T @ rhs)
        else:                                  # conj(U) (sI - A_b)^-T U^T rhs
            out += u.conj() @ np.linalg.solve(z.T, u.T @ rhs)
        if blk.paired:                         # the conjugate block: U -> conj(U), A_b -> conj(A_b)
            zc = s * np.eye(blk.A.shape[0]) - blk.A.conj()
            if not transpose:
                out += u.conj() @ np.linalg.solve(zc, u.T @ rhs)
            else:
                out += u @ np.linalg.solve(zc.T, u.conj().T @ rhs)
    return out


def eigen_vectors(blk) -> tuple[np.ndarray, np.ndarray]:
    """Full-state right eigenvectors (n, m) and the matching left rows (m, n) of one block."""
    return blk.Ud @ blk.V, blk.Vinv @ blk.Ud.conj().T


def transfer_derivative(x: np.ndarray, y: np.ndarray, d: dict[str, SparseDerivative], out: str,
                        b_cols: np.ndarray, c_row: int, u: np.ndarray, n_par: int) -> np.ndarray:
    """``d (c^T x + d^T u) / d theta`` for one output row of ``out`` (a :data:`LIN_OUTPUTS` name).

    ``x = (sI - A)^-1 B[:, b_cols] u`` and ``y = (sI - A)^-T C[c_row]`` at the same s; ``u`` is the input
    phasor over ``b_cols``.
    """
    assert out in LIN_OUTPUTS
    da, db, dc, dd = d["A"], d["B"], d[f"C_{out}"], d[f"D_{out}"]
    grad = da.contract(y[None, :], x[:, None])[0]
    # dB restricted to the input columns, weighted by u
    sel = np.isin(db.cols, b_cols)
    if sel.any():
        ucol = np.zeros(db.shape[1], complex)
        ucol[b_cols] = u
        w = y[db.rows[sel]] * ucol[db.cols[sel]] * db.values[sel]
        grad += np.bincount(db.par[sel], weights=w.real, minlength=n_par) + \
            1j * np.bincount(db.par[sel], weights=w.imag, minlength=n_par)
    sel = dc.rows == c_row
    if sel.any():
        w = x[dc.cols[sel]] * dc.values[sel]
        grad += np.bincount(dc.par[sel], weights=w.real, minlength=n_par) + \
            1j * np.bincount(dc.par[sel], weights=w.imag, minlength=n_par)
    sel = (dd.rows == c_row) & np.isin(dd.cols, b_cols)
    if sel.any():
        ucol = np.zeros(dd.shape[1], complex)
        ucol[b_cols] = u
        w = ucol[dd.cols[sel]] * dd.values[sel]
        grad += np.bincount(dd.par[sel], weights=w.real, minlength=n_par) + \
            1j * np.bincount(dd.par[sel], weights=w.imag, minlength=n_par)
    return grad
