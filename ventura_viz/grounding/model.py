"""`GroundingPolicy`: a ResNet (transformers, plain torch) encodes the image; its feature map is
stacked with the resized plan; a spatial softmax turns that into keypoints; an MLP predicts
the waypoints (count x 3, the training export's spec; the paper's 8) in the robot frame,
normalised by the waypoint spacing."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ventura_viz.errors import VenturaError, damaged_file_is_one_line
from ventura_viz.vocab import WaypointSpec

CONFIG_NAME = "grounding_config.json"
WEIGHTS_NAME = "grounding.pt"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

PRESETS = {
    # ResNet-34 (the paper's encoder), microsoft/resnet-34 layout
    "resnet34": {"depths": [3, 4, 6, 3], "hidden_sizes": [64, 128, 256, 512],
                 "layer_type": "basic", "embedding_size": 64},
    # a shallow ResNet for CPU-sized training
    "tiny": {"depths": [1, 1, 1, 1], "hidden_sizes": [16, 32, 64, 96], "layer_type": "basic",
             "embedding_size": 16},
}


@dataclass
class GroundingConfig:
    preset: str = "tiny"
    resnet: dict = field(default_factory=lambda: dict(PRESETS["tiny"]))
    feature_stage: int = 2          # hidden_states index: 2 = stride 8
    keypoints: int = 32
    mlp_hidden: int = 256
    num_waypoints: int = WaypointSpec().count     # set from the training export's spec
    spacing_m: float = WaypointSpec().spacing_m
    resolution: tuple[int, int] = (96, 128)
    pretrained_resnet: str | None = None
    trained_on_plans: dict = field(default_factory=dict)
    """The plans it learnt from (planner, guidance, steps): it is served plans made the same way."""
    straight_prior: bool = False
    """Predict the offset from straight ahead (waypoint k at k spacings, on the axis) rather
    than the waypoints themselves. Without it the first steps spend themselves on the large
    forward coordinates (up to 8 spacings) and the policy settled on the mean lateral offset
    in a test where only the plan said which way to go; with it, it read the plan."""
    plan_channels: int = 0
    """Channels of a small convolutional encoder of the plan alone, whose maps join the image
    features before the spatial softmax; 0 (models from before it) feeds the plan in as one
    resized channel only. With one channel among ~100 image features the policy learnt to
    drive from the image and follow the plan loosely (lateral errors of 0.5-1 m at 3 m with
    ground-truth masks in closed loop)."""

    @property
    def waypoint_spec(self) -> WaypointSpec:
        return WaypointSpec(self.num_waypoints, self.spacing_m)


class SpatialSoftmax(nn.Module):
    """Finn et al. 2016: 1x1 conv to K maps, softmax over H*W, expected (x, y) in [-1, 1]."""

    def __init__(self, in_channels: int, keypoints: int):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        maps = self.conv(x).flatten(2) / self.log_temperature.exp()
        p = maps.softmax(dim=-1).view(b, -1, h, w)
        ys = torch.linspace(-1, 1, h, device=x.device)
        xs = torch.linspace(-1, 1, w, device=x.device)
        ex = (p.sum(dim=2) * xs).sum(dim=-1)
        ey = (p.sum(dim=3) * ys).sum(dim=-1)
        return torch.stack([ex, ey], dim=-1).flatten(1)  # (B, 2K)


class GroundingPolicy(nn.Module):
    def __init__(self, config: GroundingConfig | None = None):
        super().__init__()
        from transformers import ResNetConfig, ResNetModel

        self.config = config or GroundingConfig()
        c = self.config
        if c.pretrained_resnet:
            try:
                self.resnet = ResNetModel.from_pretrained(c.pretrained_resnet)
            except OSError as exc:
                raise VenturaError(f"cannot load ResNet weights {c.pretrained_resnet!r} "
                                   f"({exc}); pass a local folder in the microsoft/resnet-34 "
                                   "layout or drop --resnet-pretrained") from exc
        else:
            self.resnet = ResNetModel(ResNetConfig(num_channels=3, **c.resnet))
        sizes = [self.resnet.config.embedding_size] + list(self.resnet.config.hidden_sizes)
        feat = sizes[c.feature_stage]
        self.plan_encoder = None
        if c.plan_channels:
            k = c.plan_channels
            self.plan_encoder = nn.Sequential(
                nn.Conv2d(1, k // 2, 5, stride=2, padding=2), nn.ReLU(),
                nn.Conv2d(k // 2, k, 3, stride=2, padding=1), nn.ReLU(),
                nn.Conv2d(k, k, 3, stride=2, padding=1), nn.ReLU())
        self.softmax = SpatialSoftmax(feat + 1 + c.plan_channels, c.keypoints)
        self.mlp = nn.Sequential(nn.Linear(2 * c.keypoints, c.mlp_hidden), nn.ReLU(),
                                 nn.Linear(c.mlp_hidden, c.mlp_hidden), nn.ReLU(),
                                 nn.Linear(c.mlp_hidden, c.num_waypoints * 3))
        straight = torch.zeros(1, c.num_waypoints, 3)
        straight[0, :, 0] = torch.arange(1, c.num_waypoints + 1, dtype=torch.float32)
        # not in the state dict: models saved before it load unchanged
        self.register_buffer("straight", straight, persistent=False)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, image: torch.Tensor, plan: torch.Tensor) -> torch.Tensor:
        """image (B, 3, H, W) in [0, 1], plan (B, 1, H, W) in [0, 1] -> waypoints
        (B, num_waypoints, 3) in units of the spacing (multiply by `spacing_m` for metres)."""
        x = (image - self.mean) / self.std
        hs = self.resnet(x, output_hidden_states=True).hidden_states[self.config.feature_stage]
        p = F.interpolate(plan, size=hs.shape[-2:], mode="area")
        parts = [hs, p]
        if self.plan_encoder is not None:
            parts.append(F.interpolate(self.plan_encoder(plan * 2 - 1), size=hs.shape[-2:],
                                       mode="bilinear", align_corners=False))
        kp = self.softmax(torch.cat(parts, dim=1))
        out = self.mlp(kp).view(-1, self.config.num_waypoints, 3)
        if self.config.straight_prior:
            out = out + self.straight
        return out

    @torch.no_grad()
    def predict(self, image_rgb: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """Waypoints (num_waypoints, 3) in metres for one RGB uint8 image and an (H, W) plan in
        [0, 1]."""
        import cv2

        h, w = self.config.resolution
        img = cv2.resize(image_rgb, (w, h), interpolation=cv2.INTER_AREA)
        pl = cv2.resize(plan.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        it = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255
        pt = torch.from_numpy(pl)[None, None]
        dev = next(self.parameters()).device
        out = self(it.to(dev), pt.to(dev))[0].cpu().numpy()
        return (out * self.config.spacing_m).astype(np.float32)

    def save_pretrained(self, folder: str | Path, *, half: bool = False) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        cfg = asdict(self.config)
        cfg["pretrained_resnet"] = None  # the weights below include the encoder
        (folder / CONFIG_NAME).write_text(json.dumps(cfg, indent=1))
        state = {k: (v.half() if half and v.is_floating_point() else v)
                 for k, v in self.state_dict().items()}
        tmp = folder / f".{WEIGHTS_NAME}.partial"   # whole or absent: its presence means done
        torch.save(state, tmp)
        tmp.replace(folder / WEIGHTS_NAME)
        (folder / "README.md").write_text(
            f"# ventura-viz grounding policy ({self.config.preset})\n\nResNet image features "
            "stacked with the plan, spatial softmax, MLP to "
            f"{self.config.num_waypoints} waypoints spaced {self.config.spacing_m} m (robot "
            "frame, x forward, y left). Load with `GroundingPolicy.from_pretrained(folder)`.\n")
        return folder

    @classmethod
    def from_pretrained(cls, folder: str | Path) -> "GroundingPolicy":
        folder = Path(folder)
        if not (folder / CONFIG_NAME).exists():
            raise VenturaError("not a grounding policy folder (no grounding_config.json); "
                               "train one with `ventura-viz train grounding`", folder)
        try:
            d = json.loads((folder / CONFIG_NAME).read_text())
        except ValueError as exc:
            raise VenturaError(f"{CONFIG_NAME} is not valid JSON ({exc})", folder) from exc
        try:
            d["resolution"] = tuple(d["resolution"])
            model = cls(GroundingConfig(**d))
        except (KeyError, TypeError, ValueError) as exc:
            raise VenturaError(f"{CONFIG_NAME} does not describe a grounding policy "
                               f"({type(exc).__name__}: {exc})", folder) from None
        weights = folder / WEIGHTS_NAME
        if not weights.is_file():
            raise VenturaError(f"has no weights ({WEIGHTS_NAME}); train one with `ventura-viz "
                               "train grounding`", folder)
        with damaged_file_is_one_line(weights, "cannot load the weights ({kind}); the file "
                                      "is damaged or not from this grounding policy (its "
                                      f"{CONFIG_NAME})"):
            state = torch.load(weights, map_location="cpu", weights_only=True)
            model.load_state_dict({k: v.float() if v.is_floating_point() else v
                                   for k, v in state.items()})
        return model.eval()
