"""The planning system: the planner (`pi_plan`) and the grounding policy (`pi_gnd`) together, as
the app, `eval` and the benchmarks run it; the models shipped with ventura-viz; packing trained
models into that bundle."""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ventura_viz.errors import VenturaError

MODELS = Path(__file__).resolve().parent / "models"
BUNDLED_PLANNER = MODELS / "tiny_planner"
BUNDLED_GROUNDING = MODELS / "tiny_grounding"


@dataclass
class PlanningSystem:
    planner: object
    grounding: object | None

    def plan(self, image: np.ndarray, instruction: str, *, num_steps: int = 4,
             guidance: float | None = None, ensemble: int = 1, seed: int = 0, callback=None):
        """Plan, then ground: a PlanOutput with `waypoints` (count, 3) metres when a grounding
        policy is loaded. `guidance` None is the planner's recorded default."""
        import torch

        out = self.planner(image, instruction, num_steps=num_steps, guidance=guidance,
                           ensemble=ensemble, generator=torch.Generator().manual_seed(seed),
                           callback=callback)
        if self.grounding is not None:
            t0 = time.perf_counter()
            out.waypoints = self.grounding.predict(image, out.likelihood)
            out.timings_ms["grounding"] = (time.perf_counter() - t0) * 1000
        return out


def model_label(folder: str | Path | None, bundled: Path) -> str:
    """How a run records the model it used: 'bundled' for the bundled folder however it was
    named (left out, or its path), else the folder's absolute path, so that two runs of one
    model compare as the same whichever way they named it."""
    if folder is None:
        return "bundled"
    try:
        resolved = Path(folder).resolve()
    except OSError:
        return str(folder)
    return "bundled" if resolved == bundled.resolve() else str(resolved)


def load_system(planner_dir: str | Path | None = None,
                grounding_dir: str | Path | None = None) -> PlanningSystem:
    """The planner and grounding policy in these folders (default: the bundled ones); without
    a grounding folder the system plans but does not ground."""
    try:
        import torch

        from ventura_viz.grounding.model import GroundingPolicy
        from ventura_viz.planner.pipeline import PathPlanPipeline
    except ImportError as exc:
        raise VenturaError(f"the planner needs the model extra ({exc.name} is missing): "
                           "pip install 'ventura-viz[model]' (after torch==2.13.0)") from exc

    pdir = Path(planner_dir) if planner_dir else BUNDLED_PLANNER
    gdir = Path(grounding_dir) if grounding_dir else BUNDLED_GROUNDING
    if not (pdir / "planner_config.json").exists():
        raise VenturaError("no planner model found; train one with `ventura-viz train planner "
                           "--data EXPORT --out DIR` and pass --planner DIR", pdir)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    planner = PathPlanPipeline.from_pretrained(pdir)
    # a folder the user named must hold a policy; the bundled one may be absent
    grounding = GroundingPolicy.from_pretrained(gdir) if grounding_dir or (
        gdir / "grounding_config.json").exists() else None
    return PlanningSystem(planner, grounding)


def pack_models(planner_dir: str | Path, grounding_dir: str | Path, *,
                guidance: float | None = None, dest: str | Path = MODELS) -> Path:
    """Copy a trained planner and grounding policy into `dest` (default: the bundle in the
    package) in half precision, as `tiny_planner/` and `tiny_grounding/`. `guidance` records
    the classifier-free guidance the planner was validated with (its `default_guidance`)."""
    import torch

    from ventura_viz.grounding.model import GroundingPolicy
    from ventura_viz.planner.pipeline import PathPlanPipeline

    planner_dir, grounding_dir, dest = Path(planner_dir), Path(grounding_dir), Path(dest)
    pipe = PathPlanPipeline.from_pretrained(planner_dir)
    if guidance is not None:
        pipe.default_guidance = float(guidance)
    pipe.unet.to(torch.float16)
    pipe.vae.to(torch.float16)
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent) as tmp:
        p = Path(tmp) / BUNDLED_PLANNER.name
        g = Path(tmp) / BUNDLED_GROUNDING.name
        pipe.save_pretrained(p)
        GroundingPolicy.from_pretrained(grounding_dir).save_pretrained(g, half=True)
        for src, folder in ((planner_dir, p), (grounding_dir, g)):
            if (src / "training_summary.json").exists():
                shutil.copy(src / "training_summary.json", folder / "training_summary.json")
        for src in (p, g):
            target = dest / src.name
            if target.exists():
                shutil.rmtree(target)
            shutil.move(str(src), target)
    return dest
