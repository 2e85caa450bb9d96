"""A robot's geometry, per recording, and where each number came from.

The auto-labeller needs the camera's mount (height, pitch, roll, lateral offset) to size the
crumb box, to know where the horizon is and to carry crumbs over the ground; and the robot's
width and the distance from the camera to the front of its footprint to know which ground it
covers. Each number has a provenance, resolved best first:

1. explicit overrides (`--camera-height`, `--robot-width`, ... on the command line) and edits
   made in the app's recording view;
2. the log's `/tf_static` (base_footprint / base_link -> the camera's frame);
3. a robot profile file (`--robot PROFILE.json|yaml`, or a shipped profile by name);
4. the log's own scene metadata (sample-world episodes carry their mount);
5. self-calibration from odometry and the ground's image motion (`geometry.selfcal`);
6. assumptions, said as such (a robot as wide as its camera is high, a level camera).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ventura_viz.errors import VenturaError
from ventura_viz.geometry import CameraMount
from ventura_viz.io.recording import Recording
from ventura_viz.vocab import SCENE_METADATA

PROFILE_DIR = Path(__file__).with_name("profiles")

MOUNT_FIELDS = ("height_m", "pitch_deg", "roll_deg", "forward_m", "lateral_m", "yaw_deg")
FIELDS = MOUNT_FIELDS + ("width_m", "front_m")
"""Every number of a RobotGeometry; provenance is kept per field."""

PROFILE_KEYS = {"camera_height_m": "height_m", "camera_pitch_deg": "pitch_deg",
                "camera_roll_deg": "roll_deg", "camera_forward_m": "forward_m",
                "camera_lateral_m": "lateral_m", "camera_yaw_deg": "yaw_deg",
                "robot_width_m": "width_m", "camera_to_front_m": "front_m"}
"""Profile file keys (and sample-world metadata keys) -> geometry fields."""

WIDTH_PER_CAMERA_HEIGHT = 1.0
"""Without any source for the robot's width: as wide as its camera is high. Small indoor
robots, delivery robots, RC cars and passenger cars all sit within about 0.7-1.3 of this; say
the real width (a flag or a profile) whenever it is known."""


LIMITS = {"height_m": (0.01, 50.0, "camera height (m above the ground)"),
          "pitch_deg": (-89.0, 89.0, "camera pitch (degrees down)"),
          "roll_deg": (-89.0, 89.0, "camera roll (degrees)"),
          "yaw_deg": (-180.0, 180.0, "camera yaw (degrees)"),
          "forward_m": (-50.0, 50.0, "camera forward offset (m)"),
          "lateral_m": (-50.0, 50.0, "camera lateral offset (m)"),
          "width_m": (0.01, 50.0, "robot width (m)"),
          "front_m": (0.0, 50.0, "camera to front (m)")}
"""Plausible ranges: anything outside is a typo (degrees for radians, mm for m)."""


class GeometryError(VenturaError):
    """A robot profile or geometry value is unusable."""


@dataclass
class RobotGeometry:
    """Camera mount plus footprint, with a provenance per field and, for estimated fields,
    a standard deviation."""

    mount: CameraMount = field(default_factory=CameraMount)
    width_m: float = 0.5
    front_m: float = 0.0
    source: dict[str, str] = field(default_factory=dict)
    uncertainty: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: The last self-calibration ({values, std, source, notes}), kept whichever source won, so
    #: a later run reuses it instead of redoing it (and a flag given once does not erase it).
    calibration: dict = field(default_factory=dict)

    def value(self, name: str) -> float:
        return float(getattr(self.mount, name) if name in MOUNT_FIELDS else getattr(self, name))

    def with_values(self, values: dict[str, float], source: str) -> "RobotGeometry":
        """A copy with `values` (geometry field names) set and attributed to `source`."""
        mount = {k: float(v) for k, v in values.items() if k in MOUNT_FIELDS}
        rest = {k: float(v) for k, v in values.items() if k in ("width_m", "front_m")}
        unknown = set(values) - set(FIELDS)
        if unknown:
            raise GeometryError(f"unknown geometry field(s): {', '.join(sorted(unknown))}; "
                                f"known: {', '.join(FIELDS)}")
        for k, v in {**mount, **rest}.items():
            if not np.isfinite(v):
                raise GeometryError(f"{k} must be a finite number, got {v}")
        for k, v in {**mount, **rest}.items():
            lo, hi, what = LIMITS[k]
            if not lo <= v <= hi:
                raise GeometryError(f"{what} must be within {lo:g} .. {hi:g}, got {v:g}")
        out = replace(self, mount=replace(self.mount, **mount), **rest,
                      source={**self.source, **{k: source for k in values}},
                      uncertainty={k: v for k, v in self.uncertainty.items() if k not in values})
        return out

    def to_dict(self) -> dict:
        out = {**{k: self.value(k) for k in FIELDS}, "source": dict(self.source),
               "uncertainty": dict(self.uncertainty), "notes": list(self.notes)}
        if self.calibration:
            out["calibration"] = self.calibration
        return out

    @staticmethod
    def from_dict(d: dict) -> "RobotGeometry":
        g = RobotGeometry()
        values = {k: float(d[k]) for k in FIELDS if k in d}
        g = g.with_values(values, "stored")
        g.source = {**g.source, **d.get("source", {})}
        g.uncertainty = {k: float(v) for k, v in d.get("uncertainty", {}).items()}
        g.notes = list(d.get("notes", []))
        g.calibration = dict(d.get("calibration", {}))
        return g

    def describe(self) -> list[str]:
        """Lines for `info` and the app: each number with its source (and +- where estimated)."""
        units = {"height_m": ("camera height", "m"), "pitch_deg": ("camera pitch (down)", "deg"),
                 "roll_deg": ("camera roll", "deg"), "forward_m": ("camera forward", "m"),
                 "lateral_m": ("camera left of centre", "m"), "yaw_deg": ("camera yaw", "deg"),
                 "width_m": ("robot width", "m"), "front_m": ("camera to front", "m")}
        out = []
        for k in FIELDS:
            label, unit = units[k]
            pm = f" +- {self.uncertainty[k]:.2f}" if k in self.uncertainty else ""
            out.append(f"{label:<22}{self.value(k):7.2f}{pm} {unit:<4} "
                       f"({self.source.get(k, 'assumed')})")
        return out


def stored_mount(stored: dict | None) -> CameraMount | None:
    """The camera mount of a stored geometry (`RobotGeometry.to_dict()`, as the workspace,
    track sets and exports keep it), or None when it holds no resolved values."""
    if not stored or "height_m" not in stored:
        return None
    return CameraMount(**{k: float(stored[k]) for k in MOUNT_FIELDS if k in stored})


# -- sources ----------------------------------------------------------------------------------
def shipped_profiles() -> dict[str, Path]:
    return {p.stem: p for p in sorted(PROFILE_DIR.glob("*.json"))}


def load_profile(spec: str | Path) -> tuple[str, dict[str, float]]:
    """A robot profile (a JSON or YAML file, or the name of a shipped profile) as geometry
    field values. Returns (name, values)."""
    path = Path(spec)
    shipped = shipped_profiles()
    if not path.exists() and str(spec) in shipped:
        path = shipped[str(spec)]
    if not path.exists():
        looks_like_file = path.suffix.lower() in (".json", ".yaml", ".yml") or "/" in str(spec)
        raise GeometryError(("no such file" if looks_like_file else "no such robot profile")
                            + f"; give a .json/.yaml file or one of: {', '.join(shipped)}", spec)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise GeometryError(f"cannot read it ({exc})", path) from exc
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError as exc:
                raise GeometryError("YAML profiles need PyYAML (pip install pyyaml); or write "
                                    "the profile as JSON", path) from exc
            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except GeometryError:
        raise
    except Exception as exc:  # yaml / json syntax errors
        mark = getattr(exc, "problem_mark", None)
        where = (f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else
                 f" at line {exc.lineno}, column {exc.colno}" if hasattr(exc, "lineno") else "")
        raise GeometryError(f"not a valid profile{where} ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0]})", path) from exc
    if not isinstance(data, dict):
        raise GeometryError("a robot profile must be a mapping of keys to numbers", path)
    unknown = set(data) - set(PROFILE_KEYS) - {"name", "description", "source"}
    if unknown:
        raise GeometryError(f"unknown key(s) {', '.join(sorted(unknown))}; known: "
                            f"{', '.join(PROFILE_KEYS)}", path)
    values = {}
    for key, name in PROFILE_KEYS.items():
        if key in data:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise GeometryError(f"{key} must be a number, got {v!r}", path)
            try:
                RobotGeometry().with_values({name: float(v)}, "check")
            except GeometryError as exc:
                raise GeometryError(f"{key}: {exc}", path) from exc
            values[name] = float(v)
    return str(data.get("name") or path.name), values


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    n = np.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


BASE_FRAMES = ("base_footprint", "base_link", "base")
# Optical frame (z forward, x right, y down) from a body-convention camera frame (x forward,
# y left, z up): the rotation taking optical axes into body axes.
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def from_static_transforms(transforms: list, camera_frame: str | None
                           ) -> tuple[dict[str, float], str] | None:
    """Mount values from a log's static transforms (parent, child, xyz, quaternion), or None
    when no chain joins a base frame to a camera frame. Returns (values, provenance)."""
    if not transforms:
        return None
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for parent, child, xyz, q in transforms:
        T = np.eye(4)
        T[:3, :3] = _quat_matrix(q)
        T[:3, 3] = xyz
        edges.setdefault(parent, []).append((child, T))
        edges.setdefault(child, []).append((parent, np.linalg.inv(T)))
    frames = set(edges)
    if camera_frame and camera_frame in frames:
        cam = camera_frame
    else:
        cams = sorted((f for f in frames if "cam" in f.lower()),
                      key=lambda f: ("optical" not in f.lower(), len(f)))
        if not cams:
            return None
        cam = cams[0]
    base = next((b for b in BASE_FRAMES if b in frames), None)
    if base is None:
        return None
    # Breadth-first from the base: base_from_frame for every reachable frame.
    seen = {base: np.eye(4)}
    queue = [base]
    while queue:
        f = queue.pop(0)
        for g, T in edges.get(f, []):
            if g not in seen:
                seen[g] = seen[f] @ T
                queue.append(g)
    if cam not in seen:
        return None
    T = seen[cam].copy()
    R = T[:3, :3]
    # A camera frame in ROS optical convention looks along its z axis; a body-convention one
    # (x forward) along x. Decide by which one points forward-ish in the robot frame.
    if R[0, 0] > R[0, 2]:
        T[:3, :3] = R @ BODY_FROM_OPTICAL
        kind = "body-convention frame, turned to optical"
    else:
        kind = "optical frame"
    m = CameraMount.from_robot_from_camera(T)
    values = {k: getattr(m, k) for k in MOUNT_FIELDS}
    note = f"/tf_static {base} -> {cam} ({kind})"
    if base == "base_link":
        note += "; no base_footprint, base_link taken to be on the ground"
    return values, note


def from_scene_metadata(rec: Recording) -> dict[str, float] | None:
    """The sample world's own record of its robot (MCAP metadata `scene.robot`)."""
    robot = rec.metadata.get("mcap_metadata", {}).get(SCENE_METADATA, {}).get("robot")
    if not robot:
        return None
    try:
        r = json.loads(robot)
    except ValueError:
        return None
    keys = {**PROFILE_KEYS, "width_m": "width_m"}  # the sample world writes width_m
    return {name: float(r[key]) for key, name in keys.items() if key in r}


def resolve_geometry(rec: Recording, *, overrides: dict[str, float] | None = None,
                     profile: str | Path | None = None, stored: dict | None = None,
                     calibrate: bool = True, progress=None) -> RobotGeometry:
    """The robot geometry for `rec`: every field from the best source that has it.

    `stored` is what the workspace remembers for the recording (an earlier resolution, with
    any edits made in the app): its edited fields count as overrides, its self-calibration is
    reused rather than recomputed. Self-calibration runs only when `calibrate` and neither
    tf_static, a profile nor the log's metadata gives the camera's height and pitch.
    """
    g = RobotGeometry(mount=CameraMount(height_m=1.0, pitch_deg=0.0), width_m=1.0)
    g.source = {k: "assumed" for k in FIELDS}
    g.source["pitch_deg"] = "assumed (level camera)"
    notes: list[str] = []
    known: set[str] = set()

    def take(values: dict[str, float] | None, source: str, *, only_new: bool = True) -> None:
        nonlocal g
        if not values:
            return
        values = {k: v for k, v in values.items() if not (only_new and k in known)}
        if values:
            g = g.with_values(values, source)
            known.update(values)

    stored_geo = RobotGeometry.from_dict(stored) if stored else None
    # Best first; a field once known is not overwritten by a worse source.
    take(overrides, "flag")
    if stored_geo is not None:
        take({k: stored_geo.value(k) for k in FIELDS if stored_geo.source.get(k, "").startswith(
            "edited")}, "edited in the app")
    tf = from_static_transforms(rec.metadata.get("static_transforms") or [],
                                rec.metadata.get("camera_frame_id"))
    if tf is not None:
        take(tf[0], tf[1])
        if rec.metadata.get("camera_frame_id") and \
                rec.metadata["camera_frame_id"] not in tf[1]:
            notes.append(f"the camera info's frame {rec.metadata['camera_frame_id']!r} is not "
                         "in /tf_static; another camera frame there was used")
    if profile is not None:
        name, values = load_profile(profile)
        take(values, f"profile {name}")
    take(from_scene_metadata(rec), "log metadata (scene.robot)")
    calibration = dict(stored_geo.calibration) if stored_geo is not None else {}
    if stored_geo is not None and not calibration:   # stored before calibrations were kept
        old = {k: stored_geo.value(k) for k in ("height_m", "pitch_deg", "roll_deg", "yaw_deg")
               if stored_geo.source.get(k, "").startswith("self-calibration")}
        if old:
            calibration = {"values": old, "std": {k: v for k, v in stored_geo.uncertainty.items()
                                                  if k in old},
                           "source": stored_geo.source.get("pitch_deg", "self-calibration"),
                           "notes": []}
    if not {"height_m", "pitch_deg"} <= known and calibrate:
        if not calibration:
            from ventura_viz.geometry.selfcal import self_calibrate

            cal = self_calibrate(rec, prior=g.mount, progress=progress)
            calibration = {"values": cal.values, "std": cal.std, "source": cal.source,
                           "notes": cal.notes}
        vals = {k: v for k, v in calibration.get("values", {}).items() if k not in known}
        take(vals, calibration.get("source", "self-calibration"))
        g.uncertainty.update({k: v for k, v in calibration.get("std", {}).items() if k in vals})
        notes += calibration.get("notes", [])
    if "width_m" not in known:
        g = g.with_values({"width_m": WIDTH_PER_CAMERA_HEIGHT * g.mount.height_m},
                          "assumed (as wide as the camera is high)")
    g.notes = notes
    g.calibration = calibration
    return g
