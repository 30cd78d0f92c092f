"""The run configuration: parsing, validation messages, overrides, round trip."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.pipeline.config import (
    RUN_MODES,
    RunConfig,
    TopicsConfig,
    load_run_config,
    parse_topics,
)

EXAMPLE = """\
mode: tags
cameras: [cam0, cam1]
full_batch: false
source:
  tag_map: tags.yaml
  calibration: calib/camchain.yaml
  imu_calibration: /abs/imu.yaml
  topics:
    imu: /imu0
    images: {cam0: /cam0/image_raw}
    tags: {cam1: /cam1/tags}
  sync_tolerance_ms: 0.5
  on_disorder: sort
  max_gyro_rad_s: 40
  max_accel_m_s2: 160.0
  on_invalid_imu: drop
  time_source: receive
  reorder_window_s: 1.5
  tf_frames: [world, vicon/body]
frontend:
  detections: images
  families: [tag36h11, tag25h9]
  quad_decimate: 2.0
  tag_full_frame_interval: 5
estimator:
  batch_size: 12
  pixel_sigma_px: 0.7
  estimate_extrinsics: [cam1]
evaluation:
  align: posyaw
  max_diff_ms: 5
output:
  static_every_frames: 7
"""


def _write(tmp_path: Path, text: str, name: str = "run.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_without_a_file() -> None:
    cfg = RunConfig.from_dict(None)
    assert cfg.mode == "tags" and cfg.cameras is None and not cfg.full_batch
    assert cfg.estimator == EstimatorConfig()
    assert cfg.frontend.detections == "auto" and cfg.frontend.families is None
    assert cfg.source.sync_tolerance_ms == 1.0 and cfg.source.topics.empty
    s = cfg.source
    assert (s.on_disorder, s.max_gyro_rad_s, s.max_accel_m_s2, s.on_invalid_imu) == ("error", 100.0, 1000.0,
                                                                                     "error")
    assert (s.time_source, s.reorder_window_s, s.tf_frames) == ("header", 0.5, None)


def test_full_example_is_read_and_paths_resolve_against_the_file(tmp_path: Path) -> None:
    cfg = load_run_config(_write(tmp_path, EXAMPLE))
    assert cfg.cameras == ("cam0", "cam1")
    assert cfg.source.tag_map == tmp_path / "tags.yaml"
    assert cfg.source.calibration == tmp_path / "calib" / "camchain.yaml"
    assert cfg.source.imu_calibration == Path("/abs/imu.yaml")
    assert cfg.source.topics == TopicsConfig(
        imu="/imu0", images={"cam0": "/cam0/image_raw"}, tags={"cam1": "/cam1/tags"}
    )
    assert cfg.source.sync_tolerance_ms == 0.5
    s = cfg.source
    assert (s.on_disorder, s.max_gyro_rad_s, s.max_accel_m_s2) == ("sort", 40.0, 160.0)
    assert s.on_invalid_imu == "drop"
    assert (s.time_source, s.reorder_window_s, s.tf_frames) == ("receive", 1.5, ("world", "vicon/body"))
    assert cfg.frontend.detections == "images" and cfg.frontend.families == ("tag36h11", "tag25h9")
    assert cfg.frontend.quad_decimate == 2.0 and cfg.frontend.tag_full_frame_interval == 5
    assert cfg.estimator.batch_size == 12 and cfg.estimator.pixel_sigma_px == 0.7
    assert cfg.estimator.estimate_extrinsics == ("cam1",)
    assert cfg.evaluation.align == "posyaw" and cfg.evaluation.max_diff_ms == 5.0
    assert cfg.output.static_every_frames == 7
    assert cfg.origin == str(tmp_path / "run.yaml")


def test_to_dict_round_trips(tmp_path: Path) -> None:
    cfg = load_run_config(_write(tmp_path, EXAMPLE))
    again = RunConfig.from_dict(cfg.to_dict(), source=cfg.origin)
    assert again == cfg
    cfg2 = cfg.with_overrides(estimate_extrinsics=True)
    assert RunConfig.from_dict(cfg2.to_dict(), source=cfg.origin) == cfg2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "frontend:\n  quad_decimat: 2\n",
            "run.yaml: unknown key 'frontend.quad_decimat'; did you mean 'frontend.quad_decimate'?",
        ),
        ("modes: tags\n", "run.yaml: unknown key 'modes'; did you mean 'mode'?"),
        ("source:\n  topics:\n    imu0: /imu\n", "unknown key 'source.topics.imu0'"),
        ("estimator:\n  batch_sise: 4\n",
         "run.yaml: unknown key 'estimator.batch_sise'; did you mean 'estimator.batch_size'?"),
        ("frontend:\n  visual:\n    klt:\n      window: 9\n",
         "run.yaml: unknown key 'frontend.visual.klt.window'; did you mean 'frontend.visual.klt.window_px'?"),
        ("output:\n  every: 3\n", "unknown key 'output.every'"),
    ],
)
def test_unknown_keys_are_rejected_naming_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    assert message in str(err.value)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("mode: slam\n", "mode 'slam' is not available in this version; accepted modes: tags, tags+vo, vo"),
        ("mode: TAGS\n", "accepted modes: tags, tags+vo, vo"),
        ("full_batch: yes please\n", "'full_batch' must be true or false"),
        (
            "frontend:\n  detections: sometimes\n",
            "'frontend.detections' = 'sometimes' is not one of: auto, file, images",
        ),
        ("frontend:\n  quad_decimate: 0.5\n", "'frontend.quad_decimate' = 0.5 is out of range"),
        ("frontend:\n  tag_full_frame_interval: 0\n",
         "'frontend.tag_full_frame_interval' = 0 must be at least 1"),
        ("evaluation:\n  align: affine\n", "'evaluation.align' = 'affine' is not one of"),
        ("output:\n  static_every_frames: 0\n", "'output.static_every_frames' = 0 must be at least 1"),
        ("output:\n  invert_trajectory: {position: [0, 0, 0], quat_xyzw: [0, 0, 0, 2]}\n",
         "'output.invert_trajectory.quat_xyzw' has norm 2; it must be a unit quaternion"),
        ("output:\n  invert_trajectory: true\n",
         "'output.invert_trajectory' must be a mapping, got bool True"),
        ("output:\n  invert_trajectory: {position: [0, 0], quat_xyzw: [0, 0, 0, 1]}\n",
         "'output.invert_trajectory' needs position [x, y, z] and quat_xyzw [qx, qy, qz, qw] (numbers)"),
        ("cameras: [cam0, cam0]\n", "lists a camera twice"),
        ("source: [1, 2]\n", "'source' must be a mapping"),
        ("estimator:\n  batch_size: 1\n", "estimator.batch_size must be an integer in 2..50"),
        ("- just a list\n", "a run configuration is a mapping of keys"),
        ("mode: [unclosed\n", "invalid YAML"),
        ("source:\n  on_disorder: fix\n", "'source.on_disorder' = 'fix' is not one of: error, sort, drop"),
        ("source:\n  on_invalid_imu: sort\n", "'source.on_invalid_imu' = 'sort' is not one of: error, drop"),
        ("source:\n  max_gyro_rad_s: 0\n", "'source.max_gyro_rad_s' = 0 is out of range [0.001, 1000000.0]"),
        ("source:\n  max_accel_m_s2: .nan\n", "'source.max_accel_m_s2' must be a finite number, got nan"),
        ("source:\n  max_accel_m_s2: 1" + "0" * 400 + "\n",
         "'source.max_accel_m_s2' must be a finite number, got 10000000000000000000... (401 digits)"),
        ("source:\n  time_source: bag\n", "'source.time_source' = 'bag' is not one of: header, receive"),
        ("source:\n  tf_frames: world\n", "'source.tf_frames' must be [parent, child]"),
        ("mode: tags\nestimator:\n  batch_size: 8\n  batch_size: 9\n",
         ": line 4, column 3: key 'batch_size' appears twice in one mapping (first on line 3); remove one"),
        ("mode: tags\nmode: vo\n",
         ": line 2, column 1: key 'mode' appears twice in one mapping (first on line 1)"),
    ],
)
def test_invalid_values_are_rejected(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    assert message in str(err.value)
    assert str(path) in str(err.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="run configuration file not found"):
        load_run_config(tmp_path / "nope.yaml")


def test_overrides_apply_on_top_of_the_file(tmp_path: Path) -> None:
    cfg = load_run_config(_write(tmp_path, EXAMPLE))
    out = cfg.with_overrides(
        batch_size=4,
        cameras=["cam1"],
        full_batch=True,
        tag_map=Path("/x/tags.yaml"),
        topics=parse_topics(["imu=/imu1"]),
    )
    assert out.estimator.batch_size == 4
    assert out.estimator.pixel_sigma_px == 0.7  # kept from the file
    assert out.cameras == ("cam1",) and out.full_batch
    assert out.source.tag_map == Path("/x/tags.yaml")
    assert out.source.topics == TopicsConfig(imu="/imu1")
    assert cfg.estimator.batch_size == 12  # frozen: the original is unchanged
    with pytest.raises(ConfigError, match="--mode: mode 'slam' is not available"):
        cfg.with_overrides(mode="slam")
    with pytest.raises(ConfigError, match=r"batch_size must be an integer in 2\.\.50"):
        cfg.with_overrides(batch_size=51)


def test_estimate_all_extrinsics_resolves_to_the_cameras_used(tmp_path: Path) -> None:
    cfg = RunConfig.from_dict({"estimator": {"estimate_extrinsics": "all"}})
    assert cfg.estimate_all_extrinsics
    assert cfg.estimator_for(["cam0", "cam1"]).estimate_extrinsics == ("cam0", "cam1")
    plain = RunConfig().with_overrides(estimate_extrinsics=True)
    assert plain.estimator_for(["cam0"]).estimate_extrinsics == ("cam0",)
    assert RunConfig().estimator_for(["cam0"]).estimate_extrinsics == ()


def test_parse_topics() -> None:
    t = parse_topics(
        ["imu=/imu0", "cam0=/cam0/image_raw", "cam1.images=/c1", "cam0.tags=/tags0", "ground_truth=/vicon"]
    )
    assert t == TopicsConfig(
        imu="/imu0",
        images={"cam0": "/cam0/image_raw", "cam1": "/c1"},
        tags={"cam0": "/tags0"},
        ground_truth="/vicon",
    )
    with pytest.raises(ConfigError, match="--topics: 'imu' is not KEY=TOPIC"):
        parse_topics(["imu"])


def test_modes_listed() -> None:
    assert RUN_MODES == ("tags", "tags+vo", "vo")
