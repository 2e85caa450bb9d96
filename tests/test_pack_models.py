"""`ventura-viz pack-models`: a trained planner and grounding policy into a models folder in half
precision, replacing what it held only once both new ones are written; a folder of other files
is refused, and what a killed run left is put back."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from faults.fault_helpers import assert_one_error
from helpers import run_cli
from ventura_viz.grounding.model import GroundingPolicy
from ventura_viz.planner.pipeline import PathPlanPipeline
from ventura_viz.system import (
    BUNDLED_GROUNDING,
    BUNDLED_PLANNER,
    PACKED,
    pack_models,
    restore_interrupted_pack,
)

pytestmark = pytest.mark.skipif(not (BUNDLED_PLANNER / "planner_config.json").exists(),
                                reason="no bundled planner")


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_pack_models_writes_half_precision_and_replaces_only_the_models(tmp_path):
    """Packed twice into one folder: the second replaces both models (here with another
    guidance), leaves no stage folder, and the models load and plan as the sources do."""
    dest = tmp_path / "models"
    proc = run_cli("pack-models", BUNDLED_PLANNER, BUNDLED_GROUNDING, "--guidance", "3",
                   "--dest", dest, check=True)
    assert f"bundled models in {dest}" in proc.stdout
    assert sorted(p.name for p in dest.iterdir()) == sorted(PACKED)
    pipe = PathPlanPipeline.from_pretrained(dest / "tiny_planner")
    assert pipe.default_guidance == 3.0
    for part in ("unet", "vae"):
        weights = load_file(dest / "tiny_planner" / part / "diffusion_pytorch_model.safetensors")
        assert {v.dtype for v in weights.values() if v.is_floating_point()} == {torch.float16}
    state = torch.load(dest / "tiny_grounding" / "grounding.pt", weights_only=True)
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float16}
    g_src = GroundingPolicy.from_pretrained(BUNDLED_GROUNDING)
    g_new = GroundingPolicy.from_pretrained(dest / "tiny_grounding")
    rgb = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    plan = np.random.default_rng(1).random((120, 160)).astype(np.float32)
    np.testing.assert_allclose(g_src.predict(rgb, plan), g_new.predict(rgb, plan), atol=1e-6)
    run_cli("pack-models", BUNDLED_PLANNER, BUNDLED_GROUNDING, "--guidance", "4",
            "--dest", dest, check=True)
    assert sorted(p.name for p in dest.iterdir()) == sorted(PACKED)   # no .pack-* left
    assert PathPlanPipeline.from_pretrained(dest / "tiny_planner").default_guidance == 4.0


def test_pack_models_refuses_bad_inputs_before_touching_dest(tmp_path):
    """A folder of other files as --dest, a planner folder that is none, a damaged
    grounding policy: one line each, and --dest as it was (or not made)."""
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "README.md").write_text("notes\n")
    proc = run_cli("pack-models", BUNDLED_PLANNER, BUNDLED_GROUNDING, "--dest", proj)
    assert_one_error(proc, str(proj), "not from a pack-models run", "README.md")
    assert sorted(p.name for p in proj.iterdir()) == ["README.md"]
    proc = run_cli("pack-models", tmp_path / "nowhere", BUNDLED_GROUNDING, "--dest",
                   tmp_path / "d1")
    assert_one_error(proc, "nowhere")
    damaged = tmp_path / "gnd"
    shutil.copytree(BUNDLED_GROUNDING, damaged)
    (damaged / "grounding.pt").write_bytes(b"\x00not a zip" * 10)
    proc = run_cli("pack-models", BUNDLED_PLANNER, damaged, "--dest", tmp_path / "d2")
    assert_one_error(proc, str(damaged / "grounding.pt"), "damaged")
    cfg = json.loads((BUNDLED_GROUNDING / "grounding_config.json").read_text())
    (damaged / "grounding_config.json").write_text(json.dumps({**cfg, "colour": 3}))
    proc = run_cli("pack-models", BUNDLED_PLANNER, damaged, "--dest", tmp_path / "d2")
    assert_one_error(proc, str(damaged), "does not describe a grounding policy")
    (damaged / "grounding_config.json").write_text(json.dumps(cfg))
    (damaged / "grounding.pt").unlink()
    proc = run_cli("pack-models", BUNDLED_PLANNER, damaged, "--dest", tmp_path / "d2")
    assert_one_error(proc, str(damaged), "has no weights")
    assert not (tmp_path / "d1").exists() and not (tmp_path / "d2").exists()


def test_what_a_killed_pack_left_is_put_back(tmp_path):
    """Killed between its two renames, a run left the old planner in its stage and no planner
    in its place: the next run (or the restore it starts with) puts it back; a stage of a run
    still alive is left alone, and a finished pack leaves none."""
    dest = tmp_path / "models"
    pack_models(BUNDLED_PLANNER, BUNDLED_GROUNDING, dest=dest)
    before = _tree(dest / "tiny_planner")
    dead = dest / ".pack-999999999"   # no such process
    dead.mkdir()
    (dest / "tiny_planner").rename(dead / "old-tiny_planner")
    (dead / "tiny_grounding").mkdir()   # a new one half written: dropped
    alive = dest / f".pack-{os.getpid()}"
    alive.mkdir()
    restore_interrupted_pack(dest)
    assert _tree(dest / "tiny_planner") == before
    assert not dead.exists() and alive.exists()
    alive.rmdir()
    pack_models(BUNDLED_PLANNER, BUNDLED_GROUNDING, dest=dest, guidance=2.0)
    assert sorted(p.name for p in dest.iterdir()) == sorted(PACKED)
    assert PathPlanPipeline.from_pretrained(dest / "tiny_planner").default_guidance == 2.0
