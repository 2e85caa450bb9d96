"""Labels: review (accept / reject a frame or a range) and hand correction of the mask.

viser has no drag or keyboard events, so correction is by clicks on the image canvas: polygon
vertices (add or subtract), a rectangle to erase (shift-drag, rect-select), a rectangle of bad
crumbs to delete and refit. Every action is one undo entry, scoped to this recording.
"""

from __future__ import annotations

from ventura_viz.app.panels import Panel, set_if_changed
from ventura_viz.app.render import polygon_to_mask, rect_to_mask

MODES = {"add": "Add polygon", "subtract": "Subtract polygon", "erase": "Erase rectangle",
         "delete_crumbs": "Delete crumbs in rectangle"}


class LabelsPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        g = session.guarded
        with gui.add_folder("Review"):
            row = gui.add_button_group("This frame", ("Accept", "Reject"))
            self.start = gui.add_number("Range from", 0, min=0, step=1)
            self.end = gui.add_number("Range to", 0, min=0, step=1)
            rng = gui.add_button_group("Range", ("Accept range", "Reject range"))
            self.note = gui.add_text("Note", "", hint="optional note stored with the review")
        with gui.add_folder("Correct mask"):
            self.mode_text = gui.add_text("Tool", "none", disabled=True)
            self.add_poly = gui.add_button("Add polygon", icon="polygon",
                                           hint="click vertices on the image, then Apply")
            self.sub_poly = gui.add_button("Subtract polygon", icon="eraser")
            self.apply = gui.add_button("Apply polygon", icon="check", color="green")
            self.erase = gui.add_button("Erase rectangle", icon="square-off",
                                        hint="then shift-drag a rectangle on the image")
            self.delete = gui.add_button("Delete crumbs in rectangle", icon="trash",
                                         hint="then shift-drag over bad crumbs; masks are refit")
            self.cancel = gui.add_button("Cancel tool", icon="x")
            self.reset = gui.add_button("Reset to auto mask", icon="restore")
            undo = gui.add_button_group("History", ("Undo", "Redo"))
            self.keyframes = gui.add_text("Edited keyframes", "", disabled=True)
            self.last = gui.add_text("Last action", "", disabled=True)
        row.on_click(g(lambda e: self.review(e.target.value == "Accept", single=True)))
        rng.on_click(g(lambda e: self.review(e.target.value == "Accept range", single=False)))
        self.add_poly.on_click(g(lambda _: self.set_mode("add")))
        self.sub_poly.on_click(g(lambda _: self.set_mode("subtract")))
        self.erase.on_click(g(lambda _: self.set_mode("erase")))
        self.delete.on_click(g(lambda _: self.set_mode("delete_crumbs")))
        self.cancel.on_click(g(lambda _: self.set_mode("none")))
        self.apply.on_click(g(lambda _: self.apply_polygon()))
        self.reset.on_click(g(lambda _: self.reset_mask()))
        undo.on_click(g(lambda e: self.undo_redo(e.target.value == "Undo")))
        scene = session.client.scene
        scene.on_click()(g(self.on_click))
        scene.on_rect_select(modifier="shift")(g(self.on_rect))

    # -- review --------------------------------------------------------------------------------
    def review(self, accept: bool, single: bool) -> None:
        s = self.s
        if s.row is None:
            return
        a, b = (s.frame, s.frame) if single else (int(self.start.value), int(self.end.value))
        if b < a:
            a, b = b, a
        b = min(b, s.row.frames - 1)
        status = "accepted" if accept else "rejected"
        s.store.set_review(s.row.id, a, b, status, note=self.note.value)
        self.last.value = f"frames {a}..{b} {status}"
        s.store_changed()

    # -- tools ---------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        s = self.s
        s.edit.mode = mode
        s.edit.polygon = []
        self.mode_text.value = MODES.get(mode, "none")
        if s.rec is not None:
            s.redraw()

    def on_click(self, event) -> None:
        s = self.s
        if s.edit.mode not in ("add", "subtract") or s.row is None:
            return
        px = s.pixel_from_ray(event.ray_origin, event.ray_direction)
        if px is None:
            return
        s.edit.polygon.append(px)
        self.mode_text.value = f"{MODES[s.edit.mode]}: {len(s.edit.polygon)} vertices"
        s.redraw()

    def apply_polygon(self) -> None:
        s = self.s
        if s.edit.mode not in ("add", "subtract") or len(s.edit.polygon) < 3:
            s.notify("Polygon", "Choose Add or Subtract polygon and click at least 3 vertices.")
            return
        w, h = s.size
        poly = polygon_to_mask(s.edit.polygon, w, h)
        base = s.label_mask(s.frame)
        new = base | poly if s.edit.mode == "add" else base & ~poly
        s.store.set_mask(s.row.id, s.frame, new,
                         action=f"{'add' if s.edit.mode == 'add' else 'subtract'} polygon")
        self.last.value = f"{s.edit.mode} polygon on frame {s.frame}"
        s.edit.polygon = []
        self.mode_text.value = MODES[s.edit.mode]
        s.store_changed()

    def on_rect(self, event) -> None:
        s = self.s
        if s.edit.mode not in ("erase", "delete_crumbs") or s.row is None:
            return
        (x0, y0), (x1, y1) = event.screen_min, event.screen_max
        p0, p1 = s.pixel_from_screen(x0, y0), s.pixel_from_screen(x1, y1)
        if p0 is None or p1 is None:
            s.notify("Rectangle", "Drag the rectangle inside the image.")
            return
        w, h = s.size
        if s.edit.mode == "erase":
            rect = rect_to_mask(p0, p1, w, h)
            s.store.set_mask(s.row.id, s.frame, s.label_mask(s.frame) & ~rect,
                             action="erase rectangle")
            self.last.value = f"erased a rectangle on frame {s.frame}"
        elif s.edit.mode == "delete_crumbs":
            self.delete_crumbs((p0[0], p0[1], p1[0], p1[1]))
        s.store_changed()

    def delete_crumbs(self, rect: tuple[float, float, float, float]) -> None:
        s = self.s
        if s.crumbs is None:
            s.notify("Crumbs", "This recording has no breadcrumb tracks.")
            return
        out = s.store.delete_crumbs_in_rect(s.row.id, s.frame, rect)
        if not out["deleted"]:
            s.notify("Crumbs", "No visible crumb inside the rectangle.")
            return
        self.last.value = f"deleted {out['deleted']} crumbs, refit {out['refit_frames']} frames"

    def reset_mask(self) -> None:
        s = self.s
        if s.store.reset_mask(s.row.id, s.frame):
            self.last.value = f"frame {s.frame} reset to the auto mask"
        else:
            s.notify("Reset", "This frame has no edited mask.")
        s.store_changed()

    def undo_redo(self, undo: bool) -> None:
        s = self.s
        got = s.store.undo(s.row.id) if undo else s.store.redo(s.row.id)
        self.last.value = (f"{'undid' if undo else 'redid'}: {got['action']}" if got
                           else f"nothing to {'undo' if undo else 'redo'}")
        s.store_changed()

    def on_recording(self) -> None:
        n = self.s.row.frames - 1
        self.start.max = n
        self.end.max = n
        self.end.value = n

    def on_frame(self) -> None:
        edited = sorted(self.s.mask_table.get("edited", {}))
        set_if_changed(self.keyframes, (", ".join(map(str, edited[:40])) +
                                        (" ..." if len(edited) > 40 else "")) or "none")
