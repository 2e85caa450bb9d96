"""The waypoint count and spacing are decided once (`WaypointSpec`), recorded in the export and
read by the loader, grounding training and evaluation: 6 waypoints at 0.5 m all the way."""

from __future__ import annotations

import json

import numpy as np

from ventura_viz.vocab import WaypointSpec


def test_six_waypoints_at_half_a_metre_end_to_end(episodes_dir, tmp_path):
    from ventura_viz.datasets.export import ExportOptions, export_dataset
    from ventura_viz.datasets.reader import PathPlanDataset
    from ventura_viz.evaluation.open_loop import evaluate
    from ventura_viz.grounding.config import GroundingTrainConfig
    from ventura_viz.grounding.model import GroundingPolicy
    from ventura_viz.grounding.train import train_grounding
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.planner.pipeline import PathPlanPipeline
    from ventura_viz.store import Workspace
    from ventura_viz.system import PlanningSystem

    spec = WaypointSpec(count=6, spacing_m=0.5)
    ws = Workspace(tmp_path / "ws")
    for path in sorted(episodes_dir.glob("*.mcap")):
        autolabel_recording(ws, path, AutolabelConfig(waypoints=spec))
    row = ws.store.recordings()[0]
    wp, complete = ws.store.get_waypoints(row.id, 0)
    assert wp.shape == (6, 3) and complete
    np.testing.assert_allclose(np.linalg.norm(np.diff(np.vstack([[0, 0, 0], wp]), axis=0),
                               axis=1), 0.5, atol=0.05)
    export_dataset(ws, tmp_path / "ds", ExportOptions(statuses=("unreviewed",), stride=4,
                                                      mask_source="ground_truth",
                                                      fractions=(0.34, 0.33, 0.33)))
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert meta["waypoints"] == {"count": 6, "spacing_m": 0.5}
    ds = PathPlanDataset(tmp_path / "ds", "all")
    assert ds.waypoint_spec == spec and ds[0]["waypoints"].shape == (6, 3)
    summary = train_grounding(tmp_path / "ds", None, tmp_path / "gnd",
                              GroundingTrainConfig(plans="labels", steps=3, batch_size=4,
                                                   max_samples=8), progress=False)
    assert summary["waypoints"] == {"count": 6, "spacing_m": 0.5}
    grounding = GroundingPolicy.from_pretrained(tmp_path / "gnd")
    assert grounding.config.waypoint_spec == spec
    img = ds.load_image(0)
    assert grounding.predict(img, ds.load_mask(0)).shape == (6, 3)
    system = PlanningSystem(PathPlanPipeline.tiny(resolution=(48, 64)), grounding)
    res = evaluate(tmp_path / "ds", system, split="all", max_samples=3, progress=False)
    assert res["settings"]["waypoints"] == {"count": 6, "spacing_m": 0.5}
    assert res["baseline_straight_mean_l2_m"] is not None and res["mean_l2_m"] is not None


def test_recordings_labelled_differently_are_not_mixed_in_one_export(episodes_dir, tmp_path):
    import pytest

    from ventura_viz.datasets.export import ExportOptions, export_dataset
    from ventura_viz.errors import VenturaError
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.store import Workspace

    ws = Workspace(tmp_path / "ws")
    paths = sorted(episodes_dir.glob("*.mcap"))[:2]
    autolabel_recording(ws, paths[0], AutolabelConfig())
    autolabel_recording(ws, paths[1], AutolabelConfig(waypoints=WaypointSpec(6, 0.5)))
    with pytest.raises(VenturaError, match="different waypoint settings"):
        export_dataset(ws, tmp_path / "ds", ExportOptions(statuses=("unreviewed",)))
