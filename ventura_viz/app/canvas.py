"""The image canvas in the viser scene: where the frame with its labels is drawn, how the view
looks at it, and how a click or a drag on the screen maps to an image pixel."""

from __future__ import annotations

import numpy as np

CANVAS_HEIGHT = 3.0   # scene units the image canvas spans vertically


class Canvas:
    def __init__(self, client):
        self.client = client
        self.size = (320, 240)    # (width, height) of the image drawn

    @property
    def scene_width(self) -> float:
        return CANVAS_HEIGHT * self.size[0] / self.size[1]

    def draw(self, image: np.ndarray) -> None:
        """Show an RGB image (already composed, any resolution) spanning the canvas."""
        self.client.scene.add_image("/canvas", image, self.scene_width, CANVAS_HEIGHT,
                                    format="jpeg", jpeg_quality=88, position=(0.0, 0.0, 0.0))

    def reset_view(self) -> None:
        """Look at the canvas like a camera: from -z along +z, image rows downwards (viser draws
        images with rows along +y), the 3D map beside it."""
        cam = self.client.camera
        w = self.scene_width
        cam.up_direction = (0.0, -1.0, 0.0)
        cam.position = (w * 0.5, 0.0, -5.0)
        cam.look_at = (w * 0.5, 0.0, 0.0)

    def pixel_from_ray(self, origin, direction) -> tuple[float, float] | None:
        """The image pixel (u, v) a scene ray hits, or None off the canvas."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if abs(d[2]) < 1e-9:
            return None
        t = -o[2] / d[2]
        if t <= 0:
            return None
        p = o + t * d
        w, h = self.size
        u = (p[0] / self.scene_width + 0.5) * w
        v = (p[1] / CANVAS_HEIGHT + 0.5) * h
        if not (0 <= u <= w and 0 <= v <= h):
            return None
        return float(u), float(v)

    def pixel_from_screen(self, sx: float, sy: float) -> tuple[float, float] | None:
        """Screen position (0..1, 0..1 from top-left) through the client camera to a pixel."""
        from scipy.spatial.transform import Rotation

        cam = self.client.camera
        wxyz = np.asarray(cam.wxyz, float)
        R = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
        tan_y = np.tan(cam.fov / 2)
        x = (2 * sx - 1) * tan_y * cam.aspect
        y = (2 * sy - 1) * tan_y
        d = R @ np.array([x, y, 1.0])  # viser cameras use the OpenCV convention
        return self.pixel_from_ray(cam.position, d)
