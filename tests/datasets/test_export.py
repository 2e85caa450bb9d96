"""Exports: every format, filters, split by recording, atomicity, validation, the loader."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from helpers import run_cli
from ventura_viz.errors import VenturaError
from ventura_viz.datasets.export import ExportOptions, export_dataset, split_recordings


def accept_all(ws):
    for r in ws.store.recordings():
        ws.store.set_review(r.id, 0, r.frames - 1, "accepted")


def test_split_is_by_recording_and_seeded():
    names = [f"r{i}" for i in range(10)]
    a = split_recordings(names, (0.6, 0.2, 0.2), seed=1)
    assert split_recordings(names, (0.6, 0.2, 0.2), seed=1) == a
    assert sorted(a.values()).count("train") == 6 and set(a) == set(names)
    assert split_recordings(names, (0.6, 0.2, 0.2), seed=2) != a


def test_empty_export_fails_clearly(labelled_workspace, tmp_path):
    out = tmp_path / "empty"
    with pytest.raises(VenturaError, match="nothing to export"):
        export_dataset(labelled_workspace, out, ExportOptions())
    assert not out.exists() and not list(tmp_path.glob(".empty.*"))
    proc = run_cli("export", "-w", labelled_workspace.root, "--out", out)
    assert proc.returncode == 2 and "nothing to export" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_export_whose_recordings_missed_the_train_split_says_so(labelled_workspace,
                                                                     tmp_path):
    """Splits are drawn among every selected recording, reviewed or not: reviewed frames of
    one recording that fell in test make an export without train samples, which the export
    now says with the fix (it was only `train` refusing it); named with --recordings, the
    same recording is the whole draw and goes to train."""
    ws = labelled_workspace
    rows = sorted(ws.store.recordings(), key=lambda r: r.name)
    splits = split_recordings([r.name for r in rows], ExportOptions().fractions, 0)
    lone = next(r for r in rows if splits[r.name] == "test")
    ws.store.set_review(lone.id, 0, 30, "accepted")
    res = export_dataset(ws, tmp_path / "one", ExportOptions())
    assert set(res.counts["split"]) == {"test"}
    assert any("no train/val samples" in n and "--split 1 0 0" in n for n in res.notes)
    res = export_dataset(ws, tmp_path / "named", ExportOptions(recordings=(lone.name,)))
    assert set(res.counts["split"]) == {"train"} and not res.notes
    proc = run_cli("train", "planner", "--data", tmp_path / "one", "--out", tmp_path / "p",
                   "--steps", "1")
    assert proc.returncode == 2 and "--split 1 0 0" in proc.stderr


def test_an_export_says_how_many_samples_have_no_caption(labelled_workspace, episodes_dir,
                                                        tmp_path):
    """A real log brings no instruction: its frames export with an empty caption, which the
    planner learns as the empty prompt. The export says so, naming the recording."""
    from ventura_viz.io import open_recording
    from ventura_viz.io.mcap_writer import CAMERA_INFO_TOPIC, IMAGE_TOPIC, Ros2McapWriter
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording

    ws = labelled_workspace
    first = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    src = open_recording(sorted(episodes_dir.glob("*.mcap"))[0])
    bare = tmp_path / "no_task.mcap"   # camera only, as a real log: no task text
    with Ros2McapWriter(bare) as w:
        for i in range(40):
            t = int(src.timestamps_ns[i])
            w.compressed_image(IMAGE_TOPIC, t, bytes(src.encoded(i).data))
            w.camera_info(CAMERA_INFO_TOPIC, t, src.intrinsics)
    autolabel_recording(ws, bare, AutolabelConfig())
    accept_all(ws)
    captioned = export_dataset(ws, tmp_path / "a", ExportOptions(recordings=(first.name,)))
    assert not any("caption" in n for n in captioned.notes)
    res = export_dataset(ws, tmp_path / "b",
                         ExportOptions(recordings=(first.name, "no_task.mcap")))
    note = next(n for n in res.notes if "have no caption" in n)
    assert "no_task.mcap" in note and first.name not in note
    assert note.startswith(f"{res.samples - captioned.samples} of {res.samples} samples have no "
                           "caption (no_task.mcap)")
    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "c", "--recordings",
                   "no_task.mcap", check=True)
    assert "note: none of the " in proc.stdout and "has a caption (no_task.mcap)" in proc.stdout
    import pyarrow as pa
    import pyarrow.parquet as pq

    column = pq.read_schema(tmp_path / "c" / "samples.parquet").field("caption_variants")
    assert column.type == pa.list_(pa.string())   # typed though every list is empty


def test_ventura_export_reads_back_with_datasets_and_loader(labelled_workspace, tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    rows = ws.store.recordings()
    ws.store.set_review(rows[0].id, 0, 9, "rejected")
    res = export_dataset(ws, tmp_path / "ds", ExportOptions(fractions=(0.34, 0.33, 0.33)))
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert meta["samples"] == res.samples > 0
    assert set(meta["counts"]["split"]) == {"train", "val", "test"}
    import datasets

    ds = datasets.load_dataset("parquet", data_files=str(tmp_path / "ds" / "samples.parquet"),
                               split="train")
    assert len(ds) == res.samples
    row = ds[0]
    for key in ("recording", "frame", "timestamp_ns", "image_path", "mask_path", "caption",
                "caption_variants", "task_type", "waypoints", "intrinsics", "split",
                "mask_provenance", "review_status"):
        assert key in row
    assert len(row["waypoints"]) == 24 and len(row["intrinsics"]) == 9
    # rejected frames are out; each recording sits in exactly one split
    assert not any(r["recording"] == rows[0].name and r["frame"] < 10 for r in ds)
    by_rec = {}
    for r in ds:
        by_rec.setdefault(r["recording"], set()).add(r["split"])
    assert all(len(s) == 1 for s in by_rec.values())
    assert {r["mask_provenance"] for r in ds} <= {"auto", "edited"}

    from ventura_viz.datasets.reader import PathPlanDataset

    train = PathPlanDataset(tmp_path / "ds", "all", size=(64, 80), caption_variants=True)
    item = train[0]
    assert item["image"].shape == (3, 64, 80) and item["mask"].shape == (1, 64, 80)
    assert -1.0 <= float(item["image"].min()) and float(item["image"].max()) <= 1.0
    assert set(np.unique(item["mask"].numpy())) <= {0.0, 1.0}
    assert item["waypoints"].shape == (8, 3) and isinstance(item["caption"], str)


def test_task_filter_and_edited_mask_wins(labelled_workspace, tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    rec = ws.store.recordings()[0]
    edited = np.zeros((120, 160), bool)
    edited[60:, 40:120] = True
    ws.store.set_mask(rec.id, 5, edited)
    res = export_dataset(ws, tmp_path / "goal", ExportOptions(task_types=("object_goal",),
                                                               fractions=(1, 0, 0)))
    import cv2
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "goal" / "samples.parquet").to_pylist()
    assert {r["task_type"] for r in rows} == {"object_goal"} and res.samples == len(rows)
    r5 = next(r for r in rows if r["frame"] == 5 and r["recording"] == rec.name)
    assert r5["mask_provenance"] == "edited"
    m = cv2.imread(str(tmp_path / "goal" / r5["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127
    np.testing.assert_array_equal(m, edited)


def test_min_mask_area_leaves_out_frames_whose_path_left_the_view(labelled_workspace, tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    rec = ws.store.recordings()[0]
    sliver = np.zeros((120, 160), bool)
    sliver[115:, :20] = True                  # 20 x 5 px: 0.5% of the image
    ws.store.set_mask(rec.id, 0, sliver)
    whole = export_dataset(ws, tmp_path / "all", ExportOptions(recordings=(rec.name,),
                                                                fractions=(1, 0, 0)))
    kept = export_dataset(ws, tmp_path / "kept", ExportOptions(
        recordings=(rec.name,), fractions=(1, 0, 0), min_mask_area=0.01))
    import pyarrow.parquet as pq

    frames = {r["frame"] for r in pq.read_table(tmp_path / "kept" / "samples.parquet").to_pylist()}
    assert 0 not in frames and 1 in frames
    assert kept.samples < whole.samples
    assert kept.left_out["with a mask under 1% of the image"] == whole.samples - kept.samples
    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "bad", "--min-mask-area", "1")
    assert proc.returncode == 2 and "minimum mask area" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "bad").exists()


def test_gnm_and_mcap_exports(labelled_workspace, tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    res = export_dataset(ws, tmp_path / "gnm", ExportOptions(format="gnm", stride=4))
    trajs = [p for p in (tmp_path / "gnm").iterdir() if (p / "traj_data.pkl").exists()]
    assert len(trajs) == 3
    with open(trajs[0] / "traj_data.pkl", "rb") as f:
        data = pickle.load(f)
    assert data["position"].shape[1] == 2 and len(data["yaw"]) == len(list(trajs[0].glob("*.jpg")))
    assert (tmp_path / "gnm" / "data_splits").is_dir() and res.samples > 0

    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "mc", "--format", "mcap",
                   "--stride", "5", check=True)
    assert "exported" in proc.stdout
    from ventura_viz.io import open_recording

    files = sorted((tmp_path / "mc").glob("*.mcap"))
    rec = open_recording(files[0])
    assert "/ventura/path_mask" in rec.channels and "/ventura/caption" in rec.texts
    assert rec.metadata["topics"]["/ventura/waypoints"]["count"] > 0


def test_export_replaces_atomically(labelled_workspace, tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    out = tmp_path / "ds"
    export_dataset(ws, out, ExportOptions(stride=10))
    with pytest.raises(VenturaError, match="already exists"):
        export_dataset(ws, out, ExportOptions(stride=10))
    res = export_dataset(ws, out, ExportOptions(stride=5), overwrite=True)
    assert json.loads((out / "dataset.json").read_text())["samples"] == res.samples
    assert [p.name for p in tmp_path.iterdir()] == ["ws", "ds"] or set(
        p.name for p in tmp_path.iterdir()) == {"ws", "ds"}


def test_overwrite_refuses_an_export_that_holds_files_it_did_not_write(labelled_workspace,
                                                                       tmp_path):
    ws = labelled_workspace
    accept_all(ws)
    out = tmp_path / "ds"
    export_dataset(ws, out, ExportOptions(stride=10))
    images = out / "images"
    ours = sorted(images.iterdir())
    (tmp_path / "elsewhere").mkdir()
    # each of these is a user's: named, and nothing replaced
    cases = {
        "notes.md": lambda: (out / "notes.md").write_text("which runs used this export"),
        "images/extra.png": lambda: (images / "extra.png").write_bytes(b"not ours"),
        "images/mine.txt": lambda: (ours[0].unlink(), (images / "mine.txt").write_text("x")),
        "images/extra/": lambda: (images / "extra").mkdir(),
        "images/link": lambda: (images / "link").symlink_to(tmp_path / "elsewhere"),
    }
    for name, make in cases.items():
        restore = ours[0].read_bytes()
        make()
        before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
        proc = run_cli("export", "-w", ws.root, "--out", out, "--stride", "5", "--overwrite")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert "did not write" in proc.stderr and f"({name})" in proc.stderr, (name, proc.stderr)
        assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
        target = out / name.rstrip("/")
        target.rmdir() if target.is_dir() and not target.is_symlink() else target.unlink()
        ours[0].write_bytes(restore)
    # what a file browser adds is not a user's: replaced with the rest
    (images / ".DS_Store").write_bytes(b"\0")
    res = export_dataset(ws, out, ExportOptions(stride=5), overwrite=True)
    assert json.loads((out / "dataset.json").read_text())["samples"] == res.samples
    assert not (images / ".DS_Store").exists()
    listed = (out / "export_files.txt").read_text().splitlines()
    assert sorted(listed) == sorted(str(p.relative_to(out)) for p in out.rglob("*")
                                    if p.is_file())


def test_lerobot_export_round_trip(labelled_workspace, tmp_path):
    """LeRobot v3.0: read back with pyarrow / pandas / PyAV the way LeRobot's loader does
    (its own class needs torchvision, which cannot load beside this torch): every frame's
    video image, mask, waypoints and instruction equal what the workspace holds."""
    import av
    import pandas as pd
    import pyarrow.parquet as pq

    from ventura_viz.datasets.lerobot import CAMERA, MASK
    from ventura_viz.io import open_recording
    from ventura_viz.store.label_store import decode_mask

    ws = labelled_workspace
    accept_all(ws)
    out = tmp_path / "lr"
    proc = run_cli("export", "-w", ws.root, "--out", out, "--format", "lerobot", "--stride",
                   "2", check=True)
    assert "exported" in proc.stdout
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 5     # 10 fps / stride 2
    assert info["total_episodes"] == 3
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pandas()
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pandas()
    tasks = pd.read_parquet(out / "meta" / "tasks.parquet")     # what LeRobot's load_tasks does
    assert len(data) == info["total_frames"] == episodes["length"].sum()
    assert tasks.index.name is None and set(tasks["task_index"]) == set(data["task_index"])
    task_of = {int(i): t for t, i in tasks["task_index"].items()}
    with av.open(str(out / f"videos/{CAMERA}/chunk-000/file-000.mp4")) as c:
        video = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(video) == len(data)
    rows = {r.name: r for r in ws.store.recordings()}
    for _, ep in episodes.iterrows():
        a, b = ep["dataset_from_index"], ep["dataset_to_index"]
        t0 = ep[f"videos/{CAMERA}/from_timestamp"]
        assert abs(t0 - a / info["fps"]) < 1e-6
        assert list(data["frame_index"][a:b]) == list(range(b - a))
    # Splits: whole recordings, as the other formats split them, each a range of episodes
    from ventura_viz.datasets.export import split_recordings

    want = split_recordings(sorted(rows), (0.8, 0.1, 0.1), 0)
    assert list(episodes["split"]) == [want[n] for n in episodes["recording"]]
    for split, span in info["splits"].items():
        a, b = map(int, span.split(":"))
        assert set(episodes["split"][a:b]) == {split}
    assert sum(int(s.split(":")[1]) - int(s.split(":")[0]) for s in info["splits"].values()) == 3
    assert info["features"]["action"]["names"][:3] == ["waypoint_0_x", "waypoint_0_y",
                                                       "waypoint_0_z"]
    # Frame by frame for one episode: the exported frames are frames 0, 2, 4 ... of a recording
    ep = episodes.iloc[1]
    a = int(ep["dataset_from_index"])
    name = ep["recording"]
    rec = open_recording(ws.store.resolve_path(rows[name].id))
    for k in (0, 7, int(ep["length"]) - 1):
        f = 2 * k
        r = data.iloc[a + k]
        assert int(r["observation.timestamp_ns"]) == int(rec.timestamps_ns[f])
        src = rec.frame(f).astype(float)
        mse = np.mean((video[a + k].astype(float) - src) ** 2)
        assert 10 * np.log10(255 ** 2 / max(mse, 1e-9)) > 30      # H.264 at crf 18
        mask = ws.store.get_mask(rows[name].id, f)[0]
        assert np.array_equal(decode_mask(r[MASK]["bytes"]), mask)
        wp = ws.store.get_waypoints(rows[name].id, f)
        np.testing.assert_allclose(np.asarray(r["action"]), wp[0].reshape(-1), atol=1e-6)
        caption = [c for c in ws.store.captions(rows[name].id, f) if c.kind in ("seed", "human")]
        assert task_of[int(r["task_index"])] == caption[0].text
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert np.asarray(stats[CAMERA]["mean"]).shape == (3, 1, 1)
    assert len(stats["action"]["mean"]) == info["features"]["action"]["shape"][0]
    # a stride that gives a fractional frame rate is refused, naming the strides that work
    bad = run_cli("export", "-w", ws.root, "--out", tmp_path / "lr4", "--format", "lerobot",
                  "--stride", "4")
    assert bad.returncode == 2 and "2.5 fps" in bad.stderr and "1, 2, 5, 10" in bad.stderr
    assert "Traceback" not in bad.stderr and not (tmp_path / "lr4").exists()


def test_lerobot_export_of_frames_without_odometry_and_of_sizes_it_cannot_mix(
        labelled_workspace, tmp_path, make_mp4):
    """Review: a video without odometry was exported with NaN in every action and a
    stats.json that was not JSON; recordings one dataset cannot hold were found only once the
    video was being encoded."""
    from ventura_viz.datasets.lerobot import STATS_PATH

    ws = labelled_workspace
    clip = make_mp4("no_poses.mp4", n=12, sidecar=False)   # 96 x 64, no odometry
    run_cli("workspace", "add", "-w", ws.root, clip, check=True)
    row = next(r for r in ws.store.recordings() if r.name == "no_poses.mp4")
    assert not row.has_poses
    for f in range(4):   # edited masks: exported whatever the auto-labeller made of it
        ws.store.set_mask(row.id, f, np.ones((row.height, row.width), np.uint8))
    accept_all(ws)
    out = tmp_path / "lr"
    proc = run_cli("export", "-w", ws.root, "--out", out, "--format", "lerobot", check=True)
    assert "LeRobot's action is the waypoints" in proc.stdout + proc.stderr
    def no_nan(token):
        raise AssertionError(f"{STATS_PATH} holds {token}")
    stats = json.loads((out / STATS_PATH).read_text(), parse_constant=no_nan)
    assert np.isfinite(np.asarray(stats["action"]["mean"], float)).all()
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == len(ws.store.recordings()) - 1   # the clip left out
    # with odometry it counts, and its other image size is refused before anything is written
    clip2 = make_mp4("with_poses.mp4", n=14)   # other frames: another recording
    run_cli("workspace", "add", "-w", ws.root, clip2, check=True)
    row2 = next(r for r in ws.store.recordings() if r.name == "with_poses.mp4")
    ws.store.set_mask(row2.id, 0, np.ones((row2.height, row2.width), np.uint8))
    accept_all(ws)
    bad = run_cli("export", "-w", ws.root, "--out", tmp_path / "lr2", "--format", "lerobot")
    assert bad.returncode == 2 and "with_poses.mp4 is 96x64" in bad.stderr, bad.stderr
    assert "one image size" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "lr2").exists() and not list(tmp_path.glob(".lr2*"))


def test_the_read_back_check_catches_truncated_and_missing_files(labelled_workspace, tmp_path):
    from ventura_viz.datasets.export import validate_export

    ws = labelled_workspace
    accept_all(ws)
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    res = export_dataset(ws, tmp_path / "ds", ExportOptions(recordings=(row.name,)))
    validate_export(res.path, "ventura", res.samples)   # as published: whole
    masks = sorted((res.path / "masks").iterdir())
    images = sorted((res.path / "images").iterdir())
    for victim in (masks[1], images[1]):                # not a sampled one: every file counts
        data = victim.read_bytes()
        victim.write_bytes(data[: len(data) // 2])
        with pytest.raises(VenturaError, match=f"{victim.name} is unreadable"):
            validate_export(res.path, "ventura", res.samples)
        victim.write_bytes(data)
    masks[2].unlink()
    with pytest.raises(VenturaError, match=f"{masks[2].name} is unreadable"):
        validate_export(res.path, "ventura", res.samples)
