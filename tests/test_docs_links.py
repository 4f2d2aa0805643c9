"""Every link of the README and the docs leads somewhere: each relative link names a file that
exists, and each ``#anchor`` a heading of the page it points at (GitHub's anchors: lower case,
punctuation dropped, spaces as hyphens, ``-1``, ``-2`` for repeats)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "results").glob("*/*.md"))]
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~)")


def _text_outside_code(path: Path) -> str:
    out, fenced = [], False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append(re.sub(r"`[^`]*`", "", line))  # inline code is not a link
    return "\n".join(out)


def anchors(path: Path) -> set:
    """The anchors GitHub gives the headings of ``path``."""
    seen: dict = {}
    out = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        m = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if fenced or not m:
            continue
        text = re.sub(r"`([^`]*)`", r"\1", m.group(2))
        text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
        slug = re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_the_anchor_rule_by_hand(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(
        "# Results: the reproduction\n## Follow-up: lesions of the second stage's weights (what it is worth)\n"
        "## Status\n### Status\n```\n# not a heading\n```\n## `multion table`\n"
    )
    assert anchors(page) == {
        "results-the-reproduction",
        "follow-up-lesions-of-the-second-stages-weights-what-it-is-worth",
        "status",
        "status-1",
        "multion-table",
    }


def broken_links(page: Path) -> list:
    """The relative links of ``page`` that lead to no file, or to no heading of it."""
    broken = []
    for target in LINK.findall(_text_outside_code(page)):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target} (no file {dest})")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target} (no heading #{anchor} in {dest.name})")
    return broken


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "other.md").write_text("# Other page\n")
    page = tmp_path / "p.md"
    page.write_text(
        "# Top\n[ok](other.md#other-page) [self](#top) ![img](missing.png) [gone](other.md#nothing)\n"
        "`[not a link](nowhere.md)` [web](https://example.org/x)\n```\n[fenced](nowhere.md)\n```\n"
    )
    assert broken_links(page) == [
        f"missing.png (no file {tmp_path / 'missing.png'})",
        "other.md#nothing (no heading #nothing in other.md)",
    ]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_leads_to_a_file_and_heading(page):
    broken = broken_links(page)
    assert not broken, f"{page.relative_to(ROOT)}: broken links: " + "; ".join(broken)


RECORD_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s#]+\.json)\)")
COLUMNS = {"Success": "success", "Progress": "progress", "SPL": "spl", "PPL": "ppl"}


def _summary(path: Path) -> dict:
    import json

    data = json.loads(path.read_text(encoding="utf-8"))
    summary = (data.get("eval") or {}).get("summary") or data.get("summary") or {}
    return {k: round(100.0 * float(v), 1) for k, v in summary.items() if isinstance(v, (int, float))}


def figure_mismatches(page: Path) -> list:
    """Figures a page shows beside a link to a record (or eval file) that are not that file's: a
    link whose text is a number must be one of its metrics (in %, one decimal); in a table row with
    one such link, the Success / Progress / SPL / PPL columns must be the file's."""
    bad, header = [], None
    for line in _text_outside_code(page).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.lstrip().startswith("|") else None
        if cells is None:
            header = None
        elif header is None:
            header = cells
        links = [(t, (page.parent / p).resolve()) for t, p in RECORD_LINK.findall(line)]
        links = [(t, p) for t, p in links if p.is_file()]
        for text, path in links:
            if re.fullmatch(r"\d+\.\d", text) and float(text) not in _summary(path).values():
                bad.append(f"{text} beside {path.name}: not one of its metrics {_summary(path)}")
        if cells and header and len(links) == 1 and len(cells) == len(header) and cells != header:
            summary = _summary(links[0][1])
            for col, key in COLUMNS.items():
                if col in header and key in summary and re.fullmatch(r"\d+\.\d", cells[header.index(col)]):
                    shown = cells[header.index(col)]
                    if float(shown) != summary[key]:
                        bad.append(f"{col} {shown} in the row of {links[0][1].name}: it holds {summary[key]}")
    return bad


def test_a_figure_that_is_not_its_records_is_found(tmp_path):
    import json

    (tmp_path / "r.json").write_text(json.dumps({"eval": {"summary": {"success": 0.45, "progress": 0.607}}}))
    page = tmp_path / "p.md"
    page.write_text(
        "| agent | seed | Success | Progress |\n|---|---|---|---|\n| a | [0](r.json) | 45.0 | 61.7 |\n\n"
        "seed 0 scored [45.0](r.json), not [44.0](r.json)\n"
    )
    assert figure_mismatches(page) == [
        "Progress 61.7 in the row of r.json: it holds 60.7",
        "44.0 beside r.json: not one of its metrics {'success': 45.0, 'progress': 60.7}",
    ]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_figures_beside_a_record_are_the_records(page):
    bad = figure_mismatches(page)
    assert not bad, f"{page.relative_to(ROOT)}: " + "; ".join(bad)
