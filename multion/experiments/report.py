"""One evaluation as one self-contained HTML page (``multion report``).

The page opens offline from the file system: its styles, its script, the top-down maps and the
frames (JPEG / PNG data URIs) are inside it, and it asks the network for nothing. It shows

* the summary: the metrics, the per-leg success (goal 1, goal j after j - 1) and how episodes
  ended (``multion.train.evaluate.found_breakdown``), each number formatted here from the
  evaluation file, never computed again in the page's script;
* the episode table (scene, goals found, how it ended, length, success, SPL, PPL), sortable by
  any column and filtered by outcome;
* one episode: the house from above with the shortest path through the goals, the agent's path,
  the goals in order and each FOUND call (right or wrong), and a frame scrubber (RGB | depth, the
  target, the action) where the episode's frames were kept (``multion.experiments.replay``);
* with a second evaluation of the same episodes (``multion.experiments.paired``): the paired
  table (``compare``), which episodes one solves and the other does not, and both episodes side
  by side.
"""

from __future__ import annotations

import html
import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

from multion.core.files import atomic_path, load_json
from multion.experiments.paired import CompareError, compare, format_p, pair_rows, read_evaluation
from multion.experiments.replay import episode_key, key_text
from multion.train.evaluate import episode_end, found_breakdown, leg_success, summarize

#: The summary's metrics: (key, name, formatted as % or as a plain number).
SUMMARY_METRICS = (
    ("success", "Success", True),
    ("progress", "Progress", True),
    ("spl", "SPL", True),
    ("ppl", "PPL", True),
    ("distance_to_goal", "distance to goal (m)", False),
    ("episode_length", "episode length", False),
    ("collisions", "collisions", False),
)
#: How an episode ends (``multion.train.evaluate.episode_end``), as the page names it.
OUTCOMES = {
    "success": "success",
    "time_limit": "time limit",
    "wrong_found_at_found_goal": "wrong FOUND at a goal already found",
    "wrong_found_at_later_goal": "wrong FOUND at a later goal",
    "wrong_found_at_no_goal": "wrong FOUND at no goal",
    "unknown": "unknown (no FOUND log)",
}


class ReportError(ValueError):
    """An input the report cannot show (not an evaluation, other episodes); names the file."""


@dataclass
class Evaluation:
    """An evaluation as the report reads it: an ``eval out=`` file or a job record."""

    path: str
    """The file it was read from (or what played it)."""
    label: str
    """Its agent (eval file) or job (record)."""
    rows: List[Dict[str, Any]]
    """Per-episode rows (``multion.train.evaluate.evaluate``'s)."""
    summary: Dict[str, float]
    """Mean of each metric, as the file gives it."""
    legs: Dict[str, Any]
    """Per-leg success (``leg_success``): the file's, or from its rows."""
    breakdown: Dict[str, Any]
    """How the episodes ended (``found_breakdown`` of its rows)."""
    info: Dict[str, Any] = field(default_factory=dict)
    """What the file says about the run: split, lesion, checkpoint and episodes hashes, machine."""
    replay: Optional[Dict[str, Any]] = None
    """``paths``, ``frames``, ``scenes`` and ``differs`` of a replay (``multion.experiments.replay``)."""


def read_evaluation_file(path: str) -> Evaluation:
    """An eval file or a job record as an ``Evaluation`` (``ReportError`` naming the file)."""
    try:
        label, rows = read_evaluation(path)
    except CompareError as e:
        raise ReportError(str(e)) from None
    data = load_json(path, "evaluation")
    ev = data.get("eval") if data.get("format") == "multion-record-v1" else data
    summary = ev.get("summary") if isinstance(ev.get("summary"), dict) else summarize(rows)
    legs = data.get("legs") if isinstance(data.get("legs"), dict) else None
    try:
        legs = legs or leg_success(rows)
    except ValueError as e:
        raise ReportError(f"{path}: {e}") from None
    info = {
        "split": (data.get("dataset") or {}).get("split") or ev.get("split"),
        "lesion": data.get("lesion"),
        "checkpoint_sha256": data.get("checkpoint_sha256"),
        "episodes_sha256": data.get("episodes_sha256"),
        "machine": data.get("machine"),
        "commit": data.get("commit"),
        "dataset": data.get("dataset"),
        "weights": data.get("weights"),
    }
    return Evaluation(path, label, rows, summary, legs, found_breakdown(rows), {k: v for k, v in info.items() if v})


def check_same_episodes(a: Evaluation, b: Evaluation) -> None:
    """Refuse two evaluations that did not play the same episodes, naming both files: their
    (scene, episode) ids (``multion.experiments.paired.pair_rows``) and their episode files'
    hashes where both give one."""
    ha, hb = a.info.get("episodes_sha256"), b.info.get("episodes_sha256")
    if ha and hb and ha != hb:
        raise ReportError(
            f"{a.path} and {b.path} played different episode files (episodes_sha256 {ha[:12]} and {hb[:12]})"
        )
    try:
        pair_rows(a.rows, b.rows, (a.path, b.path))
    except CompareError as e:
        raise ReportError(str(e)) from None


# -- formatting (the page shows these strings; its script only sorts, filters and draws) ----------
def _pct(v: Any) -> str:
    return "–" if v is None else f"{100 * float(v):.1f}"


def _num(v: Any) -> str:
    return "–" if v is None else f"{float(v):.2f}"


def _esc(v: Any) -> str:
    return html.escape(str(v), quote=True)


def outcome_of(row: Dict[str, Any]) -> str:
    """How ``row``'s episode ended (a key of ``OUTCOMES``)."""
    e = episode_end(row)
    return e[1] if e is not None else "unknown"


def goals_found_of(row: Dict[str, Any]) -> Optional[int]:
    e = episode_end(row)
    return None if e is None else e[0]


def _summary_html(ev: Evaluation) -> str:
    cells = [
        f'<tr><th>{name}</th><td class="num" data-metric="{key}" data-v="{ev.summary[key]!r}">'
        f"{_pct(ev.summary[key]) if pct else _num(ev.summary[key])}</td></tr>"
        for key, name, pct in SUMMARY_METRICS
        if key in ev.summary
    ]
    legs = []
    for leg in ev.legs.get("legs", []):
        j = leg["leg"]
        name = "goal 1" if j == 1 else f"goal {j} after {j - 1}"
        legs.append(
            f'<tr><th>{name}</th><td class="num" data-leg="{j}" data-v="{leg["p"]!r}">{_pct(leg["p"])}</td>'
            f'<td class="num">{leg["found"]} / {leg["reached"]}</td></tr>'
        )
    b = ev.breakdown
    ends = "".join(
        f'<tr><th>{_esc(OUTCOMES.get(k, k))}</th><td class="num" data-end-count="{k}">{c}</td></tr>'
        for k, c in b.get("ends", {}).items()
    )
    found = "".join(
        f'<tr><th>{n} found</th><td class="num" data-found-count="{n}">{c}</td></tr>'
        for n, c in b.get("goals_found", {}).items()
    )
    return (
        '<div class="cards">'
        f'<div class="card"><h3>metrics (%)</h3><table id="summary">{"".join(cells)}</table></div>'
        f'<div class="card"><h3>per leg</h3><table id="legs"><tr><td></td><th>success %</th><th>found / reached</th>'
        f"</tr>{''.join(legs)}</table></div>"
        f'<div class="card"><h3>how episodes ended</h3><table id="ends">{ends}</table></div>'
        f'<div class="card"><h3>goals found</h3><table id="found">{found}</table></div>'
        "</div>"
    )


def _info_html(ev: Evaluation) -> str:
    parts = [f"<b>{_esc(ev.label)}</b>", f"{len(ev.rows)} episodes", f"from <code>{_esc(ev.path)}</code>"]
    for k in ("split", "lesion", "commit", "checkpoint_sha256", "episodes_sha256"):
        if ev.info.get(k):
            v = str(ev.info[k])
            parts.append(f"{k} <code>{_esc(v[:12] if k.endswith('sha256') or k == 'commit' else v)}</code>")
    m = ev.info.get("machine") or {}
    if isinstance(m, dict) and m:
        parts.append(
            "machine " + _esc(", ".join(str(m[k]) for k in ("cpu", "cores", "torch", "precision") if m.get(k)))
        )
    return " · ".join(parts)


def _compare_html(a: Evaluation, b: Evaluation) -> str:
    result = compare(a.rows, b.rows, names=("A", "B"))
    rows = []
    for r in result["rows"]:
        ci = "–" if r["diff"] is None else f"{100 * r['diff']:+.1f} [{100 * r['low']:+.1f}, {100 * r['high']:+.1f}]"
        disc = (str(r["only_a"]), str(r["only_b"]), format_p(r["p"])) if "p" in r else ("", "", "")
        rows.append(
            f"<tr><th>{_esc(r['name'])}</th><td class='num'>{_pct(r['a'])}</td><td class='num'>{_pct(r['b'])}</td>"
            f"<td class='num'>{ci}</td><td class='num'>{r['n']}</td>"
            + "".join(f"<td class='num'>{d}</td>" for d in disc)
            + "</tr>"
        )
    return (
        f"<section id='paired'><h2>A against B, paired over {result['n']} episodes</h2>"
        f"<p>A: <b>{_esc(a.label)}</b> (<code>{_esc(a.path)}</code>) · B: <b>{_esc(b.label)}</b> "
        f"(<code>{_esc(b.path)}</code>). Legs: on the episodes where both found the goal before. "
        "Filter the table below by <i>only A</i> / <i>only B</i> to see the episodes one solves and the other "
        "does not.</p><table class='grid'><tr><th>metric</th><th>A</th><th>B</th><th>B − A [95 % CI]</th>"
        "<th>episodes</th><th>only A</th><th>only B</th><th>McNemar p</th></tr>" + "".join(rows) + "</table></section>"
    )


def _pair_class(ra: Dict[str, Any], rb: Dict[str, Any]) -> str:
    sa, sb = float(ra.get("success", 0)) > 0.5, float(rb.get("success", 0)) > 0.5
    return "both" if sa and sb else "only_a" if sa else "only_b" if sb else "neither"


def _table_html(a: Evaluation, b: Optional[Evaluation]) -> str:
    by_b = {episode_key(r): r for r in b.rows} if b is not None else {}
    frames_a = (a.replay or {}).get("frames", {})
    head = ["#", "episode", "scene", "goals found", "ended", "length", "success", "SPL", "PPL"]
    if b is not None:
        head += ["B ended", "B success", "B SPL", "paired"]
    head.append("frames")
    types = ["num", "text", "text", "num", "text", "num", "num", "num", "num"]
    types += ["text", "num", "num", "text"] if b is not None else []
    types.append("text")
    ths = "".join(f'<th data-col="{i}" data-type="{t}">{h}</th>' for i, (h, t) in enumerate(zip(head, types)))
    body = []
    for i, r in enumerate(a.rows):
        key = episode_key(r)
        end = outcome_of(r)
        n = goals_found_of(r)
        cells = [
            (i, str(i)),
            (key[1], key[1]),
            (key[0], key[0]),
            (n if n is not None else -1, "–" if n is None else str(n)),
            (end, OUTCOMES.get(end, end)),
            (r.get("episode_length"), f"{float(r.get('episode_length', 0)):.0f}"),
            (r.get("success"), f"{float(r.get('success', 0)):.0f}"),
            (r.get("spl"), f"{float(r.get('spl', 0)):.3f}"),
            (r.get("ppl"), f"{float(r.get('ppl', 0)):.3f}"),
        ]
        pair = ""
        if b is not None:
            rb = by_b[key]
            pair = _pair_class(r, rb)
            end_b = outcome_of(rb)
            cells += [
                (end_b, OUTCOMES.get(end_b, end_b)),
                (rb.get("success"), f"{float(rb.get('success', 0)):.0f}"),
                (rb.get("spl"), f"{float(rb.get('spl', 0)):.3f}"),
                (pair, pair.replace("_", " ")),
            ]
        has = key in frames_a
        cells.append(("yes" if has else "", "▶" if has else ""))
        tds = "".join(f'<td data-v="{_esc(v)}">{_esc(t)}</td>' for v, t in cells)
        body.append(
            f'<tr class="ep" data-key="{_esc(key_text(key))}" data-end="{end}" data-pair="{pair}" '
            f'data-frames="{"yes" if has else "no"}">{tds}</tr>'
        )
    counts: Dict[str, int] = {}
    for r in a.rows:
        counts[outcome_of(r)] = counts.get(outcome_of(r), 0) + 1
    options = [f'<option value="">all outcomes ({len(a.rows)})</option>'] + [
        f'<option value="{k}">{_esc(OUTCOMES.get(k, k))} ({c})</option>' for k, c in sorted(counts.items())
    ]
    pair_filter = ""
    if b is not None:
        pc: Dict[str, int] = {}
        for r in a.rows:
            p = _pair_class(r, by_b[episode_key(r)])
            pc[p] = pc.get(p, 0) + 1
        pair_filter = (
            '<select id="pair"><option value="">A and B: all</option>'
            + "".join(f'<option value="{k}">{k.replace("_", " ")} ({c})</option>' for k, c in sorted(pc.items()))
            + "</select>"
        )
    return (
        '<section><h2>episodes</h2><div class="controls"><select id="outcome">'
        + "".join(options)
        + "</select>"
        + pair_filter
        + ' <label><input type="checkbox" id="with-frames"> with frames only</label> <span id="shown"></span></div>'
        f'<div class="tablewrap"><table id="episodes" class="grid"><thead><tr>{ths}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div></section>"
    )


def _page_data(a: Evaluation, b: Optional[Evaluation]) -> Dict[str, Any]:
    """What the script draws from: per side its replay (paths, frames, scenes), per episode its
    row's label; no metric (those are in the HTML)."""

    def side(ev: Evaluation) -> Dict[str, Any]:
        rep = ev.replay or {}
        return {
            "label": ev.label,
            "replayed": bool(rep),
            "paths": {key_text(k): v for k, v in rep.get("paths", {}).items()},
            "frames": {key_text(k): v for k, v in rep.get("frames", {}).items()},
            "scenes": rep.get("scenes", {}),
            "differs": rep.get("differs", []),
            "ends": {key_text(episode_key(r)): OUTCOMES.get(outcome_of(r), outcome_of(r)) for r in ev.rows},
        }

    return {"sides": [side(a)] + ([side(b)] if b is not None else [])}


def _notes_html(evs: Sequence[Evaluation]) -> str:
    notes = []
    for name, ev in zip("AB", evs):
        who = f"{name} ({_esc(ev.label)})" if len(evs) > 1 else _esc(ev.label)
        if ev.replay is None:
            notes.append(
                f"<p class='note' id='no-frames-{name}'>{who}: frames and paths are unavailable — the report was "
                "made without a replay (give <code>checkpoint=</code> to replay a learned agent's episodes; a "
                "non-learned agent's file replays unless <code>replay=false</code>).</p>"
            )
        elif ev.replay.get("differs"):
            d = ev.replay["differs"]
            notes.append(
                f"<p class='note warn'>{who}: the replay differs from the evaluation file in {len(d)} episodes "
                f"({_esc(', '.join(d[:5]))}{' …' if len(d) > 5 else ''}); the table shows the file's numbers, the "
                "paths and frames the replay's.</p>"
            )
    return "".join(notes)


def build_page(a: Evaluation, b: Optional[Evaluation] = None, title: Optional[str] = None) -> str:
    """The report of ``a`` (and ``b`` side by side, on the same episodes) as one HTML page."""
    if b is not None:
        check_same_episodes(a, b)
    title = title or (f"{a.label} vs {b.label}" if b is not None else a.label)
    data = json.dumps(_page_data(a, b), separators=(",", ":")).replace("</", "<\\/")
    summaries = _summary_html(a)
    info = _info_html(a)
    if b is not None:
        summaries = f"<div class='sides'><div><h3>A</h3>{summaries}</div><div><h3>B</h3>{_summary_html(b)}</div></div>"
        info = "A: " + info + "<br>B: " + _info_html(b)
    body = (
        f"<header><h1>{_esc(title)}</h1><p class='info'>{info}</p></header>"
        f"<section id='summary-section'><h2>summary</h2>{summaries}</section>"
        + (_compare_html(a, b) if b is not None else "")
        + _notes_html([a] + ([b] if b is not None else []))
        + _table_html(a, b)
        + "<section id='detail' hidden><h2 id='detail-title'></h2><div id='detail-sides' class='sides'></div></section>"
    )
    return (
        _TEMPLATE.replace("__TITLE__", _esc(title))
        .replace("__STYLE__", _STYLE)
        .replace("__BODY__", body)
        .replace("__DATA__", data)
        .replace("__SCRIPT__", _SCRIPT)
    )


def write_page(path: str, text: str) -> None:
    """Write the page atomically (a reader never sees half of it)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path, "report") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)


_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; \
script-src 'unsafe-inline'">
<title>__TITLE__</title><style>__STYLE__</style></head>
<body>__BODY__
<script type="application/json" id="report-data">__DATA__</script>
<script>__SCRIPT__</script></body></html>
"""

_STYLE = """
body{font:14px/1.4 system-ui,sans-serif;margin:16px 24px;color:#222;background:#fafafa}
h1{font-size:20px;margin:0 0 4px}h2{font-size:16px;margin:18px 0 6px}h3{font-size:13px;margin:0 0 4px;color:#555}
code{font-size:12px;background:#eee;padding:0 3px;border-radius:3px}.info{color:#444;margin:0}
.cards{display:flex;gap:12px;flex-wrap:wrap}
.card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:8px 12px}
.card th{text-align:left;font-weight:normal;color:#444;padding-right:12px}
.num{text-align:right;font-variant-numeric:tabular-nums}
.sides{display:flex;gap:16px;flex-wrap:wrap}
.note{background:#fff7d6;border:1px solid #e8d48a;padding:6px 10px;border-radius:4px}
table.grid{border-collapse:collapse;background:#fff}table.grid td,table.grid th{border:1px solid #ddd;padding:2px 8px}
#episodes th{cursor:pointer;background:#f0f0f0;position:sticky;top:0}#episodes th.asc::after{content:" ▲"}
#episodes th.desc::after{content:" ▼"}#episodes tr.ep{cursor:pointer}#episodes tr.ep:hover{background:#eef4ff}
#episodes tr.sel{background:#dde8ff}
.tablewrap{max-height:420px;overflow:auto;border:1px solid #ddd;display:inline-block}
.controls{margin-bottom:6px}.controls select{margin-right:8px}
tr[data-end=success] td:nth-child(5){color:#060}tr[data-end^=wrong] td:nth-child(5){color:#a00}
.side{background:#fff;border:1px solid #ddd;border-radius:6px;padding:8px}.side svg{background:#333;max-width:420px}
.scrub{margin-top:6px}.scrub img{image-rendering:pixelated;height:192px;display:block}.scrub input{width:360px}
.legend span{margin-right:10px;font-size:12px}
.panels{display:flex;gap:8px;align-items:flex-start}.panels figure{margin:0}
.panels img.agent-map{height:192px;width:192px;image-rendering:pixelated;display:block}
.panels figcaption{font-size:11px;color:#555;max-width:192px}
table.aux{border-collapse:collapse;margin-top:4px;font-size:12px}table.aux td,table.aux th{border:1px solid #ddd;
padding:1px 6px}table.aux tr.right td:nth-child(2){color:#060}table.aux tr.wrong td:nth-child(2){color:#a00}
.aux-summary{font-size:12px;color:#444;margin:2px 0}
"""

_SCRIPT = r"""
"use strict";
const DATA = JSON.parse(document.getElementById("report-data").textContent);
const table = document.getElementById("episodes");
const tbody = table.tBodies[0];
const allRows = Array.from(tbody.rows);
const outcomeSel = document.getElementById("outcome");
const pairSel = document.getElementById("pair");
const framesBox = document.getElementById("with-frames");
function applyFilter() {
  const want = outcomeSel.value, pair = pairSel ? pairSel.value : "", frames = framesBox.checked;
  let n = 0;
  for (const tr of allRows) {
    const show = (!want || tr.dataset.end === want) && (!pair || tr.dataset.pair === pair) &&
      (!frames || tr.dataset.frames === "yes");
    tr.hidden = !show;
    if (show) n++;
  }
  document.getElementById("shown").textContent = n + " of " + allRows.length + " episodes shown";
}
outcomeSel.addEventListener("change", applyFilter);
if (pairSel) pairSel.addEventListener("change", applyFilter);
framesBox.addEventListener("change", applyFilter);
for (const th of table.tHead.rows[0].cells) {
  th.addEventListener("click", () => {
    const col = +th.dataset.col, num = th.dataset.type === "num";
    const dir = th.classList.contains("asc") ? -1 : 1;
    for (const h of table.tHead.rows[0].cells) h.classList.remove("asc", "desc");
    th.classList.add(dir > 0 ? "asc" : "desc");
    const key = tr => { const v = tr.cells[col].dataset.v; return num ? parseFloat(v) : v; };
    const rows = Array.from(tbody.rows);
    rows.sort((a, b) => { const x = key(a), y = key(b); return (x < y ? -1 : x > y ? 1 : 0) * dir; });
    for (const tr of rows) tbody.appendChild(tr);
  });
}
const SVG = "http://www.w3.org/2000/svg";
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
function pts(cells) { return cells.map(c => (c[1] + 0.5) + "," + (c[0] + 0.5)).join(" "); }
function drawMap(side, path) {
  const scene = side.scenes[path.scene];
  const w = scene.width, h = scene.height, r = Math.max(w, h) / 60;
  const svg = el("svg", {viewBox: "0 0 " + w + " " + h, width: 420, height: Math.round(420 * h / w), class: "map"});
  el("image", {href: scene.image, x: 0, y: 0, width: w, height: h, style: "image-rendering:pixelated"}, svg);
  el("polyline", {points: pts(path.shortest), fill: "none", stroke: "#2a2", "stroke-width": r / 2,
    "stroke-dasharray": r + " " + r / 1.5, class: "shortest"}, svg);
  el("polyline", {points: pts(path.cells), fill: "none", stroke: "#2966d8", "stroke-width": r / 2.2,
    class: "agent-path"}, svg);
  const s = path.cells[0];
  el("rect", {x: s[1] - r, y: s[0] - r, width: 2 * r, height: 2 * r, fill: "#2966d8", class: "start"}, svg);
  path.goals.forEach((g, j) => {
    el("circle", {cx: g.cell[1] + 0.5, cy: g.cell[0] + 0.5, r: 1.4 * r, fill: g.color, stroke: "#000",
      "stroke-width": r / 4, class: "goal"}, svg);
    const t = el("text", {x: g.cell[1] + 0.5 + 1.6 * r, y: g.cell[0] + 0.5 - 1.2 * r, "font-size": 2.6 * r,
      fill: "#000", stroke: "#fff", "stroke-width": r / 5, "paint-order": "stroke"}, svg);
    t.textContent = (j + 1) + " " + g.name;
  });
  for (const f of path.found) {
    const x = f.cell[1] + 0.5, y = f.cell[0] + 0.5, c = f.right ? "#0a0" : "#e00";
    if (f.right) el("circle", {cx: x, cy: y, r: 2.2 * r, fill: "none", stroke: c, "stroke-width": r / 2,
      class: "found right"}, svg);
    else {
      const g = el("g", {class: "found wrong", stroke: c, "stroke-width": r / 2}, svg);
      el("line", {x1: x - 1.8 * r, y1: y - 1.8 * r, x2: x + 1.8 * r, y2: y + 1.8 * r}, g);
      el("line", {x1: x - 1.8 * r, y1: y + 1.8 * r, x2: x + 1.8 * r, y2: y - 1.8 * r}, g);
    }
  }
  const agent = el("circle", {r: 1.2 * r, fill: "#fff", stroke: "#2966d8", "stroke-width": r / 3,
    class: "now", visibility: "hidden"}, svg);
  return {svg, agent};
}
function legend() {
  const d = document.createElement("div");
  d.className = "legend";
  d.innerHTML = "<span style='color:#2966d8'>━ agent</span><span style='color:#2a2'>┅ shortest path</span>" +
    "<span style='color:#0a0'>◯ right FOUND</span><span style='color:#e00'>✕ wrong FOUND</span>" +
    "<span>● goals in order</span>";
  return d;
}
function scrubber(frames, path, agent) {
  const d = document.createElement("div");
  d.className = "scrub";
  const img = document.createElement("img");
  img.className = "frame";
  img.alt = "frame";
  const bar = document.createElement("input");
  bar.type = "range"; bar.min = 0; bar.max = frames.images.length - 1; bar.value = 0;
  const cap = document.createElement("div");
  cap.className = "caption";
  const row = document.createElement("div");
  row.className = "panels";
  row.appendChild(img);
  let mapImg = null, auxRows = [];
  if (frames.map) {
    const fig = document.createElement("figure");
    fig.className = "map-panel";
    mapImg = document.createElement("img");
    mapImg.className = "agent-map";
    mapImg.alt = frames.map.name;
    const fc = document.createElement("figcaption");
    fc.textContent = frames.map.name;
    fig.append(mapImg, fc);
    row.appendChild(fig);
  }
  d.appendChild(row);
  let auxBox = null;
  if (frames.aux) {
    auxBox = document.createElement("div");
    const t = document.createElement("table");
    t.className = "aux";
    t.innerHTML = "<thead><tr><th>auxiliary head</th><th>predicted</th><th>p</th><th>label</th>" +
      "<th>p(label)</th></tr></thead><tbody></tbody>";
    for (const head of frames.aux) {
      const tr = t.tBodies[0].insertRow();
      tr.dataset.head = head.name;
      for (let j = 0; j < 5; j++) tr.insertCell();
      tr.cells[0].textContent = head.name;
      auxRows.push([tr, head]);
    }
    auxBox.appendChild(t);
    for (const head of frames.aux) {
      const p = document.createElement("p");
      p.className = "aux-summary";
      p.textContent = head.summary;
      auxBox.appendChild(p);
    }
  }
  const show = t => {
    img.src = frames.images[t];
    if (mapImg) mapImg.src = frames.map.images[t];
    for (const [tr, head] of auxRows) {
      const s = head.steps[t], label = s[2];
      tr.cells[1].textContent = s[0];
      tr.cells[2].textContent = s[1];
      tr.cells[3].textContent = label === null ? "no sensor" : label < 0 ? "not observed" : label;
      tr.cells[4].textContent = s[3];
      tr.className = label === null || label < 0 ? "" : label === s[0] ? "right" : "wrong";
    }
    cap.textContent = "step " + t + " · target " + frames.targets[t] + " · action " + frames.actions[t];
    const c = path && path.cells[t];
    if (c) { agent.setAttribute("cx", c[1] + 0.5); agent.setAttribute("cy", c[0] + 0.5);
      agent.setAttribute("visibility", "visible"); }
  };
  bar.addEventListener("input", () => show(+bar.value));
  d.append(bar, cap);
  if (auxBox) d.appendChild(auxBox);
  show(0);
  return d;
}
function showEpisode(key) {
  const detail = document.getElementById("detail");
  const box = document.getElementById("detail-sides");
  box.innerHTML = "";
  document.getElementById("detail-title").textContent = "episode " + key.split("|")[1] + " · scene " +
    key.split("|")[0];
  DATA.sides.forEach((side, i) => {
    const div = document.createElement("div");
    div.className = "side";
    const h = document.createElement("h3");
    h.textContent = (DATA.sides.length > 1 ? "AB"[i] + ": " : "") + side.label + " — " + side.ends[key];
    div.appendChild(h);
    const path = side.paths[key], frames = side.frames[key];
    let agent = null;
    if (path) { const m = drawMap(side, path); div.appendChild(m.svg); div.appendChild(legend()); agent = m.agent; }
    if (frames && frames.images.length) div.appendChild(scrubber(frames, path, agent));
    else {
      const p = document.createElement("p");
      p.className = "no-frames";
      p.textContent = !side.replayed ? "frames and paths unavailable: no checkpoint was given" :
        "no frames kept for this episode (name it with episodes=[...] to keep them)";
      div.appendChild(p);
    }
    box.appendChild(div);
  });
  detail.hidden = false;
  for (const tr of allRows) tr.classList.toggle("sel", tr.dataset.key === key);
}
for (const tr of allRows) tr.addEventListener("click", () => showEpisode(tr.dataset.key));
applyFilter();
"""
