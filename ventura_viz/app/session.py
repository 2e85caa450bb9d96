"""One browser tab: its own recording, frame and editing state; everything it edits goes to the
shared store at once, and it redraws when another tab (or a CLI job) changes the store.

The session holds the state and wires the parts: the image canvas (`canvas`), the 3D map
(`world_map`), the store watcher (`store_sync`) and the panels, which see it through the
`SessionView` of `ventura_viz.app.panels`. `app` is the server's shared services (the store's
workspace, jobs, the planner, the Rerun viewer): see `AppServices` there.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from ventura_viz.app.canvas import Canvas
from ventura_viz.app.panels import escape_markdown
from ventura_viz.app.render import Layers, compose
from ventura_viz.app.store_sync import StoreWatcher
from ventura_viz.app.world_map import WorldMap
from ventura_viz.errors import VenturaError
from ventura_viz.geometry import CameraMount, project_robot_points


def mount_of(row, rec) -> CameraMount:
    """The camera mount the workspace resolved for the recording (its robot geometry, with any
    edits), else what the log itself says."""
    from ventura_viz.geometry.robot import stored_mount

    return stored_mount(row.geometry) or CameraMount.for_recording(rec)
from ventura_viz.rerun_log import crumbs_at
from ventura_viz.vocab import (
    GROUND_TRUTH_MASK_TOPIC,
    GROUNDED_WAYPOINTS_COLOUR,
    LABELLED_WAYPOINTS_COLOUR,
)


@dataclass
class EditState:
    mode: str = "none"             # none, add, subtract, erase, delete_crumbs
    polygon: list = field(default_factory=list)


class Session:
    def __init__(self, app, client):
        from ventura_viz.app.panels import (
            captions,
            export,
            labels,
            layers,
            playback,
            planner,
            recordings,
            rerun_panel,
        )

        self.app, self.client = app, client
        self.ws, self.store = app.ws, app.ws.store
        self.canvas = Canvas(client)
        self.world = WorldMap(client)
        self.layers = Layers()
        self.edit = EditState()
        self.row = self.rec = self.crumbs = self.gt = None
        self.mount = CameraMount()
        self.frame = 0
        self.status = np.zeros(0, "<U10")
        self.mask_table: dict = {}
        self._lock = threading.RLock()
        self.closed = False
        self.selected_run: dict[tuple[int, int], int] = {}   # (recording, frame) -> run id
        self._runs_cache: tuple[tuple[int, int], list] | None = None
        self.shown_frame = -1

        gui = client.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.frame_label = gui.add_text("Shown", "no recording", disabled=True,
                                        hint="frame index, log time and label state")
        # why the frame's auto label failed, in words (the quality gate's own reason)
        self.frame_why = gui.add_markdown("")
        self.jobs_text = gui.add_text("Jobs", "", disabled=True, visible=False,
                                      hint="auto-labelling of recordings given at start")
        self.jobs_bar = gui.add_progress_bar(0.0, visible=False, animated=True)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Browse", icon="list"):
            self.recordings = recordings.RecordingsPanel(self, gui)
            self.playback = playback.PlaybackPanel(self, gui)
            self.layers_panel = layers.LayersPanel(self, gui)
        with tabs.add_tab("Label", icon="pencil"):
            self.labels = labels.LabelsPanel(self, gui)
        with tabs.add_tab("Captions", icon="message"):
            self.captions = captions.CaptionsPanel(self, gui)
        with tabs.add_tab("Plan", icon="route"):
            self.planner = planner.PlannerPanel(self, gui)
        with tabs.add_tab("Export", icon="download"):
            self.export = export.ExportPanel(self, gui)
            self.rerun = rerun_panel.RerunPanel(self, gui)
        self.panels = [self.recordings, self.playback, self.layers_panel, self.labels,
                       self.captions, self.planner, self.export, self.rerun]
        client.scene.set_up_direction("+z")
        self.reset_view()
        rows = self.store.recordings()
        if rows:
            self.open_recording(rows[0].id)
        StoreWatcher(self.store, on_change=self._store_changed_elsewhere,
                     on_tick=self._show_jobs, is_closed=lambda: self.closed,
                     name=f"watch-{client.client_id}")

    # -- helpers -----------------------------------------------------------------------------
    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        self.client.add_notification(title, body, color="red" if error else None,
                                     auto_close_seconds=None if error else 4.0)

    def guarded(self, fn):
        """Run a UI action; expected errors become a notification, not a dead callback."""
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except (VenturaError, ValueError) as exc:
                self.notify("Could not do that", str(exc), error=True)
            except Exception as exc:  # surface anything else to the user too
                self.notify("Error", str(exc), error=True)
                raise
        return run

    @property
    def size(self) -> tuple[int, int]:
        return (self.row.width, self.row.height) if self.row else (320, 240)

    def reset_view(self) -> None:
        self.canvas.size = self.size
        self.canvas.reset_view()

    # -- recording / frame ---------------------------------------------------------------------
    def open_recording(self, recording_id: int) -> None:
        with self._lock:
            row = self.store.recording(recording_id)
            rec = self.ws.open_recording(recording_id)
            self.row, self.rec = row, rec
            self.mount = mount_of(row, rec)
            self.gt = rec.channels.get(GROUND_TRUTH_MASK_TOPIC)
            self.frame = 0
            self.edit = EditState()
            self.reload_labels()
            self.canvas.size = self.size
            self.world.set_recording(rec, self.size)
            for p in self.panels:
                p.on_recording()
            self.show_frame(0)

    def reload_labels(self) -> None:
        ts = self.store.latest_track_set(self.row.id)
        self.track_set = ts
        self.crumbs = ts.crumbs if ts is not None else None
        self.mask_table = self.store.mask_table(self.row.id)
        self.status = self.store.review_status(self.row.id, self.row.frames)
        self._runs_cache = None

    def runs_at(self, f: int) -> list[dict]:
        """Planner runs kept in the store for frame `f` of this recording, oldest first."""
        key = (self.row.id, int(f))
        if self._runs_cache is None or self._runs_cache[0] != key:
            self._runs_cache = (key, self.store.planner_runs(self.row.id, int(f)))
        return self._runs_cache[1]

    def shown_run(self, f: int) -> dict | None:
        """The run drawn on frame `f`: the one picked in the Plan tab, else the newest."""
        runs = self.runs_at(f)
        if not runs:
            return None
        picked = self.selected_run.get((self.row.id, int(f)))
        return next((r for r in runs if r["id"] == picked), runs[-1])

    def show_frame(self, index: int) -> None:
        if self.rec is None:
            return
        index = int(np.clip(index, 0, len(self.rec) - 1))
        with self._lock:
            self.frame = index
            self.redraw()
            for p in self.panels:
                p.on_frame()

    def masks_at(self, f: int) -> dict:
        out = {}
        for kind in ("auto", "edited", "predicted", "ground_truth"):
            if f in self.mask_table.get(kind, {}):
                out[kind] = self.store.get_mask(self.row.id, f, kind)[0]
        if "ground_truth" not in out and self.gt is not None and self.gt.has(f):
            out["ground_truth"] = self.gt.get(f)[:, :, 0] > 127
        return out

    def label_mask(self, f: int) -> np.ndarray:
        got = self.store.get_mask(self.row.id, f)
        w, h = self.size
        return got[0] if got is not None else np.zeros((h, w), bool)

    def redraw(self) -> None:
        f = self.frame
        frame = self.rec.frame(f)
        masks = self.masks_at(f)
        crumbs = trails = None
        if self.crumbs is not None and self.layers.tracks:
            pos, colours, trails = crumbs_at(self.crumbs, f, len(self.rec))
            crumbs = (pos, colours)
        wps = []
        wp = self.store.get_waypoints(self.row.id, f)
        if wp is not None and self.rec.intrinsics is not None:
            pts = np.vstack([[0, 0, 0], wp[0]])
            uv, ok = project_robot_points(pts, self.mount, self.rec.intrinsics)
            wps.append((uv[ok], LABELLED_WAYPOINTS_COLOUR))
        heat = plan_mask = None
        latest = self.shown_run(f)
        if latest is not None:
            heat, plan_mask = latest["likelihood"], latest["mask"]
            if latest.get("waypoints") is not None and self.rec.intrinsics is not None:
                pts = np.vstack([[0, 0, 0], latest["waypoints"]])
                uv, ok = project_robot_points(pts, self.mount, self.rec.intrinsics)
                wps.append((uv[ok], GROUNDED_WAYPOINTS_COLOUR))
        scale = 1
        img = compose(frame, self.layers, masks=masks, crumbs=crumbs, trails=trails,
                      waypoints_px=wps, polygon=self.edit.polygon or None,
                      polygon_colour=(255, 255, 255) if self.edit.mode != "subtract"
                      else (255, 60, 60), plan_heat=heat, plan_mask=plan_mask, scale=scale)
        with self.client.atomic():
            self.canvas.draw(img)
            self.world.update(
                self.rec, self.mount, f, frame,
                waypoints=wp[0] if wp is not None and self.layers.waypoints else None,
                plan_waypoints=(latest["waypoints"] if latest is not None and self.layers.plan
                                else None))
            self.frame_label.value = self.describe_frame()
            self.frame_why.content = self.describe_failure()
        self.shown_frame = f

    def describe_frame(self) -> str:
        f = self.frame
        t = (self.rec.timestamps_ns[f] - self.rec.timestamps_ns[0]) / 1e9
        meta = self.mask_table.get("auto", {}).get(f)
        auto = "no auto label" if meta is None else ("auto ok" if meta["success"]
                                                      else "auto FAILED")
        edited = " | edited keyframe" if f in self.mask_table.get("edited", {}) else ""
        return (f"frame {f} / {len(self.rec) - 1}  t={t:.2f} s  | {self.status[f]} | "
                f"{auto}{edited}")

    def describe_failure(self) -> str:
        meta = self.mask_table.get("auto", {}).get(self.frame)
        if meta is None or meta["success"]:
            return ""
        q = meta.get("quality", {})
        why = q.get("reason") or "failed the quality gate"
        extra = (f" (crumbs inside {q['inside_fraction']:.0%}, solidity {q['solidity']:.2f})"
                 if why == "quality gate failed" and "inside_fraction" in q else "")
        return f"**Auto label failed:** {escape_markdown(why)}{extra}"

    # -- pointer mapping -------------------------------------------------------------------------
    def pixel_from_ray(self, origin, direction) -> tuple[float, float] | None:
        return self.canvas.pixel_from_ray(origin, direction)

    def pixel_from_screen(self, sx: float, sy: float) -> tuple[float, float] | None:
        return self.canvas.pixel_from_screen(sx, sy)

    # -- keeping tabs in step --------------------------------------------------------------------
    def store_changed(self) -> None:
        """Call after this tab edited the store."""
        with self._lock:
            self.reload_labels()
            self.redraw()
            for p in self.panels:
                p.on_frame()

    def _show_jobs(self) -> None:
        jobs = list(self.app.jobs)
        active = [j for j in jobs if j.state in ("queued", "running")]
        if not active:
            if self.jobs_bar.visible:
                self.jobs_bar.visible = False
                done = [j for j in jobs if j.state == "done"]
                failed = [j for j in jobs if j.state == "failed"]
                self.jobs_text.value = (f"auto-labelled {len(done)} recording(s)"
                                        + (f", {len(failed)} failed" if failed else ""))
            return
        total = sum(j.total for j in jobs) or 1
        done = sum(j.done if j.state != "queued" else 0 for j in jobs)
        running = next((j for j in jobs if j.state == "running"), active[0])
        self.jobs_text.visible = self.jobs_bar.visible = True
        self.jobs_text.value = (f"auto-labelling {running.name} "
                                f"({len(jobs) - len(active) + 1}/{len(jobs)})")
        self.jobs_bar.value = 100.0 * done / total

    def _store_changed_elsewhere(self) -> None:
        self.recordings.refresh()
        if self.row is not None:
            self.store_changed()
