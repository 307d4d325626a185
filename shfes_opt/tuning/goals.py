"""Tuning goals: small named factories of constraints (and the epigraph objective) on the linearised loop.

Each goal turns one evaluated scenario (a plant at a speed, :class:`CaseEval`) into a few constraint values
``g <= 0`` with their exact gradients with respect to the tuning vector theta, in the manner of systune's tuning
goals. Nonsmoothness is handled as follows, and says so in the report:

* **max over poles** (damping floors, decay rate): a Kreisselmeier-Steinhauser smooth max
  ``KS = max + log(sum exp(rho (g_i - max))) / rho`` of the poles' normalised margins; it bounds the true max
  from above by at most ``log(N)/rho`` (conservative), and poles leave or join the set smoothly because
  their weight is ``exp(rho g_i)``;
* **max over frequency** (sensitivity peaks): every local maximum near the largest is found and refined at
  each evaluation and held fixed for its derivative (envelope theorem); they enter one KS smooth max per axis,
  so a second resonance overtaking the first moves the constraint continuously;
* **sums of harmonic amplitudes** (headroom) are smooth away from a zero amplitude.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shfes_opt.analysis.metrics import (
    RIGID_BODY_SHARE,
    harmonic_sources,
    physical_pole_sets,
    rotor_shares,
)
from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS
from shfes_opt.numerics.modal import ModalForm, diagonal_peaks
from shfes_opt.numerics.poles import damping_ratios, oscillatory
from shfes_opt.system.closedloop import ClosedLoop, LinearClosedLoop
from shfes_opt.tuning.derivatives import (
    SparseDerivative,
    block_solve,
    eigen_derivatives,
    transfer_derivative,
)

#: Representative axes of the three groups, each group's first (theta_y, y mirror theta_x, x by the quarter-turn
#: symmetry).
GROUP_AXES = {g: AXIS_GROUPS.index(g) for g in GROUPS}


@dataclass
class CaseEval:
    """One scenario at one theta: linearisation, modal form, eigenvalue derivatives and cached solves.

    With ``d`` None (and ``n_par`` 0) the goals give their values alone, every gradient of width 0: no
    derivative is formed and no adjoint solved (the worst-case search's sweeps, which compare values only).
    """

    label: str
    speed_rpm: float
    cl: ClosedLoop
    lin: LinearClosedLoop
    form: ModalForm
    d: dict[str, SparseDerivative] | None
    n_par: int
    _dlam: list | None = field(default=None, repr=False)

    @property
    def dlam(self) -> list[np.ndarray]:
        if self._dlam is None:
            self._dlam = ([np.zeros((blk.lam.size, 0), complex) for blk in self.form.blocks] if self.d is None
                          else eigen_derivatives(self.form, self.d["A"]))
        return self._dlam

    def _kept(self) -> list[np.ndarray]:
        """Per block, its physical poles once: the upper half plane of a real block, all of the j block."""
        return physical_pole_sets(self.form)

    def pole_values(self) -> np.ndarray:
        """Every physical pole once [1/s], in the order of :meth:`poles` (without the derivatives)."""
        return np.concatenate([blk.lam[keep] for blk, keep in zip(self.form.blocks, self._kept())])

    def poles(self) -> tuple[np.ndarray, np.ndarray]:
        """Every physical pole once (upper half plane for real blocks, all of the j block) and d lambda."""
        keep = self._kept()
        return self.pole_values(), np.concatenate([dl[k] for dl, k in zip(self.dlam, keep)])

    def rotor_share(self) -> np.ndarray:
        """Rotor's share of each pole's kinetic energy (rotor and housing, with their mass matrices:
        :meth:`~shfes_opt.system.plant.Plant.rotor_energy_share`), same order as :meth:`poles`."""
        return rotor_shares(self.cl, self.form, self._kept())


def _ks(values: np.ndarray, grads: np.ndarray, rho: float) -> tuple[float, np.ndarray]:
    """Kreisselmeier-Steinhauser smooth max of ``values`` and its gradient."""
    if values.size == 0:
        return -1.0, np.zeros(grads.shape[1])
    top = values.max()
    e = np.exp(rho * (values - top))
    ks = top + np.log(e.sum()) / rho
    return float(ks), (e / e.sum()) @ grads


def _zeta_and_grad(lam: np.ndarray, dlam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mod = np.abs(lam)
    zeta = damping_ratios(lam)
    dmod = (lam.conj()[:, None] * dlam).real / mod[:, None]
    dzeta = -(dlam.real * mod[:, None] - lam.real[:, None] * dmod) / mod[:, None] ** 2
    return zeta, dzeta


@dataclass(frozen=True)
class Goal:
    """Base: ``names`` of the constraints a scenario gives, ``evaluate`` their values and gradients."""

    def names(self) -> list[str]:
        raise NotImplementedError

    def evaluate(self, ev: CaseEval) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


@dataclass(frozen=True)
class MinDamping(Goal):
    """Damping ratio of every pole below ``f_max_hz`` at least ``floor`` (rotor rigid-body modes: ``rigid_floor``).

    Rigid-body modes (nutation, precession, radial, axial) are the poles whose rotor share of kinetic energy is
    above :data:`~shfes_opt.analysis.metrics.RIGID_BODY_SHARE` (one half; the check's
    :func:`~shfes_opt.analysis.metrics.rigid_body_poles` by the same rule). Values are ``KS((floor - zeta_i)/floor)``: <= 0 when met.
    """

    floor: float
    rigid_floor: float
    f_max_hz: float = 1000.0
    rho: float = 40.0

    def names(self) -> list[str]:
        return ["min_damping", "rigid_body_damping"]

    def evaluate(self, ev):
        lam, dlam = ev.poles()
        sel = (np.abs(lam) <= 2 * np.pi * self.f_max_hz) & (np.abs(lam) > 0)
        lam, dlam = lam[sel], dlam[sel]
        zeta, dzeta = _zeta_and_grad(lam, dlam)
        osc = oscillatory(lam)
        rigid = osc & (ev.rotor_share()[sel] > RIGID_BODY_SHARE)
        out_v, out_g = [], []
        for mask, floor in ((osc, self.floor), (rigid, self.rigid_floor)):
            v, g = _ks((floor - zeta[mask]) / floor, -dzeta[mask] / floor, self.rho)
            out_v.append(v)
            out_g.append(g)
        return np.array(out_v), np.array(out_g)


@dataclass(frozen=True)
class MinDecay(Goal):
    """Every pole (damping below :data:`~shfes_opt.numerics.poles.BRANCH_CUT_DAMPING`, any frequency) decays at
    least at ``rate_per_s``: Re lambda <= -rate.

    This is the stability constraint with a margin; the eddy fit's real stand-ins for the fractional branch
    cut (damping 1) are left out, as the exact-eddy verification leaves them out.
    """

    rate_per_s: float
    rho: float = 40.0

    def names(self) -> list[str]:
        return ["min_decay"]

    def evaluate(self, ev):
        lam, dlam = ev.poles()
        osc = oscillatory(lam)
        v, g = _ks((self.rate_per_s + lam.real[osc]) / self.rate_per_s, dlam.real[osc] / self.rate_per_s, self.rho)
        return np.array([v]), g[None, :]


@dataclass(frozen=True)
class MaxSensitivity(Goal):
    """ISO 14839-3 sensitivity peak of each axis group below the epigraph variable t (and t <= ``peak``).

    One value per group, ``KS(|S_kk(j w_i)|) - t`` over the ``n_peaks`` largest refined local maxima w_i of the
    group's axis within ``7/rho`` of its largest (lower ones weigh under 1e-3): a smooth upper bound of the
    peak, higher by at most ``log(N)/rho`` (0.022 for three close peaks); each maximum's derivative is taken at its frequency (envelope
    theorem). The caller adds the dependence on t (the last decision variable).
    """

    peak: float
    rho: float = 50.0
    n_peaks: int = 3
    band_hz: tuple[float, float] = (0.1, 5000.0)
    newton: bool = False           #: refine the peaks by Newton's method (:func:`diagonal_peaks`); the tuner's: not

    def names(self) -> list[str]:
        return [f"sensitivity_{g}" for g in GROUP_AXES]

    def peaks(self, ev: CaseEval) -> list[tuple[int, float]]:
        """(axis, frequency [rad/s]) of the local maxima that enter the constraints at this evaluation."""
        lin, form = ev.lin, ev.form
        d = lin.input_slice("d_in")
        # with Newton's refinement the groups' axes alone (each channel's peaks are its own); without, every
        # axis, as the tuner's evaluations always were
        axes = np.array(list(GROUP_AXES.values()) if self.newton else range(lin.C["e"].shape[0]))
        tr = form.transfer(lin.C["e"][axes], lin.B[:, d][:, axes], lin.D["e"][:, d][np.ix_(axes, axes)])
        found = diagonal_peaks(tr, form.poles(), w_min=2 * np.pi * self.band_hz[0],
                               w_max=2 * np.pi * self.band_hz[1], n=400, local=True, newton=self.newton)
        out = []
        for k in GROUP_AXES.values():
            peaks = found[int(np.flatnonzero(axes == k)[0])]
            top = peaks[0][1]
            out += [(k, w) for w, v in peaks[:self.n_peaks] if v >= top - 7.0 / self.rho]
        return out

    def evaluate(self, ev):
        lin, form = ev.lin, ev.form
        d = lin.input_slice("d_in")
        peaks = self.peaks(ev)
        vals, grads = [], []
        for k in GROUP_AXES.values():
            v_k, g_k = [], []
            for w in (w for kk, w in peaks if kk == k):
                s = 1j * w
                b_col = np.array([d.start + k])
                x = block_solve(form, s, lin.B[:, b_col])[:, 0]
                val = lin.C["e"][k] @ x + lin.D["e"][k, d.start + k]
                v_k.append(abs(val))
                if ev.d is None:
                    g_k.append(np.zeros(0))
                    continue
                y = block_solve(form, s, lin.C["e"][k][:, None], transpose=True)[:, 0]
                dval = transfer_derivative(x, y, ev.d, "e", b_col, k, np.ones(1), ev.n_par)
                g_k.append((np.conj(val) * dval).real / abs(val))
            v, g = _ks(np.array(v_k), np.array(g_k), self.rho)
            vals.append(v)
            grads.append(g)
        return np.array(vals), np.array(grads)


@dataclass(frozen=True)
class AmplifierHeadroom(Goal):
    """Each amplifier's voltage and current amplitude under runout and imbalance (summed over the sources, a
    bound on the peak) at most ``(1 - headroom)`` of its limit, and the DAC command within ``(1 - headroom)``
    of its range. Values: amplitude / allowed - 1."""

    headroom: float

    def names(self) -> list[str]:
        return [f"{q}_{g}" for q in ("voltage", "current", "dac") for g in GROUP_AXES]

    def evaluate(self, ev):
        lin, form = ev.lin, ev.form
        model = ev.cl.plant.model
        w = lin.omega_rad_per_s
        cols = np.r_[lin.input_slice("runout"), lin.input_slice("f_imbalance")]
        sources = [(f, u) for _, f, u in harmonic_sources(model, w)]
        ch = model.amplifier.channels()
        allowed = {"v_amp": [c.voltage_limit_v for c in ch], "i_coil": [c.current_limit_a for c in ch],
                   "v_cmd": [ev.cl.controller.digital.dac_limit_v] * 5}
        outs = (("voltage", "v_amp"), ("current", "i_coil"), ("dac", "v_cmd"))
        vals = {(q, g): 0.0 for q, _ in outs for g in GROUP_AXES}
        grads = {(q, g): np.zeros(ev.n_par) for q, _ in outs for g in GROUP_AXES}
        rows = np.hstack([np.array([lin.C[name][k] for k in GROUP_AXES.values()]).T for _, name in outs])
        for freq in sorted({f for f, _ in sources}):
            s = 1j * freq
            us = [u for f, u in sources if f == freq]
            xs = [block_solve_complex(form, s, lin.B[:, cols], u) for u in us]
            if ev.d is not None:
                left = block_solve(form, s, rows, transpose=True)          # one solve for all 9 output rows
                ys = {name: left[:, 3 * j:3 * j + 3] for j, (_, name) in enumerate(outs)}
            for q, name in outs:
                for j, (g, k) in enumerate(GROUP_AXES.items()):
                    lim = allowed[name][k] * (1 - self.headroom)
                    for u, x in zip(us, xs):
                        y = lin.C[name][k] @ x + lin.D[name][k, cols] @ u
                        amp = abs(y)
                        if amp == 0:
                            continue
                        vals[(q, g)] += amp / lim
                        if ev.d is not None:
                            dy = transfer_derivative(x, ys[name][:, j], ev.d, name, cols, k, u, ev.n_par)
                            grads[(q, g)] += (np.conj(y) * dy).real / amp / lim
        keys = [(q, g) for q, _ in outs for g in GROUP_AXES]
        return np.array([vals[k] - 1.0 for k in keys]), np.array([grads[k] for k in keys])


def block_solve_complex(form: ModalForm, s: complex, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(sI - A)^-1 B u`` for a complex phasor ``u`` (real and imaginary parts solved apart)."""
    rhs = np.stack([b @ u.real, b @ u.imag], axis=1)
    x = block_solve(form, s, rhs)
    return x[:, 0] + 1j * x[:, 1]
