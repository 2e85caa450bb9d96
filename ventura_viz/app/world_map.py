"""A top-down map of the recording for the side panel: metre grid with a scale bar, the driven
trajectory, the robot now (an arrow), and the frame's labelled and grounded waypoints.

The 3D scene beside the canvas that this replaces (a trajectory line and a frustum without grid
or scale) cost the canvas half the window; a labeller needs the image large, and the map only
for where the robot is and where the path goes. Rerun's 3D view has the rest (crumbs in 3D,
the camera, the quality plot)."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np

from ventura_viz.vocab import GROUNDED_WAYPOINTS_COLOUR, LABELLED_WAYPOINTS_COLOUR

MAP_PX = 260
MAP_PERIOD_S = 0.25   # redraw the map at most this often: it must not slow scrubbing
NICE_STEPS = (0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500)


class MiniMap:
    def __init__(self, gui):
        self.image = gui.add_image(np.full((MAP_PX, MAP_PX, 3), 245, np.uint8), label="Map",
                                   format="png")
        self.legend = gui.add_markdown("")
        self._base = None
        self._fit = None
        self._pending = None
        self._lock = threading.Lock()
        self._last = 0.0
        self._timer: threading.Timer | None = None

    def set_recording(self, rec) -> None:
        self._base = None
        self._pending = None
        if rec.poses is None:
            self.legend.content = "No odometry in this recording: no map."
            self.image.image = np.full((MAP_PX // 4, MAP_PX, 3), 245, np.uint8)
            return
        xy = rec.poses[:, :2, 3]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        span = max(float((hi - lo).max()), 2.0) * 1.15
        centre = (lo + hi) / 2
        px_per_m = MAP_PX / span
        self._fit = (centre, px_per_m)
        img = np.full((MAP_PX, MAP_PX, 3), 250, np.uint8)
        step = next((s for s in NICE_STEPS if s * px_per_m >= 28), NICE_STEPS[-1])
        for k in np.arange(np.floor((centre[0] - span) / step), np.ceil((centre[0] + span) / step)):
            a = self._px(np.array([[k * step, centre[1] - span], [k * step, centre[1] + span]]))
            cv2.line(img, tuple(a[0]), tuple(a[1]), (225, 225, 225), 1)
        for k in np.arange(np.floor((centre[1] - span) / step), np.ceil((centre[1] + span) / step)):
            a = self._px(np.array([[centre[0] - span, k * step], [centre[0] + span, k * step]]))
            cv2.line(img, tuple(a[0]), tuple(a[1]), (225, 225, 225), 1)
        cv2.polylines(img, [self._px(xy)], False, (150, 150, 150), 2, cv2.LINE_AA)
        # scale bar, bottom left
        bar = int(round(step * px_per_m))
        y = MAP_PX - 12
        cv2.line(img, (10, y), (10 + bar, y), (30, 30, 30), 2)
        for x in (10, 10 + bar):
            cv2.line(img, (x, y - 4), (x, y + 4), (30, 30, 30), 2)
        cv2.putText(img, f"{step:g} m", (14 + bar, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (30, 30, 30), 1, cv2.LINE_AA)
        self._base = img
        self.legend.content = (f"Grid {step:g} m; up is the log's +x. Grey: the drive; "
                               "black arrow: the robot now; red: labelled waypoints; "
                               "white: grounded waypoints of the plan shown.")

    def _px(self, xy: np.ndarray) -> np.ndarray:
        centre, s = self._fit
        # world +x up the map, +y to the left
        u = MAP_PX / 2 - (xy[:, 1] - centre[1]) * s
        v = MAP_PX / 2 - (xy[:, 0] - centre[0]) * s
        return np.round(np.c_[u, v]).astype(np.int32)

    def update(self, rec, frame: int, *, waypoints: np.ndarray | None,
               plan_waypoints: np.ndarray | None) -> None:
        """Show `frame` on the map, soon: while scrubbing only the latest frame is drawn, at
        most every MAP_PERIOD_S, off the scrubbing path."""
        with self._lock:
            self._pending = (rec, frame, waypoints, plan_waypoints)
            if self._timer is not None:
                return
            wait = max(0.0, self._last + MAP_PERIOD_S - time.monotonic())
            self._timer = threading.Timer(wait, self._flush)
            self._timer.daemon = True
            self._timer.start()

    def _flush(self) -> None:
        with self._lock:
            args, self._pending, self._timer = self._pending, None, None
            self._last = time.monotonic()
        if args is not None:
            try:
                self._draw(*args)
            except Exception:  # a tab that closed meanwhile
                pass

    def _draw(self, rec, frame: int, waypoints, plan_waypoints) -> None:
        if self._base is None:
            return
        img = self._base.copy()
        pose = rec.poses[frame]
        for pts, colour in ((waypoints, LABELLED_WAYPOINTS_COLOUR),
                            (plan_waypoints, GROUNDED_WAYPOINTS_COLOUR)):
            if pts is None:
                continue
            world = (np.c_[pts, np.ones(len(pts))] @ pose.T)[:, :2]
            p = self._px(np.vstack([pose[:2, 3], world]))
            cv2.polylines(img, [p], False, (20, 20, 20), 4, cv2.LINE_AA)
            cv2.polylines(img, [p], False, colour, 2, cv2.LINE_AA)
        here = self._px(pose[None, :2, 3])[0]
        ahead = self._px((pose[:3, :3] @ np.array([1.0, 0, 0]))[None, :2] * 12 / self._fit[1]
                         + pose[None, :2, 3])[0]
        cv2.arrowedLine(img, tuple(here), tuple(ahead), (20, 20, 20), 2, cv2.LINE_AA,
                        tipLength=0.4)
        self.image.image = img
