"""Closed-loop evaluation in the sample world (the paper's Tables I and II): the planning system
drives the robot, and baselines drive the same scenes in the same run.

For each seeded task scene the robot starts at rest. At `plan_hz` (of simulated time) it renders
its camera image, a policy turns the image and the task's instruction into waypoints, and pure
pursuit follows them (`sim.rollout`). A rollout stops on arrival, contact with an object,
leaving the world, standing still with nothing to do, or the time limit; `judge_rollout` says
whether it did what it was told. Policies ("conditions"):

- `system`: the planner and the grounding policy, as the app runs them;
- `empty_prompt`: the same with the empty instruction (what the image alone suggests);
- `gt_mask`: the ground-truth path mask of the oracle route through the same grounding policy
  (the best a planner could hand it);
- `oracle`: the oracle route's own waypoints (what the controller can do);
- `straight`: straight ahead at constant speed.

Compute time is not simulated time: a slow planner is not penalised here, and the JSON says so.
"""

from __future__ import annotations

import abc
import json
import os
import shutil
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ventura_viz.errors import VenturaError, check_own_folder
from ventura_viz.metrics import straight_ahead
from ventura_viz.system import BUNDLED_GROUNDING, BUNDLED_PLANNER, model_label
from ventura_viz.vocab import (
    GROUND_TRUTH_MASK_TOPIC,
    GROUND_TRUTH_TASK_TOPIC,
    INSTRUCTION_TOPIC,
    PLAN_MASK_TOPIC,
    PLAN_TOPIC,
    ROLLOUT_OUTCOME_TOPIC,
    SCENE_METADATA,
    WaypointSpec,
)

CONDITIONS = ("system", "empty_prompt", "gt_mask", "oracle", "straight")
CONDITION_TITLES = {"system": "system", "empty_prompt": "empty prompt",
                    "gt_mask": "GT mask + grounding", "oracle": "oracle route",
                    "straight": "straight ahead"}
CLOSED_LOOP_TASKS = ("object_goal", "obstacle_avoidance", "terrain_preference", "spatial")


@dataclass(frozen=True)
class ClosedLoopConfig:
    """What `ventura-viz eval closed-loop` runs (its flags are built from these defaults).

    Attributes:
        episodes: scenes per task type; object goal gets this many with seen and this many
            with unseen targets.
        tasks: task types to drive.
        conditions: the system and the baselines to run on every scene.
        seed: first scene seed; the same seed gives the same scenes, noise and outcomes.
        plan_hz: re-planning rate in simulated time.
        control_hz: controller and physics rate.
        time_limit_s: a rollout that has not arrived by then fails.
        num_steps, guidance: the planner's denoising steps and classifier-free guidance (None:
            the planner's recorded default, what the app runs).
        ensemble: masks drawn per plan from different noise and averaged before grounding
            (the app's Ensemble slider).
        width, height: the rendered camera image.
        record: "all" rollouts as MCAP recordings, "failures" only, or "none".
    """

    episodes: int = 10
    tasks: tuple[str, ...] = CLOSED_LOOP_TASKS
    conditions: tuple[str, ...] = CONDITIONS
    seed: int = 0
    plan_hz: float = 2.0
    control_hz: float = 20.0
    time_limit_s: float = 40.0
    num_steps: int = 4
    guidance: float | None = None
    ensemble: int = 1
    width: int = 160
    height: int = 120
    record: str = "all"

    def validate(self) -> None:
        from ventura_viz.vocab import TASK_TYPES

        bad = [t for t in self.tasks if t not in TASK_TYPES]
        if bad:
            raise VenturaError(f"unknown task type(s) {bad}; choose from {', '.join(TASK_TYPES)}")
        bad = [c for c in self.conditions if c not in CONDITIONS]
        if bad:
            raise VenturaError(f"unknown condition(s) {bad}; choose from {', '.join(CONDITIONS)}")
        if self.episodes < 1:
            raise VenturaError("--episodes must be at least 1")
        if self.ensemble < 1:
            raise VenturaError("--ensemble must be at least 1")
        if not 0 < self.plan_hz <= self.control_hz:
            raise VenturaError(f"--plan-hz must be positive and at most the control rate "
                               f"({self.control_hz:g} Hz)")
        if len(set(self.tasks)) != len(self.tasks) or \
                len(set(self.conditions)) != len(self.conditions):
            raise VenturaError("--tasks and --conditions must not repeat a name (a repeated "
                               "scene would count twice)")
        if self.record not in ("all", "failures", "none"):
            raise VenturaError("record must be all, failures or none")


# -- scenes ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneSpec:
    seed: int
    task_type: str
    group: str          # object_goal_seen / object_goal_unseen / the task type


def scene_plan(cfg: ClosedLoopConfig) -> list[SceneSpec]:
    """The scenes of a run: `episodes` per task type (per seen / unseen for object goal), each
    the next seed from the task's own seed range whose scene fits its group. Deterministic, and
    the same scenes whichever other tasks are asked for."""
    from ventura_viz.sim.tasks import build_task
    from ventura_viz.vocab import TASK_TYPES

    specs = []
    for task in cfg.tasks:
        k = TASK_TYPES.index(task) - 1   # seed ranges by task type, whatever --tasks lists
        groups = ([("object_goal_seen", False), ("object_goal_unseen", True)]
                  if task == "object_goal" else [(task, None)])
        for g, (group, unseen) in enumerate(groups):
            seed = 1_000_000 + cfg.seed * 10_000 + (k * 2 + g) * 1000
            found = 0
            while found < cfg.episodes:
                seed += 1
                if unseen is not None:
                    try:
                        scene, _ = build_task(task, np.random.default_rng(seed))
                    except ValueError:
                        continue
                    if bool(scene.task.get("unseen")) != unseen:
                        continue
                specs.append(SceneSpec(seed, task, group))
                found += 1
    return specs


# -- policies ----------------------------------------------------------------------------------
@dataclass
class Observation:
    image: np.ndarray
    depth: np.ndarray
    pose: object            # sim.rollout.Pose
    t: float
    step: int


@dataclass
class PlanStep:
    waypoints: np.ndarray | None            # (N, 3) robot frame, metres
    mask: np.ndarray | None = None          # (H, W) float in [0, 1]
    ms: float = 0.0


class Policy(abc.ABC):
    """What drives a rollout: `plan` turns an observation into waypoints."""

    name = ""

    def reset(self, world) -> None:
        self.world = world
        self.progress = 0

    @abc.abstractmethod
    def plan(self, obs: Observation) -> PlanStep:
        """Waypoints (and the mask they came from, if any) for this observation."""


class SystemPolicy(Policy):
    """The planner, then the grounding policy: the system as the app runs it."""

    def __init__(self, system, *, empty_prompt: bool = False, num_steps: int = 4,
                 guidance: float | None = None, ensemble: int = 1, seed: int = 0):
        self.system, self.empty_prompt = system, empty_prompt
        self.num_steps, self.guidance, self.seed = num_steps, guidance, seed
        self.ensemble = ensemble
        self.name = "empty_prompt" if empty_prompt else "system"

    def plan(self, obs: Observation) -> PlanStep:
        t0 = time.perf_counter()
        text = "" if self.empty_prompt else self.world.instruction
        out = self.system.plan(obs.image, text, num_steps=self.num_steps,
                               guidance=self.guidance, ensemble=self.ensemble,
                               seed=self.seed * 100_003 + self.world.seed * 1009 + obs.step)
        return PlanStep(out.waypoints, out.likelihood, (time.perf_counter() - t0) * 1000)


class GroundTruthMaskPolicy(Policy):
    """The oracle route's path mask, drawn as the labels are, through the grounding policy."""

    name = "gt_mask"

    def __init__(self, grounding):
        self.grounding = grounding

    def plan(self, obs: Observation) -> PlanStep:
        t0 = time.perf_counter()
        _, self.progress = self.world.route_ahead(obs.pose, self.progress)
        mask = self.world.ground_truth_mask(obs.pose, obs.depth, self.progress).astype(np.float32)
        wp = self.grounding.predict(obs.image, mask)
        return PlanStep(wp, mask, (time.perf_counter() - t0) * 1000)


class OraclePolicy(Policy):
    """The oracle route ahead, as waypoints at the grounding policy's spacing."""

    name = "oracle"

    def __init__(self, spec: WaypointSpec = WaypointSpec()):
        self.spec = spec

    def plan(self, obs: Observation) -> PlanStep:
        ahead, self.progress = self.world.route_ahead(obs.pose, self.progress)
        seg = np.hypot(*np.diff(ahead, axis=0).T) if len(ahead) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.minimum(self.spec.spacing_m * np.arange(1, self.spec.count + 1), s[-1])
        pts = np.stack([np.interp(t, s, ahead[:, 0]), np.interp(t, s, ahead[:, 1])], axis=1)
        local = obs.pose.to_robot(pts)
        return PlanStep(np.c_[local, np.zeros(len(local))].astype(np.float32))


class StraightPolicy(Policy):
    """Straight ahead at constant speed: the constant-velocity baseline, never stopping."""

    name = "straight"

    def __init__(self, spec: WaypointSpec = WaypointSpec()):
        self.waypoints = straight_ahead(spec).astype(np.float32)

    def plan(self, obs: Observation) -> PlanStep:
        return PlanStep(self.waypoints)


# -- one rollout -------------------------------------------------------------------------------
@dataclass
class Rollout:
    """What happened: the outcome and figures, the trajectory (control rate), and per plan the
    time, pose, image, mask and waypoints (kept for the recording)."""

    seed: int
    task_type: str
    group: str
    condition: str
    instruction: str
    unseen: bool
    end: str                 # arrived / collision / stopped / outside / time limit
    outcome: dict
    trajectory: np.ndarray   # (N, 4): t, x, y, yaw
    plans: list = field(default_factory=list, repr=False)
    plan_ms: float = 0.0

    def summary(self) -> dict:
        d = {k: v for k, v in asdict(self).items()
             if k not in ("trajectory", "plans", "outcome")}
        d.update(self.outcome)
        d["time_s"] = round(float(self.trajectory[-1, 0]), 2)
        return d


def run_rollout(world, policy: Policy, cfg: ClosedLoopConfig, group: str = "",
                keep_frames: bool = True) -> Rollout:
    """Drive `world` with `policy` until the rollout ends."""
    from ventura_viz.sim.rollout import PurePursuit, Pose, judge_rollout

    policy.reset(world)
    pose, ctrl = Pose(), PurePursuit()
    dt = 1.0 / cfg.control_hz
    every = ticks_per_plan(cfg)
    traj = [(0.0, pose.x, pose.y, pose.yaw)]
    plans, end, contact, step, idle_plans, plan_ms = [], "time limit", None, 0, 0, 0.0
    gt_progress = 0   # where the robot is along the oracle route, for the recorded GT mask
    n_ticks = max(1, int(round(cfg.time_limit_s / dt)))
    for tick in range(n_ticks):
        t = tick * dt
        if tick % every == 0:
            image, depth = world.observe(pose)
            p = policy.plan(Observation(image, depth, pose, t, step))
            plan_ms += p.ms
            ctrl.set_plan(pose, p.waypoints)
            if keep_frames:
                _, gt_progress = world.route_ahead(pose, gt_progress)
            plans.append({"t": t, "pose": (pose.x, pose.y, pose.yaw),
                          "image": image if keep_frames else None,
                          "gt_mask": world.ground_truth_mask(pose, depth, gt_progress)
                          if keep_frames else None,
                          "mask": p.mask if keep_frames else None,
                          "waypoints": None if p.waypoints is None
                          else np.asarray(p.waypoints, np.float32)})
            step += 1
            idle_plans = idle_plans + 1 if (ctrl.idle and tick > 0) else 0
            if idle_plans >= 2:
                end = "stopped"
                break
        pose = ctrl.step(pose, dt)
        traj.append((t + dt, pose.x, pose.y, pose.yaw))
        contact = world.contact(pose)
        if contact:
            end = "collision"
            break
        if world.arrived(pose):
            end = "arrived"
            break
        if world.outside(pose):
            end = "outside"
            break
    trajectory = np.asarray(traj)
    outcome = judge_rollout(world, trajectory[:, 1:3], arrived=end == "arrived",
                            collided=end == "collision")
    if contact:
        outcome["contact"] = contact
    return Rollout(world.seed, world.task_type, group, policy.name, world.instruction,
                   bool(world.task.get("unseen")), end, outcome, trajectory, plans,
                   round(plan_ms / max(step, 1), 1))


# -- recordings ------------------------------------------------------------------------------
def write_rollout_mcap(world, r: Rollout, out: Path) -> Path:
    """The rollout as a ROS 2 MCAP like any robot log: camera (at the plan rate), camera info,
    odometry (at the control rate), the instruction, each plan's mask and waypoints, the
    ground-truth mask of the oracle route, and the outcome (a message and metadata)."""
    from ventura_viz.io.codecs import encode_jpeg
    from ventura_viz.io.mcap_writer import (
        CAMERA_INFO_TOPIC,
        IMAGE_TOPIC,
        ODOM_TOPIC,
        Ros2McapWriter,
    )

    intr = world.intrinsics
    ns = lambda t: int(round(t * 1e9))  # noqa: E731
    with Ros2McapWriter(out) as w:
        for p in r.plans:
            t = ns(p["t"])
            w.compressed_image(IMAGE_TOPIC, t, encode_jpeg(p["image"], 90))
            w.camera_info(CAMERA_INFO_TOPIC, t, intr)
            text = r.instruction if r.condition != "empty_prompt" else ""
            w.string(INSTRUCTION_TOPIC, t, text)
            if p["gt_mask"] is not None:
                w.mono_png(GROUND_TRUTH_MASK_TOPIC, t, p["gt_mask"] * 255)
            if p["mask"] is not None:
                w.mono_png(PLAN_MASK_TOPIC, t,
                           (np.clip(p["mask"], 0, 1) * 255).astype(np.uint8))
            w.string(PLAN_TOPIC, t, json.dumps({
                "condition": r.condition, "instruction": text,
                "waypoints": None if p["waypoints"] is None
                else np.round(p["waypoints"].astype(float), 4).tolist()}))
            w.string(GROUND_TRUTH_TASK_TOPIC, t, json.dumps(world.task))
        traj = r.trajectory
        for k, (t, x, y, yaw) in enumerate(traj):
            v = (np.hypot(*(traj[min(k + 1, len(traj) - 1), 1:3] - traj[max(k - 1, 0), 1:3]))
                 / max(traj[min(k + 1, len(traj) - 1), 0] - traj[max(k - 1, 0), 0], 1e-9))
            w.odometry(ODOM_TOPIC, ns(t), [x, y, 0.0],
                       [0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))],
                       linear=(float(v), 0.0, 0.0))
        w.string(ROLLOUT_OUTCOME_TOPIC, ns(traj[-1, 0]), json.dumps(r.summary()))
        w.metadata(SCENE_METADATA, {
            "objects": json.dumps([o.to_dict() for o in world.scene.objects]),
            "terrain": json.dumps({"base": world.scene.base_terrain,
                                   "patches": [p.to_dict() for p in world.scene.patches]}),
            "robot": json.dumps({"width_m": 0.5, "camera_height_m": world.cfg.camera_height_m,
                                 "camera_pitch_deg": world.cfg.camera_pitch_deg,
                                 "camera_forward_m": world.cfg.camera_forward_m,
                                 "hfov_deg": world.cfg.hfov_deg}),
            "route": json.dumps(np.round(world.route[::4], 3).tolist()),
        })
        w.metadata("task", {k: json.dumps(v) for k, v in world.task.items()})
        w.metadata("rollout", {k: json.dumps(v) for k, v in r.summary().items()})
    return out


def rollout_name(r: Rollout) -> str:
    ok = "ok" if r.outcome["success"] else "fail"
    return f"{r.group}_{r.seed}_{r.condition}_{ok}.mcap"


# -- one scene, every condition (a worker's job) ------------------------------------------------
_SYSTEM = None


def _load(planner_dir, grounding_dir):
    """The system, loaded once per process. One torch thread whatever --jobs is: a thread
    count changes the order of float sums, and so, now and then, a borderline outcome; with
    one thread everywhere the same seed gives the same outcomes with any --jobs (and scenes,
    not threads, are what use the cores)."""
    global _SYSTEM
    if _SYSTEM is None:
        import torch

        from ventura_viz.system import load_system

        torch.set_num_threads(1)
        _SYSTEM = load_system(planner_dir, grounding_dir)
    return _SYSTEM


def needs_system(cfg: ClosedLoopConfig) -> bool:
    return any(c in ("system", "empty_prompt", "gt_mask") for c in cfg.conditions)


def uses_planner(cfg: ClosedLoopConfig) -> bool:
    return any(c in ("system", "empty_prompt") for c in cfg.conditions)


def _load_checked(planner_dir, grounding_dir):
    from ventura_viz.system import load_system

    return load_system(planner_dir, grounding_dir)


def make_policies(cfg: ClosedLoopConfig, system) -> list[Policy]:
    spec = system.grounding.config.waypoint_spec if system.grounding is not None \
        else WaypointSpec()
    made = {
        "system": lambda: SystemPolicy(system, num_steps=cfg.num_steps, guidance=cfg.guidance,
                                       ensemble=cfg.ensemble, seed=cfg.seed),
        "empty_prompt": lambda: SystemPolicy(system, empty_prompt=True,
                                             num_steps=cfg.num_steps, guidance=cfg.guidance,
                                             ensemble=cfg.ensemble, seed=cfg.seed),
        "gt_mask": lambda: GroundTruthMaskPolicy(system.grounding),
        "oracle": lambda: OraclePolicy(spec),
        "straight": lambda: StraightPolicy(spec),
    }
    return [made[c]() for c in cfg.conditions]


def evaluate_scene(spec: SceneSpec, cfg: ClosedLoopConfig, planner_dir=None, grounding_dir=None,
                   out: str | Path | None = None) -> list[dict]:
    """Every condition on one scene; recordings written to `out/rollouts` as configured.
    Returns one summary per rollout, with its trajectory (for the overview)."""
    from ventura_viz.sim.rollout import TaskWorld

    system = _load(planner_dir, grounding_dir) if needs_system(cfg) else None
    world = TaskWorld.build(spec.seed, spec.task_type, width=cfg.width, height=cfg.height)
    results = []
    try:
        policies = make_policies(cfg, system) if system is not None else [
            p for p in (OraclePolicy(), StraightPolicy()) if p.name in cfg.conditions]
        for policy in policies:
            keep = out is not None and cfg.record != "none"
            r = run_rollout(world, policy, cfg, spec.group, keep_frames=keep)
            s = r.summary()
            if keep and (cfg.record == "all" or not r.outcome["success"]):
                path = Path(out) / "rollouts" / rollout_name(r)
                write_rollout_mcap(world, r, path)
                s["recording"] = str(path.relative_to(out))
            s["trajectory"] = np.round(r.trajectory[:, 1:3], 3).tolist()
            results.append(s)
    finally:
        world.close()
    return results


# -- summaries ---------------------------------------------------------------------------------
def wilson(successes: int, n: int, z: float = 1.96, rounded: bool = True
           ) -> tuple[float, float]:
    """The Wilson score 95% interval of a success rate (sound at 0 and at n)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo, hi = float(max(0.0, mid - half)), float(min(1.0, mid + half))
    return (round(lo, 3), round(hi, 3)) if rounded else (lo, hi)


def table_groups(group: str) -> tuple[str, ...]:
    """The table rows a rollout of `group` counts in: its own, and object goal for seen and
    unseen object goals alike."""
    return (group, "object_goal") if group.startswith("object_goal_") else (group,)


def summarise(rows: list[dict], cfg: ClosedLoopConfig) -> dict:
    """Per task group and condition: success rate with its 95% interval, collision rate,
    time, path length against the route, terrain fractions; flat keys for the benchmarks
    (`{group}_success` for the system, `{group}_success_{condition}` for a baseline)."""
    cells: dict = defaultdict(list)
    for r in rows:
        for g in table_groups(r["group"]):
            cells[(g, r["condition"])].append(r)
    groups = sorted({g for g, _ in cells}, key=_group_order)
    table: dict = {}
    flat: dict = {}
    for g in groups:
        table[g] = {}
        for c in cfg.conditions:
            items = cells.get((g, c), [])
            if not items:
                continue
            n = len(items)
            wins = sum(r["success"] for r in items)
            ok = [r for r in items if r["success"]]
            cell = {"n": n, "success": round(wins / n, 3), "success_ci95": wilson(wins, n),
                    "collision_rate": round(sum(r["collided"] for r in items) / n, 3),
                    "mean_time_s": round(float(np.mean([r["time_s"] for r in items])), 2),
                    "ends": dict(sorted(_count(r["end"] for r in items).items()))}
            if ok:
                cell["path_length_ratio"] = round(float(np.mean(
                    [r["path_length_m"] / max(r["route_length_m"], 1e-6) for r in ok])), 3)
            for key in ("terrain_on_fraction", "terrain_off_fraction", "min_clearance_m"):
                vals = [r[key] for r in items if key in r]
                if vals:
                    cell[f"mean_{key}"] = round(float(np.mean(vals)), 3)
            table[g][c] = cell
            suffix = "" if c == "system" else f"_{c}"
            flat[f"{g}_success{suffix}"] = cell["success"]
            flat[f"{g}_collision_rate{suffix}"] = cell["collision_rate"]
    return {**flat, "episodes": len({(r["seed"], r["task_type"]) for r in rows}),
            "rollouts": len(rows), "table": table}


def _count(items) -> dict:
    out: dict = defaultdict(int)
    for i in items:
        out[i] += 1
    return dict(out)


_ORDER = ("object_goal", "object_goal_seen", "object_goal_unseen", "obstacle_avoidance",
          "terrain_preference", "spatial", "task_agnostic")


def _group_order(g: str) -> int:
    return _ORDER.index(g) if g in _ORDER else len(_ORDER)


def markdown_table(result: dict) -> str:
    """The paper-style table: success rate (95% interval) per task group and condition."""
    table = result["table"]
    conds = [c for c in CONDITIONS if any(c in row for row in table.values())]
    lines = ["| task | " + " | ".join(CONDITION_TITLES[c] for c in conds) + " |",
             "|---|" + "---|" * len(conds)]
    for g, row in table.items():
        n = max(cell["n"] for cell in row.values())
        cells = []
        for c in conds:
            cell = row.get(c)
            cells.append("" if cell is None else
                         f"{cell['success']:.2f} [{cell['success_ci95'][0]:.2f}, "
                         f"{cell['success_ci95'][1]:.2f}]")
        lines.append(f"| {g.replace('_', ' ')} (n={n}) | " + " | ".join(cells) + " |")
    coll = [c for c in conds if "obstacle_avoidance" in table and c in table["obstacle_avoidance"]]
    if coll:
        lines.append("| obstacle avoidance: collision rate | " + " | ".join(
            f"{table['obstacle_avoidance'][c]['collision_rate']:.2f}" if c in coll else ""
            for c in conds) + " |")
    return "\n".join(lines) + "\n"


# -- the run -----------------------------------------------------------------------------------
def evaluate_closed_loop(cfg: ClosedLoopConfig, *, planner_dir=None, grounding_dir=None,
                         out: str | Path | None = None, jobs: int = 1,
                         progress: bool = True, overwrite: bool = False) -> dict:
    """Run `cfg`'s scenes under every condition, `jobs` scenes at a time. With `out`: rollout
    recordings in `out/rollouts/`, an overview `out/overview.rrd` and `out/overview.png`,
    `out/results.json` and `out/table.md` (each written complete or not at all). An earlier
    run in `out` (only with `overwrite`) is replaced once this one is complete: until then
    the new run is built in a hidden folder inside `out`, so Ctrl-C or a crash keeps it."""
    cfg.validate()
    # the results folder checked before the models load (seconds), and only then made
    earlier = check_out(Path(out), overwrite) if out is not None else []
    guidance = cfg.guidance
    # A model the conditions do not run is not checked either: said, and recorded as unused
    # rather than as what was evaluated.
    unused = [flag for flag, given, used in (("--planner", planner_dir, uses_planner(cfg)),
                                             ("--grounding", grounding_dir, needs_system(cfg)))
              if given and not used]
    if unused:
        import sys

        runs = "system and empty_prompt run the planner" if unused[0] == "--planner" else \
            "system, empty_prompt and gt_mask run the grounding policy"
        verb = "is" if len(unused) == 1 else "are"
        print(f"eval closed-loop: {' and '.join(unused)} {verb} not used by the conditions "
              f"given ({', '.join(cfg.conditions)}); only {runs}", file=sys.stderr)
        planner_dir = None if "--planner" in unused else planner_dir
        grounding_dir = None if "--grounding" in unused else grounding_dir
    if needs_system(cfg):
        # load it here first: a missing or broken model folder is one clear error before any
        # scene starts (or --out is made), not one per worker
        system = _load(planner_dir, grounding_dir) if jobs <= 1 else \
            _load_checked(planner_dir, grounding_dir)
        if system.grounding is None:
            raise VenturaError("closed loop needs a grounding policy (the planner's mask "
                               "alone does not drive the robot); pass --grounding DIR")
        guidance = system.planner.default_guidance if guidance is None else guidance
    run = (cfg, planner_dir, grounding_dir, guidance)
    if out is None:
        return _evaluate(*run, None, jobs, progress)
    out = prepare_out(Path(out))
    # Staged, a first run too: one stopped part-way leaves no rollouts without results
    # (which the next run would take for an earlier run to be overwritten).
    staging = staging_folder(out)
    try:
        result = _evaluate(*run, staging, jobs, progress)
        replace_run(out, staging, earlier)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return result


def _evaluate(cfg: ClosedLoopConfig, planner_dir, grounding_dir, guidance: float | None,
              out: Path | None, jobs: int, progress: bool) -> dict:
    from tqdm import tqdm

    from ventura_viz.procs import die_with_parent

    specs = scene_plan(cfg)
    t0 = time.perf_counter()
    rows: list[dict] = []
    bar = tqdm(total=len(specs), desc="closed loop", unit="scene", disable=not progress)
    try:
        if jobs <= 1:
            for s in specs:
                rows += evaluate_scene(s, cfg, planner_dir, grounding_dir, out)
                bar.update()
        else:
            pool = ProcessPoolExecutor(max_workers=jobs, initializer=die_with_parent)
            try:
                futures = [pool.submit(evaluate_scene, s, cfg, planner_dir, grounding_dir, out)
                           for s in specs]
                for fut in as_completed(futures):
                    rows += fut.result()
                    bar.update()
            except BaseException:
                # Ctrl-C or a failed scene: stop the workers now rather than let them finish
                # their scenes (their recordings are written temp-then-rename: a killed one
                # leaves only a temp file, removed on the next run)
                for proc in list(getattr(pool, "_processes", {}).values()):
                    proc.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()
    finally:
        bar.close()
    rows.sort(key=lambda r: (_group_order(r["group"]), r["seed"], CONDITIONS.index(r["condition"])))
    result = summarise(rows, cfg)
    result["settings"] = {**{k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in asdict(cfg).items()},
                          "planner": model_label(planner_dir, BUNDLED_PLANNER)
                          if uses_planner(cfg) else None,
                          "grounding": model_label(grounding_dir, BUNDLED_GROUNDING)
                          if needs_system(cfg) else None,
                          "simulated_time": "planning takes no simulated time",
                          "renderer": "MuJoCo sample world, flat ground, nominal camera mount",
                          "guidance_used": guidance,
                          "plan_hz_effective": round(cfg.control_hz / ticks_per_plan(cfg), 3),
                          "torch_threads_per_scene": 1,
                          "jobs": jobs}
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    result["rollout_outcomes"] = [{k: v for k, v in r.items() if k != "trajectory"} for r in rows]
    if out is not None:
        write_overview(out / "overview.rrd", specs, rows, cfg)
        write_overview_png(out / "overview.png", specs, rows)
        _write_text(out / "results.json", json.dumps(result, indent=1))
        _write_text(out / "table.md", markdown_table(result))
    return result


RUN_FILES = ("results.json", "table.md", "overview.rrd", "overview.png")
"""A closed-loop run's files in its folder, beside `rollouts/*.mcap`."""


def run_files(folder: Path) -> list[Path]:
    found = [folder / n for n in RUN_FILES if (folder / n).exists()]
    rollouts = folder / "rollouts"
    return found + (sorted(rollouts.glob("*.mcap")) if rollouts.is_dir() else [])


def check_out(out: Path, overwrite: bool) -> list[Path]:
    """Refuse a results folder that holds other files, or an earlier run without `overwrite`
    (one line, before any work); the earlier run's files."""
    check_own_folder(out, (*RUN_FILES, "rollouts"), "closed-loop")
    earlier = run_files(out)
    if earlier and not overwrite:
        raise VenturaError(f"holds an earlier closed-loop run ({len(earlier)} files); pass "
                           "--overwrite to replace it, or choose another --out", out)
    return earlier


def prepare_out(out: Path) -> Path:
    """The results folder (checked by `check_out`), made, without what killed runs left in
    it; an earlier run's files are replaced, and only they, once the new run is complete."""
    from ventura_viz.procs import pid_alive

    if (out / "rollouts").is_dir():
        for stale in (out / "rollouts").glob(".mcap-*.partial"):   # what a killed run left
            stale.unlink(missing_ok=True)
    for stale in out.glob(".next-run-*") if out.is_dir() else []:  # a killed --overwrite run
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from ventura_viz.errors import os_error_reason

        raise VenturaError(f"cannot make the --out folder ({os_error_reason(exc)})",
                           out) from exc
    return out


def staging_folder(out: Path) -> Path:
    staging = out / f".next-run-{os.getpid()}"
    (staging / "rollouts").mkdir(parents=True, exist_ok=True)
    return staging


def replace_run(out: Path, staging: Path, earlier: list[Path]) -> None:
    """Swap the complete run in `staging` in for the earlier run's files: renames within one
    folder, the old files removed last."""
    new = run_files(staging)
    if any(f.parent.name == "rollouts" for f in new):   # --no-recordings: no empty folder
        (out / "rollouts").mkdir(exist_ok=True)
    placed = set()
    for f in new:
        target = out / f.relative_to(staging)
        f.replace(target)          # over an earlier file of the same name, atomically
        placed.add(target)
    for f in earlier:
        if f not in placed:
            f.unlink(missing_ok=True)


def ticks_per_plan(cfg: ClosedLoopConfig) -> int:
    return max(1, int(round(cfg.control_hz / cfg.plan_hz)))


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(text)
    tmp.replace(path)


def write_overview_png(path: Path, specs: list[SceneSpec], rows: list[dict],
                       max_scenes: int = 36) -> Path:
    """The run at a glance: a top-down map per scene (up to `max_scenes`, spread over the
    task groups) with every condition's trajectory."""
    import cv2

    from ventura_viz.evaluation.overview_map import scene_map, tile
    from ventura_viz.sim.tasks import build_task

    by_scene: dict = defaultdict(list)
    for r in rows:
        by_scene[(r["group"], r["seed"])].append(r)
    groups: dict = defaultdict(list)
    for spec in specs:
        groups[spec.group].append(spec)
    per_group = max(1, max_scenes // max(len(groups), 1))
    maps = []
    for specs_of_group in groups.values():
        for spec in specs_of_group[:per_group]:
            scene, route = build_task(spec.task_type, np.random.default_rng(spec.seed))
            maps.append(scene_map(scene, route, by_scene.get((spec.group, spec.seed), [])))
    columns = per_group if per_group <= 8 else 6
    img = tile(maps, columns=columns, conditions=list(dict.fromkeys(r["condition"] for r in rows)))
    tmp = path.with_name(f".{path.name}.partial.png")
    cv2.imwrite(str(tmp), img[:, :, ::-1])
    tmp.replace(path)
    return path


def write_overview(path: Path, specs: list[SceneSpec], rows: list[dict],
                   cfg: ClosedLoopConfig) -> Path:
    """One Rerun recording for the run: per scene, a top-down map with the objects, the
    terrain patches, the oracle route and every condition's trajectory, coloured by outcome,
    and the outcomes as text."""
    import rerun as rr

    from ventura_viz.rerun_log import RerunFile
    from ventura_viz.sim.tasks import build_task
    from ventura_viz.vocab import CONDITION_COLOURS

    by_scene: dict = defaultdict(list)
    for r in rows:
        by_scene[(r["group"], r["seed"])].append(r)
    with RerunFile(path, application_id="ventura_viz_closed_loop") as f:
        s = f.stream
        for k, spec in enumerate(specs):
            items = by_scene.get((spec.group, spec.seed))
            if not items:
                continue
            scene, route = build_task(spec.task_type, np.random.default_rng(spec.seed))
            s.set_time("scene", sequence=k)
            base = f"map/{spec.group}"
            s.log(f"{base}/terrain", rr.Boxes2D(
                mins=[(p.x0, p.y0) for p in scene.patches],
                sizes=[(p.x1 - p.x0, p.y1 - p.y0) for p in scene.patches],
                labels=[p.terrain for p in scene.patches]))
            s.log(f"{base}/objects", rr.Points2D(
                [(o.x, o.y) for o in scene.objects], radii=[o.radius for o in scene.objects],
                labels=[o.name for o in scene.objects]))
            s.log(f"{base}/route", rr.LineStrips2D([route], colors=[(250, 220, 60)],
                                                    radii=0.03, labels=["oracle route"]))
            for r in items:
                colour = CONDITION_COLOURS.get(r["condition"], (200, 200, 200))
                s.log(f"{base}/{r['condition']}", rr.LineStrips2D(
                    [r["trajectory"]], colors=[colour], radii=0.04 if r["success"] else 0.02,
                    labels=[f"{r['condition']}: {'ok' if r['success'] else r['end']}"]))
            s.log(f"{base}/outcome", rr.TextDocument(
                f"**{items[0]['instruction']}** (seed {spec.seed}, "
                f"{'unseen' if items[0]['unseen'] else 'seen'})\n\n" + "\n".join(
                    f"- {r['condition']}: {'success' if r['success'] else 'failed'} ({r['end']}, "
                    f"{r['time_s']} s)" for r in items), media_type="text/markdown"))
    return path
