"""The words every part of ventura-viz shares, defined once.

Nothing here imports the rest of the package: the labeller, the store, the exports, the models
and the app all speak this vocabulary, so none of them has to import another for its constants.
"""

from __future__ import annotations

from dataclasses import dataclass

# -- tasks ------------------------------------------------------------------------------------
TASK_TYPES = ("task_agnostic", "object_goal", "obstacle_avoidance", "terrain_preference",
              "spatial")
"""The instruction families of the paper (and of the sample world)."""

# -- labels -----------------------------------------------------------------------------------
PROVENANCES = ("auto", "edited", "propagated", "predicted", "ground_truth")
"""Where a path mask came from: the auto-labeller, a person, carried from a person's edit to
the next frames, the planner, or a log's own ground truth."""

LABEL_PRIORITY = ("edited", "propagated", "auto")
"""Which mask is a frame's label when several exist: a person's edit beats a mask carried from
an edit, which beats the auto label."""

STAGED_PROVENANCES = ("auto", "ground_truth")
"""What a run of the auto-labeller replaces when it finishes."""

CAPTION_KINDS = ("seed", "augmented", "human")
REVIEW_STATUSES = ("unreviewed", "accepted", "rejected")
TRACKERS = ("ground", "lk", "cotracker3", "geometric")
"""Breadcrumb trackers: the ground plane's homography refined by local Lucas-Kanade (offline
default), OpenCV Lucas-Kanade alone, CoTracker3, the camera-model baseline."""

# -- logs ---------------------------------------------------------------------------------------
GROUND_TRUTH_MASK_TOPIC = "/ground_truth/path_mask"
"""An image channel of true path masks (the sample world writes it; a log may carry one)."""
GROUND_TRUTH_TASK_TOPIC = "/ground_truth/task"
"""A string channel with the task as JSON: task_type, caption, target, unseen."""
SCENE_METADATA = "scene"
"""The MCAP metadata record describing a recorded scene; its `robot` entry (JSON) gives the
camera mount: camera_height_m, camera_pitch_deg, camera_forward_m."""
# what a closed-loop rollout recording adds to a log (`ventura-viz eval closed-loop`)
PLAN_MASK_TOPIC = "/planner/path_mask"
PLAN_TOPIC = "/planner/plan"
"""Each plan as JSON: instruction, waypoints (N x 3, robot frame, m), condition, ms."""
INSTRUCTION_TOPIC = "/instruction"
ROLLOUT_OUTCOME_TOPIC = "/rollout/outcome"


# -- colours ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class MaskClass:
    id: int                      # class id in Rerun segmentation images
    label: str
    colour: tuple[int, int, int]


MASK_CLASSES = {
    "auto": MaskClass(1, "auto mask", (160, 70, 255)),
    "edited": MaskClass(2, "edited mask", (40, 220, 90)),
    "ground_truth": MaskClass(3, "ground-truth mask", (255, 225, 0)),
    "predicted": MaskClass(4, "planner mask", (0, 210, 255)),
    "propagated": MaskClass(5, "propagated mask", (255, 110, 190)),
}
"""One colour per mask kind, the same in the app and in Rerun, each told apart from the others
and from the waypoints' (the app's legend lists them)."""

LABELLED_WAYPOINTS_COLOUR = (255, 60, 60)
GROUNDED_WAYPOINTS_COLOUR = (255, 255, 255)
PLANNER_HEAT_COLOUR = (0, 210, 255)   # the likelihood fades from clear to the planner's cyan
# closed-loop conditions on the overview map: the system in the planner's cyan
CONDITION_COLOURS = {"system": PLANNER_HEAT_COLOUR, "empty_prompt": (170, 120, 255),
                     "gt_mask": (90, 220, 110), "oracle": (250, 220, 60),
                     "straight": (240, 90, 60)}


# -- waypoints --------------------------------------------------------------------------------
@dataclass(frozen=True)
class WaypointSpec:
    """How many waypoints a frame's label has and how far apart along the path they are (the
    paper: 8 at 0.4 m). Recorded in every export's `dataset.json` and every grounding model."""

    count: int = 8
    spacing_m: float = 0.4

    def __post_init__(self) -> None:
        if self.count < 1 or not self.spacing_m > 0:
            raise ValueError(f"waypoints need count >= 1 and spacing > 0, not {self}")

    @property
    def values(self) -> int:
        """Floats per frame (count x 3: x, y, z in the robot frame)."""
        return 3 * self.count

    def to_dict(self) -> dict:
        return {"count": self.count, "spacing_m": self.spacing_m}

    @staticmethod
    def from_dict(d: dict | None) -> "WaypointSpec":
        """The spec recorded in a file; None (files from before it was recorded) is the
        default, which is what they were made with."""
        if not d:
            return WaypointSpec()
        return WaypointSpec(count=int(d["count"]), spacing_m=float(d["spacing_m"]))
