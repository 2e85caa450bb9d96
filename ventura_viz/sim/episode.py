"""Render one episode to a ROS 2 MCAP with exact ground truth.

Per frame: the camera image (JPEG), camera info, odometry, and `/ground_truth/path_mask`: the
robot's footprint (its real width) swept along its *future* trajectory, projected into that
frame and cut where the rendered depth shows something in front of the ground (occlusion).

With `realism` (the default) the world stops being kind to the labeller, as real logs are
not: the ground undulates (a height field, 5-9 cm over 3-9 m; the body follows it, flat under
terrain patches and objects), the true camera mount differs from the robot's nominal one (height +-12%, pitch +-3
degrees, roll +-1.5 degrees) and the log does not say it; the body pitches and rolls on bumps;
odometry has a scale error, noise and heading drift; plain asphalt / concrete patches without
texture lie on the route; the light changes (clouds); images have motion blur; people walk
across the route. The ground truth is computed from the true camera of every frame, so it stays
exact. Episodes made before (or with `realism=False`) carry their exact mount in the scene
metadata and have none of this.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ventura_viz.io.codecs import encode_jpeg, encode_png
from ventura_viz.io.mcap_writer import CAMERA_INFO_TOPIC, IMAGE_TOPIC, ODOM_TOPIC, Ros2McapWriter
from ventura_viz.io.recording import CameraIntrinsics
from ventura_viz.sim.objects import cone_mesh_vertices, object_mjcf
from ventura_viz.sim.tasks import build_task
from ventura_viz.sim.textures import TERRAINS, terrain_texture
from ventura_viz.sim.world import ROBOT_WIDTH, Scene
from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC, GROUND_TRUTH_TASK_TOPIC, SCENE_METADATA


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode. Same config, same bytes of frames and masks."""

    seed: int
    task_type: str
    width: int = 320
    height: int = 240
    rate_hz: float = 10.0
    camera_height_m: float = 0.45
    camera_pitch_deg: float = 12.0
    hfov_deg: float = 80.0
    camera_forward_m: float = 0.15
    accel_mps2: float = 0.6
    hold_s: float = 1.5
    jpeg_quality: int = 90
    goal_index: int | None = None  # choice scene: the k-th object / terrain is named
    goal_choices: int = 3
    max_duration_s: float | None = None  # stop recording early (the masks still see the route)
    realism: bool = True     # see the module docstring


@dataclass(frozen=True)
class Realism:
    """What `realism` draws for one episode (from its own random stream, so the scene and the
    route are the same with and without it)."""

    height_scale: float
    pitch_offset_deg: float
    roll_deg: float
    odom_scale: float
    odom_yaw_drift_per_m: float
    bump_pitch_deg: np.ndarray      # per frame
    bump_roll_deg: np.ndarray
    light_gain: np.ndarray
    walkers: list                   # (start xy, velocity xy, t0, t1)
    plain_patches: list             # (x0, x1, y0, y1, grey)
    bumps: tuple = ()               # (amplitude m, kx, ky, phase) of the ground's undulation
    flat_boxes: tuple = ()          # (x0, x1, y0, y1): kept flat (terrain patches lie on them)

    def ground_height(self, x, y) -> np.ndarray:
        """The uneven ground's height (m) at world (x, y); 0 on and near terrain patches."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = np.zeros(np.broadcast(x, y).shape)
        for a, kx, ky, ph in self.bumps:
            z = z + a * np.sin(kx * x + ky * y + ph)
        if self.flat_boxes:
            d = np.full(z.shape, np.inf)
            for x0, x1, y0, y1 in self.flat_boxes:
                dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
                dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
                d = np.minimum(d, np.hypot(dx, dy))
            z = z * np.clip(d / 1.0, 0.0, 1.0) ** 2   # smooth ramp over a metre
        return z

    def ground_slopes(self, x: float, y: float, yaw: float, half: float = 0.3
                      ) -> tuple[float, float]:
        """Slope along the heading and to the left, over the robot's footprint."""
        f = np.array([np.cos(yaw), np.sin(yaw)])
        left = np.array([-f[1], f[0]])
        p = np.array([x, y])
        h = lambda q: float(self.ground_height(q[0], q[1]))
        return ((h(p + half * f) - h(p - half * f)) / (2 * half),
                (h(p + half * left) - h(p - half * left)) / (2 * half))

    @staticmethod
    def draw(seed: int, n: int, route: np.ndarray, dt: float, plain_ok: bool) -> "Realism":
        """Everything is drawn in a fixed order and placed relative to the start (the robot
        starts at route[0] facing +x), never from the route itself: scenes that differ only in
        their goal (choice scenes) must look the same."""
        rng = np.random.default_rng(seed + 7_000_001)
        t = np.arange(n) * dt

        def wobble(amp: float) -> np.ndarray:
            f = rng.uniform(0.3, 1.5, 3)            # Hz
            ph = rng.uniform(0, 2 * np.pi, 3)
            a = rng.uniform(0.5, 1.0, 3)
            return amp * (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(0) \
                / a.sum()

        height_scale = float(rng.uniform(0.88, 1.12))
        pitch_offset = float(rng.uniform(-3, 3))
        roll = float(rng.uniform(-1.5, 1.5))
        odom_scale = float(rng.uniform(0.97, 1.03))
        drift = float(rng.uniform(-0.02, 0.02))
        bump_p, bump_r = wobble(0.8), wobble(0.5)
        light = 1.0 + 0.25 * np.sin(2 * np.pi * t / rng.uniform(4, 9) + rng.uniform(0, 6.3))
        x0, y0 = route[0]
        walkers = []
        for _ in range(int(rng.integers(1, 3))):
            ahead, side = rng.uniform(2.5, 9.0), rng.choice([-1.0, 1.0])
            speed, t_mid = rng.uniform(0.8, 1.4), rng.uniform(0.2, 0.8) * max(n * dt, 1.0)
            start = np.array([x0 + ahead, y0 + side * speed * 2.5])
            walkers.append((start, np.array([0.0, -side * speed]), t_mid - 2.5, t_mid + 2.5))
        plain = []
        for _ in range(int(rng.integers(1, 3))):
            cx, cy = x0 + rng.uniform(1.5, 8.0), y0 + rng.uniform(-0.6, 0.6)
            half_l, half_w = rng.uniform(1.0, 2.5), rng.uniform(0.8, 1.5)
            plain.append((cx - half_l, cx + half_l, cy - half_w, cy + half_w,
                          float(rng.uniform(0.32, 0.6))))
        bumps = []
        amp = rng.uniform(0.05, 0.09)                  # gentle: a park path, not a ditch
        for _ in range(4):
            lam, ang = rng.uniform(3.0, 9.0), rng.uniform(0, np.pi)
            k = 2 * np.pi / lam
            bumps.append((amp * rng.uniform(0.4, 1.0) / 2, k * np.cos(ang), k * np.sin(ang),
                          rng.uniform(0, 2 * np.pi)))
        return Realism(height_scale=height_scale, pitch_offset_deg=pitch_offset, roll_deg=roll,
                       odom_scale=odom_scale, odom_yaw_drift_per_m=drift, bump_pitch_deg=bump_p,
                       bump_roll_deg=bump_r, light_gain=light, walkers=walkers,
                       plain_patches=plain if plain_ok else [], bumps=tuple(bumps))

    def walker_xy(self, k: int, t: float) -> np.ndarray:
        start, vel, t0, t1 = self.walkers[k]
        if not t0 <= t <= t1:
            return np.array([1e3, 1e3])  # far away: out of view
        return start + vel * (t - t0)


def intrinsics_for(cfg: EpisodeConfig) -> CameraIntrinsics:
    fx = (cfg.width / 2) / np.tan(np.radians(cfg.hfov_deg) / 2)
    K = np.array([[fx, 0, cfg.width / 2], [0, fx, cfg.height / 2], [0, 0, 1.0]])
    return CameraIntrinsics(K=K, width=cfg.width, height=cfg.height)


def speed_profile(length: float, v_max: float, accel: float, dt: float, hold_s: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Arc length s(t) and speed v(t) sampled every `dt`: accelerate, cruise, brake, hold."""
    s, v, ss, vs = 0.0, 0.0, [0.0], [0.0]
    while s < length - 1e-3:
        brake = np.sqrt(max(2 * accel * (length - s), 0.0))
        v = min(v + accel * dt, v_max, max(brake, 0.05))
        s = min(s + v * dt, length)
        ss.append(s)
        vs.append(v)
    hold = int(round(hold_s / dt))
    ss += [length] * hold
    vs += [0.0] * hold
    return np.asarray(ss), np.asarray(vs)


HF_N, HF_HALF, HF_CX, HF_ZMAX = 321, 30.0, 9.0, 0.4   # height field: 60 m square, 19 cm cells


def scene_mjcf(scene: Scene, cfg: EpisodeConfig, fovy_deg: float,
               realism: "Realism | None" = None) -> str:
    terrains = sorted({scene.base_terrain} | {p.terrain for p in scene.patches})
    assets = [f'<texture name="sky" type="skybox" builtin="gradient" rgb1="0.5 0.68 0.9" '
              f'rgb2="0.92 0.94 1" width="64" height="64"/>',
              f'<mesh name="cone" vertex="{cone_mesh_vertices()}"/>']
    for t in terrains:
        assets.append(f'<texture name="tex_{t}" type="2d" file="{t}.png"/>')
        assets.append(f'<material name="mat_{t}" texture="tex_{t}" texuniform="true" '
                      f'texrepeat="0.8 0.8" specular="0.05" shininess="0.1"/>')
    if realism is not None and realism.bumps:
        # uneven ground: a height field (filled in by SceneRenderer), terrain in geom group 2
        # so the ground alone can be rendered for the exact occlusion test
        assets.append(f'<hfield name="ground" nrow="{HF_N}" ncol="{HF_N}" '
                      f'size="{HF_HALF} {HF_HALF} {HF_ZMAX} 0.1"/>')
        geoms = [f'<geom type="hfield" hfield="ground" pos="{HF_CX} 0 {-HF_ZMAX / 2}" group="2" '
                 f'material="mat_{scene.base_terrain}"/>']
    else:
        geoms = [f'<geom type="plane" size="60 60 0.1" pos="9 0 0" group="2" '
                 f'material="mat_{scene.base_terrain}"/>']
    for k, p in enumerate(scene.patches):
        top = 0.002 + 0.001 * k
        geoms.append(f'<geom type="box" size="{(p.x1 - p.x0) / 2:.3f} {(p.y1 - p.y0) / 2:.3f} '
                     f'0.002" pos="{(p.x0 + p.x1) / 2:.3f} {(p.y0 + p.y1) / 2:.3f} '
                     f'{top - 0.002:.4f}" group="2" material="mat_{p.terrain}"/>')
    bodies = [object_mjcf(o, i) for i, o in enumerate(scene.objects)]
    if realism is not None:
        for k, (x0, x1, y0, y1, grey) in enumerate(realism.plain_patches):
            # plain asphalt / concrete: one colour, no texture at all
            geoms.append(f'<geom type="box" size="{(x1 - x0) / 2:.3f} {(y1 - y0) / 2:.3f} 0.002" '
                         f'pos="{(x0 + x1) / 2:.3f} {(y0 + y1) / 2:.3f} {0.004 + 0.001 * k:.4f}" '
                         f'rgba="{grey:.3f} {grey:.3f} {grey * 0.98:.3f} 1" contype="0" '
                         f'conaffinity="0" group="2"/>')
        for k in range(len(realism.walkers)):
            shade = 0.25 + 0.2 * k
            bodies.append(f'<body name="walker{k}" mocap="true" pos="1000 1000 0">'
                          f'<geom type="capsule" size="0.18 0.55" pos="0 0 0.75" '
                          f'rgba="{shade:.2f} 0.2 0.5 1" contype="0" conaffinity="0"/>'
                          f'<geom type="sphere" size="0.12" pos="0 0 1.5" rgba="0.8 0.6 0.5 1" '
                          f'contype="0" conaffinity="0"/></body>')
    li = scene.light_intensity
    d = scene.light_dir
    return f"""
<mujoco model="ventura_sample_world">
  <visual>
    <global offwidth="{max(cfg.width, 64)}" offheight="{max(cfg.height, 64)}"/>
    <headlight ambient="0.38 0.38 0.38" diffuse="0.15 0.15 0.15" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <map znear="0.01" zfar="40"/>
  </visual>
  <!-- znear/zfar scale with the extent: pin it, or the big ground plane pushes the near clip
       plane a metre out and objects close to the camera vanish. -->
  <statistic extent="2" center="9 0 0"/>
  <asset>{''.join(assets)}</asset>
  <worldbody>
    <light directional="true" castshadow="false" dir="{d[0]:.3f} {d[1]:.3f} {d[2]:.3f}"
           diffuse="{li:.2f} {li:.2f} {li * 0.95:.2f}" specular="0.1 0.1 0.1"/>
    <camera name="robot_cam" pos="0 0 {cfg.camera_height_m}" fovy="{fovy_deg:.4f}"/>
    {''.join(geoms)}
    {''.join(bodies)}
  </worldbody>
</mujoco>"""


def camera_frames(yaw: float, pitch: float, roll: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """World-from-camera rotations: MuJoCo (x right, y up, -z forward) and OpenCV (x right,
    y down, z forward) conventions. `roll` turns the camera about its optical axis as
    `geometry.CameraMount` does."""
    f = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    up = np.array([np.cos(yaw) * np.sin(pitch), np.sin(yaw) * np.sin(pitch), np.cos(pitch)])
    right = np.cross(f, up)
    R_cv = np.stack([right, -up, f], axis=1)
    if roll:
        c, s_ = np.cos(roll), np.sin(roll)
        R_cv = R_cv @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    return R_cv @ np.diag([1.0, -1.0, -1.0]), R_cv


def _noisy_odometry(xy: np.ndarray, yaw: np.ndarray, real: "Realism | None"
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Odometry as a wheel encoder and gyro would report it: increments scaled, heading
    drifting with distance, a little noise. Exact without realism."""
    if real is None:
        return xy, yaw
    rng = np.random.default_rng(int(abs(real.odom_scale * 1e9)) % (2 ** 31))
    out_xy, out_yaw = [xy[0].copy()], [float(yaw[0])]
    for i in range(1, len(xy)):
        d = xy[i] - xy[i - 1]
        step = float(np.linalg.norm(d)) * real.odom_scale
        dyaw = float(yaw[i] - yaw[i - 1]) + real.odom_yaw_drift_per_m * step + \
            rng.normal(0, 0.002) * (step > 1e-4)
        h = out_yaw[-1] + dyaw
        # travel along the true direction of motion, seen from the drifted heading
        heading = np.arctan2(d[1], d[0]) - float(yaw[i - 1]) + out_yaw[-1] if step > 1e-6 else h
        out_xy.append(out_xy[-1] + step * np.array([np.cos(heading), np.sin(heading)]))
        out_yaw.append(h)
    return np.asarray(out_xy), np.asarray(out_yaw)


def _motion_blur(rgb: np.ndarray, speed_mps: float) -> np.ndarray:
    """A short blur along the image's vertical (the ground streams down the image when
    driving forward), longer the faster the robot goes."""
    k = int(round(1 + 2.5 * speed_mps))
    if k < 2:
        return rgb
    kernel = np.zeros((k, 1), np.float32)
    kernel[:, 0] = 1.0 / k
    return cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REPLICATE)


def footprint_mask(future_xy: np.ndarray, R_cv: np.ndarray, C: np.ndarray,
                   intr: CameraIntrinsics, width_m: float = ROBOT_WIDTH,
                   height_at=None) -> np.ndarray:
    """The robot footprint swept along `future_xy` (M, 2) on the ground, rasterised (uint8 0/1)."""
    h, w = intr.height, intr.width
    mask = np.zeros((h, w), np.uint8)
    if len(future_xy) < 2:
        return mask
    tang = np.gradient(future_xy, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    left = future_xy + normal * width_m / 2
    right = future_xy - normal * width_m / 2

    def project(xy):
        z = np.zeros(len(xy)) if height_at is None else height_at(xy[:, 0], xy[:, 1])
        pw = np.c_[xy, z]
        pc = (pw - C) @ R_cv
        z = pc[:, 2]
        uv = np.stack([intr.fx * pc[:, 0] / np.maximum(z, 1e-6) + intr.cx,
                       intr.fy * pc[:, 1] / np.maximum(z, 1e-6) + intr.cy], axis=1)
        return uv, z

    (ul, zl), (ur, zr) = project(left), project(right)
    ok = (zl > 0.1) & (zr > 0.1)
    polys = []
    for i in range(len(future_xy) - 1):
        if ok[i] and ok[i + 1]:
            quad = np.stack([ul[i], ul[i + 1], ur[i + 1], ur[i]])
            polys.append(np.clip(quad * 16, -1e6, 1e6).astype(np.int32))
    if polys:
        cv2.fillPoly(mask, polys, 1, lineType=cv2.LINE_8, shift=4)
    return mask


def ground_depth(R_cv: np.ndarray, C: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Optical-axis depth of the ground plane z=0 at every pixel (inf above the horizon)."""
    u, v = np.meshgrid(np.arange(intr.width) + 0.5, np.arange(intr.height) + 0.5)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    rz = rays @ R_cv[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rz < -1e-6, -C[2] / rz, np.inf)
    return t


def occluded_by_scene(depth: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """Pixels where the rendered depth is clearly nearer than the ground: something stands in
    front of the path there. The tolerance lets flat things (a vest, a hose) stay on the path."""
    finite = np.isfinite(ground)
    occluded = np.zeros(depth.shape, bool)
    g = ground[finite]
    occluded[finite] = depth[finite] < g - np.maximum(0.15, 0.05 * g)
    return occluded


class SceneRenderer:
    """MuJoCo offscreen renderer for one scene: RGB and metric depth from a camera pose."""

    def __init__(self, scene: Scene, cfg: EpisodeConfig, texture_seed: int,
                 realism: "Realism | None" = None):
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self._mj = mujoco
        intr = intrinsics_for(cfg)
        fovy = float(np.degrees(2 * np.arctan((cfg.height / 2) / intr.fy)))
        tex_rng = np.random.default_rng(texture_seed)
        assets = {f"{t}.png": encode_png(terrain_texture(t, tex_rng)) for t in TERRAINS}
        self.model = mujoco.MjModel.from_xml_string(scene_mjcf(scene, cfg, fovy, realism),
                                                    assets)
        self._light = self.model.light_diffuse.copy()
        self.uneven = realism is not None and bool(realism.bumps)
        if self.uneven:
            # rows run along y, columns along x; heights are fractions of HF_ZMAX above the
            # geom's base, which sits HF_ZMAX / 2 below z = 0
            g = np.linspace(-HF_HALF, HF_HALF, HF_N)
            X, Y = np.meshgrid(HF_CX + g, g)
            z = realism.ground_height(X, Y)
            self.model.hfield_data[:] = np.clip((z + HF_ZMAX / 2) / HF_ZMAX, 0, 1).ravel()
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, cfg.height, cfg.width)
        self._ground_only = mujoco.MjvOption()
        self._ground_only.geomgroup[:] = 0
        self._ground_only.geomgroup[2] = 1

    def render(self, C: np.ndarray, R_mj: np.ndarray, *, light_gain: float = 1.0,
               walkers: list | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 H x W x 3, depth float32 H x W metres along the optical axis)."""
        mj = self._mj
        self.model.light_diffuse[:] = self._light * light_gain
        for k, xy in enumerate(walkers or []):
            self.data.mocap_pos[k] = [xy[0], xy[1], self.walker_z(xy)]
        self.model.cam_pos[0] = C
        quat = np.zeros(4)
        mj.mju_mat2Quat(quat, np.ascontiguousarray(R_mj).reshape(-1))
        self.model.cam_quat[0] = quat
        mj.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=0)
        rgb = self.renderer.render().copy()
        self.renderer.enable_depth_rendering()
        self.renderer.update_scene(self.data, camera=0)
        depth = self.renderer.render().copy()
        self.ground_depth = None
        if self.uneven:   # the ground alone, for the occlusion test on uneven ground
            self.renderer.update_scene(self.data, camera=0, scene_option=self._ground_only)
            self.ground_depth = self.renderer.render().copy()
        self.renderer.disable_depth_rendering()
        return rgb, depth

    walker_z = staticmethod(lambda xy: 0.0)

    def close(self) -> None:
        self.renderer.close()


def generate_episode(cfg: EpisodeConfig, out: str | Path) -> dict:
    """Render `cfg` into the MCAP file `out`; returns a summary dict."""
    rng = np.random.default_rng(cfg.seed)
    scene, route = build_task(cfg.task_type, rng, goal_index=cfg.goal_index,
                              goal_choices=cfg.goal_choices)
    v_max = float(rng.uniform(0.6, 1.3))
    dt = 1.0 / cfg.rate_hz
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    s_t, v_t = speed_profile(length, v_max, cfg.accel_mps2, dt, cfg.hold_s)
    driven_to_end = True
    if cfg.max_duration_s is not None:
        keep = max(2, int(round(cfg.max_duration_s / dt)) + 1)
        driven_to_end = keep >= len(s_t)
        s_t, v_t = s_t[:keep], v_t[:keep]
    xy = np.stack([np.interp(s_t, arc, route[:, 0]), np.interp(s_t, arc, route[:, 1])], 1)
    tangent = np.gradient(route, axis=0)
    yaw_route = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    yaw = np.interp(s_t, arc, yaw_route)

    intr = intrinsics_for(cfg)
    n = len(s_t)
    real = (Realism.draw(cfg.seed, n, route, dt, plain_ok=cfg.task_type != "terrain_preference")
            if cfg.realism else None)
    if real is not None:
        # terrain patches lie flat; the ground undulates elsewhere
        real = replace(real, flat_boxes=tuple((p.x0, p.x1, p.y0, p.y1) for p in scene.patches)
                       + tuple(b[:4] for b in real.plain_patches)
                       + tuple((o.x - 0.8, o.x + 0.8, o.y - 0.8, o.y + 0.8)
                               for o in scene.objects))   # objects stand on level ground
    renderer = SceneRenderer(scene, cfg, texture_seed=cfg.seed + 1_000_003, realism=real)
    if real is not None:
        renderer.walker_z = lambda q: float(real.ground_height(q[0], q[1]))
    height = cfg.camera_height_m * (real.height_scale if real else 1.0)
    pitch_deg = cfg.camera_pitch_deg + (real.pitch_offset_deg if real else 0.0)
    odom_xy, odom_yaw = _noisy_odometry(xy, yaw, real)
    mask_pixels = []
    try:
        with Ros2McapWriter(out) as w:
            for i in range(len(s_t)):
                t_ns = int(round(i * dt * 1e9))
                bump_p = float(real.bump_pitch_deg[i]) if real else 0.0
                roll = (real.roll_deg + float(real.bump_roll_deg[i])) if real else 0.0
                z_ground = 0.0
                if real is not None and real.bumps:
                    # the body follows the ground: up a slope the nose (and camera) tilt up
                    along, across = real.ground_slopes(float(xy[i, 0]), float(xy[i, 1]),
                                                       float(yaw[i]))
                    bump_p -= float(np.degrees(np.arctan(along)))
                    roll += float(np.degrees(np.arctan(across)))
                    z_ground = float(real.ground_height(xy[i, 0], xy[i, 1]))
                R_mj, R_cv = camera_frames(float(yaw[i]), np.radians(pitch_deg + bump_p),
                                           np.radians(roll))
                fwd = np.array([np.cos(yaw[i]), np.sin(yaw[i]), 0.0])
                C = np.array([xy[i, 0], xy[i, 1], z_ground + height]) + fwd * cfg.camera_forward_m
                rgb, depth = renderer.render(
                    C, R_mj, light_gain=float(real.light_gain[i]) if real else 1.0,
                    walkers=[real.walker_xy(k, i * dt) for k in range(len(real.walkers))]
                    if real else None)
                if real is not None and v_t[i] > 0.05:
                    rgb = _motion_blur(rgb, float(v_t[i]))

                future = route[arc >= s_t[i] - 1e-9]
                if length - s_t[i] < 0.05:
                    future = future[:0]
                else:
                    future = np.concatenate([xy[i:i + 1], future])
                uneven = real is not None and bool(real.bumps)
                mask = footprint_mask(future, R_cv, C, intr,
                                      height_at=real.ground_height if uneven else None)
                ground = renderer.ground_depth if uneven else ground_depth(R_cv, C, intr)
                mask[occluded_by_scene(depth, ground)] = 0
                mask_pixels.append(int(mask.sum()))

                w.compressed_image(IMAGE_TOPIC, t_ns, encode_jpeg(rgb, cfg.jpeg_quality))
                w.camera_info(CAMERA_INFO_TOPIC, t_ns, intr)
                w.mono_png(GROUND_TRUTH_MASK_TOPIC, t_ns, mask * 255)
                oy = float(odom_yaw[i])
                quat_xyzw = [0.0, 0.0, float(np.sin(oy / 2)), float(np.cos(oy / 2))]
                yaw_rate = float((odom_yaw[min(i + 1, n - 1)] - odom_yaw[max(i - 1, 0)]) / (2 * dt))
                w.odometry(ODOM_TOPIC, t_ns, [odom_xy[i, 0], odom_xy[i, 1], 0.0], quat_xyzw,
                           linear=(float(v_t[i]), 0.0, 0.0), angular=(0.0, 0.0, yaw_rate))
                if i % int(max(cfg.rate_hz, 1)) == 0:
                    w.string(GROUND_TRUTH_TASK_TOPIC, t_ns, json.dumps(scene.task))
            w.metadata(SCENE_METADATA, {
                "objects": json.dumps([o.to_dict() for o in scene.objects]),
                "terrain": json.dumps({"base": scene.base_terrain,
                                       "patches": [p.to_dict() for p in scene.patches]}),
                "light": json.dumps({"dir": scene.light_dir,
                                     "intensity": scene.light_intensity}),
                # With realism the log, like a real one, does not know its own mount: only the
                # width (a spec sheet fact). The truth is kept apart for benchmarks.
                "robot": json.dumps({"width_m": ROBOT_WIDTH, "max_speed_mps": v_max,
                                     "hfov_deg": cfg.hfov_deg} if real else
                                    {"width_m": ROBOT_WIDTH, "max_speed_mps": v_max,
                                     "camera_height_m": cfg.camera_height_m,
                                     "camera_pitch_deg": cfg.camera_pitch_deg,
                                     "camera_forward_m": cfg.camera_forward_m,
                                     "hfov_deg": cfg.hfov_deg}),
                "truth": json.dumps({"camera_height_m": height, "camera_pitch_deg": pitch_deg,
                                     "camera_roll_deg": real.roll_deg if real else 0.0,
                                     "camera_forward_m": cfg.camera_forward_m,
                                     "odom_scale": real.odom_scale if real else 1.0,
                                     "odom_yaw_drift_per_m":
                                         real.odom_yaw_drift_per_m if real else 0.0,
                                     "plain_patches": len(real.plain_patches) if real else 0,
                                     "walkers": len(real.walkers) if real else 0}),
                "route": json.dumps(np.round(route[::4], 3).tolist()),
            })
            w.metadata("task", {k: json.dumps(v) for k, v in scene.task.items()})
            w.metadata("episode", {k: json.dumps(v) for k, v in asdict(cfg).items()})
    finally:
        renderer.close()
    return {"path": str(out), "frames": len(s_t), "task_type": cfg.task_type,
            # The planned route meets its task; the recording may stop before its end
            # (--max-duration), which driven_to_end says.
            "caption": scene.task["caption"], "route_success": scene.task["success"],
            "driven_to_end": driven_to_end,
            "duration_s": round((len(s_t) - 1) * dt, 2), "path_length_m": round(length, 2),
            "mean_mask_fraction": float(np.mean(mask_pixels)) / (cfg.width * cfg.height)}
