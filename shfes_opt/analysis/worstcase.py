"""The worst plant of an uncertainty box, searched: corners of the box, then a local NLP with exact gradients
(issue 17, item 2).

The search maximises each *row* of a vector of goal values ``g(x, speed)`` over the box ``lo <= x <= hi`` of the
uncertain parameters ``x``, speed by speed of a grid; a row is met where ``g <= 0`` (the tuning goals' own
normalisation: :mod:`shfes_opt.tuning.goals`). It is generic in ``g``: an *evaluator* is any callable
``evaluate(x, speed_rpm) -> (values (r,), gradients (r, p))``; :class:`LoopRows` is the one for a closed loop
with the uncertain parameters as symbolic inputs (:mod:`shfes_opt.system.parametric`), whose gradients are exact
(CasADi Jacobians of the loop's matrices, eigenvalue and frequency-response derivatives of
:mod:`shfes_opt.tuning.derivatives`).

For each row, in three stages:

1. **Nominal**: every speed of the grid at the nominal point; the row's worst speed.
2. **Corners**: at that speed, the row's gradient ranks the parameters by ``|dg/dx_j| (hi_j - lo_j)``, its
   first-order reach; the ``2^k`` corners of the ``k`` most influential parameters (the others at the end their
   gradient's sign points to) are evaluated, the worst is re-swept over the grid for its own worst speed. The box
   has 2^26 corners: this screens the ones a first-order model calls worst, not all.
3. **Local NLP**: from the worst corner, L-BFGS-B (box bounds, the exact gradient) maximises the row at that speed
   (with a guard row, SLSQP keeps the guard met: :func:`search`); where the optimum's worst speed of the grid
   moves, once more from there.
4. **Pooling**: every row then takes the worst over all the rows' plants, each swept over the grid (a plant found
   for one goal may be worse for another: the searches are local).

A local search finds *a* bad plant, not the worst: every value it reports is a lower bound on the worst case over
the box (the row's true maximum may be larger, at a plant it did not reach). What it does give is a plant, which
the verification then checks over the whole claimed range at every speed with the plant rebuilt from its model
file (:func:`shfes_opt.workflows.worstcase.worst_case`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from shfes_opt.analysis.metrics import (
    RIGID_BODY_SHARE,
    modal_form_of,
    physical_pole_sets,
    rotor_shares,
)
from shfes_opt.numerics.poles import damping_ratios, oscillatory
from shfes_opt.tuning.derivatives import LoopDerivatives, eigen_vectors
from shfes_opt.tuning.goals import (
    AmplifierHeadroom,
    CaseEval,
    Goal,
    MaxSensitivity,
    MinDamping,
    MinDecay,
)
from shfes_opt.units import RPM

Evaluator = Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]]

#: Parameters whose corners are combined in the corner stage (2^4 = 16 corners per row and speed): the first-order
#: reach of the fifth is, in the default box, a fraction of the first four's (see the report's ``ranked`` keys).
SCREEN_KEYS = 4
#: L-BFGS-B iterations of one local search (each one evaluation or a few at one speed).
LOCAL_ITERATIONS = 25
#: A pole's eigenvalue derivative is formed only where its weight in a goal's Kreisselmeier-Steinhauser maximum,
#: ``exp(rho (v - v_max))``, is at least ``exp(-KS_CUT)`` (e^-36 = 2e-16: below double precision's resolution of
#: the sum); the others' weights vanish in the gradient, and the contraction of every pole in 26 parameters was
#: 70 % of an evaluation.
KS_CUT = 36.0


@dataclass(frozen=True)
class RowWorst:
    """The worst plant found for one row: its point ``x``, speed and value, with the stages' values beside.

    ``value`` is a lower bound on the row's maximum over the box (at the grid's speeds), found by ``stage``
    ("nominal", "corner", "local", or "pooled": on the plant another row's search found, ``found_by``);
    ``ranked`` the parameters' indices by first-order reach at the nominal point, most first.
    """

    name: str
    x: np.ndarray
    speed_rpm: float
    value: float
    stage: str
    nominal_value: float
    nominal_speed_rpm: float
    corner_value: float
    corner_x: np.ndarray
    corner_speed_rpm: float
    ranked: tuple[int, ...]
    local_message: str = ""
    found_by: str = ""                #: stage "pooled": the row whose search found this plant


@dataclass
class _Cache:
    """Evaluations by (point, speed): the stages revisit points (the nominal, shared corners).

    Most of the search compares values only (the sweeps over speed, the corners, the pooling): where the evaluator
    has a ``values(x, speed_rpm) -> values (r,)`` method (:class:`LoopRows`: no derivative formed), :meth:`value`
    uses it; the gradient is formed only where the local NLP and the corner ranking ask for it. ``count`` counts
    every evaluation, ``gradients`` those with the gradient."""

    evaluate: Evaluator
    store: dict = field(default_factory=dict)
    values_store: dict = field(default_factory=dict)
    count: int = 0
    gradients: int = 0

    @staticmethod
    def _key(x: np.ndarray, rpm: float) -> tuple:
        return tuple(np.round(np.asarray(x, float), 15)), float(rpm)

    def __call__(self, x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
        key = self._key(x, rpm)
        if key not in self.store:
            self.count += key not in self.values_store
            self.gradients += 1
            v, g = self.evaluate(np.asarray(x, float), float(rpm))
            self.store[key] = (np.asarray(v, float), np.asarray(g, float))
        return self.store[key]

    def value(self, x: np.ndarray, rpm: float) -> np.ndarray:
        """The rows' values alone (the gradient's evaluation where it is stored)."""
        key = self._key(x, rpm)
        if key in self.store:
            return self.store[key][0]
        values = getattr(self.evaluate, "values", None)
        if values is None:
            return self(x, rpm)[0]
        if key not in self.values_store:
            self.count += 1
            self.values_store[key] = np.asarray(values(np.asarray(x, float), float(rpm)), float)
        return self.values_store[key]

    def sweep(self, x: np.ndarray, speeds: np.ndarray, row: int, guard: int | None = None) -> tuple[float, float]:
        """The row's largest value over the speeds and its speed; with a ``guard`` row, over the speeds where
        the guard is met (NaN, and the first speed, where it is met nowhere)."""
        ev = [self.value(x, s) for s in speeds]
        vals = np.array([v[row] if guard is None or v[guard] <= 0 else -np.inf for v in ev])
        if not np.isfinite(vals).any():
            return float("nan"), float(speeds[0])
        k = int(np.argmax(vals))
        return float(vals[k]), float(speeds[k])

    def met(self, x: np.ndarray, rpm: float, guard: int | None) -> bool:
        return guard is None or self.value(x, rpm)[guard] <= 0


def corner_points(grad: np.ndarray, lo: np.ndarray, hi: np.ndarray, nominal: np.ndarray,
                  k: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """The ``2^k`` corners of the ``k`` parameters of largest first-order reach ``|grad_j| (hi_j - lo_j)``, every
    other parameter at the end ``sign(grad_j)`` points to (nominal where the gradient is zero), and the ranking
    of all parameters by reach (most first). Shape ``(2^k, p)``."""
    reach = np.abs(grad) * (hi - lo)
    ranked = tuple(int(j) for j in np.argsort(-reach, kind="stable"))
    base = np.where(grad > 0, hi, np.where(grad < 0, lo, nominal))
    chosen = [j for j in ranked[:k] if reach[j] > 0]
    out = np.tile(base, (2 ** len(chosen), 1))
    for i in range(out.shape[0]):
        for b, j in enumerate(chosen):
            out[i, j] = hi[j] if (i >> b) & 1 else lo[j]
    return out, ranked


def _local(cache: _Cache, row: int, x0: np.ndarray, rpm: float, lo: np.ndarray, hi: np.ndarray,
           max_iter: int, guard: int | None = None) -> tuple[np.ndarray, str]:
    """Maximise one row at one speed from ``x0`` over the box, on the unit box with the exact gradient:
    L-BFGS-B, or with a ``guard`` row kept met (``g_guard <= 0``) SLSQP."""
    span = np.where(hi > lo, hi - lo, 1.0)
    free = hi > lo

    def point(u: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[free] = lo[free] + np.clip(u, 0.0, 1.0) * span[free]
        return x

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = cache(point(u), rpm)
        return -float(v[row]), -(g[row][free] * span[free])

    u0 = (x0[free] - lo[free]) / span[free]
    bounds = [(0.0, 1.0)] * int(free.sum())
    if guard is None:
        res = minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": max_iter})
    else:
        con = {"type": "ineq", "fun": lambda u: -float(cache.value(point(u), rpm)[guard]),
               "jac": lambda u: -(cache(point(u), rpm)[1][guard][free] * span[free])}
        res = minimize(fun, u0, jac=True, method="SLSQP", bounds=bounds, constraints=[con],
                       options={"maxiter": max_iter})
    x = point(res.x)
    # the optimiser may end on a point no better than its start (a corner already at a local maximum), or,
    # with a guard, outside it (SLSQP's iterates need not be feasible)
    if cache.value(x, rpm)[row] < cache.value(x0, rpm)[row] or not cache.met(x, rpm, guard):
        x = x0.copy()
    return x, str(res.message)


def search(evaluate: Evaluator, names: tuple[str, ...] | list[str], lo: np.ndarray, hi: np.ndarray,
           nominal: np.ndarray, speeds_rpm: np.ndarray, *, screen_keys: int = SCREEN_KEYS,
           max_iter: int = LOCAL_ITERATIONS, rows: tuple[int, ...] | None = None, guard: int | None = None,
           progress: Callable[[str], None] | None = None) -> tuple[list[RowWorst], int]:
    """The worst plant found for each row (module docstring), and the number of evaluations made.

    Parameters
    ----------
    evaluate
        ``evaluate(x, speed_rpm) -> (values (r,), gradients (r, p))``, rows met at ``<= 0``.
    names
        The r rows' names.
    lo, hi, nominal
        The box and its nominal point, shape (p,).
    speeds_rpm
        The grid of speeds the worst speed is sought on [rpm].
    rows
        The rows to search (default: all).
    guard
        A row every other row is searched subject to (``g_guard <= 0``): the decay rate, so that the
        sensitivity and amplitude rows are searched over plants the loop keeps stable (on an unstable loop they
        have no meaning, and a search for them runs to a pole on the imaginary axis). The guard row itself is
        searched unguarded; a row whose every corner breaks the guard keeps the nominal plant.
    """
    lo, hi, nominal = (np.asarray(a, float) for a in (lo, hi, nominal))
    speeds = np.asarray(speeds_rpm, float)
    cache = _Cache(evaluate)
    out = []
    for r in (range(len(names)) if rows is None else rows):
        g = None if r == guard else guard
        v0, s0 = cache.sweep(nominal, speeds, r, g)
        corners, ranked = corner_points(cache(nominal, s0)[1][r], lo, hi, nominal, screen_keys)
        vals = [cache.value(c, s0)[r] if cache.met(c, s0, g) else -np.inf for c in corners]
        cx = corners[int(np.argmax(vals))] if np.isfinite(vals).any() else nominal
        cv, cs = cache.sweep(cx, speeds, r, g)
        x, s, message = cx, cs, ""
        for _ in range(2):                       # the optimum's worst speed may move: once more from there
            x, message = _local(cache, r, x, s, lo, hi, max_iter, g)
            v, s_new = cache.sweep(x, speeds, r, g)
            if s_new == s:
                break
            s = s_new
        v, s = cache.sweep(x, speeds, r, g)
        stages = [t for t in ((v0, "nominal", nominal, s0), (cv, "corner", cx, cs), (v, "local", x, s))
                  if np.isfinite(t[0])]
        best = max(stages, key=lambda t: t[0]) if stages else (float("nan"), "nominal", nominal, s0)
        out.append(RowWorst(name=names[r], x=best[2].copy(), speed_rpm=best[3], value=best[0], stage=best[1],
                            nominal_value=v0, nominal_speed_rpm=s0, corner_value=cv, corner_x=cx.copy(),
                            corner_speed_rpm=cs, ranked=ranked, local_message=message))
        if progress is not None:
            progress(f"{names[r]}: nominal {v0:+.4g} at {s0:g} rpm, corner {cv:+.4g} at {cs:g} rpm, "
                     f"local {v:+.4g} at {s:g} rpm ({cache.count} evaluations so far, {cache.gradients} with "
                     "the gradient)")
    # Pooling: a plant found for one row may be worse for another (the searches are local); every row takes the
    # worst over all the plants found, each swept over the grid (stage "pooled", from the row named in `found_by`).
    pooled = []
    for w in out:
        r = list(names).index(w.name)
        g = None if r == guard else guard
        best = (w.value, w.x, w.speed_rpm, "")
        for other in out:
            if other is w:
                continue
            v, sp = cache.sweep(other.x, speeds, r, g)
            if np.isfinite(v) and v > best[0]:
                best = (v, other.x, sp, other.name)
        pooled.append(w if not best[3] else dataclasses.replace(
            w, value=best[0], x=best[1].copy(), speed_rpm=best[2], stage="pooled", found_by=best[3]))
    if progress is not None:
        for w in pooled:
            if w.stage == "pooled":
                progress(f"{w.name}: {w.value:+.4g} at {w.speed_rpm:g} rpm on the plant found for {w.found_by}")
    return pooled, cache.count


class LoopRows:
    """The spec's goals as search rows, for a closed loop whose tuning vector is ``[controller theta; x]``
    (a :class:`~shfes_opt.system.parametric.ParametricLoop`): values met at ``<= 0`` and their exact gradients
    with respect to ``x``.

    The rows are the goals' own (:mod:`shfes_opt.tuning.goals`: the damping floors, the decay, the three groups'
    sensitivity peaks, the amplifier voltage, current and DAC amplitudes), with the sensitivity rows made
    ``KS peak / peak limit - 1`` (the tuner subtracts its epigraph variable instead), their peaks refined by
    Newton's method (``MaxSensitivity(newton=True)``: exact local maxima, where the tuner's zoom stops within
    1e-6 of them). :meth:`values` gives the same values without any derivative.
    """

    def __init__(self, loop, theta_of_rpm: Callable[[float], np.ndarray], goals: tuple[Goal, ...],
                 selective: bool = True):
        self.selective = selective
        self.loop = loop
        self.theta_of_rpm = theta_of_rpm
        self.goals = tuple(dataclasses.replace(g, newton=True) if isinstance(g, MaxSensitivity) else g
                           for g in goals)
        self.deriv = LoopDerivatives(loop.cl, wrt=slice(loop.n_controller_theta, None))   # d/dx alone
        self.names = tuple(n for g in goals for n in g.names())

    def _case(self, x: np.ndarray, rpm: float, gradient: bool) -> CaseEval:
        th = self.loop.theta(self.theta_of_rpm(rpm), x)
        omega = rpm * RPM
        lin = self.loop.cl.linearize(omega, th)
        d = self.deriv(omega, th) if gradient else None
        ev = CaseEval(f"x @ {rpm:g} rpm", rpm, self.loop.cl, lin, modal_form_of(self.loop.cl, lin), d,
                      self.deriv.n_theta if gradient else 0)
        if gradient and self.selective:
            ev._dlam = weighted_eigen_derivatives(ev, self.goals)
        return ev

    def _rows(self, ev: CaseEval) -> tuple[np.ndarray, np.ndarray]:
        vals, grads = [], []
        for goal in self.goals:
            v, g = goal.evaluate(ev)
            if isinstance(goal, MaxSensitivity):
                v, g = v / goal.peak - 1.0, g / goal.peak
            vals.append(v)
            grads.append(g)
        return np.concatenate(vals), np.vstack(grads)

    def __call__(self, x: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
        return self._rows(self._case(x, rpm, True))

    def values(self, x: np.ndarray, rpm: float) -> np.ndarray:
        """The rows' values at ``x`` and ``rpm`` (the same as :meth:`__call__`'s), without their gradients."""
        return self._rows(self._case(x, rpm, False))[0]


#: Goals whose gradients use no eigenvalue derivative (frequency-response derivatives only).
WITHOUT_POLE_DERIVATIVES = (MaxSensitivity, AmplifierHeadroom)


def weighted_eigen_derivatives(ev: CaseEval, goals: tuple[Goal, ...]) -> list[np.ndarray]:
    """``d lambda / d theta`` per block of ``ev.form`` (as :func:`~shfes_opt.tuning.derivatives.
    eigen_derivatives`), formed only for the poles that carry weight in the goals' smooth maxima (:data:`KS_CUT`),
    zero for the rest: the damping and decay goals' leading poles and the rigid-body floor's. With a goal of
    another kind than these and :data:`WITHOUT_POLE_DERIVATIVES`, every pole's."""
    form, d_a = ev.form, ev.d["A"]
    if any(not isinstance(g, (MinDamping, MinDecay) + WITHOUT_POLE_DERIVATIVES) for g in goals):
        masks = [np.ones(blk.lam.size, bool) for blk in form.blocks]
    else:
        masks = [np.zeros(blk.lam.size, bool) for blk in form.blocks]
        kept = physical_pole_sets(form)
        for g in goals:
            if isinstance(g, MinDamping):
                sel = [k & (np.abs(b.lam) <= 2 * np.pi * g.f_max_hz) & (np.abs(b.lam) > 0) & oscillatory(b.lam)
                       for b, k in zip(form.blocks, kept)]
                rigid = [m.copy() for m in sel]
                shares = rotor_shares(ev.cl, form, sel)
                start = 0
                for r in rigid:
                    n = int(r.sum())
                    r[r] = shares[start:start + n] > RIGID_BODY_SHARE
                    start += n
                for pick, floor in ((sel, g.floor), (rigid, g.rigid_floor)):   # each KS in its own normalisation
                    _lead(masks, [(floor - damping_ratios(b.lam)) / floor for b in form.blocks], pick, g.rho)
            elif isinstance(g, MinDecay):
                values = [(g.rate_per_s + b.lam.real) / g.rate_per_s for b in form.blocks]
                _lead(masks, values, [k & oscillatory(b.lam) for b, k in zip(form.blocks, kept)], g.rho)
    out = []
    for blk, m in zip(form.blocks, masks):
        dl = np.zeros((blk.lam.size, d_a.n_par), complex)
        if m.any():
            right, left = eigen_vectors(blk)
            dl[m] = d_a.contract(left[m], right[:, m])
        out.append(dl)
    return out


def _lead(masks: list[np.ndarray], values: list[np.ndarray], pick: list[np.ndarray], rho: float) -> None:
    """Mark in ``masks`` the picked poles whose value is within ``KS_CUT / rho`` of the picked maximum."""
    picked = [v[p] for v, p in zip(values, pick) if p.any()]
    if not picked:
        return
    top = max(float(v.max()) for v in picked)
    for m, v, p in zip(masks, values, pick):
        m |= p & (v >= top - KS_CUT / rho)


def largest_scale(evaluate: Evaluator, names: tuple[str, ...] | list[str], row: int, lo: np.ndarray, hi: np.ndarray,
                  nominal: np.ndarray, speeds_rpm: np.ndarray, *, steps: int = 6, guard: int | None = None,
                  **options) -> list[dict]:
    """The largest scaling ``s`` in [0, 1] of the box about ``nominal`` (``nominal + s (lo - nominal)`` to
    ``nominal + s (hi - nominal)``) over which :func:`search` finds no plant violating ``row``: the whole box,
    then ``steps`` bisections. One record per trial (``scale``, ``met``, and the :class:`RowWorst`).

    Since the search's values are lower bounds on the worst case, the scale found is an upper bound on the
    largest box the row holds over."""
    lo, hi, nominal = (np.asarray(a, float) for a in (lo, hi, nominal))
    out: list[dict] = []

    def trial(scale: float) -> bool:
        (w,), _ = search(evaluate, names, nominal + scale * (lo - nominal), nominal + scale * (hi - nominal),
                         nominal, speeds_rpm, rows=(row,), guard=None if row == guard else guard, **options)
        out.append({"scale": scale, "met": bool(w.value <= 0), "worst": w})
        return w.value <= 0
    if trial(1.0):
        return out
    a, b = 0.0, 1.0
    for _ in range(int(steps)):
        m = 0.5 * (a + b)
        a, b = (m, b) if trial(m) else (a, m)
    return out
