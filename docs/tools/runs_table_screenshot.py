"""Screenshot of mlflow's runs table for the README (a documentation tool, not part of multion).

Starts ``mlflow ui`` on a copy of the store (so that running jobs keep their sqlite file to
themselves), opens the experiment's runs table in headless Chromium through playwright, shows
the headline metrics as columns, expands every sweep's child runs, and saves a PNG.

Needs ``pip install playwright`` and a Chromium binary (Debian: ``apt-get install chromium``;
playwright's own browser download is not needed)::

    python docs/tools/runs_table_screenshot.py --store /work/runs/mlruns --experiment multion \
        --out docs/mlflow_runs_table.png
"""

from __future__ import annotations

import argparse
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

METRICS = ["eval/success", "eval/spl", "train/success"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(url: str, timeout: float = 120.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            urllib.request.urlopen(url, timeout=5)
            return
        except OSError:
            time.sleep(1.0)
    raise SystemExit(f"mlflow ui did not answer at {url} within {timeout:.0f} s")


def experiment_id(store: Path, name: str) -> str:
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{store / 'mlflow.db'}")
    exp = client.get_experiment_by_name(name)
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise SystemExit(f"no experiment {name!r} in {store}; experiments there: {', '.join(names)}")
    return exp.experiment_id


def shoot(url: str, out: Path, metrics, chromium: str, width: int, height: int) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(url)
        page.get_by_role("button", name="Columns").wait_for(timeout=60_000)
        time.sleep(3)
        for label in ("Close", "close"):  # the assistant side panel, where there is one
            try:
                page.locator(f"button[aria-label*='{label}']").last.click(timeout=1500)
                break
            except Exception:
                pass
        page.get_by_role("button", name="Columns").click()
        search = page.get_by_placeholder("Search columns")

        def node(title):  # a row of the column chooser's tree (an antd Tree with checkboxes)
            exact = re.compile(f"^{re.escape(title)}$")
            return page.locator("[class*='tree-treenode']",
                                has=page.locator("[class*='tree-title']", has_text=exact))

        def set_checked(title, on):
            row = node(title)
            if not row.count():
                return False
            checked = "checkbox-checked" in (row.first.get_attribute("class") or "")
            if checked != on:
                row.first.locator("[class*='tree-checkbox']").first.click()
                time.sleep(0.3)
            return True

        for attr in ("Dataset", "Source", "Models"):  # columns that say nothing here
            set_checked(attr, False)
        for m in metrics:
            search.fill(m)
            time.sleep(0.8)
            if not set_checked(m, True):
                raise SystemExit(f"no metric column {m!r} in the runs table")
        search.fill("")
        page.keyboard.press("Escape")
        time.sleep(1)
        # expand every parent (sweep) row: its +/- toggle in the run-name cell (child rows have none)
        toggles = page.locator("button[data-component-id*='runnamecellrenderer']")
        for i in range(toggles.count()):
            toggles.nth(i).click()
            time.sleep(0.7)
        time.sleep(2)
        page.screenshot(path=str(out), full_page=True)
        browser.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True, help="an mlflow store folder (with mlflow.db)")
    ap.add_argument("--experiment", default="multion")
    ap.add_argument("--out", type=Path, default=Path("docs/mlflow_runs_table.png"))
    ap.add_argument("--metrics", nargs="+", default=METRICS)
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    ap.add_argument("--size", type=int, nargs=2, default=(1500, 700), metavar=("W", "H"))
    args = ap.parse_args()
    if not (args.store / "mlflow.db").is_file():
        raise SystemExit(f"{args.store}: no mlflow.db there (tracking.uri of the runs)")
    with tempfile.TemporaryDirectory(prefix="multion-shot-") as tmp:
        store = Path(tmp) / "mlruns"
        store.mkdir()
        shutil.copy2(args.store / "mlflow.db", store / "mlflow.db")
        eid = experiment_id(store, args.experiment)
        port = free_port()
        ui = subprocess.Popen([sys.executable, "-m", "mlflow", "ui", "--backend-store-uri",
                               f"sqlite:///{store / 'mlflow.db'}", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_for(f"http://127.0.0.1:{port}/health")
            shoot(f"http://127.0.0.1:{port}/#/experiments/{eid}/runs", args.out, args.metrics, args.chromium,
                  *args.size)
        finally:
            ui.terminate()
            ui.wait(30)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
