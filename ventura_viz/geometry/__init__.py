"""Camera mount and projection between the robot frame and image pixels.

Frames: robot (x forward, y left, z up, origin on the ground under the robot centre); camera
optical frame (OpenCV: x right, y down, z forward). Poses are world-from-robot 4 x 4.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ventura_viz.io.recording import CameraIntrinsics, Recording
from ventura_viz.vocab import SCENE_METADATA


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot: `height_m` above ground, `forward_m` ahead of and
    `lateral_m` left of the robot centre, pitched down by `pitch_deg`, rolled by `roll_deg`
    (positive: the image turns clockwise, the right side of the view drops) and turned left by
    `yaw_deg`."""

    height_m: float = 0.45
    pitch_deg: float = 10.0
    forward_m: float = 0.0
    roll_deg: float = 0.0
    lateral_m: float = 0.0
    yaw_deg: float = 0.0

    def robot_from_camera(self) -> np.ndarray:
        """4 x 4 transform taking camera-optical coordinates to the robot frame."""
        p = np.radians(self.pitch_deg)
        f = np.array([np.cos(p), 0.0, -np.sin(p)])       # optical z (forward, pitched down)
        down = np.array([-np.sin(p), 0.0, -np.cos(p)])   # optical y
        right = np.array([0.0, -1.0, 0.0])               # optical x
        R = np.stack([right, down, f], axis=1)
        if self.roll_deg:
            r = np.radians(self.roll_deg)
            R = R @ np.array([[np.cos(r), -np.sin(r), 0.0], [np.sin(r), np.cos(r), 0.0],
                              [0.0, 0.0, 1.0]])
        if self.yaw_deg:
            y = np.radians(self.yaw_deg)
            R = np.array([[np.cos(y), -np.sin(y), 0.0], [np.sin(y), np.cos(y), 0.0],
                          [0.0, 0.0, 1.0]]) @ R
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [self.forward_m, self.lateral_m, self.height_m]
        return T

    @staticmethod
    def from_robot_from_camera(T: np.ndarray) -> "CameraMount":
        """The mount of a robot-from-camera-optical transform (the inverse of
        `robot_from_camera`)."""
        R = np.asarray(T, float)[:3, :3]
        f, down = R[:, 2], R[:, 1]
        yaw = np.degrees(np.arctan2(f[1], f[0]))
        pitch = np.degrees(np.arctan2(-f[2], np.hypot(f[0], f[1])))
        base = CameraMount(pitch_deg=pitch, yaw_deg=yaw).robot_from_camera()[:3, :3]
        c = base.T @ R                                   # the remaining roll about optical z
        roll = np.degrees(np.arctan2(c[1, 0], c[0, 0]))
        x, y, z = np.asarray(T, float)[:3, 3]
        return CameraMount(height_m=float(z), pitch_deg=float(pitch), forward_m=float(x),
                           roll_deg=float(roll), lateral_m=float(y), yaw_deg=float(yaw))

    def horizon_v(self, intr: "CameraIntrinsics", u: float | None = None) -> float:
        """Image row of the horizon (the ground plane's vanishing line) at column `u` (the
        principal point's column by default); rows above it never see the ground."""
        u = intr.cx if u is None else u
        n = np.linalg.inv(self.robot_from_camera())[:3, :3] @ np.array([0.0, 0.0, 1.0])
        # Vanishing line l = K^-T n: points x with l . x = 0.
        line = np.linalg.inv(intr.K).T @ n
        if abs(line[1]) < 1e-12:
            return float("-inf")
        return float(-(line[0] * u + line[2]) / line[1])

    @staticmethod
    def for_recording(rec: Recording) -> "CameraMount":
        """The mount recorded in the log's metadata (sample-world episodes carry it), else the
        default of a typical small ground robot."""
        robot = rec.metadata.get("mcap_metadata", {}).get(SCENE_METADATA, {}).get("robot")
        if robot:
            r = json.loads(robot)
            return CameraMount(height_m=float(r.get("camera_height_m", 0.45)),
                               pitch_deg=float(r.get("camera_pitch_deg", 10.0)),
                               forward_m=float(r.get("camera_forward_m", 0.0)))
        return CameraMount()


ASSUMED_HFOV_DEG = 65.0
"""Horizontal field of view assumed for a camera without intrinsics (a typical dashcam or
webcam); everything metric is then approximate, and `info` says so."""


def assumed_intrinsics(width: int, height: int) -> CameraIntrinsics:
    f = width / (2 * np.tan(np.radians(ASSUMED_HFOV_DEG) / 2))
    return CameraIntrinsics(K=np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]]),
                            width=width, height=height)


def project_robot_points(points_robot: np.ndarray, mount: CameraMount,
                         intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (M, 2) of robot-frame points (M, 3) and a mask of those in front of the camera."""
    T = np.linalg.inv(mount.robot_from_camera())
    p = np.c_[points_robot, np.ones(len(points_robot))] @ T.T
    z = p[:, 2]
    in_front = z > 0.05
    zz = np.where(in_front, z, 1.0)
    uv = np.stack([intr.fx * p[:, 0] / zz + intr.cx, intr.fy * p[:, 1] / zz + intr.cy], axis=1)
    return uv, in_front


def world_to_robot(points_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (M, 3) in the robot frame of `pose` (world-from-robot 4 x 4)."""
    R, t = pose[:3, :3], pose[:3, 3]
    return (np.asarray(points_world) - t) @ R


class GroundPlane:
    """Pixels to the ground (robot frame x forward, y left, z = 0) and back, for one camera
    mount; what the mask fitter uses to follow the road's perspective."""

    def __init__(self, mount: CameraMount, intr: CameraIntrinsics):
        self.mount, self.intr = mount, intr
        self.T = mount.robot_from_camera()
        self.Kinv = np.linalg.inv(intr.K)

    def to_ground(self, uv: np.ndarray, max_range_m: float = np.inf
                  ) -> tuple[np.ndarray, np.ndarray]:
        """(M, 2) ground points of pixels and which of them see the ground (within range)."""
        rays = np.c_[uv, np.ones(len(uv))] @ self.Kinv.T @ self.T[:3, :3].T
        dz = rays[:, 2]
        ok = dz < -1e-6
        s = np.where(ok, -self.T[2, 3] / np.where(ok, dz, -1.0), 0.0)
        xy = self.T[:2, 3] + rays[:, :2] * s[:, None]
        ok &= np.hypot(xy[:, 0] - self.T[0, 3], xy[:, 1] - self.T[1, 3]) < max_range_m
        return xy, ok

    def to_image(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return project_robot_points(np.c_[xy, np.zeros(len(xy))], self.mount, self.intr)

    def bottom_distance_m(self) -> float:
        """How far ahead (robot x) the image's bottom row sees the ground (inf: it does not)."""
        xy, ok = self.to_ground(np.array([[self.intr.cx, self.intr.height - 1.0]]))
        return float(xy[0, 0]) if ok[0] else float("inf")
