"""The labelling app in a real browser: scrub, layers, polygon edit + undo, captions that survive
reload and restart, review ranges, export from the UI."""

from __future__ import annotations

import re
import json
import time

import numpy as np
import pytest

from browser_helpers import AppProcess, Page, click_vertices, wait_until

pytestmark = pytest.mark.browser

# Canvas placement for the default view at this viewport (the app resets the view on connect).
VIEWPORT = {"width": 1400, "height": 850}


def canvas_box(page) -> tuple[float, float, float, float]:
    """Screen box of the image canvas (measured from a screenshot, see apps/browser.py)."""
    from browser import canvas_box as measure

    return measure(page, VIEWPORT)


@pytest.fixture
def app(labelled_workspace, episodes_dir):
    a = AppProcess(labelled_workspace.root).start()
    yield a
    a.stop()


def test_scrub_layers_polygon_undo_review_caption_export(app, browser, labelled_workspace):
    ws = labelled_workspace
    store = ws.store
    row = store.recordings()[0]
    page = browser.new_page(viewport=VIEWPORT)
    ui = Page(page)
    ui.goto(app.url)
    ui.wait_text_input("Shown", "frame 0 /")   # a new workspace opens at the first frame

    # scrub
    ui.set_number("Frame", 40)
    ui.wait_text_input("Shown", "frame 40 /")

    # toggle a layer: the canvas changes
    canvas_box(page)   # painted
    before = page.screenshot()
    ui.label("Ground-truth mask (4)").click()
    wait_until(lambda: page.screenshot() != before, timeout=20, what="the canvas to change")

    # add a polygon in the sky (certainly not path) and see the stored mask change
    auto = store.get_mask(row.id, 40, "auto")[0]
    ui.tab("Label")
    ui.button("Add (P)")
    # a button that does not apply yet is shown disabled (review: all looked enabled)
    apply_btn = page.get_by_role("button", name="Apply polygon (Enter)", exact=True).first
    assert apply_btn.is_disabled()
    x0, y0, x1, y1 = canvas_box(page)
    w, h = x1 - x0, y1 - y0
    click_vertices(page, ui, [(x0 + fx * w, y0 + fy * h) for fx, fy in
                              ((0.35, 0.08), (0.65, 0.08), (0.65, 0.25), (0.35, 0.25))])
    ui.wait_text_input("Tool", "4 vertices")
    assert apply_btn.is_enabled()
    ui.button("Apply polygon (Enter)")
    deadline = time.time() + 10
    while time.time() < deadline and store.get_mask(row.id, 40)[1] != "edited":
        time.sleep(0.2)
    edited, prov, _ = store.get_mask(row.id, 40)
    assert prov == "edited"
    added = edited & ~auto
    assert added.sum() > 200 and added[: edited.shape[0] // 3].mean() > 0.01
    ui.wait_text_input("Edited keyframes", "40")

    # undo it
    page.get_by_role("button", name="Undo").click()
    deadline = time.time() + 10
    while time.time() < deadline and store.get_mask(row.id, 40)[1] == "edited":
        time.sleep(0.2)
    assert store.get_mask(row.id, 40)[1] == "auto"

    # accept a range
    ui.set_number("Range from", 10)
    ui.set_number("Range to", 30)
    page.get_by_role("button", name="Accept range").click()
    deadline = time.time() + 10
    while time.time() < deadline and store.review_status(row.id)[20] != "accepted":
        time.sleep(0.2)
    status = store.review_status(row.id)
    assert (status[10:31] == "accepted").all() and status[9] == "unreviewed"

    # edit a caption, see it after a reload
    ui.tab("Captions")
    text = "drive to the <b>orange</b> cone *now*"
    # CI once saw the save store the old text: a refresh after the range accept wiped the text
    # typed just before it. The panel now keeps typed edits through a refresh (the test below).
    save_until_stored(ui, store, row.id, text, frame=40)
    assert any(c.text == text for c in store.captions(row.id, 40))
    page.reload()   # the app reopens where it was
    ui.wait_text_input("Shown", "frame 40 /")
    ui.tab("Captions")
    deadline = time.time() + 15
    while time.time() < deadline and ui.textarea("Text").input_value() != text:
        time.sleep(0.2)
    assert ui.textarea("Text").input_value() == text
    # typed markup stays text: no <b> element appears in the page
    assert page.locator("b", has_text="orange").count() == 0
    # variants paraphrase the saved caption over its frames, never text typed but not saved
    # (review: variants of unsaved text were stored beside an unrelated caption)
    saved = next(c for c in store.captions(row.id, 40) if c.text == text)
    ui.textarea("Text").fill("stay clear of the bench on the left")
    ui.button("Generate variants")
    time.sleep(2)
    assert not any("bench" in c.text for c in store.captions(row.id))
    ui.textarea("Text").fill(text)
    deadline = time.time() + 20
    while time.time() < deadline and not [c for c in store.captions(row.id)
                                          if c.kind == "augmented" and "orange" in c.text]:
        ui.button("Generate variants")
        time.sleep(1.5)
    made = [c for c in store.captions(row.id) if c.kind == "augmented" and "orange" in c.text]
    assert made and all((c.frame_start, c.frame_end) == (saved.frame_start, saved.frame_end)
                        for c in made)

    # export from the UI, then read it back
    ui.tab("Export")
    name = ui.input("Name")
    name.fill("ui-export")
    name.press("Enter")
    page.get_by_role("button", name="Export", exact=True).click()
    deadline = time.time() + 60
    out = ws.exports_dir / "ui-export"
    while time.time() < deadline and not (out / "dataset.json").exists():
        time.sleep(0.3)
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "samples.parquet").to_pylist()
    table = store.mask_table(row.id)
    expected = {f for f in range(10, 31)
                if f in table["edited"] or table["auto"].get(f, {}).get("success")}
    assert expected and {r["frame"] for r in rows} == expected  # failed auto labels stay out
    assert all(r["review_status"] == "accepted" for r in rows)
    # the CLI's --min-mask-area, from the panel (review: no way to leave empty masks out)
    ui.set_number("Min mask area", 0.05)
    name.fill("ui-export-area")
    name.press("Enter")
    page.get_by_role("button", name="Export", exact=True).click()
    out = ws.exports_dir / "ui-export-area"
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "dataset.json").exists():
        time.sleep(0.3)
    assert json.loads((out / "dataset.json").read_text())["filters"]["min_mask_area"] == 0.05
    page.close()


# A minute (two app starts): `make test-slow`. In the default suite, a caption edited in the
# app is read back from the label file by another connection and after a reload
# (test_scrub_layers_polygon_undo_review_caption_export), and
# test_a_store_change_from_elsewhere_keeps_a_caption_being_typed covers edits from elsewhere.
@pytest.mark.slow
def test_caption_survives_app_restart_and_second_tab_sees_edits(labelled_workspace, browser):
    ws = labelled_workspace
    row = ws.store.recordings()[0]
    app = AppProcess(ws.root).start()
    try:
        a, b = Page(browser.new_page(viewport=VIEWPORT)), Page(browser.new_page(viewport=VIEWPORT))
        a.goto(app.url)
        b.goto(app.url)
        a.tab("Captions")
        a.input("Caption").click()
        a.page.get_by_role("option", name="(new caption)").click()
        a.textarea("Text").fill("keep to the sidewalk please")
        # "from 30 to 0" is frames 0..30, as for a review range (review: a reversed caption
        # range was refused while a reversed review range was put in order)
        a.set_number("From frame", 30)
        a.set_number("To frame", 0)
        a.page.get_by_role("button", name="Add new").click()
        deadline = time.time() + 10
        while time.time() < deadline and not any(
                c.text == "keep to the sidewalk please" for c in ws.store.captions(row.id, 0)):
            time.sleep(0.2)
        added = [c for c in ws.store.captions(row.id, 0) if c.text == "keep to the sidewalk please"]
        assert [(c.frame_start, c.frame_end) for c in added] == [(0, 30)]
        a.wait_text_input("To frame", "30", timeout=10)
        assert a.value("From frame") == "0"
        # the other tab picks the edit up from the store
        b.tab("Captions")
        b.wait_text_input("Covering", str(len(ws.store.captions(row.id, 0))), timeout=15)
    finally:
        app.stop()
    app2 = AppProcess(ws.root).start()
    try:
        c = Page(browser.new_page(viewport=VIEWPORT))
        c.goto(app2.url)
        c.tab("Captions")
        c.input("Caption").click()
        assert c.page.get_by_role("option", name="keep to the sidewalk please").count() >= 1 or \
            c.page.get_by_text("keep to the sidewalk please").count() >= 1
    finally:
        app2.stop()


def test_plan_from_the_app(app, browser, labelled_workspace):
    """Type an instruction, plan with the bundled model, see the overlay; the run is logged."""
    from ventura_viz.system import BUNDLED_PLANNER

    if not (BUNDLED_PLANNER / "planner_config.json").exists():
        pytest.fail("the bundled planner is missing from ventura_viz/models")
    page = browser.new_page(viewport=VIEWPORT)
    ui = Page(page)
    ui.goto(app.url)
    ui.set_number("Frame", 15)
    ui.wait_text_input("Shown", "frame 15 /")
    ui.tab("Plan")
    x0, y0, x1, y1 = canvas_box(page)

    def canvas():
        import io

        from PIL import Image

        img = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
        return np.asarray(img)[y0:y1, x0:x1].astype(int)

    before = canvas()
    box = ui.input("Instruction")
    box.fill("go to the blue trash can")
    box.press("Enter")
    page.get_by_role("button", name="Plan", exact=True).click()
    box.fill("typed while it runs")  # the run keeps what it was started with
    box.press("Enter")
    ui.wait_text_input("Status", "planned frame", timeout=120)
    assert "go to the blue trash can" in ui.value("Status")
    time.sleep(1.5)
    after = canvas()
    assert np.abs(after - before).mean() > 2.0, "the plan overlay should change the canvas"
    assert "go to the blue trash can" in ui.value("Runs on this frame")
    runs = labelled_workspace.store.planner_runs(labelled_workspace.store.recordings()[0].id, 15)
    assert [r["instruction"] for r in runs] == ["go to the blue trash can"]
    page.reload()  # runs are kept in the store: listed after a reload
    ui.wait_text_input("Shown", "frame")
    ui.set_number("Frame", 15)
    ui.wait_text_input("Shown", "frame 15 /")
    ui.tab("Plan")
    ui.wait_text_input("Runs on this frame", "go to the blue trash can")
    folder = labelled_workspace.rerun_dir / "planner_runs"
    deadline = time.time() + 20
    while time.time() < deadline and not list(folder.glob("run-*.rrd")):
        time.sleep(0.3)
    rrd = sorted(folder.glob("run-*.rrd"))[0]
    from rerun.chunk import RrdReader

    df = RrdReader(rrd).stream().collect().reader(index="run", contents=["/**"]).to_pandas()
    assert "/world/robot/camera/mask_predicted:SegmentationImage:buffer" in df.columns
    assert any("go to the blue trash can" in str(t) for t in df["/log:TextLog:text"].dropna())


def test_robot_geometry_shown_and_edited_in_the_app(app, browser, labelled_workspace):
    """The recording's geometry (resolved by the auto-labeller) is shown with its sources and
    can be edited; the edit is stored as such and wins at the next relabel."""
    store = labelled_workspace.store
    row = sorted(store.recordings(), key=lambda r: r.name)[0]
    stored = store.geometry(row.id)
    assert stored, "the auto-labeller stores the geometry it used"
    page = browser.new_page(viewport=VIEWPORT)
    ui = Page(page)
    ui.goto(app.url)
    page.get_by_text("Robot geometry", exact=True).first.click()
    time.sleep(0.5)
    assert abs(float(ui.value("Robot width (m)")) - stored["width_m"]) < 1e-3
    page.get_by_text("self-calibration", exact=False).first.wait_for(timeout=10_000)
    ui.set_number("Robot width (m)", 0.61)
    ui.button("Save geometry")
    deadline = time.time() + 10
    while time.time() < deadline and store.geometry(row.id).get("width_m") != 0.61:
        time.sleep(0.2)
    geo = store.geometry(row.id)
    assert geo["width_m"] == 0.61 and geo["source"]["width_m"] == "edited in the app"
    assert geo["height_m"] == stored["height_m"], "only the edited field changes"
    page.close()


def test_a_store_change_from_elsewhere_keeps_a_caption_being_typed(labelled_workspace, browser):
    ws = labelled_workspace
    row = ws.store.recordings()[0]
    app = AppProcess(ws.root).start()
    try:
        ui = Page(browser.new_page(viewport=VIEWPORT))
        ui.goto(app.url)
        ui.wait_text_input("Shown", "frame 0 /")
        ui.tab("Captions")
        before = len(ws.store.captions(row.id, 0))
        ui.wait_text_input("Covering", f"{before} caption", timeout=15)
        typed = "go to the red chair, slowly"
        ui.textarea("Text").fill(typed)
        time.sleep(1.0)   # the typed text has reached the server
        # another process (a second labeller, a background job) changes the store on this frame
        ws.store.add_caption(row.id, "someone else's caption", 0, 5, kind="human")
        ui.wait_text_input("Covering", f"{before + 1} caption", timeout=15)
        time.sleep(1.0)
        assert ui.textarea("Text").input_value() == typed
        save_until_stored(ui, ws.store, row.id, typed)
        # Edit the other caption, which is not the frame's first: saving renames its entry in
        # the list (the entry shows the first 40 characters), and the panel must stay on it
        # rather than fall back to the first caption.
        ui.input("Caption").click()
        ui.page.get_by_role("option", name=re.compile("someone else")).click()
        deadline = time.time() + 10
        while time.time() < deadline and \
                ui.textarea("Text").input_value() != "someone else's caption":
            time.sleep(0.2)
        assert ui.textarea("Text").input_value() == "someone else's caption"
        edited = "pass to the left of the bench"
        save_until_stored(ui, ws.store, row.id, edited)
        time.sleep(1.5)   # the store change has come back to the panel
        assert ui.textarea("Text").input_value() == edited
        assert edited in ui.value("Caption")
    finally:
        app.stop()


def save_until_stored(ui, store, recording_id: int, text: str, frame: int = 0) -> None:
    """Type `text` in the caption box and save; again when nothing reached the store in 10 s
    (a click viser's client lost under load), retyping it if a refresh replaced it."""
    for _attempt in range(3):
        if ui.textarea("Text").input_value() != text:
            ui.textarea("Text").fill(text)
            time.sleep(0.5)
        ui.page.get_by_role("button", name="Save").click()
        deadline = time.time() + 10
        while time.time() < deadline and not any(c.text == text
                                                 for c in store.captions(recording_id, frame)):
            time.sleep(0.2)
        if any(c.text == text for c in store.captions(recording_id, frame)):
            return
    raise AssertionError(f"the caption {text!r} never reached the store")
