"""Robot geometry from /tf_static, a profile, flags, and self-calibration on a known mount."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).parent))
import ground_scene  # noqa: E402

from ventura_viz.geometry import CameraMount  # noqa: E402
from ventura_viz.geometry.robot import (  # noqa: E402
    GeometryError,
    load_profile,
    resolve_geometry,
    shipped_profiles,
)
from ventura_viz.io import open_recording  # noqa: E402

TRUE = CameraMount(height_m=0.6, pitch_deg=12.0, roll_deg=2.0)


@pytest.fixture(scope="module")
def known_mount_mcap(tmp_path_factory):
    video, poses, intr = ground_scene.scene(TRUE, n=30, plain=None)
    return ground_scene.write_mcap(tmp_path_factory.mktemp("cal") / "drive.mcap", video, poses,
                                   intr)


def test_mount_round_trip_and_horizon():
    m = CameraMount(1.2, 7.0, 0.3, 2.5, -0.1, 4.0)
    back = CameraMount.from_robot_from_camera(m.robot_from_camera())
    for k in ("height_m", "pitch_deg", "forward_m", "roll_deg", "lateral_m", "yaw_deg"):
        assert getattr(back, k) == pytest.approx(getattr(m, k), abs=1e-9)
    intr = ground_scene.scene(TRUE, n=1)[2]
    level = CameraMount(1.0, 0.0)
    assert level.horizon_v(intr) == pytest.approx(intr.cy)
    assert CameraMount(1.0, 10.0).horizon_v(intr) == pytest.approx(
        intr.cy - intr.fy * np.tan(np.radians(10.0)))


def test_geometry_from_tf_static(tmp_path):
    video, poses, intr = ground_scene.scene(TRUE, n=3)
    # base_footprint -> camera_link (a body-convention frame: x forward), pitched down 15
    # degrees (a positive rotation about y), 0.8 m up and 0.2 m ahead; then the optical frame.
    q_body = Rotation.from_euler("y", 15, degrees=True).as_quat()
    q_opt = Rotation.from_euler("ZYX", [-90, 0, -90], degrees=True).as_quat()
    tf = [("base_footprint", "camera_link", [0.2, 0.05, 0.8], q_body),
          ("camera_link", "camera_optical_frame", [0, 0, 0], q_opt)]
    path = ground_scene.write_mcap(tmp_path / "tf.mcap", video, poses, intr, static_tf=tf,
                                   camera_frame="camera_optical_frame")
    rec = open_recording(path)
    assert len(rec.metadata["static_transforms"]) == 2
    g = resolve_geometry(rec, calibrate=False)
    assert g.mount.height_m == pytest.approx(0.8)
    assert g.mount.pitch_deg == pytest.approx(15.0, abs=1e-6)
    assert g.mount.forward_m == pytest.approx(0.2) and g.mount.lateral_m == pytest.approx(0.05)
    assert g.mount.roll_deg == pytest.approx(0.0, abs=1e-6)
    assert "tf_static base_footprint -> camera_optical_frame" in g.source["height_m"]
    # The body frame alone (no optical child, no frame id) is turned to optical the same way.
    path2 = ground_scene.write_mcap(tmp_path / "tf2.mcap", video, poses, intr,
                                    static_tf=tf[:1], camera_frame="")
    g2 = resolve_geometry(open_recording(path2), calibrate=False)
    assert g2.mount.pitch_deg == pytest.approx(15.0, abs=1e-6)
    assert "body-convention" in g2.source["pitch_deg"]


def test_profiles_flags_and_bad_profiles(tmp_path, known_mount_mcap):
    rec = open_recording(known_mount_mcap)
    assert {"sample-robot", "passenger-car"} <= set(shipped_profiles())
    prof = tmp_path / "bot.json"
    prof.write_text(json.dumps({"name": "bot", "camera_height_m": 0.7, "camera_pitch_deg": 9,
                                "robot_width_m": 0.55}))
    g = resolve_geometry(rec, profile=prof, calibrate=False)
    assert (g.mount.height_m, g.mount.pitch_deg, g.width_m) == (0.7, 9.0, 0.55)
    assert g.source["height_m"] == "profile bot"   # the profile's own name
    yml = tmp_path / "bot.yaml"
    yml.write_text("camera_height_m: 0.65\ncamera_pitch_deg: 11\n")
    assert resolve_geometry(rec, profile=yml, calibrate=False).mount.height_m == 0.65
    # flags beat the profile, field by field
    g = resolve_geometry(rec, profile=prof, overrides={"height_m": 0.5}, calibrate=False)
    assert g.mount.height_m == 0.5 and g.source["height_m"] == "flag"
    assert g.mount.pitch_deg == 9.0 and g.source["pitch_deg"] == "profile bot"
    # a shipped profile by name
    assert resolve_geometry(rec, profile="passenger-car", calibrate=False).width_m > 1.5
    for text, needle in (("{", "not a valid profile"), ('{"camera_height": 1}', "unknown key"),
                         ('{"camera_height_m": "high"}', "must be a number"),
                         ('{"camera_height_m": -1}', "camera_height_m: camera height"),
                         ('{"camera_height_m": true}', "must be a number"),
                         ('{"camera_pitch_deg": 400}', "within -89 .. 89"),
                         ("[1, 2]", "mapping")):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(GeometryError, match=needle) as e:
            load_profile(bad)
        assert str(bad) in str(e.value)
    with pytest.raises(GeometryError, match="no such file"):
        load_profile(tmp_path / "missing.json")
    with pytest.raises(GeometryError, match="no such robot profile"):
        load_profile("no-such-robot")
    yml = tmp_path / "broken.yaml"
    yml.write_text("camera_height_m: [1, 2\n")
    with pytest.raises(GeometryError, match="at line"):
        load_profile(yml)


def test_self_calibration_recovers_a_known_mount(known_mount_mcap):
    rec = open_recording(known_mount_mcap)
    g = resolve_geometry(rec)
    assert g.source["height_m"].startswith("self-calibration")
    assert g.mount.height_m == pytest.approx(TRUE.height_m, rel=0.05)
    assert g.mount.pitch_deg == pytest.approx(TRUE.pitch_deg, abs=1.0)
    assert g.mount.roll_deg == pytest.approx(TRUE.roll_deg, abs=1.0)
    assert 0 < g.uncertainty["height_m"] < 0.1 * TRUE.height_m
    # no width anywhere: assumed from the camera height, and said so
    assert g.width_m == pytest.approx(g.mount.height_m) and "assumed" in g.source["width_m"]
    text = "\n".join(g.describe())
    assert "self-calibration" in text and "+-" in text
    assert not any("drove only" in n for n in g.notes)


def test_self_calibration_on_a_drive_too_short_says_it_is_unreliable(tmp_path):
    """0.1 m of travel: the frame pairs share one tiny baseline and agree with each other, so
    the bootstrap spread is small whatever the error; the note says so instead."""
    video, poses, intr = ground_scene.scene(TRUE, n=30, speed=0.004, plain=None)
    path = ground_scene.write_mcap(tmp_path / "short.mcap", video, poses, intr)
    g = resolve_geometry(open_recording(path))
    assert g.source["height_m"].startswith("self-calibration")
    assert any("drove only 0.12 m" in n for n in g.notes), g.notes
    from helpers import run_cli

    assert "note: the robot drove only 0.12 m" in run_cli("info", path, check=True).stdout


def test_self_calibration_without_odometry_gives_pitch_only(known_mount_mcap):
    rec = open_recording(known_mount_mcap)
    rec.pose_track = None
    g = resolve_geometry(rec)
    assert g.mount.pitch_deg == pytest.approx(TRUE.pitch_deg, abs=2.0)
    assert g.source["height_m"] == "assumed"
    assert any("cannot be measured" in n for n in g.notes)
