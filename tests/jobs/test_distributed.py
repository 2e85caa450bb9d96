"""Auto-labelling on a local Ray cluster: the same labels as the serial run, pieces of a long
recording included; a worker killed mid-task is retried; bad addresses are refused clearly."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import run_cli
from ventura_viz.store import Workspace
from ventura_viz.store.digest import label_digest

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def serial_digest(_labelled_template):
    ws = Workspace(_labelled_template)
    try:
        return label_digest(ws.store)
    finally:
        ws.store.close()


def test_ray_run_equals_serial_run_and_a_killed_worker_is_retried(episodes_dir, serial_digest,
                                                                   tmp_path):
    exe = Path(sys.executable).with_name("ventura-viz")
    ws = tmp_path / "ws"
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)  # the magic, then nothing readable
    # 141, 154 and 232 frames, tracking windows of 100, pieces of 2 windows: the first two
    # episodes are one task each, the third two (200 + 32 frames).
    proc = subprocess.Popen([str(exe), "autolabel", str(episodes_dir), str(bad), "--workspace",
                             str(ws), "--ray", "local", "--jobs", "2", "--piece-frames", "200"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # A worker is killed in the middle of one of the first two tasks (141 and 154 frames):
    # once it has its recording open, which its task does right after it told the driver it
    # started. Not some fixed time after the worker was first seen labelling: a task first
    # imports the labeller (seconds on a loaded machine) and waits for the progress counter,
    # and a worker killed then is retried without the driver knowing (CI, under load).
    killed, start = None, None
    seen: dict[int, float] = {}   # worker pid -> when it was first seen reading a recording
    deadline = time.time() + 240
    while killed is None and proc.poll() is None and time.time() < deadline:
        out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            pid, _, args = line.strip().partition(" ")
            if args.strip() == "ray::label_piece" and _reads_one_of(int(pid), episodes_dir):
                now = time.time()
                start = start or now
                first = seen.setdefault(int(pid), now)
                if first - start < 0.5 and now - first > 0.3:   # a first task, labelling
                    os.kill(int(pid), signal.SIGKILL)
                    killed = int(pid)
                    break
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, "no labelling task was seen running"
    assert proc.returncode == 2, stderr        # the broken file is reported ...
    assert "broken.mcap" in stderr and "Traceback" not in stderr
    assert "ran again after their worker died" in stdout, stdout
    for p in episodes_dir.glob("*.mcap"):      # ... the others labelled as the serial run does
        assert p.name in stdout and "labelled" in stdout
    assert label_digest(Workspace(ws).store) == serial_digest


def _reads_one_of(pid: int, folder: Path) -> bool:
    """Has process `pid` a recording of `folder` open?"""
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return False
    for fd in fds:
        try:
            target = Path(os.readlink(fd))
        except OSError:
            continue
        if target.parent == Path(folder).resolve() and target.suffix == ".mcap":
            return True
    return False


@pytest.mark.parametrize("address", ["sample_data", "localhost", "host:port"])
def test_bad_ray_address_is_refused_before_any_work(address, tmp_path):
    proc = run_cli("autolabel", tmp_path, "--workspace", tmp_path / "ws", "--ray", address)
    assert proc.returncode == 2
    assert "--ray" in proc.stderr and "HOST:PORT" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "ws").exists()


def test_ray_taking_the_only_recording_and_an_empty_address_are_explained(tmp_path):
    ep = tmp_path / "ep.mcap"
    ep.write_bytes(b"")
    proc = run_cli("autolabel", "--ray", ep, "--workspace", tmp_path / "ws")
    assert proc.returncode == 2 and "put --ray after the recordings" in proc.stderr, proc.stderr
    proc = run_cli("autolabel", ep, "--workspace", tmp_path / "ws", "--ray", "")
    assert proc.returncode == 2 and "HOST:PORT" in proc.stderr, proc.stderr
    assert not (tmp_path / "ws").exists()


def test_an_unreachable_cluster_is_an_error_not_a_hang(tmp_path):
    import socket

    with socket.socket() as s:      # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = tmp_path / "ep.mcap"
    ep.write_bytes(b"")
    t0 = time.monotonic()
    proc = run_cli("autolabel", ep, "--workspace", tmp_path / "ws", "--ray",
                   f"127.0.0.1:{port}", timeout=120)
    assert proc.returncode == 2 and "cannot reach the Ray cluster" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and time.monotonic() - t0 < 60


def test_piece_frames_needs_ray(tmp_path):
    proc = run_cli("autolabel", tmp_path, "--workspace", tmp_path / "ws", "--piece-frames", "50")
    assert proc.returncode == 2 and "--piece-frames needs --ray" in proc.stderr
    shutil.rmtree(tmp_path / "ws", ignore_errors=True)


def test_ctrl_c_cancels_the_tasks_and_leaves_the_store_consistent(episodes_dir, serial_digest,
                                                                  tmp_path):
    import sqlite3

    from faults.fault_helpers import start_cli

    ws = tmp_path / "ws"
    one = tmp_path / "one"
    one.mkdir()
    name = sorted(p.name for p in episodes_dir.glob("*.mcap"))[-1]   # the longest: 3 pieces
    (one / name).symlink_to(episodes_dir / name)
    proc = start_cli("autolabel", one, "-w", ws, "--ray", "--jobs", "2",
                     "--piece-frames", "100", start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:   # wait until tasks run
        out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
        if "ray::label_piece" in out:
            break
        time.sleep(0.1)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)   # what Ctrl-C sends: the whole process group
    t0 = time.time()
    proc.communicate(timeout=120)
    assert time.time() - t0 < 30, "Ctrl-C waited for the tasks"
    assert proc.returncode == 130
    conn = sqlite3.connect(ws / "labels.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    # Nothing half-written is visible, and the next (serial) run finishes the job.
    run_cli("autolabel", one, "-w", ws, check=True)
    got = label_digest(Workspace(ws).store)[name]
    # (captions: variants are seeded by the recording's id, 1 here, 3 in the serial workspace)
    for part in ("crumbs", "masks", "waypoints"):
        assert got[part] == serial_digest[name][part], part
