"""Reading a result folder for ``shfes-report``: which kind of result it is, and its files as they are.

The kind is decided from the files the folder holds (the names each command writes, :data:`KINDS`, first match
wins); a folder that matches none is no result folder (:class:`InputError`, one line). The JSON files the kind
needs are read whole (a file that is not JSON is bad input, naming it); the parameter files (controller, spec,
scenario, uncertainty, schedule) are read with the project's own readers, and a reader that refuses a copy (e.g.
one whose names point outside the folder) leaves a note instead of stopping the report.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.params import FILE_KEY, InputError, Provenance, one_line, read_input_file, read_toml
from shfes_opt.inputs.uncertainty import load_uncertainty
from shfes_opt.sim.scenario import load_scenario
from shfes_opt.tuning.schedule import load_schedule
from shfes_opt.tuning.spec import load_spec

#: Largest JSON file read [bytes] (the largest committed one, a robust tune's report.json, is about 85 kB).
MAX_JSON_BYTES = 16 << 20
#: Largest PNG embedded [bytes].
MAX_PNG_BYTES = 32 << 20


@dataclass(frozen=True)
class Kind:
    """One kind of result folder: its name, what writes it and the files that identify it."""

    name: str
    title: str
    tool: str
    markers: tuple[str, ...]
    #: (file, key, value): a JSON file's key that must hold this value (None: no such check)
    stamp: tuple[str, str, str] | None = None


#: The kinds, in the order they are tried (a simulation of a schedule also holds schedule.json, so simulations come
#: before schedules; a Monte Carlo and a worst-case search both hold report.json and uncertainty.toml).
KINDS = (
    Kind("simulation", "Simulation", "shfes-simulate", ("summary.json", "scenario.toml")),
    Kind("monte-carlo", "Monte Carlo certificate", "shfes-robust", ("report.json", "draws.csv")),
    Kind("worst-case", "Worst-case search", "shfes-worst", ("report.json", "worst.csv")),
    Kind("largest-box", "Largest box", "shfes-worst --largest-box", ("largest-box.json",)),
    Kind("schedule", "Gain schedule", "shfes-schedule", ("schedule.json", "report.json", "gains.csv"),
         ("schedule.json", "kind", "shfes-opt gain schedule")),
    Kind("tune", "Tuning result", "shfes-tune", ("controller.toml", "report.json", "spec.toml")),
    Kind("sweep", "Speed sweep", "shfes-analyze --sweep", ("campbell.json", "summary.json"),
         ("campbell.json", "kind", "shfes-opt campbell sweep")),
    Kind("analysis", "Analysis at one speed", "shfes-analyze", ("analysis.json",)),
    Kind("check", "Check of claims", "shfes-check", ("check.json",)),
    Kind("open-loop", "Open-loop analysis", "shfes-analyze --open-loop", ("open_loop.json",)),
    Kind("study", "Study", "a study script (examples/; the folder does not name it)", ("study.json",)),
)


@dataclass
class FileEntry:
    """A file of the folder: its name (relative, POSIX), size and SHA-256 (computed by the report)."""

    name: str
    size: int
    sha256: str


@dataclass
class ReadNote:
    """A parameter file read with a project reader: its provenance entries, or why the reader refused it."""

    file: str
    reader: str
    provenance: tuple[Provenance, ...] = ()
    error: str | None = None
    obj: Any = None


@dataclass
class ResultFolder:
    """A result folder as read: its kind, files, JSON documents, figures and parameter files."""

    path: Path
    kind: Kind
    robust: bool
    files: list[FileEntry]
    json: dict[str, Any]
    pngs: dict[str, bytes]
    params: dict[str, ReadNote] = field(default_factory=dict)
    model: dict | None = None
    model_from: str | None = None
    commands: list[str] = field(default_factory=list)
    command_source: str | None = None


def detect_kind(folder: Path, names: set[str]) -> Kind:
    """The kind of the result folder holding ``names`` (InputError when none matches)."""
    for kind in KINDS:
        if all(m in names for m in kind.markers):
            if kind.stamp is not None:
                file, key, value = kind.stamp
                data = read_json(folder / file)
                if not isinstance(data, dict) or data.get(key) != value:
                    got = data.get(key) if isinstance(data, dict) else data
                    raise InputError(folder / file, key, got, f"must be {value!r} in a {kind.title.lower()} folder")
            return kind
    wanted = "; ".join(" + ".join(k.markers) for k in KINDS)
    raise InputError(folder, FILE_KEY, str(folder), f"is not a result folder (it holds none of: {wanted})")


def read_json(path: Path) -> Any:
    """A JSON file of the folder (InputError naming it when it is not JSON)."""
    blob = read_input_file(path, MAX_JSON_BYTES)
    try:
        return json.loads(blob.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, FILE_KEY, str(path), f"is not valid JSON: {one_line(str(exc), 200)}") from None
    except RecursionError:
        raise InputError(path, FILE_KEY, str(path), "is not valid JSON: nested too deeply") from None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def list_files(folder: Path, skip: set[Path]) -> list[FileEntry]:
    """Every regular file below ``folder`` (hidden files and ``skip`` left out), sorted by name."""
    out = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts) or p.resolve() in skip or not p.is_file():
            continue
        out.append(FileEntry(rel.as_posix(), p.stat().st_size, _sha256(p)))
    return out


def _read_param(folder: Path, name: str, reader: str, load: Callable[[Path], Any]) -> ReadNote:
    p = folder / name
    try:
        obj = load(p)
    except InputError as exc:
        return ReadNote(name, reader, _entries_as_written(p), one_line(str(exc), 400))
    prov = getattr(obj, "provenance", None)
    if prov is None and hasattr(obj, "structure"):          # a gain schedule: its structure's entries
        prov = obj.structure.provenance
    return ReadNote(name, reader, tuple(prov or ()), None, obj)


def _entries_as_written(path: Path) -> tuple[Provenance, ...]:
    """When a reader refuses a copy, the file's ``{ value, source }`` entries as written (read_toml parses it),
    so that its assumed values are still listed; the page says which reader refused the file and why."""
    try:
        data, _ = read_toml(path)
    except InputError:
        return ()
    out: list[Provenance] = []

    def walk(obj: Any, where: str) -> None:
        if isinstance(obj, dict):
            if "value" in obj and isinstance(obj.get("source"), str):
                src = obj["source"]
                out.append(Provenance(where, obj["value"], src.split(":", 1)[0].strip(), src))
                return
            for k, v in obj.items():
                walk(v, f"{where}.{k}" if where else str(k))
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                walk(v, f"{where}[{i}]")
    walk(data, "")
    return tuple(out)


def read_params(folder: Path, names: set[str]) -> dict[str, ReadNote]:
    """The folder's parameter files, each read with its project reader."""
    out: dict[str, ReadNote] = {}
    for name in ("controller.toml", "controller.source.toml", "start-controller.toml", "structure.toml",
                 "start.toml"):
        if name in names:
            out[name] = _read_param(folder, name, "load_controller", load_controller)
    if "spec.toml" in names:
        start = next((folder / n for n in ("start-controller.toml", "structure.toml", "start.toml") if n in names),
                     None)
        out["spec.toml"] = _read_param(folder, "spec.toml", "load_spec", lambda p: load_spec(p, start=start))
    if "scenario.toml" in names:
        out["scenario.toml"] = _read_param(folder, "scenario.toml", "load_scenario", load_scenario)
    if "uncertainty.toml" in names:
        out["uncertainty.toml"] = _read_param(folder, "uncertainty.toml", "load_uncertainty", load_uncertainty)
    if "schedule.json" in names:
        out["schedule.json"] = _read_param(folder, "schedule.json", "load_schedule", load_schedule)
    return out


_ASSIGN = re.compile(r"^([A-Za-z_]\w*)=(.*)$")
_VAR = re.compile(r"\$\{?([A-Za-z_]\w*)\}?")


def recorded_commands(folder: Path) -> tuple[list[str], str | None]:
    """The command lines that wrote ``folder``, where a script records them: the folder's own ``regenerate.sh``
    (whole), else the lines of the parent folder's ``regenerate.sh`` whose ``--out`` names this folder (with the
    shell variables they use). Returns (lines, the script's path) or ([], None)."""
    own = folder / "regenerate.sh"
    if own.is_file():
        return [own.read_text(errors="replace")], own.name
    script = folder.parent / "regenerate.sh"
    if not script.is_file():
        return [], None
    text = script.read_text(errors="replace").replace("\\\n", " ")
    assigns: dict[str, str] = {}
    hits: list[str] = []
    for raw in text.splitlines():
        line = " ".join(raw.split())
        if not line or line.startswith("#"):
            continue
        m = _ASSIGN.match(line)
        if m:
            assigns[m.group(1)] = line
            continue
        try:
            words = shlex.split(line, comments=True)
        except ValueError:
            continue
        outs = [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--out"]
        if any(Path(o).name == folder.name and (len(Path(o).parts) < 2 or Path(o).parent.name == folder.parent.name)
               for o in outs):
            used = [assigns[v] for v in _VAR.findall(line) if v in assigns]
            hits += [u for u in used if u not in hits] + [line]
    return hits, (f"../{script.name}" if hits else f"../{script.name} (no line names this folder with --out)")


def _resolved_model(folder: Path, names: set[str], docs: dict[str, Any]) -> tuple[dict | None, str | None]:
    if "model.resolved.json" in names:
        data = read_json(folder / "model.resolved.json")
        if isinstance(data, dict):
            return data, "model.resolved.json"
    for name, doc in docs.items():
        if isinstance(doc, dict) and isinstance(doc.get("model_resolved"), dict):
            return doc["model_resolved"], f"{name} (model_resolved)"
    return None, None


def read_folder(path: str | Path, skip: tuple[Path, ...] = ()) -> ResultFolder:
    """Read the result folder ``path`` (InputError, one line, when it is none); ``skip``: files left out (the
    report being written, when it lies in the folder)."""
    folder = Path(path)
    if not folder.is_dir():
        raise InputError(folder, FILE_KEY, str(folder), "is not a folder (give a result folder)")
    files = list_files(folder, {p.resolve() for p in skip})
    names = {f.name for f in files}
    kind = detect_kind(folder, names)
    docs = {f.name: read_json(folder / f.name) for f in files if f.name.endswith(".json") and "/" not in f.name}
    pngs = {}
    for f in files:
        if f.name.lower().endswith(".png"):
            blob = read_input_file(folder / f.name, MAX_PNG_BYTES)
            if not blob.startswith(b"\x89PNG\r\n\x1a\n"):
                raise InputError(folder / f.name, FILE_KEY, f.name, "is not a PNG file")
            pngs[f.name] = blob
    model, model_from = _resolved_model(folder, names, docs)
    commands, source = recorded_commands(folder)
    return ResultFolder(path=folder, kind=kind, robust="robust.json" in names, files=files, json=docs, pngs=pngs,
                        params=read_params(folder, names), model=model, model_from=model_from, commands=commands,
                        command_source=source)
