"""Controller blocks of Eqs. (21)-(26): lead, lag, notch and low-pass stages, the PD law with tilt cross terms, and the
digital implementation (sampling, zero-order hold, computation delay, DAC limit).

Each block is a small frozen dataclass whose numeric fields are tuning variables. Its transfer function is
written once, as polynomial coefficients in s (``tf``; the fields may be numbers or CasADi symbols, so an NLP
differentiates through them), from which come

* ``transfer``: the response at complex frequencies, with numpy (tests, plots);
* ``discrete``: the section coefficients the sampled-data simulator runs (:mod:`shfes_opt.sim.discrete`), by the
  bilinear transform at the sample rate (:func:`bilinear`), prewarped where the stage says so (notches and
  low-pass stages at their frequency, so that a notch's zero lies exactly on the harmonic it removes).

The continuous realisation ``ode`` (``x' = a(x, e)``, ``y = c(x, e)``, states scaled to the input's size, as CasADi
expressions) is the one other form: a state-space realisation is more than its transfer function (the state
scaling sets the linear analysis' conditioning), so it stays written out, and a test checks that it realises
``tf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from shfes_opt.components.bearing import AXIS_GROUPS

TWO_PI = 2.0 * np.pi


def _sqrt(v: Any) -> Any:
    return ca.sqrt(v) if isinstance(v, (ca.SX, ca.MX)) else np.sqrt(v)


def _sin(v: Any) -> Any:
    return ca.sin(v) if isinstance(v, (ca.SX, ca.MX)) else np.sin(v)


def bilinear(num: list, den: list, fs: float, prewarp: Any = None) -> tuple[list, list]:
    """Bilinear transform (Tustin, ``s = c (1 - z^-1)/(1 + z^-1)``) of a first- or second-order transfer function.

    Parameters
    ----------
    num, den
        Coefficients in s, highest power first (equal lengths, 2 or 3); numbers or CasADi expressions.
    fs
        Sample rate [Hz].
    prewarp
        Frequency [rad/s] where the discrete response equals the continuous one exactly
        (``c = w / tan(w / (2 fs))``), or None (plain Tustin, ``c = 2 fs``).

    Returns
    -------
    (b, a) with ``a[0] = 1``: H(z) = (b0 + b1 z^-1 + ...) / (1 + a1 z^-1 + ...).
    """
    if prewarp is None:
        c = 2.0 * fs
    else:
        tan = ca.tan if isinstance(prewarp, (ca.SX, ca.MX)) else np.tan
        c = prewarp / tan(prewarp / (2.0 * fs))
    if len(num) == 2:
        b = [num[0] * c + num[1], -num[0] * c + num[1]]
        a = [den[0] * c + den[1], -den[0] * c + den[1]]
    else:
        c2 = c * c
        b = [num[0] * c2 + num[1] * c + num[2], -2 * num[0] * c2 + 2 * num[2], num[0] * c2 - num[1] * c + num[2]]
        a = [den[0] * c2 + den[1] * c + den[2], -2 * den[0] * c2 + 2 * den[2], den[0] * c2 - den[1] * c + den[2]]
    return [bk / a[0] for bk in b], [1.0] + [ak / a[0] for ak in a[1:]]


def _response(num: list, den: list, s: np.ndarray) -> np.ndarray:
    """num(s) / den(s) at the complex frequencies ``s`` [rad/s]."""
    s = np.asarray(s)
    return np.polyval(num, s) / np.polyval(den, s)


class _Stage:
    """A SISO stage of the controller: its transfer function from :meth:`coefficients`, its one source."""

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        """(numerator, denominator) in s, highest power first, and the prewarp frequency [rad/s] (None: plain
        Tustin) at spin speed ``omega`` [rad/s]."""
        raise NotImplementedError

    def tf(self, omega: Any = 0.0) -> tuple[list, list]:
        """(numerator, denominator) coefficients in s, highest power first, at spin speed ``omega`` [rad/s]."""
        num, den, _ = self.coefficients(omega)
        return num, den

    def transfer(self, s: np.ndarray, omega: float = 0.0) -> np.ndarray:
        """The transfer function at complex frequencies ``s`` [rad/s], spin speed ``omega`` [rad/s]."""
        return _response(*self.tf(omega), s)

    def discrete(self, fs: float, omega: Any = 0.0) -> tuple[list, list]:
        """The stage sampled at ``fs`` [Hz]: (b, a) of :func:`bilinear`, prewarped where :meth:`coefficients`
        says, at spin speed ``omega`` [rad/s] (a CasADi expression for a tracking notch: re-discretised as the
        speed moves). ``len(b) - 1`` is ``n_states``."""
        num, den, warp = self.coefficients(omega)
        return bilinear(num, den, fs, warp)


@dataclass(frozen=True)
class Lead(_Stage):
    """Lead stage (alpha T s + 1) / (T s + 1), Eq. (24).

    alpha = (1 + sin phi) / (1 - sin phi), T = 1 / (omega_c sqrt(alpha)); the phase peaks at ``phi`` at
    ``omega_c``.

    Parameters
    ----------
    max_phase_deg
        Maximum phase phi [deg], in (0, 90).
    center_hz
        Centre frequency omega_c / (2 pi) [Hz].
    """

    max_phase_deg: Any
    center_hz: Any
    n_states = 1

    def alpha_t(self) -> tuple[Any, Any]:
        s = _sin(self.max_phase_deg * np.pi / 180.0)
        alpha = (1 + s) / (1 - s)
        return alpha, 1.0 / (TWO_PI * self.center_hz * _sqrt(alpha))

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        alpha, t = self.alpha_t()
        return [alpha * t, 1.0], [t, 1.0], None

    def ode(self, x: Any, e: Any, omega: Any) -> tuple[Any, Any]:
        alpha, t = self.alpha_t()
        return (e - x) / t, alpha * e + (1 - alpha) * x


@dataclass(frozen=True)
class Lag(_Stage):
    """Lag stage (s + z) / (s + p), Eq. (26); DC gain z/p.

    Parameters
    ----------
    zero_hz, pole_hz
        z / (2 pi) and p / (2 pi) [Hz].
    """

    zero_hz: Any
    pole_hz: Any
    n_states = 1

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        z, p = TWO_PI * self.zero_hz, TWO_PI * self.pole_hz
        return [1.0, z], [1.0, p], None

    def ode(self, x: Any, e: Any, omega: Any) -> tuple[Any, Any]:
        z, p = TWO_PI * self.zero_hz, TWO_PI * self.pole_hz
        # (s + z)/(s + p) = 1 + (z - p)/(s + p); state x = p/(s + p) e has the input's scale
        return p * (e - x), e + (z - p) / p * x


@dataclass(frozen=True)
class Notch(_Stage):
    """Notch stage (s^2 + w^2) / (s^2 + 2 zeta beta w s + (beta w)^2), Eq. (25).

    The notch frequency is ``w = 2 pi frequency_hz`` when ``harmonic == 0``; otherwise it tracks the spin,
    ``w = max(harmonic |omega|, 2 pi frequency_hz)``, i.e. it is parked at ``min_frequency_hz``
    below the speed at which its harmonic reaches that frequency (a notch cannot sit at 0 Hz).

    Parameters
    ----------
    zeta
        Damping of the poles (sets width and depth) [-].
    beta
        Pole offset: the poles sit at beta w [-].
    frequency_hz
        Fixed notch frequency [Hz] (used when ``harmonic == 0``); for a tracking notch, the lowest
        frequency it is parked at [Hz].
    harmonic
        0 for a fixed notch, else the runout harmonic n it tracks (structural, not a tuning variable).
    depth
        Blend with the identity, ``1 - depth (1 - N)``: 1 is the full notch of Eq. (25), 0 no notch. The gain
        at the notch frequency is ``1 - depth`` exactly (N(jw) = 0 whatever zeta and beta), and the notch's
        phase excursion around it scales with ``depth``: a speed-scheduled depth fades a runout notch in only
        where the runout would saturate an amplifier, and out where it would cross a lightly damped mode.
        Not in Eq. (25) (the paper's notches are full); files without it are full notches.
    """

    zeta: Any
    beta: Any
    frequency_hz: Any
    harmonic: int = 0
    depth: Any = 1.0
    n_states = 2

    def omega_n(self, omega: Any) -> Any:
        base = TWO_PI * self.frequency_hz
        if self.harmonic == 0:
            return base
        if isinstance(omega, (ca.SX, ca.MX)) or isinstance(base, (ca.SX, ca.MX)):
            return ca.fmax(self.harmonic * ca.fabs(omega), base)
        return np.maximum(self.harmonic * np.abs(omega), base)

    def ode(self, x: Any, e: Any, omega: Any) -> tuple[Any, Any]:
        w = self.omega_n(omega)
        wp = self.beta * w
        # x1 = e wp^2/(s^2 + 2 zeta wp s + wp^2) (input-scaled), x2 = x1'/wp
        x1, x2 = x[0], x[1]
        dx1 = wp * x2
        dx2 = wp * (e - x1) - 2 * self.zeta * wp * x2
        # N = 1 + ((w^2 - wp^2) - 2 zeta wp s) / (s^2 + 2 zeta wp s + wp^2); output 1 + depth (N - 1)
        y = e + self.depth * ((w**2 - wp**2) / wp**2 * x1 - 2 * self.zeta * x2)
        return ca.vertcat(dx1, dx2), y

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        """Eq. (25) blended with the identity, ``(1 - depth) den + depth (s^2 + w^2)`` over ``den``, prewarped
        at the notch frequency w."""
        w = self.omega_n(omega)
        wp = self.beta * w
        den = [1.0, 2 * self.zeta * wp, wp ** 2]
        num = [(1 - self.depth) * dk + self.depth * nk for dk, nk in zip(den, [1.0, 0.0, w ** 2])]
        return num, den, w


@dataclass(frozen=True)
class Lowpass(_Stage):
    """Second-order low-pass stage w^2 / (s^2 + 2 zeta w s + w^2): the low-pass filters N_f of Eq. (21)
    (the paper's nomenclature: "matrix of the low pass filters"), which roll the loop off below the
    housing's modes.

    Parameters
    ----------
    frequency_hz
        w / (2 pi) [Hz].
    zeta
        Damping ratio [-] (0.707: Butterworth).
    """

    frequency_hz: Any
    zeta: Any
    n_states = 2

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        """Prewarped at w."""
        w = TWO_PI * self.frequency_hz
        return [0.0, 0.0, w ** 2], [1.0, 2 * self.zeta * w, w ** 2], w

    def ode(self, x: Any, e: Any, omega: Any) -> tuple[Any, Any]:
        w = TWO_PI * self.frequency_hz
        x1, x2 = x[0], x[1]                       # x1 = output, x2 = x1'/w
        return ca.vertcat(w * x2, w * (e - x1) - 2 * self.zeta * w * x2), x1


@dataclass(frozen=True)
class DerivativeFilter(_Stage):
    """The derivative filter of Eq. (21), written tau s / (s + tau) so that D is the low-frequency derivative
    gain (the paper's D s/(s + tau) equals this with its D = our D tau).

    Parameters
    ----------
    cutoff_hz
        tau / (2 pi) [Hz].
    """

    cutoff_hz: Any
    n_states = 1

    def coefficients(self, omega: Any) -> tuple[list, list, Any]:
        tau = TWO_PI * self.cutoff_hz
        return [tau, 0.0], [1.0, tau], None

    def ode(self, x: Any, e: Any, omega: Any) -> tuple[Any, Any]:
        tau = TWO_PI * self.cutoff_hz
        return tau * (e - x), tau * (e - x)


@dataclass(frozen=True)
class CrossPath:
    """The tilt cross terms' own path (issue 18): each tilt axis's scaled signal ``T_u2v (u - u^T)`` through
    these stages (in order) and this derivative filter, into the cross terms P_c and D_c of Eqs. (22)-(23).

    Without it (the paper's Eq. 21) the cross terms act on the direct path's output: its stages (leads, notches)
    and its derivative filter, whose cut-off is set for the direct damping (1.5 kHz), so a cross damping keeps
    acting far above the nutation it is meant for. With it, the cross path has a cut-off (and stages) of its own
    and the direct PD law has no cross terms. Tuning variables: the filter's cut-off and every stage field.

    Parameters
    ----------
    derivative
        The cross path's derivative filter tau_c s / (s + tau_c) (D_c is the low-frequency cross damping).
    stages
        The cross path's stages (:class:`Lead`, :class:`Lag`, :class:`Notch`, :class:`Lowpass`), applied before
        both the P_c and the D_c term.
    """

    derivative: DerivativeFilter
    stages: tuple = ()

    @property
    def n_states(self) -> int:
        return sum(st.n_states for st in self.stages) + self.derivative.n_states

    def transfer(self, s: np.ndarray, omega: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The responses from a tilt axis's signal to what P_c and D_c multiply, at complex frequencies ``s``
        [rad/s]: ``(G, G tau_c s/(s + tau_c))`` with G the product of the stages."""
        g = np.ones_like(np.asarray(s, complex))
        for st in self.stages:
            g = g * st.transfer(s, omega)
        return g, g * self.derivative.transfer(s, omega)


@dataclass(frozen=True)
class Digital:
    """Digital implementation: sampling with a zero-order hold, computation delay, DAC range.

    For linear analysis the sample-and-hold and the computation delay are one dead time
    ``T = computation_delay_s + 1 / (2 sample_rate_hz)`` (the ZOH's mean delay of half a sample), represented by
    a second-order Pade approximant per channel; for T = 150 us its phase error is 7e-6 deg at the 165 Hz
    nutation, 0.002 deg at 500 Hz and 0.06 deg at 1 kHz. The DAC limit clips the controller output.

    Parameters
    ----------
    sample_rate_hz
        Controller sample rate [Hz].
    computation_delay_s
        Delay from sampling to output [s].
    dac_limit_v
        Output range +-dac_limit_v [V].
    """

    sample_rate_hz: float
    computation_delay_s: float
    dac_limit_v: float
    n_states = 2

    @property
    def dead_time_s(self) -> float:
        return self.computation_delay_s + 0.5 / self.sample_rate_hz

    def ode(self, x: Any, e: Any, omega: Any, extra_delay_s: Any = 0.0) -> tuple[Any, Any]:
        """The Pade dead time's states and output; ``extra_delay_s`` [s] (a number or a CasADi expression) is the
        plant's signal-chain delay beyond this one (``sensor.latency_s``), added to the dead time."""
        t = self.dead_time_s + extra_delay_s
        # (1 - sT/2 + (sT)^2/12)/(1 + sT/2 + (sT)^2/12) = 1 - (12/T) s / (s^2 + 6 s/T + 12/T^2)
        wn = math.sqrt(12.0) / t                     # x1 = e wn^2/den (input-scaled), x2 = x1'/wn
        x1, x2 = x[0], x[1]
        dx1 = wn * x2
        dx2 = wn * (e - x1) - (6.0 / t) * x2
        y = e - (12.0 / t) / wn * x2
        return ca.vertcat(dx1, dx2), y

    def tf(self, omega: float = 0.0) -> tuple[list, list]:
        """The Pade approximant (1 - sT/2 + (sT)^2/12) / (1 + sT/2 + (sT)^2/12), coefficients highest power first.
        The sampled-data simulator has no discrete form of it: there the delay is a shift register and the hold
        the DAC's (:mod:`shfes_opt.sim.discrete`)."""
        t = self.dead_time_s
        return [t * t / 12, -t / 2, 1.0], [t * t / 12, t / 2, 1.0]

    def transfer(self, s: np.ndarray, omega: float = 0.0) -> np.ndarray:
        return _response(*self.tf(omega), s)


@dataclass(frozen=True)
class PDGains:
    """Proportional and derivative gains of one axis group [V/m or V/rad; V s/m or V s/rad]."""

    p: Any
    d: Any


@dataclass(frozen=True)
class CrossGains:
    """Tilt cross-coupling terms P_thc [V/rad] and D_thc [V s/rad] of Eqs. (22)-(23)."""

    p: Any
    d: Any


def pd_law(gains: dict, cross: CrossGains, filtered: list, deriv: list, cross_filtered: list | None = None,
           cross_deriv: list | None = None) -> Any:
    """The PD law's five outputs (CasADi) from each axis's filtered signal and its derivative filter's output:
    ``P filtered + D deriv`` with the cross terms of Eqs. (22)-(23) on those (the paper's Eq. 21), or, given the
    cross path's signals (``cross_filtered``, ``cross_deriv``: a controller's own ``[cross]`` path), the direct
    law without cross terms plus the cross terms on the cross path's signals. ``gains`` maps each group to its
    :class:`PDGains`."""
    direct = cross if cross_filtered is None else CrossGains(0.0, 0.0)
    p, d = pd_matrices(gains["tilt"], gains["radial"], gains["axial"], direct)
    v = ca.mtimes(ca.SX(p), ca.vertcat(*filtered)) + ca.mtimes(ca.SX(d), ca.vertcat(*deriv))
    if cross_filtered is not None:
        zero = PDGains(0.0, 0.0)
        pc, dc = pd_matrices(zero, zero, zero, cross)
        v = v + ca.mtimes(ca.SX(pc), ca.vertcat(*cross_filtered)) + ca.mtimes(ca.SX(dc), ca.vertcat(*cross_deriv))
    return v


def pd_matrices(tilt: PDGains, radial: PDGains, axial: PDGains, cross: CrossGains) -> tuple[Any, Any]:
    """P and D of Eqs. (22)-(23) over [theta_x, theta_y, x, y, z]:

    P tilt block [[P, P_c], [-P_c, P]], D tilt block [[D, -D_c], [D_c, D]].
    """
    sym = any(isinstance(v, (ca.SX, ca.MX)) for g in (tilt, radial, axial, cross) for v in (g.p, g.d))
    z = ca.SX.zeros(5, 5) if sym else np.zeros((5, 5))
    p, d = (ca.SX(z) if sym else z.copy()), (ca.SX(z) if sym else z.copy())
    by_group = {"tilt": tilt, "radial": radial, "axial": axial}
    for k, g in enumerate(AXIS_GROUPS):
        p[k, k] = by_group[g].p
        d[k, k] = by_group[g].d
    p[0, 1], p[1, 0] = cross.p, -cross.p
    d[0, 1], d[1, 0] = -cross.d, cross.d
    return p, d
