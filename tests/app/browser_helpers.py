"""Start the real app (the console script) and drive its GUI in a browser page."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

# The browser flags and port helper are shared with the screenshot script and the benchmarks.
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "apps"))
from browser import CHROMIUM_ARGS, free_port  # noqa: E402,F401


class AppProcess:
    def __init__(self, workspace: Path, paths: list[Path] = (), extra: list[str] = (),
                 env: dict | None = None):
        self.workspace, self.paths, self.extra = workspace, list(paths), list(extra)
        self.env = env
        self.port = free_port()
        self.proc = None

    def start(self) -> "AppProcess":
        exe = Path(sys.executable).with_name("ventura-viz")
        self.proc = subprocess.Popen(
            [str(exe), "app", *map(str, self.paths), "-w", str(self.workspace), "--port",
             str(self.port), *self.extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=self.env)
        deadline = time.time() + 120
        self.startup_lines = []
        while time.time() < deadline:
            line = self.proc.stdout.readline()
            self.startup_lines.append(line)
            if "ventura-viz app: http" in line:
                self.url = line.split()[2]
                return self
            if self.proc.poll() is not None:
                raise RuntimeError("app exited:\n" + self.proc.stdout.read())
        raise RuntimeError("app did not start")

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def wait_until(cond, timeout: float = 20, what: str = "condition") -> None:
    """Poll `cond` until it holds (a loaded machine is slower than a fixed sleep assumes)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if cond():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


class Page:
    """Helpers for viser's GUI: inputs are found by their label text."""

    def __init__(self, page):
        self.page = page

    def goto(self, url: str) -> None:
        self.page.goto(url)
        self.wait_text_input("Shown", "frame", timeout=60)

    def label(self, label: str):
        """The visible label whose whole text is `label` (has_text alone matches substrings)."""
        return self.page.locator("label:visible").filter(
            has_text=re.compile(rf"^\s*{re.escape(label)}\s*$")).first

    def input(self, label: str):
        return self.label(label).locator("xpath=following::input[not(@type='hidden')][1]")

    def textarea(self, label: str):
        return self.label(label).locator("xpath=following::textarea[1]")

    def value(self, label: str) -> str:
        return self.input(label).input_value()

    def wait_text_input(self, label: str, needle: str, timeout: float = 30) -> str:
        deadline = time.time() + timeout
        last = ""
        while time.time() < deadline:
            try:
                last = self.value(label)
                if needle in last:
                    return last
            except Exception:  # not rendered yet
                pass
            time.sleep(0.1)
        raise AssertionError(f"{label!r} never showed {needle!r} (last: {last!r})")

    def choose(self, label: str, option: str) -> None:
        """Pick `option` in the dropdown labelled `label` (a Mantine select: a listbox)."""
        self.input(label).click()
        self.page.get_by_role("option", name=option, exact=True).click()
        time.sleep(0.3)

    def set_number(self, label: str, value) -> None:
        box = self.input(label)
        box.fill(str(value))
        box.press("Enter")
        box.press("Tab")  # number inputs commit on blur
        time.sleep(0.4)

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name).click()
        time.sleep(0.3)

    def button(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).first.click()
        time.sleep(0.3)


def click_vertices(page, ui: "Page", points, start: int = 0, settle: float = 5.0) -> None:
    """Click polygon vertices at page `points`, each once the last one has landed. viser's
    client drops a click that follows another too closely, and on a loaded machine now and
    then one more: a click whose vertex has not appeared after `settle` seconds is made
    again (a click is not that late unless lost)."""
    n = start
    for x, y in points:
        for _attempt in range(3):
            page.mouse.click(x, y)
            deadline = time.time() + settle
            while time.time() < deadline:
                try:
                    if f": {n + 1} vertices" in ui.value("Tool"):
                        break
                except Exception:  # the panel is re-rendering
                    pass
                time.sleep(0.1)
            else:
                continue
            break
        n += 1
        time.sleep(0.3)
