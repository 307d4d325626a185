"""Model files: the default loads with every number sourced; bad files are refused with one line naming
file, key and value, and the CLI exits 2 without a traceback."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from shfes_opt.cli.analyze import main
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model
from shfes_opt.inputs.params import SOURCE_KINDS, InputError

TEXT = DEFAULT_MODEL.read_text()


def _edit(pattern: str, repl: str, count: int = 1) -> str:
    new, n = re.subn(pattern, repl, TEXT, count=count, flags=re.M)
    assert n == count, pattern
    return new


def test_default_model_loads_with_sources(model):
    assert model.rotor.mass_kg == 5443.0
    assert model.bearing.kp_axial_n_per_m == -2.599e7
    kinds = {p.kind for p in model.provenance}
    assert kinds <= set(SOURCE_KINDS) and {"paper", "assumed"} <= kinds
    assert len(model.assumptions()) >= 20
    assert all(len(p.source.split(":", 1)[1].strip()) >= 7 for p in model.provenance)  # "Table 1" at least
    assert model.rotor.rated_speed_rad_per_s == pytest.approx(5000 * 2 * 3.141592653589793 / 60)


BAD = [
    ("unknown key", (r"^(mass_kg = .*)$", r'\1\nmass_lb = { value = 1.0, source = "assumed: x" }'),
     "rotor.mass_lb", "unknown key"),
    ("missing key", (r"^mass_kg = .*\n", ""), "rotor.mass_kg", "missing"),
    ("NaN", (r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = nan"), "rotor.mass_kg", "finite"),
    ("wrong type", (r"^mass_kg = \{ value = 5443.0", 'mass_kg = { value = "heavy"'), "rotor.mass_kg", "number"),
    ("non-positive mass", (r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = -5443.0"), "rotor.mass_kg", "> 0"),
    ("zero voltage limit", (r"^voltage_limit_v = \{ value = 150.0", "voltage_limit_v = { value = 0.0"),
     "amplifier.tilt.voltage_limit_v", "> 0"),
    ("negative damping", (r"^damping_zeta_1 = \{ value = [0-9.e-]+", "damping_zeta_1 = { value = -0.02"),
     "housing.damping_zeta_1", "> 0"),
    ("stabilising Kp", (r"^kp_radial_n_per_m = \{ value = -1.858e6", "kp_radial_n_per_m = { value = 1.858e6"),
     "bearing.kp_radial_n_per_m", "< 0"),
    ("no source", (r'^(ki_axial_n_per_a = \{ value = 3714.0), source = "[^"]*"', r"\1"),
     "bearing.ki_axial_n_per_a", "source"),
    ("unknown source kind", (r'^(ki_axial_n_per_a = \{ value = 3714.0, source = )"paper:', r'\1"guess:'),
     "bearing.ki_axial_n_per_a", "source must start"),
    ("bad option", (r'^housing = "flexible"', 'housing = "bendy"'), "options.housing", "one of"),
    ("inconsistent geometry", (r"^hanger_length_m = \{ value = 0.2", "hanger_length_m = { value = 2.0"),
     "[housing]", "hanger_length_m"),
    ("eddy datum unreachable", (r"^(datum_phase_deg = \{ value = )-30.0(, source = \"paper)", r"\1-80.0\2"),
     "[bearing.eddy.tilt]", "datum"),
    ("runout length", (r"^(radial_m = \{ value = )\[[^]]*\]", r"\1[1e-5]"), "sensor.runout.radial_m", "expected 3"),
]


@pytest.mark.parametrize("label,edit,key,reason", BAD, ids=[b[0] for b in BAD])
def test_bad_model_is_refused_naming_file_key_value(tmp_path, label, edit, key, reason):
    path = tmp_path / "bad.toml"
    path.write_text(_edit(*edit))
    with pytest.raises(InputError) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)) and key in msg and reason in msg, msg


def test_invalid_toml_and_missing_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("[rotor\nmass_kg = 1")
    with pytest.raises(InputError, match="not valid TOML"):
        load_model(bad)
    with pytest.raises(InputError, match="cannot be read"):
        load_model(tmp_path / "absent.toml")


def test_cli_bad_model_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(_edit(r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = 0.0"))
    assert main(["--open-loop", "--model", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(path) in err and "rotor.mass_kg" in err and "0.0" in err


def test_cli_bad_model_subprocess_no_traceback(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(_edit(r"^mass_kg = \{ value = 5443.0", "mass_kg = { value = nan"))
    proc = subprocess.run([sys.executable, "-m", "shfes_opt.cli.analyze", "--open-loop", "--model", str(path)],
                          capture_output=True, text=True, cwd=Path(__file__).parent.parent)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "rotor.mass_kg" in proc.stderr and "nan" in proc.stderr


def test_readme_lists_every_assumption(model):
    """Every assumed number of the default model, of the controller files and of the tuning specifications under
    tuning/ is in the tables of docs/assumptions.md (the README's "Assumed values", moved there), and every assumed
    number of the simulation scenarios under tuning/ is in the scenario table of docs/simulation.md."""
    from shfes_opt.control.controller import load_controller
    from shfes_opt.inputs.params import read_toml
    from shfes_opt.inputs.uncertainty import load_uncertainty
    from shfes_opt.sim.scenario import load_scenario
    from shfes_opt.tuning.spec import load_spec
    root = DEFAULT_MODEL.parent.parent
    docs = Path(__file__).resolve().parent.parent / "docs"
    tables = {name: (docs / name).read_text() for name in ("assumptions.md", "simulation.md")}
    keys = [("assumptions.md", p.key) for p in model.assumptions()]
    for f in sorted((root / "tuning").glob("*.toml")):
        data = read_toml(f)[0]
        load = (load_spec if "spec" in data else load_scenario if "scenario" in data
                else load_uncertainty if "uncertainty" in data else load_controller)
        doc = "simulation.md" if load is load_scenario else "assumptions.md"
        keys += [(doc, p.key) for p in load(f).provenance if p.kind == "assumed"]
    missing = [(doc, k) for doc, k in keys if f"`{k}`" not in tables[doc]]
    assert not missing, missing


@pytest.mark.parametrize("value,sign,ok", [(1.0, "positive", True), (0.0, "positive", False),
                                           (0.0, "nonnegative", True), (-1e-9, "nonnegative", False),
                                           (-2.0, "negative", True), (0.0, "negative", False),
                                           (float("nan"), "positive", False), (float("inf"), "positive", False),
                                           (True, "positive", False), ("1", "positive", False)])
def test_component_field_validation(value, sign, ok):
    """Dataclasses built in code (not from a file) refuse bad fields too, naming owner, field and value."""
    from shfes_opt.components.amplifier import AmplifierChannel
    from shfes_opt.components.validation import require
    if ok:
        require("Owner", {"x": value}, ("x",), sign)
    else:
        with pytest.raises(ValueError, match=r"Owner\.x = "):
            require("Owner", {"x": value}, ("x",), sign)
    with pytest.raises(ValueError, match="AmplifierChannel.inductance_h = 0.0"):
        AmplifierChannel(0.0, 1.0, 1.0, 1.0, 1.0, 1.0)
