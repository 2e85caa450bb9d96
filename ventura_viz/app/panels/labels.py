"""Labels: review (accept / reject and move on, ranges, batch actions) and hand correction of
the mask, carried on to the failed frames around a fixed keyframe.

Correction is on the image canvas: polygon vertices (add or subtract; each vertex can be dragged,
Backspace removes the last), a rectangle to erase (shift-drag), a rectangle of bad crumbs to
delete and refit. Every action is one undo entry, scoped to this recording; carrying a fix on is
an entry of its own, so one undo takes the carried masks back and keeps the fix.
"""

from __future__ import annotations

import threading

from ventura_viz.app.panels import Panel, set_if_changed
from ventura_viz.app.render import polygon_to_mask, rect_to_mask

MODES = {"add": "Add polygon", "subtract": "Subtract polygon", "erase": "Erase rectangle",
         "delete_crumbs": "Delete crumbs in rectangle"}


class LabelsPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        g = session.guarded
        with gui.add_folder("Review"):
            row = gui.add_button_group("This frame", ("Accept (Y)", "Reject (N)"),
                                       hint="marks the frame and moves to the next")
            self.run_btn = gui.add_button("Accept this propagated run (Shift+Y)",
                                          hint="the frames carried from the same keyframes, "
                                               "and those keyframes")
            self.start = gui.add_number("Range from", 0, min=0, step=1)
            self.end = gui.add_number("Range to", 0, min=0, step=1)
            rng = gui.add_button_group("Range", ("Accept range", "Reject range"))
            self.accept_ok = gui.add_button("Accept auto-ok frames in range",
                                            hint="frames whose auto label passed, or that were "
                                                 "fixed; failed ones stay as they are")
            self.note = gui.add_text("Reason / note", "",
                                     hint="stored with the review; say why a range is rejected")
        with gui.add_folder("Correct mask"):
            self.mode_text = gui.add_text("Tool", "none", disabled=True)
            tools = gui.add_button_group("Polygon", ("Add (P)", "Subtract (O)"))
            self.apply = gui.add_button("Apply polygon (Enter)", icon="check", color="green")
            self.vertex = gui.add_button("Remove last vertex (Backspace)", icon="arrow-back")
            self.erase = gui.add_button("Erase rectangle", icon="square-off",
                                        hint="then shift-drag a rectangle on the image")
            self.delete = gui.add_button("Delete crumbs in rectangle", icon="trash",
                                         hint="then shift-drag over bad crumbs; masks are refit")
            self.cancel = gui.add_button("Cancel tool (Esc)", icon="x")
            self.reset = gui.add_button("Reset to auto mask (T)", icon="restore")
            self.carry = gui.add_checkbox("Carry fixes on", True,
                                          hint="after a fix, carry the mask to the failed "
                                               "frames after it (and between two fixes)")
            self.again = gui.add_button("Carry this keyframe on again (G)", icon="arrow-right")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            undo = gui.add_button_group("History", ("Undo", "Redo"),
                                        hint="Ctrl+Z, Ctrl+Shift+Z")
            self.keyframes = gui.add_text("Edited keyframes", "", disabled=True)
            self.last = gui.add_text("Last action", "", disabled=True, multiline=True)
        row.on_click(g(lambda e: self.review_and_advance(e.target.value.startswith("Accept"))))
        self.run_btn.on_click(g(lambda _: self.accept_run()))
        rng.on_click(g(lambda e: self.review_range(e.target.value == "Accept range")))
        self.accept_ok.on_click(g(lambda _: self.accept_auto_ok()))
        tools.on_click(g(lambda e: self.set_mode("add" if e.target.value.startswith("Add")
                                                 else "subtract")))
        self.apply.on_click(g(lambda _: self.apply_polygon()))
        self.vertex.on_click(g(lambda _: self.undo_vertex()))
        self.erase.on_click(g(lambda _: self.set_mode("erase")))
        self.delete.on_click(g(lambda _: self.set_mode("delete_crumbs")))
        self.cancel.on_click(g(lambda _: self.set_mode("none")))
        self.reset.on_click(g(lambda _: self.reset_mask()))
        self.again.on_click(g(lambda _: self.propagate()))
        undo.on_click(g(lambda e: self.undo_redo(e.target.value == "Undo")))
        session.client.scene.on_rect_select(modifier="shift")(g(self.on_rect))
        self._busy = False
        self._confirm = None   # the open "accept a failed frame?" question, if any

    # -- review --------------------------------------------------------------------------------
    def review_and_advance(self, accept: bool, frame: int | None = None,
                           confirmed: bool = False) -> None:
        """Mark this frame (or `frame`) and move on. Accepting a failed auto label nobody fixed
        asks first: such a frame has no usable mask, and the export leaves it out."""
        s = self.s
        if s.row is None:
            return
        if self._confirm is not None and not confirmed:
            return   # a question is open: answer it first
        f = s.frame if frame is None else frame
        if accept and s.is_failed(f) and not confirmed:
            self._confirm_failed(f)
            return
        status = "accepted" if accept else "rejected"
        s.store.set_review(s.row.id, f, f, status, note=self.note.value)
        self.last.value = f"frame {f} {status}"
        s.store_changed()
        if f < s.row.frames - 1 and s.frame == f:
            s.show_frame(f + 1)

    def _confirm_failed(self, f: int) -> None:
        s = self.s
        gui = s.client.gui
        row_id = s.row.id
        with gui.add_modal(f"Frame {f}: the auto label failed") as modal:
            gui.add_markdown("This frame has no usable mask. Fix it (**P**, click the path's "
                             "outline, **Enter**) and accept it then, or accept it as it is: "
                             "the export then **leaves it out** and counts it. (Esc closes.)")
            buttons = gui.add_button_group("", ("Fix it", "Accept anyway", "Cancel"))
        self._confirm = modal

        def chosen(e) -> None:
            self.close_confirm()
            if s.row is None or s.row.id != row_id:
                return
            if e.target.value == "Accept anyway":
                # the frame the question was about, wherever the view is now
                s.guarded(lambda: self.review_and_advance(True, frame=f, confirmed=True))()
            elif e.target.value == "Fix it":
                if s.frame != f:
                    s.show_frame(f)
                self.set_mode("add")
        buttons.on_click(chosen)

    def close_confirm(self) -> bool:
        if self._confirm is None:
            return False
        self._confirm.close()
        self._confirm = None
        return True

    def _range(self) -> tuple[int, int]:
        a, b = int(self.start.value), int(self.end.value)
        if b < a:
            a, b = b, a
        return a, min(b, self.s.row.frames - 1)

    def review_range(self, accept: bool) -> None:
        s = self.s
        if s.row is None:
            return
        a, b = self._range()
        status = "accepted" if accept else "rejected"
        if not accept and not self.note.value.strip():
            s.notify("Rejected without a reason", "Type why in 'Reason / note' to keep it "
                     "with the review; the range is rejected anyway.")
        s.store.set_review(s.row.id, a, b, status, note=self.note.value)
        note = self.note.value.strip()
        self.note.value = ""   # a reason belongs to one review
        failed = sum(s.is_failed(f) for f in range(a, b + 1)) if accept else 0
        self.last.value = (f"frames {a}..{b} {status}"
                           + (f" ({note})" if note else (" (no reason given)" if not accept
                                                         else ""))
                           + (f"; {failed} of them have a failed auto label and no fix: the "
                              "export leaves them out" if failed else ""))
        s.store_changed()

    def accept_auto_ok(self) -> None:
        """Accept the frames of the range that have a usable label; leave the failed ones."""
        s = self.s
        if s.row is None:
            return
        a, b = self._range()
        ok = [f for f in range(a, b + 1) if not s.is_failed(f)
              and s.states[f] != "no label"]
        runs = _runs(ok)
        for lo, hi in runs:
            s.store.set_review(s.row.id, lo, hi, "accepted", note=self.note.value)
        self.last.value = (f"accepted {len(ok)} frame(s) with a usable label in {a}..{b}; "
                           f"{b - a + 1 - len(ok)} left as they were")
        s.store_changed()

    def accept_run(self) -> None:
        """Accept the contiguous run of propagated and edited frames this frame is in."""
        s = self.s
        if s.row is None:
            return
        f = s.frame
        fixed = ("edited", "propagated")
        if s.states[f] not in fixed:
            s.notify("No propagated run here", "This frame has no edited or propagated mask.")
            return
        lo, hi = f, f
        while lo > 0 and s.states[lo - 1] in fixed:
            lo -= 1
        while hi < s.row.frames - 1 and s.states[hi + 1] in fixed:
            hi += 1
        s.store.set_review(s.row.id, lo, hi, "accepted", note=self.note.value)
        self.last.value = f"accepted the fixed run {lo}..{hi} ({hi - lo + 1} frames)"
        # A fix carried on past where the path leaves the view ends in empty masks: accepted,
        # they would be exported as frames with no path. Say so; export's minimum mask area
        # (or rejecting them, N) leaves them out.
        empty = [f for f in range(lo, hi + 1)
                 if (got := s.store.get_mask(s.row.id, f)) is not None and not got[0].any()]
        if empty:
            s.notify("Some accepted masks are empty",
                     f"{len(empty)} of the {hi - lo + 1} accepted frames ({empty[0]}..{empty[-1]}"
                     ") have an empty mask (the path is out of view): reject them (N), or "
                     "export with a minimum mask area to leave them out.")
        s.store_changed()
        if hi < s.row.frames - 1:
            s.show_frame(hi + 1)

    # -- tools ---------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        s = self.s
        s.edit.mode = mode
        s.edit.polygon = []
        self.mode_text.value = (MODES.get(mode, "none")
                                + (": click the path's outline on the image, Enter to apply"
                                   if mode in ("add", "subtract") else ""))
        if s.rec is not None:
            s.canvas.draw_polygon([], s.polygon_colour)
        self.refresh_buttons()

    def on_canvas_click(self, px) -> None:
        s = self.s
        if s.edit.mode not in ("add", "subtract") or s.row is None:
            return
        s.edit.polygon.append(px)
        self.refresh_buttons()
        self.mode_text.value = f"{MODES[s.edit.mode]}: {len(s.edit.polygon)} vertices"
        s.canvas.draw_polygon(s.edit.polygon, s.polygon_colour)   # no image re-encode

    def on_vertex_moved(self, i: int, px) -> None:
        s = self.s
        if i < len(s.edit.polygon):
            s.edit.polygon[i] = px
            s.canvas.draw_polygon(s.edit.polygon, s.polygon_colour)

    def undo_vertex(self) -> None:
        s = self.s
        if not s.edit.polygon:
            return
        s.edit.polygon.pop()
        self.refresh_buttons()
        self.mode_text.value = f"{MODES.get(s.edit.mode, 'none')}: {len(s.edit.polygon)} vertices"
        s.canvas.draw_polygon(s.edit.polygon, s.polygon_colour)

    def apply_polygon(self) -> None:
        s = self.s
        if s.edit.mode not in ("add", "subtract") or len(s.edit.polygon) < 3:
            s.notify("Polygon", "Start a polygon (Add or Subtract) and click at least 3 "
                     "vertices on the image.")
            return
        w, h = s.size
        poly = polygon_to_mask(s.edit.polygon, w, h)
        f = s.frame
        # A frame whose auto label failed starts from nothing: the failed mask is no guide.
        base = s.label_mask(f) if not s.is_failed(f) else poly & False
        new = base | poly if s.edit.mode == "add" else base & ~poly
        s.store.set_mask(s.row.id, f, new,
                         action=f"{'add' if s.edit.mode == 'add' else 'subtract'} polygon")
        self.last.value = f"{s.edit.mode} polygon on frame {f}"
        s.edit.polygon = []
        self.mode_text.value = MODES[s.edit.mode]
        s.store_changed()
        if self.carry.value:
            self.propagate()

    def propagate(self) -> None:
        """Carry this keyframe's mask on (in the background, with progress)."""
        s = self.s
        f = s.frame
        if f not in s.mask_table.get("edited", {}):
            s.notify("Carry on", "This frame is no keyframe: fix its mask first.")
            return
        if self._busy:
            s.notify("Carry on", "Still carrying the last fix on; try again in a moment.")
            return
        self._busy = True
        self.refresh_buttons()
        self.progress.visible = True
        self.progress.value = 0.0
        self.last.value = f"carrying frame {f}'s mask on..."
        threading.Thread(target=self._propagate, args=(s.row.id, f), daemon=True).start()

    def _propagate(self, recording_id: int, keyframe: int) -> None:
        from ventura_viz.jobs.propagate import propagate_keyframe

        s = self.s
        try:
            def progress(done: int, total: int) -> None:
                self.progress.value = 100.0 * done / max(total, 1)

            res = propagate_keyframe(s.ws, recording_id, keyframe,
                                     rec=s.rec if s.row.id == recording_id else None,
                                     mount=s.mount if s.row.id == recording_id else None,
                                     progress=progress)
            self.last.value = res.describe()
            if res.frames:
                s.notify("Fix carried on", res.describe())
        except Exception as exc:  # report, keep the app alive
            self.last.value = f"carrying on failed: {exc}"
            s.notify("Carrying the fix on failed", str(exc), error=True)
        finally:
            self.progress.visible = False
            self._busy = False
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
            self.last.value = (f"frame {s.frame} reset to the auto mask (and the masks carried "
                               "from it dropped)")
        else:
            s.notify("Reset", "This frame has no edited mask.")
        s.store_changed()

    def undo_redo(self, undo: bool) -> None:
        s = self.s
        if s.row is None:
            return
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
        self.refresh_buttons()

    def refresh_buttons(self) -> None:
        """Buttons that could only answer "not here" are shown disabled (review: they looked
        enabled); their hotkeys still answer with why."""
        s = self.s
        drawing = s.edit.mode in ("add", "subtract")
        set_if_changed(self.apply, not (drawing and len(s.edit.polygon) >= 3), "disabled")
        set_if_changed(self.vertex, not s.edit.polygon, "disabled")
        set_if_changed(self.cancel, s.edit.mode == "none", "disabled")
        here = s.states[s.frame] if s.row is not None and s.frame < len(s.states) else None
        set_if_changed(self.run_btn, here not in ("edited", "propagated"), "disabled")
        keyframe = s.row is not None and s.frame in s.mask_table.get("edited", {})
        set_if_changed(self.reset, not keyframe, "disabled")
        set_if_changed(self.again, not keyframe or self._busy, "disabled")


def _runs(frames: list[int]) -> list[tuple[int, int]]:
    """Sorted frames as (first, last) runs of consecutive ones."""
    out: list[tuple[int, int]] = []
    for f in frames:
        if out and f == out[-1][1] + 1:
            out[-1] = (out[-1][0], f)
        else:
            out.append((f, f))
    return out
