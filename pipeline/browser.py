"""The run browser: one self-contained static page, RESULTS/index.html, that needs no server (issue 19).

`drumflow report --html` writes it from what the results folder already holds:
  - the run history (runs.jsonl) as a table, sortable by any column and filtered by a text box;
  - for each run, clicked: its record, what changed since the previous run of that name (overrides,
    spec hash, commit, numerics, and the headline numbers old -> new), and its dataset's provenance,
    effective spec and figures, where that dataset is still there;
everything inlined (the figures as data: URIs, a few lines of plain JavaScript), so the file can be
mailed or opened from a laptop's disk. It is written like every other output: to a temporary beside
it, renamed into place, and never over a file that drumflow did not write.
"""
from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from . import figures, store, tracking

PAGE = "index.html"
MARK = '<meta name="generator" content="drumflow run browser">'   # the page's own: it may be replaced
COLUMNS = (("time", "time (UTC)"), ("name", "name"), ("study", "study"), ("exit_status", "exit"),
           ("cells_total", "cells"), ("cells_computed", "computed"), ("wall_time_s", "wall s"),
           ("workers", "workers"), ("git_commit", "commit"), ("caller", "by"), ("overrides", "overrides"),
           ("headline", "headline numbers"))
COMPARED = ("spec_hash", "overrides", "git_commit", "numerics_version", "out_path")


def _cell(key, value) -> str:
    if value is None:
        return ""
    if key == "overrides":
        return "; ".join(value)
    if key == "headline":
        return ", ".join(f"{k} {v:.6g}" if isinstance(v, (int, float)) else f"{k} -" for k, v in value.items())
    if key == "git_commit":
        return str(value)[:12]
    return str(value)


def changes(previous: dict | None, run: dict) -> list[str]:
    """What differs from the previous run of the same name: its inputs, and its headline numbers."""
    if previous is None:
        return ["the first run of this name in the history"]
    out = [f"{k}: {_cell(k, previous.get(k)) or '-'} -> {_cell(k, run.get(k)) or '-'}"
           for k in COMPARED if previous.get(k) != run.get(k)]
    old, new = previous.get("headline") or {}, run.get("headline") or {}
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            out.append(f"{k}: {_number(old.get(k))} -> {_number(new.get(k))}")
    return out or ["nothing: the same inputs and the same headline numbers"]


def _number(v) -> str:
    return f"{v:.10g}" if isinstance(v, (int, float)) else "-"


def _datasets(results: Path) -> dict:
    """name -> {provenance, spec, figures} for each readable drumflow dataset in results/."""
    found = {}
    for name, (path, study) in figures._datasets(results).items():
        attrs = store.global_attrs(path)
        found[name] = {"path": str(path), "study": study, "spec": str(attrs.get("spec_effective") or attrs.get("spec_text", "")),
                       "provenance": {k: str(attrs[k]) for k in ("spec_hash", "numerics_version", "git_commit",
                                                                  "created", "drumflow_version", "wall_time_s")
                                      if k in attrs},
                       "figures": []}
    for fig, dname, outdir in figures.targets(results):
        for png in sorted(outdir.glob(f"{fig}*.png")):
            if dname in found and figures.png_stamp(png) is not None:
                found[dname]["figures"].append({"name": png.name, "src": "data:image/png;base64,"
                                                + base64.b64encode(png.read_bytes()).decode()})
    return found


def page(results) -> str:
    """The page's text."""
    results = Path(results)
    runs = tracking.history(results)
    previous, rows = {}, []
    for i, run in enumerate(runs):
        rows.append({"id": i, **{k: run.get(k) for k, _ in COLUMNS}, "record": run,
                     "changes": changes(previous.get(run["name"]), run),
                     "dataset": Path(run["out_path"]).stem if run.get("out_path") else run["name"]})
        previous[run["name"]] = run
    data = {"runs": rows, "datasets": _datasets(results)}
    head = "".join(f'<th data-key="{k}">{html.escape(label)}</th>' for k, label in COLUMNS)
    body = "".join(
        f'<tr data-id="{r["id"]}">' + "".join(
            f'<td data-key="{k}" data-sort="{html.escape(json.dumps(r[k]) if isinstance(r[k], (int, float)) else _cell(k, r[k]))}">'
            f'{html.escape(_cell(k, r[k]))}</td>' for k, _ in COLUMNS) + "</tr>"
        for r in rows)
    payload = json.dumps(data).replace("</", "<\\/")   # no "</script>" inside the script
    return TEMPLATE.format(mark=MARK, results=html.escape(str(results)), n=len(rows), head=head, body=body,
                           payload=payload)


def write(results) -> Path:
    """RESULTS/index.html, atomically; a file there that drumflow did not write is refused (store.ForeignFile)."""
    out = Path(results) / PAGE
    if out.is_symlink() or (out.exists() and MARK not in out.read_text(errors="replace")):
        raise store.ForeignFile(out)
    text = page(results)
    store.replace_atomically(out, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return out


TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">{mark}
<title>drumflow runs: {results}</title>
<style>
body {{ font: 14px/1.4 system-ui, sans-serif; margin: 1.2em; color: #222; }}
h1 {{ font-size: 1.3em; }} h2 {{ font-size: 1.1em; margin-top: 1.2em; }}
table {{ border-collapse: collapse; font-size: 12px; }}
th, td {{ border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }}
th {{ background: #eee; cursor: pointer; user-select: none; }}
th.asc::after {{ content: " \\25B2"; }} th.desc::after {{ content: " \\25BC"; }}
tr:hover td {{ background: #f4f8ff; cursor: pointer; }} tr.chosen td {{ background: #dde8ff; }}
pre {{ background: #f6f6f6; padding: 8px; overflow-x: auto; font-size: 12px; }}
#filter {{ width: 24em; padding: 3px; margin-bottom: 8px; }}
img {{ max-width: 100%; border: 1px solid #ddd; margin: 4px 0; }}
.muted {{ color: #777; }}
</style></head>
<body>
<h1>drumflow runs in {results}</h1>
<p class="muted">{n} runs from runs.jsonl. Click a column to sort, a run to see it. Written by
<code>drumflow report --html</code>; no server needed.</p>
<input id="filter" type="search" placeholder="filter: any text in a row">
<table id="runs"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>
<div id="detail"><p class="muted">No run chosen.</p></div>
<script id="data" type="application/json">{payload}</script>
<script>
"use strict";
const DATA = JSON.parse(document.getElementById("data").textContent);
const tbody = document.querySelector("#runs tbody");
function text(s) {{ const d = document.createElement("div"); d.textContent = s; return d.innerHTML; }}
function sortBy(th) {{
  const key = th.dataset.key, asc = !th.classList.contains("asc");
  document.querySelectorAll("#runs th").forEach(h => h.classList.remove("asc", "desc"));
  th.classList.add(asc ? "asc" : "desc");
  const rows = Array.from(tbody.rows);
  const value = r => r.querySelector(`td[data-key="${{key}}"]`).dataset.sort;
  rows.sort((a, b) => {{
    const x = value(a), y = value(b), nx = Number(x), ny = Number(y);
    const c = (x !== "" && y !== "" && !isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
    return asc ? c : -c;
  }});
  rows.forEach(r => tbody.appendChild(r));
}}
document.querySelectorAll("#runs th").forEach(th => th.addEventListener("click", () => sortBy(th)));
document.getElementById("filter").addEventListener("input", e => {{
  const q = e.target.value.toLowerCase();
  Array.from(tbody.rows).forEach(r => {{ r.style.display = r.textContent.toLowerCase().includes(q) ? "" : "none"; }});
}});
function show(id) {{
  const run = DATA.runs[id], ds = DATA.datasets[run.dataset];
  Array.from(tbody.rows).forEach(r => r.classList.toggle("chosen", Number(r.dataset.id) === id));
  let h = `<h2>Run ${{id}}: ${{text(run.name)}} at ${{text(run.time)}}</h2>`;
  h += `<h3>What changed since the previous run of ${{text(run.name)}}</h3><ul>`;
  run.changes.forEach(c => {{ h += `<li>${{text(c)}}</li>`; }});
  h += `</ul><h3>The record</h3><pre>${{text(JSON.stringify(run.record, null, 1))}}</pre>`;
  if (ds) {{
    h += `<h3>Its dataset now: ${{text(ds.path)}}</h3><pre id="provenance">${{text(JSON.stringify(ds.provenance, null, 1))}}</pre>`;
    h += `<h3>Effective spec</h3><pre id="spec">${{text(ds.spec)}}</pre><h3>Figures</h3>`;
    ds.figures.forEach(f => {{ h += `<figure><img alt="${{text(f.name)}}" src="${{f.src}}"><figcaption>${{text(f.name)}}</figcaption></figure>`; }});
    if (!ds.figures.length) h += `<p class="muted">none drawn (drumflow make draws them)</p>`;
  }} else {{
    h += `<p class="muted">Its dataset is no longer in this results folder.</p>`;
  }}
  document.getElementById("detail").innerHTML = h;
}}
Array.from(tbody.rows).forEach(r => r.addEventListener("click", () => show(Number(r.dataset.id))));
</script>
</body></html>
"""
