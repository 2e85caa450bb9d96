"""Make the README's pictures with the project's own code: the app in headless Chromium
(browsing, labelling, fixing a failed run with a polygon carried on to the frames after it,
the keyboard help, planning), example masks (auto label vs ground truth, breadcrumbs coloured
by drop time), and the bundled planner on held-out two-object scenes, each object named in
turn.

    python apps/make_screenshots.py --out docs/images
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from browser import canvas_box, chromium, running_app, wait_shown  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def example_masks(ws, out: Path) -> None:
    from ventura_viz.app.render import MASK_COLOURS, Layers, blend_mask, compose
    from ventura_viz.rerun_log import crumbs_at

    tiles = []
    for row in ws.store.recordings()[:3]:
        rec = ws.open_recording(row.id)
        crumbs = ws.store.latest_track_set(row.id).crumbs
        for f in (len(rec) // 5, len(rec) // 2):
            auto = ws.store.get_mask(row.id, f, "auto")[0]
            gt = ws.store.get_mask(row.id, f, "ground_truth")[0]
            pos, col, trails = crumbs_at(crumbs, f, len(rec))
            img = compose(rec.frame(f), Layers(), masks={"auto": auto}, crumbs=(pos, col),
                          trails=trails, scale=1)
            cnts, _ = cv2.findContours(gt.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, cnts, -1, MASK_COLOURS["ground_truth"], 2, cv2.LINE_AA)
            tiles.append(img)
    rows = [np.hstack(tiles[i:i + 3]) for i in range(0, len(tiles), 3)]
    cv2.imwrite(str(out / "example_masks.png"), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))


def instruction_following(out: Path, seeds=(0, 3, 7)) -> None:
    """Rows of held-out probe scenes: the frame, then the plan for each object named in turn
    (likelihood heat map, binary plan outlined, the named object ringed)."""
    import torch

    from ventura_viz.app.render import MASK_COLOURS, blend_heat
    from ventura_viz.system import load_system
    from ventura_viz.evaluation.probe import make_scene

    system = load_system()
    g = system.planner.default_guidance
    rows = []
    for s in seeds:
        sc = make_scene(s)
        tiles = [sc.image.copy()]
        for o, (u, v) in zip(sc.objects, sc.foot_px):
            text = f"go to the {o.name}"
            plan = system.planner(sc.image, text, guidance=g,
                                  generator=torch.Generator().manual_seed(s))
            img = sc.image.copy()
            blend_heat(img, plan.likelihood, 0.6)
            cnts, _ = cv2.findContours(plan.mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, cnts, -1, MASK_COLOURS["predicted"], 2, cv2.LINE_AA)
            cv2.circle(img, (round(u), round(v) - 12), 16, (255, 255, 255), 1, cv2.LINE_AA)
            img[:26] = (img[:26] * 0.35).astype(np.uint8)  # a dark band under the caption
            cv2.putText(img, f'"{text}"', (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        rows.append(np.hstack(tiles))
    cv2.imwrite(str(out / "instruction_following.png"),
                cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))


def fix_a_failed_run(page, ws, out: Path) -> None:
    """The labeller's how-to in pictures: the first failed frame of the second recording, its
    path outlined (P, clicks), the fix carried on (Enter), a carried frame, the help (H)."""
    from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC

    viewport = {"width": 1500, "height": 900}
    row = ws.store.recordings()[1]
    table = ws.store.mask_table(row.id)["auto"]
    failed = sorted(f for f, m in table.items() if not m["success"])
    if not failed:
        return
    f = failed[0]
    page.get_by_role("tab", name="Browse").click()
    page.locator("label:visible", has_text="Recording").first.locator(
        "xpath=following::input[not(@type='hidden')][1]").click()
    page.get_by_role("option", name=f"{row.id}: {row.name}").click()
    wait_shown(page, "frame ")
    box = page.locator("label:visible", has_text="Frame").first.locator(
        "xpath=following::input[not(@type='hidden')][1]")
    box.fill(str(f))
    box.press("Enter")
    wait_shown(page, f"frame {f} ")
    page.get_by_role("tab", name="Label").click()
    time.sleep(1.0)
    x0, y0, x1, y1 = canvas_box(page, viewport)
    gt = ws.open_recording(row.id).channels[GROUND_TRUTH_MASK_TOPIC].get(f)[:, :, 0] > 127
    cnts, _ = cv2.findContours(gt.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    poly = cv2.approxPolyDP(max(cnts, key=cv2.contourArea), 2.0, True)[:, 0][:8]
    page.mouse.click(12, viewport["height"] - 12)
    page.keyboard.press("p")
    time.sleep(0.5)
    sx, sy = (x1 - x0) / row.width, (y1 - y0) / row.height
    for u, v in poly:
        u, v = min(max(u, 0.5), row.width - 1.5), min(max(v, 0.5), row.height - 1.5)
        page.mouse.click(x0 + (u + 0.5) * sx, y0 + (v + 0.5) * sy)
        time.sleep(0.5)
    time.sleep(0.8)
    page.screenshot(path=str(out / "app_polygon.png"))
    page.keyboard.press("Enter")
    deadline = time.time() + 60
    while time.time() < deadline and not ws.store.mask_table(row.id)["propagated"]:
        time.sleep(0.3)
    time.sleep(1.0)
    page.mouse.click(12, viewport["height"] - 12)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    wait_shown(page, f"frame {f + 3} ")
    time.sleep(1.5)
    page.screenshot(path=str(out / "app_propagated.png"))
    page.keyboard.press("h")
    time.sleep(1.2)
    page.screenshot(path=str(out / "app_help.png"))
    page.keyboard.press("h")
    time.sleep(0.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--data", type=Path, default=ROOT / "sample_data")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    instruction_following(args.out)
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.store import Workspace

    with tempfile.TemporaryDirectory() as tmp:
        ws = Workspace(Path(tmp) / "ws")
        files = sorted(args.data.glob("*.mcap"))[:4]
        for f in files:
            autolabel_recording(ws, f, AutolabelConfig())
        example_masks(ws, args.out)
        with running_app(ws.root) as (url, _), chromium() as browser:
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            page.goto(url)
            wait_shown(page, "frame 0 ")
            box = page.locator("label:visible", has_text="Frame").first.locator(
                "xpath=following::input[not(@type='hidden')][1]")
            box.fill("60")
            box.press("Enter")
            wait_shown(page, "frame 60 ")
            time.sleep(1.5)
            page.screenshot(path=str(args.out / "app_browse.png"))
            page.get_by_role("tab", name="Label").click()
            time.sleep(0.8)
            page.screenshot(path=str(args.out / "app_label.png"))
            fix_a_failed_run(page, ws, args.out)
            page.get_by_role("tab", name="Plan").click()
            time.sleep(0.5)
            page.get_by_role("button", name="Plan", exact=True).click()
            page.wait_for_function("""() => [...document.querySelectorAll('input')].some(
                i => i.value && i.value.startsWith('planned frame'))""", timeout=120000)
            time.sleep(1.5)
            page.screenshot(path=str(args.out / "app_plan.png"))
    print(f"wrote screenshots to {args.out}")


if __name__ == "__main__":
    main()
