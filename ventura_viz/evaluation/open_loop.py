"""Open-loop evaluation on an export (the paper's Table III): mask IoU against the labels, mean
L2 and Hausdorff distance of grounded waypoints, per task type and for seen vs unseen targets;
with baselines from the same run: constant-velocity straight ahead, the same planner with the
empty instruction, and the ground-truth mask fed to the grounding policy (an upper bound)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from ventura_viz.metrics import hausdorff, mask_iou, mean_l2, straight_ahead


def evaluate(data, system, *, split: str = "test", num_steps: int = 4,
             guidance: float | None = None, ensemble: int = 1,
             max_samples: int | None = None, seed: int = 0, progress: bool = True) -> dict:
    """Evaluate `system` (a `ventura_viz.system.PlanningSystem`) on an export's `split`.
    `guidance` None is the planner's recorded default (what the app runs). The result states
    the settings it ran with (`settings`)."""
    from tqdm import tqdm

    from ventura_viz.datasets.reader import PathPlanDataset
    from ventura_viz.errors import VenturaError

    ds = PathPlanDataset(data, split)
    if len(ds) == 0:
        raise VenturaError(f"the export has no {split!r} samples", data)
    spec = ds.waypoint_spec
    grounding = system.grounding
    if grounding is not None and grounding.config.waypoint_spec != spec:
        g = grounding.config.waypoint_spec
        raise VenturaError(f"the grounding policy predicts {g.count} waypoints at "
                           f"{g.spacing_m} m, the export has {spec.count} at {spec.spacing_m} m")
    guidance = system.planner.default_guidance if guidance is None else float(guidance)
    idx = np.arange(len(ds))
    if max_samples and len(idx) > max_samples:
        idx = np.random.default_rng(seed).choice(idx, max_samples, replace=False)
    rows: list[dict] = []
    for i in tqdm(idx, desc=f"eval {split}", disable=not progress):
        i = int(i)
        r = ds.rows[i]
        img = ds.load_image(i)
        label = ds.load_mask(i) > 0.5
        gen = lambda: torch.Generator().manual_seed(seed + i)  # noqa: E731
        out = system.planner(img, r["caption"], num_steps=num_steps, guidance=guidance,
                             ensemble=ensemble, generator=gen())
        empty = system.planner(img, "", num_steps=num_steps, guidance=guidance,
                               ensemble=ensemble, generator=gen())
        rec = {"task_type": r["task_type"], "unseen": bool(r["unseen"]),
               "mask_iou": mask_iou(out.mask, label),
               "baseline_empty_prompt_mask_iou": mask_iou(empty.mask, label)}
        wp = ds.waypoints(i).astype(np.float64)
        if r["waypoints_complete"] and np.isfinite(wp).all():
            straight = straight_ahead(spec)
            rec["baseline_straight_mean_l2_m"] = mean_l2(straight, wp)
            rec["baseline_straight_hausdorff_m"] = hausdorff(straight, wp)
            if grounding is not None:
                for key, plan in (("", out.likelihood), ("baseline_empty_prompt_",
                                                         empty.likelihood),
                                  ("baseline_gt_mask_", label.astype(np.float32))):
                    pred = grounding.predict(img, plan).astype(np.float64)
                    rec[f"{key}mean_l2_m"] = mean_l2(pred, wp)
                    rec[f"{key}hausdorff_m"] = hausdorff(pred, wp)
        rows.append(rec)

    def summarise(items: list[dict]) -> dict:
        keys = sorted({k for it in items for k in it if k not in ("task_type", "unseen")})
        out = {"samples": len(items)}
        for k in keys:
            vals = [it[k] for it in items if k in it]
            out[k] = round(float(np.mean(vals)), 4) if vals else None
        return out

    result = summarise(rows)
    by_task: dict = defaultdict(list)
    by_seen: dict = defaultdict(list)
    for rec in rows:
        by_task[rec["task_type"]].append(rec)
        by_seen["unseen" if rec["unseen"] else "seen"].append(rec)
    result["per_task"] = {k: summarise(v) for k, v in sorted(by_task.items())}
    result["seen_unseen"] = {k: summarise(v) for k, v in sorted(by_seen.items())}
    result["split"] = split
    result["settings"] = {"guidance": guidance, "num_steps": num_steps, "ensemble": ensemble,
                          "resolution": list(system.planner.resolution),
                          "waypoints": spec.to_dict(), "max_samples": max_samples, "seed": seed,
                          "split": split}
    return result
