"""``multion report``: the page holds every episode and the file's numbers, refuses evaluations of
other episodes, and works in a real headless browser (Debian's chromium driven by playwright):
no network request, no console error, the table filtered by outcome, an episode's frames; the
slow test plays a tiny trained checkpoint through the command and checks its page the same way
(with its auxiliary heads' panel; tests/experiments/test_report_readout.py checks those panels'
numbers and the maps against the agents' own outputs)."""

from __future__ import annotations

import json
import os
import re
import shutil
import time

import numpy as np
import pytest
from omegaconf import OmegaConf

from multion.experiments.replay import FrameChooser, descend, image_uri
from multion.experiments.report import (
    OUTCOMES,
    Evaluation,
    ReportError,
    build_page,
    read_evaluation_file,
    write_page,
)

ENDS = [
    ("success", [3, 9], None),
    ("time_limit", [4], None),
    ("wrong_found", [], -1),
    ("wrong_found", [5], 0),
    ("wrong_found", [], 1),
]


def _rows(n: int, shift: int = 0) -> list:
    rows = []
    for i in range(n):
        end, steps, wrong = ENDS[(i + shift) % len(ENDS)]
        rows.append(
            {
                "success": float(end == "success"),
                "progress": len(steps) / 2,
                "spl": 0.8123 if end == "success" else 0.0,
                "ppl": 0.4567 * len(steps) / 2,
                "episode_length": 10.0 + i,
                "episode_id": f"val_{i}",
                "scene_id": f"procedural/val/{i % 2}",
                "found_log": {"end": end, "found_steps": steps, "wrong_found_goal": wrong},
                "order": i,
            }
        )
    return rows


def _eval_file(tmp_path, name="eval.json", n=12, shift=0) -> str:
    from multion.train.evaluate import leg_success, summarize

    rows = _rows(n, shift)
    path = tmp_path / name
    path.write_text(
        json.dumps({"agent": f"agent {name}", "summary": summarize(rows), "legs": leg_success(rows), "episodes": rows})
    )
    return str(path)


def _replay(ev: Evaluation, frames_for=("val_0", "val_1")) -> dict:
    """A replay as ``ReplayRecorder`` keeps one, drawn by hand: a 20 x 30 house, paths, frames."""
    from multion.experiments.replay import episode_key

    house = np.full((20, 30, 3), 60, np.uint8)
    house[2:18, 2:28] = 235
    paths, frames = {}, {}
    for r in ev.rows:
        key = episode_key(r)
        cells = [[5, 5 + t] for t in range(int(r["episode_length"]))]
        paths[key] = {
            "scene": key[0],
            "cells": cells,
            "actions": [1] * len(cells),
            "found": [{"step": len(cells) - 1, "cell": cells[-1], "right": r["success"] > 0}],
            "goals": [{"cell": [10, 20], "name": "red", "color": "#ff0000"}],
            "shortest": [[5, 5], [10, 20]],
        }
        if key[1] in frames_for:
            img = np.zeros((8, 16, 3), np.uint8)
            frames[key] = {
                "images": [image_uri(img + t) for t in range(len(cells))],
                "targets": ["red"] * len(cells),
                "actions": ["FORWARD"] * len(cells),
            }
    scene = {"image": image_uri(house, "PNG"), "height": 20, "width": 30}
    return {"paths": paths, "frames": frames, "scenes": {"procedural/val/0": scene, "procedural/val/1": scene}}


def _cells(page: str, attr: str) -> dict:
    return {k: float(v) for k, v in re.findall(rf'{attr}="([^"]+)" data-v="([^"]+)"', page)}


def test_the_page_holds_every_episode_and_the_files_numbers(tmp_path):
    path = _eval_file(tmp_path)
    ev = read_evaluation_file(path)
    page = build_page(ev)
    data = json.loads(open(path).read())
    assert page.count('<tr class="ep"') == len(data["episodes"])
    assert [m for m in re.findall(r'data-key="[^|]+\|(val_\d+)"', page)] == [r["episode_id"] for r in data["episodes"]]
    assert _cells(page, "data-metric") == {k: v for k, v in data["summary"].items()}
    legs = _cells(page, "data-leg")
    assert {int(k): v for k, v in legs.items()} == {leg["leg"]: leg["p"] for leg in data["legs"]["legs"]}
    for k, n in ev.breakdown["ends"].items():
        assert f'data-end-count="{k}">{n}<' in page
    assert "frames and paths are unavailable" in page  # no checkpoint: said, not left blank
    assert "http://" not in page.replace("http://www.w3.org/2000/svg", "") and "https://" not in page


def test_a_record_reads_as_an_evaluation():
    ev = read_evaluation_file("docs/results/table2_3on/no_map-noaux-s0.json")
    assert len(ev.rows) == 200 and ev.summary["success"] == 0.45 and ev.info["split"] == "test"
    assert sum(leg["found"] for leg in ev.legs["legs"][:1]) == sum(1 for r in ev.rows if r["found_log"]["found_steps"])


def test_two_evaluations_of_other_episodes_are_refused_naming_both(tmp_path):
    a = read_evaluation_file(_eval_file(tmp_path, "a.json"))
    b = read_evaluation_file(_eval_file(tmp_path, "b.json", 11))
    with pytest.raises(ReportError, match=r"a\.json.*b\.json.*did not play the same episodes"):
        build_page(a, b)
    b.rows, b.info["episodes_sha256"], a.info["episodes_sha256"] = a.rows, "1" * 64, "2" * 64
    with pytest.raises(ReportError, match="different episode files"):
        build_page(a, b)
    with pytest.raises(ReportError, match="no such file"):
        read_evaluation_file(str(tmp_path / "missing.json"))


def test_the_command_names_what_is_missing_or_mixed():
    from multion.cli.report_command import _inputs

    base = {"eval": None, "evals": [], "checkpoint": None, "checkpoints": []}
    for given, message in (
        ({}, "give eval="),
        ({"eval": "a.json", "evals": ["a.json", "b.json"]}, "give one of them"),
        ({"evals": ["a.json"]}, "give two evaluations"),
        ({"evals": ["a", "b"], "checkpoints": ["x"]}, "one per evaluation"),
        ({"eval": "a.json", "checkpoints": ["x", "y"]}, "only with evals"),
    ):
        with pytest.raises(ValueError, match=message):
            _inputs(OmegaConf.create({**base, **given}))
    assert _inputs(OmegaConf.create({**base, "evals": ["a", "b"], "checkpoints": ["x", None]})) == [
        ("a", "x"),
        ("b", None),
    ]


def test_frames_kept_for_a_few_of_each_outcome_and_the_named():
    chooser = FrameChooser(per_outcome=1, named={"val_9"})
    kept = [r["episode_id"] for r in _rows(12) if chooser.wants(r)]
    assert kept == ["val_0", "val_1", "val_2", "val_3", "val_4", "val_9"]


def test_the_shortest_path_descends_the_field_to_its_goal():
    import skfmm

    rows, cols = np.meshgrid(np.arange(10.0), np.arange(10.0), indexing="ij")
    wall = (rows == 4) & (cols < 6)
    phi = np.ma.MaskedArray(np.hypot(rows - 7, cols - 2) - 0.5, mask=wall)
    d = np.ma.filled(skfmm.distance(phi).astype(float), np.inf)  # geodesic around the wall, as the task's
    path = descend(d, (0, 0), stop=0.5)
    assert path[0] == (0, 0) and d[path[-1]] <= 0.5 and max(abs(path[-1][0] - 7), abs(path[-1][1] - 2)) <= 1
    assert all(c >= 6 for r, c in path if r == 4)  # around the wall, never through it
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(path, path[1:]))


# -- in a real browser -------------------------------------------------------------------------
CHROMIUM = next((p for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser") if os.path.exists(p)), None)
CHROMIUM = CHROMIUM or shutil.which("chromium")


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')"
    )
    if not CHROMIUM:
        pytest.skip("no chromium installed (apt-get install -y chromium; .ci/run installs it)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


def open_page(browser, path: str):
    """``(page, requests, errors, seconds)``: ``path`` opened from file:// in a fresh context that
    answers any request other than the page itself with an abort."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, offline=True)
    page = ctx.new_page()
    requests, errors = [], []
    url = "file://" + os.path.abspath(path)
    page.on("request", lambda r: requests.append(r.url))
    page.on("console", lambda m: errors.append(m.text) if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    t0 = time.perf_counter()
    page.goto(url, wait_until="load")
    seconds = time.perf_counter() - t0
    requests[:] = [r for r in requests if r != url and not r.startswith("data:")]
    return page, requests, errors, seconds


def check_page(page, data: dict, tmp_path, with_frames: bool) -> None:
    """What a person sees: every episode, the filter, the numbers of the file, an episode's frames."""
    rows = data["episodes"]
    keys = page.eval_on_selector_all("#episodes tbody tr", "trs => trs.map(t => t.dataset.key.split('|')[1])")
    assert sorted(keys) == sorted(r["episode_id"] for r in rows)
    from multion.experiments.report import outcome_of

    for end in {outcome_of(r) for r in rows}:
        page.select_option("#outcome", end)
        shown = page.eval_on_selector_all(
            "#episodes tbody tr:not([hidden])", "trs => trs.map(t => t.dataset.key.split('|')[1])"
        )
        assert sorted(shown) == sorted(r["episode_id"] for r in rows if outcome_of(r) == end), end
    page.select_option("#outcome", "")
    for key, value in data["summary"].items():  # the numbers shown are the file's, to the digit shown
        cell = page.query_selector(f'#summary td[data-metric="{key}"]')
        if cell is not None:
            text = cell.inner_text()
            assert float(cell.get_attribute("data-v")) == value
            assert text == (f"{100 * value:.1f}" if key in ("success", "progress", "spl", "ppl") else f"{value:.2f}")
    by_id = {r["episode_id"]: r for r in rows}
    for tr in page.query_selector_all("#episodes tbody tr"):
        cells = tr.query_selector_all("td")
        r = by_id[cells[1].inner_text()]
        assert float(cells[7].get_attribute("data-v")) == r["spl"] and cells[7].inner_text() == f"{r['spl']:.3f}"
        assert float(cells[8].get_attribute("data-v")) == r["ppl"] and cells[4].inner_text() == OUTCOMES[outcome_of(r)]
    page.click("#episodes th[data-col='7']")  # sort by SPL
    spl = page.eval_on_selector_all("#episodes tbody tr", "trs => trs.map(t => +t.cells[7].dataset.v)")
    assert spl == sorted(spl)
    if with_frames:
        page.click("#episodes tbody tr[data-frames=yes]")
        page.wait_for_selector("#detail img.frame")
        assert page.eval_on_selector("#detail img.frame", "i => i.complete && i.naturalWidth > 0")
        last = page.get_attribute("#detail .scrub input", "max")
        page.fill("#detail .scrub input", last)
        page.dispatch_event("#detail .scrub input", "input")
        assert page.inner_text("#detail .caption").startswith(f"step {last} ")
        assert page.query_selector("#detail svg .agent-path") and page.query_selector("#detail svg .shortest")
    else:
        page.click("#episodes tbody tr")
        assert "unavailable" in page.inner_text("#detail")
    page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
    assert (tmp_path / "report.png").stat().st_size > 0


def test_the_page_in_a_browser(browser, tmp_path):
    path = _eval_file(tmp_path)
    ev = read_evaluation_file(path)
    plain = tmp_path / "plain.html"
    write_page(str(plain), build_page(ev))
    ev.replay = _replay(ev)
    write_page(str(tmp_path / "report.html"), build_page(ev))
    data = json.loads(open(path).read())
    for page_path, frames in ((plain, False), (tmp_path / "report.html", True)):
        page, requests, errors, _ = open_page(browser, str(page_path))
        assert requests == [] and errors == []
        check_page(page, data, tmp_path, frames)
        assert errors == []


def test_two_evaluations_side_by_side_in_a_browser(browser, tmp_path):
    a = read_evaluation_file(_eval_file(tmp_path, "a.json"))
    b = read_evaluation_file(_eval_file(tmp_path, "b.json", shift=1))
    b.rows = sorted(b.rows, key=lambda r: -r["order"])  # paired by id, not by position
    a.replay = _replay(a)
    write_page(str(tmp_path / "ab.html"), build_page(a, b))
    page, requests, errors, _ = open_page(browser, str(tmp_path / "ab.html"))
    assert requests == [] and errors == []
    by_b = {r["episode_id"]: r["success"] for r in b.rows}
    only_a = sorted(r["episode_id"] for r in a.rows if r["success"] and not by_b[r["episode_id"]])
    page.select_option("#pair", "only_a")
    shown = page.eval_on_selector_all("#episodes tbody tr:not([hidden])", "t => t.map(x => x.cells[1].textContent)")
    assert sorted(shown) == only_a and only_a
    page.click("#episodes tbody tr:not([hidden])")
    assert len(page.query_selector_all("#detail .side")) == 2
    assert "frames and paths unavailable" in page.inner_text("#detail .side:nth-child(2)")
    assert errors == []


@pytest.mark.slow
def test_report_of_a_trained_checkpoint_in_a_browser(browser, tmp_path):
    """``multion report checkpoint=`` on a tiny trained checkpoint (it plays the evaluation), then
    ``multion report eval= checkpoint=`` (it replays the file), each page checked in the browser."""
    from multion.train.trainer import Trainer
    from tests.run_multion import run_multion
    from tests.train.test_trainer import tiny_cfg

    over = {"dataset": {"num_episodes": 10, "num_goals": 2, "max_distance": 4.0}, "task": {"max_steps": 40}}
    ckpt = Trainer(tiny_cfg(tmp_path, total_steps=24, **over)).train()["checkpoint"]
    common = ["progress=false", "num_envs=2", "frames_per_outcome=1", "episodes=[val_5]"]
    run_multion(
        ["report", f"checkpoint={ckpt}", "dataset.num_episodes=10", f"eval_out={tmp_path}/eval.json", *common]
        + [f"out={tmp_path}/played.html"],
        tmp_path,
        ok=True,
    )
    p = run_multion(
        ["report", f"eval={tmp_path}/eval.json", f"checkpoint={ckpt}", f"out={tmp_path}/replayed.html", *common],
        tmp_path,
        ok=True,
    )
    assert "differs" not in p.stdout  # the replay of the file plays the same episodes the same way
    data = json.loads((tmp_path / "eval.json").read_text())
    assert len(data["episodes"]) == 10
    for name in ("played.html", "replayed.html"):
        page, requests, errors, _ = open_page(browser, str(tmp_path / name))
        assert requests == [] and errors == []
        assert page.query_selector('tr[data-key$="|val_5"][data-frames=yes]')
        check_page(page, data, tmp_path, with_frames=True)
        # the checkpoint's auxiliary heads (no_map trained with all three) against their labels
        heads = page.eval_on_selector_all("#detail table.aux tbody tr", "trs => trs.map(t => t.dataset.head)")
        assert sorted(heads) == ["direction", "distance", "observed"]
        assert not page.query_selector("#detail .map-panel")  # no_map reads no map
        assert errors == []
