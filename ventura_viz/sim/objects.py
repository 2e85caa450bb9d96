"""Named, coloured objects of plausible size, built from MuJoCo primitives.

Each kind has several colours; some kinds and colours are held out as `unseen` so evaluations
can separate seen from unseen objects, as the paper does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

COLOURS: dict[str, tuple[float, float, float]] = {
    "orange": (0.95, 0.45, 0.08), "yellow": (0.95, 0.85, 0.1), "green": (0.15, 0.6, 0.2),
    "blue": (0.12, 0.3, 0.85), "red": (0.85, 0.1, 0.1), "grey": (0.5, 0.5, 0.52),
    "brown": (0.45, 0.3, 0.15), "white": (0.92, 0.92, 0.9), "black": (0.08, 0.08, 0.08),
    "purple": (0.5, 0.15, 0.65), "pink": (0.95, 0.5, 0.7),
}

# kind -> (colours, footprint radius m, height m, natural name)
KINDS: dict[str, dict] = {
    "traffic cone": {"colours": ["orange", "yellow", "green", "pink"], "radius": 0.18,
                     "height": 0.5},
    "trash can": {"colours": ["green", "grey", "blue", "black"], "radius": 0.3, "height": 0.9},
    "bench": {"colours": ["brown", "green", "grey"], "radius": 0.8, "height": 0.85},
    "cardboard box": {"colours": ["brown", "white"], "radius": 0.3, "height": 0.45},
    "ball": {"colours": ["red", "blue", "yellow", "purple"], "radius": 0.15, "height": 0.3},
    "safety vest": {"colours": ["orange", "yellow"], "radius": 0.35, "height": 0.03},
    "garden hose": {"colours": ["green", "yellow", "blue"], "radius": 0.5, "height": 0.03},
    "pole": {"colours": ["grey", "yellow", "red"], "radius": 0.06, "height": 1.6},
    "chair": {"colours": ["red", "white", "black", "blue"], "radius": 0.3, "height": 0.9},
    "person": {"colours": ["blue", "red", "green", "yellow"], "radius": 0.3, "height": 1.7},
}
UNSEEN_KINDS = {"chair", "garden hose"}
UNSEEN_COLOURS = {"purple", "pink"}


@dataclass
class SceneObject:
    """An object placed in the world. `x`, `y` in metres, `yaw` in radians."""

    kind: str
    colour: str
    x: float
    y: float
    yaw: float = 0.0

    @property
    def radius(self) -> float:
        return KINDS[self.kind]["radius"]

    @property
    def height(self) -> float:
        return KINDS[self.kind]["height"]

    @property
    def unseen(self) -> bool:
        return self.kind in UNSEEN_KINDS or self.colour in UNSEEN_COLOURS

    @property
    def name(self) -> str:
        if self.kind == "person":
            return f"person in {self.colour}"
        return f"{self.colour} {self.kind}"

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(radius=self.radius, height=self.height, unseen=self.unseen)
        return d


def _rgba(colour: str, shade: float = 1.0) -> str:
    r, g, b = (min(1.0, c * shade) for c in COLOURS[colour])
    return f"{r:.3f} {g:.3f} {b:.3f} 1"


def object_mjcf(obj: SceneObject, index: int) -> str:
    """MJCF body for one object, its local frame on the ground at (x, y)."""
    c = _rgba(obj.colour)
    dark = "0.15 0.15 0.15 1"
    g: list[str] = []
    k = obj.kind
    if k == "traffic cone":
        g.append(f'<geom type="mesh" mesh="cone" rgba="{c}"/>')
        g.append(f'<geom type="box" size="0.2 0.2 0.015" pos="0 0 0.015" rgba="{c}"/>')
        g.append('<geom type="cylinder" size="0.1 0.03" pos="0 0 0.28" rgba="0.95 0.95 0.95 1"/>')
    elif k == "trash can":
        g.append(f'<geom type="cylinder" size="0.28 0.42" pos="0 0 0.42" rgba="{c}"/>')
        g.append(f'<geom type="cylinder" size="0.3 0.03" pos="0 0 0.87" rgba="{_rgba(obj.colour, 0.7)}"/>')
    elif k == "bench":
        g.append(f'<geom type="box" size="0.75 0.22 0.03" pos="0 0 0.45" rgba="{c}"/>')
        g.append(f'<geom type="box" size="0.75 0.03 0.18" pos="0 0.22 0.68" rgba="{c}"/>')
        for sx in (-0.65, 0.65):
            for sy in (-0.18, 0.18):
                g.append(f'<geom type="box" size="0.03 0.03 0.22" pos="{sx} {sy} 0.22" '
                         f'rgba="{dark}"/>')
    elif k == "cardboard box":
        g.append(f'<geom type="box" size="0.25 0.2 0.22" pos="0 0 0.22" rgba="{c}"/>')
        g.append(f'<geom type="box" size="0.255 0.04 0.005" pos="0 0 0.445" '
                 f'rgba="{_rgba(obj.colour, 0.75)}"/>')
    elif k == "ball":
        g.append(f'<geom type="sphere" size="0.15" pos="0 0 0.15" rgba="{c}"/>')
    elif k == "safety vest":
        g.append(f'<geom type="box" size="0.3 0.25 0.01" pos="0 0 0.01" rgba="{c}"/>')
        for sy in (-0.12, 0.12):
            g.append(f'<geom type="box" size="0.3 0.025 0.012" pos="0 {sy} 0.012" '
                     'rgba="0.85 0.85 0.85 1"/>')
    elif k == "garden hose":
        pts = [(0.45 * np.cos(a), 0.3 * np.sin(2 * a)) for a in np.linspace(0, np.pi, 9)]
        for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
            g.append(f'<geom type="capsule" fromto="{x0:.3f} {y0:.3f} 0.02 {x1:.3f} {y1:.3f} '
                     f'0.02" size="0.02" rgba="{c}"/>')
    elif k == "pole":
        g.append(f'<geom type="cylinder" size="0.05 0.8" pos="0 0 0.8" rgba="{c}"/>')
        g.append('<geom type="cylinder" size="0.06 0.05" pos="0 0 1.2" rgba="0.95 0.95 0.95 1"/>')
    elif k == "chair":
        g.append(f'<geom type="box" size="0.22 0.22 0.025" pos="0 0 0.45" rgba="{c}"/>')
        g.append(f'<geom type="box" size="0.22 0.025 0.22" pos="0 0.2 0.7" rgba="{c}"/>')
        for sx in (-0.19, 0.19):
            for sy in (-0.19, 0.19):
                g.append(f'<geom type="cylinder" size="0.02 0.22" pos="{sx} {sy} 0.22" '
                         f'rgba="{dark}"/>')
    elif k == "person":
        g.append('<geom type="capsule" fromto="-0.08 0 0.05 -0.08 0 0.85" size="0.07" '
                 'rgba="0.2 0.2 0.3 1"/>')
        g.append('<geom type="capsule" fromto="0.08 0 0.05 0.08 0 0.85" size="0.07" '
                 'rgba="0.2 0.2 0.3 1"/>')
        g.append(f'<geom type="capsule" fromto="0 0 0.95 0 0 1.35" size="0.19" rgba="{c}"/>')
        g.append('<geom type="sphere" size="0.12" pos="0 0 1.62" rgba="0.85 0.68 0.55 1"/>')
    else:
        raise ValueError(f"unknown object kind {k!r}")
    quat = f"{np.cos(obj.yaw / 2):.5f} 0 0 {np.sin(obj.yaw / 2):.5f}"
    return (f'<body name="obj{index}" pos="{obj.x:.3f} {obj.y:.3f} 0" quat="{quat}">'
            + "".join(g) + "</body>")


def cone_mesh_vertices(radius: float = 0.16, height: float = 0.5, segments: int = 16) -> str:
    ring = [(radius * np.cos(a), radius * np.sin(a), 0.0)
            for a in np.linspace(0, 2 * np.pi, segments, endpoint=False)]
    verts = ring + [(0.0, 0.0, height)]
    return " ".join(f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in verts)
