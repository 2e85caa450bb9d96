"""A synthetic camera driving over a textured ground plane, with an exactly known mount.

The image of the ground is a homography of a metric texture map, so every frame is exact:
self-calibration and the ground tracker can be checked against the true mount and the true
motion of ground points. A patch of plain asphalt (no texture at all) lies on the robot's path.
"""

from __future__ import annotations

import cv2
import numpy as np

from ventura_viz.geometry import CameraMount
from ventura_viz.io.recording import CameraIntrinsics

W, H = 320, 240
K = np.array([[260.0, 0, W / 2], [0, 260.0, H / 2], [0, 0, 1.0]])
RES = 0.01                 # texture metres per texel
X0, Y0 = -2.0, 6.0         # world (x, y) of texel (0, 0); texel b grows to -y
TEX_W, TEX_H = 3200, 1200  # 32 m forward x 12 m across


def ground_texture(seed: int = 0, plain: tuple[float, float, float, float] | None =
                   (1.0, 30.0, -1.2, 1.2)) -> np.ndarray:
    """Blotchy texture (gray, uint8) with an optional plain patch (x0, x1, y0, y1 metres)."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((TEX_H, TEX_W), np.float32)
    for cell, amp in ((40, 60.0), (12, 35.0), (4, 20.0)):
        small = rng.uniform(-1, 1, (TEX_H // cell + 2, TEX_W // cell + 2)).astype(np.float32)
        tex += amp * cv2.resize(small, (TEX_W + 2 * cell, TEX_H + 2 * cell),
                                interpolation=cv2.INTER_CUBIC)[cell:cell + TEX_H, cell:cell + TEX_W]
    tex = np.clip(tex + 120, 0, 255).astype(np.uint8)
    if plain is not None:
        x0, x1, y0, y1 = plain
        a0, a1 = int((x0 - X0) / RES), int((x1 - X0) / RES)
        b0, b1 = int((Y0 - y1) / RES), int((Y0 - y0) / RES)
        tex[b0:b1, a0:a1] = 110
    return tex


def camera_poses(poses: np.ndarray, mount: CameraMount) -> np.ndarray:
    return poses @ mount.robot_from_camera()


def texture_to_image(cam: np.ndarray) -> np.ndarray:
    """Homography from texel (a, b) to image pixels for world-from-camera `cam`."""
    world_from_tex = np.array([[RES, 0, X0], [0, -RES, Y0], [0, 0, 0], [0, 0, 1.0]])
    P = K @ np.linalg.inv(cam)[:3]
    return P @ world_from_tex


def render(tex: np.ndarray, cam: np.ndarray, mount: CameraMount, intr: CameraIntrinsics
           ) -> np.ndarray:
    Hm = texture_to_image(cam)
    img = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=90)
    hz = np.array([mount.horizon_v(intr, u) for u in range(W)])
    img[np.arange(H)[:, None] < hz[None, :] + 2] = 200  # sky
    return np.dstack([img] * 3)


def drive(n: int = 40, speed: float = 0.12, yaw_rate: float = 0.0) -> np.ndarray:
    """World-from-robot poses of a robot driving forward (x) from the origin."""
    poses = []
    x = y = th = 0.0
    for _ in range(n):
        T = np.eye(4)
        T[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
        T[:2, 3] = [x, y]
        poses.append(T)
        x += speed * np.cos(th)
        y += speed * np.sin(th)
        th += yaw_rate
    return np.stack(poses)


def scene(mount: CameraMount, n: int = 40, speed: float = 0.12, yaw_rate: float = 0.0,
          plain=(1.0, 30.0, -1.2, 1.2), seed: int = 0):
    """(video (n, H, W, 3) uint8, world-from-robot poses, intrinsics)."""
    intr = CameraIntrinsics(K=K.copy(), width=W, height=H)
    tex = ground_texture(seed, plain)
    poses = drive(n, speed, yaw_rate)
    cams = camera_poses(poses, mount)
    return np.stack([render(tex, c, mount, intr) for c in cams]), poses, intr


def write_mcap(path, video, poses, intr, *, static_tf=None, camera_frame="camera"):
    """The scene as a ROS 2 MCAP (JPEG frames, camera info, odometry, optional /tf_static)."""
    from scipy.spatial.transform import Rotation

    from ventura_viz.io.codecs import encode_jpeg
    from ventura_viz.io.mcap_writer import Ros2McapWriter

    with Ros2McapWriter(path) as w:
        for parent, child, xyz, quat in static_tf or []:
            w.static_transform(parent, child, xyz, quat)
        for i, (img, pose) in enumerate(zip(video, poses)):
            t = 1_000_000_000 + i * 100_000_000
            w.compressed_image("/camera/image/compressed", t, encode_jpeg(img, 95))
            w.camera_info("/camera/camera_info", t, intr, frame_id=camera_frame)
            q = Rotation.from_matrix(pose[:3, :3]).as_quat()
            w.odometry("/odom", t, pose[:3, 3], q)
    return path
