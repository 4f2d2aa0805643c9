# ruff: noqa: E501 (the expected appendix table is one line per record)
"""The provenance appendix (``multion.experiments.provenance``): its table on a few hand-made
records, and the appendix of ``docs/results.md`` against what the committed records give."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from multion.experiments.lesion_study import LESION_FORMAT
from multion.experiments.provenance import main, page_block, render_appendix, render_folder, render_page
from multion.experiments.records import RECORD_FORMAT

ROOT = Path(__file__).resolve().parents[2]

FLAGS = ["avx512_bf16", "avx512f", "avx2", "fma"]
PART = {"cpu": "AMD EPYC 9B14", "cpu_flags": FLAGS, "precision": "bf16", "threads": 1}
XEON = {"cpu": "Intel Xeon", "cpu_flags": [], "precision": "fp32"}  # a part that does not say its threads
RECORDS = {
    # written by the job itself, resumed once at step 300000
    "a-s0": {
        "format": RECORD_FORMAT,
        "job": "a-s0",
        "commit": "0123456789abcdef",
        "machine": {"cpu": "AMD EPYC 9B14", "cpu_flags": ["avx512_bf16"], "torch_threads": 1},
        "wall_s": 1800.0,
        "config": {"threads": 1, "resume": "runs/0/checkpoints/latest.pt"},
        "parts": [
            {**PART, "from_step": 0, "to_step": 300000, "wall_s": 1200.0},
            {**PART, "from_step": 300000, "to_step": 1000000, "wall_s": 1800.0},
        ],
    },
    # an older record: resumed (config.resume), no parts, no flags, no precision
    "a-s1": {
        "format": RECORD_FORMAT,
        "job": "a-s1",
        "commit": "fedcba9876543210",
        "machine": {"cpu": "AMD EPYC", "torch_threads": 2},
        "wall_s": 3000.0,
        "config": {
            "threads": 1,
            "resume": "runs/1/checkpoints/latest.pt",
            "init_from": "docs/results/g2/a-s1.weights.pt",
        },
    },
    # a two-stage chain, not resumed: its second part starts at the stage boundary
    "b-s0": {
        "format": RECORD_FORMAT,
        "job": "b-s0",
        "commit": "aaaaaaa1111111",
        "machine": {"cpu": "Intel Xeon", "cpu_flags": [], "precision": "fp32"},
        "wall_s": 600.0,
        "config": {"threads": 0, "resume": None, "init_from": "pretrained:learn_2on"},
        "stages": [{"stage": 0, "env_steps": 500}, {"stage": 1, "env_steps": 500}],
        "parts": [
            {**XEON, "from_step": 0, "to_step": 500, "wall_s": 300.0},
            {**XEON, "from_step": 500, "to_step": 1000, "wall_s": 300.0},
        ],
    },
    # a record that says almost nothing
    "c-s0": {"format": RECORD_FORMAT, "job": "c-s0", "config": {}},
    # a lesion record: an evaluation, its precision in its settings
    "d-s0--map_off": {
        "format": LESION_FORMAT,
        "job": "d-s0",
        "lesion": "map_off",
        "commit": "bbbbbbb2222222",
        "machine": {"cpu": "AMD EPYC", "torch_threads": 1},
        "settings": {"precision": "fp32"},
        "wall_s": 90.0,
    },
}

EXPECTED = """\
### `grid`

| job | commit | CPU | CPU flags | precision | threads | wall | resumed from step | starts from |
|---|---|---|---|---|---|---|---|---|
| [a-s0](grid/a-s0.json) | 0123456 | AMD EPYC 9B14 | avx512_bf16, avx512f, avx2, fma | bf16 | 1 | 20 + 30 min | 300000 | — |
| [a-s1](grid/a-s1.json) | fedcba9 | AMD EPYC | unknown | unknown | 1 | 50 min (last part) | unknown | g2/a-s1 |
| [b-s0](grid/b-s0.json) | aaaaaaa | Intel Xeon | none | fp32 | unknown | 5 + 5 min | — | pretrained:learn_2on |
| [c-s0](grid/c-s0.json) | unknown | unknown | unknown | unknown | unknown | unknown | — | — |
| [d-s0 / map_off](grid/d-s0--map_off.json) | bbbbbbb | AMD EPYC | unknown | fp32 | 1 | 2 min | — | — |"""


@pytest.fixture
def grid(tmp_path):
    folder = tmp_path / "grid"
    folder.mkdir()
    for name, rec in RECORDS.items():
        (folder / f"{name}.json").write_text(json.dumps(rec))
    (folder / "table.json").write_text(json.dumps({"rows": []}))  # not a record: left out
    return folder


def test_the_table_of_a_few_records_by_hand(grid, tmp_path):
    assert render_folder(str(grid), "grid", link_from=str(tmp_path)) == EXPECTED


def test_a_page_block_is_rendered_in_place_and_checked(grid, tmp_path, monkeypatch):
    page = tmp_path / "page.md"
    page.write_text("# Page\n\ntext\n\n<!-- provenance:begin grid -->\nold\n<!-- provenance:end -->\n")
    monkeypatch.chdir(tmp_path)
    assert main(["--check", "page.md"]) == 1
    old, new = render_page("page.md", root=str(tmp_path))
    assert new.startswith("# Page\n\ntext\n\n<!-- provenance:begin grid -->\n") and new.endswith(
        EXPECTED + "\n<!-- provenance:end -->\n"
    )
    assert main(["--write", "page.md"]) == 0 and page.read_text() == new
    assert main(["--check", "page.md"]) == 0
    with pytest.raises(ValueError, match="no such folder"):
        render_appendix(["missing"], root=str(tmp_path))


def test_the_results_page_appendix_is_what_the_committed_records_give():
    page = "docs/results.md"
    folders, shown = page_block((ROOT / page).read_text(encoding="utf-8"))
    assert "docs/results/table2_3on" in folders and "docs/results/table2_2on" in folders
    old, new = render_page(page, root=str(ROOT))
    assert old == new, (
        "docs/results.md's provenance appendix is stale: run python -m multion.experiments.provenance "
        "--write docs/results.md"
    )
