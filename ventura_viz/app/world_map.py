"""The top-down 3D map beside the canvas: the trajectory, the camera frustum with a thumbnail,
the labelled and grounded waypoints, in the robot's world frame scaled to fit."""

from __future__ import annotations

import numpy as np

from ventura_viz.app.canvas import CANVAS_HEIGHT
from ventura_viz.vocab import GROUNDED_WAYPOINTS_COLOUR, LABELLED_WAYPOINTS_COLOUR

WORLD_SIZE = 3.0      # scene units the 3D map spans
NODES = ("/world/trajectory", "/world/frustum", "/world/waypoints", "/world/plan_waypoints",
         "/world/robot")


class WorldMap:
    def __init__(self, client):
        self.client = client
        self._tf = None

    def set_recording(self, rec, canvas_size: tuple[int, int]) -> None:
        """Fit the map to `rec`'s trajectory (none without odometry) and draw it."""
        scene = self.client.scene
        for name in NODES:
            try:
                scene.remove_by_name(name)
            except Exception:  # absent already
                pass
        self._tf = None
        if rec.poses is None:
            return
        pts = rec.poses[:, :3, 3]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        s = WORLD_SIZE / max(float((hi - lo)[:2].max()), 1.0)
        w = CANVAS_HEIGHT * canvas_size[0] / canvas_size[1]
        centre = (lo + hi) / 2
        offset = np.array([w / 2 + 0.4 + WORLD_SIZE / 2, 0.0, 0.0])
        # The map lies flat beside the canvas as seen from the view above: world forward (+x)
        # up the screen (-y), world left (+y) to the left (-x), height towards the viewer (-z).
        rot = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])
        self._tf = (lambda p: offset + s * ((np.asarray(p) - centre) @ rot.T)), rot
        p = self._tf[0](pts)
        scene.add_line_segments("/world/trajectory", np.stack([p[:-1], p[1:]], axis=1),
                                (150, 150, 150), thickness=3, thickness_units="screen")

    def update(self, rec, mount, frame: int, image: np.ndarray, *,
               waypoints: np.ndarray | None, plan_waypoints: np.ndarray | None) -> None:
        """The frustum at `frame` and its waypoints (robot frame, (N, 3)) when given."""
        if self._tf is None:
            return
        from scipy.spatial.transform import Rotation

        f, rot = self._tf
        scene = self.client.scene
        pose = rec.poses[frame]
        cam = pose @ mount.robot_from_camera()
        q = Rotation.from_matrix(rot @ cam[:3, :3]).as_quat()
        h, w = image.shape[:2]
        fov = 2 * np.arctan(h / 2 / rec.intrinsics.fy) if rec.intrinsics is not None else 1.0
        step = max(1, h // 90)  # a small thumbnail: it is a second texture upload
        thumb = np.ascontiguousarray(image[::step, ::step])
        scene.add_camera_frustum("/world/frustum", fov=float(fov), aspect=w / h, scale=0.25,
                                 image=thumb, format="jpeg", jpeg_quality=70,
                                 wxyz=(q[3], q[0], q[1], q[2]), position=f(cam[:3, 3]),
                                 color=(40, 40, 200))
        for name, pts, colour in (("/world/waypoints", waypoints, LABELLED_WAYPOINTS_COLOUR),
                                  ("/world/plan_waypoints", plan_waypoints,
                                   GROUNDED_WAYPOINTS_COLOUR)):
            if pts is None:
                continue
            world = np.c_[pts, np.ones(len(pts))] @ pose.T
            p = f(np.vstack([pose[:3, 3], world[:, :3]]))
            scene.add_line_segments(name, np.stack([p[:-1], p[1:]], 1), colour, thickness=4,
                                    thickness_units="screen")
