"""Shared by the screenshot script and the latency benchmark: start the app, open Chromium."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running_app(workspace: Path, *args: str):
    """Start `ventura-viz app` on a free loopback port; yields (url, process)."""
    exe = Path(sys.executable).with_name("ventura-viz")
    port = free_port()
    proc = subprocess.Popen([str(exe), "app", *args, "-w", str(workspace), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 300
        url = None
        while time.time() < deadline:
            line = proc.stdout.readline()
            if "ventura-viz app: http" in line:
                url = line.split()[2]
                break
            if proc.poll() is not None:
                raise RuntimeError("app exited: " + proc.stdout.read())
        if url is None:
            raise RuntimeError("app did not start")
        yield url, proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@contextmanager
def chromium():
    from playwright.sync_api import sync_playwright

    exe = shutil.which("chromium")
    if exe is None:
        raise SystemExit("Debian chromium is needed: make setup installs it")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def wait_shown(page, needle: str, timeout_ms: int = 60000) -> None:
    """Wait until the app's 'Shown' field contains `needle` (checked every animation frame)."""
    page.wait_for_function(
        """(needle) => [...document.querySelectorAll('input')].some(
               i => i.value && i.value.includes(needle) && i.value.startsWith('frame '))""",
        arg=needle, polling="raf", timeout=timeout_ms)


def canvas_box(page, viewport: dict, timeout_s: float = 60.0) -> tuple[int, int, int, int]:
    """Screen box (x0, y0, x1, y1) of the app's image canvas, measured from a screenshot: the
    app fits the canvas left of the control panel with the status strip under it; the box is
    the longest run of non-white rows (the strip is a separate, thin run). The frame can be
    shown in the GUI's text before the canvas paints it (a busy machine): screenshots are
    taken until it is there."""
    import io
    import time

    import numpy as np
    from PIL import Image

    deadline = time.time() + timeout_s
    while True:
        img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
        nonwhite = np.abs(img - 255).sum(axis=2) > 30
        band = nonwhite[:, int(viewport["width"] * 0.25): int(viewport["width"] * 0.45)]
        full = band.mean(axis=1) > 0.9
        runs, start = [], None
        for y, on in enumerate(np.append(full, False)):
            if on and start is None:
                start = y
            elif not on and start is not None:
                runs.append((start, y - 1))
                start = None
        if runs and max(b - a for a, b in runs) > 0.2 * viewport["height"]:   # not the strip
            break
        if time.time() > deadline:
            raise AssertionError(f"the app's image canvas was not drawn within {timeout_s:.0f} s")
        time.sleep(0.5)
    y0, y1 = max(runs, key=lambda r: r[1] - r[0])
    cols = np.nonzero(nonwhite[y0:y1, : int(viewport["width"] * 0.7)].mean(axis=0) > 0.9)[0]
    return int(cols.min()), int(y0), int(cols.max()), int(y1)
