"""The tuning NLP: CasADi ``nlpsol`` with IPOPT, exact first derivatives through the closed loop.

Decision vector ``x = [z, t]``: ``z`` the scaled free tuning variables (:class:`~shfes_opt.tuning.spec.Variable`),
``t`` the epigraph variable of the objective, the largest sensitivity peak over axes, plants and speeds
(``t <= peak limit`` is a bound). Objective ``t + w |z - z0|^2`` (``w`` the spec's gain-change weight: it keeps
the problem well posed where the peaks do not see a variable). Constraints: every goal at every scenario (a
plant variant at a design speed), ``g(x) <= 0``.

The constraints are one ``casadi.Callback`` whose Jacobian is another callback: eigenvalue and frequency-response
derivatives from :mod:`shfes_opt.tuning.derivatives`, exact in theta (CasADi Jacobians of the loop's matrices).
Second derivatives of eigenvalues are not formed: IPOPT runs with its limited-memory Hessian approximation.

A constraint counts as met at ``g <= FEASIBILITY_TOL`` everywhere: in the best-feasible fallback, in the final
check and in :meth:`SolveResult.failing`. A hidden trust region guards the line search: a trial point whose
damping, decay or headroom rows exceed :data:`GUARD` (or twice the start's worst) is answered with NaN, which
IPOPT takes as an evaluation error and answers by shortening its step; such points never become iterates, and
:attr:`SolveResult.guarded_points` says how many there were (zero: the guard never acted on the run).

The multipliers reported (``lam_g``, ``lam_x``) are those of the point returned: IPOPT's final ones with its
last iterate, or those it held at the best feasible iterate when that one is returned.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from shfes_opt.analysis.metrics import modal_form_of
from shfes_opt.inputs.model import ModelParams
from shfes_opt.system.closedloop import build_closed_loop
from shfes_opt.system.plant import build_plant
from shfes_opt.tuning.derivatives import LoopDerivatives
from shfes_opt.tuning.goals import CaseEval, MaxSensitivity
from shfes_opt.tuning.spec import TuningSpec
from shfes_opt.units import RPM


@dataclass
class DesignCase:
    label: str
    speed_rpm: float
    cl: object
    deriv: LoopDerivatives


@dataclass
class TuningProblem:
    """The cases, the variable map and the cached evaluation of values and Jacobians."""

    spec: TuningSpec
    cases: list[DesignCase]
    theta0: np.ndarray
    free: np.ndarray                         # indices of the free variables in theta
    names: list[str] = field(default_factory=list)
    theta_ref: np.ndarray | None = None      # what the log bounds are factors of (the spec's start)
    _cache: dict = field(default_factory=dict, repr=False)
    n_evals: int = 0

    @classmethod
    def build(cls, spec: TuningSpec, model: ModelParams) -> "TuningProblem":
        cases = []
        for variant in spec.plants:
            plant = build_plant(variant.apply(model))
            cl = build_closed_loop(plant, spec.start)
            deriv = LoopDerivatives(cl)
            for rpm in spec.speeds_rpm:
                cases.append(DesignCase(f"{variant.label} @ {rpm:g} rpm", rpm, cl, deriv))
        names = spec.start.parameter_names()
        free = np.array([names.index(v.name) for v in spec.variables])
        prob = cls(spec, cases, spec.start.pack(), free)
        prob.names = [f"{s.label}: {n}" for s in cases for g in spec.design_goals for n in g.names()]
        return prob

    def retarget(self, speeds_rpm: tuple[float, ...], theta0: np.ndarray) -> "TuningProblem":
        """The same plants and goals at other design speeds, started (and pulled, by the gain-change weight)
        at ``theta0``: the loops and their Jacobians are reused (a gain schedule tunes one speed after another)."""
        loops = {}
        for sc in self.cases:
            loops.setdefault(sc.label.rsplit(" @ ", 1)[0], (sc.cl, sc.deriv))
        cases = [DesignCase(f"{label} @ {rpm:g} rpm", rpm, cl, deriv)
                     for label, (cl, deriv) in loops.items() for rpm in speeds_rpm]
        spec = dataclasses.replace(self.spec, speeds_rpm=tuple(speeds_rpm))
        prob = TuningProblem(spec, cases, np.asarray(theta0, float).copy(), self.free, theta_ref=self.ref)
        prob.names = [f"{s.label}: {n}" for s in cases for g in spec.design_goals for n in g.names()]
        return prob

    # ---- variables --------------------------------------------------------------------------------------
    @property
    def ref(self) -> np.ndarray:
        return self.theta0 if self.theta_ref is None else self.theta_ref

    @property
    def nx(self) -> int:
        return len(self.spec.variables) + 1

    def theta(self, z: np.ndarray) -> np.ndarray:
        th = self.theta0.copy()
        for k, (i, v) in enumerate(zip(self.free, self.spec.variables)):
            th[i] = self.theta0[i] * np.exp(z[k]) if v.log else self.theta0[i] + v.unit * z[k]
        return th

    def dtheta_dz(self, z: np.ndarray) -> np.ndarray:
        """Diagonal of d theta_free / d z."""
        return np.array([self.theta0[i] * np.exp(z[k]) if v.log else v.unit
                         for k, (i, v) in enumerate(zip(self.free, self.spec.variables))])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        for i, v in zip(self.free, self.spec.variables):
            if v.log:                       # factors of the reference, in z about theta0
                shift = np.log(self.ref[i] / self.theta0[i])
                lo.append(np.log(v.lo) + shift)
                hi.append(np.log(v.hi) + shift)
            else:
                lo.append((v.lo - self.theta0[i]) / v.unit)
                hi.append((v.hi - self.theta0[i]) / v.unit)
        return np.array(lo + [1.0]), np.array(hi + [self.spec.peak_limit])

    # ---- evaluation -------------------------------------------------------------------------------------
    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constraint values g(x) (<= 0 when met) and their Jacobian dg/dx, cached per x."""
        key = x.tobytes()
        if key in self._cache:
            return self._cache[key]
        self.n_evals += 1
        z, t = x[:-1], x[-1]
        th = self.theta(z)
        dz = self.dtheta_dz(z)
        vals, jacs = [], []
        for sc in self.cases:
            ev = case_eval(sc, th)
            for goal in self.spec.design_goals:
                v, g = goal.evaluate(ev)
                jz = g[:, self.free] * dz[None, :]
                jt = np.zeros((v.size, 1))
                if isinstance(goal, MaxSensitivity):
                    v = v - t
                    jt[:] = -1.0
                vals.append(v)
                jacs.append(np.hstack([jz, jt]))
        out = (np.concatenate(vals), np.vstack(jacs))
        self._cache = {key: out}
        return out


def case_eval(sc: DesignCase, theta: np.ndarray) -> CaseEval:
    lin = sc.cl.linearize(sc.speed_rpm * RPM, theta)
    return CaseEval(sc.label, sc.speed_rpm, sc.cl, lin, modal_form_of(sc.cl, lin),
                        sc.deriv(sc.speed_rpm * RPM, theta), len(theta))


#: The one feasibility tolerance: g <= FEASIBILITY_TOL is met. The rows are normalised (KS maxima of margins
#: divided by their floors, |S| - t with |S| near 2, amplitude / allowed - 1), so 1e-6 is a millionth of a floor
#: or a limit: far below anything the physics distinguishes, and above the evaluation's own noise (eigenvalues and
#: dense solves to ~1e-10) and the 1e-8 to which IPOPT meets the default spec's active rows from either side.
FEASIBILITY_TOL = 1e-6

#: Trial points whose damping, decay or headroom constraints exceed this (or twice the start's worst) are
#: reported to IPOPT as evaluation errors, so that its line search backs off instead of stepping deep into
#: unstable loops (decay row 5: a pole at Re = +2 1/s with the default 0.5 1/s rate): a crude trust region.
GUARD = 5.0


class _Constraints(ca.Callback):
    def __init__(self, prob: TuningProblem, ng: int, guard: float = np.inf):
        ca.Callback.__init__(self)
        self.prob, self.ng, self.guard = prob, ng, guard
        self.mask = ~sens_mask(prob)
        self._guarded: set[bytes] = set()        # the distinct trial points answered with NaN
        self.construct("tuning_constraints", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.prob.nx, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.ng, 1)

    @property
    def guarded(self) -> int:
        """How many distinct trial points the guard answered with NaN."""
        return len(self._guarded)

    def eval(self, arg):
        x = np.asarray(arg[0], float).ravel()
        g = self.prob.evaluate(x)[0]
        if self.mask.any() and g[self.mask].max() > self.guard:
            self._guarded.add(x.tobytes())
            return [ca.DM(np.full(g.size, np.nan))]
        return [ca.DM(g)]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jacobian(self.prob, self.ng, name, opts)        # kept alive: CasADi holds a raw pointer
        return self._jac


class _Jacobian(ca.Callback):
    def __init__(self, prob: TuningProblem, ng: int, name: str, opts: dict):
        ca.Callback.__init__(self)
        self.prob, self.ng = prob, ng
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.prob.nx, 1) if i == 0 else ca.Sparsity.dense(self.ng, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.ng, self.prob.nx)

    def eval(self, arg):
        return [ca.DM(self.prob.evaluate(np.asarray(arg[0], float).ravel())[1])]


@dataclass(frozen=True)
class _Iterate:
    """An iterate kept by :class:`_Progress`: its objective (t raised to the peaks), number, point and the
    multipliers IPOPT held there."""

    objective: float
    k: int
    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray


class _Progress(ca.Callback):
    """IPOPT's iterations to a stream (iteration, objective (the worst peak), worst constraint), and the best
    iterate that meets every non-sensitivity row, with its multipliers."""

    def __init__(self, nx: int, ng: int, stream, t0: float, sens: np.ndarray, t_max: float, weight: float):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.stream, self.t0, self.k = nx, ng, stream, t0, 0
        self.sens, self.t_max, self.weight = sens, t_max, weight
        self.best: _Iterate | None = None
        self.construct("tuning_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx, 1)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng, 1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        out = dict(zip(ca.nlpsol_out(), arg))
        x = np.asarray(out["x"], float).ravel()
        g = np.asarray(out["g"], float).ravel()
        if self.stream is not None:
            print(f"shfes-tune: iter {self.k:3d}  worst peak t {x[-1]:.4f}  max g {g.max():+.3e}  "
                  f"{time.perf_counter() - self.t0:6.1f} s", file=self.stream, flush=True)
        # the best iterate that meets every non-sensitivity row, its t raised to the peaks (as solve() does)
        if np.all(g[~self.sens] <= FEASIBILITY_TOL):
            t = x[-1] + max(0.0, float(g[self.sens].max()))
            f = t + self.weight * float(np.sum(x[:-1] ** 2))
            if t <= self.t_max and (self.best is None or f < self.best.objective):
                self.best = _Iterate(f, self.k, x.copy(), np.asarray(out["lam_g"], float).ravel().copy(),
                                     np.asarray(out["lam_x"], float).ravel().copy())
        self.k += 1
        return [0]


@dataclass(frozen=True)
class SolveResult:
    """The point returned by :func:`solve` (``x = [z, t]``, ``theta`` the full tuning vector), its constraint
    values ``g`` (<= 0 met, one row per ``names``) and the multipliers IPOPT held at that point: ``lam_g`` of the
    constraints, ``lam_x`` of the bounds on x (positive at an upper bound, negative at a lower one)."""

    x: np.ndarray
    theta: np.ndarray
    status: str
    success: bool
    iterations: int
    wall_s: float
    objective: float
    g: np.ndarray
    lam_g: np.ndarray
    names: list[str]
    #: which iterate was returned: IPOPT's last, or (when the last misses a constraint) the best feasible one
    returned: str = "last iterate"
    lam_x: np.ndarray | None = None
    #: trial points the guard answered with NaN (:data:`GUARD`): zero when it never acted
    guarded_points: int = 0

    def failing(self) -> list[tuple[str, float]]:
        """The constraints not met at the point returned, ``(name, g)`` with ``g > FEASIBILITY_TOL`` (or NaN),
        in row order."""
        return [(n, float(g)) for n, g in zip(self.names, self.g) if not g <= FEASIBILITY_TOL]

    @property
    def met(self) -> bool:
        """Every constraint holds at the point returned (to :data:`FEASIBILITY_TOL`)."""
        return not self.failing()


def solve(prob: TuningProblem, *, stream=sys.stderr, max_iter: int | None = None) -> SolveResult:
    """Run IPOPT from the spec's start point; ``stream=None`` is quiet."""
    t0 = time.perf_counter()
    x0 = np.zeros(prob.nx)
    g0, _ = prob.evaluate(np.r_[np.zeros(prob.nx - 1), prob.spec.peak_limit])
    # start t at the worst peak now (the rows hold |S| - t), within its bounds
    worst = prob.spec.peak_limit + float(np.max(g0[sens_mask(prob)]))
    ng = g0.size
    lbx, ubx = prob.bounds()
    x0[-1] = min(max(worst, lbx[-1]), ubx[-1])
    other = ~sens_mask(prob)
    guard = max(GUARD, 2.0 * float(g0[other].max())) if other.any() else np.inf
    cons = _Constraints(prob, ng, guard)
    x = ca.MX.sym("x", prob.nx)
    w = prob.spec.gain_change_weight
    f = x[-1] + w * ca.sumsqr(x[:-1])
    mask = sens_mask(prob)
    progress = _Progress(prob.nx, ng, stream, t0, mask, float(ubx[-1]), w)
    # (a tighter constr_viol_tol than IPOPT's 1e-4, 1e-7, stopped the default spec at the iteration limit 5e-4
    # short of two damping floors; with the default it converges with every constraint met to 1e-8)
    opts = {"ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": max_iter or prob.spec.max_iter,
            "ipopt.tol": 1e-5, "ipopt.acceptable_tol": 1e-3, "ipopt.print_level": 0, "print_time": False,
            "ipopt.sb": "yes", "iteration_callback": progress, "ipopt.mu_strategy": "adaptive",
            "show_eval_warnings": False}
    solver = ca.nlpsol("tune", "ipopt", {"x": x, "f": f, "g": cons(x)}, opts)
    res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=-np.inf, ubg=0.0)
    stats = solver.stats()

    def lifted(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # t is the epigraph variable, not a design quantity: where the solver stopped with t below the peaks
        # (an iteration limit), t is raised to them, within its bound, and the sensitivity rows hold by definition
        g, _ = prob.evaluate(x)
        lift = float(g[mask].max())
        if lift > 0 and x[-1] + lift <= ubx[-1]:
            x = x.copy()
            x[-1] += lift
            g, _ = prob.evaluate(x)
        return x, g

    def result(x: np.ndarray, objective: float, lam_g, lam_x, returned: str) -> SolveResult:
        xs, g = lifted(x)
        return SolveResult(x=xs, theta=prob.theta(xs[:-1]), status=str(stats.get("return_status")),
                           success=bool(stats.get("success")), iterations=int(stats.get("iter_count", 0)),
                           wall_s=time.perf_counter() - t0, objective=objective, g=g,
                           lam_g=np.asarray(lam_g, float).ravel(), names=prob.names, returned=returned,
                           lam_x=np.asarray(lam_x, float).ravel(), guarded_points=cons.guarded)

    last = result(np.asarray(res["x"], float).ravel(), float(res["f"]), res["lam_g"], res["lam_x"], "last iterate")
    # IPOPT's iterates need not stay feasible: where its last one misses a constraint, the best iterate that met
    # them all (the warm start included) is returned instead, with the multipliers IPOPT held there, and the
    # report says so. Where IPOPT stopped unconverged (the iteration limit), its last iterate has no standing of
    # its own either: the best feasible one is returned when its objective (t raised to the peaks) is lower (a
    # start from a gain schedule's point at 3000 rpm, its bounds about that point, met every constraint at t 1.56
    # and ended, after 100 iterations, on a last iterate whose peaks were 2.37)
    best = progress.best
    lifted_objective = float(last.x[-1] + w * np.sum(last.x[:-1] ** 2))
    if best is None or (last.met and (last.success or lifted_objective <= best.objective)):
        return last
    return result(best.x, best.objective, best.lam_g, best.lam_x,
                  f"best feasible iterate ({best.k} of {last.iterations})")


def sens_mask(prob: TuningProblem) -> np.ndarray:
    """Which constraint rows are sensitivity epigraph rows."""
    rows = []
    for _ in prob.cases:
        for goal in prob.spec.design_goals:
            rows += [isinstance(goal, MaxSensitivity)] * len(goal.names())
    return np.array(rows)
