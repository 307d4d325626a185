"""Plant descriptions: ``models/*.toml`` into frozen dataclasses in SI units.

A model file holds every plant number as ``key = { value = ..., source = "kind: ..." }`` with ``kind`` one of
``paper`` (a table or section of the paper), ``derived`` (with the formula), ``fitted`` (from what) or
``assumed`` (with the reason). Speeds are in rpm in the file and in rad/s inside. Unknown keys, missing keys,
NaN, wrong types and non-physical values are refused with a :class:`~shfes_opt.inputs.params.InputError`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shfes_opt.components.amplifier import AmplifierChannel
from shfes_opt.components.bearing import AXIS_GROUPS, GROUPS, BearingParams
from shfes_opt.components.catcher import CatcherParams
from shfes_opt.components.eddy import EddyParams
from shfes_opt.components.housing import MEMBER_GROUPS, HousingParams
from shfes_opt.components.housing_modes import HousingTargets
from shfes_opt.components.rotor import RotorParams
from shfes_opt.components.sensor import OPTIONAL_KEYS, RunoutParams, SensorParams
from shfes_opt.inputs.data import DEFAULT_MODEL, record_name
from shfes_opt.inputs.params import InputError, Provenance, Section, open_parameter_file
from shfes_opt.inputs.ranges import MODEL_RANGES
from shfes_opt.units import RPM

HOUSING_OPTIONS = ("flexible", "full", "rigid")
EDDY_OPTIONS = ("fitted", "none")
AMPLIFIER_OPTIONS = ("coil", "ideal")
SENSOR_OPTIONS = ("filtered", "ideal")
MAX_EDDY_ORDER = 30  #: largest eddy-current fit order accepted (file's max_order, or a forced order)


@dataclass(frozen=True)
class ModelOptions:
    """Component switches for studies.

    Parameters
    ----------
    housing
        "flexible" (reduced FEM, the default), "full" (all 144 DOF) or "rigid" (no housing states).
    eddy
        "fitted" (vector-fitted eddy-current dynamics) or "none" (TF_if = 1).
    amplifier
        "coil" (Eq. 16 with L, R and limits) or "ideal" (current follows the clipped demand).
    sensor
        "filtered" (first-order, Eq. 19) or "ideal" (no lag).
    """

    housing: str = "flexible"
    eddy: str = "fitted"
    amplifier: str = "coil"
    sensor: str = "filtered"

    def __post_init__(self) -> None:
        for name, allowed in (("housing", HOUSING_OPTIONS), ("eddy", EDDY_OPTIONS),
                              ("amplifier", AMPLIFIER_OPTIONS), ("sensor", SENSOR_OPTIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"ModelOptions.{name} = {getattr(self, name)!r}: must be one of {allowed}")


@dataclass(frozen=True)
class AmplifierParams:
    """Amplifier and coil of each actuator group."""

    tilt: AmplifierChannel
    radial: AmplifierChannel
    axial: AmplifierChannel

    def channels(self) -> tuple[AmplifierChannel, ...]:
        """One channel per control axis [theta_x, theta_y, x, y, z]."""
        return tuple(getattr(self, g) for g in AXIS_GROUPS)


@dataclass(frozen=True)
class ModelParams:
    """A validated plant description."""

    name: str
    description: str
    path: str
    sha256: str
    options: ModelOptions
    rotor: RotorParams
    bearing: BearingParams
    housing: HousingParams
    housing_reduction_cutoff_hz: float
    housing_targets: HousingTargets         #: what the housing's knobs were fitted to (Table 4, Sec. 5.1)
    amplifier: AmplifierParams
    sensor: SensorParams
    provenance: tuple[Provenance, ...]
    catcher: CatcherParams | None = None    #: touch-down bearing (the time-domain simulation's contact)

    def with_options(self, **changes: str) -> "ModelParams":
        """A copy with some component switches changed, e.g. ``with_options(housing="rigid")``."""
        return dataclasses.replace(self, options=dataclasses.replace(self.options, **changes))

    def with_eddy_order(self, order: int | None) -> "ModelParams":
        """A copy whose eddy-current fits all use a fixed order (a study of the fit), or None: each axis group's
        order is chosen by the file's error bounds (``[bearing.eddy_fit]``), as loaded.

        Parameters
        ----------
        order
            Number of poles of every group's fit [-], 1..``MAX_EDDY_ORDER``, or None.
        """
        if order is not None and (isinstance(order, bool) or not isinstance(order, (int, np.integer))
                                  or not 1 <= order <= MAX_EDDY_ORDER):
            raise ValueError(f"with_eddy_order: order = {order!r}: must be an integer in 1..{MAX_EDDY_ORDER} or None")
        b = self.bearing
        eddy = {f"eddy_{g}": dataclasses.replace(b.eddy(g), fit_order=None if order is None else int(order))
                for g in GROUPS}
        return dataclasses.replace(self, bearing=dataclasses.replace(b, **eddy))

    def assumptions(self) -> list[Provenance]:
        """The entries whose source is an assumption."""
        return [p for p in self.provenance if p.kind == "assumed"]

    def resolved(self) -> dict:
        """JSON-ready record of the model as used (options, every value in SI, file hash)."""
        def conv(obj):
            if dataclasses.is_dataclass(obj):
                return {f.name: conv(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            if isinstance(obj, (tuple, list)):
                return [conv(v) for v in obj]
            if isinstance(obj, (np.floating, np.integer)):
                return obj.item()
            return obj
        out = conv(self)
        out["provenance"] = [dataclasses.asdict(p) for p in self.provenance]
        out["path"] = record_name(self.path)
        return out


def _read_dataclass(sec: Section, cls: type, *, overrides: dict | None = None, nonnegative: tuple[str, ...] = (),
                    signed: tuple[str, ...] = ()) -> typing.Any:
    """Read the fields of a numeric frozen dataclass from a table keyed by the field names.

    Every float field must be > 0 unless listed in ``nonnegative`` (>= 0) or ``signed`` (any finite value);
    nested dataclass fields are sub-tables. The dataclass's own validation runs last and its message is
    reported against the table.
    """
    hints = typing.get_type_hints(cls)
    values = dict(overrides or {})
    for f in dataclasses.fields(cls):
        if f.name in values:
            continue
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            values[f.name] = _read_dataclass(sec.section(f.name), hint)
        elif hint is int:
            values[f.name] = sec.number(f.name, integer=True, positive=True)
        elif hint is str:
            values[f.name] = sec.string(f.name)
        else:
            values[f.name] = sec.number(f.name, positive=f.name not in nonnegative + signed,
                                        nonnegative=f.name in nonnegative)
    sec.done()
    try:
        return cls(**values)
    except (ValueError, ArithmeticError) as exc:
        raise sec.table_error(str(exc)) from None


#: Radius of gyration sqrt(I/m) of a flywheel [m]: a 5 cm ring to a 5 m wheel (0.75 m polar here).
GYRATION_RADIUS_M = (0.02, 5.0)
#: The eddy fit's band must start this factor below the slowest open-loop rigid-body frequency sqrt(|Kp|/m):
#: a spinning rotor's precession lies far below it (0.58-0.95 Hz against 2.9 Hz here).
FIT_BELOW_RIGID_BODY = 10.0
#: Largest radius of gyration sqrt(I/A) of a frame member's section [m]: at most half its depth, under 2 m.
SECTION_GYRATION_MAX_M = 1.0


def _cross_checks(r: Section, fit: Section, eddy_sec: Section, h: Section, a: Section,
                  rotor: RotorParams, bearing: BearingParams, housing: HousingParams, cutoff: float,
                  amplifier: AmplifierParams) -> None:
    """Relations between fields that physics demands (each a one-line InputError naming the key and value)."""
    ip, it, m = rotor.polar_inertia_kg_m2, rotor.transverse_inertia_kg_m2, rotor.mass_kg
    if ip > 2.0 * it:
        raise r.error("polar_inertia_kg_m2", ip, f"must be <= 2 x transverse_inertia_kg_m2 = {2 * it:g} (a rigid "
                                                 "body's inertia triangle: Ip <= It + It)")
    for key, inertia in (("polar_inertia_kg_m2", ip), ("transverse_inertia_kg_m2", it)):
        rg = np.sqrt(inertia / m)
        if not GYRATION_RADIUS_M[0] <= rg <= GYRATION_RADIUS_M[1]:
            raise r.error(key, inertia, f"radius of gyration sqrt(I/mass_kg) = {rg:.3g} m is outside "
                                        f"[{GYRATION_RADIUS_M[0]:g}, {GYRATION_RADIUS_M[1]:g}] m (no flywheel)")
    e0 = bearing.eddy("tilt")
    f_lo, f_hi = e0.fit_f_min_hz, e0.fit_f_max_hz
    rigid = min(np.sqrt(-bearing.kp_radial_n_per_m / m), np.sqrt(-bearing.kp_axial_n_per_m / m),
                np.sqrt(-bearing.kp_tilt_n_m_per_rad / it)) / (2 * np.pi)
    if f_lo > rigid / FIT_BELOW_RIGID_BODY:
        raise fit.error("f_min_hz", f_lo, f"must be <= {rigid / FIT_BELOW_RIGID_BODY:.3g} Hz, a tenth of the slowest "
                                          f"open-loop rigid-body frequency sqrt(|Kp|/m) = {rigid:.3g} Hz (the fit "
                                          "band must hold the rotor's slow precession)")
    for g in GROUPS:
        fd = bearing.eddy(g).datum_frequency_hz
        if not f_lo < fd < f_hi:
            raise eddy_sec.error(f"{g}.datum_frequency_hz", fd, f"must lie inside the fit band ({f_lo:g}, "
                                                                f"{f_hi:g}) Hz of [bearing.eddy_fit]")
    for g in GROUPS:
        ch = getattr(amplifier, g)
        bw = ch.bandwidth_rad_per_s / (2 * np.pi)
        if f_hi < bw:
            raise fit.error("f_max_hz", f_hi, f"must be >= the {g} current-loop bandwidth (K + R)/L = {bw:.4g} Hz "
                                              "(the fit band must hold the loop's frequencies)")
        if cutoff < bw:
            raise h.error("reduction_cutoff_hz", cutoff, f"must be >= the {g} current-loop bandwidth (K + R)/L = "
                                                         f"{bw:.4g} Hz (housing modes the loop acts on are kept)")
        if ch.resistance_ohm * ch.current_limit_a > ch.voltage_limit_v:
            raise a.error(f"{g}.current_limit_a", ch.current_limit_a,
                          f"R x current_limit_a = {ch.resistance_ohm * ch.current_limit_a:g} V exceeds "
                          f"voltage_limit_v = {ch.voltage_limit_v:g} V (the coil cannot carry its limit)")
    if cutoff > f_hi:
        raise h.error("reduction_cutoff_hz", cutoff, f"must be <= bearing.eddy_fit.f_max_hz = {f_hi:g} Hz (the "
                                                     "housing modes kept must lie where the eddy fit holds; "
                                                     "--housing full keeps every mode)")
    e_mod, g_mod = housing.youngs_modulus_pa, housing.shear_modulus_pa
    if not e_mod / 3.0 <= g_mod <= e_mod / 2.0:
        raise h.error("shear_modulus_pa", g_mod, f"must lie in [E/3, E/2] = [{e_mod / 3:.4g}, {e_mod / 2:.4g}] Pa "
                                                 "(G = E/(2(1 + nu)), Poisson's ratio 0..0.5)")
    for name in MEMBER_GROUPS:
        sec = getattr(housing, name)
        polar = sec.iy_m4 + sec.iz_m4
        if polar < sec.area_m2 ** 2 / (2 * np.pi):
            raise h.error(f"{name}.iy_m4", sec.iy_m4, f"iy + iz = {polar:.4g} m^4 is below A^2/(2 pi) = "
                                                      f"{sec.area_m2 ** 2 / (2 * np.pi):.4g} m^4, the least polar "
                                                      "moment of any section of that area (a solid circle)")
        for key in ("iy_m4", "iz_m4"):
            rg = np.sqrt(getattr(sec, key) / sec.area_m2)
            if rg > SECTION_GYRATION_MAX_M:
                raise h.error(f"{name}.{key}", getattr(sec, key), f"radius of gyration sqrt(I/area_m2) = {rg:.3g} m "
                                                                  f"exceeds {SECTION_GYRATION_MAX_M:g} m (at most half "
                                                                  "a section's depth; frame members are < 2 m deep)")
        if sec.torsion_j_m4 > polar * (1 + 1e-9):
            raise h.error(f"{name}.torsion_j_m4", sec.torsion_j_m4, f"exceeds the polar moment iy + iz = "
                                                                    f"{polar:.4g} m^4 (equal only for a circle)")


def _read_bearing(top: Section) -> tuple[BearingParams, Section, Section]:
    """The [bearing] table (Table 2 and the eddy-current data); also its sections, for the cross-checks."""
    b = top.section("bearing")
    kp = {g: b.number(k, negative=True) for g, k in
          (("tilt", "kp_tilt_n_m_per_rad"), ("radial", "kp_radial_n_per_m"), ("axial", "kp_axial_n_per_m"))}
    ki = {g: b.number(k, positive=True) for g, k in
          (("tilt", "ki_tilt_n_m_per_a"), ("radial", "ki_radial_n_per_a"), ("axial", "ki_axial_n_per_a"))}
    fit = b.section("eddy_fit")
    # The order is not in the file: fit_eddy chooses the smallest one meeting both bounds (with_eddy_order forces one).
    fit_settings = dict(fit_order=None,
                        fit_max_phase_error_deg=fit.number("max_phase_error_deg", positive=True, hi=180.0),
                        fit_max_magnitude_error=fit.number("max_magnitude_error", positive=True, hi=1.0),
                        fit_max_order=fit.number("max_order", integer=True, lo=1, hi=MAX_EDDY_ORDER),
                        fit_f_min_hz=fit.number("f_min_hz", positive=True),
                        fit_f_max_hz=fit.number("f_max_hz", positive=True),
                        fit_n_samples=fit.number("n_samples", integer=True, lo=10, hi=100000))
    fit.done()
    if fit_settings["fit_f_max_hz"] <= fit_settings["fit_f_min_hz"]:
        raise fit.error("f_max_hz", fit_settings["fit_f_max_hz"], "must exceed f_min_hz")
    if fit_settings["fit_n_samples"] < 2 * fit_settings["fit_max_order"]:
        raise fit.error("n_samples", fit_settings["fit_n_samples"],
                        f"must be >= 2 * max_order = {2 * fit_settings['fit_max_order']}")
    eddy_sec = b.section("eddy")
    eddy = {}
    for g in GROUPS:
        e = eddy_sec.section(g)
        kind = e.string("model", ("fractional", "diffusion"))
        try:
            eddy[g] = EddyParams(kind=kind, datum_frequency_hz=e.number("datum_frequency_hz", positive=True),
                                 datum_magnitude=e.number("datum_magnitude", positive=True, hi=1.0),
                                 datum_phase_deg=e.number("datum_phase_deg", lo=-89.0, hi=0.0), **fit_settings)
        except InputError:
            raise
        except (ValueError, ArithmeticError) as exc:    # ArithmeticError: a datum the model cannot reach
            raise e.table_error(f"the datum cannot be met by the {kind} model: {exc}") from None
        e.done()
    eddy_sec.done()
    b.done()
    bearing = BearingParams(kp_tilt_n_m_per_rad=kp["tilt"], kp_radial_n_per_m=kp["radial"],
                            kp_axial_n_per_m=kp["axial"], ki_tilt_n_m_per_a=ki["tilt"],
                            ki_radial_n_per_a=ki["radial"], ki_axial_n_per_a=ki["axial"],
                            eddy_tilt=eddy["tilt"], eddy_radial=eddy["radial"], eddy_axial=eddy["axial"])
    return bearing, fit, eddy_sec


def _read_sensor(top: Section) -> SensorParams:
    """The [sensor] table with its runout harmonics."""
    s = top.section("sensor")
    ro = s.section("runout")
    harmonics = ro.numbers("harmonics", integer=True, lo=1, hi=100)
    n = len(harmonics)
    runout = RunoutParams(harmonics=harmonics, radial_m=ro.numbers("radial_m", length=n, nonnegative=True),
                          axial_m=ro.numbers("axial_m", length=n, nonnegative=True),
                          tilt_rad=ro.numbers("tilt_rad", length=n, nonnegative=True))
    ro.done()
    # optional keys (an absent one is its default: OPTIONAL_KEYS says why)
    optional = {name: (s.number(name, nonnegative=True) if name == "latency_s" else s.number(name, positive=True))
                if s.has(name) else OPTIONAL_KEYS[f"sensor.{name}"][0]
                for name in ("latency_s", "speed_estimate_factor", "sensitivity_factor")}
    sensor = SensorParams(sensitivity_v_per_m=s.number("sensitivity_v_per_m", positive=True),
                          bandwidth_hz=s.number("bandwidth_hz", positive=True),
                          probe_radius_m=s.number("probe_radius_m", positive=True), runout=runout, **optional)
    s.done()
    return sensor


def load_model(path: str | Path = DEFAULT_MODEL) -> ModelParams:
    """Load and validate a plant description.

    Parameters
    ----------
    path
        A ``models/*.toml`` file.

    Raises
    ------
    InputError
        One-line message naming the file, the key and the value.
    """
    top, record, digest, name, description = open_parameter_file(path, "model", MODEL_RANGES)

    o = top.section("options")
    options = ModelOptions(housing=o.string("housing", HOUSING_OPTIONS), eddy=o.string("eddy", EDDY_OPTIONS),
                           amplifier=o.string("amplifier", AMPLIFIER_OPTIONS),
                           sensor=o.string("sensor", SENSOR_OPTIONS))
    o.done()

    r = top.section("rotor")
    rotor = RotorParams(mass_kg=r.number("mass_kg", positive=True),
                        polar_inertia_kg_m2=r.number("polar_inertia_kg_m2", positive=True),
                        transverse_inertia_kg_m2=r.number("transverse_inertia_kg_m2", positive=True),
                        balance_grade_m_per_s=r.number("balance_grade_m_per_s", nonnegative=True),
                        rated_speed_rad_per_s=r.number("rated_speed_rpm", positive=True) * RPM)
    r.done()

    bearing, fit, eddy_sec = _read_bearing(top)

    h = top.section("housing")
    cutoff = h.number("reduction_cutoff_hz", positive=True)
    targets = _read_dataclass(h.section("calibration"), HousingTargets)
    housing = _read_dataclass(h, HousingParams, nonnegative=("added_mass_kg",))

    a = top.section("amplifier")
    amplifier = AmplifierParams(**{g: _read_dataclass(a.section(g), AmplifierChannel)
                                   for g in GROUPS})
    a.done()

    sensor = _read_sensor(top)
    catcher = _read_dataclass(top.section("catcher"), CatcherParams, nonnegative=("damping_ratio",))
    top.done()
    _cross_checks(r, fit, eddy_sec, h, a, rotor, bearing, housing, cutoff, amplifier)

    return ModelParams(name=name, description=description, path=str(path), sha256=digest, options=options,
                       rotor=rotor, bearing=bearing, housing=housing, housing_reduction_cutoff_hz=cutoff,
                       housing_targets=targets,
                       amplifier=amplifier, sensor=sensor, provenance=tuple(record), catcher=catcher)
