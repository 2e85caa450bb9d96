"""The app's server: an access token off loopback, children ended with the app."""

from __future__ import annotations

import os
import signal
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from browser_helpers import AppProcess, Page

pytestmark = pytest.mark.browser

VIEWPORT = {"width": 1400, "height": 850}


def _status(url: str, cookie: str | None = None) -> int:
    req = urllib.request.Request(url, headers={"Cookie": cookie} if cookie else {})
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def _listening(pid: int) -> list[tuple[str, int]]:
    """The TCP (IPv4 and IPv6) addresses a process listens on."""
    import socket

    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:   # LISTEN
                host, port = f[1].split(":")
                raw = bytes.fromhex(host)
                if family == socket.AF_INET:
                    raw = raw[::-1]
                else:
                    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                out.append((socket.inet_ntop(family, raw), int(port, 16)))
    return out


def _listening_ports(pid: int) -> set[int]:
    """TCP ports the process listens on."""
    return {port for _, port in _listening(pid)}


def test_off_loopback_the_app_needs_its_token(labelled_workspace, browser):
    app = AppProcess(labelled_workspace.root, extra=["--host", "0.0.0.0", "--token",
                                                     "s3cret-token"]).start()
    try:
        assert "?token=s3cret-token" in app.url
        # one port, and it is the gated one: no open loopback port beside it
        assert _listening_ports(app.proc.pid) == {app.port}
        base = f"http://127.0.0.1:{app.port}/"
        assert _status(base) == 403
        assert _status(base + "?token=wrong") == 403
        assert _status(base, cookie="ventura_token=wrong") == 403
        assert _status(base, cookie="ventura_token=s3cret-token") == 200
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(base)
        assert "access token" in page.content()
        # the websocket is gated too
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://127.0.0.1:{app.port}/", subprotocols=["viser-v1"], open_timeout=10)
        assert refused.value.response.status_code == 403
        ui = Page(page)
        ui.goto(base + "?token=s3cret-token")  # the GUI comes up through the gate's websocket
        assert "token" not in page.url  # the token moved into a cookie
        ui.wait_text_input("Shown", "frame 0 /")
        # The Rerun viewer stays on loopback (it has no token): the panel says how to reach it
        # from another machine, with the ports this viewer and its files use
        from urllib.parse import parse_qs, urlparse

        link = urlparse(open_rerun_viewer_link(page, app.url))
        files = urlparse(parse_qs(link.query)["url"][0])
        text = page.inner_text("body")
        assert (f"ssh -L {link.port}:127.0.0.1:{link.port} -L {files.port}:127.0.0.1:"
                f"{files.port} USER@APP-MACHINE") in text, text[-2000:]
        page.close()
    finally:
        app.stop()


def _descendants(pid: int) -> list[int]:
    """Every process below `pid` (children, grandchildren, ...)."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [k for k, v in parent.items() if v == p]
        out += kids
        frontier += kids
    return out


def _running(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return False


def test_a_taken_port_is_an_error(labelled_workspace):
    import socket

    from helpers import run_cli

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = run_cli("app", "-w", labelled_workspace.root, "--no-autolabel", "--port", port,
                       timeout=60)
    assert proc.returncode == 2 and "choose another --port" in proc.stderr
    # a port out of range, a host that is no address of this machine: one line each (review:
    # an OverflowError traceback, and the host's fault blamed on the port)
    proc = run_cli("app", "-w", labelled_workspace.root, "--no-autolabel", "--port", "99999")
    assert proc.returncode == 2 and "0 to 65535" in proc.stderr
    assert "Traceback" not in proc.stderr
    for host in ("256.1.1.1", "nosuchhost.invalid", "192.0.2.1"):
        proc = run_cli("app", "-w", labelled_workspace.root, "--no-autolabel", "--host", host,
                       "--token", "t" * 32, timeout=60)
        assert proc.returncode == 2 and "not an address of this machine" in proc.stderr, \
            proc.stderr
        assert "--port" not in proc.stderr.splitlines()[-1]


def test_a_refused_start_leaves_no_new_workspace(labelled_workspace, tmp_path):
    """Review: `app BAD.mcap -w NEW` refused the file but left NEW/labels.sqlite behind. A new
    (or empty) workspace folder is left as it was; an existing one keeps its labels."""
    import socket

    from helpers import run_cli

    bad = tmp_path / "BAD.mcap"
    bad.write_bytes(b"not an mcap file at all")
    proc = run_cli("app", bad, "-w", tmp_path / "NEW", "--port", "0", timeout=60)
    assert proc.returncode == 2 and "not an MCAP file" in proc.stderr
    assert not (tmp_path / "NEW").exists()
    (tmp_path / "EMPTY").mkdir()
    proc = run_cli("app", bad, "-w", tmp_path / "EMPTY", "--port", "0", timeout=60)
    assert proc.returncode == 2 and list((tmp_path / "EMPTY").iterdir()) == []
    with socket.socket() as s:   # refused after the workspace was made: the port is taken
        s.bind(("127.0.0.1", 0))
        s.listen()
        proc = run_cli("app", "-w", tmp_path / "NEW2", "--port", s.getsockname()[1],
                       timeout=60)
    assert proc.returncode == 2 and not (tmp_path / "NEW2").exists()
    before = labelled_workspace.store.recordings()
    proc = run_cli("app", bad, "-w", labelled_workspace.root, "--port", "0", timeout=60)
    assert proc.returncode == 2 and (labelled_workspace.root / "labels.sqlite").exists()
    assert [r.id for r in labelled_workspace.store.recordings()] == [r.id for r in before]


def open_rerun_viewer_link(page, app_url: str) -> str:
    """In the app: Export tab, write the .rrd and wait for the viewer's link; returns it."""
    ui = Page(page)
    ui.goto(app_url)
    ui.tab("Export")
    page.get_by_role("button", name="Write .rrd and open the viewer").click()
    ui.wait_text_input("File", ".rrd", timeout=120)
    link = page.get_by_role("link", name="Open the Rerun viewer")
    link.wait_for(timeout=30_000)
    return link.get_attribute("href")


# SIGTERM's case is also test_the_rerun_viewer_shows_the_recording's end (nothing serves after
# app.stop()); kill -9, which no handler sees, is the one that needs the parent-death signal.
@pytest.mark.parametrize("sig", [pytest.param(signal.SIGTERM, marks=pytest.mark.slow),
                                 signal.SIGKILL])
def test_the_rerun_viewer_ends_with_the_app(labelled_workspace, browser, sig):
    app = AppProcess(labelled_workspace.root).start()
    try:
        page = browser.new_page(viewport=VIEWPORT)
        open_rerun_viewer_link(page, app.url)
        deadline = time.time() + 20
        while time.time() < deadline and not _descendants(app.proc.pid):
            time.sleep(0.2)
        time.sleep(1.0)
        kids = _descendants(app.proc.pid)
        assert kids, "the viewer should run below the app"
        os.kill(app.proc.pid, sig)
        app.proc.wait(timeout=30)
        deadline = time.time() + 15
        while time.time() < deadline and any(_running(k) for k in kids):
            time.sleep(0.2)
        alive = [k for k in kids if _running(k)]
        for k in alive:  # do not leave them to slow down the rest of the suite
            os.kill(k, signal.SIGKILL)
        assert not alive, f"processes left running: {alive}"
    finally:
        app.stop()


BLOCK_MODEL_EXTRA = """
import sys


class _NotInstalled:
    \"\"\"As if the model extra were not installed: its packages cannot be found.\"\"\"

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "diffusers", "transformers", "accelerate"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _NotInstalled())
"""


def test_the_app_works_without_the_model_extra(labelled_workspace, browser, tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCK_MODEL_EXTRA)
    env = {**os.environ, "PYTHONPATH": str(site)}
    app = AppProcess(labelled_workspace.root, env=env).start()
    try:
        page = browser.new_page(viewport=VIEWPORT)
        ui = Page(page)
        ui.goto(app.url)
        ui.set_number("Frame", 5)
        ui.wait_text_input("Shown", "frame 5 /")   # browsing works
        ui.tab("Plan")
        deadline = time.time() + 15
        while time.time() < deadline and page.get_by_text("needs the `model` extra").count() == 0 \
                and page.get_by_text("needs the model extra").count() == 0:
            time.sleep(0.3)
        assert page.get_by_text("ventura-viz[model]", exact=False).count() >= 1
        assert app.proc.poll() is None
        page.close()
    finally:
        app.stop()


def test_the_rerun_viewer_shows_the_recording(labelled_workspace, browser):
    """The viewer the app opens shows the recording's data, not Rerun's empty welcome page: the
    link carries the data source, and the page draws the camera image (its sky colour covers a
    good part of the page once loaded)."""
    from urllib.parse import parse_qs, urlparse

    row = sorted(labelled_workspace.store.recordings(), key=lambda r: r.name)[0]
    rec = labelled_workspace.open_recording(row.id)
    sky = rec.frame(0)[:3].reshape(-1, 3).mean(axis=0)
    app = AppProcess(labelled_workspace.root).start()
    try:
        page = browser.new_page(viewport=VIEWPORT)
        url = open_rerun_viewer_link(page, app.url)
        parsed = urlparse(url)
        assert parsed.hostname == "127.0.0.1"
        source = parse_qs(parsed.query)["url"][0]
        # The page loads the file itself, over plain HTTP from the app: no gRPC server (which
        # kept a core busy for as long as it ran) and no child process.
        assert source.startswith("http://127.0.0.1:") and source.endswith(".rrd")
        with urllib.request.urlopen(source, timeout=30) as answer:
            served = answer.read()
            assert answer.headers["Access-Control-Allow-Origin"] == \
                f"http://127.0.0.1:{parsed.port}"
        rrd = labelled_workspace.rerun_dir / f"{row.file_stem}.rrd"
        assert served == rrd.read_bytes()
        # One process below the app, the viewer's page server, listening on loopback only
        # (rerun-sdk's in-process server would listen on every interface)
        kids = _descendants(app.proc.pid)
        assert len(kids) == 1
        assert _listening(kids[0]) == [("127.0.0.1", parsed.port)]
        viewer = browser.new_page(viewport={"width": 900, "height": 600})   # cheaper to render
        viewer.goto(url)
        import io

        import numpy as np
        from PIL import Image

        deadline, share = time.time() + 180, 0.0
        while time.time() < deadline and share < 0.01:
            time.sleep(3)
            try:   # a software-rendered WebGL page can be too busy to screenshot at once
                data = viewer.screenshot(timeout=60_000)
            except Exception:
                continue
            shot = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
            share = float((np.abs(shot.astype(float) - sky).sum(axis=2) < 25).mean())
        assert share >= 0.01, "the viewer should show the recording's camera image"
        # Another recording opened: the file and the link were the first one's (they stayed)
        ui = Page(page)
        other = sorted(labelled_workspace.store.recordings(), key=lambda r: r.name)[1]
        ui.tab("Browse")
        ui.choose("Recording", f"{other.id}: {other.name}")
        ui.tab("Export")
        deadline = time.time() + 20
        while time.time() < deadline and ui.value("File"):
            time.sleep(0.2)
        assert ui.value("File") == ""
        assert page.get_by_role("link", name="Open the Rerun viewer").count() == 0
        app.stop()   # nothing is left serving: the viewer and the files go with the app
        from ventura_viz.net import unreachable

        assert unreachable("127.0.0.1", parsed.port, 5) is not None
        assert unreachable("127.0.0.1", urlparse(source).port, 5) is not None
    finally:
        app.stop()


def test_sigterm_while_the_app_is_still_auto_labelling_exits_143(episodes_dir, tmp_path):
    """SIGTERM (and Ctrl-C) soon after start, with the background auto-labeller starting up
    on a new recording: the app leaves with 143 (130), not an abort (-6): at interpreter exit
    (`terminate called without an active exception`, 2 of 3 tries before), or from a handler
    that raised inside the main loop's Queue.get ("release unlocked lock", CI at stop 34)."""
    recording = sorted(Path(episodes_dir).glob("*.mcap"))[0]
    # 0.3 s: still importing the verbs, before the app's own handlers (review: a traceback)
    tries = [(signal.SIGTERM, 1.0, 143, "terminated"), (signal.SIGHUP, 0.3, 129, "terminated"),
             (signal.SIGINT, 2.0, 130, "interrupted"), (signal.SIGINT, 0.3, 130, "interrupted")]
    for attempt, (signum, wait_s, status, word) in enumerate(tries):
        app = AppProcess(tmp_path / f"ws{attempt}", paths=[recording]).start()
        try:
            time.sleep(wait_s)
            os.kill(app.proc.pid, signum)
            out = app.proc.stdout.read()
            assert app.proc.wait(timeout=30) == status, out[-2000:]
            assert "terminate called" not in out and "Traceback" not in out, out[-2000:]
            assert f"ventura-viz: {word}" in out, out[-2000:]
        finally:
            app.stop()


def test_recordings_moved_away_are_said_at_start_and_not_opened(episodes_dir, tmp_path, browser):
    """A workspace whose recordings moved: each missing one is a warning at start and is not
    opened (every tab failed with a traceback, opening the last one); with none left the app
    does not start, in one line; passing the new folder relinks them."""
    import shutil

    from helpers import run_cli

    data = tmp_path / "data"
    data.mkdir()
    for p in sorted(Path(episodes_dir).glob("*.mcap"))[:2]:
        shutil.copy(p, data / p.name)
    ws = tmp_path / "ws"
    run_cli("workspace", "add", "-w", ws, data, check=True)
    first, second = sorted(data.glob("*.mcap"))
    away = tmp_path / "away"
    away.mkdir()
    first.rename(away / first.name)
    app = AppProcess(ws, extra=["--no-autolabel"]).start()
    try:
        said = "".join(app.startup_lines)
        assert "warning:" in said and f"recording {first.name!r} is no longer at" in said, said
        page = browser.new_page()
        Page(page).goto(app.url)      # the tab is built, on the recording still there
        assert second.stem in page.content()
        assert "could not set up" not in page.content()
        page.close()
    finally:
        app.stop()
    second.rename(away / second.name)
    proc = run_cli("app", "-w", ws, "--no-autolabel", "--port", "0", timeout=60)
    assert proc.returncode == 2 and "none of the workspace's 2 recordings" in proc.stderr
    assert "Traceback" not in proc.stderr
    app = AppProcess(ws, paths=[away], extra=["--no-autolabel"]).start()   # relinked
    try:
        assert "warning" not in "".join(app.startup_lines)
    finally:
        app.stop()


def test_a_relaunch_without_paths_labels_what_was_left_unlabelled(episodes_dir, make_ros2_mcap,
                                                                  tmp_path):
    """Recordings of the workspace without labels (added, or an app stopped before it got to
    them) are labelled by the next app started on the workspace, with no paths given; once
    labelled, a later start leaves them alone."""
    from helpers import run_cli
    from ventura_viz.store import Workspace

    recording = sorted(Path(episodes_dir).glob("*.mcap"))[0]
    short = make_ros2_mcap(n=5)   # refused by the labeller: said, not tried at every start
    ws = tmp_path / "ws"
    run_cli("workspace", "add", "-w", ws, recording, short, check=True)
    row = next(r for r in Workspace(ws).store.recordings() if r.name == recording.name)
    app = AppProcess(ws).start()
    try:
        said = "".join(app.startup_lines)
        assert "1 recording(s) of the workspace have no labels yet" in said, said
        assert recording.name in said
        assert f"{short.name}: too short to auto-label: 5 frames" in said, said
        deadline = time.time() + 180
        while time.time() < deadline and not Workspace(ws).store.has_track_set(row.id):
            time.sleep(1)
        assert Workspace(ws).store.has_track_set(row.id)
    finally:
        app.stop()
    app = AppProcess(ws).start()
    try:
        assert "no labels yet" not in "".join(app.startup_lines)
    finally:
        app.stop()


def test_the_app_does_not_label_what_another_run_is_labelling(episodes_dir, tmp_path):
    """Two processes on one workspace: a recording another live run is labelling is left to
    it (both labelled it, twice the CPU), and the app says so."""
    import threading

    from ventura_viz.jobs.autolabel import AutolabelConfig, begin_recording, start_labelling
    from ventura_viz.store import Workspace

    recording = sorted(Path(episodes_dir).glob("*.mcap"))[0]
    ws = Workspace(tmp_path / "ws")
    cfg = AutolabelConfig()
    row, rec, result = begin_recording(ws, recording, cfg)
    start_labelling(ws, row, rec, cfg, result)   # this test's process is now labelling it
    app = AppProcess(ws.root).start()
    try:
        lines = list(app.startup_lines)
        threading.Thread(target=lambda: lines.extend(app.proc.stdout), daemon=True).start()
        deadline = time.time() + 60
        while "not labelled twice" not in "".join(lines) and time.time() < deadline:
            time.sleep(0.5)
        said = "".join(lines)
        assert f"{recording.name} is being labelled by another run" in said, said
        time.sleep(2)
        assert not ws.store.has_track_set(row.id)
    finally:
        app.stop()


def test_the_rrd_file_server_serves_its_folders_rrd_files_and_nothing_else(tmp_path):
    from ventura_viz.app.server import FileServer

    folder = tmp_path / "ws" / "rerun"
    (folder / "planner_runs").mkdir(parents=True)
    (folder / "a.rrd").write_bytes(b"RRF2 a")
    (folder / "planner_runs" / "run 1.rrd").write_bytes(b"RRF2 run")
    (folder / "notes.txt").write_text("not a recording")
    (tmp_path / "ws" / "outside.rrd").write_bytes(b"outside")
    (folder / "link.rrd").symlink_to(tmp_path / "ws" / "outside.rrd")
    (folder / "notes.rrd").symlink_to(folder / "notes.txt")   # inside, but not an .rrd
    files = FileServer(folder, suffix=".rrd", origin="http://127.0.0.1:9").start()
    try:
        with urllib.request.urlopen(f"{files.url}/v1/a.rrd", timeout=10) as answer:
            assert answer.read() == b"RRF2 a"
            assert answer.headers["Access-Control-Allow-Origin"] == "http://127.0.0.1:9"
            assert answer.headers["Cache-Control"] == "no-store"
        with urllib.request.urlopen(f"{files.url}/v7/planner_runs/run%201.rrd",
                                    timeout=10) as answer:
            assert answer.read() == b"RRF2 run"
        for refused in ("/a.rrd", "/v1/notes.txt", "/v1/../outside.rrd",
                        "/v1/%2e%2e/outside.rrd", "/v1/link.rrd", "/v1/missing.rrd", "/v1/",
                        "/v1/notes.rrd", "/v1/a%00.rrd", "/v1/" + "x" * 5000 + ".rrd"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(files.url + refused, timeout=10)
            assert err.value.code == 404, refused
        # without the server's secret (a guess, or none) nothing is served
        base = f"http://127.0.0.1:{files.port}"
        assert files.url == f"{base}/{files.secret}" and len(files.secret) >= 20
        for guess in ("/v1/a.rrd", "/x/v1/a.rrd", f"/{files.secret[:-1]}/v1/a.rrd"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(base + guess, timeout=10)
            assert err.value.code == 404, guess
    finally:
        files.stop()

