"""The pole-margin check: a controller must meet every floor at every speed of a range, swept densely.

Floors: (1) no pole with Re >= 0, in the fitted model and with the exact (unfitted) eddy response
(:mod:`shfes_opt.system.exact_eddy`, at every speed of the grid: a disagreement between the two is a shortfall of its
own, since the verdict would then hang on the fit); (2) damping ratio of every pole below ``f_cap_hz`` at least
``min_damping``; (3) ISO 14839-3 sensitivity peak of every axis within ``zone``; (4) each amplifier's steady
voltage and current amplitude under runout and imbalance at most ``(1 - headroom)`` of its limit. Optional, off
unless given (a tuning spec's goals give them, :func:`shfes_opt.tuning.claims.spec_floors`): (5) damping ratio of
every rotor rigid-body pole at least ``rigid_body_damping`` (classified as the tuning goal does it,
:func:`shfes_opt.analysis.metrics.rigid_body_poles`); (6) every oscillatory pole decaying at least at
``min_decay_per_s`` (-Re lambda, the tuning goal's definition); (7) the controller's DAC command ``v_cmd``'s
steady amplitude under runout and imbalance at most ``(1 - dac_headroom)`` of the DAC limit. The optional floors
are judged as the tuner judges its goals met, to a relative :data:`GOAL_RTOL`.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context

import numpy as np

from shfes_opt.analysis.metrics import F_CAP_HZ, least_decaying, speed_metrics
from shfes_opt.components.bearing import AXIS_NAMES
from shfes_opt.control.controller import BASIC_FLOORS, CLAIMABLE_FLOORS
from shfes_opt.numerics.iso14839 import zone as iso_zone
from shfes_opt.numerics.iso14839 import zone_at_most, zone_limit
from shfes_opt.numerics.poles import damping_ratios
from shfes_opt.system.closedloop import ClosedLoop
from shfes_opt.system.symmetry import describe_mode

#: Relative tolerance [-] of the optional floors, which are a tuning spec's goals: the tuner holds a goal met when
#: its normalised margin ((floor - zeta)/floor, (rate + Re)/rate, amplitude/allowed - 1) is at most its feasibility
#: tolerance (:data:`shfes_opt.tuning.nlp.FEASIBILITY_TOL`, the same 1e-6, tested), and a goal the optimum holds
#: active sits there: judged strictly, a floor met as the tuner defines it would fail by 1e-8 of itself.
GOAL_RTOL = 1e-6
#: The optional floors: the name in :attr:`Floors.checks` (and a claims' ``floors``) -> the field holding its value.
OPTIONAL_FLOORS = {"rigid_body": "rigid_body_damping", "decay": "min_decay_per_s", "dac": "dac_headroom"}


@dataclass(frozen=True)
class Floors:
    """What every speed must meet.

    A floor is judged when its name is in ``checks``; the optional ones (:data:`OPTIONAL_FLOORS`) need their value
    too (None: off), so a ``checks`` naming them all, the default, judges only those given: ``Floors()`` is the
    check it always was. ``rigid_body_damping`` [-], ``min_decay_per_s`` [1/s], ``dac_headroom`` [-] (fraction of
    the DAC limit kept free).
    """

    min_damping: float = 0.005
    zone: str = "C"
    headroom: float = 0.2
    f_cap_hz: float = F_CAP_HZ
    checks: tuple[str, ...] = CLAIMABLE_FLOORS
    exact_eddy: bool = True
    rigid_body_damping: float | None = None
    min_decay_per_s: float | None = None
    dac_headroom: float | None = None

    def __post_init__(self) -> None:
        bad = [c for c in self.checks if c not in CLAIMABLE_FLOORS]
        if bad:
            raise ValueError(f"Floors.checks: {bad} not among {CLAIMABLE_FLOORS}")
        for name, v in ((f, getattr(self, f)) for f in OPTIONAL_FLOORS.values()):
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"Floors.{name} = {v!r}: must be a finite number >= 0 (or None: off)")

    @property
    def judged(self) -> tuple[str, ...]:
        """The floors this check judges: ``checks`` less the optional ones without a value."""
        return tuple(c for c in self.checks if c in BASIC_FLOORS or getattr(self, OPTIONAL_FLOORS[c]) is not None)

    def describe(self) -> str:
        stab = "max Re < 0 (fitted and exact eddy)" if self.exact_eddy else "max Re < 0 (fitted eddy only)"
        parts = {"stability": lambda: stab,
                 "damping": lambda: f"damping >= {self.min_damping:g} below {self.f_cap_hz:g} Hz",
                 "zone": lambda: f"ISO 14839-3 zone <= {self.zone}",
                 "headroom": lambda: f"amplifier headroom {self.headroom:g}",
                 "rigid_body": lambda: f"rigid-body damping >= {self.rigid_body_damping:g} below {self.f_cap_hz:g} Hz",
                 "decay": lambda: f"decay rate >= {self.min_decay_per_s:g} 1/s",
                 "dac": lambda: f"DAC headroom {self.dac_headroom:g}"}
        return "; ".join(parts[c]() for c in self.judged)


#: The per-speed quantities a check records (:attr:`CheckResult.per_speed`), whether or not their floor is judged
#: (the rigid-body modes' eigenvectors are the modal form's already: classifying them adds under 1 ms a speed).
PER_SPEED = ("max_real_part", "exact_eddy_max_real_part", "min_damping_ratio", "sensitivity_peak",
             "voltage_fraction", "current_fraction", "rigid_body_damping_ratio", "decay_rate_per_s", "dac_fraction")


@dataclass(frozen=True)
class Shortfall:
    """One quantity at one speed that falls short of its floor."""

    speed_rpm: float
    quantity: str
    value: float
    limit: float
    note: str = ""


@dataclass(frozen=True)
class CheckResult:
    """The check over a grid of speeds: the shortfalls, the worst value of each quantity, and per speed (arrays
    over ``speeds_rpm``, NaN where not evaluated) the max real part, the least damping ratio, the largest
    sensitivity peak and the largest voltage and current fractions of the limits."""

    speeds_rpm: np.ndarray
    floors: Floors
    shortfalls: tuple[Shortfall, ...]
    worst: dict
    per_speed: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def passed(self) -> bool:
        return not self.shortfalls

    def table(self, max_rows: int = 60) -> str:
        """The shortfalls grouped by quantity: speed ranges, worst value and its speed."""
        lines = [f"{'quantity':62s} {'speeds [rpm]':>22s} {'worst':>12s} {'at rpm':>8s} {'floor':>10s}  note"]
        by_q: dict[str, list[Shortfall]] = {}
        for s in self.shortfalls:
            by_q.setdefault(s.quantity, []).append(s)
        for q, rows in by_q.items():
            speeds = np.array([r.speed_rpm for r in rows])
            worst = max(rows, key=lambda r: abs(r.value - r.limit))
            lines.append(f"{q:62s} {_ranges(speeds, self.speeds_rpm):>22s} {worst.value:12.5g} "
                         f"{worst.speed_rpm:8.0f} {worst.limit:10.4g}  {worst.note}")
        lines.append(f"{len(self.shortfalls)} shortfalls at {len({s.speed_rpm for s in self.shortfalls})} of "
                     f"{self.speeds_rpm.size} speeds")
        return "\n".join(lines[:max_rows])


def _unstable(cl: ClosedLoop, rpm: float, m, what: str, max_re: float, roots: np.ndarray) -> Shortfall:
    """A stability shortfall naming the rightmost root's mode (its frequency in the note)."""
    lam = roots[np.argmax(roots.real)]
    mode, where = describe_mode(cl, m.form, lam)
    return Shortfall(rpm, f"{what}: max Re [1/s], {mode}", max_re, 0.0, f"at {where}")


def _ranges(speeds: np.ndarray, grid: np.ndarray) -> str:
    """Compress a set of grid speeds into 'a-b, c' ranges."""
    idx = np.searchsorted(grid, speeds)
    parts, start = [], idx[0]
    for a, b in zip(idx, np.append(idx[1:], -10)):
        if b != a + 1:
            parts.append(f"{grid[start]:.0f}" if start == a else f"{grid[start]:.0f}-{grid[a]:.0f}")
            start = b
    return ", ".join(parts)


def speed_grid(from_rpm: float, to_rpm: float, step_rpm: float) -> np.ndarray:
    """Speeds from ``from_rpm`` to ``to_rpm`` inclusive, at most ``step_rpm`` apart [rpm]."""
    n = int(np.ceil((to_rpm - from_rpm) / step_rpm - 1e-9)) + 1
    return np.linspace(from_rpm, to_rpm, max(n, 2)) if to_rpm > from_rpm else np.array([float(from_rpm)])


def check(cl: ClosedLoop, speeds_rpm: np.ndarray, floors: Floors, theta=None,
          n_freq: int = 400, jobs: int = 1) -> CheckResult:
    """Check every floor at every speed of ``speeds_rpm`` [rpm]; ``theta`` is the tuning vector (default: the
    controller's own) or a function of the speed [rpm] returning it (a gain schedule).

    ``jobs`` > 1 checks contiguous parts of the grid in that many forked processes (each inherits the loop: no
    rebuild, nothing pickled but the speeds and the parts' results) and joins them in order: every speed is
    computed by the same code as in one process, so the result is the same, bit for bit (tested)."""
    speeds = np.asarray(speeds_rpm, float)
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or not 1 <= jobs <= 256:
        raise ValueError(f"jobs = {jobs!r}: must be a whole number in 1..256")
    if jobs == 1 or speeds.size < 2:
        return _check(cl, speeds, floors, theta, n_freq)
    global _SHARED
    _SHARED = (cl, floors, theta, n_freq)
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, speeds.size), mp_context=get_context("fork")) as pool:
            parts = list(pool.map(_check_part, np.array_split(speeds, min(jobs, speeds.size))))
    finally:
        _SHARED = None
    return _joined(parts, floors)


#: The loop, floors, theta and grid size a forked part of :func:`check` inherits (set only while a pool runs).
_SHARED: tuple | None = None


def _check_part(speeds: np.ndarray) -> CheckResult:
    cl, floors, theta, n_freq = _SHARED
    return _check(cl, speeds, floors, theta, n_freq)


def _joined(parts: list[CheckResult], floors: Floors) -> CheckResult:
    """Parts of one grid, in order, as one result: the worst of each quantity over the parts (as over the speeds:
    NaN only where no part evaluated it)."""
    worst = {}
    for k in parts[0].worst:
        pick = np.fmin if k in WORST_IS_LEAST else np.fmax
        v = parts[0].worst[k]
        for p in parts[1:]:
            v = pick(v, p.worst[k])
        worst[k] = float(v)
    return CheckResult(np.concatenate([p.speeds_rpm for p in parts]), floors,
                       tuple(s for p in parts for s in p.shortfalls), worst,
                       {k: np.concatenate([p.per_speed[k] for p in parts]) for k in parts[0].per_speed})


def _check(cl: ClosedLoop, speeds_rpm: np.ndarray, floors: Floors, theta, n_freq: int) -> CheckResult:
    """:func:`check` in this process."""
    ch = cl.plant.model.amplifier.channels()
    v_lim = np.array([c.voltage_limit_v for c in ch]) * (1 - floors.headroom)
    i_lim = np.array([c.current_limit_a for c in ch]) * (1 - floors.headroom)
    dac_v = cl.controller.digital.dac_limit_v
    dac_lim = dac_v * (1 - (floors.dac_headroom or 0.0))
    s_lim = zone_limit(floors.zone)
    short: list[Shortfall] = []
    # NaN: not evaluated (an unstable loop has no steady state; floors without zone or headroom need none)
    worst = {"max_real_part": -np.inf, "exact_eddy_max_real_part": -np.inf, "min_damping_ratio": np.inf,
             "sensitivity_peak": np.nan, "voltage_fraction": np.nan, "current_fraction": np.nan,
             "rigid_body_damping_ratio": np.nan, "decay_rate_per_s": np.inf, "dac_fraction": np.nan}
    on = floors.judged
    rows: dict[str, list[float]] = {k: [] for k in PER_SPEED}
    for rpm in speeds_rpm:
        th = theta(rpm) if callable(theta) else theta          # a gain schedule: theta as a function of speed
        m = speed_metrics(cl, rpm, th, f_cap_hz=floors.f_cap_hz, n_freq=n_freq, exact=floors.exact_eddy,
                          steady=bool({"zone", "headroom", "dac"} & set(on)), rigid=True)
        rows["max_real_part"].append(m.max_real_part)
        rows["min_damping_ratio"].append(m.min_damping_ratio)
        rows["exact_eddy_max_real_part"].append(m.exact.max_real_part if m.exact is not None else np.nan)
        peaks = [p.peak_abs for p in m.peaks] if m.peaks is not None else []
        rows["sensitivity_peak"].append(max(peaks) if peaks else np.nan)
        if m.harmonic is not None:
            amp = m.harmonic.amplitude
            rows["voltage_fraction"].append(float(np.max(amp["v_amp"] / v_lim)) * (1 - floors.headroom))
            rows["current_fraction"].append(float(np.max(amp["i_coil"] / i_lim)) * (1 - floors.headroom))
            rows["dac_fraction"].append(float(np.max(amp["v_cmd"])) / dac_v)
        else:
            rows["voltage_fraction"].append(np.nan)
            rows["current_fraction"].append(np.nan)
            rows["dac_fraction"].append(np.nan)
        rows["rigid_body_damping_ratio"].append(m.rigid_body_damping_ratio)
        rows["decay_rate_per_s"].append(m.decay_rate_per_s)
        worst["max_real_part"] = max(worst["max_real_part"], m.max_real_part)
        worst["min_damping_ratio"] = min(worst["min_damping_ratio"], m.min_damping_ratio)
        worst["rigid_body_damping_ratio"] = np.fmin(worst["rigid_body_damping_ratio"], m.rigid_body_damping_ratio)
        worst["decay_rate_per_s"] = min(worst["decay_rate_per_s"], m.decay_rate_per_s)
        judge_stability = "stability" in on or "zone" in on
        if m.max_real_part >= 0 and judge_stability:
            short.append(_unstable(cl, rpm, m, "stability (fitted eddy)", m.max_real_part, m.poles))
        if m.exact is not None:
            x = m.exact
            worst["exact_eddy_max_real_part"] = max(worst["exact_eddy_max_real_part"], x.max_real_part)
            if judge_stability and (x.unstable_count > 0 or x.max_real_part >= 0):
                short.append(_unstable(cl, rpm, m, "stability (exact eddy)", x.max_real_part, x.roots))
            if judge_stability and not (x.agrees and x.consistent):
                short.append(Shortfall(rpm, "verdict hangs on the eddy fit: unstable count", x.fitted_unstable_count,
                                       x.unstable_count, "fitted vs exact (limit column)"))
        if "damping" in on and m.min_damping_ratio < floors.min_damping:
            short.append(Shortfall(rpm, "min damping ratio", m.min_damping_ratio, floors.min_damping))
        if "rigid_body" in on and m.rigid_body_damping_ratio < floors.rigid_body_damping * (1 - GOAL_RTOL):
            lam = m.rigid_body_poles[np.argmin(damping_ratios(m.rigid_body_poles))]
            short.append(Shortfall(rpm, "rigid-body damping ratio", m.rigid_body_damping_ratio,
                                   floors.rigid_body_damping, f"at {abs(lam) / (2 * np.pi):.1f} Hz"))
        if "decay" in on and m.decay_rate_per_s < floors.min_decay_per_s * (1 - GOAL_RTOL):
            lam = least_decaying(m.poles)
            short.append(Shortfall(rpm, "decay rate -Re [1/s]", m.decay_rate_per_s, floors.min_decay_per_s,
                                   f"at {abs(lam.imag) / (2 * np.pi):.1f} Hz"))
        if m.peaks is None:
            continue
        for p in m.peaks:
            worst["sensitivity_peak"] = np.fmax(worst["sensitivity_peak"], p.peak_abs)
            if "zone" in on and not zone_at_most(p.peak_abs, floors.zone):
                short.append(Shortfall(rpm, f"sensitivity {AXIS_NAMES[p.channel]} (zone {iso_zone(p.peak_abs)})",
                                       p.peak_abs, s_lim))
        amp = m.harmonic.amplitude
        worst["dac_fraction"] = np.fmax(worst["dac_fraction"], rows["dac_fraction"][-1])
        for k, a in enumerate(AXIS_NAMES):
            fv, fi = amp["v_amp"][k] / v_lim[k], amp["i_coil"][k] / i_lim[k]
            worst["voltage_fraction"] = np.fmax(worst["voltage_fraction"], fv * (1 - floors.headroom))
            worst["current_fraction"] = np.fmax(worst["current_fraction"], fi * (1 - floors.headroom))
            if "headroom" in on and fv > 1:
                short.append(Shortfall(rpm, f"amplifier voltage {a} [V]", amp["v_amp"][k], v_lim[k]))
            if "headroom" in on and fi > 1:
                short.append(Shortfall(rpm, f"amplifier current {a} [A]", amp["i_coil"][k], i_lim[k]))
            if "dac" in on and amp["v_cmd"][k] > dac_lim * (1 + GOAL_RTOL):
                short.append(Shortfall(rpm, f"DAC command {a} [V]", amp["v_cmd"][k], dac_lim))
    return CheckResult(np.asarray(speeds_rpm, float), floors, tuple(short), worst,
                       {k: np.asarray(v, float) for k, v in rows.items()})


#: The quantities of :attr:`CheckResult.worst` whose worst is the least (the others': the largest).
WORST_IS_LEAST = ("min_damping_ratio", "rigid_body_damping_ratio", "decay_rate_per_s")


def worst_over(results: dict[str, CheckResult]) -> tuple[dict, dict]:
    """The worst value of every quantity over several checks (by label, e.g. one per plant) and the label where
    each occurs (None where no check evaluated it: NaN)."""
    worst, where = {}, {}
    for q in PER_SPEED:
        vals = {label: r.worst[q] for label, r in results.items() if not np.isnan(r.worst[q])}
        if not vals:
            worst[q], where[q] = np.nan, None
            continue
        pick = min if q in WORST_IS_LEAST else max
        where[q] = pick(vals, key=vals.get)
        worst[q] = vals[where[q]]
    return worst, where
