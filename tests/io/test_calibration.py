"""Calibration files: EuRoC sensor.yaml, Kalibr camchain.yaml and imu.yaml; the YAML loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from tagvio.errors import CalibrationError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp, se3_inv
from tagvio.io.calibration import (
    CameraCalibration,
    ImuCalibration,
    read_euroc_camera,
    read_euroc_imu,
    write_euroc_camera,
    write_euroc_imu,
)
from tagvio.io.kalibr import read_kalibr_camchain, read_kalibr_imu, write_kalibr_camchain, write_kalibr_imu
from tagvio.io.yamlio import check_rigid, load_yaml

EUROC_CAM = """%YAML:1.0
sensor_type: camera
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.1,
         0.0, 1.0, 0.0, 0.2,
         0.0, 0.0, 1.0, 0.3,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375]
distortion_model: {model}
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""


def _cam(tmp_path: Path, text: str, name: str = "sensor.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _pose(seed: int) -> np.ndarray:
    return se3_exp(np.random.default_rng(seed).normal(size=6) * 0.5)


# ---------------------------------------------------------------------------------- YAML loader


def test_load_yaml_accepts_euroc_header_and_opencv_matrix(tmp_path: Path) -> None:
    p = _cam(
        tmp_path,
        "%YAML:1.0\n---\nK: !!opencv-matrix\n  rows: 1\n  cols: 2\n  dt: d\n  data: [1.5, 2]\nx: 3\n",
    )
    with pytest.raises(yaml.YAMLError):
        yaml.safe_load(p.read_text())  # the quirk: plain parsers reject EuRoC/OpenCV files
    d = load_yaml(p)
    assert d == {"K": {"rows": 1, "cols": 2, "dt": "d", "data": [1.5, 2]}, "x": 3}


def test_load_yaml_errors_name_file_and_line(tmp_path: Path) -> None:
    p = _cam(tmp_path, "%YAML:1.0\na: 1\nb: [1, 2\nc: 3\n")
    with pytest.raises(CalibrationError, match=r"sensor\.yaml: line \d+, column \d+: invalid YAML"):
        load_yaml(p)
    with pytest.raises(CalibrationError, match=r"missing\.yaml: file not found"):
        load_yaml(tmp_path / "missing.yaml")
    with pytest.raises(CalibrationError, match="the file is empty"):
        read_euroc_camera(_cam(tmp_path, "%YAML:1.0\n", "empty.yaml"))


# ------------------------------------------------------------------------------------------ EuRoC


def test_real_euroc_calibration(euroc_micro: Path) -> None:
    c0 = read_euroc_camera(euroc_micro / "mav0" / "cam0" / "sensor.yaml")
    assert c0.name == "cam0"
    cam = c0.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (
        752,
        480,
        458.654,
        457.296,
        367.215,
        248.375,
    )
    assert cam.distortion == "radtan"
    assert cam.dist_coeffs == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert c0.T_b_c[0, 3] == -0.0216401454975 and c0.T_b_c[1, 0] == 0.999557249008
    assert c0.rate_hz == 20.0 and c0.timeshift_ns == 0
    c1 = read_euroc_camera(euroc_micro / "mav0" / "cam1" / "sensor.yaml")
    assert c1.name == "cam1" and c1.camera.fx == 457.587
    baseline = np.linalg.norm((se3_inv(c0.T_b_c) @ c1.T_b_c)[:3, 3])
    assert baseline == pytest.approx(0.110, abs=0.001)  # the VI-sensor's 11 cm stereo baseline
    imu = read_euroc_imu(euroc_micro / "mav0" / "imu0" / "sensor.yaml")
    assert (imu.gyro_noise_density, imu.gyro_random_walk) == (1.6968e-04, 1.9393e-05)
    assert (imu.accel_noise_density, imu.accel_random_walk, imu.rate_hz) == (2.0e-3, 3.0e-3, 200.0)
    assert np.array_equal(imu.T_b_s, np.eye(4))


@pytest.mark.parametrize(
    ("dist", "coeffs"),
    [
        ("radtan", (-0.28, 0.07, 1e-4, -2e-5)),
        ("radtan", (-0.28, 0.07, 1e-4, -2e-5, 0.01)),
        ("equidistant", (0.1, -0.02, 0.003, -1e-4)),
        ("none", ()),
    ],
)
def test_euroc_camera_round_trip_is_exact(tmp_path: Path, dist: str, coeffs: tuple[float, ...]) -> None:
    cam = CameraCalibration(
        "cam3",
        PinholeCamera(640, 480, 400.123456789, 401.1, 320.5, 239.25, dist, coeffs),
        _pose(3),
        rate_hz=30.0,
        timeshift_ns=-1234567,
    )
    p = tmp_path / "cam3" / "sensor.yaml"
    write_euroc_camera(p, cam)
    assert p.read_text().startswith("%YAML:1.0\n")
    back = read_euroc_camera(p)
    assert back.name == "cam3" and back.camera == cam.camera
    assert np.array_equal(back.T_b_c, cam.T_b_c)
    assert (back.rate_hz, back.timeshift_ns) == (30.0, -1234567)


def test_euroc_imu_round_trip_is_exact(tmp_path: Path) -> None:
    imu = ImuCalibration(1.6968e-04, 1.9393e-05, 2.0e-3, 3.0e-3, 400.0, _pose(4), 9.80665)
    write_euroc_imu(tmp_path / "sensor.yaml", imu)
    back = read_euroc_imu(tmp_path / "sensor.yaml")
    assert np.array_equal(back.T_b_s, imu.T_b_s)
    assert (
        back.gyro_noise_density,
        back.gyro_random_walk,
        back.accel_noise_density,
        back.accel_random_walk,
        back.rate_hz,
        back.gravity_magnitude,
    ) == (1.6968e-04, 1.9393e-05, 2.0e-3, 3.0e-3, 400.0, 9.80665)


def test_euroc_distortion_names(tmp_path: Path) -> None:
    assert (
        read_euroc_camera(_cam(tmp_path, EUROC_CAM.format(model="radial-tangential"))).camera.distortion
        == "radtan"
    )
    assert (
        read_euroc_camera(_cam(tmp_path, EUROC_CAM.format(model="equidistant"))).camera.distortion
        == "equidistant"
    )
    with pytest.raises(
        CalibrationError,
        match=r"sensor\.yaml: distortion_model 'fov' is not supported; use "
        r"radial-tangential \(radtan\), equidistant \(equi\) or none",
    ):
        read_euroc_camera(_cam(tmp_path, EUROC_CAM.format(model="fov")))


def test_euroc_camera_bad_fields(tmp_path: Path) -> None:
    good = EUROC_CAM.format(model="radtan")
    with pytest.raises(CalibrationError, match=r"sensor\.yaml: missing field intrinsics"):
        read_euroc_camera(_cam(tmp_path, good.replace("intrinsics:", "intrinsic:")))
    with pytest.raises(CalibrationError, match=r"intrinsics \[fu, fv, cu, cv\] has 3 values, expected 4"):
        read_euroc_camera(_cam(tmp_path, good.replace("458.654, ", "")))
    with pytest.raises(CalibrationError, match=r"takes 4 or 5 coefficients, the file has 3"):
        read_euroc_camera(_cam(tmp_path, good.replace("-0.28340811, ", "")))
    with pytest.raises(
        CalibrationError, match=r"camera_model 'omni' is not supported; tagvio supports the pinhole"
    ):
        read_euroc_camera(_cam(tmp_path, good.replace("camera_model: pinhole", "camera_model: omni")))
    with pytest.raises(CalibrationError, match=r"sensor_type is 'imu', expected 'camera'"):
        read_euroc_camera(_cam(tmp_path, good.replace("sensor_type: camera", "sensor_type: imu")))
    with pytest.raises(CalibrationError, match=r"resolution\[0\] \(width\) must be > 0"):
        read_euroc_camera(_cam(tmp_path, good.replace("[752, 480]", "[0, 480]")))


def test_non_rigid_transforms_are_rejected(tmp_path: Path) -> None:
    good = EUROC_CAM.format(model="radtan")
    with pytest.raises(CalibrationError, match=r"T_BS rotation is not orthonormal \(\|R\^T R - I\| = 0\.2"):
        read_euroc_camera(_cam(tmp_path, good.replace("[1.0, 0.0, 0.0, 0.1", "[1.1, 0.0, 0.0, 0.1")))
    with pytest.raises(
        CalibrationError, match=r"T_BS last row is \[0\.0, 0\.0, 1\.0, 1\.0\], must be \[0, 0, 0, 1\]"
    ):
        read_euroc_camera(_cam(tmp_path, good.replace("0.0, 0.0, 0.0, 1.0]", "0.0, 0.0, 1.0, 1.0]")))
    with pytest.raises(CalibrationError, match=r"T_BS has 15 numbers; a 4x4 matrix needs 16"):
        read_euroc_camera(_cam(tmp_path, good.replace("0.0, 0.0, 0.0, 1.0]", "0.0, 0.0, 1.0]")))
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(CalibrationError, match="determinant"):
        check_rigid(reflection, "f.yaml", "T")


# ------------------------------------------------------------------------------------------ Kalibr

KALIBR = """cam0:
  T_cam_imu:
  - [0.0148655429818, 0.999557249008, -0.0257744366974, 0.065222909535]
  - [-0.999880929698, 0.0149672133247, 0.00375618835797, -0.0207063854171]
  - [0.00414029679422, 0.025715529948, 0.999660727178, -0.00805460246002]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
  timeshift_cam_imu: 0.0001234
cam1:
  T_cam_imu:
  - [0.0125552670891, 0.999598781151, -0.0253898008918, -0.0449019806984]
  - [-0.999755099723, 0.0130119051815, 0.0179005838253, -0.0205697713206]
  - [0.0182237714554, 0.0251588363115, 0.999517347078, -0.00863813584769]
  - [0.0, 0.0, 0.0, 1.0]
  T_cn_cnm1:
  - [0.999997256477, 0.00231206719242, 0.000376008102357, -0.110073808127]
  - [-0.00231713572328, 0.999898048506, 0.0140898358468, 0.000399121547014]
  - [-0.000343393120525, -0.0140906684528, 0.99990066264, -0.000853702503358]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [0.1, -0.02, 0.003, -0.0001]
  distortion_model: equidistant
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
  timeshift_cam_imu: -2.5e-05
"""


def test_kalibr_camchain_reads_and_inverts_T_cam_imu(tmp_path: Path, euroc_micro: Path) -> None:
    cams = read_kalibr_camchain(_cam(tmp_path, KALIBR, "camchain.yaml"))
    assert [c.name for c in cams] == ["cam0", "cam1"]
    c0, c1 = cams
    T_cam_imu = np.array(yaml.safe_load(KALIBR)["cam0"]["T_cam_imu"])
    assert np.allclose(c0.T_b_c @ T_cam_imu, np.eye(4), atol=1e-12)
    euroc = read_euroc_camera(euroc_micro / "mav0" / "cam0" / "sensor.yaml")
    assert np.allclose(c0.T_b_c, euroc.T_b_c, atol=1e-9)  # the same EuRoC extrinsics, Kalibr's way round
    assert c0.camera == euroc.camera
    assert c0.timeshift_ns == 123400 and c1.timeshift_ns == -25000
    assert c1.camera.distortion == "equidistant" and c1.camera.dist_coeffs == (0.1, -0.02, 0.003, -0.0001)


def test_kalibr_camchain_round_trip(tmp_path: Path) -> None:
    cams = (
        CameraCalibration(
            "cam0",
            PinholeCamera(
                752, 480, 458.654, 457.296, 367.215, 248.375, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5)
            ),
            _pose(1),
            20.0,
            7,
        ),
        CameraCalibration(
            "cam1",
            PinholeCamera(640, 400, 300.5, 300.25, 320.0, 200.0, "equidistant", (0.1, 0.01, 0.001, 1e-4)),
            _pose(2),
            15.0,
            -1_000_000_001,
        ),
        CameraCalibration("cam2", PinholeCamera(320, 240, 200.0, 200.0, 160.0, 120.0), _pose(5), 20.0, 0),
    )
    p = tmp_path / "camchain.yaml"
    write_kalibr_camchain(p, cams, topics={"cam1": "/stereo/right"})
    d = yaml.safe_load(p.read_text())
    assert d["cam1"]["rostopic"] == "/stereo/right" and d["cam0"]["rostopic"] == "/cam0/image_raw"
    assert d["cam0"]["cam_overlaps"] == [1, 2] and d["cam2"]["distortion_model"] == "none"
    back = read_kalibr_camchain(p)  # also checks that the T_cn_cnm1 written agree with T_cam_imu
    for a, b in zip(cams, back):
        assert (a.name, a.camera, a.rate_hz, a.timeshift_ns) == (b.name, b.camera, b.rate_hz, b.timeshift_ns)
        assert np.allclose(a.T_b_c, b.T_b_c, atol=1e-15, rtol=0)


def test_kalibr_chain_inconsistency_and_camera_only_chains(tmp_path: Path) -> None:
    bad = KALIBR.replace("-0.110073808127", "-0.120073808127")
    with pytest.raises(
        CalibrationError,
        match=r"camchain\.yaml: cam1\.T_cn_cnm1 disagrees with the T_cam_imu"
        r".*difference 0\.01.*; fix the file, or delete cam1\.T_cn_cnm1 to use the T_cam_imu of each "
        r"camera alone$",
    ):
        read_kalibr_camchain(_cam(tmp_path, bad, "camchain.yaml"))
    assert len(read_kalibr_camchain(_cam(tmp_path, bad, "camchain.yaml"), check_chain=False)) == 2
    # A camera-only calibration: the body frame is cam0's, cam1 placed by T_cn_cnm1.
    d = yaml.safe_load(KALIBR)
    for c in d.values():
        del c["T_cam_imu"]
    p = tmp_path / "cams_only.yaml"
    p.write_text(yaml.safe_dump(d))
    c0, c1 = read_kalibr_camchain(p)
    assert np.array_equal(c0.T_b_c, np.eye(4))
    assert np.allclose(se3_inv(c1.T_b_c), np.array(d["cam1"]["T_cn_cnm1"]), atol=1e-15)


def test_kalibr_unsupported_models_name_file_and_supported(tmp_path: Path) -> None:
    for model, field in (("omni", "camera_model"), ("ds", "camera_model"), ("eucm", "camera_model")):
        with pytest.raises(
            CalibrationError,
            match=rf"camchain\.yaml: cam0\.{field} '{model}' is not supported; "
            "tagvio supports the pinhole camera model",
        ):
            read_kalibr_camchain(
                _cam(
                    tmp_path,
                    KALIBR.replace("camera_model: pinhole", f"camera_model: {model}", 1),
                    "camchain.yaml",
                )
            )
    with pytest.raises(CalibrationError, match=r"cam1\.distortion_model 'fov' is not supported"):
        read_kalibr_camchain(
            _cam(
                tmp_path,
                KALIBR.replace("distortion_model: equidistant", "distortion_model: fov"),
                "camchain.yaml",
            )
        )
    with pytest.raises(CalibrationError, match=r"missing field cam0\.intrinsics"):
        read_kalibr_camchain(
            _cam(tmp_path, KALIBR.replace("  intrinsics: [458", "  intrinsic: [458"), "camchain.yaml")
        )
    with pytest.raises(CalibrationError, match="no cam0, cam1"):
        read_kalibr_camchain(_cam(tmp_path, "imu0: {}\n", "camchain.yaml"))


KALIBR_IMU_INPUT = """rostopic: /imu0
update_rate: 200.0
accelerometer_noise_density: 0.002
accelerometer_random_walk: 0.003
gyroscope_noise_density: 0.00016968
gyroscope_random_walk: 1.9393e-05
"""


def test_kalibr_imu_both_forms_and_round_trip(tmp_path: Path) -> None:
    imu = read_kalibr_imu(_cam(tmp_path, KALIBR_IMU_INPUT, "imu.yaml"))
    assert (
        imu.accel_noise_density,
        imu.accel_random_walk,
        imu.gyro_noise_density,
        imu.gyro_random_walk,
        imu.rate_hz,
    ) == (0.002, 0.003, 0.00016968, 1.9393e-05, 200.0)
    assert np.array_equal(imu.T_b_s, np.eye(4))
    T_b_s = _pose(7)
    src = ImuCalibration(1e-4, 2e-5, 3e-3, 4e-4, 400.0, T_b_s, 9.79)
    write_kalibr_imu(tmp_path / "imu_out.yaml", src)
    d = yaml.safe_load((tmp_path / "imu_out.yaml").read_text())
    assert np.allclose(np.array(d["imu0"]["T_i_b"]) @ T_b_s, np.eye(4), atol=1e-12)  # T_i_b = T_s_b
    back = read_kalibr_imu(tmp_path / "imu_out.yaml")
    assert np.allclose(back.T_b_s, T_b_s, atol=1e-15, rtol=0)
    assert (
        back.gyro_noise_density,
        back.gyro_random_walk,
        back.accel_noise_density,
        back.accel_random_walk,
        back.rate_hz,
        back.gravity_magnitude,
    ) == (1e-4, 2e-5, 3e-3, 4e-4, 400.0, 9.79)
    with pytest.raises(CalibrationError, match=r"imu\.yaml: missing field update_rate"):
        read_kalibr_imu(_cam(tmp_path, KALIBR_IMU_INPUT.replace("update_rate: 200.0\n", ""), "imu.yaml"))
    with pytest.raises(CalibrationError, match=r"accelerometer_noise_density must be > 0"):
        read_kalibr_imu(_cam(tmp_path, KALIBR_IMU_INPUT.replace("0.002", "-0.002"), "imu.yaml"))


def test_a_clock_offset_beyond_any_two_clocks_is_an_error(tmp_path: Path) -> None:
    """Found by the fuzzer: timeshift_cam_imu 1e308 s was read as a 309-digit integer of ns."""
    cam = CameraCalibration("cam0", PinholeCamera(64, 48, 60.0, 60.0, 31.5, 23.5), np.eye(4), 20.0, 1234)
    p = tmp_path / "camchain.yaml"
    write_kalibr_camchain(p, (cam,))
    p.write_text(p.read_text().replace("timeshift_cam_imu: 0.000001234", "timeshift_cam_imu: 1e308"))
    with pytest.raises(CalibrationError) as err:
        read_kalibr_camchain(p)
    assert str(err.value) == (f"{p}: cam0.timeshift_cam_imu = 1e+308 s is beyond +-4e+09 s (no two clocks "
                              "differ by more); it is Kalibr's camera-to-IMU time offset in seconds")
    p.write_text(p.read_text().replace("timeshift_cam_imu: 1e308", "timeshift_cam_imu: -1700000000.5"))
    assert read_kalibr_camchain(p)[0].timeshift_ns == -1_700_000_000_500_000_000  # boot time vs Unix time
    e = tmp_path / "sensor.yaml"
    write_euroc_camera(e, cam)
    e.write_text(e.read_text().replace("timeshift_ns: 1234", "timeshift_ns: " + "9" * 30))
    with pytest.raises(CalibrationError, match=r"sensor\.yaml: field timeshift_ns = 9{30} is beyond"):
        read_euroc_camera(e)
