"""A Monte Carlo certificate of a controller or gain schedule over the plant's uncertainty (``shfes-robust``;
issue 17, item 4, a first version).

Draw ``i`` of seed ``s`` is row ``i`` of :meth:`Uncertainty.sample(n, s) <shfes_opt.inputs.uncertainty.Uncertainty.
sample>`: a point of the uncertainty box, made a model file by :meth:`~shfes_opt.inputs.uncertainty.Uncertainty.apply`
(labelled ``draw i of seed s``) and checked like ``shfes-check --claimed --model DRAW``: the target's claimed range
and floors (when it claims any, else the check's defaults), fitted and exact eddy response, every 10 rpm. A draw
the model loader refuses (e.g. one that breaks Ip <= 2 It) is *refused*: counted and reported apart, never a
failure of the controller.

Cost: a draw costs a plant build and a check. The plant is rebuilt from the drawn model file in each draw: the loop
with the uncertain values as symbolic inputs (:mod:`shfes_opt.system.parametric`) is exact for most keys but
approximates the housing's and the eddy fit's (it keeps the nominal reduction basis and fit poles), so it proposes
plants to the worst-case search and the verdicts here stay the rebuilt plant's; the build is about 0.5 s of a
schedule draw's 6.4 s (``benchmarks/bench_draw.py``). The draws are independent: ``jobs`` processes on this machine, or a Dask distributed cluster
(``scheduler``, the optional ``dask`` extra). Workers receive plain data only (the target's path or object, the
uncertainty file's path, the draw's index and point) and rebuild everything else, since CasADi callbacks do not
pickle; BLAS runs on one thread in every draw. Records hold no wall times and are ordered by draw index, so the
draws and the result files are the same for any number of workers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.stats import beta
from tqdm import tqdm

from shfes_opt.analysis.check import Floors
from shfes_opt.control.controller import Controller
from shfes_opt.inputs.data import DATA, named_file, record_name
from shfes_opt.inputs.params import read_input_file
from shfes_opt.inputs.uncertainty import DrawError, Uncertainty, load_uncertainty
from shfes_opt.numerics.iso14839 import zone_limit
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import (
    csv_bytes,
    json_bytes,
    png_bytes,
)
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.workflows.check import CheckPlan, NoClaims, claims_of, plan_check, run_check
from shfes_opt.workflows.common import PathLike, Result

#: The shipped uncertainty box (``tuning/uncertainty.toml``).
DEFAULT_UNCERTAINTY = DATA / "tuning" / "uncertainty.toml"
#: Most draws of one run (10^5 draws at a plant build and a check each is days of a core).
MAX_DRAWS = 100_000
#: Confidence of the one-sided upper bound on the failure probability [-].
CONFIDENCE = 0.95
#: The worst values a check records, and whether larger is worse.
WORST = {"max_real_part": True, "exact_eddy_max_real_part": True, "min_damping_ratio": False,
         "sensitivity_peak": True, "voltage_fraction": True, "current_fraction": True}


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided Clopper-Pearson upper bound on a probability from ``k`` events in ``n`` trials [-]: the p with
    P(Binomial(n, p) <= k) = 1 - confidence, i.e. the ``confidence`` quantile of Beta(k + 1, n - k); 1 when
    k = n. For k = 0 it is 1 - (1 - confidence)^(1/n) (about 3/n at 95 %: 0.3 % for 0 in 1000)."""
    if not (0 <= k <= n) or n < 1:
        raise ValueError(f"clopper_pearson_upper: need 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    return 1.0 if k == n else float(beta.ppf(confidence, k + 1, n - k))


def _floor_of(quantity: str) -> str:
    """The floor a shortfall's quantity belongs to (:func:`shfes_opt.analysis.check.check`'s names)."""
    if quantity.startswith(("stability", "verdict hangs")):
        return "stability"
    if quantity.startswith("min damping"):
        return "damping"
    if quantity.startswith("sensitivity"):
        return "zone"
    return "headroom"                           # "amplifier voltage ..." and "amplifier current ..."


@dataclass(frozen=True)
class Draw:
    """One draw's verdict: plain data (it crosses process and network boundaries), no wall time.

    ``refused`` is the loader's line when the drawn model was refused (then nothing else is judged: ``passed``,
    the stabilities and ``met`` are None, ``worst`` empty); ``met`` maps each checked floor (``stability``,
    ``damping``, ``zone``, ``headroom``) to whether every speed met it; ``worst`` holds the check's worst values
    (None where not evaluated); ``shortfalls`` the quantities that fell short; ``model_sha256`` the drawn text's
    hash (that of ``failing/draw-<i>.toml``).
    """

    index: int
    x: tuple[float, ...]
    refused: str = ""
    passed: bool | None = None
    stable_fitted: bool | None = None
    stable_exact: bool | None = None
    met: dict[str, bool] = field(default_factory=dict)
    worst: dict[str, float | None] = field(default_factory=dict)
    shortfalls: tuple[str, ...] = ()
    model_sha256: str = ""

    @property
    def failed(self) -> bool:
        """Checked and short of some floor (a refused draw is not a failure)."""
        return not self.refused and not self.passed


def label(index: int, seed: int) -> str:
    """The label of draw ``index`` of ``seed`` in its model's path and sources."""
    return f"draw {index} of seed {seed}"


def check_draw(target: Controller | GainSchedule | str, uncertainty: str, index: int, x: tuple[float, ...],
               seed: int, from_rpm: float | None, to_rpm: float | None, step_rpm: float, claimed: bool,
               box_scale: float = 1.0, floors: Floors | None = None) -> Draw:
    """Check one draw: the uncertainty file's model at point ``x`` and the check of ``target`` on it.

    A plain function of plain data, run as it is in this process, in a process pool or on a Dask worker: it
    reloads the uncertainty file and the target and builds the plant (BLAS on one thread).
    """
    unc = load_uncertainty(uncertainty).scaled(box_scale)
    try:
        model = unc.apply(unc.model_path(), np.asarray(x, float), label(index, seed))
    except DrawError as exc:
        return Draw(index, tuple(x), refused=str(exc))
    plan = plan_check(target, from_rpm, to_rpm, step_rpm, model=model, claimed=claimed)
    plan = plan if floors is None else dataclasses.replace(plan, floors=floors)
    with single_blas_thread():
        res = run_check(plan, model).result
    quantities = tuple(dict.fromkeys(s.quantity for s in res.shortfalls))
    short = {_floor_of(q) for q in quantities}
    w = res.worst
    return Draw(index, tuple(x), passed=res.passed,
                stable_fitted=bool(w["max_real_part"] < 0 and not any(q.startswith("stability (fitted")
                                                                        for q in quantities)),
                stable_exact=(None if not plan.floors.exact_eddy else
                              bool(w["exact_eddy_max_real_part"] < 0 and not any(
                                  q.startswith(("stability (exact", "verdict hangs")) for q in quantities))),
                met={f: f not in short for f in plan.floors.checks},
                worst={k: (float(w[k]) if np.isfinite(w[k]) else None) for k in WORST},
                shortfalls=quantities, model_sha256=model.sha256)


@dataclass(frozen=True)
class MonteCarloResult(Result):
    """Draws of an uncertainty box, each checked over the target's range: the per-draw verdicts (``draws``, in
    draw order), the counts, the fractions, the Clopper-Pearson bound and the worst values (:meth:`summary`)."""

    target: str                                  #: the controller's name
    target_file: str | None                      #: its file, as recorded
    schedule: bool
    uncertainty: Uncertainty = field(repr=False)
    uncertainty_bytes: bytes = field(repr=False)
    model_text: str = field(repr=False)          #: the model file the box varies, as read
    seed: int = 0
    draws: tuple[Draw, ...] = field(default=(), repr=False)
    from_rpm: float = 0.0
    to_rpm: float = 0.0
    step_rpm: float = 10.0
    floors: Floors = field(default_factory=Floors)
    claimed: bool = False
    wall_s: float = 0.0                          #: not in the files (they are the same for any number of workers)
    workers: str = "1 process"
    target_sha256: str | None = None             #: that file's bytes' SHA-256 (what the certificate is of)

    @property
    def checked(self) -> tuple[Draw, ...]:
        return tuple(d for d in self.draws if not d.refused)

    @property
    def failing(self) -> tuple[Draw, ...]:
        return tuple(d for d in self.draws if d.failed)

    @property
    def refused(self) -> tuple[Draw, ...]:
        return tuple(d for d in self.draws if d.refused)

    @property
    def passed(self) -> bool:
        """At least one draw checked and every checked draw met every floor."""
        return bool(self.checked) and not self.failing

    @property
    def failure_bound(self) -> float | None:
        """One-sided 95 % upper bound on the probability that a draw fails some floor (None: nothing checked)."""
        n = len(self.checked)
        return clopper_pearson_upper(len(self.failing), n) if n else None

    def worst(self) -> dict[str, dict[str, Any]]:
        """Per quantity the worst value over the checked draws and the draw it came from."""
        out: dict[str, dict[str, Any]] = {}
        for key, larger in WORST.items():
            vals = [(d.worst[key], d.index) for d in self.checked if d.worst.get(key) is not None]
            if vals:
                v, i = (max if larger else min)(vals, key=lambda t: t[0])
                out[key] = {"value": v, "draw": i}
            else:
                out[key] = {"value": None, "draw": None}
        return out

    def summary(self) -> dict[str, Any]:
        """``report.json``: what was drawn and checked, the counts, the fractions stable and meeting each floor,
        the one-sided 95 % Clopper-Pearson bounds on the failure probability, the worst values, the failing and
        the refused draws."""
        checked, failing = self.checked, self.failing
        n = len(checked)

        def frac(pred) -> float | None:
            return sum(1 for d in checked if pred(d)) / n if n else None

        def bound(pred) -> float | None:
            return clopper_pearson_upper(sum(1 for d in checked if not pred(d)), n) if n else None
        preds = {"stable_fitted": lambda d: d.stable_fitted, "stable_exact": lambda d: d.stable_exact is not False,
                 **{f: (lambda d, f=f: d.met[f]) for f in self.floors.checks}, "all": lambda d: d.passed}
        return {"controller": self.target, "file": self.target_file, "file_sha256": self.target_sha256,
                "schedule": self.schedule,
                "uncertainty": record_name(self.uncertainty.path), "uncertainty_sha256": self.uncertainty.sha256,
                "box": self.uncertainty.name, "box_scale": self.uncertainty.scale,
                "model": self.uncertainty.model, "parameters": list(self.uncertainty.keys), "seed": self.seed,
                "from_rpm": self.from_rpm, "to_rpm": self.to_rpm, "step_rpm": self.step_rpm,
                "floors": self.floors.describe(), "claimed": self.claimed,
                "draws": len(self.draws), "refused": len(self.refused), "checked": n, "failed": len(failing),
                "passed": self.passed, "fraction": {k: frac(p) for k, p in preds.items()},
                "failure_probability_upper_95": bound(preds["all"]),
                "floor_failure_upper_95": {k: bound(p) for k, p in preds.items() if k != "all"},
                "bound": "one-sided 95 % Clopper-Pearson over the checked (not refused) draws",
                "worst": self.worst(), "failing": [d.index for d in failing],
                "failing_files": [f"failing/draw-{d.index}.toml" for d in failing],
                "refused_draws": [{"draw": d.index, "reason": d.refused} for d in self.refused],
                "cost": "a draw costs a plant build and a check (the plant is rebuilt per draw)"}

    def rows(self) -> list[dict[str, Any]]:
        """``draws.csv``: one row per draw (booleans as 1/0, empty where not judged)."""
        def b(v) -> Any:
            return "" if v is None else int(bool(v))
        out = []
        for d in self.draws:
            row = {"index": d.index, "refused": int(bool(d.refused)), "passed": b(d.passed),
                   "stable_fitted": b(d.stable_fitted), "stable_exact": b(d.stable_exact)}
            row.update({f"met_{f}": b(d.met.get(f)) for f in self.floors.checks})
            row.update({k: ("" if d.worst.get(k) is None else repr(d.worst[k])) for k in WORST})
            row.update({k: repr(v) for k, v in zip(self.uncertainty.keys, d.x)})
            out.append(row)
        return out

    def failing_models(self) -> dict[str, bytes]:
        """Every failing draw's model file (``failing/draw-<i>.toml``): ``shfes-check FILE --claimed --model``
        takes it and reproduces the draw."""
        return {f"failing/draw-{d.index}.toml":
                self.uncertainty.model_text(self.model_text, np.asarray(d.x), label(d.index, self.seed)).encode()
                for d in self.failing}

    def files(self) -> dict[str, bytes]:
        """``report.json``, ``draws.csv``, the uncertainty file as read (``uncertainty.toml``) and the model file
        it varies as read (``model.toml``: with the uncertainty file and a draw's row, the draw's plant), ``robust.png``
        and every failing draw's model file; the same bytes for any number of workers."""
        return {"report.json": json_bytes(self.summary()), "draws.csv": csv_bytes(self.rows()),
                "uncertainty.toml": self.uncertainty_bytes, "model.toml": self.model_text.encode(),
                **{n: png_bytes(f) for n, f in self.plot().items()}, **self.failing_models()}

    def plot(self) -> dict[str, Figure]:
        """``robust.png``: histograms over the checked draws of the least damping and the worst sensitivity peak,
        each with its floor."""
        fig = Figure(figsize=(8, 3.5), layout="constrained")
        ax = fig.subplots(1, 2)
        for a, key, limit, what in ((ax[0], "min_damping_ratio", self.floors.min_damping, "least damping ratio"),
                                    (ax[1], "sensitivity_peak", zone_limit(self.floors.zone), "sensitivity peak")):
            v = [d.worst[key] for d in self.checked if d.worst.get(key) is not None]
            if v:
                a.hist(v, bins=min(30, max(5, len(v) // 3)), color="C0", alpha=0.8)
            if np.isfinite(limit):
                a.axvline(limit, color="r", ls="--", lw=0.8,
                          label=f"floor {limit:g}" if key == "min_damping_ratio" else f"zone {self.floors.zone}")
                a.legend(fontsize=7)
            a.set_xlabel(what)
            a.set_ylabel("draws")
            a.grid(alpha=0.3)
        fig.suptitle(f"{self.target}: {len(self.checked) - len(self.failing)} of {len(self.checked)} draws pass "
                     f"({len(self.refused)} refused), seed {self.seed}", fontsize=10)
        return {"robust.png": fig}


def resolve_box(target: Controller | GainSchedule | PathLike, uncertainty: PathLike | None,
                box_scale: float | None, *, claimed: bool = True) -> tuple[str, float]:
    """The uncertainty file and box scale a run over a box draws from: ``uncertainty`` as given, else (with
    ``claimed``) the one the target's claims name, else the shipped one; ``box_scale`` as given, else the
    claims' where the file is the claims', else 1."""
    claims = claims_of(target) if claimed and uncertainty is None else {}
    if "uncertainty" in claims:
        path, scale = str(named_file(claims["uncertainty"])), claims["box_scale"]
    else:
        path, scale = str(uncertainty if uncertainty is not None else DEFAULT_UNCERTAINTY), 1.0
    scale = float(scale if box_scale is None else box_scale)
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"box_scale = {box_scale!r}: must be in (0, 1]")
    return path, scale


def plan_draws(target: Controller | GainSchedule | PathLike, uncertainty: Uncertainty, from_rpm: float | None,
               to_rpm: float | None, step_rpm: float, *, claimed: bool = True) -> tuple[CheckPlan, bool]:
    """The check every draw runs, on the uncertainty's nominal model: the target's claimed range and floors when
    ``claimed`` and it claims any, else the check's defaults (the values given here override either). Returns
    the plan and whether it is the claimed one."""
    if claimed:
        try:
            return plan_check(target, from_rpm, to_rpm, step_rpm, model=uncertainty.model_path(), claimed=True), True
        except NoClaims:
            pass
    return plan_check(target, from_rpm, to_rpm, step_rpm, model=uncertainty.model_path()), False


@single_blas_thread()
def monte_carlo(target: Controller | GainSchedule | PathLike, uncertainty: PathLike | None = None,
                draws: int = 100, seed: int = 0, *, box_scale: float | None = None, from_rpm: float | None = None,
                to_rpm: float | None = None, step_rpm: float = 10.0, claimed: bool = True, jobs: int = 1,
                scheduler: Any = None, floors: Floors | None = None, progress: bool = False) -> MonteCarloResult:
    """Check a controller or schedule on ``draws`` random plants of an uncertainty box.

    A draw costs a plant build and a check: the plant is rebuilt per draw from the drawn model file (measured,
    one core, ``benchmarks/bench_draw.py``: 0.37 s for the build and 6.2 s for the check of the robust schedule
    over its 251 speeds, 25 ms a speed).

    Parameters
    ----------
    target : Controller, GainSchedule or path
        A controller, a schedule, a controller file (TOML) or a ``schedule.json``.
    uncertainty : path, optional
        The uncertainty file (default: the one the target's claims name, with ``claimed``, else the shipped
        ``tuning/uncertainty.toml``); its ``[base] model`` is the plant every draw varies (it replaces the model
        the target's claims name).
    box_scale : float, optional
        Draw from the file's box scaled by this about its nominal point, (0, 1] (default: the claims' scale when
        the box is the claims', else 1).
    draws : int
        Number of draws n [-], 1..100000: rows 0..n-1 of ``Uncertainty.sample(n, seed)``.
    seed : int
        Seed of the draws (PCG64) [-].
    from_rpm, to_rpm : float, optional
        The range [rpm] (default: the claims' with ``claimed``, else 2500-5000).
    step_rpm : float
        Grid step [rpm].
    claimed : bool
        Take the range and floors the target claims, when it claims any (else the check's defaults).
    jobs : int
        Processes on this machine (1: in this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address or client: the draws run on its workers (needs the ``dask`` extra; the target
        and uncertainty files must be readable at the same paths there).
    floors : Floors, optional
        Judge every draw with these floors instead (e.g. a spec's goals, :func:`~shfes_opt.tuning.claims.
        spec_floors`: two controllers side by side on the same floors); the range stays the claims'.
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    MonteCarloResult
        Identical (but ``wall_s`` and ``workers``) for any ``jobs`` and any cluster.
    """
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or not 1 <= draws <= MAX_DRAWS:
        raise ValueError(f"draws = {draws!r}: must be a whole number in 1..{MAX_DRAWS}")
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or not 1 <= jobs <= 256:
        raise ValueError(f"jobs = {jobs!r}: must be a whole number in 1..256")
    if scheduler is not None and jobs != 1:
        raise ValueError("jobs and scheduler: give one (a process pool here, or a Dask cluster)")
    t0 = time.perf_counter()
    ref = str(target) if isinstance(target, (str, Path)) else target
    unc_path, scale = resolve_box(ref, uncertainty, box_scale, claimed=claimed)
    unc_bytes = read_input_file(unc_path)
    unc = load_uncertainty(unc_path).scaled(scale)
    model_text = read_input_file(unc.model_path()).decode("utf-8")
    points = unc.sample(int(draws), int(seed))
    plan, claimed = plan_draws(ref, unc, from_rpm, to_rpm, step_rpm, claimed=claimed)
    plan = plan if floors is None else dataclasses.replace(plan, floors=floors)
    controller, theta = plan.controller, plan.theta
    args = [(ref, unc_path, i, tuple(float(v) for v in points[i]), int(seed), plan.from_rpm, plan.to_rpm,
             plan.step_rpm, claimed, scale, floors) for i in range(int(draws))]
    bar = tqdm(total=len(args), unit="draw", desc="checking draws", disable=not progress, file=sys.stderr,
               leave=False)
    try:
        if scheduler is not None:
            got, workers = _on_dask(scheduler, args, bar)
        elif jobs > 1:
            workers = f"{min(jobs, len(args))} processes"
            with ProcessPoolExecutor(max_workers=min(jobs, len(args))) as pool:
                futs = [pool.submit(check_draw, *a) for a in args]
                got = [_tick(f.result(), bar) for f in futs]
        else:
            workers = "1 process"
            got = [_tick(check_draw(*a), bar) for a in args]
    finally:
        bar.close()
    return MonteCarloResult(
        target=controller.name, target_file=record_name(controller.path) if controller.path else None,
        target_sha256=hashlib.sha256(read_input_file(controller.path)).hexdigest() if controller.path else None,
        schedule=theta is not None, uncertainty=unc, uncertainty_bytes=unc_bytes, model_text=model_text,
        seed=int(seed), draws=tuple(sorted(got, key=lambda d: d.index)), from_rpm=plan.from_rpm,
        to_rpm=plan.to_rpm, step_rpm=plan.step_rpm, floors=plan.floors, claimed=claimed and floors is None,
        wall_s=time.perf_counter() - t0, workers=workers)


def _tick(d: Draw, bar) -> Draw:
    bar.update(1)
    return d


def _on_dask(scheduler: Any, args: list[tuple], bar) -> tuple[list[Draw], str]:
    """The draws on a Dask distributed cluster: ``scheduler`` an address (a client is opened and closed here)
    or a ``distributed.Client``; results collected in draw order."""
    # the optional extra, imported only when a cluster is asked for
    from distributed import Client

    own = isinstance(scheduler, str)
    client = Client(scheduler) if own else scheduler
    try:
        futs = [client.submit(check_draw, *a, pure=False) for a in args]
        got = [_tick(f.result(), bar) for f in futs]
        n = len(client.scheduler_info().get("workers", {}))
        return got, f"Dask, {n} worker{'s' if n != 1 else ''}"
    finally:
        if own:
            client.close()


__all__ = ["DEFAULT_UNCERTAINTY", "Draw", "MonteCarloResult", "check_draw", "clopper_pearson_upper", "label",
           "monte_carlo", "plan_draws", "resolve_box"]
