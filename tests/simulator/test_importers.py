from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from services.errors import InvalidInput
from services.simulator.importers import import_flight_log, quat_to_matrix, quat_to_rpy
from services.simulator.scenario import load_scenario


def _img(path, shade):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (64, 48), (shade, 100, 50)).save(path)


def _quat_from_yaw(yaw):
    return math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)  # w, x, y, z


def test_tum_import_matches_timestamps_and_reports_skips(tmp_path):
    imgs = tmp_path / "imgs"
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(6):
        t = 100.0 + 0.1 * i
        w, x, y, z = _quat_from_yaw(0.2 * i)
        lines.append(f"{t:.6f} {i * 2.0} {i * 1.0} 30.0 {x} {y} {z} {w}")
        if i != 3:
            _img(imgs / f"{t + 0.004:.6f}.png", 20 * i)
    lines.append("101.0 1 2 nan 0 0 0 1")  # non-finite: skipped with a reason
    _img(imgs / "500.000000.png", 9)  # no pose near it
    _img(imgs / "cover.png", 9)  # not a timestamp
    poses = tmp_path / "traj.txt"
    poses.write_text("\n".join(lines) + "\n")
    rep = import_flight_log("tum", imgs, poses, tmp_path / "out")
    assert rep.n_frames == 5
    reasons = {r for _, r in rep.skipped}
    assert {"malformed or non-finite pose", "file name is not a timestamp"} <= reasons
    assert any("no pose within" in r for r in reasons)
    sc = load_scenario(tmp_path / "out")
    assert [f.index for f in sc.frames] == list(range(5))
    assert all(f.caption is None and (tmp_path / "out" / f.image).is_file() for f in sc.frames)
    f4 = sc.frames[3]  # the 5th pose (i = 4) since i = 3 had no image
    assert f4.pose[:3] == [8.0, 4.0, 30.0] and f4.pose[5] == pytest.approx(0.8)
    assert f4.time == pytest.approx(0.4, abs=1e-3)
    assert sc.uavs[0].camera.width == 64 and sc.frames[0].payload_bits > 0


def test_colmap_import_camera_centres_and_uav_folders(tmp_path):
    imgs = tmp_path / "imgs"
    rows = ["# Image list with two lines of data per image:"]
    rng = np.random.default_rng(0)
    centres = {}
    n = 1
    for uav in ("uav-01", "uav-02"):
        for i in range(3):
            yaw = float(rng.uniform(-1, 1))
            w, x, y, z = _quat_from_yaw(yaw)
            r_wc = quat_to_matrix(w, x, y, z)  # camera->world
            c = rng.uniform(-20, 20, 3)
            # COLMAP stores world->camera: R = r_wcᵀ, t = -R c
            r = r_wc.T
            t = -r @ c
            qw = math.sqrt(max(1 + r[0, 0] + r[1, 1] + r[2, 2], 0)) / 2
            qx = (r[2, 1] - r[1, 2]) / (4 * qw)
            qy = (r[0, 2] - r[2, 0]) / (4 * qw)
            qz = (r[1, 0] - r[0, 1]) / (4 * qw)
            name = f"{uav}/frame_{i:03d}.jpg"
            rows.append(f"{n} {qw} {qx} {qy} {qz} {t[0]} {t[1]} {t[2]} 1 {name}")
            rows.append("10.0 20.0 -1")
            centres[name] = (c, yaw)
            if not (uav == "uav-02" and i == 2):
                _img(imgs / name, 10 * n)
            n += 1
    rows.append("7 not a number")
    rows.append("")
    (tmp_path / "images.txt").write_text("\n".join(rows) + "\n")
    rep = import_flight_log("colmap", imgs, tmp_path / "images.txt", tmp_path / "out", fps=10)
    assert rep.n_frames == 5 and rep.uav_ids == ["uav-01", "uav-02"]
    assert ("uav-02/frame_002.jpg", "image file missing") in rep.skipped
    assert any(r == "malformed image line" for _, r in rep.skipped)
    sc = load_scenario(tmp_path / "out")
    f = sc.frames_of("uav-01")[1]
    c, yaw = centres["uav-01/frame_001.jpg"]
    np.testing.assert_allclose(f.pose[:3], c, atol=1e-3)
    assert f.pose[5] == pytest.approx(yaw, abs=1e-3) and f.time == pytest.approx(0.1)


def test_csv_import_and_cli(tmp_path):
    imgs = tmp_path / "imgs"
    for i in range(3):
        _img(imgs / f"a{i}.png", 30 * i)
    (tmp_path / "log.csv").write_text(
        "image,time,x,y,z,yaw\na0.png,0.0,1,2,30,0.1\na1.png,0.5,2,3,30,0.2\n"
        "a2.png,1.0,inf,3,30,0\nmissing.png,1.5,1,1,30,0\n"
    )
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "import",
            "csv",
            "--images",
            str(imgs),
            "--poses",
            str(tmp_path / "log.csv"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "imported 2 frames" in res.stdout and "skipped 2" in res.stdout
    assert "image file missing" in res.stdout
    sc = load_scenario(tmp_path / "out")
    assert [f.pose[5] for f in sc.frames] == [0.1, 0.2]
    with pytest.raises(InvalidInput, match="columns"):
        (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
        import_flight_log("csv", imgs, tmp_path / "bad.csv", tmp_path / "out2")


def test_quaternion_roundtrip():
    for yaw in (-2.0, 0.0, 1.3):
        assert quat_to_rpy(*_quat_from_yaw(yaw))[2] == pytest.approx(yaw)
