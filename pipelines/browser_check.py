"""Screenshots of a report and of recordings in a real browser, for the docs.

Opens, in Debian's Chromium (headless; WebGL through SwiftShader) driven by Playwright:

- ``--report DIR``: ``DIR/report.html`` at 1280 and 800 px wide, the whole page;
- ``--recording RRD`` (repeatable, ``NAME=PATH`` names the picture, ``RUN/recording.rrd@N`` opens a
  run's recording at trial N as ``prune-eval view RUN --trial N`` does): each recording in rerun's
  web viewer, served by the venv's ``rerun --serve-web --bind 127.0.0.1`` as ``prune-eval view``
  prints it.

It checks what it shows: the report's tables are all there and none is wider than the page
without its scroll box; each viewer page got a canvas and drew something other than the loading
screen (the share of non-background pixels). Pictures go to ``--out`` as PNG.

Needs Debian's ``chromium`` and ``pip install playwright`` (no browser download: Playwright drives
``/usr/bin/chromium``); neither is a dependency of the toolchain.

Usage::

    python pipelines/browser_check.py --report reports/now --recording trial3=runs/latest/recording.rrd@3 \\
        --recording view=tree.rrd --out docs/img
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
# the flags this machine needs: no sandbox as root, no background traffic on a closed network, and
# software WebGL (SwiftShader) for the viewer
ARGS = ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist"]
SECTIONS = ("Provenance", "Per method", "Failures", "Per tree", "Per base pose", "Failed trials", "Runs")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _drawn_share(png: Path) -> float:
    """Share of pixels that differ from the page's most common colour (the background)."""
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
    values, counts = np.unique(a, axis=0, return_counts=True)
    background = values[counts.argmax()]
    return float((np.abs(a.astype(int) - background).sum(axis=1) > 24).mean())


def shoot_report(browser, report: Path, out: Path) -> list[str]:
    problems = []
    for width in (1280, 800):
        page = browser.new_page(viewport={"width": width, "height": 900})
        page.goto((report / "report.html").resolve().as_uri())
        headings = page.locator("h2").all_inner_texts()
        missing = [s for s in SECTIONS if s not in headings]
        if missing:
            problems.append(f"report at {width} px lacks {missing}")
        # a table wider than the page must sit in its scroll box, never stretch the page
        page_width = page.evaluate("document.documentElement.scrollWidth")
        if page_width > width + 1:
            problems.append(f"report at {width} px is {page_width} px wide")
        path = out / f"report_{width}px.png"
        page.screenshot(path=str(path), full_page=True)
        print(f"{path}: {len(headings)} sections, page {page_width} px wide")
        page.close()
    return problems


def shoot_recording(browser, name: str, rrd: Path, trial: int | None, out: Path, wait_s: float) -> list[str]:
    rerun = Path(sys.executable).parent / "rerun"
    grpc, web = _free_port(), _free_port()
    files = [str(rrd)]
    if trial is not None:  # as prune-eval view --trial N opens it: the run's recording made to open there
        from prune_eval.runner import write_run_recording

        at = Path(tempfile.mkdtemp()) / f"trial{trial}.rrd"
        files = [str(write_run_recording(rrd.parent.resolve(), at, open_at=trial))]
    server = subprocess.Popen([str(rerun), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                               "--web-viewer-port", str(web), "--renderer", "webgl", *files],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        url = f"http://127.0.0.1:{web}/"
        for _ in range(100):
            try:
                urllib.request.urlopen(url, timeout=1)
                break
            except OSError:
                time.sleep(0.2)
        page = browser.new_page(viewport={"width": 1400, "height": 860})
        page.goto(f"{url}?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy&renderer=webgl")
        page.wait_for_selector("canvas", timeout=60_000)
        time.sleep(wait_s)  # the viewer streams the recording and draws it; nothing in the page says when
        path = out / f"{name}.png"
        page.screenshot(path=str(path), timeout=180_000)  # software WebGL: a large cloud takes a while
        page.close()
    finally:
        # the venv's rerun starts the viewer binary as a child: stop the whole group
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=10)
    share = _drawn_share(path)
    print(f"{path}: {share:.1%} of the pixels drawn")
    return [] if share > 0.05 else [f"{name}: the viewer drew nothing ({share:.1%} of the pixels)"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", type=Path, help="a report folder (prune-eval report's output)")
    ap.add_argument("--recording", action="append", default=[], help="NAME=PATH[@TRIAL] of a .rrd (repeatable)")
    ap.add_argument("--out", type=Path, required=True, help="folder for the PNG files (exists)")
    ap.add_argument("--wait", type=float, default=25.0, help="seconds the viewer gets to draw [default: 25]")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    problems: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        if args.report:
            problems += shoot_report(browser, args.report, args.out)
        for spec in args.recording:
            name, _, rest = spec.rpartition("=")
            path, _, trial = rest.partition("@")
            problems += shoot_recording(browser, name or Path(path).stem, Path(path), int(trial) if trial else None,
                                        args.out, args.wait)
        browser.close()
    for line in problems:
        print(f"problem: {line}", file=sys.stderr)
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
