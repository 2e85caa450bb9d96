"""Rerun recordings of everything: frames, poses, breadcrumb tracks, masks, waypoints, captions,
label quality, planner runs and training curves, in one layout shared by the CLI, the app and
training.

Entity layout:
    /world                      3D, z up; /world/trajectory the robot's path
    /world/robot                robot pose per frame; /world/robot/waypoints (robot frame)
    /world/robot/camera         pinhole + camera mount; image, masks, crumbs as children
    /captions, /log             caption text, events
    /quality/*, /crumb_count/*, /train/*   scalar series
Timelines: `frame` (sequence) and `log_time` (timestamp).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from typing import Iterable

import numpy as np

from ventura_viz.errors import VenturaError
from ventura_viz.geometry import CameraMount, assumed_intrinsics, project_robot_points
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
CRUMB_CLASS_BASE = 100      # crumbs' class ids: CRUMB_CLASS_BASE + drop-time bin
CRUMB_TIME_BINS = 64


def crumb_time_classes(seed_frames: np.ndarray, n_frames: int) -> np.ndarray:
    """Class id per crumb from its drop frame (the bins of `drop_time_colours`): 2 bytes a
    crumb in the recording instead of a colour's 4, the colours in the annotation context."""
    t = np.clip(np.asarray(seed_frames, np.float64) / max(n_frames - 1, 1), 0, 1)
    return (CRUMB_CLASS_BASE + np.minimum((t * CRUMB_TIME_BINS).astype(int),
                                          CRUMB_TIME_BINS - 1)).astype(np.uint16)


def thin_crumbs(crumbs, columns: int = 5, every_nth_drop: int = 2,
                drop_offset: int = 0) -> np.ndarray:
    """Which crumbs Rerun shows by default: of each drop, `columns` crumbs evenly across the
    footprint (both edges included), of every `every_nth_drop`-th drop. A tracked recording
    has hundreds of crumbs in view a frame, which would cost more bytes than its images; the
    kept ones trace the same path and its edges (`log --all-crumbs` logs every one).
    `drop_offset`: how many drops came before these crumbs (a chunk of a longer set)."""
    seeds = np.asarray(crumbs.seed_frame)
    if len(seeds) == 0:
        return np.zeros(0, bool)
    starts = np.r_[0, np.nonzero(np.diff(seeds))[0] + 1]
    sizes = np.diff(np.r_[starts, len(seeds)])
    drop = np.repeat(np.arange(len(starts)), sizes)
    col = np.arange(len(seeds)) - np.repeat(starts, sizes)
    per = np.repeat(sizes, sizes)
    keep_col = np.zeros(len(seeds), bool)
    for k in range(columns):    # evenly spaced column k of each drop's `per` columns
        keep_col |= col == np.round(k * (per - 1) / max(columns - 1, 1)).astype(int)
    return keep_col & ((drop + drop_offset) % every_nth_drop == 0)


def mask_outlines(mask: np.ndarray, epsilon_px: float = 1.0) -> list[np.ndarray]:
    """A mask as closed polygons (outer borders and holes), simplified to `epsilon_px`: a few
    hundred bytes a frame where a class image costs kilobytes, and two layers drawn as
    outlines can be compared where filled ones hide each other."""
    import cv2

    m = (np.asarray(mask) > 0).astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        c = cv2.approxPolyDP(c, epsilon_px, True)[:, 0, :].astype(np.float32) + 0.5
        if len(c) >= 2:
            out.append(np.vstack([c, c[:1]]))
    return out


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
                # fractions (0-1) apart from the crumb count (tens to hundreds), which on one
                # axis flattened them to a line at 0
                rrb.TimeSeriesView(origin="quality", name="label quality"),
                rrb.TimeSeriesView(origin="crumb_count", name="visible crumbs"),
                row_shares=[3, 2, 1]),
            column_shares=[3, 2]),
        rrb.TimePanel(state="expanded"), collapse_panels=False)


# Rerun's file sink stops for good on a full disk, and a flush then waits for ever: logging
# stops first while less than this is free where the file is written (two batches' worth).
MIN_FREE_BYTES = 8 << 20
FULL_DISK_BYTES = 1 << 20        # a flush stuck while less than this is free: the disk is full
# A flush waits in steps of FLUSH_STEP_S; one that writes nothing for STALLED_FLUSH_STEPS steps
# in a row, with room on the disk, has stopped for some other reason and is given up rather
# than waited on for ever (a bound only: the hang that prompted it was a test whose child had
# SIGINT ignored, not a flush).
FLUSH_STEP_S = 5.0
STALLED_FLUSH_STEPS = 3
# Streams whose file writer got stuck all the same (the disk filled from elsewhere): rerun
# waits for ever when such a stream is dropped, so they are kept, and the CLI leaves with
# os._exit (`commands.main`).
ABANDONED_STREAMS: list = []


def check_output(path: str | Path) -> Path:
    """`path` can be written as a Rerun file: not a folder, its parent a folder (made if
    missing) that can be written. Raises a VenturaError naming what is wrong, before any work."""
    from ventura_viz.errors import check_no_file_in_the_way, os_error_reason

    path = Path(path)
    if path.suffix != ".rrd":
        raise VenturaError("output must end in .rrd", path)
    if path.is_dir():
        raise VenturaError("is a folder; give a file name ending in .rrd", path)
    parent = path.parent
    check_no_file_in_the_way(path)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        import tempfile

        # unnamed where the system allows (O_TMPFILE): an interrupt here leaves nothing
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        raise VenturaError(f"cannot write the output there ({os_error_reason(exc)})",
                           parent) from None
    return path


def free_bytes(folder: Path) -> int:
    try:
        st = os.statvfs(folder)
    except OSError:
        return 1 << 62
    return st.f_bavail * st.f_frsize


class RerunFile:
    """A RecordingStream saved to `path`, published atomically when closed."""

    def __init__(self, path: str | Path, application_id: str = "ventura_viz",
                 recording_id: str | None = None, *, filled_masks: bool = False,
                 extra_sinks: tuple = ()):
        import rerun as rr

        self.path = check_output(path)
        # A short temp name: a long recording name plus a suffix may pass the file system's
        # 255-byte limit, where the final name does not.
        tag = hashlib.sha1(self.path.name.encode("utf-8", "surrogateescape")).hexdigest()[:12]
        self._tmp = self.path.with_name(f".rrd-{tag}.{os.getpid()}.partial")
        for stale in self.path.parent.glob(".rrd-*.partial"):  # what killed writes left
            pid = stale.name.split(".")[-2]
            if pid.isdigit() and not pid_alive(int(pid)):
                stale.unlink(missing_ok=True)
        self.rr = rr
        # Chunks of many rows: a chunk per entity and frame (the default tick of a few ms at
        # logging speed) costs an Arrow schema each, more than the data of small layers.
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id,
                                         batcher_config=rr.ChunkBatcherConfig(
                                             flush_tick=1.0, flush_num_bytes=4 << 20,
                                             flush_num_rows=1 << 16))
        # The file, and where asked a viewer it streams to as well (`log --connect`).
        self._check_space()
        self._styled: set[str] = set()
        self.filled_masks = filled_masks
        try:
            self._set_sinks(rr.FileSink(self._tmp), *extra_sinks)
            self._log_static_styles()
        except RuntimeError as exc:
            Path(self._tmp).unlink(missing_ok=True)
            raise VenturaError(f"cannot write the Rerun recording ({exc})", self.path) from None
        except BaseException:   # Ctrl-C / SIGTERM before the caller's `with` holds us
            Path(self._tmp).unlink(missing_ok=True)
            raise

    def _set_sinks(self, *sinks) -> None:
        """`set_sinks`, bounded: it waits for rerun's file writer to start, which never
        happens when the disk filled up just before (seen under load: the test's filler won
        the race and the log waited for ever). Waited on in steps like `_flush`; a stream left
        waiting is abandoned (its release would wait too), with the error a full disk gives."""
        import threading

        failed: list[BaseException] = []

        def run() -> None:
            try:
                self.stream.set_sinks(*sinks, default_blueprint=blueprint())
            except BaseException as exc:   # handed to the caller's thread
                failed.append(exc)

        worker = threading.Thread(target=run, name="rerun-set-sinks", daemon=True)
        worker.start()
        for _ in range(STALLED_FLUSH_STEPS):
            worker.join(FLUSH_STEP_S)
            if not worker.is_alive():
                if failed:
                    raise failed[0]
                return
            if free_bytes(self.path.parent) < FULL_DISK_BYTES:
                break
        ABANDONED_STREAMS.append(self.stream)
        if free_bytes(self.path.parent) < MIN_FREE_BYTES:
            raise RuntimeError("no space left on the device")
        raise RuntimeError(f"Rerun's file writer did not start in "
                           f"{STALLED_FLUSH_STEPS * FLUSH_STEP_S:.0f} s")

    def _log_static_styles(self) -> None:
        rr = self.rr
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        bins = drop_time_colours(np.arange(CRUMB_TIME_BINS) + 0.5, CRUMB_TIME_BINS + 1)
        self.stream.log(CAMERA, rr.AnnotationContext(
            [(0, "background", (0, 0, 0, 0))] +
            [(c.id, c.label, c.colour) for c in MASK_CLASSES.values()] +
            [(CRUMB_CLASS_BASE + k, f"crumb dropped in the {k + 1}. of {CRUMB_TIME_BINS} "
              "parts of the recording", tuple(int(v) for v in bins[k]))
             for k in range(CRUMB_TIME_BINS)]),
            static=True)

    def _check_space(self) -> None:
        free = free_bytes(self.path.parent)
        if free < MIN_FREE_BYTES:
            raise VenturaError(f"no space left on the device ({free / 1e6:.1f} MB free; the "
                               f"Rerun recording needs at least {MIN_FREE_BYTES >> 20} MB to "
                               "go on); nothing was written", self.path)

    def _flush(self) -> None:
        """Flush every sink. Rerun's flush never returns once its file writer has stopped (a
        full disk), so it waits in short steps and gives up when the file stopped growing
        while the disk is full, or for STALLED_FLUSH_STEPS steps whatever the disk."""
        size, stalled = -1, 0
        while True:
            try:
                self.stream.flush(timeout_sec=FLUSH_STEP_S)
                return
            except RuntimeError as exc:
                if "timed out" not in str(exc):
                    raise
            now = Path(self._tmp).stat().st_size if Path(self._tmp).exists() else 0
            stalled = stalled + 1 if now == size else 0
            if stalled and free_bytes(self.path.parent) < FULL_DISK_BYTES:
                raise RuntimeError("no space left on the device")
            if stalled >= STALLED_FLUSH_STEPS:
                raise RuntimeError(f"Rerun's writer wrote nothing for "
                                   f"{STALLED_FLUSH_STEPS * FLUSH_STEP_S:.0f} s")
            size = now

    def close(self) -> Path:
        try:
            self._flush()
            self.stream.disconnect()
        except RuntimeError as exc:   # a sink failed: the disk, or a viewer went away
            # A stuck file writer would make disconnect wait for ever too: the stream is let
            # go (its own clean-up does not wait) and the temp file removed.
            self.abort(disconnect=False)
            raise VenturaError(f"writing the Rerun recording failed ({exc}); nothing was "
                               "written", self.path) from None
        try:
            os.replace(self._tmp, self.path)
        except OSError as exc:
            from ventura_viz.errors import os_error_reason

            Path(self._tmp).unlink(missing_ok=True)
            raise VenturaError(f"cannot put the Rerun recording in place "
                               f"({os_error_reason(exc)}); nothing was written",
                               self.path) from None
        return self.path

    def abort(self, disconnect: bool = True) -> None:
        """Drop the recording. On a full disk rerun's writer may have stopped, and a disconnect
        (or releasing the stream) would then wait for ever: the stream is kept instead."""
        if free_bytes(self.path.parent) < MIN_FREE_BYTES:
            disconnect = False
        try:
            if disconnect:
                self.stream.disconnect()
            else:
                ABANDONED_STREAMS.append(self.stream)
        finally:
            Path(self._tmp).unlink(missing_ok=True)

    def __enter__(self) -> "RerunFile":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close() if exc_type is None else self.abort()

    # -- per-frame content ---------------------------------------------------------------------
    def set_frame(self, index: int, t_ns: int) -> None:
        self._check_space()      # a statvfs: microseconds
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
        w, h = rec.image_size
        # Without intrinsics, the auto-labeller's assumed ones (65 degrees across): without a
        # pinhole the 3D view cannot hold the camera's image and reported errors instead.
        intr = rec.intrinsics or (assumed_intrinsics(w, h) if w and h else None)
        if intr is not None:
            self.stream.log(CAMERA, rr.Pinhole(image_from_camera=intr.K,
                                               resolution=[w, h],
                                               camera_xyz=rr.ViewCoordinates.RDF,
                                               image_plane_distance=0.6), static=True)

    def log_video_asset(self, rec: Recording) -> np.ndarray | None:
        """A recording read from an MP4 file goes in as the file itself (`AssetVideo`, static),
        each frame a reference into it: no re-encoding, the video's own bytes. Returns the
        video's frame times (ns) when it worked and they match the recording's frames; None:
        frames are logged as images."""
        from ventura_viz.io.video_reader import VideoSource

        source = getattr(rec, "source", None)
        if source is None or Path(source).suffix.lower() != ".mp4" or \
                not isinstance(rec.images, VideoSource):
            return None
        try:
            asset = self.rr.AssetVideo(path=source)
            times = np.asarray(asset.read_frame_timestamps_nanos(), np.int64)
        except Exception:   # a codec rerun cannot index: fall back to images
            return None
        if len(times) != len(rec):
            return None
        self.stream.log(f"{CAMERA}/image", asset, static=True)
        return times

    def log_frame(self, rec: Recording, i: int, video: np.ndarray | None = None) -> None:
        rr = self.rr
        if video is not None:
            self.stream.log(f"{CAMERA}/image", rr.VideoFrameReference(
                nanoseconds=int(video[i])))
            if rec.poses is not None:
                P = rec.poses[i]
                self.stream.log("world/robot", rr.Transform3D(translation=P[:3, 3],
                                                              mat3x3=P[:3, :3]))
            return
        enc = rec.encoded(i)
        if enc.kind in ("jpeg", "png"):
            self.stream.log(f"{CAMERA}/image", rr.EncodedImage(
                contents=bytes(enc.data), media_type=f"image/{enc.kind}"))
        else:
            self.stream.log(f"{CAMERA}/image",
                            rr.Image(rec.frame_from(i, enc)).compress(jpeg_quality=90))
        if rec.poses is not None:
            P = rec.poses[i]
            self.stream.log("world/robot", rr.Transform3D(translation=P[:3, 3], mat3x3=P[:3, :3]))

    def _style(self, path: str, archetype) -> None:
        """Constant styling (colours, radii, draw order) logged once, static: per-frame rows
        then carry only the data."""
        if path not in self._styled:
            self.stream.log(path, archetype, static=True)
            self._styled.add(path)

    def log_mask(self, kind: str, mask: np.ndarray | None, opacity: float = 0.45) -> None:
        """A mask layer: outlines by default (`mask_outlines`), a class image (filled) with
        `filled_masks`."""
        rr = self.rr
        cls = MASK_CLASSES[kind]
        path = f"{CAMERA}/mask_{kind}"
        if mask is None:
            self.stream.log(path, rr.Clear(recursive=False))
            return
        if self.filled_masks:
            self.stream.log(path, rr.SegmentationImage(
                (np.asarray(mask) > 0).astype(np.uint8) * cls.id, opacity=opacity,
                draw_order=1.0 + cls.id))
            return
        self._style(path, rr.LineStrips2D.from_fields(colors=[cls.colour], radii=[1.0],
                                                       draw_order=1.0 + cls.id,
                                                       class_ids=[cls.id]))
        self.stream.log(path, rr.LineStrips2D(mask_outlines(mask)))

    def log_crumbs(self, positions: np.ndarray, class_ids: np.ndarray,
                   trails: list[np.ndarray] | None = None) -> None:
        """Crumbs coloured by drop time through the annotation context (`crumb_time_classes`);
        `trails` (towards the drop frames) only where asked: they repeat later frames' data."""
        rr = self.rr
        path = f"{CAMERA}/crumbs"
        self._style(path, rr.Points2D.from_fields(radii=[2.0], draw_order=10.0))
        self.stream.log(path, rr.Points2D.from_fields(positions=positions, class_ids=class_ids))
        if trails is not None:
            self._style(f"{CAMERA}/crumb_trails",
                        rr.LineStrips2D.from_fields(radii=[0.6], draw_order=9.0))
            self.stream.log(f"{CAMERA}/crumb_trails", rr.LineStrips2D.from_fields(
                strips=trails, class_ids=class_ids))

    def log_waypoints(self, waypoints_robot: np.ndarray, rec: Recording, mount: CameraMount,
                      name: str = "waypoints", colour=(255, 80, 80)) -> None:
        rr = self.rr
        wp = np.vstack([[0.0, 0.0, 0.0], np.asarray(waypoints_robot, np.float64)])
        self._style(f"world/robot/{name}",
                    rr.LineStrips3D.from_fields(colors=[colour], radii=[0.03]))
        self._style(f"world/robot/{name}_points",
                    rr.Points3D.from_fields(colors=[colour], radii=[0.06]))
        self.stream.log(f"world/robot/{name}", rr.LineStrips3D.from_fields(
            strips=[wp.astype(np.float32)]))
        self.stream.log(f"world/robot/{name}_points", rr.Points3D.from_fields(
            positions=wp[1:].astype(np.float32)))
        if rec.intrinsics is not None:
            uv, ok = project_robot_points(wp, mount, rec.intrinsics)
            if ok.sum() >= 2:
                self._style(f"{CAMERA}/{name}_2d", rr.LineStrips2D.from_fields(
                    colors=[colour], radii=[1.5], draw_order=12.0))
                self.stream.log(f"{CAMERA}/{name}_2d", rr.LineStrips2D.from_fields(
                    strips=[uv[ok].astype(np.float32)]))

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
    drop-time colours, and trails towards their drop frames (what the app draws)."""
    idx, pos = crumbs.at_frame(frame)
    colours = drop_time_colours(crumbs.seed_frame[idx], n_frames)
    return pos, colours, crumbs.trails(idx, frame, trail)


def rerun_crumbs_at(crumbs, frame: int, n_frames: int, trail: int = 0,
                    keep: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray] | None]:
    """Visible crumbs at `frame` dropped later than it (they trace the future path), of those
    `keep` marks (all when None), their drop-time class ids, and with `trail` > 0 trails of
    that many frames towards their drop frames."""
    idx, pos = crumbs.at_frame(frame)
    if keep is not None:
        sel = keep[idx]
        idx, pos = idx[sel], pos[sel]
    classes = crumb_time_classes(crumbs.seed_frame[idx], n_frames)
    return pos, classes, (crumbs.trails(idx, frame, trail) if trail > 0 else None)


class CrumbWindow:
    """The crumbs that frames in increasing order can see, read chunk by chunk in crumb (drop)
    order: memory holds the chunks within one horizon of the frame, not the recording's whole
    track set, so logging a long recording does not grow with its length. `thin` keeps what
    `thin_crumbs` keeps of the whole set (the drops counted across chunks)."""

    def __init__(self, chunks: Iterable, thin: bool, forget: bool = True):
        self._chunks = iter(chunks)
        self.thin, self.forget = thin, forget
        self._horizon = 1
        self._live: list = []          # (chunk, keep) in drop order
        self._drops = 0                # drops in the chunks read so far
        self._last_seed = -1
        self._done = False
        self._joined = None

    def _read(self) -> bool:
        chunk = next(self._chunks, None)
        if chunk is None:
            self._done = True
            return False
        seeds = np.asarray(chunk.seed_frame)
        if len(seeds) == 0:
            return True
        if seeds[0] < self._last_seed or np.any(np.diff(seeds) < 0):
            raise VenturaError("the stored crumbs are not in drop order; relabel the "
                               "recording (`ventura-viz autolabel --force`)")
        keep = None
        if self.thin:   # a chunk is a tracking window's whole drops: parity goes on across
            keep = thin_crumbs(chunk, drop_offset=self._drops)
            self._drops += 1 + int(np.count_nonzero(np.diff(seeds)))
        self._last_seed = int(seeds[-1])
        self._horizon = chunk.horizon
        self._live.append((chunk, keep))
        self._joined = None
        return True

    def at(self, frame: int):
        """(crumbs, keep): the crumbs that can be seen at `frame` (any earlier chunk dropped)
        and which of them are kept (None: all)."""
        from ventura_viz.labels.breadcrumbs import concat_tracks

        while self.forget and self._live and int(self._live[0][0].seed_frame[-1]) <= frame:
            self._live.pop(0)            # all its crumbs were dropped at or before `frame`
            self._joined = None
        while not self._done and (not self._live or self._last_seed < frame + self._horizon):
            self._read()
        if self._joined is None:
            crumbs = concat_tracks([c for c, _ in self._live], self._horizon)
            keep = np.concatenate([k for _, k in self._live] or [np.zeros(0, bool)]) \
                if self.thin else None
            self._joined = (crumbs, keep)
        return self._joined


def log_recording(rec: Recording, out: str | Path, *, store=None, recording_id: int | None = None,
                  mount: CameraMount | None = None, frames: Iterable[int] | None = None,
                  progress: bool = False, on_progress=None, all_crumbs: bool = False,
                  crumb_trails: int = 0, filled_masks: bool = False,
                  extra_sinks: tuple = ()) -> Path:
    """Write `rec` and (with a store) all its labels to the .rrd file `out`. `on_progress(done,
    total)` is called after each frame.

    Compact by default, about the size of the camera stream: the recording's own JPEGs (or
    its MP4 as a video asset), masks as outlines (`filled_masks`: class images), a thinned
    set of crumbs (`all_crumbs`: every one; `thin_crumbs`) without trails (`crumb_trails`:
    that many frames of trail). `extra_sinks` are more rerun sinks beside the file (a gRPC
    connection to a running viewer)."""
    from tqdm import tqdm

    if mount is None and store is not None and recording_id is not None:
        from ventura_viz.geometry.robot import stored_mount

        # what the labeller resolved, with any edits made in the app
        mount = stored_mount(store.geometry(recording_id))
    mount = mount or CameraMount.for_recording(rec)
    frames = list(range(len(rec))) if frames is None else list(frames)
    crumbs = None
    if store is not None and store.has_track_set(recording_id):
        if all(b > a for a, b in zip(frames, frames[1:])):
            crumbs = CrumbWindow(store.iter_track_chunks(recording_id), thin=not all_crumbs)
        else:   # frames out of order: the whole set, kept
            crumbs = CrumbWindow([store.latest_track_set(recording_id).crumbs],
                                 thin=not all_crumbs, forget=False)
    table = store.mask_frames(recording_id) if store is not None else {}
    gt = rec.channels.get(GROUND_TRUTH_MASK_TOPIC)
    recorded_plan = rec.channels.get(PLAN_MASK_TOPIC)   # a closed-loop rollout's plans
    # Any file name, even one that is not UTF-8, as a valid recording id.
    rid = os.fsencode(rec.source.name).decode("utf-8", "backslashreplace")
    with RerunFile(out, recording_id=rid, filled_masks=filled_masks,
                   extra_sinks=extra_sinks) as rf:
        rf.log_static_geometry(rec, mount)
        video = rf.log_video_asset(rec)
        last_caption = None
        for n, i in enumerate(tqdm(frames, desc=f"rerun {rid}", unit="frame",
                                   disable=not progress)):
            if on_progress is not None:
                on_progress(n, len(frames))
            rf.set_frame(i, int(rec.timestamps_ns[i]))
            rf.log_frame(rec, i, video=video)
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
                if i in table.get(kind, ()):
                    got = store.get_mask(recording_id, i, kind)
                    rf.log_mask(kind, got[0])
                    if kind == "auto":
                        q = got[2]
                        for key in ("inside_fraction", "solidity"):
                            if key in q:
                                rf.log_scalar(f"quality/{key}", q[key])
                        if "visible_crumbs" in q:
                            rf.log_scalar("crumb_count/visible", q["visible_crumbs"])
                elif kind in ("edited", "propagated") and i - 1 in table.get(kind, ()):
                    rf.log_mask(kind, None)   # a run of them ended: clear the layer
            if crumbs is not None:
                visible, keep = crumbs.at(i)
                rf.log_crumbs(*rerun_crumbs_at(visible, i, len(rec), trail=crumb_trails,
                                               keep=keep))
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
    # One image per file: the plan as a filled class image, the way it is drawn in the app.
    with RerunFile(out, recording_id="planner_runs", filled_masks=True) as rf:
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


def rerun_binary() -> str:
    """The rerun-sdk viewer binary itself: the `rerun` console script is a Python wrapper that
    runs it as a grandchild, which signals to the wrapper would not reach."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    return str(Path(sys.executable).with_name("rerun"))
