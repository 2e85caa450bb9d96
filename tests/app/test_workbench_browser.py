"""The labeller's workbench in a real browser: every keyboard shortcut, a failed run fixed by a
keyframe carried on and undone, the status strip seeking, the view kept flat."""

from __future__ import annotations

import time

import numpy as np
import pytest

from browser_helpers import AppProcess, Page, click_vertices, wait_until
from test_app_browser import VIEWPORT, canvas_box

from ventura_viz.app.canvas import CANVAS_HEIGHT, STRIP_GAP, STRIP_HEIGHT
from ventura_viz.app.hotkeys import HOTKEYS

pytestmark = pytest.mark.browser


@pytest.fixture
def app(labelled_workspace):
    a = AppProcess(labelled_workspace.root).start()
    yield a
    a.stop()


class Keys:
    """Presses shortcuts with the focus on the scene (a shortcut typed into a text field is
    text, as it should be). Records which actions were pressed."""

    def __init__(self, page):
        self.page, self.used = page, set()

    def focus(self) -> None:
        self.page.mouse.click(12, VIEWPORT["height"] - 12)   # empty scene, no input

    def press(self, action: str, pause: float = 0.6) -> None:
        hk = next(h for h in HOTKEYS if h.action == action)
        names = {"arrowleft": "ArrowLeft", "arrowright": "ArrowRight", "space": " ",
                 "enter": "Enter", "escape": "Escape", "backspace": "Backspace",
                 "home": "Home"}
        key = names.get(hk.key, hk.key.lower())
        mods = {None: "", "shift": "Shift+", "cmd/ctrl": "Control+",
                "cmd/ctrl+shift": "Control+Shift+"}[hk.modifier]
        if key == " ":
            key = "Space"
        self.page.keyboard.press(mods + key)
        self.used.add(action)
        time.sleep(pause)


def frame_of(ui: Page) -> int:
    return int(ui.value("Shown").split()[1])


def wait_frame(ui: Page, f: int, timeout: float = 15) -> None:
    ui.wait_text_input("Shown", f"frame {f} /", timeout=timeout)


def wait_last_action(ui: Page, needle: str, timeout: float = 60) -> None:
    wait_until(lambda: needle in ui.textarea("Last action").input_value(), timeout=timeout,
               what=f"'Last action' showing {needle!r}")


def strip_point(box, frac: float) -> tuple[float, float]:
    x0, y0, x1, y1 = box
    h = y1 - y0
    y = y1 + (STRIP_GAP + STRIP_HEIGHT / 2) / CANVAS_HEIGHT * h
    return x0 + frac * (x1 - x0), y


def test_every_hotkey(app, browser, labelled_workspace):
    store = labelled_workspace.store
    row = store.recordings()[0]
    failed = sorted(f for f, m in store.mask_table(row.id)["auto"].items() if not m["success"])
    assert len(failed) >= 20, "the test recording should end in a run of failed frames"
    page = browser.new_page(viewport=VIEWPORT)
    ui = Page(page)
    ui.goto(app.url)
    wait_frame(ui, 0)
    k = Keys(page)
    k.focus()
    canvas_box(page)   # painted (the frame's number can come first on a busy machine)
    shot0 = page.screenshot()

    # frames
    k.press("next"); wait_frame(ui, 1)
    k.press("forward10"); wait_frame(ui, 11)
    k.press("back10"); wait_frame(ui, 1)
    k.press("prev"); wait_frame(ui, 0)
    k.press("play", pause=2.0)
    k.press("play", pause=0.5)
    stopped = frame_of(ui)
    assert stopped > 0
    time.sleep(1.0)
    assert frame_of(ui) == stopped, "a second Space pauses"
    k.press("prev"); k.press("prev")
    wait_frame(ui, max(stopped - 2, 0))
    # the arrow keys also orbit viser's camera: the view is put back flat once the orbit
    # stops (a short debounce, slower on a loaded machine: poll rather than sleep a fixed time).
    # The first screenshot shows frame 0: go back there without a key, since a later frame has
    # other pixels (and the further playback got, the more: a quiet machine plays faster)
    ui.set_number("Frame", 0)
    wait_frame(ui, 0)
    k.focus()
    flat0 = np.asarray(_png(shot0), float)
    wait_until(lambda: np.abs(np.asarray(_png(page.screenshot()), float) - flat0).mean() < 40,
               timeout=15, what="the view put back flat after the arrow-key orbit")

    # review: accept and reject move on
    at = frame_of(ui)
    k.press("accept"); wait_frame(ui, at + 1)
    k.press("reject"); wait_frame(ui, at + 2)
    status = store.review_status(row.id)
    assert status[at] == "accepted" and status[at + 1] == "rejected"
    k.press("undo")
    wait_until(lambda: store.review_status(row.id)[at + 1] == "unreviewed", what="undo")
    k.press("redo")
    wait_until(lambda: store.review_status(row.id)[at + 1] == "rejected", what="redo")
    k.press("next_unreviewed")
    assert store.review_status(row.id)[frame_of(ui)] == "unreviewed"

    # a failed frame: next failed goes there; accepting it asks first
    k.press("next_failed"); wait_frame(ui, failed[0])
    k.press("accept")
    page.get_by_text("Accept anyway").wait_for(timeout=10_000)
    page.get_by_role("button", name="Cancel").click()
    time.sleep(0.5)
    assert store.review_status(row.id)[failed[0]] == "unreviewed"

    # mask tools: polygon, vertex undo, cancel, subtract, apply (carried on), reset, again
    box = canvas_box(page)
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    ui.tab("Label")
    k.focus()
    k.press("add_polygon")
    ui.wait_text_input("Tool", "Add polygon")
    click_vertices(page, ui, [(x0 + fx * w, y0 + fy * h) for fx, fy in
                              ((0.4, 0.6), (0.6, 0.6), (0.75, 0.98), (0.25, 0.98), (0.5, 0.8))])
    ui.wait_text_input("Tool", "5 vertices")
    k.press("undo_vertex")
    ui.wait_text_input("Tool", "4 vertices")
    k.press("cancel_tool")
    ui.wait_text_input("Tool", "none")
    k.press("subtract_polygon")
    ui.wait_text_input("Tool", "Subtract polygon")
    k.press("add_polygon")
    click_vertices(page, ui, [(x0 + fx * w, y0 + fy * h) for fx, fy in
                              ((0.4, 0.6), (0.6, 0.6), (0.75, 0.98), (0.25, 0.98))])
    ui.wait_text_input("Tool", "4 vertices")
    k.press("apply_polygon")
    wait_until(lambda: failed[0] in store.mask_table(row.id)["edited"], what="the fix")
    wait_until(lambda: failed[1] in store.mask_table(row.id)["propagated"], timeout=60,
               what="the fix carried on")
    k.press("propagate", pause=1.0)
    wait_last_action(ui, "carried to")
    # an empty mask at the run's end (a fix carried past where the path leaves the view):
    # accepting the run says so (review: 28 empty masks were accepted without a word)
    store.set_mask(row.id, failed[-1], np.zeros((row.height, row.width), np.uint8))
    k.press("accept_propagated")
    wait_until(lambda: (store.review_status(row.id)[failed[0]:failed[-1] + 1]
                        == "accepted").all(), what="the fixed run accepted")
    page.get_by_text("Some accepted masks are empty").first.wait_for(timeout=10_000)
    said = page.get_by_text("have an empty mask").first.inner_text()
    assert f"..{failed[-1]})" in said, said
    ui.set_number("Frame", failed[0] + 3)
    wait_frame(ui, failed[0] + 3)
    k.focus()
    k.press("next_failed")   # nothing failed is left unfixed: a notification, no jump
    page.get_by_text("No failed (and not yet fixed) frame").first.wait_for(timeout=10_000)
    assert frame_of(ui) == failed[0] + 3
    # reset a keyframe: its carried masks go with it
    ui.set_number("Frame", failed[0])
    wait_frame(ui, failed[0])
    k.focus()
    k.press("reset_mask")
    wait_until(lambda: failed[0] not in store.mask_table(row.id)["edited"]
               and not store.mask_table(row.id)["propagated"], what="reset")

    # view: layers 1-6 flip their checkboxes; fit view; help opens and closes
    ui.tab("Browse")
    for action, label in (("toggle_tracks", "Breadcrumbs (1)"),
                          ("toggle_auto_mask", "Auto mask (2)"),
                          ("toggle_edited_mask", "Edited / propagated mask (3)"),
                          ("toggle_ground_truth", "Ground-truth mask (4)"),
                          ("toggle_waypoints", "Waypoints (5)"),
                          ("toggle_plan", "Planner output (6)")):
        box_input = ui.input(label)
        before = box_input.is_checked()
        k.focus()
        k.press(action, pause=0.4)
        wait_until(lambda: box_input.is_checked() != before, timeout=10, what=action)
    k.focus()
    cx, cy = x0 + 0.5 * w, y0 + 0.5 * h
    page.keyboard.down("Control")
    page.mouse.click(cx, cy)        # ctrl+click zooms in at the point
    page.keyboard.up("Control")
    time.sleep(1.0)
    zoomed = canvas_box(page)
    # twice the size: it now fills the screen from top to bottom
    assert zoomed[3] - zoomed[1] > 0.97 * VIEWPORT["height"] > 1.2 * h
    k.focus()
    k.press("fit_view", pause=1.0)
    fitted = canvas_box(page)
    assert abs((fitted[2] - fitted[0]) - w) < 0.05 * w
    k.press("help")
    page.get_by_text("Keyboard and mouse").first.wait_for(timeout=10_000)
    assert page.get_by_text("Accept frame and go on").count() >= 1
    k.press("help")
    wait_until(lambda: page.get_by_text("Close (H or Esc)").count() == 0, timeout=10,
               what="help closed")
    missing = {h.action for h in HOTKEYS} - k.used
    assert not missing, f"hotkeys not exercised: {sorted(missing)}"
    page.close()


def _png(data: bytes):
    import io

    from PIL import Image

    return Image.open(io.BytesIO(data)).convert("L")


def test_propagation_then_undo_and_the_strip_seeks(app, browser, labelled_workspace):
    store = labelled_workspace.store
    row = store.recordings()[0]
    failed = sorted(f for f, m in store.mask_table(row.id)["auto"].items() if not m["success"])
    page = browser.new_page(viewport=VIEWPORT)
    ui = Page(page)
    ui.goto(app.url)
    wait_frame(ui, 0)
    box = canvas_box(page)
    x0, y0, x1, y1 = box

    # the strip under the image seeks: its middle is the middle frame (a frame is a few
    # pixels wide, and the box is measured from a screenshot: one frame either way)
    for target in (row.frames // 2, failed[0]):
        px, py = strip_point(box, (target + 0.5) / row.frames)
        page.mouse.click(px, py)
        wait_until(lambda: abs(frame_of(ui) - target) <= 1, what=f"seek to {target}")
    if frame_of(ui) != failed[0]:
        ui.set_number("Frame", failed[0])
        wait_frame(ui, failed[0])
    strip_before = np.asarray(_png(page.screenshot()).crop(
        (int(x0), int(py) - 2, int(x1), int(py) + 2)), float)

    # fix the first failed frame: the fix is carried to the rest of the failed run
    ui.tab("Label")
    ui.button("Add (P)")
    w, h = x1 - x0, y1 - y0
    click_vertices(page, ui, [(x0 + fx * w, y0 + fy * h) for fx, fy in
                              ((0.45, 0.55), (0.55, 0.55), (0.7, 0.98), (0.3, 0.98))])
    ui.wait_text_input("Tool", "4 vertices")
    ui.button("Apply polygon (Enter)")
    wait_until(lambda: set(failed[1:]) <= set(store.mask_table(row.id)["propagated"]),
               timeout=60, what="propagated masks")
    table = store.mask_table(row.id)
    q = table["propagated"][failed[1]]["quality"]
    assert q["from"] == [failed[0]]
    edited = store.get_mask(row.id, failed[0])[0]
    nxt, prov, _ = store.get_mask(row.id, failed[1])
    assert prov == "propagated" and (nxt & edited).sum() > 0.5 * edited.sum()
    wait_last_action(ui, "carried to")
    # the strip shows them
    def strip_changed() -> bool:
        strip_after = np.asarray(_png(page.screenshot()).crop(
            (int(x0), int(py) - 2, int(x1), int(py) + 2)), float)
        return np.abs(strip_after - strip_before).mean() > 1.0

    wait_until(strip_changed, timeout=20, what="the strip to show the carried masks")

    # one undo takes the carried masks back and keeps the fix; a second the fix
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: not store.mask_table(row.id)["propagated"], what="propagation undone")
    assert failed[0] in store.mask_table(row.id)["edited"]
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: failed[0] not in store.mask_table(row.id)["edited"], what="fix undone")
    page.get_by_role("button", name="Redo").click()
    page.get_by_role("button", name="Redo").click()
    wait_until(lambda: set(failed[1:]) <= set(store.mask_table(row.id)["propagated"]),
               what="redo")
    page.close()
