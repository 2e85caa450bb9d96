"""A scripted labeller reviews a sample recording end to end in the real app and a real browser
(headless Chromium), fixing its run of failed auto labels, twice in the same run:

- the workbench: watch the recording play (Space), accept every usable frame at once, F to the
  next unfixed failed frame, a polygon (P, clicks, Enter) carried on to the failed frames after
  it, watch the carried run play, a further keyframe wherever a carried mask is wrong (reached
  by clicking the status strip), Shift+Y to accept the run, N to reject a frame with no path;
- the click-only path, as before the workbench: the mouse and the number fields only, no keys,
  no carrying on ("Carry fixes on" unticked): watch it play (Play), accept the runs of good
  frames with Accept range, then type each failed frame's number, Add, its polygon, Apply, and
  accept those with Accept range; frames with no path left are rejected with Reject range.

Both watch every frame once, by playback. The labeller's "eye" is the recording's ground-truth
mask: a frame's label is good when its IoU with the ground truth is at least `--iou` (or both
are nearly empty: no path left); a polygon is the ground truth's outline simplified to at most
`--max-vertices` vertices. An action is one click, one key press or one number typed.

Keys: actions, wall_s, actions_per_frame, keyframe_edits (in the failed run), click_only_actions,
click_only_wall_s, click_only_actions_per_frame, actions_ratio (click-only / workbench; target
>= 3), failed_run (first, last, frames), fixed_iou_median (labels of the failed run after the
workbench session against the ground truth, frames with a path), exported / left_out of an
export of the accepted frames after each session.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "apps"))
sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402
from browser import canvas_box, chromium, running_app, wait_shown  # noqa: E402

EMPTY_PX = 120   # a mask this small is "no path left"


class Labeller:
    def __init__(self, page, ws, row, gt, viewport, iou: float, max_vertices: int):
        self.page, self.ws, self.row, self.gt = page, ws, row, gt
        self.viewport, self.iou, self.max_vertices = viewport, iou, max_vertices
        self.actions = 0
        self.box = None

    # -- what the labeller sees ------------------------------------------------------------------
    def truth(self, f: int) -> np.ndarray:
        return self.gt.get(f)[:, :, 0] > 127

    def label(self, f: int) -> np.ndarray:
        got = self.ws.store.get_mask(self.row.id, f)
        return got[0] if got is not None else np.zeros((self.row.height, self.row.width), bool)

    def state(self, f: int) -> str:
        t = self.ws.store.mask_table(self.row.id)
        if f in t["edited"]:
            return "edited"
        if f in t["propagated"]:
            return "propagated"
        a = t["auto"].get(f)
        return "failed" if a is None or not a["success"] else "ok"

    def good(self, f: int) -> bool:
        if self.state(f) == "failed":
            return False
        lab, tru = self.label(f), self.truth(f)
        if tru.sum() < EMPTY_PX:
            return lab.sum() < EMPTY_PX + tru.sum()
        inter, union = (lab & tru).sum(), (lab | tru).sum()
        return union > 0 and inter / union >= self.iou

    def polygon(self, f: int) -> list[tuple[float, float]]:
        m = self.truth(f).astype(np.uint8)
        cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(cnts, key=cv2.contourArea)
        eps = 1.0
        poly = cv2.approxPolyDP(c, eps, True)
        while len(poly) > self.max_vertices:
            eps *= 1.4
            poly = cv2.approxPolyDP(c, eps, True)
        return [(float(x), float(y)) for x, y in poly[:, 0]]

    # -- hands -----------------------------------------------------------------------------------
    def frame(self) -> int:
        for box in self.page.locator("input").all():
            try:
                v = box.input_value()
            except Exception:
                continue
            if v.startswith("frame ") and "/" in v:
                return int(v.split()[1])
        raise RuntimeError("no frame shown")

    def wait_frame(self, f: int) -> None:
        wait_shown(self.page, f"frame {f} /")

    def key(self, k: str) -> None:
        self.page.keyboard.press(k)
        self.actions += 1

    def click_button(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).first.click()
        self.actions += 1

    def type_number(self, label: str, value: int) -> None:
        import re

        box = self.page.locator("label:visible").filter(
            has_text=re.compile(rf"^\s*{re.escape(label)}\s*$")).first.locator(
            "xpath=following::input[not(@type='hidden')][1]")
        box.fill(str(value))
        box.press("Enter")
        box.press("Tab")
        self.actions += 1
        time.sleep(0.3)

    def focus_scene(self) -> None:
        self.page.mouse.click(12, self.viewport["height"] - 12)   # not counted: no effect

    def click_polygon(self, poly) -> None:
        x0, y0, x1, y1 = self.box
        sx, sy = (x1 - x0) / self.row.width, (y1 - y0) / self.row.height
        for u, v in poly:
            # a vertex on the image's edge is clicked just inside it
            u = min(max(u, 0.5), self.row.width - 1.5)
            v = min(max(v, 0.5), self.row.height - 1.5)
            self.page.mouse.click(x0 + (u + 0.5) * sx, y0 + (v + 0.5) * sy)
            self.actions += 1
            time.sleep(0.5)   # viser's client can drop a click that follows another closely

    def wait_store(self, cond, timeout: float = 90.0) -> None:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if cond():
                return
            time.sleep(0.15)
        shot = Path(tempfile.gettempdir()) / "review_session_failure.png"
        self.page.screenshot(path=str(shot))
        raise RuntimeError(f"the app did not write what was asked (screenshot: {shot})")


def watch(lab: Labeller, start: int, last: int) -> None:
    """Play from `start` to the end, looking at every frame as it passes (the eye reads each
    shown frame's label; playback stops by itself at the last frame)."""
    if start < last:
        lab.wait_frame(last)


def workbench_session(lab: Labeller, last: int, failed: set[int]) -> int:
    """Watch the recording play (Space), accept every usable frame at once, then fix the failed
    runs: F to the next unfixed failed frame, a polygon (P, clicks, Enter) carried on to the
    frames after it, watch the carried run play, a further keyframe where it is wrong (clicking
    the status strip to get there), Shift+Y to accept the run; N rejects a frame with no path
    left. Returns the keyframe edits made inside the failed run."""
    store, rid = lab.ws.store, lab.row.id
    page = lab.page
    lab.focus_scene()
    lab.key("Space")
    watch(lab, 0, last)
    page.get_by_role("tab", name="Label").click()
    time.sleep(0.3)
    lab.click_button("Accept auto-ok frames in range")   # the range is the whole recording
    lab.wait_store(lambda: (store.review_status(rid, lab.row.frames) == "accepted").sum() > 0)
    lab.focus_scene()
    edits = 0
    while True:
        before = lab.frame()
        lab.key("f")
        time.sleep(0.8)
        f = lab.frame()
        if f == before and lab.state(f) != "failed":
            break                                  # nothing failed is left unfixed
        if lab.truth(f).sum() < EMPTY_PX:
            lab.key("n")                           # no path left here: reject it
            lab.wait_store(lambda: store.review_status(rid, lab.row.frames)[f] == "rejected")
            continue
        fix(lab, f)
        edits += f in failed
        # watch the carried run; a wrong frame becomes a keyframe too
        while True:
            run_end = f
            while run_end + 1 <= last and lab.state(run_end + 1) == "propagated":
                run_end += 1
            if run_end > f:
                lab.key("Space")
                watch(lab, f, last)
            bad = next((g for g in range(f + 1, run_end + 1) if not lab.good(g)), None)
            if bad is None:
                break
            seek(lab, bad)
            fix(lab, bad)
            edits += bad in failed
            f = bad
        lab.key("Shift+Y")                         # accept the fixed run
        lab.wait_store(lambda: store.review_status(rid, lab.row.frames)[f] == "accepted")
    return edits


def fix(lab: Labeller, f: int) -> None:
    store, rid = lab.ws.store, lab.row.id
    n_hist = len(store.history(rid, limit=1000))
    lab.key("p")
    time.sleep(0.3)
    lab.click_polygon(lab.polygon(f))
    lab.key("Enter")
    lab.wait_store(lambda: f in store.mask_table(rid)["edited"])
    if f + 1 < lab.row.frames and lab.state(f + 1) in ("failed", "propagated"):
        # carried on in the background: wait for that history entry
        lab.wait_store(lambda: len(store.history(rid, limit=1000)) >= n_hist + 2)
    time.sleep(0.5)


def seek(lab: Labeller, f: int) -> None:
    """Click the status strip at frame `f`."""
    from ventura_viz.app.canvas import CANVAS_HEIGHT, STRIP_GAP, STRIP_HEIGHT

    x0, y0, x1, y1 = lab.box
    y = y1 + (STRIP_GAP + STRIP_HEIGHT / 2) / CANVAS_HEIGHT * (y1 - y0)
    lab.page.mouse.click(x0 + (f + 0.5) / lab.row.frames * (x1 - x0), y)
    lab.actions += 1
    deadline = time.time() + 10
    while time.time() < deadline and abs(lab.frame() - f) > 1:
        time.sleep(0.1)
    if lab.frame() != f:           # a frame is a few pixels wide: one arrow press more
        lab.key("ArrowRight" if lab.frame() < f else "ArrowLeft")
        lab.wait_frame(f)
    lab.focus_scene()


def click_only_session(lab: Labeller, last: int, failed: list[int]) -> None:
    """As before the workbench: watch the recording play (the Play button), accept the runs of
    good frames with Accept range (two numbers and a click), then for every failed frame type
    its number, click Add, its polygon, Apply, and accept those frames with Accept range; a run
    of frames with no path left is rejected with Reject range. No keys, no carrying on."""
    page = lab.page
    page.get_by_role("tab", name="Label").click()
    time.sleep(0.3)
    page.locator("label:visible").filter(has_text="Carry fixes on").first.click()
    lab.actions += 1
    lab.click_button("Play")
    watch(lab, 0, last)
    good = [f for f in range(last + 1) if lab.good(f)]

    def ranges(frames):
        out = []
        for f in frames:
            if out and f == out[-1][1] + 1:
                out[-1][1] = f
            else:
                out.append([f, f])
        return out

    def mark(frames, button: str) -> None:
        for a, b in ranges(frames):
            lab.type_number("Range from", a)
            lab.type_number("Range to", b)
            lab.click_button(button)
            time.sleep(0.3)

    mark(good, "Accept range")
    fixed, empty = [], []
    for f in failed:
        if lab.truth(f).sum() < EMPTY_PX:
            empty.append(f)
            continue
        lab.type_number("Frame", f)
        lab.wait_frame(f)
        lab.click_button("Add (P)")
        lab.click_polygon(lab.polygon(f))
        lab.click_button("Apply polygon (Enter)")
        lab.wait_store(lambda: f in lab.ws.store.mask_table(lab.row.id)["edited"])
        fixed.append(f)
    mark(fixed, "Accept range")
    mark(empty, "Reject range")


def export_counts(ws) -> dict:
    from ventura_viz.datasets.export import ExportOptions, export_dataset

    out = ws.inside("bench-export", ws.exports_dir)
    res = export_dataset(ws, out, ExportOptions(statuses=("accepted",)), overwrite=True)
    shutil.rmtree(out, ignore_errors=True)
    return {"exported": res.samples, "left_out": sum(res.left_out.values())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--recording", type=Path,
                    default=ROOT / "sample_data" / "episode_001_object_goal.mcap")
    ap.add_argument("--iou", type=float, default=0.6, help="a good label's IoU with the truth")
    ap.add_argument("--max-vertices", type=int, default=8)
    ap.add_argument("--viewport", default="1500x900")
    args = ap.parse_args()

    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.store import Workspace
    from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC

    vw, vh = map(int, args.viewport.split("x"))
    viewport = {"width": vw, "height": vh}
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp, chromium() as browser:
        template = Path(tmp) / "template"
        ws = Workspace(template)
        autolabel_recording(ws, args.recording, AutolabelConfig())
        row = ws.store.recordings()[0]
        table = ws.store.mask_table(row.id)["auto"]
        failed = sorted(f for f, m in table.items() if not m["success"])
        runs, start = [], None
        for f in failed:
            if start is None or f != runs[-1][1] + 1:
                runs.append([f, f])
            else:
                runs[-1][1] = f
            start = f
        longest = max(runs, key=lambda r: r[1] - r[0]) if runs else [0, -1]
        result["failed_run"] = [longest[0], longest[1], longest[1] - longest[0] + 1]
        ws.store.close()
        last = row.frames - 1
        for path in ("workbench", "click_only"):
            root = Path(tmp) / path
            shutil.copytree(template, root)
            ws = Workspace(root)
            rec = ws.open_recording(row.id)
            gt = rec.channels[GROUND_TRUTH_MASK_TOPIC]
            with running_app(ws.root, "--no-autolabel") as (url, _):
                page = browser.new_page(viewport=viewport)
                page.goto(url)
                wait_shown(page, "frame 0 /")
                time.sleep(1.5)
                lab = Labeller(page, ws, row, gt, viewport, args.iou, args.max_vertices)
                lab.box = canvas_box(page, viewport)
                t0 = time.perf_counter()
                if path == "workbench":
                    edits = workbench_session(lab, last, set(failed))
                else:
                    click_only_session(lab, last, failed)
                wall = time.perf_counter() - t0
                page.close()
            prefix = "" if path == "workbench" else "click_only_"
            result[f"{prefix}actions"] = lab.actions
            result[f"{prefix}wall_s"] = round(wall, 1)
            result[f"{prefix}actions_per_frame"] = round(lab.actions / row.frames, 3)
            counts = export_counts(ws)
            result[f"{prefix}exported"] = counts["exported"]
            result[f"{prefix}left_out"] = counts["left_out"]
            if path == "workbench":
                result["keyframe_edits"] = edits
                ious = []
                for f in range(longest[0], longest[1] + 1):
                    tru = lab.truth(f)
                    if tru.sum() >= EMPTY_PX:
                        got = lab.label(f)
                        ious.append((got & tru).sum() / max((got | tru).sum(), 1))
                result["fixed_iou_median"] = round(float(np.median(ious)), 3) if ious else None
                result["fixed_frames_with_a_path"] = len(ious)
            ws.store.close()
    result["frames"] = row.frames
    result["actions_ratio"] = round(result["click_only_actions"] / max(result["actions"], 1), 2)
    result.update(target_actions_ratio=3.0, target_keyframe_edits=3)
    emit(result, args, recording=str(args.recording))


if __name__ == "__main__":
    main()
