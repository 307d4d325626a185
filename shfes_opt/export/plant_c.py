"""The plant's sample step as C99 for hardware-in-the-loop, and a harness that closes it with the exported
controller at a fixed step (issue 19, item 3).

The plant is the simulator's own: :meth:`SampledLoop.plant_functions` (``sense`` and ``actuate``, the same
expressions :meth:`SampledLoop.chunk_function` runs around the discrete controller) at one constant speed, a
scenario's, with that speed's discretisation (:meth:`SampledLoop.segment_parameters`) substituted as constants
and the whole expanded to scalar operations (CasADi folds every product with a structural or numeric zero), then
put through CasADi's code generator and the controller exporter's post-processing
(:func:`shfes_opt.export.controller_c._core_body`: libm's helpers, anything unexpected refused). Nothing is
written a second time: the amplifier clip (the exact coil solution), the catcher contact and the exact modal step
are the simulator's expressions.

At constant speed the exosystem (runout and imbalance at the spin phase) runs inside the modal state; only
while the scenario fades the disturbances in is it reset every sample to ``envelope(t) [cos n w t, sin n w t]``,
as :func:`shfes_opt.sim.run.run` does (the plant computes that from its sample count, so the harness passes no
phase). The initial modal state, the controller's bumpless initial state and the coil currents are ``run()``'s
own (:func:`shfes_opt.sim.run.bumpless_start`, :func:`shfes_opt.sim.run.sample_inputs`), computed here and baked in.

Files (:func:`hil_files`): ``shfes_plant.h``/``.c`` (the plant), ``shfes_hil.c`` (the harness program: the
exported double controller against the plant, N samples, the trajectory to a file, its own timing) and
``hil.json`` (what was baked in).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from shfes_opt.export.controller_c import FILES, ExportSource, _array, _core_body, _libm_calls, _lit, _Precision
from shfes_opt.inputs.data import record_name
from shfes_opt.inputs.params import InputError, read_input_file
from shfes_opt.output.files import json_bytes
from shfes_opt.sim.loop import RECORD, LoopSettings, SampledLoop
from shfes_opt.sim.prepare import prepare
from shfes_opt.sim.run import RunInputs, bumpless_start, sample_inputs
from shfes_opt.sim.scenario import Scenario, load_scenario
from shfes_opt.units import to_rpm
from shfes_opt.workflows.simulate import scenario_file

KIND = "shfes-opt hardware-in-the-loop plant"

#: The files :func:`hil_files` writes beside the controller's.
HIL_FILES = ("shfes_plant.h", "shfes_plant.c", "shfes_hil.c", "hil.json")

#: The plant's C: double precision, its own prefix (so it links with the exported controller).
_PREC = _Precision("double", "double", "shfes_plant", "SHFES_PLANT", "", "")

#: Values a sample's record holds (:data:`shfes_opt.sim.loop.RECORD`, 5 each, axis order theta_x .. z).
N_RECORD = 5 * len(RECORD)

#: Default runs of the harness whose median time it prints.
DEFAULT_REPEATS = 5


@dataclass(frozen=True)
class HilSetup:
    """One scenario's plant as the HIL export bakes it in: the loop and inputs ``run()`` would simulate, the
    speed, ``run()``'s initial states and the exosystem's reset (samples ``0 .. n_reset-1``)."""

    scenario: Scenario
    loop: SampledLoop
    inputs: RunInputs
    omega: float
    z0: np.ndarray
    xc0: np.ndarray
    i_coil0: np.ndarray
    n_reset: int
    fade_in_s: float

    @property
    def n_samples(self) -> int:
        """The scenario's duration in samples (the harness's default)."""
        return int(round(self.inputs.duration_s / self.loop.ts))


def load_hil_scenario(name: str | Path) -> Scenario:
    """A scenario file, or the name of a shipped one, for the HIL export (constant speed: kind ``fullspeed``);
    a bad file or another kind is an InputError."""
    path = scenario_file(name)
    read_input_file(path)                       # a missing, special or oversized file: one line, the file named
    scen = load_scenario(path)
    if scen.kind != "fullspeed":
        raise InputError(scen.path, "run.kind", scen.kind, "the HIL export runs one constant speed: kind fullspeed "
                         "(a ramp re-discretises the plant as the speed moves, a lift-up moves its set point)")
    return scen


def hil_setup(src: ExportSource, scenario: Scenario) -> HilSetup:
    """The scenario's loop with the exported controller (or schedule) on the source's model, and ``run()``'s
    initial states at its speed."""
    if scenario.kind != "fullspeed":
        raise ValueError(f"{scenario.path}: kind {scenario.kind}; the HIL export runs kind fullspeed")
    loop, inputs, scen = prepare(scenario, src.model, src.controller, src.schedule, None, LoopSettings(jit=False))
    ts = loop.ts
    # the exosystem's reset as run() prescribes it (every sample of the fade-in and the first at full
    # amplitude), over enough samples to see its end
    n_probe = int(math.ceil(scen.fade_in_s / ts)) + 8
    s = sample_inputs(loop, inputs, np.arange(n_probe) * ts)
    if s.varying:
        raise ValueError(f"{scen.path}: the speed varies; the HIL export runs one constant speed")
    n_reset = int(np.count_nonzero(s.reset))
    if not (np.all(s.reset[:n_reset] == 1.0) and np.all(s.reset[n_reset:] == 0.0) and n_reset < n_probe):
        raise ValueError("the exosystem's reset is not one run of samples from the start")
    omega = float(s.omega[0])
    xd = bumpless_start(loop, inputs, s, loop.controller.pack())
    n_c = loop.discrete.layout.n
    z0 = np.asarray(loop.to_modal(omega, inputs.x0, s.w[0]), float)
    return HilSetup(scen, loop, inputs, omega, z0, np.asarray(xd[:n_c], float), np.asarray(xd[n_c:], float),
                    n_reset, float(scen.fade_in_s))


# ---- the plant's C ------------------------------------------------------------------------------------------
def plant_step_functions(setup: HilSetup) -> tuple[ca.Function, ca.Function]:
    """``sense(z, w, reset) -> (z0, y)`` and ``step(z0, y, i_coil, v_dac) -> (z_next, i_coil_next, record)``:
    :meth:`SampledLoop.plant_functions` at the setup's speed, its segment's numbers and the speed substituted,
    expanded to scalar operations (SX)."""
    loop = setup.loop
    sense, actuate = loop.plant_functions()
    par = loop.segment_parameters(loop.segment(setup.omega))
    se, ae = sense.expand(), actuate.expand()
    n, n_e = loop.n, loop.n_exo
    z, w, reset = ca.SX.sym("z", n), ca.SX.sym("w", n_e), ca.SX.sym("reset")
    z0, y = se(z, w, reset, *par)
    f_sense = ca.Function("sense", [z, w, reset], [z0, y])
    zs, ys, ic, v = ca.SX.sym("z0", n), ca.SX.sym("y", 15), ca.SX.sym("i_coil", 5), ca.SX.sym("v_dac", 5)
    zn, icn, rec = ae(zs, ys, ic, v, setup.omega, w, *par)
    if ca.depends_on(ca.vertcat(zn, icn, rec), w):
        raise RuntimeError("the plant's step reads the exosystem at its own reference speed")
    f_step = ca.Function("step", [zs, ys, ic, v], [zn, icn, rec])
    return f_sense, f_step


@dataclass(frozen=True)
class _Generated:
    header: str
    source: str
    libm: list[str]


def _named_core(f: ca.Function, name: str) -> tuple[str, int]:
    core = _core_body(f, _PREC)
    head = f"static int {_PREC.prefix}_core("
    if not core.startswith(head):
        raise RuntimeError("the controller exporter's core has an unexpected head")
    return f"static int {_PREC.prefix}_{name}(" + core[len(head):], max(1, int(f.sz_w()))


def _fmt(values) -> str:
    return ", ".join(f"{float(v):g}" for v in values)


def generate_plant_c(setup: HilSetup, src: ExportSource) -> _Generated:
    """``shfes_plant.h`` and ``shfes_plant.c`` (see :data:`PLANT_API`)."""
    loop, scen = setup.loop, setup.scenario
    f_sense, f_step = plant_step_functions(setup)
    sense_core, w_sense = _named_core(f_sense, "sense_core")
    step_core, w_step = _named_core(f_step, "step_core")
    n, n_e = loop.n, loop.n_exo
    harm = loop.harmonics
    fade = setup.fade_in_s
    one, half, zero = _lit(1.0, _PREC), _lit(0.5, _PREC), _lit(0.0, _PREC)
    # the exosystem of run() at sample k: t = k Ts, [cos n w t, sin n w t] per harmonic, times the raised cosine
    # of the fade-in (shfes_opt.sim.prepare.smooth_step), in the same operations as numpy does them
    exo_lines = "\n".join(f"  w[{2 * j}] = env * cos({_lit(float(h), _PREC)} * phase);\n"
                          f"  w[{2 * j + 1}] = env * sin({_lit(float(h), _PREC)} * phase);"
                          for j, h in enumerate(harm))
    env_c = (f"  {{\n    double r = (t - {zero}) / SHFES_PLANT_FADE_IN_S;\n    if (r < {zero}) r = {zero};\n"
             f"    if (r > {one}) r = {one};\n    env = {half} - {half} * cos({_lit(math.pi, _PREC)} * r);\n  }}\n"
             if fade > 0 else "")
    body = f"""static void {_PREC.prefix}_exo(long k, double w[SHFES_PLANT_N_EXO])
{{
  const double t = (double)k * SHFES_PLANT_SAMPLE_TIME_S;
  const double phase = SHFES_PLANT_OMEGA_RAD_PER_S * t;
  double env = {one};
{env_c}{exo_lines}
}}

static const double shfes_plant_z_init[SHFES_PLANT_N_MODAL] = {_array(setup.z0, _PREC)};
static const double shfes_plant_i_coil_init[5] = {_array(setup.i_coil0, _PREC)};

void shfes_plant_init(shfes_plant_state* s)
{{
  int i;
  for (i = 0; i < SHFES_PLANT_N_MODAL; ++i) s->z[i] = shfes_plant_z_init[i];
  for (i = 0; i < SHFES_PLANT_N_MODAL; ++i) s->z0[i] = {zero};
  for (i = 0; i < 5; ++i) s->i_coil[i] = shfes_plant_i_coil_init[i];
  for (i = 0; i < 15; ++i) s->y[i] = {zero};
  for (i = 0; i < SHFES_PLANT_N_EXO; ++i) s->w[i] = {zero};
  s->k = 0;
}}

void shfes_plant_sense(shfes_plant_state* s, double u_volts[5])
{{
  double w[{w_sense}];
  double reset = {zero};
  const double* arg[3];
  double* res[2];
  int i;
  if (s->k < SHFES_PLANT_N_RESET) {{
    {_PREC.prefix}_exo(s->k, s->w);
    reset = {one};
  }}
  arg[0] = s->z;
  arg[1] = s->w;
  arg[2] = &reset;
  res[0] = s->z0;
  res[1] = s->y;
  (void){_PREC.prefix}_sense_core(arg, res, w);
  for (i = 0; i < 5; ++i) u_volts[i] = s->y[i];
}}

void shfes_plant_step(shfes_plant_state* s, const double dac_volts[5], double record[SHFES_PLANT_N_RECORD])
{{
  double w[{w_step}], i_next[5];
  const double* arg[4];
  double* res[3];
  int i;
  arg[0] = s->z0;
  arg[1] = s->y;
  arg[2] = s->i_coil;
  arg[3] = dac_volts;
  res[0] = s->z;
  res[1] = i_next;
  res[2] = record;
  (void){_PREC.prefix}_step_core(arg, res, w);
  for (i = 0; i < 5; ++i) s->i_coil[i] = i_next[i];
  s->k += 1;
}}
"""
    helpers = f"static double {_PREC.prefix}_sq(double x) {{ return x * x; }}\n" \
        if f"{_PREC.prefix}_sq(" in sense_core + step_core else ""
    code = helpers + "\n" + sense_core + "\n" + step_core + "\n" + body
    libm = _libm_calls(code)
    rec_doc = ", ".join(f"{name} {5 * k}..{5 * k + 4}" for k, name in enumerate(RECORD))
    comment = f"""/* shfes_plant.h: the plant of shfes-opt's simulator, one sample at a time, for hardware-in-the-loop
   (exported by shfes-export --hil).

   Scenario: {record_name(scen.path)} ({scen.name}), SHA-256 {scen.sha256}
   Model: {record_name(src.model.path)}, SHA-256 {src.model.sha256}
   Speed: {to_rpm(setup.omega):g} rpm = {setup.omega!r} rad/s, constant; sample rate {1.0 / loop.ts:g} Hz
   Runout scale {loop.settings.runout_scale:g}, imbalance scale {loop.settings.imbalance_scale:g}, catcher contact
   {'on' if loop.settings.contact else 'off'}, {loop.settings.substeps} plant step(s) a sample.

   The simulator's exact-modal sample step (shfes_opt/sim/loop.py, SampledLoop.plant_functions) at that speed:
   the plant's linear part and the exosystem (runout harmonics {_fmt(harm)} and the imbalance at the spin
   phase) stepped exactly in {n} real modal coordinates with the DAC command held over the sample, the
   amplifiers' current and voltage limits by the exact coil solution, the catcher bearing's contact force held
   over the sample. Generated by CasADi {ca.__version__} from the simulator's expressions.

   Per sample:  shfes_plant_sense(&p, u_volts);         the five sensor voltages at the sample
                (the controller computes its five DAC commands from them)
                shfes_plant_step(&p, dac_volts, record);  the plant over the interval, the DAC held
   shfes_plant_init(&p) sets the scenario's initial state (shfes-simulate's; its controller's bumpless initial
   state is in hil.json). The plant counts its samples (p.k): while the scenario fades the runout and imbalance
   in (the first SHFES_PLANT_N_RESET samples, {fade:g} s) the exosystem is reset every sample to
   envelope(t) [cos n w t, sin n w t]; after that it runs inside the modal state.
   record (SHFES_PLANT_N_RECORD values, 5 each, axis order theta_x, theta_y, x, y, z, SI units):
   {rec_doc} (RECORD of shfes_opt/sim/loop.py).

   No dynamic memory; the state is the fixed-size struct below; no static mutable data (reentrant).
   libm functions called: {', '.join(libm) if libm else 'none'}.
*/"""
    header = f"""{comment}
#ifndef SHFES_PLANT_H
#define SHFES_PLANT_H

#define SHFES_PLANT_N_MODAL {n}
#define SHFES_PLANT_N_EXO {n_e}
#define SHFES_PLANT_N_RECORD {N_RECORD}
#define SHFES_PLANT_N_RESET {setup.n_reset}L
#define SHFES_PLANT_DEFAULT_SAMPLES {setup.n_samples}L
#define SHFES_PLANT_SAMPLE_TIME_S {_lit(loop.ts, _PREC)}
#define SHFES_PLANT_OMEGA_RAD_PER_S {_lit(setup.omega, _PREC)}
#define SHFES_PLANT_FADE_IN_S {_lit(fade, _PREC)}

#ifdef __cplusplus
extern "C" {{
#endif

typedef struct shfes_plant_state {{
  double z[SHFES_PLANT_N_MODAL];    /* modal state at the next sample */
  double i_coil[5];                 /* coil currents [A] at the next sample */
  double z0[SHFES_PLANT_N_MODAL];   /* the sample's modal state after the exosystem's reset (sense) */
  double y[15];                     /* the sample's outputs: sensor volts, bearing and rotor displacements */
  double w[SHFES_PLANT_N_EXO];      /* the exosystem at the sample's phase (while reset) */
  long k;                           /* samples since init */
}} shfes_plant_state;

/* the scenario's initial state, sample 0 */
void shfes_plant_init(shfes_plant_state* s);
/* the sample's five sensor voltages [V] */
void shfes_plant_sense(shfes_plant_state* s, double u_volts[5]);
/* the plant over the sample interval with the five DAC commands [V] held; the sample's record */
void shfes_plant_step(shfes_plant_state* s, const double dac_volts[5], double record[SHFES_PLANT_N_RECORD]);

#ifdef __cplusplus
}}
#endif

#endif /* SHFES_PLANT_H */
"""
    source = (f"{comment}\n#include <math.h>\n#include \"shfes_plant.h\"\n\n"
              f"/* sense and step: generated by CasADi {ca.__version__} from SampledLoop.plant_functions */\n{code}")
    return _Generated(header, source, libm)


# ---- the harness --------------------------------------------------------------------------------------------
def generate_harness_c(setup: HilSetup, src: ExportSource) -> str:
    """``shfes_hil.c``: the exported double controller (``shfes_controller.h``) against the plant at the fixed
    step, from ``run()``'s initial states; usage ``shfes_hil [SAMPLES [TRAJECTORY [REPEATS]]]``."""
    h_ctrl = FILES["double"][0]
    fs = 1.0 / setup.loop.ts
    return f"""/* shfes_hil.c: the exported controller against the exported plant at the fixed {fs:g} Hz step
   (shfes-export --hil {record_name(setup.scenario.path)}; controller {record_name(src.path)}).

   Usage: shfes_hil [SAMPLES [TRAJECTORY [REPEATS]]]
     SAMPLES     samples to run (default SHFES_PLANT_DEFAULT_SAMPLES, the scenario's duration)
     TRAJECTORY  the records of every sample, float64 in the machine's byte order, SAMPLES x
                 SHFES_PLANT_N_RECORD row-major (default trajectory.bin; "-" writes none)
     REPEATS     runs of the whole loop, each from the initial state; the timing printed is their median
                 (default {DEFAULT_REPEATS})
   Prints one JSON line: samples, repeats, microseconds per sample (median, min, max; clock_gettime
   CLOCK_MONOTONIC around the loop of sense, controller, step), non-finite values in the trajectory.
   Exit status 0; 1 a non-finite value; 2 bad arguments or the file could not be written.

   Per sample k: shfes_plant_sense -> u; shfes_step(controller, u, omega) -> dac; shfes_plant_step(dac):
   what shfes_opt.sim.run.run simulates (the controller's state starts bumpless, as there).
   Compile e.g.: cc -std=c99 -O2 shfes_hil.c shfes_plant.c shfes_controller.c -o shfes_hil -lm
*/
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{h_ctrl}"
#include "shfes_plant.h"

#if SHFES_N_STATE != {setup.xc0.size}
#error "shfes_controller.h is not the controller this harness was exported with"
#endif

/* the controller's bumpless initial state (shfes_opt.sim.run.bumpless_start) */
static const double hil_xc_init[SHFES_N_STATE] = {_array(setup.xc0, _PREC)};

static double hil_seconds(void)
{{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}}

static int hil_compare(const void* a, const void* b)
{{
  const double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}}

static void hil_run(long n, double* records)
{{
  shfes_plant_state p;
  shfes_state c;
  double u[5], dac[5];
  long k;
  int i;
  shfes_plant_init(&p);
  shfes_init(&c);
  for (i = 0; i < SHFES_N_STATE; ++i) c.xc[i] = hil_xc_init[i];
  for (k = 0; k < n; ++k) {{
    shfes_plant_sense(&p, u);
    shfes_step(&c, u, SHFES_PLANT_OMEGA_RAD_PER_S, dac);
    shfes_plant_step(&p, dac, records + (size_t)k * SHFES_PLANT_N_RECORD);
  }}
}}

int main(int argc, char** argv)
{{
  long n = SHFES_PLANT_DEFAULT_SAMPLES, repeats = {DEFAULT_REPEATS}, bad = 0, r;
  const char* out = "trajectory.bin";
  double* records;
  double* times;
  size_t i, total;
  char* end;
  if (argc > 4) {{
    fprintf(stderr, "usage: %s [SAMPLES [TRAJECTORY [REPEATS]]]\\n", argv[0]);
    return 2;
  }}
  if (argc > 1) {{
    n = strtol(argv[1], &end, 10);
    if (*end != '\\0' || n < 1 || n > 100000000L) {{
      fprintf(stderr, "%s: SAMPLES = %s: must be a whole number in 1..100000000\\n", argv[0], argv[1]);
      return 2;
    }}
  }}
  if (argc > 2) out = argv[2];
  if (argc > 3) {{
    repeats = strtol(argv[3], &end, 10);
    if (*end != '\\0' || repeats < 1 || repeats > 1000) {{
      fprintf(stderr, "%s: REPEATS = %s: must be a whole number in 1..1000\\n", argv[0], argv[3]);
      return 2;
    }}
  }}
  total = (size_t)n * SHFES_PLANT_N_RECORD;
  records = (double*)malloc(total * sizeof(double));
  times = (double*)malloc((size_t)repeats * sizeof(double));
  if (records == NULL || times == NULL) {{
    fprintf(stderr, "%s: out of memory for %ld samples\\n", argv[0], n);
    return 2;
  }}
  for (r = 0; r < repeats; ++r) {{
    const double t0 = hil_seconds();
    hil_run(n, records);
    times[r] = (hil_seconds() - t0) / (double)n * 1e6;
  }}
  for (i = 0; i < total; ++i)
    if (!isfinite(records[i])) ++bad;
  if (out[0] != '-' || out[1] != '\\0') {{
    FILE* f = fopen(out, "wb");
    if (f == NULL || fwrite(records, sizeof(double), total, f) != total || fclose(f) != 0) {{
      fprintf(stderr, "%s: %s: could not write the trajectory\\n", argv[0], out);
      return 2;
    }}
  }}
  qsort(times, (size_t)repeats, sizeof(double), hil_compare);
  printf("{{\\"samples\\": %ld, \\"repeats\\": %ld, \\"us_per_sample\\": {{\\"median\\": %.6g, \\"min\\": %.6g, "
         "\\"max\\": %.6g}}, \\"nonfinite\\": %ld}}\\n", n, repeats,
         (repeats % 2) ? times[repeats / 2] : 0.5 * (times[repeats / 2 - 1] + times[repeats / 2]),
         times[0], times[repeats - 1], bad);
  free(records);
  free(times);
  return bad ? 1 : 0;
}}
"""


def hil_record(setup: HilSetup, src: ExportSource, libm: list[str]) -> dict:
    """``hil.json``: what the plant and the harness bake in."""
    loop, scen = setup.loop, setup.scenario
    return {
        "kind": KIND,
        "scenario": {"file": record_name(scen.path), "name": scen.name, "sha256": scen.sha256},
        "source": {"file": record_name(src.path), "kind": src.kind, "sha256": src.sha256},
        "controller": src.controller.name,
        "model": {"file": record_name(src.model.path), "sha256": src.model.sha256},
        "speed_rpm": to_rpm(setup.omega), "omega_rad_per_s": setup.omega,
        "sample_rate_hz": 1.0 / loop.ts, "sample_time_s": loop.ts,
        "default_samples": setup.n_samples,
        "fade_in_s": setup.fade_in_s, "exosystem_reset_samples": setup.n_reset,
        "runout_scale": loop.settings.runout_scale, "imbalance_scale": loop.settings.imbalance_scale,
        "harmonics": list(loop.harmonics), "n_modal": loop.n, "n_exo": loop.n_exo,
        "initial_state": {"modal_z": setup.z0, "coil_current_a": setup.i_coil0, "controller_xc": setup.xc0,
                          "plant_x": np.asarray(setup.inputs.x0, float)},
        "record": {"columns": [f"{name}[{j}]" for name in RECORD for j in range(5)],
                   "axes": ["theta_x", "theta_y", "x", "y", "z"],
                   "trajectory_file": "float64, the machine's byte order, samples x 40, row-major"},
        "libm": libm,
        "files": list(HIL_FILES),
        "reference": ("shfes_opt.sim.run.run on the same loop (shfes-simulate's scenario with this controller): "
                      "sample k of the trajectory is its record k"),
    }


def hil_files(setup: HilSetup, src: ExportSource) -> dict[str, bytes]:
    """The HIL files (:data:`HIL_FILES`) for the exported ``src`` on the setup's scenario (:func:`hil_setup`)."""
    plant = generate_plant_c(setup, src)
    files = {"shfes_plant.h": plant.header.encode(), "shfes_plant.c": plant.source.encode(),
             "shfes_hil.c": generate_harness_c(setup, src).encode()}
    rec = hil_record(setup, src, plant.libm)
    rec["sha256"] = {k: hashlib.sha256(v).hexdigest() for k, v in files.items()}
    files["hil.json"] = json_bytes(rec, newline=True)
    return files


def read_trajectory(path: str | Path) -> np.ndarray:
    """A harness's trajectory file as (samples, 40) float64 (:data:`RECORD`'s order)."""
    data = np.fromfile(Path(path), dtype=np.float64)
    if data.size % N_RECORD:
        raise ValueError(f"{path}: {data.size} values, not a whole number of {N_RECORD}-value records")
    return data.reshape(-1, N_RECORD)


def record_columns(traj: np.ndarray) -> dict[str, np.ndarray]:
    """A trajectory's records by name, (samples, 5) each (as ``TimeSeries.data``)."""
    return {name: traj[:, 5 * k:5 * k + 5] for k, name in enumerate(RECORD)}


__all__ = ["HIL_FILES", "HilSetup", "generate_harness_c", "generate_plant_c", "hil_files", "hil_setup",
           "load_hil_scenario", "plant_step_functions", "read_trajectory", "record_columns"]

