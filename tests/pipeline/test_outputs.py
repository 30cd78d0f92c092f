"""Run outputs: every file readable by the io readers, exactly, and valid after each flush."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tagvio.estimator.types import State, StaticParameters
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp, se3_inv
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.io.tagmap import TagMap, TagSpec, read_tag_map
from tagvio.io.trajectory import read_trajectory
from tagvio.pipeline.outputs import (
    COVARIANCE_FILE,
    STATES_HEADER,
    RunOutputs,
    estimated_tag_map,
    static_to_json,
)
from tagvio.pipeline.summary_stats import read_covariances


def _rig() -> SensorRig:
    cam = PinholeCamera(752, 480, 458.6, 457.3, 367.2, 248.4, "radtan", (-0.28, 0.07, 2e-4, 2e-5))
    T0 = se3_exp(np.array([0.01, -0.02, 1.5, 0.05, -0.06, 0.01]))
    T1 = T0 @ se3_exp(np.array([0.0, 0.0, 0.0, 0.11, 0.0, 0.0]))
    return SensorRig(
        ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3),
        (CameraCalibration("cam0", cam, T0), CameraCalibration("cam1", cam, T1, timeshift_ns=1234)),
    )


def _state(i: int, rng: np.random.Generator) -> State:
    T = se3_exp(rng.normal(size=6))
    return State(
        1_403_715_273_262_142_976 + i * 50_000_000,
        T,
        rng.normal(size=3),
        rng.normal(size=3) * 1e-3,
        rng.normal(size=3) * 1e-2,
    )


def _static(rig: SensorRig, rng: np.random.Generator) -> StaticParameters:
    T_b_c = {c.name: c.T_b_c @ se3_exp(rng.normal(size=6) * 1e-3) for c in rig.cameras}
    tags = {("tag36h11", 0): se3_exp(rng.normal(size=6)), ("tag36h11", 7): se3_exp(rng.normal(size=6))}
    return StaticParameters(T_b_c, tags, np.eye(4), np.array([0.1, 0.0, -9.80]), (("tag36h11", 7),))


def test_trajectories_and_states_round_trip_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    states = [_state(i, rng) for i in range(5)]
    with RunOutputs(tmp_path, _rig()) as out:
        out.add_states(states[:3])
        out.add_states(states[2:])  # the repeated state is written once
        for s in states:
            out.add_online(s)
    assert out.n_states == 5 and out.n_online == 5
    for name in ("trajectory.tum", "trajectory_online.tum"):
        traj = read_trajectory(tmp_path / name)
        assert traj.t_ns.tolist() == [s.t_ns for s in states]
        np.testing.assert_allclose(traj.matrices(), np.stack([s.T_w_b for s in states]), atol=1e-12)
    rows = list(csv.reader((tmp_path / "states.csv").open()))
    assert tuple(rows[0]) == STATES_HEADER
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    assert [int(r[0]) for r in rows[1:]] == [s.t_ns for s in states]
    np.testing.assert_array_equal(data[:, 8:11], np.stack([s.v_w_b for s in states]))
    np.testing.assert_array_equal(data[:, 11:14], np.stack([s.b_gyro for s in states]))
    np.testing.assert_array_equal(data[:, 14:17], np.stack([s.b_accel for s in states]))
    gt = read_trajectory(tmp_path / "states.csv", fmt="euroc")
    np.testing.assert_allclose(gt.matrices(), np.stack([s.T_w_b for s in states]), atol=1e-12)


def test_inverted_trajectory_is_the_world_seen_from_a_fixed_frame(tmp_path: Path) -> None:
    """``output.invert_trajectory`` = T_f_b: the trajectory files hold T_f_w = T_f_b inv(T_w_b)
    (a moving tagged body seen by static cameras), states.csv keeps T_w_b."""
    rng = np.random.default_rng(4)
    states = [_state(i, rng) for i in range(4)]
    T_f_b = se3_exp(np.array([0.3, -0.2, 0.1, 0.5, 1.0, -2.0]))
    with RunOutputs(tmp_path, _rig(), invert_trajectory=T_f_b) as out:
        out.add_states(states)
        for s in states:
            out.add_online(s)
    want = np.stack([T_f_b @ se3_inv(s.T_w_b) for s in states])
    for name in ("trajectory.tum", "trajectory_online.tum"):
        np.testing.assert_allclose(read_trajectory(tmp_path / name).matrices(), want, atol=1e-12)
    gt = read_trajectory(tmp_path / "states.csv", fmt="euroc")
    np.testing.assert_allclose(gt.matrices(), np.stack([s.T_w_b for s in states]), atol=1e-12)


def test_non_finite_and_repeated_states_are_skipped_and_counted(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    good = [_state(i, rng) for i in range(3)]
    bad = State(good[1].t_ns + 1, np.full((4, 4), np.nan), np.zeros(3), np.zeros(3), np.zeros(3))
    with RunOutputs(tmp_path, _rig()) as out:
        assert out.add_states([good[0], good[1], bad]) == [good[0], good[1]]
        assert out.add_states([good[1], good[2]]) == [good[2]]
        assert out.add_online(bad) is False and out.add_online(good[2]) is True
    assert dict(out.skipped) == {
        "states_non_finite": 1,
        "states_not_after_previous": 1,
        "online_states_non_finite": 1,
    }
    assert read_trajectory(tmp_path / "trajectory.tum").t_ns.tolist() == [s.t_ns for s in good]


def test_files_are_valid_while_the_run_is_still_open(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    rig = _rig()
    out = RunOutputs(tmp_path, rig)
    try:
        out.add_states([_state(0, rng), _state(1, rng)])
        out.add_timing(0, 10, 1.5, {"build": 0.5, "optimize": 2.0, "marginalize": 0.25, "total": 3.0}, "ok")
        # not closed: what was flushed must already be readable
        assert len(read_trajectory(tmp_path / "trajectory.tum")) == 2
        assert len((tmp_path / "states.csv").read_text().splitlines()) == 3
        rows = list(csv.DictReader((tmp_path / "timing.csv").open()))
        assert rows == [
            {
                "#frame": "0",
                "t_ns": "10",
                "frontend_ms": "1.500",
                "build_ms": "0.500",
                "optimization_ms": "2.000",
                "marginalization_ms": "0.250",
                "estimator_ms": "3.000",
                "total_ms": "4.500",
                "status": "ok",
            }
        ]
    finally:
        out.close()


def test_online_covariances_round_trip_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    (tmp_path / COVARIANCE_FILE).write_text("an earlier run's\n")
    with RunOutputs(tmp_path, _rig()) as out:
        assert not (tmp_path / COVARIANCE_FILE).exists()  # stale: removed; written with a first row only
        A = rng.normal(size=(3, 6, 6))
        covs = A @ A.transpose(0, 2, 1) * 1e-3
        for k, P in enumerate(covs):
            out.add_online_covariance(100 + k, P)
        t, P_read = read_covariances(tmp_path / COVARIANCE_FILE)  # flushed per line: readable while open
    assert t.tolist() == [100, 101, 102]
    assert np.array_equal(P_read, covs)
    header = (tmp_path / COVARIANCE_FILE).read_text().splitlines()[0].split(",")
    assert header[:3] == ["#t_ns", "P_00", "P_01"] and header[-1] == "P_55" and len(header) == 37


def test_static_parameters_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rig = _rig()
    static = _static(rig, rng)
    tag_map = TagMap((TagSpec("tag36h11", 0, 0.088, static.tags[("tag36h11", 0)]),))
    with RunOutputs(tmp_path, rig, tag_map) as out:
        out.write_static(static, default_tag_size=0.05)
        out.write_summary({"status": "running", "x": float("nan"), "a": np.arange(3)})
    cams = read_kalibr_camchain(tmp_path / "calibration.yaml")
    assert [c.name for c in cams] == ["cam0", "cam1"]
    for c in cams:
        np.testing.assert_allclose(c.T_b_c, static.T_b_c[c.name], atol=1e-12)
        assert c.camera == rig.camera(c.name).camera
    assert cams[1].timeshift_ns == 1234
    tags = read_tag_map(tmp_path / "tags_estimated.yaml")
    assert [(t.family, t.tag_id, t.size) for t in tags.tags] == [
        ("tag36h11", 0, 0.088),
        ("tag36h11", 7, 0.05),
    ]
    np.testing.assert_allclose(tags.get("tag36h11", 7).T_m_t, static.tags[("tag36h11", 7)], atol=1e-12)
    assert json.loads((tmp_path / "summary.json").read_text()) == {
        "status": "running",
        "x": None,
        "a": [0, 1, 2],
    }
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_estimated_tag_map_expresses_tags_in_the_map_frame() -> None:
    rng = np.random.default_rng(4)
    T_w_m = se3_exp(rng.normal(size=6))
    T_w_t = se3_exp(rng.normal(size=6))
    static = StaticParameters({}, {("tag25h9", 3): T_w_t}, T_w_m, np.array([0, 0, -9.81]), (("tag25h9", 3),))
    m = estimated_tag_map(static, None, {("tag25h9", 3): 0.1})
    np.testing.assert_allclose(m.tags[0].T_m_t, se3_inv(T_w_m) @ T_w_t, atol=1e-12)
    # without any size the tag cannot be written as a map entry
    assert len(estimated_tag_map(static, None, {})) == 0


def test_static_to_json_lists_everything() -> None:
    rng = np.random.default_rng(5)
    rig = _rig()
    static = _static(rig, rng)
    d = static_to_json(static, ("cam1",))
    assert d["extrinsics_estimated"] == ["cam1"]
    assert [(t["id"], t["estimated"]) for t in d["tags"]] == [(0, False), (7, True)]
    np.testing.assert_allclose(np.array(d["T_b_c"]["cam0"]), static.T_b_c["cam0"])
    assert d["gravity_w"] == pytest.approx([0.1, 0.0, -9.80])
    json.dumps(d)


def test_estimated_intrinsics_in_calibration_yaml_and_summary(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    rig = _rig()
    theta = np.array([460.1, 455.2, 366.0, 249.9, -0.27, 0.068, 1e-4, -3e-5])
    static = replace(_static(rig, rng), intrinsics={"cam1": theta})
    with RunOutputs(tmp_path, rig, None) as out:
        out.write_static(static)
    cams = {c.name: c.camera for c in read_kalibr_camchain(tmp_path / "calibration.yaml")}
    assert cams["cam0"] == rig.camera("cam0").camera  # not estimated: the calibration
    c1 = cams["cam1"]
    np.testing.assert_allclose([c1.fx, c1.fy, c1.cx, c1.cy, *c1.dist_coeffs], theta, rtol=1e-12)
    assert (c1.distortion, c1.width, c1.height) == ("radtan", 752, 480)
    d = static_to_json(static)
    assert d["intrinsics"] == {"cam1": {"intrinsics": [460.1, 455.2, 366.0, 249.9],
                                        "distortion_coeffs": [-0.27, 0.068, 1e-4, -3e-5]}}
    assert static_to_json(_static(rig, rng))["intrinsics"] == {}
