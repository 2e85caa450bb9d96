"""Regression tests for the ways one action used to lose data (each failed on the old code)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import sqlite3
import time

import numpy as np
import pytest

from fault_helpers import assert_one_error, kill_after, start_cli
from helpers import run_cli
from ventura_viz.store import Workspace


def _first(ws):
    return sorted(ws.store.recordings(), key=lambda r: r.name)[0]


def _busy_frame(crumbs, frames):
    """A frame that sees many crumbs, and a rectangle around some of them."""
    f = max(range(frames), key=lambda f: len(crumbs.at_frame(f)[0]))
    _, pos = crumbs.at_frame(f)
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    mid = (lo + hi) / 2
    return f, (float(lo[0]) - 1, float(lo[1]) - 1, float(mid[0]), float(hi[1]) + 1)


def test_deleting_crumbs_keeps_every_track_and_undo_restores_them(labelled_workspace):
    ws = labelled_workspace
    row = _first(ws)
    before = ws.store.latest_track_set(row.id)
    shape = before.crumbs.tracks.shape
    f, rect = _busy_frame(before.crumbs, row.frames)
    out = ws.store.delete_crumbs_in_rect(row.id, f, rect)
    assert out["deleted"] > 0 and out["refit_frames"] > 0
    after = ws.store.latest_track_set(row.id)
    assert after.id == before.id and after.crumbs.tracks.shape == shape  # not (0, 1, 2)
    assert int(after.crumbs.disabled.sum()) == int(before.crumbs.disabled.sum()) + out["deleted"]
    got = ws.store.undo(row.id)
    assert got["action"] == "delete crumbs and refit" and f in got["frames"]
    restored = ws.store.latest_track_set(row.id)
    np.testing.assert_array_equal(restored.crumbs.disabled, before.crumbs.disabled)
    np.testing.assert_array_equal(restored.crumbs.tracks, before.crumbs.tracks)
    assert ws.store.has_track_set(row.id)


def test_crumb_cli_verbs(labelled_workspace, tmp_path):
    ws = labelled_workspace
    row = _first(ws)
    crumbs = ws.store.latest_track_set(row.id).crumbs
    f, rect = _busy_frame(crumbs, row.frames)
    ws.store.close()
    root = ws.root
    counts = json.loads(run_cli("workspace", "crumbs", "-w", root, row.name, "--frame", f,
                                "--json", check=True).stdout)
    assert counts["crumbs"] == len(crumbs.seed_frame) and counts["visible_at_frame"] > 0
    assert counts["frames_with_crumbs"] > row.frames // 2
    deleted = json.loads(run_cli("workspace", "delete-crumbs", "-w", root, row.name, "--frame", f,
                                 "--rect", *rect, "--json", check=True).stdout)
    assert deleted["deleted"] > 0 and deleted["refit_frames"] > 0
    again = json.loads(run_cli("workspace", "crumbs", "-w", root, row.name, "--json",
                               check=True).stdout)
    assert again["crumbs"] == counts["crumbs"]
    assert again["enabled"] == counts["enabled"] - deleted["deleted"]
    # the recording still logs to Rerun (it failed with a traceback when the tracks were gone)
    run_cli("log", row.path, "-w", root, "-o", tmp_path / "after.rrd", check=True)
    undone = json.loads(run_cli("workspace", "undo", "-w", root, row.name, "--json",
                                check=True).stdout)
    assert undone["action"] == "delete crumbs and refit" and f in undone["frames"]
    assert json.loads(run_cli("workspace", "crumbs", "-w", root, row.name, "--json",
                              check=True).stdout)["enabled"] == counts["enabled"]
    redone = json.loads(run_cli("workspace", "redo", "-w", root, row.name, "--json",
                                check=True).stdout)
    assert redone["action"] == "delete crumbs and refit"
    nothing = run_cli("workspace", "redo", "-w", root, row.name, check=True).stdout
    assert "nothing to redo" in nothing
    assert_one_error(run_cli("workspace", "delete-crumbs", "-w", root, row.name, "--frame",
                             row.frames + 5, "--rect", 0, 0, 10, 10), "outside")


def test_export_never_replaces_what_is_not_an_export(labelled_workspace, tmp_path):
    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 20, "accepted")
    first = run_cli("export", "-w", ws.root, "--out", ws.exports_dir / "first-ok", check=True)
    assert "exported" in first.stdout
    beside = tmp_path / "beside.txt"
    beside.write_text("keep me")
    other = tmp_path / "my_data"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    a_file = tmp_path / "file.bin"
    a_file.write_bytes(b"x")
    for out, why in ((ws.root, "contain the workspace"), (tmp_path, "contain the workspace"),
                     (ws.exports_dir, "exports folder itself"),
                     (ws.exports_dir / "first-ok" / "..", "exports folder itself"),
                     (other, "not a ventura-viz export"), (a_file, "not a folder")):
        assert_one_error(run_cli("export", "-w", ws.root, "--out", out, "--overwrite"), why)
        assert (ws.root / "labels.sqlite").exists() and beside.read_text() == "keep me"
        assert (other / "notes.txt").read_text() == "mine" and a_file.read_bytes() == b"x"
        assert (ws.exports_dir / "first-ok" / "dataset.json").exists()
    holder = tmp_path / "holder"
    shutil.copytree(ws.exports_dir, holder)
    shutil.copy(ws.exports_dir / "first-ok" / "dataset.json", holder / "dataset.json")
    assert_one_error(run_cli("export", "-w", ws.root, "--out", holder, "--overwrite"),
                     "holds other exports")
    assert (holder / "first-ok" / "dataset.json").exists()
    # replacing a previous export is what --overwrite is for
    again = run_cli("export", "-w", ws.root, "--out", ws.exports_dir / "first-ok", "--overwrite",
                    check=True)
    assert "exported" in again.stdout


def test_app_export_names_cannot_replace_the_exports_folder(labelled_workspace):
    from ventura_viz.errors import VenturaError
    from ventura_viz.datasets.export import ExportOptions, export_dataset

    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 20, "accepted")
    export_dataset(ws, ws.inside("first-ok", ws.exports_dir), ExportOptions())
    for name in (".", "first-ok/.."):
        with pytest.raises(VenturaError, match="exports folder itself"):
            export_dataset(ws, ws.inside(name, ws.exports_dir), ExportOptions(), overwrite=True)
    assert (ws.exports_dir / "first-ok" / "dataset.json").exists()
    with pytest.raises(VenturaError, match="too long"):
        export_dataset(ws, ws.exports_dir / ("x" * 300), ExportOptions())


def _auto_masks(db):
    conn = sqlite3.connect(db)
    rows = dict(((r, f), png) for r, f, png in conn.execute(
        "SELECT recording_id, frame, png FROM masks WHERE provenance = 'auto'"))
    conn.close()
    return rows


@pytest.mark.parametrize("seed,sig", [(1, signal.SIGKILL), (3, signal.SIGINT)])
def test_interrupted_force_relabel_loses_nothing(labelled_workspace, episodes_dir, seed, sig):
    ws = labelled_workspace
    db = ws.root / "labels.sqlite"
    ws.store.close()
    before = _auto_masks(db)
    assert len(before) > 200
    rng = random.Random(seed)
    proc = start_cli("autolabel", episodes_dir, "-w", ws.root, "--force")
    killed = kill_after(proc, rng.uniform(2.5, 7.0), sig)
    if not killed:
        pytest.skip("the relabel finished before the kill")
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    after = _auto_masks(db)
    # every recording keeps a complete label set: the old one, or a new run that switched over
    assert set(after) == set(before)
    w = Workspace(ws.root)
    for row in w.store.recordings():
        assert w.store.has_track_set(row.id)
    plain = run_cli("autolabel", episodes_dir, "-w", ws.root, check=True)
    assert "skipped" in plain.stdout
    redo = run_cli("autolabel", episodes_dir, "-w", ws.root, "--force", check=True)
    assert "discarded" in redo.stdout or "relabelled" in redo.stdout or "labelled" in redo.stdout
    assert set(_auto_masks(db)) == set(before)
    assert not sqlite3.connect(db).execute("SELECT COUNT(*) FROM staged_masks").fetchone()[0]


def test_relabel_drops_undo_entries_of_the_old_crumbs(labelled_workspace, episodes_dir):
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    ws = labelled_workspace
    row = _first(ws)
    crumbs = ws.store.latest_track_set(row.id).crumbs
    f, rect = _busy_frame(crumbs, row.frames)
    assert ws.store.delete_crumbs_in_rect(row.id, f, rect)["deleted"] > 0
    ws.store.add_caption(row.id, "a caption a person wrote", 0, 5)
    ws.store.undo(row.id)  # the caption, so the redo stack holds it
    res = autolabel_recording(ws, row.path, AutolabelConfig(), force=True)
    assert any("can no longer be undone" in w for w in res.warnings)
    fresh = {fr: ws.store.get_mask(row.id, fr, "auto")[0].copy() for fr in range(row.frames)
             if ws.store.get_mask(row.id, fr, "auto") is not None}
    assert ws.store.redo(row.id)["action"] == "add caption"  # unrelated history survives
    ws.store.undo(row.id)
    assert ws.store.undo(row.id) is None  # the crumb deletion of the old run is gone
    for fr, m in fresh.items():
        np.testing.assert_array_equal(ws.store.get_mask(row.id, fr, "auto")[0], m)
    assert not ws.store.latest_track_set(row.id).crumbs.disabled.all()


def _runs_in_rrd(folder):
    """Planner runs Rerun reads from the folder (one TextLog row each)."""
    from rerun.chunk import RrdReader

    n = 0
    for path in sorted(folder.glob("*.rrd")):
        df = RrdReader(path).stream().collect().reader(index="run",
                                                       contents=["/**"]).to_pandas()
        n += int(df["/log:TextLog:text"].notna().sum())
    return n


def test_planner_runs_are_kept_and_added_without_rewriting(labelled_workspace):
    from ventura_viz.rerun_log import append_planner_run

    ws = labelled_workspace
    row = _first(ws)
    rec = ws.open_recording(row.id)
    folder = ws.rerun_dir / "planner_runs"
    h, w = rec.frame(0).shape[:2]

    def run(k):
        lik = np.zeros((h, w), np.float32)
        lik[h // 2:, w // 3: 2 * w // 3] = 0.25 * (k + 1)
        return {"instruction": f"go to the cone {k}", "image": rec.frame(k), "likelihood": lik,
                "mask": lik > 0.1, "waypoints": np.c_[np.arange(1, 9) * 0.4, np.zeros((8, 2))],
                "ms": 12.0, "steps": 4, "guidance": 5.0}

    written = {}
    for k in range(2):  # two "app sessions": a new store each time
        store = Workspace(ws.root).store
        r = run(k)
        rid = store.add_planner_run(row.id, 3, instruction=r["instruction"],
                                    settings={"steps": 4, "guidance": 5.0}, mask=r["mask"],
                                    likelihood=r["likelihood"], waypoints=r["waypoints"], ms=12)
        before = {p.name: p.read_bytes() for p in folder.glob("*.rrd")} if folder.exists() else {}
        written[rid] = append_planner_run(folder, r, index=rid, title=r["instruction"], rec=rec)
        for name, data in before.items():
            assert (folder / name).read_bytes() == data  # earlier runs are not rewritten
        store.close()
    runs = Workspace(ws.root).store.planner_runs(row.id, 3)
    assert [r["instruction"] for r in runs] == ["go to the cone 0", "go to the cone 1"]
    assert runs[1]["settings"]["guidance"] == 5.0 and runs[1]["waypoints"].shape == (8, 3)
    assert abs(float(runs[1]["likelihood"].max()) - 0.5) < 1e-3
    assert _runs_in_rrd(folder) == 2
    # a run killed while writing leaves only a temp file; the next run removes it
    stale = folder / f".rrd-0123456789ab.{2 ** 22 + 17}.partial"
    stale.write_bytes(b"\x00half-written")
    append_planner_run(folder, run(2), index=99, title="third", rec=rec)
    assert not stale.exists() and _runs_in_rrd(folder) == 3


def test_interrupted_overwrite_export_is_recovered(labelled_workspace):
    from ventura_viz.datasets.export import VALIDATED_MARK, ExportOptions, export_dataset

    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 30, "accepted")
    out = ws.exports_dir / "ds"
    export_dataset(ws, out, ExportOptions())
    dead = 2 ** 22 + 17  # a pid that is not running
    # killed between the renames: old moved aside, the new build not yet validated
    out.rename(out.with_name(f".ds.old-{dead}"))
    (out.parent / f".ds.{dead}.abc.partial").mkdir()
    res = export_dataset(ws, ws.exports_dir / "other", ExportOptions())
    # leftovers of another name are not touched (and not mentioned among the notes)
    assert not any("interrupted" in n for n in res.notes) and not out.exists()
    from ventura_viz.datasets.export import recover_interrupted

    notes = recover_interrupted(out)
    assert out.exists() and (out / "dataset.json").exists()
    assert any("restored the previous ds" in n for n in notes)
    assert any("unfinished export" in n for n in notes)
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".ds.")] == []
    # killed after the new build was checked: it is published, the old copy removed
    out.rename(out.with_name(f".ds.old-{dead}"))
    ready = out.parent / f".ds.{dead}.def.partial"
    shutil.copytree(out.with_name(f".ds.old-{dead}"), ready)
    (ready / VALIDATED_MARK).touch()
    res = export_dataset(ws, out, ExportOptions(), overwrite=True)
    assert any("published ds" in n for n in res.notes)
    assert any("old copy" in n for n in res.notes)
    assert not (out / VALIDATED_MARK).exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".ds.")] == []


def test_killed_overwrite_exports_always_leave_one_export(labelled_workspace):
    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 60, "accepted")
    out = ws.exports_dir / "ds"
    run_cli("export", "-w", ws.root, "--out", out, check=True)
    ws.store.close()
    rng = random.Random(7)
    for _ in range(3):
        proc = start_cli("export", "-w", ws.root, "--out", out, "--overwrite")
        kill_after(proc, rng.uniform(1.0, 3.5))
        proc = run_cli("export", "-w", ws.root, "--out", out, "--overwrite", check=True)
        assert (out / "dataset.json").exists()
        assert [p.name for p in out.parent.iterdir() if p.name.startswith(".ds.")] == []
    assert json.loads((out / "dataset.json").read_text())["samples"] > 0
    assert os.listdir(ws.exports_dir) == ["ds"]


def test_two_relabels_of_one_recording_never_mix(labelled_workspace, episodes_dir):
    """A second `autolabel --force` of a recording another run is labelling refuses (it
    used to drop the live run's staged labels and both ended with masks missing)."""
    ws = labelled_workspace
    row = _first(ws)
    ws.store.close()
    path = row.path
    first = start_cli("autolabel", path, "-w", ws.root, "--force")
    time.sleep(1.5)
    second = run_cli("autolabel", path, "-w", ws.root, "--force")
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    if second.returncode != 0:
        assert "another run is labelling this recording" in second.stderr
    store = Workspace(ws.root).store
    assert len(store.mask_table(row.id)["auto"]) == row.frames
    assert len(store.waypoint_frames(row.id)) == row.frames
    conn = sqlite3.connect(ws.root / "labels.sqlite")
    assert conn.execute("SELECT COUNT(*) FROM staged_masks").fetchone()[0] == 0
    assert conn.execute("SELECT COUNT(*) FROM track_sets WHERE recording_id = ?",
                        (row.id,)).fetchone()[0] == 1


def test_a_changed_file_is_not_taken_for_the_recording(labelled_workspace, episodes_dir,
                                                       tmp_path):
    import shutil as sh

    ws = labelled_workspace
    rows = sorted(ws.store.recordings(), key=lambda r: r.name)
    copy = tmp_path / "a.mcap"
    sh.copy(rows[0].path, copy)
    rid = ws.store.register_recording(copy).id      # the same content: relinked
    assert rid == rows[0].id
    ws.store.set_review(rid, 0, rows[0].frames - 1, "accepted")
    sh.copy(rows[1].path, copy)                      # another drive under the same name
    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "ds")
    assert_one_error(proc, "content changed")
    assert not (tmp_path / "ds").exists()


def test_same_file_names_in_two_folders_stay_apart(episodes_dir, tmp_path):
    import shutil as sh

    import pyarrow.parquet as pq

    src = sorted(episodes_dir.glob("*.mcap"))
    for folder, ep in (("a", src[0]), ("b", src[1])):
        (tmp_path / folder).mkdir()
        sh.copy(ep, tmp_path / folder / "ep.mcap")
    ws_dir = tmp_path / "ws"
    run_cli("autolabel", tmp_path / "a" / "ep.mcap", tmp_path / "b" / "ep.mcap", "-w", ws_dir,
            check=True)
    names = sorted(r.name for r in Workspace(ws_dir).store.recordings())
    assert names == ["ep (b).mcap", "ep.mcap"]
    run_cli("workspace", "review", "-w", ws_dir, "ep.mcap", "ep (b).mcap", "--frames", "0:20",
            check=True)
    run_cli("export", "-w", ws_dir, "--out", tmp_path / "ds", "--status", "accepted",
            "--mask-source", "ground_truth", check=True)
    rows = pq.read_table(tmp_path / "ds" / "samples.parquet").to_pylist()
    assert len({r["image_path"] for r in rows}) == len(rows) == 42


def test_ctrl_c_stops_parallel_autolabel_promptly(episodes_dir, tmp_path):
    proc = start_cli("autolabel", episodes_dir, "-w", tmp_path / "ws", "--jobs", "2",
                     start_new_session=True)
    time.sleep(3.0)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole process group
    t0 = time.time()
    proc.communicate(timeout=120)
    assert time.time() - t0 < 15, "Ctrl-C waited for the queued recordings"
    assert proc.returncode == 130
    conn = sqlite3.connect(tmp_path / "ws" / "labels.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_export_targets_a_user_prepared_or_shared_folder(labelled_workspace, tmp_path):
    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 20, "accepted")
    ws.store.close()
    made = tmp_path / "prepared"
    made.mkdir()  # an empty folder made for the export is used
    run_cli("export", "-w", ws.root, "--out", made, check=True)
    assert (made / "dataset.json").exists()
    umask = os.umask(0)
    os.umask(umask)
    assert made.stat().st_mode & 0o777 == 0o777 & ~umask  # as shareable as any new folder
    link = tmp_path / "link"
    link.symlink_to(made)
    assert_one_error(run_cli("export", "-w", ws.root, "--out", link, "--overwrite"),
                     "symbolic link")
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("x")
    assert_one_error(run_cli("export", "-w", ws.root, "--out", other), "not a ventura-viz export")
    nan = run_cli("export", "-w", ws.root, "--out", tmp_path / "n", "--split", "nan", "1", "0")
    assert nan.returncode == 2 and "Traceback" not in nan.stderr
    assert "argument --split: 'nan': must be a finite number" in nan.stderr


def test_export_never_lands_among_the_workspace_files(labelled_workspace):
    ws = labelled_workspace
    ws.store.set_review(_first(ws).id, 0, 20, "accepted")
    ws.store.close()
    for inside in ("backups", "rerun", "models", "backups/x"):
        assert_one_error(run_cli("export", "-w", ws.root, "--out", ws.root / inside),
                         "inside the workspace but not under its exports/")
    run_cli("export", "-w", ws.root, "--out", ws.root / "exports" / "ok", check=True)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_a_finished_job_winds_down_keeps_its_status(episodes_dir, tmp_path, sig):
    """Ctrl-C just after a job finished, while the interpreter joins its threads (a process
    pool's, in `export --jobs 2`), printed a threading traceback or ended the process by the
    signal (status -2) after a complete export. Now the finished job's status stands. The
    joined thread here is one that sleeps, started before the command runs."""
    import subprocess
    import sys

    script = tmp_path / "slow_exit.py"
    script.write_text("import sys, threading, time\n"
                      "threading.Thread(target=time.sleep, args=(6,)).start()\n"
                      "from ventura_viz.commands import main\n"
                      "sys.exit(main(sys.argv[1:]))\n")
    mcap = sorted(episodes_dir.glob("*.mcap"))[0]
    proc = subprocess.Popen([sys.executable, str(script), "info", str(mcap)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline()        # the job has printed: it is done or nearly
    time.sleep(1.5)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, (proc.returncode, err)
    assert "Traceback" not in err
