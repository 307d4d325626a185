"""Stability verdicts on the exact (unfitted) eddy-current response.

The plant carries the eddy currents as a rational fit F_fit of a non-rational response F (fractional or
diffusion, :mod:`shfes_opt.components.eddy`). The exact closed loop is the fitted one with the difference
closed around it: the effective current of Eq. (5) is ``F i = F_fit i + dF i`` with ``dF = F - F_fit`` per
axis, so with ``H(s)`` the fitted loop's transfer from the perturbation ``d_eddy`` to the coil current,

    det(exact characteristic) / det(fitted characteristic) = chi(s) = det(I - dF(s) H(s)).

``chi`` is analytic in the closed right half plane except at the fitted loop's unstable poles (the fractional
response's branch cut lies on the negative real axis; the slab response is entire), ``chi(0) = 1`` (both
responses have unit DC gain) and ``chi -> 1`` as ``|s| -> inf`` (H is strictly proper). By the argument
principle along the imaginary axis,

    exact unstable roots = fitted unstable roots - (change of arg chi(j w), w from -inf to inf) / (2 pi),

a count that needs no root to be found, and no open-loop poles on the imaginary axis (the gyroscopic rotor's)
enter it: the reference is the fitted closed loop, whose poles are known. The rotation symmetry splits chi
into one factor per symmetry block (axial, lateral forward/backward), each counted on its own.

The winding is first sought as a proof that it is zero (:func:`small_gain`): where ``||dF(jw) H(jw)|| < 1`` at
every ``w``, ``det(I - t dF H)`` is nonzero on the whole axis for every ``t`` in [0, 1], so chi winds as the
identity does: not at all, and the exact count is the fitted one. The bound is proven on intervals of the axis,
not sampled: the distances from the loop's poles to an interval bound ``||H||`` there, and the fit's residues
and the fractional model's closed-form derivative bound ``|dF|`` (:meth:`EddyDifference.bound`). The committed
loops' bound is 0.52-0.94 (their ``||dF H||`` itself is about 0.003). Where the bound does not fall below 1 (a
fit that changes the count cannot pass it, nor can a slab model, which it does not cover), chi is sampled
along the axis and its phase followed until every step is below :data:`MAX_PHASE_STEP` (:func:`_winding`).

Then every fitted root below a frequency bound is refined by Newton's method on the exact characteristic
equation. Near a simple fitted root lambda with residue c b^T of H (matrix determinant lemma),

    s - lambda - b^T (I - dF(s) H'(s))^-1 dF(s) c = 0,       H' = H - c b^T / (s - lambda),

started at lambda and solved to machine precision; a root that the eddy channel cannot see (c b^T = 0)
is its own exact root. Roots damped at least :data:`~shfes_opt.numerics.poles.BRANCH_CUT_DAMPING` (0.9) are
not refined: no floor binds there, and the nearly real ones are the fit's stand-ins for the fractional model's
branch cut, which have no exact counterpart (Newton walks them onto the cut); the count above covers them all.
The reported exact maximum real part is therefore over the isolated roots: the cut itself reaches the origin
(the fractional response relaxes with a power-law tail, not an exponential).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS
from shfes_opt.components.eddy import EddyFit, model_response
from shfes_opt.numerics.modal import ModalForm, ModalTransfer, resolvent
from shfes_opt.numerics.poles import oscillatory, sorted_poles
from shfes_opt.system.closedloop import LinearClosedLoop

#: Phase step [rad] between neighbouring samples of chi below which the count trusts the principal value.
MAX_PHASE_STEP = 0.5
NEWTON_TOL = 1e-11
NEWTON_MAX_IT = 15
#: :func:`small_gain`'s log-spaced intervals per decade and its rounds of splitting those that fail.
SMALL_GAIN_PER_DECADE = 35
SMALL_GAIN_ROUNDS = 6


class EddyDifference:
    """dF(s) = F(s) - F_fit(s) per axis, from the fits' pole-residue data and the exact model's parameters."""

    def __init__(self, fits: dict[str, EddyFit]):
        self._axis = np.array([GROUPS.index(g) for g in AXIS_GROUPS])
        self._grids: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._data = []
        for g in GROUPS:
            fit = fits[g]
            if fit.order:
                lam, v = np.linalg.eig(fit.A)
                res = (fit.C @ v)[0] * np.linalg.solve(v, fit.B)[:, 0]
            else:
                lam, res = np.zeros(0, complex), np.zeros(0, complex)
            self._data.append((fit.kind, fit.params.model_parameters(), lam, res, float(fit.D[0, 0])))

    @property
    def trivial(self) -> bool:
        return all(kind == "none" for kind, *_ in self._data)

    @property
    def boundable(self) -> bool:
        """Whether :meth:`bound` applies: every group's exact model fractional (with alpha <= 1) or none."""
        return all(kind == "none" or (kind == "fractional" and 0 < par["alpha"] <= 1)
                   for kind, par, *_ in self._data)

    def grid_bound(self, lo: float, hi: float, intervals: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The intervals ``[0, 10^lo]``, ``intervals`` log-spaced ones up to ``10^hi`` and ``[10^hi, inf)``
        [rad/s], and :meth:`bound` on them, ``(a, b, bound)``; kept for the next call with the same grid."""
        key = (float(lo), float(hi), int(intervals))
        if key not in self._grids:
            edges = np.logspace(lo, hi, intervals + 1)
            a, b = np.r_[0.0, edges[:-1], edges[-1]], np.r_[edges[0], edges[1:], np.inf]
            self._grids[key] = (a, b, self.bound(a, b))
        return self._grids[key]

    def bound(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Upper bounds of ``max_axes |dF(jw)|`` over each interval ``0 <= a <= w <= b <= inf`` [rad/s].

        Per group, with ``F = 1/(1 + u)``, ``u = (s/w_c)^alpha``, ``x = |u| = (w/w_c)^alpha`` on the axis, where
        ``|1 + u|^2 = 1 + x^2 + 2 x cos(alpha pi/2) >= max(1, x)^2`` (alpha <= 1), and the fit
        ``F_fit = d + sum_p r_p / (s - p)``, ``dist_p`` the least distance from ``p`` to the interval (on the
        imaginary axis):

        * a finite interval: ``|dF(jm)| + (b - a)/2 (sup |F'| + sup |F_fit'|)``, ``m`` its midpoint, with
          ``|F'(jw)| = alpha x / (w |1 + u|^2) <= alpha min(x, 1/x) / w`` and ``|F_fit'| <= sum |r_p| / dist_p^2``;
        * from 0 (both responses have unit DC gain): ``|F - 1| <= min(x, 1)`` plus ``|F_fit(jw) - F_fit(0)| <=
          b sum |r_p| / dist_p^2``;
        * to infinity: ``|F| <= 1 / max(1, x)`` plus ``|F_fit| <= |d| + sum |r_p| / dist_p``.
        """
        a, b = np.asarray(a, float), np.asarray(b, float)
        low, high = a <= 0, ~np.isfinite(b)
        mid = np.where(low | high, 1.0, 0.5 * (a + b))
        out = np.zeros(a.size)
        for kind, par, lam, res, d in self._data:
            dist = np.hypot(lam.real[None, :], np.maximum.reduce([np.zeros((a.size, lam.size)),
                                                                  a[:, None] - lam.imag[None, :],
                                                                  lam.imag[None, :] - b[:, None]]))
            with np.errstate(divide="ignore", invalid="ignore"):
                slope_fit = (np.abs(res)[None, :] / dist**2).sum(axis=1)
                size_fit = np.abs(d) + (np.abs(res)[None, :] / dist).sum(axis=1)
            if kind == "fractional":
                wc, alpha = 2 * np.pi * par["fc_hz"], par["alpha"]
                xa, xb = (a / wc) ** alpha, np.where(high, np.inf, b / wc) ** alpha
                with np.errstate(divide="ignore", invalid="ignore"):
                    slope = alpha * np.minimum(xb, 1.0 / xa) / a
                f_low, f_high = np.minimum(xb, 1.0), 1.0 / np.maximum(1.0, xa)
            else:                                                   # none: F = 1
                slope, f_low, f_high = np.zeros(a.size), np.zeros(a.size), np.ones(a.size)
            at_mid = np.abs(model_response(kind, par, 1j * mid) - ((res / (1j * mid[:, None] - lam)).sum(axis=1) + d))
            g = np.where(low, f_low + np.where(high, np.inf, b) * slope_fit,
                         np.where(high, f_high + size_fit, at_mid + 0.5 * (b - a) * (slope + slope_fit)))
            out = np.maximum(out, np.where(np.isnan(g), np.inf, g))
        return out

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """dF at complex points ``s``, shape ``(len(s), 5)``."""
        s = np.atleast_1d(np.asarray(s, complex))
        cols = [model_response(kind, par, s) - ((res / (s[:, None] - lam)).sum(axis=1) + d)
                for kind, par, lam, res, d in self._data]
        return np.stack(cols, axis=1)[:, self._axis]


#: The last few plants' :class:`EddyDifference`, by their fits' dict (held, so that its id stays its own).
_DIFFERENCES: dict[int, tuple[dict, EddyDifference]] = {}


def eddy_difference(fits: dict[str, EddyFit]) -> EddyDifference:
    """The :class:`EddyDifference` of a plant's eddy fits, made once and kept for the plant's next speeds (and the
    bounds it keeps with it); the last 8 plants' are kept."""
    hit = _DIFFERENCES.get(id(fits))
    if hit is not None and hit[0] is fits:
        return hit[1]
    out = EddyDifference(fits)
    _DIFFERENCES[id(fits)] = (fits, out)
    while len(_DIFFERENCES) > 8:
        _DIFFERENCES.pop(next(iter(_DIFFERENCES)))
    return out


@dataclass(frozen=True)
class ExactEddyResult:
    """Exact-eddy verdict at one speed.

    ``unstable_count`` comes from the argument principle (all frequencies); ``max_real_part`` is the largest
    real part of the refined roots below ``f_cap_hz`` and of the fitted roots above it (left as fitted).
    """

    speed_rpm: float
    unstable_count: int
    max_real_part: float
    fitted_unstable_count: int
    fitted_max_real_part: float
    roots: np.ndarray
    fitted_roots: np.ndarray
    n_unrefined: int
    f_cap_hz: float

    @property
    def agrees(self) -> bool:
        """Whether fitted and exact responses give the same stability verdict."""
        return (self.unstable_count > 0) == (self.fitted_unstable_count > 0)

    @property
    def consistent(self) -> bool:
        """Whether the root count and the refined roots tell the same story."""
        return (self.unstable_count > 0) == (self.max_real_part >= 0)

    def to_dict(self) -> dict:
        return {"exact_eddy_max_real_part": float(self.max_real_part),
                "exact_eddy_unstable_count": int(self.unstable_count),
                "fitted_max_real_part": float(self.fitted_max_real_part),
                "fitted_unstable_count": int(self.fitted_unstable_count),
                "exact_eddy_agrees": self.agrees, "exact_eddy_refined_below_hz": self.f_cap_hz,
                "exact_eddy_unrefined_roots": int(self.n_unrefined)}


class _Block:
    """The eddy channel of one symmetry block: H_b(s) (d_eddy -> i_coil) and dF(s) on the five axes."""

    def __init__(self, tr: ModalTransfer, k: int, delta_f: EddyDifference):
        self.lam = tr.form.blocks[k].lam
        self.cm, self.bm = tr.cm[k], tr.bm[k]                 # (5, m), (m, 5)
        self.paired = tr.form.blocks[k].paired
        self.delta_f = delta_f
        self.weight = np.linalg.norm(self.cm, axis=0) * np.linalg.norm(self.bm, axis=1)
        # The block's channels: an orthonormal basis E of the range of its output map (2 complex lateral
        # channels, tilt and radial, in the j block; the axial one in the axisymmetric block). Where dF maps
        # that range into itself (the symmetry makes it so), det(I - dF H) = det(I_r - E^H dF E X R Y) with
        # X = E^H C, Y = B E (Sylvester): r x r instead of 5 x 5.
        u, sv, _ = np.linalg.svd(self.cm, full_matrices=False)
        r = int(np.sum(sv > 1e-10 * max(float(sv.max()), 1e-300))) if sv.size else 0
        e = u[:, :r]
        probe = self.delta_f(np.array([1j]))[0] + 0.5                        # any diagonal with distinct groups
        if 0 < r < 5 and np.abs(probe[:, None] * e - e @ (e.conj().T @ (probe[:, None] * e))).max() > 1e-9:
            e, r = np.eye(5, dtype=complex), 5                               # not invariant: the full 5 x 5
        self._e, self._x, self._y = e, e.conj().T @ self.cm, self.bm @ e
        self._ee = (e.conj()[:, :, None] * e[:, None, :]).reshape(5, -1)    # E^H diag(.) E as one product
        # H(s) = sum_m x_m y_m^T / (s - lambda_m): one matrix product with the residues x_m y_m^T as rows
        # (m, r*r), and the full 5 x 5 residues (m, 25) for the roots' refinement
        self._xy = _residues(self._x, self._y)
        self._cb = _residues(self.cm, self.bm)

    def chi(self, s: np.ndarray) -> np.ndarray:
        """det(I - dF(s) H_b(s)) at complex points ``s``."""
        s = np.atleast_1d(s)
        r = self._e.shape[1]
        h = (resolvent(s, self.lam) @ self._xy).reshape(s.size, r, r)
        dfe = (self.delta_f(s) @ self._ee).reshape(s.size, r, r)
        return _det(np.eye(r)[None] - dfe @ h)

    def _residual(self, s: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """s - lambda_i - b_i^T (I - dF H'_i)^-1 dF c_i for the roots ``idx`` at their points ``s``."""
        with np.errstate(divide="ignore", invalid="ignore"):
            r = resolvent(s, self.lam)
        r[np.arange(idx.size), idx] = 0.0                        # H'_i: H without root i's own term
        h = (r @ self._cb).reshape(s.size, 5, 5)
        df = self.delta_f(s)
        m = np.eye(5)[None] - df[:, :, None] * h
        y = np.linalg.solve(m, (df * self.cm[:, idx].T)[:, :, None])[:, :, 0]
        return s - self.lam[idx] - np.einsum("kp,kp->k", self.bm[idx, :], y)

    def refine(self, idx: np.ndarray) -> np.ndarray:
        """Exact roots near the fitted roots ``idx``, all at once (NaN where it fails to converge).

        Chord iterations: Newton's steps with the derivative of the residual taken once, at the fitted root (by
        central differences), and taken again for the roots whose step did not shrink at least tenfold. The
        residual's derivative is ``1 - d/ds (eddy term)``, within a few per cent of 1 over a root's whole move,
        so a chord step gains two or more digits: a step costs one residual, against three for Newton's.
        """
        s = self.lam[idx].astype(complex)
        scale = np.maximum(np.abs(s), 1.0)
        todo = np.ones(idx.size, bool)
        dr = np.ones(idx.size, complex)
        stale = np.ones(idx.size, bool)                     # the roots whose derivative is (re)taken this step
        last = np.full(idx.size, np.inf)
        for _ in range(NEWTON_MAX_IT):
            if not todo.any():
                break
            k, sk = idx[todo], s[todo]
            fresh = stale[todo]
            if fresh.any():
                hk = 1e-7 * scale[todo][fresh]
                kf, sf = k[fresh], sk[fresh]
                both = self._residual(np.concatenate([sf + hk, sf - hk]), np.concatenate([kf, kf]))
                d = dr[todo]
                d[fresh] = (both[:kf.size] - both[kf.size:]) / (2 * hk)
                dr[todo] = d
            step = self._residual(sk, k) / dr[todo]
            s[todo] = sk - step
            size = np.abs(step)
            done = size < NEWTON_TOL * scale[todo]
            slow = ~done & (size > 0.1 * last[todo])
            last[todo] = size
            where = np.flatnonzero(todo)
            stale[:] = False
            stale[where[slow]] = True
            todo[where[done]] = False
        s[todo | ~np.isfinite(s)] = np.nan
        return s


def _det(m: np.ndarray) -> np.ndarray:
    """Determinants of a stack of square matrices ``(n, r, r)``: in closed form for r <= 2 (the symmetry blocks'
    channels: a batched LU costs 30x as much there)."""
    r = m.shape[-1]
    if r == 1:
        return m[:, 0, 0]
    if r == 2:
        return m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    return np.linalg.det(m)


def _residues(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mode m's residue x[:, m] y[m, :] flattened as row m: ``(m, p*q)``."""
    return (x.T[:, :, None] * y[:, None, :]).reshape(x.shape[1], -1)


def small_gain(block: _Block, w_max: float, symmetric: bool, per_decade: int = SMALL_GAIN_PER_DECADE,
               rounds: int = SMALL_GAIN_ROUNDS) -> float:
    """The largest bound of ``||dF(jw) H_b(jw)||`` over the imaginary axis (``w >= 0`` for a real block, both
    signs for the paired one), proven interval by interval; below 1 it proves chi's winding zero.

    On an interval ``I`` of the axis, ``||E^H dF E H_b|| <= max |dF| sum_m |x_m| |y_m| / dist(lambda_m, jI)``
    (``max |dF|`` from :meth:`EddyDifference.bound`, the distances exact), over ``per_decade`` log-spaced
    intervals a decade from the whole decade below ``w_lo`` to the one above ``w_max``, and the two tails; an
    interval whose bound is not below 1 is split in two, ``rounds`` times at most. If ``||dF H|| < 1`` everywhere
    on the axis, ``det(I - t dF H)`` is nonzero for every ``t`` in [0, 1], so chi's winding equals that of
    ``t = 0``: zero (homotopy).
    """
    lam = block.lam
    ww = lam[np.isfinite(lam)]
    # whole decades, so that the intervals (and dF's bounds on them, kept by the EddyDifference) are the same
    # from speed to speed
    lo = np.floor(np.log10(max(float(np.abs(ww).min()) * 1e-3, 1e-6)))
    hi = np.ceil(np.log10(w_max))
    a, b, df = block.delta_f.grid_bound(lo, hi, int(per_decade * (hi - lo)))
    gain = np.linalg.norm(block._x, axis=0) * np.linalg.norm(block._y, axis=1)      # |x_m| |y_m|
    worst = 0.0
    for round_ in range(rounds + 1):
        if round_:
            df = block.delta_f.bound(a, b)
        hb = _h_bound(lam, gain, a, b)
        if not symmetric:                                   # the paired block: the negative half, [-b, -a]
            hb = np.maximum(hb, _h_bound(lam, gain, -b, -a))
        prod = df * hb
        ok = prod < 1.0
        worst = max(worst, float(prod[ok].max(initial=0.0)))
        if ok.all():
            return worst
        split = ~ok
        if (split & ((a <= 0) | ~np.isfinite(b))).any():
            return float("inf")                             # a tail is not split: the bound fails
        m = np.sqrt(a[split] * b[split])
        a, b = np.concatenate([a[split], m]), np.concatenate([m, b[split]])
    return float("inf")


def _h_bound(lam: np.ndarray, gain: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum_m gain_m / dist(lambda_m, j[a, b])`` per interval (an upper bound of ``||H_b(jw)||`` there)."""
    gap = np.maximum(np.maximum(a[:, None] - lam.imag[None, :], lam.imag[None, :] - b[:, None]), 0.0)
    with np.errstate(divide="ignore"):
        return (gain[None, :] / np.hypot(lam.real[None, :], gap)).sum(axis=1)


def _winding(block: _Block, w_max: float, symmetric: bool) -> float:
    """Change of arg chi(jw) / (2 pi) over w in (-w_max, w_max), refined until every step is small."""
    lam = block.lam
    ww = lam[np.isfinite(lam)]
    w_lo = max(float(np.abs(ww).min()) * 1e-3, 1e-6)
    base = np.geomspace(w_lo, w_max, 600)
    # dense points around each lightly damped pole: chi varies on the scale |Re lambda| there
    sharp = np.abs(lam.real) < 0.05 * np.abs(lam.imag)
    near = np.abs(lam.imag[sharp])[:, None] + np.abs(lam.real[sharp])[:, None] * np.linspace(-6, 6, 13)[None, :]
    pos = np.unique(np.concatenate([[0.0], base, near.ravel()[near.ravel() > 0]]))
    w = pos if symmetric else np.unique(np.concatenate([-pos[::-1], pos]))
    val = block.chi(1j * w)
    for _ in range(40):
        step = np.angle(val[1:] / val[:-1])
        bad = np.flatnonzero(np.abs(step) > MAX_PHASE_STEP)
        if bad.size == 0:
            break
        mid = 0.5 * (w[bad] + w[bad + 1])
        w = np.insert(w, bad + 1, mid)
        val = np.insert(val, bad + 1, block.chi(1j * mid))
    else:
        raise RuntimeError("exact-eddy count: the phase of chi(jw) could not be resolved")
    turns = np.angle(val[1:] / val[:-1]).sum() / (2 * np.pi)
    return 2 * turns if symmetric else turns


def exact_verdict(lin: LinearClosedLoop, form: ModalForm, fits: dict[str, EddyFit] | EddyDifference,
                  speed_rpm: float, f_cap_hz: float = 1000.0, prove: bool = True) -> ExactEddyResult:
    """Exact-eddy root count and refined roots of a linear closed loop (see the module docstring); ``fits`` the
    plant's eddy fits (their :func:`eddy_difference`, kept from speed to speed) or an :class:`EddyDifference`.
    ``prove=False`` counts by the sampled winding alone, without trying :func:`small_gain` first."""
    delta_f = fits if isinstance(fits, EddyDifference) else eddy_difference(fits)
    tr = form.transfer(lin.C["i_coil"], lin.B[:, lin.input_slice("d_eddy")])
    fitted = form.poles()
    w_max = 1e3 * max(float(np.abs(fitted).max()), 1.0)
    count, roots, n_unrefined = 0.0, [], 0
    for k, blk in enumerate(form.blocks):
        b = _Block(tr, k, delta_f)
        mult = 2 if blk.paired else 1
        lam = blk.lam
        visible = b.weight > 1e-12 * max(float(b.weight.max()), 1e-300)
        if delta_f.trivial or not visible.any():
            count += mult * int(np.sum(lam.real > 0))
            exact = lam
        else:
            proven = prove and delta_f.boundable and small_gain(b, w_max, symmetric=not blk.paired) < 1.0
            turns = 0.0 if proven else _winding(b, w_max, symmetric=not blk.paired)
            count += mult * (int(np.sum(lam.real > 0)) - turns)
            real = np.abs(lam.imag) <= 1e-9 * np.abs(lam)
            refine = visible & (np.abs(lam) <= 2 * np.pi * f_cap_hz) & (blk.paired | (lam.imag >= 0) | real)
            cut = refine & ~oscillatory(lam)          # near the branch cut, heavily damped (Newton walks them onto it)
            refine &= ~cut
            new = b.refine(np.flatnonzero(refine))
            n_unrefined += int(cut.sum() + np.isnan(new).sum())
            keep = ~refine & ~cut & (blk.paired | (lam.imag >= 0) | real)   # unseen or above the cap: as fitted
            exact = np.concatenate([lam[keep], new[np.isfinite(new)]])
            if not blk.paired:                                     # restore the conjugates of the upper half
                exact = np.concatenate([exact, exact[exact.imag > 1e-9 * np.abs(exact)].conj()])
        roots.append(np.concatenate([exact, exact.conj()]) if blk.paired else exact)
    roots = np.concatenate(roots)
    n_count = int(round(count))
    if abs(count - n_count) > 1e-6:
        raise RuntimeError(f"exact-eddy count: non-integer winding {count}")
    return ExactEddyResult(float(speed_rpm), n_count, float(roots.real.max()), int(np.sum(fitted.real > 0)),
                           float(fitted.real.max()), sorted_poles(roots), fitted,
                           n_unrefined, float(f_cap_hz))
