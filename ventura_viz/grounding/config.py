"""Grounding training settings, importable without torch (the command line builds its flags
from these defaults)."""

from __future__ import annotations

from dataclasses import dataclass

@dataclass
class GroundingTrainConfig:
    """Grounding training settings.

    Attributes:
        plans: `predicted` (the frozen planner's plans) or `labels` (the exported masks).
        planner_guidance: guidance of the training plans; None is the planner's recorded
            default, which is what the app and `eval` serve.
        planner_steps: denoising steps of the training plans (the app's default: 4).
    """

    preset: str = "tiny"
    pretrained_resnet: str | None = None
    plans: str = "predicted"       # predicted | labels
    planner_guidance: float | None = None
    planner_steps: int = 4
    steps: int = 2000
    batch_size: int = 32
    lr: float = 1e-3
    max_samples: int = 1500
    seed: int = 0
    plan_channels: int = 32
    """The plan encoder's channels (see GroundingConfig.plan_channels); 0 for the old design."""
    include_incomplete: bool = False
    """Also learn from frames near a recording's end, whose remaining path is shorter than the
    waypoints span (the last point repeated: the robot stops there). Right where recordings
    end at the goal, as the sample world's task episodes do; wrong where a log just stops."""
    augment: bool = True
    """Mirror samples left-right (image, plan and waypoints' y together) and, when learning
    from labels, blur, erode, dilate and dim the plans, so sharp label masks teach a policy
    that also follows the planner's softer likelihood maps."""
