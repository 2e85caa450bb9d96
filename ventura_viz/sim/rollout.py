"""The sample world in closed loop: a robot that starts at rest, sees its rendered camera image,
and drives the waypoints a policy gives it, until it succeeds, collides or runs out of time.

Here live the parts that know nothing about planners: the task scene (`TaskWorld`), the robot
(a unicycle with speed, acceleration and turn-rate limits), the waypoint follower (pure
pursuit), contact with objects, and the judge of an executed trajectory (`judge_rollout`, the
task's own criteria from `judge_success` plus "got there without hitting anything").

Frames as in `sim.world`: x forward from the start pose, y left, metres; yaw about +z.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ventura_viz.sim.episode import (
    EpisodeConfig,
    SceneRenderer,
    camera_frames,
    footprint_mask,
    ground_depth,
    intrinsics_for,
    occluded_by_scene,
)
from ventura_viz.sim.tasks import build_task, judge_success
from ventura_viz.sim.world import FLAT_KINDS, ROBOT_WIDTH, X_RANGE, Y_RANGE, Scene

ROBOT_RADIUS = ROBOT_WIDTH / 2
REACH_M = 0.5
"""Object goal: reached when the robot's centre is this close to the object's surface (the
criterion `judge_success` uses for a planned route)."""


@dataclass(frozen=True)
class RobotLimits:
    """What the simulated robot can do (a small differential-drive robot, like the sample
    world's recordings)."""

    max_speed_mps: float = 1.0
    max_accel_mps2: float = 0.8
    max_turn_rate_rps: float = 1.2
    lookahead_m: float = 0.7
    """Pure-pursuit lookahead at rest; it grows by half a metre per m/s."""
    stop_within_m: float = 0.35
    """A plan whose farthest waypoint is nearer than this means "stop here"."""


@dataclass
class Pose:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def to_robot(self, xy: np.ndarray) -> np.ndarray:
        """World (N, 2) points in this pose's robot frame."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = np.asarray(xy, float) - (self.x, self.y)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def to_world(self, xy_robot: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        p = np.asarray(xy_robot, float)
        return np.stack([self.x + c * p[:, 0] - s * p[:, 1],
                         self.y + s * p[:, 0] + c * p[:, 1]], axis=1)


class PurePursuit:
    """Follows a world-fixed polyline (the latest plan's waypoints, placed in the world where
    the plan was made) with speed, acceleration and turn-rate limits."""

    def __init__(self, limits: RobotLimits = RobotLimits()):
        self.limits = limits
        self.path: np.ndarray | None = None   # (M, 2) world
        self.stop = True
        self.v = 0.0
        self.w = 0.0
        self.v_target = 0.0

    def set_plan(self, pose: Pose, waypoints_robot: np.ndarray | None) -> None:
        """A new plan: waypoints (N, >=2) in the robot frame at `pose`; None or a plan that
        ends within `stop_within_m` means stop."""
        if waypoints_robot is None or len(waypoints_robot) == 0 or \
                not np.isfinite(waypoints_robot).all():
            self.path, self.stop = None, True
            return
        wp = np.asarray(waypoints_robot, float)[:, :2]
        reach = float(np.max(np.hypot(wp[:, 0], wp[:, 1])))
        self.stop = reach < self.limits.stop_within_m
        self.path = pose.to_world(np.vstack([[0.0, 0.0], wp]))

    def step(self, pose: Pose, dt: float) -> Pose:
        """Advance the robot by `dt` seconds."""
        lim = self.limits
        v_target, curvature = 0.0, 0.0
        if self.path is not None and not self.stop:
            local = pose.to_robot(self.path)
            d = np.hypot(local[:, 0], local[:, 1])
            start = int(np.argmin(d))
            rest = local[start:]
            remaining = float(d[start]) + (float(np.hypot(*np.diff(rest, axis=0).T).sum())
                                           if len(rest) > 1 else 0.0)
            # done: close to the end, or level with it once no vertex but the last is ahead
            # (circling back for a point passed beside would be worse than stopping short)
            done = remaining <= 0.1 or d[-1] <= 0.1 or (start == len(local) - 1 and
                                                        (local[-1, 0] < 0.1 or d[-1] < 0.3))
            if not done:
                look = lim.lookahead_m + 0.5 * self.v
                far = np.nonzero(d[start:] >= look)[0]
                tx, ty = local[start + far[0]] if len(far) else local[-1]
                curvature = 2.0 * ty / max(tx * tx + ty * ty, 1e-6)
                # slow for curves, and brake at the acceleration limit for the path's end
                v_target = min(lim.max_speed_mps / (1.0 + 1.2 * abs(curvature)),
                               float(np.sqrt(2 * lim.max_accel_mps2 * max(remaining - 0.05, 0))))
                if tx <= 0.05:   # the target is beside or behind: turn towards it first
                    v_target, curvature = min(v_target, 0.1), float(np.sign(ty) or 1.0) * 5.0
        self.v_target = v_target
        dv = np.clip(v_target - self.v, -lim.max_accel_mps2 * dt, lim.max_accel_mps2 * dt)
        self.v = float(max(self.v + dv, 0.0))
        # a differential drive turns on the spot, so a slow start may already steer
        self.w = float(np.clip(curvature * max(self.v, 0.1 if v_target > 0 else 0.0),
                               -lim.max_turn_rate_rps, lim.max_turn_rate_rps))
        mid = pose.yaw + 0.5 * self.w * dt
        return Pose(pose.x + self.v * dt * np.cos(mid), pose.y + self.v * dt * np.sin(mid),
                    pose.yaw + self.w * dt)

    @property
    def idle(self) -> bool:
        """Standing still with nowhere to go."""
        return self.v < 0.02 and self.v_target == 0.0


@dataclass
class TaskWorld:
    """One seeded task scene to drive in: the scene, its task (instruction, goal, target,
    seen or unseen), the oracle route A* planned for it, and a renderer for any pose."""

    seed: int
    task_type: str
    scene: Scene
    route: np.ndarray
    cfg: EpisodeConfig
    _renderer: SceneRenderer | None = field(default=None, repr=False)

    @classmethod
    def build(cls, seed: int, task_type: str, *, width: int = 160, height: int = 120
              ) -> "TaskWorld":
        """The scene `generate_episode` would make for (seed, task type), without realism:
        flat ground and the nominal camera mount, so the policy's mistakes are its own."""
        cfg = EpisodeConfig(seed=seed, task_type=task_type, width=width, height=height,
                            realism=False)
        scene, route = build_task(task_type, np.random.default_rng(seed))
        return cls(seed, task_type, scene, route, cfg)

    @property
    def task(self) -> dict:
        return self.scene.task

    @property
    def instruction(self) -> str:
        return self.scene.task["caption"]

    @property
    def intrinsics(self):
        return intrinsics_for(self.cfg)

    def renderer(self) -> SceneRenderer:
        if self._renderer is None:
            self._renderer = SceneRenderer(self.scene, self.cfg,
                                           texture_seed=self.seed + 1_000_003)
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def camera(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(camera centre, world-from-camera rotation MuJoCo, OpenCV) at `pose`."""
        cfg = self.cfg
        R_mj, R_cv = camera_frames(pose.yaw, np.radians(cfg.camera_pitch_deg))
        fwd = np.array([np.cos(pose.yaw), np.sin(pose.yaw), 0.0])
        C = np.array([pose.x, pose.y, cfg.camera_height_m]) + fwd * cfg.camera_forward_m
        return C, R_mj, R_cv

    def observe(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(RGB image, metric depth) the robot's camera sees at `pose`."""
        C, R_mj, _ = self.camera(pose)
        return self.renderer().render(C, R_mj)

    def route_ahead(self, pose: Pose, progress: int = 0) -> tuple[np.ndarray, int]:
        """The oracle route from the point nearest the robot on (searched from `progress`
        forward, so a route passing near itself never jumps back), starting at the robot:
        ((M, 2) world points, the new progress index)."""
        r = self.route
        window = r[progress:progress + 80]
        k = progress + int(np.argmin(np.hypot(window[:, 0] - pose.x, window[:, 1] - pose.y)))
        return np.vstack([[pose.x, pose.y], r[k + 1:]]), k

    def ground_truth_mask(self, pose: Pose, depth: np.ndarray, progress: int = 0) -> np.ndarray:
        """The path mask of the oracle route ahead, as the sample world's labels draw it
        (the robot's footprint swept along it, cut where something stands in front)."""
        ahead, _ = self.route_ahead(pose, progress)
        C, _, R_cv = self.camera(pose)
        intr = self.intrinsics
        if np.hypot(*(self.route[-1] - (pose.x, pose.y))) < 0.05:
            return np.zeros((intr.height, intr.width), np.uint8)
        mask = footprint_mask(ahead, R_cv, C, intr)
        mask[occluded_by_scene(depth, ground_depth(R_cv, C, intr))] = 0
        return mask

    def contact(self, pose: Pose) -> str | None:
        """The name of the object the robot's footprint touches, if any. Flat things (a vest,
        a hose) are driven over, except the one an obstacle-avoidance task names."""
        avoid = self.task.get("target") if self.task_type == "obstacle_avoidance" else None
        for obj in self.scene.objects:
            if obj.kind in FLAT_KINDS and obj.name != avoid:
                continue
            if np.hypot(pose.x - obj.x, pose.y - obj.y) - obj.radius < ROBOT_RADIUS:
                return obj.name
        return None

    def outside(self, pose: Pose) -> bool:
        return not (X_RANGE[0] + 0.5 < pose.x < X_RANGE[1] - 0.5 and
                    Y_RANGE[0] + 0.5 < pose.y < Y_RANGE[1] - 0.5)

    def arrived(self, pose: Pose) -> bool:
        """Has the robot got where the task wants it? Object goal: within reach of the target.
        Other tasks: level with the goal (past the object to avoid or pass, along the
        terrain to keep to); how it got there is the judge's business."""
        obj = self.task.get("target_object")
        if self.task_type == "object_goal":
            return bool(np.hypot(pose.x - obj["x"], pose.y - obj["y"]) - obj["radius"] < REACH_M)
        return pose.x >= float(self.task["goal"][0]) - 0.5


def resample(xy: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """A trajectory at equal arc length (standing still adds no points)."""
    xy = np.asarray(xy, float)
    if len(xy) < 2:
        return xy
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < spacing:
        return xy[[0, -1]]
    t = np.append(np.arange(0.0, s[-1], spacing), s[-1])
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(np.asarray(xy, float), axis=0).T).sum()) if len(xy) > 1 \
        else 0.0


def judge_rollout(world: TaskWorld, trajectory: np.ndarray, *, arrived: bool,
                  collided: bool) -> dict:
    """The outcome of an executed trajectory (N, 2): success by the task's own criteria
    (`judge_success` on the trajectory as driven) and only when the robot got there without
    touching anything; with the figures behind it."""
    traj = resample(trajectory)
    task = world.task
    criterion = bool(judge_success(task, world.scene, traj)) if len(traj) >= 2 else False
    tt = world.task_type
    if tt == "object_goal":
        success = arrived and not collided
    else:
        success = arrived and not collided and (criterion or tt == "task_agnostic")
    out = {"success": bool(success), "arrived": bool(arrived), "collided": bool(collided),
           "criterion": criterion, "path_length_m": round(path_length(traj), 3),
           "route_length_m": round(path_length(world.route), 3)}
    obj = task.get("target_object")
    if obj is not None and len(traj):
        d = np.hypot(traj[:, 0] - obj["x"], traj[:, 1] - obj["y"]) - obj["radius"]
        out["min_clearance_m"] = round(float(d.min()), 3)
    if not success:
        out["reason"] = ("touched an object" if collided else
                         "did not get there" if not arrived else
                         {"obstacle_avoidance": f"came within 0.5 m of the {task.get('target')}",
                          "terrain_preference": f"kept off the {task.get('target')}"
                          if task.get("target") != "gravel" else "drove on the gravel",
                          "spatial": f"passed the {task.get('target')} on the wrong side"
                          }.get(tt, "missed the task's criterion"))
    if tt == "terrain_preference" and len(traj) >= 2:
        on = [world.scene.terrain_at(x, y) for x, y in traj]
        name = task["target"]
        out["terrain_on_fraction" if name != "gravel" else "terrain_off_fraction"] = round(
            float(np.mean([t == name for t in on]) if name != "gravel"
                  else np.mean([t != "gravel" for t in on])), 3)
    return out
