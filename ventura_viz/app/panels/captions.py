"""Captions covering the current frame: add, edit, delete, set the task type, generate variants.

Caption text is shown only in text fields, never as markdown or HTML.
"""

from __future__ import annotations

from ventura_viz.app.panels import Panel, set_if_changed
from ventura_viz.vocab import TASK_TYPES

NEW = "(new caption)"


class CaptionsPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        g = session.guarded
        with gui.add_folder("Captions for this frame"):
            self.choice = gui.add_dropdown("Caption", [NEW], initial_value=NEW)
            self.text = gui.add_text("Text", "", multiline=True,
                                     hint="the instruction, as plain text")
            self.task = gui.add_dropdown("Task type", ("(none)",) + TASK_TYPES,
                                         initial_value="(none)")
            self.kind = gui.add_text("Kind", "", disabled=True)
            self.start = gui.add_number("From frame", 0, min=0, step=1)
            self.end = gui.add_number("To frame", 0, min=0, step=1)
            buttons = gui.add_button_group("Caption", ("Save", "Add new", "Delete"))
            self.variants = gui.add_button("Generate variants", icon="sparkles",
                                           hint="offline paraphrases (and the configured "
                                                "endpoint, if any)")
            self.count = gui.add_text("Covering", "", disabled=True)
        self._ids: dict[str, int] = {}
        self._setting = False
        self._key = None
        self._shown: dict = {}   # what _load last put in each field, to tell typed edits apart
        self.choice.on_update(lambda _: self._load())
        buttons.on_click(g(lambda e: {"Save": self.save, "Add new": self.add,
                                      "Delete": self.delete}[e.target.value]()))
        self.variants.on_click(g(lambda _: self.generate()))

    def _caps(self):
        s = self.s
        return s.store.captions(s.row.id, s.frame) if s.row is not None else []

    def on_recording(self) -> None:
        n = self.s.row.frames - 1
        self.start.max = self.end.max = n

    def on_frame(self) -> None:
        chosen = self._ids.get(self.choice.value)   # None: the "new caption" entry
        caps = self._caps()
        self._ids = {f"#{c.id} [{c.kind}] {c.text[:40]}": c.id for c in caps}
        options = list(self._ids) + [NEW]
        key = (self.s.row.id if self.s.row else None, self.s.frame)
        # A new frame shows its first caption; a store change on the same frame keeps the choice,
        # found by id: a saved edit of its first 40 characters renames its entry.
        keep = options[0]
        if key == self._key and self.choice.value == NEW:
            keep = NEW
        elif key == self._key:
            keep = next((label for label, cid in self._ids.items() if cid == chosen), keep)
        same_caption = key == self._key and self._ids.get(keep) == chosen
        self._key = key
        self._setting = True
        set_if_changed(self.choice, tuple(options), "options")
        set_if_changed(self.choice, keep)
        self._setting = False
        set_if_changed(self.count, f"{len(caps)} caption(s) cover this frame")
        self._load(keep_edits=same_caption)

    def _show(self, field, value, keep_edits: bool) -> None:
        """Put `value` in `field`, unless the user has typed there since the last load and this
        is a refresh of the same caption (a store change from elsewhere, such as a review or a
        background job, must not wipe an edit that is not saved yet)."""
        if keep_edits and field.value != self._shown.get(id(field), field.value):
            return
        set_if_changed(field, value)
        self._shown[id(field)] = value

    def _load(self, keep_edits: bool = False) -> None:
        if self._setting:
            return
        cid = self._ids.get(self.choice.value)
        s = self.s
        if cid is None:
            self._show(self.text, "", keep_edits)
            set_if_changed(self.kind, "new (human)")
            self._show(self.start, s.frame, keep_edits)
            self._show(self.end, s.row.frames - 1 if s.row else 0, keep_edits)
            return
        c = s.store.caption(cid)
        self._show(self.text, c.text, keep_edits)
        self._show(self.task, c.task_type if c.task_type in TASK_TYPES else "(none)", keep_edits)
        set_if_changed(self.kind, f"{c.kind} by {c.author}")
        self._show(self.start, c.frame_start, keep_edits)
        self._show(self.end, c.frame_end, keep_edits)

    def _task(self):
        return None if self.task.value == "(none)" else self.task.value

    def _range(self) -> tuple[int, int]:
        """The form's frames in order: "from 50 to 10" means 10..50, as for a review range
        (the form is put in order too, so it shows what is saved)."""
        a, b = int(self.start.value), int(self.end.value)
        if b < a:
            a, b = b, a
            self.start.value, self.end.value = a, b
        return a, b

    def save(self) -> None:
        cid = self._ids.get(self.choice.value)
        if cid is None:
            return self.add()
        a, b = self._range()
        dropped = self.s.store.edit_caption(cid, text=self.text.value, task_type=self._task(),
                                            frame_start=a, frame_end=b)
        self._shown = {id(f): f.value for f in (self.text, self.task, self.start, self.end)}
        self.s.notify("Caption saved", f"caption #{cid} updated" + (
            f"; its {dropped} variant(s) of the old text were removed (Generate variants "
            "makes new ones; Ctrl+Z undoes)" if dropped else ""))
        self.s.store_changed()

    def add(self) -> None:
        s = self.s
        a, b = self._range()
        cid = s.store.add_caption(s.row.id, self.text.value, a, b, kind="human",
                                  task_type=self._task())
        s.store_changed()
        label = next((k for k, v in self._ids.items() if v == cid), None)
        if label:
            self.choice.value = label
        s.notify("Caption added", f"caption #{cid}")

    def delete(self) -> None:
        cid = self._ids.get(self.choice.value)
        if cid is None:
            return
        self.s.store.delete_caption(cid)
        self.s.store_changed()

    def generate(self) -> None:
        from ventura_viz.labels.captions import caption_variants

        s = self.s
        cid = self._ids.get(self.choice.value)
        # Variants paraphrase a saved caption and cover its frames (that is how an export
        # and a later edit find them): text typed but not saved is not one.
        if cid is None:
            s.notify("Variants", "Save the caption first (Add new): variants paraphrase a "
                                 "saved caption and cover its frames.")
            return
        cap = s.store.caption(cid)
        if cap.kind == "augmented":
            s.notify("Variants", "This is a variant: select the caption it paraphrases.")
            return
        if self.text.value.strip() != cap.text:
            s.notify("Variants", "Save your edit first: variants paraphrase the saved text.")
            return
        text = cap.text
        endpoint = s.app.caption_endpoint
        variants, warnings = caption_variants(
            text, 4, seed=s.frame, endpoint=endpoint,
            image=s.rec.frame(s.frame) if endpoint is not None else None)
        for w in warnings:
            s.notify("Caption endpoint failed", w, error=True)
        existing = {c.text for c in s.store.captions(s.row.id, include_deleted=False)}
        new = [v for v in variants if v not in existing]
        for v in new:
            s.store.add_caption(s.row.id, v, cap.frame_start, cap.frame_end,
                                kind="augmented", task_type=cap.task_type)
        s.notify("Variants", f"added {len(new)} variant(s) of caption #{cid}, frames "
                             f"{cap.frame_start}..{cap.frame_end}")
        s.store_changed()
