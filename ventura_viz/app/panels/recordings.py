"""Recordings: every recording in the workspace with frames, label quality and review
progress; sortable; open one."""

from __future__ import annotations

import numpy as np

from ventura_viz.app.panels import Panel, escape_markdown

SORT_KEYS = ("name", "frames", "label quality", "review progress")


class RecordingsPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Recordings"):
            self.sort = gui.add_dropdown("Sort by", SORT_KEYS, initial_value="name")
            self.choice = gui.add_dropdown("Recording", ["(none)"], initial_value="(none)")
            self.open_btn = gui.add_button("Open recording", icon="folder-open")
            self.table = gui.add_markdown("")
        self.sort.on_update(lambda _: self.refresh())
        self.open_btn.on_click(session.guarded(lambda _: self._open()))
        self._ids: dict[str, int] = {}
        self.refresh()

    def rows(self) -> list[dict]:
        out = []
        store = self.s.store
        for r in store.recordings():
            table = store.mask_table(r.id)["auto"]
            ok = sum(v["success"] for v in table.values())
            status = store.review_status(r.id, r.frames)
            reviewed = float((status != "unreviewed").mean()) if r.frames else 0.0
            out.append({"id": r.id, "name": r.name, "frames": r.frames,
                        "duration": r.duration_s, "quality": ok / r.frames if r.frames else 0,
                        "reviewed": reviewed,
                        "accepted": int((status == "accepted").sum())})
        key = self.sort.value
        if key == "frames":
            out.sort(key=lambda r: -r["frames"])
        elif key == "label quality":
            out.sort(key=lambda r: r["quality"])
        elif key == "review progress":
            out.sort(key=lambda r: r["reviewed"])
        else:
            out.sort(key=lambda r: r["name"])
        return out

    def refresh(self) -> None:
        rows = self.rows()
        self._ids = {f"{r['id']}: {r['name']}": r["id"] for r in rows}
        options = list(self._ids) or ["(none)"]
        current = self.choice.value
        self.choice.options = options
        if self.s.row is not None:
            label = f"{self.s.row.id}: {self.s.row.name}"
            self.choice.value = label if label in self._ids else options[0]
        elif current in options:
            self.choice.value = current
        lines = ["| recording | frames | s | ok | reviewed |", "|---|---:|---:|---:|---:|"]
        for r in rows:
            name = r["name"].removesuffix(".mcap")
            lines.append(f"| {escape_markdown(name)} | {r['frames']} | {r['duration']:.1f} "
                         f"| {100 * r['quality']:.0f}% | {100 * r['reviewed']:.0f}% |")
        self.table.content = "\n".join(lines) if rows else "No recordings in this workspace."

    def _open(self) -> None:
        if self.choice.value in self._ids:
            self.s.open_recording(self._ids[self.choice.value])

    def on_recording(self) -> None:
        self.refresh()
