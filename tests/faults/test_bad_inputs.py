"""Expected mistakes and damaged inputs: one line `ventura-viz: error: FILE: what`, exit 2, never a
traceback; damage that can be read around is read around, with a warning."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest

from fault_helpers import VENTURA, assert_one_error
from helpers import DT_NS, H, K, W, pose_at, run_cli, synthetic_frame
from ventura_viz.io.codecs import encode_jpeg
from ventura_viz.io.mcap_writer import Ros2McapWriter
from ventura_viz.io.recording import CameraIntrinsics


def _mcap(path, n=20, pose=lambda i: pose_at(i), jpeg=lambda i: encode_jpeg(synthetic_frame(i))):
    with Ros2McapWriter(path, chunk_size=8_192) as w:
        for i in range(n):
            t = i * DT_NS
            w.compressed_image("/camera/image/compressed", t, jpeg(i))
            w.camera_info("/camera/camera_info", t, CameraIntrinsics(K, W, H))
            p, q = pose(i)
            w.odometry("/odom", t, p, q)
    return path


def test_unreadable_file_as_another_user(make_ros2_mcap, tmp_path):
    if os.geteuid() != 0:
        pytest.skip("needs root to run the command as another user")
    as_nobody = dict(preexec_fn=lambda: os.setuid(65534), env={**os.environ, "HOME": "/tmp"},
                     capture_output=True, text=True)
    try:
        subprocess.run([str(VENTURA), "--version"], check=True, **as_nobody)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("the environment is not usable by another user (root-only install)")
    rec = make_ros2_mcap(n=5)
    os.chmod(rec, 0)
    for d in [tmp_path, *tmp_path.parents]:
        os.chmod(d, os.stat(d).st_mode | 0o005)  # the folders, not the file, may be read
    proc = subprocess.run([str(VENTURA), "info", str(rec)], **as_nobody)
    assert_one_error(proc, "rec.mcap", "permission denied")


def test_names_fifos_folders_and_outputs(make_ros2_mcap, tmp_path):
    long_name = tmp_path / ("n" * 300 + ".mcap")
    assert_one_error(run_cli("info", long_name), "file name too long")
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    assert_one_error(run_cli("info", fifo, timeout=60), "pipe.mcap", "not a regular file")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_error(run_cli("info", empty), "empty", "holds no recordings")
    assert_one_error(run_cli("autolabel", empty, "-w", tmp_path / "ws"), "holds no recordings")
    fake = tmp_path / "x.mcap"
    fake.mkdir()
    assert_one_error(run_cli("info", fake), "x.mcap", "holds no recordings")
    rec = make_ros2_mcap(n=5)
    out_dir = tmp_path / "out.mcap"
    out_dir.mkdir()
    assert_one_error(run_cli("convert", rec, out_dir), "out.mcap", "is a folder")
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    # a file where a folder of the output's path should be: that file is named, not errno's
    # "File exists" / "Not a directory" about some path below it
    blocker = tmp_path / "notes.txt"
    blocker.write_text("x")
    ws = tmp_path / "ws"
    run_cli("workspace", "add", "-w", ws, rec, check=True)
    for args, wanted in (
            (("convert", rec, blocker / "out.mcap"), blocker / "out.mcap"),
            (("convert", rec, blocker / "a" / "o.mcap"), blocker / "a" / "o.mcap"),
            (("autolabel", rec, "-w", blocker / "ws"), blocker / "ws"),   # not ws/exports
            (("sample", "--out", blocker / "s"), blocker / "s"),
            (("export", "-w", ws, "--out", blocker / "ds"), blocker / "ds"),
            (("log", rec, "--no-labels", "--out", blocker / "x.rrd"), blocker / "x.rrd"),
            (("eval", "closed-loop", "--out", blocker / "cl"), blocker / "cl")):
        proc = run_cli(*args)
        assert_one_error(proc, f"{blocker}: is a file, where a folder is needed (for {wanted})")
        assert "Loading" not in proc.stderr, proc.stderr   # said before any model loads
    assert blocker.read_text() == "x"


def test_long_and_non_utf8_names(make_ros2_mcap, tmp_path):
    src = make_ros2_mcap(n=12)
    long_rec = tmp_path / ("r" * 241 + ".mcap")  # 246 bytes: fine, but a temp name beside it
    os.rename(src, long_rec)                       # with a suffix was not
    # `log` takes labels from a workspace that exists: a mistyped -w is refused, not made
    # (review: it made an empty workspace and logged the recording without labels, silently)
    typo = run_cli("log", long_rec, "-w", tmp_path / "wss")
    assert_one_error(typo, "no workspace here")
    assert not (tmp_path / "wss").exists()
    run_cli("workspace", "add", long_rec, "-w", tmp_path / "ws", check=True)
    out = run_cli("log", long_rec, "-w", tmp_path / "ws", check=True)
    assert ".rrd" in out.stdout and "has no labels in" in out.stderr
    assert not [p for p in (tmp_path / "ws" / "rerun").iterdir() if "partial" in p.name]
    bad = os.fsdecode(b"rec_\xff\xfe.mcap")
    os.rename(long_rec, tmp_path / bad)
    info = run_cli("info", tmp_path / bad, check=True)  # reading works; the name is escaped
    assert "rec_\\udcff\\udcfe.mcap" in info.stdout
    for args in (("autolabel", tmp_path / bad, "-w", tmp_path / "ws2"),
                 ("log", tmp_path / bad, "-w", tmp_path / "ws2"),
                 ("app", tmp_path / bad, "-w", tmp_path / "ws2", "--port", "0")):
        assert_one_error(run_cli(*args, timeout=120), "not valid UTF-8")
    ok = run_cli("log", tmp_path / bad, "--no-labels", "-o", tmp_path / "plain.rrd", check=True)
    assert (tmp_path / "plain.rrd").exists() and ok.returncode == 0


def test_review_note_and_export_names(labelled_workspace, tmp_path):
    ws = labelled_workspace
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    ws.store.close()
    assert_one_error(run_cli("workspace", "review", "-w", ws.root, row.name, "--note",
                             "x" * 2500), "review note is longer than 2000")
    run_cli("workspace", "review", "-w", ws.root, row.name, "--frames", "0:10", check=True)
    assert_one_error(run_cli("workspace", "review", "-w", ws.root, row.name, "--frames",
                             f"0:{row.frames + 5}"),
                     f"is outside 0..{row.frames - 1} ({row.name} has {row.frames} frames)")
    assert_one_error(run_cli("export", "-w", ws.root, "--out", ws.exports_dir / ("e" * 240)),
                     "too long")


def test_nan_poses_are_dropped_with_a_warning(tmp_path):
    all_nan = _mcap(tmp_path / "nan_all.mcap",
                    pose=lambda i: ([float("nan")] * 3, [0.0, 0.0, 0.0, 0.0]))
    info = json.loads(run_cli("info", all_nan, "--json", check=True).stdout)
    assert not info["has_poses"]
    assert any("no usable pose" in w for w in info["warnings"])
    some = _mcap(tmp_path / "nan_some.mcap", n=40,
                 pose=lambda i: ([float("nan"), 0, 0], [0, 0, 0, 1]) if i % 4 == 1 else pose_at(i))
    info = json.loads(run_cli("info", some, "--json", check=True).stdout)
    assert info["has_poses"] and any("10 of 40 pose samples" in w for w in info["warnings"])
    ws = tmp_path / "ws"
    run_cli("autolabel", all_nan, some, "-w", ws, check=True)
    from ventura_viz.store import Workspace

    store = Workspace(ws).store
    rid = store.find_recording("nan_some.mcap").id
    wps = [store.get_waypoints(rid, f) for f in range(40)]
    assert all(w is not None and np.isfinite(w[0]).all() for w in wps)


def test_damaged_chunk_of_an_indexed_mcap_loses_only_that_chunk(tmp_path):
    from mcap.reader import make_reader

    path = _mcap(tmp_path / "chunks.mcap", n=60)
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    victim = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    # an absurd length of the compression name makes the chunk unreadable (it raised before)
    at = victim.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4
    data[at: at + 4] = b"\xff" * 4
    path.write_bytes(bytes(data))
    info = json.loads(run_cli("info", path, "--json", check=True).stdout)
    assert 30 < info["frames"] < 60
    assert any("damaged chunk" in w for w in info["warnings"])


def test_frame_decode_errors_name_the_file(tmp_path):
    from ventura_viz.errors import FrameDecodeError
    from ventura_viz.io import open_recording

    good = encode_jpeg(synthetic_frame(0))
    broken = good[:4] + b"\x00" * (len(good) - 4)  # JPEG magic, no image
    path = _mcap(tmp_path / "broken.mcap", n=6, jpeg=lambda i: broken if i == 2 else good)
    rec = open_recording(path)
    with pytest.raises(FrameDecodeError) as exc:
        rec.frame(2)
    assert str(exc.value).startswith(f"{path}: frame 2")
    info = json.loads(run_cli("info", path, "--json", "--verify", check=True).stdout)
    assert info["decode_failures"] == 1 and info["failed_frames"] == [2]


def test_a_file_that_is_no_video_is_said_in_plain_words(tmp_path):
    fake = tmp_path / "fake.mp4"
    fake.write_text("not a video")
    line = assert_one_error(run_cli("info", fake), "fake.mp4: not a readable video")
    # FFmpeg's words without its error number and the path said a second time (review)
    assert "Errno" not in line and line.count("fake.mp4") == 1, line


def test_python_api_raises_library_errors_for_os_failures(tmp_path):
    from ventura_viz.errors import RecordingError
    from ventura_viz.io import open_recording

    with pytest.raises(RecordingError, match="too long"):
        open_recording(tmp_path / ("z" * 400))


def test_convert_does_not_overwrite_by_accident(make_ros2_mcap, tmp_path):
    a, b = make_ros2_mcap(name="a.mcap", n=6), make_ros2_mcap(name="b.mcap", n=9)
    out = tmp_path / "out.mcap"
    run_cli("convert", a, out, check=True)
    first = out.read_bytes()
    assert_one_error(run_cli("convert", b, out), "out.mcap", "--overwrite")
    assert out.read_bytes() == first
    run_cli("convert", b, out, "--overwrite", check=True)
    assert out.read_bytes() != first
    assert_one_error(run_cli("convert", a, "/proc/out.mcap"), "/proc/out.mcap", "cannot write")


def test_a_recording_cut_mid_chunk_keeps_the_frames_it_holds(tmp_path):
    from ventura_viz.io import open_recording

    path = _mcap(tmp_path / "whole.mcap", n=60)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.3)])
    rec = open_recording(cut)
    assert 5 < len(rec) < 60
    np.testing.assert_array_equal(rec.frame(len(rec) - 1).shape, (H, W, 3))


@pytest.mark.parametrize("args,needle", [
    (("autolabel", "X", "--crumb-interval", "nan"), "finite"),
    (("autolabel", "X", "--crumb-interval", "1e-9"), "too short"),
    (("autolabel", "X", "--horizon", "inf"), "finite"),
    (("autolabel", "X", "--robot-width", "-1"), "--robot-width: robot width (m) must be within"),
    (("autolabel", "X", "--robot-width", "0"), "--robot-width: robot width (m) must be within"),
    (("autolabel", "X", "--camera-pitch", "400"), "--camera-pitch: camera pitch"),
    (("autolabel", "X", "--camera-height", "nan"), "finite"),
    (("autolabel", "X", "--jobs", "0"), "greater than 0"),
    (("autolabel", "X", "--robot", "no-such-robot"), "no such robot profile"),
    (("eval", "--max-samples", "-1"), "greater than 0"),
    (("eval", "--guidance", "nan"), "finite"),
    (("eval", "closed-loop", "--episodes", "0"), "greater than 0"),
    (("eval", "closed-loop", "--plan-hz", "nan"), "finite"),
    (("eval", "closed-loop", "--plan-hz", "100"), "--plan-hz"),
    (("eval", "closed-loop", "--tasks", "flying"), "unknown task type"),
    (("train", "planner", "--data", "X", "--out", "Y", "--steps", "-5"), "greater than 0"),
    # the tiny VAE downsamples by 4: 50 rows came back as 48, a tensor-size traceback
    (("train", "planner", "--data", "X", "--out", "Y", "--resolution", "50", "60"),
     "multiples of 4"),
    (("train", "planner", "--data", "X", "--out", "Y", "--contrast-fraction", "2"), "0 to 1"),
    (("train", "planner", "--data", "X", "--out", "Y", "--resolution", "48", "64",
      "--vae-crop", "100", "100"), "must fit"),
    (("train", "planner", "--data", "X", "--out", "Y", "--init-from", "nowhere"),
     "--init-from needs a planner folder"),
])
def test_nonsense_numbers_are_one_line(args, needle, tmp_path):
    args = [str(tmp_path / "ws") if a == "X" and i == 1 else a for i, a in enumerate(args)]
    out = run_cli(*args, "-w", tmp_path / "ws") if args[0] == "autolabel" else run_cli(*args)
    stderr = out.stderr
    assert out.returncode == 2 and "Traceback" not in stderr, stderr
    assert needle in stderr, stderr


@pytest.mark.parametrize("kind", ["planner", "grounding"])
def test_training_never_writes_into_a_folder_of_other_files(kind, tmp_path):
    """`--out` of a training run: a folder holding anything but an earlier run of that kind
    (a project's README.md, an export, a workspace) is refused before any write; the README
    used to become the model card. Empty and new folders are fine (checked by the training
    tests), and so is an earlier run's folder (resumed, or left as it is)."""
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "README.md").write_text("my notes\n")
    proc = run_cli("train", kind, "--data", tmp_path / "export", "--out", proj, "--steps", "2")
    assert_one_error(proc, str(proj))
    assert "not from a" in proc.stderr and "README.md" in proc.stderr
    assert (proj / "README.md").read_text() == "my notes\n"
    assert sorted(p.name for p in proj.iterdir()) == ["README.md"]
    export = tmp_path / "export"
    export.mkdir()
    (export / "dataset.json").write_text("{}")
    (export / "samples.parquet").write_bytes(b"PAR1")
    proc = run_cli("train", kind, "--data", export, "--out", export, "--steps", "2")
    assert_one_error(proc, str(export))
    assert "dataset.json" in proc.stderr
    assert sorted(p.name for p in export.iterdir()) == ["dataset.json", "samples.parquet"]


@pytest.mark.parametrize("args", [("sample", "--episodes", "1"),
                                  ("eval", "closed-loop", "--episodes", "1")])
def test_sample_and_closed_loop_never_write_into_a_folder_of_other_files(args, tmp_path):
    """`sample --out` and `eval closed-loop --out` given an export (or any folder of other
    files): refused in one line before any work, where they used to add episodes or rollouts
    beside its files."""
    export = tmp_path / "export"
    export.mkdir()
    (export / "dataset.json").write_text("{}")
    proc = run_cli(*args, "--out", export)
    assert_one_error(proc, str(export), "not from a", "dataset.json")
    assert sorted(p.name for p in export.iterdir()) == ["dataset.json"]


def test_a_damaged_export_is_one_line_for_training_and_evaluation(labelled_workspace, tmp_path):
    """An export whose sample table is not Parquet, lacks a column, or whose dataset.json is
    not an object: one line naming the file for `train planner` and `eval open-loop` (they
    were pyarrow, KeyError and AttributeError tracebacks); a dataset.json given for the
    folder says to give the folder."""
    import shutil

    import pyarrow.parquet as pq

    from ventura_viz.datasets.export import ExportOptions, export_dataset

    good = tmp_path / "good"
    export_dataset(labelled_workspace, good, ExportOptions(statuses=("unreviewed",), stride=20))
    cases = []
    garbage = tmp_path / "garbage"
    shutil.copytree(good, garbage)
    (garbage / "samples.parquet").write_text("garbage\n")
    cases.append((garbage, garbage / "samples.parquet", "not a readable Parquet table"))
    nomask = tmp_path / "nomask"
    shutil.copytree(good, nomask)
    table = pq.read_table(good / "samples.parquet")
    pq.write_table(table.drop(["mask_path"]), nomask / "samples.parquet")
    cases.append((nomask, nomask / "samples.parquet", "no mask_path column"))
    listed = tmp_path / "listed"
    shutil.copytree(good, listed)
    (listed / "dataset.json").write_text("[]")
    cases.append((listed, listed / "dataset.json", "not a JSON object"))
    cases.append((good / "dataset.json", good / "dataset.json", "give the export's folder"))
    noimage = tmp_path / "noimage"
    shutil.copytree(good, noimage)
    train_row = next(r for r in table.to_pylist() if r["split"] == "train")
    first_image = noimage / train_row["image_path"]   # training reads it first
    first_image.unlink()
    cases.append((noimage, first_image, "missing from the export"))
    for k, (data, named, needle) in enumerate(cases):
        cmds = [("train", "planner", "--data", data, "--out", tmp_path / "p", "--steps", "1")]
        if k in (0, 2):   # evaluation reads exports the same way (two cases: time)
            cmds.append(("eval", "open-loop", "--data", data))
        for cmd in cmds:
            proc = run_cli(*cmd)
            assert_one_error(proc, str(named), needle)
            assert "WARN" not in proc.stderr    # OpenCV's own line about a missing file
        assert not (tmp_path / "p").exists()
    # a run inside an export would go when the export is made again with --overwrite
    proc = run_cli("train", "planner", "--data", good, "--out", good / "planner", "--steps", "1")
    assert_one_error(proc, str(good / "planner"), "inside an export")
    assert not (good / "planner").exists()
    # a run's checkpoint that is damaged (a full disk, a copy cut short): one line saying to
    # delete it, and the run folder as it was
    run = tmp_path / "run"
    (run / "checkpoint").mkdir(parents=True)
    (run / "checkpoint" / "state.pt").write_bytes(b"PK\x03\x04 cut short")
    proc = run_cli("train", "planner", "--data", good, "--out", run, "--steps", "1",
                   "--vae-steps", "1")
    assert_one_error(proc, str(run / "checkpoint" / "state.pt"), "cannot read the checkpoint")
    assert sorted(p.name for p in run.rglob("*")) == ["checkpoint", "state.pt"]
