"""shfes-check: refuses the SISO baseline (the paper's SISO case, with its runout notches) over 2500-5000 rpm,
naming the nutation and exactly the speeds where it is unstable (against an independent bisection of the
stability boundary), with the fitted and the exact eddy response, and passes what the MIMO baseline claims."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from shfes_opt.analysis.check import Floors, check, speed_grid
from shfes_opt.cli.check import main as check_main
from shfes_opt.units import RPM

TUNING = Path(__file__).resolve().parent.parent / "tuning"


def _boundary_rpm(cl, lo: float, hi: float) -> float:
    """Speed where the loop's largest real part crosses zero, by bisection on dense eigenvalues [rpm]."""
    f = lambda rpm: np.linalg.eigvals(cl.linearize(rpm * RPM).A).real.max()  # noqa: E731
    assert f(lo) < 0 < f(hi)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_speed_grid_is_dense_and_inclusive():
    g = speed_grid(2500, 5000, 10)
    assert g[0] == 2500 and g[-1] == 5000 and g.size == 251 and np.diff(g).max() <= 10 + 1e-9
    assert speed_grid(0, 95, 10).size == 11


def test_check_fails_siso_naming_the_nutation(capsys):
    status = check_main([str(TUNING / "baseline-siso.toml"), "--from", "2500", "--to", "5000"])
    out = capsys.readouterr().out
    assert status == 1 and "FAIL" in out
    for model in ("fitted eddy", "exact eddy"):
        row = next(line for line in out.splitlines() if line.startswith(f"stability ({model})"))
        assert "tilt forward whirl" in row and "2500-5000" in row
        assert float(re.search(r"at ([\d.]+) Hz", row).group(1)) == pytest.approx(165.3, abs=0.5)


def test_check_finds_the_nutation_boundary(cl_siso, capsys):
    """Below the operating range the 2x notch is parked under the nutation: the loop turns unstable where the
    nutation reaches it. The check's first failing speed is the first grid speed above the bisected boundary."""
    boundary = _boundary_rpm(cl_siso, 2000.0, 2500.0)
    status = check_main([str(TUNING / "baseline-siso.toml"), "--from", "2000", "--to", "2500",
                         "--min-damping", "0", "--zone", "D", "--headroom", "0.99"])
    out = capsys.readouterr().out
    assert status == 1
    row = next(line for line in out.splitlines() if line.startswith("stability (exact eddy)"))
    lo, hi = (float(v) for v in re.search(r"(\d+)-(\d+)", row).groups())
    grid = speed_grid(2000, 2500, 10)
    assert lo == grid[grid > boundary][0] and hi == 2500.0


def test_check_floors_are_applied(cl_mimo):
    speeds = np.array([2500.0, 5000.0])
    strict = check(cl_mimo, speeds, Floors(min_damping=0.05, zone="A", headroom=0.2))
    quantities = {s.quantity for s in strict.shortfalls}
    assert "min damping ratio" in quantities and any(q.startswith("sensitivity") for q in quantities)
    assert any(q.startswith("amplifier voltage") for q in quantities)       # runout at 5000 rpm, no notches
    relaxed = check(cl_mimo, speeds, Floors(min_damping=0.002, zone="C", checks=("stability", "damping", "zone")))
    assert relaxed.passed
    assert relaxed.worst["max_real_part"] < 0 and relaxed.worst["min_damping_ratio"] >= 0.002


def test_check_bad_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((TUNING / "baseline-mimo.toml").read_text().replace('zone = "C"', 'zone = "E"'))
    assert check_main([str(bad), "--claimed"]) == 2
    err = capsys.readouterr().err
    assert "claims.zone" in err and "'E'" in err and len(err.strip().splitlines()) == 1
    assert check_main([str(TUNING / "baseline-siso.toml"), "--claimed"]) == 2     # SISO claims nothing
    assert check_main([str(TUNING / "baseline-siso.toml"), "--step", "50"]) == 2  # not dense enough


@pytest.mark.slow
def test_check_mimo_claims_pass():
    assert check_main([str(TUNING / "baseline-mimo.toml"), "--claimed"]) == 0


def test_committed_results_were_made_from_the_committed_files():
    """Each committed sweep names the hashes of the model and controller it was made from: they must be today's
    files (re-run the sweep after changing either), and its controller copy must be byte-identical."""
    import hashlib
    import json
    root = TUNING.parent
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    folders = sorted(p.parent for p in (root / "results").glob("sweep-*/summary.json"))
    assert folders
    for folder in folders:
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["model_sha256"] == sha(root / "models" / "shfes-100kwh.toml"), folder
        source = TUNING / f"{summary['controller']}.toml"
        assert summary["controller_sha256"] == sha(source), folder
        assert (folder / "controller.source.toml").read_bytes() == source.read_bytes()


def _with_claims(tmp_path, extra: str) -> Path:
    """tuning/baseline-mimo.toml with its claims narrowed to 5000 rpm and ``extra`` lines added to them."""
    text = (TUNING / "baseline-mimo.toml").read_text()
    text, n = re.subn(r"from_rpm = 0\nto_rpm = 5000\n", "from_rpm = 5000\nto_rpm = 5000\n" + extra, text, count=1)
    assert n == 1
    path = tmp_path / "mimo.toml"
    path.write_text(text)
    return path


def test_claims_are_checked_on_the_model_they_name(tmp_path, capsys):
    """A claim holds on a plant: `shfes-check --claimed` builds the plant the file's claims name. The MIMO
    reference passes on the default housing and loses the near-1 housing's 264.9 Hz axisymmetric mode (README),
    whether the near-1 model is named in the claims or on the command line; --model overrides the claims."""
    named = _with_claims(tmp_path, 'model = "models/shfes-100kwh-near1.toml"\n')
    assert check_main([str(named), "--claimed", "--no-exact-eddy"]) == 1
    out = capsys.readouterr().out
    assert "on models/shfes-100kwh-near1.toml" in out and "264.9 Hz" in out
    default = str(TUNING.parent / "models" / "shfes-100kwh.toml")
    assert check_main([str(named), "--claimed", "--no-exact-eddy", "--model", default]) == 0
    assert "on models/shfes-100kwh.toml" in capsys.readouterr().out
    near1 = str(TUNING.parent / "models" / "shfes-100kwh-near1.toml")
    assert check_main([str(_with_claims(tmp_path, "")), "--claimed", "--no-exact-eddy", "--model", near1]) == 1


@pytest.mark.parametrize("value", ['"models/no-such.toml"', "3", '""'])
def test_claimed_model_that_is_not_a_file_is_refused(tmp_path, capsys, value):
    path = _with_claims(tmp_path, f"model = {value}\n")
    assert check_main([str(path), "--claimed"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "claims.model" in err[0]


def test_model_option_stands_in_for_a_claimed_model_that_is_gone(tmp_path, capsys):
    """A controller whose claimed model was renamed or moved still runs with --model (and names what it ran on)."""
    path = _with_claims(tmp_path, 'model = "models/renamed.toml"\n')
    default = str(TUNING.parent / "models" / "shfes-100kwh.toml")
    assert check_main([str(path), "--claimed", "--no-exact-eddy", "--model", default]) == 0
    assert "on models/shfes-100kwh.toml" in capsys.readouterr().out


def test_analyze_and_simulate_run_a_controller_on_the_model_its_claims_name(tmp_path, capsys):
    """shfes-analyze and shfes-simulate build the plant a controller's claims name (results/tune-5000-near1 was
    tuned on the near-1 housing); --model overrides it; a controller without claims runs on the default."""
    import json

    from shfes_opt.cli.analyze import main as analyze_main
    from shfes_opt.cli.simulate import main as simulate_main
    near1_ctrl = str(TUNING.parent / "results" / "tune-5000-near1" / "controller.toml")
    default = str(TUNING.parent / "models" / "shfes-100kwh.toml")
    for args, path in ((["--controller", near1_ctrl], "models/shfes-100kwh-near1.toml"),
                       (["--controller", near1_ctrl, "--model", default], "models/shfes-100kwh.toml"),
                       (["--controller", str(TUNING / "baseline-siso.toml")], "models/shfes-100kwh.toml")):
        assert analyze_main(["--speed", "5000", "--json"] + args) == 0
        assert json.loads(capsys.readouterr().out)["model"]["path"] == path
    out = tmp_path / "sim"
    assert simulate_main(["fullspeed", "--controller", near1_ctrl, "--duration", "0.002", "--out", str(out),
                          "--quiet", "--no-jit"]) == 0
    assert json.loads((out / "summary.json").read_text())["files"]["model"] == "models/shfes-100kwh-near1.toml"


def test_a_robust_claim_checks_its_worst_plants_besides_its_model(tmp_path, capsys):
    """Claims that hold over an uncertainty box name the worst plants found (``worst_plants``, model files next
    to the controller); `shfes-check --claimed` checks each of them too. The MIMO reference at 5000 rpm passes
    on the default plant and loses the near-1 housing's 264.9 Hz mode (test above): with the near-1 model as a
    recorded worst plant the claim fails on that plant alone, and with a copy of the default model it passes."""
    root = TUNING.parent / "models"
    (tmp_path / "worst").mkdir()
    (tmp_path / "worst" / "soft.toml").write_bytes((root / "shfes-100kwh-near1.toml").read_bytes())
    (tmp_path / "worst" / "same.toml").write_bytes((root / "shfes-100kwh.toml").read_bytes())
    box = 'uncertainty = "tuning/uncertainty.toml"\nbox_scale = 0.25\n'
    failing = _with_claims(tmp_path, box + 'worst_plants = ["worst/same.toml", "worst/soft.toml"]\n')
    assert check_main([str(failing), "--claimed", "--no-exact-eddy"]) == 1
    out = capsys.readouterr().out
    blocks = out.split(f"{failing}: ")[1:]
    assert len(blocks) == 3                                    # the claimed model and both worst plants
    verdicts = {re.search(r"on (\S+);", b).group(1): b.strip().splitlines()[-1] for b in blocks}
    assert verdicts["models/shfes-100kwh.toml"] == "PASS"
    assert verdicts[str(tmp_path / "worst" / "same.toml")] == "PASS"
    assert verdicts[str(tmp_path / "worst" / "soft.toml")] == "FAIL" and "264.9 Hz" in out
    passing = _with_claims(tmp_path, box + 'worst_plants = ["worst/same.toml"]\n')
    assert check_main([str(passing), "--claimed", "--no-exact-eddy"]) == 0
    assert capsys.readouterr().out.count("PASS") == 2
    # --model replaces the claimed plant and the box's plants alike: one check
    assert check_main([str(failing), "--claimed", "--no-exact-eddy", "--model", str(root / "shfes-100kwh.toml")]) == 0
    assert capsys.readouterr().out.count("PASS") == 1


@pytest.mark.parametrize("extra, key", [
    ('box_scale = 0.5\n', "claims.box_scale"),                                   # a scale without its box
    ('uncertainty = "tuning/uncertainty.toml"\nbox_scale = 1.5\n', "claims.box_scale"),
    ('uncertainty = "tuning/uncertainty.toml"\nworst_plants = "worst/a.toml"\n', "claims.worst_plants"),
    ('uncertainty = "tuning/uncertainty.toml"\nworst_plants = ["worst/missing.toml"]\n', "claims.worst_plants"),
    ('uncertainty = 3\n', "claims.uncertainty"),
])
def test_a_bad_uncertainty_claim_is_one_line(tmp_path, capsys, extra, key):
    path = _with_claims(tmp_path, extra)
    assert check_main([str(path), "--claimed", "--no-exact-eddy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and key in err[0], err


def test_the_check_in_two_processes_is_the_check_in_one(cl_mimo):
    """``jobs=2`` (two forked processes, each a contiguous part of the grid) gives the one-process result bit for
    bit: the speeds, every shortfall in order, the worst of every quantity and every per-speed row, on a range
    where the reference loop falls short; a grid too short to split runs in this process."""
    speeds = speed_grid(2000.0, 2100.0, 10.0)
    one = check(cl_mimo, speeds, Floors())
    two = check(cl_mimo, speeds, Floors(), jobs=2)
    assert one.shortfalls and two.shortfalls == one.shortfalls
    assert np.array_equal(two.speeds_rpm, one.speeds_rpm)
    assert two.worst.keys() == one.worst.keys()
    for k, v in one.worst.items():
        assert np.array_equal(np.float64(two.worst[k]), np.float64(v), equal_nan=True), k
    for k, v in one.per_speed.items():
        assert np.array_equal(two.per_speed[k], v, equal_nan=True), k
    single = check(cl_mimo, speeds[:1], Floors(), jobs=2)
    assert single.speeds_rpm.size == 1
    with pytest.raises(ValueError, match="jobs"):
        check(cl_mimo, speeds, Floors(), jobs=0)
