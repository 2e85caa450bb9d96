"""The models shipped with ventura-viz, and the planning system (planner + grounding) the app
and `eval` use."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ventura_viz.errors import VenturaError

MODELS = Path(__file__).resolve().parent.parent / "models"
BUNDLED_PLANNER = MODELS / "tiny_planner"
BUNDLED_GROUNDING = MODELS / "tiny_grounding"


@dataclass
class PlanningSystem:
    planner: object
    grounding: object | None

    def plan(self, image: np.ndarray, instruction: str, *, num_steps: int = 4,
             guidance: float = 1.0, ensemble: int = 1, seed: int = 0, callback=None):
        """Plan, then ground: PlanOutput with `waypoints` (8, 3) metres when grounding exists."""
        out = self.planner(image, instruction, num_steps=num_steps, guidance=guidance,
                           ensemble=ensemble, generator=torch.Generator().manual_seed(seed),
                           callback=callback)
        if self.grounding is not None:
            import time

            t0 = time.perf_counter()
            out.waypoints = self.grounding.predict(image, out.likelihood)
            out.timings_ms["grounding"] = (time.perf_counter() - t0) * 1000
        return out


def load_bundled(planner_dir: str | Path | None = None,
                 grounding_dir: str | Path | None = None) -> PlanningSystem:
    from ventura_viz.grounding.model import GroundingPolicy
    from ventura_viz.planner.pipeline import PathPlanPipeline

    pdir = Path(planner_dir) if planner_dir else BUNDLED_PLANNER
    gdir = Path(grounding_dir) if grounding_dir else BUNDLED_GROUNDING
    if not (pdir / "planner_config.json").exists():
        raise VenturaError("no planner model found; train one with `ventura-viz train planner "
                           "--data EXPORT --out DIR` and pass --planner DIR", pdir)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    planner = PathPlanPipeline.from_pretrained(pdir)
    grounding = GroundingPolicy.from_pretrained(gdir) if (gdir / "grounding_config.json"
                                                          ).exists() else None
    return PlanningSystem(planner, grounding)
