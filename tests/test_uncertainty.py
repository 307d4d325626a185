"""The uncertainty box (tuning/uncertainty.toml, shfes_opt.inputs.uncertainty): the committed file loads and names
keys of its model; the nominal point is the model; a drawn model holds exactly the drawn values as load_model reads
them; draws are reproducible with the moments of their distribution; bad files and unloadable draws are refused in
one line; the housing ranges move the housing modes as the file's comment says, measured on the plant."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest

from shfes_opt.components.sensor import OPTIONAL_KEYS
from shfes_opt.inputs.data import DATA, DEFAULT_MODEL
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import InputError, read_toml
from shfes_opt.inputs.uncertainty import (
    MAX_CORNER_PARAMETERS,
    DrawError,
    Uncertainty,
    load_uncertainty,
)
from shfes_opt.system.plant import build_plant

FILE = DATA / "tuning" / "uncertainty.toml"
TEXT = FILE.read_text()
MODEL_TEXT = DEFAULT_MODEL.read_text()
MODEL_DATA = read_toml(DEFAULT_MODEL)[0]


@pytest.fixture(scope="module")
def box() -> Uncertainty:
    return load_uncertainty(FILE)


def _file_value(key: str) -> float:
    """The model file's value of ``key`` (an optional key it leaves out: the value its absence means)."""
    node = MODEL_DATA
    for part in key.split("."):
        if part not in node:
            return OPTIONAL_KEYS[key][0]
        node = node[part]
    return node["value"]


#: The optional keys the box varies and the model file leaves out: a draw writes them as new lines.
def _inserted(box) -> list[str]:
    return [k for k in box.keys if k in OPTIONAL_KEYS and k.split(".")[-1] not in MODEL_TEXT]


def _values(model) -> dict:
    return {p.key: p.value for p in model.provenance}


def test_committed_file_loads_and_names_keys_of_its_model(box):
    assert box.model == "models/shfes-100kwh.toml" and box.model_path().resolve() == DEFAULT_MODEL.resolve()
    model = load_model(DEFAULT_MODEL)
    numbers = {p.key for p in model.provenance if isinstance(p.value, float)} | set(OPTIONAL_KEYS)
    assert set(box.keys) <= numbers and len(box.keys) == len(set(box.keys)) == 26
    groups = ("tilt", "radial", "axial")
    expected = {*(f"bearing.kp_{g}_" for g in groups), *(f"bearing.ki_{g}_" for g in groups),
                *(f"bearing.eddy.{g}.datum_phase_deg" for g in groups),
                *(f"bearing.eddy.{g}.datum_magnitude" for g in groups),
                *(f"amplifier.{g}.inductance_h" for g in groups), *(f"amplifier.{g}.resistance_ohm" for g in groups),
                "housing.i_beam_stiffness_factor", "housing.solid_stiffness_factor", "housing.added_mass_kg",
                "housing.damping_floor_zeta", "sensor.sensitivity_factor", "rotor.transverse_inertia_kg_m2"}
    assert all(any(k.startswith(e) for k in box.keys) for e in expected)
    for q in box.parameters:
        assert q.lo <= q.nominal <= q.hi and q.lo < q.hi
        assert q.distribution == "uniform" and ("assumed:" in q.source or "derived:" in q.source)
    it = box.parameters[box.keys.index("rotor.transverse_inertia_kg_m2")]
    assert it.lo == 1.0 and it.hi > 1.0                     # upward only: Ip/It = 1.978 sits next to Ip <= 2 It
    assert model.rotor.polar_inertia_kg_m2 / model.rotor.transverse_inertia_kg_m2 > 1.97


def test_nominal_point_reproduces_the_model(box):
    model = load_model(DEFAULT_MODEL)
    nominal = box.apply(DEFAULT_MODEL, box.nominal(), "nominal")
    assert dataclasses.replace(nominal, path=model.path, sha256=model.sha256, provenance=model.provenance) == model
    assert _values(nominal) == {**_values(model), **{k: OPTIONAL_KEYS[k][0] for k in _inserted(box)}}
    drawn = {p.key: p.source for p in nominal.provenance if p.source.startswith("assumed: drawn from ")}
    assert set(drawn) == set(box.keys)
    assert nominal.path.endswith("#nominal") and nominal.sha256 != model.sha256


@pytest.mark.parametrize("which", ["lo", "hi", "mixed"])
def test_a_corner_model_holds_exactly_the_corner_values(box, tmp_path, which):
    x = {"lo": box.lo, "hi": box.hi, "mixed": np.where(np.arange(len(box.keys)) % 2, box.lo, box.hi)}[which]
    text = box.model_text(MODEL_TEXT, x, f"corner {which}")
    path = tmp_path / "drawn.toml"
    path.write_text(text)
    drawn, nominal = _values(load_model(path)), _values(load_model(DEFAULT_MODEL))
    for key, f in zip(box.keys, x):
        assert drawn[key] == _file_value(key) * float(f), key          # exact: the value is written by repr
    assert {k: v for k, v in drawn.items() if k not in box.keys} == {k: v for k, v in nominal.items()
                                                                     if k not in box.keys}
    assert box.values(load_model(DEFAULT_MODEL), x) == {k: drawn[k] for k in box.keys}
    applied = box.apply(DEFAULT_MODEL, x, f"corner {which}")
    assert applied.sha256 == load_model(path).sha256
    assert applied.bearing.kp_tilt_n_m_per_rad == _file_value("bearing.kp_tilt_n_m_per_rad") * float(x[0])
    # every line of the model text but the varied keys' is kept byte for byte (an optional key it left out is a
    # line of its own, at the head of its table)
    new = [k.split(".")[-1] + " = " for k in _inserted(box)]
    kept = [b for b in text.splitlines(True) if not b.startswith(tuple(new))]
    changed = [a for a, b in zip(MODEL_TEXT.splitlines(True), kept) if a != b]
    assert len(kept) == len(MODEL_TEXT.splitlines()) and len(changed) == len(box.keys) - len(new)
    assert len(new) == 1 and len(text.splitlines()) == len(kept) + 1
    line = next(b for b in text.splitlines() if b.startswith("kp_tilt_n_m_per_rad"))
    assert (f'factor {float(x[0])!r} of the file\'s -2737000.0 (paper: Table 2 (negative: destabilising' in line
            and "drawn from tuning/uncertainty.toml (corner " in line)


def test_sample_is_reproducible_and_bounded(box):
    a, b = box.sample(4000, 7), box.sample(4000, 7)
    assert a.shape == (4000, len(box.keys)) and np.array_equal(a, b)
    assert np.array_equal(box.sample(10, 7), a[:10])            # a draw does not depend on how many are drawn
    assert not np.array_equal(box.sample(10, 8), a[:10])
    assert box.sample(0, 7).shape == (0, len(box.keys))
    assert np.all(a >= box.lo) and np.all(a <= box.hi)
    with pytest.raises(ValueError, match="seed"):
        box.sample(3, -1)


def test_uniform_draws_have_the_moments_of_their_distribution(box):
    """For U(lo, hi), n = 4000: the sample mean has sigma w/sqrt(12 n) and the sample variance w^2/sqrt(180 n)
    (mu_4 - sigma^4 = w^4/80 - w^4/144 = w^4/180); 5 sigma each, over 26 columns a false alarm of ~3e-5 (and
    the draws are fixed by the seed, so the test cannot flicker)."""
    n = 4000
    x = box.sample(n, 2024)
    w = box.hi - box.lo
    assert np.all(np.abs(x.mean(axis=0) - (box.lo + box.hi) / 2) < 5 * w / math.sqrt(12 * n))
    assert np.all(np.abs(x.var(axis=0, ddof=1) - w ** 2 / 12) < 5 * w ** 2 / math.sqrt(180 * n))
    assert np.all(x.min(axis=0) - box.lo < 0.01 * w) and np.all(box.hi - x.max(axis=0) < 0.01 * w)


def test_normal_draws_are_truncated_at_three_sigma(tmp_path):
    """"normal": mean at the middle, sigma = (hi - lo)/6 before truncation; truncated at +-3 sigma the variance is
    sigma^2 (1 - 6 phi(3)/(Phi(3) - Phi(-3))) = 0.97334 sigma^2."""
    path = tmp_path / "u.toml"
    path.write_text(TEXT.replace('distribution = "uniform"', 'distribution = "normal"'))
    box = load_uncertainty(path)
    n = 4000
    x = box.sample(n, 11)
    w = box.hi - box.lo
    sigma = w / 6
    var = 0.973344 * sigma ** 2
    assert np.all(x >= box.lo) and np.all(x <= box.hi)
    assert np.all(np.abs(x.mean(axis=0) - (box.lo + box.hi) / 2) < 5 * np.sqrt(var / n))
    # the variance of a sample variance is about 2 var^2/n for a near-normal variable
    assert np.all(np.abs(x.var(axis=0, ddof=1) - var) < 5 * var * math.sqrt(2 / n))


def test_corners_are_the_vertices_of_the_box(box, tmp_path):
    keys = ("bearing.kp_tilt_n_m_per_rad", "housing.added_mass_kg", "rotor.transverse_inertia_kg_m2")
    c = box.corners(keys)
    j = [box.keys.index(k) for k in keys]
    others = [i for i in range(len(box.keys)) if i not in j]
    assert c.shape == (8, len(box.keys)) and len({tuple(r) for r in c}) == 8
    assert {tuple(r) for r in c[:, j]} == set(itertools.product(*[(box.lo[i], box.hi[i]) for i in j]))
    assert np.array_equal(c[:, others], np.tile(box.nominal()[others], (8, 1)))
    assert np.array_equal(c[0, j], box.lo[j]) and np.array_equal(c[-1, j], box.hi[j])
    # a whole small box: 2^p rows
    small = tmp_path / "small.toml"
    head, body = TEXT.split('[parameters."bearing.kp_tilt_n_m_per_rad"]')
    tables = ('[parameters."bearing.kp_tilt_n_m_per_rad"]' + body).split("\n\n")
    small.write_text(head + "\n\n".join(tables[:4]) + "\n")
    s = load_uncertainty(small)
    cs = s.corners()
    assert len(s.keys) == 4 and cs.shape == (16, 4) and len({tuple(r) for r in cs}) == 16
    assert np.all((cs == s.lo) | (cs == s.hi))
    with pytest.raises(ValueError, match=f"at most {MAX_CORNER_PARAMETERS}"):
        box.corners()                                       # 2^26 corners: name a subset


def _sub(text: str, pattern: str, repl: str) -> str:
    new, n = re.subn(pattern, lambda m: repl, text, count=1, flags=re.M | re.S)
    assert n == 1, pattern
    return new


KP_TABLE = r'^\[parameters\."bearing\.kp_tilt_n_m_per_rad"\]'
KP = (r'(?<=\[parameters\."bearing\.kp_tilt_n_m_per_rad"\]\n)kind = "factor"\nlo = \{ value = 0\.9,(.*?)\n'
      r'hi = \{ value = 1\.1,')
BAD = [
    ("lo above hi", KP, 'kind = "factor"\nlo = { value = 1.1, source = "assumed: x" }\nhi = { value = 0.9,',
     "parameters.bearing.kp_tilt_n_m_per_rad.hi = 0.9", "must exceed lo"),
    ("factor range without 1", KP, 'kind = "factor"\nlo = { value = 0.5, source = "assumed: x" }\nhi = { value = 0.9,',
     "parameters.bearing.kp_tilt_n_m_per_rad.hi = 0.9", "must contain 1"),
    ("negative factor", KP, 'kind = "factor"\nlo = { value = -0.5, source = "assumed: x" }\nhi = { value = 1.1,',
     "parameters.bearing.kp_tilt_n_m_per_rad.lo = -0.5", "factor must be >= 0"),
    ("offset range without 0", KP, 'kind = "offset"\nlo = { value = 0.9, source = "assumed: x" }\nhi = { value = 1.1,',
     "parameters.bearing.kp_tilt_n_m_per_rad.lo = 0.9", "must contain 0"),
    ("NaN", KP, 'kind = "factor"\nlo = { value = nan, source = "assumed: x" }\nhi = { value = 1.1,',
     "parameters.bearing.kp_tilt_n_m_per_rad.lo = nan", "finite"),
    ("no source", KP, 'kind = "factor"\nlo = { value = 0.9 }\nhi = { value = 1.1,',
     "parameters.bearing.kp_tilt_n_m_per_rad.lo = 0.9", "source"),
    ("unknown model key", KP_TABLE, '[parameters."bearing.kp_tilt_n_per_rad"]',
     "parameters.bearing.kp_tilt_n_per_rad = 'bearing.kp_tilt_n_per_rad'", "is not a numeric key of models/"),
    ("whole-number model key", KP_TABLE, '[parameters."bearing.eddy_fit.max_order"]',
     "parameters.bearing.eddy_fit.max_order = ", "numeric key"),
    ("unquoted dotted key", KP_TABLE, "[parameters.bearing.kp_tilt_n_m_per_rad]",
     "parameters.bearing = 'bearing'", "quoted"),
    ("unknown field", r'^distribution = "uniform"', 'distribution = "uniform"\nwidth = 3',
     "parameters.bearing.kp_tilt_n_m_per_rad.width = 3", "unknown key"),
    ("missing field", r'^distribution = "uniform"\n', "", "parameters.bearing.kp_tilt_n_m_per_rad.distribution = "
     "<missing>", "missing"),
    ("unknown distribution", r'^distribution = "uniform"', 'distribution = "cauchy"',
     "parameters.bearing.kp_tilt_n_m_per_rad.distribution = 'cauchy'", "uniform, normal"),
    ("end outside the model range", r'(?<=\[parameters\."bearing\.eddy\.radial\.datum_magnitude"\]\n)kind = "factor"\n'
     r'lo = (\{[^\n]*\})\nhi = \{ value = 1\.1,', 'kind = "factor"\nlo = { value = 0.9, source = "assumed: x" }\n'
     'hi = { value = 1.5,', "parameters.bearing.eddy.radial.datum_magnitude.hi = 1.5", "outside the physical range"),
    ("unknown model file", r'^model = "models/shfes-100kwh.toml"', 'model = "models/nothing.toml"',
     "base.model = 'models/nothing.toml'", "cannot be read"),
    ("unknown table", r"^\[base\]", "[bias]\nx = 1\n\n[base]", "bias = ", "unknown key"),
]


@pytest.mark.parametrize("label,pattern,repl,key,expect", BAD, ids=[b[0] for b in BAD])
def test_bad_file_refused_in_one_line(tmp_path, label, pattern, repl, key, expect):
    path = tmp_path / "bad.toml"
    path.write_text(_sub(TEXT, pattern, repl))
    with pytest.raises(InputError) as info:
        load_uncertainty(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: {key}") and expect in msg, msg


def test_a_draw_below_the_inertia_triangle_is_refused_by_the_model_loader(tmp_path, box):
    """It x0.95 loads as a range (1482.6 kg m^2 lies in the key's range) but its lower end breaks Ip <= 2 It:
    the model loader's own line, naming the draw and every value it had."""
    path = tmp_path / "low-it.toml"
    path.write_text(_sub(TEXT, r'(?<=\[parameters\."rotor\.transverse_inertia_kg_m2"\]\n)kind = "factor"\nlo = '
                               r'\{ value = 1\.0,', 'kind = "factor"\nlo = { value = 0.95,'))
    low = load_uncertainty(path)
    x = low.nominal()
    x[low.keys.index("rotor.transverse_inertia_kg_m2")] = 0.95
    with pytest.raises(DrawError) as info:
        low.apply(DEFAULT_MODEL, x, "draw 3")
    msg = str(info.value)
    assert "\n" not in msg and isinstance(info.value, InputError)
    assert msg.startswith(f"{DEFAULT_MODEL} drawn from {path} (draw 3): rotor.polar_inertia_kg_m2 = 3087.0: "
                          "must be <= 2 x transverse_inertia_kg_m2"), msg
    assert "inertia triangle" in msg and "rotor.transverse_inertia_kg_m2 factor 0.95" in msg
    assert all(k in msg for k in low.keys)
    ok = low.nominal()
    ok[low.keys.index("rotor.transverse_inertia_kg_m2")] = 0.99       # 1545.0 >= Ip/2 = 1543.5
    assert low.apply(DEFAULT_MODEL, ok, "ok").rotor.transverse_inertia_kg_m2 == 1560.6 * 0.99
    with pytest.raises(ValueError, match="outside its range"):
        box.apply(DEFAULT_MODEL, x, "outside the committed box")      # the committed box has It >= 1 only


def _housing_claims() -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
    """The table of the file's comment: (row, axial at lo / hi, moment at lo / hi) [Hz]."""
    rows = re.findall(r"^#   (\S.*?)\s{2,}([\d.]+) / ([\d.]+)(?: \([^)]*\))?\s+([\d.]+) / ([\d.]+)", TEXT, re.M)
    return [(r[0], (float(r[1]), float(r[2])), (float(r[3]), float(r[4]))) for r in rows]


def test_housing_ranges_move_its_modes_as_the_file_says(box):
    """Measured on the plant (build_plant(...).housing_modes) at the two ends of the housing ranges; the file's
    comment gives them to 0.1 Hz, so 0.05 Hz is its rounding."""
    claims = _housing_claims()
    stiff = ("housing.i_beam_stiffness_factor", "housing.solid_stiffness_factor")
    varied = {"i_beam_stiffness_factor": {stiff[0]: (0, 1)}, "solid_stiffness_factor": {stiff[1]: (0, 1)},
              "added_mass_kg": {"housing.added_mass_kg": (0, 1)},
              "both stiffness factors": dict.fromkeys(stiff, (0, 1)),
              "both, with added_mass_kg at hi / lo": {**dict.fromkeys(stiff, (0, 1)),
                                                              "housing.added_mass_kg": (1, 0)}}
    assert [c[0] for c in claims] == list(varied)
    nominal = build_plant(load_model(DEFAULT_MODEL)).housing_modes
    assert nominal["axial_hz"] == pytest.approx(96.7, abs=1e-6) and nominal["moment_hz"] == pytest.approx(192.0)
    for row, axial, moment in claims:
        for end in (0, 1):
            x = box.nominal()
            for key, ends in varied[row].items():
                q = box.parameters[box.keys.index(key)]
                x[box.keys.index(key)] = (q.lo, q.hi)[ends[end]]
            modes = build_plant(box.apply(DEFAULT_MODEL, x, f"{row} {end}")).housing_modes
            assert abs(modes["axial_hz"] - axial[end]) <= 0.05, (row, end, modes["axial_hz"])
            assert abs(modes["moment_hz"] - moment[end]) <= 0.05, (row, end, modes["moment_hz"])
    soft, hard = claims[-1][1]
    assert 0.88 < soft / 96.7 < 0.93 and 1.07 < hard / 96.7 < 1.12         # "about +-10 %"


def test_the_corners_of_coupled_keys_load(box):
    """The loader's cross-checks couple some keys: each coil's current-loop bandwidth (K + R)/L against the 2 kHz
    housing cutoff and R x current limit against the voltage limit (L and R of all three coils: 64 corners), and the
    eddy datum the fractional model must reach (phase with magnitude, per group). Every such corner loads."""
    coils = [k for k in box.keys if k.startswith("amplifier.")]
    assert len(coils) == 6
    for i, x in enumerate(box.corners(coils)):
        model = box.apply(DEFAULT_MODEL, x, f"coil corner {i}")
        assert all(ch.bandwidth_rad_per_s / (2 * np.pi) <= model.housing_reduction_cutoff_hz
                   for ch in model.amplifier.channels())
    for g in ("tilt", "radial", "axial"):
        for i, x in enumerate(box.corners([f"bearing.eddy.{g}.datum_phase_deg", f"bearing.eddy.{g}.datum_magnitude"])):
            nominal = _file_value(f"bearing.eddy.{g}.datum_magnitude")
            magnitude = box.apply(DEFAULT_MODEL, x, f"eddy {g} corner {i}").bearing.eddy(g).datum_magnitude
            assert magnitude in (nominal * 0.9, nominal * 1.1)


def test_a_scaled_box_shrinks_every_range_about_the_nominal_point():
    unc = load_uncertainty(FILE)
    half = unc.scaled(0.5)
    nom = unc.nominal()
    assert np.allclose(half.lo, nom + 0.5 * (unc.lo - nom)) and np.allclose(half.hi, nom + 0.5 * (unc.hi - nom))
    assert np.array_equal(half.nominal(), nom) and half.keys == unc.keys and half.name.endswith("x0.5")
    assert np.all((half.sample(200, 1) >= half.lo) & (half.sample(200, 1) <= half.hi))
    assert np.array_equal(unc.scaled(1.0).lo, unc.lo)
    with pytest.raises(ValueError, match="scale"):
        unc.scaled(0.0)
