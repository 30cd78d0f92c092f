"""``tagvio calibrate``: a camera-only calibration of EuRoC's real AprilGrid detections from the
Kalibr target file (outputs read back as Kalibr files), and the errors for options it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.io.kalibr import read_kalibr_camchain

KALIBR = "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n"


def test_camera_only_on_real_detections(
    tmp_path: Path, cam_april_tags: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "aprilgrid.yaml"
    target.write_text(KALIBR)
    out = tmp_path / "calib"
    assert (
        main(["calibrate", str(cam_april_tags), "--target", str(target), "--out", str(out), "--no-imu"]) == 0
    )
    printed = capsys.readouterr().out
    assert "cam0: fx" in printed and "cam1: fx" in printed
    cams = read_kalibr_camchain(out / "camchain.yaml")
    assert [c.name for c in cams] == ["cam0", "cam1"]
    assert np.allclose(cams[0].T_b_c, np.eye(4))  # camera-only: cam0 is the body
    info = json.loads((out / "calibration.json").read_text())
    for c in cams:  # the files hold what was estimated
        assert np.allclose(c.camera.as_params(), info["cameras"][c.name]["intrinsics"], rtol=1e-9)
        assert info["cameras"][c.name]["views"] == 30
        assert 0.15 < info["cameras"][c.name]["rms_px"] < 0.5
    # the baseline of EuRoC's stereo pair: 11 cm
    assert 0.105 < np.linalg.norm(np.linalg.inv(cams[1].T_b_c)[:3, 3]) < 0.115
    text = (out / "results.txt").read_text()
    assert "Reprojection error (cam0) [px]" in text and "T_cn_cnm1 (cam0 to cam1)" in text
    assert "Type: aprilgrid" in text
    html = (out / "report.html").read_text()
    assert html.count("<img") == 2 and "standard deviation" in html
    assert not (out / "camchain-imucam.yaml").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--imu-intrinsics"], "--imu-intrinsics is not supported yet"),
        (["--no-imu", "--time-offset"], "--time-offset needs the IMU"),
        (["--no-imu", "--models", "pinhole-fov"], "--models: unknown camera model 'pinhole-fov'"),
        (
            ["--no-imu", "--models", "pinhole-radtan,pinhole-equi,pinhole-equi"],
            "--models: 3 models for 2 cameras",
        ),
        ([], "the recording has no IMU"),
    ],
)
def test_refused(
    tmp_path: Path, cam_april_tags: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    target = tmp_path / "aprilgrid.yaml"
    target.write_text(KALIBR)
    args = ["calibrate", str(cam_april_tags), "--target", str(target), "--out", str(tmp_path / "o"), *extra]
    assert main(args) == 1
    assert message in capsys.readouterr().err


def test_visual_inertial_on_a_simulated_euroc_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The whole command on a simulated EuRoC folder (stereo, IMU, recorded detections, camera
    clocks 12 ms behind): camchain-imucam.yaml reads back with T_cam_imu near the truth."""
    from tagvio.sim import load_scenario, simulate

    sc = load_scenario("calib-aprilgrid")
    data = simulate(sc, tmp_path / "rec", duration_s=3.0, render=False)
    target = tmp_path / "aprilgrid.yaml"
    target.write_text(KALIBR)
    out = tmp_path / "calib"
    assert main(["calibrate", str(data), "--target", str(target), "--out", str(out), "--time-offset"]) == 0
    assert "visual-inertial batch" in capsys.readouterr().out
    cams = read_kalibr_camchain(out / "camchain-imucam.yaml")
    for cal, truth in zip(cams, sc.cameras):
        E = np.linalg.inv(truth.T_b_c) @ cal.T_b_c
        # 3 s of recording: within 2 cm / 0.3 deg (tests/calibration has the accuracy)
        assert np.linalg.norm(E[:3, 3]) < 0.02 and np.arccos(min(1.0, (np.trace(E[:3, :3]) - 1) / 2)) < 0.005
        assert abs(cal.timeshift_ns * 1e-9 - 0.012) < 1e-3
    html = (out / "report.html").read_text()
    assert "IMU residuals" in html and html.count("<img") == 3
    assert "timeshift cam0 to imu0" in (out / "results.txt").read_text()
