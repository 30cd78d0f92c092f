"""``source.topics.odometry``: a bag's nav_msgs/Odometry topic reaches the estimator as
relative-pose measurements; a run without IMU whose tags end after 2 s keeps a state per frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import BagError, ConfigError
from tagvio.geometry.lie import se3_exp, se3_from_pos_quat_xyzw, se3_to_pos_quat_xyzw
from tagvio.io.bag import BagSource, BagTopics, BagWriter
from tagvio.io.calibration import SensorRig
from tagvio.io.records import GroundTruthState, TagDetectionsMessage
from tagvio.io.trajectory import read_trajectory
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.odometry import MAX_GAP_S, OdometryTrack
from tagvio.pipeline.runner import run
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

TAGS_S = 2.0
T_O_W = se3_exp(np.array([0.1, 0.2, -0.5, 3.0, 1.0, -2.0]))  # the odometry's own frame


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=4, duration_s=5.0)


@pytest.fixture(scope="module")
def bag(rec: Recording, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("odo") / "run.bag"
    cam = rec.rig.cameras[0]
    t_end = int(rec.frame_times_ns[cam.name][0]) + round(TAGS_S * 1e9)
    with BagWriter(path, topics=BagTopics(ground_truth="/odom")) as w:
        w.write_rig(SensorRig(None, (cam,)))
        w.write_tag_map(rec.tag_map)
        for m in rec.tag_detections[cam.name]:
            w.add_tag_detections(m if m.t_ns <= t_end else TagDetectionsMessage(m.t_ns, m.camera, ()))
        gt = rec.ground_truth
        T = T_O_W @ se3_from_pos_quat_xyzw(gt.p_w_b, gt.q_w_b_xyzw)
        p, q = se3_to_pos_quat_xyzw(T)
        nan3 = np.full(3, np.nan)
        for k in range(0, len(gt.t_ns), 4):  # 50 Hz odometry
            w.add_ground_truth(GroundTruthState(int(gt.t_ns[k]), p[k], q[k], nan3, nan3, nan3))
    return path


def test_bag_odometry_topic_reads_as_a_trajectory(bag: Path, rec: Recording) -> None:
    src = BagSource(bag, topics=BagTopics(odometry="/odom"))
    assert src.topics.odometry == "/odom" and src.topics.ground_truth == ""  # not taken as ground truth
    traj = src.odometry()
    assert traj is not None and len(traj) == len(range(0, len(rec.ground_truth.t_ns), 4))
    T0 = T_O_W @ rec.pose_at(np.array([traj.t_ns[0]]))[0]
    np.testing.assert_allclose(traj.matrices()[0], T0, atol=1e-9)
    track = OdometryTrack(traj)
    t_mid = int(traj.t_ns[10] + traj.t_ns[11]) // 2
    np.testing.assert_allclose(track.at(t_mid), T_O_W @ rec.pose_at(np.array([t_mid]))[0], atol=2e-4)
    assert track.at(int(traj.t_ns[0]) - 1) is None and track.at(int(traj.t_ns[-1]) + 1) is None
    with pytest.raises(BagError, match=r"topic '/cam0/tags' has type .*, expected odometry "
                                       r"\(source.topics.odometry\) \(nav_msgs/msg/Odometry\)"):
        BagSource(bag, topics=BagTopics(odometry="/cam0/tags"))
    assert MAX_GAP_S == 0.5


def test_run_without_imu_holds_on_the_odometry_after_the_tags(bag: Path, rec: Recording,
                                                              tmp_path: Path) -> None:
    cfg = RunConfig.from_dict({"source": {"topics": {"odometry": "/odom"}},
                               "estimator": {"use_imu": False}})
    res = run(bag, tmp_path / "out", cfg)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    n_frames = len(rec.tag_detections["cam0"])
    assert res.status == "complete" and s["states"] == n_frames
    assert s["estimator_counts"]["odometry_factors"] == n_frames - 1
    traj = read_trajectory(tmp_path / "out" / "trajectory.tum")
    t_end = int(rec.frame_times_ns["cam0"][0]) + round(TAGS_S * 1e9)
    late = traj.t_ns > t_end
    assert late.sum() > 40
    err = np.linalg.norm(traj.p[late] - rec.pose_at(traj.t_ns[late])[:, :3, 3], axis=1)
    print(f"after the tags: {late.sum()} states, max position error {err.max() * 1e3:.1f} mm")
    assert err.max() < 0.01

    plain = run(bag, tmp_path / "plain", RunConfig.from_dict({"estimator": {"use_imu": False}}))
    assert json.loads((tmp_path / "plain" / "summary.json").read_text())["states"] == n_frames - late.sum()
    assert plain.status == "complete"


def test_odometry_topic_on_a_dataset_folder_is_an_error(tmp_path: Path) -> None:
    from . import synthetic

    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.2)
    cfg = RunConfig.from_dict({"source": {"topics": {"odometry": "/odom"}}})
    with pytest.raises(ConfigError, match=r"source.topics.odometry \(/odom\) reads a bag topic, but .* is a "
                                          r"dataset folder; run on the bag, or drop source.topics.odometry"):
        run(data, tmp_path / "out", cfg)


def test_frames_without_an_odometry_pose_are_noted() -> None:
    from tagvio.estimator.types import FrameMeasurements
    from tagvio.io.trajectory import Trajectory
    from tagvio.pipeline.measure import MeasuredFrame
    from tagvio.pipeline.odometry import with_odometry

    q = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)
    traj = Trajectory(np.array([0, 100_000_000, 900_000_000], dtype=np.int64),
                      np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]), q)
    items = [MeasuredFrame(FrameMeasurements(t), 0.0) for t in (50_000_000, 500_000_000, 2_000_000_000)]
    notes: list[str] = []
    out = list(with_odometry(iter(items), OdometryTrack(traj), notes))
    assert out[0].measurements.odometry is not None
    np.testing.assert_allclose(out[0].measurements.odometry[:3, 3], [0.5, 0.0, 0.0])
    assert out[1].measurements.odometry is None  # in the 0.8 s hole
    assert out[2].measurements.odometry is None  # after the topic's end
    assert notes == ["source.topics.odometry: 2 of 3 frames had no odometry pose (outside the topic's time "
                     "span or in a hole over 0.5 s): no relative-pose factor to or from their states"]


def test_cli_topics_take_the_odometry_topic() -> None:
    from tagvio.pipeline.config import parse_topics

    t = parse_topics(["odometry=/wheel/odom", "cam0.tags=/t0"])
    assert t.odometry == "/wheel/odom" and dict(t.images) == {} and dict(t.tags) == {"cam0": "/t0"}
    cfg = RunConfig.from_dict({"source": {"topics": {"odometry": "/wheel/odom"}}})
    assert RunConfig.from_dict(cfg.to_dict()).source.topics.odometry == "/wheel/odom"
    with pytest.raises(ConfigError, match=r"source.topics.odometry"):
        RunConfig.from_dict({"source": {"topics": {"odometry": 5}}})
