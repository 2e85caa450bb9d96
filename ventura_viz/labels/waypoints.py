"""Waypoint labels from odometry: the future path resampled at equal arc length, expressed in
the robot frame of the current frame (x forward, y left, z up; GNM/NoMaD convention)."""

from __future__ import annotations

import numpy as np

from ventura_viz.geometry import world_to_robot
from ventura_viz.vocab import WaypointSpec


def waypoints_from_poses(poses: np.ndarray, frame: int, spec: WaypointSpec = WaypointSpec()
                         ) -> tuple[np.ndarray, bool]:
    """(spec.count, 3) waypoints for `frame` and whether the remaining path was long enough
    (when not, the last reachable point is repeated)."""
    count, spacing_m = spec.count, spec.spacing_m
    pos = poses[frame:, :3, 3]
    if len(pos) < 2:
        return np.zeros((count, 3), np.float32), False
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    targets = spacing_m * np.arange(1, count + 1)
    complete = bool(arc[-1] >= targets[-1] - 1e-6)
    t = np.minimum(targets, arc[-1])
    pts = np.stack([np.interp(t, arc, pos[:, k]) for k in range(3)], axis=1)
    return world_to_robot(pts, poses[frame]).astype(np.float32), complete
