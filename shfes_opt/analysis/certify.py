"""Stability over the continuous speed range, not a grid (issue 20, item 4): a bound on every closed-loop root over
an interval of speed, from the loop at the interval's centre.

For a controller of fixed gains the loop matrix is a polynomial in the spin speed of degree at most two: the
gyroscopic terms are linear in omega, a tracking notch's coefficients linear and quadratic in its frequency, every
other block independent of it. Over ``|omega - omega_m| <= h``

    A(omega) = A_m + d A_1 + d^2 A_2,     d = omega - omega_m,

with ``A_1, A_2`` from the loop at ``omega_m +- h`` (central differences, exact for the quadratic), and the
model's residual at ``omega_m +- h/2`` measured and added to the bound (it is rounding where the quadratic holds;
a notch's kink, where its frequency reaches its floor, shows up as a residual and the interval is split). In the
eigenbasis at the centre (the quarter-turn symmetry blocks' eigenvectors stacked into one basis of the whole
state, so that the blocks' coupling by rounding is bounded too), with left and right eigenvectors ``L, R``
(``L R = I + W``, W the inverse's rounding), ``R^-1 A(omega) R = Lambda + F(d)`` and, entrywise to first order in W,

    |F(d)| <= G = |L| (h |A_1| + h^2 |A_2| + E) |R| + |L A_m R - Lambda| + |W| |L A R| + rounding.

Gershgorin's theorem on ``D^-1 (Lambda + F) D`` (any positive diagonal D: a similarity) puts every eigenvalue of
``A(omega)``, for every omega of the interval, in the union of the discs with centres ``lambda_i + F_ii`` and
radii ``sum_j G_ij d_j / d_i`` (j != i). A disc's centre moves by at most ``h |Re F1_ii| + h^2 |Re F2_ii|`` in
its real part (plus its share of E and of the residual), so the certificate "every root has Re < -rate over the
interval" holds when

    max_i  Re lambda_i + c_i + (G_off d)_i / d_i  <  -rate,        c_i: the centre's real motion bound.

D is chosen as the Perron vector of ``diag(1/s) G_off`` with ``s_i = -rate - Re lambda_i - c_i`` (when every
``s_i > 0``): such a D exists exactly when that matrix's spectral radius is below 1, and the inequality is then
verified with the D found (so the verdict does not rest on the eigenvalue solver). The scaling matters: without
it, a fast real pole at -10450 1/s with ill-conditioned neighbours gives a radius of 45,000 1/s over a 5 rpm
half-width; with it, the 5000 rpm design's intervals hold at -0.45 1/s.

Where the bound does not hold, the interval is halved (``max_depth`` times). The certificate is about the fitted
loop (the state-space model the check linearises); the exact, unfitted eddy response is the grid check's business
(:func:`shfes_opt.system.exact_eddy.exact_verdict`). A gain schedule's interpolated gains are not a polynomial in
speed, and are refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.system.closedloop import ClosedLoop
from shfes_opt.units import RPM

#: Halvings of an interval whose bound does not hold before it is reported as not certified.
MAX_DEPTH = 3
#: Unit roundoff of double precision; products of the bound carry at most ``4 n`` of it (n the state count).
_U = 2.0 ** -53


@dataclass(frozen=True)
class IntervalBound:
    """One interval of speed [rpm] and its bound: ``edge`` is the largest real part any root can have over it
    plus the rate (held when negative), ``depth`` the halvings it took."""

    from_rpm: float
    to_rpm: float
    edge_per_s: float
    depth: int

    @property
    def held(self) -> bool:
        return bool(self.edge_per_s < 0)


@dataclass(frozen=True)
class Certificate:
    """The bound over a range of speed: the intervals (in speed order, those split replaced by their halves)."""

    rate_per_s: float
    intervals: tuple[IntervalBound, ...]

    @property
    def held(self) -> bool:
        return all(iv.held for iv in self.intervals)

    def ranges(self, held: bool = True) -> list[tuple[float, float]]:
        """The merged ranges [rpm] over which the bound holds (or, ``held=False``, does not)."""
        out: list[list[float]] = []
        for iv in self.intervals:
            if iv.held != held:
                continue
            if out and abs(out[-1][1] - iv.from_rpm) <= 1e-9 * max(1.0, iv.from_rpm):
                out[-1][1] = iv.to_rpm
            else:
                out.append([iv.from_rpm, iv.to_rpm])
        return [(a, b) for a, b in out]

    def describe(self) -> str:
        """One line: where every root is certified left of ``-rate``, and where not."""
        what = f"Re < {-self.rate_per_s:g} 1/s" if self.rate_per_s else "Re < 0"
        held = ", ".join(f"{a:g}-{b:g}" for a, b in self.ranges(True)) or "nowhere"
        line = (f"certificate ({what} for every root of the fitted loop, between the grid speeds too): holds over "
                f"{held} rpm ({sum(iv.held for iv in self.intervals)} of {len(self.intervals)} intervals, "
                f"halved at most {max(iv.depth for iv in self.intervals)} times; largest bound "
                f"{max(iv.edge_per_s for iv in self.intervals) - self.rate_per_s:.4g} 1/s)")
        bad = self.ranges(False)
        if bad:
            line += "; not certified over " + ", ".join(f"{a:g}-{b:g}" for a, b in bad) + " rpm"
        return line

    def summary(self) -> dict:
        return {"rate_per_s": self.rate_per_s, "held": self.held,
                "held_rpm": [list(r) for r in self.ranges(True)], "not_held_rpm": [list(r) for r in self.ranges(False)],
                "intervals": [{"from_rpm": iv.from_rpm, "to_rpm": iv.to_rpm, "edge_per_s": iv.edge_per_s,
                               "depth": iv.depth} for iv in self.intervals]}


Blocks = list[tuple[np.ndarray, np.ndarray, np.ndarray]]          # per block: eigenvalues, left (m, n), right (n, m)


def edge(a_m: np.ndarray, a_1: np.ndarray, a_2: np.ndarray, resid: np.ndarray, h: float, blocks: Blocks,
         rate: float = 0.0) -> float:
    """The largest real part any eigenvalue of ``a_m + d a_1 + d^2 a_2 (+ a perturbation entrywise within
    resid)``, ``|d| <= h``, can have, plus ``rate`` (module docstring): negative where the certificate holds.

    The blocks' eigenvectors are stacked into one basis of the whole state (a paired block with its conjugate),
    so that what couples the blocks (the symmetry's rounding) is in the bound too; the left vectors' departure
    from the right ones' inverse, ``W = L R - I``, enters to first order (``R^-1 = (I + W)^-1 L``)."""
    lam = np.concatenate([b[0] for b in blocks])
    left = np.vstack([b[1] for b in blocks])
    right = np.hstack([b[2] for b in blocks])
    n = a_m.shape[0]
    if lam.size != n:
        raise ValueError(f"certify: the blocks hold {lam.size} eigenvalues of a {n}-state loop")
    big = h * np.abs(a_1) + h * h * np.abs(a_2) + resid
    al, ar = np.abs(left), np.abs(right)
    core = left @ a_m @ right
    res = core - np.diag(lam)
    w = np.abs(left @ right - np.eye(n))
    rounding = 4 * n * _U * (al @ (np.abs(a_m) + big) @ ar)
    pert = al @ big @ ar
    inverse = w @ (np.abs(core) + pert)                  # (I + W)^-1 - I ~ -W, on L A(omega) R
    g = pert + np.abs(res) + rounding + inverse
    d1, d2 = _diag(left, a_1, right), _diag(left, a_2, right)
    moved = (h * np.abs(d1.real) + h * h * np.abs(d2.real) + _diag(al, resid, ar) + np.abs(res.diagonal())
             + rounding.diagonal() + inverse.diagonal())
    off = g - np.diag(g.diagonal())
    centre = lam.real + moved
    slack = -rate - centre
    # one similarity D for every disc (the union of one family contains the roots): D = I, or the Perron scaling
    # of the slack-normalised off-diagonal bound where every disc's centre has slack
    worst = float(np.max(centre + off.sum(axis=1)))
    if np.all(slack > 0) and off.any():
        ev, vec = np.linalg.eig(off / slack[:, None])
        d = np.abs(vec[:, int(np.argmax(ev.real))])
        d = np.maximum(d, d.max() * 1e-14)
        worst = min(worst, float(np.max(centre + (off @ d) / d)))
    return worst + rate


def _diag(left: np.ndarray, m: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The diagonal of ``left @ m @ right``."""
    return ((left @ m) * right.T).sum(axis=1)


def certify_function(a_of: Callable[[float], np.ndarray], blocks_of: Callable[[float, np.ndarray], Blocks],
                     speeds_rpm: np.ndarray, rate_per_s: float = 0.0, max_depth: int = MAX_DEPTH) -> Certificate:
    """The certificate of :func:`certify` for any matrix function of speed: ``a_of(omega)`` the matrix at omega
    [rad/s], ``blocks_of(omega, a)`` its eigen-blocks (eigenvalues, left and right eigenvectors). The intervals are
    centred on the grid speeds, reaching halfway to the neighbours (the range's ends exactly)."""
    s = np.asarray(speeds_rpm, float)
    if s.size < 2:
        raise ValueError("certify: needs at least two speeds (a range)")
    mids = 0.5 * (s[1:] + s[:-1])
    lo, hi = np.r_[s[0], mids], np.r_[mids, s[-1]]
    out: list[IntervalBound] = []

    def bound(a: float, b: float, depth: int) -> None:
        wm, h = 0.5 * (a + b) * RPM, 0.5 * (b - a) * RPM
        a_m, a_p, a_n = a_of(wm), a_of(wm + h), a_of(wm - h)
        a_1, a_2 = (a_p - a_n) / (2 * h), (a_p - 2 * a_m + a_n) / (2 * h * h)
        resid = np.maximum(*(np.abs(a_of(wm + t * h / 2) - (a_m + t * h / 2 * a_1 + h * h / 4 * a_2))
                             for t in (-1.0, 1.0)))
        e = edge(a_m, a_1, a_2, 2.0 * resid, h, blocks_of(wm, a_m), rate_per_s)
        if e < 0 or depth >= max_depth:
            out.append(IntervalBound(float(a), float(b), e, depth))
            return
        m = 0.5 * (a + b)
        bound(a, m, depth + 1)
        bound(m, b, depth + 1)

    if np.any(np.diff(s) <= 0):
        raise ValueError("certify: the speeds must increase")
    for a, b in zip(lo, hi):
        bound(float(a), float(b), 0)
    return Certificate(float(rate_per_s), tuple(out))


def certify(cl: ClosedLoop, speeds_rpm: np.ndarray, theta: np.ndarray | None = None, rate_per_s: float = 0.0,
            max_depth: int = MAX_DEPTH) -> Certificate:
    """Bound every root of the closed loop (fitted eddy model) over the whole range of ``speeds_rpm`` [rpm], not
    only at its speeds: the module docstring's certificate that every root has ``Re < -rate_per_s`` on each
    interval about a grid speed, halved ``max_depth`` times where it does not hold. ``theta``: the controller's
    tuning vector (default its own; a schedule's speed-dependent gains are refused)."""
    if callable(theta):
        raise ValueError("certify: a gain schedule's interpolated gains are not a polynomial in speed; the "
                         "certificate covers a controller of fixed gains")

    def a_of(w: float) -> np.ndarray:
        return cl.linearize(w, theta).A

    def blocks_of(w: float, a: np.ndarray) -> Blocks:
        form = modal_form_of(cl, cl.linearize(w, theta))
        out = []
        for blk in form.blocks:
            left, right = blk.Vinv @ blk.Ud.conj().T, blk.Ud @ blk.V
            out.append((blk.lam, left, right))
            if blk.paired:                                  # the conjugate block: conj(U V), conj(V^-1 U^H)
                out.append((blk.lam.conj(), left.conj(), right.conj()))
        return out

    return certify_function(a_of, blocks_of, speeds_rpm, rate_per_s, max_depth)


__all__ = ["MAX_DEPTH", "Certificate", "IntervalBound", "certify", "certify_function", "edge"]
