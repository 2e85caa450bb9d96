"""Recordings: every recording in the workspace with frames, label quality and review
progress; sortable; choosing one opens it. Its robot geometry, and a map of the drive."""

from __future__ import annotations

import numpy as np

from ventura_viz.app.panels import Panel, escape_markdown

SORT_KEYS = ("name", "frames", "label quality", "review progress")


GEOMETRY_INPUTS = (("height_m", "Camera height (m)"), ("pitch_deg", "Camera pitch down (deg)"),
                   ("roll_deg", "Camera roll (deg)"), ("yaw_deg", "Camera yaw left (deg)"),
                   ("forward_m", "Camera forward (m)"), ("lateral_m", "Camera left (m)"),
                   ("width_m", "Robot width (m)"), ("front_m", "Camera to front (m)"))
"""The editable geometry fields. The inputs take any number: a value outside its plausible
range is refused with a message (viser would clamp it silently), see `geometry.robot.LIMITS`."""


class RecordingsPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Recordings"):
            self.sort = gui.add_dropdown("Sort by", SORT_KEYS, initial_value="name")
            self.choice = gui.add_dropdown("Recording", ["(none)"], initial_value="(none)",
                                           hint="choosing one opens it")
            self.table = gui.add_markdown("")
        with gui.add_folder("Map"):
            from ventura_viz.app.world_map import MiniMap

            self.map = MiniMap(gui)
        # The open recording's robot geometry: where each number came from, editable. An edit
        # is kept by the workspace and beats every other source at the next auto-label run.
        with gui.add_folder("Robot geometry", expand_by_default=False):
            self.geo_inputs = {k: gui.add_number(label, initial_value=0.0, min=-1e6, max=1e6,
                                                 step=0.001)
                               for k, label in GEOMETRY_INPUTS}
            self.geo_save = gui.add_button("Save geometry", icon="device-floppy")
            self.geo_forget = gui.add_button("Forget edits", icon="arrow-back-up")
            self.geo_text = gui.add_markdown("")
        self.geo_save.on_click(session.guarded(lambda _: self._save_geometry()))
        self.geo_forget.on_click(session.guarded(lambda _: self._forget_edits()))
        self.sort.on_update(lambda _: self.refresh())
        self._setting = False
        self.choice.on_update(session.guarded(lambda _: self._open()))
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
        self._setting = True   # showing the open recording is no request to open one
        try:
            if tuple(self.choice.options) != tuple(options):
                self.choice.options = options
            if self.s.row is not None:
                label = f"{self.s.row.id}: {self.s.row.name}"
                want = label if label in self._ids else options[0]
            else:
                want = current if current in options else options[0]
            if self.choice.value != want:
                self.choice.value = want
        finally:
            self._setting = False
        lines = ["| recording | frames | s | ok | reviewed |", "|---|---:|---:|---:|---:|"]
        for r in rows:
            name = r["name"].removesuffix(".mcap")
            if r["id"] in self.s.app.unavailable:
                name += " (file moved: pass its new location)"
            lines.append(f"| {escape_markdown(name)} | {r['frames']} | {r['duration']:.1f} "
                         f"| {100 * r['quality']:.0f}% | {100 * r['reviewed']:.0f}% |")
        self.table.content = "\n".join(lines) if rows else "No recordings in this workspace."

    def _open(self) -> None:
        if self._setting or self.choice.value not in self._ids:
            return
        rid = self._ids[self.choice.value]
        if self.s.row is None or self.s.row.id != rid:
            self.s.open_recording(rid)

    def update_map(self, frame: int, *, waypoints, plan_waypoints) -> None:
        self.map.update(self.s.rec, frame, waypoints=waypoints, plan_waypoints=plan_waypoints)

    def on_recording(self) -> None:
        self.refresh()
        self.map.set_recording(self.s.rec)
        self.show_geometry()

    def show_geometry(self) -> None:
        from ventura_viz.geometry.robot import RobotGeometry

        row = self.s.row
        if row is None:
            self.geo_text.content = "Open a recording."
            return
        stored = self.s.store.geometry(row.id)
        if not stored or "height_m" not in stored:
            self.geo_text.content = ("Not resolved yet: `ventura-viz autolabel` reads it from "
                                     "the log, a profile, or self-calibration (`ventura-viz "
                                     "info` shows what it would find).")
            return
        g = RobotGeometry.from_dict(stored)
        for k, widget in self.geo_inputs.items():
            widget.value = round(g.value(k), 3)
        lines = [f"- {escape_markdown(line.strip())}" for line in g.describe()]
        lines += [f"- note: {escape_markdown(n)}" for n in g.notes]
        self.geo_text.content = "\n".join(lines)

    def _forget_edits(self) -> None:
        """Drop the edits: the next auto-label run resolves those fields from the log, the
        profile or the self-calibration again (which the workspace keeps)."""
        row = self.s.row
        if row is None:
            raise ValueError("open a recording first")
        stored = self.s.store.geometry(row.id)
        edited = [k for k, v in stored.get("source", {}).items() if v.startswith("edited")]
        if not edited:
            self.s.notify("Robot geometry", "no edits to forget")
            return
        keep = {"calibration": stored["calibration"]} if stored.get("calibration") else {}
        self.s.store.set_geometry(row.id, keep)
        self.s.row = self.s.store.recording(row.id)
        self.show_geometry()
        self.s.notify("Robot geometry", "edits forgotten; the next relabel (`ventura-viz "
                      "autolabel --force`) resolves the geometry from its sources again")

    def _save_geometry(self) -> None:
        from ventura_viz.geometry.robot import RobotGeometry

        row = self.s.row
        if row is None:
            raise ValueError("open a recording first")
        g = RobotGeometry.from_dict(self.s.store.geometry(row.id) or {})
        # the inputs show 3 decimals: only a change beyond that rounding is an edit
        changed = {k: float(w.value) for k, w in self.geo_inputs.items()
                   if abs(float(w.value) - round(g.value(k), 3)) > 5e-4}
        if not changed:
            self.s.notify("Robot geometry", "nothing changed")
            return
        g = g.with_values(changed, "edited in the app")   # refuses implausible values
        if "height_m" in changed and g.source.get("width_m", "").startswith("assumed"):
            from ventura_viz.geometry.robot import WIDTH_PER_CAMERA_HEIGHT

            g = g.with_values({"width_m": WIDTH_PER_CAMERA_HEIGHT * g.mount.height_m},
                              g.source["width_m"])
        self.s.store.set_geometry(row.id, g.to_dict())
        self.s.row = self.s.store.recording(row.id)
        self.s.mount = g.mount
        self.show_geometry()
        self.s.redraw()
        names = dict(GEOMETRY_INPUTS)
        self.s.notify("Robot geometry saved",
                      f"{', '.join(names[k] for k in sorted(changed))} edited; the overlays use "
                      "it now, the auto "
                      "labels after the next relabel (`ventura-viz autolabel --force`)")
