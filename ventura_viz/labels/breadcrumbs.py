"""Breadcrumbs: points dropped under the robot every `interval_s`, tracked through the reversed
video. A crumb dropped at frame s marks ground the robot covers at time s, so in every earlier
frame the visible crumbs dropped later trace the robot's future path (paper, section III-C).

Tracks are stored banded: crumb n has `horizon` slots, slot h being its position at frame
`seed_frame[n] - h`; memory grows with the number of crumbs, not crumbs x frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ventura_viz.geometry import CameraMount
from ventura_viz.io.recording import CameraIntrinsics, Recording
from ventura_viz.tracking.base import Tracker

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class FootprintRegion:
    """Where crumbs are seeded: the left and right rails of a bottom-centred box, or, from the
    robot's geometry, of the trapezoid its footprint's edges make on the ground in the image.

    Attributes:
        width_frac: box width (at its top row) as a fraction of the image width.
        height_frac: box height as a fraction of the image height.
        rows: crumbs per rail, stacked vertically.
        cols: crumbs per rail across the rail strip (1: a single column on the box edge, so the
            crumbs lie on the ribbon's border and the inside-fraction gate means what it says).
        strip_frac: rail strip width as a fraction of the box width, centred on the box edge.
        bottom_width_frac: width at the bottom row (None: as at the top; a perspective
            trapezoid is wider at the bottom).
        center_frac: horizontal centre at the top row, as a fraction of the image width.
        bottom_center_frac: centre at the bottom row (None: as at the top).
        bottom_frac: the box's bottom row as a fraction of the image height (below it the
            image may show the robot itself).
    """

    width_frac: float = 0.2
    height_frac: float = 0.15
    rows: int = 8
    cols: int = 1
    strip_frac: float = 0.0
    bottom_width_frac: float | None = None
    center_frac: float = 0.5
    bottom_center_frac: float | None = None
    bottom_frac: float = 1.0

    def points(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) seed pixels and (K,) rail side for an image of `width` x `height`."""
        bh = self.height_frac * height
        bottom = min(self.bottom_frac * height, height) - 3
        ys = np.linspace(bottom - bh + 3, bottom, self.rows)
        # 0 at the top row of the box, 1 at its bottom row: the rails are straight lines.
        a = (ys - ys[0]) / max(ys[-1] - ys[0], 1e-9)
        bw_top = self.width_frac * width
        bw_bot = (self.bottom_width_frac if self.bottom_width_frac is not None
                  else self.width_frac) * width
        c_top = self.center_frac * width
        c_bot = (self.bottom_center_frac if self.bottom_center_frac is not None
                 else self.center_frac) * width
        pts, sides = [], []
        for side, sign in ((LEFT, -1.0), (RIGHT, 1.0)):
            for y, t in zip(ys, a):
                bw = bw_top + t * (bw_bot - bw_top)
                edge = c_top + t * (c_bot - c_top) + sign * bw / 2
                strip = self.strip_frac * bw
                xs = (np.linspace(edge - strip / 2, edge + strip / 2, self.cols) if self.cols > 1
                      else np.array([edge]))
                for x in xs:
                    pts.append((np.clip(x, 2, width - 3), y))
                    sides.append(side)
        return np.asarray(pts, np.float32), np.asarray(sides, np.int8)


def ground_row_point(intr: CameraIntrinsics, mount: CameraMount, v: float
                     ) -> np.ndarray | None:
    """The ground point (robot frame) seen at image row `v` on the principal column, or None
    when that row looks above the horizon."""
    ray_cam = np.array([0.0, (v - intr.cy) / intr.fy, 1.0])
    T = mount.robot_from_camera()
    d = T[:3, :3] @ ray_cam
    if d[2] >= -1e-6:
        return None
    return T[:3, 3] + d * (-T[2, 3] / d[2])


def region_from_geometry(intr: CameraIntrinsics, mount: CameraMount, robot_width_m: float,
                         height_frac: float = 0.15, front_m: float = 0.0
                         ) -> FootprintRegion | None:
    """The trapezoid the robot's footprint edges (robot y = +-width / 2) make on the ground
    over the bottom `height_frac` of the image, or None when those rows do not see the ground
    (camera looking up). Rows that would show ground closer than the front of the footprint
    (`front_m` ahead of the camera) see the robot itself: the box starts above them."""
    from ventura_viz.geometry import project_robot_points

    H, W = intr.height, intr.width
    bottom = float(H)
    near = ground_row_point(intr, mount, H - 3)
    if near is None:
        return None
    front_x = mount.forward_m + front_m
    if front_m > 0 and near[0] < front_x:
        uv, ok = project_robot_points(np.array([[front_x, 0.0, 0.0]]), mount, intr)
        if not ok[0] or uv[0, 1] < H * (0.3 + height_frac):
            return None
        bottom = float(uv[0, 1])
    top_v = bottom - height_frac * H
    far = ground_row_point(intr, mount, top_v)
    near = ground_row_point(intr, mount, bottom - 3)
    if far is None or near is None:
        return None
    half = robot_width_m / 2
    pts = np.array([[far[0], half, 0], [far[0], -half, 0], [near[0], half, 0],
                    [near[0], -half, 0]])
    uv, ok = project_robot_points(pts, mount, intr)
    if not ok.all():
        return None
    (lt, rt, lb, rb) = uv[:, 0] / W
    return FootprintRegion(width_frac=float(np.clip(rt - lt, 0.02, 0.98)), height_frac=height_frac,
                           bottom_width_frac=float(np.clip(rb - lb, 0.02, 1.5)),
                           center_frac=float((lt + rt) / 2), bottom_center_frac=float((lb + rb) / 2),
                           bottom_frac=bottom / H)


def above_horizon(points: np.ndarray, intr: CameraIntrinsics, mount: CameraMount,
                  margin_px: float = 2.0) -> np.ndarray:
    """Which pixels (M, 2) lie above the ground's horizon (or within `margin_px` of it): no
    ground crumb can be seen there."""
    n = np.linalg.inv(mount.robot_from_camera())[:3, :3] @ np.array([0.0, 0.0, 1.0])
    line = np.linalg.inv(intr.K).T @ n          # l . (u, v, 1) > 0 below the horizon
    line = line / np.hypot(line[0], line[1])
    if line[1] < 0:                             # orient: positive towards the image bottom
        line = -line
    side = points[..., 0] * line[0] + points[..., 1] * line[1] + line[2]
    return side < margin_px


def ground_ahead_m(points: np.ndarray, intr: CameraIntrinsics, mount: CameraMount) -> np.ndarray:
    """How far ahead of the robot centre (metres, robot x) the ground seen at each seed pixel
    lies; inf where the pixel does not see the ground."""
    rays = np.c_[(points[:, 0] - intr.cx) / intr.fx, (points[:, 1] - intr.cy) / intr.fy,
                 np.ones(len(points))]
    T = mount.robot_from_camera()
    d = rays @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[:, 2] < -1e-6, -T[2, 3] / d[:, 2], np.inf)
    return np.where(np.isfinite(s), T[0, 3] + d[:, 0] * s, np.inf)


def past_route_end(rec: Recording, seed_of: np.ndarray, ahead_m: np.ndarray) -> np.ndarray:
    """Crumbs marking ground the robot never reaches: dropped `ahead_m` in front of it when less
    than that is left to drive (the last metre of every recording, and while it stands still at
    the end). Needs odometry; all False without it."""
    poses = rec.poses
    if poses is None:
        return np.zeros(len(seed_of), bool)
    xy = poses[:, :2, 3]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return (arc[-1] - arc[seed_of]) < ahead_m


def path_seeds(poses: np.ndarray, ground, base_pts: np.ndarray) -> Callable[[int], np.ndarray]:
    """Seed pixels that sit on the path the robot will drive, from a short stretch of odometry.

    A seed pixel of the box sees ground x metres ahead and y to the side (a rail). Crumbs mark
    where the robot will be: instead of the point x ahead along today's heading (outside the
    path on a curve, by about x^2 / 2R: over a metre for a car that first sees the road 7 m
    ahead), take the robot's pose once it has driven x further and put the crumb y to its
    side. Only the next few metres of odometry are used, so drift does not matter; the
    tracker still carries every crumb back through the video on its own."""
    xy_box, seen = ground.to_ground(base_pts)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2, 3], axis=0),
                                                          axis=1))])

    def seeds(frame: int) -> np.ndarray:
        pts = base_pts.copy()
        target = arc[frame] + np.maximum(xy_box[:, 0], 0.0)
        j = np.searchsorted(arc, target)
        ok = seen & (j < len(arc)) & (arc[-1] - arc[frame] > 0.5)
        if not ok.any():
            return pts
        j = np.minimum(j, len(arc) - 1)
        inv = np.linalg.inv(poses[frame])
        rel = inv[None] @ poses[j]                            # robot(frame) from robot(j)
        side = np.c_[np.zeros(len(j)), xy_box[:, 1], np.zeros(len(j)), np.ones(len(j))]
        p = np.einsum("nij,nj->ni", rel, side)[:, :2]
        uv, front = ground.to_image(p)
        w, h = ground.intr.width, ground.intr.height
        good = ok & front & (uv[:, 0] >= 2) & (uv[:, 0] <= w - 3) & (uv[:, 1] >= 0) & \
            (uv[:, 1] <= h - 1)
        pts[good] = uv[good]
        return pts

    return seeds


def seed_frames(timestamps_ns: np.ndarray, interval_s: float) -> np.ndarray:
    """Frames at which crumbs are dropped: the first frame at or after every `interval_s`."""
    t = (timestamps_ns - timestamps_ns[0]) / 1e9
    marks = np.arange(0.0, t[-1] + 1e-9, interval_s)
    frames = np.unique(np.searchsorted(t, marks - 1e-9))
    return frames[frames < len(timestamps_ns)]


@dataclass
class BandedTracks:
    """All crumbs of a recording. Slot h of crumb n is its state at frame seed_frame[n] - h."""

    tracks: np.ndarray       # (N, horizon, 2) float32
    visibility: np.ndarray   # (N, horizon) bool
    seed_frame: np.ndarray   # (N,) int32
    side: np.ndarray         # (N,) int8
    disabled: np.ndarray     # (N,) bool

    @property
    def horizon(self) -> int:
        return self.tracks.shape[1]

    def at_frame(self, frame: int, *, later_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Indices and (M, 2) positions of crumbs visible at `frame` (dropped after it when
        `later_only`)."""
        h = self.seed_frame - frame
        ok = (h >= (1 if later_only else 0)) & (h < self.horizon) & ~self.disabled
        idx = np.nonzero(ok)[0]
        vis = self.visibility[idx, h[idx]]
        idx = idx[vis]
        return idx, self.tracks[idx, h[idx]]

    def trails(self, idx: np.ndarray, frame: int, length: int) -> list[np.ndarray]:
        """`trail` for many crumbs at once (the app draws a few hundred per frame)."""
        idx = np.asarray(idx, int)
        hs = (self.seed_frame[idx] - frame)[:, None] - np.arange(length)[None, :]
        ok = (hs >= 0) & (hs < self.horizon)
        hc = np.clip(hs, 0, self.horizon - 1)
        ok &= self.visibility[idx[:, None], hc]
        pts = self.tracks[idx[:, None], hc]
        return [pts[i][ok[i]] for i in range(len(idx))]

    def trail(self, n: int, frame: int, length: int) -> np.ndarray:
        """Crumb n's visible positions from `frame` towards its drop frame (at most `length`)."""
        h0 = int(self.seed_frame[n] - frame)
        hs = np.arange(h0, max(h0 - length, -1), -1)
        hs = hs[(hs >= 0) & (hs < self.horizon)]
        hs = hs[self.visibility[n, hs]]
        return self.tracks[n, hs]


def concat_tracks(parts: list["BandedTracks"], horizon: int) -> "BandedTracks":
    """Chunks (in crumb order) joined into one set."""
    if not parts:
        return BandedTracks(np.zeros((0, horizon, 2), np.float32), np.zeros((0, horizon), bool),
                            np.zeros(0, np.int32), np.zeros(0, np.int8), np.zeros(0, bool))
    if len(parts) == 1:
        return parts[0]
    return BandedTracks(*(np.concatenate([getattr(p, k) for p in parts])
                          for k in ("tracks", "visibility", "seed_frame", "side", "disabled")))


def track_breadcrumbs(rec: Recording, tracker: Tracker, region: FootprintRegion, *,
                      interval_s: float = 0.25, horizon: int = 120, window_seeds_frames: int = 100,
                      mount: CameraMount | None = None,
                      on_window: Callable[[int, int, "BandedTracks"], None] | None = None,
                      on_chunk: Callable[[int, "BandedTracks"], None] | None = None,
                      trim_past_end: bool = True,
                      seed_points: Callable[[int], np.ndarray] | None = None,
                      progress: Callable[[int], None] | None = None,
                      windows: tuple[int, int] | None = None) -> "BandedTracks | None":
    """Seed and track every crumb of `rec` through its reversed video, window by window.

    Windows are cut in forward frames [a, b) of seeds; each window's clip is frames
    [a - horizon, b) played backwards, so memory holds one window of frames. After each window
    `on_window(a, b, live)` is called: frames [a, b) then have all the crumbs they need in
    `live` (the crumbs of the windows that can still be seen, in crumb order).

    Without `on_chunk`, every crumb is returned at the end as one BandedTracks. With it, each
    window's crumbs are handed over as `on_chunk(first_crumb_index, chunk)` as soon as no
    earlier frame can see them and then forgotten, so memory does not grow with the
    recording's length; the function then returns None.

    With `trim_past_end` (and odometry, intrinsics) crumbs that mark ground beyond the end of
    the robot's route are marked `disabled` from the start: see `past_route_end`. With a
    `mount` and intrinsics, no crumb is ever visible above the ground's horizon, whatever the
    tracker says.

    `windows=(i0, i1)` does only windows i0 .. i1-1 (window 0 ends at the last frame; see
    `window_bounds`), for splitting a long recording into pieces labelled apart: the windows
    just after i0 are tracked again first (their crumbs reach into window i0) but neither
    reported nor handed over, so the pieces together give exactly the result of one pass.
    """
    width, height = rec.image_size
    base_pts, base_sides = region.points(width, height)
    seeds = seed_frames(rec.timestamps_ns, interval_s)
    K = len(base_pts)
    poses = rec.poses
    T = len(rec)
    ahead = None
    intr = rec.intrinsics
    if intr is None and mount is not None:
        from ventura_viz.geometry import assumed_intrinsics

        intr = assumed_intrinsics(width, height)
    if trim_past_end and poses is not None and intr is not None:
        ahead = ground_ahead_m(base_pts, intr, mount or CameraMount.for_recording(rec))
    live: list[tuple[int, BandedTracks, bool]] = []   # newest window (earliest seeds) last
    kept: list[tuple[int, BandedTracks]] = []

    def hand_over(item: tuple[int, BandedTracks, bool]) -> None:
        first_crumb, chunk, own = item
        if not own:      # a warm-up window: another piece hands these crumbs over
            return
        if on_chunk is not None:
            on_chunk(first_crumb, chunk)
        else:
            kept.append((first_crumb, chunk))

    bounds = window_bounds(T, window_seeds_frames)
    first, stop = (0, len(bounds)) if windows is None else windows
    # Windows whose crumbs are still visible in window `first` (see the hand-over rule below).
    warm = max(0, first - warmup_windows(horizon, window_seeds_frames))
    last_frame = None
    for i in range(warm, min(stop, len(bounds))):
        a, b = bounds[i]
        own = i >= first
        s0, s1 = np.searchsorted(seeds, a), np.searchsorted(seeds, b)
        n = (s1 - s0) * K
        lo = max(0, a - horizon + 1)
        frames = list(range(b - 1, lo - 1, -1))  # reversed time
        if n:
            seed_of = np.repeat(seeds[s0:s1], K).astype(np.int32)
            beyond = (past_route_end(rec, seed_of, np.tile(ahead, s1 - s0)) if ahead is not None
                      else np.zeros(n, bool))
            chunk = BandedTracks(np.zeros((n, horizon, 2), np.float32), np.zeros((n, horizon), bool),
                                 seed_of, np.tile(base_sides, s1 - s0), beyond)
            clip = []
            for f in frames:
                last_frame = _frame_or_previous(rec, f, last_frame)
                clip.append(last_frame)
            video = np.stack(clip)
            del clip
            if seed_points is None:
                pts = base_pts[np.arange(n) % K]
            else:
                pts = np.concatenate([seed_points(int(f)) for f in seeds[s0:s1]])
            queries = np.c_[(b - 1 - seed_of).astype(np.float32), pts].astype(np.float32)
            context = {}
            if tracker.needs_geometry:
                # the tracker gets the log's own intrinsics only: it must know when they are a
                # guess (`intr` may be assumed for a video without calibration)
                context = {"poses": None if poses is None else poses[frames],
                           "intrinsics": rec.intrinsics, "mount": mount, "frame_ids": frames}
            tr, vi = tracker.track(video, queries, **context)
            del video
            if mount is not None and intr is not None:
                vi = vi & ~above_horizon(tr, intr, mount)
            t0 = b - 1 - seed_of                         # reversed index of each drop frame
            for j in range(n):
                span = min(horizon, len(frames) - int(t0[j]))
                chunk.tracks[j, :span] = tr[t0[j]:t0[j] + span, j]
                chunk.visibility[j, :span] = vi[t0[j]:t0[j] + span, j]
            live.append((int(s0) * K, chunk, own))
        if own and on_window is not None:
            on_window(a, b, concat_tracks([c for _, c, _ in reversed(live)], horizon))
        if own and progress is not None:
            progress(b - a)
        # Frames still to come are < a; one sees crumbs dropped before it + horizon only.
        while live and int(live[0][1].seed_frame.min()) >= a - 1 + horizon:
            hand_over(live.pop(0))
    for item in live:
        hand_over(item)
    if on_chunk is not None:
        return None
    kept.sort(key=lambda item: item[0])
    return concat_tracks([c for _, c in kept], horizon)


def window_bounds(frames: int, window_frames: int) -> list[tuple[int, int]]:
    """Seed windows [a, b) in the order they are tracked: from the end of the recording back
    (window 0 ends at the last frame; the last window may be shorter)."""
    out, b = [], frames
    while b > 0:
        a = max(0, b - window_frames)
        out.append((a, b))
        b = a
    return out


def warmup_windows(horizon: int, window_frames: int) -> int:
    """How many windows before window i (in tracking order) hold crumbs visible in it: a crumb
    dropped at s is seen back to s - horizon + 1."""
    return int(np.ceil((horizon - 1) / window_frames))


def _frame_or_previous(rec: Recording, index: int, fallback: np.ndarray | None) -> np.ndarray:
    """A frame that fails to decode is replaced by its neighbour so tracking can continue."""
    from ventura_viz.errors import FrameDecodeError

    try:
        return rec.frame(index)
    except FrameDecodeError:
        rec.metadata.setdefault("decode_failures", []).append(index)
        if fallback is not None:
            return fallback
        w, h = rec.image_size
        return np.zeros((h, w, 3), np.uint8)
