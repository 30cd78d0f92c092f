"""pipeline/source_checks.py via prepare_run: a recording that contradicts its calibration or the
run's topic choices is an error naming the topic (or file) and both values, before a run starts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.errors import CalibrationError, ConfigError, DatasetError, ImuCalibrationError
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.bag import BagSource, BagWriter
from tagvio.io.bag_msgs import make_typestore
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.euroc_writer import EurocWriter
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.tagmap import TagMap, TagSpec
from tagvio.pipeline.config import RunConfig, parse_topics
from tagvio.pipeline.setup import prepare_run

from . import synthetic

T0 = 1_600_000_000_000_000_000
CAM = PinholeCamera(80, 60, 70.0, 70.0, 39.5, 29.5)
IMU = ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3)
TAGS = TagMap((TagSpec("tag36h11", 0, 0.1, np.eye(4)),))


def _rig(*names: str) -> SensorRig:
    return SensorRig(IMU, tuple(CameraCalibration(n, CAM, np.eye(4)) for n in names))


def _bag(path: Path, sizes: list[tuple[int, int]], cameras: tuple[str, ...] = ("cam0",),
         rig: SensorRig | None = None) -> Path:
    with BagWriter(path, "rosbag2") as w:
        w.write_rig(rig or _rig(*cameras))
        w.write_tag_map(TAGS)
        for k, (width, height) in enumerate(sizes):
            t = T0 + k * 50_000_000
            for i in range(10):
                w.add_imu(t + i * 5_000_000, np.zeros(3), np.array([0.0, 0.0, 9.81]))
            for cam in cameras:
                w.add_image(cam, t, np.full((height, width), 100, np.uint8))
    return path


def test_bag_images_of_another_size_than_calibrated_are_an_error_naming_topic_and_both_sizes(
        tmp_path: Path) -> None:
    """#18.1: a bag of 640x400 images under a 752x480 calibration ran to the end (RMS 0.08 -> 5.2 px)."""
    path = _bag(tmp_path / "rec", [(64, 40)] * 3)
    with pytest.raises(CalibrationError) as err:
        prepare_run(path, RunConfig())
    assert str(err.value) == (
        f"{path}: topic /cam0/image_raw: the images of cam0 are 64x40 (first message, t = {T0} ns) but its "
        f"calibration {path.with_name('rec.calibration') / 'camchain.yaml'} says 80x60; give the calibration "
        "of this camera at this resolution (--calibration camchain.yaml, or source.calibration), or the "
        "camera's own images (--topics cam0=TOPIC)")
    # a --calibration that fits is checked likewise, and accepted
    chain = tmp_path / "camchain.yaml"
    write_kalibr_camchain(chain, (CameraCalibration("cam0", PinholeCamera(64, 40, 70.0, 70.0, 31.5, 19.5),
                                                    np.eye(4)),))
    setup = prepare_run(path, RunConfig().with_overrides(calibration=chain))
    assert setup.rig.camera("cam0").camera.width == 64
    assert next(iter(setup.source.images("cam0"))).image().shape == (40, 64)


def test_frames_of_another_size_later_in_a_bag_are_skipped_not_decoded(tmp_path: Path) -> None:
    path = _bag(tmp_path / "rec", [(80, 60), (64, 40), (80, 60)])
    setup = prepare_run(path, RunConfig())
    msgs = list(setup.source.images("cam0"))
    assert msgs[0].image().shape == (60, 80) and msgs[2].image().shape == (60, 80)
    with pytest.raises(DatasetError) as err:
        msgs[1].image()
    assert str(err.value) == ("bag:/cam0/image_raw#1: image is 64x40 but the calibration of cam0 says 80x60; "
                              "frame skipped")


def _raw_image_bag(path: Path, encoding: str) -> Path:
    """A ROS 2 bag with one image of ``encoding`` and the side-car calibration of BagWriter."""
    from rosbags.rosbag2 import Writer

    store = make_typestore(2)
    T = store.types
    with Writer(path, version=9) as w:
        conn = w.add_connection("/cam0/image_raw", "sensor_msgs/msg/Image", typestore=store)
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=T0 // 10**9, nanosec=0),
                                         frame_id="cam0")
        msg = T["sensor_msgs/msg/Image"](header=header, height=60, width=80, encoding=encoding,
                                         is_bigendian=0, step=320, data=np.zeros(60 * 320, np.uint8))
        w.write(conn, T0, store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    side = path.with_name(path.name + ".calibration")
    side.mkdir()
    write_kalibr_camchain(side / "camchain.yaml", (CameraCalibration("cam0", CAM, np.eye(4)),))
    return path


def test_an_image_encoding_tagvio_cannot_read_is_an_error_naming_topic_and_encoding(tmp_path: Path) -> None:
    path = _raw_image_bag(tmp_path / "rec", "32FC1")
    cfg = RunConfig().with_overrides(tag_map=_tags_file(tmp_path))
    with pytest.raises(DatasetError, match=r"rec: topic /cam0/image_raw: the images of cam0 are encoded "
                       r"'32FC1', which the camera model cannot use \(tagvio reads 16UC1, 8UC1, bayer_bggr8"):
        prepare_run(path, cfg)


def _tags_file(tmp_path: Path) -> Path:
    from tagvio.io.tagmap import write_tag_map

    p = tmp_path / "tags.yaml"
    write_tag_map(p, TAGS)
    return p


def test_topics_for_an_uncalibrated_camera_name_the_bad_key(tmp_path: Path) -> None:
    """#18.6: ``--topics cam1=/cam0/image_raw`` or ``camera0=...`` blamed cam0 instead of the key."""
    path = _bag(tmp_path / "rec", [(80, 60)] * 2)
    for item, key in (("cam1=/cam0/image_raw", "cam1"), ("camera0=/cam0/image_raw", "camera0")):
        cfg = RunConfig().with_overrides(topics=parse_topics([item]))
        with pytest.raises(ConfigError) as err:
            prepare_run(path, cfg)
        assert str(err.value) == (f"--topics: {item} names camera {key!r}, which has no calibration "
                                  "(calibrated cameras: cam0); write cam0=/cam0/image_raw")


def test_a_camera_reading_another_cameras_topic_is_an_error(tmp_path: Path) -> None:
    path = _bag(tmp_path / "rec", [(80, 60)] * 2, cameras=("cam0", "cam1"))
    cfg = RunConfig().with_overrides(topics=parse_topics(["cam0=/cam0/image_raw", "cam1=/cam0/image_raw"]))
    with pytest.raises(ConfigError, match=r"^--topics: cameras 'cam0' and 'cam1' both read /cam0/image_raw; "
                       "each camera has its own topic$"):
        prepare_run(path, cfg)
    cfg = RunConfig().with_overrides(topics=parse_topics(["cam1=/cam0/image_raw"]))
    with pytest.raises(ConfigError) as err:
        prepare_run(path, cfg)
    chain = path.with_name("rec.calibration") / "camchain.yaml"
    assert str(err.value) == (
        f"--topics: cam1 reads /cam0/image_raw, but {chain} calibrates cam0 on /cam0/image_raw (rostopic) "
        "and cam1 on /cam1/image_raw: the images of cam0 would be used with the calibration of cam1; "
        "write cam1=/cam1/image_raw (in --topics or source.topics)")


def test_the_only_camera_without_data_gets_advice_it_can_follow(tmp_path: Path) -> None:
    """#18.6: "leave it out with --cameras cam0" for the only camera."""
    path = tmp_path / "rec"
    with BagWriter(path, "rosbag2") as w:  # no image written: no image topic
        w.write_rig(_rig("cam0"))
        w.write_tag_map(TAGS)
        w.add_imu(T0, np.zeros(3), np.array([0.0, 0.0, 9.81]))
    with pytest.raises(DatasetError) as err:
        prepare_run(path, RunConfig())
    assert str(err.value) == (
        f"{path}: camera 'cam0' has neither images nor tag detections; give its image or tag topic: "
        "--topics cam0=IMAGE_TOPIC or cam0.tags=TAG_TOPIC (source.topics in the run configuration); "
        "`tagvio inspect` lists the bag's topics")


def _euroc(root: Path, size: tuple[int, int] = (80, 60)) -> Path:
    with EurocWriter(root / "mav0") as w:
        w.write_rig(_rig("cam0"))
        w.write_tag_map(TAGS)
        for i in range(20):
            w.add_imu(T0 + i * 5_000_000, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        for k in range(2):
            w.add_image("cam0", T0 + k * 50_000_000, np.full((size[1], size[0]), 100, np.uint8))
    return root


def test_euroc_images_of_another_size_than_calibrated_are_an_error_before_the_run(tmp_path: Path) -> None:
    root = _euroc(tmp_path / "ds", (64, 40))
    with pytest.raises(CalibrationError) as err:
        prepare_run(root, RunConfig())
    first = root / "mav0" / "cam0" / "data" / f"{T0}.png"
    assert str(err.value) == (
        f"{first}: the images of cam0 are 64x40 but its calibration {root / 'mav0' / 'cam0' / 'sensor.yaml'} "
        "says 80x60; give the calibration of this camera at this resolution (--calibration camchain.yaml, "
        "or source.calibration), or the camera's own images (mav0/cam0/data)")


def test_an_imu_calibration_error_suggests_imu_calibration_and_that_option_works(tmp_path: Path) -> None:
    """#18.6: IMU calibration errors suggested --calibration instead of --imu-calibration."""
    root = _euroc(tmp_path / "ds")
    yaml_path = root / "mav0" / "imu0" / "sensor.yaml"
    yaml_path.write_text(yaml_path.read_text().replace("gyroscope_noise_density", "gyro_noise"))
    with pytest.raises(ImuCalibrationError) as err:
        prepare_run(root, RunConfig())
    assert str(err.value) == (f"{yaml_path}: missing field gyroscope_noise_density; add it (see "
                              "docs/formats.md) (tagvio run: --imu-calibration imu.yaml replaces the "
                              "dataset's IMU calibration)")
    from tagvio.io.kalibr import write_kalibr_imu

    imu_yaml = tmp_path / "imu.yaml"
    write_kalibr_imu(imu_yaml, ImuCalibration(1e-3, 1e-4, 1e-2, 1e-3))
    setup = prepare_run(root, RunConfig().with_overrides(imu_calibration=imu_yaml))
    assert setup.rig.imu is not None and setup.rig.imu.gyro_noise_density == 1e-3
    # with --calibration too (the camchain replaces the camera files, the IMU file is still read)
    chain = tmp_path / "camchain.yaml"
    write_kalibr_camchain(chain, _rig("cam0").cameras)
    with pytest.raises(ImuCalibrationError, match=r"gyroscope_noise_density; .*--imu-calibration imu\.yaml"):
        prepare_run(root, RunConfig().with_overrides(calibration=chain))
    assert prepare_run(root, RunConfig().with_overrides(calibration=chain, imu_calibration=imu_yaml)).use_imu


def test_source_settings_reach_the_readers(tmp_path: Path) -> None:
    root = _euroc(tmp_path / "ds")
    csv = root / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",0,0,250.0,0,0,9.81"
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"data\.csv: line 6: w_RS_S_z = 250 rad/s is beyond"):
        prepare_run(root, RunConfig())
    cfg: Any = RunConfig.from_dict({"source": {"on_invalid_imu": "drop"}})
    setup = prepare_run(root, cfg)
    assert len(setup.source.imu()) == 19 and setup.source.skips == {"imu_samples_invalid": 1}
    cfg = RunConfig.from_dict({"source": {"max_gyro_rad_s": 300}})
    assert len(prepare_run(root, cfg).source.imu()) == 20
    bag = _bag(tmp_path / "rec", [(80, 60)] * 2)
    src = prepare_run(bag, RunConfig.from_dict({"source": {"time_source": "receive", "reorder_window_s": 2.0,
                                                           "on_disorder": "drop"}})).source
    assert isinstance(src, BagSource)
    assert (src.time_source, src.reorder_window_ns, src.on_disorder) == ("receive", 2_000_000_000, "drop")


def test_a_run_drops_counts_and_reports_invalid_imu_samples_and_ground_truth_rows(tmp_path: Path) -> None:
    """#18.2 and #18.6 end to end: a gyro of -1.26e302 and a ground-truth NaN in an EuRoC folder."""
    from tagvio.pipeline.runner import run

    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.6, n_cameras=1)
    imu_csv = data / "mav0" / "imu0" / "data.csv"
    lines = imu_csv.read_text().splitlines()
    lines[20] = lines[20].split(",")[0] + ",-1.26e302,0,0,0,0,9.81"
    imu_csv.write_text("\n".join(lines) + "\n")
    gt_csv = data / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    g = gt_csv.read_text().splitlines()
    g[10] = ",".join([g[10].split(",")[0], "nan", *g[10].split(",")[2:]])
    gt_csv.write_text("\n".join(g) + "\n")
    with pytest.raises(DatasetError, match=r"imu0/data\.csv: line 21: w_RS_S_x = -1\.26e\+302 rad/s is "
                       r"beyond"):
        run(data, tmp_path / "out0")
    res = run(data, tmp_path / "out", RunConfig.from_dict({"source": {"on_invalid_imu": "drop"}}))
    s = res.summary
    assert s["skips"]["imu_samples_invalid"] == 1 and s["skips"]["ground_truth_rows_invalid"] == 1
    assert s["states"] > 0 and s["ate"]["translation_m"]["rmse"] < 0.01


def test_a_bags_calibration_given_replaces_a_broken_side_car_and_its_rostopics_choose_the_topics(
        tmp_path: Path) -> None:
    path = _bag(tmp_path / "rec", [(80, 60)] * 2, cameras=("cam0", "cam1"))
    side = path.with_name("rec.calibration")
    (side / "topics.yaml").unlink()
    (side / "camchain.yaml").write_text("cam0: [broken\n")
    with pytest.raises(CalibrationError, match=r"camchain\.yaml: line 2, column 1: invalid YAML.*\(tagvio "
                       r"run: --calibration camchain\.yaml replaces the dataset's camera calibration\)$"):
        prepare_run(path, RunConfig())
    chain = tmp_path / "camchain.yaml"  # one camera, on the bag's /cam1/image_raw
    write_kalibr_camchain(chain, (CameraCalibration("cam0", CAM, np.eye(4)),),
                          topics={"cam0": "/cam1/image_raw"})
    setup = prepare_run(path, RunConfig().with_overrides(calibration=chain))
    assert setup.cameras == ("cam0",) and setup.rig.imu is not None  # the side-car's imu.yaml
    src = setup.source
    assert isinstance(src, BagSource) and src.topics.images == {"cam0": "/cam1/image_raw"}


def test_topics_chosen_automatically_against_the_camchains_rostopics(tmp_path: Path) -> None:
    """Sorted topic order gives cam0 the topic the camchain calibrates as cam1: an error, not a swap."""
    path = _bag(tmp_path / "rec", [(80, 60)] * 2, cameras=("cam0", "cam1"))
    side = path.with_name("rec.calibration")
    (side / "topics.yaml").unlink()
    chain = side / "camchain.yaml"
    text = chain.read_text().replace("/cam0/image_raw", "/X").replace("/cam1/image_raw", "/cam0/image_raw")
    chain.write_text(text)
    with pytest.raises(ConfigError) as err:
        prepare_run(path, RunConfig())
    assert str(err.value).startswith(
        f"{path}: the topics chosen (topics.yaml or automatically): cam0 reads /cam0/image_raw, but {chain} "
        "calibrates cam1 on /cam0/image_raw (rostopic) and cam0 on /X")
