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
    """Where the camera sits on the robot: `height_m` above ground, `forward_m` ahead of the
    robot centre, pitched down by `pitch_deg`."""

    height_m: float = 0.45
    pitch_deg: float = 10.0
    forward_m: float = 0.0

    def robot_from_camera(self) -> np.ndarray:
        """4 x 4 transform taking camera-optical coordinates to the robot frame."""
        p = np.radians(self.pitch_deg)
        f = np.array([np.cos(p), 0.0, -np.sin(p)])       # optical z (forward, pitched down)
        down = np.array([-np.sin(p), 0.0, -np.cos(p)])   # optical y
        right = np.array([0.0, -1.0, 0.0])               # optical x
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, f], axis=1)
        T[:3, 3] = [self.forward_m, 0.0, self.height_m]
        return T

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
