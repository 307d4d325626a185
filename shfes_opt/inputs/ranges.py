"""Physical ranges of every number of the parameter files, kept as data: key pattern -> (lo, hi, reason).

A range is orders of magnitude around what a flywheel and magnetic bearing of this class (tens of kg to a
hundred tonnes of rotor, 1e3-1e5 rpm, bearing forces of 10 N to 1 MN) can be; it is not the file's value plus or
minus a little. Values inside it may still be a poor design (the analysis says so), values outside it are not a
machine (refused with exit status 2). Cross-field checks that physics demands (the rigid-body inertia triangle,
a fit band that contains the loop's frequencies, ...) live beside the loaders that read both fields.

Patterns are dotted keys as the loaders name them (``amplifier.tilt.inductance_h``, ``stages.radial[1].zeta``);
``*`` stands for one key segment (``amplifier.*.inductance_h``), ``**`` for one or more (a tuning variable's dotted
name) and ``[*]`` for any array index. A key that matches no pattern has no range: ``tests/test_ranges.py`` requires
one for every key of the committed files, so a new key cannot slip in without its bounds.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """Closed interval [lo, hi] of a physical value, and why."""

    lo: float
    hi: float
    reason: str

    def describe(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"


class RangeTable:
    """A table of key patterns -> :class:`Range`; the first matching pattern wins."""

    def __init__(self, name: str, table: dict[str, tuple[float, float, str]]) -> None:
        self.name = name
        self.table = {k: Range(*v) for k, v in table.items()}
        for k, r in self.table.items():
            if not (math.isfinite(r.lo) and math.isfinite(r.hi) and r.lo <= r.hi and len(r.reason) > 15):
                raise ValueError(f"{name}: range of {k} is not a finite interval with a reason")
        self._compiled = [(re.compile(_pattern_regex(k)), r) for k, r in self.table.items()]

    def lookup(self, key: str) -> Range | None:
        """The range of a dotted key, or None when no pattern matches."""
        for rx, r in self._compiled:
            if rx.fullmatch(key):
                return r
        return None

    def violation(self, key: str, value: float) -> str | None:
        """A one-line reason when ``value`` lies outside the key's range, else None."""
        r = self.lookup(key)
        if r is None or r.lo <= value <= r.hi:
            return None
        return f"outside the physical range {r.describe()} ({r.reason})"


def _pattern_regex(pattern: str) -> str:
    out = re.escape(pattern)
    out = out.replace(r"\[\*\]", r"\[\d+\]").replace(r"\*\*", ".+")
    return out.replace(r"\*", r"[^.\[\]]+")


# ---- the model file (models/*.toml, shfes_opt.inputs.model.load_model) -------------------------------------------------
MODEL_RANGES = RangeTable("model", {
    # rotor
    "rotor.mass_kg": (50.0, 2e5, "energy-storage flywheels run from tens of kg (UPS) to about 100 t (grid "
                                 "storage); 5.4 t here"),
    "rotor.polar_inertia_kg_m2": (0.1, 1e6, "m r^2/2 of 50 kg at 0.1 m to 200 t at 3 m; 3087 here"),
    "rotor.transverse_inertia_kg_m2": (0.05, 1e6, "as the polar inertia, at most it (a disc has It >= Ip/2)"),
    "rotor.balance_grade_m_per_s": (0.0, 0.04, "ISO 1940-1 grades G0.4 (gyroscopes) to G40 (car wheels); a rotor "
                                               "coarser than G40 is not run on magnetic bearings"),
    "rotor.rated_speed_rpm": (100.0, 1e5, "steel and composite flywheels spin at 1e3-6e4 rpm; below 100 rpm "
                                          "there is no stored energy worth a bearing"),
    # bearing: negative stiffness |Kp| ~ 2 F_bias / gap, current gain Ki ~ 2 F_bias / I_bias
    "bearing.kp_tilt_n_m_per_rad": (-1e9, -1e2, "|Kp_radial| r^2 with r = 0.05-3 m"),
    "bearing.kp_radial_n_per_m": (-1e9, -1e3, "2 F/g for bias forces 10 N-100 kN over air gaps 0.2-3 mm"),
    "bearing.kp_axial_n_per_m": (-1e10, -1e3, "2 F/g, the axial pole carrying the weight (up to 1 MN)"),
    "bearing.ki_tilt_n_m_per_a": (0.1, 1e5, "Ki_radial r with r = 0.05-3 m"),
    "bearing.ki_radial_n_per_a": (1.0, 1e5, "2 F/I for bias forces 10 N-1 MN at bias currents 10-100 A"),
    "bearing.ki_axial_n_per_a": (1.0, 1e5, "as radial: 2 F/I at bias currents 1-100 A"),
    "bearing.eddy_fit.max_phase_error_deg": (1e-10, 5.0, "the fit must be far finer than the phase margins it "
                                                         "decides (tens of degrees); down to what double precision "
                                                         "can state (a bound no order reaches is refused by the fit, "
                                                         "naming the best reached)"),
    "bearing.eddy_fit.max_magnitude_error": (1e-12, 0.1, "as the phase bound: at most 10 % of the current stiffness, "
                                                         "down to double precision's round-off"),
    "bearing.eddy_fit.max_order": (1, 30, "each order adds 5 states to the loop; 30 is MAX_EDDY_ORDER"),
    "bearing.eddy_fit.f_min_hz": (1e-4, 10.0, "the band must reach below the slow precession of a spinning "
                                              "rotor (sub-Hz here); also cross-checked against the rigid-body "
                                              "modes"),
    "bearing.eddy_fit.f_max_hz": (10.0, 1e6, "the band must reach above the current-loop bandwidths "
                                             "(cross-checked); past 1 MHz the fractional model means nothing"),
    "bearing.eddy_fit.n_samples": (20, 20000, "at least 2 x max_order (cross-checked); more than 2e4 samples "
                                              "only slow the fit down"),
    "bearing.eddy.*.datum_frequency_hz": (0.1, 1e5, "a measured eddy-current datum of an actuator; must lie in "
                                                    "the fit band (cross-checked)"),
    "bearing.eddy.*.datum_magnitude": (0.05, 1.0, "flux attenuation at the datum: 1 is none; below 0.05 (95 % of "
                                                  "the flux lost) the actuator is no bearing"),
    "bearing.eddy.*.datum_phase_deg": (-89.0, 0.0, "a lag (passive eddy currents) below 90 deg, the fractional "
                                                   "response's limit"),
    # housing (beam FEM)
    "housing.calibration.axial_mode_hz": (1.0, 1e4, "a support's first modes: 1 Hz (a soft, tall frame) to 10 kHz "
                                                    "(a small, stiff housing)"),
    "housing.calibration.moment_mode_hz": (1.0, 1e4, "as axial_mode_hz"),
    "housing.calibration.sag_m": (1e-7, 1e-2, "static sag of a bearing support: 0.1 um (a massive foundation) to "
                                              "10 mm (a frame near yield)"),
    "housing.reduction_cutoff_hz": (10.0, 1e5, "keep the housing modes the loop can see; cross-checked to lie "
                                               "above every current-loop bandwidth"),
    "housing.youngs_modulus_pa": (1e9, 1.2e12, "structural materials: timber and polymers 1e9-1e10, concrete "
                                               "3e10, steel 2e11, diamond 1.2e12"),
    "housing.shear_modulus_pa": (3e8, 6e11, "E / (2 (1 + nu)), cross-checked against E for 0 <= nu <= 0.5"),
    "housing.density_kg_per_m3": (500.0, 2.5e4, "structural materials: timber 500, steel 7850, tungsten 19300"),
    "housing.column_half_span_m": (0.05, 50.0, "frame of a flywheel 0.1-6 m across"),
    "housing.column_height_m": (0.05, 50.0, "frame of a flywheel plant up to a building's height"),
    "housing.bearing_radius_m": (0.01, 20.0, "bearing octagon inside the frame (cross-checked by HousingParams)"),
    "housing.hanger_length_m": (1e-3, 20.0, "below the column height (cross-checked by HousingParams)"),
    "housing.i_beam_stiffness_factor": (0.01, 100.0, "calibration factor of the I-beams' EI and GJ; past 100 "
                                                     "the members are not what the beams model"),
    "housing.solid_stiffness_factor": (0.01, 100.0, "as i_beam_stiffness_factor (shell action of the cylinder)"),
    "housing.bearing_mass_kg": (0.1, 1e5, "magnetic bearing stator, up to half a 200 t rotor's mass"),
    "housing.added_mass_kg": (0.0, 1e5, "non-structural mass on the frame, up to a 100 t vessel"),
    "housing.damping_zeta_1": (1e-4, 0.5, "structural damping: welded steel 0.01-1 %, bolted frames to 5 %; "
                                          "above 50 % no structure"),
    "housing.damping_zeta_2": (1e-4, 0.5, "as damping_zeta_1"),
    "housing.damping_floor_zeta": (1e-4, 0.5, "as damping_zeta_1"),
    "housing.damping_f1_hz": (0.1, 1e4, "a frequency at which the frame's damping was measured (its modes "
                                       "lie in 1 Hz-10 kHz)"),
    "housing.damping_f2_hz": (0.1, 1e4, "a frequency at which the frame's damping was measured"),
    "housing.*.area_m2": (1e-6, 1.0, "beam sections from 1 mm^2 wire to a 1 m^2 box girder"),
    "housing.*.iy_m4": (1e-14, 1.0, "second moments of such sections (cross-checked against the area: "
                                     "A^2/(2 pi) <= iy + iz, sqrt(I/A) <= 1 m)"),
    "housing.*.iz_m4": (1e-14, 1.0, "second moments of such sections (as iy_m4)"),
    "housing.*.torsion_j_m4": (1e-14, 1.0, "at most the polar moment iy + iz (cross-checked)"),
    # amplifiers and coils
    "amplifier.*.inductance_h": (1e-5, 10.0, "AMB coils: tens of uH (small, fast bearings) to a few H (large "
                                             "lift coils)"),
    "amplifier.*.resistance_ohm": (1e-3, 100.0, "copper coils of 10-1000 turns"),
    "amplifier.*.gain_v_per_a": (0.1, 1e5, "current-loop proportional gain; the loop's bandwidth "
                                           "(K + R)/L is cross-checked"),
    "amplifier.*.command_gain_a_per_v": (1e-3, 100.0, "a +-10 V command to 10 mA-1 kA"),
    "amplifier.*.voltage_limit_v": (1.0, 1e4, "switching amplifiers on DC buses of a few V to 10 kV"),
    "amplifier.*.current_limit_a": (0.01, 5e3, "coil currents of AMBs, 10 mA to 5 kA; R I_max <= V_max is "
                                               "cross-checked"),
    # sensors
    "sensor.sensitivity_v_per_m": (10.0, 1e6, "eddy-current and inductive probes: 0.01-1000 V/mm (7.362 V/mm "
                                                 "here)"),
    "sensor.bandwidth_hz": (10.0, 1e6, "displacement probes: 10 Hz (filtered) to 1 MHz"),
    "sensor.probe_radius_m": (0.005, 20.0, "radius of the tilt probes, within the frame"),
    "sensor.latency_s": (0.0, 1e-3, "signal-chain delay beyond the controller's: at most 10 samples of a 10 kHz "
                                    "loop"),
    "sensor.speed_estimate_factor": (0.9, 1.1, "a speed measurement within 10 % (an encoder or a once-per-rev "
                                               "pulse is far better)"),
    "sensor.sensitivity_factor": (0.8, 1.25, "a probe's true sensitivity over its calibration: a few % for a "
                                             "calibrated eddy-current probe, 20 % a gross mis-calibration"),
    "sensor.runout.harmonics": (1, 20, "spin harmonics a runout can be given for (notches track up to 20x)"),
    "sensor.runout.radial_m": (0.0, 1e-3, "electrical and mechanical runout below an air gap (0.2-3 mm)"),
    "sensor.runout.axial_m": (0.0, 1e-3, "face runout below an axial air gap (0.2-3 mm)"),
    "sensor.runout.tilt_rad": (0.0, 1e-2, "face runout over the probe pair: a gap over a probe radius"),
    # catcher (touch-down) bearing
    "catcher.axial_clearance_m": (1e-5, 0.01, "touch-down gap, inside the magnetic air gap (0.2-3 mm) and at "
                                              "least 10 um"),
    "catcher.radial_clearance_m": (1e-5, 0.01, "as the axial clearance: inside the magnetic air gap"),
    "catcher.ring_radius_m": (0.005, 20.0, "contact ring under the rotor, within the frame"),
    "catcher.axial_stiffness_n_per_m": (1e4, 1e11, "touch-down contacts: elastomer rings (1e4-1e6) to "
                                                   "rolling-element bearings (1e8-1e10 N/m)"),
    "catcher.radial_stiffness_n_per_m": (1e4, 1e11, "as the axial stiffness"),
    "catcher.damping_ratio": (0.0, 1.0, "damping ratio of the rotor's bounce on a contact, at most critical"),
})


# ---- controller files (tuning/*.toml, results/*/controller.toml; shfes_opt.control.controller) -----------------
#: The stage fields, of a group's stages (``stages.tilt[0].zero_hz``) and of the cross path's
#: (``cross.stages[0].zero_hz``).
_STAGE_RANGES = {
    "stages.*[*].max_phase_deg": (0.01, 80.0, "phase of a lead stage; near 90 deg its gain ratio explodes"),
    "stages.*[*].center_hz": (0.01, 1e6, "centre of a lead stage, below the Nyquist rate (cross-checked)"),
    "stages.*[*].zero_hz": (1e-3, 1e6, "corner of a lag stage, below the Nyquist rate (cross-checked)"),
    "stages.*[*].pole_hz": (1e-3, 1e6, "corner of a lag stage, below the Nyquist rate (cross-checked)"),
    "stages.*[*].zeta": (1e-4, 100.0, "damping of a notch's or low-pass's poles: sharper than 1e-4 no digital "
                                      "filter holds, past 100 it is no filter"),
    "stages.*[*].beta": (0.01, 100.0, "a notch's pole offset, poles within two decades of its zeros"),
    "stages.*[*].frequency_hz": (0.01, 1e6, "a notch's or low-pass's frequency, below the Nyquist rate "
                                            "(cross-checked)"),
    "stages.*[*].harmonic": (0, 20, "0 for a fixed notch, else the runout harmonic it tracks"),
    "stages.*[*].depth": (0.0, 1.0, "a notch's blend with the identity: 0 no notch, 1 the full notch of Eq. (25)"),
}

CONTROLLER_RANGES = RangeTable("controller", {   # first match wins: gains.cross before gains.*
    "digital.sample_rate_hz": (100.0, 1e6, "digital AMB controllers sample at 1-100 kHz (FPGAs to 1 MHz); cross-checked to be at "
                                           "least twice every filter frequency"),
    "digital.computation_delay_s": (0.0, 0.01, "at most 10 ms from sampling to output (a 100 Hz loop)"),
    "digital.dac_limit_v": (0.1, 100.0, "DAC and command ranges of +-0.1 V to +-100 V"),
    "derivative.cutoff_hz": (0.1, 1e6, "roll-off of the derivative term, below the Nyquist rate (cross-checked)"),
    "cross.cutoff_hz": (0.1, 1e6, "roll-off of the cross path's derivative term, below the Nyquist rate "
                                  "(cross-checked)"),
    "gains.cross.p": (-5e6, 5e6, "tilt cross stiffness: at most the range of a direct gain, either sign"),
    "gains.cross.d": (-1e5, 1e5, "tilt cross damping: at most the range of a direct gain, either sign"),
    "gains.*.p": (10.0, 5e6, "V/m or V/rad: times Ki and the command gain (1e2-1e4 N/V for AMBs of this "
                             "class) a stiffness of 1e3-5e10 N/m"),
    "gains.*.d": (0.0, 1e5, "V s/m or V s/rad: derivative gain; its corner P/(2 pi D) is cross-checked"),
    **_STAGE_RANGES,
    **{"cross." + k.replace("stages.*[*]", "stages[*]", 1): v for k, v in _STAGE_RANGES.items()},
    "claims.from_rpm": (0.0, 1e5, "a speed range of a flywheel (rated speeds up to 1e5 rpm)"),
    "claims.to_rpm": (0.0, 1e5, "a speed range of a flywheel, as from_rpm"),
    "claims.min_damping": (0.0, 1.0, "a damping ratio floor"),
    "claims.headroom": (0.0, 0.99, "a fraction of each amplifier limit kept free"),
    "claims.rigid_body_damping": (0.0, 1.0, "a damping ratio floor of the rotor's rigid-body modes"),
    "claims.min_decay_per_s": (0.0, 1e4, "a decay rate floor: 1e4 1/s is a 0.1 ms time constant, one sample"),
    "claims.dac_headroom": (0.0, 0.99, "a fraction of the DAC range kept free"),
    "claims.box_scale": (0.0, 1.0, "the claimed uncertainty file's box scaled about its nominal point (0 excluded)"),
})


# ---- tuning specifications (tuning/*.toml with [spec]; shfes_opt.tuning.spec) --------------------------------
SPEC_RANGES = RangeTable("spec", {
    "speeds.design_rpm": (1.0, 1e5, "a design speed of a flywheel (rated speeds up to 1e5 rpm); the command "
                                    "lines check it against the model's rated speed"),
    "speeds.spread": (0.0, 0.5, "the speed drifts by at most half the design speed between schedule updates"),
    "plants.scale": (0.0, 0.5, "plant spread; at +-50 % the corner plants are other machines"),
    "objective.gain_change_weight": (0.0, 1e3, "weight of the pull to the start point against a peak of ~3"),
    "objective.max_iter": (1, 10000, "IPOPT iterations; 1e4 is hours of a multi-model problem"),
    "objective.neighbour_max_iter": (1, 10000, "as max_iter, for a schedule's warm-started design points"),
    "goals.min_damping.floor": (1e-5, 1.0, "a damping ratio floor, 1e-5 to critical"),
    "goals.min_damping.rigid_body_floor": (1e-5, 1.0, "a damping ratio floor, 1e-5 to critical"),
    "goals.min_damping.f_max_hz": (1.0, 1e6, "band of the damping goal, within the controller's frequencies"),
    "goals.min_decay.rate_per_s": (1e-4, 1e4, "decay rate: 1/e within 3 hours to within 0.1 ms"),
    "goals.max_sensitivity.peak": (1.0, 100.0, "|S| is at least 1 somewhere (Bode); ISO 14839-3 zone D starts "
                                               "at 5, 100 is no design goal"),
    "goals.amplifier_headroom.headroom": (0.0, 0.99, "a fraction of each amplifier limit kept free"),
    "goals.design_margin": (0.0, 1.0, "the NLP's floors at most twice the goals' (a design margin, not a goal)"),
    "robust.box_scale": (1e-3, 1.0, "a fraction of the uncertainty file's box about its nominal point"),
    "robust.rounds": (1, 20, "rounds of tune-and-search; each one a multi-plant tune, minutes"),
    # [variables]: lo, hi are factors of the start value (log scaling) or absolute bounds (linear = unit);
    # the absolute bounds are also checked against the controller's range of that parameter
    "variables.**.lo": (-1e8, 1e8, "a bound within the controller ranges (cross-checked against that range)"),
    "variables.**.hi": (-1e8, 1e8, "a bound within the controller ranges (as lo)"),
    "variables.**.linear": (1e-6, 1e8, "scaling unit of a linear variable, within the controller ranges"),
})


# ---- scenario files (tuning/liftup.toml, fullspeed.toml, ramp.toml; shfes_opt.sim.scenario) ------------------
SCENARIO_RANGES = RangeTable("scenario", {
    "run.duration_s": (1e-3, 600.0, "simulated time: a millisecond to ten minutes of a 10 kHz loop"),
    "run.speed_rpm": (0.0, 1e5, "a flywheel's spin speed, standstill to 1e5 rpm"),
    "run.runout_scale": (0.0, 100.0, "factor on the model's runout: 0 switches it off, 100 is no sensor"),
    "run.imbalance_scale": (0.0, 100.0, "factor on the model's imbalance: 0 off, 100 x G2.5 is G250, no rotor"),
    "run.initial_tilt_rad": (-1e-3, 1e-3, "an initial attitude error inside the air gap over the bearing radius"),
    "run.initial_radial_m": (-1e-3, 1e-3, "an initial radial offset inside the catcher's and the air gap's clearance"),
    "run.evaluation_revolutions": (1.0, 1e4, "revolutions at the end of a run the vibration peaks are taken over"),
    "run.evaluation_window_s": (1e-3, 600.0, "window at the end of a standstill run, within the run"),
    "run.fade_in_s": (0.0, 600.0, "time over which runout and imbalance are faded in, within the run"),
    "*.ramp_start_s": (0.0, 600.0, "start of a target or speed ramp, within the run"),
    "*.ramp_duration_s": (1e-3, 600.0, "length of a target or speed ramp, within the run"),
    "ramp.to_rpm": (1.0, 1e5, "end speed of a speed ramp"),
    "ramp.segment_rpm": (1.0, 1000.0, "speed step between the plant discretisations of a ramp"),
})



# ---- uncertainty files (tuning/uncertainty.toml; shfes_opt.inputs.uncertainty) -----------------------------------
UNCERTAINTY_RANGES = RangeTable("uncertainty", {
    # lo and hi are factors (of any sign's value) or offsets in the varied key's own unit, so no one physical range
    # fits them all: these bounds only keep them finite numbers; the loader checks the kind (a factor >= 0 whose
    # range contains 1, an offset's containing 0) and that both ends give the key a value inside its model range
    "parameters.**.lo": (-1e12, 1e12, "a factor or an offset in the varied key's unit; both ends are checked "
                                      "against the model range of that key by the loader"),
    "parameters.**.hi": (-1e12, 1e12, "as lo: a factor or an offset, checked by the loader against the key's "
                                      "model range"),
})
