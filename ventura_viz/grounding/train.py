"""Training the grounding policy with the planner frozen: inputs are the planner's predicted
plans (so it learns to cope with the planner's errors), made with the settings the system
serves (the planner's recorded default guidance, 4 steps) unless told otherwise, or the labels
with `plans="labels"`; MSE on waypoints normalised by the spacing. The waypoint count and
spacing are the export's."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ventura_viz.errors import VenturaError, check_own_folder
from ventura_viz.grounding.config import GroundingTrainConfig


def collect(ds, pipe, cfg: GroundingTrainConfig, progress: bool = True):
    """(images [0,1], plans [0,1], waypoints / spacing, valid) for up to max_samples samples."""
    from tqdm import tqdm

    from ventura_viz.grounding.model import GroundingConfig

    res = GroundingConfig().resolution
    rng = np.random.default_rng(cfg.seed)
    valid_idx = [i for i, r in enumerate(ds.rows) if r["waypoints_complete"] or (
        cfg.include_incomplete and np.isfinite(ds.waypoints(i)).all())]
    if not valid_idx:
        hint = "" if cfg.include_incomplete else (
            "; --include-incomplete also learns from frames near a recording's end")
        raise VenturaError(f"no {ds.split} sample in the export has "
                           f"{'waypoints' if cfg.include_incomplete else 'complete waypoints'} "
                           f"(no odometry?){hint}")
    idx = rng.permutation(valid_idx)[: cfg.max_samples]
    imgs, plans, wps = [], [], []
    for i in tqdm(idx, desc=f"plans ({cfg.plans})", disable=not progress):
        img = ds.load_image(int(i))
        if cfg.plans == "labels":
            plan = ds.load_mask(int(i))
        else:
            out = pipe(img, ds.rows[int(i)]["caption"], num_steps=cfg.planner_steps,
                       guidance=cfg.planner_guidance,
                       generator=torch.Generator().manual_seed(int(i)))
            plan = out.likelihood
        import cv2

        imgs.append(cv2.resize(img, (res[1], res[0]), interpolation=cv2.INTER_AREA))
        plans.append(cv2.resize(plan.astype(np.float32), (res[1], res[0]),
                                interpolation=cv2.INTER_AREA))
        wps.append(ds.waypoints(int(i)))
    imgs = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255
    plans = torch.from_numpy(np.stack(plans))[:, None]
    return imgs, plans, torch.from_numpy(np.stack(wps))


def augment(images: torch.Tensor, plans: torch.Tensor, targets: torch.Tensor,
            g: torch.Generator, *, soften: bool) -> tuple[torch.Tensor, ...]:
    """A batch mirrored left-right at random per sample (waypoints' y negated with it) and,
    with `soften`, its plans blurred / eroded / dilated / dimmed as one random choice per
    batch: what a planner's likelihood map does to a label mask."""
    flip = torch.rand(len(images), generator=g) < 0.5
    images = torch.where(flip[:, None, None, None], images.flip(-1), images)
    plans = torch.where(flip[:, None, None, None], plans.flip(-1), plans)
    targets = targets.clone()
    targets[flip, :, 1] = -targets[flip, :, 1]
    if soften:
        r = float(torch.rand(1, generator=g))
        k = int(torch.randint(1, 3, (1,), generator=g)) * 2 + 1   # 3 or 5
        if r < 0.25:
            plans = F.max_pool2d(plans, k, 1, k // 2)              # dilate
        elif r < 0.5:
            plans = -F.max_pool2d(-plans, k, 1, k // 2)            # erode
        elif r < 0.75:
            plans = F.avg_pool2d(plans, k + 2, 1, (k + 2) // 2, count_include_pad=False)
        plans = plans * (0.6 + 0.4 * float(torch.rand(1, generator=g)))
    return images, plans, targets


# What a grounding run writes in its --out.
RUN_FILES = frozenset({"grounding_config.json", "grounding.pt", "README.md", "training.rrd",
                       "training_summary.json"})
RUN_MARKERS = RUN_FILES - {"README.md"}   # a model card alone may be anyone's README


def train_grounding(data: str | Path, planner_dir: str | Path | None, out: str | Path,
                    cfg: GroundingTrainConfig, *, progress: bool = True) -> dict:
    from tqdm import tqdm

    from ventura_viz.datasets.reader import PathPlanDataset
    from ventura_viz.grounding.model import PRESETS, GroundingConfig, GroundingPolicy
    from ventura_viz.planner.pipeline import PathPlanPipeline
    from ventura_viz.rerun_log import RerunFile

    out = Path(out)
    check_own_folder(out, RUN_FILES, "grounding training", markers=RUN_MARKERS)
    if (out / "grounding.pt").is_file():   # no checkpoints to resume: a rerun would replace it
        raise VenturaError("holds a trained grounding policy; training again would replace "
                           "it: give another --out, or delete the folder first", out)
    torch.manual_seed(cfg.seed)
    pipe = None
    if cfg.plans == "predicted":
        if planner_dir is None:
            raise VenturaError("--plans predicted needs --planner (a trained planner folder)")
        pipe = PathPlanPipeline.from_pretrained(planner_dir)
    train = PathPlanDataset(data, "train")
    val = PathPlanDataset(data, "val")
    out.mkdir(parents=True, exist_ok=True)   # only once the inputs are known to be good
    spec = train.waypoint_spec
    if cfg.plans == "predicted":
        plan_source = {"source": "predicted", "planner": str(planner_dir),
                       "guidance": pipe.default_guidance if cfg.planner_guidance is None
                       else cfg.planner_guidance, "num_steps": cfg.planner_steps}
    else:
        plan_source = {"source": "labels"}
    model = GroundingPolicy(GroundingConfig(preset=cfg.preset, resnet=dict(PRESETS[cfg.preset]),
                                            pretrained_resnet=cfg.pretrained_resnet,
                                            num_waypoints=spec.count, spacing_m=spec.spacing_m,
                                            trained_on_plans=plan_source,
                                            plan_channels=cfg.plan_channels,
                                            straight_prior=cfg.plan_channels > 0))
    spacing = model.config.spacing_m
    imgs, plans, wps = collect(train, pipe, cfg, progress)
    target = wps / spacing
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    g = torch.Generator().manual_seed(cfg.seed)
    rr = RerunFile(out / "training.rrd", application_id="ventura_viz_grounding")
    losses = []
    model.train()
    try:   # an interrupt still publishes the record so far, as the planner's does
        for step in tqdm(range(cfg.steps), desc="grounding", disable=not progress):
            idx = torch.randint(0, len(imgs), (cfg.batch_size,), generator=g)
            bi, bp, bt = imgs[idx], plans[idx], target[idx]
            if cfg.augment:
                bi, bp, bt = augment(bi, bp, bt, g, soften=cfg.plans == "labels")
            pred = model(bi, bp)
            loss = F.mse_loss(pred, bt)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if step % 10 == 0:
                rr.stream.set_time("step", sequence=step)
                rr.log_scalar("train/grounding_loss", losses[-1])
    finally:
        rr.close()
    model.eval()
    summary = {"steps": cfg.steps, "final_loss": float(np.mean(losses[-50:])),
               "train_samples": len(imgs), "waypoints": spec.to_dict(), "plans": plan_source,
               "config": asdict(cfg)}
    # Validation on the val frames with complete waypoints, whatever the training frames were,
    # so that val L2 compares between runs with and without --include-incomplete.
    summary["val_samples"] = 0
    if any(r["waypoints_complete"] for r in val.rows):
        vcfg = GroundingTrainConfig(**{**asdict(cfg), "max_samples": 200,
                                       "include_incomplete": False})
        vi, vp, vw = collect(val, pipe, vcfg, progress=progress)   # predicted plans: minutes
        with torch.no_grad():
            pv = model(vi, vp) * spacing
        summary["val_mean_l2_m"] = float((pv - vw).norm(dim=-1).mean())
        summary["val_samples"] = len(vi)
    model.save_pretrained(out)
    (out / "training_summary.json").write_text(json.dumps(summary, indent=1))
    return summary
