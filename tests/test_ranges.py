"""Physical ranges (shfes_opt/inputs/ranges.py): every number of every committed parameter file has one, lies in it, and
a value outside it (or a violated cross-field relation) is refused in one line naming file, key, value and range.

The walk over the files below reads the TOML itself (not through the loaders), so a key the loaders gain without
a range fails here."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from shfes_opt.cli.analyze import main as analyze_main
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import InputError, read_toml
from shfes_opt.inputs.ranges import (
    CONTROLLER_RANGES,
    MODEL_RANGES,
    SCENARIO_RANGES,
    SPEC_RANGES,
    UNCERTAINTY_RANGES,
)
from shfes_opt.tuning.spec import load_spec, provenance_key

ROOT = DEFAULT_MODEL.parent.parent
FILES = sorted([*ROOT.glob("models/*.toml"), *ROOT.glob("tuning/*.toml"), *ROOT.glob("results/*/*.toml")])


def _kind(data: dict) -> str:
    return ("model" if "model" in data else "spec" if "spec" in data else "scenario" if "scenario" in data
            else "uncertainty" if "uncertainty" in data else "controller")


def _leaves(data, prefix=""):
    """(dotted key, number) of every number in a parameter file: entries { value, source }, bare numbers, lists."""
    if isinstance(data, dict):
        if "value" in data and set(data) <= {"value", "source"}:
            yield from _leaves(data["value"], prefix)
            return
        for k, v in data.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(data, list):
        if data and all(isinstance(v, dict) for v in data):     # array of tables
            for i, v in enumerate(data):
                yield from _leaves(v, f"{prefix}[{i}]")
        else:
            for v in data:
                yield from _leaves(v, prefix)
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        yield prefix, data


def _numbers(path: Path):
    data = read_toml(path)[0]
    kind = _kind(data)
    table = {"model": MODEL_RANGES, "controller": CONTROLLER_RANGES, "spec": SPEC_RANGES,
             "scenario": SCENARIO_RANGES, "uncertainty": UNCERTAINTY_RANGES}[kind]
    out = []
    for key, value in _leaves(data):
        if kind == "spec" and key.startswith("variables."):
            continue
        out.append((table, key, value))
    if kind == "spec":
        for name, bounds in data.get("variables", {}).items():
            for k, v in bounds.items():
                out.append((SPEC_RANGES, f"variables.{name}.{k}", v))
            out.append((CONTROLLER_RANGES, provenance_key(name), None))    # the parameter it bounds has a range
    return out


def test_the_walk_sees_the_committed_files():
    kinds = {_kind(read_toml(f)[0]) for f in FILES}
    assert kinds >= {"model", "controller", "spec"}
    n = sum(len(_numbers(f)) for f in FILES)
    assert n > 300, n


@pytest.mark.parametrize("path", FILES, ids=[str(f.relative_to(ROOT)) for f in FILES])
def test_every_key_of_committed_files_has_a_range_and_lies_in_it(path):
    missing, outside = [], []
    for table, key, value in _numbers(path):
        r = table.lookup(key)
        if r is None:
            missing.append(key)
        elif value is not None and not r.lo <= value <= r.hi:
            outside.append((key, value, r.describe()))
    assert not missing, f"keys without a range in shfes_opt/inputs/ranges.py: {missing}"
    assert not outside, outside


def test_every_range_has_a_reason_and_spans_orders_of_magnitude():
    """Ranges are physical bounds, not the default plus or minus a little: a positive range spans at least a
    decade, except those bounded by definition (ratios, fractions, phases)."""
    bounded_by_definition = re.compile(r"zeta|damping|magnitude|phase|headroom|spread|scale|floor|depth|harmonic|"
                                       r"speed_estimate|sensitivity_factor|"
                                       r"max_order|claims|variables|\.p$|\.d$|sample_rate")
    for table in (MODEL_RANGES, CONTROLLER_RANGES, SPEC_RANGES):
        for key, r in table.table.items():
            assert len(r.reason) > 15, key
            if r.lo > 0 and not bounded_by_definition.search(key):
                assert r.hi / r.lo >= 10.0, (key, r)


# ---- refusals: one line naming the file, the key, the value and the range ----------------------------------------
TEXT = DEFAULT_MODEL.read_text()
MIMO = (ROOT / "tuning" / "baseline-mimo.toml").read_text()


def _sub(text: str, pattern: str, repl: str) -> str:
    new, n = re.subn(pattern, repl if "\\g<" in repl else (lambda m: repl), text, count=1, flags=re.M)
    assert n == 1, pattern
    return new


MODEL_BAD = [
    ("mass x 1000", r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = 5443000.0", "rotor.mass_kg",
     "[50, 200000]"),
    ("balance grade 1e300", r"^balance_grade_m_per_s = \{ value = 2.5e-3", "balance_grade_m_per_s = { value = 1e300",
     "rotor.balance_grade_m_per_s", "[0, 0.04]"),
    ("column height 1500 m", r"^column_height_m = \{ value = 1.5", "column_height_m = { value = 1500.0",
     "housing.column_height_m", "[0.05, 50]"),
    ("eddy datum magnitude 1e-300", r"^datum_magnitude = \{ value = 0.6", "datum_magnitude = { value = 1e-300",
     "bearing.eddy.tilt.datum_magnitude", "[0.05, 1]"),
    ("tilt inductance 1e-300", r"^inductance_h = \{ value = 0.08", "inductance_h = { value = 1e-300",
     "amplifier.tilt.inductance_h", "[1e-05, 10]"),
    ("reduction cutoff 70 kHz", r"^reduction_cutoff_hz = \{ value = 2000.0", "reduction_cutoff_hz = { value = 7e4",
     "housing.reduction_cutoff_hz", "eddy_fit.f_max_hz"),
    ("fit band to 1e300 Hz", r"^f_max_hz = \{ value = 5000.0", "f_max_hz = { value = 1e300",
     "bearing.eddy_fit.f_max_hz", "[10, 1e+06]"),
    # cross-field relations
    ("Ip above 2 It", r"^polar_inertia_kg_m2 = \{ value = 3087.0", "polar_inertia_kg_m2 = { value = 3200.0",
     "rotor.polar_inertia_kg_m2", "inertia triangle"),
    ("fit band above the precession", r"^f_min_hz = \{ value = 0.1", "f_min_hz = { value = 1.0",
     "bearing.eddy_fit.f_min_hz", "precession"),
    ("fit band below the current loop", r"^f_max_hz = \{ value = 5000.0", "f_max_hz = { value = 1000.0",
     "bearing.eddy_fit.f_max_hz", "current-loop bandwidth"),
    ("cutoff below the current loop", r"^reduction_cutoff_hz = \{ value = 2000.0",
     "reduction_cutoff_hz = { value = 1000.0", "housing.reduction_cutoff_hz", "current-loop bandwidth"),
    ("datum outside the fit band", r"^(datum_frequency_hz = \{ value = )60.0(, source = \"paper)", r"\g<1>8000.0\2",
     "datum_frequency_hz", "fit band"),
    ("Poisson ratio above 0.5", r"^shear_modulus_pa = \{ value = [0-9.e]+", "shear_modulus_pa = { value = 6e10",
     "housing.shear_modulus_pa", "Poisson"),
    ("polar moment below a circle's", r"^(iy_m4 = \{ value = )1.953125e-5", r"\g<1>1e-9",
     "housing.flange.iy_m4", "A^2/(2 pi)"),
    ("coil cannot carry its limit", r"^resistance_ohm = \{ value = 0.6", "resistance_ohm = { value = 20.0",
     "amplifier.tilt.current_limit_a", "exceeds voltage_limit_v"),
]


@pytest.mark.parametrize("label,pattern,repl,key,expect", MODEL_BAD, ids=[b[0] for b in MODEL_BAD])
def test_model_out_of_range_refused_in_one_line(tmp_path, label, pattern, repl, key, expect):
    path = tmp_path / "bad.toml"
    path.write_text(_sub(TEXT, pattern, repl))
    with pytest.raises(InputError) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    if key is not None:
        assert f"{key} = " in msg and expect in msg, msg


CONTROLLER_BAD = [
    ("gain x 1000", r"^p = \{ value = 3.0e4", "p = { value = 3.0e7", "gains.radial.p", "[10, 5e+06]"),
    ("gain at 1e300", r"^p = \{ value = 1.6e4", "p = { value = 1e300", "gains.tilt.p", "[10, 5e+06]"),
    ("sample rate 1e-300", r"^sample_rate_hz = \{ value = 10000.0", "sample_rate_hz = { value = 1e-300",
     "digital.sample_rate_hz", "[100, 1e+06]"),
    ("DAC limit 1e-300", r"^dac_limit_v = \{ value = 10.0", "dac_limit_v = { value = 1e-300", "digital.dac_limit_v",
     "[0.1, 100]"),
    ("derivative above Nyquist", r"^sample_rate_hz = \{ value = 10000.0", "sample_rate_hz = { value = 2000.0",
     "derivative.cutoff_hz", "Nyquist"),
    ("lead above Nyquist", r"^center_hz = \{ value = 300.0", "center_hz = { value = 6000.0",
     "stages.tilt[0].center_hz", "Nyquist"),
    ("PD corner below 0.01 Hz", r"^p = \{ value = 3.0e4", "p = { value = 10.0", "gains.radial.d", "PD corner"),
]


@pytest.mark.parametrize("label,pattern,repl,key,expect", CONTROLLER_BAD, ids=[b[0] for b in CONTROLLER_BAD])
def test_controller_out_of_range_refused_in_one_line(tmp_path, capsys, label, pattern, repl, key, expect):
    path = tmp_path / "bad.toml"
    path.write_text(_sub(MIMO, pattern, repl))
    with pytest.raises(InputError) as info:
        load_controller(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)) and f"{key} = " in msg and expect in msg, msg
    assert analyze_main(["--speed", "0", "--controller", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and key in err


def test_spec_variable_bounds_within_the_controller_range(tmp_path):
    spec = (ROOT / "tuning" / "full-speed.toml").read_text().replace(
        '"tilt.p" = { lo = 0.5, hi = 2.0 }', '"tilt.p" = { lo = 0.5, hi = 1000.0 }')
    path = tmp_path / "spec.toml"
    path.write_text(spec.replace('start = "full-speed-start.toml"',
                                 f'start = "{ROOT / "tuning" / "full-speed-start.toml"}"'))
    with pytest.raises(InputError, match=r"tilt\.p .*outside the controller's physical range \[10, 5e\+06\]"):
        load_spec(path)


def test_inputs_that_are_not_files(tmp_path):
    import os
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        load_model(fifo)                        # would block on open
    with pytest.raises(InputError, match="not a regular file"):
        load_model("/dev/zero")                 # would eat memory
    big = tmp_path / "big.toml"
    big.write_text(TEXT + "#" * (1 << 20))
    with pytest.raises(InputError, match="bytes"):
        load_model(big)


@pytest.mark.parametrize("label,text,expect", [
    ("deep nesting", "x = " + "[" * 5000 + "]" * 5000 + "\n" + TEXT, "nested too deeply"),
    ("400-digit integer", _sub(TEXT, r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = " + "9" * 400),
     "too large"),
    ("key with a newline", _sub(TEXT, r"^mass_kg =", '"mass\\nkg" = { value = 1.0, source = "assumed: x" }\nmass_kg ='),
     "mass\\nkg"),
])
def test_hostile_toml_one_line(tmp_path, label, text, expect):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg and expect in msg, msg
