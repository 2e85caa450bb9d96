"""Scene layout, task cost maps, and the A* planner that produces each episode's route.

Frames: world x forward from the start pose, y left, z up; metres. The robot starts at the
origin facing +x. The cost grid has `RES` metres per cell.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from ventura_viz.sim.objects import KINDS, SceneObject
from ventura_viz.sim.textures import TERRAINS

RES = 0.1
X_RANGE = (-2.0, 20.0)
Y_RANGE = (-8.0, 8.0)
ROBOT_WIDTH = 0.5
FLAT_KINDS = {"safety vest", "garden hose"}  # a robot may drive over these unless told not to


@dataclass
class Patch:
    """An axis-aligned terrain rectangle [x0, x1] x [y0, y1]; later patches lie on top."""

    terrain: str
    x0: float
    x1: float
    y0: float
    y1: float

    def to_dict(self) -> dict:
        return {"terrain": self.terrain, "x0": self.x0, "x1": self.x1, "y0": self.y0,
                "y1": self.y1, "unseen": TERRAINS[self.terrain]["unseen"]}


@dataclass
class Scene:
    patches: list[Patch]
    objects: list[SceneObject]
    light_dir: tuple[float, float, float]
    light_intensity: float
    base_terrain: str = "grass"
    task: dict = field(default_factory=dict)

    def grid_shape(self) -> tuple[int, int]:
        return (int(round((X_RANGE[1] - X_RANGE[0]) / RES)),
                int(round((Y_RANGE[1] - Y_RANGE[0]) / RES)))

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        nx, ny = self.grid_shape()
        xs = X_RANGE[0] + (np.arange(nx) + 0.5) * RES
        ys = Y_RANGE[0] + (np.arange(ny) + 0.5) * RES
        return np.meshgrid(xs, ys, indexing="ij")

    def terrain_grid(self) -> np.ndarray:
        """(nx, ny) array of terrain names' indices into `terrain_names()`."""
        names = self.terrain_names()
        X, Y = self.cell_centres()
        grid = np.full(X.shape, names.index(self.base_terrain), np.int16)
        for p in self.patches:
            inside = (X >= p.x0) & (X <= p.x1) & (Y >= p.y0) & (Y <= p.y1)
            grid[inside] = names.index(p.terrain)
        return grid

    @staticmethod
    def terrain_names() -> list[str]:
        return list(TERRAINS)

    def terrain_at(self, x: float, y: float) -> str:
        t = self.base_terrain
        for p in self.patches:
            if p.x0 <= x <= p.x1 and p.y0 <= y <= p.y1:
                t = p.terrain
        return t


def world_to_cell(x: float, y: float) -> tuple[int, int]:
    return int((x - X_RANGE[0]) / RES), int((y - Y_RANGE[0]) / RES)


def astar(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """8-connected A* over a per-cell cost grid (inf = blocked). Returns cells start..goal."""
    nx, ny = cost.shape
    if not np.isfinite(cost[goal]) or not np.isfinite(cost[start]):
        raise ValueError("start or goal is blocked")
    steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0), (-1, -1, 1.4142),
             (-1, 1, 1.4142), (1, -1, 1.4142), (1, 1, 1.4142)]
    best = np.full(cost.shape, np.inf)
    parent = -np.ones(cost.shape + (2,), np.int32)
    best[start] = 0.0
    min_cost = float(np.nanmin(cost[np.isfinite(cost)]))
    gx, gy = goal

    def h(x: int, y: int) -> float:
        return min_cost * float(np.hypot(x - gx, y - gy))

    heap = [(h(*start), 0.0, start)]
    while heap:
        _, g, (x, y) = heapq.heappop(heap)
        if (x, y) == goal:
            break
        if g > best[x, y]:
            continue
        for dx, dy, length in steps:
            u, v = x + dx, y + dy
            if 0 <= u < nx and 0 <= v < ny:
                c = cost[u, v]
                if not np.isfinite(c):
                    continue
                ng = g + length * 0.5 * (c + cost[x, y])
                if ng < best[u, v]:
                    best[u, v] = ng
                    parent[u, v] = (x, y)
                    heapq.heappush(heap, (ng + h(u, v), ng, (u, v)))
    if not np.isfinite(best[goal]):
        raise ValueError("goal unreachable")
    path = [goal]
    while path[-1] != start:
        path.append(tuple(int(c) for c in parent[path[-1]]))
    return path[::-1]


def smooth_path(points: np.ndarray, spacing: float = 0.05, iterations: int = 40) -> np.ndarray:
    """Relax a grid path into a smooth curve (endpoints fixed), resampled at `spacing` m."""
    p = points.astype(np.float64).copy()
    for _ in range(iterations):
        p[1:-1] = 0.5 * p[1:-1] + 0.25 * (p[:-2] + p[2:])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    p, s = p[keep], s[keep]
    samples = np.arange(0.0, s[-1], spacing)
    samples = np.append(samples, s[-1])
    return np.stack([np.interp(samples, s, p[:, 0]), np.interp(samples, s, p[:, 1])], axis=1)


def cost_map(scene: Scene, *, obstacle_inflation: float = ROBOT_WIDTH / 2 + 0.15,
             extra: np.ndarray | None = None) -> np.ndarray:
    """Base traversal cost: 1 on open ground, blocked inside inflated obstacles, a soft
    penalty near them, plus task-specific `extra` costs."""
    X, Y = scene.cell_centres()
    cost = np.ones(X.shape)
    for obj in scene.objects:
        d = np.hypot(X - obj.x, Y - obj.y) - obj.radius
        if obj.kind in FLAT_KINDS:
            continue
        cost[d < obstacle_inflation] = np.inf
        near = (d >= obstacle_inflation) & (d < obstacle_inflation + 0.6)
        cost[near] += 2.0 * (1 - (d[near] - obstacle_inflation) / 0.6)
    if extra is not None:
        cost = cost + extra
    # Keep away from the world's edges.
    cost[:2, :] = cost[-2:, :] = np.inf
    cost[:, :2] = cost[:, -2:] = np.inf
    return cost


def plan_route(scene: Scene, goal_xy: tuple[float, float], extra: np.ndarray | None = None
               ) -> np.ndarray:
    """Smoothed (M, 2) route from the origin to `goal_xy` under the scene's task costs."""
    cost = cost_map(scene, extra=extra)
    start, goal = world_to_cell(0.0, 0.0), world_to_cell(*goal_xy)
    cells = astar(cost, start, goal)
    pts = np.array([[X_RANGE[0] + (cx + 0.5) * RES, Y_RANGE[0] + (cy + 0.5) * RES]
                    for cx, cy in cells])
    pts[0] = (0.0, 0.0)
    pts[-1] = goal_xy
    return smooth_path(pts)


def free_spot(rng: np.random.Generator, scene: Scene, radius: float, x_range, y_range,
              keep_clear: list[tuple[float, float, float]] = ()) -> tuple[float, float] | None:
    """A random (x, y) whose disc of `radius` overlaps no object and no keep-clear disc."""
    for _ in range(200):
        x, y = rng.uniform(*x_range), rng.uniform(*y_range)
        ok = all(np.hypot(x - o.x, y - o.y) > radius + o.radius + 0.6 for o in scene.objects)
        ok = ok and all(np.hypot(x - cx, y - cy) > radius + cr for cx, cy, cr in keep_clear)
        if ok:
            return float(x), float(y)
    return None


def random_object(rng: np.random.Generator, kinds: list[str] | None = None,
                  exclude_kinds: set[str] = frozenset()) -> tuple[str, str]:
    kinds = kinds or [k for k in KINDS if k not in exclude_kinds]
    kind = str(rng.choice(kinds))
    colour = str(rng.choice(KINDS[kind]["colours"]))
    return kind, colour
