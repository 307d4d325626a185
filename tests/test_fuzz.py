"""Fuzzing the edges (issue 9): mutated model and controller files and hostile command lines end with exit 0 and
finite output, or exit 2 (bad input) / 3 (the model could not be evaluated) and exactly one line on stderr, within
a time bound; a result folder killed while being written is the old one or the new one, never a mixture.

The file fuzz runs the loaders, the validation and the cheap evaluation stage in-process through the commands'
own edge (:func:`shfes_opt.cli.run`), hundreds of files per kind; a small sample of mutated files goes through the
whole command (plant and closed-loop build), more of them under ``-m slow``.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shfes_opt.cli import EXIT_BAD_INPUT, EXIT_EVALUATION, run, stage
from shfes_opt.cli.analyze import main as analyze_main
from shfes_opt.cli.check import main as check_main
from shfes_opt.cli.schedule import main as schedule_main
from shfes_opt.cli.tune import main as tune_main
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.numerics.parallel import single_blas_thread
from shfes_opt.output.files import require_finite

ROOT = DEFAULT_MODEL.parent.parent
MODEL_TEXT = DEFAULT_MODEL.read_text()
CONTROLLERS = sorted({*ROOT.glob("tuning/baseline-*.toml"), ROOT / "tuning" / "full-speed-start.toml",
                      *ROOT.glob("results/*/controller.toml")})
CONTROLLER_TEXTS = [p.read_text() for p in CONTROLLERS]
MIMO = str(ROOT / "tuning" / "baseline-mimo.toml")

SCRATCH = Path(tempfile.mkdtemp(prefix="shfes-fuzz-"))
SECONDS_PER_FILE = 5.0          # a refusal or a cheap evaluation is milliseconds; a hang would exceed this


# ---- mutations ------------------------------------------------------------------------------------------------
_VALUE = re.compile(r"(value\s*=\s*)(\[[^\]\n]*\]|[-+]?[0-9][0-9_.eE+-]*|nan|[-+]?inf)")
HOSTILE_LITERALS = ["0", "0.0", "-1.0", "1e300", "-1e300", "1e-300", "-1e-300", "nan", "inf", "-inf", "9" * 400,
                    "-" + "9" * 400, '"abc"', "true", "[]", "[1.0, 2.0]", "{}", "1e-9", "1e9", "5e-324"]
SCALES = [-300, -30, -12, -6, -3, -2, -1, 1, 2, 3, 6, 12, 30, 300]


def _scaled(literal: str, k: int) -> str:
    try:
        values = json.loads(literal) if literal.startswith("[") else float(literal)
    except ValueError:
        return literal
    scale = lambda v: repr(float(v) * 10.0 ** k) if isinstance(v, (int, float)) else str(v)  # noqa: E731
    if isinstance(values, list):
        return "[" + ", ".join(scale(v) for v in values) + "]"
    return scale(values)


@st.composite
def mutated(draw, texts: list[str]) -> str:
    """One to three mutations of one of ``texts``: a value scaled by 10^k or replaced by a hostile literal,
    a line deleted, duplicated or swapped, an unknown key, a key with a newline, a bad source, a deep nesting,
    a truncation or a replaced character."""
    text = draw(st.sampled_from(texts))
    for _ in range(draw(st.integers(1, 3))):
        lines = text.split("\n")
        kind = draw(st.sampled_from(["scale", "scale", "scale", "literal", "literal", "delete", "duplicate", "swap",
                                     "unknown", "newline_key", "source", "nesting", "truncate", "char"]))
        matches = list(_VALUE.finditer(text))
        if kind in ("scale", "literal") and matches:
            m = draw(st.sampled_from(matches))
            new = (_scaled(m.group(2), draw(st.sampled_from(SCALES))) if kind == "scale"
                   else draw(st.sampled_from(HOSTILE_LITERALS)))
            text = text[:m.start(2)] + new + text[m.end(2):]
        elif kind == "delete":
            i = draw(st.integers(0, len(lines) - 1))
            text = "\n".join(lines[:i] + lines[i + 1:])
        elif kind == "duplicate":
            i = draw(st.integers(0, len(lines) - 1))
            text = "\n".join(lines[:i + 1] + lines[i:])
        elif kind == "swap":
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
        elif kind == "unknown":
            i = draw(st.integers(0, len(lines)))
            text = "\n".join(lines[:i] + ['extra_key_m = { value = 1.0, source = "assumed: fuzz" }'] + lines[i:])
        elif kind == "newline_key":
            i = draw(st.integers(0, len(lines)))
            text = "\n".join(lines[:i] + ['"bad\\nkey" = { value = 1.0, source = "assumed: fuzz" }'] + lines[i:])
        elif kind == "source":
            text = text.replace('source = "', draw(st.sampled_from(['source = "guess: ', 'source = "', 'sauce = "'])),
                                1) if 'source = "' in text else text
        elif kind == "nesting":
            depth = draw(st.sampled_from([10, 1000, 5000]))
            text = f"deep = {'[' * depth}{']' * depth}\n" + text
        elif kind == "truncate":
            text = text[:draw(st.integers(0, len(text)))]
        else:
            i = draw(st.integers(0, max(len(text) - 1, 0)))
            text = text[:i] + draw(st.sampled_from(["\x00", "\n", "=", "[", '"', "}", "\u00e9", "\t"])) + text[i + 1:]
    return text


# ---- the outcome contract -------------------------------------------------------------------------------------
def _edge(body) -> tuple[int, str, str, float]:
    """Run ``body`` through the commands' edge; (exit status, stdout, stderr, seconds)."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), single_blas_thread():
        try:
            status = run("fuzz", body)
        except SystemExit as exc:              # argparse
            status = exc.code if isinstance(exc.code, int) else 2
    return status, out.getvalue(), err.getvalue(), time.perf_counter() - t0


def _assert_contract(status: int, out: str, err: str, seconds: float, bound: float = SECONDS_PER_FILE) -> None:
    assert seconds < bound, f"took {seconds:.1f} s"
    if status == 0:
        if out.strip().startswith("{"):
            json.loads(out, parse_constant=lambda c: pytest.fail(f"non-finite {c} in the JSON output"))
        assert not re.search(r"(?<![\w/.-])[-+]?(nan|inf)(?![\w/.-])", out, re.I), out[:2000]
    else:
        assert status in (EXIT_BAD_INPUT, EXIT_EVALUATION), (status, err)
        lines = err.strip("\n").split("\n")
        assert len(lines) == 1 and lines[0], f"expected one line, got {err!r}"
        assert "Traceback" not in err
        assert out == "", out


def _model_body(path: Path, loaded: list):
    def body() -> int:
        from shfes_opt.components.eddy import calibrate_fractional
        from shfes_opt.components.housing import build_housing
        from shfes_opt.components.housing_modes import natural_frequencies, reduce
        from shfes_opt.inputs.model import load_model
        model = load_model(path)
        loaded.append([p.value for p in model.provenance])
        with stage("housing FEM and its reduction"):
            hm = build_housing(model.housing)
            f, _ = natural_frequencies(hm)
            red = reduce(hm, model.housing_reduction_cutoff_hz)
            require_finite({"f": f, "reduced": red.frequencies_hz}, "housing modes")
        with stage("eddy-current datum"):
            eddy = [calibrate_fractional(e.datum_frequency_hz, e.datum_magnitude, e.datum_phase_deg)
                    for e in (model.bearing.eddy(g) for g in ("tilt", "radial", "axial")) if e.kind == "fractional"]
            require_finite(eddy, "eddy calibration")
        print(f"housing {f[0]:.4g} Hz, {red.n} reduced coordinates")
        return 0
    return body


def _controller_body(path: Path, loaded: list):
    def body() -> int:
        from shfes_opt.components.bearing import GROUPS
        from shfes_opt.control.controller import load_controller
        c = load_controller(path)
        loaded.append(list(c.pack()))
        s = 2j * np.pi * np.array([0.1, 1.0, 10.0, 100.0, 1000.0])
        with stage("controller frequency response"):
            resp = {}
            for g in GROUPS:
                h = c.derivative.transfer(s) * c.digital.transfer(s)
                for block in c.stages[g]:
                    h = h * block.transfer(s, omega=2 * np.pi * 50.0)
                resp[g] = h
            require_finite(resp, "controller response")
        print(f"controller {c.name}: {c.n_states} states")
        return 0
    return body


def _spec_body(path: Path, loaded: list):
    def body() -> int:
        from shfes_opt.tuning.spec import load_spec
        spec = load_spec(path)
        loaded.append([p.value for p in spec.provenance] + [v.lo for v in spec.variables]
                      + [v.hi for v in spec.variables] + list(spec.speeds_rpm))
        print(f"spec {spec.name}: {len(spec.variables)} variables, speeds {spec.speeds_rpm}")
        return 0
    return body


#: The committed specs with their start controllers named by absolute path (the mutated copy lives elsewhere).
SPEC_TEXTS = [re.sub(r'^(start\w* = ")', lambda m: m.group(1) + f"{p.parent}/", p.read_text(), flags=re.M)
              for p in (ROOT / "tuning" / "full-speed.toml", ROOT / "tuning" / "schedule.toml")]
COUNTS: dict[str, dict[int, int]] = {}


def _fuzz_files(kind: str, texts: list[str], make_body, n: int) -> None:
    path = SCRATCH / f"{kind}.toml"
    counts = COUNTS.setdefault(kind, {})

    @settings(max_examples=n, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(text=mutated(texts))
    def one(text: str) -> None:
        path.write_text(text, encoding="utf-8", errors="surrogateescape")
        loaded: list = []
        status, out, err, seconds = _edge(make_body(path, loaded))
        _assert_contract(status, out, err, seconds)
        if loaded:                          # whatever the loader accepted is finite
            assert all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in loaded[0])
        counts[status] = counts.get(status, 0) + 1

    t0 = time.perf_counter()
    one()
    wall = time.perf_counter() - t0
    total = sum(counts.values())
    print(f"\n{kind}: {total} mutated files in {wall:.1f} s: " + ", ".join(f"exit {k}: {v}" for k, v in
                                                                        sorted(counts.items())))
    assert total >= n                     # every example ran
    # not vacuous: some mutations load and evaluate, most are refused
    assert counts.get(0, 0) > 0.02 * total and counts.get(EXIT_BAD_INPUT, 0) > 0.3 * total, counts
    assert wall < 100.0, f"{total} files took {wall:.0f} s"


def test_fuzz_model_files():
    _fuzz_files("model", [MODEL_TEXT], _model_body, 500)


def test_fuzz_controller_files():
    _fuzz_files("controller", CONTROLLER_TEXTS, _controller_body, 500)


def test_fuzz_spec_files():
    _fuzz_files("spec", SPEC_TEXTS, _spec_body, 300)


# ---- the whole command on a sample (plant and closed-loop build) ------------------------------------------------
@st.composite
def mild(draw, texts: list[str]) -> str:
    """A value scaled by 10^k, |k| <= 3: files that mostly load and reach the expensive stages."""
    text = draw(st.sampled_from(texts))
    m = draw(st.sampled_from(list(_VALUE.finditer(text))))
    return text[:m.start(2)] + _scaled(m.group(2), draw(st.sampled_from([-3, -1, 1, 3]))) + text[m.end(2):]


def _fuzz_commands(kind: str, n: int) -> None:
    path = SCRATCH / f"whole-{kind}.toml"

    @settings(max_examples=n, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(text=mild(CONTROLLER_TEXTS if kind == "controller" else [MODEL_TEXT]))
    def one(text: str) -> None:
        path.write_text(text)
        argv = {"model": ["--open-loop", "--speed", "5000", "--json", "--model", str(path)],
                "model-closed-loop": ["--speed", "5000", "--json", "--controller", MIMO, "--model", str(path)],
                "controller": ["--speed", "5000", "--json", "--controller", str(path)]}[kind]
        status, out, err, seconds = _edge(lambda: analyze_main(argv))
        _assert_contract(status, out, err, seconds, bound=60.0)
        counts[status] = counts.get(status, 0) + 1

    counts: dict[int, int] = {}
    t0 = time.perf_counter()
    one()
    print(f"\nwhole command, mutated {kind} files: {sum(counts.values())} in {time.perf_counter() - t0:.1f} s: "
          + ", ".join(f"exit {k}: {v}" for k, v in sorted(counts.items())))
    return counts


def test_fuzz_whole_command_sample():
    counts = [_fuzz_commands("model", 4), _fuzz_commands("controller", 4)]
    assert all(c.get(0, 0) >= 1 for c in counts), counts         # the sample reaches the expensive stages


@pytest.mark.slow
def test_fuzz_whole_command_many():
    _fuzz_commands("model", 30)
    _fuzz_commands("model-closed-loop", 30)
    _fuzz_commands("controller", 30)


# ---- command lines ----------------------------------------------------------------------------------------------
def _hostile_paths() -> dict[str, str]:
    fifo = SCRATCH / "fifo.toml"
    if not fifo.exists():
        os.mkfifo(fifo)
    big = SCRATCH / "big.toml"
    big.write_text(MODEL_TEXT + "#" * (2 << 20))
    plain = SCRATCH / "a-file"
    plain.write_text("x")
    return {"fifo": str(fifo), "zero": "/dev/zero", "missing": str(SCRATCH / "absent.toml"), "folder": str(SCRATCH),
            "big": str(big), "file": str(plain), "below-file": str(plain / "sub")}


PATHS = _hostile_paths()
BAD_PATHS = [PATHS[k] for k in ("fifo", "zero", "missing", "folder", "big")]
BAD_OUT = [PATHS["file"], PATHS["below-file"]]
BAD_SPEEDS = ["nan", "inf", "-inf", "-1", "1e300", "6001", "abc", "", "1e400", "9" * 400, "0x10"]
BAD_SWEEPS = ["0:5000:1e-9", "0:5000:0.05", "5000:0:10", "a:b:c", "0:inf:10", "0:1e9:10", "0:5000", "0:5000:0",
              "-1:10:1", "0:5000:-5", "0:5000:nan", "0:6001:100"]
BAD_EDDY = ["0", "31", "-3", "x", "1e3"]

ANALYZE = {
    "--speed": BAD_SPEEDS, "--model": BAD_PATHS, "--eddy-order": BAD_EDDY, "--housing": ["bendy", ""],
    "--eddy": ["maybe"], "--amplifier": ["none"], "--sensor": ["x"], "--controller": BAD_PATHS,
    "--schedule": BAD_PATHS,
}
CHECK = {"--to": ["inf", "nan", "1e9", "-1", "6001", "x"], "--from": ["nan", "-5", "1e9"],
         "--step": ["0", "11", "1e-9", "nan", "0.5"], "--min-damping": ["2", "nan", "-1"],
         "--headroom": ["1", "nan", "-0.5"], "--eddy-order": BAD_EDDY, "--zone": ["E"], "--model": BAD_PATHS}
TUNE = {"--speed": BAD_SPEEDS + ["0"], "--out": BAD_OUT, "--max-iter": ["0", "100000", "x"], "--spec": BAD_PATHS,
        "--from": BAD_PATHS, "--model": BAD_PATHS}
SCHEDULE = {"--from": ["nan", "0", "-1", "x"], "--to": ["inf", "1e9", "6001", "x"], "--step": ["0", "nan", "1"],
            "--jobs": ["0", "1000", "x"], "--out": BAD_OUT, "--spec": BAD_PATHS, "--model": BAD_PATHS,
            "--max-iter": ["0", "100000"]}


@st.composite
def hostile_command(draw):
    """A command with a valid base and one to three hostile flags (each refused before any computation)."""
    cmd = draw(st.sampled_from(["analyze", "check", "tune", "schedule"]))
    if cmd == "analyze":
        base = draw(st.sampled_from([["--open-loop"], ["--controller", MIMO],
                                     ["--controller", MIMO, "--sweep", "0:100:50", "--out", str(SCRATCH / "sw")]]))
        table = dict(ANALYZE, **({"--sweep": BAD_SWEEPS, "--out": BAD_OUT} if "--sweep" in base else {}))
    else:
        base = {"check": [MIMO], "tune": ["--quiet"], "schedule": ["--quiet"]}[cmd]
        table = {"check": CHECK, "tune": TUNE, "schedule": SCHEDULE}[cmd]
    flags = draw(st.lists(st.sampled_from(sorted(table)), min_size=1, max_size=3, unique=True))
    argv = list(base)
    for f in flags:
        argv += [f, draw(st.sampled_from(table[f]))]
    if draw(st.booleans()) and draw(st.integers(0, 5)) == 0:
        argv.append(draw(st.sampled_from(["--frobnicate", "--speed", "-x"])))       # unknown or without value
    return cmd, argv


MAINS = {"analyze": analyze_main, "check": check_main, "tune": tune_main, "schedule": schedule_main}


@settings(max_examples=250, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(command=hostile_command())
def test_fuzz_command_lines(command):
    cmd, argv = command
    status, out, err, seconds = _edge(lambda: MAINS[cmd](argv))
    assert status == EXIT_BAD_INPUT, (cmd, argv, status, err, out[:300])
    _assert_contract(status, out, err, seconds, bound=10.0)


# The findings of issue 9's table, as written there: each is refused in one line, exit 2, before computing.
FINDINGS = [
    ("analyze", ["--open-loop", "--speed", "1e300"]),
    ("analyze", ["--controller", MIMO, "--sweep", "0:5000:1e-9", "--out", str(SCRATCH / "f1")]),
    ("analyze", ["--controller", MIMO, "--sweep", "0:5000:0.05", "--out", str(SCRATCH / "f2")]),
    ("analyze", ["--open-loop", "--speed", "abc"]),
    ("analyze", ["--open-loop", "--model", PATHS["fifo"]]),
    ("analyze", ["--open-loop", "--model", "/dev/zero"]),
    ("analyze", ["--controller", MIMO, "--sweep", "0:100:50", "--out", PATHS["file"]]),
    ("analyze", ["--controller", MIMO, "--sweep", "0:100:50", "--out", PATHS["below-file"]]),
    ("check", [MIMO, "--to", "inf"]),
    ("check", [MIMO, "--to", "1e9"]),
    ("tune", ["--speed", "1e300", "--quiet"]),
    ("tune", ["--out", PATHS["file"], "--quiet"]),
]


@pytest.mark.parametrize("cmd,argv", FINDINGS, ids=[" ".join(a)[:60] for _, a in FINDINGS])
def test_findings_of_issue_9_command_lines(cmd, argv):
    status, out, err, seconds = _edge(lambda: MAINS[cmd](argv))
    assert status == EXIT_BAD_INPUT, err
    _assert_contract(status, out, err, seconds, bound=10.0)


@pytest.mark.parametrize("cmd,argv", [("analyze", ["--controller", MIMO, "--sweep", "0:100:50"]),
                                      ("simulate", ["liftup", "--duration", "0.01", "--quiet"])])
def test_a_second_writer_is_refused_before_computing(tmp_path, cmd, argv):
    from shfes_opt.cli.simulate import main as simulate_main
    from shfes_opt.output.files import locked_out_folder
    out = tmp_path / "result"
    with locked_out_folder(out):
        main = {**MAINS, "simulate": simulate_main}[cmd]
        status, stdout, err, seconds = _edge(lambda: main(argv + ["--out", str(out)]))
    assert status == EXIT_BAD_INPUT and "another run is writing" in err and seconds < 5.0, err
    _assert_contract(status, stdout, err, seconds)
    assert not out.exists() and not list(tmp_path.iterdir())      # nothing written, the lock file gone


def test_nonfinite_output_is_an_evaluation_error():
    """A report holding NaN is not printed: exit 3 and one line naming the stage (the edge's own check; the
    inputs that produced NaN in issue 9 are now refused by their ranges)."""
    from shfes_opt.cli import emit_json, emit_text
    for emit, value in ((emit_json, {"a": [1.0, float("nan")]}), (emit_text, "mode at nan Hz")):
        status, out, err, _ = _edge(lambda: emit(value, "report") or 0)
        assert status == EXIT_EVALUATION and out == "" and "stage: report" in err and len(err.splitlines()) == 1


# ---- kill during write ----------------------------------------------------------------------------------------
_WRITER = """
import sys, time
from pathlib import Path
from shfes_opt.output.files import building_folder, locked_out_folder
target, n = Path(sys.argv[1]), int(sys.argv[2])
with locked_out_folder(target), building_folder(target) as tmp:
    for i in range(n):
        (tmp / f"f{i:02d}.txt").write_text(f"new {i}")
        time.sleep(0.004)
print("done", flush=True)
"""


def _snapshot(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir())} if folder.exists() else {}


def test_kill_during_folder_write_leaves_old_or_new(tmp_path):
    target = tmp_path / "result"
    target.mkdir()
    for i in range(15):
        (target / f"f{i:02d}.txt").write_text(f"old {i}")
    old = _snapshot(target)
    new = {f"f{i:02d}.txt": f"new {i}" for i in range(25)}
    rng = np.random.default_rng(9)
    seen = set()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for trial in range(12):
        if trial and _snapshot(target) == new:              # start each trial from the old folder
            for p in target.iterdir():
                p.unlink()
            for k, v in old.items():
                (target / k).write_text(v)
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(target), "25"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(float(rng.uniform(0.0, 0.5)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        snap = _snapshot(target)
        assert snap in (old, new), sorted(snap)
        seen.add("new" if snap == new else "old")
    assert "old" in seen                                    # some kills landed before the swap
    # a later writer is not blocked by the killed one's lock and clears its leftovers
    proc = subprocess.run([sys.executable, "-c", _WRITER, str(target), "25"], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and _snapshot(target) == new, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]


def test_kill_during_sweep_leaves_old_or_new(tmp_path):
    """A real sweep into a folder that holds an earlier sweep, killed at a random moment."""
    out = tmp_path / "sweep"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "shfes_opt.cli.analyze", "--controller", MIMO, "--out", str(out), "--sweep"]
    subprocess.run(cmd + ["0:100:50"], env=env, check=True, capture_output=True, timeout=120)
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    assert json.loads(old["summary.json"])["speeds_rpm"] == [0.0, 50.0, 100.0]
    proc = subprocess.Popen(cmd + ["0:400:50"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(float(np.random.default_rng().uniform(1.0, 5.0)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    now = {p.name: p.read_bytes() for p in out.iterdir()}
    if now != old:                                          # then it is the new sweep, whole
        assert set(now) == set(old)
        assert json.loads(now["summary.json"])["speeds_rpm"] == [float(s) for s in range(0, 401, 50)]
        camp = np.load(out / "campbell.npz")
        assert camp["speeds_rpm"].tolist() == [float(s) for s in range(0, 401, 50)]
        assert math.isfinite(json.loads(now["summary.json"])["worst_max_real_part"])


def test_a_model_that_cannot_be_evaluated_exits_3(tmp_path):
    """Every key in range, the cross-checks met, but the housing reduction keeps every mode and its static
    correction is then singular: the command says which stage failed, in one line, exit 3 (not a traceback)."""
    text = re.sub(r"^(reduction_cutoff_hz = \{ value = )2000.0", r"\g<1>70000.0", MODEL_TEXT, count=1, flags=re.M)
    text = re.sub(r"^(f_max_hz = \{ value = )5000.0", r"\g<1>1e5", text, count=1, flags=re.M)
    path = tmp_path / "all-modes.toml"
    path.write_text(text)
    status, out, err, seconds = _edge(lambda: analyze_main(["--open-loop", "--model", str(path)]))
    assert status == EXIT_EVALUATION and "stage: building the plant" in err, err
    _assert_contract(status, out, err, seconds, bound=60.0)


def test_a_result_folder_with_nan_is_not_written(tmp_path):
    """The folder writer of shfes-tune and shfes-schedule refuses NaN or infinity in JSON, CSV and TOML files
    (the previous folder stays), and passes the committed results."""
    from shfes_opt.output.files import (
        NonFiniteOutput,
        require_finite_file,
        write_folder,
    )
    for p in sorted(ROOT.glob("results/*/*")):
        if p.suffix in (".json", ".csv", ".toml"):
            require_finite_file(p.name, p.read_bytes())
    target = tmp_path / "result"
    write_folder(target, {"report.json": b'{"x": 1.5}', "per_speed.csv": b"a,b\n1,2\n"})
    for files in ({"report.json": b'{"x": NaN}'}, {"per_speed.csv": b"a,b\n1,-inf\n"},
                  {"controller.toml": b'p = { value = nan, source = "tuned: x" }'}):
        with pytest.raises(NonFiniteOutput):
            write_folder(target, dict(files, **{"other.json": b"{}"}))
        assert sorted(p.name for p in target.iterdir()) == ["per_speed.csv", "report.json"]
    write_folder(target, {"note.toml": b'# a comment may say inf, nan\nx = { value = 1.0, source = "assumed: y" }'})
    # prose is not a value: a source or a quoted CSV cell may say inf or nan
    write_folder(target, {"note.toml": b'x = { value = 1.0, source = "assumed: range 0, inf, per ISO" }',
                          "rows.csv": b'name,value\n"a, nan, b",1.0\n'})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]


def test_a_failed_swap_keeps_the_previous_folder(tmp_path, monkeypatch):
    """Where no atomic exchange exists (renameat2 missing), the folder is swapped in two renames; if the second
    fails, the previous result goes back in place and no temporary folder is left."""
    import os

    import shfes_opt.output.files as files
    target = tmp_path / "res"
    files.write_folder(target, {"a.json": b'{"v": 1}'})
    monkeypatch.setattr(files, "_exchange", lambda a, b: False)
    real, calls = os.replace, []

    def flaky(a, b):
        calls.append((a, b))
        if len(calls) == 2:
            raise OSError("disk full")
        return real(a, b)
    monkeypatch.setattr(files.os, "replace", flaky)
    with pytest.raises(OSError, match="disk full"):
        files.write_folder(target, {"a.json": b'{"v": 2}'})
    assert (target / "a.json").read_text() == '{"v": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
