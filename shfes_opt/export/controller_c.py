"""The digital controller as C99 for a DSP: the simulator's own discrete step (:mod:`shfes_opt.sim.discrete`) put
through CasADi's code generator, in double and in single precision, with a small fixed-size API around it.

What the C computes per sample is what :class:`~shfes_opt.sim.loop.SampledLoop` computes: the scaled error
``e = T_u2v (u - u_target)`` (T_u2v = diag(1/G_sn), the model's calibrated sensor gains, Eq. 21), every stage as a
direct-form-II-transposed section (Tustin; notches and low-pass stages prewarped; a tracking notch re-discretised
from the measured speed every sample), the PD law with the tilt cross terms, the clip to the DAC range and the
computation delay (a shift register). The CasADi expression graph of that step is the one source: the C is
generated from it, never written a second time.

* A controller file: its own tuning vector (:meth:`Controller.pack`) is substituted as constants before the code
  is generated (CasADi folds every constant sub-expression: the lead's sin and sqrt are gone).
* A gain schedule: the tuning vector is computed in C from the measured speed, with the schedule's exact
  interpolation (:meth:`GainSchedule.theta`): the table of design speeds, piecewise linear in speed, in the
  logarithm for the parameters positive at every design (the table of logarithms is computed here, so the C calls
  only ``exp``), the end designs held outside the range, a design speed giving its design exactly.

The float variant is single precision throughout: every literal gets an ``f`` suffix and every libm call its
``f`` variant (it compiles cleanly under ``-Wdouble-promotion``). Both variants have their own prefix (``shfes_``
and ``shfes_f_``) so that one program can link both.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from shfes_opt.components.bearing import AXIS_GROUPS, AXIS_NAMES
from shfes_opt.control.blocks import Notch, pd_matrices
from shfes_opt.control.controller import Controller, sensor_scaling
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.model import ModelParams
from shfes_opt.inputs.params import FILE_KEY, InputError, read_input_file
from shfes_opt.output.files import json_bytes
from shfes_opt.sim.discrete import DiscreteController, build_discrete
from shfes_opt.tuning.schedule import KIND as SCHEDULE_KIND
from shfes_opt.tuning.schedule import GainSchedule
from shfes_opt.units import RPM, to_rad_per_s
from shfes_opt.workflows.common import as_controller, as_model, as_schedule, claimed_model_file

KIND = "shfes-opt exported controller"

#: The C file names per precision.
FILES = {"double": ("shfes_controller.h", "shfes_controller.c"),
         "float": ("shfes_controller_f.h", "shfes_controller_f.c")}

#: libm functions a DSP library has (TI's RTS, CMSIS-DSP's math, the C99 library): the generated code may call
#: these and no others; each has its ``f`` variant in single precision.
LIBM = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp", "log", "log10",
        "sqrt", "pow", "fabs", "fmin", "fmax", "floor", "ceil", "fmod", "erf", "expm1", "log1p")

#: CasADi's scalar helpers in its generated code and what they become here.
_HELPERS = {"casadi_fabs": "fabs", "casadi_fmax": "fmax", "casadi_fmin": "fmin", "casadi_sq": "{p}_sq"}


@dataclass(frozen=True)
class _Precision:
    name: str            # "double" | "float"
    real: str            # C type
    prefix: str          # function prefix
    macro: str           # macro prefix
    suffix: str          # literal suffix
    libm_suffix: str     # libm name suffix


PRECISIONS = {"double": _Precision("double", "double", "shfes", "SHFES", "", ""),
              "float": _Precision("float", "float", "shfes_f", "SHFES_F", "f", "f")}


@dataclass(frozen=True)
class ExportSource:
    """What is exported: a controller (its own tuning vector) or a schedule (its structure and table), the model
    whose calibrated sensor gains scale the error, and the source file's name and SHA-256."""

    controller: Controller
    schedule: GainSchedule | None
    model: ModelParams
    path: str
    sha256: str

    @property
    def kind(self) -> str:
        return "schedule" if self.schedule is not None else "controller"

    @property
    def scale(self) -> np.ndarray:
        """T_u2v of Eq. (21), as the simulator takes it (``SampledLoop.scale``)."""
        return sensor_scaling(self.model.sensor.calibrated_gains())

    def theta(self, omega: float) -> np.ndarray:
        """The tuning vector the controller runs at ``omega`` [rad/s]."""
        if self.schedule is None:
            return self.controller.pack()
        return self.schedule.theta(omega / RPM)


def load_source(file: str | Path, model: str | Path | None = None) -> ExportSource:
    """Read a controller file (TOML) or a gain schedule (``schedule.json``: a JSON file of the schedule's kind);
    the model is ``model`` or the one the file's claims name (else the default). A bad file is an InputError."""
    path = Path(file)
    blob = read_input_file(path)
    digest = hashlib.sha256(blob).hexdigest()
    if _is_schedule(path, blob):
        sched = as_schedule(path)
        ctrl, claims = sched.structure, sched.claims
    else:
        ctrl = as_controller(path)
        sched, claims = None, ctrl.claims
    try:
        build_discrete(ctrl)        # refuses a computation delay that is not a whole number of samples
    except ValueError as exc:
        raise InputError(ctrl.path or path, FILE_KEY, None, str(exc)) from None
    mdl = as_model(claimed_model_file(model, claims, str(path)))
    return ExportSource(ctrl, sched, mdl, str(path), digest)


def _is_schedule(path: Path, blob: bytes) -> bool:
    if path.suffix.lower() == ".json":
        return True
    if path.suffix.lower() == ".toml":
        return False
    head = blob.lstrip()[:1]
    if head == b"{":
        return True
    if SCHEDULE_KIND.encode() in blob[:4096]:
        raise InputError(path, FILE_KEY, str(path), "looks like a schedule; name it *.json")
    return False


# ---- the CasADi step and its C ----------------------------------------------------------------------------------
def core_function(src: ExportSource, name: str = "core") -> tuple[ca.Function, DiscreteController]:
    """The exported step as one CasADi function ``(xc, u, u_target, omega[, theta]) -> (xc_next, v_out)``: the
    simulator's discrete step with ``e = T_u2v (u - u_target)`` in front (as ``SampledLoop`` forms it) and, for a
    controller, its tuning vector substituted as constants."""
    ctrl = src.controller
    dc = build_discrete(ctrl)
    xc, u, ut, om = (ca.SX.sym("xc", dc.layout.n), ca.SX.sym("u", 5), ca.SX.sym("u_target", 5),
                     ca.SX.sym("omega"))
    e = ca.DM(src.scale) * (u - ut)
    if src.schedule is not None:
        th = ca.SX.sym("theta", len(ctrl.parameter_names()))
        nxt, v = dc.step(xc, e, om, th)
        return ca.Function(name, [xc, u, ut, om, th], [nxt, v]), dc
    nxt, v = dc.step(xc, e, om, ctrl.pack())
    return ca.Function(name, [xc, u, ut, om], [nxt, v]), dc


_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_CALL = re.compile(r"\b([A-Za-z_]\w*)\s*\(")
_KEYWORDS = {"if", "while", "for", "return", "sizeof", "switch"}


def _core_body(f: ca.Function, prec: _Precision) -> str:
    """CasADi's generated C of ``f``'s computation alone (its ``casadi_f0``), renamed, in the precision's type,
    its helpers replaced by libm's (or a local square), its literals and libm calls in single precision for
    float. Anything unexpected in the generated code is refused rather than passed on."""
    if f.sz_iw() != 0:
        raise RuntimeError(f"the generated step needs integer work ({f.sz_iw()}); not supported")
    cg = ca.CodeGenerator(f"{prec.prefix}_gen.c", {"casadi_real": prec.real, "with_header": False,
                                                    "with_export": False, "verbose": False})
    cg.add(f)
    code = cg.dump()
    m = re.search(r"^static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                  r"casadi_real\* w, int mem\) \{\n(.*?)^\}\n", code, re.S | re.M)
    if m is None:
        raise RuntimeError("CasADi's generated code has no casadi_f0 of the expected form")
    body = m.group(1)
    if re.search(r"\b(iw|mem)\b", body):
        raise RuntimeError("the generated step uses CasADi's integer work or memory; not supported")
    body = re.sub(r"\bcasadi_real\b", prec.real, body)
    body = re.sub(r"\bcasadi_int\b", "long long", body)
    for helper, repl in _HELPERS.items():
        body = re.sub(rf"\b{helper}\(", repl.format(p=prec.prefix) + "(", body)
    left = set(re.findall(r"\bcasadi_\w+", body))
    if left:
        raise RuntimeError(f"CasADi's generated code calls helpers this exporter does not know: {sorted(left)}")
    for fn in set(_CALL.findall(body)):
        if fn not in LIBM and fn not in _KEYWORDS and fn != f"{prec.prefix}_sq":
            raise RuntimeError(f"the generated step calls {fn}(), not a libm function a DSP library has")
    if prec.libm_suffix:
        body = _CALL.sub(lambda mm: (mm.group(1) + prec.libm_suffix if mm.group(1) in LIBM else mm.group(1)) + "(",
                         body)
        body = _LITERAL.sub(lambda mm: mm.group(1) + prec.suffix, body)
    return f"static int {prec.prefix}_core(const {prec.real}** arg, {prec.real}** res, {prec.real}* w) {{\n" \
           f"  (void)w;\n{body}}}\n"


def _lit(v: float, prec: _Precision) -> str:
    """A finite number as a C literal: the shortest decimal that reads back as the same double (then rounded
    to the nearest float by the compiler, for float)."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"non-finite constant {v!r} in the exported controller")
    s = repr(v)
    if "." not in s and "e" not in s:
        s += ".0"
    return s + prec.suffix


def _array(values, prec: _Precision, per_line: int = 4) -> str:
    items = [_lit(v, prec) for v in values]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n    " + ",\n    ".join(lines) + "\n  }"


def _slices(layout) -> list[tuple[str, slice]]:
    """The state layout's blocks and their slices, in order."""
    out, start = [], 0
    for block, size in layout.blocks:
        out.append((block, slice(start, start + size)))
        start += size
    return out


def _libm_calls(code: str) -> list[str]:
    """The libm functions ``code`` calls (comments and strings left out)."""
    code = re.sub(r'"[^"\n]*"', '""', re.sub(r"/\*.*?\*/", " ", code, flags=re.S))
    names = set(_CALL.findall(code))
    out = set()
    for fn in LIBM:
        for variant in (fn, fn + "f"):
            if variant in names:
                out.add(variant)
    return sorted(out)


@dataclass(frozen=True)
class _Generated:
    header: str
    source: str
    libm: list[str]


def generate_c(src: ExportSource, precision: str = "double") -> _Generated:
    """The header and source file of one precision (see the module docstring)."""
    prec = PRECISIONS[precision]
    p, M, T = prec.prefix, prec.macro, prec.real
    f, dc = core_function(src, f"{p}_core")
    core = _core_body(f, prec)
    ctrl = src.controller
    names = ctrl.parameter_names()
    nt, n, sz_w = len(names), dc.layout.n, max(1, int(f.sz_w()))
    hname = FILES[precision][0]
    lim = ctrl.digital.dac_limit_v
    fs = ctrl.digital.sample_rate_hz

    # ---- the tuning vector: constants, or the schedule's table and interpolation
    if src.schedule is None:
        theta_c = (f"static const {T} {p}_theta_own[{M}_N_THETA] = {_array(ctrl.pack(), prec)};\n\n"
                   f"void {p}_theta({T} omega_rad_per_s, {T} theta[{M}_N_THETA])\n{{\n  int j;\n"
                   f"  (void)omega_rad_per_s;\n  for (j = 0; j < {M}_N_THETA; ++j) theta[j] = {p}_theta_own[j];\n}}\n")
        theta_doc = ("The tuning vector is the controller file's own, compiled in as constants (shfes_theta returns "
                     "it).").replace("shfes", p)
    else:
        sc = src.schedule
        nd = sc.design_rpm.size
        logs = np.where(sc.log[None, :], np.log(np.where(sc.log[None, :], sc.thetas, 1.0)), 0.0)
        rows = ",\n  ".join(_array(r, prec) for r in sc.thetas)
        lrows = ",\n  ".join(_array(r, prec) for r in logs)
        flags = ", ".join("1" if b else "0" for b in sc.log)
        one = _lit(1.0, prec)
        theta_c = f"""#define {M}_N_DESIGN {nd}
/* design speeds [rpm], increasing */
static const {T} {p}_design_rpm[{M}_N_DESIGN] = {_array(sc.design_rpm, prec)};
/* the tuning vector at each design speed (schedule.json's theta) */
static const {T} {p}_design_theta[{M}_N_DESIGN][{M}_N_THETA] = {{
  {rows}
}};
/* its natural logarithm where the parameter is interpolated in log (0 elsewhere; computed by the exporter) */
static const {T} {p}_design_log[{M}_N_DESIGN][{M}_N_THETA] = {{
  {lrows}
}};
/* 1: interpolated in log (positive at every design), 0: linearly */
static const unsigned char {p}_in_log[{M}_N_THETA] = {{{flags}}};

void {p}_theta({T} omega_rad_per_s, {T} theta[{M}_N_THETA])
{{
  /* GainSchedule.theta(omega / RPM): the end designs outside the range, a design speed its design exactly,
     else piecewise linear in speed (in log where in_log) between the neighbouring designs */
  const {T} rpm = omega_rad_per_s / {_lit(RPM, prec)};
  int i, j;
  if (!(rpm > {p}_design_rpm[0]) || rpm >= {p}_design_rpm[{M}_N_DESIGN - 1]) {{
    i = !(rpm > {p}_design_rpm[0]) ? 0 : {M}_N_DESIGN - 1;      /* NaN: the lowest design */
    for (j = 0; j < {M}_N_THETA; ++j) theta[j] = {p}_design_theta[i][j];
    return;
  }}
  i = 1;
  while ({p}_design_rpm[i] < rpm) ++i;           /* the first design at or above rpm */
  if ({p}_design_rpm[i] == rpm) {{
    for (j = 0; j < {M}_N_THETA; ++j) theta[j] = {p}_design_theta[i][j];
    return;
  }}
  {{
    const {T} w = (rpm - {p}_design_rpm[i - 1]) / ({p}_design_rpm[i] - {p}_design_rpm[i - 1]);
    for (j = 0; j < {M}_N_THETA; ++j) {{
      if ({p}_in_log[j])
        theta[j] = exp{prec.libm_suffix}(({one} - w) * {p}_design_log[i - 1][j] + w * {p}_design_log[i][j]);
      else
        theta[j] = ({one} - w) * {p}_design_theta[i - 1][j] + w * {p}_design_theta[i][j];
    }}
  }}
}}
"""
        theta_doc = (f"The tuning vector is computed from the measured speed every sample ({p}_theta): the "
                     f"schedule's {nd} designs at {', '.join(f'{r:g}' for r in sc.design_rpm)} rpm, piecewise "
                     "linear in speed (in the logarithm for the parameters positive at every design), the end "
                     "designs held outside the range: GainSchedule.theta exactly.")

    name_list = ",\n  ".join(f'"{nm}"' for nm in names)
    theta_arg = f"  arg[4] = th;\n  {p}_theta(omega_rad_per_s, th);\n" if src.schedule is not None else ""
    theta_decl = f"  {T} th[{M}_N_THETA];\n" if src.schedule is not None else ""
    zero = _lit(0.0, prec)
    wrapper = f"""
static const char* const {p}_names[{M}_N_THETA] = {{
  {name_list}
}};

const char* {p}_parameter_name(int i)
{{
  return (i >= 0 && i < {M}_N_THETA) ? {p}_names[i] : 0;
}}

void {p}_init({p}_state* s)
{{
  int i;
  for (i = 0; i < {M}_N_STATE; ++i) s->xc[i] = {zero};
  for (i = 0; i < 5; ++i) s->u_target[i] = {zero};
}}

void {p}_set_target({p}_state* s, const {T} u_target_volts[5])
{{
  int i;
  for (i = 0; i < 5; ++i) s->u_target[i] = u_target_volts[i];
}}

void {p}_step({p}_state* s, const {T} u_volts[5], {T} omega_rad_per_s, {T} dac_volts[5])
{{
  {T} xn[{M}_N_STATE], v[5], w[{sz_w}];
{theta_decl}  const {T}* arg[5];
  {T}* res[2];
  int i;
  arg[0] = s->xc;
  arg[1] = u_volts;
  arg[2] = s->u_target;
  arg[3] = &omega_rad_per_s;
{theta_arg}  res[0] = xn;
  res[1] = v;
  (void){p}_core(arg, res, w);
  for (i = 0; i < {M}_N_STATE; ++i) s->xc[i] = xn[i];
  for (i = 0; i < 5; ++i) dac_volts[i] = v[i];
}}
"""
    helpers = f"static {T} {p}_sq({T} x) {{ return x * x; }}\n" if f"{p}_sq(" in core else ""
    body = helpers + "\n" + core + "\n" + theta_c + wrapper
    libm = _libm_calls(body)
    lm = ", ".join(libm) if libm else "none"
    layout = "; ".join(f"{b}: {sl.start}..{sl.stop - 1}" for b, sl in _slices(dc.layout))
    guard = f"{M}_CONTROLLER_H"
    comment = f"""/* {hname}: the digital controller of shfes-opt, exported by shfes-export ({precision} precision).

   Source: {record_name(src.path)} ({src.kind}), SHA-256 {src.sha256}
   Model (sensor gains of T_u2v): {record_name(src.model.path)}, SHA-256 {src.model.sha256}
   Controller: {ctrl.name}

   Per call of {p}_step (one sample at {fs:g} Hz): e = T_u2v (u - u_target) with T_u2v = diag(1/G_sn) (the model's
   calibrated sensor gains), every stage a direct-form-II-transposed section (Tustin; notches and low-pass
   stages prewarped at their frequency; tracking notches re-discretised from omega every sample), the PD law
   with the tilt cross terms, the clip to +-{lim:g} V and a computation delay of {dc.delay} sample(s): the
   returned commands were computed {dc.delay} sample(s) earlier, to be held by the DAC over this sample interval.
   This is the simulator's discrete controller (shfes_opt/sim/discrete.py), generated from its CasADi graph.
   {theta_doc}

   Axis order of u_volts and dac_volts: {', '.join(AXIS_NAMES)} (sensor volts in, DAC volts out).
   omega_rad_per_s: the measured spin speed [rad/s]; it must be finite.
   The set point u_target [V] is zero after {p}_init; {p}_set_target changes it.
   {p}_init zeroes the state (filters at rest, delay line zero: the first command is 0 V).

   No dynamic memory; the state is the fixed-size struct below; no static mutable data (reentrant).
   libm functions called: {lm} (nothing else of the C library).
   State layout (xc indices): {layout}.
*/"""
    header = f"""{comment}
#ifndef {guard}
#define {guard}

#define {M}_N_STATE {n}
#define {M}_N_THETA {nt}
#define {M}_DELAY_SAMPLES {dc.delay}
#define {M}_SAMPLE_RATE_HZ {_lit(fs, prec)}
#define {M}_DAC_LIMIT_V {_lit(lim, prec)}

#ifdef __cplusplus
extern "C" {{
#endif

typedef struct {p}_state {{
  {T} xc[{M}_N_STATE];     /* the controller's state (layout above) */
  {T} u_target[5];          /* the set point in sensor volts */
}} {p}_state;

/* zero state, zero set point */
void {p}_init({p}_state* s);
/* the set point u_target [V], five sensor voltages */
void {p}_set_target({p}_state* s, const {T} u_target_volts[5]);
/* one sample: five sensor voltages and the measured speed in, the five DAC commands out */
void {p}_step({p}_state* s, const {T} u_volts[5], {T} omega_rad_per_s, {T} dac_volts[5]);
/* the tuning vector the controller runs at omega_rad_per_s */
void {p}_theta({T} omega_rad_per_s, {T} theta[{M}_N_THETA]);
/* the name of tuning parameter i (Controller.parameter_names), 0 outside 0..{M}_N_THETA-1 */
const char* {p}_parameter_name(int i);

#ifdef __cplusplus
}}
#endif

#endif /* {guard} */
"""
    source = (f"{comment}\n#include <math.h>\n#include \"{hname}\"\n\n"
              f"/* the step: generated by CasADi {ca.__version__} from the simulator's discrete controller */\n"
              f"{body}")
    return _Generated(header, source, libm)


# ---- sections.json --------------------------------------------------------------------------------------------
def _pole_zero(b, a) -> dict:
    """Pole radius and zero and pole frequencies of a second-order section, from its double coefficients and
    from the same rounded to single precision (the sensitivity of the section to float coefficients)."""
    fs_free = {}
    for label, dtype in (("double", np.float64), ("float32", np.float32)):
        bb = np.asarray(b, dtype).astype(np.float64)
        aa = np.asarray(a, dtype).astype(np.float64)
        poles, zeros = np.roots(aa), np.roots(bb) if abs(bb[0]) > 0 else np.array([])
        fs_free[label] = {"pole_radius": float(np.max(np.abs(poles))),
                          "pole_angle_rad": float(np.max(np.abs(np.angle(poles)))),
                          "zero_radius": float(np.max(np.abs(zeros))) if zeros.size else 0.0,
                          "zero_angle_rad": float(np.max(np.abs(np.angle(zeros)))) if zeros.size else 0.0}
    d, s = fs_free["double"], fs_free["float32"]
    return dict(fs_free, float32_minus_double={k: s[k] - d[k] for k in d})


def _sections_at(src: ExportSource, dc: DiscreteController, rpm: float) -> dict:
    ctrl = src.controller
    fs = ctrl.digital.sample_rate_hz
    omega = float(to_rad_per_s(rpm))
    theta = src.theta(omega)
    num = ctrl.unpack([float(v) for v in theta])

    def stage_entry(label: str, st, k: int) -> dict:
        b, a = st.discrete(fs, omega)
        entry = {"state": label, "type": type(st).__name__.lower(), "b": [float(x) for x in b],
                 "a": [float(x) for x in a]}
        if isinstance(st, Notch):
            w = float(st.omega_n(omega))
            entry.update(tracking=st.harmonic != 0, harmonic=st.harmonic,
                         inputs={"zeta": float(st.zeta), "beta": float(st.beta),
                                 "frequency_hz": float(st.frequency_hz), "depth": float(st.depth)},
                         omega_n_rad_per_s=w, prewarp_c=w / math.tan(w / (2 * fs)))
        if len(b) == 3:
            entry["float_sensitivity"] = _pole_zero(b, a)
        return entry

    axes = {}
    for name, g in zip(AXIS_NAMES, AXIS_GROUPS):
        ax = {"stages": [stage_entry(f"{name}.stage{k}.{type(st).__name__.lower()}", st, k)
                         for k, st in enumerate(num.stages[g])],
              "derivative": stage_entry(f"{name}.derivative", num.derivative, 0)}
        if num.cross_path is not None and g == "tilt":
            ax["cross"] = {"stages": [stage_entry(f"{name}.cross.stage{k}.{type(st).__name__.lower()}", st, k)
                                      for k, st in enumerate(num.cross_path.stages)],
                           "derivative": stage_entry(f"{name}.cross.derivative", num.cross_path.derivative, 0)}
        axes[name] = ax
    own = num.cross_path is not None
    direct = num.cross if not own else type(num.cross)(0.0, 0.0)
    p, d = pd_matrices(num.gains["tilt"], num.gains["radial"], num.gains["axial"], direct)
    gains = {"P": np.asarray(p, float), "D": np.asarray(d, float)}
    if own:
        zero = type(num.gains["tilt"])(0.0, 0.0)
        pc, dcm = pd_matrices(zero, zero, zero, num.cross)
        gains.update(P_cross=np.asarray(pc, float), D_cross=np.asarray(dcm, float))
    return {"rpm": float(rpm), "omega_rad_per_s": omega,
            "theta": dict(zip(ctrl.parameter_names(), (float(v) for v in theta))),
            "gains": gains, "axes": axes}


def sections(src: ExportSource, speeds_rpm) -> dict:
    """Every axis's sections (b, a) at each of ``speeds_rpm`` and the metadata of the exported controller."""
    ctrl = src.controller
    dc = build_discrete(ctrl)
    fs = ctrl.digital.sample_rate_hz
    out = {
        "kind": KIND,
        "source": {"file": record_name(src.path), "kind": src.kind, "sha256": src.sha256},
        "model": {"file": record_name(src.model.path), "sha256": src.model.sha256},
        "controller": ctrl.name,
        "sample_rate_hz": fs, "sample_time_s": 1.0 / fs,
        "delay_samples": dc.delay, "dac_limit_v": ctrl.digital.dac_limit_v,
        "n_state": dc.layout.n, "n_theta": len(ctrl.parameter_names()),
        "state_layout": {b: [sl.start, sl.stop] for b, sl in _slices(dc.layout)},
        "axes": list(AXIS_NAMES),
        "sensor_scaling_T_u2v": [float(v) for v in src.scale],
        "signal_flow": ("e = T_u2v (u - u_target) per axis [rad, m]; the axis's stages in order; the derivative "
                        "filter on the stages' output; v = P filtered + D derivative (5x5, the tilt cross terms "
                        "off the diagonal; with a cross path, + P_cross and D_cross on its own signals); clip to "
                        "+-dac_limit_v; delay_samples samples of delay; held by the DAC"),
        "section_form": ("direct form II transposed; H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2), "
                         "a[0] = 1; first-order sections have two coefficients each"),
        "tracking_notches": ("re-discretised from the measured speed omega every sample: w = max(harmonic |omega|, "
                             "2 pi frequency_hz), wp = beta w, den = [1, 2 zeta wp, wp^2], num = (1 - depth) den + "
                             "depth [1, 0, w^2] (in s), bilinear with c = w / tan(w / (2 sample_rate_hz)); inputs: "
                             "each notch's harmonic, frequency_hz, zeta, beta, depth (listed per section) and "
                             "omega. The (b, a) listed hold at the stated speed only"),
        "float_sensitivity": ("per second-order section: pole radius and angle, zero radius and angle from the "
                              "double coefficients and from the same rounded to single precision"),
        "speeds": [_sections_at(src, dc, r) for r in speeds_rpm],
    }
    if src.schedule is not None:
        sc = src.schedule
        out["schedule"] = {"design_speeds_rpm": [float(v) for v in sc.design_rpm],
                           "interpolation": ("piecewise linear in speed, in the logarithm where log is true; the end "
                                             "designs held outside the range; a design speed gives its design"),
                           "log": [bool(b) for b in sc.log], "parameters": ctrl.parameter_names()}
    return out


def default_speeds(src: ExportSource) -> list[float]:
    """Where sections.json states the sections by default: a schedule's design speeds; a controller's claimed
    range's middle (its [claims] from_rpm and to_rpm), else standstill."""
    if src.schedule is not None:
        return [float(v) for v in src.schedule.design_rpm]
    c = src.controller.claims
    if "from_rpm" in c and "to_rpm" in c:
        return [0.5 * (float(c["from_rpm"]) + float(c["to_rpm"]))]
    return [0.0]


def export_files(src: ExportSource, speeds_rpm=None) -> dict[str, bytes]:
    """The result folder's files: both precisions' header and source, and ``sections.json``."""
    files = {}
    libm = {}
    for precision, (h, c) in FILES.items():
        g = generate_c(src, precision)
        files[h], files[c] = g.header.encode(), g.source.encode()
        libm[precision] = g.libm
    sec = sections(src, default_speeds(src) if speeds_rpm is None else list(speeds_rpm))
    sec["libm"] = libm
    sec["files"] = {p: list(v) for p, v in FILES.items()}
    files["sections.json"] = json_bytes(sec, newline=True)
    return files
