"""The page of ``shfes-report``: one self-contained HTML5 document for a result folder (:func:`render`).

Plain HTML with inline CSS: no JavaScript, no external resource; every PNG of the folder is embedded as a base64
``data:`` URI. Every value shown is copied from the folder's files (numbers as Python's ``repr`` of the value
read, which gives back the file's number exactly); the few things the page works out itself (each file's SHA-256,
which recorded SHA-256 matches a file of the folder, counts of list entries) are marked as computed.
"""

from __future__ import annotations

import base64
import json
from html import escape
from typing import Any, Iterable

from shfes_opt.report.folder import ResultFolder

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:72em;padding:0 1em;
color:#1a1a1a;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #345;padding-bottom:.2em}
h2{font-size:1.3em;margin-top:2em;border-bottom:1px solid #bbb}
h3{font-size:1.05em;margin-top:1.4em}
table{border-collapse:collapse;margin:.5em 0 1em 0;font-size:.86em}
th,td{border:1px solid #ccc;padding:.2em .5em;text-align:left;vertical-align:top}
th{background:#eef2f6}
td.num{font-family:ui-monospace,Consolas,monospace;text-align:right;white-space:nowrap}
code,pre{font-family:ui-monospace,Consolas,monospace;font-size:.86em}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;white-space:pre-wrap}
figure{margin:1em 0;border:1px solid #ddd;padding:.5em}
figure img{max-width:100%;height:auto}
figcaption{font-size:.9em;color:#444}
.pass{color:#06602a;font-weight:bold}
.fail{color:#a00;font-weight:bold}
.note{color:#555;font-size:.9em}
.computed{background:#fff8e0}
details{margin:.4em 0}
summary{cursor:pointer}
"""

#: Captions of the figures the commands write (a figure of another name is shown under its file name).
FIGURES = {
    "campbell.png": "Campbell diagram: the closed loop's eigenfrequencies against speed",
    "damping.png": "Damping map: the closed-loop poles' damping ratio against speed",
    "poles.png": "Closed-loop poles",
    "sensitivity.png": "Sensitivity |S| per axis with the ISO 14839-3 zone limits (margins)",
    "amplifiers.png": "Amplifier voltage and current against their limits",
    "gains.png": "Schedule gains against speed",
    "robust.png": "Monte Carlo draws against the floors",
    "trajectory.png": "Simulation: the rotor's trajectory",
    "attitudes.png": "Simulation: the rotor's attitudes",
    "stator.png": "Simulation: the stator (housing) motion",
    "target.png": "Simulation: the target and the position",
    "study.png": "Study",
    "check.png": "Check against the floors",
    "worst.png": "Worst plants found",
}


# ---- values and tables --------------------------------------------------------------------------------------------
def fmt(v: Any) -> str:
    """A value as text: numbers exactly as read (``repr``), booleans and null as in JSON, lists of scalars joined,
    anything else as compact JSON."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)) and all(_scalar(x) for x in v):
        return ", ".join(fmt(x) for x in v) if v else "(none)"
    return json.dumps(v, default=str)


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def _cell(v: Any, tag: str = "td") -> str:
    cls = ""
    if isinstance(v, bool):
        cls = ' class="pass"' if v else ' class="fail"'
    elif isinstance(v, (int, float)):
        cls = ' class="num"'
    return f"<{tag}{cls}>{escape(fmt(v))}</{tag}>"


def kv_table(rows: Iterable[tuple[str, Any]], head: tuple[str, str] = ("key", "value")) -> str:
    rows = list(rows)
    if not rows:
        return ""
    body = "".join(f"<tr><th>{escape(str(k))}</th>{_cell(v)}</tr>" for k, v in rows)
    return f"<table><tr><th>{escape(head[0])}</th><th>{escape(head[1])}</th></tr>{body}</table>\n"


def records_table(records: list[dict], first: str | None = None, columns: list[str] | None = None) -> str:
    """A list of dicts as a table, one row each (columns: ``columns`` or every key in order of appearance)."""
    recs = [r for r in records if isinstance(r, dict)]
    if not recs:
        return ""
    cols = columns or list(dict.fromkeys(k for r in recs for k in r))
    if first is not None:
        cols = [first] + [c for c in cols if c != first]
    head = "".join(f"<th>{escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(_cell(r.get(c, "")) for c in cols) + "</tr>" for r in recs)
    return f"<table><tr>{head}</tr>{body}</table>\n"


def matrix_table(rows: dict[str, dict], corner: str = "") -> str:
    """A dict of dicts as a table: a row per outer key, a column per inner key."""
    recs = [dict({corner or " ": k}, **v) for k, v in rows.items() if isinstance(v, dict)]
    return records_table(recs, first=corner or " ")


def scalars(d: dict, skip: Iterable[str] = ()) -> list[tuple[str, Any]]:
    """The entries of ``d`` that are scalars or lists of scalars."""
    skip = set(skip)
    return [(k, v) for k, v in d.items() if k not in skip
            and (_scalar(v) or (isinstance(v, list) and all(_scalar(x) for x in v)))]


def generic(obj: Any, depth: int = 0, limit: int = 4) -> str:
    """Every value of a JSON document as tables: scalars as key/value rows, a dict of flat dicts as a matrix, a
    list of dicts as records, deeper structures under their own headings."""
    if not isinstance(obj, dict):
        if isinstance(obj, list) and obj and all(isinstance(x, dict) for x in obj):
            return records_table(obj)
        return f"<pre>{escape(json.dumps(obj, indent=1))}</pre>\n"
    parts = [kv_table(scalars(obj))]
    for k, v in obj.items():
        if _scalar(v) or (isinstance(v, list) and all(_scalar(x) for x in v)):
            continue
        title = f"<p><b>{escape(k)}</b></p>\n"
        if isinstance(v, dict) and v and all(isinstance(x, dict) and all(_flat(y) for y in x.values())
                                             for x in v.values()):
            parts.append(title + matrix_table(v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            parts.append(title + records_table(v))
        elif depth < limit and isinstance(v, dict):
            parts.append(title + f"<div style=\"margin-left:1.2em\">{generic(v, depth + 1, limit)}</div>\n")
        else:
            parts.append(title + f"<pre>{escape(json.dumps(v, indent=1))}</pre>\n")
    return "".join(parts)


def _flat(v: Any) -> bool:
    return _scalar(v) or (isinstance(v, list) and len(v) <= 8 and all(_scalar(x) for x in v))


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _verdict(v: Any) -> str:
    if v is True:
        return '<span class="pass">passed</span>'
    if v is False:
        return '<span class="fail">failed</span>'
    return escape(fmt(v))


# ---- sections -----------------------------------------------------------------------------------------------------
def _header(r: ResultFolder) -> str:
    k = r.kind
    title = f"{k.title}{' (robust)' if r.robust and k.name in ('tune', 'schedule') else ''}"
    out = [f"<h1>{escape(r.path.name or str(r.path))}: {escape(title)}</h1>\n",
           kv_table([("folder", str(r.path)), ("kind", k.name + (" (robust)" if r.robust else "")),
                     ("written by", k.tool),
                     ("kind decided from", "the files " + ", ".join(k.markers)
                      + (" and robust.json" if r.robust else "") + " in the folder")])]
    out.append("<h3>How it was produced</h3>\n")
    if r.commands:
        out.append(f"<p>Recorded in <code>{escape(r.command_source or '')}</code>"
                   f"{' (outside this folder)' if (r.command_source or '').startswith('..') else ''}:</p>\n")
        out.append(f"<pre>{escape(chr(10).join(r.commands))}</pre>\n")
    else:
        where = f" (looked in {r.command_source})" if r.command_source else ""
        out.append(f"<p class=\"note\">The command is not recorded in the folder{escape(where)}.</p>\n")
    return "".join(out)


def _claims_rows(claims: dict) -> list[tuple[str, Any]]:
    return [(k, list(v) if isinstance(v, tuple) else v) for k, v in claims.items()]


def _claims(r: ResultFolder) -> str:
    out = ["<h2>Claims and what checked them</h2>\n"]
    found = checked = False
    for name in ("controller.toml", "schedule.json"):
        note = r.params.get(name)
        if note is None:
            continue
        claims = getattr(note.obj, "claims", None) if note.obj is not None else None
        if claims is None and name == "schedule.json":
            claims = _get(r.json.get("schedule.json"), "claims")
        if claims:
            found = True
            out.append(f"<h3>The [claims] of {escape(name)}</h3>\n" + kv_table(_claims_rows(claims)))
        elif note.error and name == "controller.toml":
            out.append(f"<p class=\"note\">{escape(name)}: not read ({escape(note.error)})</p>\n")
    ver = _get(r.json.get("report.json"), "verification")
    if isinstance(ver, dict) and r.kind.name in ("tune", "schedule"):
        found = checked = True
        out.append("<h3>Checked by the re-verification (report.json, verification)</h3>\n")
        out.append(f"<p>Verdict: {_verdict(ver.get('passed'))}</p>\n" + kv_table(scalars(ver)))
        plants = ver.get("plants")
        if isinstance(plants, dict) and all(isinstance(v, dict) for v in plants.values()):
            flat = {p: {k: v for k, v in d.items() if _flat(v)} for p, d in plants.items()}
            out.append("<p><b>per plant</b></p>\n" + matrix_table(flat, "plant"))
            worst = {p: d["worst"] for p, d in plants.items() if isinstance(d.get("worst"), dict)}
            if worst:
                out.append("<p><b>worst values per plant (over the band)</b></p>\n"
                           + matrix_table({p: {k: v for k, v in w.items() if _flat(v)} for p, w in worst.items()},
                                          "plant"))
        if isinstance(ver.get("worst"), dict):
            out.append("<p><b>worst values over all plants and speeds</b></p>\n"
                       + kv_table(scalars(ver["worst"]), ("quantity", "worst")))
        if isinstance(ver.get("worst_plant"), dict):
            out.append("<p><b>the plant of each worst value</b></p>\n"
                       + kv_table(scalars(ver["worst_plant"]), ("quantity", "plant")))
        corners = ver.get("corners")
        if isinstance(corners, dict):
            out.append("<p><b>the box's corners</b></p>\n" + kv_table(scalars(corners)))
            if isinstance(corners.get("plants"), dict):
                out.append(matrix_table({p: {k: v for k, v in d.items() if _flat(v)}
                                         for p, d in corners["plants"].items() if isinstance(d, dict)}, "corner"))
    rob = r.json.get("robust.json")
    if isinstance(rob, dict):
        found = True
        out.append("<h3>The robust search (robust.json)</h3>\n" + kv_table(scalars(rob)))
        if isinstance(rob.get("rounds"), list):
            out.append("<p><b>rounds</b></p>\n" + records_table(
                [{k: v for k, v in x.items() if _flat(v)} for x in rob["rounds"] if isinstance(x, dict)]))
    if r.kind.name == "monte-carlo":
        rep = r.json.get("report.json", {})
        found = checked = True
        out.append("<p>A Monte Carlo certificate: the draws of the uncertainty box checked against the floors "
                   f"(report.json). The file checked: <code>{escape(fmt(rep.get('file')))}</code>, SHA-256 "
                   f"<code>{escape(fmt(rep.get('file_sha256')))}</code>; it claims the box: "
                   f"{escape(fmt(rep.get('claimed')))}; verdict: {_verdict(rep.get('passed'))}.</p>\n")
    if not found:
        out.append("<p class=\"note\">The folder holds no claims.</p>\n")
    elif not checked:
        out.append("<p class=\"note\">No check of these claims is recorded in this folder"
                   + (" (a simulation does not check claims: its own verdict is under Key results)"
                      if r.kind.name == "simulation" else "") + ".</p>\n")
    return "".join(out)


def _assumed_table(entries) -> str:
    rows = []
    for p in entries:
        reason = p.source.split(":", 1)[1].strip() if ":" in p.source else p.source
        rows.append(f"<tr><th><code>{escape(p.key)}</code></th>{_cell(p.value)}<td>{escape(reason)}</td></tr>")
    if not rows:
        return "<p class=\"note\">(no assumed entries)</p>\n"
    return "<table><tr><th>key</th><th>value</th><th>reason (the source after \"assumed:\")</th></tr>" \
        + "".join(rows) + "</table>\n"


class _P:
    """A provenance entry of model.resolved.json (a dict), as the readers' Provenance."""

    def __init__(self, d: dict) -> None:
        self.key, self.value = str(d.get("key", "")), d.get("value")
        self.source = str(d.get("source", ""))
        self.kind = str(d.get("kind", self.source.split(":", 1)[0]))


def _model(r: ResultFolder) -> str:
    out = ["<h2>The model and its assumed values</h2>\n"]
    m = r.model
    if m is None:
        named = next((fmt(_get(r.json.get(n), "model")) for n in ("report.json", "summary.json", "check.json")
                      if isinstance(_get(r.json.get(n), "model"), str)), None)
        out.append("<p class=\"note\">The folder holds no copy of the model"
                   + (f"; it names <code>{escape(named)}</code>" if named else "")
                   + ". Its assumed values are not listed here (they are not in this folder); "
                   "<code>python -m shfes_opt.cli.assumptions MODEL</code> lists a model file's.</p>\n")
        return "".join(out)
    out.append(f"<p>From <code>{escape(r.model_from or '')}</code> (the model as the run resolved it).</p>\n")
    out.append(kv_table([(k, m.get(k)) for k in ("name", "description", "path", "sha256") if k in m]))
    if isinstance(m.get("options"), dict):
        out.append("<p><b>options</b></p>\n" + kv_table(scalars(m["options"])))
    prov = [_P(d) for d in m.get("provenance", []) if isinstance(d, dict)]
    counts: dict[str, int] = {}
    for p in prov:
        counts[p.kind] = counts.get(p.kind, 0) + 1
    out.append("<p class=\"computed\">Entries by source kind (counted by shfes-report): "
               + escape(", ".join(f"{k} {n}" for k, n in counts.items())) + "</p>\n")
    assumed = [p for p in prov if p.source.startswith("assumed:")]
    out.append("<h3>Assumed values of the model</h3>\n" + _assumed_table(assumed))
    out.append("<details><summary>every entry of the model with its source</summary>\n"
               + "<table><tr><th>key</th><th>value</th><th>source</th></tr>"
               + "".join(f"<tr><th><code>{escape(p.key)}</code></th>{_cell(p.value)}<td>{escape(p.source)}</td></tr>"
                         for p in prov) + "</table></details>\n")
    return "".join(out)


def _other_assumptions(r: ResultFolder) -> str:
    out = ["<h2>Other assumed values (controller, specification, scenario, uncertainty)</h2>\n"]
    for name, note in r.params.items():
        out.append(f"<h3>{escape(name)}</h3>\n")
        if note.error:
            out.append(f"<p class=\"note\">{escape(note.reader)} refuses this copy: {escape(note.error)}. "
                       "The entries below are the file's <code>{ value, source }</code> entries as written.</p>\n")
        else:
            out.append(f"<p class=\"note\">read with {escape(note.reader)}</p>\n")
        out.append(_assumed_table([p for p in note.provenance if p.source.startswith("assumed:")]))
    return "".join(out)


def _figures(r: ResultFolder) -> str:
    out = ["<h2>Figures</h2>\n"]
    if not r.pngs:
        out.append("<p class=\"note\">The folder holds no figure.</p>\n")
    for name, blob in r.pngs.items():
        base = name.rsplit("/", 1)[-1]
        caption = FIGURES.get(base, base)
        uri = "data:image/png;base64," + base64.b64encode(blob).decode("ascii")
        out.append(f"<figure><img src=\"{uri}\" alt=\"{escape(name)}\">"
                   f"<figcaption>{escape(name)}: {escape(caption)}</figcaption></figure>\n")
    return "".join(out)


def _files(r: ResultFolder) -> str:
    out = ["<h2>Files and SHA-256</h2>\n"]
    by_sha = {f.sha256: f.name for f in r.files}
    rec: list[dict] = []

    def walk(obj: Any, where: str, doc: str) -> None:
        if isinstance(obj, dict):
            for k, v in obj.items():
                w = f"{where}.{k}" if where else k
                if k.endswith("sha256") and isinstance(v, str):
                    rec.append({"file": doc, "key": w, "sha256": v,
                                "a file of this folder with it (computed)": by_sha.get(v, "")})
                else:
                    walk(v, w, doc)
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                walk(v, f"{where}[{i}]", doc)
    for name, doc in r.json.items():
        walk(doc, "", name)
    out.append("<h3>SHA-256 recorded in the folder's files</h3>\n")
    out.append(records_table(rec) or "<p class=\"note\">(none recorded)</p>\n")
    out.append("<h3>The folder's files</h3>\n<p class=\"computed\">Sizes and SHA-256 computed by shfes-report when "
               "the page was written.</p>\n")
    out.append(records_table([{"file": f.name, "bytes": f.size, "sha256": f.sha256} for f in r.files]))
    return "".join(out)


def _raw_json(r: ResultFolder) -> str:
    out = ["<h2>Every recorded value</h2>\n"]
    for name, doc in r.json.items():
        out.append(f"<details><summary>{escape(name)}</summary>\n{generic(doc)}</details>\n")
    return "".join(out)


# ---- the kinds' key tables ----------------------------------------------------------------------------------------
def _key_tune(r: ResultFolder) -> str:
    rep = r.json.get("report.json", {})
    out = ["<h3>The run (report.json)</h3>\n", kv_table(scalars(rep))]
    if isinstance(rep.get("variables"), dict):
        out.append("<h3>Tuned parameters (report.json, variables)</h3>\n"
                   + kv_table(scalars(rep["variables"]), ("parameter", "value")))
    note = r.params.get("controller.toml")
    if note is not None and note.provenance:
        tuned = [p for p in note.provenance if p.kind == "tuned"]
        out.append("<h3>Tuned entries of controller.toml</h3>\n<table><tr><th>key</th><th>value</th>"
                   "<th>source</th></tr>" + "".join(f"<tr><th><code>{escape(p.key)}</code></th>{_cell(p.value)}"
                                                   f"<td>{escape(p.source)}</td></tr>" for p in tuned) + "</table>\n")
    if isinstance(rep.get("plants"), dict):
        out.append("<h3>Design plants</h3>\n" + matrix_table(rep["plants"], "plant"))
    for key, what in (("sensitivity_peak", "Sensitivity peaks per axis (margins)"),):
        if isinstance(rep.get(key), dict):
            out.append(f"<h3>{what} ({key})</h3>\n" + matrix_table(rep[key], "axis"))
    amp = {k: rep[k] for k in ("amplifier_voltage_amplitude_v", "amplifier_current_amplitude_a")
           if isinstance(rep.get(k), dict)}
    if amp:
        out.append("<h3>Amplifier amplitudes per axis</h3>\n" + matrix_table(amp, "quantity"))
    before, after = rep.get("design_point_before"), rep.get("design_point_after")
    if isinstance(before, dict) and isinstance(after, dict):
        rows = [{"quantity": k, "before": v, "after": after.get(k)} for k, v in scalars(before)]
        out.append("<h3>The design point before and after tuning</h3>\n" + records_table(rows))
    if isinstance(rep.get("constraints"), list):
        out.append("<details><summary>the optimiser's constraints at the end "
                   f"({escape(fmt(rep.get('constraints_note', '')))})</summary>\n"
                   + records_table(rep["constraints"]) + "</details>\n")
    return "".join(out)


def _key_schedule(r: ResultFolder) -> str:
    rep = r.json.get("report.json", {})
    sch = r.json.get("schedule.json", {})
    out = ["<h3>The run (report.json)</h3>\n", kv_table(scalars(rep))]
    if isinstance(rep.get("designs"), dict):
        out.append("<h3>Design points (report.json, designs)</h3>\n" + matrix_table(rep["designs"], "speed_rpm"))
    return "".join(out) + _schedule_table(sch)


def _schedule_table(sch: dict) -> str:
    out = ["<h3>The schedule (schedule.json)</h3>\n"
           + kv_table(scalars(sch, ("parameters", "log", "design_speeds_rpm")))]
    speeds, theta, params = sch.get("design_speeds_rpm"), sch.get("theta"), sch.get("parameters")
    if isinstance(speeds, list) and isinstance(theta, list) and isinstance(params, list):
        log = sch.get("log") if isinstance(sch.get("log"), list) else [None] * len(params)
        head = "<tr><th>parameter</th><th>log</th>" + "".join(f"<th>{escape(fmt(s))} rpm</th>" for s in speeds)
        body = "".join("<tr><th><code>" + escape(str(p)) + "</code></th>" + _cell(log[j] if j < len(log) else None)
                       + "".join(_cell(row[j]) if j < len(row) else "<td></td>" for row in theta) + "</tr>"
                       for j, p in enumerate(params))
        out.append("<h3>Schedule gains: the tuning vector at each design speed</h3>\n"
                   f"<table>{head}</tr>{body}</table>\n")
    return "".join(out)


def _key_sweep(r: ResultFolder) -> str:
    s = r.json.get("summary.json", {})
    c = r.json.get("campbell.json", {})
    out = ["<h3>The sweep (summary.json)</h3>\n", kv_table(scalars(s))]
    out.append("<h3>The Campbell data (campbell.json)</h3>\n" + kv_table(scalars(c)))
    if isinstance(c.get("metadata"), dict):
        out.append(kv_table(scalars(c["metadata"])))
    if isinstance(c.get("summary"), list):
        out.append("<details open><summary>per speed: least damping and largest real part "
                   "(campbell.json, summary)</summary>\n" + records_table(c["summary"]) + "</details>\n")
    return "".join(out)


def _key_simulation(r: ResultFolder) -> str:
    s = r.json.get("summary.json", {})
    out = ["<h3>The run (summary.json)</h3>\n", kv_table(scalars(s))]
    if isinstance(s.get("channels"), dict):
        out.append("<h3>Channels</h3>\n" + matrix_table(s["channels"], "axis"))
    vib = {k: s[k] for k in ("vibration", "vibration_previous_window", "vibration_run_peak")
           if isinstance(s.get(k), dict)}
    if vib:
        out.append("<h3>Vibration</h3>\n" + matrix_table(vib, "window"))
    if isinstance(s.get("linear"), dict):
        out.append("<h3>Linearised loop</h3>\n" + matrix_table(
            {k: {a: b for a, b in v.items() if _flat(a)} for k, v in s["linear"].items() if isinstance(v, dict)}))
    for key in ("method", "files"):
        if isinstance(s.get(key), dict):
            out.append(f"<h3>{escape(key)}</h3>\n" + kv_table(scalars(s[key])))
    return "".join(out)


def _key_mc(r: ResultFolder) -> str:
    rep = r.json.get("report.json", {})
    counts = [(k, rep[k]) for k in ("draws", "refused", "checked", "failed", "passed", "claimed",
                                    "failure_probability_upper_95", "bound", "seed") if k in rep]
    out = ["<h3>Counts and bound (report.json)</h3>\n", kv_table(counts)]
    out.append("<h3>The run</h3>\n" + kv_table([kv for kv in scalars(rep, ("failing", "failing_files",
                                                                              "refused_draws", "parameters"))
                                               if kv[0] not in dict(counts)]))
    frac, up = rep.get("fraction"), rep.get("floor_failure_upper_95")
    if isinstance(frac, dict):
        rows = [{"floor": k, "fraction of draws passing": v,
                 "failure probability, upper 95 %": up.get(k, "") if isinstance(up, dict) else ""}
                for k, v in frac.items()]
        out.append("<h3>Per floor</h3>\n" + records_table(rows))
    if isinstance(rep.get("worst"), dict):
        out.append("<h3>Worst values over the draws</h3>\n" + matrix_table(rep["worst"], "quantity"))
    for key in ("failing", "failing_files", "refused_draws", "parameters"):
        v = rep.get(key)
        if isinstance(v, list):
            out.append(f"<details><summary>{escape(key)} ({len(v)} entries, counted by shfes-report)</summary>"
                       f"<p>{escape(fmt(v))}</p></details>\n")
    return "".join(out)


def _key_study(r: ResultFolder) -> str:
    s = r.json.get("study.json", {})
    out = ["<h3>The study (study.json)</h3>\n", kv_table(scalars(s))]
    if isinstance(s.get("rows"), list):
        out.append("<h3>Rows</h3>\n" + records_table(
            [{k: v for k, v in x.items() if _flat(v)} for x in s["rows"] if isinstance(x, dict)]))
    return "".join(out)


def _key_generic(r: ResultFolder) -> str:
    out = []
    for name in r.kind.markers:
        if name.endswith(".json") and name in r.json:
            out.append(f"<h3>{escape(name)}</h3>\n" + generic(r.json[name], limit=1))
    return "".join(out)


_KEY = {"tune": _key_tune, "schedule": _key_schedule, "sweep": _key_sweep, "simulation": _key_simulation,
        "monte-carlo": _key_mc, "study": _key_study}


def render(r: ResultFolder) -> str:
    """The page for the result folder ``r`` (:func:`shfes_opt.report.folder.read_folder`)."""
    key = _KEY.get(r.kind.name, _key_generic)(r)
    if r.kind.name == "simulation" and "schedule.json" in r.json:
        key += _schedule_table(r.json["schedule.json"])
    parts = [_header(r), "<h2>Key results</h2>\n", key, _claims(r), _model(r), _other_assumptions(r), _figures(r),
             _files(r), _raw_json(r),
             "<p class=\"note\">Written by shfes-report from the folder's files; values are copied as recorded, "
             "and what the report computed itself is marked.</p>\n"]
    title = escape(f"{r.path.name}: {r.kind.title}")
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{title}</title>\n"
            f"<style>{_CSS}</style>\n</head>\n<body>\n{''.join(parts)}</body>\n</html>\n")
