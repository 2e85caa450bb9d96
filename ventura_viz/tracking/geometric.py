"""Geometric baseline: ground points moved by odometry, not by pixels.

Each query pixel is cast onto the ground plane from the camera of its query frame (intrinsics
plus an assumed camera mount: height and pitch), then projected into every later frame with
that frame's odometry pose. This is the calibrated approach the paper contrasts with: it knows
nothing of occlusion and inherits every error of the mount and the odometry.
"""

from __future__ import annotations

import numpy as np

from ventura_viz.geometry import CameraMount
from ventura_viz.io.recording import CameraIntrinsics
from ventura_viz.tracking.base import Tracker, TrackerError, check_inputs


class GeometricTracker(Tracker):
    name = "geometric"
    needs_geometry = True

    def track(self, video: np.ndarray, queries: np.ndarray, *, poses: np.ndarray | None = None,
              intrinsics: CameraIntrinsics | None = None, mount: CameraMount | None = None,
              **_context):
        check_inputs(video, queries)
        if poses is None or intrinsics is None:
            raise TrackerError("the geometric tracker needs odometry poses and camera "
                               "intrinsics; this recording lacks them")
        mount = mount or CameraMount()
        T, H, W = video.shape[:3]
        N = len(queries)
        # world-from-camera per frame
        cams = poses @ mount.robot_from_camera()
        q_t = queries[:, 0].astype(int)
        rays = np.stack([(queries[:, 1] - intrinsics.cx) / intrinsics.fx,
                         (queries[:, 2] - intrinsics.cy) / intrinsics.fy, np.ones(N)], axis=1)
        R = cams[q_t, :3, :3]
        C = cams[q_t, :3, 3]
        d = np.einsum("nij,nj->ni", R, rays)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(d[:, 2] < -1e-6, -C[:, 2] / d[:, 2], np.nan)
        ground = C + d * s[:, None]                        # (N, 3) world points, NaN above horizon
        tracks = np.zeros((T, N, 2), np.float32)
        vis = np.zeros((T, N), bool)
        for t in range(T):
            inv = np.linalg.inv(cams[t])
            p = ground @ inv[:3, :3].T + inv[:3, 3]
            z = p[:, 2]
            ok = np.isfinite(z) & (z > 0.05) & (np.arange(T)[t] >= q_t)
            zz = np.where(ok, z, 1.0)
            uv = np.stack([intrinsics.fx * p[:, 0] / zz + intrinsics.cx,
                           intrinsics.fy * p[:, 1] / zz + intrinsics.cy], axis=1)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
            tracks[t] = np.nan_to_num(uv)
            vis[t] = ok & inside
        return tracks, vis
