"""One browser tab: its own recording, frame and editing state; everything it edits goes to the
shared store at once, and it redraws when another tab (or a CLI job) changes the store."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ventura_viz.app.render import Layers, compose
from ventura_viz.geometry import CameraMount, project_robot_points
from ventura_viz.rerun_log import crumbs_at
from ventura_viz.store.label_store import StoreError

if TYPE_CHECKING:
    from ventura_viz.app.server import LabelApp

CANVAS_HEIGHT = 3.0   # scene units the image canvas spans vertically
WORLD_SIZE = 3.0      # scene units the 3D map spans


@dataclass
class EditState:
    mode: str = "none"             # none, add, subtract, erase, delete_crumbs
    polygon: list = field(default_factory=list)


class Session:
    def __init__(self, app: "LabelApp", client):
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
        threading.Thread(target=self._watch_store, daemon=True,
                         name=f"watch-{client.client_id}").start()

    # -- helpers -----------------------------------------------------------------------------
    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        self.client.add_notification(title, body, color="red" if error else None,
                                     auto_close_seconds=None if error else 4.0)

    def guarded(self, fn):
        """Run a UI action; expected errors become a notification, not a dead callback."""
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except (StoreError, ValueError) as exc:
                self.notify("Could not do that", str(exc), error=True)
            except Exception as exc:  # surface anything else to the user too
                from ventura_viz.errors import VenturaError

                self.notify("Error", str(exc), error=True)
                if not isinstance(exc, VenturaError):
                    raise
        return run

    @property
    def size(self) -> tuple[int, int]:
        return (self.row.width, self.row.height) if self.row else (320, 240)

    def reset_view(self) -> None:
        """Look at the canvas like a camera: from -z along +z, image rows downwards (viser draws
        images with rows along +y), the 3D map beside it."""
        cam = self.client.camera
        w = CANVAS_HEIGHT * self.size[0] / self.size[1]
        cam.up_direction = (0.0, -1.0, 0.0)
        cam.position = (w * 0.5, 0.0, -5.0)
        cam.look_at = (w * 0.5, 0.0, 0.0)

    # -- recording / frame ---------------------------------------------------------------------
    def open_recording(self, recording_id: int) -> None:
        from ventura_viz.io.summary import GROUND_TRUTH_MASK_TOPIC

        with self._lock:
            row = self.store.recording(recording_id)
            rec = self.ws.open_recording(recording_id)
            self.row, self.rec = row, rec
            self.mount = CameraMount.for_recording(rec)
            self.gt = rec.channels.get(GROUND_TRUTH_MASK_TOPIC)
            self.frame = 0
            self.edit = EditState()
            self.reload_labels()
            self.draw_world()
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
            wps.append((uv[ok], (255, 80, 80)))
        heat = plan_mask = None
        latest = self.shown_run(f)
        if latest is not None:
            heat, plan_mask = latest["likelihood"], latest["mask"]
            if latest.get("waypoints") is not None and self.rec.intrinsics is not None:
                pts = np.vstack([[0, 0, 0], latest["waypoints"]])
                uv, ok = project_robot_points(pts, self.mount, self.rec.intrinsics)
                wps.append((uv[ok], (0, 220, 255)))
        scale = 1
        img = compose(frame, self.layers, masks=masks, crumbs=crumbs, trails=trails,
                      waypoints_px=wps, polygon=self.edit.polygon or None,
                      polygon_colour=(255, 255, 255) if self.edit.mode != "subtract"
                      else (255, 60, 60), plan_heat=heat, plan_mask=plan_mask, scale=scale)
        h = CANVAS_HEIGHT
        w = h * frame.shape[1] / frame.shape[0]
        scene = self.client.scene
        with self.client.atomic():
            scene.add_image("/canvas", img, w, h, format="jpeg", jpeg_quality=88,
                            position=(0.0, 0.0, 0.0))
            self._update_world(frame, wp[0] if wp is not None else None, latest)
            self.frame_label.value = self.describe_frame()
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

    # -- pointer mapping -------------------------------------------------------------------------
    def pixel_from_ray(self, origin, direction) -> tuple[float, float] | None:
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if abs(d[2]) < 1e-9:
            return None
        t = -o[2] / d[2]
        if t <= 0:
            return None
        p = o + t * d
        w, h = self.size
        cw = CANVAS_HEIGHT * w / h
        u = (p[0] / cw + 0.5) * w
        v = (p[1] / CANVAS_HEIGHT + 0.5) * h
        if not (0 <= u <= w and 0 <= v <= h):
            return None
        return float(u), float(v)

    def pixel_from_screen(self, sx: float, sy: float) -> tuple[float, float] | None:
        """Screen position (0..1, 0..1 from top-left) through the client camera to a pixel."""
        cam = self.client.camera
        from scipy.spatial.transform import Rotation

        wxyz = np.asarray(cam.wxyz, float)
        R = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
        tan_y = np.tan(cam.fov / 2)
        x = (2 * sx - 1) * tan_y * cam.aspect
        y = (2 * sy - 1) * tan_y
        d = R @ np.array([x, y, 1.0])  # viser cameras use the OpenCV convention
        return self.pixel_from_ray(cam.position, d)

    # -- 3D map ----------------------------------------------------------------------------------
    def _world_transform(self):
        poses = self.rec.poses
        if poses is None:
            return None
        pts = poses[:, :3, 3]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        extent = max(float((hi - lo)[:2].max()), 1.0)
        s = WORLD_SIZE / extent
        w = CANVAS_HEIGHT * self.size[0] / self.size[1]
        centre = (lo + hi) / 2
        offset = np.array([w / 2 + 0.4 + WORLD_SIZE / 2, 0.0, 0.0])
        # The map lies flat beside the canvas as seen from the view above: world forward (+x)
        # up the screen (-y), world left (+y) to the left (-x), height towards the viewer (-z).
        rot = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])
        return lambda p: offset + s * ((np.asarray(p) - centre) @ rot.T), s, rot

    def draw_world(self) -> None:
        scene = self.client.scene
        tf = self._world_transform()
        for name in ("/world/trajectory", "/world/frustum", "/world/waypoints",
                     "/world/plan_waypoints", "/world/robot"):
            try:
                scene.remove_by_name(name)
            except Exception:  # absent already
                pass
        if tf is None:
            return
        f, _, _ = tf
        pts = f(self.rec.poses[:, :3, 3])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        scene.add_line_segments("/world/trajectory", segs, (150, 150, 150), thickness=3,
                                thickness_units="screen")

    def _update_world(self, frame: np.ndarray, waypoints, run) -> None:
        tf = self._world_transform()
        if tf is None:
            return
        f, s, rot = tf
        from scipy.spatial.transform import Rotation

        scene = self.client.scene
        pose = self.rec.poses[self.frame]
        cam = pose @ self.mount.robot_from_camera()
        R = rot @ cam[:3, :3]
        q = Rotation.from_matrix(R).as_quat()
        fov = (2 * np.arctan(self.size[1] / 2 / self.rec.intrinsics.fy)
               if self.rec.intrinsics is not None else 1.0)
        step = max(1, frame.shape[0] // 90)  # a small thumbnail: it is a second texture upload
        thumb = np.ascontiguousarray(frame[::step, ::step])
        scene.add_camera_frustum("/world/frustum", fov=float(fov),
                                 aspect=self.size[0] / self.size[1], scale=0.25,
                                 image=thumb, format="jpeg", jpeg_quality=70,
                                 wxyz=(q[3], q[0], q[1], q[2]), position=f(cam[:3, 3]),
                                 color=(40, 40, 200))
        if waypoints is not None and self.layers.waypoints:
            wp_world = np.c_[waypoints, np.ones(len(waypoints))] @ pose.T
            p = f(np.vstack([pose[:3, 3], wp_world[:, :3]]))
            scene.add_line_segments("/world/waypoints", np.stack([p[:-1], p[1:]], 1),
                                    (255, 80, 80), thickness=4, thickness_units="screen")
        if run is not None and run.get("waypoints") is not None and self.layers.plan:
            wpp = np.c_[run["waypoints"], np.ones(len(run["waypoints"]))] @ pose.T
            p = f(np.vstack([pose[:3, 3], wpp[:, :3]]))
            scene.add_line_segments("/world/plan_waypoints", np.stack([p[:-1], p[1:]], 1),
                                    (0, 200, 255), thickness=4, thickness_units="screen")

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

    def _watch_store(self) -> None:
        """Redraw when anything else (another tab, a CLI job) committed to the store: SQLite's
        data_version on this thread's own connection changes with every commit of another
        connection, so nothing is decoded to find out."""
        version = None
        while not self.closed:
            time.sleep(1.0)
            try:
                self._show_jobs()
            except Exception:  # the tab is closing
                pass
            try:
                now = self.store.data_version()
            except Exception:  # the store is busy or closing; try again next tick
                continue
            if version is not None and now != version:
                try:
                    self.recordings.refresh()
                    if self.row is not None:
                        self.store_changed()
                except Exception:  # a tab that closed meanwhile
                    pass
            version = now
