"""One browser tab: its own recording, frame and editing state; everything it edits goes to the
shared store at once, and it redraws when another tab (or a CLI job) changes the store.

The session holds the state and wires the parts: the image canvas with its status strip
(`canvas`), the transport bar above the tabs and the keyboard (`hotkeys`), the map
(`world_map`), the store watcher (`store_sync`) and the panels, which see it through the
`SessionView` of `ventura_viz.app.panels`. `app` is the server's shared services (the store's
workspace, jobs, the planner, the Rerun viewer): see `AppServices` there.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ventura_viz.app.canvas import Canvas
from ventura_viz.app.panels import escape_markdown, set_if_changed
from ventura_viz.app.render import Layers, compose
from ventura_viz.app.store_sync import StoreWatcher
from ventura_viz.errors import VenturaError
from ventura_viz.geometry import CameraMount, project_robot_points
from ventura_viz.rerun_log import crumbs_at
from ventura_viz.vocab import (
    GROUND_TRUTH_MASK_TOPIC,
    PLAN_MASK_TOPIC,
    PLAN_TOPIC,
    GROUNDED_WAYPOINTS_COLOUR,
    LABELLED_WAYPOINTS_COLOUR,
    MASK_CLASSES,
    PLANNER_HEAT_COLOUR,
)


def mount_of(row, rec) -> CameraMount:
    """The camera mount the workspace resolved for the recording (its robot geometry, with any
    edits), else what the log itself says."""
    from ventura_viz.geometry.robot import stored_mount

    return stored_mount(row.geometry) or CameraMount.for_recording(rec)


# The status strip under the image: its top half is the frame's label, its bottom half the
# review. Colours follow the legend.
LABEL_STATES = {"no label": (215, 215, 215), "auto ok": (165, 165, 165),
                "auto failed": (230, 60, 50), "edited": MASK_CLASSES["edited"].colour,
                "propagated": MASK_CLASSES["propagated"].colour}
REVIEW_STATES = {"unreviewed": (235, 235, 235), "accepted": (40, 90, 210),
                 "rejected": (40, 40, 40)}


def label_states(mask_table: dict, frames: int) -> list[str]:
    """Per frame: edited, propagated, auto ok, auto failed or no label."""
    auto, edited, prop = mask_table.get("auto", {}), mask_table.get("edited", {}), \
        mask_table.get("propagated", {})
    out = []
    for f in range(frames):
        if f in edited:
            out.append("edited")
        elif f in prop:
            out.append("propagated")
        elif f in auto:
            out.append("auto ok" if auto[f]["success"] else "auto failed")
        else:
            out.append("no label")
    return out


def strip_colours(states: list[str], review: np.ndarray) -> np.ndarray:
    """(2, N, 3): the strip's two rows."""
    top = np.array([LABEL_STATES[s] for s in states], np.uint8).reshape(-1, 3)
    bottom = np.array([REVIEW_STATES.get(str(r), (245, 245, 245)) for r in review],
                      np.uint8).reshape(-1, 3)
    return np.stack([top, bottom])


def _swatch(colour, text: str) -> str:
    r, g, b = colour
    return (f'<span style="display:inline-block;width:0.9em;height:0.9em;border:1px solid #555;'
            f'background:rgb({r},{g},{b});vertical-align:middle"></span>&nbsp;{text}')


def legend_html() -> str:
    """The colour of every layer and of the strip's states, as the app draws them."""
    layers = [(MASK_CLASSES["auto"].colour, "auto mask"),
              (MASK_CLASSES["edited"].colour, "edited mask"),
              (MASK_CLASSES["propagated"].colour, "propagated mask"),
              (MASK_CLASSES["ground_truth"].colour, "ground truth"),
              (PLANNER_HEAT_COLOUR, "planner (heat, outline)"),
              (LABELLED_WAYPOINTS_COLOUR, "labelled waypoints"),
              (GROUNDED_WAYPOINTS_COLOUR, "grounded waypoints")]
    strip = [(LABEL_STATES["auto ok"], "auto ok"), (LABEL_STATES["auto failed"], "failed"),
             (REVIEW_STATES["accepted"], "accepted"), (REVIEW_STATES["rejected"], "rejected")]
    return ("<div style='font-size:0.8em;line-height:1.5'>"
            + " &nbsp; ".join(_swatch(c, t) for c, t in layers)
            + "<br/>crumbs: blue (dropped early) to red (late)"
            + "<br/>strip (top: label, bottom: review): "
            + " &nbsp; ".join(_swatch(c, t) for c, t in strip) + "</div>")


@dataclass
class EditState:
    mode: str = "none"             # none, add, subtract, erase, delete_crumbs
    polygon: list = field(default_factory=list)


class Session:
    def __init__(self, app, client):
        from ventura_viz.app import hotkeys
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
        self.canvas = Canvas(client, on_click=self._canvas_click, on_seek=self.show_frame,
                             on_vertex_moved=self._vertex_moved)
        self.layers = Layers()
        self.edit = EditState()
        self.row = self.rec = self.crumbs = self.gt = None
        self.mount = CameraMount()
        self.frame = 0
        self.status = np.zeros(0, "<U10")
        self.states: list[str] = []
        self.mask_table: dict = {}
        self._lock = threading.RLock()
        self.closed = False
        self.selected_run: dict[tuple[int, int], int] = {}   # (recording, frame) -> run id
        self._runs_cache: tuple[tuple[int, int], list] | None = None
        self.shown_frame = -1
        self._saved_position = None
        self._strip_key = None
        self._labels_version = 0
        self._redraws = 0
        self._help = None

        gui = client.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.frame_label = gui.add_text("Shown", "no recording", disabled=True,
                                        hint="frame index and log time")
        # Above the tabs, so it is there whatever the tab: the frame slider, step, play.
        self.playback = playback.PlaybackPanel(self, gui)
        # the frame's label state and, for a failed auto label, why (the quality gate's words)
        self.frame_why = gui.add_markdown("")
        self.legend = gui.add_html(legend_html())
        self.jobs_text = gui.add_text("Jobs", "", disabled=True, visible=False,
                                      hint="auto-labelling of recordings given at start")
        self.jobs_bar = gui.add_progress_bar(0.0, visible=False, animated=True)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Browse", icon="list"):
            self.recordings = recordings.RecordingsPanel(self, gui)
            self.playback.add_options(gui)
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
        self.help_button = gui.add_button("Keyboard and mouse (H)", icon="keyboard")
        self.help_button.on_click(lambda _: self.show_help())
        self.panels = [self.recordings, self.playback, self.layers_panel, self.labels,
                       self.captions, self.planner, self.export, self.rerun]
        self.commands = hotkeys.register(self)
        client.scene.set_up_direction("+z")
        # recordings whose files moved are not opened (the terminal said so at start)
        rows = [r for r in self.store.recordings() if r.id not in app.unavailable]
        if rows:
            rid, frame = self._last_position(rows)
            self.open_recording(rid, frame=frame)
        self.reset_view()
        StoreWatcher(self.store, on_change=self._store_changed_elsewhere,
                     on_tick=self._tick, is_closed=lambda: self.closed,
                     name=f"watch-{client.client_id}")

    # -- helpers -----------------------------------------------------------------------------
    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        # errors stay longer, but close too: a pile of red boxes over the canvas helps nobody
        self.client.add_notification(title, body, color="red" if error else None,
                                     auto_close_seconds=12.0 if error else 4.0,
                                     with_close_button=True)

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
        self.canvas.fit_view()

    def show_help(self) -> None:
        """The keyboard and mouse overlay (H again, Esc or Close shuts it)."""
        from ventura_viz.app.hotkeys import help_html

        if self._help is not None:
            self.close_help()
            return
        gui = self.client.gui
        with gui.add_modal("Keyboard and mouse") as modal:
            gui.add_button("Close (H or Esc)").on_click(lambda _: self.close_help())
            gui.add_html(help_html())
        self._help = modal

    def close_help(self) -> bool:
        if self._help is None:
            return False
        self._help.close()
        self._help = None
        return True

    def hotkey(self, action: str) -> None:
        """A keyboard shortcut (see `hotkeys.HOTKEYS`)."""
        if self.rec is None and action not in ("help",):
            return
        self.guarded(getattr(self, f"hotkey_{action}"))()

    # frame keys
    def hotkey_prev(self): self.playback.key_step(-1)
    def hotkey_next(self): self.playback.key_step(1)
    def hotkey_back10(self): self.playback.key_step(-10)
    def hotkey_forward10(self): self.playback.key_step(10)
    def hotkey_play(self): self.playback.toggle()
    def hotkey_next_failed(self): self.playback.next_failed()
    def hotkey_next_unreviewed(self): self.playback.next_unreviewed()
    # review keys
    def hotkey_accept(self): self.labels.review_and_advance(True)
    def hotkey_reject(self): self.labels.review_and_advance(False)
    def hotkey_accept_propagated(self): self.labels.accept_run()
    def hotkey_undo(self): self.labels.undo_redo(True)
    def hotkey_redo(self): self.labels.undo_redo(False)
    # mask keys
    def hotkey_add_polygon(self): self.labels.set_mode("add")
    def hotkey_subtract_polygon(self): self.labels.set_mode("subtract")
    def hotkey_apply_polygon(self): self.labels.apply_polygon()
    def hotkey_cancel_tool(self):
        self.close_help() or self.labels.close_confirm() or self.labels.set_mode("none")
    def hotkey_undo_vertex(self): self.labels.undo_vertex()
    def hotkey_propagate(self): self.labels.propagate()
    def hotkey_reset_mask(self): self.labels.reset_mask()
    # view keys
    def hotkey_toggle_tracks(self): self.layers_panel.toggle("tracks")
    def hotkey_toggle_auto_mask(self): self.layers_panel.toggle("auto_mask")
    def hotkey_toggle_edited_mask(self): self.layers_panel.toggle("edited_mask")
    def hotkey_toggle_ground_truth(self): self.layers_panel.toggle("ground_truth")
    def hotkey_toggle_waypoints(self): self.layers_panel.toggle("waypoints")
    def hotkey_toggle_plan(self): self.layers_panel.toggle("plan")
    def hotkey_fit_view(self): self.reset_view()
    def hotkey_help(self): self.show_help()

    # -- where the last tab left off -----------------------------------------------------------
    @property
    def _position_file(self):
        return self.ws.root / "app_state.json"

    def _last_position(self, rows) -> tuple[int, int]:
        """The recording and frame the app was last at (any tab), else the first recording."""
        try:
            got = json.loads(self._position_file.read_text())
            rid, frame = int(got["recording"]), int(got["frame"])
            row = next(r for r in rows if r.id == rid)
            return row.id, int(np.clip(frame, 0, row.frames - 1))
        except FileNotFoundError:
            return rows[0].id, 0
        except (OSError, ValueError, KeyError, TypeError, AttributeError, StopIteration):
            self.notify("Where you left off is unknown",
                        f"{self._position_file.name} could not be read (or names a recording "
                        "no longer here): opening the first recording.")
            return rows[0].id, 0

    def _save_position(self) -> None:
        if self.row is None:
            return
        pos = (self.row.id, self.frame)
        if pos == self._saved_position:
            return
        tmp = self._position_file.with_name(f".app_state.{os.getpid()}.{id(self)}.tmp")
        try:
            tmp.write_text(json.dumps({"recording": pos[0], "frame": pos[1],
                                       "saved_at": time.time()}))
            os.replace(tmp, self._position_file)   # never half a file
            self._saved_position = pos
        except OSError:
            tmp.unlink(missing_ok=True)

    def _tick(self) -> None:
        self._show_jobs()
        self._save_position()

    # -- recording / frame ---------------------------------------------------------------------
    def open_recording(self, recording_id: int, frame: int = 0) -> None:
        with self._lock:
            row = self.store.recording(recording_id)
            rec = self.ws.open_recording(recording_id)
            self.row, self.rec = row, rec
            self.mount = mount_of(row, rec)
            self.gt = rec.channels.get(GROUND_TRUTH_MASK_TOPIC)
            self.frame = int(np.clip(frame, 0, len(rec) - 1))
            self.edit = EditState()
            self.canvas.draw_polygon([])
            self.canvas.reset_strip()
            self._strip_key = None
            self.reload_labels()
            if self.canvas.size != self.size:
                self.canvas.size = self.size
                self.canvas.fit_view()
            for p in self.panels:
                p.on_recording()
            self.show_frame(self.frame)

    def reload_labels(self) -> None:
        ts = self.store.latest_track_set(self.row.id)
        self.track_set = ts
        self.crumbs = ts.crumbs if ts is not None else None
        self.mask_table = self.store.mask_table(self.row.id)
        self.status = self.store.review_status(self.row.id, self.row.frames)
        self.states = label_states(self.mask_table, self.row.frames)
        self._runs_cache = None
        self._labels_version += 1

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

    def recorded_plan(self, f: int) -> dict | None:
        """The plan a closed-loop rollout recorded at frame `f` (its mask channel and plan
        message), drawn like a planner run when no run of the app's own is kept there."""
        if self.rec is None or PLAN_TOPIC not in self.rec.texts:
            return None
        ch = self.rec.channels.get(PLAN_MASK_TOPIC)
        plan = {"likelihood": None, "mask": None, "waypoints": None}
        if ch is not None and ch.has(f):   # the oracle and straight ahead plan no mask
            heat = ch.get(f)[:, :, 0].astype(np.float32) / 255
            plan.update(likelihood=heat, mask=heat >= 0.5)
        text = self.rec.text_at(PLAN_TOPIC, f)
        if text:
            try:
                wp = json.loads(text).get("waypoints")
            except ValueError:
                wp = None
            if wp:
                plan["waypoints"] = np.asarray(wp, np.float32)
        return plan

    def show_frame(self, index: int) -> None:
        if self.rec is None:
            return
        index = int(np.clip(index, 0, len(self.rec) - 1))
        with self._lock:
            if index != self.frame and self.edit.polygon:
                self.edit.polygon = []   # a polygon belongs to the frame it was drawn on
            self.frame = index
            self.redraw()
            for p in self.panels:
                p.on_frame()

    def masks_at(self, f: int) -> dict:
        out = {}
        for kind in ("auto", "edited", "propagated", "predicted", "ground_truth"):
            if f in self.mask_table.get(kind, {}):
                out[kind] = self.store.get_mask(self.row.id, f, kind)[0]
        if "ground_truth" not in out and self.gt is not None and self.gt.has(f):
            out["ground_truth"] = self.gt.get(f)[:, :, 0] > 127
        return out

    def label_mask(self, f: int) -> np.ndarray:
        got = self.store.get_mask(self.row.id, f)
        w, h = self.size
        return got[0] if got is not None else np.zeros((h, w), bool)

    def is_failed(self, f: int) -> bool:
        """The frame's auto label failed and nobody has given it a mask since."""
        return self.states[f] in ("auto failed", "no label") if f < len(self.states) else False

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
        latest = self.shown_run(f) or self.recorded_plan(f)
        if latest is not None:
            heat, plan_mask = latest["likelihood"], latest["mask"]
            if latest.get("waypoints") is not None and self.rec.intrinsics is not None:
                pts = np.vstack([[0, 0, 0], latest["waypoints"]])
                uv, ok = project_robot_points(pts, self.mount, self.rec.intrinsics)
                wps.append((uv[ok], GROUNDED_WAYPOINTS_COLOUR))
        def draw(scale: int) -> np.ndarray:
            return compose(frame, self.layers, masks=masks, crumbs=crumbs, trails=trails,
                           waypoints_px=wps, plan_heat=heat, plan_mask=plan_mask, scale=scale)

        img = draw(1)
        self._redraws += 1
        if self.size[0] <= 480:
            # A small frame is stretched to fill the canvas: once the frame stays put, send it
            # again drawn at 2x so lines and crumbs are crisp (scrubbing stays at 1x speed).
            self._sharpen_later(self._redraws, lambda: draw(2))
        with self.client.atomic():
            self.canvas.draw(img)
            self.canvas.draw_polygon(self.edit.polygon, self.polygon_colour)
            if self._strip_key != self._labels_version:
                self.canvas.draw_strip(strip_colours(self.states, self.status), f)
                self._strip_key = self._labels_version
            else:
                self.canvas.move_cursor(f)
            self.recordings.update_map(
                f, waypoints=wp[0] if wp is not None and self.layers.waypoints else None,
                plan_waypoints=(latest["waypoints"] if latest is not None and self.layers.plan
                                else None))
            set_if_changed(self.frame_label, self.describe_frame())
            set_if_changed(self.frame_why, self.describe_label(), "content")
        self.shown_frame = f

    def _sharpen_later(self, token: int, make, delay_s: float = 0.35) -> None:
        def run() -> None:
            time.sleep(delay_s)
            if token != self._redraws or self.closed:
                return
            img = make()
            with self._lock:
                if token == self._redraws:
                    self.canvas.draw(img)
        threading.Thread(target=run, daemon=True).start()

    @property
    def polygon_colour(self) -> tuple[int, int, int]:
        return (255, 60, 60) if self.edit.mode == "subtract" else (255, 255, 255)

    def describe_frame(self) -> str:
        f = self.frame
        t = (self.rec.timestamps_ns[f] - self.rec.timestamps_ns[0]) / 1e9
        return f"frame {f} / {len(self.rec) - 1}  t={t:.2f} s"

    def describe_label(self) -> str:
        """The frame's label and review state in words, and why an auto label failed."""
        f = self.frame
        state = self.states[f] if f < len(self.states) else "no label"
        review = str(self.status[f]) if f < len(self.status) else "unreviewed"
        colour = LABEL_STATES.get(state, (200, 200, 200))
        head = f"{_swatch(colour, '')} **{state}**, {review}"
        lines = [head]
        if state == "propagated":
            q = self.mask_table["propagated"][f]["quality"]
            src = " and ".join(str(k) for k in q.get("from", []))
            lines.append(f"carried from keyframe {src} ({escape_markdown(q.get('method', ''))})")
        meta = self.mask_table.get("auto", {}).get(f)
        if meta is not None and not meta["success"]:
            q = meta.get("quality", {})
            why = q.get("reason") or "failed the quality gate"
            if state != "auto failed":   # fixed since: say so, briefly
                lines.append("(its auto label had failed; this mask replaces it)")
                return "  \n".join(lines)
            figures = []
            if "visible_crumbs" in q:
                figures.append(f"{q['visible_crumbs']} crumbs seen")
            if "drops_left" in q and "drops" not in why:
                figures.append(f"drops left {q['drops_left']} / right {q['drops_right']}")
            fitted = q.get("inside_fraction", 0) > 0 or q.get("solidity", 0) > 0
            if fitted:   # only a fitted ribbon has these
                figures.append(f"inside {q['inside_fraction']:.0%}, "
                               f"solidity {q['solidity']:.2f}")
            lines.append(f"**Auto label failed:** {escape_markdown(why)}"
                         + (f" ({escape_markdown(', '.join(figures))})" if figures else ""))
            lines.append("Fix it: **P**, click the path's outline, **Enter**; the fix is "
                         "carried on to the failed frames after it.")
        return "  \n".join(lines)

    # -- pointer ---------------------------------------------------------------------------------
    def _canvas_click(self, px: tuple[float, float]) -> None:
        with self._lock:   # viser runs callbacks on a thread pool: one click at a time
            self.labels.on_canvas_click(px)

    def _vertex_moved(self, i: int, px: tuple[float, float]) -> None:
        with self._lock:
            self.labels.on_vertex_moved(i, px)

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
