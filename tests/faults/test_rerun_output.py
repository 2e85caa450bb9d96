"""`ventura-viz log` where the output cannot be written: a folder, a file in the way, a
read-only or full disk, a kill. One clear line, no traceback, no hang, nothing half-written."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from fault_helpers import VENTURA, assert_one_error
from helpers import run_cli


def _leftovers(folder) -> list:
    return [p.name for p in folder.rglob("*") if p.name.startswith(".rrd-")]


def _logging(ws, episodes_dir, out) -> subprocess.Popen:
    """`log` of the longest sample recording with every crumb (a slow write), returned once
    its temp file is there."""
    rec = max(episodes_dir.glob("*.mcap"), key=lambda p: p.stat().st_size)
    proc = subprocess.Popen([str(VENTURA), "log", str(rec), "-w", str(ws.root), "-o", str(out),
                             "--all-crumbs", "--crumb-trails", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not _leftovers(out.parent) and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "logging ended before the test could step in"
    return proc


def test_outputs_that_cannot_be_written_fail_before_any_work(labelled_workspace, episodes_dir,
                                                             tmp_path, small_disk):
    ws = labelled_workspace
    rec = sorted(episodes_dir.glob("*.mcap"))[0]
    (tmp_path / "a_folder.rrd").mkdir()
    proc = run_cli("log", rec, "-w", ws.root, "-o", tmp_path / "a_folder.rrd")
    assert_one_error(proc, "a_folder.rrd", "is a folder")
    (tmp_path / "a_file").write_text("x")
    proc = run_cli("log", rec, "-w", ws.root, "-o", tmp_path / "a_file" / "x.rrd")
    assert_one_error(proc, f"{tmp_path / 'a_file'}: is a file, where a folder is needed (for "
                           f"{tmp_path / 'a_file' / 'x.rrd'})")
    proc = run_cli("log", rec, "-w", ws.root, "--headless", "--serve")
    assert_one_error(proc, "--headless")
    ro = small_disk(1)
    subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
    proc = run_cli("log", rec, "-w", ws.root, "-o", ro / "x.rrd")
    assert_one_error(proc, str(ro), "read-only file system")
    full = small_disk(0.3)   # less than the logger needs to go on
    proc = run_cli("log", rec, "-w", ws.root, "-o", full / "x.rrd", timeout=120)
    assert_one_error(proc, "x.rrd", "no space left")
    assert os.listdir(full) == [] and not _leftovers(tmp_path)


def test_a_disk_filling_up_mid_write_is_an_error_not_a_hang(labelled_workspace, episodes_dir,
                                                           small_disk):
    """Another program fills the disk while the recording is written: one line, exit 2, the
    temp file gone, and no hang (rerun's file writer waits for ever once it hit ENOSPC)."""
    disk = small_disk(16)
    proc = _logging(labelled_workspace, episodes_dir, disk / "x.rrd")
    with open(disk / "filler.bin", "wb", buffering=0) as f:   # everything that is left
        try:
            while True:
                f.write(b"\0" * (1 << 20))
        except OSError:
            pass
    try:
        out_s, err = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        proc.kill()   # a hang is the failure; do not leave it running on the small disk
        proc.communicate()
        raise
    proc.stderr = err
    assert_one_error(proc, "x.rrd", "no space left")
    (disk / "filler.bin").unlink()
    assert os.listdir(disk) == []


def test_sigterm_while_writing_cleans_up_like_ctrl_c(labelled_workspace, episodes_dir,
                                                     tmp_path):
    out = tmp_path / "out" / "x.rrd"
    for _ in range(3):
        proc = _logging(labelled_workspace, episodes_dir, out)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        if proc.returncode != 0:
            break
        # Under load the signal can land once the recording is already in place; the job is
        # done then and ends with its own status (by design). Only a signal mid-write is the
        # case under test: that one is tried again.
        assert out.exists() and not _leftovers(tmp_path), err
        out.unlink()
    assert proc.returncode == 143, err
    assert "ventura-viz: terminated" in err and "Traceback" not in err
    assert not out.exists() and not _leftovers(tmp_path)


def test_stdout_only_leaves_no_temp_folder_when_it_fails(tmp_path):
    """`--no-labels --stdout` writes through a temp folder of its own: gone also when the
    recording cannot be read."""
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a recording")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.run(["bash", "-c", "set -o pipefail; \"$0\" log \"$1\" --no-labels "
                           "--stdout | cat > /dev/null", str(VENTURA), str(bad)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert_one_error(proc, "bad.mcap")
    assert os.listdir(tmp) == []
