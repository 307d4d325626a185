"""Modal form of a linear system, block-diagonalised by a four-fold rotation symmetry.

A closed loop whose rotor, bearing, housing and controller are invariant under a 90 deg turn about the spin
axis commutes with the orthogonal operator ``S`` that turns its state (``S^4 = I``, ``S A = A S``). ``S``'s
eigenspaces (eigenvalues 1, -1, j, -j) are then invariant under ``A``, so in a unitary basis adapted to them
``A`` is block diagonal: a real block for the axisymmetric motion (axial, ``mu = 1``), a real block for motion
that no axisymmetric load excites (``mu = -1``), and a complex block for the lateral motion in forward/backward
(complex) coordinates (``mu = j``), whose conjugate is the ``mu = -j`` block. Every eigenvalue of ``A`` is an
eigenvalue of one block; the ``mu = -j`` ones are the conjugates of the ``mu = j`` ones, so they are never
computed. The lateral x/y pairs no longer give repeated eigenvalues, which also keeps the eigenvectors well
conditioned.

The blocks' eigendecompositions give the transfer function of any input/output pair as a modal sum,

    G(s) = sum_i (C v_i)(w_i^H B) / (s - lambda_i) + D,

cheap at thousands of points; :meth:`ModalTransfer.check` compares it with direct solves of the blocks.
Without a symmetry (``S = None``) the same code runs on one dense block.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from shfes_opt.numerics.poles import damping_ratios, sorted_poles


@dataclass(frozen=True)
class PeakResult:
    """Peak of one diagonal sensitivity channel.

    Parameters
    ----------
    channel : int
        Index k of the diagonal entry S_kk.
    peak_abs : float
        max_w |S_kk(jw)| [-].
    peak_db : float
        20 log10(peak_abs) [dB].
    w_peak_rad_per_s : float
        Frequency of the peak [rad/s].
    f_peak_hz : float
        Frequency of the peak [Hz].
    """

    channel: int
    peak_abs: float
    peak_db: float
    w_peak_rad_per_s: float
    f_peak_hz: float


def resolvent(s: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """``1 / (s_i - lam_m)`` as a ``(len(s), len(lam))`` array: the modal sums' kernel, formed in place in one
    array (``1.0 / (s[:, None] - lam)`` makes two, and a fresh array of this size costs more than the arithmetic:
    for 1620 points and 89 poles, with the product by 5 residue columns, 0.89 ms against 1.99 ms on this machine,
    one core)."""
    r = np.subtract.outer(np.asarray(s, complex), np.asarray(lam, complex))
    return np.reciprocal(r, out=r)


#: A mode whose diagonal term is at most this fraction of its channel's scale everywhere on the imaginary axis is
#: left out of :meth:`ModalTransfer.diagonal` (rounding level: 286 such modes move a channel by 3e-12 of it).
DIAGONAL_DROP = 1e-14
#: Relative tolerance of the commutation ``S A = A S`` that admits a symmetry.
SYMMETRY_RTOL = 1e-9


def commutes(s_op, a: np.ndarray, rtol: float = SYMMETRY_RTOL) -> bool:
    """Whether ``s_op a = a s_op`` row by row to ``rtol``, relative to the largest entry of the rows being
    compared (the loop's rows span 20 decades); ``s_op`` dense or sparse."""
    diff = np.abs(np.asarray(s_op @ a) - np.asarray(a @ s_op)).max(axis=1)
    row = np.abs(a).max(axis=1)
    return bool(np.all(diff <= rtol * (np.asarray(abs(s_op) @ row) + row) + 1e-300))


@dataclass(frozen=True)
class SymmetryBasis:
    """Unitary basis adapted to the eigenspaces of an orthogonal ``S`` with ``S^4 = I``.

    ``blocks`` holds ``(mu, U)`` with ``U`` a sparse ``n x m`` matrix of orthonormal columns spanning the
    eigenspace of ``mu``; only ``mu`` in (1, -1, 1j) are kept (the ``-1j`` space is the conjugate of ``1j``).
    Each column has a few nonzeros (an orbit of S), so :meth:`split` gathers rows and columns instead of
    multiplying sparse matrices.
    """

    n: int
    blocks: tuple[tuple[complex, sp.csr_matrix], ...]

    @cached_property
    def dense(self) -> list[np.ndarray]:
        """Each block's U as a dense array."""
        return [u.toarray() for _, u in self.blocks]

    @cached_property
    def _gather(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per block: (rows, weights), each ``(k, m)``: column c of U is sum_j weights[j, c] e_rows[j, c]."""
        out = []
        for _, u in self.blocks:
            csc = u.tocsc()
            k = int(np.diff(csc.indptr).max()) if csc.shape[1] else 0
            rows = np.zeros((k, csc.shape[1]), int)
            wts = np.zeros((k, csc.shape[1]), csc.dtype)
            for c in range(csc.shape[1]):
                lo, hi = csc.indptr[c], csc.indptr[c + 1]
                rows[:hi - lo, c], wts[:hi - lo, c] = csc.indices[lo:hi], csc.data[lo:hi]
            out.append((rows, wts))
        return out

    @classmethod
    def trivial(cls, n: int) -> "SymmetryBasis":
        return cls(n, ((1.0, sp.identity(n, format="csr")),))

    @classmethod
    def from_operator(cls, s_op: np.ndarray, tol: float = 1e-9) -> "SymmetryBasis":
        """Eigenspaces of ``s_op`` (real orthogonal, ``s_op^4 = I``), found orbit by orbit.

        The coordinates that ``s_op`` mixes form small orbits (connected components of its pattern: a lateral
        pair of a rotor axis, two housing modes of one degenerate pair); the projector
        ``P_mu = (1/4) sum_k mu^-k S^k`` is diagonalised on each orbit alone, so the basis stays sparse.
        """
        n = s_op.shape[0]
        if s_op.shape != (n, n) or not np.allclose(np.linalg.matrix_power(s_op, 4), np.eye(n), atol=tol):
            raise ValueError("SymmetryBasis: the operator is not square with S^4 = I")
        pattern = sp.csr_matrix(np.abs(s_op) > tol)
        n_orb, label = connected_components(pattern, directed=False)
        cols: dict[complex, list[tuple[np.ndarray, np.ndarray]]] = {1.0: [], -1.0: [], 1j: []}
        powers = [np.eye(n), s_op, s_op @ s_op, s_op @ s_op @ s_op]
        for k in range(n_orb):
            idx = np.flatnonzero(label == k)
            sub = [p[np.ix_(idx, idx)] for p in powers]
            for mu in cols:
                proj = sum(mu ** (-m) * sub[m] for m in range(4)) / 4.0   # real for mu = +-1
                val, vec = np.linalg.eigh(0.5 * (proj + proj.conj().T))
                cols[mu] += [(idx, v) for v in vec[:, val > 0.5].T]
        blocks = []
        for mu, vs in cols.items():
            if not vs:
                continue
            rows = np.concatenate([i for i, _ in vs])
            cidx = np.concatenate([np.full(i.size, c) for c, (i, _) in enumerate(vs)])
            data = np.concatenate([v for _, v in vs])
            dtype = complex if mu == 1j else float
            u = sp.csr_matrix((data.astype(dtype), (rows, cidx)), shape=(n, len(vs)))
            u.eliminate_zeros()
            blocks.append((mu, u))
        m_total = sum(u.shape[1] * (2 if mu == 1j else 1) for mu, u in blocks)
        if m_total != n:
            raise ValueError(f"SymmetryBasis: eigenspaces of S have {m_total} dimensions, not {n}")
        return cls(n, tuple(blocks))

    def split(self, a: np.ndarray) -> list[np.ndarray]:
        """The blocks ``U^H A U`` of a matrix that commutes with the symmetry."""
        out = []
        for rows, wts in self._gather:
            au = sum(a[:, r] * w for r, w in zip(rows, wts))                     # A U, (n, m)
            out.append(sum(w.conj()[:, None] * au[r, :] for r, w in zip(rows, wts)))
        return out


@dataclass(frozen=True)
class ModalBlock:
    """Eigendecomposition of one symmetry block: ``A_b = V diag(lam) V^-1``; ``conj`` blocks stand for two."""

    mu: complex
    U: sp.csr_matrix
    lam: np.ndarray
    V: np.ndarray
    Vinv: np.ndarray
    A: np.ndarray
    Ud: np.ndarray          # U as a dense array (small products are cheaper dense than sparse)

    @property
    def paired(self) -> bool:
        """True for the ``mu = j`` block, which also stands for its conjugate (``mu = -j``)."""
        return self.mu == 1j


@dataclass(frozen=True)
class ModalForm:
    """Eigendecomposition of ``A`` through its symmetry blocks."""

    blocks: tuple[ModalBlock, ...]
    n: int

    def poles(self) -> np.ndarray:
        """All ``n`` eigenvalues of ``A`` [1/s], sorted by real part, then imaginary part."""
        return sorted_poles(np.concatenate([np.concatenate([b.lam, b.lam.conj()]) if b.paired else b.lam
                                            for b in self.blocks]))

    def mode(self, lam: complex) -> tuple[complex, np.ndarray]:
        """The block eigenvalue ``mu`` and the right eigenvector (full state) of the eigenvalue nearest ``lam``.

        In the ``mu = j`` block an eigenvalue with positive imaginary part whirls in the positive sense about
        the symmetry axis (x leads y); its conjugate (from the ``-j`` block) is the same real motion.
        """
        best = None
        for blk in self.blocks:
            cands = [(blk.lam, False)] + ([(blk.lam.conj(), True)] if blk.paired else [])
            for lam_b, conj in cands:
                i = int(np.argmin(np.abs(lam_b - lam)))
                if best is None or abs(lam_b[i] - lam) < best[0]:
                    best = (abs(lam_b[i] - lam), blk, i, conj)
        _, blk, i, conj = best
        v = np.asarray(blk.U @ blk.V[:, i])
        return (blk.mu.conjugate() if conj else blk.mu), (v.conj() if conj else v)

    def transfer(self, c: np.ndarray, b: np.ndarray, d: np.ndarray | None = None) -> "ModalTransfer":
        """The modal data of ``C (sI - A)^-1 B + D``."""
        cm, bm = [], []
        for blk in self.blocks:
            cu = c @ blk.Ud                                      # C U
            ub = blk.Ud.conj().T @ b                             # U^H B
            cm.append(cu @ blk.V)
            bm.append(blk.Vinv @ ub)
        d = np.zeros((c.shape[0], b.shape[1])) if d is None else np.asarray(d)
        return ModalTransfer(self, tuple(cm), tuple(bm), d, c, b)


def modal_form(a: np.ndarray, basis: SymmetryBasis | None = None) -> ModalForm:
    """Eigendecomposition of ``a`` block by block of ``basis`` (one dense block without a symmetry)."""
    basis = SymmetryBasis.trivial(a.shape[0]) if basis is None else basis
    blocks = []
    for (mu, u), ud, ab in zip(basis.blocks, basis.dense, basis.split(a)):
        if ab.shape[0] == 0:
            continue
        lam, v = np.linalg.eig(ab)
        blocks.append(ModalBlock(mu, u, lam, v, np.linalg.inv(v), ab, ud))
    return ModalForm(tuple(blocks), a.shape[0])


def block_eigvals(a: np.ndarray, basis: SymmetryBasis | None = None) -> np.ndarray:
    """All eigenvalues of ``a`` (unsorted), from its symmetry blocks, without eigenvectors."""
    basis = SymmetryBasis.trivial(a.shape[0]) if basis is None else basis
    out = []
    for (mu, _), ab in zip(basis.blocks, basis.split(a)):
        lam = np.linalg.eigvals(ab) if ab.size else np.zeros(0, complex)
        out.append(np.concatenate([lam, lam.conj()]) if mu == 1j else lam)
    return np.concatenate(out)


@dataclass(frozen=True)
class ModalTransfer:
    """``G(s) = C (sI - A)^-1 B + D`` as a modal sum over the blocks of a :class:`ModalForm`.

    For the paired (``mu = j``) block the conjugate block adds ``conj(G_b(conj s))`` (C and B are real).
    """

    form: ModalForm
    cm: tuple[np.ndarray, ...]
    bm: tuple[np.ndarray, ...]
    d: np.ndarray
    c: np.ndarray
    b: np.ndarray

    def block(self, k: int, s: np.ndarray) -> np.ndarray:
        """Contribution of block ``k`` alone (not its conjugate), shape ``(len(s), p, q)``."""
        s = np.atleast_1d(np.asarray(s, complex))
        blk = self.form.blocks[k]
        r = resolvent(s, blk.lam)                                    # (ns, m)
        cm, bm = self.cm[k], self.bm[k]
        step = max(1, 2_000_000 // max(cm.size, 1))                 # (points, p, m) products of bounded size
        return np.concatenate([(cm[None, :, :] * r[i:i + step, None, :]) @ bm for i in range(0, s.size, step)]) \
            if s.size else np.zeros((0, cm.shape[0], bm.shape[1]), complex)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """``G(s)`` at complex points ``s``, shape ``(len(s), p, q)``."""
        s = np.atleast_1d(np.asarray(s, complex))
        g = np.broadcast_to(self.d, (s.size,) + self.d.shape).astype(complex)
        for k, blk in enumerate(self.form.blocks):
            g = g + self.block(k, s)
            if blk.paired:
                g = g + self.block(k, s.conj()).conj()
        return g

    @cached_property
    def _diagonal_terms(self) -> list[tuple[np.ndarray, np.ndarray, bool]]:
        """Per block, the poles and diagonal residues ``(lam, res (m, p), paired)`` of the modes the diagonal on
        the imaginary axis can see: a mode whose term ``r_ik / (jw - lam_i)`` is at most ``DIAGONAL_DROP`` of its
        channel's scale at every ``w`` (``|r_ik| / |Re lam_i|``, its largest value on the axis, against the
        largest such value or ``|D_kk|``) on every channel is left out, changing no channel by more than
        ``m DIAGONAL_DROP`` of its scale (no mode of the ``mu = -1`` block reaches the sensitivity's diagonal)."""
        res = [self.cm[k].T * self.bm[k] for k in range(len(self.form.blocks))]
        size = []                                  # |r_ik| / |Re lam_i|: 0 for a zero residue, inf on the axis
        for r, blk in zip(res, self.form.blocks):
            with np.errstate(divide="ignore", invalid="ignore"):
                size.append(np.where(r == 0, 0.0, np.abs(r) / np.abs(blk.lam.real)[:, None]))
        scale = np.abs(np.diag(self.d)).astype(float)
        for z in size:
            finite = np.where(np.isfinite(z), z, 0.0)
            scale = np.maximum(scale, finite.max(axis=0, initial=0.0))
        return [(blk.lam[keep], r[keep], blk.paired)
                for r, z, blk in zip(res, size, self.form.blocks)
                for keep in [np.any(z > DIAGONAL_DROP * scale[None, :], axis=1)]]

    def diagonal(self, s: np.ndarray) -> np.ndarray:
        """Diagonal of ``G(s)`` (square systems) at points ``s`` on the imaginary axis, shape ``(len(s), p)``:
        cheaper than the whole matrix (the modes it cannot see, :attr:`_diagonal_terms`, left out)."""
        s = np.atleast_1d(np.asarray(s, complex))
        out = np.broadcast_to(np.diag(self.d), (s.size, self.d.shape[0])).astype(complex)
        for lam, res, paired in self._diagonal_terms:
            if not lam.size:
                continue
            out = out + resolvent(s, lam) @ res
            if paired:
                out = out + (resolvent(s.conj(), lam) @ res).conj()
        return out

    def diagonal_derivatives(self, w: np.ndarray, channel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``G_kk(jw)``, ``dG_kk/dw`` and ``d2G_kk/dw2`` at frequencies ``w`` [rad/s], channel ``channel[i]`` at
        ``w[i]``: the modal sum's terms ``r / (jw - l)``, ``-j r / (jw - l)^2`` and ``-2 r / (jw - l)^3``."""
        s = 1j * np.asarray(w, float)
        channel = np.asarray(channel)
        g = np.diag(self.d)[channel].astype(complex)
        g1, g2 = np.zeros(s.size, complex), np.zeros(s.size, complex)
        for lam, res, paired in self._diagonal_terms:
            for lm, rs in ((lam, res), (lam.conj(), res.conj())) if paired else ((lam, res),):
                r = resolvent(s, lm)
                t = rs[:, channel].T * r
                g += t.sum(axis=1)
                t *= r
                g1 -= 1j * t.sum(axis=1)
                t *= r
                g2 -= 2.0 * t.sum(axis=1)
        return g, g1, g2

    def check(self, s: np.ndarray) -> float:
        """Largest relative difference between the modal sum and direct block solves at the points ``s``."""
        s = np.atleast_1d(np.asarray(s, complex))
        worst = 0.0
        for k, blk in enumerate(self.form.blocks):
            ub = np.asarray(blk.U.conj().T @ self.b)
            cu = np.asarray((blk.U.T @ self.c.T).T)
            eye = np.eye(blk.A.shape[0])
            modal = self.block(k, s)
            for i, si in enumerate(s):
                direct = cu @ np.linalg.solve(si * eye - blk.A, ub)
                scale = max(np.abs(direct).max(), 1e-300)
                worst = max(worst, float(np.abs(modal[i] - direct).max() / scale))
        return worst


#: :func:`diagonal_peaks`' Newton steps: converged when the step is below this fraction of the frequency.
PEAK_NEWTON_TOL = 1e-12
PEAK_NEWTON_MAX_IT = 20


def _peak_newton(transfer: ModalTransfer, w: np.ndarray, chan: np.ndarray, delta: np.ndarray, w_min: float,
                 w_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of ``|G_kk(jw)|`` by Newton's method on ``f' = 0``, ``f = |G|^2`` (``f'/2 = Re(conj(G) G')``,
    ``f''/2 = |G'|^2 + Re(conj(G) G'')``), from ``w``, channel ``chan``: converged where every iterate stayed within
    ``delta`` of the start, inside ``[w_min, w_max]``, with ``f'' < 0`` (a maximum). Returns the frequencies and
    which converged (to :data:`PEAK_NEWTON_TOL`)."""
    w0, w = np.asarray(w, float), np.array(w, float)
    todo, ok = np.ones(w.size, bool), np.zeros(w.size, bool)
    for _ in range(PEAK_NEWTON_MAX_IT):
        idx = np.flatnonzero(todo)
        if not idx.size:
            break
        g, g1, g2 = transfer.diagonal_derivatives(w[idx], chan[idx])
        f1 = (g.conj() * g1).real
        f2 = np.abs(g1) ** 2 + (g.conj() * g2).real
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(f2 < 0, -f1 / f2, np.nan)
        new = w[idx] + step
        bad = ~np.isfinite(new) | (np.abs(new - w0[idx]) > delta[idx]) | (new < w_min) | (new > w_max)
        done = ~bad & (np.abs(step) <= PEAK_NEWTON_TOL * np.abs(new))
        w[idx[~bad]] = new[~bad]
        ok[idx[done]] = True
        todo[idx[bad | done]] = False
    return w, ok


#: :func:`diagonal_peaks`' pruning: after the first zoom level, candidates below this fraction of their channel's
#: best so far are zoomed no further (its docstring says why 0.9 moves a peak by no more than the zoom's accuracy).
PRUNE = 0.9


def diagonal_peaks(transfer: ModalTransfer, poles: np.ndarray, *, w_min: float, w_max: float, n: int = 400,
                   zeta_light: float = 0.3, n_zoom: int = 15, levels: int = 4, keep: float = 0.7,
                   local: bool = False, prune: float | None = PRUNE, newton: bool = True) -> list:
    """Peak of |G_kk(jw)| over ``[w_min, w_max]`` [rad/s] for every diagonal channel k.

    A log grid of ``n`` points finds the broad maxima; every lightly damped pole (damping ratio below
    ``zeta_light``) is examined at its own frequency, so resonances far narrower than the grid are not missed.
    The candidates of each channel (its three largest grid maxima, and the lightly damped poles whose value
    there is at least ``keep`` of the channel's largest sample: a resonance peaks within a few per cent of its
    value at its own frequency) are zoomed ``levels`` times on ``n_zoom`` points, each level 7 times finer:
    from a window of 4 |Re lambda| (or one grid cell) to within 8e-4 |Re lambda| of the peak, a relative
    error of the peak below 1e-6. All channels are evaluated together at each level.

    ``prune`` (not with ``local``, which keeps the tuner's evaluations as they were): each distinct window is
    evaluated once (a pole kept by several channels is one set of points), and after the first level a candidate
    whose best value is below ``prune`` of its channel's best so far is zoomed no further. The later levels lift a
    lone resonance by no more than the first level's sampling leaves: r/(jw - lambda) on a smooth background traces
    a circle as w crosses it, and a sample within 2/7 |Re lambda| of the peak (the first level's half spacing) is
    at least cos(atan(2/7)) = 0.961 of it. A sharper resonance inside a candidate's window is a candidate of its
    own (a lightly damped pole kept by the same rule as without pruning), zoomed in its own window; so pruning at
    :data:`PRUNE` = 0.9 changes a peak by at most the zoom's own accuracy, 1e-6 (tested against ``prune=None``,
    which zooms every candidate: at most 6e-8 relative over the committed results' checks, and 6.5-9x less time in
    this function, ``benchmarks/bench_peaks.py``). With pruning, the surviving candidates are then not zoomed but
    taken to their local maximum by Newton's method on ``d|G_kk|^2/dw`` (:func:`_peak_newton`, the modal sum's
    exact derivatives), each within one first-level sample spacing of its best sample, to a relative 1e-12 in
    frequency; only those it does not converge for are zoomed the remaining levels. The peaks are then exact local
    maxima, never below the zoom's (which falls short of them by up to 7e-9 on the robust schedule's draws).
    ``newton=False`` zooms every level instead (the previous code path).

    With ``local`` each channel's entry is instead the list of its refined local maxima ``(w, |G_kk|)``
    (candidates that converged to one maximum, within 1e-4 in frequency, merged), largest first. Every candidate
    is then refined (no pruning); by the zoom's four levels, or with ``newton`` after its first level by Newton's
    method as above (the tuner's goals pass ``newton=False``: its evaluations stay as they were; the worst-case
    search's rows pass True).
    """
    w = np.geomspace(w_min, w_max, n)
    lam = poles[(poles.imag > 0)]
    zeta = damping_ratios(lam)
    light = lam[(zeta < zeta_light) & (lam.imag >= w_min) & (lam.imag <= w_max)]
    centres = np.concatenate([w, light.imag])
    mag = np.abs(transfer.diagonal(1j * centres))                      # (points, channels)
    n_ch = mag.shape[1]
    cell = np.log(w[1] / w[0])
    half = np.concatenate([cell * w, np.maximum(4 * np.abs(light.real), 1e-9 * light.imag)])
    chan, cand = [], []
    for k in range(n_ch):
        grid = mag[:n, k]
        loc = np.flatnonzero(np.r_[grid[0] > grid[1], (grid[1:-1] >= grid[:-2]) & (grid[1:-1] >= grid[2:]),
                                   grid[-1] > grid[-2]])
        loc = loc[np.argsort(grid[loc])[::-1][:3]]
        pole_idx = n + np.flatnonzero(mag[n:, k] >= keep * mag[:, k].max())
        idx = np.concatenate([loc, pole_idx])
        chan.append(np.full(idx.size, k))
        cand.append(idx)
    chan, cand = np.concatenate(chan), np.concatenate(cand)
    c, h = centres[cand], half[cand]
    best, best_w = mag[cand, chan].copy(), c.copy()
    live = np.arange(cand.size)                                        # the candidates still zoomed
    pruned = prune is not None and not local
    distinct = pruned or (local and newton)            # each distinct window evaluated once
    offsets = np.linspace(-1.0, 1.0, n_zoom)
    for level in range(levels):
        win = np.stack([c[live], h[live]], axis=1)
        windows, which = (np.unique(win, axis=0, return_inverse=True) if distinct else (win, np.arange(live.size)))
        pts = np.clip(windows[:, :1] + windows[:, 1:] * offsets[None, :], w_min, w_max)
        vals = np.abs(transfer.diagonal(1j * pts.ravel())).reshape(pts.shape + (n_ch,))
        which = np.ravel(which)
        got = vals[which, :, chan[live]]                                # (live, n_zoom)
        j = np.argmax(got, axis=1)
        rows = np.arange(live.size)
        c[live], v = pts[which, j], got[rows, j]
        better = v > best[live]
        best[live[better]], best_w[live[better]] = v[better], c[live[better]]
        h[live] = h[live] * 2.0 / (n_zoom - 1)
        if level == 0 and (pruned or (local and newton)):
            if pruned:
                top = np.zeros(n_ch)
                np.maximum.at(top, chan, best)
                live = live[best[live] >= prune * top[chan[live]]]
            if not newton:
                continue
            # Newton's method on d|G|^2/dw from each survivor's best sample, kept within one sample spacing of
            # it; the candidates it does not converge for are zoomed as before
            w_nt, ok = _peak_newton(transfer, best_w[live], chan[live], h[live], w_min, w_max)
            v = np.abs(transfer.diagonal_derivatives(w_nt[ok], chan[live][ok])[0])
            won = live[ok]
            better = v > best[won]
            best[won[better]], best_w[won[better]] = v[better], w_nt[ok][better]
            live = live[~ok]
            if not live.size:
                break
    results = []
    for k in range(n_ch):
        sel = np.flatnonzero(chan == k)
        if local:
            found: list[tuple[float, float]] = []
            for i in sel[np.argsort(best[sel])[::-1]]:
                if all(abs(best_w[i] / w - 1) > 1e-4 for w, _ in found):
                    found.append((float(best_w[i]), float(best[i])))
            results.append(found)
            continue
        i = sel[np.argmax(best[sel])]
        pk, wk = float(best[i]), float(best_w[i])
        results.append(PeakResult(k, pk, 20 * np.log10(pk), wk, wk / (2 * np.pi)))
    return results
