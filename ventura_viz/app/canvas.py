"""The image canvas in the viser scene: the frame with its labels, the status strip under it,
the polygon being drawn, and a view that stays flat on the image.

viser draws a 3D scene, so the canvas is an image node looked at by a camera straight on.
What makes it a 2D canvas:
- the view is fitted so the image fills the space left of the control panel (at a 1500 x 900
  window, about 3x a 320 x 240 frame);
- the view is kept flat: any tilt (a drag in empty space, the viewer's arrow-key orbit) is
  undone at once, keeping where the view looks and how close (`keep_flat`);
- a left drag on the image pans (the image node takes the drag, so the viewer never orbits),
  the right drag pans too, the wheel zooms towards the middle of the view, and ctrl+click
  zooms in 2x at the clicked point (ctrl+shift+click out);
- polygon vertices are scene nodes of their own: one appears as soon as it is clicked (no
  image re-encode), and each can be dragged;
- the status strip under the image shows every frame's state; a click on it seeks.
"""

from __future__ import annotations

import threading
from typing import Callable

import numpy as np

CANVAS_HEIGHT = 3.0   # scene units the image canvas spans vertically
STRIP_HEIGHT = 0.12   # the status strip under the image
STRIP_GAP = 0.05
PANEL_PX = 440        # screen pixels the control panel covers on the right
VERTEX_RADIUS = 0.035
FLAT_AFTER_S = 0.5    # a tilted view is put back once it has been still this long


class Canvas:
    def __init__(self, client, *, on_click: Callable | None = None,
                 on_seek: Callable[[int], None] | None = None,
                 on_vertex_moved: Callable[[int, tuple[float, float]], None] | None = None):
        self.client = client
        self.size = (320, 240)    # (width, height) of the image drawn
        self.on_click, self.on_seek, self.on_vertex_moved = on_click, on_seek, on_vertex_moved
        self.flat = True          # keep the view flat on the image
        self._image = None
        self._strip = None
        self._cursor = None
        self._frames = 1
        self._vertices: list = []
        self._edges = None
        self._lock = threading.Lock()
        self._snapping = False
        self._flat_timer: threading.Timer | None = None
        client.camera.on_update(lambda _cam: self._camera_moved())

    # -- geometry --------------------------------------------------------------------------------
    @property
    def scene_width(self) -> float:
        return CANVAS_HEIGHT * self.size[0] / self.size[1]

    def to_scene(self, u: float, v: float, z: float = 0.0) -> tuple[float, float, float]:
        w, h = self.size
        return ((u / w - 0.5) * self.scene_width, (v / h - 0.5) * CANVAS_HEIGHT, z)

    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        w, h = self.size
        return (x / self.scene_width + 0.5) * w, (y / CANVAS_HEIGHT + 0.5) * h

    # -- drawing ---------------------------------------------------------------------------------
    def draw(self, image: np.ndarray) -> None:
        """Show an RGB image (already composed, any resolution) spanning the canvas."""
        scene = self.client.scene
        if self._image is None or self._image_size != self.size:
            self._image = scene.add_image("/canvas", image, self.scene_width, CANVAS_HEIGHT,
                                          format="jpeg", jpeg_quality=90,
                                          position=(0.0, 0.0, 0.0), cast_shadow=False,
                                          receive_shadow=False)
            self._image_size = self.size
            self._image.on_click(self._clicked)
            self._image.on_click(modifier="cmd/ctrl")(lambda e: self._zoom_at(e, 2.0))
            self._image.on_click(modifier="cmd/ctrl+shift")(lambda e: self._zoom_at(e, 0.5))
            self._image.on_drag("left")(self._pan)
        else:
            self._image.image = image

    def draw_strip(self, colours: np.ndarray, frame: int) -> None:
        """The status strip: `colours` (rows x N x 3), a column per frame; a cursor at
        `frame`."""
        scene = self.client.scene
        n = colours.shape[1]
        self._frames = max(n, 1)
        y = CANVAS_HEIGHT / 2 + STRIP_GAP + STRIP_HEIGHT / 2
        img = np.repeat(colours.astype(np.uint8), 4, axis=0)
        # columns repeated to about 1000 px: the texture is stretched, and a narrow one would be
        # blurred across frames
        img = np.repeat(img, max(1, int(np.ceil(1000 / max(n, 1)))), axis=1)
        self._strip = scene.add_image("/strip", img, self.scene_width, STRIP_HEIGHT,
                                      format="png", position=(0.0, y, 0.0), cast_shadow=False,
                                      receive_shadow=False)
        self._strip.on_click(self._seek)
        self.move_cursor(frame)

    def move_cursor(self, frame: int) -> None:
        x = ((frame + 0.5) / self._frames - 0.5) * self.scene_width
        y = CANVAS_HEIGHT / 2 + STRIP_GAP + STRIP_HEIGHT / 2
        if self._cursor is None:
            self._cursor = self.client.scene.add_box(
                "/strip_cursor", color=(20, 20, 20),
                dimensions=(max(self.scene_width / self._frames, 0.012), STRIP_HEIGHT * 1.6,
                            0.002), position=(x, y, -0.004), cast_shadow=False,
                receive_shadow=False)
        else:
            self._cursor.position = (x, y, -0.004)

    def reset_strip(self) -> None:
        for node in (self._cursor, self._strip):
            if node is not None:
                node.remove()
        self._cursor = self._strip = None

    def draw_polygon(self, polygon: list[tuple[float, float]], colour=(255, 255, 255)) -> None:
        """The polygon being drawn, as scene nodes: a sphere per vertex (draggable) and its
        edges. Only what changed is sent."""
        scene = self.client.scene
        while len(self._vertices) > len(polygon):
            self._vertices.pop().remove()
        for i, (u, v) in enumerate(polygon):
            pos = self.to_scene(u, v, -0.02)
            if i < len(self._vertices):
                if tuple(self._vertices[i].position) != pos:
                    self._vertices[i].position = pos
                continue
            node = scene.add_icosphere(f"/canvas_poly/v{i}", radius=VERTEX_RADIUS, color=colour,
                                       subdivisions=1, position=pos, cast_shadow=False,
                                       receive_shadow=False)
            node.on_drag("left")(lambda e, i=i: self._vertex_drag(i, e))
            self._vertices.append(node)
        if len(polygon) >= 2:
            pts = np.array([self.to_scene(u, v, -0.015) for u, v in polygon], np.float32)
            closed = np.vstack([pts, pts[:1]]) if len(pts) >= 3 else pts
            segs = np.stack([closed[:-1], closed[1:]], axis=1)
            self._edges = scene.add_line_segments("/canvas_poly/edges", segs, colour,
                                                  thickness=2.5, thickness_units="screen")
        elif self._edges is not None:
            self._edges.remove()
            self._edges = None

    # -- pointer ---------------------------------------------------------------------------------
    def _clicked(self, event) -> None:
        if self.on_click is None:
            return
        px = self.pixel_from_ray(event.ray_origin, event.ray_direction)
        if px is not None:
            self.on_click(px)

    def _seek(self, event) -> None:
        if self.on_seek is None:
            return
        o, d = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
        if abs(d[2]) < 1e-9:
            return
        p = o + (-o[2] / d[2]) * d
        frac = p[0] / self.scene_width + 0.5
        self.on_seek(int(np.clip(np.floor(frac * self._frames), 0, self._frames - 1)))

    def _vertex_drag(self, i: int, event) -> None:
        x, y, _ = event.end_position
        u, v = self.to_pixel(x, y)
        w, h = self.size
        u, v = float(np.clip(u, 0, w)), float(np.clip(v, 0, h))
        if i < len(self._vertices):
            self._vertices[i].position = self.to_scene(u, v, -0.02)
        if event.phase == "end" and self.on_vertex_moved is not None:
            self.on_vertex_moved(i, (u, v))

    def _pan(self, event) -> None:
        """Move the view so the grabbed point stays under the pointer (in the image plane)."""
        cam = self.client.camera
        d = np.asarray(event.start_position, float) - np.asarray(event.end_position, float)
        d[2] = 0.0
        if not np.isfinite(d).all() or np.abs(d).max() < 1e-6:
            return
        # viser moves the look-at point with the position: one assignment pans
        cam.position = tuple(np.asarray(cam.position, float) + d)

    def _zoom_at(self, event, factor: float) -> None:
        """Zoom by `factor` keeping the clicked point where it is on the screen."""
        o, d = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
        if abs(d[2]) < 1e-9:
            return
        p = o + (-o[2] / d[2]) * d                  # the clicked point on the image plane
        cam = self.client.camera
        look = np.asarray(cam.look_at, float)
        pos = np.asarray(cam.position, float)
        dist = max(np.linalg.norm(look - pos) / factor, 0.05)
        new_look = p + (look - p) / factor
        new_look[2] = 0.0
        self._place(new_look, dist)

    # -- view --------------------------------------------------------------------------------------
    def fit_view(self) -> None:
        """Look at the canvas straight on, image rows downwards (viser draws images with rows
        along +y), fitted into the screen left of the control panel."""
        cam = self.client.camera
        width_px = cam.image_width or 1400
        height_px = cam.image_height or 850
        fov = cam.fov or 1.3
        free_w = max(width_px - PANEL_PX, width_px * 0.5)
        total_h = CANVAS_HEIGHT + STRIP_GAP + STRIP_HEIGHT
        # scene units per screen pixel that fit both ways, with a margin
        unit = max(self.scene_width / (0.94 * free_w), total_h / (0.9 * height_px))
        dist = unit * height_px / (2 * np.tan(fov / 2))
        # the free area's middle is PANEL_PX / 2 left of the screen's
        shift = (width_px / 2 - free_w / 2) * unit if width_px - free_w > 1 else 0.0
        look = np.array([shift, (STRIP_GAP + STRIP_HEIGHT) / 2, 0.0])
        self._place(look, dist)

    def _place(self, look: np.ndarray, dist: float) -> None:
        """Look straight at `look` on the image plane from `dist` away, rows downwards.
        (viser's position setter moves the look-at point along: position first.)"""
        cam = self.client.camera
        self._snapping = True
        try:
            with self.client.atomic():
                cam.position = tuple(np.asarray(look, float) - np.array([0.0, 0.0, dist]))
                cam.look_at = tuple(look)
                cam.up_direction = (0.0, -1.0, 0.0)
        finally:
            self._snapping = False

    def _camera_moved(self) -> None:
        """Put a tilted view back once the tilting stops (FLAT_AFTER_S): snapping back on every
        camera message while an arrow key orbits would fight the viewer and cost the browser
        a software-rendered frame each time."""
        if not self.flat or self._snapping:
            return
        with self._lock:
            if self._flat_timer is not None:
                self._flat_timer.cancel()
            self._flat_timer = threading.Timer(FLAT_AFTER_S, self.keep_flat)
            self._flat_timer.daemon = True
            self._flat_timer.start()

    def keep_flat(self) -> None:
        """Undo any tilt of the view (the look-at point and the distance stay)."""
        if not self.flat or self._snapping:
            return
        cam = self.client.camera
        pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
        off = look - pos
        dist = float(np.linalg.norm(off))
        if dist < 1e-9:
            return
        tilt = 1.0 - off[2] / dist
        up = np.asarray(cam.up_direction, float)
        if tilt < 1e-4 and abs(look[2]) < 1e-3 and up[1] < -0.999:
            return
        self._place(np.array([look[0], look[1], 0.0]), dist)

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
        u, v = self.to_pixel(p[0], p[1])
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
