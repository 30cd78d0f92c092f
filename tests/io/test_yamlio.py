"""io/yamlio.py: every YAML file tagvio reads: OpenCV header, byte order marks, repeated keys."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.errors import CalibrationError, ConfigError
from tagvio.io.calibration import read_euroc_imu
from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.io.tagmap import read_tag_map
from tagvio.io.yamlio import load_yaml

IMU_YAML = """%YAML:1.0
sensor_type: imu
rate_hz: 200
gyroscope_noise_density: 1.6968e-04
gyroscope_random_walk: 1.9393e-05
accelerometer_noise_density: 2.0000e-3
accelerometer_random_walk: 3.0000e-3
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
"""


def test_a_byte_order_mark_before_the_opencv_header_is_accepted(tmp_path: Path) -> None:
    """#18.8: a UTF-8 BOM before ``%YAML:1.0`` (Windows editors write one) gave a cryptic error."""
    plain, bom = tmp_path / "plain.yaml", tmp_path / "bom.yaml"
    plain.write_text(IMU_YAML)
    bom.write_bytes(b"\xef\xbb\xbf" + IMU_YAML.encode())
    a, b = read_euroc_imu(bom), read_euroc_imu(plain)
    assert (a.gyro_noise_density, a.accel_random_walk, a.rate_hz) == (1.6968e-04, 3.0e-3, 200.0)
    assert (a.gyro_noise_density, a.accel_random_walk, a.rate_hz) == (b.gyro_noise_density,
                                                                      b.accel_random_walk, b.rate_hz)
    tags = tmp_path / "tags.yaml"
    tags.write_bytes(b"\xef\xbb\xbf" + b"tags:\n  - {family: tag36h11, id: 3, size: 0.1, "
                     b"position: [0, 0, 0], quat_xyzw: [0, 0, 0, 1]}\n")
    assert [t.tag_id for t in read_tag_map(tags).tags] == [3]


def test_a_repeated_key_is_an_error_naming_file_line_and_key(tmp_path: Path) -> None:
    """#18.8: a duplicated key silently took the last value."""
    p = tmp_path / "imu.yaml"
    p.write_text(IMU_YAML.replace("rate_hz: 200\n", "rate_hz: 200\ngyroscope_random_walk: 5.0\n"))
    with pytest.raises(CalibrationError) as err:
        read_euroc_imu(p)
    assert str(err.value) == (f"{p}: line 6, column 1: key 'gyroscope_random_walk' appears twice in one "
                              "mapping (first on line 4); remove one of them")
    chain = tmp_path / "camchain.yaml"
    chain.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [1, 1, 1, 1]\n"
                     "  intrinsics: [2, 2, 2, 2]\n")
    with pytest.raises(CalibrationError, match=r"camchain\.yaml: line 4, column 3: key 'intrinsics' appears "
                       r"twice in one mapping \(first on line 3\)"):
        read_kalibr_camchain(chain)
    # the same key in two mappings, and YAML's merge keys, are fine
    ok = tmp_path / "ok.yaml"
    ok.write_text("a: {x: 1}\nb: {x: 2}\nbase: &b {y: 1, z: 2}\nc:\n  <<: *b\n  y: 3\n")
    assert load_yaml(ok, error=ConfigError) == {"a": {"x": 1}, "b": {"x": 2}, "base": {"y": 1, "z": 2},
                                                "c": {"y": 3, "z": 2}}
    # OpenCV's matrices go through the same check
    m = tmp_path / "m.yaml"
    m.write_text("%YAML:1.0\nK: !!opencv-matrix\n  rows: 1\n  rows: 1\n  cols: 1\n  dt: d\n  data: [1.0]\n")
    with pytest.raises(ConfigError, match=r"m\.yaml: line 4, column 3: key 'rows' appears twice"):
        load_yaml(m, error=ConfigError)
