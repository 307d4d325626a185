"""The 5-axis controller of Eq. (21), its file format (``tuning/*.toml``) and its parameter vector.

    v = (P + D tau s/(s + tau)) [L_l L_g N_f] T_u2v (u - u^T)                                     (Eq. 21)

Per axis the sensor signal is scaled to metres or radians by ``T_u2v = diag(1/G_sn)`` (so the gains are in
V/m and V/rad), filtered by that axis group's stages (lead, lag, notch: Eqs. 24-26, in file order), then the
PD law with the tilt cross terms (Eqs. 22-23) mixes the axes, and the digital dead time and DAC limit
follow. x and y (theta_x and theta_y) share one group's parameters: the bearing is axisymmetric.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np

from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS
from shfes_opt.control.blocks import (
    CrossGains,
    CrossPath,
    DerivativeFilter,
    Digital,
    Lag,
    Lead,
    Lowpass,
    Notch,
    PDGains,
    pd_law,
)
from shfes_opt.inputs.params import InputError, Provenance, Section, open_parameter_file
from shfes_opt.inputs.ranges import CONTROLLER_RANGES

STAGE_TYPES = {"lead": Lead, "lag": Lag, "notch": Notch, "lowpass": Lowpass}
#: Stage fields that are structure, not tuning variables.
STRUCTURAL_FIELDS = {"harmonic"}


@dataclass(frozen=True)
class Controller:
    """A complete controller: gains, stages per axis group, derivative filter and digital implementation."""

    name: str
    description: str
    gains: dict[str, PDGains]
    cross: CrossGains
    derivative: DerivativeFilter
    stages: dict[str, tuple]
    digital: Digital
    path: str = ""
    sha256: str = ""
    provenance: tuple[Provenance, ...] = ()
    claims: dict = dataclasses.field(default_factory=dict)
    #: The cross terms' own path (``[cross]``, issue 18); None: they act on the direct path's output (Eq. 21).
    cross_path: CrossPath | None = None

    # ---- parameter vector -------------------------------------------------------------------------------
    def parameter_names(self) -> list[str]:
        """Names of the tuning variables in :meth:`pack` order."""
        names = []
        for g in GROUPS:
            names += [f"{g}.p", f"{g}.d"]
        names += ["cross.p", "cross.d", "derivative.cutoff_hz"]
        for g in GROUPS:
            for k, st in enumerate(self.stages[g]):
                kind = type(st).__name__.lower()
                names += [f"{g}.stage{k}.{kind}.{f.name}" for f in dataclasses.fields(st)
                          if f.name not in STRUCTURAL_FIELDS]
        if self.cross_path is not None:
            names.append("cross.derivative.cutoff_hz")
            for k, st in enumerate(self.cross_path.stages):
                kind = type(st).__name__.lower()
                names += [f"cross.stage{k}.{kind}.{f.name}" for f in dataclasses.fields(st)
                          if f.name not in STRUCTURAL_FIELDS]
        return names

    def _values(self) -> list[Any]:
        vals = []
        for g in GROUPS:
            vals += [self.gains[g].p, self.gains[g].d]
        vals += [self.cross.p, self.cross.d, self.derivative.cutoff_hz]
        for g in GROUPS:
            for st in self.stages[g]:
                vals += [getattr(st, f.name) for f in dataclasses.fields(st) if f.name not in STRUCTURAL_FIELDS]
        if self.cross_path is not None:
            vals.append(self.cross_path.derivative.cutoff_hz)
            for st in self.cross_path.stages:
                vals += [getattr(st, f.name) for f in dataclasses.fields(st) if f.name not in STRUCTURAL_FIELDS]
        return vals

    def pack(self) -> np.ndarray:
        """The tuning variables as a float vector (see :meth:`parameter_names`)."""
        return np.array([float(v) for v in self._values()])

    def unpack(self, theta: Any) -> "Controller":
        """A copy whose tuning variables are the entries of ``theta`` (numbers or CasADi symbols)."""
        it = iter(range(len(self.parameter_names())))
        take = lambda: theta[next(it)]  # noqa: E731
        gains = {g: PDGains(p=take(), d=take()) for g in GROUPS}
        cross = CrossGains(p=take(), d=take())
        derivative = DerivativeFilter(cutoff_hz=take())
        def refill(sts: tuple) -> tuple:
            return tuple(type(st)(**{f.name: (getattr(st, f.name) if f.name in STRUCTURAL_FIELDS else take())
                                    for f in dataclasses.fields(st)}) for st in sts)
        stages = {g: refill(self.stages[g]) for g in GROUPS}
        cross_path = None
        if self.cross_path is not None:
            cross_path = CrossPath(DerivativeFilter(cutoff_hz=take()), refill(self.cross_path.stages))
        return dataclasses.replace(self, gains=gains, cross=cross, derivative=derivative, stages=stages,
                                   cross_path=cross_path)

    # ---- dynamics ---------------------------------------------------------------------------------------
    def channel_states(self, group: str) -> int:
        """States of one axis of ``group``: its stages, its derivative filter, the tilt axes' cross path (when
        the file gives one), its dead time."""
        own = self.cross_path.n_states if (self.cross_path is not None and group == "tilt") else 0
        return (sum(st.n_states for st in self.stages[group]) + self.derivative.n_states + own
                + self.digital.n_states)

    @property
    def n_states(self) -> int:
        return sum(self.channel_states(g) for g in AXIS_GROUPS)

    def ode(self, xc: Any, e: Any, omega: Any, extra_delay_s: Any = 0.0) -> tuple[Any, Any]:
        """Controller state derivative and output (before the DAC limit).

        Parameters
        ----------
        xc
            Controller states (``n_states``), per axis: stage states in order, derivative filter, the cross
            path's stages and derivative filter (tilt axes, with a ``cross_path``), dead time.
        e
            Controller input T_u2v (u - u^T) per axis [rad, m].
        omega
            Spin speed [rad/s] (tracking notches): the speed the controller measures.
        extra_delay_s
            Delay beyond the controller's computation delay [s] (the plant's ``sensor.latency_s``).

        Returns
        -------
        (xc', v) with v the five output voltages [V].
        """
        axis_dx, filtered, deriv, c_filtered, c_deriv, dead_start, k = [], [], [], [], [], [], 0

        def chain(stages: tuple, derivative: DerivativeFilter, sig: Any, dxs: list) -> tuple[Any, Any]:
            nonlocal k
            for st in stages:
                d, sig = st.ode(xc[k:k + st.n_states] if st.n_states > 1 else xc[k], sig, omega)
                dxs.append(d)
                k += st.n_states
            d, dsig = derivative.ode(xc[k], sig, omega)
            dxs.append(d)
            k += derivative.n_states
            return sig, dsig

        own = self.cross_path
        for axis, g in enumerate(AXIS_GROUPS):
            dxs: list = []
            sig, dsig = chain(self.stages[g], self.derivative, e[axis], dxs)
            csig, cdsig = (chain(own.stages, own.derivative, e[axis], dxs) if own is not None and g == "tilt"
                           else (0.0, 0.0))
            axis_dx.append(dxs)
            filtered.append(sig)
            deriv.append(dsig)
            c_filtered.append(csig)
            c_deriv.append(cdsig)
            dead_start.append(k)
            k += self.digital.n_states
        v_pre = pd_law(self.gains, self.cross, filtered, deriv, *((c_filtered, c_deriv) if own is not None else ()))
        dx_all, out = [], []
        for axis in range(5):
            j = dead_start[axis]
            d, y = self.digital.ode(xc[j:j + self.digital.n_states], v_pre[axis], omega, extra_delay_s)
            dx_all += axis_dx[axis] + [d]
            out.append(y)
        return ca.vertcat(*dx_all), ca.vertcat(*out)

    def save_toml(self) -> str:
        """The controller as a ``tuning/*.toml`` text (values with their sources)."""
        src = {p.key: p.source for p in self.provenance}

        def entry(key: str, value: float, default: str) -> str:
            s = src.get(key, default).replace('"', "'")
            return f'{key.rsplit(".", 1)[-1]} = {{ value = {float(value)!r}, source = "{s}" }}'

        lines = ["[controller]", f'name = "{self.name}"', f'description = "{self.description}"', "",
                 "[digital]"]
        for f in dataclasses.fields(self.digital):
            lines.append(entry(f"digital.{f.name}", getattr(self.digital, f.name), "assumed: unchanged"))
        lines += ["", "[derivative]", entry("derivative.cutoff_hz", self.derivative.cutoff_hz, "tuned: shfes-opt")]
        for g in GROUPS:
            lines += ["", f"[gains.{g}]", entry(f"gains.{g}.p", self.gains[g].p, "tuned: shfes-opt"),
                      entry(f"gains.{g}.d", self.gains[g].d, "tuned: shfes-opt")]
        lines += ["", "[gains.cross]", entry("gains.cross.p", self.cross.p, "tuned: shfes-opt"),
                  entry("gains.cross.d", self.cross.d, "tuned: shfes-opt")]
        def stage_lines(label: str, sts: tuple) -> list[str]:
            out = []
            for k, st in enumerate(sts):
                out += ["", f"[[{label}]]", f'type = "{type(st).__name__.lower()}"']
                for f in dataclasses.fields(st):
                    key = f"{label}[{k}].{f.name}"
                    if f.name in STRUCTURAL_FIELDS:
                        out.append(f"{f.name} = {getattr(st, f.name)}")
                    elif f.name == "depth" and key not in src and float(st.depth) == 1.0:
                        continue       # a full notch, written as the file it came from (no depth key)
                    else:
                        out.append(entry(key, getattr(st, f.name), "tuned: shfes-opt"))
            return out
        for g in GROUPS:
            lines += stage_lines(f"stages.{g}", self.stages[g])
        if self.cross_path is not None:
            lines += ["", "[cross]", entry("cross.cutoff_hz", self.cross_path.derivative.cutoff_hz, "tuned: shfes-opt")]
            lines += stage_lines("cross.stages", self.cross_path.stages)
        return "\n".join(lines) + "\n"


def load_controller(path: str | Path) -> Controller:
    """Read and validate a controller file (``tuning/*.toml``).

    Raises
    ------
    InputError
        One line naming the file, the key and the value.
    """
    top, record, digest, name, description = open_parameter_file(path, "controller", CONTROLLER_RANGES)

    dg = top.section("digital")
    digital = Digital(sample_rate_hz=dg.number("sample_rate_hz", positive=True),
                      computation_delay_s=dg.number("computation_delay_s", nonnegative=True, hi=0.01),
                      dac_limit_v=dg.number("dac_limit_v", positive=True))
    dg.done()
    der = top.section("derivative")
    derivative = DerivativeFilter(cutoff_hz=der.number("cutoff_hz", positive=True))
    der.done()

    gs = top.section("gains")
    gains = {}
    for g in GROUPS:
        s = gs.section(g)
        gains[g] = PDGains(p=s.number("p", positive=True), d=s.number("d", nonnegative=True))
        s.done()
    c = gs.section("cross")
    cross = CrossGains(p=c.number("p"), d=c.number("d"))
    c.done()
    gs.done()

    claims: dict[str, Any] = {}
    if top.has("claims"):
        claims = _read_claims(top.section("claims"))

    stages: dict[str, tuple] = {g: () for g in GROUPS}
    if top.has("stages"):
        st_sec = top.section("stages")
        for g in GROUPS:
            if st_sec.has(g):
                stages[g] = _read_stages(st_sec, g, f"stages.{g}")
        st_sec.done()
    cross_path = None
    if top.has("cross"):
        cs = top.section("cross")
        cross_path = CrossPath(DerivativeFilter(cutoff_hz=cs.number("cutoff_hz", positive=True)),
                               _read_stages(cs, "stages", "cross.stages") if cs.has("stages") else ())
        cs.done()
    top.done()
    _cross_checks(top, digital, derivative, gains, stages, cross_path)
    return Controller(name=name, description=description, gains=gains, cross=cross, derivative=derivative,
                      stages=stages, digital=digital, path=str(path), sha256=digest, provenance=tuple(record),
                      claims=claims, cross_path=cross_path)


def _read_stages(sec: Section, key: str, label: str) -> tuple:
    """An array of stage tables ``[[label]]`` (the key ``key`` of ``sec``), in file order."""
    raw = sec.raw(key)
    if not isinstance(raw, list):
        raise sec.error(key, raw, f"expected an array of tables [[{label}]]")
    items = []
    for k, item in enumerate(raw):
        s = sec.item(item, f"{label}[{k}]")
        kind = s.string("type", tuple(STAGE_TYPES))
        cls = STAGE_TYPES[kind]
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name == "harmonic":
                h = item.get("harmonic", 0)
                if s.has("harmonic"):
                    s.raw("harmonic")
                if isinstance(h, bool) or not isinstance(h, int) or h < 0 or h > 20:
                    raise s.error("harmonic", h, "must be a whole number 0..20 (0: fixed notch)")
                kw["harmonic"] = h
            elif f.name == "depth" and not s.has("depth"):
                kw["depth"] = 1.0      # the paper's full notch (Eq. 25)
            else:
                kw[f.name] = s.number(f.name)        # its range: shfes_opt.inputs.ranges
        s.done()
        items.append(cls(**kw))
    return tuple(items)


#: Lowest corner P / (2 pi D) of a PD law [Hz]: a derivative time constant D/P above 16 s is no bearing law
#: (the designs here have corners of 6-20 Hz).
MIN_PD_CORNER_HZ = 0.01
#: Stage fields that are frequencies of the sampled controller, which must lie below the Nyquist rate.
_FREQUENCY_FIELDS = ("center_hz", "zero_hz", "pole_hz", "frequency_hz")


def _cross_checks(top: Section, digital: Digital, derivative: DerivativeFilter,
                  gains: dict[str, PDGains], stages: dict[str, tuple], cross_path: CrossPath | None = None) -> None:
    """Relations that physics demands between a controller's fields (one-line InputError each)."""
    nyquist = digital.sample_rate_hz / 2.0
    cutoffs = [("derivative.cutoff_hz", derivative)] + ([("cross.cutoff_hz", cross_path.derivative)]
                                                        if cross_path is not None else [])
    for key, der in cutoffs:
        if der.cutoff_hz >= nyquist:
            raise top.error(key, der.cutoff_hz, f"must be below the Nyquist rate sample_rate_hz/2 = {nyquist:g} Hz")
    lists = [(f"stages.{g}", stages[g]) for g in GROUPS]
    lists += [("cross.stages", cross_path.stages)] if cross_path is not None else []
    for label, sts in lists:
        for k, st in enumerate(sts):
            for f in _FREQUENCY_FIELDS:
                v = getattr(st, f, None)
                if v is not None and v >= nyquist:
                    raise top.error(f"{label}[{k}].{f}", v, f"must be below the Nyquist rate sample_rate_hz/2 "
                                                            f"= {nyquist:g} Hz")
    for g in GROUPS:
        gp = gains[g]
        if gp.d > 0 and gp.p / (2 * np.pi * gp.d) < MIN_PD_CORNER_HZ:
            raise top.error(f"gains.{g}.d", gp.d, f"the PD corner p/(2 pi d) = {gp.p / (2 * np.pi * gp.d):.3g} Hz "
                                                  f"is below {MIN_PD_CORNER_HZ:g} Hz (derivative time constant "
                                                  "above 16 s)")


#: Floors every check judges by default (see :mod:`shfes_opt.analysis.check`).
BASIC_FLOORS = ("stability", "damping", "zone", "headroom")
#: Floors a controller file may claim to meet: the basic ones and the optional ones a tuning spec's goals give
#: (rotor rigid-body damping, decay rate, DAC headroom), each with its value in the claims.
CLAIMABLE_FLOORS = BASIC_FLOORS + ("rigid_body", "decay", "dac")
#: The claims' key of each floor's value (the floors without one: stability).
CLAIM_KEYS = {"damping": "min_damping", "zone": "zone", "headroom": "headroom", "rigid_body": "rigid_body_damping",
              "decay": "min_decay_per_s", "dac": "dac_headroom"}


def claimed_model(name: Any, error: Callable[[str], Exception]) -> str:
    """A claim's ``model``: the name of the plant description the claims hold on (relative to the data root,
    :mod:`shfes_opt.inputs.data`; whether the file exists is asked where it is used,
    :func:`shfes_opt.workflows.common.claimed_model_file`, so ``--model`` can stand in for a model renamed or
    moved)."""
    if not isinstance(name, str) or not name:
        raise error("expected the name of a model file (relative to the data root, e.g. models/shfes-100kwh.toml)")
    return name


def _read_claims(cs: Section) -> dict[str, Any]:
    """The ``[claims]`` table: the speed range and the floors the file says it meets there, and the model file
    they hold on (``model``; the default model when absent)."""
    floors = cs.raw("floors")
    if not isinstance(floors, list) or not floors or any(f not in CLAIMABLE_FLOORS for f in floors):
        raise cs.error("floors", floors, f"expected a non-empty list from {', '.join(CLAIMABLE_FLOORS)}")
    claims: dict[str, Any] = {"floors": tuple(floors), "from_rpm": cs.bare_number("from_rpm", nonnegative=True),
                              "to_rpm": cs.bare_number("to_rpm", nonnegative=True)}
    if claims["to_rpm"] < claims["from_rpm"]:
        raise cs.error("to_rpm", claims["to_rpm"], "must not be below from_rpm")
    if "damping" in floors:
        claims["min_damping"] = cs.bare_number("min_damping", nonnegative=True, hi=1.0)
    if "zone" in floors:
        claims["zone"] = cs.string("zone", ("A", "B", "C", "D"))
    if "headroom" in floors:
        claims["headroom"] = cs.bare_number("headroom", nonnegative=True, hi=0.99)
    if "rigid_body" in floors:
        claims["rigid_body_damping"] = cs.bare_number("rigid_body_damping", nonnegative=True, hi=1.0)
    if "decay" in floors:
        claims["min_decay_per_s"] = cs.bare_number("min_decay_per_s", nonnegative=True, hi=1e4)
    if "dac" in floors:
        claims["dac_headroom"] = cs.bare_number("dac_headroom", nonnegative=True, hi=0.99)
    if cs.has("model"):
        claims["model"] = claimed_model(cs.string("model"), lambda reason: cs.error("model", cs.raw("model"), reason))
    claims.update(read_uncertainty_claims(cs.has, cs.raw, cs.error))
    cs.done()
    return claims


def read_uncertainty_claims(has: Callable[[str], bool], raw: Callable[[str], Any],
                            error: Callable[[str, Any, str], Exception]) -> dict[str, Any]:
    """The claims' uncertainty (a robust result's, issue 17): ``uncertainty`` the uncertainty file the claims hold
    over (a name relative to the data root), ``box_scale`` the scale of its box about nominal (0 < s <= 1, default
    1) and ``worst_plants`` the model files of the worst plants its search found (relative to the claiming file's
    folder), which ``shfes-check --claimed`` checks besides the claimed model. A file without ``uncertainty``
    claims one plant, its ``model``."""
    if not has("uncertainty"):
        for key in ("box_scale", "worst_plants"):
            if has(key):
                raise error(key, raw(key), "needs claims.uncertainty (the box it belongs to)")
        return {}
    name = raw("uncertainty")
    if not isinstance(name, str) or not name:
        raise error("uncertainty", name, "expected the name of an uncertainty file (relative to the data root)")
    out: dict[str, Any] = {"uncertainty": name, "box_scale": 1.0, "worst_plants": ()}
    if has("box_scale"):
        s = raw("box_scale")
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 < s <= 1:
            raise error("box_scale", s, "must be a number in (0, 1]")
        out["box_scale"] = float(s)
    if has("worst_plants"):
        w = raw("worst_plants")
        if not isinstance(w, list) or any(not isinstance(f, str) or not f for f in w):
            raise error("worst_plants", w, "expected a list of model file names (relative to this file's folder)")
        out["worst_plants"] = tuple(w)
    return out


def sensor_scaling(sensor_gains: np.ndarray) -> np.ndarray:
    """T_u2v of Eq. (21): diag(1/G_sn), sensor volts to metres and radians."""
    return 1.0 / np.asarray(sensor_gains, dtype=float)


__all__ = ["Controller", "load_controller", "sensor_scaling", "InputError"]
