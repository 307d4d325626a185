"""shfes-report (issue 19, item 4): the page of a committed result folder, checked against the folder's own files
read here independently (tomllib, json, the PNG bytes), on copies in tmp_path."""

from __future__ import annotations

import base64
import json
import shutil
import sys
from html import unescape
from html.parser import HTMLParser
from pathlib import Path

import pytest

from shfes_opt.cli import report as cli

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class Page(HTMLParser):
    """The page's tags checked to balance; its images' sources and its text collected."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.imgs: list[str] = []
        self.tags: set[str] = set()
        self.text: list[str] = []
        self.decl = ""

    def handle_decl(self, decl: str) -> None:
        self.decl = decl

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        a = dict(attrs)
        for key in ("href", "src"):
            if key in a and not (a[key] or "").startswith("data:"):
                self.errors.append(f"external {key} {a[key]!r}")
        if tag == "img":
            self.imgs.append(a.get("src") or "")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def parse(path: Path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    assert p.decl.lower() == "doctype html"
    assert not p.errors, p.errors[:5]
    assert not p.stack, f"unclosed: {p.stack}"
    assert "script" not in p.tags and "link" not in p.tags and "iframe" not in p.tags
    return p


def copy_result(tmp_path: Path, name: str, with_script: bool = False) -> Path:
    dest = tmp_path / "results" / name
    shutil.copytree(RESULTS / name, dest)
    if with_script:
        shutil.copy(RESULTS / "regenerate.sh", tmp_path / "results" / "regenerate.sh")
    return dest


def report(folder: Path, *extra: str) -> Path:
    assert cli.main([str(folder), *extra]) == 0
    return folder / "report.html" if not extra else Path(extra[-1])


def check_figures(page: Page, folder: Path, skip: tuple[str, ...] = ()) -> None:
    """One <img> with a data:image/png;base64 source per PNG of the folder, decoding to the PNG's bytes."""
    pngs = sorted(p for p in folder.rglob("*.png") if p.name not in skip)
    assert pngs
    decoded = []
    for src in page.imgs:
        assert src.startswith("data:image/png;base64,"), src[:40]
        decoded.append(base64.b64decode(src.split(",", 1)[1], validate=True))
    assert len(decoded) == len(pngs)
    assert sorted(decoded) == sorted(p.read_bytes() for p in pngs)


def check_model_assumptions(text: str, folder: Path) -> None:
    """Every "assumed:" entry of the folder's model.resolved.json: its key and its reason on the page."""
    model = json.loads((folder / "model.resolved.json").read_text())
    assumed = [p for p in model["provenance"] if p["source"].startswith("assumed:")]
    assert assumed
    for p in assumed:
        assert p["key"] in text, p["key"]
        assert p["source"].split(":", 1)[1].strip() in text, p["key"]


def page_text(page: Page) -> str:
    return unescape("".join(page.text))


def tuned_entries(toml: dict, where: str = "") -> list[tuple[str, float]]:
    out = []
    if isinstance(toml, dict):
        if "value" in toml and str(toml.get("source", "")).startswith("tuned:"):
            return [(where, toml["value"])]
        for k, v in toml.items():
            out += tuned_entries(v, f"{where}.{k}" if where else k)
    elif isinstance(toml, list):
        for i, v in enumerate(toml):
            out += tuned_entries(v, f"{where}[{i}]")
    return out


def test_tune_folder(tmp_path):
    folder = copy_result(tmp_path, "tune-5000")
    out = report(folder)
    page = parse(out)
    text = page_text(page)
    check_figures(page, folder, skip=("report.html",))
    check_model_assumptions(text, folder)
    ctl = tomllib.loads((folder / "controller.toml").read_text())
    tuned = tuned_entries(ctl)
    assert len(tuned) >= 10
    raw = (folder / "controller.toml").read_text()
    for key, value in tuned:
        assert f"value = {value!r}," in raw, key      # the file writes the number as repr gives it
        assert repr(value) in text, key              # the number as controller.toml writes it
    for k, v in ctl["claims"].items():               # the claims table
        assert k in text and (", ".join(v) if isinstance(v, list) else repr(v) if not isinstance(v, str) else v) \
            in text
    rep = json.loads((folder / "report.json").read_text())
    assert rep["verification"]["floors"] in text
    assert repr(rep["objective"]) in text and repr(rep["min_damping_ratio"]) in text
    for k in ("model_sha256", "spec_sha256", "start_controller_sha256"):
        assert rep[k] in text
    assert "tune" in text and "shfes-tune" in text


def test_monte_carlo_folder_and_recorded_command(tmp_path):
    folder = copy_result(tmp_path, "mc-tune-5000-robust", with_script=True)
    out = tmp_path / "pages" / "mc.html"
    report(folder, "--out", str(out))
    assert not (folder / "report.html").exists()
    page = parse(out)
    text = page_text(page)
    check_figures(page, folder)
    rep = json.loads((folder / "report.json").read_text())
    for key in ("draws", "failed", "checked", "refused", "failure_probability_upper_95", "file_sha256",
                "uncertainty_sha256"):
        assert f"{key}" in text and (repr(rep[key]) if not isinstance(rep[key], str) else rep[key]) in text, key
    assert rep["bound"] in text
    for w in rep["worst"].values():
        assert repr(w["value"]) in text
    # the uncertainty file's assumed ranges, each with its reason
    unc = tomllib.loads((folder / "uncertainty.toml").read_text())
    reasons = [e["source"].split(":", 1)[1].strip() for t in unc["parameters"].values() for e in t.values()
               if isinstance(e, dict) and str(e.get("source", "")).startswith("assumed:")]
    assert reasons and all(r in text for r in reasons)
    # the command line of results/regenerate.sh that wrote the folder
    assert "--out results/mc-tune-5000-robust" in text and "--draws 1000 --seed 0" in text
    assert "no copy of the model" in text


def test_schedule_folder(tmp_path):
    folder = copy_result(tmp_path, "schedule-2500-5000")
    page = parse(report(folder))
    text = page_text(page)
    check_figures(page, folder, skip=("report.html",))
    check_model_assumptions(text, folder)
    sch = json.loads((folder / "schedule.json").read_text())
    for row in sch["theta"]:
        for v in row:
            assert repr(v) in text
    for k, v in sch["claims"].items():
        assert k in text
    rep = json.loads((folder / "report.json").read_text())
    for v in rep["verification"]["worst"].values():
        assert repr(v) in text
    for d in rep["designs"].values():
        assert d["status"] in text and repr(d["worst_sensitivity_peak"]) in text
    # the spec's copy names files outside the folder: load_spec refuses it, the page says so and still lists
    # the spec's assumed entries as written
    spec = tomllib.loads((folder / "spec.toml").read_text())
    assumed = [e["source"].split(":", 1)[1].strip() for t in spec.values() if isinstance(t, dict)
               for e in t.values() if isinstance(e, dict) and str(e.get("source", "")).startswith("assumed:")]
    assert assumed and all(a in text for a in assumed)
    assert "load_spec refuses this copy" in text


@pytest.mark.parametrize("name", ["sweep-baseline-mimo", "sim-liftup", "sim-ramp-schedule"])
def test_sweep_and_simulation_folders(tmp_path, name):
    folder = copy_result(tmp_path, name, with_script=True)
    page = parse(report(folder))
    text = page_text(page)
    check_figures(page, folder, skip=("report.html",))
    check_model_assumptions(text, folder)
    if name.startswith("sim-"):
        s = json.loads((folder / "summary.json").read_text())
        for k in ("stable", "levitated"):
            assert json.dumps(s[k]) in text
        for axis, ch in s["channels"].items():
            assert repr(ch["voltage_peak_v"]) in text
        for k, v in s["files"].items():
            if k.endswith("sha256") and v:
                assert v in text
        assert f"--out results/{name}" in text            # its line of regenerate.sh, with $S's definition
        assert 'S="shfes-simulate --quiet"' in text
    else:
        c = json.loads((folder / "campbell.json").read_text())
        for row in c["summary"]:
            assert repr(row["min_damping"]) in text
        s = json.loads((folder / "summary.json").read_text())
        assert repr(s["worst_min_damping_ratio"]) in text


def test_every_committed_kind_is_recognised(tmp_path):
    """The page of each committed folder names the kind its files say (written beside, nothing in results/)."""
    expect = {"tune": "tune", "sched": "schedule", "sweep": "sweep", "sim-": "simulation", "mc-": "monte-carlo",
              "study": "study"}
    from shfes_opt.report.folder import read_folder
    for folder in sorted(p for p in RESULTS.iterdir() if p.is_dir()):
        kind = next(v for k, v in expect.items() if folder.name.startswith(k))
        assert read_folder(folder).kind.name == kind, folder.name


def _one_line_exit_2(capsys, argv) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


def test_not_a_result_folder(tmp_path, capsys):
    bad = tmp_path / "notes"
    bad.mkdir()
    (bad / "readme.txt").write_text("hello")
    err = _one_line_exit_2(capsys, [str(bad)])
    assert str(bad) in err and "not a result folder" in err
    assert sorted(p.name for p in bad.iterdir()) == ["readme.txt"]
    err = _one_line_exit_2(capsys, [str(tmp_path / "missing")])
    assert "missing" in err
    assert not (tmp_path / "missing").exists()
    err = _one_line_exit_2(capsys, [str(bad / "readme.txt")])
    assert "readme.txt" in err
    # a result folder whose JSON is broken: one line naming the file
    folder = copy_result(tmp_path, "mc-tune-5000-robust")
    (folder / "report.json").write_text("{ not json")
    err = _one_line_exit_2(capsys, [str(folder)])
    assert "report.json" in err and not (folder / "report.html").exists()
    # an unusable --out
    err = _one_line_exit_2(capsys, [str(folder), "--out", str(tmp_path)])
    assert "--out" in err


def test_writing_is_atomic(tmp_path, monkeypatch, capsys):
    folder = copy_result(tmp_path, "mc-tune-5000-robust")
    out = folder / "report.html"
    before = sorted(p.name for p in folder.iterdir())

    def boom(result):
        raise RuntimeError("render failed")
    from shfes_opt.report import html
    monkeypatch.setattr(html, "render", boom)
    assert cli.main([str(folder)]) == 3
    assert "render failed" in capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == before
    monkeypatch.undo()

    # the write itself fails after the temporary file is written: no page, no temporary file
    import shfes_opt.output.files as files

    def no_replace(a, b):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(files.os, "replace", no_replace)
    assert cli.main([str(folder)]) == 2
    assert "No space left" in capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == before
    monkeypatch.undo()

    # an earlier page is kept whole when a new one fails, and left out of the new page's own file list
    assert cli.main([str(folder)]) == 0
    first = out.read_bytes()
    monkeypatch.setattr(html, "render", boom)
    assert cli.main([str(folder)]) == 3
    assert out.read_bytes() == first
    monkeypatch.undo()
    assert cli.main([str(folder)]) == 0
    assert out.read_bytes() == first
