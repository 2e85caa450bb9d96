"""Rerun recordings of everything: frames, poses, breadcrumb tracks, masks, waypoints, captions,
label quality, planner runs and training curves, in one layout shared by the CLI, the app and
training.

Entity layout:
    /world                      3D, z up; /world/trajectory the robot's path
    /world/robot                robot pose per frame; /world/robot/waypoints (robot frame)
    /world/robot/camera         pinhole + camera mount; image, masks, crumbs as children
    /captions, /log             caption text, events
    /quality/*, /train/*        scalar series
Timelines: `frame` (sequence) and `log_time` (timestamp).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Iterable

import numpy as np

from ventura_viz.geometry import CameraMount, project_robot_points
from ventura_viz.io.recording import Recording
from ventura_viz.procs import pid_alive
from ventura_viz.vocab import (
    GROUNDED_WAYPOINTS_COLOUR,
    GROUND_TRUTH_MASK_TOPIC,
    MASK_CLASSES,
    PLAN_MASK_TOPIC,
    PLAN_TOPIC,
)

CAMERA = "world/robot/camera"


def drop_time_colours(seed_frames: np.ndarray, n_frames: int) -> np.ndarray:
    """RGB uint8 per crumb from the frame it was dropped at (early blue -> late red), as in the
    paper's breadcrumb figure."""
    import cv2

    t = np.clip(np.asarray(seed_frames, np.float64) / max(n_frames - 1, 1), 0, 1)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    return lut[(t * 255).astype(np.uint8)][:, ::-1].copy()


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin=CAMERA, name="camera + labels"),
                rrb.TextDocumentView(origin="captions", name="caption"),
                row_shares=[4, 1]),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="3D"),
                rrb.TimeSeriesView(origin="quality", name="label quality"),
                row_shares=[3, 2]),
            column_shares=[3, 2]),
        rrb.TimePanel(state="expanded"), collapse_panels=False)


class RerunFile:
    """A RecordingStream saved to `path`, published atomically when closed."""

    def __init__(self, path: str | Path, application_id: str = "ventura_viz",
                 recording_id: str | None = None):
        import rerun as rr

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A short temp name: a long recording name plus a suffix may pass the file system's
        # 255-byte limit, where the final name does not.
        tag = hashlib.sha1(self.path.name.encode("utf-8", "surrogateescape")).hexdigest()[:12]
        self._tmp = self.path.with_name(f".rrd-{tag}.{os.getpid()}.partial")
        for stale in self.path.parent.glob(".rrd-*.partial"):  # what killed writes left
            pid = stale.name.split(".")[-2]
            if pid.isdigit() and not pid_alive(int(pid)):
                stale.unlink(missing_ok=True)
        self.rr = rr
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id)
        self.stream.save(self._tmp, default_blueprint=blueprint())
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.log(CAMERA, rr.AnnotationContext(
            [(0, "background", (0, 0, 0, 0))] +
            [(c.id, c.label, c.colour) for c in MASK_CLASSES.values()]),
            static=True)

    def close(self) -> Path:
        self.stream.flush()
        self.stream.disconnect()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self.stream.disconnect()
        finally:
            Path(self._tmp).unlink(missing_ok=True)

    def __enter__(self) -> "RerunFile":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close() if exc_type is None else self.abort()

    # -- per-frame content ---------------------------------------------------------------------
    def set_frame(self, index: int, t_ns: int) -> None:
        self.stream.set_time("frame", sequence=int(index))
        self.stream.set_time("log_time", timestamp=np.datetime64(int(t_ns), "ns"))

    def log_static_geometry(self, rec: Recording, mount: CameraMount) -> None:
        rr = self.rr
        if rec.poses is not None:
            self.stream.log("world/trajectory", rr.LineStrips3D(
                [rec.poses[:, :3, 3]], colors=[(200, 200, 200)], radii=0.02), static=True)
        T = mount.robot_from_camera()
        self.stream.log(CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
                        static=True)
        if rec.intrinsics is not None:
            w, h = rec.image_size
            self.stream.log(CAMERA, rr.Pinhole(image_from_camera=rec.intrinsics.K,
                                               resolution=[w, h],
                                               camera_xyz=rr.ViewCoordinates.RDF,
                                               image_plane_distance=0.6), static=True)

    def log_frame(self, rec: Recording, i: int) -> None:
        rr = self.rr
        enc = rec.encoded(i)
        if enc.kind in ("jpeg", "png"):
            self.stream.log(f"{CAMERA}/image", rr.EncodedImage(
                contents=bytes(enc.data), media_type=f"image/{enc.kind}"))
        else:
            self.stream.log(f"{CAMERA}/image", rr.Image(rec.frame(i)).compress(jpeg_quality=90))
        if rec.poses is not None:
            P = rec.poses[i]
            self.stream.log("world/robot", rr.Transform3D(translation=P[:3, 3], mat3x3=P[:3, :3]))

    def log_mask(self, kind: str, mask: np.ndarray | None, opacity: float = 0.45) -> None:
        cid = MASK_CLASSES[kind].id
        if mask is None:
            self.stream.log(f"{CAMERA}/mask_{kind}", self.rr.Clear(recursive=False))
            return
        self.stream.log(f"{CAMERA}/mask_{kind}", self.rr.SegmentationImage(
            (np.asarray(mask) > 0).astype(np.uint8) * cid, opacity=opacity, draw_order=1.0 + cid))

    def log_crumbs(self, positions: np.ndarray, colours: np.ndarray,
                   trails: list[np.ndarray] | None = None) -> None:
        rr = self.rr
        self.stream.log(f"{CAMERA}/crumbs", rr.Points2D(positions, colors=colours, radii=2.0,
                                                        draw_order=10.0))
        if trails is not None:
            self.stream.log(f"{CAMERA}/crumb_trails", rr.LineStrips2D(
                trails, colors=colours, radii=0.6, draw_order=9.0))

    def log_waypoints(self, waypoints_robot: np.ndarray, rec: Recording, mount: CameraMount,
                      name: str = "waypoints", colour=(255, 80, 80)) -> None:
        rr = self.rr
        wp = np.vstack([[0.0, 0.0, 0.0], np.asarray(waypoints_robot, np.float64)])
        self.stream.log(f"world/robot/{name}", rr.LineStrips3D([wp], colors=[colour], radii=0.03))
        self.stream.log(f"world/robot/{name}_points", rr.Points3D(wp[1:], colors=[colour],
                                                                   radii=0.06))
        if rec.intrinsics is not None:
            uv, ok = project_robot_points(wp, mount, rec.intrinsics)
            if ok.sum() >= 2:
                self.stream.log(f"{CAMERA}/{name}_2d", rr.LineStrips2D(
                    [uv[ok]], colors=[colour], radii=1.5, draw_order=12.0))

    def log_caption(self, texts: Iterable[str]) -> None:
        body = "\n\n".join(texts) or "(no caption)"
        # Plain text, never markdown: user text must not become markup in the viewer.
        self.stream.log("captions", self.rr.TextDocument(body, media_type="text/plain"))

    def log_scalar(self, path: str, value: float) -> None:
        self.stream.log(path, self.rr.Scalars(float(value)))

    def log_text(self, text: str, level: str = "INFO") -> None:
        self.stream.log("log", self.rr.TextLog(text, level=level))


def crumbs_at(crumbs, frame: int, n_frames: int, trail: int = 3
              ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Visible crumbs at `frame` dropped later than it (they trace the future path), their
    drop-time colours, and trails towards their drop frames."""
    idx, pos = crumbs.at_frame(frame)
    colours = drop_time_colours(crumbs.seed_frame[idx], n_frames)
    return pos, colours, crumbs.trails(idx, frame, trail)


def log_recording(rec: Recording, out: str | Path, *, store=None, recording_id: int | None = None,
                  mount: CameraMount | None = None, frames: Iterable[int] | None = None,
                  progress: bool = False, on_progress=None) -> Path:
    """Write `rec` and (with a store) all its labels to the .rrd file `out`. `on_progress(done,
    total)` is called after each frame."""
    from tqdm import tqdm

    if mount is None and store is not None and recording_id is not None:
        from ventura_viz.geometry.robot import stored_mount

        # what the labeller resolved, with any edits made in the app
        mount = stored_mount(store.geometry(recording_id))
    mount = mount or CameraMount.for_recording(rec)
    frames = list(range(len(rec))) if frames is None else list(frames)
    tracks = store.latest_track_set(recording_id) if store is not None else None
    table = store.mask_table(recording_id) if store is not None else {}
    gt = rec.channels.get(GROUND_TRUTH_MASK_TOPIC)
    recorded_plan = rec.channels.get(PLAN_MASK_TOPIC)   # a closed-loop rollout's plans
    # Any file name, even one that is not UTF-8, as a valid recording id.
    rid = os.fsencode(rec.source.name).decode("utf-8", "backslashreplace")
    with RerunFile(out, recording_id=rid) as rf:
        rf.log_static_geometry(rec, mount)
        last_caption = None
        for n, i in enumerate(tqdm(frames, desc=f"rerun {rid}", unit="frame",
                                   disable=not progress)):
            if on_progress is not None:
                on_progress(n, len(frames))
            rf.set_frame(i, int(rec.timestamps_ns[i]))
            rf.log_frame(rec, i)
            if gt is not None and gt.has(i):
                rf.log_mask("ground_truth", gt.get(i)[:, :, 0] > 127)
            if recorded_plan is not None and recorded_plan.has(i):
                rf.log_mask("predicted", recorded_plan.get(i)[:, :, 0] > 127)
            plan = _recorded_plan_waypoints(rec, i) if PLAN_TOPIC in rec.texts else None
            if plan is not None:
                rf.log_waypoints(plan, rec, mount, name="grounded_waypoints",
                                 colour=GROUNDED_WAYPOINTS_COLOUR)
            if store is None:
                continue
            for kind in ("auto", "edited", "propagated", "predicted"):
                if i in table.get(kind, {}):
                    got = store.get_mask(recording_id, i, kind)
                    rf.log_mask(kind, got[0])
                    if kind == "auto":
                        q = got[2]
                        for key in ("visible_crumbs", "inside_fraction", "solidity"):
                            if key in q:
                                rf.log_scalar(f"quality/{key}", q[key])
                elif kind in ("edited", "propagated") and i - 1 in table.get(kind, {}):
                    rf.log_mask(kind, None)   # a run of them ended: clear the layer
            if tracks is not None:
                rf.log_crumbs(*crumbs_at(tracks.crumbs, i, len(rec)))
            wp = store.get_waypoints(recording_id, i)
            if wp is not None:
                rf.log_waypoints(wp[0], rec, mount)
            caps = tuple(f"[{c.kind}] {c.text}" for c in store.captions(recording_id, i))
            if caps != last_caption:
                rf.log_caption(caps)
                last_caption = caps
    return Path(out)


def _recorded_plan_waypoints(rec: Recording, i: int) -> np.ndarray | None:
    import json

    text = rec.text_at(PLAN_TOPIC, i)
    try:
        wp = json.loads(text).get("waypoints") if text else None
    except (ValueError, AttributeError):
        return None
    return np.asarray(wp, np.float64) if wp else None


def append_planner_run(folder: str | Path, run: dict, *, index: int, title: str,
                       rec: Recording | None = None, mount: CameraMount | None = None) -> Path:
    """Add one planner run to the workspace's Rerun log of planner runs: the folder
    `WS/rerun/planner_runs/`, one file per run (`run-000017.rrd`), all of one recording
    (`planner_runs`), so `rerun WS/rerun/planner_runs/*.rrd` shows them together on the `run`
    timeline. Earlier runs are never rewritten, and each file is published atomically (a run
    killed half-way leaves no torn file; its temp file is removed by the next write)."""
    folder = Path(folder)
    out = folder / f"run-{int(index):06d}.rrd"
    with RerunFile(out, recording_id="planner_runs") as rf:
        rf.stream.set_time("run", sequence=int(index))
        rf.log_text(title)
        rf.stream.log(f"{CAMERA}/image", rf.rr.Image(run["image"]).compress(jpeg_quality=85))
        rf.log_mask("predicted", run["mask"])
        rf.stream.log(f"{CAMERA}/likelihood",
                      rf.rr.DepthImage(np.asarray(run["likelihood"], np.float32)))
        if run.get("waypoints") is not None and rec is not None:
            rf.log_waypoints(run["waypoints"], rec, mount or CameraMount.for_recording(rec),
                             name="plan_waypoints", colour=(0, 200, 255))
    return out
