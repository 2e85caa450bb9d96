"""Rerun recordings read back: images, masks, crumbs, waypoints and captions survive."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from helpers import run_cli


def read_columns(path, contents):
    from rerun.chunk import RrdReader

    store = RrdReader(path).stream().collect()
    return store.reader(index="frame", contents=contents).to_pandas()


def test_log_cli_writes_verified_rrd_with_labels(labelled_workspace, episodes_dir, tmp_path):
    ws = labelled_workspace
    rec_path = sorted(episodes_dir.glob("*.mcap"))[0]
    row = ws.store.find_recording(rec_path)
    ws.store.set_mask(row.id, 3, np.ones((120, 160), bool))
    out = tmp_path / "ep.rrd"
    run_cli("log", rec_path, "-w", ws.root, "-o", out, check=True)
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(out)], capture_output=True)
    assert verify.returncode == 0, verify.stderr

    df = read_columns(out, ["/world/**", "/captions"])
    cols = set(df.columns)
    cam = "/world/robot/camera"
    for col in (f"{cam}/image:EncodedImage:blob", f"{cam}/mask_auto:SegmentationImage:buffer",
                f"{cam}/mask_ground_truth:SegmentationImage:buffer",
                f"{cam}/mask_edited:SegmentationImage:buffer",
                f"{cam}/crumbs:Points2D:positions", "/world/robot/waypoints:LineStrips3D:strips",
                "/captions:TextDocument:text", "/world/robot:Transform3D:translation"):
        assert col in cols, col
    n = ws.store.recording(row.id).frames
    images = df[f"{cam}/image:EncodedImage:blob"].dropna()
    assert len(images) == n
    # the JPEG bytes are stored as logged (no re-encoding)
    from ventura_viz.io import open_recording

    rec = open_recording(rec_path)
    blob = bytes(np.asarray(images.iloc[5][0], np.uint8))
    assert blob == bytes(rec.encoded(int(df["frame"][images.index[5]])).data)
    crumbs = df[f"{cam}/crumbs:Points2D:positions"].dropna()
    assert len(crumbs) > n // 2
    texts = df["/captions:TextDocument:text"].dropna()
    assert any("go to" in str(t) or "drive" in str(t) or "head" in str(t) or "navigate" in str(t)
               or "move" in str(t) for t in texts)
